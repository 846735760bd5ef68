"""Planar n-link revolute chains, derived symbolically from their kinematics and energies.

Each link i has mass m_i, length l_i, centre of mass at distance lc_i along the link and inertia
I_i about its centre of mass; joint angles are relative, gravity acts along -y. The dynamics are
written in the inertial parameters that enter them linearly,

    theta = (m_i, h_i = m_i lc_i, J_i = I_i + m_i lc_i^2) for each link,

so M, C and G are linear in theta (the property the kappa2 bound exploits). M is written in
closed form from the link Jacobians (equal to the Hessian of the kinetic energy in dq), C comes
from the Christoffel symbols of M and G from the potential.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..errors import InputError
from .manipulator import Manipulator

__all__ = ["planar_chain", "christoffel_C", "inertial_parameters"]

GRAVITY = 9.81


def christoffel_C(M: ca.SX, q: ca.SX, dq: ca.SX) -> ca.SX:
    """Coriolis matrix from the Christoffel symbols of the first kind of ``M(q)``.

    ``C_kj = sum_i 1/2 (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) dq_i``; with this choice
    ``dM/dt - 2 C`` is skew-symmetric.
    """
    n = q.numel()
    dM = [ca.jacobian(M[:, :].reshape((n * n, 1)), q[i]).reshape((n, n)) for i in range(n)]
    C = ca.SX.zeros(n, n)
    for k in range(n):
        for j in range(n):
            C[k, j] = sum(0.5 * (dM[i][k, j] + dM[j][k, i] - dM[k][i, j]) * dq[i] for i in range(n))
    return C


def inertial_parameters(m, lc, inertia) -> np.ndarray:
    """(m_i, h_i, J_i) per link, flattened link by link, from masses, COM distances, inertias."""
    m, lc, inertia = (np.asarray(v, dtype=float) for v in (m, lc, inertia))
    return np.stack([m, m * lc, inertia + m * lc**2], axis=1).reshape(-1)


def _inertia_matrix(theta: ca.SX, q: ca.SX, length: np.ndarray) -> ca.SX:
    """M = sum_k m_k Jv_k' Jv_k + I_k Jw_k' Jw_k in closed form, in the relative angles only.

    With phi_a = q_1 + ... + q_a the absolute angle of link a, the columns of the COM Jacobian of
    link k are sums of l_a (-sin phi_a, cos phi_a), and their dot products are
    cos(phi_b - phi_a) = cos(q_{a+1} + ... + q_b): written that way M depends on q_2 ... q_n
    only and every entry is a short sum of cosines (what makes its interval enclosure tight).
    In theta: m_k multiplies the l_a l_b terms, h_k = m_k lc_k the l_a lc_k terms and
    J_k = I_k + m_k lc_k^2 the rest.
    """
    n = q.numel()

    def cos_between(a, b):  # cos(phi_b - phi_a)
        lo, hi = min(a, b), max(a, b)
        return ca.cos(sum(q[s] for s in range(lo + 1, hi + 1))) if hi > lo else 1.0

    M = ca.SX.zeros(n, n)
    for i in range(n):
        for j in range(i, n):
            entry = 0
            for k in range(j, n):
                m_k, h_k, J_k = theta[3 * k], theta[3 * k + 1], theta[3 * k + 2]
                entry += m_k * sum(length[a] * length[b] * cos_between(a, b)
                                   for a in range(i, k) for b in range(j, k))
                entry += h_k * (sum(length[a] * cos_between(a, k) for a in range(i, k))
                                + sum(length[b] * cos_between(b, k) for b in range(j, k)))
                entry += J_k
            M[i, j] = entry
            M[j, i] = entry
    return M


def _check_links(name, values, n, positive=True):
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.size != n:
        raise InputError(name, f"expected {n} values (one per link), got {arr.size}")
    if positive and np.any(arr <= 0):
        raise InputError(name, f"every value must be positive, got {arr.tolist()}")
    return arr


def planar_chain(masses, lengths, coms, inertias, uncertainty=0.15, actual=None,
                 name=None, gravity=GRAVITY) -> Manipulator:
    """An n-link planar arm with relative uncertainty on its inertial parameters.

    Parameters
    ----------
    masses, lengths, coms, inertias : array_like, shape (n,)
        Link masses [kg], lengths [m], COM distances from the joint [m], inertias about the COM
        [kg m^2]. The lengths are the known kinematics; the inertial parameters are uncertain.
    uncertainty : float or array_like, shape (3 n,)
        Relative half-width of the box around each nominal inertial parameter.
    actual : array_like, shape (3 n,), optional
        "Actual" inertial parameters (m, h, J per link) for validation; defaults to nominal.
    """
    m = _check_links("masses", masses, len(np.atleast_1d(masses)))
    n = m.size
    length = _check_links("lengths", lengths, n)
    lc = _check_links("coms", coms, n)
    inertia = _check_links("inertias", inertias, n)
    if np.any(lc > length):
        raise InputError("coms", "a centre of mass lies beyond the end of its link")
    q = ca.SX.sym("q", n)
    dq = ca.SX.sym("dq", n)
    theta = ca.SX.sym("theta", 3 * n)
    M = _inertia_matrix(theta, q, length)
    U = 0
    phi = 0
    y_o = 0  # height of joint i
    for i in range(n):
        phi = phi + q[i]
        U = U + gravity * (theta[3 * i] * y_o + theta[3 * i + 1] * ca.sin(phi))
        y_o = y_o + length[i] * ca.sin(phi)
    C = christoffel_C(M, q, dq)
    G = ca.gradient(U, q)
    nominal = inertial_parameters(m, lc, inertia)
    u = np.broadcast_to(np.asarray(uncertainty, dtype=float), nominal.shape)
    if np.any(u < 0) or np.any(u >= 1):
        raise InputError("uncertainty", "relative uncertainty must lie in [0, 1)")
    box = np.stack([nominal * (1 - u), nominal * (1 + u)], axis=1)
    names = [f"{k}{i + 1}" for i in range(n) for k in ("m", "h", "J")]
    return Manipulator.from_expressions(
        name or f"planar-{n}link", q, dq, theta, M, C, G, names, nominal, box, actual,
        description=f"planar {n}-link chain, lengths {length.tolist()} m")
