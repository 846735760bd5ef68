"""Stage 5 of the pipeline: quasi-steady states and their derivatives along the closed loop.

Everything here is derived symbolically from the model and the controller implementation:

* the fast states of the DOB (eta = xi - Gamma dq / mu for the simplified form (21)-(22);
  (xi_f, chi) = ((zeta - dq) / mu, chi) for the full form (7), (10), (12)) have dynamics
  ``mu d/dt fast = F(t, e, fast, theta)`` with F independent of mu and affine in the fast state;
* the quasi-steady state solves F = 0 (mu = 0), the equilibrium of the fast states;
* the closed forms (24), (26) (eta*) and (15) (xi*, chi*), repaired as in theory.md, are kept for
  the bounds (shorter expressions) and tested against the derivation;
* ``d/dt eta* = g(t, e, theta) + H(t, e, theta) eta_tilde`` exactly, with g affine in theta.

Slow variables: e = [e1; e2] = [q_r - q; dq_r - dq], t (through q_r and tau_d) and theta.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .controller import FullDOB, LoopSymbols, SimplifiedDOB
from .problem import Problem
from .signals import T_SYM

__all__ = ["QuasiSteadyState", "derive"]


def _loop_symbols(problem: Problem, e: ca.SX, xc: ca.SX) -> tuple[LoopSymbols, dict]:
    """Controller inputs written in the error coordinates: q = q_r - e1, dq = dq_r - e2."""
    model, n = problem.model, problem.model.n
    qr, dqr, ddqr = problem.reference.derivatives[:3]
    q, dq = qr - e[:n], dqr - e[n:]
    th_bar = ca.DM(model.theta_nominal)
    M_bar, N_bar = model.M(q, th_bar), model.N(q, dq, th_bar)
    syms = LoopSymbols(t=T_SYM, q=q, dq=dq, xc=xc, qr=qr, dqr=dqr, ddqr=ddqr, M_bar=M_bar,
                       N_bar=N_bar, M_bar_fn=lambda qq: model.M(qq, th_bar))
    M, N = model.M(q, model.theta), model.N(q, dq, model.theta)
    v = ddqr + ca.mtimes(problem.Kp, e[:n]) + ca.mtimes(problem.Kd, e[n:])
    return syms, dict(q=q, dq=dq, M=M, N=N, M_bar=M_bar, N_bar=N_bar, v=v, ddqr=ddqr,
                      tau_d=problem.disturbance.expr, dtau_d=problem.disturbance.derivatives[1])


@dataclass(frozen=True, eq=False)
class QuasiSteadyState:
    """Symbolic quasi-steady state of the simplified DOB and its derivative (Theorem 2).

    Attributes
    ----------
    t, e, eta_tilde, theta : casadi.SX
        Symbols: time, tracking error (2n), eta - eta* (n), plant parameters (p).
    eta_star : casadi.SX
        eta* solved from the mu = 0 equilibrium of the fast dynamics (23).
    eta_star_closed : casadi.SX
        Closed form (24)/(26): ``(M_bar^-1 M - I) v + M_bar^-1 (N - tau_d)``.
    F : casadi.SX
        ``mu d/dt eta`` as a function of (t, e, eta, theta) (eta symbol ``eta``).
    e_dot : casadi.SX
        Error dynamics with eta = eta* + eta_tilde, straight from the closed loop.
    eta_star_dot, g, H : casadi.SX
        ``d/dt eta* = g + H eta_tilde`` along the closed loop.
    B : casadi.SX
        ``-M^-1 M_bar`` (lower block of B_e; the upper block is zero).
    """

    problem: Problem
    t: ca.SX = field(repr=False)
    e: ca.SX = field(repr=False)
    eta: ca.SX = field(repr=False)
    eta_tilde: ca.SX = field(repr=False)
    theta: ca.SX = field(repr=False)
    F: ca.SX = field(repr=False)
    eta_star: ca.SX = field(repr=False)
    eta_star_closed: ca.SX = field(repr=False)
    e_dot: ca.SX = field(repr=False)
    eta_star_dot: ca.SX = field(repr=False)
    g: ca.SX = field(repr=False)
    H: ca.SX = field(repr=False)
    B: ca.SX = field(repr=False)
    functions: dict = field(repr=False, default_factory=dict)

    def function(self, name: str) -> ca.Function:
        """Compiled ``eta_star``, ``eta_star_closed``, ``F``, ``e_dot``, ``eta_star_dot``, ``g``,
        ``H`` or ``B``; inputs are (t, e, eta_tilde, theta), or (t, e, eta, theta) for F."""
        if name not in self.functions:
            expr = getattr(self, name)
            third = self.eta if name == "F" else self.eta_tilde
            self.functions[name] = ca.Function(name, [self.t, self.e, third, self.theta], [expr],
                                               ["t", "e", "eta" if name == "F" else "eta_tilde",
                                                "theta"], [name])
        return self.functions[name]


def derive(problem: Problem) -> QuasiSteadyState:
    """Derive eta*, the error dynamics and d/dt eta* for the simplified DOB of ``problem``.

    The fast dynamics come from the controller implementation (:class:`SimplifiedDOB`) with a
    symbolic mu: ``mu d/dt eta = mu xi' - Gamma ddq`` with ``xi = eta + Gamma dq / mu``.
    """
    model, n = problem.model, problem.model.n
    e = ca.SX.sym("e", 2 * n)
    eta = ca.SX.sym("eta", n)
    eta_tilde = ca.SX.sym("eta_tilde", n)
    mu = ca.SX.sym("mu")
    xi = ca.SX.sym("xi", n)
    syms, x = _loop_symbols(problem, e, xi)
    Gamma = problem.gamma
    law = SimplifiedDOB(Kp=problem.Kp, Kd=problem.Kd, mu=mu, gamma=Gamma).law(syms)
    ddq = ca.solve(x["M"], law.tau + x["tau_d"] - x["N"])
    F_mu = mu * law.xc_dot - ca.mtimes(Gamma, ddq)
    F_mu = ca.substitute(F_mu, xi, eta + ca.mtimes(Gamma, x["dq"]) / mu)
    # F does not depend on mu (the 1/mu terms cancel); evaluate the cancelled form at mu = 1.
    F = ca.substitute(F_mu, mu, 1.0)
    A = ca.jacobian(F, eta)
    b = ca.substitute(F, eta, ca.SX.zeros(n))
    eta_star = -ca.solve(A, b)
    M, M_bar, N = x["M"], x["M_bar"], x["N"]
    eta_star_closed = (ca.mtimes(ca.solve(M_bar, M), x["v"]) - x["v"]
                       + ca.solve(M_bar, N - x["tau_d"]))
    # Error dynamics along the loop with eta = eta* + eta_tilde (closed form, tested equal).
    ddq_loop = ca.substitute(ddq, xi, eta_star_closed + eta_tilde
                             + ca.mtimes(Gamma, x["dq"]) / mu)
    ddq_loop = ca.substitute(ddq_loop, mu, 1.0)
    e_dot = ca.vertcat(e[n:], x["ddqr"] - ddq_loop)
    # At eta_tilde = 0 the loop is the nominal one, e' = A_e e (tested against e_dot); using the
    # cancelled form keeps g visibly affine in theta. e_dot is affine in eta_tilde.
    A_e = np.block([[np.zeros((n, n)), np.eye(n)], [-problem.Kp, -problem.Kd]])
    e_dot_split = ca.mtimes(A_e, e) + ca.mtimes(ca.jacobian(e_dot, eta_tilde), eta_tilde)
    eta_star_dot = (ca.jacobian(eta_star_closed, T_SYM)
                    + ca.mtimes(ca.jacobian(eta_star_closed, e), e_dot_split))
    g = ca.substitute(eta_star_dot, eta_tilde, ca.SX.zeros(n))
    H = ca.jacobian(eta_star_dot, eta_tilde)
    B = -ca.solve(M, M_bar)
    return QuasiSteadyState(problem=problem, t=T_SYM, e=e, eta=eta, eta_tilde=eta_tilde,
                            theta=model.theta, F=F, eta_star=eta_star,
                            eta_star_closed=eta_star_closed, e_dot=e_dot,
                            eta_star_dot=eta_star_dot, g=g, H=H, B=B)
