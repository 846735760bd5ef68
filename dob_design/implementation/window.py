"""The design window of the discretised simplified DOB at a control rate.

**The exported update** (forward Euler of (21), the torque (22) held over the sample):

    v_k     = ddq_r,k + Kp (q_r,k - q_k) + Kd (dq_r,k - dq_k)
    eta_k   = xi_k - (1/mu) Gamma dq_k
    tau_k   = M_bar(q_k) (v_k + eta_k)                     (= (22): M_bar eta - N_bar + tau_r)
    xi_k+1  = xi_k + (T/mu) Gamma (-xi_k + M_bar^-1 tau_a,k + (1/mu) Gamma dq_k)
            = xi_k + (T/mu) Gamma (v_k + M_bar^-1 (tau_a,k - tau_k))

with tau_a,k the applied torque (tau_k clipped to the limits; tau_a,k = tau_k without limits,
and then xi_k+1 = xi_k + (T/mu) Gamma v_k).  Exact ZOH of the filter part of (21) would
replace (T/mu) Gamma by I - exp(-(T/mu) Gamma) in the first line and leave the bias
(I - exp(-(T/mu) Gamma) - (T/mu) Gamma) v_k in the recursion of eta below; forward Euler has
none, which is why it is the update exported.

**The fast error map.**  Over one sample with the plant's acceleration q'' = v + R eta~
(R = M^-1 M_bar, eta~ = eta - eta*, method.md Sec. 3) frozen, dq_k+1 = dq_k + T q''_k and

    eta~_k+1 = (I - (T/mu) Gamma R) eta~_k - (eta*_k+1 - eta*_k).

For Gamma = gamma I, R is self-adjoint and positive in the M_bar inner product, so its
eigenvalues are real, in (0, ||R||], and ||R|| <= b = max ||M^-1 M_bar|| (certified).  The
map's poles are 1 - x with x = T gamma lambda(R) / mu in (0, T gamma b / mu]:

* *stable* (forward Euler's stability region |1 + z| < 1, Hairer, Norsett & Wanner, Solving
  Ordinary Differential Equations I, Sec. IV.2 / II Sec. IV.2: R(z) = 1 + z) iff x < 2:
  mu > mu_stab = T gamma b / 2;
* *accurate* iff x <= 1: every pole lies in [0, 1), no mode alternates in sign (no torque
  ripple at the Nyquist frequency), and each decays per sample at least as fast as the
  continuous mode, 1 - x <= exp(-x), so the decay rate kappa3 / mu the sharp theorem uses is
  kept: mu >= mu_min = T gamma b.

For a non-scalar Gamma the eigenvalues z of Gamma R need not be real; with Re z >= kappa3 and
|z| <= a = ||Gamma|| b the Euclidean contraction ||I - h Gamma R||^2 <= 1 - 2 h kappa3 + h^2 a^2
(h = T/mu) gives stability for mu > T a^2 / (2 kappa3) and, as the accuracy rule, a contraction
by at least sqrt(1 - h kappa3) per sample for mu >= mu_min = T a^2 / kappa3 (conservative).

These are rules for the frozen-coefficient discrete map: they are derived, not certified for the
sampled-data loop (whose inter-sample motion and measurement errors they do not cover); the
sampled-data simulation (:mod:`.sampled`) tests the design at the recommended mu.
The admissible window is [mu_min, mu*]; the recommended mu is its geometric mean (equal ratio
margins to both ends).  :func:`discrete_linearisation` is the independent check: the Jacobian of
the exact sampled-data map (plant by cvodes over one sample, the update above) at an equilibrium.
"""

from __future__ import annotations

import math

import numpy as np

from ..rigorous import midrad
from ..rigorous.rounding import up

__all__ = ["design_window", "discrete_linearisation", "DISCRETISATION", "RULE"]

DISCRETISATION = ("forward Euler of (21) with the torque (22) held over the sample: xi_k+1 = "
                  "xi_k + (T/mu) Gamma (v_k + M_bar^-1 (tau_applied,k - tau_k))")
RULE = ("poles 1 - T gamma lambda(M^-1 M_bar) / mu of the frozen fast error map: stable for "
        "T gamma b / mu < 2 (forward Euler's stability region), accurate (poles in [0, 1), "
        "decay at least exp(-x) per sample) for T gamma b / mu <= 1; b = ||M^-1 M_bar|| "
        "certified")
RULE_GENERAL = ("Euclidean contraction ||I - (T/mu) Gamma R||^2 <= 1 - 2 h kappa3 + h^2 a^2, "
                "a = ||Gamma|| b: stable for mu > T a^2 / (2 kappa3), accurate for mu >= T a^2 "
                "/ kappa3")


