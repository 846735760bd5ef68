"""Sampled-data simulation: the exported controller step at the control rate, the plant in
continuous time (cvodes) under the held torque, seeded measurement noise, saturation.

Labelled *simulated*: these runs test the design outside what the certificate covers (sampling,
noise, saturation); they never certify anything.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from ..errors import InputError, SolverError
from ..signals import T_SYM
from .step import initial_state, step_function

__all__ = ["SampledLoop", "sampled_runs"]


class SampledLoop:
    """The sampled-data loop of a problem at ``mu`` and ``rate`` [Hz] as one CasADi function
    of a whole run (``mapaccum`` over the samples, cvodes between them).

    ``run(theta, q0, dq0, eta0, t_final, noise)`` returns the times t_k, the plant states at
    the samples, the applied torques and ||q_r - q||.
    """

    def __init__(self, problem, mu: float, rate: float, limits=None, step=None,
                 rtol: float = 1e-10, atol: float = 1e-12):
        model = problem.model
        n = model.n
        self.problem, self.mu, self.n = problem, float(mu), n
        self.T = 1.0 / float(rate)
        self.step = step_function(problem, mu, self.T, limits) if step is None else step
        # the plant over one sample: local time s in [0, T], absolute time t_k + s
        x = ca.SX.sym("x", 2 * n)
        u = ca.SX.sym("u", n)
        tk = ca.SX.sym("tk")
        s = ca.SX.sym("s")
        th = model.theta
        tau_d = ca.substitute(problem.disturbance.expr, T_SYM, tk + s)
        ddq = ca.solve(model.M(x[:n], th), u + tau_d - model.N(x[:n], x[n:], th))
        self.plant = ca.integrator("plant", "cvodes",
                                   {"x": x, "p": ca.vertcat(u, th, tk), "t": s,
                                    "ode": ca.vertcat(x[n:], ddq)},
                                   0.0, self.T, {"abstol": atol, "reltol": rtol})
        ref = [ca.Function(f"ref{i}", [T_SYM], [d]) for i, d in
               enumerate(problem.reference.derivatives[:3])]
        z = ca.MX.sym("z", 3 * n)               # [q; dq; xi]
        k = ca.MX.sym("k", 1 + 2 * n)           # [t_k; noise of q; noise of dq]
        theta = ca.MX.sym("theta", model.n_theta)
        t = k[0]
        q, dq, xi = z[:n], z[n:2 * n], z[2 * n:]
        qr, dqr, ddqr = (f(t) for f in ref)
        tau, xi_next = self.step(xi, q + k[1:1 + n], dq + k[1 + n:], qr, dqr, ddqr)
        xf = self.plant(x0=z[:2 * n], p=ca.vertcat(tau, theta, t))["xf"]
        err = ca.norm_2(qr - q)
        one = ca.Function("one", [z, k, theta], [ca.vertcat(xf, xi_next), ca.vertcat(tau, err)])
        self._one = one
        self._runs: dict = {}

    def run(self, theta, q0, dq0, eta0=None, t_final: float = 40.0, noise=None) -> dict:
        """One run from (q0, dq0) and the observer at eta0 (the problem's by default).

        ``noise``: (q_noise, dq_noise) arrays (n, N) added to the measurements (zero if None).
        """
        n = self.n
        N = int(round(t_final / self.T))
        if N < 2:
            raise InputError("t_final", f"must span at least two samples, got {t_final!r}")
        if N not in self._runs:
            self._runs[N] = self._one.mapaccum(N)
        tk = np.arange(N) * self.T
        nq = np.zeros((n, N)) if noise is None else np.asarray(noise[0], dtype=float)
        ndq = np.zeros((n, N)) if noise is None else np.asarray(noise[1], dtype=float)
        z0 = np.concatenate([q0, dq0, initial_state(self.problem, self.mu, np.asarray(dq0)
                                                    + ndq[:, 0], eta0)])
        start = time.perf_counter()
        try:
            zs, outs = self._runs[N](z0, np.vstack([tk[None], nq, ndq]),
                                     np.asarray(theta, dtype=float))
        except RuntimeError as exc:
            raise SolverError(f"cvodes failed: {str(exc).splitlines()[-1]}") from None
        zs, outs = np.array(zs), np.array(outs)
        return {"t": tk, "z": np.hstack([z0[:, None], zs[:, :-1]]), "tau": outs[:n],
                "error": outs[n], "time_s": time.perf_counter() - start}


def _noise(rng, bound, N):
    if bound is None:
        return None
    b = np.asarray(bound, dtype=float)
    return rng.uniform(-1.0, 1.0, (b.size, N)) * b[:, None]


def sampled_runs(problem, mu: float, cases, t_final: float, seed: int = 0,
                 certified_bound: float | None = None, noise: bool = True,
                 saturate: bool = True) -> dict:
    """Sampled-data runs of the design at ``mu`` over ``cases`` (dicts with ``label``,
    ``theta``, ``q0``, ``dq0`` and optionally ``eta0``), each with seeded uniform measurement
    noise inside the problem's bounds and saturation at its limits.

    Returns the worst steady error (max of ||q_r - q|| at the samples of the second half of
    the run), the worst transient, the largest applied torque per joint, the share of samples
    at a limit, each run, and the comparison with ``certified_bound`` (the continuous-time
    certificate's ultimate bound at mu).  Simulated, never certified.
    """
    impl = problem.implementation
    if impl.rate is None:
        raise InputError("implementation.rate", "sampled-data runs need a control rate")
    limits = impl.torque_limits if saturate else None
    loop = SampledLoop(problem, mu, impl.rate, limits)
    N = int(round(t_final / loop.T))
    rng = np.random.default_rng([seed, 4])
    rows, start = [], time.perf_counter()
    tau_max = np.zeros(problem.model.n)
    for c in cases:
        nz = None
        if noise and (impl.q_error is not None or impl.dq_error is not None):
            zero = np.zeros((problem.model.n, N))
            nq, ndq = _noise(rng, impl.q_error, N), _noise(rng, impl.dq_error, N)
            nz = (zero if nq is None else nq, zero if ndq is None else ndq)
        try:
            r = loop.run(c["theta"], np.asarray(c["q0"], float), np.asarray(c["dq0"], float),
                         c.get("eta0"), t_final, nz)
        except SolverError as exc:
            rows.append({"label": c["label"], "failed": str(exc), "steady_state_error": None,
                         "max_error": None})
            continue
        late = r["t"] >= 0.5 * t_final
        sat = (0.0 if limits is None else
               float(np.mean(np.abs(r["tau"]) >= np.asarray(limits)[:, None] * (1 - 1e-12))))
        tau_max = np.maximum(tau_max, np.abs(r["tau"]).max(axis=1))
        rows.append({"label": c["label"], "theta": np.asarray(c["theta"]).tolist(),
                     "steady_state_error": float(r["error"][late].max()),
                     "max_error": float(r["error"].max()),
                     "max_torque": np.abs(r["tau"]).max(axis=1).tolist(),
                     "saturated_share": sat, "time_s": r["time_s"]})
    ok = [r for r in rows if r["steady_state_error"] is not None]
    worst = max(ok, key=lambda r: r["steady_state_error"]) if ok else None
    out = {"label": "simulated (sampled-data), not certified", "mu": mu, "rate": impl.rate,
           "runs": len(rows), "failed_runs": len(rows) - len(ok), "t_final": t_final,
           "noise": "seeded uniform inside the stated bounds" if noise and (
               impl.q_error is not None or impl.dq_error is not None) else "none",
           "saturation": None if limits is None else np.asarray(limits).tolist(),
           "max_steady_state_error": None if worst is None else worst["steady_state_error"],
           "worst_run": None if worst is None else worst["label"],
           "max_error": max((r["max_error"] for r in ok), default=None),
           "max_torque": tau_max.tolist(),
           "certified_bound": certified_bound,
           "within_certified_bound": None if worst is None or certified_bound is None
           else worst["steady_state_error"] <= certified_bound,
           "within_eps": None if worst is None else worst["steady_state_error"] <= problem.eps,
           "runs_detail": rows, "seed": seed, "time_s": time.perf_counter() - start}
    return out
