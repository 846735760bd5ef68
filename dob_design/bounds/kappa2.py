"""kappa2 = max ||d/dt eta*|| over one period, Omega_l and the parameter box (Theorem 2).

Sampled by seeded vectorised sampling biased to the boundary V = l and the box vertices, then
multi-start IPOPT; certified by branch and bound over (t, e) with affine arithmetic (first-order
Taylor forms with rigorous remainders) of the structured objective below, evaluated by C code
generated from the CasADi instruction lists and compiled at run time (numpy fallback).
"""

from __future__ import annotations

import ctypes
import itertools
import time

import casadi as ca
import numpy as np

from ..errors import InputError, SolverError
from ..lyapunov import ErrorLyapunov
from ..quasi_steady_state import QuasiSteadyState
from ..signals import PERIOD_MARGIN
from .branch_and_bound import BranchAndBoundResult, grid_boxes, maximize
from .arrays import _batched, _mapped, _stack
from .constants import MARGIN, Bound
from .affine import _TA, _U8, AffineFunction, _ru, box_form_inputs
from .compiled import BUILD_LOG, _dp, _ptr, build_library, split_runs
from .interval import CentredForm, IntervalFunction
from .kappa2_kernel import _C_BOUND, _C_HBOUND

_ip = ctypes.POINTER(ctypes.c_int)

__all__ = ["kappa2_bound", "kappa2_sampled", "sub_domains", "branch_and_bound_parts",
           "PARTS"]

#: Sub-domains of every kappa2 branch and bound (the default of Settings.kappa2_parts), and
#: the least box budget of one (Settings.kappa2_part_boxes).
PARTS = 8
PART_BOXES = 125_000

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


def _unique_rows(keys: np.ndarray):
    """``np.unique(keys, axis=0, return_inverse=True)`` for an int64 array (M, k), the same
    rows in the same (lexicographic) order: the rows are packed into one int64 each, column 0
    most significant, when their ranges fit in 62 bits (the packing is then monotone in the
    lexicographic order), otherwise np.unique on the rows."""
    if keys.shape[0]:
        lo = keys.min(axis=0)
        span = keys.max(axis=0) - lo
        bits = [int(x).bit_length() for x in span]
        if sum(bits) <= 62:
            packed = np.zeros(keys.shape[0], dtype=np.int64)
            for j, b in enumerate(bits):
                if b:
                    packed = (packed << b) | (keys[:, j] - lo[j])
            _, first, inv = np.unique(packed, return_index=True, return_inverse=True)
            return keys[first], inv.ravel()
    uk, inv = np.unique(keys, axis=0, return_inverse=True)
    return uk, inv.ravel()


def _spectral_upper(A: np.ndarray) -> np.ndarray:
    """Upper bound of ||A||_2 for a stack (..., n, n): closed form for 2x2 (with a rounding
    allowance), Frobenius norm otherwise."""
    F2 = (A * A).sum(axis=(-2, -1))
    if A.shape[-1] == 2 and A.shape[-2] == 2:
        det = A[..., 0, 0] * A[..., 1, 1] - A[..., 0, 1] * A[..., 1, 0]
        disc = np.maximum(0.0, F2 * F2 - 4.0 * det * det) + 16 * 2.0**-53 * F2 * F2
        s2 = np.minimum(F2, 0.5 * (F2 + np.sqrt(disc)))
        return np.sqrt(s2 * (1 + 2.0**-46)) * (1 + 2.0**-46) + _TA
    return np.sqrt(F2 * (1 + 2.0**-46)) * (1 + 2.0**-46) + _TA


def _feasible_e(e: np.ndarray, P: np.ndarray, l: float):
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
    e, _ = _feasible_e(e, P, l)
    return t, e, eta * (1 - 1e-12), theta


