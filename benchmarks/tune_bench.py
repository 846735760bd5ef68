"""Wall time of each stage of `dob-design tune --eps 0.1` (cold, in a fresh process) and the
sampling throughput of d/dt eta* (vectorised, compiled CasADi map).

Run: python benchmarks/tune_bench.py [time_budget_s]
"""

import sys
import time

import numpy as np


def main():
    budget = float(sys.argv[1]) if len(sys.argv) > 1 else 40.0
    t0 = time.perf_counter()
    from dob_design.certificate import certify
    from dob_design.problem import paper_problem

    t_import = time.perf_counter() - t0
    cert = certify(paper_problem(eps=0.1), time_budget=budget)
    wall = time.perf_counter() - t0
    print(f"dob-design tune --eps 0.1 --time-budget {budget:g} (cold): {wall:.1f} s "
          f"(import {t_import:.1f} s)")
    for stage, sec in cert.timings.items():
        print(f"  {stage:22s} {sec:7.2f} s")
    for name, b in cert.constants.items():
        gap = "-" if b.gap is None else f"{100 * b.gap:.2f} %"
        print(f"  {name}: sampled {b.sampled:.6g}, certified {b.certified}, gap {gap}")
    print(f"  mu* = {cert.mu_star}")
    f = cert_fn(cert)
    rng = np.random.default_rng(0)
    N = 200_000
    args = (rng.uniform(0, 40, (1, N)), rng.normal(size=(4, N)) * 0.3, rng.normal(size=(2, N)),
            np.repeat(cert.problem.model.theta_nominal[:, None], N, axis=1))
    fm = f.map(N)
    fm(*args)
    t1 = time.perf_counter()
    fm(*args)
    dt = time.perf_counter() - t1
    print(f"  d/dt eta* throughput: {N / dt / 1e6:.2f} M evaluations/s (casadi map, VM)")


def cert_fn(cert):
    from dob_design.quasi_steady_state import derive

    return derive(cert.problem).function("eta_star_dot")


if __name__ == "__main__":
    main()
