"""Proved scalar steps of the kappa2 box bound (:mod:`dob_design.bounds.kappa2_problem`):
the outer roots of the ellipsoid contraction and the scale 1 / sqrt(weight), every float step
rounded outward with :mod:`dob_design.rigorous.rounding`."""

from __future__ import annotations

from fractions import Fraction

import numpy as np

from ..rigorous.rounding import (TINY, down, down_add_array, down_array, up, up_add_array,
                                 up_array, up_nonneg)

__all__ = ["inv_sqrt_up", "mul_up", "offset_box", "outer_roots"]


def inv_sqrt_up(w: float) -> float:
    """An upper bound of 1 / sqrt(w): the float 1 / sqrt(w) where its square times w is at
    least 1 exactly (1 for w = 1), else 1 / (sqrt(w) rounded down), rounded up."""
    x = float(1.0 / np.sqrt(w))
    if Fraction(x) ** 2 * Fraction(w) >= 1:
        return x
    return up(1.0 / down(float(np.sqrt(w))))


def mul_up(a: float, b: float) -> float:
    """An upper bound of a b: the float product where it is not below the exact one (checked
    exactly; every product with 1), else one ulp up."""
    x = a * b
    return x if Fraction(x) >= Fraction(a) * Fraction(b) else up(x)


def offset_box(lo, hi, nominal):
    """The box [lo, hi] - nominal as floats (vlo, vhi) that contain it: the float differences
    where they do (checked exactly; every exact difference), else one ulp outward."""
    vlo = np.asarray(lo, dtype=float) - np.asarray(nominal, dtype=float)
    vhi = np.asarray(hi, dtype=float) - np.asarray(nominal, dtype=float)
    for j in range(vlo.size):
        nom = Fraction(float(nominal[j]))
        if Fraction(float(vlo[j])) > Fraction(float(lo[j])) - nom:
            vlo[j] = down(vlo[j])
        if Fraction(float(vhi[j])) < Fraction(float(hi[j])) - nom:
            vhi[j] = up(vhi[j])
    return vlo, vhi


def outer_roots(tlo, thi, m2, lam, pii, l):
    """Proved bounds (xm, xp) of the outer roots of :meth:`~dob_design.bounds.kappa2_problem.Kappa2Problem.contract`:
    xm <= (-b_hi - sqrt(b_hi^2 + cc)) / P_ii and xp >= (-b_lo + sqrt(b_lo^2 + cc)) / P_ii with
    cc >= P_ii (l - r_lo), from the float terms tlo, thi (rows: P_ik times the box ends, each
    within half an ulp of its exact value) and m2 (the float sum of the squared migs).

    A sum of k floats errs by at most (k - 1) 2^-53 times the sum of their magnitudes (Higham,
    recursive or pairwise), covered by k 2^-53 of the magnitudes rounded up; both roots are
    monotone in b (xp decreasing, xm decreasing), so b_lo rounded down and b_hi rounded up
    bound them; r_lo is rounded down, hence cc up.
    """
    k = max(tlo.shape[0], 1)
    g = (k + 1) * 2.0**-53
    bl = down_add_array(down_array(tlo).sum(axis=0)
                        - up_array(up_nonneg(np.abs(tlo).sum(axis=0), k) * g))
    bh = up_add_array(up_array(thi).sum(axis=0)
                      + up_array(up_nonneg(np.abs(thi).sum(axis=0), k) * g))
    # m2: nonnegative terms, so the float sum is at most (1 + u)^k-times too large (each
    # square within half an ulp, or 2^-1075 where it underflows): m2 (1 - 2 g) rounded down,
    # less k 2^-1074, is below the exact sum
    r = down_array(lam * down_array(m2 * (1.0 - 2.0 * g)))
    r = down_add_array(r - up_array(lam * (k * TINY)))
    cc = np.maximum(up_array(pii * up_add_array(l - r)), 0.0)
    sp = up_array(np.sqrt(up_add_array(up_array(bl * bl) + cc)))
    sm = up_array(np.sqrt(up_add_array(up_array(bh * bh) + cc)))
    xp = up_array(up_add_array(sp - bl) / pii)
    xm = down_array(down_add_array(-bh - sm) / pii)
    return xm, xp
