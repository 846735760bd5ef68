"""kappa2 = max ||d/dt eta*|| over one period, Omega_l and the parameter box (Theorem 2).

Sampled by seeded vectorised sampling biased to the boundary V = l and the box vertices, then
multi-start IPOPT; certified by interval branch and bound over (t, e) with the structure below.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from ..lyapunov import ErrorLyapunov
from ..quasi_steady_state import QuasiSteadyState
from .branch_and_bound import maximize
from .constants import MARGIN, Bound, _batched, _mapped, _stack
from .interval import CentredForm, IntervalFunction

__all__ = ["kappa2_bound"]


def _feasible_e(e: np.ndarray, P: np.ndarray, l: float):
    """Scale points e (2n, N) into e' P e <= l; return them and rho = sqrt(2 (l - e' P e))."""
    quad = np.einsum("iN,ij,jN->N", e, P, e)
    s = np.where(quad > l, np.sqrt(l / np.maximum(quad, 1e-300)), 1.0) * (1 - 1e-12)
    e = e * s
    quad = quad * s**2
    return e, np.sqrt(np.maximum(0.0, 2 * (l - quad)))


class _Kappa2Problem:
    """kappa2 = max ||d/dt eta*|| over t in one period, (e, eta~) in Omega_l, theta in the box.

    Structure used for the bound (exact, checked symbolically): d/dt eta* = g + H eta~ with
    g = g0(t, e) + G1(t, e) theta affine in theta and H = D (-M^-1 M_bar), D = d eta*/d e2
    affine in theta too. Over a (t, e) box and the eta~ disk of radius
    rho(e) = sqrt(2 (l - e' P_e e)):
    ``||g + H eta~|| <= max_v (||mid_g(v)|| + ||rad_g(v)||)
    + max_v (||mid_D(v)|| + ||rad_D(v)||) c_MM rho``, v the parameter-box vertices (each term is
    convex in theta) and c_MM a certified bound of ||M^-1 M_bar|| over (q, theta).
    """

    def __init__(self, qss: QuasiSteadyState, lyap: ErrorLyapunov, l: float, period: float,
                 c_MM: float):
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
        daug = ca.Function("D_aug", [y], [ca.densify(ca.vertcat(ca.vec(D0), ca.vec(DG)))])
        self.g_enc = CentredForm(gaug)
        self.D_enc = CentredForm(daug)
        self.c_MM = float(c_MM)
        ee = ca.SX.sym("e", 2 * n)
        self.quad_enc = IntervalFunction(ca.Function("quad", [ee], [ca.bilin(self.P, ee, ee)]))
        self.g_exact = _batched(gaug, {})
        self.H_exact = _batched(Hf, {})
        self.f_exact = _batched(qss.function("eta_star_dot"), {})
        self.V = model.box_vertices().T - model.theta_nominal[:, None]  # offsets, (p, nv)
        self.theta_nominal = model.theta_nominal
        Pinv = np.linalg.inv(self.P)
        ebox = np.sqrt(l * np.diag(Pinv))
        self.lo = np.concatenate([[0.0], -ebox])
        self.hi = np.concatenate([[period], ebox])
        self.f_sym = (qss.function("eta_star_dot"), qss)

    def upper(self, L, H):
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
        # entrywise max over the parameter box of |D| (affine in theta), then the spectral norm
        # of that nonnegative matrix bounds ||D|| for every theta (|A| <= B => ||A|| <= ||B||)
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
        n, p = self.n, self.p
        t = rng.uniform(0, self.period, count) if self.period > 0 else np.zeros(count)
        Lc = np.linalg.cholesky(np.linalg.inv(self.P))
        u = rng.normal(size=(2 * n, count))
        u /= np.linalg.norm(u, axis=0)
        s = np.where(rng.random(count) < 0.3, 1.0, rng.random(count))  # share of l in e' P e
        e = Lc @ u * np.sqrt(s * self.l)
        w = rng.normal(size=(n, count))
        w /= np.linalg.norm(w, axis=0)
        eta = w * np.sqrt(2 * np.maximum(0.0, (1 - s) * self.l))
        theta = self.theta_lo[:, None] + (self.theta_hi - self.theta_lo)[:, None] * rng.random(
            (p, count))
        vert = rng.random(count) < 0.7
        corner = rng.random((p, count)) < 0.5
        theta[:, vert] = np.where(corner, self.theta_lo[:, None], self.theta_hi[:, None])[:, vert]
        e, _ = _feasible_e(e, self.P, self.l)
        return t, e, eta * (1 - 1e-12), theta

    def polish(self, starts):
        """Multi-start IPOPT: maximise ||d/dt eta*||^2 subject to V <= l and the boxes."""
        f, qss = self.f_sym
        n = self.n
        z = ca.vertcat(qss.t, qss.e, qss.eta_tilde, qss.theta)
        obj = ca.sumsqr(qss.eta_star_dot)
        cons = ca.bilin(self.P, qss.e, qss.e) + 0.5 * ca.sumsqr(qss.eta_tilde)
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
            V = e @ self.P @ e + 0.5 * eta @ eta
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


def kappa2_bound(qss: QuasiSteadyState, lyap: ErrorLyapunov, l: float, period, c_MM: Bound,
                 rng, samples=100000, starts=8, rtol=0.05, time_budget=30.0,
                 batch=2048) -> Bound:
    """kappa2 = max ||d/dt eta*|| over one period of t, Omega_l and the parameter box.

    ``c_MM`` is the certified bound of ||M^-1 M_bar|| (:func:`inertia_ratio_norm_bound`).
    """
    start = time.perf_counter()
    if period is None:
        return Bound("kappa2", "max", np.nan, None, "none", {}, reason="the reference and the "
                     "disturbance share no period, so t cannot be reduced to a bounded interval")
    if c_MM.certified is None:
        return Bound("kappa2", "max", np.nan, None, "none", {},
                     reason="||M^-1 M_bar|| could not be certified")
    prob = _Kappa2Problem(qss, lyap, l, float(period), c_MM.certified)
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
    res = maximize(prob.upper, prob.attained,
                   prob.lo, prob.hi, rtol=rtol,
                   time_budget=max(0.0, time_budget - (time.perf_counter() - start)),
                   batch=batch, split=np.ones(prob.lo.size, bool),
                   initial_splits=initial_splits(prob),
                   scale=prob.sensitivity(t[top], e[:, top], eta[:, top], theta[:, top]))
    if res.best > best_s:
        best_s, best_pt = res.best, res.best_point
    certified = max(res.upper, best_s)
    return Bound("kappa2", "max", best_s, certified,
                 "interval branch and bound over (t, e) (centred form, boxes outside "
                 "e' P_e e <= l discarded), closed-form maximum over the eta~ disk and the "
                 "parameter-box vertices (d/dt eta* = g + H eta~, g affine in theta)",
                 prob.worst_case(best_pt), time_s=time.perf_counter() - start,
                 details={"boxes": res.boxes, "converged": res.converged,
                          "note": None if res.converged else f"time budget at gap {res.gap:.3g}",
                          "samples": samples, "ipopt_starts": starts,
                          "sampling_s": t_sample, "polish_s": t_polish,
                          "branch_and_bound_s": res.time_s})


def initial_splits(prob: _Kappa2Problem, cells_per_second=1.0, per_error_axis=4):
    """Starting grid for kappa2: the period cut into about one-second cells, each error axis in
    four (the root box is far too wide for interval arithmetic to say anything)."""
    t_cells = max(1, int(np.ceil(prob.period * cells_per_second)))
    return [t_cells] + [per_error_axis] * (2 * prob.n)
