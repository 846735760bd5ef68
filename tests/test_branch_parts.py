"""The sub-domain rounds of dob_design.bounds.parts on a closed-form objective:
f(t, x) = t - x^2 over [0, 3] x [-1, 1] (maximum 3 at t = 3, x = 0), bounded exactly over a
box by hi_t - mig(x)^2.  The slabs t < 2 are pruned against the incumbent at once; the slab
[2, 3] needs many boxes to reach a tiny gap, so it runs again in round 2 with the budget the
others left."""

import types

import numpy as np

from dob_design.bounds.parts import PartsJob, run_parts
from dob_design.engine import Engine


def _job(rtol, max_boxes, label):
    def upper(L, H):
        mig = np.maximum(np.maximum(L[1], -H[1]), 0.0)
        return H[0] - mig**2

    def attained(L, H):
        C = 0.5 * (L + H)
        return C[0] - C[1] ** 2, C

    prob = types.SimpleNamespace(lo=np.array([0.0, -1.0]), hi=np.array([3.0, 1.0]))
    common = {"upper": upper, "attained": attained, "rtol": rtol, "batch": 4, "scale": None,
              "attain_fraction": 1.0, "incumbent": (2.5, np.array([2.5, 0.0])), "grid": [3, 2]}
    return PartsJob(common, prob.lo, prob.hi, [3, 2], 3, max_boxes, label)


def test_round_two_and_jobs_together_on_forked_processes():
    jobs = [(1e-7, 600, "a"), (1e-3, 300, "b")]
    alone = [run_parts([_job(*j)])[0] for j in jobs]
    engine = Engine(processes=2)
    together = run_parts([_job(*j) for j in jobs], engine)
    for (ra, ia), (rb, ib) in zip(alone, together):
        assert (ra.upper, ra.best, ra.boxes, ra.converged) == (rb.upper, rb.best, rb.boxes,
                                                               rb.converged)
        assert ia == ib
        assert [p["claims"].tobytes() for p in ra.partition["parts"]] == \
            [p["claims"].tobytes() for p in rb.partition["parts"]]
    res, info = alone[0]
    # the exact maximum is enclosed; the pruned slabs converged in round 1 on their own boxes
    assert res.best <= 3.0 <= res.upper
    assert [d["round"] for d in info] == [1, 1, 2] and info[0]["converged"] and info[1]["converged"]
    assert info[2]["boxes"] > 600 // 3 and res.boxes <= 600 + 2 * 4
    # round 2 of job "a" and round 1 of both ran as engine tasks, in the order of the jobs
    labels = [t["label"] for t in engine.tasks]
    assert labels[:6] == [f"{j} sub-domain {i} round 1" for j in "ab" for i in range(3)]
    assert "a sub-domain 2 round 2" in labels
