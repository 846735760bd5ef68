"""The certificate depends on the problem and its work budgets only, never on the machine's load
or the number of threads.

The suite's shared `dob-design tune` of the paper's example (tests/conftest.py: small work
budgets, with its validation and implementation section), computed inside a test process with
the suite's numbers of engine processes and of threads for the compiled bounds, runs again as a
command beside a CPU-burning process with other numbers of both (``DOB_DESIGN_PROCESSES``,
``DOB_DESIGN_THREADS``: one where the suite's tune used more, else two); the two certificates
must be identical except for what measures time (``timings``, ``created``, the ``*_s`` fields and
``boxes_per_s``) and the command line (the second writes its certificate elsewhere).
"""

import json
import os
import subprocess
import sys
import time

import pytest


def without_timing(data):
    """The certificate without what measures time: ``timings``, ``created``, every ``*_s`` field
    but the configured ``wall_clock_cap_s``, ``boxes_per_s`` and the ``computation`` record
    (where and how long each task ran)."""
    if isinstance(data, dict):
        return {k: without_timing(v) for k, v in data.items()
                if k not in ("timings", "created", "boxes_per_s", "computation")
                and not (k.endswith("_s") and k != "wall_clock_cap_s")}
    if isinstance(data, list):
        return [without_timing(v) for v in data]
    return data


def _differences(a, b, path=""):
    """Key paths where two JSON values differ (for a readable failure)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{path}.{k}" for k in sorted(set(a) ^ set(b))]
        for k in sorted(set(a) & set(b)):
            out += _differences(a[k], b[k], f"{path}.{k}")
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _differences(x, y, f"{path}[{i}]")]
    return [] if a == b else [path or "(top level)"]


def _other_count(name: str) -> str:
    """A count of ``name`` other than this process's: one where it uses more, else two."""
    from dob_design.rigorous.compiled import count_from_env

    return "1" if count_from_env(name) > 1 else "2"


def _tune(cwd, args, processes: str, threads: str):
    """`python -m dob_design` with ``args`` in ``cwd`` on ``processes`` engine processes with
    ``threads`` threads for the compiled bounds."""
    env = {**os.environ, "DOB_DESIGN_PROCESSES": processes, "DOB_DESIGN_THREADS": threads}
    r = subprocess.run([sys.executable, "-m", "dob_design", *args], cwd=cwd, env=env,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_without_timing_keeps_the_settings():
    data = {"timings": {"total": 1.0}, "created": "now", "kappa2": {"time_s": 2.0,
            "sampling_s": 0.1, "boxes_per_s": 5.0, "boxes": 7},
            "reproducibility": {"wall_clock_cap_s": 600.0, "seed": 0}}
    assert without_timing(data) == {"kappa2": {"boxes": 7},
                                    "reproducibility": {"wall_clock_cap_s": 600.0, "seed": 0}}


@pytest.mark.slow
def test_tune_gives_the_same_certificate_on_a_loaded_machine_and_any_thread_count(paper_tune,
                                                                                   tmp_path):
    idle = paper_tune["certificate"]
    args = paper_tune["args"]
    assert idle["status"] == "certified" and idle["mu_star"] > 0, idle["verdict"]
    assert idle["validation"] is not None and idle["implementation"] is not None
    # the same command with its certificate elsewhere
    cut = args.index("--json")
    busy_args = args[:cut] + ["--json", str(tmp_path / "cert.json")]
    # one burner at the lowest priority: it loads the machine (every timing changes) without
    # taking the cores from the suite's other worker processes
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"],
                                preexec_fn=lambda: os.nice(19))]
    try:
        time.sleep(0.2)  # let them start
        _tune(tmp_path, busy_args, processes=_other_count("DOB_DESIGN_PROCESSES"),
              threads=_other_count("DOB_DESIGN_THREADS"))
        assert all(p.poll() is None for p in burners), "a burner stopped early"
    finally:
        for p in burners:
            p.kill()
        for p in burners:
            p.wait()
    busy = json.loads((tmp_path / "cert.json").read_text())
    assert busy["reproducibility"]["command"] == "dob-design " + " ".join(busy_args)
    a, b = without_timing(idle), without_timing(busy)
    for data in (a, b):
        del data["reproducibility"]["command"]
    assert a == b, _differences(a, b)[:20]
    # the fields left out are there and measured each run: the two runs' timings differ while
    # everything they certify is equal
    assert set(idle["timings"]) == set(busy["timings"]) and "total" in idle["timings"]
    assert idle["computation"]["workers"] != busy["computation"]["workers"]
    assert idle["timings"] != busy["timings"]
