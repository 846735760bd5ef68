"""Lyapunov quantities of the nominal error dynamics and the level set Omega_l (Theorem 2).

Every number here is proved in ball arithmetic (:mod:`dob_design.rigorous`): the Lyapunov
inequality ``P_e A_e + A_e' P_e <= -I``, the eigenvalues of P_e, and the peak gains gamma1,
gamma2 (matrix exponentials of ball matrices, quadrature error and tail bounded).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_continuous_lyapunov

from .errors import SolverError
from .rigorous import (EigenBounds, ball, ball_matrix, eigenvalue_bounds, is_positive_definite,
                       lower, precision, spectral_norm_upper, up, up_sum, upper)
from .rigorous import midrad
from .rigorous.rounding import up_array

__all__ = ["ErrorLyapunov", "error_lyapunov", "error_matrix", "level_set_l", "rho_level_l",
           "PeakGains", "peak_gains"]


@dataclass(frozen=True)
class ErrorLyapunov:
    """``A_e = [[0, I], [-Kp, -Kd]]``, ``P_e A_e + A_e' P_e <= -I`` and ``lambda = 1/(2 lambda_max)``.

    Attributes
    ----------
    A_e, P_e : ndarray, shape (2n, 2n)
        P_e is the float matrix every bound uses; the facts below are proved for it exactly.
    lambda_max, lambda_min : float
        Proved upper bound of lambda_max(P_e) and lower bound of lambda_min(P_e).
    lam : float
        Decay rate lambda of Theorem 2 (a lower bound of ``1/(2 lambda_max(P_e))``).
    residual : float
        Proved bound of ``||P_e A_e + A_e' P_e + (1 + 1e-9) I||_2`` (below 1e-9).
    eigen : EigenBounds
        Two-sided enclosures of lambda_min(P_e) and lambda_max(P_e).
    """

    A_e: np.ndarray
    P_e: np.ndarray
    lambda_max: float
    lambda_min: float
    lam: float
    residual: float
    eigen: EigenBounds | None = None


#: P_e solves P A + A' P = -(1 + LYAPUNOV_MARGIN) I, so that the float solution satisfies
#: P A + A' P <= -I with room for the proof in ball arithmetic.
LYAPUNOV_MARGIN = 1e-9



def error_matrix(Kp, Kd) -> np.ndarray:
    """A_e = [[0, I], [-Kp, -Kd]] of the nominal error loop e' = A_e e."""
    Kp, Kd = np.asarray(Kp, dtype=float), np.asarray(Kd, dtype=float)
    n = Kp.shape[0]
    return np.block([[np.zeros((n, n)), np.eye(n)], [-Kp, -Kd]])

def error_lyapunov(Kp, Kd) -> ErrorLyapunov:
    """Solve ``P_e A_e + A_e' P_e = -(1 + 1e-9) I`` for the nominal loop ``e' = A_e e``
    (eq. (16)) and prove what the theorems use of it.

    In ball arithmetic (exact for the float matrices P_e, A_e, :mod:`dob_design.rigorous`):
    ``-(P_e A_e + A_e' P_e) - I`` is proved positive definite (so ``P_e A_e + A_e' P_e <= -I``),
    the residual's spectral norm is bounded, and lambda_min(P_e), lambda_max(P_e) are enclosed
    (:func:`~dob_design.rigorous.balls.eigenvalue_bounds`).  A failed proof raises
    :class:`~dob_design.errors.SolverError`.
    """
    A = error_matrix(Kp, Kd)
    n = A.shape[0] // 2
    rhs = (1.0 + LYAPUNOV_MARGIN) * np.eye(2 * n)
    P = solve_continuous_lyapunov(A.T, -rhs)
    P = (P + P.T) / 2  # exactly symmetric: fl(a + b) = fl(b + a)
    if not np.isfinite(P).all():
        raise SolverError("Lyapunov equation: no finite solution; is A_e Hurwitz (Kp, Kd > 0)?")
    with precision():
        Pb, Ab = ball_matrix(P), ball_matrix(A)
        S = Pb * Ab + Ab.transpose() * Pb
        I = ball_matrix(np.eye(2 * n))
        proved = is_positive_definite(-S - I)
        residual = spectral_norm_upper(S + ball_matrix(rhs))
    if not proved:
        raise SolverError(f"Lyapunov equation: P_e A_e + A_e' P_e <= -I not proved (residual "
                          f"{residual:.3g}, margin {LYAPUNOV_MARGIN:g}); Kp, Kd are too "
                          "ill-conditioned")
    eig = eigenvalue_bounds(P)
    if not eig.min_lo > 0:
        raise SolverError("Lyapunov equation: P_e > 0 not proved")
    with precision():
        lam = lower(1 / (2 * ball(eig.max_hi)))
    return ErrorLyapunov(A, P, eig.max_hi, eig.min_lo, lam, residual, eig)


