"""Closed-loop simulation with CasADi's cvodes (BDF) integrator and the result object."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .closed_loop import ClosedLoop
from .errors import InputError, SolverError

__all__ = ["simulate", "SimulationResult"]


#: The signals a run's outputs give on its grid, in the order of ``ClosedLoop.outputs``.
SIGNALS = ("qr", "e", "tau", "d_hat", "d", "tau_d")


@dataclass
class SimulationResult:
    """Trajectories on the output grid; arrays are shaped (n, len(t)) except ``t``.

    The signals (``qr``, ``e``, ``tau``, ``d_hat``, ``d``, ``tau_d``) are evaluated on the grid
    when first read, by ``signals(names)`` (a dict of arrays; ``e`` alone is the reference on
    the grid minus the states, :meth:`ClosedLoop.error`): a run whose caller reads only the
    tracking error (validation, falsification) does not evaluate the torque and the
    disturbances at every output point, which cost about as much as the integration.  A
    pickled result carries every signal.

    Attributes
    ----------
    t : ndarray
    q, dq, qr : ndarray
        Joint positions, velocities and the reference.
    e : ndarray, shape (2 n, len(t))
        Tracking error [q_r - q; dq_r - dq].
    tau, d_hat, d, tau_d : ndarray
        Applied torque, disturbance estimate, lumped disturbance (5), external disturbance.
    xc : ndarray
        Controller state.
    stats : dict
        Integrator statistics (steps, right-hand side and Jacobian evaluations, wall time).
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    xc: np.ndarray
    signals: Callable[[tuple], dict] = field(repr=False, compare=False)
    stats: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    _values: dict = field(default_factory=dict, repr=False, compare=False)

    def _signal(self, name: str) -> np.ndarray:
        if name not in self._values:
            for k, v in self.signals(("e",) if name == "e" else SIGNALS).items():
                self._values.setdefault(k, v)
        return self._values[name]

    def __getstate__(self):
        for name in SIGNALS:
            self._signal(name)
        return {**self.__dict__, "signals": None, "_values": dict(self._values)}

    qr = property(lambda self: self._signal("qr"), doc="The reference q_r.")
    e = property(lambda self: self._signal("e"), doc="The tracking error [q_r - q; dq_r - dq].")
    tau = property(lambda self: self._signal("tau"), doc="The applied torque.")
    d_hat = property(lambda self: self._signal("d_hat"), doc="The disturbance estimate.")
    d = property(lambda self: self._signal("d"), doc="The lumped disturbance (5).")
    tau_d = property(lambda self: self._signal("tau_d"), doc="The external disturbance.")

    @property
    def error_norm(self) -> np.ndarray:
        """||q_r(t) - q(t)|| on the grid."""
        return np.linalg.norm(self.e[: self.q.shape[0]], axis=0)

    def _second_half(self) -> np.ndarray:
        return self.t >= self.t[0] + 0.5 * (self.t[-1] - self.t[0])

    def error_summary(self) -> dict:
        """The tracking figures of merit of :meth:`summary` (the tracking error alone)."""
        late = self._second_half()
        return {"max_error": float(self.error_norm.max()),
                "steady_state_error": float(self.error_norm[late].max())}

    def summary(self) -> dict:
        """The figures of merit the CLI prints and writes."""
        late = self._second_half()
        return {
            **self.error_summary(),
            "max_estimation_error": float(np.linalg.norm(self.d_hat - self.d, axis=0)[late].max()),
            "max_torque": float(np.abs(self.tau).max()),
        }

    def to_json(self) -> dict:
        return {**self.info, **self.summary(), "integrator": self.stats}

    def plot(self, ax=None, what="error", label=None):
        """Plot ``error`` (||q_r - q||), ``q`` (with q_r), ``estimation`` or ``tau``."""
        import matplotlib.pyplot as plt

        fig = ax.figure if ax is not None else plt.figure(figsize=(6, 3))
        ax = ax if ax is not None else fig.add_subplot()
        if what == "error":
            ax.plot(self.t, self.error_norm, label=label)
            ax.set_ylabel(r"$\|q_r - q\|$ [rad]")
        elif what == "q":
            for j in range(self.q.shape[0]):
                line, = ax.plot(self.t, self.q[j], label=f"$q_{j + 1}$")
                ax.plot(self.t, self.qr[j], "--", color=line.get_color(), label=f"$q_{{r{j + 1}}}$")
            ax.set_ylabel("angle [rad]")
        elif what == "estimation":
            for j in range(self.q.shape[0]):
                ax.plot(self.t, self.d_hat[j] - self.d[j], label=(label or "") + f" joint {j + 1}")
            ax.set_ylabel(r"$\hat d - d$ [N m]")
        elif what == "tau":
            for j in range(self.q.shape[0]):
                ax.plot(self.t, self.tau[j], label=f"$\\tau_{j + 1}$")
            ax.set_ylabel(r"$\tau$ [N m]")
        else:
            raise InputError("what", f"unknown plot {what!r}")
        ax.set_xlabel("t [s]")
        ax.grid(True, alpha=0.3)
        if label is not None or what in ("q", "tau", "estimation"):
            ax.legend(loc="upper right", fontsize="small")
        return fig


