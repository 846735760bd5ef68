"""Lyapunov quantities of the nominal error dynamics and the level set Omega_l (Theorem 2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_continuous_lyapunov

from .errors import SolverError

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
        Bound of ``||P_e A_e + A_e' P_e + (1 + 1e-9) I||_2`` (at most 1e-9).
    """

    A_e: np.ndarray
    P_e: np.ndarray
    lambda_max: float
    lambda_min: float
    lam: float
    residual: float


#: P_e solves P A + A' P = -(1 + LYAPUNOV_MARGIN) I, so that P A + A' P <= -I holds exactly
#: once the residual of the floating-point solution is proved smaller than the margin.
LYAPUNOV_MARGIN = 1e-9

#: Relative outward rounding of the extreme eigenvalues of P_e (numpy's eigvalsh errs by a
#: small multiple of 2^-53 ||P_e||).
EIG_MARGIN = 1e-12


def error_lyapunov(Kp, Kd) -> ErrorLyapunov:
    """Solve ``P_e A_e + A_e' P_e = -I`` for the nominal loop ``e' = A_e e`` (eq. (16)).

    Stated margins make what the theorems use exact: P_e is solved for ``-(1 + 1e-9) I`` and
    its residual R = P_e A_e + A_e' P_e + (1 + 1e-9) I is bounded (Frobenius norm plus a
    bound of the rounding in forming it); with ||R|| <= 1e-9, ``P_e A_e + A_e' P_e <= -I``.
    lambda_max is rounded up and lambda_min down by 1e-12 ||P_e||.  A residual above the
    margin raises :class:`~dob_design.errors.SolverError`.
    """
    Kp, Kd = np.asarray(Kp, dtype=float), np.asarray(Kd, dtype=float)
    n = Kp.shape[0]
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Kp, -Kd]])
    rhs = (1.0 + LYAPUNOV_MARGIN) * np.eye(2 * n)
    P = solve_continuous_lyapunov(A.T, -rhs)
    P = (P + P.T) / 2
    w = np.linalg.eigvalsh(P)
    R = P @ A + A.T @ P + rhs
    # rounding in forming R: each entry is a sum of 4n products, error <= 8n u |P||A| entrywise
    rounding = 8 * n * 2.0**-53 * (2 * np.abs(P) @ np.abs(A) + rhs).max() * 2 * n
    residual = float(np.sqrt((R * R).sum()) * (1 + 1e-12) + rounding)
    if not residual <= LYAPUNOV_MARGIN:
        raise SolverError(f"Lyapunov equation: residual {residual:.3g} exceeds the margin "
                          f"{LYAPUNOV_MARGIN:g}; Kp, Kd are too ill-conditioned")
    pad = EIG_MARGIN * float(np.abs(w).max())
    lam_max, lam_min = float(w[-1]) + pad, float(w[0]) - pad
    return ErrorLyapunov(A, P, lam_max, lam_min, (1 / (2 * lam_max)) * (1 - 1e-15), residual)


def level_set_l(lyap: ErrorLyapunov, delta_e: float, delta_eta: float) -> float:
    """``l = lambda_max(P_e) delta_e^2 + delta_eta^2 / 2``: S_e(delta_e) x S_eta(delta_eta) in
    Omega_l (rounded up by 1e-12 relative)."""
    return (lyap.lambda_max * delta_e**2 + 0.5 * delta_eta**2) * (1 + 1e-12)