def level_set_l(lyap: ErrorLyapunov, delta_e: float, delta_eta: float, w: float = 1.0) -> float:
    """``l_w = lambda_max(P_e) delta_e^2 + (w/2) delta_eta^2``: S_e(delta_e) x S_eta(delta_eta)
    in Omega_w = {e' P_e e + (w/2) ||eta~||^2 <= l_w} (an upper bound, ball arithmetic; w = 1
    is the paper's Omega_l)."""
    with precision():
        return upper(ball(lyap.lambda_max) * ball(delta_e) ** 2
                     + ball(w) * ball(delta_eta) ** 2 / 2)


def rho_level_l(lyap: ErrorLyapunov, gains: "PeakGains", b: float, rho: float,
                l_w: float) -> float:
    """A level holding S(rho) = {||e1|| <= gamma1 b rho, ||e2|| <= gamma2 b rho, ||eta~|| <=
    rho} within Omega_w: ``min(l_w, lambda_max(P_e) (gamma1^2 + gamma2^2) b^2 rho^2) + rho^2/2``
    (an upper bound, ball arithmetic)."""
    with precision():
        e_part = upper(ball(lyap.lambda_max) * (ball(gains.gamma1) ** 2 + ball(gains.gamma2) ** 2)
                       * ball(b) ** 2 * ball(rho) ** 2)
        return upper(ball(min(l_w, e_part)) + ball(rho) ** 2 / 2)


@dataclass(frozen=True)
class PeakGains:
    """Certified peak-to-peak gains of the nominal error loop from its input u to e1 and e2.

    For ``e' = A_e e + [0; I] u``: ``sup_t ||e_i(t)|| <= gamma_i sup_t ||u(t)||`` (zero initial
    state), with ``gamma_i = integral_0^inf ||H_i(t)||_2 dt``, ``H1 = [I 0] exp(A_e t) [0; I]``,
    ``H2 = [0 I] exp(A_e t) [0; I]``.  ``gamma1``/``gamma2`` are upper bounds of the integrals:
    quadrature error and tail are bounded, not estimated (see :func:`peak_gains`).
    """

    gamma1: float
    gamma2: float
    quadrature: float  # the Taylor-remainder terms of the cells (max of both gains)
    tail: float        # the bound of the integral beyond the horizon (both gains)
    horizon: float
    steps: int


def _powers(E, count: int):
    """Ball matrices ``E^0, ..., E^(count-1)``."""
    out = [ball_matrix(np.eye(E.nrows()))]
    for _ in range(count - 1):
        out.append(E * out[-1])
    return out


def _stack(balls):
    """A midpoint-radius stack of ball matrices."""
    pairs = [midrad.from_ball_matrix(M) for M in balls]
    return np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])


