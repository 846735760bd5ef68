"""Where the work of a certificate runs: in this process (the default) or on a Dask cluster.

Every branch and bound (kappa2 and every K(rho), the matrix constants, the inertia metric's
lambda_min, frame, beta, kappa2_E and K_E; :mod:`dob_design.bounds.parts`) is cut into a fixed
set of sub-domains and the simulations of a falsification campaign into fixed chunks of runs;
each piece is a *task*, a plain function of plain data (the problem as bytes, box arrays,
numbers).  The decomposition
is a function of the problem and the settings only, and the in-process engine runs exactly the
same tasks as a cluster, one after the other in this process, so a certificate is the same
whichever engine computed it.  Only the computation record (engine, workers, tasks and the time
of each, :meth:`Engine.computation`) differs.

    with Engine.start(workers=2) as engine:        # a distributed.LocalCluster of 2 processes
        cert = certify(problem, engine=engine)

The in-process engine runs a list of tasks on the machine's cores (``DOB_DESIGN_PROCESSES``,
default min(4, cores)) by forking this process (where ``fork`` exists: Linux): the children
inherit everything built so far, so a task may also hold objects that cannot travel (a compiled
bound), and each child runs its tasks with one compute thread.  Results come back in the order
of the inputs; tasks are pure functions of their inputs, so the certificate is the same for any
number of processes.

A worker rebuilds the problem from its bytes (:func:`problem_from_bytes`, cached per process)
and every CasADi function from the problem; nothing compiled travels.
"""

from __future__ import annotations

import gc
import hashlib
import multiprocessing
import os
import pickle
import socket
import sys
import time

import casadi as ca

from .errors import EngineError, InputError

__all__ = ["Engine", "problem_to_bytes", "problem_from_bytes", "worker_cache"]

# per-process caches of rebuilt objects, keyed by content (a problem's hash and the numbers)
_PROBLEMS: dict = {}
_CACHE: dict = {}


def problem_to_bytes(problem) -> bytes:
    """The problem as plain bytes: a pickle with CasADi's serialisation of its expressions
    (and of the time symbol the signals are written in)."""
    from .signals import T_SYM

    with ca.global_pickle_context():
        return pickle.dumps((problem, T_SYM), protocol=4)


def problem_from_bytes(data: bytes):
    """The problem of :func:`problem_to_bytes` (rebuilt once per process and content); its
    reference and disturbance are rewritten in this process's time symbol."""
    from .signals import T_SYM, Signal

    key = hashlib.sha256(data).hexdigest()
    if key not in _PROBLEMS:
        with ca.global_unpickle_context():
            problem, t = pickle.loads(data)

        def local(sig):
            return Signal.from_expression(sig.name, ca.substitute(sig.expr, t, T_SYM),
                                          sig.order, sig.period, sig.components, sig.offset)
        _PROBLEMS[key] = problem.with_(reference=local(problem.reference),
                                       disturbance=local(problem.disturbance))
    return _PROBLEMS[key]


def worker_cache(key, make):
    """``make()`` once per process and ``key`` (a hashable of plain data)."""
    from .rigorous.compiled import memo

    return memo(_CACHE, key, make)


def processes() -> int:
    """Processes of the in-process engine: ``DOB_DESIGN_PROCESSES`` or min(4, cores); 1 where
    this process cannot be forked safely (no ``fork`` start method, or not Linux) or may not
    have children (a daemonic process, e.g. a pool worker)."""
    if (not sys.platform.startswith("linux") or "fork" not in multiprocessing.get_all_start_methods()
            or multiprocessing.current_process().daemon):
        return 1
    from .rigorous.compiled import count_from_env

    return count_from_env("DOB_DESIGN_PROCESSES")


#: seconds past a run's wall-clock cap that the engine waits for a task that has not stopped
#: itself (a task checks the cap between its pieces of work) before it ends the run
CAP_GRACE_S = 10.0

# the tasks of the running fork map: (fn, items, remaining seconds, cap), read by the children
_FORKED: tuple | None = None


def _child_init():
    """A forked child computes on one thread (its siblings use the other cores); the parent's
    thread pool did not survive the fork."""
    from .rigorous import compiled

    os.environ["DOB_DESIGN_THREADS"] = "1"
    os.environ["DOB_DESIGN_PROCESSES"] = "1"
    compiled.reset_pool()


def _forked_call(i: int):
    from . import budget

    fn, items, deadline, cap = _FORKED
    # the run's deadline is one instant for every task (forks share the monotonic clock): a
    # task that starts late gets what is left of it, not the time left when the pool began
    with budget.wall_clock_deadline(deadline, cap):
        return _timed_call(fn, items[i])


