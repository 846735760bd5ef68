"""Domain-free rigorous numerics: directed rounding, intervals and balls, enclosures of matrix
functions.  Nothing here knows about robots; the bounds of :mod:`dob_design.bounds` and the
theorems of :mod:`dob_design.theorems` build on it.

Soundness model: IEEE double with round to nearest and no FMA contraction; every certified
float leaves this layer rounded outward (:mod:`~dob_design.rigorous.rounding`).
"""

from .rounding import down, down_array, up, up_array, up_sum

__all__ = ["up", "down", "up_array", "down_array", "up_sum"]
