"""Midpoint-radius interval matrices in floating point, batched over leading axes.

``(mid, rad)`` stands for the set of matrices ``X`` with ``|X - mid| <= rad`` entrywise.  The
operations are numpy's (vectorised over a stack of small matrices, several orders of magnitude
faster than ball arithmetic one matrix at a time) with their rounding errors bounded:

* a product ``fl(A B)`` with inner dimension k errs by at most ``gamma_k |A| |B| + k 2^-1074``
  entrywise, ``gamma_k = k u / (1 - k u)``, ``u = 2^-53``, whatever the order of summation or
  the use of fused multiply-adds (Higham, *Accuracy and Stability of Numerical Algorithms*,
  Thm 3.5, plus the underflow term);
* a sum, a difference or a scaling by a float errs by at most ``u |fl(result)|`` (+ the
  underflow term), and every radius is computed with upward rounding
  (:func:`~dob_design.rigorous.rounding.up_array`).

:func:`spectral_norm_upper_batch` bounds ``||X||_2`` over every matrix of each interval matrix
by a congruence with the float right singular vectors and a Gershgorin test in this
arithmetic.  Balls (:mod:`~dob_design.rigorous.balls`) enter by :func:`from_ball_matrix`.
"""

from __future__ import annotations

import numpy as np

from .balls import ball, ball_matrix, upper
from .rounding import TINY, down_array, up_array

__all__ = ["exact", "from_ball_matrix", "matmul", "add", "sub", "scale",
           "spectral_norm_upper_batch", "frobenius_upper_batch"]

U = 2.0**-53


def _gamma(k: int) -> float:
    """An upper bound of gamma_k = k u / (1 - k u) (k u < 1e-10 here)."""
    return k * U * (1 + 2 * k * U) * (1 + 4 * U)


def exact(A):
    """The degenerate interval matrix of a float array."""
    A = np.asarray(A, dtype=float)
    return A, np.zeros_like(A)


def from_ball_matrix(M):
    """``(mid, rad)`` floats enclosing a ball matrix: mid the rounded midpoints, rad an upper
    bound of ``|x - mid|`` over each ball."""
    M = ball_matrix(M)
    p, q = M.nrows(), M.ncols()
    mid = np.empty((p, q))
    rad = np.empty((p, q))
    for i in range(p):
        for j in range(q):
            x = M[i, j]
            mid[i, j] = m = float(x.mid())
            rad[i, j] = upper((x - ball(m)).abs_upper())
    return mid, rad


def matmul(A, B):
    """Enclosure of ``{X Y : X in A, Y in B}`` (numpy matmul broadcasting)."""
    Am, Ar = A
    Bm, Br = B
    k = Am.shape[-1]
    Cm = Am @ Bm
    aA, aB = np.abs(Am), np.abs(Bm)
    # |X Y - Am Bm| <= |Am| Br + Ar (|Bm| + Br), plus the rounding of Am @ Bm; the float sum Z
    # of these nonnegative terms is formed with at most k + 4 roundings, each of which loses
    # at most a factor (1 - u): the exact value is at most Z (1 + gamma_{k+4})
    Z = aA @ Br + Ar @ (aB + Br) + (aA @ aB) * _gamma(k)
    Cr = up_array(up_array(Z * (1 + _gamma(k + 5))) + (k + 1) * TINY)
    return Cm, Cr


def add(A, B):
    """Enclosure of ``{X + Y}``."""
    Cm = A[0] + B[0]
    return Cm, up_array(up_array(A[1] + B[1]) + up_array(np.abs(Cm) * U))


def sub(A, B):
    """Enclosure of ``{X - Y}``."""
    return add(A, (-B[0], B[1]))


def scale(c, A):
    """Enclosure of ``{c X}`` for a float c, or of ``{c_b X_b}`` for a stack of floats c (one
    per matrix of the stack)."""
    c = np.asarray(c, dtype=float)
    if c.ndim:
        c = c[..., None, None]
    Cm = c * A[0]
    return Cm, up_array(up_array(np.abs(c) * A[1]) + up_array(np.abs(Cm) * U))


def _sum_up(X, axis):
    """Upper bound of the exact sum of nonnegative floats along ``axis``."""
    X = np.moveaxis(np.asarray(X, dtype=float), axis, -1)
    s = np.zeros(X.shape[:-1])
    for j in range(X.shape[-1]):
        s = up_array(s + X[..., j])
    return s


def frobenius_upper_batch(A) -> np.ndarray:
    """Upper bounds of ``||X||_F`` (>= ``||X||_2``) over each interval matrix of a stack:
    cheaper than :func:`spectral_norm_upper_batch`, looser by at most sqrt(rank)."""
    Ym, Yr = (np.asarray(a, dtype=float) for a in A)
    Z = up_array(np.abs(Ym) + Yr)
    out = up_array(np.sqrt(_sum_up(_sum_up(up_array(Z * Z), -1), -1)))
    return np.where(np.isfinite(out), out, np.inf)


def spectral_norm_upper_batch(A, pad: float = 2.0**-40) -> np.ndarray:
    """Upper bounds of ``||X||_2`` over the matrices X of each interval matrix of a stack
    ``A = (mid, rad)`` of shape (..., p, q).

    ``||X||_2 <= ||mid||_2 + ||rad||_F``.  For ``||mid||_2``: with ``mid = U S V'`` (float SVD)
    and ``s = S_max^2 (1 + pad)``, the matrix ``s V'V - (mid V)'(mid V)`` is enclosed in this
    arithmetic; if Gershgorin's test proves it positive definite then V is nonsingular and, by
    congruence, ``s I - mid' mid`` is positive definite, so ``||mid||_2 < sqrt(s)``.  Where the
    test fails the Frobenius norm is used (sound, looser).
    """
    Ym, Yr = (np.asarray(a, dtype=float) for a in A)
    if Ym.shape[-2] < Ym.shape[-1]:
        Ym, Yr = np.swapaxes(Ym, -1, -2), np.swapaxes(Yr, -1, -2)
    finite = np.isfinite(Ym).all(axis=(-1, -2)) & np.isfinite(Yr).all(axis=(-1, -2))
    Ym = np.where(finite[..., None, None], Ym, 0.0)
    Yr = np.where(finite[..., None, None], Yr, 0.0)
    q = Ym.shape[-1]
    _, S, Vt = np.linalg.svd(Ym)
    V = np.swapaxes(Vt, -1, -2)
    s = np.maximum(S[..., 0] ** 2 * (1 + pad), 2.0**-1000)
    W = matmul(exact(Ym), exact(V))
    G = matmul((np.swapaxes(W[0], -1, -2), np.swapaxes(W[1], -1, -2)), W)
    VV = matmul(exact(Vt), exact(V))
    Sm, Sr = sub(scale(s, VV), G)
    diag_lo = down_array(np.diagonal(Sm, axis1=-2, axis2=-1) - np.diagonal(Sr, axis1=-2, axis2=-1))
    off = up_array(np.abs(Sm) + Sr)
    idx = np.arange(q)
    off[..., idx, idx] = 0.0
    rows = _sum_up(off, -1)
    proved = (down_array(diag_lo - rows) > 0).all(axis=-1)
    two = up_array(np.sqrt(up_array(s)))
    frob = up_array(np.sqrt(_sum_up(_sum_up(up_array(Ym * Ym), -1), -1)))
    bound = np.where(proved, np.minimum(two, frob), frob)
    rad = _sum_up(_sum_up(Yr, -1), -1)  # ||rad||_F <= sum of the entries
    out = up_array(bound + rad)
    return np.where(finite, out, np.inf)

