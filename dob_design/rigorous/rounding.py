"""Directed rounding: the one family the package uses to turn a float into a bound.

Round to nearest errs by at most half an ulp.  For one correctly rounded operation
(``+ - * / sqrt``) whose result is ``x``, the exact value lies in ``[down(x), up(x)]``:

* scalars: :func:`up` / :func:`down` step one ulp outward (:func:`math.nextafter`), exact;
* arrays: :func:`up_array` / :func:`down_array` widen by about ``|x| 2**-51 + 2**-1074`` (2-4 ulps),
  several times cheaper than :func:`numpy.nextafter` and never tighter than one ulp
  (:func:`up_add_array` / :func:`down_add_array` without the absolute term, for sums);
* nonnegative expressions of k operations: :func:`up_nonneg` (a relative factor);
* sums of floats: :func:`up_sum` (``math.fsum`` is correctly rounded).

A chain of several operations needs each step rounded (or the chain evaluated in ball
arithmetic, :mod:`dob_design.rigorous.balls`); one final :func:`up` does not cover it.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["up", "down", "up_array", "down_array", "up_add_array", "down_add_array",
           "up_nonneg", "up_sum", "E51", "TINY", "MAXF", "NONNEG_ABS"]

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


_P51 = 1.0 + E51  # exact
_M51 = 1.0 - E51  # exact


def _widen(x, sign, tiny):
    """``x + sign (|x| 2^-51 + tiny)`` rounded outward, as ``max/min(x (1 + 2^-51),
    x (1 - 2^-51)) +- tiny``: each product is within a relative 2^-53 of its exact value, so
    the larger one is >= ``x + |x| 2^-53`` (>= the exact result of the operation that returned
    x, normal range), and ``tiny`` covers the underflow range (a sum there is exact).  Infinities
    stay infinite (no ``inf - inf``), NaN stays NaN; one fresh array, five ufunc calls."""
    x = np.asarray(x, dtype=float)
    a = np.asarray(x * _P51)  # (a 0-d product is a numpy scalar, not a writable array)
    b = x * _M51
    if sign > 0:
        np.maximum(a, b, out=a)
        if tiny:
            a += tiny
        return np.maximum(a, -MAXF, out=a)
    np.minimum(a, b, out=a)
    if tiny:
        a -= tiny
    return np.minimum(a, MAXF, out=a)


def up_array(x) -> np.ndarray:
    """Elementwise upper bound of the exact results of correctly rounded operations whose
    rounded values are ``x`` (``-inf`` becomes minus the largest float; NaN stays NaN; the
    argument is not modified).  The hot path of the interval evaluator."""
    return _widen(x, 1, TINY)


def down_array(x) -> np.ndarray:
    """Elementwise lower-bound counterpart of :func:`up_array` (``+inf`` becomes the largest
    float; NaN stays NaN)."""
    return _widen(x, -1, TINY)


def up_add_array(s) -> np.ndarray:
    """:func:`up_array` for the results of additions and subtractions: those are exact in the
    subnormal range and a rounded sum is zero only if it is exactly zero, so no absolute term is
    needed and exact zeros stay zero (``sqrt(x**2 + y**2)`` stays defined at the origin)."""
    return _widen(s, 1, 0.0)


def down_add_array(s) -> np.ndarray:
    """Lower-bound counterpart of :func:`up_add_array`."""
    return _widen(s, -1, 0.0)


#: absolute term of :func:`up_nonneg` (covers the underflow of the operations it bounds)
NONNEG_ABS = 1e-300


def up_nonneg(x, k: int):
    """Upper bound of a nonnegative quantity whose float value ``x`` was formed by at most k
    correctly rounded operations on nonnegative operands: each loses at most a factor
    ``1 - 2^-53``, so ``x (1 + (k + 2) 2^-51) + 1e-300`` covers them and its own two roundings
    with room (scalar or array; the C kernels use the same arithmetic with k = 30, a factor of
    exactly ``1 + 2^-46``)."""
    return x * (1.0 + (k + 2) * 2.0**-51) + NONNEG_ABS


def up_sum(values) -> float:
    """An upper bound of the exact sum of floats (``math.fsum`` is correctly rounded)."""
    return up(math.fsum(values))
