"""The paper's 40 s run of the simplified DOB (mu = 0.001, Gamma = 170, actual plant, sinusoidal
disturbance): dob-design's cvodes path against plain scipy solve_ivp(Radau) with a numpy
right-hand side, both measured against a tight cvodes reference.

Run: python benchmarks/simulation_bench.py
"""

import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

import reference_numpy as ref  # noqa: E402

from dob_design import simulate_paper  # noqa: E402
from dob_design.problem import paper_problem  # noqa: E402
from dob_design.simulation import simulate  # noqa: E402


def best_of(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def main():
    problem = paper_problem()
    t0 = time.perf_counter()
    loop = problem.closed_loop(problem.controller("dob", mu=1e-3))
    build = time.perf_counter() - t0
    tight = simulate(loop, t_final=40.0, rtol=1e-12, atol=1e-14, dt=0.01)
    ours_tol = dict(rtol=1e-8, atol=1e-10)
    simulate(loop, t_final=40.0, dt=0.01, **ours_tol)  # first call compiles the integrator
    t_ours, ours = best_of(lambda: simulate(loop, t_final=40.0, dt=0.01, **ours_tol), 10)
    err_ours = np.abs(ours.q - tight.q).max()
    print("paper 40 s run, simplified DOB, mu = 0.001, actual plant, sinusoidal disturbance")
    print(f"  dob-design (cvodes BDF, rtol 1e-8):   {1e3 * t_ours:8.1f} ms  "
          f"max |q - q_ref| = {err_ours:.1e}  ({ours.stats['nsteps']} steps; loop build "
          f"{1e3 * build:.1f} ms once)")
    for rtol in (1e-6, 1e-7, 1e-8):
        t_scipy, theirs = best_of(lambda: ref.simulate("dob", t_final=40.0, mu=1e-3, gamma=170.0,
                                                       t_eval=tight.t, rtol=rtol,
                                                       atol=rtol * 1e-2), 2)
        err_scipy = np.abs(np.asarray(theirs["q"]).T - tight.q).max()
        print(f"  scipy Radau + numpy rhs (rtol {rtol:.0e}): {1e3 * t_scipy:8.1f} ms  "
              f"max |q - q_ref| = {err_scipy:.1e}  ratio {t_scipy / t_ours:.0f}x")
    t_all, _ = best_of(lambda: simulate_paper("dob"), 3)
    print(f"  simulate_paper('dob') from scratch (build + compile + run): {1e3 * t_all:.1f} ms")


if __name__ == "__main__":
    main()