def peak_gains(lyap: ErrorLyapunov, step: float | None = None, tail_tol: float = 1e-8,
               max_horizon: float = 1e4, block: int = 512) -> PeakGains:
    """Upper bounds of gamma1 and gamma2 for general Kp, Kd (the integrals of
    :class:`PeakGains`), proved in ball and midpoint-radius arithmetic.

    Cells ``[t_m - r, t_m + r]`` of width ``step`` (default ``3e-3 / max(1, ||A_e||)``) cover
    [0, T].  With ``X = exp(A t_m) B`` and ``|s| <= r``, Taylor's theorem gives
    ``C exp(A (t_m + s)) B = C X + s C A X + (s^2/2) C A^2 X + R3``,
    ``||R3|| <= (|s|^3/6) ||C A^3|| e^{||A|| r} ||X||``; the norm of the affine part is
    convex in s, so its integral is at most the trapezoid value ``r (||CX + r CAX|| +
    ||CX - r CAX||)``, and the cell's integral is at most that plus
    ``(r^3/3) ||C A^2 X|| + (r^4/12) ||C A^3|| e^{||A|| r} ||X||``.  The error of this bound is
    second order in the step (a few 1e-7 relative at the default).

    The X of all cells are ``E^j F^k X_0`` with ``X_0 = exp(A r) B``, ``E = exp(A step)``,
    ``F = E^block``: matrix exponentials of ball matrices (Arb's ``arb_mat.exp``, rigorous),
    powers in ball arithmetic, then one batched product in midpoint-radius arithmetic
    (:mod:`dob_design.rigorous.midrad`, which also bounds the norms).  Beyond T,
    ``||exp(A tau)|| <= sqrt(lambda_max/lambda_min) exp(-tau / (2 lambda_max))``
    (``P_e A_e + A_e' P_e <= -I``, proved) bounds the tail by
    ``2 lambda_max sqrt(lambda_max/lambda_min) ||X(T)||``; T grows by ``block`` cells at a time
    until the tail is below ``tail_tol`` times the sum (or T reaches ``max_horizon``).
    """
    A = lyap.A_e
    m = A.shape[0]
    n = m // 2
    B = np.vstack([np.zeros((n, n)), np.eye(n)])
    Cs = [np.hstack([np.eye(n), np.zeros((n, n))]), np.hstack([np.zeros((n, n)), np.eye(n)])]
    with precision():
        Ab = ball_matrix(A)
        nA = spectral_norm_upper(Ab)
        h = float(step) if step is not None else 3e-3 / max(1.0, nA)
        r = h / 2  # exact: a power-of-two scaling
        A3 = Ab * Ab * Ab
        nCA3 = [spectral_norm_upper(ball_matrix(C) * A3) for C in Cs]
        grow = ball(nA * 1.0) * ball(r)
        grow = upper(grow.exp())
        E = (Ab * ball(h)).exp()
        X0 = (Ab * ball(r)).exp() * ball_matrix(B)
        Epow = _stack(_powers(E, block))
        F = E * ball_matrix(np.eye(m))
        for _ in range(int(math.log2(block)) if block & (block - 1) == 0 else 0):
            F = F * F
        if block & (block - 1):
            F = _powers(E, block + 1)[-1]
        decay = 2 * ball(lyap.lambda_max) * (ball(lyap.lambda_max) / ball(lyap.lambda_min)).sqrt()
        decay = upper(decay)
    # per-cell coefficients: r, r^3/3, r^4/12 e^{||A|| r} ||C A^3|| (rounded up)
    c3 = upper(ball(r) ** 3 / 3)
    c4 = [upper(ball(r) ** 4 / 12 * ball(grow) * ball(v)) for v in nCA3]
    A_ex = midrad.exact(A)
    parts = [[], []]
    taylor = [0.0, 0.0]
    total = 0.0
    Y = X0
    k = 0
    tail = math.inf
    while True:
        with precision():
            Yb = midrad.from_ball_matrix(Y)
            Y = F * Y
        X = midrad.matmul(Epow, (Yb[0][None], Yb[1][None]))  # X of cells k*block + j
        AX = midrad.matmul(A_ex, X)
        A2X = midrad.matmul(A_ex, AX)
        nX = midrad.frobenius_upper_batch(X)  # in second-order terms: Frobenius suffices
        for i, rows in enumerate((slice(0, n), slice(n, m))):
            P = (X[0][:, rows], X[1][:, rows])
            Q = midrad.scale(r, (AX[0][:, rows], AX[1][:, rows]))
            R = (A2X[0][:, rows], A2X[1][:, rows])
            hi = midrad.spectral_norm_upper_batch(midrad.add(P, Q))
            lo = midrad.spectral_norm_upper_batch(midrad.sub(P, Q))
            nR = midrad.frobenius_upper_batch(R)
            rest = up_array(up_array(c3 * nR) + up_array(c4[i] * nX))
            cell = up_array(up_array(r * up_array(hi + lo)) + rest)
            parts[i].append(cell)
            taylor[i] = up_sum([taylor[i], up_sum(rest)])
            if i == 0:
                total += math.fsum(cell)
        k += block
        T = k * h
        with precision():  # X(T) = exp(-A r) X of the next cell's midpoint
            XT = (Ab * ball(-r)).exp() * Y
        tail = up(decay * spectral_norm_upper(XT))
        if tail <= tail_tol * total or T >= max_horizon:
            break
    g = [up_sum([up_sum(np.concatenate(p)), tail]) for p in parts]
    return PeakGains(g[0], g[1], max(taylor), tail, T, k)
