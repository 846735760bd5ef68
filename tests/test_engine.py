"""The engine: the same certificate in this process and on a Dask cluster of a real
``dask scheduler`` and two ``dask worker`` processes; the wall-clock cap stops its tasks."""

import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import dob_design as dd
from dob_design.bounds import Bound, kappa2_bound
from dob_design.bounds.branch_and_bound import grid_boxes
from dob_design.bounds.kappa2 import sub_domains
from dob_design.engine import Engine, problem_from_bytes, problem_to_bytes
from dob_design.errors import InputError
from dob_design.falsify import campaign
from dob_design.lyapunov import error_lyapunov
from dob_design.quasi_steady_state import derive

from test_reproducibility import without_timing

#: Tiny work budgets: the paper's example certified (loosely) in a few seconds (one IPOPT start
#: per kappa2 search).
TINY = dd.Settings(samples=500, matrix_samples=500, kappa1_rtol=0.05, norm_rtol=0.05,
                   kappa2_boxes=4000, kappa2_parts=2, kappa2_part_boxes=1000, kappa2_starts=1,
                   K_starts=1)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A scheduler and two workers started with the ``distributed`` command-line tools (as on
    a real cluster), reached through ``--scheduler``-style addressing.

    The workers run without a nanny (``--no-nanny``: one process each, up in about a second
    instead of several, and stopped at once) but with the allocator setting a nanny gives its
    workers (``MALLOC_TRIM_THRESHOLD_``), so that :func:`dob_design.engine.keep_heap` runs as
    on a cluster; without the statistical profiler and with a tick and memory monitor of a
    second (idle, the defaults cost the two workers about 9 % of a core). At the end the
    workers stop first, then the scheduler (stopped first, it left the workers waiting
    seconds for it to come back)."""
    d = tmp_path_factory.mktemp("dask")
    sched = d / "scheduler.json"
    dask = str(Path(sys.executable).with_name("dask"))
    # the workers import the package this test imports (not another installed copy)
    root = str(Path(dd.__file__).resolve().parents[1])
    path = os.pathsep.join([root] + [p for p in [os.environ.get("PYTHONPATH")] if p])
    env = {**os.environ, "DOB_DESIGN_THREADS": "1", "PYTHONPATH": path,
           "MALLOC_TRIM_THRESHOLD_": "65536", "DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED": "False",
           "DASK_DISTRIBUTED__ADMIN__TICK__INTERVAL": "1s",
           "DASK_DISTRIBUTED__WORKER__MEMORY__MONITOR_INTERVAL": "1s"}
    quiet = dict(env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=d)
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(sched)], **quiet)]
    try:
        for _ in range(600):                # the scheduler writes its address when it is up
            if sched.exists() and sched.stat().st_size > 0:
                break
            assert procs[0].poll() is None, "dask scheduler exited"
            time.sleep(0.1)
        address = json.loads(sched.read_text())["address"]
        procs += [subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--no-nanny",
                                    "--no-dashboard", "--local-directory", str(d)],
                                   **quiet) for _ in range(2)]
        with Engine.start(scheduler=address) as engine:
            engine.client.wait_for_workers(2, timeout=120)
            yield engine
    finally:
        for group in (procs[1:], procs[:1]):   # the workers, then the scheduler
            for p in group:
                p.terminate()
            for p in group:
                p.wait(timeout=60)


def _minute_task():
    """A task that runs for a minute unless the run's wall-clock cap stops it: a closure, so
    that Dask pickles it by value (a worker cannot import this test module)."""
    def long_task(x):
        import time as clock

        from dob_design.budget import check_wall_clock
        t0 = clock.perf_counter()
        while clock.perf_counter() - t0 < 60.0:
            check_wall_clock()
            clock.sleep(0.01)
        return "ran to the end"
    return long_task


def _stops_a_minute_task_at_the_cap(engine):
    """Two tasks of a minute each under a cap of 1 s: the engine's map ends at the cap, long
    before the minute."""
    from dob_design.budget import wall_clock_cap
    from dob_design.errors import WallClockCapExceeded

    t0 = time.perf_counter()
    with pytest.raises(WallClockCapExceeded, match="cap of 1 s"):
        with wall_clock_cap(1.0):
            engine.map(_minute_task(), [0, 1], group="test")
    assert time.perf_counter() - t0 < 50.0  # stopped, not run to the end


def test_the_problem_travels_as_bytes_and_comes_back_the_same():
    p = dd.paper_problem(eps=0.2)
    q = problem_from_bytes(problem_to_bytes(p))
    for t in (0.0, 1.3, 17.0):
        for a, b in zip(p.reference(t), q.reference(t)):
            np.testing.assert_array_equal(a, b)
        for a, b in zip(p.disturbance(t), q.disturbance(t)):
            np.testing.assert_array_equal(a, b)
    x, th = [0.3, -1.1], p.model.theta_box[:, 1]
    np.testing.assert_array_equal(np.array(p.model.M(x, th)), np.array(q.model.M(x, th)))
    # the rebuilt problem simulates (its signals are in this process's time symbol)
    r = dd.simulate(q.closed_loop(q.controller("dob", mu=0.05)), t_final=2.0)
    s = dd.simulate(p.closed_loop(p.controller("dob", mu=0.05)), t_final=2.0)
    np.testing.assert_array_equal(r.e, s.e)


def test_sub_domains_partition_the_grid():
    grid = [40, 4, 4, 4, 4]
    L, H = grid_boxes(np.zeros(5), np.ones(5), grid)
    parts = sub_domains(grid, 8)
    cols = np.concatenate(parts)
    assert len(parts) == 8 and np.array_equal(np.sort(cols), np.arange(L.shape[1]))
    # each part is a slab of whole t cells: its t range does not overlap the next one
    for a, b in zip(parts[:-1], parts[1:]):
        assert H[0, a].max() <= L[0, b].min()
    assert len(sub_domains([3, 2, 2], 8)) == 3


def test_bad_engine_options_are_input_errors():
    with pytest.raises(InputError, match="--workers"):
        Engine.start(workers=0)
    with pytest.raises(InputError, match="--workers"):
        Engine.start(workers=2, scheduler="tcp://127.0.0.1:1")



# The tests of the forked engine come before those of the clusters: a process whose Dask
# client runs its event loop on a thread of its own is not one to fork.


def test_the_in_process_engine_forks_keep_order_and_stop_at_the_cap():
    """The in-process engine on two forked processes: results in the order of the inputs, even
    for a closure (nothing is pickled on the way out), tasks recorded with the workers' pids,
    and a task that would run for a minute stopped in its fork by the run's cap."""
    data = np.arange(5.0)
    engine = Engine(processes=2)
    assert engine.local and engine.workers == 2
    assert engine.map(lambda i: float(data[i] ** 2), range(5), group="t") == [0, 1, 4, 9, 16]
    assert all(t["pid"] != os.getpid() for t in engine.tasks)

    _stops_a_minute_task_at_the_cap(engine)
    assert Engine(processes=1).map(len, ["ab"], group="here") == [2]


