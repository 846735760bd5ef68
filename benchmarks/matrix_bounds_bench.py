"""Benchmark of the matrix constants: kappa1, ||M^-1 M_bar|| and kappa3.

For the paper's 2-DOF arm and the packaged 3-link planar arm (``planar-3link``), prints per
constant the wall time, the boxes of the branch and bound against its work budget, the
throughput in boxes/s, sampled and certified values and the gap reached. The budget is counted
in boxes (the certified numbers are the same on every machine; only the times differ).

    .venv/bin/python benchmarks/matrix_bounds_bench.py [max_boxes per constant, default 1000000]
"""

import sys
import time

import numpy as np

from dob_design.bounds import inertia_ratio_norm_bound, kappa1_bound, kappa3_bound
from dob_design.lyapunov import error_lyapunov
from dob_design.problem import paper_problem
from dob_design.problem_file import example_toml, problem_from_dict
from dob_design.quasi_steady_state import derive
from dob_design.settings import Settings

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib


def main(argv):
    s = Settings()
    boxes = int(float(argv[0])) if argv else None
    problems = [paper_problem(),
                problem_from_dict(tomllib.loads(example_toml("planar-3link")), "planar-3link")]
    print(f"{'problem':>13} {'constant':>15} {'wall s':>7} {'boxes':>9} {'budget':>9} "
          f"{'boxes/s':>9} {'sampled':>11} {'certified':>11} {'gap':>8}")
    for p in problems:
        qss, lyap = derive(p), error_lyapunov(p.Kp, p.Kd)
        ms = s.matrix_samples
        runs = [("kappa1", lambda rng: kappa1_bound(
                    qss, lyap, rng, samples=ms, rtol=s.kappa1_rtol,
                    max_boxes=boxes or s.kappa1_boxes)),
                ("norm M^-1 M_bar", lambda rng: inertia_ratio_norm_bound(
                    p.model, rng, samples=ms, rtol=s.norm_rtol,
                    max_boxes=boxes or s.norm_boxes)),
                ("kappa3", lambda rng: kappa3_bound(
                    qss, rng, samples=ms, rtol=s.kappa3_rtol,
                    max_boxes=boxes or s.kappa3_boxes))]
        for name, run in runs:
            t0 = time.perf_counter()
            b = run(np.random.default_rng(0))
            wall = time.perf_counter() - t0
            n = b.details.get("boxes", 0)
            cert = f"{b.certified:11.6g}" if b.certified is not None else f"{'none':>11}"
            gap = f"{100 * b.gap:7.3f}%" if b.gap is not None else f"{'-':>8}"
            print(f"{p.name:>13} {name:>15} {wall:7.1f} {n:9d} "
                  f"{b.details.get('max_boxes', 0):9d} {n / max(wall, 1e-9):9.0f} "
                  f"{b.sampled:11.6g} {cert} {gap}")


if __name__ == "__main__":
    main(sys.argv[1:])
