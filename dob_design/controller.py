"""Stage 2 of the pipeline: the controllers compared in the paper.

Every controller uses the computed-torque law (4) at the measured state as its outer loop,

    tau_r = M_bar(q) (ddq_r + Kp e1 + Kd e2) + N_bar(q, dq),   e1 = q_r - q,  e2 = dq_r - dq,

and is described by a symbolic :class:`ControlLaw`: the torque, the derivative of its own state,
its estimate d_hat of the lumped disturbance (5) and its initial state. All laws depend on the
state only (no algebraic loop), so the closed loop is an explicit ODE.

Controllers: :class:`ComputedTorque` (4); :class:`FullDOB` (7), (10), (12);
:class:`SimplifiedDOB` (21), (22); :class:`ChenNDOB` (Chen et al., IEEE TIE 2000, X^-1 = c I);
:class:`OhnishiDOB` (per-joint DOB of Fig. 1 around a constant nominal inertia).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import casadi as ca
import numpy as np

from .errors import InputError

__all__ = ["ComputedTorque", "SimplifiedDOB", "FullDOB", "ChenNDOB", "OhnishiDOB", "ControlLaw",
           "LoopSymbols", "spd_matrix", "CONTROLLERS", "make_controller"]


def spd_matrix(name: str, value, n: int) -> np.ndarray:
    """A symmetric positive definite n x n matrix from a scalar (times I), a diagonal or a matrix."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = arr * np.eye(n)
    elif arr.ndim == 1:
        if arr.size != n:
            raise InputError(name, f"expected a scalar, {n} diagonal values or a {n}x{n} matrix")
        arr = np.diag(arr)
    if arr.shape != (n, n):
        raise InputError(name, f"expected a scalar, {n} diagonal values or a {n}x{n} matrix")
    if not np.all(np.isfinite(arr)):
        raise InputError(name, "entries must be finite")
    if not np.allclose(arr, arr.T, rtol=0, atol=1e-12 * max(1.0, np.abs(arr).max())):
        raise InputError(name, "matrix must be symmetric")
    arr = (arr + arr.T) / 2
    if np.linalg.eigvalsh(arr)[0] <= 0:
        raise InputError(name, f"matrix must be positive definite (smallest eigenvalue "
                         f"{np.linalg.eigvalsh(arr)[0]:.4g})")
    return arr