def design_window(data: dict, rate: float | None) -> dict:
    """The window [mu_min, mu*] of a certificate's design at the control rate ``rate`` [Hz].

    Parameters
    ----------
    data : dict
        The certificate (:meth:`~dob_design.certificate.Certificate.to_json`).
    rate : float or None
        Control rate [Hz]; None: continuous time (no lower limit on mu).

    Returns
    -------
    dict
        ``mu_stab``, ``mu_min`` (rounded up), ``mu_star``, ``window`` ([mu_min, mu*] or None),
        ``empty``, ``recommended_mu``, ``eps_at_recommended`` (the sharp theorem's certified
        ultimate bound there, continuous time), the poles' range ``x_max`` at the recommended
        mu, the rule and the discretisation, and ``reason`` when there is no window.
    """
    gamma = np.asarray(data["gamma"], dtype=float)
    mu_star = data.get("mu_star")
    b = data["norm_Minv_Mbar"].get("certified")
    k3 = data["kappa3"].get("certified")
    out = {"rate": rate, "period": None if rate is None else up(1.0 / rate),
           "discretisation": DISCRETISATION, "mu_star": mu_star, "mu_stab": None,
           "mu_min": None, "window": None, "empty": None, "recommended_mu": None,
           "eps_at_recommended": None, "x_max": None, "reason": None}
    n = gamma.shape[0]
    scalar = bool(np.array_equal(gamma, gamma[0, 0] * np.eye(n)))
    out["rule"] = RULE if scalar else RULE_GENERAL
    if rate is None:
        out["reason"] = "continuous time: no control rate stated, so no lower limit on mu"
        out["recommended_mu"] = mu_star
        return out
    T = out["period"]
    if b is None or (not scalar and (k3 is None or not k3 > 0)):
        out["reason"] = "||M^-1 M_bar||" + ("" if scalar else " or kappa3") + " is not certified"
        out["empty"] = True
        return out
    if scalar:
        g = float(gamma[0, 0])
        x1 = up(up(T * g) * b)             # T gamma b: the largest pole offset at mu = 1
        mu_stab, mu_min = up(x1 / 2), x1
    else:
        a = up(float(midrad.spectral_norm_upper_batch(midrad.exact(gamma))) * b)
        x1 = up(up(T * a) * a)
        mu_stab, mu_min = up(x1 / up(2 * k3)), up(x1 / k3)
    out.update(mu_stab=mu_stab, mu_min=mu_min)
    if mu_star is None:
        out.update(empty=True, reason="the design certifies no mu*")
        return out
    if mu_min > mu_star:
        out.update(empty=True, reason=f"mu_min = {mu_min:.4g} (the accuracy rule at "
                   f"{rate:g} Hz) exceeds mu* = {mu_star:.4g}: raise the rate by "
                   f"{mu_min / mu_star:.3g} x, lower Gamma, or relax eps")
        return out
    rec = math.sqrt(mu_min * mu_star)
    out.update(window=[mu_min, mu_star], empty=False, recommended_mu=rec,
               x_max=(T * float(gamma[0, 0]) * b / rec) if scalar else None)
    if "sharp" in data.get("theorems", {}) and data["theorems"]["sharp"].get("w") is not None:
        from ..theorems.sharp import SharpConstants, eps_sharp

        try:
            out["eps_at_recommended"] = eps_sharp(rec, SharpConstants.from_certificate(data))
        except (KeyError, TypeError):
            out["eps_at_recommended"] = None
    return out


def discrete_linearisation(problem, mu: float, rate: float, q_eq, theta=None,
                           rtol: float = 1e-12, atol: float = 1e-14) -> np.ndarray:
    """The Jacobian of the exact sampled-data map of the loop at an equilibrium.

    The reference is held at ``q_eq`` (dq_r = ddq_r = 0) without disturbance; the state
    (q, dq, xi) is mapped over one sample T = 1 / rate by the update of this module (exact
    measurements, no limits) and the plant ``theta`` integrated by cvodes under the held
    torque.  The fixed point is q = q_eq, dq = 0, xi = M_bar(q_eq)^-1 G(q_eq, theta).  Its
    eigenvalues are the independent check of the window's stability rule.
    """
    import casadi as ca

    model = problem.model
    n = model.n
    theta = model.theta_actual if theta is None else np.asarray(theta, dtype=float)
    th_bar = ca.DM(model.theta_nominal)
    T = 1.0 / rate
    G = problem.gamma
    q_eq = np.asarray(q_eq, dtype=float)
    # the plant under a held torque
    x = ca.SX.sym("x", 2 * n)
    u = ca.SX.sym("u", n)
    th = model.theta
    ddq = ca.solve(model.M(x[:n], th), u - model.N(x[:n], x[n:], th))
    F = ca.integrator("plant", "cvodes", {"x": x, "p": ca.vertcat(u, th),
                                          "ode": ca.vertcat(x[n:], ddq)},
                      0.0, T, {"abstol": atol, "reltol": rtol})
    z = ca.MX.sym("z", 3 * n)
    q, dq, xi = z[:n], z[n:2 * n], z[2 * n:]
    v = ca.mtimes(ca.DM(problem.Kp), q_eq - q) + ca.mtimes(ca.DM(problem.Kd), -dq)
    M_bar = model.M(q, th_bar)
    tau = ca.mtimes(M_bar, v + xi - ca.mtimes(ca.DM(G), dq) / mu)
    xf = F(x0=ca.vertcat(q, dq), p=ca.vertcat(tau, ca.DM(theta)))["xf"]
    znext = ca.vertcat(xf, xi + (T / mu) * ca.mtimes(ca.DM(G), v))
    J = ca.Function("J", [z], [ca.jacobian(znext, z)])
    M_eq = np.array(model.M(q_eq, model.theta_nominal))
    G_eq = np.array(model.N(q_eq, np.zeros(n), theta)).ravel()
    z0 = np.concatenate([q_eq, np.zeros(n), np.linalg.solve(M_eq, G_eq)])
    return np.array(J(z0))
