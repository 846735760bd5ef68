"""kappa2_E in the inertia metric itself, through a symbolic Cholesky factor of M_bar(q)
(docs/method.md, section 6; the other forms: :mod:`~dob_design.bounds.metric_kappa2`, the
constant frame, and :mod:`~dob_design.bounds.metric_torque`).

With L(q) the lower Cholesky factor of the nominal inertia M_bar(q) = L L', q = q_r(t) - e1
(an expression of (t, e): L L' = M_bar exactly, every entry a polynomial in the entries of
M_bar, their square roots and divisions by the pivots), write eta~ = L^-T y. Then, at every
point,

* the set: ||eta~||_{M_bar}^2 = eta~' L L' eta~ = ||y||^2, so Omega_E = {e' P_e e + (w/2)
  ||eta~||_{M_bar}^2 <= l} is exactly the Euclidean level set {e' P_e e + (w/2) ||y||^2 <= l}
  of (e, y);
* the objective: ||x||_{M_bar} = ||L' x||, so ||d/dt eta*||_{M_bar} = ||L' g + L' H L^-T y||;
* the structure: with H = D (-M^-1 M_bar) (D = d eta*_closed / d e2, proved on the graph),
  L' H L^-T = -(L' D L^-T)(L' M^-1 L), and L' M^-1 L = (L^-1 M L^-T)^-1 is symmetric with
  eigenvalues in [1/s_plus, 1/s_minus] (s_minus M_bar <= M: docs/energy.md, step 1), so
  ||L' H L^-T y|| <= ||L' D L^-T|| ||y|| / s_minus.

So kappa2_E is at most the kappa2 bound of the Euclidean problem g -> L' g (affine in theta:
L is nominal), D -> L' D L^-T, c_MM = 1 / s_minus, level-set weight w (the majorant problem
H = -(L' D L^-T) / s_minus, whose box bound max ||g|| + c_MM ||D|| rho / w^1/2 is the one the
branch and bound computes): no distortion factor of a constant frame (sqrt(g_max) / (1 - f)),
no g_min in the level set. The price is the enclosure of the pivots: their square roots and
divisions are defined on a box only where the pivot's enclosure stays positive, which on a
few-joint arm holds on boxes of the starting grid, and on a real arm (the UR5's pivots down to
0.002 against entries ~ 7) only on tiny ones: there the frame or torque form applies.
"""

from __future__ import annotations

import dataclasses

import casadi as ca

__all__ = ["cholesky_factor", "cholesky_qss", "CHOLESKY_PROOF", "CHOLESKY_BOXES"]

#: the least work budget of a search for which ``kappa2_E_form = auto`` takes this form (on
#: up to three joints; the frame form below). Measured on the paper's arm, kappa2_E at w = 1/64
#: (Cholesky against frame): 20,480 boxes 951 / 863, 40,960 663 / 637, 61,440 340 / 464,
#: 100,000 233 / 318, 1,000,000 73.9 / 107.8: the pivots' enclosures are loose on the wide
#: boxes of a small search.
CHOLESKY_BOXES = 100_000

#: what the Cholesky form rests on (the method string of its bounds)
CHOLESKY_PROOF = ("eta~ = L^-T y with L L' = M_bar(q) (symbolic Cholesky, q = q_r - e1): "
                  "||eta~||_{M_bar} = ||y||, ||x||_{M_bar} = ||L' x||, ||L' H L^-T|| <= "
                  "||L' D L^-T|| / s_minus")


def cholesky_factor(S: ca.SX) -> ca.SX:
    """The lower Cholesky factor L of the symmetric n x n expression ``S`` (L L' = S), entry
    by entry (the pivots' square roots and the divisions by them as operations of the graph)."""
    n = S.shape[0]
    L = ca.SX.zeros(n, n)
    for j in range(n):
        s = S[j, j] - sum((L[j, k] ** 2 for k in range(j)), ca.SX(0))
        L[j, j] = ca.sqrt(s)
        for i in range(j + 1, n):
            L[i, j] = (S[i, j] - sum((L[i, k] * L[j, k] for k in range(j)), ca.SX(0))) / L[j, j]
    return L


def _upper_inverse(U: ca.SX) -> ca.SX:
    """U^-1 of an upper-triangular n x n expression by back substitution (upper triangular)."""
    n = U.shape[0]
    X = ca.SX.zeros(n, n)
    for i in range(n - 1, -1, -1):
        X[i, i] = 1 / U[i, i]
        for j in range(i + 1, n):
            X[i, j] = -sum((U[i, k] * X[k, j] for k in range(i + 1, j + 1)), ca.SX(0)) / U[i, i]
    return X


def cholesky_qss(qss, weight: float, s_minus: float):
    """The majorant problem of the module docstring as a quasi-steady state: ``g`` = L' g,
    ``D`` = L' D L^-T, ``H`` = -D / s_minus, ``eta_star_dot`` = g + H y (y = ``eta_tilde``),
    ``eta_star_closed`` = L' eta*, level-set weight ``weight`` (w for Omega_E). The local
    bound of ||H|| through H = D (-M^-1 M_bar) does not hold for this H, so it is switched off
    (``h_factor_proved`` False); ||H|| = ||D|| / s_minus is what c_MM = 1 / s_minus bounds."""
    problem = qss.problem
    model, n = problem.model, problem.model.n
    q = problem.reference.derivatives[0] - qss.e[:n]
    L = cholesky_factor(model.M(q, ca.DM(model.theta_nominal)))
    B = L.T
    A = _upper_inverse(B)
    D = ca.mtimes(ca.mtimes(B, ca.jacobian(qss.eta_star_closed, qss.e)[:, n:]), A)
    H = -D / float(s_minus)
    g = ca.mtimes(B, qss.g)
    return dataclasses.replace(qss, g=g, eta_star_dot=g + ca.mtimes(H, qss.eta_tilde), H=H,
                               D=ca.densify(D), eta_star_closed=ca.mtimes(B, qss.eta_star_closed),
                               functions={}, fast_weight=float(weight), h_factor_proved=False)
