"""Benchmark of the kappa2 bound on the paper's example.

Prints, per time budget (10, 30, 60 s by default): branch-and-bound boxes/s, wall time and
certified/sampled; then evaluations/s of the exact d/dt eta* (vectorised CasADi map) and of
the box bound alone (affine arithmetic, C and numpy).

    /work/venv/bin/python benchmarks/kappa2_bench.py [budget ...] [--numpy]
"""

import sys
import time

import numpy as np

from dob_design.bounds import inertia_ratio_norm_bound, kappa2_bound
from dob_design.bounds import kappa2 as K2
from dob_design.lyapunov import error_lyapunov
from dob_design.problem import paper_problem
from dob_design.quasi_steady_state import derive

L_PAPER = 2.735927708164806  # the tool's level set for this example


def main(argv):
    use_c = "--numpy" not in argv
    budgets = [float(a) for a in argv if not a.startswith("--")] or [10.0, 30.0, 60.0]
    p = paper_problem()
    qss = derive(p)
    lyap = error_lyapunov(p.Kp, p.Kd)
    c = inertia_ratio_norm_bound(p.model, np.random.default_rng(0))
    print(f"||M^-1 M_bar||: sampled {c.sampled:.6g} certified {c.certified:.6g}")
    print(f"{'budget s':>9} {'wall s':>7} {'boxes':>9} {'boxes/s':>9} {'sampled':>9} "
          f"{'certified':>10} {'ratio':>7}")
    for tb in budgets:
        t0 = time.perf_counter()
        k = kappa2_bound(qss, lyap, L_PAPER, 40.0, c, np.random.default_rng(0), time_budget=tb,
                         use_c=use_c)
        wall = time.perf_counter() - t0
        ratio = k.certified / k.sampled if k.certified is not None else float("nan")
        print(f"{tb:9.0f} {wall:7.1f} {k.details['boxes']:9d} {k.details['boxes_per_s']:9.0f} "
              f"{k.sampled:9.4f} {k.certified if k.certified is not None else float('nan'):10.4f}"
              f" {ratio:7.4f}", flush=True)
    prob = K2._Kappa2Problem(qss, lyap, L_PAPER, 40.0, c.certified, use_c=use_c)
    rng = np.random.default_rng(1)
    N = 100000
    t, e, eta, th = prob.samples(rng, N)
    prob.point_values(t, e, eta, th)
    t0 = time.perf_counter()
    for _ in range(3):
        prob.point_values(t, e, eta, th)
    dt = (time.perf_counter() - t0) / 3
    print(f"exact d/dt eta* (CasADi map, N={N}): {N / dt:,.0f} evaluations/s")
    y = np.concatenate([t[None], e])[:, :16384]
    r = np.full_like(y, 0.01)
    for name, numpy in (("C", False), ("numpy", True)):
        if name == "C" and not prob.compiled:
            continue
        prob.upper(y - r, y + r, numpy=numpy)
        t0 = time.perf_counter()
        prob.upper(y - r, y + r, numpy=numpy, scores=True)
        dt = time.perf_counter() - t0
        print(f"box bound alone ({name}): {y.shape[1] / dt:,.0f} boxes/s")


if __name__ == "__main__":
    main(sys.argv[1:])
