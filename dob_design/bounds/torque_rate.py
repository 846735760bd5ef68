"""A certified cap of ||A' D_Z A|| over the joint angles and rates the loop can reach.

The torque form's drift (:mod:`~dob_design.bounds.metric_torque`) bounds, per (t, e) box of a
13-dimensional search on a six-joint arm, ||g|| + (||D|| / s_minus) ||y|| with D = A' D_Z A.
Its affine forms of D in (t, e) grow fast with the box (on the UR5 example the median box bound
of ||D|| is 8.5 on boxes 1 % of the root box wide and 4,850 on boxes 10 % wide, where at most
1.82 is attained), because t and e reach D only through q = q_r(t) - e1 and dq = dq_r(t) - e2.
By the chain rule (:func:`~dob_design.quasi_steady_state.torque_form`, checked on the graph)

    D_Z = (M(q, theta) - M_bar(q)) Kd - dN/d(dq)(q, dq, theta),

a function of (q, dq, theta) alone. So one bound over the joint angles Q and rates |dq_i| <= v_i
the (t, e) domain reaches caps ||D|| on every box of the search (Kappa2Problem takes
min(K_box, c_MM cap)); the cap costs a search over the few joints D_Z reads, not over (t, e).

*Structure used* (checked symbolically, else no cap): D = A' D_Z A is affine in dq and affine in
theta, so bilinear in (dq, theta - theta_nom), and the expansion

    D = D0(q) + sum_i dq_i D_i(q) + sum_k dth_k E_k(q) + sum_ik dq_i dth_k F_ik(q)

is exact (coefficients: D and its first and mixed derivatives at dq = 0, theta = theta_nom). For
fixed q, ||D|| is convex in each of dq and theta, so its maximum over the rate box and the
parameter box is at a vertex of their product (the parameter offsets rounded outward: a larger
box). Per box of q, with the affine forms of every coefficient (m = (1 + n)(1 + p) matrices) and
phi_a the vertex's monomials, X = sum_a phi_a (c_a + sum_j eps_j l_aj + delta_a) lies in the
interval matrix (S0, R), S0 = fl(sum_a phi_a c_a),

    R = sum_j |fl(sum_a phi_a l_aj)| + sum_a |phi_a| e_a + gamma sum_a |phi_a| (|c_a| + sum_j |l_aj|)

(gamma covers the float sums and products, any order), and ||X|| <= the midpoint-radius bound of
:func:`~dob_design.rigorous.midrad.spectral_norm_upper_batch`. The branch and bound over q runs
as engine tasks (:mod:`dob_design.bounds.parts`).
"""

from __future__ import annotations

import itertools
import time

import casadi as ca
import numpy as np

from ..rigorous import midrad
from ..rigorous.rounding import down, up, up_array as _up
from .affine import box_form_inputs
from .arrays import batched, unvec
from .constants import Bound
from .parts import PartsJob, Tasks, objective, run_parts

__all__ = ["TorqueRate", "torque_rate_bound"]

#: memory of one chunk of the vertex combinations of :meth:`TorqueRate.upper` (bytes)
CHUNK_BYTES = 256 * 2**20