def test_forked_tasks_share_the_runs_deadline(monkeypatch):
    """Tasks that each take less than the cap but together more: the forks stop at the run's
    deadline (before, each task started its own count from the time left when the pool began,
    so a run of many short tasks never stopped). The clock is a counter the tasks advance, one
    unit per task, shared by the forks: deterministic."""
    import multiprocessing

    from dob_design import budget
    from dob_design.errors import WallClockCapExceeded

    ctx = multiprocessing.get_context("fork")
    now, done = ctx.Value("d", 0.0), ctx.Value("i", 0)
    monkeypatch.setattr(budget, "clock", lambda: now.value)

    def task(i):
        with now.get_lock():
            now.value += 1.0
        budget.check_wall_clock()
        with done.get_lock():
            done.value += 1
        return i

    engine = Engine(processes=2)
    with budget.wall_clock_cap(100.0):
        assert engine.map(task, range(6), group="t") == list(range(6))  # within the cap
    now.value, done.value = 0.0, 0
    with pytest.raises(WallClockCapExceeded, match="cap of 2.5 s"):
        with budget.wall_clock_cap(2.5):
            engine.map(task, range(6), group="t")
    # the tasks that began after the deadline stopped at once; the two before it may be
    # ended with the children (the map ends them on the cap) before they count themselves
    assert done.value <= 2


