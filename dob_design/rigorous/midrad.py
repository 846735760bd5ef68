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
arithmetic; :func:`eig_bounds_batch` (and :func:`lambda_min_lower_batch`,
:func:`lambda_max_upper_batch`, :func:`sigma_min_lower_batch`) bounds the extreme eigenvalues
of symmetric interval matrices from a shift below the float eigenvalue and the enclosed
residual of a float Cholesky factor, Weyl's theorem for the radius.  These are the package's only route from a float eigenvalue, singular
value or spectral norm to a certified number.  Balls (:mod:`~dob_design.rigorous.balls`) enter by :func:`from_ball_matrix`.
"""

from __future__ import annotations

import numpy as np

from .balls import ball, ball_matrix, upper
from .rounding import TINY, down_array, up_array

__all__ = ["exact", "from_ball_matrix", "from_bounds", "symmetric_part", "matmul", "add", "sub",
           "scale", "spectral_norm_upper_batch", "frobenius_upper_batch", "eig_bounds_batch",
           "lambda_min_lower_batch", "lambda_max_upper_batch", "sigma_min_lower_batch"]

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
    # at most a factor (1 - u): the exact value is at most Z (1 + gamma_{k+4}).  A term of an
    # all-zero radius is exactly zero and is left out (the same Z, fewer products)
    Z = (aA @ aB) * _gamma(k)
    if Br.any():
        Z = aA @ Br + Z
    if Ar.any():
        Z = Ar @ (aB + Br) + Z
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
    """Upper bound of the exact sum of nonnegative floats along ``axis``: a float sum of k
    nonnegative terms, in any order, loses at most a factor ``(1 - u)^(k - 1)`` (additions are
    exact in the subnormal range), so ``fl(sum) (1 + gamma_k)`` rounded up covers it."""
    X = np.asarray(X, dtype=float)
    k = X.shape[axis]
    return up_array(X.sum(axis=axis) * (1 + _gamma(max(k, 1))))


def frobenius_upper_batch(A) -> np.ndarray:
    """Upper bounds of ``||X||_F`` (>= ``||X||_2``) over each interval matrix of a stack:
    cheaper than :func:`spectral_norm_upper_batch`, looser by at most sqrt(rank)."""
    Ym, Yr = (np.asarray(a, dtype=float) for a in A)
    Z = up_array(np.abs(Ym) + Yr)
    out = up_array(np.sqrt(_sum_up(_sum_up(up_array(Z * Z), -1), -1)))
    return np.where(np.isfinite(out), out, np.inf)


def _gershgorin_pd(S) -> np.ndarray:
    """True where Gershgorin's theorem proves every matrix of the interval matrices
    ``S = (mid, rad)`` (..., q, q) positive definite (each diagonal entry, lowered by its
    radius, above the row sum of the off-diagonal magnitudes, every step rounded outward).
    A symmetric positive definite test needs the symmetric part only; here S is symmetric up
    to its radius, and the test bounds every row of it, so it holds for the matrix and for its
    symmetric part alike."""
    Sm, Sr = S
    q = Sm.shape[-1]
    diag_lo = down_array(np.diagonal(Sm, axis1=-2, axis2=-1) - np.diagonal(Sr, axis1=-2, axis2=-1))
    off = up_array(np.abs(Sm) + Sr)
    idx = np.arange(q)
    off[..., idx, idx] = 0.0
    rows = _sum_up(off, -1)
    return (down_array(diag_lo - rows) > 0).all(axis=-1)


def _finite(Ym, Yr):
    """The finite flags of a stack and the stack with non-finite matrices zeroed."""
    finite = np.isfinite(Ym).all(axis=(-1, -2)) & np.isfinite(Yr).all(axis=(-1, -2))
    return (finite, np.where(finite[..., None, None], Ym, 0.0),
            np.where(finite[..., None, None], Yr, 0.0))


def spectral_norm_upper_batch(A, pad: float = 2.0**-40, radius: str = "holder") -> np.ndarray:
    """Upper bounds of ``||X||_2`` over the matrices X of each interval matrix of a stack
    ``A = (mid, rad)`` of shape (..., p, q).

    ``||X||_2 <= ||mid||_2 + ||rad||_2``.  For ``||mid||_2``: with ``mid = U S V'`` (float SVD)
    and ``s = S_max^2 (1 + pad)``, the matrix ``s V'V - (mid V)'(mid V)`` is enclosed in this
    arithmetic; if Gershgorin's test proves it positive definite then V is nonsingular and, by
    congruence, ``s I - mid' mid`` is positive definite, so ``||mid||_2 < sqrt(s)``.  Where the
    test fails the Frobenius norm is used (sound, looser).  ``||rad||_2`` (rad >= 0) is at most
    ``sqrt(||rad||_1 ||rad||_inf)`` (:func:`_radius_norm_upper`), or with ``radius="proved"``
    the smaller of that and rad's own norm proved the same way as mid's (one more SVD, for
    enclosures whose radius dominates); inf where an entry is not finite.
    """
    Ym, Yr = (np.asarray(a, dtype=float) for a in A)
    if Ym.shape[-2] < Ym.shape[-1]:
        Ym, Yr = np.swapaxes(Ym, -1, -2), np.swapaxes(Yr, -1, -2)
    finite, Ym, Yr = _finite(Ym, Yr)
    with np.errstate(all="ignore"):  # an overflow gives an infinite bound
        if radius == "proved":
            both = _exact_norm_upper(np.concatenate([Ym[None], Yr[None]]), pad)
            out = up_array(both[0] + np.minimum(both[1], _radius_norm_upper(Yr)))
        else:
            out = up_array(_exact_norm_upper(Ym, pad) + _radius_norm_upper(Yr))
    return np.where(finite & ~np.isnan(out), out, np.inf)


def _exact_norm_upper(Ym, pad):
    """Upper bounds of ``||Ym||_2`` of finite float matrices (p >= q) by the congruence of
    :func:`spectral_norm_upper_batch`, the Frobenius norm where it fails."""
    _, S, Vt = np.linalg.svd(Ym)
    V = np.ascontiguousarray(np.swapaxes(Vt, -1, -2))  # (matmul is slow on strided stacks)
    s = np.maximum(S[..., 0] ** 2 * (1 + pad), 2.0**-1000)
    W = matmul(exact(Ym), exact(V))
    G = matmul((np.swapaxes(W[0], -1, -2), np.swapaxes(W[1], -1, -2)), W)
    VV = matmul(exact(Vt), exact(V))
    proved = _gershgorin_pd(sub(scale(s, VV), G))
    two = up_array(np.sqrt(up_array(s)))
    frob = up_array(np.sqrt(_sum_up(_sum_up(up_array(Ym * Ym), -1), -1)))
    return np.where(proved, np.minimum(two, frob), frob)


def _radius_norm_upper(R) -> np.ndarray:
    """An upper bound of ``||R||_2`` for nonnegative R (..., p, q): ``sqrt(||R||_1 ||R||_inf)``
    (Hoelder), the maximum row sum where R is symmetric, rounded up; 0 for R = 0."""
    rows = _sum_up(R, -1).max(axis=-1, initial=0.0)
    cols = _sum_up(R, -2).max(axis=-1, initial=0.0)
    return np.where(rows == cols, rows, up_array(np.sqrt(up_array(rows * cols))))


def symmetric_part(A):
    """Enclosure ``(mid, rad)``, mid exactly symmetric, of the symmetric matrices of the stack
    ``A``: for X = X' with ``|X - mid| <= rad``, ``|X - (mid + mid')/2| <= (rad + rad')/2``,
    the rounding of the float ``(mid + mid')/2`` (at most ``u |.|``, or exact) added."""
    Am, Ar = (np.asarray(a, dtype=float) for a in A)
    Sm = (Am + np.swapaxes(Am, -1, -2)) * 0.5  # fl(a + b) = fl(b + a): exactly symmetric
    Sr = up_array(up_array((Ar + np.swapaxes(Ar, -1, -2)) * 0.5) + up_array(np.abs(Sm) * U))
    return Sm, Sr


def from_bounds(lo, hi):
    """``(mid, rad)`` enclosing the entrywise intervals [lo, hi] (the float midpoint, the
    larger distance to an end rounded up); NaN or inf where an end is not finite."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    with np.errstate(invalid="ignore", over="ignore"):
        mid = np.clip(0.5 * lo + 0.5 * hi, lo, hi)
        rad = up_array(np.maximum(hi - mid, mid - lo))
    return mid, rad


def _gershgorin_ends(M):
    """Gershgorin's enclosure [lo, hi] of the eigenvalues of exact symmetric float matrices."""
    n = M.shape[-1]
    off = np.abs(M)
    idx = np.arange(n)
    off[..., idx, idx] = 0.0
    rows = _sum_up(off, -1)
    d = np.diagonal(M, axis1=-2, axis2=-1)
    return down_array(d - rows).min(axis=-1), up_array(d + rows).max(axis=-1)


def _eig_ends_2x2(Sm):
    """The eigenvalues of exact symmetric 2 x 2 float matrices, (a + d)/2 -+ sqrt(((a - d)/2)^2
    + b^2), enclosed with every operation rounded outward."""
    a, b, d = Sm[:, 0, 0], Sm[:, 1, 0], Sm[:, 1, 1]
    c = a + d
    m_lo, m_hi = down_array(down_array(c) * 0.5), up_array(up_array(c) * 0.5)
    h = up_array(up_array(np.abs(a - d)) * 0.5)
    r = up_array(np.sqrt(up_array(up_array(h * h) + up_array(b * b))))
    return down_array(m_lo - r), up_array(m_hi + r)


def _cholesky_batch(B):
    """Float Cholesky factors R (upper, B ~ R'R) of a stack (N, n, n), vectorised over the
    stack; NaN or inf where the factorization breaks down (any R serves the proof below)."""
    N, n, _ = B.shape
    R = np.zeros_like(B)
    for j in range(n):
        rj = R[:, :j, j]
        rjj = np.sqrt(B[:, j, j] - np.einsum("nk,nk->n", rj, rj))
        R[:, j, j] = rjj
        if j + 1 < n:
            R[:, j, j + 1:] = ((B[:, j, j + 1:] - np.einsum("nk,nkm->nm", rj, R[:, :j, j + 1:]))
                               / rjj[:, None])
    return R


def _shift_lower(Sm, s):
    """Lower bounds of lambda_min(Sm) from the shifts s: for the exact symmetric float matrices
    Sm and floats s (N,), ``lambda_min(Sm) >= s - ||E||_2`` with ``E = (Sm - s I) - R'R`` for
    any R (x'(Sm - s I)x = |R x|^2 + x'E x >= -||E||_2 |x|^2), R the float Cholesky factor of
    fl(Sm - s I), E enclosed in this arithmetic and ``||E||_2`` (E symmetric) bounded by its
    largest absolute row sum.  NaN where the factor is not finite."""
    n = Sm.shape[-1]
    idx = np.arange(n)
    Bm = Sm.copy()
    Bm[:, idx, idx] -= s[:, None]
    Br = np.zeros_like(Bm)
    Br[:, idx, idx] = up_array(np.abs(Bm[:, idx, idx]) * U)  # the rounding of the shift
    R = _cholesky_batch(Bm)
    ok = np.isfinite(R).all(axis=(-1, -2))
    R = np.where(ok[:, None, None], R, 0.0)
    Cm, Cr = matmul(exact(np.ascontiguousarray(np.swapaxes(R, -1, -2))), exact(R))
    # |E| <= |fl(Bm - Cm)| (1 + u) + Br + Cr entrywise; the row sums of these nonnegative
    # terms are formed with at most n + 3 roundings
    T = np.abs(Bm - Cm) * (1 + 2 * U) + Br + Cr
    enorm = up_array(T.sum(axis=-1) * (1 + _gamma(n + 4))).max(axis=-1)
    return np.where(ok, down_array(s - enorm), np.nan)


def _eig_ends_cholesky(Sm, pads, ends):
    """The proofs of :func:`eig_bounds_batch` for exact symmetric float matrices (N, n, n):
    shifts below (above) the float extreme eigenvalues, :func:`_shift_lower` of Sm (of -Sm),
    Gershgorin's disks where they fail or are not asked for."""
    w = np.linalg.eigvalsh(Sm)
    size = np.maximum(np.abs(w).max(axis=-1, initial=0.0), 2.0**-1000)
    lo, hi = _gershgorin_ends(Sm)
    for end, sign, col in ((0, 1.0, 0), (1, -1.0, -1)):
        if not ends[end]:
            continue
        todo = np.ones(lo.shape, bool)
        for pad in pads:
            k = np.flatnonzero(todo)
            if not k.size:
                break
            b = _shift_lower(sign * Sm[k], sign * w[k, col] - pad * size[k])
            good = ~np.isnan(b)
            if end == 0:
                lo[k[good]] = np.maximum(lo[k[good]], b[good])
            else:
                hi[k[good]] = np.minimum(hi[k[good]], -b[good])
            todo[k[good]] = False
    return lo, hi


def eig_bounds_batch(A, pads=(2.0**-42, 2.0**-24), ends=(True, True), symmetric=False):
    """A lower bound of lambda_min and an upper bound of lambda_max over the symmetric
    matrices X of each interval matrix of a stack ``A = (mid, rad)`` (..., n, n).

    By Weyl, ``lambda(X)`` is within ``||X - mid_s||_2 <= ||rad_s||_2`` of ``lambda(mid_s)``
    (:func:`symmetric_part`, skipped with ``symmetric`` where mid and rad are already exactly
    symmetric; ``||.||_2`` is monotone on ``|.|``, :func:`_radius_norm_upper`).  For the exact
    float matrix ``mid_s``: n = 1, 2 in closed form rounded outward; otherwise with the float
    eigenvalues w (``eigvalsh``) and the shift ``s = w_min - pad max|w|``, any float factor R
    gives ``lambda_min(mid_s) >= s - ||(mid_s - s I) - R'R||_2`` (:func:`_shift_lower`; R is
    the float Cholesky factor, the residual enclosed in this arithmetic), and likewise for
    ``-mid_s`` at the top.  Each pad is tried in turn; where the factor breaks down for all,
    Gershgorin's disks of ``mid_s`` give the (sound, looser) bound.  ``ends``: which of the two
    bounds to prove (the other is then Gershgorin's).  ``(-inf, inf)`` where an entry is not
    finite.  The loss against the float eigenvalues is about ``2^-42 max |w|`` (a few ulps for
    n <= 2) plus ``||rad_s||_2``.
    """
    with np.errstate(all="ignore"):  # an overflow gives an infinite bound, NaN one unbounded
        Sm, Sr = ((np.asarray(a, dtype=float) for a in A) if symmetric else symmetric_part(A))
        finite, Sm, Sr = _finite(Sm, Sr)
        shape, n = Sm.shape[:-2], Sm.shape[-1]
        Sm = Sm.reshape((-1, n, n))
        if n == 1:
            lo = hi = Sm[:, 0, 0]
        elif n == 2:
            lo, hi = _eig_ends_2x2(Sm)
        else:
            lo, hi = _eig_ends_cholesky(Sm, pads, ends)
        r = _radius_norm_upper(Sr).reshape(-1)
        lo = down_array(lo - r).reshape(shape)
        hi = up_array(hi + r).reshape(shape)
    return (np.where(finite & ~np.isnan(lo), lo, -np.inf),
            np.where(finite & ~np.isnan(hi), hi, np.inf))


def lambda_min_lower_batch(A, symmetric: bool = False) -> np.ndarray:
    """Lower bounds of lambda_min over the symmetric matrices of each interval matrix of a
    stack (:func:`eig_bounds_batch`)."""
    return eig_bounds_batch(A, ends=(True, False), symmetric=symmetric)[0]


def lambda_max_upper_batch(A, symmetric: bool = False) -> np.ndarray:
    """Upper bounds of lambda_max over the symmetric matrices of each interval matrix of a
    stack (:func:`eig_bounds_batch`)."""
    return eig_bounds_batch(A, ends=(False, True), symmetric=symmetric)[1]


def sigma_min_lower_batch(A) -> np.ndarray:
    """Lower bounds of the smallest singular value over the matrices X of each interval matrix
    of a stack (..., p, q), p >= q: ``sigma_min(X)^2 = lambda_min(X'X)``, X'X enclosed by
    :func:`matmul`; 0 where nothing positive is proved."""
    Am, Ar = (np.asarray(a, dtype=float) for a in A)
    with np.errstate(all="ignore"):
        G = matmul((np.swapaxes(Am, -1, -2), np.swapaxes(Ar, -1, -2)), (Am, Ar))
    lo = lambda_min_lower_batch(G)
    with np.errstate(invalid="ignore"):
        return np.where(lo > 0, down_array(np.sqrt(np.where(lo > 0, lo, 0.0))), 0.0)
