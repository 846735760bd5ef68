"""kappa2_E by the torque form of the quasi-steady state: bounds that need no solve with M or
M_bar (docs/method.md, section 6; the other form is :mod:`~dob_design.bounds.metric_kappa2`).

The frame form bounds d/dt eta* itself, an expression with solves with M and M_bar; on a six-
joint arm their enclosures are defined on tiny boxes only. This form bounds the torque

    Z = M_bar(q) eta* = (M - M_bar) v + N - tau_d          (the closed form (24)/(26) times M_bar)

which has no solve, and comes back to eta* through the metric. With M_bar' = d/dt M_bar(q)
along the loop, M_bar d/dt eta* = Z' - M_bar' eta*, and Z' = g_Z + D_Z e2'|_eta~ where g_Z =
dZ/dt + (dZ/de) A_e e (the loop at eta~ = 0), D_Z = dZ/d e2 and e2'|_eta~ = -M^-1 M_bar eta~
(proved on the graph: ``h_factor_proved``). Take the constant frame A of the metric
(:func:`~dob_design.bounds.metric_kappa2.metric_frame`: G(q) = A' M_bar(q) A >= g_min > 0 on
the joint angles of Omega_E) and F = G^1/2 A^-1 (F'F = M_bar, so ||x||_{M_bar} = ||F x|| and
F^-T = G^-1/2 A'). Then, with c = ||eta~||_{M_bar}:

    ||d/dt eta*||_{M_bar} = ||F^-T (Z' - M_bar' eta*)||
        <= ||F^-T g_Z|| + ||F^-T D_Z F^-1|| ||F M^-1 F'|| c + ||F^-T M_bar' F^-1|| ||F^-T Z||
        <= (||A' g_Z|| + ||A' D_Z A|| c / (s_minus g_min^1/2) + beta ||A' Z||) / g_min^1/2

since ||F^-T x|| <= ||A' x|| / g_min^1/2, ||F^-T X F^-1|| <= ||A' X A|| / g_min, F M^-1 F' is
symmetric with the eigenvalues of M^-1 M_bar in [1/s_plus, 1/s_minus] (docs/energy.md, step 1),
and F^-T M_bar' F^-1 = U M_bar^-1/2 M_bar' M_bar^-1/2 U' (U orthogonal) has norm <= beta. On
{e' P_e e + (w/2) c^2 <= l}, c <= rho / w^1/2 with rho = sqrt(2 (l - e' P_e e)); so

    kappa2_E <= (drift + beta size) / g_min^1/2

with ``drift`` the kappa2 branch and bound of the problem g = A' g_Z, D = A' D_Z A, H = -D /
s_minus (c_MM = 1 / s_minus, level-set weight w g_min, whose box bound is max ||g|| + (||D|| /
s_minus) rho / (w g_min)^1/2) and ``size`` that of g = A' Z, H = 0: two searches over the same
(t, e) domain, each of an expression a few times smaller than d/dt eta* and without a division
by a matrix. The bound holds wherever beta and g_min do: on Omega_E (so on every subset of it:
the S_E(rho) of K_E). The price is the split of Z' - M_bar' eta*, whose two parts cancel in
part (on the paper's arm at small rho the frame form is 4 times tighter); the gain is a bound
where the frame form has none (the UR5).
"""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np

from ..lyapunov import error_matrix
from ..quasi_steady_state import T_SYM
from ..rigorous.rounding import down, up
from .constants import Bound

__all__ = ["torque_problems", "torque_bound", "TORQUE_PROBLEMS"]

#: the two problems of the torque form, as named in a task's frame (A, B, s_minus, part)
TORQUE_PROBLEMS = ("drift", "size")

#: what the drift and size problems rest on (the method string of their bounds)
TORQUE_PROOF = ("Z = M_bar eta*_closed term by term, no eta~ in Z (checked); d e2'/d eta~ = "
                "-M^-1 M_bar by the chain rule (d tau/d eta~ = M_bar structurally)")


