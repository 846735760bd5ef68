"""The wall-clock safety cap of a run.

Certified numbers depend on work budgets (boxes, samples) only; seconds never decide what is
certified.  The cap is a guard against a run that would take far longer than expected: when it
is hit, :func:`check_wall_clock` raises :class:`~dob_design.errors.WallClockCapExceeded` and the
run ends without a certificate (exit code 3 on the command line), so a loaded machine can stop a
certification but never change it.

    with wall_clock_cap(600.0):
        cert = certify(problem)
"""

from __future__ import annotations

import contextlib
import contextvars
import time

from .errors import WallClockCapExceeded

__all__ = ["wall_clock_cap", "wall_clock_deadline", "check_wall_clock", "remaining_seconds", "active_cap"]

#: the clock of the cap (a module attribute so that tests can drive it deterministically)
clock = time.perf_counter

# (deadline on the clock, cap in seconds) of the innermost active cap
_DEADLINE: contextvars.ContextVar = contextvars.ContextVar("dob_design_deadline", default=None)


@contextlib.contextmanager
def wall_clock_cap(seconds: float | None, cap_s: float | None = None):
    """Run the enclosed block under a wall-clock cap of ``seconds`` (None: no cap); ``cap_s``
    is the cap the message names when it is part of a larger one (a task on a worker runs
    under the time its run has left)."""
    if seconds is None:
        yield
        return
    with wall_clock_deadline(clock() + float(seconds), seconds if cap_s is None else cap_s):
        yield


@contextlib.contextmanager
def wall_clock_deadline(deadline: float | None, cap_s: float | None):
    """Run the enclosed block until the instant ``deadline`` of :func:`clock` (None: no cap),
    the message naming the cap ``cap_s``: a forked task of a run keeps the run's own instant
    (reading the clock again to turn it into seconds left would move it)."""
    if deadline is None:
        yield
        return
    token = _DEADLINE.set((float(deadline), float(cap_s)))
    try:
        yield
    finally:
        _DEADLINE.reset(token)


def check_wall_clock() -> None:
    """Raise :class:`WallClockCapExceeded` if the active cap has passed."""
    cap = _DEADLINE.get()
    if cap is not None and clock() > cap[0]:
        raise WallClockCapExceeded(cap[1])


def remaining_seconds() -> float | None:
    """Seconds left under the active cap (None without one)."""
    cap = _DEADLINE.get()
    return None if cap is None else max(0.0, cap[0] - clock())


def active_cap() -> float | None:
    """The cap in seconds of the innermost active cap (None without one)."""
    cap = _DEADLINE.get()
    return None if cap is None else cap[1]