class _Kappa2Problem:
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
      suffice; sup over the box of ||D_v|| from the affine forms of D_aug.  (Optionally, with
      ``use_h_aa``, also K <= affine-arithmetic bound of ||H|| over the parameter box; it is
      looser here, the remainder of M^-1 over the 15 % box is large.)
    * per box the tangent point w0 is taken from {clip(w(C)), whi, whi/4, whi/16, whi/64}
      (whi >= w on the box) and the smallest bound kept; boxes are first contracted to the
      ellipsoid e' P_e e <= l (:meth:`contract`), children never exceed their parent's bound.

    Remaining overestimation: ~2 % at a point (||D B|| <= ||D|| ||B||), growing ~ r^2 with the
    box radius r, mostly in t and in the second joint's position error (see calibrate_splits).

    The former centred-form bound (:meth:`upper_centred`) is kept as the fallback for
    instruction lists the affine evaluator does not translate.
    """

    def __init__(self, qss: QuasiSteadyState, lyap: ErrorLyapunov, l: float, period: float,
                 c_MM: float, use_c: bool = True, use_h_aa: bool = False,
                 use_local_h: bool = True):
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
        gaug = ca.Function("g_aug", [y], [ca.densify(ca.vertcat(g0, ca.vec(G1)))])
        z = ca.vertcat(y, qss.theta)
        Hf = ca.Function("H", [z], [ca.densify(qss.H)])
        D = ca.densify(ca.jacobian(qss.eta_star_closed, qss.e)[:, n:])
        D0 = ca.substitute(D, qss.theta, th_nom)
        DG = ca.jacobian(ca.vec(D), qss.theta)
        self.affine = self.affine and not ca.depends_on(DG, qss.theta)
        self._daug = ca.Function("D_aug", [y], [ca.densify(ca.vertcat(ca.vec(D0), ca.vec(DG)))])
        self._gaug = gaug
        # Level set V = e' P e + weight |eta~|^2 / 2: the eta~ radius is sqrt(w / weight), so the
        # bounds on ||H|| are scaled by 1 / sqrt(weight) (weight 1 for Theorem 2).
        self.weight = float(getattr(qss, "fast_weight", 1.0))
        self.radius_scale = 1.0 / np.sqrt(self.weight)
        self.c_MM = float(c_MM) * self.radius_scale
        self.c_T = float(c_MM)  # ||T^-1|| = ||M^-1 M_bar|| (unscaled)
        ee = ca.SX.sym("e", 2 * n)
        self.quad_enc = IntervalFunction(ca.Function("quad", [ee], [ca.bilin(self.P, ee, ee)]))
        self.g_exact = _batched(gaug, {})
        self.H_exact = _batched(Hf, {})
        self.f_exact = _batched(qss.function("eta_star_dot"), {})
        self.V = model.box_vertices().T - model.theta_nominal[:, None]  # offsets, (p, nv)
        self.absV = np.abs(self.V)
        self.theta_nominal = model.theta_nominal
        Pinv = np.linalg.inv(self.P)
        # the root box holds the ellipsoid e' P e <= l (|e_i| <= sqrt(l (P^-1)_ii), rounded out
        # with room for the error of the computed inverse) and one period of t, widened by the
        # stated margin of signals.PERIOD_MARGIN
        ebox = np.sqrt(l * np.diag(Pinv)) * (1 + 1e-9)
        self.lo = np.concatenate([[0.0], -ebox])
        self.hi = np.concatenate([[period * (1 + PERIOD_MARGIN)], ebox])
        self.f_sym = (qss.function("eta_star_dot"), qss)
        self.Pabs = np.abs(self.P)
        # affine-arithmetic machinery
        self.method = "affine"
        self.h_aa = None
        try:
            self.g_aa = AffineFunction(gaug, use_c=use_c)
            self.d_aa = AffineFunction(self._daug, use_c=use_c)
            if use_h_aa:
                hdep = [j for j in range(self.p) if ca.depends_on(qss.H, qss.theta[j])]
                self.h_dep = np.array(hdep, dtype=int)
                zh = ca.vertcat(y, *[qss.theta[j] for j in hdep]) if hdep else y
                self.h_aa = AffineFunction(ca.Function("H_box", [zh], [ca.densify(qss.H)]),
                                            use_c=use_c)
        except InputError:
            self.method = "centred"
        if self.method == "centred":
            self.g_enc = CentredForm(gaug)
            self.D_enc = CentredForm(self._daug)
        self._bound_fn = None
        if use_c and self.method == "affine" and self.g_aa.compiled and self.d_aa.compiled:
            lib = build_library(_C_BOUND, "k2_bound")
            if lib is not None and n <= 8 and 1 + 2 * n <= 12:
                fn = lib.k2_vertex_bound
                fn.restype = None
                fn.argtypes = ([ctypes.c_long] + [ctypes.c_int] * 4 + [_dp] * 5
                               + [ctypes.c_double] + [_dp] * 5
                               + [ctypes.c_int, _ip, _ip, _dp, _dp, _ip])
                self._bound_fn = fn
                self._vtree = _vertex_tree(self.V)
        self.numpy_only = False
        self.split_curvature = None
        self._hb = None
        self._h_cache = {}
        self.grid_cells = None     # starting grid of the branch and bound (set by kappa2_bound)
        self.h_levels_up = 1       # K_H of the ancestor one level up in every dimension
        self.h_vertex_cap = 432    # most vertex inequalities per box for K_H (sub-box grid)
        if use_c and self._bound_fn is not None and use_local_h:
            self._hb = self._setup_h_bound(qss, y, D)

    def _setup_h_bound(self, qss, y, D, cap=None):
        """The local bound of sup ||H|| (:meth:`_h_bound`), or None where it does not apply.

        H = D B with B = -M^-1 M_bar = -T^-1, T = M_bar^-1 M = I + sum_j th_j T_j(y) (M affine
        in theta, th the offsets from nominal) and D = D0(y) + sum_q th_q D_q(y).  Over a (t, e)
        box, with Dhat, That the centres of the affine forms (affine in th) and dD, dT uniform
        bounds of the rest: on each sub-box S of the M-parameters (centre T0 = That(th_S)),
        G = That' T0 + T0' That - T0' T0 <= That' That ((That - T0)'(That - T0) >= 0) is affine in
        th, so [[k I, Dhat], [Dhat', k G]] >= 0 at the vertices of S x (other parameters) holds on
        the whole sub-box: ||Dhat z|| <= k ||That z|| there for every z.
        With ||T^-1|| = ||M^-1 M_bar|| <= c_MM everywhere, ||H|| <= k (1 + dT c_MM) + dD c_MM.
        The vertex inequalities are checked in floating point with a Rump-type Cholesky test
        whose shift covers the rounding of forming them (kernel k2_hbound)."""
        model, n, p = qss.problem.model, self.n, self.p
        try:
            q = qss.problem.reference.derivatives[0] - qss.e[:n]
            Mx = ca.densify(model.M(q, qss.theta))
            if ca.depends_on(ca.jacobian(ca.vec(Mx), qss.theta), qss.theta):
                return None
            width = model.theta_box[:, 1] > model.theta_box[:, 0]
            mpar = [j for j in range(p) if width[j] and ca.depends_on(Mx, qss.theta[j])]
            dpar = [j for j in range(p) if width[j] and ca.depends_on(D, qss.theta[j])]
            # parameters of zero width: D and T are evaluated at their (nominal) value
            Mb = ca.substitute(Mx, qss.theta, ca.DM(model.theta_nominal))
            Mbi = ca.inv(Mb) if n <= 3 else ca.solve(Mb, ca.SX.eye(n))
            Tj = [ca.densify(ca.mtimes(Mbi, ca.reshape(ca.jacobian(ca.vec(Mx), qss.theta[j]), n, n)))
                  for j in mpar]
            if not mpar:
                return None
            taug = ca.Function("T_aug", [y], [ca.densify(ca.vertcat(*[ca.vec(T) for T in Tj]))])
            t_aa = AffineFunction(taug, use_c=True)
            if not t_aa.compiled:
                return None
            # H = D (-T^-1) proved on the expression graph (quasi_steady_state._h_factor)
            if not getattr(qss, "h_factor_proved", False):
                return None
        except (InputError, RuntimeError):
            return None
        lib = build_library(_C_HBOUND, "k2_hbound")
        if lib is None:
            return None
        fn = lib.k2_hbound
        fn.restype = None
        fn.argtypes = ([ctypes.c_long] + [ctypes.c_int] * 4 + [_dp, _dp, _ip]
                       + [ctypes.c_int] * 2 + [_dp] * 3 + [ctypes.c_double, _dp]
                       + [ctypes.c_int, _dp, _ip])
        # sub-box grid of the M-parameters; vertices of the other parameters D depends on
        others = [j for j in dpar if j not in mpar]
        if cap is None:
            cap = self.h_vertex_cap
        nv_o = 2 ** len(others)
        m = 1
        while m < 4 and (m + 1) ** len(mpar) * 2 ** len(mpar) * nv_o <= cap:
            m += 1
        vlo = self.theta_lo - model.theta_nominal
        vhi = self.theta_hi - model.theta_nominal
        edges = [np.linspace(vlo[j], vhi[j], m + 1) for j in mpar]
        edges = [np.concatenate([[vlo[j]], ed[1:-1], [vhi[j]]]) for j, ed in zip(mpar, edges)]
        SC, SV = [], []
        for cell in itertools.product(range(m), repeat=len(mpar)):
            c = np.zeros(p)
            for k, j in enumerate(mpar):
                c[j] = 0.5 * (edges[k][cell[k]] + edges[k][cell[k] + 1])
            SC.append(c)
            verts = []
            for corner in itertools.product((0, 1), repeat=len(mpar) + len(others)):
                v = np.zeros(p)
                for k, j in enumerate(mpar):
                    v[j] = edges[k][cell[k] + corner[k]]
                for k, j in enumerate(others):
                    v[j] = (vlo[j], vhi[j])[corner[len(mpar) + k]]
                verts.append(v)
            SV.append(verts)
        amax = np.maximum(np.abs(vlo), np.abs(vhi))
        amax = amax + amax * 2.0**-50
        # distinct vertices (shared by neighbouring sub-boxes): D and T are formed once each
        SVa = np.ascontiguousarray(SV, dtype=float)
        uid, UV = {}, []
        VI = np.empty(SVa.shape[0] * SVa.shape[1], dtype=np.int32)
        for i, row in enumerate(SVa.reshape(-1, p)):
            key = row.tobytes()
            if key not in uid:
                uid[key] = len(UV)
                UV.append(row)
            VI[i] = uid[key]
        return {"fn": fn, "t_aa": t_aa, "mpar": np.array(mpar, dtype=np.int32),
                "SC": np.ascontiguousarray(SC, dtype=float),
                "SV": SVa, "amax": amax, "m": m,
                "UV": np.ascontiguousarray(UV, dtype=float), "VI": VI}

    def _h_bound_cached(self, L, H, C, R, dforms):
        """:meth:`_h_bound` of each box's dyadic ancestor cell ``h_levels_up`` levels up in every
        dimension (cells of the starting grid ``self.grid_cells`` halved), cached by cell: the
        ancestor contains the box, so its bound holds there.  Each cached value is a function of
        its cell alone, so the result does not depend on the evaluation order.  Boxes that are not
        dyadic cells of the grid (or point boxes) get their own bound."""
        N = L.shape[1]
        if self.grid_cells is None or N == 0 or self.h_levels_up < 0:
            return self._h_bound(C, R, dforms)
        cw = (self.hi - self.lo) / self.grid_cells
        w = H - L
        own = ~(w > 0).all(axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            lev = np.rint(np.log2(cw[:, None] / np.where(w > 0, w, 1.0))).astype(np.int64)
        a = np.maximum(lev - self.h_levels_up, 0)
        aw = cw[:, None] / np.exp2(a)
        idx = np.floor((0.5 * L + 0.5 * H - self.lo[:, None]) / aw).astype(np.int64)
        alo = self.lo[:, None] + idx * aw
        ahi = self.lo[:, None] + (idx + 1) * aw
        own |= ~((alo <= L) & (H <= ahi)).all(axis=0)
        KH = np.empty(N)
        if own.any():
            KH[own] = self._h_bound(C[:, own], R[:, own], dforms[own])
        sel = np.flatnonzero(~own)
        if sel.size:
            keys = np.concatenate([a[:, sel], idx[:, sel]]).T
            uk, inv = _unique_rows(keys)
            vals = np.empty(uk.shape[0])
            miss = []
            cache = self._h_cache
            for i, kb in enumerate(map(bytes, uk)):
                v = cache.get(kb)
                if v is None:
                    miss.append(i)
                else:
                    vals[i] = v
            if miss:
                miss = np.array(miss)
                first = np.zeros(uk.shape[0], dtype=np.int64)
                first[inv[::-1]] = sel[::-1]
                src = first[miss]
                Lm, Hm = alo[:, src], ahi[:, src]
                Lm, Hm, _ = self.contract(Lm, Hm)
                Cm, Rm = box_form_inputs(Lm, Hm)
                vm = self._h_bound(Cm, Rm, self.d_aa.raw(Cm, Rm))
                if len(cache) > 4_000_000:
                    cache.clear()
                for i, v in zip(miss, vm):
                    cache[bytes(uk[i])] = float(v)
                vals[miss] = vm
            KH[sel] = vals[inv]
        return KH

    def _h_bound(self, C, R, dforms):
        """K_H >= sup ||H|| over each (t, e) box and the parameter box (inf where not proved)."""
        hb = self._hb
        tforms = hb["t_aa"].raw(C, R)
        N, d = C.shape[1], C.shape[0]
        KH = np.empty(N)
        nS, nvS = hb["SV"].shape[:2]

        def run(a, b):
            hb["fn"](b - a, self.n, self.p, hb["mpar"].size, d, _ptr(dforms[a:b]),
                     _ptr(tforms[a:b]), hb["mpar"].ctypes.data_as(_ip), nS, nvS,
                     _ptr(hb["SC"]), _ptr(hb["SV"]), _ptr(hb["amax"]), self.c_T,
                     _ptr(KH[a:b]), hb["UV"].shape[0], _ptr(hb["UV"]),
                     hb["VI"].ctypes.data_as(_ip))

        split_runs(run, N)
        return np.where(np.isfinite(KH), KH, np.inf)

    # -- the bound ------------------------------------------------------------------------------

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
        # convex q: q(C + d) >= q(C) + grad q . d  (tangent plane)
        qlo_t = qc - gq.sum(axis=0) - 2.0**-44 * (mag + gq.sum(axis=0) + l) - _TA
        qlo = np.maximum(np.maximum(qlo_i.ravel(), qlo_t), 0.0)
        wc = 2 * (l - qc)
        wc = wc + 2.0**-44 * (l + mag) * 2 + _TA
        gw = np.zeros((1 + 2 * self.n, N))
        gw[1:] = -4 * Pe * er
        wc = wc + 2.0**-44 * np.abs(gw).sum(axis=0)
        whi = 2 * (l - qlo)
        whi = whi + np.abs(whi) * 2.0**-50
        whi = np.where(qlo <= l, np.maximum(whi, 0.0), -1.0)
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
            self._lam_sub = np.array([
                max(0.0, np.linalg.eigvalsh(np.delete(np.delete(P, i, 0), i, 1))[0]
                    * (1 - 1e-9) - 1e-12 * np.abs(P).max()) for i in range(m)])
        with np.errstate(invalid="ignore"):
            for _ in range(passes):
                for i in range(m):
                    lo, hi = L[1:], H[1:]
                    others = [k for k in range(m) if k != i]
                    Pi = P[i, others][:, None]
                    blo = np.where(Pi >= 0, Pi * lo[others], Pi * hi[others]).sum(axis=0)
                    bhi = np.where(Pi >= 0, Pi * hi[others], Pi * lo[others]).sum(axis=0)
                    mig = np.maximum(np.maximum(lo[others], -hi[others]), 0.0)
                    rlo = self._lam_sub[i] * (mig**2).sum(axis=0) * (1 - 1e-12)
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
                    xp = xp + slack
                    xm = xm - slack
                    L[1 + i] = np.where(good, np.maximum(L[1 + i], xm), L[1 + i])
                    H[1 + i] = np.where(good, np.minimum(H[1 + i], xp), H[1 + i])
                    bad = L[1 + i] > H[1 + i]
                    ok &= ~bad
                    H[1 + i] = np.where(bad, L[1 + i], H[1 + i])
        return L, H, ok

    def _K(self, C, R, numpy=False):
        """K >= sup ||H|| over the (t, e) boxes and the whole parameter box."""
        n, N = self.n, C.shape[1]
        dh = self.h_dep.size
        tc = (self.theta_lo + self.theta_hi)[self.h_dep] / 2
        tr = (self.theta_hi - self.theta_lo)[self.h_dep] / 2
        tr = tr + tr * _U8 + _TA
        Cz = np.concatenate([C, np.repeat(tc[:, None], N, axis=1)])
        Rz = np.concatenate([R, np.repeat(tr[:, None], N, axis=1)])
        c, lin, e = self.h_aa.forms(Cz, Rz, numpy=numpy)      # (n*n, N), (n*n, dz, N)
        dy = C.shape[0]
        spread = np.abs(lin[:, :dy]).sum(axis=1) + e
        lt = lin[:, dy:]                                        # (n*n, dh, N)
        corners = np.array(list(itertools.product((-1.0, 1.0), repeat=dh))).T  # (dh, nc)
        Mc = c[:, None, :] + np.einsum("kjN,jc->kcN", lt, corners)  # (n*n, nc, N)
        spread = spread + 2.0**-44 * (np.abs(c) + np.abs(lt).sum(axis=1))
        A = Mc.reshape(n, n, -1, N).transpose(3, 2, 1, 0)       # column-major -> (N, nc, n, n)
        s = _spectral_upper(A).max(axis=1)
        Ey = np.sqrt((spread**2).sum(axis=0) * (1 + 2.0**-46)) * (1 + 2.0**-46) + _TA
        K = (s + Ey) * (1 + 2.0**-46)
        return np.where(np.isfinite(K), K, np.inf)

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
            KH = (self._K(Cf, Rf, numpy=numpy) * self.radius_scale if self.h_aa is not None
                  else np.full(idx.size, np.inf))
            if self._bound_fn is not None and not numpy:
                dforms = self.d_aa.raw(Cf, Rf)
                if self._hb is not None:
                    KH = np.minimum(KH, self._h_bound_cached(L[:, idx], H[:, idx], Cf, Rf, dforms)
                                    * self.radius_scale)
                ubf, scf = self._vertex_bound_c(Cf, Rf, KH, wc[idx], gw[:, idx], whi[idx],
                                                dforms=dforms)
            else:
                ubf, scf = self._vertex_bound_numpy(Cf, Rf, KH, wc[idx], gw[:, idx], whi[idx])
            ub[idx] = ubf
            sc[:, idx] = scf
        ub = np.where(np.isnan(ub), np.inf, ub)
        ub = np.where(ub > 0, ub * (1 + MARGIN), ub)
        if scores and self.split_curvature is not None:
            sc = 0.5 * sc + 0.75 * self.split_curvature[:, None] * R**2
        return (ub, sc) if scores else ub

    def calibrate_local_h(self, centres: np.ndarray, frac: float = 1e-3, gain: float = 0.985):
        """Keep the local bound of ||H|| (:meth:`_h_bound`) only where it pays for its cost:
        the median ratio of the box bound with and without it, on boxes of relative half-width
        ``frac`` about seeded feasible centres, must be below ``gain``.  Either choice is sound;
        the decision depends on the problem and the seed only."""
        if self._hb is None:
            return None
        R = frac * (self.hi - self.lo)[:, None] * np.ones_like(centres)
        L, H = np.maximum(centres - R, self.lo[:, None]), np.minimum(centres + R, self.hi[:, None])
        with_h = self.upper(L, H)
        hb, self._hb = self._hb, None
        without = self.upper(L, H)
        ok = np.isfinite(with_h) & np.isfinite(without) & (without > 0)
        ratio = float(np.median(with_h[ok] / without[ok])) if ok.any() else 1.0
        self._hb = hb if ratio < gain else None
        self.local_h_ratio = ratio
        return ratio

    def calibrate_splits(self, centres: np.ndarray, frac: float = 0.01):
        """Per-dimension growth of the bound with the box radius (second-order part), measured
        at a few feasible centres (d, k): a_j with ub(r e_j) - ub(0) ~ alpha_j r + a_j r^2.
        Only steers the choice of the split dimension (no effect on soundness)."""
        d, k = centres.shape
        r0 = frac * (self.hi - self.lo)
        self.split_curvature = None
        pts = [centres]
        for fac in (1.0, 2.0):
            for j in range(d):
                R = np.zeros((d, k))
                R[j] = fac * r0[j]
                pts.append((centres - R, centres + R))
        u0 = self.upper(centres, centres)
        a = np.zeros(d)
        for j in range(d):
            R1 = np.zeros((d, k)); R1[j] = r0[j]
            u1 = self.upper(centres - R1, centres + R1)
            u2 = self.upper(centres - 2 * R1, centres + 2 * R1)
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

    def _at_vertices(self, c, lin, e, m0):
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
        n = self.n
        c, lin, e = self.g_aa.forms(C, R, numpy=True)     # (m, N), (m, d, N), (m, N)
        dc, dlin, de = self.d_aa.forms(C, R, numpy=True)
        N, d = C.shape[1], C.shape[0]
        ub = np.empty(N)
        sc = np.zeros((d, N))
        corners = np.array(list(itertools.product((-1.0, 1.0), repeat=d))).T  # (d, nc)
        SL = 2.0**-42
        for a in range(0, N, chunk):
            s = slice(a, min(N, a + chunk))
            cv, lv, ev, _ = self._at_vertices(c[:, s], lin[:, :, s], e[:, s], n)
            Ev = _ru(np.sqrt(_ru((ev**2).sum(axis=0))))                      # (nv, k)
            Dc, _, Dev, Dls = self._at_vertices(dc[:, s], dlin[:, :, s], de[:, s], n * n)
            A = Dc.reshape(n, n, Dc.shape[1], -1).transpose(3, 2, 1, 0)      # (k, nv, n, n)
            sp = _ru(np.sqrt(_ru(((Dls + Dev) ** 2).sum(axis=0))))           # (nv, k)
            Kv = _ru(self.c_MM * _ru(_spectral_upper(A).T + sp))            # (nv, k)
            Kv = np.minimum(Kv, KH[s][None, :])
            ubs = np.full(best_shape := (min(N, a + chunk) - a,), np.inf)
            scs = np.zeros((d, best_shape[0]))
            for fw in (None, 1.0, 0.25, 0.0625, 0.015625):
                if fw is None:
                    w0 = np.minimum(np.maximum(wc[s], whi[s] / 16.0), whi[s])
                else:
                    w0 = np.where(whi[s] > 0, whi[s] * fw, 0.0)
                sq = np.sqrt(w0)
                with np.errstate(divide="ignore", invalid="ignore"):
                    kap = np.where(w0 > 0, _ru(Kv / (2.0 * sq)), 0.0)            # (nv, k)
                cst = np.where(w0 > 0, _ru(Kv * sq * 0.5), 0.0)
                g = gw[:, s]
                lwabs = np.abs(g).sum(axis=0)
                wslack = kap * SL * (np.abs(wc[s]) + lwabs)
                u = cv[:, :, None] + np.einsum("ivjk,jc->ivck", lv, corners)    # (n, nv, nc, k)
                nrm = np.sqrt((u**2).sum(axis=0))                                # (nv, nc, k)
                lw = np.einsum("jk,jc->ck", g, corners)                          # (nc, k)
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
                sc[:, s] = scb.T
                out = _ru(best * (1.0 + 2.0**-40))
                out[np.isnan(out)] = np.inf
                better = out < ubs
                ubs = np.where(better, out, ubs)
                scs[:, better] = scb.T[:, better]
            ub[s] = ubs
            sc[:, s] = scs
        ub = np.where(whi >= 0, ub, -np.inf)
        sc[~np.isfinite(sc)] = 0.0
        return ub, sc

    def upper_centred(self, L, H):
        """The centred-form bound (fallback): ||g|| + c_MM || |D| || rho, decoupled."""
        n, p = self.n, self.p
        N = L.shape[1]
        (qlo, _), = self.quad_enc([L[1:]], [H[1:]])
        qlo = qlo.ravel()
        feasible = qlo <= self.l
        rho = np.sqrt(2 * np.maximum(0.0, self.l - qlo))
        glo, ghi = self.g_enc.box(L, H)
        mid, rad = (glo + ghi) / 2, (ghi - glo) / 2
        mid0, rad0 = mid[:n], rad[:n]
        midG = mid[n:].reshape(p, n, N).transpose(1, 0, 2)
        radG = rad[n:].reshape(p, n, N).transpose(1, 0, 2)
        m_v = mid0[:, None, :] + np.einsum("ipN,pv->ivN", midG, self.V)
        r_v = rad0[:, None, :] + np.einsum("ipN,pv->ivN", radG, np.abs(self.V))
        ub_g = (np.sqrt((m_v**2).sum(axis=0)) + np.sqrt((r_v**2).sum(axis=0))).max(axis=0)
        dlo, dhi = self.D_enc.box(L, H)
        dmid, drad = (dlo + dhi) / 2, (dhi - dlo) / 2
        nn = n * n
        DGm = dmid[nn:].reshape(p, nn, N)
        DGr = drad[nn:].reshape(p, nn, N)
        centre = dmid[:nn] + np.einsum("pkN,p->kN", DGm, self.theta_mid)
        spread = np.einsum("pkN,p->kN", np.abs(DGm), self.theta_rad) \
            + drad[:nn] + np.einsum("pkN,p->kN", DGr, np.abs(self.theta_mid) + self.theta_rad)
        Dabs = _stack(np.abs(centre) + spread, n, n)
        ok = np.isfinite(Dabs).all(axis=(1, 2)) & np.isfinite(ub_g)
        ub_h = np.full(N, np.inf)
        ub_h[ok] = np.linalg.norm(Dabs[ok], ord=2, axis=(1, 2)) * self.c_MM
        ub = (ub_g + ub_h * rho) * (1 + MARGIN)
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
        e, rho = _feasible_e(C[1:], self.P, self.l)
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
        Hm = _mapped(Hm, n, n)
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
        """Multi-start IPOPT: maximise ||d/dt eta*||^2 subject to V <= l and the boxes."""
        f, qss = self.f_sym
        n = self.n
        z = ca.vertcat(qss.t, qss.e, qss.eta_tilde, qss.theta)
        obj = ca.sumsqr(qss.eta_star_dot)
        cons = ca.bilin(self.P, qss.e, qss.e) + 0.5 * self.weight * ca.sumsqr(qss.eta_tilde)
        solver = ca.nlpsol("kappa2_polish", "ipopt", {"x": z, "f": -obj, "g": cons},
                           {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                            "ipopt.max_iter": 200, "ipopt.tol": 1e-10})
        big = 1e6
        lbx = np.concatenate([[0.0], -big * np.ones(3 * n), self.theta_lo])
        ubx = np.concatenate([[self.period], big * np.ones(3 * n), self.theta_hi])
        best, best_pt = -np.inf, None
        for x0 in starts.T:
            try:
                sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=-np.inf, ubg=self.l)
            except RuntimeError:
                continue
            x = np.clip(np.array(sol["x"]).ravel(), lbx, ubx)
            t, e, eta, th = x[:1], x[1:1 + 2 * n], x[1 + 2 * n:1 + 3 * n], x[1 + 3 * n:]
            V = e @ self.P @ e + 0.5 * self.weight * eta @ eta
            if V > self.l:  # pull back inside Omega_l so the value is attained at a feasible point
                s = np.sqrt(self.l / V) * (1 - 1e-12)
                e, eta = e * s, eta * s
            val = self.point_values(t, e[:, None], eta[:, None], th[:, None])[0]
            if val > best:
                best, best_pt = val, np.concatenate([t, e, eta, th])
        return best, best_pt

    def sensitivity(self, t, e, eta, theta) -> np.ndarray:
        """Typical |d f / d y| per branching variable y = (t, e), from sample points."""
        f, qss = self.f_sym
        y = ca.vertcat(qss.t, qss.e)
        J = ca.jacobian(qss.eta_star_dot, y)
        Jf = _batched(ca.Function("sens", [qss.t, qss.e, qss.eta_tilde, qss.theta], [J]), {})
        (Jv,) = Jf(t.reshape(1, -1), e, eta, theta)
        Jv = _mapped(Jv, self.n, 1 + 2 * self.n)
        return np.percentile(np.linalg.norm(Jv, axis=1), 90, axis=0) + 1e-12

    def worst_case(self, pt) -> dict:
        n = self.n
        return {"t": float(pt[0]), "e": pt[1:1 + 2 * n].tolist(),
                "eta_tilde": pt[1 + 2 * n:1 + 3 * n].tolist(), "theta": pt[1 + 3 * n:].tolist()}


def evaluator_note(compiled: bool) -> str:
    """Which evaluator bounded the boxes: the generated C, or the numpy implementation of the
    same arithmetic and why (a failed compilation is reported, never hidden)."""
    if compiled:
        return "generated C"
    failed = sorted({v for v in BUILD_LOG.values() if v not in ("compiled", "cached")})
    return "numpy" + (f" fallback: {'; '.join(failed)}" if failed else "")


def kappa2_bound(qss: QuasiSteadyState, lyap: ErrorLyapunov, l: float, period, c_MM: Bound,
                 rng, samples=100000, starts=8, rtol=0.03, max_boxes=4_000_000,
                 batch=8192, use_c=True, attain_fraction=0.25, _upper_hook=None,
                 parts=PARTS, engine=None, part_boxes=PART_BOXES) -> Bound:
    """kappa2 = max ||d/dt eta*|| over one period of t, Omega_l and the parameter box.

    ``c_MM`` is the certified bound of ||M^-1 M_bar|| (:func:`inertia_ratio_norm_bound`).
    ``use_c`` False forces the numpy implementation of the affine arithmetic (same bound).
    ``_upper_hook`` (testing only) wraps the box bound, e.g. to check that a broken bound is
    caught by the consistency checks (certified None with a reason).

    The branch and bound runs on ``parts`` sub-domains of the starting grid (slabs of t cells,
    :func:`sub_domains`; fewer when each would get less than ``part_boxes`` of the budget: a
    small budget is best spent by one best-first search), each pruned against the sampled maximum and stopped at the same gap
    (:func:`branch_and_bound_parts`).  With an ``engine``
    (:class:`~dob_design.engine.Engine`) each sub-domain is a task that rebuilds the bound from
    the problem (``qss`` must then be ``derive(problem)``, with its level-set weight
    ``fast_weight``; a rebuilt bound over another domain is refused); without one they run
    here on ``qss`` itself.  Either way the result depends on the inputs only.
    """
    start = time.perf_counter()
    if period is None:
        return Bound("kappa2", "max", np.nan, None, "none", {}, reason="the reference and the "
                     "disturbance share no period, so t cannot be reduced to a bounded interval")
    if c_MM.certified is None:
        return Bound("kappa2", "max", np.nan, None, "none", {},
                     reason="||M^-1 M_bar|| could not be certified")
    prob = _Kappa2Problem(qss, lyap, l, float(period), c_MM.certified, use_c=use_c)
    t, e, eta, theta = prob.samples(rng, samples)
    vals = prob.point_values(t, e, eta, theta)
    top = np.argsort(vals)[-starts:]
    starts_x = np.concatenate([t[None, top], e[:, top], eta[:, top], theta[:, top]])
    best_s, best_pt = float(vals[top[-1]]), starts_x[:, -1]
    t_sample = time.perf_counter() - start
    polished, polished_pt = prob.polish(starts_x)
    if polished > best_s:
        best_s, best_pt = polished, polished_pt
    t_polish = time.perf_counter() - start - t_sample
    if not prob.affine:
        return Bound("kappa2", "max", best_s, None, "sampling and IPOPT only",
                     prob.worst_case(best_pt), reason="d/dt eta* is not affine in theta for "
                     "this model; the structured bound does not apply",
                     time_s=time.perf_counter() - start)
    n = prob.n
    if prob.method == "affine":
        # split steering calibrated at random feasible points (the samples are seeded)
        prob.calibrate_local_h(np.concatenate([t[None, :256], e[:, :256]]))
        prob.calibrate_splits(np.concatenate([t[None, :256], e[:, :256]]))

        def upper(L, H):
            return prob.upper(L, H, scores=True)
        scale = None
    else:
        upper = prob.upper
        scale = prob.sensitivity(t[top], e[:, top], eta[:, top], theta[:, top])
    if _upper_hook is not None:
        upper = _upper_hook(upper)
    grid = initial_splits(prob)
    prob.grid_cells = np.array(grid, dtype=float)
    common = {"rtol": rtol, "batch": batch, "scale": scale, "attain_fraction": attain_fraction,
              "incumbent": (best_s, np.asarray(best_pt, dtype=float)), "grid": list(grid)}
    if engine is None:
        common["prob"], common["upper"] = prob, upper
    else:
        common.update(problem=engine.problem_bytes(qss.problem), P=np.asarray(prob.P), l=l,
                      fast_weight=prob.weight, domain=(prob.lo, prob.hi),
                      period=float(period), c_MM=float(c_MM.certified), use_c=use_c,
                      local_h=prob._hb is not None, hook=_upper_hook,
                      local_h_ratio=getattr(prob, "local_h_ratio", None),
                      split_curvature=prob.split_curvature)
    parts = max(1, min(int(parts), int(max_boxes) // max(1, int(part_boxes))))
    res, part_info = branch_and_bound_parts(common, prob.lo, prob.hi, grid, parts, max_boxes,
                                            engine, label=f"kappa2 l={l:.6g}")
    if res.best > best_s:
        best_s, best_pt = res.best, res.best_point
        polished, polished_pt = prob.polish(best_pt[:, None])  # refine the branch-and-bound point
        if polished > best_s:
            best_s, best_pt = polished, polished_pt
    details = {"boxes": res.boxes, "max_boxes": res.max_boxes, "converged": res.converged,
               "note": res.note(),
               "samples": samples, "ipopt_starts": starts, "sampling_s": t_sample,
               "polish_s": t_polish, "branch_and_bound_s": res.time_s,
               "boxes_per_s": res.boxes / max(res.time_s, 1e-9), "bound": prob.method,
               "compiled": prob.compiled, "evaluator": evaluator_note(prob.compiled),
               "local_H_bound": prob._hb is not None,
               "local_H_ratio": getattr(prob, "local_h_ratio", None),
               "sub_domains": part_info}
    # Consistency checks: the box bound must dominate every value actually attained.  (i) At
    # the best points found (their (t, e) as point boxes) and (ii) the branch-and-bound result
    # against the sampled maximum.  A failure means a bug, never a bound: report no certificate.
    pts = [best_pt] + [starts_x[:, k] for k in range(starts_x.shape[1])]
    Y = np.stack([q[:1 + 2 * n] for q in pts], axis=1)
    Vals = np.array([prob.point_values(q[:1], q[1:1 + 2 * n, None], q[1 + 2 * n:1 + 3 * n, None],
                                       q[1 + 3 * n:, None])[0] for q in pts])
    Yb = np.clip(Y, prob.lo[:, None], prob.hi[:, None])
    ubp = upper(Yb, Yb)
    ubp = ubp[0] if isinstance(ubp, tuple) else ubp
    reason = None
    if not np.all(ubp >= Vals * (1 - 1e-12)):
        k = int(np.argmin(ubp - Vals))
        reason = (f"consistency check failed: the box bound {ubp[k]:.6g} at a sampled point is "
                  f"below the value {Vals[k]:.6g} attained there (bug in the bound)")
    elif res.upper < best_s * (1 - 1e-12):
        reason = (f"consistency check failed: the branch-and-bound upper bound {res.upper:.6g} "
                  f"is below the sampled value {best_s:.6g} (bug in the bound)")
    method = ("branch and bound over (t, e): affine arithmetic (first-order Taylor forms with "
              "rigorous remainders, " + details["evaluator"] + ")"
              + " of ||g|| + K rho on the parameter-box vertices, tangent bound of rho = "
              "sqrt(2 (l - e' P_e e)), boxes contracted to e' P_e e <= l "
              "(d/dt eta* = g + H eta~, g affine in theta, K >= ||H||)"
              if prob.method == "affine" else
              "interval branch and bound over (t, e) (centred form, boxes outside "
              "e' P_e e <= l discarded), closed-form maximum over the eta~ disk and the "
              "parameter-box vertices (d/dt eta* = g + H eta~, g affine in theta)")
    method += "".join(f"; {p}" for p in getattr(qss, "proofs", ()))
    if reason is not None:
        return Bound("kappa2", "max", best_s, None, method, prob.worst_case(best_pt),
                     reason=reason, time_s=time.perf_counter() - start, details=details)
    certified = max(res.upper, best_s)
    partition = {"objective": "kappa2", "l": float(l), "weight": prob.weight,
                 "c_MM": float(c_MM.certified), "period": float(period), **res.partition}
    return Bound("kappa2", "max", best_s, certified, method, prob.worst_case(best_pt),
                 time_s=time.perf_counter() - start, details=details, partition=partition)


def initial_splits(prob: _Kappa2Problem, cells_per_second=1.0, total=10240):
    """Starting grid for kappa2 (the root box is far too wide for affine arithmetic to say
    anything): the period cut into one-second cells, each error axis into the most cells of
    4, 3, 2 that keep the grid within ``total`` cells, and the time cells then multiplied (up to
    4 times) while the grid stays within ``total``: [40, 4, 4, 4, 4] for the paper's arm,
    [80, 2, ..., 2] for a 3-link arm over a 20 s period (measured there: kappa2 certified 111
    in 30 s, against 542 from [20, 4, ..., 4])."""
    t_cells = max(1, int(np.ceil(prob.period * cells_per_second)))
    m = 2 * prob.n
    per_axis = next((k for k in (4, 3) if t_cells * k**m <= total), 2)
    t_cells *= int(np.clip(total // (t_cells * per_axis**m), 1, 4))
    return [t_cells] + [per_axis] * m


def kappa2_sampled(qss: QuasiSteadyState, lyap: ErrorLyapunov, l: float, period: float,
                   rng, samples: int) -> float:
    """The largest ||d/dt eta*|| at ``samples`` seeded feasible points of one period, the level
    set {e' P_e e + (w/2) ||eta~||^2 <= l} (w = ``qss.fast_weight``) and the parameter box: a
    value attained, not a bound (the cheap estimate the level-set weight is chosen on)."""
    model = qss.problem.model
    lo, hi = model.theta_box[:, 0], model.theta_box[:, 1]
    t, e, eta, theta = level_set_samples(rng, samples, float(period), lyap.P_e, l,
                                         float(qss.fast_weight), lo, hi)
    (f,) = _batched(qss.function("eta_star_dot"), {})(t.reshape(1, -1), e, eta, theta)
    return float(np.sqrt((f**2).sum(axis=0)).max())


def sub_domains(grid, parts: int) -> list[np.ndarray]:
    """The columns of the starting grid (:func:`~dob_design.bounds.branch_and_bound.grid_boxes`
    of ``grid``, t cells first) in ``parts`` slabs of consecutive t cells (fewer when the grid
    has fewer t cells): a fixed function of the grid and the count."""
    t_cells, per_t = int(grid[0]), int(np.prod(grid[1:], dtype=np.int64))
    k = max(1, min(int(parts), t_cells))
    cuts = [t_cells * i // k for i in range(k + 1)]
    return [np.arange(a * per_t, b * per_t) for a, b in zip(cuts[:-1], cuts[1:])]


def _part_problem(task) -> "_Kappa2Problem":
    """The bound of a task: its own ``prob`` or one rebuilt from the problem's bytes (cached
    per process), with the calibration the driver measured (so every process agrees)."""
    if "prob" in task:
        return task["prob"]
    from ..engine import problem_from_bytes, worker_cache
    from ..quasi_steady_state import derive
    import dataclasses
    import hashlib
    import types

    curv = task["split_curvature"]
    key = ("kappa2", hashlib.sha256(task["problem"]).hexdigest(), task["P"].tobytes(),
           task["l"], task["fast_weight"], task["period"], task["c_MM"], task["use_c"],
           task["local_h"],
           None if curv is None else np.asarray(curv).tobytes(), tuple(task["grid"]))

    def build():
        problem = problem_from_bytes(task["problem"])
        qss = derive(problem)
        if task["fast_weight"] != 1.0:
            qss = dataclasses.replace(qss, fast_weight=task["fast_weight"])
        prob = _Kappa2Problem(qss, types.SimpleNamespace(P_e=task["P"]), task["l"],
                              task["period"], task["c_MM"], use_c=task["use_c"])
        lo, hi = task["domain"]
        if not (np.array_equal(prob.lo, lo) and np.array_equal(prob.hi, hi)
                and prob.weight == task["fast_weight"]):
            raise SolverError("kappa2: the bound rebuilt from the problem does not match the "
                              "caller's (domain or level-set weight differ)")
        if not task["local_h"]:
            prob._hb = None
        prob.local_h_ratio = task["local_h_ratio"]
        prob.split_curvature = None if curv is None else np.asarray(curv, dtype=float)
        prob.grid_cells = np.array(task["grid"], dtype=float)
        return prob
    return worker_cache(key, build)


def _part_task(task) -> dict:
    """One sub-domain's branch and bound (a task: plain data in, plain data out)."""
    prob = _part_problem(task)
    upper = task.get("upper")
    if upper is None:
        upper = ((lambda L, H: prob.upper(L, H, scores=True)) if prob.method == "affine"
                 else prob.upper)
        if task.get("hook") is not None:
            upper = task["hook"](upper)
    res = maximize(upper, prob.attained, prob.lo, prob.hi, rtol=task["rtol"],
                   max_boxes=task["max_boxes"], batch=task["batch"],
                   split=np.ones(prob.lo.size, bool), boxes=(task["L"], task["H"]),
                   scale=task["scale"], attain_fraction=task["attain_fraction"],
                   incumbent=task["incumbent"], record=True)
    return {"upper": res.upper, "best": res.best, "best_point": res.best_point,
            "boxes": res.boxes, "iterations": res.iterations, "converged": res.converged,
            "time_s": res.time_s, "partition": res.partition}


def branch_and_bound_parts(common: dict, lo, hi, grid, parts: int, max_boxes: int,
                           engine=None, label: str = "kappa2"):
    """Certified maximum over the grid ``grid`` of ``[lo, hi]``, cut into :func:`sub_domains`.

    Every sub-domain starts from its cells of the grid, prunes against the incumbent (the
    sampled maximum, attained) and stops at the gap ``rtol`` relative to the best value it
    knows, or on its work budget.  Round 1 gives each sub-domain an equal share of
    ``max_boxes``; round 2 runs again, from the start, every sub-domain that spent its share
    without converging, with an equal share of the budget the first round left (when that is
    larger than the first share), so at most ``max_boxes`` boxes are evaluated.  The result is
    the max of the upper bounds and of the values attained; each share, stop and prune uses
    numbers known before the sub-domain starts, so the result does not depend on where or in
    which order the sub-domains run.  Returns a :class:`BranchAndBoundResult` and a JSON-ready
    list of the sub-domains (their upper bounds, boxes, rounds).
    """
    L0, H0 = grid_boxes(lo, hi, grid)
    cols = sub_domains(grid, parts)
    k = len(cols)

    def tasks(idx, budget):
        return [{**common, "L": L0[:, cols[i]], "H": H0[:, cols[i]], "max_boxes": budget}
                for i in idx]

    def run(idx, budget, rnd):
        ts = tasks(idx, budget)
        labels = [f"{label} sub-domain {i} round {rnd}" for i in idx]
        if engine is None:
            return [_part_task(t) for t in ts]
        return engine.map(_part_task, ts, group="kappa2 branch and bound", labels=labels)

    share = max(1, int(max_boxes) // k)
    results = run(range(k), share, 1)
    rounds = [1] * k
    spent = sum(r["boxes"] for r in results)
    redo = [i for i, r in enumerate(results) if not r["converged"]]
    if redo:
        extra = (int(max_boxes) - spent) // len(redo)
        if extra > share:
            again = run(redo, extra, 2)
            for i, r in zip(redo, again):
                spent += r["boxes"]
                results[i] = r
                rounds[i] = 2
    upper = max(r["upper"] for r in results)
    top = max(range(k), key=lambda i: results[i]["best"])
    best = results[top]["best"]
    gap = (upper - best) / abs(best) if best != 0 else (np.inf if upper > best else 0.0)
    converged = all(r["converged"] for r in results)
    res = BranchAndBoundResult(upper=upper, best=best, best_point=results[top]["best_point"],
                               gap=gap, boxes=int(spent),
                               iterations=sum(r["iterations"] for r in results),
                               converged=converged,
                               time_s=sum(r["time_s"] for r in results),
                               max_boxes=int(max_boxes))
    info = [{"t_cells": [int(cols[i][0] // max(1, H0.shape[1] // int(grid[0]))),
                         int(cols[i][-1] // max(1, H0.shape[1] // int(grid[0]))) + 1],
             "upper": r["upper"], "boxes": r["boxes"], "converged": r["converged"],
             "round": rnd} for i, (r, rnd) in enumerate(zip(results, rounds))]
    res.partition = {"lo": np.asarray(lo, dtype=float), "hi": np.asarray(hi, dtype=float),
                     "grid": [int(g) for g in grid],
                     "parts": [{"cols": [int(c[0]), int(c[-1]) + 1], **r["partition"]}
                               for c, r in zip(cols, results)]}
    return res, info
