"""The checker's own bound of ||d/dt eta*|| over a (t, e) box: kappa2, kappa2_w and K(rho).

Independent of the evaluator that produced the certificate (affine arithmetic in generated C,
:mod:`dob_design.bounds.kappa2` and :mod:`dob_design.bounds.affine`): a mean-value form
written here, on enclosures of the functions and their Jacobians by the numpy interval
arithmetic of :class:`~dob_design.bounds.interval.IntervalFunction` (which tune does not use
for these bounds), every step of the combination rounded outward
(:mod:`dob_design.rigorous.rounding`).

The objective over a box B of (t, e) of the level set {e' P_e e + (w/2) ||eta~||^2 <= l} is
sup ||g(y, theta) + H(y, theta) eta~|| over y in B, the eta~ disk of radius
rho(y) = sqrt(W(y)), W = 2 (l - e' P_e e) / w, and theta in the parameter box.  Checked here
exactly (symbolically): d/dt eta* is affine in eta~ (so it is g + H eta~ with g its value at
eta~ = 0 and H its Jacobian), g and D = d eta*/d e2 are affine in theta.  Used and checked at
seeded points only: H = D B with B = -M^-1 M_bar, so ||H eta~|| <= c_MM ||D|| ||eta~|| with
c_MM >= ||M^-1 M_bar|| (the certificate's norm_Minv_Mbar, itself re-checked).  Per parameter
vertex v (||g|| + c_MM ||D|| rho is convex in theta along the box, its maximum at a vertex):

    ||g_v|| + K_v rho <= sup_B (||g_v|| + kap W) + K_v sqrt(w0) / 2,   kap = K_v / (2 sqrt(w0))

(the tangent of the concave sqrt at any w0 > 0), K_v >= c_MM sup_B ||D_v||, and
sup_B (||g_v|| + kap W) <= its value at the centre + sum_i |d/dy_i|(B) r_i (mean value).
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from .bounds.interval import IntervalFunction
from .errors import SolverError
from .rigorous.rounding import down_array as dn, up_array as up

__all__ = ["Kappa2Checker"]


def _mul(al, ah, bl, bh):
    """Interval product, rounded outward."""
    p = np.stack(np.broadcast_arrays(al * bl, al * bh, ah * bl, ah * bh))
    with np.errstate(invalid="ignore"):
        lo, hi = np.nanmin(p, axis=0), np.nanmax(p, axis=0)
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
        model, n = qss.problem.model, qss.problem.model.n
        self.n, self.P, self.l, self.weight, self.c_MM = n, np.asarray(P, float), l, weight, c_MM
        y = ca.vertcat(qss.t, qss.e)
        self.d = 1 + 2 * n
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
        self.G = IntervalFunction(ca.Function("v_g", [y], [ga]))
        self.J = IntervalFunction(ca.Function("v_gy", [y], [ca.densify(ca.jacobian(ga, y))]))
        self.D = IntervalFunction(ca.Function("v_D", [y], [da]))
        self.p = model.n_theta
        # parameter-box vertices as offsets from the nominal values, enclosed outward
        V = model.box_vertices().T
        off = V - model.theta_nominal[:, None]
        self.vlo, self.vhi = dn(off), up(off)
        self.nv = V.shape[1]
        self.identity = self._check_identity(qss, seed)

    def _check_identity(self, qss, seed, points=8) -> dict:
        """H = D (-M^-1 M_bar) at seeded points of the domain, in ball arithmetic (the
        structure the bound uses; a check at points, not a proof)."""
        from .rigorous.ball_sx import BallFunction, ball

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
            scale = 1.0
            mag = max(float(abs(r).upper()) for r in res) / scale
            worst = max(worst, mag)
        return {"points": points, "max_residual": worst, "holds": worst <= 1e-8}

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

    def bound(self, L, H) -> np.ndarray:
        """Upper bounds of the objective over the boxes [L, H] (d, N); -inf for a box proved
        outside e' P e <= l (no eta~ there)."""
        L = np.asarray(L, float)
        H = np.asarray(H, float)
        N = L.shape[1]
        n, p, d = self.n, self.p, self.d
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
        (gl, gh), = self.G([L], [H])            # (n + n p, k)
        (cl, ch), = self.G([C], [C])
        (jl, jh), = self.J([L], [H])            # ((n + n p) d, k), column-major (rows first)
        (dl, dh), = self.D([L], [H])            # (n^2 + n^2 p, k)
        m0 = n
        jl = jl.reshape(d, n + n * p, k)        # [col i][row] : d/dy_i of each output
        jh = jh.reshape(d, n + n * p, k)
        # W and its gradient over the box and at the centre
        qcl, qch = self.quad(C, C)
        Wc_hi = up(2.0 * up(lw - qcl) / self.weight)
        Pe_l = np.zeros((2 * n, k))
        Pe_h = np.zeros((2 * n, k))
        for i in range(2 * n):
            for j in range(2 * n):
                a, b = _mul(self.P[i, j], self.P[i, j], L[1 + j], H[1 + j])
                Pe_l[i], Pe_h[i] = _add(Pe_l[i], Pe_h[i], a, b)
        s = -4.0 / self.weight
        gWl = np.zeros((d, k))
        gWh = np.zeros((d, k))
        gWl[1:], gWh[1:] = _mul(s, s, Pe_l, Pe_h)
        best = np.full(k, -np.inf)
        for v in range(self.nv):
            vl, vh = self.vlo[:, v][:, None], self.vhi[:, v][:, None]
            # g_v over the box and at the centre; its Jacobian over the box; D_v over the box
            gvl, gvh = gl[:m0].copy(), gh[:m0].copy()
            gcl, gch = cl[:m0].copy(), ch[:m0].copy()
            Jl, Jh = jl[:, :m0].copy(), jh[:, :m0].copy()
            Dvl, Dvh = dl[:n * n].copy(), dh[:n * n].copy()
            for j in range(p):
                if vl[j, 0] == 0 and vh[j, 0] == 0:
                    continue
                a = slice(m0 + j * n, m0 + (j + 1) * n)
                gvl, gvh = _add(gvl, gvh, *_mul(gl[a], gh[a], vl[j], vh[j]))
                gcl, gch = _add(gcl, gch, *_mul(cl[a], ch[a], vl[j], vh[j]))
                Jl, Jh = _add(Jl, Jh, *_mul(jl[:, a], jh[:, a], vl[j], vh[j]))
                b = slice(n * n + j * n * n, n * n + (j + 1) * n * n)
                Dvl, Dvh = _add(Dvl, Dvh, *_mul(dl[b], dh[b], vl[j], vh[j]))
            # ||g_v(c)|| from above; ||g_v|| over the box from below and above
            gc_hi = _sqrt_up(up((_mag(gcl, gch) ** 2).sum(axis=0) * (1 + 2.0**-50)))
            g_lo = _sqrt_dn(dn((_mig(gvl, gvh) ** 2).sum(axis=0) * (1 - 2.0**-50)))
            g_hi = _sqrt_up(up((_mag(gvl, gvh) ** 2).sum(axis=0) * (1 + 2.0**-50)))
            # d ||g_v|| / dy_i in (sum_k g_k J_ki) / ||g||, or |.| <= ||J_:i|| (Lipschitz)
            numl = np.zeros((d, k))
            numh = np.zeros((d, k))
            for kk in range(m0):
                a, b = _mul(gvl[kk], gvh[kk], Jl[:, kk], Jh[:, kk])
                numl, numh = _add(numl, numh, a, b)
            lip = _sqrt_up(up((_mag(Jl, Jh) ** 2).sum(axis=1) * (1 + 2.0**-50)))   # (d, k)
            pos = g_lo > 0
            with np.errstate(divide="ignore", invalid="ignore"):
                q1, q2 = numl / np.where(pos, g_lo, 1.0), numl / np.where(pos, g_hi, 1.0)
                q3, q4 = numh / np.where(pos, g_lo, 1.0), numh / np.where(pos, g_hi, 1.0)
            dfl = dn(np.minimum(np.minimum(q1, q2), np.minimum(q3, q4)))
            dfh = up(np.maximum(np.maximum(q1, q2), np.maximum(q3, q4)))
            dfl = np.where(pos, np.maximum(dfl, -lip), -lip)
            dfh = np.where(pos, np.minimum(dfh, lip), lip)
            # K_v >= c_MM sup ||D_v||_2 <= c_MM || |D_v| ||_2 (spectral norm of magnitudes)
            A = _mag(Dvl, Dvh).reshape(n, n, k).transpose(2, 1, 0)    # column-major blocks
            Kv = up(self.c_MM * up(np.linalg.norm(A, 2, axis=(1, 2)) * (1 + 1e-10)))
            # the decoupled bound ||g|| + K sqrt(W_hi), always valid
            cand = up(g_hi + up(Kv * _sqrt_up(Whi)))
            for choice in range(3):
                if choice == 0:
                    w0 = np.minimum(np.maximum(Wc_hi, Whi / 16), Whi)
                else:
                    w0 = Whi / (1.0, 1.0, 4.0)[choice]
                ok = w0 > 0
                sq = np.sqrt(np.where(ok, w0, 1.0))
                kap = up(Kv / dn(2.0 * dn(sq)))
                # centre value and the slope term of ||g_v|| + kap W
                centre = up(gc_hi + up(kap * Wc_hi))
                tl, th = _mul(kap, kap, gWl, gWh)
                sl, sh = _add(dfl, dfh, tl, th)
                slope = up((_mag(sl, sh) * R).sum(axis=0) * (1 + 2.0**-48))
                val = up(up(centre + slope) + up(Kv * up(0.5 * sq)))
                cand = np.where(ok, np.minimum(cand, val), cand)
            cand = np.where(np.isnan(cand), np.inf, cand)
            best = np.maximum(best, cand)
        out[idx] = best
        return out

    @classmethod
    def for_partition(cls, problem, P, meta: dict, seed: int = 0):
        """The checker of one stored kappa2 partition (its level set, weight and c_MM)."""
        from .quasi_steady_state import derive

        qss = derive(problem)
        if meta["weight"] != 1.0:
            qss = dataclasses.replace(qss, fast_weight=meta["weight"])
        return cls(qss, P, meta["l"], meta["weight"], meta["c_MM"], seed)