#: Pieces a run with a step cap is integrated in (the cap is checked after each).
_CAPPED_PIECES = 20


#: Most output points of one run (t_final / dt + 1): a million points of a 3-link loop's state
#: and signals take about 200 MB.
MAX_OUTPUT_POINTS = 1_000_000


def check_duration(t_final, dt: float = 0.01, field: str = "t_final") -> float:
    """``t_final`` as a float, or :class:`InputError` (``field``) unless 0 < t_final and the
    output grid of spacing ``dt`` has at most :data:`MAX_OUTPUT_POINTS` points."""
    t_final = float(t_final)
    if not np.isfinite(t_final) or t_final <= 0:
        raise InputError(field, f"must be a positive number of seconds, got {t_final:g}")
    if not dt > 0:
        raise InputError("dt", f"must be positive, got {dt}")
    if t_final / dt + 1 > MAX_OUTPUT_POINTS:
        raise InputError(field, f"{t_final:g} s needs {t_final / dt + 1:.3g} output points at "
                         f"dt = {dt:g} s, more than the {MAX_OUTPUT_POINTS:.0e} a run may "
                         f"hold; use at most {(MAX_OUTPUT_POINTS - 1) * dt:g} s")
    return t_final


def simulate(loop: ClosedLoop, t_final: float = 40.0, plant="actual", dt: float = 0.01,
             rtol: float = 1e-8, atol: float = 1e-10, q0=None, dq0=None,
             max_steps: int | None = None) -> SimulationResult:
    """Integrate the closed loop from t = 0 to ``t_final`` with cvodes (BDF, Newton).

    Parameters
    ----------
    loop : ClosedLoop
    t_final : float
        Final time [s].
    plant : "nominal", "actual" or array_like
        The plant's parameters theta.
    dt : float
        Output grid spacing [s]; the integrator chooses its own steps.
    rtol, atol : float
        cvodes relative and absolute tolerances.
    q0, dq0 : array_like, optional
        Initial condition (the paper's by default).
    max_steps : int, optional
        Step cap of the whole run: the run is integrated in twenty pieces and stopped with a
        :class:`SolverError` as soon as more steps than this have been taken (checked after
        each piece; no output interval may need more either).  None: one piece, no cap.
    """
    t_final = check_duration(t_final, dt)
    for name, tol in (("rtol", rtol), ("atol", atol)):
        if not 0 < tol < 1:
            raise InputError(name, f"must lie in (0, 1), got {tol}")
    theta = loop.model.parameters(plant)
    steps = max(1, int(round(t_final / dt)))
    tgrid = np.linspace(0.0, t_final, steps + 1)
    x0 = np.asarray(loop.initial_state(q0, dq0), dtype=float).ravel()
    if max_steps is None:
        pieces = [np.arange(tgrid.size)]
        per_interval = 200000
    else:
        if not (isinstance(max_steps, int) and max_steps > 0):
            raise InputError("max_steps", f"must be a positive integer, got {max_steps!r}")
        cuts = np.unique(np.linspace(0, tgrid.size - 1, _CAPPED_PIECES + 1).astype(int))
        pieces = [np.arange(a, b + 1) for a, b in zip(cuts[:-1], cuts[1:])]
        per_interval = max_steps
    start = time.perf_counter()
    # each piece's output starts at its first grid time (the previous piece's last column)
    columns, stats = [x0[:, None]], {"solver": "cvodes (BDF)", "rtol": rtol, "atol": atol}
    counters = ("nsteps", "nfevals", "nlinsetups", "netfails", "nniters", "nncfails", "njevals")
    for idx in pieces:
        F = loop.integrator(tgrid[idx], rtol, atol, per_interval)
        try:
            xs = np.array(F(x0=columns[-1][:, -1], p=theta)["xf"])
        except RuntimeError as exc:
            raise SolverError(f"cvodes failed: {str(exc).splitlines()[-1]}") from None
        st = F.stats()
        for k in counters:
            if k in st:
                stats[k] = stats.get(k, 0) + int(np.sum(st[k]))
        if not bool(st.get("success", True)):
            raise SolverError(f"cvodes did not reach t = {t_final}: "
                              f"{st.get('return_status', '?')}")
        if max_steps is not None and stats.get("nsteps", 0) > max_steps:
            raise SolverError(f"step cap: more than {max_steps} cvodes steps before "
                              f"t = {tgrid[idx[-1]]:g} s of {t_final:g} s")
        columns.append(xs[:, 1:])
    xs = np.concatenate(columns, axis=1)
    stats.update(wall_time_s=time.perf_counter() - start, success=True)
    n = loop.n

    def signals(names):
        if names == ("e",):
            return {"e": loop.error(tgrid, xs[:n], xs[n:2 * n])}
        outs = loop.outputs_on_grid(tgrid.size)(tgrid.reshape(1, -1), xs, theta)
        return {k: np.array(o) for k, o in zip(SIGNALS, outs)}

    info = {**loop.controller.describe(), "disturbance": loop.disturbance.name,
            "t_final": t_final, "model": loop.model.name,
            "theta": theta.tolist()}
    return SimulationResult(t=tgrid, q=xs[:n], dq=xs[n:2 * n], xc=xs[2 * n:], signals=signals,
                            stats=stats, info=info)
