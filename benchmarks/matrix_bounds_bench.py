"""Benchmark of the matrix constants: kappa1, ||M^-1 M_bar|| and kappa3.

For the paper's 2-DOF arm and the packaged 3-link planar arm (``planar-3link``), prints per
constant the wall time, the boxes of the branch and bound, sampled and certified values and
their gap.

    /work/venv/bin/python benchmarks/matrix_bounds_bench.py [budget s, default 10]
"""

import sys
import time

import numpy as np

from dob_design.bounds import inertia_ratio_norm_bound, kappa1_bound, kappa3_bound
from dob_design.lyapunov import error_lyapunov
from dob_design.problem import paper_problem
from dob_design.problem_file import example_toml, problem_from_dict
from dob_design.quasi_steady_state import derive

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib


def main(argv):
    budget = float(argv[0]) if argv else 10.0
    problems = [paper_problem(),
                problem_from_dict(tomllib.loads(example_toml("planar-3link")), "planar-3link")]
    print(f"{'problem':>13} {'constant':>15} {'wall s':>7} {'boxes':>9} {'sampled':>11} "
          f"{'certified':>11} {'gap':>8}")
    for p in problems:
        qss, lyap = derive(p), error_lyapunov(p.Kp, p.Kd)
        runs = [("kappa1", lambda rng: kappa1_bound(qss, lyap, rng, samples=50000,
                                                    time_budget=budget)),
                ("norm M^-1 M_bar", lambda rng: inertia_ratio_norm_bound(
                    p.model, rng, samples=50000, time_budget=budget)),
                ("kappa3", lambda rng: kappa3_bound(qss, rng, samples=50000,
                                                    time_budget=budget))]
        for name, run in runs:
            t0 = time.perf_counter()
            b = run(np.random.default_rng(0))
            wall = time.perf_counter() - t0
            cert = f"{b.certified:11.6g}" if b.certified is not None else f"{'none':>11}"
            gap = f"{100 * b.gap:7.3f}%" if b.gap is not None else f"{'-':>8}"
            print(f"{p.name:>13} {name:>15} {wall:7.1f} {b.details.get('boxes', 0):9d} "
                  f"{b.sampled:11.6g} {cert} {gap}")


if __name__ == "__main__":
    main(sys.argv[1:])
