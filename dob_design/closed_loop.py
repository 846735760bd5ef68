"""Stage 3 of the pipeline: plant plus controller as one CasADi ODE.

State ``x = [q; dq; x_c]`` (x_c the controller's own state), parameter ``p = theta`` (the plant's
parameters, so one compiled loop serves every plant of the box), time ``t``:

    dq/dt  = dq
    ddq/dt = M(q, theta)^-1 (tau + tau_d(t) - N(q, dq, theta))
    dx_c/dt = controller state derivative

The controller uses the nominal parameters ``theta_nominal`` of the model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .controller import LoopSymbols, OuterController
from .errors import InputError
from .model import Manipulator
from .rigorous.compiled import content_key, memo
from .signals import T_SYM, Signal, common_period

__all__ = ["ClosedLoop", "PAPER_Q0", "PAPER_DQ0"]

#: The compiled integrators and mapped outputs of the loops built in this process, by the
#: content of their functions (a loop rebuilt for another observer start, which only sets
#: x(0), finds those of the first); emptied at 64 loops.
_SHARED: dict = {}

#: Initial condition of Section 4: q(0) = [pi/36; pi/4.5], dq(0) = 0.
PAPER_Q0 = np.array([np.pi / 36, np.pi / 4.5])
PAPER_DQ0 = np.zeros(2)


@dataclass(frozen=True, eq=False)
class ClosedLoop:
    """The closed loop of a model, a controller, a reference and a disturbance.

    Attributes
    ----------
    x, theta, t : casadi.SX
        State, plant parameters and time symbols.
    ode : casadi.SX
        Right-hand side ``f(t, x, theta)``.
    rhs : casadi.Function
        ``(t, x, theta) -> xdot``.
    outputs : casadi.Function
        ``(t, x, theta) -> (qr, e, tau, d_hat, d, tau_d)``; e = [q_r - q; dq_r - dq] and d the
        lumped disturbance (5).
    """

    model: Manipulator
    controller: OuterController
    reference: Signal
    disturbance: Signal
    x: ca.SX = field(repr=False)
    ode: ca.SX = field(repr=False)
    rhs: ca.Function = field(repr=False)
    outputs: ca.Function = field(repr=False)
    _cache: dict = field(default_factory=dict, repr=False)

    @classmethod
    def build(cls, model: Manipulator, controller: OuterController, reference: Signal,
              disturbance: Signal) -> "ClosedLoop":
        n = model.n
        if reference.n != n or reference.order < 2:
            raise InputError("reference", f"needs {n} components with 2 derivatives")
        if disturbance.n != n:
            raise InputError("disturbance", f"needs {n} components, got {disturbance.n}")
        controller = controller.validated(n)
        nx = n * controller.n_states_per_joint
        x = ca.SX.sym("x", 2 * n + nx)
        q, dq, xc = x[:n], x[n:2 * n], x[2 * n:]
        theta = model.theta
        t = T_SYM
        qr, dqr, ddqr = reference.derivatives[:3]
        th_bar = ca.DM(model.theta_nominal)
        M_bar = model.M(q, th_bar)
        N_bar = model.N(q, dq, th_bar)
        syms = LoopSymbols(t=t, q=q, dq=dq, xc=xc, qr=qr, dqr=dqr, ddqr=ddqr, M_bar=M_bar,
                           N_bar=N_bar, M_bar_fn=lambda qq: model.M(qq, th_bar))
        law = controller.law(syms)
        tau_d = disturbance.expr
        M = model.M(q, theta)
        N = model.N(q, dq, theta)
        ddq = ca.solve(M, law.tau + tau_d - N)
        ode = ca.vertcat(dq, ddq, law.xc_dot)
        d = tau_d - ca.mtimes(M - M_bar, ddq) - (N - N_bar)
        e = ca.vertcat(qr - q, dqr - dq)
        rhs = ca.Function("rhs", [t, x, theta], [ode], ["t", "x", "theta"], ["xdot"])
        outputs = ca.Function("outputs", [t, x, theta], [qr, e, law.tau, law.d_hat, d, tau_d],
                              ["t", "x", "theta"], ["qr", "e", "tau", "d_hat", "d", "tau_d"])
        # equal serialisations are the same expressions of (t, x, theta), hence the same
        # integrator and outputs, operation for operation
        cache = memo(_SHARED, content_key(rhs, outputs), dict)
        return cls(model, controller, reference, disturbance, x, ode, rhs, outputs, cache)

    @property
    def n(self) -> int:
        return self.model.n

    @property
    def period(self) -> float | None:
        """Common period of the reference and the disturbance (None if they do not share one)."""
        comps = list(self.reference.components) + list(self.disturbance.components)
        if self.reference.period is None or self.disturbance.period is None:
            return None
        return common_period([c.omega for c in comps])

    def initial_state(self, q0=None, dq0=None) -> np.ndarray:
        """``[q0; dq0; x_c(0)]``, the paper's q(0) and dq(0) = 0 by default (2-DOF)."""
        n = self.n
        q0 = PAPER_Q0 if q0 is None and n == 2 else (np.zeros(n) if q0 is None else q0)
        dq0 = np.zeros(n) if dq0 is None else dq0
        q0 = np.asarray(q0, dtype=float).reshape(-1)
        dq0 = np.asarray(dq0, dtype=float).reshape(-1)
        if q0.size != n or dq0.size != n:
            raise InputError("initial_condition", f"q0 and dq0 need {n} values each")
        M_bar0 = np.array(self.model.M(q0, self.model.theta_nominal))
        return np.concatenate([q0, dq0, self.controller.initial_state(q0, dq0, M_bar0)])

    def outputs_on_grid(self, size: int) -> ca.Function:
        """:attr:`outputs` mapped over ``size`` time points (compiled once per size)."""
        key = ("outputs", size)
        if key not in self._cache:
            self._cache[key] = self.outputs.map(size)
        return self._cache[key]

    def error(self, tgrid: np.ndarray, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """The output ``e = [q_r - q; dq_r - dq]`` on ``tgrid`` from the trajectory (q, dq):
        the reference on the grid (evaluated once per grid) minus the states, the same
        subtractions of the same values as :attr:`outputs` makes, without its torque and
        disturbances."""
        key = ("reference", tgrid[0], tgrid[-1], tgrid.size, float(np.sum(tgrid)))
        if key not in self._cache:
            self._cache[key] = self.reference.evaluate(tgrid)[:2]
        qr, dqr = self._cache[key]
        return np.concatenate([qr - q, dqr - dq])

    def integrator(self, tgrid: np.ndarray, rtol: float, atol: float,
                   max_num_steps: int = 200000) -> ca.Function:
        """A cvodes (BDF) integrator on ``tgrid``, compiled once per grid and tolerance;
        ``max_num_steps`` caps the steps between two output times."""
        key = (tgrid[0], tgrid[-1], tgrid.size, float(np.sum(tgrid)), rtol, atol, max_num_steps)
        if key not in self._cache:
            dae = {"x": self.x, "p": self.model.theta, "t": T_SYM, "ode": self.ode}
            opts = {"abstol": atol, "reltol": rtol, "max_num_steps": int(max_num_steps)}
            self._cache[key] = ca.integrator("closed_loop", "cvodes", dae, float(tgrid[0]),
                                             tgrid.tolist(), opts)
        return self._cache[key]
