"""The inertia-metric certificate of the simplified DOB (docs/energy.md).

The observer error eta~ is measured in the kinetic-energy metric of the nominal arm,
c = ||eta~||_{M_bar(q)} = sqrt(eta~' M_bar(q) eta~), q = q_r - e1 the actual position. With
Gamma = gamma I, V_E = e' P_e e + (w/2) c^2 and Omega_E = {V_E <= l_w}, along (23)
(eta~' = -(gamma/mu) M^-1 M_bar eta~ - d/dt eta*):

* the observer term: -(w gamma/mu) eta~' M_bar M^-1 M_bar eta~ <= -(w gamma/(mu s_plus)) c^2,
  as M <= s_plus M_bar gives M_bar^1/2 M^-1 M_bar^1/2 >= I / s_plus
  (:mod:`dob_design.bounds.structural`);
* the coupling: |2 e' P_e [0; M^-1 M_bar eta~]| <= kappa1_E ||e|| c with
  kappa1_E = ||2 P_e [0; I]||_2 b_E and b_E >= max ||M^-1 M_bar^1/2||_2: with M >= s_minus M_bar,
  ||M^-1 M_bar^1/2|| <= ||M^-1/2|| ||M^-1/2 M_bar^1/2|| <= 1 / (s_minus sqrt(min lambda_min(M_bar)));
* the drift: |w eta~' M_bar d/dt eta*| <= w c kappa2_E, kappa2_E >= max ||d/dt eta*||_{M_bar(q)}
  over Omega_E, one period and the box: the kappa2 branch and bound in a constant frame
  eta~ = A y of the metric, A ~ chol(M_bar(q_c))^-T, with certified bounds g_min, g_max of
  A' M_bar A over Omega_E's joint angles (:mod:`dob_design.bounds.metric_kappa2`);
* the moving metric: (w/2) |eta~' M_bar' eta~| <= (w/2) beta c^2, beta >= sup |x' M_bar' x| /
  x' M_bar x by branch and bound over q with per-box preconditioners
  (:func:`dob_design.bounds.metric.beta_bound`).

So V_E' <= -a^2 + kappa1_E a c - w (kappa3_E / mu - beta/2) c^2 + w kappa2_E c with
kappa3_E = gamma / s_plus: for a fixed mu the shape of the direct invariance test of
:mod:`dob_design.bounds.invariance` with kappa3 replaced by kappa3_E - mu beta / 2, and the bound
still grows with mu, so the largest proved mu is found by bisection. The initial set: c(0) <=
sqrt(lambda_max(M_bar(q0))) delta_eta, l_w = lambda_max(P_e) delta_e^2 + (w/2) c(0)^2.

Then, as in the sharp certificate (:mod:`.sharp`) with (kappa3, b, K) replaced by
(kappa3_E - mu beta / 2, b_E, K_E): d/dt (c^2/2) <= -((kappa3_E - mu beta/2)/mu) c^2 + K_E c, the
error loop's input u = -M^-1 M_bar eta~ has ||u|| <= b_E c, the shrinking sets
S_E(rho) = Omega_E with ||e1|| <= gamma1 b_E rho, ||e2|| <= gamma2 b_E rho, c <= rho lie in
{e' P_e e + c^2 / 2 <= min(l_w, lambda_max (gamma1^2 + gamma2^2) b_E^2 rho^2) + rho^2 / 2},
over which K_E(rho) is bounded by the same metric branch and bound; the fixed point,
eps_E(mu) = gamma1 b_E rho_inf, the settling time and mu* follow by the sharp theorem's own
functions on the constants at that mu.

Every constant is taken over the joint angles Omega_E can reach (q_r's range widened by the
bound of e1 on it, :func:`dob_design.problem.level_set_in_joint_ranges`), intersected with the
joint ranges; the certificate stores that domain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..bounds.invariance import InvarianceData, largest_proved, prove_decrease
from .base import Design, Theorem
from .sharp import (SETTLING_FRACTIONS, WEIGHTS, SharpConstants, eps_sharp, largest_mu,
                    rho_limit, settling_time)
from ..rigorous.rounding import down, up
from ..settings import Settings

__all__ = ["EnergyConstants", "Energy", "mu_direct_energy", "FALLBACKS", "RHO_STEP_E"]

#: factor between the K_E(rho) values above 2 rho_eps when the grid is extended up to rho_1
#: of mu_inv (Settings.K_E_extend, EnergyEvidence.energy_grid). Measured on the paper's
#: example (default budgets, mu_inv = 1.27, before the affine forms ran over CasADi's cse),
#: K_E levels, mu*, K_E time: 1.06 (the sharp
#: theorem's step) 26, 0.890, 61.9 s; 1.10 19, 0.873, 38.8 s; 1.15 16, 0.820, 31.8 s; no
#: extension 8, 0.704, 18.2 s.
RHO_STEP_E = 1.10

#: weights tried, best sampled mu first, until lambda_min(M_bar) is proved positive over the
#: joint angles Omega_E reaches
FALLBACKS = 3


@dataclass(frozen=True)
class EnergyConstants:
    """Certified inputs of the inertia-metric theorem (module docstring). ``K``: pairs
    (rho, K_E(rho)) sorted by rho."""

    kappa1: float
    kappa3: float   # gamma / s_plus
    beta: float
    kappa2: float   # kappa2_E
    b: float        # b_E
    gamma1: float
    gamma2: float
    w: float
    lam: float
    lambda_max: float
    lambda_min: float
    l_w: float
    K: tuple = ()
    direct_boxes: int = Settings.direct_boxes  # the direct test's budget per mu

    def rate(self, mu: float) -> float:
        """kappa3_E - mu beta / 2 (rounded down): mu times the observer's decay rate."""
        return down(self.kappa3 - up(mu * self.beta / 2))  # one rounding per operation

    def invariance_data(self, mu: float) -> InvarianceData:
        return InvarianceData(self.kappa1, self.rate(mu), self.kappa2, self.w, self.lambda_min,
                              self.lambda_max, self.l_w)

    @property
    def invariance(self) -> dict:
        if "_inv" not in self.__dict__:
            object.__setattr__(self, "_inv", mu_direct_energy(self, max_boxes=self.direct_boxes))
        return self.__dict__["_inv"]

    @property
    def mu_inv(self) -> float | None:
        return self.invariance["mu"]

    def at(self, mu: float) -> SharpConstants:
        """The sharp theorem's constants at this mu (kappa3 -> kappa3_E - mu beta/2, b -> b_E,
        K -> K_E), with this theorem's invariance result: the sharp theorem's fixed point,
        eps and settling time apply to them unchanged."""
        c = SharpConstants(kappa1=self.kappa1, kappa3=self.rate(mu), kappa2_w=self.kappa2,
                           b=self.b, gamma1=self.gamma1, gamma2=self.gamma2, w=self.w,
                           lam=self.lam, lambda_max=self.lambda_max, l_w=self.l_w, K=self.K,
                           lambda_min=self.lambda_min, direct_boxes=self.direct_boxes)
        c.__dict__["invariance"] = {"mu": self.mu_inv}
        return c


