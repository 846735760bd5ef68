"""Stage 6 of the pipeline: sampled and certified bounds of the theorem's constants."""

from .constants import (Bound, delta_eta_bound, inertia_ratio_norm_bound, kappa1_bound,
                        kappa3_bound)
from .kappa2 import kappa2_bound

__all__ = ["Bound", "kappa1_bound", "kappa2_bound", "kappa3_bound", "delta_eta_bound",
           "inertia_ratio_norm_bound"]
