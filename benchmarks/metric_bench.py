"""The inertia metric's branch and bounds on a packaged example (default: the UR5) on 1 and on 2
forked processes of the in-process engine: wall and CPU seconds of each, and the check that
the bounds are the same.

lambda_min(M_bar) over the joint angles Omega_E reaches, the frame's g_min and g_max
(:func:`~dob_design.bounds.metric_kappa2.metric_frame`) and beta, each in the same fixed
sub-domains (``--parts``, default 8), so only the number of processes differs.  Each task's CPU
seconds are recorded too: the busiest process's share is what the tasks take on idle cores.  The level-set
weight is fixed (``--w``, default 1/64, the UR5 example's); the budgets are boxes (``--boxes``
for each search, default 100,000), never seconds.  Wall times depend on the load of the machine,
CPU seconds much less so.

Run: python benchmarks/metric_bench.py [example] [--w 0.015625] [--boxes 100000] [--parts 8]
"""

import json
import os
import subprocess
import sys
import time

from common import cpu_seconds, option as _option


def _count_task_cpu():
    """Record each task's CPU seconds beside its wall time (the forks inherit the wrapper):
    the busiest process's task CPU is what the stage would take on idle cores, whatever the
    load of the machine while it is measured."""
    from dob_design import engine

    timed = engine._timed_call

    def with_cpu(*args, **kw):
        c0 = time.process_time()
        out, meta = timed(*args, **kw)
        return out, {**meta, "cpu_s": time.process_time() - c0}
    engine._timed_call = with_cpu


def run(example: str, w: float, boxes: int, parts: int) -> dict:
    """The metric bounds in this process (DOB_DESIGN_PROCESSES set by the caller)."""
    import tempfile
    from pathlib import Path

    _count_task_cpu()

    from dob_design.engine import Engine
    from dob_design.evidence import Evidence
    from dob_design.problem_file import example_toml, load_problem
    from dob_design.settings import Settings

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{example}.toml"
        path.write_text(example_toml(example), encoding="utf-8")
        problem = load_problem(path)
    settings = Settings(**problem.settings).replace(
        kappa3_boxes=boxes, metric_boxes=boxes, kappa2_parts=parts,
        kappa2_part_boxes=max(1, boxes // parts), wall_clock_cap_s=None)
    engine = Engine()
    ev = Evidence(problem, settings, engine=engine)
    ev.energy_domain(w)                                     # set-up, not measured
    out = {"processes": Engine().processes, "stages": {}}
    for name, make in (("lambda_min(M_bar)", lambda: ev.energy_metric(w)[0]),
                       ("frame g_min, g_max", lambda: ev.energy_frame(w)),
                       ("beta", lambda: ev.energy_beta(w))):
        c0, t0, first = cpu_seconds(), time.perf_counter(), len(engine.tasks)
        b = make()
        tasks = engine.tasks[first:]
        per_pid: dict = {}
        for t in tasks:
            per_pid[t["pid"]] = per_pid.get(t["pid"], 0.0) + t["cpu_s"]
        row = {"wall_s": time.perf_counter() - t0, "cpu_s": cpu_seconds() - c0,
               "tasks": len(tasks), "task_cpu_s": sum(per_pid.values()),
               "busiest_cpu_s": max(per_pid.values())}
        bounds = [b["g_min"], b["g_max"]] if isinstance(b, dict) else [b]
        row["bounds"] = [{"sampled": x.sampled, "certified": x.certified,
                          "boxes": x.details.get("boxes"),
                          "sub_domains": len(x.details.get("sub_domains") or [])}
                         for x in bounds]
        out["stages"][name] = row
    return out


def main():
    args = sys.argv[1:]
    w = float(_option(args, "--w", 1 / 64))
    boxes = int(_option(args, "--boxes", 100_000))
    parts = int(_option(args, "--parts", 8))
    if "--child" in args:
        args.remove("--child")
        print(json.dumps(run(args[0] if args else "ur5", w, boxes, parts)))
        return
    example = args[0] if args else "ur5"
    results = {}
    for n in (1, 2):
        env = {**os.environ, "DOB_DESIGN_PROCESSES": str(n)}
        cmd = [sys.executable, __file__, example, "--w", str(w), "--boxes", str(boxes),
               "--parts", str(parts), "--child"]
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
        results[n] = json.loads(out.stdout.strip().splitlines()[-1])
    print(f"{example}: metric branch and bounds at w = {w:g}, {boxes} boxes each, {parts} "
          f"sub-domains; load average {os.getloadavg()[0]:.1f}")
    for stage in results[1]["stages"]:
        a, b = results[1]["stages"][stage], results[2]["stages"][stage]
        same = a["bounds"] == b["bounds"]
        print(f"  {stage:20s} 1 process: {a['wall_s']:6.1f} s wall {a['cpu_s']:6.1f} CPU s | "
              f"2 processes: {b['wall_s']:6.1f} s wall {b['cpu_s']:6.1f} CPU s | speed-up "
              f"{a['wall_s'] / b['wall_s']:.2f} | same bounds: {same}")
        print(f"      {a['tasks']} tasks: task CPU {a['task_cpu_s']:.1f} s on 1 process; on 2: "
              f"{b['task_cpu_s']:.1f} s, the busiest process {b['busiest_cpu_s']:.1f} s "
              f"(speed-up of the tasks on idle cores {a['task_cpu_s'] / b['busiest_cpu_s']:.2f})")
        for x in a["bounds"]:
            print(f"      sampled {x['sampled']:.6g} certified {x['certified']} boxes "
                  f"{x['boxes']} sub-domains {x['sub_domains']}")


if __name__ == "__main__":
    main()
