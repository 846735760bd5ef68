"""Theorem 2 (simplified form) as arithmetic on the constants: eps_bar, mu*, and the converse.

With V = e' P_e e + eta~' eta~ / 2, the proof gives
``dV/dt <= -|e|^2 + kappa1 |e||eta~| + kappa2 |eta~| - (kappa3 / mu) |eta~|^2``. Young's
inequality and ``mu <= mu*`` give ``dV/dt <= -lambda V + eps_bar kappa2^2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..rigorous import ball, lower, precision, upper
from .base import Design, Theorem

__all__ = ["TheoremResult", "theorem2_design", "theorem2_eps_for_mu", "Theorem2"]


@dataclass(frozen=True)
class TheoremResult:
    """eps_bar1 = lambda l / kappa2^2 (invariance of Omega_l), eps_bar2 = lambda lambda_min eps^2
    / kappa2^2 (ultimate bound), eps_bar = min of both, mu* and the eps actually guaranteed."""

    eps_bar1: float
    eps_bar2: float
    eps_bar: float
    mu_star: float | None
    eps_guaranteed: float
    reason: str | None = None


def _eps_bars(kappa2, lam, lambda_min, l, eps):
    """Lower bounds of eps_bar1 = lambda l / kappa2^2 and eps_bar2 = lambda lambda_min eps^2 /
    kappa2^2 (ball arithmetic, directed conversion)."""
    if kappa2 <= 0:
        return math.inf, math.inf
    with precision():
        k2 = ball(kappa2) ** 2
        return lower(ball(lam) * ball(l) / k2), lower(ball(lam) * ball(lambda_min)
                                                      * ball(eps) ** 2 / k2)


def _eps_of(eps_bar, kappa2, lam, lambda_min) -> float:
    """An upper bound of ``sqrt(eps_bar kappa2^2 / (lambda lambda_min))`` (the ultimate bound
    that eps_bar guarantees; eps_bar a float or a ball)."""
    with precision():
        return upper((ball(eps_bar) * ball(kappa2) ** 2 / (ball(lam) * ball(lambda_min))).sqrt())


def theorem2_design(kappa1, kappa2, kappa3, lam, lambda_max, lambda_min, l, eps,
                    extra=1.0) -> TheoremResult:
    """mu* of Theorem 2 (Theorem 1 with ``extra = max(1, alpha)``).

    ``mu* = kappa3 / (kappa1^2/2 + 1/(4 eps_bar) + extra / (4 lambda_max(P_e)))``, evaluated
    in ball arithmetic and rounded down; eps_bar1, eps_bar2 are rounded down and the
    guaranteed eps up (:mod:`dob_design.rigorous`).
    """
    e1, e2 = _eps_bars(kappa2, lam, lambda_min, l, eps)
    eps_bar = min(e1, e2)
    guaranteed = _eps_of(eps_bar, kappa2, lam, lambda_min) if math.isfinite(eps_bar) else 0.0
    if kappa3 <= 0:
        return TheoremResult(e1, e2, eps_bar, None, guaranteed,
                             "kappa3 <= 0: no mu makes the fast dynamics dominate")
    with precision():
        inv = ball(0) if math.isinf(eps_bar) else 1 / (4 * ball(eps_bar))
        # 0 is a lower bound of mu* too (eps_bar = 0 leaves the ball not finite)
        mu_star = max(lower(ball(kappa3) / (ball(kappa1) ** 2 / 2 + inv
                                            + ball(extra) / (4 * ball(lambda_max)))), 0.0)
    return TheoremResult(e1, e2, eps_bar, mu_star, min(eps, guaranteed))


def theorem2_eps_for_mu(mu, kappa1, kappa2, kappa3, lam, lambda_max, lambda_min, l,
                        extra=1.0) -> TheoremResult:
    """The smallest eps that Theorem 2 guarantees for a given mu (inf if none).

    ``mu`` admits any ``eps_bar >= 1 / (4 (kappa3/mu - kappa1^2/2 - extra/(4 lambda_max)))``;
    invariance of Omega_l needs ``eps_bar <= lambda l / kappa2^2`` too (no guarantee when the
    smallest admissible eps_bar exceeds it).  Ball arithmetic: eps_bar and eps are upper
    bounds, and a denominator whose ball is not positive gives no guarantee.
    """
    e1 = _eps_bars(kappa2, lam, lambda_min, l, 1.0)[0]
    with precision():
        denom = (ball(kappa3) / ball(mu) - ball(kappa1) ** 2 / 2
                 - ball(extra) / (4 * ball(lambda_max)))
        positive = bool(denom > 0)
        eps_bar_ball = 1 / (4 * denom) if positive else None
    if kappa3 <= 0 or not positive:
        return TheoremResult(e1, math.nan, math.nan, None, math.inf,
                             f"mu = {mu:g} is too large for any eps: kappa3/mu does not dominate")
    eps_bar = upper(eps_bar_ball)  # the smallest eps_bar this mu admits, rounded up
    if eps_bar > e1:
        return TheoremResult(e1, math.nan, eps_bar, None, math.inf,
                             f"mu = {mu:g} is too large: the eps_bar it admits, {eps_bar:.3g}, "
                             f"exceeds lambda l / kappa2^2 = {e1:.3g}, so Omega_l is not "
                             "proved invariant")
    return TheoremResult(e1, math.nan, eps_bar, mu, _eps_of(eps_bar, kappa2, lam, lambda_min))


class Theorem2(Theorem):
    """Theorem 2 of the paper: the simplified DOB, V = e' P_e e + ||eta~||^2 / 2 on Omega_l."""

    name = "theorem2"
    title = "Theorem 2"
    form = "simplified"
    needs = ("delta_eta", "kappa1", "kappa2", "kappa3")

    def extra(self, ev) -> float:
        """The weight of the e-part in the decay term (1 for Theorem 2)."""
        return 1.0

    def _args(self, ev):
        ly = ev.lyapunov
        return (ev.get("kappa1").certified, ev.get("kappa2").certified,
                ev.get("kappa3").certified, ly.lam, ly.lambda_max, ly.lambda_min, ev.l)

    def design(self, ev, eps: float) -> Design:
        missing = self.missing(ev)
        if missing:
            return Design(self.name, self.title, None, reason="; ".join(missing))
        r = theorem2_design(*self._args(ev), eps, extra=self.extra(ev))
        limit = None
        if r.mu_star is not None:
            limit = "invariance" if r.eps_bar1 <= r.eps_bar2 else "eps"
        return Design(self.name, self.title, r.mu_star, limit=limit, reason=r.reason,
                      details={"eps_bar": r.eps_bar, "eps_bar1": r.eps_bar1,
                               "eps_bar2": r.eps_bar2})

    def guarantee(self, ev, mu: float):
        if self.missing(ev):
            return None, "the constants are not all certified"
        q = theorem2_eps_for_mu(mu, *self._args(ev), extra=self.extra(ev))
        return (q.eps_guaranteed if math.isfinite(q.eps_guaranteed) else None), q.reason
