"""The kappa2 box bound without the corners of the eps box, for many branching dimensions.

:class:`~dob_design.bounds.kappa2_problem.Kappa2Problem` bounds, per (t, e) box and parameter
vertex v, the convex function

    phi(eps) = ||c + L eps|| + a . eps,   eps in [-1, 1]^d,  (a = kap gw, the tangent term)

by its maximum over the 2^d corners of the box: exact, but 8,192 corners per box and vertex for
the 13 dimensions of a 6-joint arm (t and e in R^12), beyond the C kernel (``MAXD`` 12) and, in
numpy, gigabytes per batch.  Here phi is bounded in closed form instead, in O(n d) per box:

* (triangle) phi <= ||c|| + sum_j ||L_j|| + sum_j |a_j|;
* (AM-GM, any s > 0) ||x|| <= (||x||^2 + s^2) / (2 s) with x = c + L eps,
  ||x||^2 = ||c||^2 + 2 c' L eps + ||L eps||^2, so

      phi <= (||c||^2 + s^2 + Q + 2 sum_j |(L' c)_j + s a_j|) / (2 s),
      Q >= max_eps ||L eps||^2 = min((sum_j ||L_j||)^2, sum_i (sum_j |L_ij|)^2),

  tried at s = ||c|| (exact to first order in the box radius: the bound is ||c|| +
  |L' c / ||c|| + a|_1 + Q / (2 ||c||), the corners' maximum plus a term of second order) and
  at s = sqrt(||c||^2 + Q) (better when ||c|| is small against the box).

The smallest of the three is kept.  Every float operation is on nonnegative operands except
(L' c)_j + s a_j, whose absolute error is covered by 2^-44 (|c|' |L_j| + s |a_j|); the sums of
nonnegative terms are rounded up with :func:`~dob_design.rigorous.rounding.up_nonneg`.  The
loss against the corners is of second order in the box radius, so the branch and bound pays
for it with more boxes, not with a looser limit (docs/energy.md, the 13-dimensional search).
"""

from __future__ import annotations

import numpy as np

from ..rigorous.rounding import NONNEG_ABS, up_nonneg

__all__ = ["wide_vertex_bound", "convex_box_max", "spectral_upper", "vertex_parts",
           "tangent_terms", "keep_better", "WIDE_DIMS"]

#: Branching dimensions from which the closed form replaces the corners (2^d corners per box
#: and vertex: the C kernel stops at 12 dimensions).
WIDE_DIMS = 13

_SL = 2.0**-44


def _ru(x):
    return up_nonneg(x, 30)


def spectral_upper(A: np.ndarray) -> np.ndarray:
    """Upper bound of ||A||_2 for a stack (..., n, n): closed form for 2x2 (with a rounding
    allowance), Frobenius norm otherwise."""
    F2 = (A * A).sum(axis=(-2, -1))
    if A.shape[-1] == 2 and A.shape[-2] == 2:
        # the allowance 16 u F2^2 covers the rounding of F2^2 - 4 det^2 (about 15 u F^2 in
        # all, |det| <= F / 2); the closed form only for F2 in (2^-400, 2^400), where F2^2 and
        # the allowance neither underflow (an underflowed disc would give F2 / 2, not F2) nor
        # overflow
        det = A[..., 0, 0] * A[..., 1, 1] - A[..., 0, 1] * A[..., 1, 0]
        with np.errstate(over="ignore", invalid="ignore"):
            disc = np.maximum(0.0, F2 * F2 - 4.0 * det * det) + 16 * 2.0**-53 * F2 * F2
            s2 = np.where((F2 > 2.0**-400) & (F2 < 2.0**400),
                          np.minimum(F2, 0.5 * (F2 + np.sqrt(disc))), F2)
        F2 = s2
    # the absolute term under the root covers squares that underflowed (n^2 2^-1075 at most)
    return np.sqrt(F2 * (1 + 2.0**-46) + NONNEG_ABS) * (1 + 2.0**-46) + NONNEG_ABS


