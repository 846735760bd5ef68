"""Stage 8 of the pipeline: simulation as a falsifier of the certificate.

The closed loop at the certified mu is simulated for the vertices of the parameter box (all of
them up to ``max_vertices``, else a seeded random subset that keeps the all-lower and all-upper
corners), the "actual" and nominal plants, the worst cases the bounds found and seeded random
plants, each with the problem's disturbance; the largest steady-state error (max of ||q_r - q||
over the second half of the run) is compared with eps.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .budget import check_wall_clock
from .errors import SolverError
from .falsify import level_set_point
from .problem import Problem
from .simulation import simulate

__all__ = ["validate", "simulated_limit", "loop_limit", "boundary_starts",
           "VALIDATION_VERTICES", "LIMIT_GROWTH"]

#: Box vertices simulated at most (a larger box is represented by a seeded subset).
VALIDATION_VERTICES = 64
#: The simulated limit's search: mu grows by this factor from mu* until a run misses eps, at
#: most LIMIT_GROWTH[1] times, before the bisection.
LIMIT_GROWTH = (4.0, 5)


def validate(problem: Problem, mu: float, seed: int = 0, random_plants: int = 16,
             t_final: float | None = None, envelope_points: int = 400, progress=None,
             controller=None, max_vertices: int = VALIDATION_VERTICES, extra_plants=(),
             max_steps: int | None = 200_000, starts=(), engine=None) -> dict:
    """Simulate the DOB at ``mu`` (the simplified form unless ``controller`` is given) over the
    box vertices, the actual plant, ``extra_plants`` ((label, theta) pairs) and random plants;
    return a JSON-ready summary with the error envelope over all runs.

    ``starts`` adds runs from other initial states: dicts with ``label``, ``theta``, ``q0``,
    ``dq0`` and the ``controller`` (which carries the observer's start), e.g. states on the
    boundary of the level set.

    A run that fails or needs more than ``max_steps`` cvodes steps is recorded as failed, and
    the design is then reported as "could not be validated by simulation".  With a local
    ``engine`` (:class:`~dob_design.engine.Engine`) the runs are its tasks, on forks of this
    process (each run is a function of its case alone: the summary is the same)."""
    start = time.perf_counter()
    model = problem.model
    rng = np.random.default_rng(seed)
    lo, hi = model.theta_box[:, 0], model.theta_box[:, 1]
    plants = [("actual", model.theta_actual), ("nominal", model.theta_nominal)]
    vertices = model.box_vertices()
    chosen = np.arange(len(vertices))
    if len(vertices) > max_vertices:
        inner = rng.choice(np.arange(1, len(vertices) - 1), max(0, max_vertices - 2),
                           replace=False)
        chosen = np.sort(np.concatenate([[0, len(vertices) - 1], inner]))
    plants += [(f"vertex {i}", vertices[i]) for i in chosen]
    plants += [(label, np.asarray(theta, dtype=float)) for label, theta in extra_plants]
    plants += [(f"random {i}", lo + (hi - lo) * rng.random(lo.size))
               for i in range(random_plants)]
    period = problem.closed_loop(problem.controller("ctc")).period
    if t_final is None:
        t_final = max(40.0, 2 * period) if period else 40.0
    loop = problem.closed_loop(controller if controller is not None
                               else problem.controller("dob", mu=mu))
    runs, envelope, t = [], None, None
    cases = [(label, theta, loop, problem.q0, problem.dq0) for label, theta in plants]
    cases += [(st["label"], np.asarray(st["theta"], dtype=float),
               problem.closed_loop(st["controller"]), st["q0"], st["dq0"]) for st in starts]
    tasks = [(case, t_final, max_steps) for case in cases]
    if engine is not None and engine.local:
        results = engine.map(_run_case, tasks, group="validation runs",
                             labels=[c[0] for c in cases],
                             progress=None if progress is None else
                             (lambda k, n, _: progress(k, n)))
    else:
        results = []
        for k, task in enumerate(tasks):
            results.append(_run_case(task))
            if progress is not None:
                progress(k + 1, len(cases))
    for (label, theta, *_), (summary, failed, error_norm, tr) in zip(cases, results):
        if failed is not None:
            runs.append({"label": label, "theta": np.asarray(theta).tolist(),
                         "steady_state_error": None, "max_error": None, "failed": failed})
            continue
        runs.append({"label": label, "theta": np.asarray(theta).tolist(),
                     "steady_state_error": summary["steady_state_error"],
                     "max_error": summary["max_error"]})
        envelope = error_norm if envelope is None else np.maximum(envelope, error_norm)
        t = tr
    ok = [r for r in runs if r["steady_state_error"] is not None]
    failed = len(runs) - len(ok)
    worst = max(ok, key=lambda r: r["steady_state_error"]) if ok else None
    idx = np.unique(np.linspace(0, t.size - 1, envelope_points).astype(int)) if t is not None \
        else np.array([], int)
    return {
        "mu": mu, "controller": loop.controller.name, "runs": len(runs), "failed_runs": failed,
        "t_final": t_final,
        "vertices": {"total": len(vertices), "simulated": int(chosen.size),
                     "selection": "all" if chosen.size == len(vertices)
                     else f"seeded random subset (seed {seed}) with both extreme corners"},
        "max_steady_state_error": worst["steady_state_error"] if worst else None,
        "worst_run": worst["label"] if worst else None,
        "within_eps": bool(worst is not None and failed == 0
                           and worst["steady_state_error"] <= problem.eps),
        "verdict": ("could not be validated by simulation: "
                    f"{failed} of {len(runs)} runs failed" if failed else
                    "every run within eps" if worst["steady_state_error"] <= problem.eps
                    else f"FAILED: the run '{worst['label']}' ends above eps"),
        "max_steps": max_steps,
        "starts": len(starts),
        "runs_detail": runs,
        "envelope": {"t": t[idx].tolist() if t is not None else [],
                     "max_error": envelope[idx].tolist() if envelope is not None else []},
        "time_s": time.perf_counter() - start,
    }


def _run_case(task):
    """One validation run (a task): its summary, or why it failed, with its error norm and
    time grid."""
    (label, theta, case_loop, q0, dq0), t_final, max_steps = task
    check_wall_clock()
    try:
        r = simulate(case_loop, t_final=t_final, plant=theta, q0=q0, dq0=dq0,
                     rtol=1e-8, atol=1e-10, dt=0.01, max_steps=max_steps)
    except SolverError as exc:
        return None, str(exc), None, None
    return r.error_summary(), None, r.error_norm, r.t


def simulated_limit(problem: Problem, mu0: float, cases_at, steps: int, t_final: float,
                    max_steps: int | None = 200_000, engine=None) -> dict:
    """The simulated limit of the loop: the largest mu at which every run of ``cases_at(mu)``
    meets eps (steady-state error <= eps), bracketed by bisection on simulation.  Evidence
    only, never certified: a falsifier of the certificate's mu* (which it must not undercut).

    From ``mu0`` (the certified mu*) mu grows by ``LIMIT_GROWTH[0]`` until a run misses eps or
    fails (at most ``LIMIT_GROWTH[1]`` times), then ``steps`` geometric bisections shrink the
    bracket [mu_lo, mu_hi]: every run meets eps at mu_lo, one misses it at mu_hi.
    ``cases_at(mu)`` gives the runs at mu as :func:`validate`'s cases (label, theta, loop, q0,
    dq0): the same plants and starts at every mu (seeded).  A run that fails (cvodes error or
    more than ``max_steps`` steps) counts as missing eps.

    Returns a JSON-ready dict: ``mu_simulated`` (= mu_lo, None when the loop misses eps at mu0
    already), ``mu_lo``, ``mu_hi`` (None when no run missed eps within the growth),
    ``bracketed``, ``runs`` (per mu), ``evaluations`` (mu, meets, worst error, failed runs),
    ``label`` "simulated".
    """
    start = time.perf_counter()
    evals = []

    def meets(mu):
        cases = cases_at(mu)
        tasks = [(case, t_final, max_steps) for case in cases]
        if engine is not None and engine.local:
            res = engine.map(_run_case, tasks, group="simulated limit",
                             labels=[f"{c[0]} at mu {mu:.4g}" for c in cases])
        else:
            res = [_run_case(t) for t in tasks]
        errs = [r[0]["steady_state_error"] for r in res if r[1] is None]
        failed = sum(r[1] is not None for r in res)
        worst = max(errs) if errs else None
        ok = failed == 0 and worst is not None and worst <= problem.eps
        evals.append({"mu": float(mu), "meets_eps": bool(ok), "worst_steady_state_error": worst,
                      "failed_runs": int(failed)})
        return ok, len(cases)

    ok, runs = meets(mu0)
    lo, hi = (float(mu0), None) if ok else (None, float(mu0))
    if ok:
        grow, times = LIMIT_GROWTH
        for _ in range(times):
            trial = lo * grow
            if meets(trial)[0]:
                lo = trial
            else:
                hi = trial
                break
        if hi is not None:
            for _ in range(steps):
                mid = math.sqrt(lo * hi)
                if meets(mid)[0]:
                    lo = mid
                else:
                    hi = mid
    return {"label": "simulated", "mu_simulated": lo, "mu_lo": lo, "mu_hi": hi,
            "bracketed": lo is not None and hi is not None, "runs": runs, "steps": steps,
            "eps": problem.eps, "t_final": t_final, "evaluations": evals,
            "note": "largest mu at which every simulated run meets eps (bisection on "
                    "simulation, seeded worst-case plants and starts): evidence, not certified",
            "time_s": time.perf_counter() - start}


def boundary_starts(ev, mu: float, count: int, weighted=()) -> list[dict]:
    """Seeded initial states on the boundary of Omega_l (V = e' P_e e + ||eta~||^2 / 2 = l),
    scaled into the ``weighted`` level sets too, each with a parameter-box vertex: the observer
    starts at eta(0) = eta*(0) + eta~(0)."""
    problem, n = ev.problem, ev.problem.model.n
    rng = ev.rng("boundary starts")
    P, l = ev.lyapunov.P_e, ev.l
    eta_star = ev.qss.function("eta_star_closed")
    vertices = problem.model.box_vertices()
    qr = problem.reference(0.0)
    out = []
    for k in range(count):
        e, eta_t = level_set_point(rng.normal(size=3 * n), P, l, weighted=weighted)
        theta = vertices[rng.integers(len(vertices))]
        eta0 = np.array(eta_star(0.0, e, np.zeros(n), theta)).ravel() + eta_t
        out.append({"label": f"boundary start {k}", "theta": theta,
                    "q0": qr[0] - e[:n], "dq0": qr[1] - e[n:],
                    "controller": problem.controller("dob", mu=mu, eta0=eta0)})
    return out


def loop_limit(ev, mu_star: float, worst, weighted, t_final, engine) -> dict:
    """The simulated limit of the loop above mu* (:func:`simulated_limit`) for the evidence
    ``ev`` of a certification: at every mu the same seeded runs, half from states on the
    boundary of the level sets (:func:`boundary_starts`, each with a box vertex), the rest the
    worst-case plants of the bounds ``worst`` and the actual plant from the problem's start."""
    problem, s = ev.problem, ev.settings
    n_start = (s.limit_runs + 1) // 2
    plants = ([("actual", problem.model.theta_actual)] + list(worst))[:s.limit_runs - n_start]

    def cases_at(mu):
        loop = problem.closed_loop(problem.controller("dob", mu=mu))
        out = [(label, np.asarray(theta, dtype=float), loop, problem.q0, problem.dq0)
               for label, theta in plants]
        out += [(st["label"], np.asarray(st["theta"], dtype=float),
                 problem.closed_loop(st["controller"]), st["q0"], st["dq0"])
                for st in boundary_starts(ev, mu, s.limit_runs - len(out), weighted)]
        return out

    return simulated_limit(problem, mu_star, cases_at, s.limit_steps, t_final,
                           max_steps=s.validation_max_steps, engine=engine)
