"""The sharp certificate of the simplified DOB: an ultimate bound linear in mu.

With V_w = e' P_e e + (w/2) ||eta~||^2 and Omega_w = {V_w <= l_w}, l_w = lambda_max(P_e)
delta_e^2 + (w/2) delta_eta^2 (docs/method.md):

1. *Invariance.*  Along (23), V_w' <= -||e||^2 + kappa1 ||e|| ||eta~|| - (w kappa3/mu) ||eta~||^2
   + w kappa2_w ||eta~||; Young's inequality twice gives V_w' <= -lambda V_w + w eps_bar kappa2_w^2
   when mu <= kappa3 / (kappa1^2/(2w) + 1/(4 eps_bar) + 1/(4 lambda_max)), and Omega_w is
   invariant when eps_bar = lambda l_w / (w kappa2_w^2):

       mu_inv(w) = kappa3 / (kappa1^2 / (2 w) + w kappa2_w^2 / (4 lambda l_w) + 1 / (4 lambda_max))

2. *Observer error.*  While ||d/dt eta*|| <= K on the set the state is in,
   ||eta~(t)|| <= exp(-kappa3 (t - t0)/mu) ||eta~(t0)|| + mu K / kappa3.
3. *Tracking error.*  e' = A_e e + [0; I] u, ||u|| <= b ||eta~||, b = max ||M^-1 M_bar||: limsup
   ||e_i|| <= gamma_i b limsup ||eta~|| with the peak-to-peak gains gamma_i
   (:func:`dob_design.lyapunov.peak_gains`).
4. *Shrinking sets.*  S(rho) = Omega_w with ||e1|| <= gamma1 b rho, ||e2|| <= gamma2 b rho,
   ||eta~|| <= rho; K(rho) = max ||d/dt eta*|| over S(rho) (nondecreasing in rho).  If limsup
   ||eta~|| <= rho, the state is eventually in S((1 + delta) rho) for every delta > 0, so
   rho_{k+1} = mu K((1 + delta) rho_k) / kappa3 from rho_1 = mu kappa2_w / kappa3 bounds limsup
   ||eta~|| at every step.  With K certified on a grid of rho, (1 + delta) rho_k is covered by the
   smallest grid value strictly above rho_k (K is monotone), or by kappa2_w above the grid.

   eps_sharp(mu) = gamma1 b rho_inf(mu),  valid for 0 < mu <= mu_inv(w).

K(rho) is certified over a level set that contains S(rho): with V = e' P_e e + ||eta~||^2 / 2,
V <= lambda_max(P_e) (gamma1^2 + gamma2^2) b^2 rho^2 + rho^2 / 2 on S(rho), so the kappa2 branch
and bound over that smaller Omega (and over Omega_l) bounds K(rho)
(:meth:`dob_design.evidence.Evidence.K`).

Every result is rounded outward by the helpers of :mod:`~dob_design.theorems.theorem2`
(relative :data:`~dob_design.theorems.theorem2.ROUNDING`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .base import Design, Theorem
from .theorem2 import _down, _up

__all__ = ["SharpConstants", "mu_invariance", "rho_limit", "eps_sharp", "mu_star_sharp",
           "Sharp", "RHO_GRID"]


def mu_invariance(kappa1: float, kappa3: float, kappa2_w: float, w: float, lam: float,
                  lambda_max: float, l_w: float) -> float | None:
    """mu_inv(w): the largest mu for which Omega_w is proved invariant (step 1); None when
    kappa3 <= 0."""
    if not kappa3 > 0:
        return None
    denom = kappa1**2 / (2 * w) + w * kappa2_w**2 / (4 * lam * l_w) + 1 / (4 * lambda_max)
    return _down(kappa3 / denom)


@dataclass(frozen=True)
class SharpConstants:
    """Certified inputs of the sharp theorem.

    ``K`` holds pairs (rho, K(rho)) of certified upper bounds of max ||d/dt eta*|| over S(rho),
    sorted by rho; ``kappa2_w`` bounds it over the whole of Omega_w.
    """

    kappa1: float
    kappa3: float
    kappa2_w: float
    b: float
    gamma1: float
    gamma2: float
    w: float
    lam: float
    lambda_max: float
    l_w: float
    K: tuple

    @property
    def mu_inv(self) -> float | None:
        return mu_invariance(self.kappa1, self.kappa3, self.kappa2_w, self.w, self.lam,
                             self.lambda_max, self.l_w)

    def K_above(self, rho: float) -> float:
        """A certified bound of max ||d/dt eta*|| over S(rho') for some rho' > rho: K at the
        smallest grid value strictly above rho (kappa2_w above the grid)."""
        for r, k in self.K:
            if r > rho:
                return min(k, self.kappa2_w)
        return self.kappa2_w


def rho_limit(mu: float, c: SharpConstants, max_iter: int = 200) -> tuple[float, list]:
    """The fixed point rho_inf(mu) of step 4 and the iterates [rho_1, rho_2, ...]."""
    rho = _up(mu * c.kappa2_w / c.kappa3)
    trace = [rho]
    for _ in range(max_iter):
        nxt = min(rho, _up(mu * c.K_above(rho) / c.kappa3))
        if nxt >= rho:
            break
        rho = nxt
        trace.append(rho)
    return rho, trace


def eps_sharp(mu: float, c: SharpConstants) -> float | None:
    """The certified ultimate bound of ||q_r - q|| at this mu, None above mu_inv."""
    mu_inv = c.mu_inv
    if mu_inv is None or not (0 < mu <= mu_inv):
        return None
    return _up(c.gamma1 * c.b * rho_limit(mu, c)[0])


def mu_star_sharp(eps: float, c: SharpConstants, iterations: int = 200) -> tuple[float | None, str]:
    """The design: the largest mu <= mu_inv with eps_sharp(mu) <= eps (bisection on log mu over
    a nondecreasing eps_sharp), and what limits it: "invariance" or "eps"."""
    mu_inv = c.mu_inv
    if mu_inv is None:
        return None, "kappa3 <= 0"
    if eps_sharp(mu_inv, c) <= eps:
        return mu_inv, "invariance"
    lo, hi = math.log(mu_inv) - 80.0, math.log(mu_inv)
    if eps_sharp(math.exp(lo), c) > eps:
        return None, "eps"
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if eps_sharp(math.exp(mid), c) <= eps:
            lo = mid
        else:
            hi = mid
    return math.exp(lo), "eps"


#: rho grid of K(rho): from near the reference itself up to 1 (above it, kappa2_w is used)
RHO_GRID = (1e-4, 1e-3, 1e-2, 1e-1)


class Sharp(Theorem):
    """The sharp certificate (weight w = 1): invariance of Omega_l, then shrinking sets."""

    name = "sharp"
    title = "sharp"
    form = "simplified"
    needs = ("delta_eta", "kappa1", "kappa2", "kappa3", "norm_Minv_Mbar")
    w = 1.0

    def constants(self, ev) -> SharpConstants:
        ly, g = ev.lyapunov, ev.gains
        K = tuple((rho, ev.K(rho).certified) for rho in RHO_GRID)
        return SharpConstants(kappa1=ev.get("kappa1").certified,
                              kappa3=ev.get("kappa3").certified,
                              kappa2_w=ev.get("kappa2").certified,
                              b=ev.get("norm_Minv_Mbar").certified, gamma1=g.gamma1,
                              gamma2=g.gamma2, w=self.w, lam=ly.lam, lambda_max=ly.lambda_max,
                              l_w=ev.l, K=K)

    def missing(self, ev) -> list[str]:
        out = super().missing(ev)
        if not out:
            out += [f"K({rho:g}) ({ev.K(rho).reason})" for rho in RHO_GRID
                    if ev.K(rho).certified is None]
        return out

    def design(self, ev, eps: float) -> Design:
        missing = self.missing(ev)
        if missing:
            return Design(self.name, self.title, None, reason="; ".join(missing))
        c = self.constants(ev)
        mu, limit = mu_star_sharp(eps, c)
        mu_inv = c.mu_inv
        details = {"w": c.w, "mu_invariance": mu_inv, "invariance_test": "norm bounds and "
                   "Young's inequality (mu_inv)", "gamma1": c.gamma1, "gamma2": c.gamma2,
                   "b": c.b, "kappa2_w": c.kappa2_w, "l_w": c.l_w,
                   "K": [{"rho": rho, "sampled": ev.K(rho).sampled,
                          "certified": ev.K(rho).certified, "l_rho": ev.K_level(rho)}
                         for rho in RHO_GRID],
                   "eps_at_mu_star": None if mu is None else eps_sharp(mu, c),
                   "settling_time": None}
        return Design(self.name, self.title, mu, limit=limit if mu is not None else None,
                      reason=None if mu is not None else f"no mu certifies eps ({limit})",
                      details=details)

    def guarantee(self, ev, mu: float):
        missing = self.missing(ev)
        if missing:
            return None, "; ".join(missing)
        c = self.constants(ev)
        e = eps_sharp(mu, c)
        if e is None:
            return None, (f"mu = {mu:g} is above mu_inv = {c.mu_inv:.4g}: Omega_l is not proved "
                          "invariant")
        return e, None
