"""The direction-aware ultimate bound of the simplified DOB (docs/method.md section 6).

The sharp certificate (:mod:`.sharp`) bounds the error loop's input by ||u|| <= b ||eta~|| and
||eta~|| by mu K / kappa3: the factors b = max ||M^-1 M_bar|| and 1 / kappa3 multiply, although
in the quasi-steady regime eta~ ~ -mu (Gamma R)^-1 d/dt eta* and u = -R eta~ ~ mu Gamma^-1 d/dt
eta*, where they cancel.  This theorem keeps the cancellation exactly:

1. *The input is the observer's rate.*  mu eta' = -Gamma R eta~ along (23) (eta* is the zero of
   the right-hand side), so u = -R eta~ = mu Gamma^-1 eta' = mu Gamma^-1 (d/dt eta* + nu),
   nu = eta~'.
2. *The observer's acceleration.*  Differentiating mu eta~' = -Gamma R eta~ - mu d/dt eta*:

       mu nu' = -(Gamma R + mu H) nu - (Gamma R' eta~ + mu J)

   (d/dt eta* = g + H eta~, J its time derivative with eta~ held fixed,
   :mod:`dob_design.bounds.second_order`).  sym(Gamma R) >= kappa3 I, so while the state is in
   S(rho), limsup ||nu|| <= nu_inf = (||Gamma|| ||R'|| rho_inf + mu ||J||) / (kappa3 - mu ||H||)
   (when kappa3 > mu ||H||), with rho_inf the sharp certificate's limit of ||eta~||.
3. *Tracking error.*  limsup ||e1|| <= gamma1 limsup ||u|| <= gamma1 mu ||Gamma^-1|| (K + nu_inf),
   K >= ||d/dt eta*|| over S(g), g the grid value above rho_inf (the state is eventually in
   S(g), the sharp certificate's step 4).

   eps_dir(mu) = min(eps_sharp(mu), gamma1 mu ||Gamma^-1|| (K(g) + nu_inf(mu))),  mu <= mu_inv.

Invariance (mu_inv) and rho_inf are the sharp certificate's; the bounds of K, ||R'||, ||J||, ||H||
over S(g) come from the affine branch and bound of :mod:`dob_design.bounds.second_order` (K also
from the kappa2 branch and bound; the smaller is used).  Every scalar chain is evaluated in ball
arithmetic and rounded outward.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..bounds.second_order import SecondOrder
from ..rigorous.balls import ball, eigenvalue_bounds, lower, upper
from .base import Design
from .sharp import Sharp, SharpConstants, eps_sharp, largest_mu, rho_limit

__all__ = ["DirectionConstants", "eps_direction", "split_at", "Direction", "partition_name"]


def partition_name(quantity: str, rho: float) -> str:
    """The proof file's name of the bound of ``quantity`` over S(rho) (exact repr of rho)."""
    return f"direction.{quantity}({float(rho)!r})"


@dataclass(frozen=True)
class DirectionConstants:
    """Certified inputs of the direction-aware bound: the sharp certificate's constants, the
    rows (rho, K, Rdot, J, H) of certified bounds over S(rho) on the sharp grid (sorted by
    rho; None where not certified) and ||Gamma||, ||Gamma^-1|| (upper bounds)."""

    sharp: SharpConstants
    rows: tuple
    gamma_norm: float
    gamma_inv_norm: float

    @cached_property
    def monotone(self) -> tuple:
        """The rows made nondecreasing in rho: X~(r_j) = min_{i >= j} X(r_i) for each
        quantity (S(r_j) lies in S(r_i) for r_i >= r_j), K also capped by the sharp
        certificate's K~ (:attr:`SharpConstants.K_monotone`).  A row with a quantity not
        certified at any rho above is dropped."""
        out, low = [], [np.inf] * 4
        Ks = dict(self.sharp.K_monotone)
        for row in sorted(self.rows, reverse=True):
            vals = [np.inf if v is None else v for v in row[1:]]
            vals[0] = min(vals[0], Ks.get(row[0], np.inf))
            low = [min(a, b) for a, b in zip(low, vals)]
            if all(np.isfinite(low)):
                out.append((row[0], *low))
        return tuple(reversed(out))

    def row_above(self, rho: float):
        """The monotone row at the smallest grid value strictly above rho, or None."""
        return next((r for r in self.monotone if r[0] > rho), None)


