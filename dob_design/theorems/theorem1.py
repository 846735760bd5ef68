"""Theorem 1 of the paper: the full DOB (7), (10), (12) with Gamma_zeta and Gamma_chi.

The arithmetic is Theorem 2's with max(1, alpha) / (4 lambda_max(P_e)) in the denominator of
mu*; the constants are those of the weighted Lyapunov function V = e' P_e e + |psi1|^2/2 +
alpha |psi2|^2/2.  kappa3 of Theorem 1 is certified directly (psi' P_psi A_psi psi <= -kappa3
|psi|^2 with kappa3 > 0), so the sufficient condition (18) on alpha and alpha0 is not needed
for the proof; it is reported for reference.  alpha is chosen to maximise the mu* that the
sampled constants give, over a log grid, before anything is certified at that alpha.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..bounds.arrays import batched
from ..bounds.constants import theorem1_matrix
from .theorem2 import Theorem2, theorem2_design

__all__ = ["Theorem1", "choose_alpha", "initial_psi_bounds", "condition18",
           "theorem1_kappa2_bound"]


class Theorem1(Theorem2):
    name = "theorem1"
    title = "Theorem 1"
    form = "full"
    needs = ("delta_psi1", "delta_eta", "kappa1", "kappa2", "kappa3")

    def extra(self, ev) -> float:
        return max(1.0, ev.alpha)


def initial_psi_bounds(fqss, e0, chi0):
    """psi(0) = [-xi*(0); chi0 - chi*(0) - Gz xi*(0)] = [-psi1*(0); chi0 - psi2*(0)] as
    expressions of theta (zeta(0) = dq(0), so xi_f(0) = 0)."""
    n = fqss.problem.model.n
    at0 = ca.substitute(fqss.psi_star, ca.vertcat(fqss.t, fqss.e), ca.vertcat(0.0, e0))
    return -at0[:n], ca.DM(chi0) - at0[n:]


def condition18(alpha1: float, alpha2: float, Gz: np.ndarray, Gc: np.ndarray) -> dict:
    """The paper's sufficient condition (18) with alpha0 = alpha ||Gz - Gc|| (the tightest)."""
    lam = float(np.linalg.eigvalsh(Gz)[0])
    nz = float(np.linalg.norm(Gz, 2))
    a = float(np.linalg.norm(Gz - Gc, 2)) * nz
    D = 4 * lam * alpha2
    if a == 0:
        return {"alpha_min": alpha1**2 / D, "alpha_max": None}
    disc = (2 * a * alpha1 - D) ** 2 - 4 * a**2 * alpha1**2
    if disc <= 0 or D <= 4 * a * alpha1:
        return {"alpha_min": None, "alpha_max": None}
    r = np.sqrt(disc)
    return {"alpha_min": ((D - 2 * a * alpha1) - r) / (2 * a**2),
            "alpha_max": ((D - 2 * a * alpha1) + r) / (2 * a**2)}


