"""The checker's own bound of ||d/dt eta*|| over a (t, e) box: kappa2, kappa2_w and K(rho).

Independent of the evaluator that produced the certificate (affine arithmetic in generated C,
:mod:`dob_design.bounds.kappa2` and :mod:`dob_design.bounds.affine`): the verifier's own
first-order Taylor forms (:mod:`dob_design.verify.taylor`), its local bound of ||H||
(:mod:`dob_design.verify.hbound`) and, where those do not apply, a mean-value form on the
numpy interval arithmetic of :class:`~dob_design.bounds.interval.IntervalFunction` (which tune
does not use for these bounds); every step rounded outward (:mod:`dob_design.rigorous.rounding`).

The objective over a box B of (t, e) of the level set {e' P_e e + (w/2) ||eta~||^2 <= l} is
sup ||g(y, theta) + H(y, theta) eta~|| over y in B, the eta~ disk of radius
rho(y) = sqrt(W(y)), W = 2 (l - e' P_e e) / w, and theta in the parameter box.  Checked here
exactly (symbolically): d/dt eta* is affine in eta~ (so it is g + H eta~ with g its value at
eta~ = 0 and H its Jacobian), g and D = d eta*/d e2 are affine in theta.  Every box is first
contracted to a box holding its part of the ellipsoid (:meth:`Kappa2Checker.contract`).  Per
parameter vertex v (||g|| is convex in theta, its maximum at a vertex) and K >= ||H||:

    ||g_v|| + K rho <= sup_B (||g_v|| + kap W) + K sqrt(w0) / 2,   kap = K / (2 sqrt(w0))

(the tangent of the concave sqrt at any w0 > 0).  The main path (:meth:`Kappa2Checker._taylor`)
takes K = K_H (the local bound over the box and the whole parameter box) and bounds
sup_B (||g_v|| + kap W) by the Taylor form of g_v and the tangent plane of the concave W: a
convex function of the box coordinates, maximised exactly at the corners.  Where the local
bound does not apply, K_v = c_MM sup_B ||D_v|| per vertex (H = D B, ||B|| = ||M^-1 M_bar|| <=
c_MM; ||g|| + c_MM ||D|| rho is convex in theta) in the same Taylor bound; where g has an
operation without a Taylor form, sup_B (||g_v|| + kap W) <= its value at the centre
+ sum_i |d/dy_i|(B) r_i (mean value on interval enclosures).
"""

from __future__ import annotations

import dataclasses
import itertools

import casadi as ca
import numpy as np

from ..bounds.interval import IntervalFunction
from ..errors import SolverError
from ..rigorous.rounding import down_array as dn, up_array as up, up_nonneg

__all__ = ["Kappa2Checker"]

#: per problem (by identity): what every checker of that problem shares
_SHARED: dict = {}


def _tangent_points(Wc_hi, Whi):
    """The points w0 at which the concave sqrt(W) is replaced by its tangent (any w0 > 0 gives
    an upper bound; the best of these is kept): W at the centre clipped to [Whi / 16, Whi], and
    Whi, Whi / 4."""
    yield np.minimum(np.maximum(Wc_hi, Whi / 16), Whi)
    yield Whi / 1.0
    yield Whi / 4.0


def _mul(al, ah, bl, bh):
    """Interval product, rounded outward (0 * inf, undefined, gives the whole line)."""
    with np.errstate(invalid="ignore"):
        p1, p2, p3, p4 = al * bl, al * bh, ah * bl, ah * bh
        lo = np.minimum(np.minimum(p1, p2), np.minimum(p3, p4))
        hi = np.maximum(np.maximum(p1, p2), np.maximum(p3, p4))
    bad = np.isnan(lo) | np.isnan(hi)
    if np.any(bad):
        lo = np.where(bad, -np.inf, lo)
        hi = np.where(bad, np.inf, hi)
    return dn(lo), up(hi)


def _add(al, ah, bl, bh):
    return dn(al + bl), up(ah + bh)


def _mag(lo, hi):
    return np.maximum(np.abs(lo), np.abs(hi))


def _mig(lo, hi):
    return np.where((lo > 0) | (hi < 0), np.minimum(np.abs(lo), np.abs(hi)), 0.0)


