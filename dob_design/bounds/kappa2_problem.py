"""The box bound of kappa2 (:class:`Kappa2Problem`): max ||d/dt eta*|| over one period, a level
set of (e, eta~) and the parameter box, bounded per (t, e) box by affine arithmetic of the
structured objective (the search: :mod:`dob_design.bounds.kappa2`).
"""

from __future__ import annotations

import ctypes
import itertools

import casadi as ca
import numpy as np

from ..errors import InputError, SolverError
from ..lyapunov import ErrorLyapunov
from ..quasi_steady_state import QuasiSteadyState
from ..rigorous.affine import AffineFunction, box_form_inputs
from ..rigorous.compiled import DOUBLE_P as _dp
from ..rigorous.compiled import INT_P as _ip
from ..rigorous.compiled import as_double_p as _ptr
from ..rigorous.compiled import build_library, split_runs
from ..rigorous.interval import CentredForm, IntervalFunction
from ..problem import inverse_diagonal_upper
from ..rigorous import midrad
from ..rigorous.midrad import from_bounds
from ..rigorous.rounding import NONNEG_ABS as _TA
from ..rigorous.rounding import up_array as _up
from ..rigorous.rounding import up_nonneg
from ..signals import PERIOD_MARGIN
from .arrays import batched, map_stack, unvec
from .kappa2_kernel import C_BOUND, specialised
from .kappa2_local_h import LocalH
from .kappa2_polish import polish
from .kappa2_steps import inv_sqrt_up, mul_up, outer_roots
from .kappa2_wide import (WIDE_DIMS, keep_better, tangent_terms, vertex_parts,
                          wide_vertex_bound)

__all__ = ["Kappa2Problem", "level_set_samples", "feasible_e"]



def _ru(x):
    """:func:`~dob_design.rigorous.rounding.up_nonneg` with k = 30 (the kernels' ``ru``)."""
    return up_nonneg(x, 30)


def _vertex_tree(V: np.ndarray):
    """Prefix tree of the parameter vertices V (p, nv) for the vertex kernel: node 0 is the
    root (no parameter), a node of level q the distinct prefix V[0..q, v] (parents before
    children).  Returns parent index, level q, the value V[q, v] and |V[q, v]| of every node
    and the leaf node of every vertex (int32 / float arrays, contiguous)."""
    p, nv = V.shape
    par, lev, X = [0], [-1], [0.0]
    ids = {b"": 0}
    leaf = np.zeros(nv, dtype=np.int32)
    for q in range(p):
        for v in range(nv):
            key = np.ascontiguousarray(V[:q + 1, v]).tobytes()
            if key not in ids:
                ids[key] = len(par)
                par.append(ids[key[:-8]])
                lev.append(q)
                X.append(float(V[q, v]))
    for v in range(nv):
        leaf[v] = ids[np.ascontiguousarray(V[:, v]).tobytes()]
    X = np.array(X)
    return (np.array(par, dtype=np.int32), np.array(lev, dtype=np.int32), X,
            np.ascontiguousarray(np.abs(X)), leaf)



def feasible_e(e: np.ndarray, P: np.ndarray, l: float):
    """Scale points e (2n, N) into e' P e <= l; return them and rho = sqrt(2 (l - e' P e))."""
    quad = np.einsum("iN,ij,jN->N", e, P, e)
    s = np.where(quad > l, np.sqrt(l / np.maximum(quad, 1e-300)), 1.0) * (1 - 1e-12)
    e = e * s
    quad = quad * s**2
    return e, np.sqrt(np.maximum(0.0, 2 * (l - quad)))