def test_a_forked_process_that_dies_ends_the_map_with_an_error():
    """A child killed during its task (as by the out-of-memory killer): an EngineError, not a
    map that waits for ever."""
    import signal

    from dob_design.errors import EngineError

    def task(i):
        if i == 1:
            os.kill(os.getpid(), signal.SIGKILL)
        return i

    with pytest.raises(EngineError, match="died"):
        Engine(processes=2).map(task, range(4), group="t")
    assert Engine(processes=2).map(task, [0, 2], group="t") == [0, 2]  # forks work again


def test_a_forked_task_that_ignores_the_cap_is_ended_at_the_cap(monkeypatch):
    """A task that never checks the cap (a minute of sleep): the run ends at the cap and its
    grace (shortened here to half a second), and the children end with it (the map does not
    wait for the minute)."""
    import multiprocessing

    from dob_design import engine
    from dob_design.budget import wall_clock_cap
    from dob_design.errors import WallClockCapExceeded

    monkeypatch.setattr(engine, "CAP_GRACE_S", 0.5)

    def sleeper(i):
        time.sleep(60.0)
        return i

    before = set(multiprocessing.active_children())
    t0 = time.perf_counter()
    with pytest.raises(WallClockCapExceeded, match="cap of 0.5 s"):
        with wall_clock_cap(0.5):
            Engine(processes=2).map(sleeper, range(3), group="t")
    assert time.perf_counter() - t0 < 30.0
    assert not set(multiprocessing.active_children()) - before


def test_local_cluster_engine():
    """--workers N: a LocalCluster of N processes (run before the module's cluster starts)."""
    with Engine.start(workers=1) as engine:
        assert engine.kind == "dask LocalCluster" and engine.workers == 1
        assert engine.map(abs, [-1, 2], group="t") == [1, 2]

def test_certificate_is_identical_in_process_and_on_a_real_two_worker_cluster(cluster):
    # the paper's example with tiny budgets, by Theorem 2 (the sharp theorem's branch and
    # bounds are the same code, checked below with a weighted level set; the validation is
    # compared below as a campaign)
    p = dd.paper_problem(eps=0.2)
    opts = dict(settings=TINY, validate_design=False, theorem="theorem2")
    a = dd.certify(p, **opts).to_json()
    b = dd.certify(p, **opts, engine=cluster).to_json()
    assert a["kappa2"]["certified"] is not None and a["theorems"]["theorem2"]["mu_star"]
    assert a["computation"]["engine"] == "in-process"
    assert b["computation"]["engine"] == "dask scheduler" and b["computation"]["workers"] == 2
    # kappa2 in 2 sub-domains, and kappa1, ||M^-1 M_bar||, kappa3 in 2 each, run in the
    # worker processes, not here
    assert b["computation"]["groups"]["kappa2 branch and bound"]["tasks"] == 2
    assert b["computation"]["groups"]["matrix branch and bound"]["tasks"] == 6
    assert all(len(a[k]["sub_domains"]) == 2 for k in ("kappa1", "norm_Minv_Mbar", "kappa3"))
    assert all(not t["worker"].endswith(f":{os.getpid()}") for t in b["computation"]["task_list"])
    a.pop("computation"), b.pop("computation")
    assert without_timing(a) == without_timing(b)
    # the sub-domains combine into one sound result: upper >= every sub-domain's value
    k2 = a["kappa2"]
    assert k2["certified"] >= max(s["upper"] for s in k2["sub_domains"])
    assert k2["certified"] >= k2["sampled"]


