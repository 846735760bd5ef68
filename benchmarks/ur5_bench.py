"""`dob-design tune` on a packaged real-arm example (default: the UR5), cold, in this process:
wall and CPU seconds, the peak resident memory, the time of each stage, and the inertia
metric's constants (certified against sampled) with what each branch and bound spent.

The budgets are the example file's settings (boxes, never seconds): the certificate printed is
the same on every machine, only the times differ.  Wall times depend on the load of the
machine, CPU seconds much less so.

Run: python benchmarks/ur5_bench.py [example, default ur5] [--theorem NAME] [--json PATH]
(the same as `dob-design init ur5.toml --example ur5 && dob-design tune --problem ur5.toml
--json PATH --no-validate`).
"""

import json
import resource
import sys
import tempfile
import time
from pathlib import Path

from common import cpu_seconds, option as _option


def _row(name, b):
    if not isinstance(b, dict):
        return
    d = b.get("details") or {}
    cert = b.get("certified")
    print(f"  {name:18s} sampled {b.get('sampled')!s:>12.10s}  certified {cert!s:>12.10s}  "
          f"boxes {d.get('boxes', '-')!s:>8s}  {b.get('time_s') or 0:7.1f} s")


def main():
    args = sys.argv[1:]
    out, theorem = _option(args, "--json"), _option(args, "--theorem")
    example = args[0] if args else "ur5"
    t0 = time.perf_counter()
    from dob_design import certify
    from dob_design.problem_file import example_toml, load_problem
    from dob_design.settings import Settings

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{example}.toml"
        path.write_text(example_toml(example), encoding="utf-8")
        problem = load_problem(path)
    settings = Settings(**problem.settings).replace(wall_clock_cap_s=None)
    cert = certify(problem, settings=settings, validate_design=0, theorem=theorem)
    wall, cpu = time.perf_counter() - t0, cpu_seconds()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    data = cert.to_json()
    print(f"dob-design tune --problem {example}.toml (cold): {wall:.1f} s wall, {cpu:.1f} CPU s, "
          f"peak RSS {rss:.2f} GB; status {cert.status}")
    for stage, sec in cert.timings.items():
        print(f"  {stage:26s} {sec:7.2f} s")
    design = data.get("design") or {}
    print(f"  design: {design.get('theorem')} mu* = {design.get('mu_star')} metric "
          f"{design.get('metric')}: {design.get('metric_reason')}")
    det = (data.get("theorems") or {}).get("energy") or {}
    energy = det
    st = det.get("structural") or {}
    print(f"  inertia metric: mu* = {energy.get('mu_star')} ({energy.get('reason')}); w = "
          f"{det.get('w')}, mu_inv = {det.get('mu_invariance')}, s_minus {st.get('s_minus')} "
          f"(sampled {st.get('s_minus_sampled')}), s_plus {st.get('s_plus')} (sampled "
          f"{st.get('s_plus_sampled')})")
    for key in ("lambda_min_Mbar", "beta_bound", "kappa2_E_bound"):
        _row(key, det.get(key))
    for k in det.get("K_E") or ():
        print(f"  K_E({k['rho']:.4g}) <= {k['certified']}")
    if out is not None:
        with open(out, "w") as fh:
            json.dump(data, fh, indent=1, default=str)


if __name__ == "__main__":
    main()
