"""Stage 5 of the pipeline: quasi-steady states and their derivatives along the closed loop.

Everything here is derived symbolically from the model and the controller implementation:

* the fast states of the DOB (eta = xi - Gamma dq / mu for the simplified form (21)-(22);
  (xi_f, chi) = ((zeta - dq) / mu, chi) for the full form (7), (10), (12)) have dynamics
  ``mu d/dt fast = F(t, e, fast, theta)`` with F independent of mu and affine in the fast state;
* the quasi-steady state solves F = 0 (mu = 0), the equilibrium of the fast states;
* the closed forms (24), (26) (eta*) and (15) (xi*, chi*), repaired as in docs/method.md (section 3), are kept for
  the bounds (shorter expressions) and tested against the derivation;
* ``d/dt eta* = g(t, e, theta) + H(t, e, theta) eta_tilde`` exactly, with g affine in theta:
  e' and d/dt eta* are proved affine in eta_tilde on the expression graph
  (:func:`dob_design.rigorous.symbolic.prove_affine`), so g = (d/dt eta*)(eta_tilde = 0) and
  H = d(d/dt eta*)/d eta_tilde, built from the same graph, give the identity everywhere; and
  ``H = D B`` (D = d eta*/d e2, B = -M^-1 M_bar) by the chain rule once d tau / d xi = M_bar
  holds structurally (``QuasiSteadyState.proofs``, ``h_factor_proved``).

Slow variables: e = [e1; e2] = [q_r - q; dq_r - dq], t (through q_r and tau_d) and theta.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .controller import FullDOB, LoopSymbols, SimplifiedDOB
from .errors import SolverError
from .lyapunov import error_matrix
from .problem import Problem
from .rigorous.symbolic import prove_affine
from .signals import T_SYM

__all__ = ["QuasiSteadyState", "FullQuasiSteadyState", "derive", "derive_full", "loop_symbols",
           "preconditioned_solve", "ldl_solve"]


def preconditioned_solve(A: np.ndarray):
    """X^-1 b written as A (A' X A)^-1 A' b (the same value for any invertible float A).

    CasADi writes the inverse of a symbolic n x n matrix by cofactors over its determinant.
    For the inertia of a real arm (lambda_min(M) ~ 0.002 against entries ~ 7 on the UR5) the
    enclosure of det(M) contains 0 on all but tiny boxes of the joint angles, and every bound
    of an expression through M^-1 is then undefined; with A ~ chol(M_bar(q_c))^-T the matrix
    A' X A is near the identity over the joint angles and its determinant stays enclosed away
    from 0 on boxes of a useful size (dob_design/bounds/metric_kappa2.py)."""
    Ad = ca.DM(np.asarray(A, dtype=float))

    def solve(X, b):
        return ca.mtimes(Ad, ldl_solve(ca.mtimes(ca.mtimes(Ad.T, X), Ad), ca.mtimes(Ad.T, b)))
    return solve


def ldl_solve(S, b):
    """S^-1 b for a symmetric S by the LDL' factorisation without pivoting, written out: no
    square roots, n pivots d_k (where one vanishes the expression is undefined, and so is
    every enclosure of it over a box holding that point).

    CasADi's own ``solve`` of a symbolic matrix is a Gram-Schmidt QR (a square root of each
    column's norm, its squares' remainders compounding): on the UR5's frame matrix A' M A,
    whose entries' affine enclosures carry remainders about half their size on boxes 2e-2 of
    the period wide, the first such root is undefined (docs/method.md)."""
    n = S.shape[0]
    Lm = [[None] * n for _ in range(n)]
    d = [None] * n
    for j in range(n):
        dj = S[j, j]
        for k in range(j):
            dj = dj - Lm[j][k] * Lm[j][k] * d[k]
        d[j] = dj
        for i in range(j + 1, n):
            v = S[i, j]
            for k in range(j):
                v = v - Lm[i][k] * Lm[j][k] * d[k]
            Lm[i][j] = v / dj
    cols = []
    for c in range(b.shape[1]):
        z = [None] * n
        for i in range(n):
            v = b[i, c]
            for k in range(i):
                v = v - Lm[i][k] * z[k]
            z[i] = v
        x = [None] * n
        for i in reversed(range(n)):
            v = z[i] / d[i]
            for k in range(i + 1, n):
                v = v - Lm[k][i] * x[k]
            x[i] = v
        cols.append(ca.vertcat(*x))
    return ca.horzcat(*cols)


def loop_symbols(problem: Problem, e: ca.SX, xc: ca.SX,
                 solve=ca.solve) -> tuple[LoopSymbols, dict]:
    """Controller inputs written in the error coordinates: q = q_r - e1, dq = dq_r - e2."""
    model, n = problem.model, problem.model.n
    qr, dqr, ddqr = problem.reference.derivatives[:3]
    q, dq = qr - e[:n], dqr - e[n:]
    th_bar = ca.DM(model.theta_nominal)
    M_bar, N_bar = model.M(q, th_bar), model.N(q, dq, th_bar)
    syms = LoopSymbols(t=T_SYM, q=q, dq=dq, xc=xc, qr=qr, dqr=dqr, ddqr=ddqr, M_bar=M_bar,
                       N_bar=N_bar, M_bar_fn=lambda qq: model.M(qq, th_bar), solve=solve)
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
    #: weight w of the fast variable in the level set V = e' P_e e + w |eta~|^2 / 2
    fast_weight: float = 1.0
    #: how the structure used by the bounds was proved (method strings of the certificate)
    proofs: tuple = ()
    #: H = D B (D = d eta*/d e2, B = -M^-1 M_bar) proved by the chain rule on the graph
    h_factor_proved: bool = False
    #: the factor D of the kappa2 bound's K >= ||H|| (K = c_MM ||D||) where it is not
    #: d eta*_closed / d e2 (None: that Jacobian); bounds/metric_kappa2.py
    D: ca.SX | None = field(repr=False, default=None)
    #: ||H|| <= ||M^-1 M_bar|| ||D|| holds for this quasi-steady state's H and D (the kappa2
    #: bound's K = c_MM ||D||): H = D B proved here, or on the quasi-steady state a frame's was
    #: made from (bounds/metric_kappa2.py keeps this while it switches h_factor_proved off)
    k_factor_proved: bool = False
    #: the torque form Z = M_bar eta*_closed = (M - M_bar) v + N - tau_d of the closed form
    #: (24)/(26), written without a solve (None where eta* has no such form: the full DOB's
    #: blocks); bounds/metric_torque.py
    torque: ca.SX | None = field(repr=False, default=None)
    #: D_Z = d torque / d e2 as a ca.Function of (q, dq, theta) (:func:`torque_form`), None
    #: where the chain rule was not checked on the graph
    torque_rate: ca.Function | None = field(repr=False, default=None)
    #: a certified upper bound of ||D|| over the bound's whole (t, e) domain and parameter box
    #: (the torque form's drift: bounds/torque_rate.py), None: none
    D_cap: float | None = None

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


def derive(problem: Problem, precondition: np.ndarray | None = None) -> QuasiSteadyState:
    """Derive eta*, the error dynamics and d/dt eta* for the simplified DOB of ``problem``.

    The fast dynamics come from the controller implementation (:class:`SimplifiedDOB`) with a
    symbolic mu: ``mu d/dt eta = mu xi' - Gamma ddq`` with ``xi = eta + Gamma dq / mu``.
    ``precondition`` (an invertible n x n float matrix A): every solve with M or M_bar written
    as :func:`preconditioned_solve` (the same functions, other expressions).
    """
    model, n = problem.model, problem.model.n
    e = ca.SX.sym("e", 2 * n)
    eta = ca.SX.sym("eta", n)
    eta_tilde = ca.SX.sym("eta_tilde", n)
    mu = ca.SX.sym("mu")
    xi = ca.SX.sym("xi", n)
    solve = ca.solve if precondition is None else preconditioned_solve(precondition)
    syms, x = loop_symbols(problem, e, xi, solve)
    Gamma = problem.gamma
    law = SimplifiedDOB(Kp=problem.Kp, Kd=problem.Kd, mu=mu, gamma=Gamma).law(syms)
    ddq = solve(x["M"], law.tau + x["tau_d"] - x["N"])
    F_mu = mu * law.xc_dot - ca.mtimes(Gamma, ddq)
    F_mu = ca.substitute(F_mu, xi, eta + ca.mtimes(Gamma, x["dq"]) / mu)
    # F does not depend on mu (the 1/mu terms cancel); evaluate the cancelled form at mu = 1.
    F = ca.substitute(F_mu, mu, 1.0)
    A = ca.jacobian(F, eta)
    b = ca.substitute(F, eta, ca.SX.zeros(n))
    eta_star = -ca.solve(A, b)
    M, M_bar, N = x["M"], x["M_bar"], x["N"]
    eta_star_closed = (ca.mtimes(solve(M_bar, M), x["v"]) - x["v"]
                       + solve(M_bar, N - x["tau_d"]))
    # M_bar eta*_closed, term by term: M_bar (M_bar^-1 M v - v + M_bar^-1 (N - tau_d)),
    # written as a function of (q, dq, v) so that its derivative in e2 is one of (q, dq, theta)
    torque, torque_rate = torque_form(problem, x, e)
    # Error dynamics along the loop with eta = eta* + eta_tilde (closed form, tested equal).
    ddq_loop = ca.substitute(ddq, xi, eta_star_closed + eta_tilde
                             + ca.mtimes(Gamma, x["dq"]) / mu)
    ddq_loop = ca.substitute(ddq_loop, mu, 1.0)
    e_dot = ca.vertcat(e[n:], x["ddqr"] - ddq_loop)
    # At eta_tilde = 0 the loop is the nominal one, e' = A_e e (tested against e_dot); using the
    # cancelled form keeps g visibly affine in theta. e_dot is affine in eta_tilde.
    A_e = error_matrix(problem.Kp, problem.Kd)
    e_dot_split = ca.mtimes(A_e, e) + ca.mtimes(ca.jacobian(e_dot, eta_tilde), eta_tilde)
    eta_star_dot = (ca.jacobian(eta_star_closed, T_SYM)
                    + ca.mtimes(ca.jacobian(eta_star_closed, e), e_dot_split))
    g = ca.substitute(eta_star_dot, eta_tilde, ca.SX.zeros(n))
    H = ca.jacobian(eta_star_dot, eta_tilde)
    B = -solve(M, M_bar)
    proofs = _affine_proofs(e_dot, eta_star_dot, eta_tilde)
    h_factor = prove_h_factor(law.tau, xi, x, e_dot[:n], eta_tilde)
    if h_factor:
        proofs += (H_FACTOR_PROOF,)
    return QuasiSteadyState(problem=problem, t=T_SYM, e=e, eta=eta, eta_tilde=eta_tilde,
                            theta=model.theta, F=F, eta_star=eta_star,
                            eta_star_closed=eta_star_closed, e_dot=e_dot,
                            eta_star_dot=eta_star_dot, g=g, H=H, B=B, proofs=proofs,
                            h_factor_proved=h_factor, k_factor_proved=h_factor,
                            torque=torque, torque_rate=torque_rate)


def torque_form(problem: Problem, x: dict, e: ca.SX):
    """Z = (M - M_bar) v + N - tau_d along the loop (``x`` of :func:`loop_symbols`) and, where
    the chain rule makes it one, D_Z = dZ/d e2 as a function of (q, dq, theta) alone:

        Z(t, e) = Zf(q_r - e1, dq_r - e2, v, t),  v = ddq_r + Kp e1 + Kd e2,
        dZ/d e2 = (dZf/dv) Kd - dZf/d(dq) = (M(q, theta) - M_bar(q)) Kd - dN/d(dq),

    checked on the graph: q does not read e2, d(dq)/d e2 = -I and dv/d e2 = Kd exactly, and
    the rate reads neither v nor t. Returns (Z, ca.Function("D_Z", [q, dq, theta], [D_Z])),
    the function None where a check fails (bounds/torque_rate.py then has no cap)."""
    model, n = problem.model, problem.model.n
    qs, dqs, vs = (ca.SX.sym(k, n) for k in ("q", "dq", "v"))
    th_bar = ca.DM(model.theta_nominal)
    Zf = (ca.mtimes(model.M(qs, model.theta) - model.M(qs, th_bar), vs)
          + model.N(qs, dqs, model.theta) - x["tau_d"])
    Z = ca.substitute(Zf, ca.vertcat(qs, dqs, vs), ca.vertcat(x["q"], x["dq"], x["v"]))
    rate = ca.densify(ca.mtimes(ca.jacobian(Zf, vs), ca.DM(problem.Kd))
                      - ca.jacobian(Zf, dqs))
    e2 = e[n:]

    def constant(expr, value) -> bool:
        J = ca.densify(ca.jacobian(expr, e2))
        if ca.depends_on(J, ca.vertcat(T_SYM, e, model.theta)):
            return False
        return bool(np.array_equal(np.array(ca.evalf(J)), np.asarray(value, dtype=float)))

    ok = (not ca.depends_on(x["q"], e2) and constant(x["dq"], -np.eye(n))
          and constant(x["v"], problem.Kd) and not ca.depends_on(x["tau_d"], e)
          and not ca.depends_on(rate, ca.vertcat(vs, T_SYM)))
    return Z, (ca.Function("D_Z", [qs, dqs, model.theta], [rate], ["q", "dq", "theta"],
                           ["D_Z"]) if ok else None)


H_FACTOR_PROOF = ("H = (d eta*/d e2) (-M^-1 M_bar) by the chain rule (d tau/d eta~ = M_bar "
                  "structurally)")


def prove_h_factor(tau, w, x, e1_dot, fast) -> bool:
    """Whether ``H = D B`` (D = d eta*/d e2, B = -M^-1 M_bar) follows from the graph.

    ``H = (d eta*/d e) (d e'/d fast)`` (chain rule: eta* does not depend on the fast state)
    with ``d e1'/d fast = 0`` and ``d e2'/d fast = -d ddq/d w`` where
    ``ddq = M^-1 (tau + tau_d - N)`` and only tau depends on the controller state w; so
    ``d e2'/d fast = -M^-1 d tau/d w = B`` as soon as ``d tau/d w`` is M_bar entry by entry
    (checked structurally, ``casadi.is_equal``)."""
    n = w.numel()
    J = ca.jacobian(tau, w)
    return (not ca.depends_on(ca.vertcat(ca.vec(x["M"]), x["tau_d"], x["N"]), w)
            and not ca.depends_on(e1_dot, fast)
            and all(ca.is_equal(J[i, j], x["M_bar"][i, j], 8)
                    for i in range(n) for j in range(n)))


def _affine_proofs(e_dot, star_dot, w, var: str = "eta~") -> tuple:
    """Proofs that e' and d/dt (the quasi-steady state) are affine in ``w``: the identity
    ``d/dt eta* = g + H eta~`` then holds everywhere (module docstring).  A failed proof raises
    :class:`~dob_design.errors.SolverError`: the bounds would rest on an unproved identity."""
    out = []
    for expr, name in ((e_dot, "e'"), (star_dot, "d/dt eta*")):
        proof = prove_affine(expr, w, name, var)
        if not proof.proved:
            raise SolverError(f"the identity d/dt eta* = g + H {var} is not proved: "
                              f"{proof.method}")
        out.append(proof.method)
    return tuple(out)


@dataclass(frozen=True, eq=False)
class FullQuasiSteadyState:
    """Quasi-steady state of the full DOB (7), (10), (12) and the quantities of Theorem 1.

    Fast states (xi_f, chi) = ((zeta - dq)/mu, chi); psi = [xi~; chi~ + Gz xi~] with
    ``mu psi' = A_psi psi - mu psi*'``, ``psi* = [xi*; chi* + Gz xi*]`` (= [-Gz^-1 v; eta*]).

    Attributes
    ----------
    xi_star, chi_star : casadi.SX
        Solved from the mu = 0 equilibrium of the fast dynamics.
    xi_star_closed, chi_star_closed : casadi.SX
        Closed forms (15)/(26): ``-Gz^-1 v`` and ``M_bar^-1 (M v + N - tau_d)``.
    A_psi : casadi.SX
        Jacobian of ``mu psi'`` in psi (independent of psi: the fast dynamics are affine).
    e_dot : casadi.SX
        Error dynamics with the fast states at psi* + psi.
    psi_star, psi_star_dot : casadi.SX
        ``psi*`` and its derivative along the loop.
    """

    problem: Problem
    gamma_zeta: np.ndarray
    gamma_chi: np.ndarray
    t: ca.SX = field(repr=False)
    e: ca.SX = field(repr=False)
    psi: ca.SX = field(repr=False)
    theta: ca.SX = field(repr=False)
    fast: ca.SX = field(repr=False)
    F: ca.SX = field(repr=False)
    xi_star: ca.SX = field(repr=False)
    chi_star: ca.SX = field(repr=False)
    xi_star_closed: ca.SX = field(repr=False)
    chi_star_closed: ca.SX = field(repr=False)
    A_psi: ca.SX = field(repr=False)
    e_dot: ca.SX = field(repr=False)
    psi_star: ca.SX = field(repr=False)
    psi_star_dot: ca.SX = field(repr=False)
    functions: dict = field(repr=False, default_factory=dict)
    #: tau of the loop in (t, e, psi, theta), and the loop's symbols (M, M_bar, N, tau_d, ...):
    #: the graph on which H = D B is proved (:func:`prove_h_factor`)
    tau_psi: ca.SX = field(repr=False, default=None)
    loop: dict = field(repr=False, default_factory=dict)

    def function(self, name: str) -> ca.Function:
        """Compiled expression ``name`` of (t, e, psi, theta) (``F`` takes the fast states),
        built once."""
        if name not in self.functions:
            third = self.fast if name == "F" else self.psi
            self.functions[name] = ca.Function(name, [self.t, self.e, third, self.theta],
                                               [getattr(self, name)])
        return self.functions[name]

    def psi_star_dot_function(self) -> ca.Function:
        """``(t, e, psi2, theta) -> d/dt psi*`` (psi1 does not enter: the error dynamics see
        only ``-M^-1 M_bar psi2``)."""
        n = self.problem.model.n
        w = ca.SX.sym("psi2", n)
        expr = ca.substitute(self.psi_star_dot, self.psi, ca.vertcat(ca.SX.zeros(n), w))
        return ca.Function("psi_star_dot", [self.t, self.e, w, self.theta], [expr])

    def block(self, alpha: float, which: int) -> QuasiSteadyState:
        """One block of psi* (0: xi* = -Gz^-1 v, 1: chi* + Gz xi* = eta*) as a kappa2 problem.

        kappa2 of Theorem 1 bounds ``||P_psi psi*'||`` over
        ``V = e' P_e e + |psi1|^2/2 + alpha |psi2|^2/2 <= l``; psi* depends on the loop only through
        psi2, which plays the part of eta~ with level-set weight alpha (``fast_weight``), and
        ``||P_psi psi*'||^2 <= max ||psi1*'||^2 + alpha^2 max ||psi2*'||^2``.
        """
        n = self.problem.model.n
        w = ca.SX.sym("psi2", n)
        sub = ca.vertcat(ca.SX.zeros(n), w)
        rows = slice(0, n) if which == 0 else slice(n, 2 * n)
        s_closed = self.psi_star[rows]
        s_dot = ca.substitute(self.psi_star_dot[rows], self.psi, sub)
        g = ca.substitute(s_dot, w, ca.SX.zeros(n))
        H = ca.jacobian(s_dot, w)
        e_dot = ca.substitute(self.e_dot, self.psi, sub)
        proofs = _affine_proofs(e_dot, s_dot, w, "psi2")
        h_factor = prove_h_factor(ca.substitute(self.tau_psi, self.psi, sub), w, self.loop,
                             e_dot[:n], w)
        if h_factor:
            proofs += (H_FACTOR_PROOF,)
        M = self.problem.model.M(self.problem.reference.derivatives[0] - self.e[:n],
                                 self.theta)
        M_bar = ca.substitute(M, self.theta, ca.DM(self.problem.model.theta_nominal))
        return QuasiSteadyState(
            problem=self.problem, t=self.t, e=self.e, eta=w, eta_tilde=w, theta=self.theta,
            F=ca.SX.zeros(n), eta_star=s_closed, eta_star_closed=s_closed,
            e_dot=e_dot, eta_star_dot=s_dot, g=g, H=H,
            B=-ca.solve(M, M_bar), fast_weight=float(alpha), proofs=proofs,
            h_factor_proved=h_factor, k_factor_proved=h_factor)


def derive_full(problem: Problem, gamma_zeta=None, gamma_chi=None) -> FullQuasiSteadyState:
    """Derive xi*, chi*, A_psi and psi*' for the full DOB from :class:`FullDOB` itself."""
    from .controller import spd_matrix

    model, n = problem.model, problem.model.n
    Gz = spd_matrix("gamma_zeta", problem.gamma if gamma_zeta is None else gamma_zeta, n)
    Gc = spd_matrix("gamma_chi", problem.gamma if gamma_chi is None else gamma_chi, n)
    e = ca.SX.sym("e", 2 * n)
    psi = ca.SX.sym("psi", 2 * n)
    fast = ca.SX.sym("fast", 2 * n)  # (xi_f, chi)
    mu = ca.SX.sym("mu")
    zc = ca.SX.sym("zc", 2 * n)  # controller state (zeta, chi)
    syms, x = loop_symbols(problem, e, zc)
    law = FullDOB(Kp=problem.Kp, Kd=problem.Kd, mu=mu, gamma_zeta=Gz, gamma_chi=Gc).law(syms)
    ddq = ca.solve(x["M"], law.tau + x["tau_d"] - x["N"])
    xi_f, chi = fast[:n], fast[n:]
    state = ca.vertcat(x["dq"] + mu * xi_f, chi)  # zeta = dq + mu xi_f
    # mu xi_f' = zeta' - ddq;  mu chi' = mu * (chi' from the controller)
    F = ca.vertcat(law.xc_dot[:n] - ddq, mu * law.xc_dot[n:])
    F = ca.substitute(ca.substitute(F, zc, state), mu, 1.0)  # mu cancels (tested)
    A = ca.jacobian(F, fast)
    b = ca.substitute(F, fast, ca.SX.zeros(2 * n))
    star = -ca.solve(A, b)
    xi_star, chi_star = star[:n], star[n:]
    M, M_bar, N, v = x["M"], x["M_bar"], x["N"], x["v"]
    xi_closed = -ca.solve(ca.DM(Gz), v)
    chi_closed = ca.solve(M_bar, ca.mtimes(M, v) + N - x["tau_d"])
    psi_star = ca.vertcat(xi_closed, chi_closed + ca.mtimes(Gz, xi_closed))
    # fast states at psi* + psi: xi = xi* + psi1, chi = chi* + psi2 - Gz psi1
    at = ca.vertcat(xi_closed + psi[:n], chi_closed + psi[n:] - ca.mtimes(Gz, psi[:n]))
    Fpsi = ca.substitute(F, fast, at)
    Fpsi = ca.vertcat(Fpsi[:n], Fpsi[n:] + ca.mtimes(Gz, Fpsi[:n]))
    A_psi = ca.jacobian(Fpsi, psi)
    ddq_loop = ca.substitute(ca.substitute(ca.substitute(ddq, zc, state), fast, at), mu, 1.0)
    tau_psi = ca.substitute(ca.substitute(ca.substitute(law.tau, zc, state), fast, at), mu, 1.0)
    e_dot = ca.vertcat(e[n:], x["ddqr"] - ddq_loop)
    A_e = error_matrix(problem.Kp, problem.Kd)
    e_dot_split = ca.mtimes(A_e, e) + ca.mtimes(ca.jacobian(e_dot, psi), psi)
    psi_star_dot = (ca.jacobian(psi_star, T_SYM)
                    + ca.mtimes(ca.jacobian(psi_star, e), e_dot_split))
    return FullQuasiSteadyState(problem=problem, gamma_zeta=Gz, gamma_chi=Gc, t=T_SYM, e=e,
                                psi=psi, theta=model.theta, fast=fast, F=F, xi_star=xi_star,
                                chi_star=chi_star, xi_star_closed=xi_closed,
                                chi_star_closed=chi_closed, A_psi=A_psi, e_dot=e_dot,
                                psi_star=psi_star, psi_star_dot=psi_star_dot,
                                tau_psi=tau_psi, loop=x)