def convex_box_max(c: np.ndarray, L: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Upper bound of max over eps in [-1, 1]^d of ||c + L eps|| + a . eps (module docstring)
    for stacks: c (n, ...), L (n, d, ...), a (d, ...) broadcast against L[0]; returns (...)."""
    absL = np.abs(L)
    colnorm = _ru(np.sqrt(_ru((L * L).sum(axis=0))))                     # (d, ...)
    colsum = _ru(colnorm.sum(axis=0))
    rows = _ru(absL.sum(axis=1))                                         # (n, ...)
    Q = np.minimum(_ru(colsum * colsum), _ru((rows * rows).sum(axis=0)))
    a2 = _ru((c * c).sum(axis=0))
    alpha = _ru(np.sqrt(a2))
    absa = np.abs(a)
    tri = _ru(alpha + colsum + _ru(absa.sum(axis=0)))
    Lc = np.einsum("i...,ij...->j...", c, L)                              # (d, ...)
    Lc_err = np.einsum("i...,ij...->j...", np.abs(c), absL)
    best = tri
    for s in (np.sqrt(a2), np.sqrt(a2 + Q)):
        with np.errstate(divide="ignore", invalid="ignore"):
            lin = _ru(np.abs(Lc + s * a) + _SL * (Lc_err + s * absa)).sum(axis=0)
            b = _ru(_ru(a2 + s * s + Q + 2.0 * _ru(lin)) / (2.0 * s)) * (1.0 + 2.0**-50)
        best = np.where(s > 0, np.minimum(best, b), best)
    return best


def vertex_parts(prob, forms_g, forms_d, KH, s):
    """Per parameter vertex and box of the slice ``s``: the affine forms of g (cv (n, nv, k),
    lv (n, nv, d, k)), the bound Ev (nv, k) of their remainder's norm and K_v (nv, k) >= ||H||
    = c_MM ||D_v|| (the box's local ``KH`` where that is smaller)."""
    n = prob.n
    (c, lin, e), (dc, dlin, de) = forms_g, forms_d
    cv, lv, ev, _ = prob.at_vertices(c[:, s], lin[:, :, s], e[:, s], n)
    Ev = _ru(np.sqrt(_ru((ev**2).sum(axis=0))))                             # (nv, k)
    Dc, _, Dev, Dls = prob.at_vertices(dc[:, s], dlin[:, :, s], de[:, s], n * n)
    A = Dc.reshape(n, n, Dc.shape[1], -1).transpose(3, 2, 1, 0)             # (k, nv, n, n)
    sp = _ru(np.sqrt(_ru(((Dls + Dev) ** 2).sum(axis=0))))                  # (nv, k)
    Kv = _ru(prob.c_MM * _ru(spectral_upper(A).T + sp))                   # (nv, k)
    return cv, lv, Ev, np.minimum(Kv, KH[s][None, :])


def tangent_terms(Kv, wc, whi):
    """For each tangent point w0 tried, (kap, cst) with K_v sqrt(w) <= kap w + cst for every
    w >= 0 (sqrt(w) <= w / (2 sqrt(w0)) + sqrt(w0) / 2), rounded up; w0 = 0 gives kap = cst =
    0 (rho = 0 on the box)."""
    for fw in (None, 1.0, 0.25, 0.0625, 0.015625):
        if fw is None:
            w0 = np.minimum(np.maximum(wc, whi / 16.0), whi)
        else:
            w0 = np.where(whi > 0, whi * fw, 0.0)
        # a tangent point that underflowed to 0 while rho may be positive: whi instead
        w0 = np.where((w0 > 0) | ~(whi > 0), w0, whi)
        sq = np.sqrt(w0)
        with np.errstate(divide="ignore", invalid="ignore"):
            kap = np.where(w0 > 0, _ru(Kv / (2.0 * sq)), 0.0)                 # (nv, k)
        yield kap, np.where(w0 > 0, _ru(Kv * sq * 0.5), 0.0)


def keep_better(best, scb, ubs, scs):
    """The boxes' bound at one tangent point, rounded up (NaN: +inf), kept where it is below
    ``ubs`` (the best so far) together with its split scores ``scb`` (k, d), written into
    ``scs`` (d, k); returns the new best bounds."""
    out = _ru(best * (1.0 + 2.0**-40))
    out[np.isnan(out)] = np.inf
    better = out < ubs
    scs[:, better] = scb.T[:, better]
    return np.where(better, out, ubs)


def wide_vertex_bound(prob, C, R, KH, wc, gw, whi, chunk=512):
    """The vertex bound of :meth:`~dob_design.bounds.kappa2_problem.Kappa2Problem._vertex_bound_numpy` (same affine forms of g
    and D at the parameter vertices, same K_v, same tangent points w0 of rho = sqrt(w)) with
    the corner maximum replaced by :func:`convex_box_max`: (ub (N,), split scores (d, N)).
    The forms come from the generated C when it was built (else numpy)."""
    c, lin, e = prob.g_aa.forms(C, R)                      # (m, N), (m, d, N), (m, N)
    dc, dlin, de = prob.d_aa.forms(C, R)
    N, d = C.shape[1], C.shape[0]
    ub = np.empty(N)
    sc = np.zeros((d, N))
    for a0 in range(0, N, chunk):
        s = slice(a0, min(N, a0 + chunk))
        k = s.stop - s.start
        cv, lv, Ev, Kv = vertex_parts(prob, (c, lin, e), (dc, dlin, de), KH, s)
        g = gw[:, s]                                                        # (d, k)
        lwabs = np.abs(g).sum(axis=0)
        ubs = np.full(k, np.inf)
        scs = np.zeros((d, k))
        cn = np.sqrt((cv**2).sum(axis=0)) + 1e-300                          # (nv, k)
        dgs = np.einsum("ivk,ivjk->vjk", cv, lv) / cn[:, None, :]           # (nv, d, k)
        ss = (lv**2).sum(axis=0)                                            # (nv, d, k)
        lvT = lv.transpose(0, 2, 1, 3)                                      # (n, d, nv, k)
        for kap, cst in tangent_terms(Kv, wc[s], whi[s]):
            # an unbounded K_v (inf kap) gives nan through inf * 0: such a box's bound is inf
            with np.errstate(invalid="ignore"):
                wslack = kap * 2.0**-42 * (np.abs(wc[s]) + lwabs)
                vmax = convex_box_max(cv, lvT, kap[None] * g[:, None, :])    # (nv, k)
                tot = vmax + Ev + kap * wc[s] + wslack + cst
                best = tot.max(axis=0)
                bv = np.nan_to_num(tot, nan=np.inf).argmax(axis=0)
                cols = np.arange(k)
                scb = (np.abs(dgs[bv, :, cols] + kap[bv, cols][:, None] * g.T)
                       + ss[bv, :, cols] / cn[bv, cols][:, None])           # (k, d)
            ubs = keep_better(best, scb, ubs, scs)
        ub[s] = ubs
        sc[:, s] = scs
    ub = np.where(whi >= 0, ub, -np.inf)
    sc[~np.isfinite(sc)] = 0.0
    return ub, sc
