"""The multi-start IPOPT polish of a kappa2 search (:mod:`dob_design.bounds.kappa2_problem`):
the sampled maximum of ||d/dt eta*|| over Omega_l, improved by local optimisation.

Only the sampled (attained) value comes from here; the certified bound is the branch and
bound's.  The solver is built once per content of its problem in this process: the searches
over the nested level sets of one weight (kappa2_w and every K(rho)) differ only in the level,
a bound of the constraint, and each build derives the Hessian of the Lagrangian (a fifth of a
second on a 3-link arm).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..rigorous.compiled import content_key, memo

__all__ = ["polish"]

#: the IPOPT solvers built in this process, by the content of their problem (serialised
#: expressions); emptied at 32 solvers
_SOLVERS: dict = {}
#: IPOPT's options (quiet, at most 200 iterations)
OPTIONS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
           "ipopt.max_iter": 200, "ipopt.tol": 1e-10}


def _solver(z, f, g):
    """``nlpsol`` of min f(z) s.t. g(z), once per content: a solve depends on the problem
    and its inputs alone (IPOPT keeps no warm start between calls)."""
    return memo(_SOLVERS, content_key(ca.Function("nlp", [z], [f, g])),
                lambda: ca.nlpsol("kappa2_polish", "ipopt", {"x": z, "f": f, "g": g}, OPTIONS),
                32)


def polish(prob, starts):
    """Multi-start IPOPT for a :class:`~dob_design.bounds.kappa2_problem.Kappa2Problem`:
    maximise ||d/dt eta*||^2 subject to V = e' P e + (weight/2) ||eta~||^2 <= l and the boxes,
    from each column of ``starts``.  Returns (the best value attained, its point) with the
    point pulled back inside Omega_l, (-inf, None) when every start fails."""
    f, qss = prob.f_sym
    n = prob.n
    z = ca.vertcat(qss.t, qss.e, qss.eta_tilde, qss.theta)
    obj = ca.sumsqr(qss.eta_star_dot)
    cons = ca.bilin(prob.P, qss.e, qss.e) + 0.5 * prob.weight * ca.sumsqr(qss.eta_tilde)
    solver = _solver(z, -obj, cons)
    big = 1e6
    lbx = np.concatenate([[0.0], -big * np.ones(3 * n), prob.theta_lo])
    ubx = np.concatenate([[prob.period], big * np.ones(3 * n), prob.theta_hi])
    best, best_pt = -np.inf, None
    for x0 in starts.T:
        try:
            sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=-np.inf, ubg=prob.l)
        except RuntimeError:
            continue
        x = np.clip(np.array(sol["x"]).ravel(), lbx, ubx)
        t, e, eta, th = x[:1], x[1:1 + 2 * n], x[1 + 2 * n:1 + 3 * n], x[1 + 3 * n:]
        V = e @ prob.P @ e + 0.5 * prob.weight * eta @ eta
        if V > prob.l:  # pull back inside Omega_l so the value is attained at a feasible point
            s = np.sqrt(prob.l / V) * (1 - 1e-12)
            e, eta = e * s, eta * s
        val = prob.point_values(t, e[:, None], eta[:, None], th[:, None])[0]
        if val > best:
            best, best_pt = val, np.concatenate([t, e, eta, th])
    return best, best_pt
