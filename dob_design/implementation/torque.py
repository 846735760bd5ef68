"""The certified torque peak: the largest |tau_i| the loop commands over its invariant set.

The simplified DOB's torque (22) is tau = M_bar(q) (v + eta) with v = ddq_r + Kp e1 + Kd e2 and
eta = xi - (1/mu) Gamma dq.  With eta = eta* + eta~ and the quasi-steady state (24)/(26),
M_bar (v + eta*) = M v + N - tau_d, so along the loop

    tau = M(q, theta) v + N(q, dq, theta) - tau_d(t) + M_bar(q) eta~,

q = q_r(t) - e1, dq = dq_r(t) - e2.  On the sharp theorem's level set
Omega_w = {e' P_e e + (w/2) ||eta~||^2 <= l_w} (invariant for every mu <= mu_inv, so for every mu of
the design window) ||eta~|| <= rho(e) = sqrt(2 (l_w - e' P_e e) / w), and the largest |tau_i| over
eta~ is attained: |g_i| + ||row_i M_bar(q)|| rho(e), g = M v + N - tau_d.  Its maximum over one
period of t, the level set in e and the parameter box is certified by the branch and bound of
:mod:`dob_design.bounds.branch_and_bound` with the affine arithmetic of
:mod:`dob_design.bounds.affine` (outward rounding, generated C), one search per joint; the
starting incumbent is the best of seeded samples.

The peak holds for the continuous-time loop with exact measurements, the invariance of Omega_w
(mu <= mu_inv) and the stated reference and disturbance; it does not bound the sampled-data
loop's torque (its measurement noise passes through (1/mu) Gamma dq; see
:func:`noise_feedthrough`).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..bounds.affine import AffineFunction, box_form_inputs
from ..bounds.branch_and_bound import maximize
from ..errors import InputError
from ..rigorous import midrad
from ..rigorous.rounding import down, down_array, up, up_array
from ..signals import T_SYM

__all__ = ["torque_peak", "TorquePeakProblem", "noise_feedthrough"]


def _up_abs_sum(c, lin, err):
    """Upper bounds of |c| + sum_j |lin_j| + err (arrays (N,), (d, N), (N,)), each addition
    rounded upward."""
    s = np.abs(c)
    for j in range(lin.shape[0]):
        s = up_array(s + np.abs(lin[j]))
    return up_array(s + err)


def _down_low(c, lin, err):
    """Lower bounds of c - sum_j |lin_j| - err."""
    s = c
    for j in range(lin.shape[0]):
        s = down_array(s - np.abs(lin[j]))
    return down_array(s - err)


class TorquePeakProblem:
    """The torque of the loop as a function of (t, e, theta) and its enclosures over boxes.

    Parameters
    ----------
    problem : Problem
    P_e : ndarray (2n, 2n)
    l_w, w : float
        The level set Omega_w = {e' P_e e + (w/2) ||eta~||^2 <= l_w}.
    period : float
        The common period of the reference and the disturbance (t ranges over one period).
    """

    def __init__(self, problem, P_e, l_w: float, w: float, period: float,
                 metric: str = "euclidean"):
        from ..problem import inverse_diagonal_upper

        m = problem.model
        n, p = m.n, m.n_theta
        if period is None:
            raise InputError("period", "the reference and the disturbance share no period: "
                             "the torque peak over time cannot be certified")
        if metric not in ("euclidean", "inertia"):
            raise InputError("metric", f"unknown metric {metric!r}")
        # ||eta~|| <= rho (euclidean) or ||eta~||_M_bar <= rho (inertia): the largest
        # (M_bar eta~)_i is rho ||row_i M_bar|| or rho sqrt((M_bar)_ii)
        self.metric = metric
        self.n, self.p, self.w, self.l_w = n, p, float(w), float(l_w)
        self.P = np.asarray(P_e, dtype=float)
        y = ca.SX.sym("y", 1 + 2 * n + p)
        t, e, th = y[0], y[1:1 + 2 * n], y[1 + 2 * n:]
        qr, dqr, ddqr = (ca.substitute(d, T_SYM, t) for d in problem.reference.derivatives[:3])
        tau_d = ca.substitute(problem.disturbance.expr, T_SYM, t)
        q, dq = qr - e[:n], dqr - e[n:]
        v = ddqr + ca.mtimes(ca.DM(problem.Kp), e[:n]) + ca.mtimes(ca.DM(problem.Kd), e[n:])
        g = ca.mtimes(m.M(q, th), v) + m.N(q, dq, th) - tau_d
        M_bar = m.M(q, ca.DM(m.theta_nominal))
        quad = ca.mtimes([e.T, ca.DM(self.P), e])
        self.f = ca.Function("torque_terms", [y], [ca.vertcat(g, ca.reshape(M_bar.T, n * n, 1),
                                                              quad)])
        self.aa = AffineFunction(self.f)
        # the domain: one period (widened), the box around the ellipse, the parameter box
        r = up_array(np.sqrt(up_array(self.l_w * inverse_diagonal_upper(self.P))))
        self.lo = np.concatenate([[-1e-12 * period], -r, m.theta_box[:, 0]])
        self.hi = np.concatenate([[period * (1 + 1e-12)], r, m.theta_box[:, 1]])
        self.period = period
        self._maps: dict = {}
        # a' P^-1 a <= a' X a + |a|' |X| |a| gamma_k + ||a||^2 ||X|| eta / (1 - eta), X ~ P^-1
        X = np.linalg.inv(self.P)
        self.X = (X + X.T) / 2
        E = np.eye(2 * n) - self.P @ self.X
        u = 2.0**-53
        k = 4 * n + 4
        self._gk = k * u / (1 - k * u)
        # eta >= ||I - P X||_F: the float E plus its rounding, gamma_k |P| |X| (the product
        # |P| |X| and the Frobenius norms bounded in midpoint-radius arithmetic)
        PX = midrad.matmul(midrad.exact(np.abs(self.P)), midrad.exact(np.abs(self.X)))
        gPX = up(self._gk * float(midrad.frobenius_upper_batch(PX)))
        eta = up(float(midrad.frobenius_upper_batch(midrad.exact(E))) + gPX)
        if not eta < 0.5:
            raise InputError("P_e", "the Lyapunov matrix is too ill-conditioned to invert")
        nX = float(midrad.spectral_norm_upper_batch(midrad.exact(self.X)))
        self._extra = up(up(nX * eta) / down(1 - eta))
        self._absX = np.abs(self.X)

    # -- values at points -------------------------------------------------------------------
    def values(self, Y: np.ndarray) -> np.ndarray:
        """|tau_i| maximised over eta~ at feasible points Y (d, N): array (n, N)."""
        N = Y.shape[1]
        if N not in self._maps:
            self._maps[N] = self.f.map(N)
        out = np.array(self._maps[N](Y))
        n = self.n
        g, Mb, quad = out[:n], out[n:n + n * n].reshape(n, n, N), out[-1]
        rho = np.sqrt(np.maximum(0.0, 2 * (self.l_w - quad) / self.w))
        nu = (np.linalg.norm(Mb, axis=1) if self.metric == "euclidean" else
              np.sqrt(np.maximum(0.0, np.einsum("iiN->iN", Mb))))
        return np.abs(g) + nu * rho

    def feasible(self, Y: np.ndarray) -> np.ndarray:
        """Points with e scaled into e' P_e e <= l_w."""
        n = self.n
        e = Y[1:1 + 2 * n]
        quad = np.einsum("iN,ij,jN->N", e, self.P, e)
        s = np.where(quad > self.l_w, np.sqrt(self.l_w / np.maximum(quad, 1e-300)), 1.0)
        Y = Y.copy()
        Y[1:1 + 2 * n] = e * s * (1 - 1e-12)
        return Y

    def samples(self, rng, count: int) -> np.ndarray:
        """Seeded feasible points: t uniform, e in the ellipse (dense near its centre, where rho
        is largest), theta at box vertices (70 %) or uniform."""
        n, p = self.n, self.p
        t = rng.uniform(0, self.period, count)
        Lc = np.linalg.cholesky(np.linalg.inv(self.P))
        u = rng.normal(size=(2 * n, count))
        u /= np.linalg.norm(u, axis=0)
        s = rng.random(count) ** 2                      # many points near e = 0 (large rho)
        e = Lc @ u * np.sqrt(s * self.l_w)
        lo, hi = self.lo[1 + 2 * n:], self.hi[1 + 2 * n:]
        th = lo[:, None] + (hi - lo)[:, None] * rng.random((p, count))
        vert = rng.random(count) < 0.7
        th[:, vert] = np.where(rng.random((p, count)) < 0.5, lo[:, None], hi[:, None])[:, vert]
        return self.feasible(np.vstack([t[None], e, th]))

    # -- enclosures over boxes --------------------------------------------------------------
    def upper(self, L, H, joint: int):
        """Upper bounds of max |tau_joint| over the feasible part of each box, with split
        scores (the contribution of each variable)."""
        n = self.n
        C, R = box_form_inputs(L, H)
        c, lin, err = self.aa.forms(C, R)
        g = _up_abs_sum(c[joint], lin[joint], err[joint])
        if self.metric == "euclidean":
            rows = [_up_abs_sum(c[n + joint * n + j], lin[n + joint * n + j],
                                err[n + joint * n + j]) for j in range(n)]
            sq = np.zeros_like(g)
            for a in rows:
                sq = up_array(sq + up_array(a * a))
        else:
            k = n + joint * n + joint
            sq = _up_abs_sum(c[k], lin[k], err[k])
        norm = up_array(np.sqrt(sq))
        quad_lo = _down_low(c[-1], lin[-1], err[-1])
        slack = up_array(self.l_w - quad_lo)
        rho = up_array(np.sqrt(np.maximum(0.0, up_array(up_array(2 * slack) / self.w))))
        ub = up_array(g + up_array(norm * rho))
        ub = np.minimum(ub, self._coupled(c[joint], lin[joint], err[joint], C, R, norm))
        ub = np.where(quad_lo > self.l_w, -np.inf, ub)
        score = np.abs(lin[joint]) + rho * sum(np.abs(lin[n + joint * n + j]) for j in range(n))
        with np.errstate(all="ignore"):
            drho = np.where(rho > 0, norm / (self.w * np.maximum(rho, 1e-300)), 0.0)
        score = score + drho * np.abs(lin[-1])
        return ub, score

    def _coupled(self, c, lin, err, C, R, norm):
        """The bound that keeps g and rho together: on the box g = c' + a' e + r with
        |r| <= sum of the other |lin| + err (a = lin_e / R_e, c' = c - a' C_e), and
        max over the whole ellipse of +-(c' + a' e) + nu sqrt(2/w) sqrt(l_w - e' P e) is
        +-c' + sqrt(l_w (a' P^-1 a + 2 nu^2 / w)) (Cauchy-Schwarz)."""
        n2 = 2 * self.n
        le, Re, Ce = lin[1:1 + n2], R[1:1 + n2], C[1:1 + n2]
        with np.errstate(all="ignore"):
            a = le / Re                     # Re > 0 for every box of positive width
            a_hi = up_array(np.abs(a))      # |a| rounded up (one division)
            a = np.where(Re > 0, a, 0.0)
            ac = np.einsum("jN,jN->N", a, Ce)
            acb = up_array(np.einsum("jN,jN->N", a_hi, np.abs(Ce))) * (1 + self._gk)
            cp_hi = up_array(up_array(np.abs(c - ac)) + acb * 2.0**-50 + acb * self._gk)
            quad = np.einsum("iN,ij,jN->N", a, self.X, a)
            quad_err = (np.einsum("iN,ij,jN->N", a_hi, self._absX, a_hi) * self._gk
                        + np.einsum("jN,jN->N", a_hi, a_hi) * (1 + self._gk) * self._extra)
            quad_hi = up_array(up_array(quad) + up_array(quad_err * (1 + 2.0**-40)))
            inner = up_array(quad_hi + up_array(up_array(2 * up_array(norm * norm)) / self.w))
            peak = up_array(np.sqrt(up_array(self.l_w * inner)))
            # the other variables' linear terms, the remainder, and the rounding of a = lin/R
            # (|a - fl(a)| |e - C| <= 2^-52 |lin| per variable)
            rest = _up_abs_sum(np.zeros_like(c), np.concatenate([lin[:1], lin[1 + n2:]]), err)
            rest = up_array(rest + up_array(np.abs(le).sum(axis=0) * 2.0**-50))
            out = up_array(up_array(cp_hi + peak) + rest)
        return np.where(np.isfinite(out) & (Re > 0).all(axis=0), out, np.inf)

    def attained(self, L, H, joint: int):
        Y = self.feasible(0.5 * (L + H))
        return self.values(Y)[joint], Y


def torque_peak(problem, P_e, l_w: float, w: float, period: float, limits=None, seed: int = 0,
                samples: int = 100_000, rtol: float = 0.05, max_boxes: int = 100_000,
                metric: str = "euclidean") -> dict:
    """The certified peak of every |tau_i| over one period, Omega_w and the parameter box.

    Returns
    -------
    dict
        ``joints``: per joint ``sampled`` (the largest value attained), ``certified`` (an upper
        bound of the maximum; None when the search did not bound it), ``gap``, ``boxes``,
        ``converged``, ``limit`` and ``within_limit`` (certified <= limit; None without a
        limit); ``deployable`` (every certified peak within its limit, None without limits);
        ``level_set`` (w, l_w) and the settings of the search.
    """
    prob = TorquePeakProblem(problem, P_e, l_w, w, period, metric)
    rng = np.random.default_rng([seed, 22])
    Y = prob.samples(rng, samples)
    vals = prob.values(Y)
    rows = []
    # theta is not split: g is affine in theta for the models here and the affine forms keep
    # that part exactly; one cell of t per 0.625 s of the period (8 to 128), e halved per
    # dimension up to 6 dimensions
    splits = ([int(np.clip(np.ceil(period * 1.6), 8, 128))]
              + [2 if 2 * prob.n <= 6 else 1] * (2 * prob.n) + [1] * prob.p)
    split = [True] * (1 + 2 * prob.n) + [False] * prob.p
    for i in range(prob.n):
        k = int(np.argmax(vals[i]))
        res = maximize(lambda L, H, i=i: prob.upper(L, H, i),
                       lambda L, H, i=i: prob.attained(L, H, i), prob.lo, prob.hi,
                       rtol=rtol, max_boxes=max_boxes, batch=512,
                       incumbent=(float(vals[i, k]), Y[:, k]), split=split,
                       initial_splits=splits)
        cert = up(res.upper) if math.isfinite(res.upper) and res.upper >= res.best else None
        lim = None if limits is None else float(limits[i])
        pt = res.best_point
        rows.append({"joint": i + 1, "sampled": res.best, "certified": cert, "gap": res.gap,
                     "boxes": res.boxes, "converged": res.converged, "limit": lim,
                     "within_limit": None if lim is None or cert is None else cert <= lim,
                     "worst_case": {"t": float(pt[0]), "e": pt[1:1 + 2 * prob.n].tolist(),
                                    "theta": pt[1 + 2 * prob.n:].tolist()}})
    flags = [r["within_limit"] for r in rows]
    return {"joints": rows,
            "deployable": None if limits is None else all(f is True for f in flags),
            "level_set": {"w": float(w), "l_w": float(l_w), "metric": metric},
            "expression": "tau = M v + N - tau_d + M_bar eta~ on Omega_w (exact measurements, "
                          "continuous time)",
            "search": {"samples": samples, "rtol": rtol, "max_boxes": max_boxes, "seed": seed}}


def noise_feedthrough(problem, mu: float, q_error, dq_error, mbar_norm: float) -> np.ndarray | None:
    """A first-order estimate (not certified) of the torque the measurement errors add, per
    joint: ||row_i M_bar|| ||Kp dq_e + (Kd + Gamma / mu) ddq_e|| with the errors at their
    bounds, ``mbar_norm`` the largest row norm of M_bar seen; the change of M_bar(q) with the
    error of q is neglected."""
    if q_error is None and dq_error is None:
        return None
    n = problem.model.n
    qe = np.zeros(n) if q_error is None else np.asarray(q_error, float)
    dqe = np.zeros(n) if dq_error is None else np.asarray(dq_error, float)
    acc = np.abs(problem.Kp) @ qe + np.abs(problem.Kd + problem.gamma / mu) @ dqe
    return mbar_norm * np.full(n, np.linalg.norm(acc))