def _sqrt_up(x):
    return up(np.sqrt(up(np.maximum(x, 0.0))))


def _sqrt_dn(x):
    return np.maximum(dn(np.sqrt(np.maximum(dn(x), 0.0))), 0.0)


class Kappa2Checker:
    """The checker's bound of the kappa2 objective over boxes of (t, e) (module docstring).

    ``qss`` is ``derive(problem)``; ``l``, ``weight`` the level set; ``c_MM`` the bound of
    ||M^-1 M_bar|| the certificate used (re-checked separately).
    """

    kind = "max"

    def __init__(self, qss, P, l: float, weight: float, c_MM: float, seed: int = 0):
        self.n, self.P, self.l, self.weight, self.c_MM = (qss.problem.model.n,
                                                          np.asarray(P, float), l, weight, c_MM)
        self.d = 1 + 2 * self.n
        key = id(qss.problem)
        if key not in _SHARED or _SHARED[key][0] is not qss.problem:
            _SHARED[key] = (qss.problem, self._functions(qss, seed))
        self.__dict__.update(_SHARED[key][1])

    def _functions(self, qss, seed) -> dict:
        """What depends on the problem only (shared by every level set of it): the interval
        functions of g, its Jacobian and D, the parameter vertices, the identity check."""
        model, n = qss.problem.model, self.n
        y = ca.vertcat(qss.t, qss.e)
        th, eta = qss.theta, qss.eta_tilde
        f = qss.eta_star_dot
        Hs = ca.jacobian(f, eta)
        if ca.depends_on(Hs, eta):
            raise SolverError("verify: d/dt eta* is not affine in eta~")
        g = ca.substitute(f, eta, ca.DM.zeros(n))
        G1 = ca.jacobian(g, th)
        D = ca.densify(ca.jacobian(qss.eta_star_closed, qss.e)[:, n:])
        DG = ca.jacobian(ca.vec(D), th)
        if ca.depends_on(G1, th) or ca.depends_on(DG, th):
            raise SolverError("verify: g or D is not affine in theta")
        nom = ca.DM(model.theta_nominal)
        ga = ca.densify(ca.vertcat(ca.substitute(g, th, nom), ca.vec(ca.substitute(G1, th, nom))))
        da = ca.densify(ca.vertcat(ca.vec(ca.substitute(D, th, nom)),
                                   ca.vec(ca.substitute(DG, th, nom))))
        # parameter-box vertices as offsets from the nominal values, enclosed outward
        V = model.box_vertices().T
        off = V - model.theta_nominal[:, None]
        out = {"G": IntervalFunction(ca.Function("v_g", [y], [ga])),
               "J": IntervalFunction(ca.Function("v_gy", [y], [ca.densify(ca.jacobian(ga, y))])),
               "D": IntervalFunction(ca.Function("v_D", [y], [da])),
               "p": model.n_theta, "vlo": dn(off), "vhi": up(off), "nv": V.shape[1]}
        # per parameter: its distinct vertex offsets (intervals) and each vertex's choice
        out["sides"] = []
        for j in range(model.n_theta):
            vals = np.unique(np.stack([out["vlo"][j], out["vhi"][j]]), axis=1)
            side = np.array([int(np.flatnonzero((vals[0] == out["vlo"][j, v])
                                                & (vals[1] == out["vhi"][j, v]))[0])
                             for v in range(out["nv"])])
            out["sides"].append((None, None) if np.all(vals == 0) else (vals, side))
        from .taylor import TaylorFunction

        try:
            out["TG"] = TaylorFunction(ca.Function("t_g", [y], [ga]))
        except SolverError:
            out["TG"] = None       # an operation without a Taylor form: the mean-value form
        out["identity"] = self._check_identity(qss, seed)
        from .hbound import HBound

        try:
            out["hb"] = HBound(qss)
        except SolverError:
            out["hb"] = None       # the local bound does not apply: c_MM ||D_v|| alone
        return out

    def _check_identity(self, qss, seed, points=8) -> dict:
        """H = D (-M^-1 M_bar) at seeded points of the domain, in ball arithmetic (the
        structure the bound uses; a check at points, not a proof)."""
        from ..rigorous.ball_sx import BallFunction, ball

        model, n = qss.problem.model, self.n
        q = qss.problem.reference.derivatives[0] - qss.e[:n]
        Mx = ca.densify(model.M(q, qss.theta))
        Mb = ca.substitute(Mx, qss.theta, ca.DM(model.theta_nominal))
        D = ca.densify(ca.jacobian(qss.eta_star_closed, qss.e)[:, n:])
        # residual H M_bar^-1 ... written without an inverse: H (M_bar^-1 M) + D, times M_bar:
        # (H + D M^-1 M_bar) = 0  <=>  H M_bar^-1 M + D = 0  <=>  H + D M^-1 M_bar = 0
        Hs = ca.densify(qss.H)
        R = ca.mtimes(Hs, ca.solve(Mb, Mx)) + D
        fn = BallFunction(ca.Function("identity", [qss.t, qss.e, qss.theta], [ca.vec(R)]))
        rng = np.random.default_rng([seed, 7])
        box = model.theta_box
        worst = 0.0
        for _ in range(points):
            t = rng.uniform(0, 10.0)
            e = rng.uniform(-0.1, 0.1, 2 * n)
            th = rng.uniform(box[:, 0], box[:, 1])
            (res,) = fn([[ball(t)], [ball(x) for x in e], [ball(x) for x in th]])
            D0 = np.array(ca.Function("D", [qss.t, qss.e, qss.theta], [D])(t, e, th))
            scale = 1.0 + float(np.abs(D0).max())
            mag = max(float(abs(r).upper()) for r in res) / scale
            worst = max(worst, mag)
        return {"points": points, "max_residual": worst, "holds": worst <= 1e-9}

    def quad(self, L, H):
        """An interval of e' P e over boxes (natural extension, rounded outward)."""
        e_lo, e_hi = L[1:], H[1:]
        m = self.P.shape[0]
        qlo = np.zeros(L.shape[1])
        qhi = np.zeros(L.shape[1])
        for i in range(m):
            for j in range(m):
                c = self.P[i, j]
                if c == 0:
                    continue
                if i == j:
                    sl = np.where((e_lo[i] <= 0) & (e_hi[i] >= 0), 0.0,
                                  np.minimum(e_lo[i]**2, e_hi[i]**2))
                    sh = np.maximum(e_lo[i]**2, e_hi[i]**2)
                    pl, ph = dn(sl), up(sh)
                else:
                    pl, ph = _mul(e_lo[i], e_hi[i], e_lo[j], e_hi[j])
                tl, th = _mul(c, c, pl, ph)
                qlo, qhi = dn(qlo + tl), up(qhi + th)
        return qlo, qhi

    def contract(self, L, H, passes: int = 2):
        """Shrink boxes to a box holding their part of the ellipsoid e' P e <= l (the objective
        is a supremum over that part only).  Per error coordinate x = e_i, with
        b = sum_{k != i} P_ik e_k and the Schur complement S_i = P_{-i,-i} - p p' / P_ii >= 0:
        e' P e = P_ii (x + b / P_ii)^2 + e_{-i}' S_i e_{-i} >= P_ii (x + b / P_ii)^2 + s_i m^2,
        s_i <= lambda_min(S_i) (ball arithmetic), m^2 <= ||e_{-i}||^2 on the box, so
        |x + b / P_ii| <= sqrt((l - s_i m^2) / P_ii).  Returns (L, H, mask of boxes that may
        meet the ellipsoid)."""
        L = np.array(L, float)
        H = np.array(H, float)
        P, l = self.P, self.l
        m = P.shape[0]
        if getattr(self, "_schur", None) is None:
            from ..rigorous.balls import ball_matrix, eigenvalue_bounds

            sl = []
            for i in range(m):
                o = [k for k in range(m) if k != i]
                B = ball_matrix(P[np.ix_(o, o)]) - ball_matrix(P[o, i][:, None]) * \
                    ball_matrix(P[i, o][None, :]) / ball_matrix([[P[i, i]]])[0, 0]
                # -inf when not proved: the term is dropped (s_i = 0 is sound)
                sl.append(max(0.0, eigenvalue_bounds(B).min_lo))
            self._schur = np.array(sl)
        ok = np.ones(L.shape[1], bool)
        for _ in range(passes):
            for i in range(m):
                o = [k for k in range(m) if k != i]
                lo, hi = L[1:][o], H[1:][o]
                Pi = P[i, o][:, None]
                blo = dn((np.where(Pi >= 0, dn(Pi * lo), dn(Pi * hi))).sum(axis=0)
                         - 2.0**-50 * (np.abs(Pi) * np.maximum(-lo, hi)).sum(axis=0))
                bhi = up((np.where(Pi >= 0, up(Pi * hi), up(Pi * lo))).sum(axis=0)
                         + 2.0**-50 * (np.abs(Pi) * np.maximum(-lo, hi)).sum(axis=0))
                mig = _mig(lo, hi)
                m2 = dn(dn(mig * mig).sum(axis=0) * (1 - 2.0**-48))
                room = dn(l - up(self._schur[i] * m2))
                good = room >= 0
                rad = _sqrt_up(up(np.maximum(room, 0.0) / P[i, i]))
                xlo = dn(dn(-bhi / P[i, i]) - rad)
                xhi = up(up(-blo / P[i, i]) + rad)
                ok &= good
                L[1 + i] = np.where(good, np.maximum(L[1 + i], xlo), L[1 + i])
                H[1 + i] = np.where(good, np.minimum(H[1 + i], xhi), H[1 + i])
                bad = L[1 + i] > H[1 + i]
                ok &= ~bad
                H[1 + i] = np.where(bad, L[1 + i], H[1 + i])
        return L, H, ok

    def bound(self, L, H, target: float | None = None, chunk: int = 512) -> np.ndarray:
        """Upper bounds of the objective over the boxes [L, H] (d, N); -inf for a box proved
        outside e' P e <= l (no eta~ there).  The boxes are contracted first
        (:meth:`contract`).  Where the Taylor forms and the local K_H apply, that bound alone
        (:meth:`_taylor`); otherwise, with a ``target``, the cheap decoupled bound
        max_v ||g_v|| + K_v sqrt(W) is tried first and the mean-value form is computed only
        for the boxes it leaves above the target (either bound is sound)."""
        # chunks of 512 boxes keep the temporaries of the Taylor path, some (64, 2, 32, k), small
        # enough that the allocator does not map and unmap them on every call
        L, H, meets = self.contract(L, H)
        out = np.full(L.shape[1], -np.inf)
        keep = np.flatnonzero(meets)
        out[keep] = self._bound_chunks(L[:, keep], H[:, keep], target, chunk)
        return out

    def _bound_chunks(self, L, H, target, chunk):
        out = np.empty(L.shape[1])
        for s in range(0, L.shape[1], chunk):
            Ls, Hs = L[:, s:s + chunk], H[:, s:s + chunk]
            if target is None or (self.TG is not None and self.hb is not None):
                out[s:s + chunk] = self._bound(Ls, Hs)
                continue
            cheap = self._bound(Ls, Hs, cheap=True)
            redo = np.flatnonzero(cheap > target)
            if redo.size:
                cheap[redo] = np.minimum(cheap[redo], self._bound(Ls[:, redo], Hs[:, redo]))
            out[s:s + chunk] = cheap
        return out

    def _vertex_sum(self, base_l, base_h, blocks_l, blocks_h, m0):
        """Intervals of base + sum_j block_j v_j at every vertex v: arrays (nv, m0, ...)
        (blocks_l[j * m0:(j + 1) * m0] the block of parameter j; v_j the outward-rounded
        offset interval of the vertex)."""
        nv = self.nv
        acc_l = np.broadcast_to(base_l, (nv,) + base_l.shape).copy()
        acc_h = np.broadcast_to(base_h, (nv,) + base_h.shape).copy()
        for j, (vals, side) in enumerate(self.sides):
            if vals is None:
                continue
            bl, bh = blocks_l[j * m0:(j + 1) * m0], blocks_h[j * m0:(j + 1) * m0]
            prods = [_mul(bl, bh, vals[0, c], vals[1, c]) for c in range(vals.shape[1])]
            pl = np.stack([q[0] for q in prods])[side]
            ph = np.stack([q[1] for q in prods])[side]
            acc_l, acc_h = _add(acc_l, acc_h, pl, ph)
        return acc_l, acc_h

    def _bound(self, L, H, cheap: bool = False) -> np.ndarray:
        N = L.shape[1]
        n, d = self.n, self.d
        C = 0.5 * (L + H)
        C = np.minimum(np.maximum(C, L), H)
        R = up(np.maximum(H - C, C - L))
        qlo, _ = self.quad(L, H)
        lw = self.l
        Whi = up(2.0 * up(lw - qlo) / self.weight)
        out = np.full(N, -np.inf)
        feas = Whi >= 0
        if not feas.any():
            return out
        idx = np.flatnonzero(feas)
        L, H, C, R, Whi = L[:, idx], H[:, idx], C[:, idx], R[:, idx], Whi[idx]
        k = idx.size
        if self.TG is not None and self.hb is not None:
            # Taylor forms of g and the local K_H (the path that closes converged partitions)
            KH = self.hb.bound(L, H, self.c_MM)
            out[idx] = self._taylor(L, H, None, KH, Whi)
            return out
        (gl, gh), = self.G([L], [H])            # (n + n p, k)
        (dl, dh), = self.D([L], [H])            # (n^2 + n^2 p, k)
        gvl, gvh = self._vertex_sum(gl[:n], gh[:n], gl[n:], gh[n:], n)          # (nv, n, k)
        Dvl, Dvh = self._vertex_sum(dl[:n * n], dh[:n * n], dl[n * n:], dh[n * n:], n * n)
        g_hi = _sqrt_up(up((_mag(gvl, gvh) ** 2).sum(axis=1) * (1 + 2.0**-50)))  # (nv, k)
        # K_v >= c_MM sup ||D_v||_2, ||D||_2 <= || |D| ||_2 <= min(||.||_F, sqrt(||.||_1 ||.||_inf))
        A = _mag(Dvl, Dvh).reshape(self.nv, n, n, k)                              # [v, col, row]
        fro = _sqrt_up(up((A ** 2).sum(axis=(1, 2)) * (1 + 2.0**-50)))
        n1 = up(A.sum(axis=2).max(axis=1) * (1 + 2.0**-50))                      # max column sum
        ninf = up(A.sum(axis=1).max(axis=1) * (1 + 2.0**-50))                    # max row sum
        Kv = up(self.c_MM * np.minimum(fro, _sqrt_up(up(n1 * ninf))))            # (nv, k)
        # K_H >= sup ||H|| over the box and the whole parameter box (one for every vertex)
        KH = (self.hb.bound(L, H, self.c_MM) if self.hb is not None
              else np.full(k, np.inf))[None]
        # the decoupled bounds ||g|| + K sqrt(W_hi), always valid
        sW = _sqrt_up(Whi)[None]
        cand = up(g_hi + up(Kv * sW))
        cand_h = up(g_hi + up(KH * sW))
        if cheap:
            best = np.minimum(cand.max(axis=0), cand_h.max(axis=0))
            out[idx] = np.where(np.isnan(best), np.inf, best)
            return out
        if self.TG is not None:
            best = self._taylor(L, H, Kv, KH[0], Whi)
            best = np.minimum(best, np.minimum(cand.max(axis=0), cand_h.max(axis=0)))
            out[idx] = np.where(np.isnan(best), np.inf, best)
            return out
        (cl, ch), = self.G([C], [C])
        (jl, jh), = self.J([L], [H])            # ((n + n p) d, k), column-major
        m = n + n * self.p
        jl = jl.reshape(d, m, k).transpose(1, 0, 2)    # (output, d/dy_i, k)
        jh = jh.reshape(d, m, k).transpose(1, 0, 2)
        # W = 2 (l - e' P e) / w at the centre (from above) and its gradient over the box
        qcl, _ = self.quad(C, C)
        Wc_hi = up(2.0 * up(lw - qcl) / self.weight)
        Pe_l = np.zeros((2 * n, k))
        Pe_h = np.zeros((2 * n, k))
        for i in range(2 * n):
            for j in range(2 * n):
                a, b = _mul(self.P[i, j], self.P[i, j], L[1 + j], H[1 + j])
                Pe_l[i], Pe_h[i] = _add(Pe_l[i], Pe_h[i], a, b)
        sW = -4.0 / self.weight
        gWl = np.zeros((d, k))
        gWh = np.zeros((d, k))
        gWl[1:], gWh[1:] = _mul(sW, sW, Pe_l, Pe_h)
        # every quantity at every parameter vertex: leading axis nv
        gcl, gch = self._vertex_sum(cl[:n], ch[:n], cl[n:], ch[n:], n)
        Jl, Jh = self._vertex_sum(jl[:n], jh[:n], jl[n:], jh[n:], n)            # (nv, n, d, k)
        gc_hi = _sqrt_up(up((_mag(gcl, gch) ** 2).sum(axis=1) * (1 + 2.0**-50)))   # (nv, k)
        g_lo = _sqrt_dn(dn((_mig(gvl, gvh) ** 2).sum(axis=1) * (1 - 2.0**-50)))
        # d ||g_v|| / dy_i in (sum_k g_k J_ki) / ||g||, and |.| <= ||J_:i|| (Lipschitz)
        numl = np.zeros(Jl.shape[:1] + Jl.shape[2:])                              # (nv, d, k)
        numh = np.zeros_like(numl)
        for kk in range(n):
            a, b = _mul(gvl[:, kk, None], gvh[:, kk, None], Jl[:, kk], Jh[:, kk])
            numl, numh = _add(numl, numh, a, b)
        lip = _sqrt_up(up((_mag(Jl, Jh) ** 2).sum(axis=1) * (1 + 2.0**-50)))     # (nv, d, k)
        pos = (g_lo > 0)[:, None, :]
        glo_s = np.where(pos, g_lo[:, None, :], 1.0)
        ghi_s = np.where(pos, g_hi[:, None, :], 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            q = np.stack([numl / glo_s, numl / ghi_s, numh / glo_s, numh / ghi_s])
        dfl = np.where(pos, np.maximum(dn(q.min(axis=0)), -lip), -lip)
        dfh = np.where(pos, np.minimum(up(q.max(axis=0)), lip), lip)
        best = None
        for K, cnd in ((Kv, cand), (np.broadcast_to(KH, Kv.shape), cand_h)):
            for w0 in _tangent_points(Wc_hi, Whi):
                ok = w0 > 0
                sq = np.sqrt(np.where(ok, w0, 1.0))
                kap = up(K / dn(2.0 * dn(sq)))                                    # (nv, k)
                centre = up(gc_hi + up(kap * Wc_hi[None]))
                tl, th = _mul(kap[:, None], kap[:, None], gWl[None], gWh[None])
                sl, sh = _add(dfl, dfh, tl, th)
                slope = up((_mag(sl, sh) * R[None]).sum(axis=1) * (1 + 2.0**-48))
                val = up(up(centre + slope) + up(K * up(0.5 * sq)[None]))
                cnd = np.where(ok[None], np.minimum(cnd, val), cnd)
            top = np.where(np.isnan(cnd), np.inf, cnd).max(axis=0)
            best = top if best is None else np.minimum(best, top)
        out[idx] = best
        return out

    def _taylor(self, L, H, Kv, KH, Whi):
        """The bound from first-order Taylor forms of g (:mod:`dob_design.verify.taylor`):
        per parameter vertex v and tangent point w0,
        ``||g_v(y)|| + K rho <= ||c_v + A_v eps|| + ||e_v|| + kap (W_c + gW . eps) + K sqrt(w0)/2``
        (W concave: below its tangent plane at the centre), convex in eps, so its largest value
        is at a corner of the eps box; K either c_MM ||D_v|| (per vertex) or K_H (all)."""
        n, d, p = self.n, self.d, self.p
        k = L.shape[1]
        C = np.minimum(np.maximum(0.5 * L + 0.5 * H, L), H)
        R = up(np.maximum(H - C, C - L))
        (c, A, e), = self.TG(C, R)                      # (m, k), (d, m, k), (m, k)
        # the vertex offsets as mid +- rad (the float offsets of the real vertices)
        om = 0.5 * self.vlo + 0.5 * self.vhi            # (p, nv)
        orr = up(np.maximum(self.vhi - om, om - self.vlo))
        cv = np.broadcast_to(c[:n], (self.nv, n, k)).copy()
        Av = np.broadcast_to(A[:, :n], (self.nv, d, n, k)).copy()
        ev = np.broadcast_to(e[:n], (self.nv, n, k)).copy()
        scale = np.abs(c[:n]) + np.abs(A[:, :n]).sum(axis=0)
        scale = np.broadcast_to(scale, (self.nv, n, k)).copy()
        for j in range(p):
            cj, Aj, ej = c[n * (j + 1):n * (j + 2)], A[:, n * (j + 1):n * (j + 2)], \
                e[n * (j + 1):n * (j + 2)]
            o, r_ = om[j][:, None, None], orr[j][:, None, None]
            cv += o * cj[None]
            Av += o[:, None] * Aj[None]
            mj = np.abs(cj) + np.abs(Aj).sum(axis=0)
            ev += np.abs(o) * ej[None] + r_ * (mj + ej)[None]
            scale += np.abs(o) * mj[None]
        corners = np.array(list(itertools.product((-1.0, 1.0), repeat=d))).T   # (d, 2^d)
        # u = c_v + A_v eps at every corner; its rounding (d + 1 terms) into the remainder
        ev = up_nonneg(ev + (2 * p + d + 4) * 2.0**-52 * scale, 6 * p + d + 10)
        u = cv[:, :, None] + np.einsum("vdnk,dc->vnck", Av, corners)            # (nv, n, 2^d, k)
        nu = _sqrt_up(up_nonneg((u * u).sum(axis=1), n + 2))                    # (nv, 2^d, k)
        ne = _sqrt_up(up_nonneg((ev * ev).sum(axis=1), n + 2))                  # (nv, k)
        Nrm = up(nu + ne[:, None])
        # W <= W_c + gW . eps: gW = -(4 / w) (P c_e)_i R_i, in intervals
        qcl, _ = self.quad(C, C)
        Wc_hi = up(2.0 * up(self.l - qcl) / self.weight)
        gl = np.zeros((d, k))
        gh = np.zeros((d, k))
        for i in range(2 * n):
            al, ah = np.zeros(k), np.zeros(k)
            for j in range(2 * n):
                a, b = _mul(self.P[i, j], self.P[i, j], C[1 + j], C[1 + j])
                al, ah = _add(al, ah, a, b)
            sW = -4.0 / self.weight
            a, b = _mul(sW, sW, al, ah)
            gl[1 + i], gh[1 + i] = _mul(a, b, R[1 + i], R[1 + i])
        gm = 0.5 * gl + 0.5 * gh
        gr = up(np.maximum(gh - gm, gm - gl))
        s = corners.T @ gm                                                      # (2^d, k)
        s = up(s + up_nonneg((d + 1) * 2.0**-52 * np.abs(gm).sum(axis=0)
                             + gr.sum(axis=0), d + 4)[None])
        Wlin = up(Wc_hi[None] + s)                                              # (2^d, k)
        top_h = Nrm.max(axis=0)                                                 # (2^d, k)
        best = np.full(k, np.inf)
        for w0 in _tangent_points(Wc_hi, Whi):
            ok = w0 > 0
            sq = np.sqrt(np.where(ok, w0, 1.0))
            half = up(0.5 * sq)
            den = dn(2.0 * dn(sq))
            # K_H for every vertex: the largest of ||.|| first
            fin = ok & np.isfinite(KH)          # an infinite K_H (not proved) gives nothing
            kap = up(np.where(fin, KH, 0.0) / den)
            val = up(up(top_h + up(kap[None] * Wlin)) + up(np.where(fin, KH, 0.0) * half)[None])
            best = np.where(fin, np.minimum(best, val.max(axis=0)), best)
            if Kv is None:
                continue
            finv = np.isfinite(Kv).all(axis=0) & ok
            Kf = np.where(finv[None], Kv, 0.0)
            kapv = up(Kf / den[None])                                           # (nv, k)
            val = up(up(Nrm + up(kapv[:, None] * Wlin[None])) + up(Kf * half[None])[:, None])
            best = np.where(finv, np.minimum(best, val.max(axis=(0, 1))), best)
        return np.where(np.isnan(best), np.inf, best)

    @classmethod
    def for_partition(cls, qss, P, meta: dict, seed: int = 0):
        """The checker of one stored kappa2 partition (its level set, weight and c_MM);
        ``qss`` is ``derive(problem)`` of the certificate's re-derived problem."""
        if meta["weight"] != 1.0:
            qss = dataclasses.replace(qss, fast_weight=meta["weight"])
        return cls(qss, P, meta["l"], meta["weight"], meta["c_MM"], seed)

