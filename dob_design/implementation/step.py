"""One step of the exported controller: computed torque (4) plus the simplified DOB (21)-(22),
discretised by forward Euler (:mod:`.window`), as a CasADi SX function.

    step(xi, q, dq, q_r, dq_r, ddq_r) -> (tau, xi_next)

with the nominal model's M_bar(q) (its parameters theta_bar are constants of the function), the
gains Kp, Kd, Gamma, the filter constant mu and the sampling period T.  ``tau`` is the torque to
apply (clipped to the torque limits when there are some); ``xi_next`` the observer state of the
next sample.  The observer starts at xi_0 = (1/mu) Gamma dq_0 + eta_0 (:func:`initial_state`).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..errors import InputError

__all__ = ["step_function", "initial_state", "STEP_INPUTS", "STEP_OUTPUTS"]

STEP_INPUTS = ("xi", "q", "dq", "q_r", "dq_r", "ddq_r")
STEP_OUTPUTS = ("tau", "xi_next")


def step_function(problem, mu: float, period: float, limits=None,
                  name: str = "dob_step") -> ca.Function:
    """The controller step of ``problem`` at ``mu`` and sampling period ``period`` [s].

    ``tau = M_bar(q) (v + xi - (1/mu) Gamma dq)`` with v = ddq_r + Kp (q_r - q) + Kd (dq_r - dq);
    the applied torque tau_a = clip(tau, -limits, limits) (tau_a = tau without limits); and
    ``xi_next = xi + (T/mu) Gamma (v + M_bar^-1 (tau_a - tau))`` (forward Euler of (21) with
    the applied torque).
    """
    if not (np.isfinite(mu) and mu > 0):
        raise InputError("mu", f"must be a positive number, got {mu!r}")
    if not (np.isfinite(period) and period > 0):
        raise InputError("period", f"must be a positive number of seconds, got {period!r}")
    model = problem.model
    n = model.n
    xi, q, dq, qr, dqr, ddqr = (ca.SX.sym(s, n) for s in STEP_INPUTS)
    M_bar = model.M(q, ca.DM(model.theta_nominal))
    G = ca.DM(problem.gamma)
    v = ddqr + ca.mtimes(ca.DM(problem.Kp), qr - q) + ca.mtimes(ca.DM(problem.Kd), dqr - dq)
    tau = ca.mtimes(M_bar, v + xi - ca.mtimes(G, dq) / mu)
    if limits is None:
        tau_a = tau
        xi_next = xi + (period / mu) * ca.mtimes(G, v)
    else:
        lim = ca.DM(np.asarray(limits, dtype=float))
        tau_a = ca.fmin(ca.fmax(tau, -lim), lim)
        xi_next = xi + (period / mu) * ca.mtimes(G, v + ca.solve(M_bar, tau_a - tau))
    return ca.Function(name, [xi, q, dq, qr, dqr, ddqr], [tau_a, xi_next], list(STEP_INPUTS),
                       list(STEP_OUTPUTS))


def initial_state(problem, mu: float, dq0, eta0=None) -> np.ndarray:
    """xi_0 = (1/mu) Gamma dq_0 + eta_0 (eta_0: the problem's observer start by default)."""
    eta0 = problem.observer_eta0() if eta0 is None else np.asarray(eta0, dtype=float)
    return problem.gamma @ np.asarray(dq0, dtype=float) / mu + eta0