class TorqueRate:
    """||A' D_Z(q, dq, theta) A|| over boxes of the joints D_Z reads, every vertex of the rate
    box |dq_i| <= ``rates[i]`` and of the parameter box (module docstring). ``reason`` is set
    (and nothing else) where the structure does not hold."""

    def __init__(self, qss, A: np.ndarray, domain, rates):
        self.reason = None
        model = qss.problem.model
        n, p = model.n, model.n_theta
        self.n = n
        fn = getattr(qss, "torque_rate", None)
        if fn is None:
            self.reason = "D_Z = dZ/d e2 is not a function of (q, dq, theta) on this loop's graph"
            return
        qs, dqs, th = ca.SX.sym("q", n), ca.SX.sym("dq", n), ca.SX.sym("theta", p)
        Ad = ca.DM(np.asarray(A, dtype=float))
        D = ca.vec(ca.densify(ca.mtimes(ca.mtimes(Ad.T, fn(qs, dqs, th)), Ad)))
        Jd, Jt = ca.jacobian(D, dqs), ca.jacobian(D, th)
        if ca.depends_on(Jd, dqs) or ca.depends_on(Jt, th):
            self.reason = "D_Z is not affine in dq and in theta"
            return
        nom = ca.DM(model.theta_nominal)
        at0 = lambda x: ca.substitute(ca.substitute(x, dqs, ca.DM.zeros(n)), th, nom)  # noqa: E731
        cols = [at0(D)] + [at0(Jd[:, i]) for i in range(n)] + [at0(Jt[:, k]) for k in range(p)]
        cols += [at0(ca.jacobian(Jd[:, i], th)[:, k]) for i in range(n) for k in range(p)]
        stack = ca.densify(ca.vertcat(*cols))
        self.depends = [i for i in range(n) if ca.depends_on(stack, qs[i])]
        x = ca.vertcat(*[qs[i] for i in self.depends]) if self.depends else ca.SX.sym("u", 1)
        stack = ca.substitute(stack, qs, ca.vertcat(*[
            x[self.depends.index(i)] if i in self.depends else ca.SX(0) for i in range(n)]))
        from .affine import AffineFunction

        #: the coefficients' stack [vec D0, vec D_i, vec E_k, vec F_ik] at the joints D_Z reads
        self.coefficients = ca.Function("DZ_coefficients", [x], [stack])
        self._aa = AffineFunction(ca.Function("DZ_aa", [x], [ca.cse(stack)]))
        self._coef = batched(self.coefficients, {})
        self.m = len(cols)
        domain = np.asarray(domain, dtype=float)
        self.lo = domain[self.depends, 0].copy() if self.depends else np.zeros(1)
        self.hi = domain[self.depends, 1].copy() if self.depends else np.zeros(1)
        self.rates = np.asarray(rates, dtype=float)
        # the vertices of the rate box and of the parameter box (offsets rounded outward)
        lo_t = [down(a - b) for a, b in zip(model.theta_box[:, 0], model.theta_nominal)]
        hi_t = [up(a - b) for a, b in zip(model.theta_box[:, 1], model.theta_nominal)]
        dqv = np.array(list(itertools.product(*[(-v, v) for v in self.rates])))
        thv = np.array(list(itertools.product(*zip(lo_t, hi_t)))).reshape(-1, p)
        dqs_v, ths_v = np.repeat(dqv, len(thv), axis=0), np.tile(thv, (len(dqv), 1))
        V = len(dqs_v)
        cross = (dqs_v[:, :, None] * ths_v[:, None, :]).reshape(V, n * p)
        #: per vertex (rows) the monomials [1, dq, dth, dq_i dth_k] of the coefficients (V, m)
        self.phi = np.concatenate([np.ones((V, 1)), dqs_v, ths_v, cross], axis=1)

    def _full_q(self, X: np.ndarray) -> np.ndarray:
        q = np.zeros((self.n, X.shape[1]))
        for k, i in enumerate(self.depends):
            q[i] = X[k]
        return q

    def values(self, X: np.ndarray) -> np.ndarray:
        """max over the vertices of ||D|| at the points X (d, N) of the joints D_Z reads, in
        floating point (values attained), from the coefficients (exact expansion)."""
        N, n2 = X.shape[1], self.n * self.n
        coef = self._coef(X)[0].reshape(self.m, n2, N)
        D = np.einsum("va,akN->vNk", self.phi, coef).reshape(-1, n2).T
        return np.linalg.norm(unvec(D, self.n), 2, axis=(1, 2)).reshape(-1, N).max(axis=0)

    def upper(self, L: np.ndarray, H: np.ndarray) -> np.ndarray:
        """Per box of the joints D_Z reads (d, N), an upper bound of ||D|| over the box and the
        vertices (module docstring), inf where the forms are undefined. Boxes are bounded in
        chunks of at most :data:`CHUNK_BYTES` of vertex combinations (a seven-joint arm has
        2^8 vertices; its starting cells at once would take gigabytes); each box's bound is
        its own, so the chunks change no bound."""
        per_box = self.phi.shape[0] * self.n * self.n * (L.shape[0] + 8) * 8
        step = max(1, CHUNK_BYTES // per_box)
        return np.concatenate([self._upper(L[:, a:a + step], H[:, a:a + step])
                               for a in range(0, L.shape[1], step)] or [np.zeros(0)])

    def _upper(self, L: np.ndarray, H: np.ndarray) -> np.ndarray:
        n2, m, N = self.n * self.n, self.m, L.shape[1]
        C, R = box_form_inputs(L, H)
        c, lin, e = self._aa.forms(C, R)            # (m n2, N), (m n2, d, N), (m n2, N)
        d = lin.shape[1]
        phi, aphi, V = self.phi, np.abs(self.phi), self.phi.shape[0]
        k = m + d + 8
        with np.errstate(all="ignore"):
            # the vertex combinations (gamma_m covers the float sums in any order)
            S0 = _combine(phi, c.reshape(m, n2, N)).reshape(V, n2 * N)
            Sj = np.abs(_combine(phi, lin.reshape(m, n2 * d, N))).reshape(V, n2, d, N)
            Sj = Sj.sum(axis=2)
            mag = _combine(aphi, (np.abs(c) + np.abs(lin).sum(axis=1)).reshape(m, n2, N))
            mag = mag.reshape(V, n2 * N)
            rem = _combine(aphi, e.reshape(m, n2, N)).reshape(V, n2 * N)
            rad = _up((Sj.reshape(V, n2 * N) + rem + k * 2.0**-52 * mag) * (1 + k * 2.0**-52)
                      + 1e-300)

            def stack(X):                                       # (V, n2 N) -> (V N, n, n)
                return unvec(X.reshape(V, n2, N).transpose(1, 0, 2).reshape(n2, V * N), self.n)
            mid, rd = stack(S0), stack(rad)
            out = midrad.spectral_norm_upper_batch((mid, rd)).reshape(V, N).max(axis=0)
        return np.where(np.isfinite(out), out, np.inf)

    def samples(self, rng, count: int) -> np.ndarray:
        return rng.uniform(self.lo[:, None], self.hi[:, None], (len(self.lo), count))


def _combine(phi: np.ndarray, X: np.ndarray) -> np.ndarray:
    """phi @ X[:, :, j] for every box j of X (m, k, N), as (V, k, N): one product of the same
    shape per box, so that a box's value is independent of how many boxes are bounded
    together (one product over all boxes would let BLAS pick its kernel, and with it the
    rounding of a column, by the number of columns)."""
    return np.moveaxis(np.matmul(phi, np.moveaxis(X, -1, 0)), 0, -1)


def _objective(tr: TorqueRate):
    return tr.upper, lambda L, H: (tr.values(0.5 * (L + H)), 0.5 * (L + H))


def _rate_task(task):
    """(upper, attained) of a task of :func:`torque_rate_bound`, rebuilt on a cluster."""
    def rebuild(t):
        from ..engine import problem_from_bytes
        from ..quasi_steady_state import derive

        return _objective(TorqueRate(derive(problem_from_bytes(t["problem"])), t["A"],
                                     t["domain"], t["rates"]))

    def key(t):
        return ("torque rate", t["A"].tobytes(), t["domain"].tobytes(), t["rates"].tobytes())
    return objective(task, key, rebuild)


def torque_rate_bound(qss, A: np.ndarray, domain, rates, rng, samples: int = 500,
                      rtol: float = 1.0, max_boxes: int = 20_000, cell: float = 0.14,
                      tasks: Tasks | None = None) -> Bound:
    """The Bound "D_Z cap" >= max ||A' D_Z A|| over the joint angles ``domain`` ((n, 2)), the
    rates |dq_i| <= ``rates[i]`` and the parameter box (module docstring), searched from cells
    ``cell`` rad wide; certified None with the reason where the structure does not hold."""
    start = time.perf_counter()
    tr = TorqueRate(qss, A, domain, rates)
    if tr.reason is not None:
        return Bound("D_Z cap", "max", np.nan, None, "", {}, reason=tr.reason)
    Xs = tr.samples(rng, samples)
    vals = tr.values(Xs)
    k = int(np.argmax(vals))
    grid = np.maximum(1, np.ceil((tr.hi - tr.lo) / cell - 1e-9)).astype(int)
    tasks = Tasks() if tasks is None else tasks
    common = {**tasks.carry(_rate_task, *_objective(tr), A=np.asarray(A, dtype=float),
                            domain=np.asarray(domain, dtype=float),
                            rates=np.asarray(rates, dtype=float)),
              "rtol": rtol, "batch": 256, "scale": None, "attain_fraction": 1.0,
              "incumbent": (float(vals[k]), Xs[:, k]), "record": False}
    job = PartsJob(common, tr.lo, tr.hi, [int(g) for g in grid], tasks.count(max_boxes),
                   max_boxes, label="D_Z cap", axes=None, group="metric branch and bound")
    res, info = run_parts([job], tasks.engine)[0]
    sampled, pt = ((float(res.best), res.best_point) if res.best > vals[k]
                   else (float(vals[k]), Xs[:, k]))
    certified = max(float(res.upper), sampled) if np.isfinite(res.upper) else None
    joints = ", ".join(f"q{i + 1}" for i in tr.depends) or "none"
    method = (f"max over boxes of ({joints}) and the vertices of |dq| <= "
              f"[{', '.join(f'{r:.4g}' for r in tr.rates)}] rad/s and of the parameter box of "
              "||A' D_Z A||, D_Z = (M - M_bar) Kd - dN/d(dq) (the chain rule, checked), from "
              "the affine forms of its bilinear expansion in (dq, theta)")
    return Bound("D_Z cap", "max", sampled, certified, method,
                 {"q": tr._full_q(np.asarray(pt, dtype=float).reshape(-1, 1))[:, 0].tolist()},
                 reason=None if certified is not None else "no box bounded",
                 time_s=time.perf_counter() - start,
                 details={"boxes": res.boxes, "max_boxes": res.max_boxes,
                          "converged": res.converged, "note": res.note(),
                          "joints": [i + 1 for i in tr.depends], "sub_domains": info})