def split_at(mu: float, c: DirectionConstants) -> dict | None:
    """The steps of the bound at mu: {"rho_inf", "g", "K", "nu_inf", "u_inf", "eps"} (upper
    bounds), or None when mu is not proved invariant, rho_inf lies above the grid or
    kappa3 <= mu ||H||."""
    s = c.sharp
    if s.mu_inv is None or not (0 < mu <= s.mu_inv):
        return None
    rho, _ = rho_limit(mu, s)
    row = c.row_above(rho)
    if row is None:
        return None
    g, K, Rdot, J, H = row
    m, k3 = ball(mu), ball(s.kappa3)
    damp = k3 - m * ball(H)
    if not lower(damp) > 0:
        return None
    nu = (ball(c.gamma_norm) * ball(Rdot) * ball(rho) + m * ball(J)) / damp
    u = m * ball(c.gamma_inv_norm) * (ball(K) + nu)
    return {"rho_inf": rho, "g": g, "K": K, "Rdot": Rdot, "J": J, "H": H,
            "nu_inf": upper(nu), "u_inf": upper(u), "eps": upper(ball(s.gamma1) * u)}


def eps_direction(mu: float, c: DirectionConstants) -> float | None:
    """The certified ultimate bound of ||q_r - q|| at mu: the smaller of the direction-aware
    bound and eps_sharp; None above mu_inv.  Nondecreasing in mu (every input is)."""
    base = eps_sharp(mu, c.sharp)
    if base is None:
        return None
    sp = split_at(mu, c)
    return base if sp is None else min(base, sp["eps"])


def _gamma_norms(gamma) -> tuple[float, float]:
    """Upper bounds of ||Gamma||_2 and ||Gamma^-1||_2 for a symmetric positive definite Gamma
    (from enclosures of its extreme eigenvalues)."""
    G = np.atleast_2d(np.asarray(gamma, dtype=float))
    eig = eigenvalue_bounds(G)
    return eig.max_hi, upper(1 / ball(eig.min_lo))


class Direction(Sharp):
    """The direction-aware ultimate bound on the sharp certificate's invariant set."""

    name = "direction"
    title = "sharp, direction-aware"
    form = "simplified"

    def second_order(self, ev) -> SecondOrder:
        return ev.once("second order", lambda: ev.timed(
            "second order", SecondOrder, ev.qss, ev.period))

    def rows(self, ev) -> list[dict]:
        """The certified bounds over S(rho) at every grid value (cached per rho)."""
        g, b = ev.gains, ev.get("norm_Minv_Mbar").certified
        s = ev.settings
        so = self.second_order(ev)
        out = []
        for rho in self.grid(ev):
            r = ev.once(("second order", rho), lambda rho=rho: ev.timed(
                "second order", so.bounds, rho, g.gamma1, g.gamma2, b, rtol=s.K_rtol,
                max_boxes=max(500, s.K_work // 20)))
            out.append({"rho": rho, **r})
        return out

    def partitions(self, ev) -> dict:
        """The split trees of the certified second-order bounds (:mod:`dob_design.proof`), by
        :func:`partition_name` (computes the bounds when not yet done)."""
        return {partition_name(k, r["rho"]): r[k]["partition"] for r in self.rows(ev)
                for k in ("eta_star_dot", "Rdot", "J", "H")
                if r[k]["certified"] is not None}

    def direction_constants(self, ev) -> DirectionConstants:
        sc = self.constants(ev)
        gn, gi = _gamma_norms(ev.problem.gamma)
        rows = tuple((r["rho"], *(r[k]["certified"] for k in ("eta_star_dot", "Rdot", "J",
                                                               "H")))
                     for r in self.rows(ev))
        return DirectionConstants(sc, rows, gn, gi)

    def design(self, ev, eps: float) -> Design:
        base = super().design(ev, eps)
        if base.mu_star is None and self.missing(ev):
            return Design(self.name, self.title, None, reason=base.reason)
        c = self.direction_constants(ev)
        mu, limit = largest_mu(eps, c.sharp.mu_inv, lambda m: eps_direction(m, c))
        details = {k: v for k, v in base.details.items()
                   if not k.startswith("settling_time")}
        details.update(
            gamma_norm=c.gamma_norm, gamma_inv_norm=c.gamma_inv_norm,
            second_order=[{"rho": r["rho"], **{k: {x: r[k][x] for x in
                                                   ("certified", "sampled", "boxes",
                                                    "converged", "reason")}
                                               for k in ("eta_star_dot", "Rdot", "J", "H")}}
                          for r in self.rows(ev)],
            eps_at_mu_star=None if mu is None else eps_direction(mu, c),
            eps_sharp_at_mu_star=None if mu is None else eps_sharp(mu, c.sharp),
            split_at_mu_star=None if mu is None else split_at(mu, c),
            settling_time=None,
            settling_time_note="not derived for the direction-aware bound (the sharp "
                               "certificate's settling time holds for its own bound)")
        return Design(self.name, self.title, mu, limit=limit if mu is not None else None,
                      reason=None if mu is not None else f"no mu certifies eps ({limit})",
                      details=details)

    def guarantee(self, ev, mu: float):
        e, why = super().guarantee(ev, mu)
        if e is None:
            return None, why
        return eps_direction(mu, self.direction_constants(ev)), None