def mu_direct_energy(c: EnergyConstants, rel: float = 1e-4, max_boxes: int = 20000,
                     iterations: int = 200) -> dict:
    """The largest mu for which the direct test proves V_E' < 0 on the boundary of Omega_E
    (bisection on log mu; the bound grows with mu, so a proved mu proves every smaller one)."""
    boxes = 0

    def proved(mu):
        nonlocal boxes
        d = c.invariance_data(mu)
        if not d.kappa3 > 0:
            return False
        r = prove_decrease(d, mu, max_boxes)
        boxes += r["boxes"]
        return r["proved"]

    if not (c.kappa3 > 0 and c.kappa2 > 0):
        return {"mu": None, "mu_refuted": None, "boxes": 0, "bisections": 0}
    out = largest_proved(proved, c.kappa3 * math.sqrt(2 * c.l_w / c.w) / c.kappa2, rel=rel,
                         iterations=iterations)
    return {**out, "boxes": boxes}


def eps_energy(mu: float, c: EnergyConstants) -> float | None:
    """The certified ultimate bound of ||q_r - q|| at mu (None above mu_inv)."""
    if c.mu_inv is None or not (0 < mu <= c.mu_inv) or not c.rate(mu) > 0:
        return None
    return eps_sharp(mu, c.at(mu))


def mu_star_energy(eps: float, c: EnergyConstants, iterations: int = 200):
    """The largest mu <= mu_inv with eps_E(mu) <= eps (eps_E is nondecreasing in mu) and what
    limits it (:func:`~dob_design.theorems.sharp.largest_mu`)."""
    return largest_mu(eps, c.mu_inv, lambda mu: eps_energy(mu, c), iterations,
                      without="invariance")


