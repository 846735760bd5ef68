"""kappa2 = max ||d/dt eta*|| over one period, Omega_l and the parameter box (Theorem 2).

Sampled by seeded vectorised sampling biased to the boundary V = l and the box vertices, then
multi-start IPOPT; certified by branch and bound over (t, e) with affine arithmetic (first-order
Taylor forms with rigorous remainders) of the structured objective of
:class:`~dob_design.bounds.kappa2_problem.Kappa2Problem`, evaluated by C code generated from the
CasADi instruction lists and compiled at run time (numpy fallback), on sub-domains of the
period (:mod:`dob_design.bounds.parts`).  :func:`kappa2_bounds` certifies several
maxima (e.g. the K(rho) of a rho grid) with one task list per round, so they share the cores.
"""

from __future__ import annotations

import time

import numpy as np

from ..lyapunov import ErrorLyapunov
from ..quasi_steady_state import QuasiSteadyState
from ..rigorous.compiled import BUILD_LOG
from .arrays import batched
from .constants import Bound
from .kappa2_parts import kappa2_objective
from .parts import PartsJob, branch_and_bound_parts, run_parts, sub_domains
from .kappa2_problem import Kappa2Problem, level_set_samples

__all__ = ["kappa2_bound", "kappa2_bounds", "kappa2_sampled", "sub_domains",
           "branch_and_bound_parts", "level_set_samples", "Kappa2Problem", "PARTS",
           "initial_splits", "evaluator_note"]

#: Sub-domains of every kappa2 branch and bound (the default of Settings.kappa2_parts), and
#: the least box budget of one (Settings.kappa2_part_boxes).
PARTS = 8
PART_BOXES = 125_000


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
                 parts=PARTS, engine=None, part_boxes=PART_BOXES, frame=None) -> Bound:
    """kappa2 = max ||d/dt eta*|| over one period of t, Omega_l and the parameter box.

    ``c_MM`` is the certified bound of ||M^-1 M_bar|| (:func:`inertia_ratio_norm_bound`).
    ``use_c`` False forces the numpy implementation of the affine arithmetic (same bound).
    ``_upper_hook`` (testing only) wraps the box bound, e.g. to check that a broken bound is
    caught by the consistency checks (certified None with a reason).

    The branch and bound runs on ``parts`` sub-domains of the starting grid (slabs of t cells,
    :func:`sub_domains`; fewer when each would get less than ``part_boxes`` of the budget: a
    small budget is best spent by one best-first search), each pruned against the sampled
    maximum and stopped at the same gap (:func:`~dob_design.bounds.parts.run_parts`).
    With a local ``engine`` (:class:`~dob_design.engine.Engine`, in this process or its forks)
    the sub-domains are its tasks on this very bound; with a cluster engine each task rebuilds
    the bound from the problem (``qss`` must then be ``derive(problem)``, with its level-set
    weight ``fast_weight``; a rebuilt bound over another domain is refused); without one they
    run here.  Either way the result depends on the inputs only.  ``frame`` (A, B, s_minus):
    ``qss`` is the quasi-steady state in that constant frame of the inertia metric
    (:func:`~dob_design.bounds.metric_kappa2.frame_problem`; s_minus None: without the
    majorant), which a cluster's tasks rebuild; (A, B, s_minus, part): the ``drift`` or
    ``size`` problem of the torque form (:func:`~dob_design.bounds.metric_torque.torque_problems`);
    ("cholesky", s_minus): the Cholesky form's problem
    (:func:`~dob_design.bounds.metric_cholesky.cholesky_qss`).
    """
    return kappa2_bounds([dict(qss=qss, lyap=lyap, l=l, period=period, c_MM=c_MM, rng=rng,
                               samples=samples, starts=starts, rtol=rtol, max_boxes=max_boxes,
                               batch=batch, use_c=use_c, attain_fraction=attain_fraction,
                               _upper_hook=_upper_hook, parts=parts, part_boxes=part_boxes,
                               frame=frame)],
                         engine)[0]


def kappa2_bounds(specs: list[dict], engine=None) -> list[Bound]:
    """:func:`kappa2_bound` of each dict of arguments in ``specs`` (all but ``engine``), the
    sub-domains of all of them run as one task list per round: the same Bounds as one call
    each, in less time on several cores."""
    jobs = [_prepare(engine=engine, **s) for s in specs]
    live = [j for j in jobs if not isinstance(j, Bound)]
    results = iter(run_parts([j["job"] for j in live], engine))
    return [j if isinstance(j, Bound) else _finish(j, *next(results)) for j in jobs]


