"""Wall time of each stage of `dob-design tune --eps 0.1` (cold, in a fresh process) for a given
kappa2 work budget, the throughput and gap reached by each branch and bound, and the sampling
throughput of d/dt eta* (vectorised, compiled CasADi map).

The budget is counted in boxes, never seconds: the certificate printed is the same on every
machine, only the times differ.

Wall times depend on the load of the machine; the CPU seconds printed beside them (this
process and the worker processes it waited for, from ``resource.getrusage``; per stage, the
CPU seconds spent between its start and its end, the worker pools of a stage being joined
before it ends) much less so: compare CPU seconds between versions on a loaded machine.

Run: python benchmarks/tune_bench.py [kappa2_boxes, default 1000000 (the default setting)]
                                     [--json PATH: the certificate, to compare two versions]
"""

import json
import sys
import time

import numpy as np

from common import cpu_seconds


#: CPU seconds per stage of the certificate (filled by :func:`count_cpu`)
STAGE_CPU: dict = {}


def count_cpu():
    """Record each stage's CPU seconds beside its wall time: wrap the method that times the
    stages (``timed(name, fn, ...)``) of the evidence class."""
    from dob_design import evidence

    cls = getattr(evidence, "Evidence", None)
    if not callable(getattr(cls, "timed", None)):  # timed elsewhere: wall times only
        return
    timed = cls.timed

    def cpu_timed(self, name, fn, *args, **kw):
        c0 = cpu_seconds()
        try:
            return timed(self, name, fn, *args, **kw)
        finally:
            STAGE_CPU[name] = STAGE_CPU.get(name, 0.0) + cpu_seconds() - c0
    cls.timed = cpu_timed


def main():
    args = sys.argv[1:]
    out = None
    if "--json" in args:
        k = args.index("--json")
        out = args[k + 1]
        del args[k:k + 2]
    t0 = time.perf_counter()
    from dob_design import Settings, certify
    from dob_design.problem import paper_problem

    t_import = time.perf_counter() - t0
    count_cpu()
    boxes = int(float(args[0])) if args else Settings().kappa2_boxes
    # no wall-clock cap: a loaded machine must slow the benchmark down, not stop it (the cap
    # never changes what is certified)
    settings = Settings(kappa2_boxes=boxes, wall_clock_cap_s=None)
    cert = certify(paper_problem(eps=0.1), settings=settings)
    wall = time.perf_counter() - t0
    cpu = cpu_seconds()
    print(f"dob-design tune --eps 0.1 --kappa2-boxes {boxes} (cold): {wall:.1f} s "
          f"(import {t_import:.1f} s), {cpu:.1f} CPU s; status {cert.status}")
    if out is not None:
        with open(out, "w") as fh:
            json.dump(cert.to_json(), fh, indent=1, default=str)
    print(f"  {'stage':26s} {'wall s':>7s} {'CPU s':>7s}")
    for stage, sec in cert.timings.items():
        cpu_s = STAGE_CPU.get(stage)
        cpu_s = f"{cpu_s:7.2f}" if cpu_s is not None else f"{'-':>7s}"
        print(f"  {stage:26s} {sec:7.2f} {cpu_s}")
    print(f"  {'constant':15s} {'sampled':>11s} {'certified':>11s} {'gap':>9s} {'boxes':>9s} "
          f"{'budget':>9s} {'time s':>7s} {'boxes/s':>9s}")
    for name, b in {**cert.constants, "norm_Minv_Mbar": cert.inertia_ratio}.items():
        gap = "-" if b.gap is None else f"{100 * b.gap:.2f} %"
        certified = "none" if b.certified is None else f"{b.certified:.6g}"
        n = b.details.get("boxes")
        # the branch and bound's own rate when recorded (kappa2), else boxes over the time
        rate = b.details.get("boxes_per_s") or (n / b.time_s if n and b.time_s > 0 else None)
        rate = f"{rate:9.0f}" if rate else f"{'-':>9s}"
        print(f"  {name:15s} {b.sampled:11.6g} {certified:>11s} {gap:>9s} {n or '-':>9} "
              f"{b.details.get('max_boxes') or '-':>9} {b.time_s:7.2f} {rate}")
    # the theorems' own branch and bounds: boxes per CPU second of one process (the rate the
    # certificate records) and per wall second of the stage (all processes together)
    data = cert.to_json()
    th = data.get("theorems", {})
    rows = [("kappa2_w", "kappa2_w", [th.get("sharp", {}).get("kappa2_w_bound")]),
            ("kappa2_E", "kappa2_E", [th.get("energy", {}).get("kappa2_E_bound")]),
            ("K_E(rho) x8", "K_E(rho)", list(th.get("energy", {}).get("K_E_levels", {}).values()))]
    for name, stage, bs in rows:
        bs = [b for b in bs if b and b.get("boxes")]
        if not bs or stage not in cert.timings:
            continue
        n = sum(b["boxes"] for b in bs)
        per = n / max(1e-9, sum(b["branch_and_bound_s"] for b in bs))
        print(f"  {name:15s} {n:9d} boxes in {cert.timings[stage]:7.2f} s: {per:9.0f} boxes/s "
              f"per process, {n / max(1e-9, cert.timings[stage]):9.0f} boxes/s of the stage")
    for group, g in data.get("computation", {}).get("groups", {}).items():
        print(f"  engine group {group!r}: {g['tasks']} tasks, {g['time_s']:.2f} task s")
    print(f"  mu* = {cert.mu_star}, Gamma/mu* = {cert.bandwidth}")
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