_HEAP_KEPT = False


def keep_heap() -> None:
    """Let glibc's malloc keep and reuse freed memory in this process.  The evaluators allocate
    temporaries of megabytes per chunk, and a low trim / mmap threshold (the Dask nanny sets
    ``MALLOC_TRIM_THRESHOLD_=65536`` for its workers) maps and unmaps them on every call, which
    doubled verify's CPU time in system time.  Only the allocator's thresholds change
    (M_TRIM_THRESHOLD = -1, M_MMAP_THRESHOLD = -3 of malloc.h), once per process and only
    where such a threshold was set in the environment; elsewhere than glibc nothing is done."""
    global _HEAP_KEPT
    if _HEAP_KEPT or "MALLOC_TRIM_THRESHOLD_" not in os.environ:
        return
    _HEAP_KEPT = True
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return
    mallopt(-1, 512 << 20)
    mallopt(-3, 256 << 20)


def _timed_call(fn, arg, remaining_s=None, cap_s=None):
    """Run one task (under the time its run has left, when the run has a wall-clock cap); its
    result with the task's wall time and where it ran."""
    from .budget import wall_clock_cap

    keep_heap()
    t0 = time.perf_counter()
    with wall_clock_cap(remaining_s, cap_s):
        out = fn(arg)
    return out, {"time_s": time.perf_counter() - t0, "host": socket.gethostname(),
                 "pid": os.getpid()}