def test_inertia_metric_certificate_is_identical_on_the_cluster(cluster):
    """The inertia-metric theorem's branch and bounds (lambda_min(M_bar), the frame's g_min and
    g_max, beta, kappa2_E and K_E in the frame) in fixed sub-domains, on the workers: the
    same certificate as in this process, and lambda_min(M_bar) below dense sampling."""
    p = dd.paper_problem(eps=0.2)
    # the weight its search chooses, given (the search is sampling in this process only)
    s = TINY.replace(kappa1_boxes=4000, norm_boxes=4000, kappa3_boxes=4000, metric_boxes=4000,
                     weight=2.0**-6)
    opts = dict(settings=s, validate_design=False, theorem="energy")
    a = dd.certify(p, **opts).to_json()
    b = dd.certify(p, **opts, engine=cluster).to_json()
    groups = b["computation"]["groups"]
    # lambda_min, g_min, g_max in 2 sub-domains each (beta's 200,000-box budget: 2 as well)
    assert groups["metric branch and bound"]["tasks"] == 8
    assert groups["kappa2 branch and bound"]["tasks"] >= 4    # kappa2_E and the K_E(rho)
    assert all(not t["worker"].endswith(f":{os.getpid()}") for t in b["computation"]["task_list"])
    a.pop("computation"), b.pop("computation")
    assert without_timing(a) == without_timing(b)
    lmin = _find(a, "lambda_min_Mbar")
    assert lmin["certified"] > 0 and len(lmin["sub_domains"]) == 2
    # independent truth: the smallest eigenvalue of M_bar(q2) on a dense grid of its domain
    # (M_bar depends on q2 only); the search stopped within its gap of a half
    (lo, hi), = lmin["domain"]
    Mb = np.stack([np.array(p.model.M([0.0, q], p.model.theta_nominal))
                   for q in np.linspace(lo, hi, 2001)])
    dense = np.linalg.eigvalsh(Mb)[:, 0].min()
    assert 0.49 * dense <= lmin["certified"] <= min(dense, lmin["sampled"])
    kE = _find(a, "kappa2_E_bound")
    assert kE["certified"] is not None and kE["certified"] >= kE["sampled"]


def _find(data, key):
    """The first value of ``key`` anywhere in a JSON tree (depth first)."""
    if isinstance(data, dict):
        if key in data:
            return data[key]
        data = list(data.values())
    if isinstance(data, list):
        for v in data:
            r = _find(v, key)
            if r is not None:
                return r
    return None


def test_weighted_kappa2_is_identical_on_the_cluster(cluster):
    # kappa2_w of the sharp theorem: the workers rebuild the bound with the level-set weight
    p = dd.paper_problem(eps=0.2)
    qss = dataclasses.replace(derive(p), fast_weight=0.5)
    ly = error_lyapunov(p.Kp, p.Kd)
    c = Bound("norm", "max", 2.16549, 2.17404, "given", {})

    def bound(engine):
        return kappa2_bound(qss, ly, 2.0, 40.0, c, np.random.default_rng(5), samples=500,
                            starts=2, max_boxes=3000, parts=2, part_boxes=1000,
                            engine=engine).to_json()
    here, there = bound(Engine()), bound(cluster)
    assert here["certified"] is not None and here["certified"] >= here["sampled"]
    assert without_timing(here) == without_timing(there)


def test_campaign_is_identical_in_process_and_on_the_cluster(cluster):
    p = dd.paper_problem(eps=0.2)
    P = np.array([[2.5, 0.5, 0.0, 0.0], [0.5, 2.5, 0.0, 0.0], [0.0, 0.0, 1.0, 0.2],
                  [0.0, 0.0, 0.2, 1.0]])
    args = (p, 0.01, P, 0.05, {"made-up": 1.0})
    a = campaign(*args, runs=5, explore=1, seed=1)
    b = campaign(*args, runs=5, explore=1, seed=1, engine=cluster)
    assert a["runs_detail"] == b["runs_detail"] and len(a["runs_detail"]) == 6
    assert a["holds"] and b["holds"]


def test_the_wall_clock_cap_stops_tasks_on_the_workers(cluster):
    """A task that would run for a minute is stopped on its worker by the run's cap."""
    _stops_a_minute_task_at_the_cap(cluster)
    assert cluster.map(len, ["ab"], group="after") == [2]  # the cluster still works