def level_set_samples(rng, count: int, period: float, P: np.ndarray, l: float, weight: float,
                      theta_lo: np.ndarray, theta_hi: np.ndarray):
    """Seeded points (t, e, eta~, theta) of one period, the level set
    {e' P e + (weight/2) ||eta~||^2 <= l} and the parameter box, biased to the boundary and to
    the box vertices."""
    n2, p = P.shape[0], theta_lo.size
    t = rng.uniform(0, period, count) if period > 0 else np.zeros(count)
    Lc = np.linalg.cholesky(np.linalg.inv(P))
    u = rng.normal(size=(n2, count))
    u /= np.linalg.norm(u, axis=0)
    s = np.where(rng.random(count) < 0.3, 1.0, rng.random(count))  # share of l in e' P e
    e = Lc @ u * np.sqrt(s * l)
    w = rng.normal(size=(n2 // 2, count))
    w /= np.linalg.norm(w, axis=0)
    eta = w * np.sqrt(2 * np.maximum(0.0, (1 - s) * l) / weight)
    theta = theta_lo[:, None] + (theta_hi - theta_lo)[:, None] * rng.random((p, count))
    vert = rng.random(count) < 0.7
    corner = rng.random((p, count)) < 0.5
    theta[:, vert] = np.where(corner, theta_lo[:, None], theta_hi[:, None])[:, vert]
    e, _ = feasible_e(e, P, l)
    return t, e, eta * (1 - 1e-12), theta


class Kappa2Problem:
    """kappa2 = max ||d/dt eta*|| over t in one period, (e, eta~) in Omega_l, theta in the box.

    Structure used for the bound (exact, checked symbolically): d/dt eta* = g + H eta~ with
    g = g0(t, e) + G1(t, e) (theta - theta_nom) affine in theta.  On the eta~ disk of radius
    rho(e) = sqrt(w(e)), w = 2 (l - e' P_e e):

        ||g + H eta~|| <= max_v ||g_v(y)|| + K rho(e),   K >= sup ||H|| over the (t, e) box and
                                                          the whole parameter box,

    v the parameter-box vertices (||g|| is convex in theta).  Per (t, e) box [C - R, C + R],
    y = C + R eps:

    * affine arithmetic gives g_v(y) in c_v + L_v eps +- e_v (first-order Taylor form with a
      rigorous remainder, :class:`AffineFunction` over the instruction list of g_aug = (g0, G1));
    * rho = sqrt(w) <= sqrt(w0)/2 + w / (2 sqrt(w0)) for any w0 > 0 (tangent of the concave
      sqrt), and w(C + R eps) <= w(C) + grad w(C) . R eps (w is concave), so
      ``||g_v|| + K rho <= ||c_v + L_v eps|| + ||e_v|| + kap (w(C) + gw . eps) + K sqrt(w0)/2``,
      kap = K / (2 sqrt(w0)): a convex function of eps, maximised exactly at the corners of the
      eps box.  The tangent removes the decoupling of ||g|| (largest on V = l) and rho (largest
      inside); the bound is exact to first order where w(y) = w0;
    * K per vertex: ||H eta~|| = ||D (-M^-1 M_bar) eta~|| <= c_MM ||D(theta)|| rho with D affine
      in theta, so ||g(theta)|| + c_MM ||D(theta)|| rho is convex in theta and the vertices
      suffice; sup over the box of ||D_v|| from the affine forms of D_aug, and where it pays
      (:meth:`calibrate_local_h`) K <= K_H, the local bound of ||H|| of
      :class:`~dob_design.bounds.kappa2_local_h.LocalH` (``local_h``).
    * per box the tangent point w0 is taken from {clip(w(C)), whi, whi/4, whi/16, whi/64}
      (whi >= w on the box) and the smallest bound kept; boxes are first contracted to the
      ellipsoid e' P_e e <= l (:meth:`contract`), children never exceed their parent's bound.

    Remaining overestimation: ~2 % at a point (||D B|| <= ||D|| ||B||), growing ~ r^2 with the
    box radius r, mostly in t and in the second joint's position error (see calibrate_splits).

    The former centred-form bound (:meth:`upper_centred`) is kept as the fallback for
    instruction lists the affine evaluator does not translate.
    """

    def __init__(self, qss: QuasiSteadyState, lyap: ErrorLyapunov, l: float, period: float,
                 c_MM: float, use_c: bool = True, use_local_h: bool = True):
        model, n = qss.problem.model, qss.problem.model.n
        self.n, self.p, self.l, self.P, self.period = n, model.n_theta, l, lyap.P_e, period
        self.theta_lo, self.theta_hi = model.theta_box[:, 0], model.theta_box[:, 1]
        self.theta_mid = (self.theta_lo + self.theta_hi) / 2 - model.theta_nominal
        self.theta_rad = (self.theta_hi - self.theta_lo) / 2
        y = ca.vertcat(qss.t, qss.e)
        # Expand around the nominal parameters: g = g(theta_nom) + G1 (theta - theta_nom); the
        # large, cancelling parts of g(0) and G1 theta never meet in interval arithmetic.
        th_nom = ca.DM(model.theta_nominal)
        g0 = ca.substitute(qss.g, qss.theta, th_nom)
        G1 = ca.jacobian(qss.g, qss.theta)
        self.affine = not ca.depends_on(G1, qss.theta)
        # the affine forms run over CasADi's cse of each expression (shared subexpressions
        # once: on the paper's arm 602 operations for g against 776, its forms 28 % faster and
        # never wider on seeded boxes)
        gaug = ca.Function("g_aug", [y], [ca.cse(ca.densify(ca.vertcat(g0, ca.vec(G1))))])
        z = ca.vertcat(y, qss.theta)
        Hf = ca.Function("H", [z], [ca.densify(qss.H)])
        # the factor D of K = c_MM ||D||: d eta*/d e2, or the quasi-steady state's own (the
        # majorant problem of bounds/metric_kappa2.py)
        if not getattr(qss, "k_factor_proved", False):
            raise SolverError("kappa2: H = D (-M^-1 M_bar) is not proved on this loop's graph, "
                              "so K = c_MM ||D|| does not bound ||H||: no kappa2 bound")
        D = getattr(qss, "D", None)
        D = ca.densify(ca.jacobian(qss.eta_star_closed, qss.e)[:, n:] if D is None else D)
        D0 = ca.substitute(D, qss.theta, th_nom)
        DG = ca.jacobian(ca.vec(D), qss.theta)
        self.affine = self.affine and not ca.depends_on(DG, qss.theta)
        daug = ca.Function("D_aug", [y], [ca.cse(ca.densify(ca.vertcat(ca.vec(D0), ca.vec(DG))))])
        # Level set V = e' P e + weight |eta~|^2 / 2: the eta~ radius is sqrt(w / weight), so the
        # bounds on ||H|| are scaled by 1 / sqrt(weight) (weight 1 for Theorem 2).
        self.weight = float(getattr(qss, "fast_weight", 1.0))
        self.radius_scale = 1.0 / np.sqrt(self.weight)
        #: radius_scale and c_MM rounded up where their floats lie below the exact values
        #: (checked exactly; weight 1 keeps them as they are)
        self.radius_up = inv_sqrt_up(self.weight)
        self.c_MM = mul_up(float(c_MM), self.radius_up)
        self.c_T = float(c_MM)  # ||T^-1|| = ||M^-1 M_bar|| (unscaled)
        #: K <= c_MM D_cap on every box where the quasi-steady state carries a certified bound
        #: of ||D|| over the whole domain (the torque form's drift: bounds/torque_rate.py)
        cap = getattr(qss, "D_cap", None)
        self.K_cap = (mul_up(self.c_MM, float(cap)) if cap is not None and np.isfinite(cap)
                      else np.inf)
        ee = ca.SX.sym("e", 2 * n)
        self.quad_enc = IntervalFunction(ca.Function("quad", [ee], [ca.bilin(self.P, ee, ee)]))
        self.g_exact = batched(gaug, {})
        self.H_exact = batched(Hf, {})
        self.f_exact = batched(qss.function("eta_star_dot"), {})
        self.V = model.box_vertices().T - model.theta_nominal[:, None]  # offsets, (p, nv)
        self.absV = np.abs(self.V)
        self.theta_nominal = model.theta_nominal
        # the root box holds the ellipsoid e' P e <= l (|e_i| <= sqrt(l (P^-1)_ii), the
        # diagonal of P^-1 bounded above, every step rounded up) and one period of t, widened
        # by the stated margin of signals.PERIOD_MARGIN.  Any box holding the proved one will
        # do: the float estimate widened by 1e-9 is kept where it does (the starting grid of
        # earlier certificates, on which the branch and bound's path depends)
        ebox = np.maximum(_up(np.sqrt(_up(l * inverse_diagonal_upper(self.P)))),
                          np.sqrt(l * np.diag(np.linalg.inv(self.P))) * (1 + 1e-9))
        self.lo = np.concatenate([[0.0], -ebox])
        self.hi = np.concatenate([[period * (1 + PERIOD_MARGIN)], ebox])
        self.f_sym = (qss.function("eta_star_dot"), qss)
        self.Pabs = np.abs(self.P)
        # affine-arithmetic machinery
        self.method = "affine"
        try:
            self.g_aa = AffineFunction(gaug, use_c=use_c)
            self.d_aa = AffineFunction(daug, use_c=use_c)
        except InputError:
            self.method = "centred"
        if self.method == "centred":
            self.g_enc = CentredForm(gaug)
            self.D_enc = CentredForm(daug)
        self._bound_fn = None
        if use_c and self.method == "affine" and self.g_aa.compiled and self.d_aa.compiled:
            vtree = _vertex_tree(self.V)
            lib = (build_library(specialised(C_BOUND, n=n, p=self.p, d=1 + 2 * n,
                                             nv=self.V.shape[1], nnode=vtree[0].size),
                                 "k2_bound") if n <= 8 and 1 + 2 * n <= 12 else None)
            if lib is not None:
                fn = lib.k2_vertex_bound
                fn.restype = None
                fn.argtypes = ([ctypes.c_long] + [ctypes.c_int] * 4 + [_dp] * 5
                               + [ctypes.c_double] + [_dp] * 5
                               + [ctypes.c_int, _ip, _ip, _dp, _dp, _ip])
                self._bound_fn = fn
                self._vtree = vtree
        self.numpy_only = False
        #: the corner-free closed form of :mod:`~dob_design.bounds.kappa2_wide` instead of the
        #: 2^d corners of the eps box (the default from WIDE_DIMS branching dimensions)
        self.corner_free = 1 + 2 * n >= WIDE_DIMS
        self.split_curvature = None
        self.local_h_ratio = None
        self.grid_cells = None     # starting grid of the branch and bound (set by kappa2_bound)
        self.h_levels_up = 1       # K_H of the ancestor one level up in every dimension
        #: the local bound of ||H|| (None: not used)
        self.local_h = (LocalH.build(qss, y, D, self.c_T)
                        if use_c and self._bound_fn is not None and use_local_h else None)

    @property
    def compiled(self) -> bool:
        return self.method == "affine" and self._bound_fn is not None

    def _geometry(self, L, H, C, R):
        """qlo <= e' P e on the box, w(C), gw (w(C + R eps) <= w(C) + gw . eps), whi >= w."""
        l = self.l
        N = L.shape[1]
        (qlo_i, _), = self.quad_enc([L[1:]], [H[1:]])
        ec, er = C[1:], R[1:]
        Pe = self.P @ ec
        qc = np.einsum("iN,iN->N", ec, Pe)
        mag = np.einsum("iN,ij,jN->N", np.abs(ec), self.Pabs, np.abs(ec))
        gq = 2 * np.abs(Pe) * er  # |grad q| R
        # Rounding (u = 2^-53, m = 2n, Higham's bounds, any order of the sums): qc errs by
        # (2m + 2) u mag, and the float P C by m u (|P| |C|) per row, which enters grad q . R
        # and grad w . R as 2 and 4 (m + 1) u pmr, pmr = (|P| |C|) . R.  The allowances
        # 2^-44 (mag + gq + l) and 2^-43 (l + mag) leave (500 - 2m) u (l + mag) and
        # (1014 - 4m) u (l + mag) beyond their own terms; where pmr (with a factor 2 to spare)
        # needs more, 2^-44 2 pmr and 2^-44 4 pmr are added (m up to 250)
        m = ec.shape[0]
        pmr = (self.Pabs @ np.abs(ec) * er).sum(axis=0)
        room = l + mag
        qx = np.where(4 * (m + 2) * pmr <= (500 - 2 * m) * room, 0.0, 2 * pmr)
        wx = np.where(8 * (m + 2) * pmr <= (1014 - 4 * m) * room, 0.0, 4 * pmr)
        # convex q: q(C + d) >= q(C) + grad q . d  (tangent plane)
        qlo_t = qc - gq.sum(axis=0) - 2.0**-44 * (mag + gq.sum(axis=0) + l + qx) - _TA
        qlo = np.maximum(np.maximum(qlo_i.ravel(), qlo_t), 0.0)
        wc = 2 * (l - qc)
        wc = wc + 2.0**-44 * (l + mag) * 2 + _TA
        gw = np.zeros((1 + 2 * self.n, N))
        gw[1:] = -4 * Pe * er
        wc = wc + 2.0**-44 * (np.abs(gw).sum(axis=0) + wx)
        whi = 2 * (l - qlo)
        whi = whi + np.abs(whi) * 2.0**-50
        # an undefined qlo proves nothing: such a box stays (whi = inf)
        whi = np.where(qlo <= l, np.maximum(whi, 0.0), np.where(np.isnan(qlo), np.inf, -1.0))
        return wc, gw, whi

    def contract(self, L, H, passes=2):
        """Shrink (t, e) boxes to a box containing their part of e' P e <= l.

        Per error coordinate i, with b = sum_{k != i} P_ik e_k in [b_lo, b_hi] and the rest of the
        quadratic form >= r_lo = lambda_min(P_{-i,-i}) ||e_{-i}||^2_min, a feasible e_i satisfies
        P_ii x^2 + 2 x b + r_lo <= l for some b, so (when l >= r_lo) x lies between the outer
        roots (-b_hi - sqrt(b_hi^2 + P_ii (l - r_lo))) / P_ii and
        (-b_lo + sqrt(b_lo^2 + P_ii (l - r_lo))) / P_ii.
        Returns the contracted boxes and a mask of boxes that may contain a feasible point.
        """
        L = L.copy()
        H = H.copy()
        P, l = self.P, self.l
        m = P.shape[0]
        ok = np.ones(L.shape[1], bool)
        if not hasattr(self, "_lam_sub"):
            # lambda_min(P_{-i,-i}) bounded below in midpoint-radius arithmetic; the former
            # float estimate lowered by 1e-9 is kept where it lies below the proved bound (the
            # contraction's former path; any lower bound is valid)
            minors = np.stack([np.delete(np.delete(P, i, 0), i, 1) for i in range(m)])
            est = np.linalg.eigvalsh(minors)[:, 0] * (1 - 1e-9) - 1e-12 * np.abs(P).max()
            proved = midrad.lambda_min_lower_batch(midrad.exact(minors))
            self._lam_sub = np.maximum(np.minimum(proved, est), 0.0)
        with np.errstate(invalid="ignore"):
            for _ in range(passes):
                for i in range(m):
                    lo, hi = L[1:], H[1:]
                    others = [k for k in range(m) if k != i]
                    Pi = P[i, others][:, None]
                    tlo = np.where(Pi >= 0, Pi * lo[others], Pi * hi[others])
                    thi = np.where(Pi >= 0, Pi * hi[others], Pi * lo[others])
                    blo = tlo.sum(axis=0)
                    bhi = thi.sum(axis=0)
                    mig = np.maximum(np.maximum(lo[others], -hi[others]), 0.0)
                    m2 = (mig**2).sum(axis=0)
                    rlo = self._lam_sub[i] * m2 * (1 - 1e-12)
                    cc = P[i, i] * (l - rlo)
                    # with l >= r_lo the two outer roots bracket 0 and bound every feasible x
                    # (x >= 0: x b_lo <= x b;  x <= 0: x b_hi <= x b); otherwise no contraction
                    good = cc >= 0
                    cc = np.maximum(cc, 0.0)
                    sp = np.sqrt(blo**2 + cc)
                    sm = np.sqrt(bhi**2 + cc)
                    xp = (-blo + sp) / P[i, i]
                    xm = (-bhi - sm) / P[i, i]
                    slack = 1e-12 * (np.abs(blo) + np.abs(bhi) + sp + sm + 1.0) / P[i, i]
                    # the roots proved by directed rounding; the former float roots widened by
                    # 1e-12 are kept where they lie outside (the contraction's former path)
                    pxm, pxp = outer_roots(tlo, thi, m2, self._lam_sub[i], P[i, i], l)
                    xp = np.maximum(xp + slack, pxp)
                    xm = np.minimum(xm - slack, pxm)
                    L[1 + i] = np.where(good, np.maximum(L[1 + i], xm), L[1 + i])
                    H[1 + i] = np.where(good, np.minimum(H[1 + i], xp), H[1 + i])
                    bad = L[1 + i] > H[1 + i]
                    ok &= ~bad
                    H[1 + i] = np.where(bad, L[1 + i], H[1 + i])
        return L, H, ok

    def upper(self, L, H, numpy=False, scores=False):
        """Sound upper bound of kappa2 over each (t, e) box (-inf if outside e' P e <= l)."""
        if self.method != "affine":
            ub = self.upper_centred(L, H)
            return (ub, None) if scores else ub
        L = np.asarray(L, dtype=float)
        H = np.asarray(H, dtype=float)
        N = L.shape[1]
        L, H, ok = self.contract(L, H)
        C, R = box_form_inputs(L, H)
        wc, gw, whi = self._geometry(L, H, C, R)
        feas = (whi >= 0) & ok
        ub = np.full(N, -np.inf)
        sc = np.zeros((L.shape[0], N))
        idx = np.flatnonzero(feas)
        if idx.size:
            Cf, Rf = C[:, idx], R[:, idx]
            numpy = numpy or self.numpy_only
            KH = np.full(idx.size, self.K_cap)
            if self.corner_free:
                ubf, scf = wide_vertex_bound(self, Cf, Rf, KH, wc[idx], gw[:, idx], whi[idx])
            elif self._bound_fn is not None and not numpy:
                dforms = self.d_aa.raw(Cf, Rf)
                if self.local_h is not None:
                    kh = self.local_h.cached(self, L[:, idx], H[:, idx], Cf, Rf, dforms)
                    # (exact for radius_up = 1, else rounded up: a product of two bounds)
                    kh = kh if self.radius_up == 1.0 else _up(kh * self.radius_up)
                    KH = np.minimum(KH, kh)
                ubf, scf = self._vertex_bound_c(Cf, Rf, KH, wc[idx], gw[:, idx], whi[idx],
                                                dforms=dforms)
            else:
                ubf, scf = self._vertex_bound_numpy(Cf, Rf, KH, wc[idx], gw[:, idx], whi[idx])
            ub[idx] = ubf
            sc[:, idx] = scf
        # both vertex bounds round every step outward (kappa2_kernel, _vertex_bound_numpy)
        ub = np.where(np.isnan(ub), np.inf, ub)
        if scores and self.split_curvature is not None:
            sc = 0.5 * sc + 0.75 * self.split_curvature[:, None] * R**2
        return (ub, sc) if scores else ub

    def calibrate_local_h(self, centres: np.ndarray, frac: float = 1e-3, gain: float = 0.985):
        """Keep the local bound of ||H|| (``local_h``) only where it pays for its cost:
        the median ratio of the box bound with and without it, on boxes of relative half-width
        ``frac`` about seeded feasible centres, must be below ``gain``.  Either choice is sound;
        the decision depends on the problem and the seed only."""
        if self.local_h is None:
            return None
        R = frac * (self.hi - self.lo)[:, None] * np.ones_like(centres)
        L, H = np.maximum(centres - R, self.lo[:, None]), np.minimum(centres + R, self.hi[:, None])
        with_h = self.upper(L, H)
        hb, self.local_h = self.local_h, None
        without = self.upper(L, H)
        ok = np.isfinite(with_h) & np.isfinite(without) & (without > 0)
        ratio = float(np.median(with_h[ok] / without[ok])) if ok.any() else 1.0
        self.local_h = hb if ratio < gain else None
        self.local_h_ratio = ratio
        return ratio

    def calibrate_splits(self, centres: np.ndarray, frac: float = 0.01):
        """Per-dimension growth of the bound with the box radius (second-order part), measured
        at a few feasible centres (d, k): a_j with ub(r e_j) - ub(0) ~ alpha_j r + a_j r^2.
        Only steers the choice of the split dimension (no effect on soundness)."""
        d, k = centres.shape
        r0 = frac * (self.hi - self.lo)
        self.split_curvature = None
        # the point boxes, then per dimension the boxes of radius r0_j and 2 r0_j, bounded in
        # one call (the bound of a box is a function of that box alone)
        Ls, Hs = [centres], [centres]
        for j in range(d):
            R1 = np.zeros((d, k)); R1[j] = r0[j]
            Ls += [centres - R1, centres - 2 * R1]
            Hs += [centres + R1, centres + 2 * R1]
        u = self.upper(np.concatenate(Ls, axis=1), np.concatenate(Hs, axis=1)).reshape(-1, k)
        u0 = u[0]
        a = np.zeros(d)
        for j in range(d):
            u1, u2 = u[1 + 2 * j], u[2 + 2 * j]
            ok = np.isfinite(u0) & np.isfinite(u1) & np.isfinite(u2)
            if ok.any():
                a[j] = max(0.0, float(np.median((u2[ok] - 2 * u1[ok] + u0[ok])
                                                / (2 * r0[j] ** 2))))
        self.split_curvature = a
        return a

    def _vertex_bound_c(self, C, R, KH, wc, gw, whi, dforms=None):
        forms = self.g_aa.raw(C, R)
        if dforms is None:
            dforms = self.d_aa.raw(C, R)
        N = C.shape[1]
        d = C.shape[0]
        V = np.ascontiguousarray(self.V)
        aV = np.ascontiguousarray(self.absV)
        KH = np.ascontiguousarray(KH, dtype=float)
        wc = np.ascontiguousarray(wc)
        gwT = np.ascontiguousarray(gw.T)
        whi = np.ascontiguousarray(whi)
        ub = np.empty(N)
        sc = np.empty((N, d))
        nv = V.shape[1]

        par, lev, X, AX, leaf = self._vtree

        def run(sl):
            a, b = sl
            self._bound_fn(b - a, self.n, self.p, d, nv, _ptr(forms[a:b]), _ptr(dforms[a:b]),
                           _ptr(V), _ptr(aV), _ptr(KH[a:b]), self.c_MM, _ptr(wc[a:b]),
                           _ptr(gwT[a:b]), _ptr(whi[a:b]), _ptr(ub[a:b]), _ptr(sc[a:b]),
                           par.size, par.ctypes.data_as(_ip), lev.ctypes.data_as(_ip),
                           _ptr(X), _ptr(AX), leaf.ctypes.data_as(_ip))

        split_runs(lambda a, b: run((a, b)), N)
        return ub, sc.T

    def at_vertices(self, c, lin, e, m0):
        """Affine forms of an affine-in-theta quantity (blocks of m0 rows: value at nominal,
        then one block per parameter) at every parameter vertex: c (m0, nv, k),
        lin (m0, nv, d, k), e (m0, nv, k) (rounding of the combination included in e)."""
        p, V, aV = self.p, self.V, self.absV
        c0, cG = c[:m0], c[m0:].reshape(p, m0, -1)
        l0, lG = lin[:m0], lin[m0:].reshape((p, m0) + lin.shape[1:])
        e0, eG = e[:m0], e[m0:].reshape(p, m0, -1)
        cv = c0[:, None] + np.einsum("pik,pv->ivk", cG, V)
        lv = l0[:, None] + np.einsum("pijk,pv->ivjk", lG, V)
        mag = (np.abs(c0)[:, None] + np.einsum("pik,pv->ivk", np.abs(cG), aV)
               + np.abs(l0).sum(axis=1)[:, None]
               + np.einsum("pik,pv->ivk", np.abs(lG).sum(axis=2), aV))
        lsum = np.abs(lv).sum(axis=2)
        ev = e0[:, None] + np.einsum("pik,pv->ivk", eG, aV)
        ev = _ru(ev + 2.0**-42 * (mag + np.abs(cv) + lsum))
        return cv, lv, ev, lsum

    def _vertex_bound_numpy(self, C, R, KH, wc, gw, whi, chunk=256):
        c, lin, e = self.g_aa.forms(C, R, numpy=True)     # (m, N), (m, d, N), (m, N)
        dc, dlin, de = self.d_aa.forms(C, R, numpy=True)
        N, d = C.shape[1], C.shape[0]
        ub = np.empty(N)
        sc = np.zeros((d, N))
        corners = np.array(list(itertools.product((-1.0, 1.0), repeat=d))).T  # (d, nc)
        SL = 2.0**-42
        for a in range(0, N, chunk):
            s = slice(a, min(N, a + chunk))
            cv, lv, Ev, Kv = vertex_parts(self, (c, lin, e), (dc, dlin, de), KH, s)
            ubs = np.full(best_shape := (min(N, a + chunk) - a,), np.inf)
            scs = np.zeros((d, best_shape[0]))
            # the corner norms and the tangent term's corner values do not depend on the
            # tangent point: once per chunk
            g = gw[:, s]
            lwabs = np.abs(g).sum(axis=0)
            u = cv[:, :, None] + np.einsum("ivjk,jc->ivck", lv, corners)        # (n, nv, nc, k)
            nrm = np.sqrt((u**2).sum(axis=0))                                    # (nv, nc, k)
            lw = np.einsum("jk,jc->ck", g, corners)                              # (nc, k)
            for kap, cst in tangent_terms(Kv, wc[s], whi[s]):
                wslack = kap * SL * (np.abs(wc[s]) + lwabs)
                vmax = (nrm + kap[:, None, :] * lw[None]).max(axis=1)            # (nv, k)
                tot = _ru(vmax) + Ev + kap * wc[s] + wslack + cst
                best = tot.max(axis=0)
                bv = tot.argmax(axis=0)
                cols = np.arange(best.size)
                lb = lv[:, bv, :, cols]                                          # (k, n, d)
                cb = cv[:, bv, cols].T                                           # (k, n)
                cn = np.sqrt((cb**2).sum(axis=1)) + 1e-300
                ss = (lb**2).sum(axis=1)                                         # (k, d)
                dg = np.einsum("kn,knd->kd", cb, lb) / cn[:, None]
                scb = np.abs(dg + kap[bv, cols][:, None] * g.T) + ss / cn[:, None]
                ubs = keep_better(best, scb, ubs, scs)
            ub[s] = ubs
            sc[:, s] = scs
        ub = np.where(whi >= 0, ub, -np.inf)
        sc[~np.isfinite(sc)] = 0.0
        return ub, sc

    def upper_centred(self, L, H):
        """The centred-form bound (fallback): ||g|| + c_MM || |D| || rho, decoupled, every
        float step rounded outward (the spectral norm of |D| in midpoint-radius arithmetic)."""
        n, p = self.n, self.p
        N = L.shape[1]
        (qlo, _), = self.quad_enc([L[1:]], [H[1:]])
        qlo = qlo.ravel()
        feasible = qlo <= self.l
        with np.errstate(all="ignore"):
            rho = _up(np.sqrt(_up(2 * _up(np.maximum(0.0, self.l - qlo)))))
            mid, rad = from_bounds(*self.g_enc.box(L, H))
            mid0, rad0 = mid[:n], rad[:n]
            midG = mid[n:].reshape(p, n, N).transpose(1, 0, 2)
            radG = rad[n:].reshape(p, n, N).transpose(1, 0, 2)
            aV = np.abs(self.V)
            m_v = mid0[:, None, :] + np.einsum("ipN,pv->ivN", midG, self.V)
            # the float error of m_v (p products and p additions) joins its radius
            flt = (np.abs(mid0)[:, None, :] + np.einsum("ipN,pv->ivN", np.abs(midG), aV)) \
                * ((2 * p + 2) * 2.0**-52)
            r_v = up_nonneg(rad0[:, None, :] + np.einsum("ipN,pv->ivN", radG, aV) + flt, 2 * p + 3)
            ub_g = _up(up_nonneg(np.sqrt(up_nonneg((m_v**2).sum(axis=0), n + 1)), 1)
                       + up_nonneg(np.sqrt(up_nonneg((r_v**2).sum(axis=0), n + 1)), 1)).max(axis=0)
            dmid, drad = from_bounds(*self.D_enc.box(L, H))
            nn = n * n
            DGm = dmid[nn:].reshape(p, nn, N)
            DGr = drad[nn:].reshape(p, nn, N)
            tm, tr = from_bounds(self.theta_lo - self.theta_nominal,
                                 self.theta_hi - self.theta_nominal)
            # the rounding of the subtractions of the nominal values (u |.| at each end)
            tr = _up(_up(tr * (1 + 2.0**-52)) + _up(np.abs(tm) * 2.0**-52))
            centre = dmid[:nn] + np.einsum("pkN,p->kN", DGm, tm)
            spread = np.einsum("pkN,p->kN", np.abs(DGm), tr) \
                + drad[:nn] + np.einsum("pkN,p->kN", DGr, np.abs(tm) + tr) \
                + (np.abs(dmid[:nn]) + np.einsum("pkN,p->kN", np.abs(DGm), np.abs(tm))) \
                * ((2 * p + 2) * 2.0**-52)
            Dabs = unvec(up_nonneg(np.abs(centre) + spread, 3 * p + 4), n, n)
            ok = np.isfinite(Dabs).all(axis=(1, 2)) & np.isfinite(ub_g)
            ub_h = np.full(N, np.inf)
            ub_h[ok] = _up(midrad.spectral_norm_upper_batch(midrad.exact(Dabs[ok])) * self.c_MM)
            ub = _up(ub_g + _up(ub_h * rho))
        ub[~ok] = np.inf
        ub[~feasible] = -np.inf
        return ub

    def point_values(self, t, e, eta, theta):
        """Exact ||d/dt eta*|| at points (arrays with N columns)."""
        (f,) = self.f_exact(t.reshape(1, -1), e, eta, theta)
        return np.sqrt((f**2).sum(axis=0))

    def attained(self, L, H):
        n, p = self.n, self.p
        C = (L + H) / 2
        t = C[:1]
        e, rho = feasible_e(C[1:], self.P, self.l)
        rho = rho * self.radius_scale
        y = np.concatenate([t, e])
        (ga,) = self.g_exact(y)
        N = y.shape[1]
        g_v = ga[:n, None, :] + np.einsum("ipN,pv->ivN", ga[n:].reshape(p, n, N)
                                          .transpose(1, 0, 2), self.V)
        best_v = np.argmax((g_v**2).sum(axis=0), axis=0)
        theta = self.V[:, best_v] + self.theta_nominal[:, None]
        cols = np.arange(N)
        g = g_v[:, best_v, cols]
        (Hm,) = self.H_exact(np.concatenate([y, theta]))
        Hm = map_stack(Hm, n, n)
        u = np.einsum("Nji,jN->iN", Hm, g)
        norm = np.sqrt((u**2).sum(axis=0))
        u = np.where(norm > 0, u / np.where(norm > 0, norm, 1.0), np.eye(n)[:, :1])
        eta = u * rho
        vals = self.point_values(t, e, eta, theta)
        return vals, np.concatenate([t, e, eta, theta])

    def samples(self, rng, count):
        """Seeded points of the domain: biased to the boundary V = l and to box vertices."""
        return level_set_samples(rng, count, self.period, self.P, self.l, self.weight,
                                 self.theta_lo, self.theta_hi)

    def polish(self, starts):
        """Multi-start IPOPT: maximise ||d/dt eta*||^2 subject to V <= l and the boxes
        (:func:`~dob_design.bounds.kappa2_polish.polish`)."""
        return polish(self, starts)

    def sensitivity(self, t, e, eta, theta) -> np.ndarray:
        """Typical |d f / d y| per branching variable y = (t, e), from sample points."""
        f, qss = self.f_sym
        y = ca.vertcat(qss.t, qss.e)
        J = ca.jacobian(qss.eta_star_dot, y)
        Jf = batched(ca.Function("sens", [qss.t, qss.e, qss.eta_tilde, qss.theta], [J]), {})
        (Jv,) = Jf(t.reshape(1, -1), e, eta, theta)
        Jv = map_stack(Jv, self.n, 1 + 2 * self.n)
        return np.percentile(np.linalg.norm(Jv, axis=1), 90, axis=0) + 1e-12

    def worst_case(self, pt) -> dict:
        n = self.n
        return {"t": float(pt[0]), "e": pt[1:1 + 2 * n].tolist(),
                "eta_tilde": pt[1 + 2 * n:1 + 3 * n].tolist(), "theta": pt[1 + 3 * n:].tolist()}


