"""Lyapunov quantities of the nominal error dynamics and the level set Omega_l (Theorem 2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_continuous_lyapunov

__all__ = ["ErrorLyapunov", "error_lyapunov", "level_set_l"]


@dataclass(frozen=True)
class ErrorLyapunov:
    """``A_e = [[0, I], [-Kp, -Kd]]``, ``P_e A_e + A_e' P_e = -I`` and ``lambda = 1/(2 lambda_max)``.

    Attributes
    ----------
    A_e, P_e : ndarray, shape (2n, 2n)
    lambda_max, lambda_min : float
        Extreme eigenvalues of P_e.
    lam : float
        Decay rate lambda of Theorem 2.
    residual : float
        ``||P_e A_e + A_e' P_e + I||_max`` (a check of the solve).
    """

    A_e: np.ndarray
    P_e: np.ndarray
    lambda_max: float
    lambda_min: float
    lam: float
    residual: float


def error_lyapunov(Kp, Kd) -> ErrorLyapunov:
    """Solve ``P_e A_e + A_e' P_e = -I`` for the nominal loop ``e' = A_e e`` (eq. (16))."""
    Kp, Kd = np.asarray(Kp, dtype=float), np.asarray(Kd, dtype=float)
    n = Kp.shape[0]
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Kp, -Kd]])
    P = solve_continuous_lyapunov(A.T, -np.eye(2 * n))
    P = (P + P.T) / 2
    w = np.linalg.eigvalsh(P)
    residual = float(np.abs(P @ A + A.T @ P + np.eye(2 * n)).max())
    return ErrorLyapunov(A, P, float(w[-1]), float(w[0]), float(1 / (2 * w[-1])), residual)


def level_set_l(lyap: ErrorLyapunov, delta_e: float, delta_eta: float) -> float:
    """``l = lambda_max(P_e) delta_e^2 + delta_eta^2 / 2``: S_e(delta_e) x S_eta(delta_eta) in Omega_l."""
    return lyap.lambda_max * delta_e**2 + 0.5 * delta_eta**2
