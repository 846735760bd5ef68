"""The kappa2 branch and bound cut into sub-domains (slabs of the period), as engine tasks.

The sub-domains, their rounds and their combination are those of every branch and bound
(:mod:`dob_design.bounds.parts`); this module rebuilds the kappa2 bound of a task in a
cluster's worker (:func:`part_problem`, :func:`kappa2_objective`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import types

import numpy as np

from ..errors import SolverError
from .kappa2_problem import Kappa2Problem
from .parts import PartsJob, branch_and_bound_parts, part_task, run_parts, sub_domains

__all__ = ["PartsJob", "run_parts", "branch_and_bound_parts", "sub_domains", "part_task",
           "part_problem", "kappa2_objective"]


def part_problem(task) -> Kappa2Problem:
    """The bound of a task: its own ``prob`` or one rebuilt from the problem's bytes (cached
    per process), with the calibration the driver measured (so every process agrees).  A task
    with a ``frame`` (A, B, s_minus) bounds the quasi-steady state in that constant frame of
    the inertia metric (:func:`~dob_design.bounds.metric_kappa2.metric_qss`, level-set weight
    ``fast_weight``; the majorant problem where s_minus is not None), one with (A, B, s_minus,
    part, D_cap) the torque form's ``part`` (:mod:`~dob_design.bounds.metric_torque`), one with
    ("cholesky", s_minus) the Cholesky form's (:mod:`~dob_design.bounds.metric_cholesky`), else
    the Euclidean one with the weight ``fast_weight``."""
    if "prob" in task:
        return task["prob"]
    from ..engine import problem_from_bytes, worker_cache
    from ..quasi_steady_state import derive

    curv = task["split_curvature"]
    frame = task.get("frame")
    key = ("kappa2", hashlib.sha256(task["problem"]).hexdigest(), task["P"].tobytes(),
           task["l"], task["fast_weight"], task["period"], task["c_MM"], task["use_c"],
           task["local_h"], None if frame is None else tuple(frame) if isinstance(frame[0], str)
           else (b"".join(np.asarray(m, dtype=float).tobytes() for m in frame[:2]),
                 *frame[2:]),
           None if curv is None else np.asarray(curv).tobytes(), tuple(task["grid"]))

    def build():
        problem = problem_from_bytes(task["problem"])
        if frame is not None and isinstance(frame[0], str):
            from .metric_cholesky import cholesky_qss

            qss = cholesky_qss(derive(problem), task["fast_weight"], frame[1])
        elif frame is not None and len(frame) > 3:
            from .metric_torque import TORQUE_PROBLEMS, torque_problems

            made, why = torque_problems(derive(problem), np.asarray(frame[0], dtype=float),
                                        task["fast_weight"], frame[2], d_cap=frame[4])
            if made is None:
                raise SolverError(f"kappa2: the torque form's problem: {why}")
            qss = made[TORQUE_PROBLEMS.index(frame[3])]
        elif frame is not None:
            from .metric_kappa2 import metric_qss

            A, B = (np.asarray(m, dtype=float) for m in frame[:2])
            qss = metric_qss(derive(problem, precondition=A), A, B, task["fast_weight"],
                             frame[2])
        elif task["fast_weight"] != 1.0:
            qss = dataclasses.replace(derive(problem), fast_weight=task["fast_weight"])
        else:
            qss = derive(problem)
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


def kappa2_objective(task):
    """(upper, attained) of a kappa2 task (:func:`~dob_design.bounds.parts.part_task`): its
    own box bound, or that of the bound rebuilt by :func:`part_problem`."""
    prob = part_problem(task)
    upper = task.get("upper")
    if upper is None:
        upper = ((lambda L, H: prob.upper(L, H, scores=True)) if prob.method == "affine"
                 else prob.upper)
        if task.get("hook") is not None:
            upper = task["hook"](upper)
    return upper, prob.attained