def _positive(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(name, f"expected a number, got {value!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise InputError(name, f"must be a positive number, got {value!r}")
    return v


@dataclass(frozen=True)
class LoopSymbols:
    """What a controller sees: measured state, its own state, reference and nominal model.

    ``M_bar`` and ``N_bar`` are SX expressions of the nominal model at the measured (q, dq);
    ``M_bar_fn(q)`` evaluates the nominal inertia elsewhere (e.g. at q(0)); ``solve(X, b)`` is
    X^-1 b as an expression (CasADi's by default; a preconditioned form of the same value for
    the bounds, :func:`dob_design.quasi_steady_state.preconditioned_solve`).
    """

    t: ca.SX
    q: ca.SX
    dq: ca.SX
    xc: ca.SX
    qr: ca.SX
    dqr: ca.SX
    ddqr: ca.SX
    M_bar: ca.SX
    N_bar: ca.SX
    M_bar_fn: Callable
    solve: Callable = ca.solve


@dataclass(frozen=True)
class ControlLaw:
    """Symbolic controller: torque, own-state derivative (given the torque), estimate d_hat."""

    tau: ca.SX
    xc_dot: ca.SX
    d_hat: ca.SX
    tau_r: ca.SX


@dataclass(frozen=True)
class OuterController:
    """Outer loop gains shared by every controller (symmetric positive definite)."""

    Kp: np.ndarray = field(default_factory=lambda: 2.0 * np.eye(2))
    Kd: np.ndarray = field(default_factory=lambda: 2.0 * np.eye(2))

    name = "base"
    n_states_per_joint = 0

    def validated(self, n: int):
        """A copy with every gain checked and expanded to n x n (raises InputError)."""
        kw = {k: getattr(self, k) for k in self.__dataclass_fields__}
        kw["Kp"] = spd_matrix("Kp", self.Kp, n)
        kw["Kd"] = spd_matrix("Kd", self.Kd, n)
        kw.update(self._validated_extra(n))
        return type(self)(**kw)

    def _validated_extra(self, n: int) -> dict:
        return {}

    def tau_r(self, s: LoopSymbols) -> ca.SX:
        """Computed torque (4) at the measured state."""
        e1, e2 = s.qr - s.q, s.dqr - s.dq
        return ca.mtimes(s.M_bar, s.ddqr + ca.mtimes(self.Kp, e1) + ca.mtimes(self.Kd, e2)) + s.N_bar

    def law(self, s: LoopSymbols) -> ControlLaw:
        raise NotImplementedError

    def initial_state(self, q0, dq0, M_bar0) -> np.ndarray:
        return np.zeros(0)

    def describe(self) -> dict:
        return {"controller": self.name, "Kp": np.asarray(self.Kp).tolist(),
                "Kd": np.asarray(self.Kd).tolist()}


@dataclass(frozen=True)
class ComputedTorque(OuterController):
    """Computed torque control (4) alone: tau = tau_r, no disturbance estimate."""

    name = "ctc"

    def law(self, s):
        tau_r = self.tau_r(s)
        return ControlLaw(tau=tau_r, xc_dot=ca.SX(0, 1), d_hat=ca.SX.zeros(s.q.numel()),
                          tau_r=tau_r)


@dataclass(frozen=True)
class SimplifiedDOB(OuterController):
    """The simplified DOB (21)-(22), n integrators, Gamma_zeta = Gamma_chi = Gamma.

    ``xi' = -(1/mu) Gamma xi + (1/mu) Gamma (M_bar^-1 tau + (1/mu) Gamma dq)``,
    ``xi(0) = (1/mu) Gamma dq(0) + eta0``, ``tau = M_bar (xi - (1/mu) Gamma dq) - N_bar + tau_r``.

    ``eta0`` is the initial value of eta = xi - (1/mu) Gamma dq: zero in the paper; see
    :meth:`dob_design.problem.Problem.observer_eta0` for a start at the nominal estimate.
    """

    mu: float = 1e-3
    gamma: object = 170.0
    eta0: object = None

    name = "dob"
    n_states_per_joint = 1

    def _validated_extra(self, n):
        eta0 = np.zeros(n) if self.eta0 is None else np.asarray(self.eta0, float).reshape(-1)
        if eta0.shape != (n,) or not np.all(np.isfinite(eta0)):
            raise InputError("eta0", f"expected {n} finite values")
        return {"mu": _positive("mu", self.mu), "gamma": spd_matrix("gamma", self.gamma, n),
                "eta0": eta0}

    def law(self, s):
        G, mu = self.gamma, self.mu
        tau_r = self.tau_r(s)
        tau = ca.mtimes(s.M_bar, s.xc - ca.mtimes(G, s.dq) / mu) - s.N_bar + tau_r
        xc_dot = (-ca.mtimes(G, s.xc) + ca.mtimes(G, s.solve(s.M_bar, tau)
                                                  + ca.mtimes(G, s.dq) / mu)) / mu
        return ControlLaw(tau=tau, xc_dot=xc_dot, d_hat=tau_r - tau, tau_r=tau_r)

    def initial_state(self, q0, dq0, M_bar0):
        return self.gamma @ np.asarray(dq0, dtype=float) / self.mu + self.eta0

    def describe(self):
        return {**super().describe(), "mu": self.mu, "gamma": np.asarray(self.gamma).tolist(),
                "eta0": np.asarray(self.eta0).tolist()}


@dataclass(frozen=True)
class FullDOB(OuterController):
    """The full DOB (7), (10), (12), 2n integrators, state (zeta, chi).

    ``zeta' = -(1/mu) Gz (zeta - dq)``, ``zeta(0) = dq(0)``;
    ``chi' = -(1/mu) Gc (chi - M_bar^-1 tau)``, ``chi(0) = chi0`` (0 by default);
    ``tau = -M_bar (-(1/mu) Gz (zeta - dq) - chi) - N_bar + tau_r``.
    """

    mu: float = 1e-3
    gamma_zeta: object = 170.0
    gamma_chi: object = 170.0
    chi0: object = 0.0

    name = "dob-full"
    n_states_per_joint = 2

    def _validated_extra(self, n):
        chi0 = np.broadcast_to(np.asarray(self.chi0, dtype=float), (n,)).copy()
        return {"mu": _positive("mu", self.mu),
                "gamma_zeta": spd_matrix("gamma_zeta", self.gamma_zeta, n),
                "gamma_chi": spd_matrix("gamma_chi", self.gamma_chi, n), "chi0": chi0}

    def law(self, s):
        n = s.q.numel()
        zeta, chi = s.xc[:n], s.xc[n:]
        mu, Gz, Gc = self.mu, self.gamma_zeta, self.gamma_chi
        zeta_dot = -ca.mtimes(Gz, zeta - s.dq) / mu
        tau_r = self.tau_r(s)
        tau = -ca.mtimes(s.M_bar, zeta_dot - chi) - s.N_bar + tau_r
        chi_dot = -ca.mtimes(Gc, chi - s.solve(s.M_bar, tau)) / mu
        return ControlLaw(tau=tau, xc_dot=ca.vertcat(zeta_dot, chi_dot), d_hat=tau_r - tau,
                          tau_r=tau_r)

    def initial_state(self, q0, dq0, M_bar0):
        return np.concatenate([np.asarray(dq0, dtype=float), self.chi0])

    def describe(self):
        return {**super().describe(), "mu": self.mu,
                "gamma_zeta": np.asarray(self.gamma_zeta).tolist(),
                "gamma_chi": np.asarray(self.gamma_chi).tolist()}


@dataclass(frozen=True)
class ChenNDOB(OuterController):
    """Nonlinear disturbance observer of Chen et al. (2000), read with X^-1 = c I.

    ``z' = -L z + L (N_bar - tau - p(dq))``, ``d_hat = z + p(dq)``, ``L = c M_bar^-1``,
    ``p = c dq``, ``tau = tau_r - d_hat``; ``z(0) = -c dq(0)`` so that d_hat(0) = 0.
    """

    c: float = 500.0

    name = "ndob"
    n_states_per_joint = 1

    def _validated_extra(self, n):
        return {"c": _positive("c", self.c)}

    def law(self, s):
        z = s.xc
        p = self.c * s.dq
        d_hat = z + p
        tau_r = self.tau_r(s)
        tau = tau_r - d_hat
        z_dot = self.c * s.solve(s.M_bar, -z + s.N_bar - tau - p)
        return ControlLaw(tau=tau, xc_dot=z_dot, d_hat=d_hat, tau_r=tau_r)

    def initial_state(self, q0, dq0, M_bar0):
        return -self.c * np.asarray(dq0, dtype=float)

    def describe(self):
        return {**super().describe(), "c": self.c}


@dataclass(frozen=True)
class OhnishiDOB(OuterController):
    """Ohnishi's conventional per-joint DOB (Fig. 1) around a constant nominal inertia.

    Joint j is modelled as ``J_j ddq_j = tau_j + d_j`` with ``J = diag(M_bar(q = 0))``;
    coupling, gravity, uncertainty and tau_d all count as disturbance. The Q filter of joint j is
    ``g_j / (s + g_j)`` with bandwidth ``g = diag(Gamma) / mu`` by default (the proposed DOB's
    bandwidth, so the comparison is fair): ``w' = -g w + g (tau + J g dq)``,
    ``d_joint = J g dq - w`` and ``tau = J v - d_joint``, ``v = ddq_r + Kp e1 + Kd e2``.
    ``d_hat = tau_r - tau`` is the equivalent estimate of the lumped disturbance (5).
    """

    mu: float = 1e-3
    gamma: object = 170.0
    bandwidth: object = None

    name = "ohnishi"
    n_states_per_joint = 1

    def _validated_extra(self, n):
        mu = _positive("mu", self.mu)
        gamma = spd_matrix("gamma", self.gamma, n)
        if self.bandwidth is None:
            bw = np.diag(gamma) / mu
        else:
            bw = np.broadcast_to(np.asarray(self.bandwidth, dtype=float), (n,)).copy()
            if not np.all(np.isfinite(bw)) or np.any(bw <= 0):
                raise InputError("bandwidth", "must be positive (one value or one per joint)")
        return {"mu": mu, "gamma": gamma, "bandwidth": bw}

    def law(self, s):
        n = s.q.numel()
        J = ca.diag(ca.diag(s.M_bar_fn(ca.DM.zeros(n))))
        g = ca.diag(ca.DM(self.bandwidth))
        d_joint = ca.mtimes(g, ca.mtimes(J, s.dq)) - s.xc
        e1, e2 = s.qr - s.q, s.dqr - s.dq
        v = s.ddqr + ca.mtimes(self.Kp, e1) + ca.mtimes(self.Kd, e2)
        tau_r = self.tau_r(s)
        tau = ca.mtimes(J, v) - d_joint
        w_dot = ca.mtimes(g, tau + ca.mtimes(g, ca.mtimes(J, s.dq)) - s.xc)
        return ControlLaw(tau=tau, xc_dot=w_dot, d_hat=tau_r - tau, tau_r=tau_r)

    def initial_state(self, q0, dq0, M_bar0):
        J = np.diag(np.asarray(M_bar0, dtype=float))
        return self.bandwidth * J * np.asarray(dq0, dtype=float)

    def describe(self):
        return {**super().describe(), "mu": self.mu, "gamma": np.asarray(self.gamma).tolist(),
                "bandwidth": np.asarray(self.bandwidth).tolist()}


CONTROLLERS = {cls.name: cls for cls in (ComputedTorque, SimplifiedDOB, FullDOB, ChenNDOB,
                                         OhnishiDOB)}


def make_controller(name: str, n: int = 2, **options):
    """A validated controller by CLI name (``ctc``, ``dob``, ``dob-full``, ``ndob``, ``ohnishi``).

    Options that the controller does not take are ignored (``mu`` means nothing to ``ctc``).
    """
    if name not in CONTROLLERS:
        raise InputError("controller", f"unknown controller {name!r}; choose one of "
                         + ", ".join(CONTROLLERS))
    cls = CONTROLLERS[name]
    fields = cls.__dataclass_fields__
    kw = {k: v for k, v in options.items() if k in fields and v is not None}
    if "Kp" not in kw:
        kw["Kp"] = 2.0 * np.eye(n)
    if "Kd" not in kw:
        kw["Kd"] = 2.0 * np.eye(n)
    if cls is FullDOB and "gamma" in options and options["gamma"] is not None:
        kw.setdefault("gamma_zeta", options["gamma"])
        kw.setdefault("gamma_chi", options["gamma"])
    return cls(**kw).validated(n)
