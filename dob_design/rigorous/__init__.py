"""Domain-free rigorous numerics: directed rounding, intervals and balls, enclosures of matrix
functions, and the evaluators of CasADi SX functions over boxes (the instruction decoder
:mod:`~dob_design.rigorous.sx`, interval arithmetic :mod:`~dob_design.rigorous.interval`,
affine forms :mod:`~dob_design.rigorous.affine` and their generated C
:mod:`~dob_design.rigorous.compiled`).  Nothing here knows about robots; the bounds of :mod:`dob_design.bounds` and the
theorems of :mod:`dob_design.theorems` build on it.

Soundness model: IEEE double with round to nearest and no FMA contraction; every certified
float leaves this layer rounded outward (:mod:`~dob_design.rigorous.rounding`), and every chain
of operations is evaluated in ball arithmetic (:mod:`~dob_design.rigorous.balls`) or rounded
step by step.
"""

from .balls import (EigenBounds, ball, ball_matrix, eigenvalue_bounds, is_positive_definite,
                    lower, precision, spectral_norm_upper, upper)
from .rounding import down, down_array, up, up_array, up_sum

__all__ = ["up", "down", "up_array", "down_array", "up_sum", "ball", "ball_matrix", "upper",
           "lower", "precision", "is_positive_definite", "EigenBounds", "eigenvalue_bounds",
           "spectral_norm_upper"]