class Engine:
    """Runs lists of tasks in order of their inputs, in-process or on a Dask cluster.

    Use :meth:`start` to create one; ``Engine()`` is the in-process engine.  ``map`` returns
    the results in the order of the inputs, whatever order the workers finish in, and records
    every task (group, label, time, worker) for :meth:`computation`.
    """

    def __init__(self, client=None, cluster=None, kind: str = "in-process",
                 address: str | None = None, processes: int | None = None):
        self.client, self.cluster, self.kind, self.address = client, cluster, kind, address
        self.tasks: list[dict] = []
        self._bytes: dict = {}
        self._processes = processes

    @property
    def local(self) -> bool:
        """Whether the tasks run on this machine, in forks of this process or in it (they may
        then hold objects that cannot be sent elsewhere)."""
        return self.client is None

    @property
    def processes(self) -> int:
        """Processes the in-process engine runs a task list on (:func:`processes`)."""
        return processes() if self._processes is None else max(1, int(self._processes))

    @classmethod
    def start(cls, workers: int | None = None, scheduler: str | None = None) -> "Engine":
        """The in-process engine (no arguments), a LocalCluster of ``workers`` processes (one
        thread each), or the existing cluster at ``scheduler`` (an address such as
        ``tcp://host:8786``)."""
        if workers is not None and scheduler is not None:
            raise InputError("--workers", "give --workers or --scheduler, not both")
        if workers is None and scheduler is None:
            return cls()
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise InputError("--scheduler" if scheduler is not None else "--workers",
                             "a Dask engine needs the dask extra: pip install "
                             "'dob-design[dask]'") from None
        if scheduler is not None:
            if not isinstance(scheduler, str) or not scheduler.strip():
                raise InputError("--scheduler", "expected an address such as tcp://host:8786")
            try:
                client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise InputError("--scheduler", f"cannot connect to {scheduler} ({exc})") \
                    from None
            return cls(client, None, "dask scheduler", scheduler)
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise InputError("--workers", f"must be an integer >= 1, got {workers!r}")
        # one thread per worker process, and one compute thread inside it
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=40,
                               env={"DOB_DESIGN_THREADS": "1"})
        client = Client(cluster)
        return cls(client, cluster, "dask LocalCluster", cluster.scheduler_address)

    # -- context manager -------------------------------------------------------------------

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        self.client = self.cluster = None

    # -- work ------------------------------------------------------------------------------

    @property
    def workers(self) -> int:
        """Worker processes (of the in-process engine: :attr:`processes`)."""
        if self.client is None:
            return self.processes
        return max(1, len(self.client.scheduler_info(n_workers=-1).get("workers", {})))

    def problem_bytes(self, problem) -> bytes:
        """:func:`problem_to_bytes`, memoised per problem object."""
        key = id(problem)
        if key not in self._bytes:
            self._bytes[key] = (problem, problem_to_bytes(problem))
        return self._bytes[key][1]

    def map(self, fn, items, group: str, labels=None, progress=None) -> list:
        """``[fn(x) for x in items]``, as tasks; ``progress(done, total, result)`` after each."""
        items = list(items)
        labels = list(labels) if labels is not None else [str(i) for i in range(len(items))]
        out = [None] * len(items)
        meta = [None] * len(items)
        if self.client is None:
            n = min(self.processes, len(items))
            if n > 1:
                self._fork_map(fn, items, n, out, meta, progress)
            else:
                for i, x in enumerate(items):
                    out[i], meta[i] = _timed_call(fn, x)
                    if progress is not None:
                        progress(i + 1, len(items), out[i])
        else:
            from distributed import as_completed

            from .budget import active_cap, check_wall_clock, remaining_seconds
            from .errors import WallClockCapExceeded

            # the tasks carry the run's wall-clock cap: each stops itself on its worker, and
            # the client stops waiting when the cap has passed
            left, cap = remaining_seconds(), active_cap()
            n = len(items)
            futures = self.client.map(_timed_call, [fn] * n, items, [left] * n, [cap] * n,
                                      pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            try:
                done = as_completed(futures,
                                    timeout=None if left is None else left + CAP_GRACE_S)
                for k, f in enumerate(done, 1):
                    i = index[f.key]
                    out[i], meta[i] = f.result()
                    check_wall_clock()
                    if progress is not None:
                        progress(k, len(items), out[i])
            except (TimeoutError, WallClockCapExceeded):
                self.client.cancel(futures)
                if cap is None:
                    raise
                raise WallClockCapExceeded(cap) from None
        for label, m in zip(labels, meta):
            self.tasks.append({"group": group, "label": label, **m})
        return out

    @staticmethod
    def _fork_map(fn, items, n, out, meta, progress):
        """The tasks on ``n`` forked children (one task at a time each, in input order).

        A child that dies (killed, out of memory) ends the map with :class:`EngineError`
        instead of leaving it waiting, and a run with a wall-clock cap waits for a task at
        most until the cap (and a grace of ``CAP_GRACE_S``).  After a task's exception, the
        cap or an interrupt, the running tasks end at once and the others never start."""
        global _FORKED
        from concurrent.futures import ProcessPoolExecutor
        from concurrent.futures import TimeoutError as FutureTimeout
        from concurrent.futures.process import BrokenProcessPool

        from . import budget
        from .errors import WallClockCapExceeded

        left = budget.remaining_seconds()
        deadline, cap = None if left is None else budget.clock() + left, budget.active_cap()
        _FORKED = (fn, items, deadline, cap)
        # The objects of this process go to the collector's permanent generation while the
        # children are forked, so that a child's collections never finalise them: a
        # finaliser of another library's object (a Dask future, a ZeroMQ socket of a Jupyter
        # kernel) may take a lock that one of this process's threads held at the fork, which
        # no thread of the child releases.  The parent collects them again afterwards.
        gc.freeze()
        before = set(multiprocessing.active_children())
        pool = ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("fork"),
                                   initializer=_child_init)
        children = []
        try:
            futures = [pool.submit(_forked_call, i) for i in range(len(items))]
            children = [p for p in multiprocessing.active_children() if p not in before]
            for i, f in enumerate(futures):
                wait = None if deadline is None else max(0.0, deadline - budget.clock())
                try:
                    out[i], meta[i] = f.result(None if wait is None else wait + CAP_GRACE_S)
                except FutureTimeout:
                    raise WallClockCapExceeded(cap) from None
                budget.check_wall_clock()
                if progress is not None:
                    progress(i + 1, len(items), out[i])
        except BrokenProcessPool:
            raise EngineError(f"a forked engine process died during one of {len(items)} tasks "
                              "(killed, or out of memory); no certificate") from None
        except BaseException:
            # a task's exception, the cap or an interrupt: the tasks not begun never start and
            # the running ones end now (a child never holds the caller waiting)
            pool.shutdown(wait=False, cancel_futures=True)
            for p in children:
                p.terminate()
            for p in children:
                p.join()
            raise
        finally:
            pool.shutdown()
            gc.unfreeze()
            _FORKED = None

    def computation(self) -> dict:
        """How the work was done: the engine, its workers and every task with its time."""
        groups: dict = {}
        for t in self.tasks:
            g = groups.setdefault(t["group"], {"tasks": 0, "time_s": 0.0, "max_task_s": 0.0})
            g["tasks"] += 1
            g["time_s"] += t["time_s"]
            g["max_task_s"] = max(g["max_task_s"], t["time_s"])
        return {"engine": self.kind, "scheduler": self.address, "workers": self.workers,
                "tasks": len(self.tasks), "groups": groups,
                "task_list": [{"group": t["group"], "label": t["label"],
                               "time_s": t["time_s"], "worker": f"{t['host']}:{t['pid']}"}
                              for t in self.tasks]}
