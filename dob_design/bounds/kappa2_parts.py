"""The kappa2 branch and bound cut into sub-domains (slabs of the period), as engine tasks.

A *job* is one certified maximum (:class:`PartsJob`); :func:`run_parts` runs the sub-domains of
several jobs as one list of tasks per round, so independent bounds (the K(rho) of a rho grid)
share the cores.  Every share, stop and prune uses numbers known before a sub-domain starts, so
the result does not depend on where, in which order or beside which other jobs the sub-domains
run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import types

import numpy as np

from ..errors import SolverError
from .branch_and_bound import BranchAndBoundResult, grid_boxes, maximize
from .kappa2_problem import Kappa2Problem

__all__ = ["PartsJob", "run_parts", "branch_and_bound_parts", "sub_domains", "part_task"]


def sub_domains(grid, parts: int) -> list[np.ndarray]:
    """The columns of the starting grid (:func:`~dob_design.bounds.branch_and_bound.grid_boxes`
    of ``grid``, t cells first) in ``parts`` slabs of consecutive t cells (fewer when the grid
    has fewer t cells): a fixed function of the grid and the count."""
    t_cells, per_t = int(grid[0]), int(np.prod(grid[1:], dtype=np.int64))
    k = max(1, min(int(parts), t_cells))
    cuts = [t_cells * i // k for i in range(k + 1)]
    return [np.arange(a * per_t, b * per_t) for a, b in zip(cuts[:-1], cuts[1:])]


def part_problem(task) -> Kappa2Problem:
    """The bound of a task: its own ``prob`` or one rebuilt from the problem's bytes (cached
    per process), with the calibration the driver measured (so every process agrees)."""
    if "prob" in task:
        return task["prob"]
    from ..engine import problem_from_bytes, worker_cache
    from ..quasi_steady_state import derive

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
        prob = Kappa2Problem(qss, types.SimpleNamespace(P_e=task["P"]), task["l"],
                             task["period"], task["c_MM"], use_c=task["use_c"])
        lo, hi = task["domain"]
        if not (np.array_equal(prob.lo, lo) and np.array_equal(prob.hi, hi)
                and prob.weight == task["fast_weight"]):
            raise SolverError("kappa2: the bound rebuilt from the problem does not match the "
                              "caller's (domain or level-set weight differ)")
        if not task["local_h"]:
            prob.local_h = None
        prob.local_h_ratio = task["local_h_ratio"]
        prob.split_curvature = None if curv is None else np.asarray(curv, dtype=float)
        prob.grid_cells = np.array(task["grid"], dtype=float)
        return prob
    return worker_cache(key, build)


def part_task(task) -> dict:
    """One sub-domain's branch and bound (a task: plain data in, plain data out)."""
    prob = part_problem(task)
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


@dataclasses.dataclass
class PartsJob:
    """One certified maximum over the grid ``grid`` of ``[lo, hi]`` in ``parts`` sub-domains
    with the work budget ``max_boxes``; ``common`` holds what every task of it carries."""

    common: dict
    lo: np.ndarray
    hi: np.ndarray
    grid: list
    parts: int
    max_boxes: int
    label: str = "kappa2"

    def __post_init__(self):
        self.L0, self.H0 = grid_boxes(self.lo, self.hi, self.grid)
        self.cols = sub_domains(self.grid, self.parts)

    def tasks(self, idx, budget) -> list[dict]:
        return [{**self.common, "L": self.L0[:, self.cols[i]], "H": self.H0[:, self.cols[i]],
                 "max_boxes": budget} for i in idx]


def _run(items, engine):
    """``[part_task(t) for t, _ in items]`` here or as the engine's tasks."""
    if not items:
        return []
    tasks = [t for t, _ in items]
    if engine is None:
        return [part_task(t) for t in tasks]
    return engine.map(part_task, tasks, group="kappa2 branch and bound",
                      labels=[lab for _, lab in items])


