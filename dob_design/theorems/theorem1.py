"""Theorem 1 of the paper: the full DOB (7), (10), (12) with Gamma_zeta, Gamma_chi.

The arithmetic is Theorem 2's with max(1, alpha) / (4 lambda_max(P_e)) in the denominator of
mu*, the constants those of the weighted Lyapunov function V = e' P_e e + |psi1|^2/2 +
alpha |psi2|^2/2 (:mod:`dob_design.theorem1` chooses alpha and bounds kappa2 by blocks).
"""

from __future__ import annotations

from .theorem2 import Theorem2

__all__ = ["Theorem1"]


class Theorem1(Theorem2):
    name = "theorem1"
    title = "Theorem 1"
    form = "full"
    needs = ("delta_psi1", "delta_eta", "kappa1", "kappa2", "kappa3")

    def extra(self, ev) -> float:
        return max(1.0, ev.alpha)
