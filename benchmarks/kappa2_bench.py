"""Benchmark of the kappa2 bound on the paper's example, on work budgets.

Prints, per box budget (250k, 500k, 1M by default): boxes evaluated, wall time of the branch
and bound, boxes/s, sampled and certified kappa2 and the gap reached (the search stops early at
the gap target ``--rtol``, default 0.03); then the cost of the box bound alone per box (affine
forms, local bound of ||H||, vertex kernel; C and numpy).

    .venv/bin/python benchmarks/kappa2_bench.py [boxes ...] [--rtol=0.03] [--numpy]

Set DOB_DESIGN_THREADS=1 to measure one thread (the certified values do not change).
"""

import sys
import time

import numpy as np

from dob_design.bounds import inertia_ratio_norm_bound, kappa2_bound
from dob_design.bounds import kappa2 as K2
from dob_design.lyapunov import error_lyapunov
from dob_design.problem import paper_problem
from dob_design.rigorous.affine import box_form_inputs
from dob_design.quasi_steady_state import derive

L_PAPER = 2.735927708164806  # the tool's level set for this example


def main(argv):
    use_c = "--numpy" not in argv
    rtol = next((float(a.split("=", 1)[1]) for a in argv if a.startswith("--rtol=")), 0.03)
    budgets = [int(float(a)) for a in argv if not a.startswith("--")] or [250_000, 500_000,
                                                                          1_000_000]
    p = paper_problem()
    qss = derive(p)
    lyap = error_lyapunov(p.Kp, p.Kd)
    c = inertia_ratio_norm_bound(p.model, np.random.default_rng(0))
    print(f"||M^-1 M_bar||: sampled {c.sampled:.6g} certified {c.certified:.6g}")
    print(f"{'budget':>9} {'boxes':>9} {'B&B s':>7} {'boxes/s':>9} {'sampled':>9} "
          f"{'certified':>10} {'gap':>8} {'conv':>5}")
    for nb in budgets:
        k = kappa2_bound(qss, lyap, L_PAPER, 40.0, c, np.random.default_rng(0), max_boxes=nb,
                         rtol=rtol, use_c=use_c)
        d = k.details
        gap = k.certified / k.sampled - 1 if k.certified is not None else float("nan")
        print(f"{nb:9d} {d['boxes']:9d} {d['branch_and_bound_s']:7.1f} {d['boxes_per_s']:9.0f} "
              f"{k.sampled:9.4f} {k.certified if k.certified is not None else float('nan'):10.4f}"
              f" {gap:8.4f} {str(d['converged']):>5}", flush=True)
    prob = K2.Kappa2Problem(qss, lyap, L_PAPER, 40.0, c.certified, use_c=use_c)
    rng = np.random.default_rng(1)
    N = 16384
    t, e, eta, th = prob.samples(rng, N)
    y = np.concatenate([t[None], e])
    r = np.full_like(y, 0.01)
    C, R = box_form_inputs(y - r, y + r)

    def per_box(f, reps=3):
        f()
        t0 = time.perf_counter()
        for _ in range(reps):
            f()
        return (time.perf_counter() - t0) / reps / N * 1e6

    if prob.compiled:
        print(f"affine forms of g (C): {per_box(lambda: prob.g_aa.raw(C, R)):.2f} us/box")
        print(f"affine forms of D (C): {per_box(lambda: prob.d_aa.raw(C, R)):.2f} us/box")
        if prob.local_h is not None:
            df = prob.d_aa.raw(C, R)
            print(f"local bound of ||H|| (C, one box): "
                  f"{per_box(lambda: prob.local_h.bound(C, R, df)):.2f} us/box")
    for name, numpy in (("C", False), ("numpy", True)):
        if name == "C" and not prob.compiled:
            continue
        us = per_box(lambda: prob.upper(y - r, y + r, numpy=numpy, scores=True), reps=1)
        print(f"box bound alone ({name}): {1e6 / us:,.0f} boxes/s")


if __name__ == "__main__":
    main(sys.argv[1:])