def choose_alpha(fqss, lyap, kappa1, delta_e, psi1_0, psi2_0, period, rng, samples=20000,
                 grid=None):
    """alpha on a log grid maximising the optimistic (sampled-constant) mu* of Theorem 1."""
    problem = fqss.problem
    model, n = problem.model, problem.model.n
    grid = np.logspace(-5, 1, 25) if grid is None else np.asarray(grid)
    lo, hi = model.theta_box[:, 0], model.theta_box[:, 1]
    a_sym = ca.SX.sym("alpha")
    S = theorem1_matrix(fqss, a_sym)
    Sf = ca.Function("S1", [model.q, model.theta, a_sym], [ca.densify(S)])
    q = rng.uniform(-np.pi, np.pi, (n, samples))
    th = lo[:, None] + (hi - lo)[:, None] * rng.random((lo.size, samples))
    corner = rng.random(samples) < 0.5
    th[:, corner] = np.where(rng.random((lo.size, corner.sum())) < 0.5, lo[:, None], hi[:, None])
    f = batched(fqss.psi_star_dot_function(), {})
    t = rng.uniform(0, period or 0.0, samples)
    Lc = np.linalg.cholesky(np.linalg.inv(lyap.P_e))
    u = rng.normal(size=(2 * n, samples))
    u /= np.linalg.norm(u, axis=0)
    v = rng.normal(size=(n, samples))
    v /= np.linalg.norm(v, axis=0)
    share = np.where(rng.random(samples) < 0.3, 1.0, rng.random(samples))
    Smap = batched(Sf, {})
    best = None
    rows = []
    for alpha in grid:
        l = lyap.lambda_max * delta_e**2 + 0.5 * psi1_0**2 + 0.5 * alpha * psi2_0**2
        e = Lc @ u * np.sqrt(share * l) * (1 - 1e-12)
        psi2 = v * np.sqrt(2 * (1 - share) * l / alpha)
        (vals,) = f(t.reshape(1, -1), e, psi2, th)
        k2 = float(np.sqrt((vals[:n] ** 2).sum(0) + alpha**2 * (vals[n:] ** 2).sum(0)).max())
        (Sv,) = Smap(q, th, np.full((1, samples), alpha))
        Sv = Sv.reshape(2 * n, samples, 2 * n).transpose(1, 0, 2)
        k3 = float(np.linalg.eigvalsh(Sv)[:, 0].min())
        r = theorem2_design(kappa1, k2, k3, lyap.lam, lyap.lambda_max, lyap.lambda_min, l,
                            problem.eps, extra=max(1.0, alpha))
        rows.append({"alpha": float(alpha), "kappa2_sampled": k2, "kappa3_sampled": k3,
                     "mu_star_sampled": r.mu_star})
        if r.mu_star is not None and (best is None or r.mu_star > best["mu_star_sampled"]):
            best = rows[-1]
    return (best["alpha"] if best else None), rows


def theorem1_kappa2_bound(fqss, alpha, lyap, l, period, c_MM, rng, samples, max_boxes,
                          rtol=0.03):
    """kappa2 of Theorem 1: max ||P_psi psi*'|| <= sqrt(max ||psi1*'||^2 + alpha^2 max ||psi2*'||^2),
    each maximum certified by the kappa2 branch and bound with level-set weight alpha."""
    import time

    from ..bounds import Bound, kappa2_bound
    from ..rigorous import ball, precision, upper

    start = time.perf_counter()
    parts = [kappa2_bound(fqss.block(alpha, k), lyap, l, period, c_MM, rng, samples=samples,
                          max_boxes=max(1, int(max_boxes * share)), rtol=rtol)
             for k, share in ((0, 0.3), (1, 0.7))]
    f = fqss.psi_star_dot_function()
    n = fqss.problem.model.n
    sampled, worst = -np.inf, {}
    for b in parts:  # attained values: the joint norm at each part's worst-case point
        wc = b.worst_case
        if not wc:
            continue
        v = np.array(f(wc["t"], wc["e"], wc["eta_tilde"], wc["theta"])).ravel()
        val = float(np.sqrt((v[:n] ** 2).sum() + alpha**2 * (v[n:] ** 2).sum()))
        if val > sampled:
            sampled, worst = val, {**wc, "psi2": wc["eta_tilde"]}
    certified = None
    reason = None
    if all(b.certified is not None for b in parts):
        with precision():
            certified = upper((ball(parts[0].certified) ** 2
                               + ball(alpha) ** 2 * ball(parts[1].certified) ** 2).sqrt())
    else:
        reason = "; ".join(f"block {k + 1}: {b.reason}" for k, b in enumerate(parts)
                           if b.certified is None)
    return Bound("kappa2", "max", sampled, certified,
                 "sqrt(max||psi1*'||^2 + alpha^2 max||psi2*'||^2), each block by "
                 + parts[1].method, worst, reason=reason, time_s=time.perf_counter() - start,
                 details={"block1": parts[0].to_json(), "block2": parts[1].to_json()})