class Energy(Theorem):
    """The inertia-metric certificate: Omega_E in ||eta~||_{M_bar(q)}, then shrinking sets."""

    name = "energy"
    title = "inertia metric"
    form = "simplified"
    needs = ("delta_eta",)

    def missing(self, ev) -> list[str]:
        out = super().missing(ev)
        if out:
            return out
        if not ev.problem.gamma_is_scalar:
            return ["Gamma = gamma I (the observer term needs a scalar gain)"]
        return ev.energy_missing(self.weight(ev)[0])

    def weight(self, ev) -> tuple[float, list[dict]]:
        """w of Omega_E: ``settings.weight`` if given, else the w of :data:`WEIGHTS` with the
        largest direct-test mu for the certified structural constants and the sampled metric
        constants (kappa2_E at seeded points of Omega_E), among the first :data:`FALLBACKS` of
        them for which lambda_min(M_bar) is proved positive over Omega_E's joint angles."""
        def choose():
            if ev.settings.weight is not None:
                return float(ev.settings.weight), []
            rows = []
            for w in WEIGHTS:
                c = ev.energy_constants(w, sampled=True)
                mu = None if c is None else c.mu_inv
                rows.append({"w": w, "l_w": None if c is None else c.l_w,
                             "kappa2_E_sampled": None if c is None else c.kappa2,
                             "mu_inv": mu})
            ranked = sorted(rows, key=lambda r: -1.0 if r["mu_inv"] is None else -r["mu_inv"])
            # a larger Omega_E reaches more joint angles: where lambda_min(M_bar) is not proved
            # positive there, the next weights (smaller level sets nearby) are tried
            for r in ranked[:FALLBACKS]:
                if ev.energy_domain(r["w"])[0] is None:
                    continue
                lmin = ev.energy_metric(r["w"])[0].certified
                if lmin is not None and lmin > 0:
                    r["chosen"] = True
                    return r["w"], rows
            return ranked[0]["w"], rows
        return ev.once("energy weight", choose)

    def constants(self, ev) -> EnergyConstants:
        return ev.energy_constants(self.weight(ev)[0])

    def design(self, ev, eps: float) -> Design:
        missing = self.missing(ev)
        if missing:
            return Design(self.name, self.title, None, reason="; ".join(missing))
        c = self.constants(ev)
        mu, limit = mu_star_energy(eps, c)
        w, rows = self.weight(ev)
        details = {"metric": "inertia", "w": w, "weight_search": rows,
                   "mu_invariance": c.mu_inv, "invariance": dict(c.invariance),
                   "invariance_test": "direct: V_E' < 0 on the boundary of Omega_E, branch and "
                                      "bound over ||eta~||_{M_bar}, mu by bisection",
                   "gamma1": c.gamma1, "gamma2": c.gamma2, "l_w": c.l_w,
                   "kappa3_E": c.kappa3, "beta": c.beta, "b_E": c.b, "kappa1_E": c.kappa1,
                   "kappa2_E": c.kappa2, **ev.energy_record(w),
                   "K_E": [{"rho": r, "certified": k} for r, k in c.K],
                   "eps_at_mu_star": None if mu is None else eps_energy(mu, c)}
        st_rows = []
        for f in SETTLING_FRACTIONS if mu is not None else ():
            st = settling_time(mu * f, eps, c.at(mu * f))
            st_rows.append({"fraction": f, "mu": mu * f, "T": st["T"], "reason": st["reason"]})
        details.update(settling_time=next((r for r in st_rows if r["T"] is not None), None),
                       settling_times=st_rows)
        if mu is not None:
            details["fixed_point"] = rho_limit(mu, c.at(mu))[1]
        return Design(self.name, self.title, mu, limit=limit if mu is not None else None,
                      reason=None if mu is not None else f"no mu certifies eps ({limit})",
                      details=details)

    def guarantee(self, ev, mu: float):
        missing = self.missing(ev)
        if missing:
            return None, "; ".join(missing)
        c = self.constants(ev)
        e = eps_energy(mu, c)
        if e is None:
            return None, (f"mu = {mu:g} is above mu_inv = {c.mu_inv}: Omega_E "
                          f"(w = {c.w:g}) is not proved invariant")
        return e, None