def torque_problems(qss, A: np.ndarray, weight: float, s_minus: float,
                    d_cap: float | None = None):
    """The ``drift`` and ``size`` quasi-steady states of the module docstring, in the frame A,
    with level-set weight ``weight`` (w g_min for Omega_E), or ``(None, reason)`` when the
    form does not apply to this loop. ``d_cap``: a certified bound of ||A' D_Z A|| over the
    drift's whole domain (:mod:`~dob_design.bounds.torque_rate`), its ``D_cap``."""
    Z = getattr(qss, "torque", None)
    if Z is None:
        return None, "the quasi-steady state has no torque form M_bar eta*"
    if not qss.h_factor_proved:
        return None, "d e2'/d eta~ = -M^-1 M_bar is not proved on this loop's graph"
    if ca.depends_on(Z, qss.eta_tilde) or not s_minus > 0:
        return None, f"Z depends on eta~ or s_minus = {s_minus} is not positive"
    p, n = qss.problem, qss.problem.model.n
    A_e = error_matrix(p.Kp, p.Kd)
    dZ = ca.jacobian(Z, qss.e)
    Ad = ca.DM(np.asarray(A, dtype=float))
    g = ca.mtimes(Ad.T, ca.jacobian(Z, T_SYM) + ca.mtimes(dZ, ca.mtimes(ca.DM(A_e), qss.e)))
    D = ca.densify(ca.mtimes(ca.mtimes(Ad.T, dZ[:, n:]), Ad))
    H = -D / float(s_minus)
    AZ = ca.densify(ca.mtimes(Ad.T, Z))
    zero = ca.DM.zeros(n, n)
    common = dict(fast_weight=float(weight), h_factor_proved=False, k_factor_proved=True,
                  torque=None, torque_rate=None, proofs=(TORQUE_PROOF,))
    # drift: ||g + H y|| <= ||g|| + (||D|| / s_minus) ||y|| with H = -D / s_minus by
    # construction (K = c_MM ||D||, c_MM = 1 / s_minus, bounds ||H|| exactly)
    drift = dataclasses.replace(qss, eta_star_dot=g + ca.mtimes(H, qss.eta_tilde), g=g,
                                H=H, D=D, eta_star_closed=AZ, functions={}, **common,
                                D_cap=d_cap)
    size = dataclasses.replace(qss, eta_star_dot=AZ + ca.mtimes(zero, qss.eta_tilde), g=AZ,
                               H=ca.SX(zero), D=ca.SX(zero), eta_star_closed=AZ, functions={},
                               **common)
    return (drift, size), None


def torque_bound(drift: Bound | None, size: Bound | None, beta: Bound, frame: dict,
                 reason: str | None, sampled: float, worst_case: dict, time_s: float,
                 cap: Bound | None = None) -> Bound:
    """kappa2_E <= (drift + beta size) / g_min^1/2 from the two inner bounds (None with
    ``reason`` when the form could not be set up), every step rounded up."""
    base = dict(name="kappa2_E", kind="max", sampled=sampled, worst_case=worst_case,
                time_s=time_s)
    if drift is None or size is None:
        return Bound(**base, certified=None, method="", reason=reason)
    gmin, b = frame["g_min"].certified, beta.certified
    parts = (drift.certified, size.certified, b)
    certified = None
    if all(v is not None and math.isfinite(v) for v in parts) and gmin is not None and gmin > 0:
        certified = up(up(drift.certified + up(b * size.certified)) / down(math.sqrt(gmin)))
    why = next((x.reason for x in (drift, size) if x.certified is None), None)
    if why is None and b is None:
        why = f"beta ({beta.reason})"
    return Bound(**base, certified=certified,
                 method=("torque form (Z = M_bar eta* = (M - M_bar) v + N - tau_d, no solve): "
                         "(drift + beta size) / g_min^1/2 with drift >= ||A' g_Z|| + (||A' D_Z "
                         "A|| / s_minus) ||y|| and size >= ||A' Z|| by the kappa2 branch and "
                         f"bound, beta <= {b}, g_min = {gmin:.4g}: drift: " + drift.method),
                 reason=why if certified is None else None,
                 details={"form": "torque", "boxes": drift.details.get("boxes", 0)
                          + size.details.get("boxes", 0),
                          "note": drift.details.get("note") or size.details.get("note"),
                          "drift": {"sampled": drift.sampled, "certified": drift.certified,
                                    **{k: drift.details.get(k) for k in ("boxes", "note")}},
                          "size": {"sampled": size.sampled, "certified": size.certified,
                                   **{k: size.details.get(k) for k in ("boxes", "note")}},
                          "beta": b, "g_min": gmin,
                          "D_cap": None if cap is None else {
                              "sampled": cap.sampled, "certified": cap.certified,
                              "reason": cap.reason,
                              **{k: cap.details.get(k) for k in ("boxes", "joints")}}})