def run_parts(jobs: list[PartsJob], engine=None) -> list[tuple[BranchAndBoundResult, list]]:
    """Certified maxima of several jobs, each over its sub-domains (:func:`sub_domains`).

    Every sub-domain starts from its cells of the grid, prunes against the incumbent (the
    sampled maximum, attained) and stops at the gap ``rtol`` relative to the best value it
    knows, or on its work budget.  Round 1 gives each sub-domain an equal share of its job's
    ``max_boxes``; round 2 runs again, from the start, every sub-domain that spent its share
    without converging, with an equal share of the budget the first round left (when that is
    larger than the first share), so at most ``max_boxes`` boxes are evaluated per job.  The
    sub-domains of all jobs form one task list per round.  Returns, per job, a
    :class:`BranchAndBoundResult` (the max of the upper bounds and of the values attained)
    and a JSON-ready list of the sub-domains (their upper bounds, boxes, rounds).
    """
    shares = [max(1, int(j.max_boxes) // len(j.cols)) for j in jobs]
    items = [(t, f"{j.label} sub-domain {i} round 1")
             for j, s in zip(jobs, shares) for i, t in zip(range(len(j.cols)),
                                                         j.tasks(range(len(j.cols)), s))]
    flat = iter(_run(items, engine))
    results = [[next(flat) for _ in j.cols] for j in jobs]
    rounds = [[1] * len(j.cols) for j in jobs]
    spent = [sum(r["boxes"] for r in rs) for rs in results]
    again = []
    for jn, (j, rs, s) in enumerate(zip(jobs, results, shares)):
        redo = [i for i, r in enumerate(rs) if not r["converged"]]
        if redo:
            extra = (int(j.max_boxes) - spent[jn]) // len(redo)
            if extra > s:
                again += [(jn, i, t) for i, t in zip(redo, j.tasks(redo, extra))]
    out2 = _run([(t, f"{jobs[jn].label} sub-domain {i} round 2") for jn, i, t in again], engine)
    for (jn, i, _), r in zip(again, out2):
        spent[jn] += r["boxes"]
        results[jn][i] = r
        rounds[jn][i] = 2
    return [_assemble(j, rs, rd, sp) for j, rs, rd, sp in zip(jobs, results, rounds, spent)]


def _assemble(job: PartsJob, results, rounds, spent):
    upper = max(r["upper"] for r in results)
    top = max(range(len(results)), key=lambda i: results[i]["best"])
    best = results[top]["best"]
    gap = (upper - best) / abs(best) if best != 0 else (np.inf if upper > best else 0.0)
    res = BranchAndBoundResult(upper=upper, best=best, best_point=results[top]["best_point"],
                               gap=gap, boxes=int(spent),
                               iterations=sum(r["iterations"] for r in results),
                               converged=all(r["converged"] for r in results),
                               time_s=sum(r["time_s"] for r in results),
                               max_boxes=int(job.max_boxes))
    per_t = max(1, job.H0.shape[1] // int(job.grid[0]))
    info = [{"t_cells": [int(c[0] // per_t), int(c[-1] // per_t) + 1],
             "upper": r["upper"], "boxes": r["boxes"], "converged": r["converged"],
             "round": rnd} for c, r, rnd in zip(job.cols, results, rounds)]
    if all(r.get("partition") is not None for r in results):
        res.partition = {"lo": np.asarray(job.lo, dtype=float),
                         "hi": np.asarray(job.hi, dtype=float),
                         "grid": [int(g) for g in job.grid],
                         "parts": [{"cols": [int(c[0]), int(c[-1]) + 1], **r["partition"]}
                                   for c, r in zip(job.cols, results)]}
    return res, info


def branch_and_bound_parts(common: dict, lo, hi, grid, parts: int, max_boxes: int,
                           engine=None, label: str = "kappa2"):
    """:func:`run_parts` of one job."""
    return run_parts([PartsJob(common, lo, hi, grid, parts, max_boxes, label)], engine)[0]