def _prepare(qss, lyap, l, period, c_MM, rng, samples=100000, starts=8, rtol=0.03,
             max_boxes=4_000_000, batch=8192, use_c=True, attain_fraction=0.25,
             _upper_hook=None, parts=PARTS, engine=None, part_boxes=PART_BOXES, frame=None):
    """Sampling, IPOPT and the calibration of one kappa2 bound, and its branch-and-bound job
    (a dict), or the Bound itself when there is nothing to branch on."""
    start = time.perf_counter()
    if period is None:
        return Bound("kappa2", "max", np.nan, None, "none", {}, reason="the reference and the "
                     "disturbance share no period, so t cannot be reduced to a bounded interval")
    if c_MM.certified is None:
        return Bound("kappa2", "max", np.nan, None, "none", {},
                     reason="||M^-1 M_bar|| could not be certified")
    prob = Kappa2Problem(qss, lyap, l, float(period), c_MM.certified, use_c=use_c)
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
    grid = initial_splits(prob, boxes=max_boxes)
    prob.grid_cells = np.array(grid, dtype=float)
    common = {"rtol": rtol, "batch": batch, "scale": scale, "attain_fraction": attain_fraction,
              "incumbent": (best_s, np.asarray(best_pt, dtype=float)), "grid": list(grid),
              "build": kappa2_objective}
    if engine is None or engine.local:
        common["prob"], common["upper"] = prob, upper
    else:
        common.update(problem=engine.problem_bytes(qss.problem), P=np.asarray(prob.P), l=l,
                      fast_weight=prob.weight, domain=(prob.lo, prob.hi),
                      period=float(period), c_MM=float(c_MM.certified), use_c=use_c,
                      local_h=prob.local_h is not None, hook=_upper_hook,
                      local_h_ratio=prob.local_h_ratio, split_curvature=prob.split_curvature,
                      frame=_task_frame(frame))
    parts = max(1, min(int(parts), int(max_boxes) // max(1, int(part_boxes))))
    job = PartsJob(common, prob.lo, prob.hi, grid, parts, max_boxes, label=f"kappa2 l={l:.6g}")
    return {"job": job, "prob": prob, "upper": upper, "best_s": best_s, "best_pt": best_pt,
            "starts_x": starts_x, "samples": samples, "starts": starts, "qss": qss,
            "t_sample": t_sample, "t_polish": t_polish, "c_MM": float(c_MM.certified),
            "l": float(l), "period": float(period), "own_s": time.perf_counter() - start}


def _task_frame(frame):
    """A frame of the inertia metric as a cluster's task carries it: the matrices of a
    constant frame (A, B, ...) as float arrays, a tagged one (("cholesky", s_minus)) as it is."""
    if frame is None or isinstance(frame[0], str):
        return frame
    return (*(np.asarray(m, dtype=float) for m in frame[:2]), *frame[2:])


def _finish(j: dict, res, part_info) -> Bound:
    """The Bound of a prepared job from its branch-and-bound result."""
    start = time.perf_counter()
    prob, upper, best_s, best_pt, starts_x = (j[k] for k in ("prob", "upper", "best_s",
                                                             "best_pt", "starts_x"))
    n = prob.n
    if res.best > best_s:
        best_s, best_pt = res.best, res.best_point
        polished, polished_pt = prob.polish(best_pt[:, None])  # refine the branch-and-bound point
        if polished > best_s:
            best_s, best_pt = polished, polished_pt
    details = {"boxes": res.boxes, "max_boxes": res.max_boxes, "converged": res.converged,
               "note": res.note(),
               "samples": j["samples"], "ipopt_starts": j["starts"], "sampling_s": j["t_sample"],
               "polish_s": j["t_polish"], "branch_and_bound_s": res.time_s,
               "boxes_per_s": res.boxes / max(res.time_s, 1e-9), "bound": prob.method,
               "compiled": prob.compiled, "evaluator": evaluator_note(prob.compiled),
               "local_H_bound": prob.local_h is not None,
               "local_H_ratio": prob.local_h_ratio,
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
    method += "".join(f"; {p}" for p in getattr(j["qss"], "proofs", ()))
    time_s = j["own_s"] + res.time_s + time.perf_counter() - start
    if reason is not None:
        return Bound("kappa2", "max", best_s, None, method, prob.worst_case(best_pt),
                     reason=reason, time_s=time_s, details=details)
    certified = max(res.upper, best_s)
    partition = None if res.partition is None else {
        "objective": "kappa2", "l": j["l"], "weight": prob.weight,
        "c_MM": j["c_MM"], "period": j["period"], **res.partition}
    return Bound("kappa2", "max", best_s, certified, method, prob.worst_case(best_pt),
                 time_s=time_s, details=details, partition=partition)


def initial_splits(prob: Kappa2Problem, cells_per_second=1.0, total=10240,
                   boxes: int | None = None):
    """Starting grid for kappa2 (the root box is far too wide for affine arithmetic to say
    anything): the period cut into one-second cells, each error axis into at most the most
    cells of 4, 3, 2 that keep the grid within ``total`` cells, fewer where the bound grows
    less over an error cell than over a time cell (:func:`_error_cells`), and the time cells
    then multiplied (up to 4 times) while the grid stays within ``total``: [40, 4, 4, 4, 4]
    at most for the paper's arm, [160, 1, 1, 1, 1] for its K(rho) at rho <= 0.01, whose e
    ranges are 0.0004 to 0.08 rad wide (measured, K(1e-4) at a 2 % gap: 208 boxes to
    3.429, against 68,474 boxes to 3.526 at 5 % from [40, 4, 4, 4, 4]);
    [80, 2, ..., 2] for a 3-link arm over a 20 s period (measured there: kappa2 certified 111
    in 30 s, against 542 from [20, 4, ..., 4]). Where not every error axis can be halved
    within ``total`` (a 6-joint arm), only the steepest are (:func:`_halved_axes`), within a
    quarter of the work budget ``boxes`` when that is smaller: each starting cell costs a box
    bound, milliseconds on such an arm. A budget ``boxes`` below ``total`` is the grid's total
    (a work budget is the most boxes a search evaluates: the grid must not spend more)."""
    t_cells = max(1, int(np.ceil(prob.period * cells_per_second)))
    m = 2 * prob.n
    if boxes is not None:
        total = max(1, min(int(total), int(boxes)))
    if t_cells * 2**m > total:
        room = total if boxes is None else max(t_cells, min(total, int(boxes) // 4))
        return [t_cells] + _halved_axes(prob, m, max(0, int(np.log2(room // t_cells))))
    per_axis = next((k for k in (4, 3) if t_cells * k**m <= total), 2)
    cells = _error_cells(prob, t_cells, per_axis)
    t_cells *= int(np.clip(total // (t_cells * int(np.prod(cells))), 1, 4))
    return [t_cells] + cells


def _error_cells(prob: Kappa2Problem, t_cells: int, per_axis: int) -> list[int]:
    """Cells per error axis: per error axis j the fewest of 1..``per_axis`` cells whose
    second-order growth of the box bound over a cell, a_j (w_j / c_j)^2 (``split_curvature``
    by :meth:`Kappa2Problem.calibrate_splits`, w_j the axis's width), is at most a time cell's,
    a_t (w_t / t_cells)^2; ``per_axis`` on every axis without a calibration. Steers the search
    only; every grid covers the domain."""
    m = 2 * prob.n
    curv = prob.split_curvature
    if curv is None:
        return [per_axis] * m
    width = prob.hi - prob.lo
    t_score = curv[0] * (width[0] / t_cells) ** 2
    return [next((c for c in range(1, per_axis) if curv[1 + j] * (width[1 + j] / c) ** 2
                  <= t_score), per_axis) for j in range(m)]


def _halved_axes(prob: Kappa2Problem, m: int, k: int) -> list[int]:
    """Cells per error axis when not every axis can be halved within the grid's total (the
    12 error axes of a 6-joint arm): the ``k`` axes with the largest second-order growth of
    the box bound over their width (``split_curvature`` a_j (hi_j - lo_j)^2, measured by
    :meth:`Kappa2Problem.calibrate_splits`; the widest axes without it) get 2 cells, the
    others 1.  Steers the search only; every grid covers the domain."""
    width = (prob.hi - prob.lo)[1:]
    curv = prob.split_curvature
    score = width**2 * (np.ones(m) if curv is None else np.asarray(curv)[1:] + 1e-300)
    top = set(np.argsort(-score, kind="stable")[:min(k, m)].tolist())
    return [2 if j in top else 1 for j in range(m)]


def kappa2_sampled(qss: QuasiSteadyState, lyap: ErrorLyapunov, l: float, period: float,
                   rng, samples: int) -> float:
    """The largest ||d/dt eta*|| at ``samples`` seeded feasible points of one period, the level
    set {e' P_e e + (w/2) ||eta~||^2 <= l} (w = ``qss.fast_weight``) and the parameter box: a
    value attained, not a bound (the cheap estimate the level-set weight is chosen on)."""
    model = qss.problem.model
    lo, hi = model.theta_box[:, 0], model.theta_box[:, 1]
    t, e, eta, theta = level_set_samples(rng, samples, float(period), lyap.P_e, l,
                                         float(qss.fast_weight), lo, hi)
    (f,) = batched(qss.function("eta_star_dot"), {})(t.reshape(1, -1), e, eta, theta)
    return float(np.sqrt((f**2).sum(axis=0)).max())
