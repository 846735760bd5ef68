"""Stage 8 of the pipeline, at scale: a seeded falsification campaign against the certificate.

``campaign(problem, mu, P_e, l, bounds, runs=1000)`` simulates the simplified DOB at ``mu`` in
closed loop, in two groups:

* **certified class** (can fail a certificate): every vertex of the parameter box (a seeded
  subset when there are more vertices than half the runs), then seeded random plants in the
  box; each run starts from a seeded state of the level set Omega_l (V = e' P_e e +
  ||eta~||^2 / 2 equal to l, "boundary", or to a random share of l, "inside"; the observer
  starts at eta(0) = eta*(t0, e, theta) + eta~) at a seeded common time offset t0 of the
  reference and the disturbance, one of T0_GRID points of [0, period).  The first run is the problem's own start (t0 = 0, the
  actual plant).  kappa2 is a maximum over one whole period of t, so the certificate covers the
  stated signals with any start time t0: every run of this group is inside the certified class.
* **exploratory** (cannot fail a certificate): the same, with independent random phases of the
  disturbance's sinusoids and amplitudes scaled by factors in [0, 1].  Today's kappa2 is
  computed for the stated disturbance only, so these runs lie outside the certified class; they
  are reported separately, as a probe of how far the design carries.

The steady error of a run is max ||q_r - q|| over the second half of the run and its transient
max ||q_r - q|| over the whole run (:meth:`dob_design.simulation.SimulationResult.summary`, the
definitions of :mod:`dob_design.validation`).  A run of the certified class whose steady error
exceeds a certified ultimate bound by more than the simulation's accuracy
(:data:`SIMULATION_FLOOR`) is a failed certificate.  The runs are cut into fixed chunks
(:data:`CHUNK`), each a task of an :class:`~dob_design.engine.Engine`: the result does not
depend on where the chunks run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time

import numpy as np

from .engine import Engine, problem_from_bytes
from .errors import InputError, SolverError
from .signals import T_SYM, Sinusoid, sum_of_sinusoids
from .simulation import simulate

__all__ = ["campaign", "level_set_point", "shifted_problem", "CHUNK", "SIMULATION_FLOOR",
           "EXPLORATORY_SHARE"]

#: Runs per task.
CHUNK = 25

#: Time offsets t0 = k period / T0_GRID (k seeded): runs at one offset share a compiled loop.
T0_GRID = 64

_LOOPS: dict = {}

#: Accuracy of the runs (cvodes, rtol 1e-8, atol 1e-10) as an error in ||q_r - q|| [rad]: a
#: simulated error within this of a certified bound cannot falsify it.
SIMULATION_FLOOR = 2e-7

#: Exploratory runs (independent disturbance phases and amplitudes) per certified-class run,
#: unless the count is given.
EXPLORATORY_SHARE = 0.1


def level_set_point(u: np.ndarray, P: np.ndarray, l: float, share: float = 1.0,
                    weighted=()):
    """The point (e, eta~) along the direction ``u`` (3 n numbers) with V = e' P e +
    ||eta~||^2 / 2 = share * l (1 - 1e-9): on the boundary of Omega_l for share 1.  With
    ``weighted`` level sets ((w, l_w) pairs: e' P e + (w/2) ||eta~||^2 <= l_w) the point is
    scaled into all of them, the largest V_k / l_k being ``share`` (1 - 1e-9)."""
    m = P.shape[0]
    e, eta_t = u[:m], u[m:]
    q, r = e @ P @ e, eta_t @ eta_t
    worst = max([(q + 0.5 * r) / l] + [(q + 0.5 * w * r) / lw for w, lw in weighted])
    scale = np.sqrt(share / worst) * (1 - 1e-9)
    return e * scale, eta_t * scale


def _shift(signal, t0: float, phases=None, scales=None):
    """The signal s(t0 + t); ``phases``/``scales`` replace each sinusoid's phase and scale its
    amplitude (exploratory runs)."""
    if not signal.components:
        if signal.offset or not _depends_on_t(signal):
            return signal
        raise InputError(signal.name, "a time offset needs a sum-of-sinusoids signal")
    comps = []
    for k, c in enumerate(signal.components):
        phase = c.phase if phases is None else float(phases[k])
        amp = c.amplitude if scales is None else c.amplitude * float(scales[k])
        comps.append(Sinusoid(c.joint, amp, c.omega, phase + c.omega * t0))
    return sum_of_sinusoids(signal.name, signal.n, comps, offset=list(signal.offset) or None,
                            order=signal.order)


def _depends_on_t(signal) -> bool:
    import casadi as ca

    return bool(ca.depends_on(signal.expr, T_SYM))


def shifted_problem(problem, t0: float, phases=None, scales=None):
    """The problem with reference and disturbance started at time t0 (and, for exploratory
    runs, the disturbance's phases and amplitude factors replaced)."""
    if t0 == 0 and phases is None and scales is None:
        return problem
    return problem.with_(reference=_shift(problem.reference, t0),
                         disturbance=_shift(problem.disturbance, t0, phases, scales))


def _plan(problem, mu, P, l, runs, explore, seed, qss, weighted=()) -> list[dict]:
    """Every run as plain data: group, plant, start (q0, dq0, eta0), t0, disturbance."""
    model, n = problem.model, problem.model.n
    lo, hi = model.theta_box[:, 0], model.theta_box[:, 1]
    vertices = model.box_vertices()
    period = problem.closed_loop(problem.controller("ctc")).period or 0.0
    eta_star = qss.function("eta_star_closed")
    rng = np.random.default_rng([seed, 0xFA15])
    nv = len(vertices)
    n_vert = min(nv, (runs - 1) // 2)
    vert_idx = (np.arange(nv) if n_vert == nv
                else np.sort(rng.choice(nv, n_vert, replace=False)))
    comps = problem.disturbance.components
    plan = [{"group": "certified", "label": "problem start, actual plant", "t0": 0.0,
             "theta": model.theta_actual.tolist(), "start": "problem",
             "q0": problem.q0.tolist(), "dq0": problem.dq0.tolist(),
             "eta0": problem.observer_eta0().tolist(), "phases": None, "scales": None}]
    total = runs + explore
    for i in range(1, total):
        group = "certified" if i < runs else "exploratory"
        r = np.random.default_rng([seed, 0xFA15, i])
        j = i - 1 if group == "certified" else i - runs
        if group == "certified" and j < n_vert:
            theta, plant = vertices[vert_idx[j]], f"vertex {int(vert_idx[j])}"
        else:
            theta, plant = lo + (hi - lo) * r.random(lo.size), "random plant"
        kind = "boundary" if i % 2 else "inside"
        share = 1.0 if kind == "boundary" else float(r.random())
        e, eta_t = level_set_point(r.normal(size=3 * n), P, l, share, weighted)
        t0 = period * int(r.integers(T0_GRID)) / T0_GRID if period > 0 else 0.0
        phases = scales = None
        if group == "exploratory" and comps:
            phases = r.uniform(0.0, 2 * math.pi, len(comps)).tolist()
            scales = r.random(len(comps)).tolist()
        qr = problem.reference(t0)
        eta0 = np.array(eta_star(t0, e, np.zeros(n), theta)).ravel() + eta_t
        plan.append({"group": group, "label": f"{plant}, {kind} start", "t0": t0,
                     "theta": np.asarray(theta, dtype=float).tolist(), "start": kind,
                     "V_share": share, "q0": (qr[0] - e[:n]).tolist(),
                     "dq0": (qr[1] - e[n:]).tolist(), "eta0": eta0.tolist(),
                     "phases": phases, "scales": scales})
    return plan[:total] if total else []


def _loop(data: bytes, problem, mu: float, run: dict):
    """The closed loop of a run: built once per process for its time offset and disturbance
    (with its compiled integrators), the observer's start set per run (it only sets x(0))."""
    key = (hashlib.sha256(data).hexdigest(), mu, run["t0"],
           None if run["phases"] is None else tuple(run["phases"]),
           None if run["scales"] is None else tuple(run["scales"]))
    if key not in _LOOPS:
        if len(_LOOPS) > 512:
            _LOOPS.clear()
        p = shifted_problem(problem, run["t0"], run["phases"], run["scales"])
        _LOOPS[key] = p.closed_loop(p.controller("dob", mu=mu))
    loop = _LOOPS[key]
    ctrl = problem.controller("dob", mu=mu, eta0=np.array(run["eta0"])).validated(loop.n)
    return dataclasses.replace(loop, controller=ctrl)


def _chunk_task(task: dict) -> list[dict]:
    """Simulate one chunk of runs (a task: plain data in, plain data out)."""
    problem = problem_from_bytes(task["problem"])
    out = []
    for run in task["runs"]:
        loop = _loop(task["problem"], problem, task["mu"], run)
        try:
            r = simulate(loop, t_final=task["t_final"], plant=np.array(run["theta"]),
                         q0=run["q0"], dq0=run["dq0"], rtol=1e-8, atol=1e-10, dt=0.01,
                         max_steps=task["max_steps"])
        except SolverError as exc:
            out.append({"steady_state_error": None, "max_error": None, "failed": str(exc)})
            continue
        s = r.error_summary()
        out.append({"steady_state_error": s["steady_state_error"], "max_error": s["max_error"],
                    "steps": r.stats.get("nsteps")})
    return out


def _summary(runs: list[dict], bounds: dict) -> dict:
    ok = [r for r in runs if r.get("steady_state_error") is not None]
    out = {"runs": len(runs), "failed_runs": len(runs) - len(ok), "worst_steady": None,
           "worst_transient": None}
    if ok:
        ws = max(ok, key=lambda r: r["steady_state_error"])
        wt = max(ok, key=lambda r: r["max_error"])
        out["worst_steady"], out["worst_transient"] = ws, wt
        out["ratios"] = {name: (b / ws["steady_state_error"]
                                if b is not None and ws["steady_state_error"] > 0 else None)
                         for name, b in bounds.items()}
    return out


def campaign(problem, mu: float, P_e, l: float, bounds: dict, runs: int = 1000,
             explore: int | None = None, seed: int = 0, engine: Engine | None = None,
             qss=None, t_final: float | None = None, max_steps: int | None = 200_000,
             progress=None, weighted=()) -> dict:
    """Simulate ``runs`` seeded closed loops of the certified class and ``explore``
    exploratory ones (see the module docstring) and compare them with ``bounds``
    ({theorem: certified ultimate bound at mu, or None}).  ``weighted``: further level sets
    ((w, l_w) pairs, e.g. the sharp theorem's Omega_w) the starts must lie in as well, so that
    every start is inside the set each theorem covers.

    Returns JSON-ready data: each group's worst steady error and worst transient (with the
    plant, the start and the disturbance of the run), the ratio of every certified bound to the
    worst steady error, the runs above a bound (``violations``; empty when the certificate
    holds) and every run.  ``progress(done, total, worst_steady_so_far)`` after each chunk.
    """
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise InputError("--runs", f"must be an integer >= 1, got {runs!r}")
    if explore is None:
        explore = int(round(EXPLORATORY_SHARE * runs)) if problem.disturbance.components else 0
    if isinstance(explore, bool) or not isinstance(explore, int) or explore < 0:
        raise InputError("--explore", f"must be an integer >= 0, got {explore!r}")
    if not (isinstance(mu, (int, float)) and np.isfinite(mu) and mu > 0):
        raise InputError("--mu", f"must be a positive number, got {mu!r}")
    start = time.perf_counter()
    engine = engine if engine is not None else Engine()
    if qss is None:
        from .quasi_steady_state import derive

        qss = derive(problem)
    P = np.asarray(P_e, dtype=float)
    plan = _plan(problem, mu, P, float(l), runs, explore, seed, qss,
                 [(float(w), float(lw)) for w, lw in weighted])
    period = problem.closed_loop(problem.controller("ctc")).period
    if t_final is None:
        t_final = max(40.0, 2 * period) if period else 40.0
    data = engine.problem_bytes(problem)
    chunks = [plan[a:a + CHUNK] for a in range(0, len(plan), CHUNK)]
    tasks = [{"problem": data, "mu": float(mu), "t_final": float(t_final),
              "max_steps": max_steps, "runs": c} for c in chunks]
    worst = [-math.inf]

    def step(done, total, res):
        for r in res:
            if r.get("steady_state_error") is not None:
                worst[0] = max(worst[0], r["steady_state_error"])
        if progress is not None:
            progress(min(done * CHUNK, len(plan)) if done < total else len(plan), len(plan),
                     worst[0])

    results = engine.map(_chunk_task, tasks, group="falsification runs",
                         labels=[f"runs {k * CHUNK}-{k * CHUNK + len(c) - 1}"
                                 for k, c in enumerate(chunks)], progress=step)
    detail = [{**spec, **res} for c, rs in zip(chunks, results) for spec, res in zip(c, rs)]
    cert_runs = [r for r in detail if r["group"] == "certified"]
    expl_runs = [r for r in detail if r["group"] == "exploratory"]
    violations = []
    for r in cert_runs:
        for name, b in bounds.items():
            if b is not None and r.get("steady_state_error") is not None \
                    and r["steady_state_error"] > b + SIMULATION_FLOOR:
                violations.append({"theorem": name, "certified": b,
                                   "simulated": r["steady_state_error"], "run": r})
    certified = _summary(cert_runs, bounds)
    failed = certified["failed_runs"]
    verdict = ("FAILED CERTIFICATE: " + "; ".join(
        f"{v['theorem']}: run '{v['run']['label']}' (t0 = {v['run']['t0']:.4g} s) ends at "
        f"{v['simulated']:.4g} > certified {v['certified']:.4g}" for v in violations[:5])
        if violations else
        f"could not be validated: {failed} of {len(cert_runs)} runs failed" if failed else
        "no run above a certified bound" if any(b is not None for b in bounds.values()) else
        "no certified bound at this mu to compare with")
    return {
        "mu": float(mu), "seed": seed, "t_final": float(t_final), "period": period,
        "level_sets": [{"w": 1.0, "l": float(l)}] + [{"w": float(w), "l": float(lw)}
                                                      for w, lw in weighted],
        "max_steps": max_steps, "chunk": CHUNK, "bounds": dict(bounds),
        "simulation_floor": SIMULATION_FLOOR,
        "certified_class": certified,
        "exploratory": {**_summary(expl_runs, bounds),
                        "note": "independent disturbance phases and amplitude factors in "
                                "[0, 1]: outside the class kappa2 covers, cannot fail a "
                                "certificate"},
        "violations": violations, "holds": not violations and failed == 0,
        "verdict": verdict,
        "steady_errors": [r.get("steady_state_error") for r in cert_runs],
        "exploratory_steady_errors": [r.get("steady_state_error") for r in expl_runs],
        "runs_detail": detail,
        "time_s": time.perf_counter() - start,
    }
