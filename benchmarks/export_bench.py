"""Per-call time of the exported controller step (``dob-design export``), compiled with -O2.

For the paper's 2-DOF arm (1 kHz) and the packaged UR5 (500 Hz), writes the step to a temporary
directory, compiles it with a timing main (clock_gettime around 10^5 / 10^4 calls at seeded
states, best of five repetitions) and prints the time per call.  Targets: <= 5 us (2-DOF),
<= 50 us (UR5).

    .venv/bin/python benchmarks/export_bench.py [--calls=100000]

The mu and rate only change constants of the code, not its cost.  Timings depend on the
machine and its load.
"""

import os
import subprocess
import sys
import tempfile
from pathlib import Path

from dob_design.implementation.export import export_controller
from dob_design.problem_file import example_toml, load_problem

BENCH_MAIN = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "dob_controller.h"

static double now(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec;
}

int main(int argc, char** argv) {
  long calls = argc > 1 ? atol(argv[1]) : 100000, k;
  double xi[DOB_N], q[DOB_N], dq[DOB_N], qr[DOB_N], dqr[DOB_N], ddqr[DOB_N];
  double tau[DOB_N], xn[DOB_N], sink = 0.0, best = 1e9;
  int i, rep;
  srand(1);
  for (i = 0; i < DOB_N; ++i) {
    q[i] = rand() / (double) RAND_MAX - 0.5; dq[i] = 0.1; qr[i] = q[i] + 0.01;
    dqr[i] = 0.0; ddqr[i] = 0.0; xi[i] = 1.0;
  }
  for (rep = 0; rep < 5; ++rep) {
    double t0 = now();
    for (k = 0; k < calls; ++k) {
      q[k % DOB_N] += 1e-9;            /* a new state every call */
      dob_controller_step(xi, q, dq, qr, dqr, ddqr, tau, xn);
      sink += tau[0];
    }
    double dt = (now() - t0) / calls;
    if (dt < best) best = dt;
  }
  printf("%.6g %.3g\n", best * 1e6, sink);
  return 0;
}
"""

CASES = (("paper-2dof", 0.54, 1000.0, 5.0), ("ur5", 0.1, 500.0, 50.0))


def main(argv) -> int:
    calls = next((int(a.split("=", 1)[1]) for a in argv if a.startswith("--calls=")), 100000)
    with tempfile.TemporaryDirectory(prefix="dob-export-bench-") as tmp:
        tmp = Path(tmp)
        for name, mu, rate, target in CASES:
            (tmp / f"{name}.toml").write_text(example_toml(name))
            problem = load_problem(tmp / f"{name}.toml")
            out = tmp / name
            export_controller(problem, mu, rate, out,
                              limits=problem.implementation.torque_limits)
            (out / "bench.c").write_text(BENCH_MAIN)
            exe = out / "bench"
            subprocess.run([os.environ.get("CC", "cc"), "-std=c99", "-O2", "-o", str(exe),
                            str(out / "bench.c"), str(out / "dob_controller.c"),
                            str(out / "dob_step.c"), "-lm"], check=True)
            n = calls if problem.model.n <= 2 else max(1000, calls // 10)
            us = float(subprocess.run([str(exe), str(n)], capture_output=True, text=True,
                                      check=True).stdout.split()[0])
            print(f"{name:12s} {problem.model.n} joints at {rate:g} Hz: {us:.3f} us per call "
                  f"(target <= {target:g} us: {'met' if us <= target else 'MISSED'})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
