"""A branch and bound cut into fixed sub-domains of its starting grid, run as engine tasks.

Every certified maximum of the package that searches from a starting grid (kappa2 and K(rho),
the inertia ratio's kappa1, ||M^-1 M_bar|| and kappa3, the metric's lambda_min, lambda_max and
beta) is a *job* (:class:`PartsJob`): the grid, cut into slabs of consecutive cells
(:func:`sub_domains`), each slab one task of :func:`part_task`, the results combined by
:func:`run_parts` (the max of the upper bounds and of the values attained).  :func:`run_parts`
runs the sub-domains of several jobs as one list of tasks per round, so independent bounds
share the cores.  Every share, stop and prune uses numbers known before a sub-domain starts,
so the result does not depend on where, in which order or beside which other jobs the
sub-domains run: the certificate is the same in this process, on its forks and on a cluster.

A task carries its objective in one of two ways: on a local engine (this process or its
forks) the functions themselves (``upper``, ``attained``), on a cluster plain data from which
``build(task)`` (a module-level function) rebuilds them in the worker (:func:`objective`,
cached per process; :class:`Tasks` chooses).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .branch_and_bound import BranchAndBoundResult, grid_boxes, maximize

__all__ = ["PartsJob", "Tasks", "run_parts", "branch_and_bound_parts", "sub_domains",
           "lead_axes", "part_task", "objective"]


def lead_axes(grid, parts: int) -> int:
    """The fewest leading axes of ``grid`` with at least ``parts`` cells together (all of them
    when the grid has fewer cells): the slabs of :func:`sub_domains` are cut along them."""
    cells = 1
    for k, g in enumerate(grid, 1):
        cells *= int(g)
        if cells >= parts:
            return k
    return len(grid)


def sub_domains(grid, parts: int, axes: int = 1) -> list[np.ndarray]:
    """The columns of the starting grid (:func:`~dob_design.bounds.branch_and_bound.grid_boxes`
    of ``grid``, the last axis varying fastest) in ``parts`` slabs of consecutive cells of its
    first ``axes`` axes (fewer when those have fewer cells; kappa2: ``axes=1``, slabs of t
    cells): a fixed function of the grid, the count and ``axes``."""
    lead = int(np.prod(grid[:axes], dtype=np.int64))
    per = int(np.prod(grid[axes:], dtype=np.int64))
    k = max(1, min(int(parts), lead))
    cuts = [lead * i // k for i in range(k + 1)]
    return [np.arange(a * per, b * per) for a, b in zip(cuts[:-1], cuts[1:])]


@dataclasses.dataclass(frozen=True)
class Tasks:
    """Where, and in how many sub-domains, a branch and bound runs: on ``engine``
    (:class:`~dob_design.engine.Engine`; None: in this process) in at most ``parts``
    sub-domains, fewer when each would get a work budget below ``part_boxes`` boxes (a small
    budget is best spent by one best-first search).  ``problem``: the problem the model of the
    bound comes from, which a cluster's workers rebuild it from."""

    engine: object = None
    parts: int = 1
    part_boxes: int = 1
    problem: object = None

    def count(self, max_boxes: int) -> int:
        """The number of sub-domains of a search with the budget ``max_boxes``."""
        return max(1, min(int(self.parts), int(max_boxes) // max(1, int(self.part_boxes))))

    @property
    def remote(self) -> bool:
        """Whether the tasks run on a cluster (their objective must then be rebuilt there)."""
        return self.engine is not None and not self.engine.local

    def carry(self, build, upper, attained, **data) -> dict:
        """What every task of a job carries of its objective: the functions on a local engine;
        on a cluster, ``build`` and the plain ``data`` it rebuilds them from (with the
        problem's bytes as ``problem``)."""
        if not self.remote:
            return {"build": build, "upper": upper, "attained": attained}
        if self.problem is None:
            from ..errors import InputError

            raise InputError("engine", "a bound run on a cluster needs the problem it "
                             "belongs to")
        return {"build": build, "problem": self.engine.problem_bytes(self.problem), **data}


def objective(task, key, rebuild):
    """(upper, attained) of a task: its own functions, or ``rebuild(task)`` once per process
    and ``key(task)`` (a tuple of the task's plain data; the problem's hash is added)."""
    if "upper" in task:
        return task["upper"], task["attained"]
    import hashlib

    from ..engine import worker_cache

    return worker_cache((hashlib.sha256(task["problem"]).hexdigest(),) + tuple(key(task)),
                        lambda: rebuild(task))


def part_task(task) -> dict:
    """One sub-domain's branch and bound (a task: plain data in, plain data out)."""
    upper, attained = task["build"](task) if "build" in task else (task["upper"],
                                                                   task["attained"])
    lo = np.asarray(task["lo"], dtype=float)
    res = maximize(upper, attained, lo, task["hi"], rtol=task["rtol"],
                   max_boxes=task["max_boxes"], batch=task["batch"],
                   split=task.get("split", np.ones(lo.size, bool)), boxes=(task["L"], task["H"]),
                   scale=task["scale"], attain_fraction=task["attain_fraction"],
                   incumbent=task["incumbent"], record=task.get("record", True))
    return {"upper": res.upper, "best": res.best, "best_point": res.best_point,
            "boxes": res.boxes, "iterations": res.iterations, "converged": res.converged,
            "time_s": res.time_s, "partition": res.partition}


@dataclasses.dataclass
class PartsJob:
    """One certified maximum over the grid ``grid`` of ``[lo, hi]`` in ``parts`` sub-domains
    (slabs of its first ``axes`` axes; None: :func:`lead_axes`) with the work budget
    ``max_boxes``; ``common`` holds what every task of it carries (:func:`part_task`: the
    objective, ``rtol``, ``batch``, ``scale``, ``attain_fraction``, ``incumbent``, and
    optionally ``split`` and ``record``).  ``group``: the engine's name of its tasks."""

    common: dict
    lo: np.ndarray
    hi: np.ndarray
    grid: list
    parts: int
    max_boxes: int
    label: str = "kappa2"
    axes: int | None = 1
    group: str = "kappa2 branch and bound"

    def __post_init__(self):
        if self.axes is None:
            self.axes = lead_axes(self.grid, self.parts)
        self.L0, self.H0 = grid_boxes(self.lo, self.hi, self.grid)
        self.cols = sub_domains(self.grid, self.parts, self.axes)

    def tasks(self, idx, budget) -> list[dict]:
        return [{**self.common, "lo": self.lo, "hi": self.hi, "L": self.L0[:, self.cols[i]],
                 "H": self.H0[:, self.cols[i]], "max_boxes": budget} for i in idx]


def _run(items, engine):
    """``[part_task(t) for t, _, _ in items]`` here or as the engine's tasks."""
    if not items:
        return []
    tasks = [t for t, _, _ in items]
    if engine is None:
        return [part_task(t) for t in tasks]
    groups = {g for _, _, g in items}
    return engine.map(part_task, tasks, group=groups.pop() if len(groups) == 1
                      else "branch and bound", labels=[lab for _, lab, _ in items])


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
    items = [(t, f"{j.label} sub-domain {i} round 1", j.group)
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
    out2 = _run([(t, f"{jobs[jn].label} sub-domain {i} round 2", jobs[jn].group)
                 for jn, i, t in again], engine)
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
    per = max(1, int(np.prod(job.grid[job.axes:], dtype=np.int64)))
    name = "t_cells" if job.axes == 1 and job.group.startswith("kappa2") else "cells"
    info = [{name: [int(c[0] // per), int(c[-1] // per) + 1],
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
                           engine=None, label: str = "kappa2", axes: int | None = 1,
                           group: str = "kappa2 branch and bound"):
    """:func:`run_parts` of one job."""
    return run_parts([PartsJob(common, lo, hi, grid, parts, max_boxes, label, axes, group)],
                     engine)[0]
