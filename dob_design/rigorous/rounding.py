"""Directed rounding: the one family the package uses to turn a float into a bound.

Round to nearest errs by at most half an ulp.  For one correctly rounded operation
(``+ - * / sqrt``) whose result is ``x``, the exact value lies in ``[down(x), up(x)]``:

* scalars: :func:`up` / :func:`down` step one ulp outward (:func:`math.nextafter`), exact;
* arrays: :func:`up_array` / :func:`down_array` widen by ``|x| 2**-51 + 2**-1074`` (2-4 ulps),
  several times cheaper than :func:`numpy.nextafter` and never tighter than one ulp.

A chain of several operations needs each step rounded (or the chain evaluated in ball
arithmetic, :mod:`dob_design.rigorous.balls`); one final :func:`up` does not cover it.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["up", "down", "up_array", "down_array", "up_sum", "E51", "TINY", "MAXF"]

#: relative widening of the array helpers (>= 2 ulps of the rounded value)
E51 = 2.0**-51
#: the smallest subnormal: the absolute part of a bound in the underflow range
TINY = 2.0**-1074
#: the largest finite float (infinite bounds of the wrong sign are clipped to it)
MAXF = float(np.finfo(float).max)


def up(x: float) -> float:
    """The next float above ``x`` (an upper bound of the exact result of one correctly
    rounded operation that returned ``x``); ``+inf`` and NaN are returned unchanged."""
    x = float(x)
    return x if math.isnan(x) or x == math.inf else math.nextafter(x, math.inf)


def down(x: float) -> float:
    """The next float below ``x`` (lower-bound counterpart of :func:`up`)."""
    x = float(x)
    return x if math.isnan(x) or x == -math.inf else math.nextafter(x, -math.inf)


def up_array(x) -> np.ndarray:
    """Elementwise upper bound of the exact results of correctly rounded operations whose
    rounded values are ``x`` (``-inf`` becomes minus the largest float; NaN stays NaN)."""
    x = np.asarray(x, dtype=float)
    with np.errstate(invalid="ignore"):
        return np.fmax(x + (np.abs(x) * E51 + TINY), -MAXF)


def down_array(x) -> np.ndarray:
    """Elementwise lower-bound counterpart of :func:`up_array`."""
    x = np.asarray(x, dtype=float)
    with np.errstate(invalid="ignore"):
        return np.fmin(x - (np.abs(x) * E51 + TINY), MAXF)


def up_sum(values) -> float:
    """An upper bound of the exact sum of floats (``math.fsum`` is correctly rounded)."""
    return up(math.fsum(values))
