"""The direction-aware ultimate bound re-checked (``dob-design verify``, docs/method.md section 6).

From the confirmed constants (kappa3, kappa2_w, K(rho), ||M^-1 M_bar|| and the second-order norms
||R'||, ||J||, ||H||, ||d/dt eta*|| over S(rho), each confirmed leaf by leaf by
:mod:`dob_design.verify.second_order`) and ||Gamma||, ||Gamma^-1|| recomputed from Gamma's
eigenvalues in arb, :func:`eps_direction_ball` recomputes

    eps_dir(mu) = min(gamma1 b rho_inf, gamma1 mu ||Gamma^-1|| (K + nu_inf)),
    nu_inf = (||Gamma|| ||R'|| rho_inf + mu ||J||) / (kappa3 - mu ||H||),

with rho_inf the sharp iteration (:func:`dob_design.verify.scalars.rho_sharp`) and each norm the
smallest confirmed bound over the grid values above rho_inf (S(r) grows with r, and the state is
eventually in S(r) for every r > rho_inf).  Every input is nondecreasing in mu, so the value at
mu* bounds the curve below it.  :func:`check_direction` compares the certificate's mu*, eps at
mu*, eps curve and the bound at the queried mu with it: each certified eps must be at least the
recomputed one.
"""

from __future__ import annotations

import flint
import numpy as np

from ..errors import InputError
from .scalars import ball as _b
from .scalars import eigen_balls as _eigen_balls
from .scalars import item as _item
from .scalars import rho_sharp
from .scalars import upper as _upper

__all__ = ["check_direction", "check_second_order_domain", "eps_direction_ball",
           "gamma_norms_ball"]

A = flint.arb
QUANTITIES = ("eta_star_dot", "Rdot", "J", "H")


def _name(quantity: str, rho: float) -> str:
    from ..theorems.direction import partition_name

    return partition_name(quantity, rho)


def check_second_order_domain(name: str, meta: dict, data: dict, problem, lo, hi) -> None:
    """Refuse (InputError) a root box of a second-order norm that does not hold one period x
    S(rho) x the parameter box: |e1_i| <= gamma1 b rho, |e2_i| <= gamma2 b rho, |eta~_i| <= rho
    with the certificate's gamma1, gamma2 (re-checked as peak gains) and ||M^-1 M_bar||."""
    from . import sharp_section

    sharp = sharp_section(data)
    rows = (data["theorems"].get("direction") or {}).get("second_order") or []
    rho = float(meta["rho"])
    if name != _name(meta["quantity"], rho) or not any(r["rho"] == rho for r in rows):
        raise InputError("proof", f"{name}: not a bound of the direction-aware section")
    if meta["b"] != data["norm_Minv_Mbar"]["certified"]:
        raise InputError("proof", f"{name}: its ||M^-1 M_bar|| is not the certified one")
    if meta["gamma1"] != sharp.get("gamma1") or meta["gamma2"] != sharp.get("gamma2"):
        raise InputError("proof", f"{name}: its gamma1, gamma2 are not the certificate's")
    period = data["reproducibility"].get("period")
    if period is None or not (lo[0] <= 0 and hi[0] >= period):
        raise InputError("proof", f"{name}: the t range does not hold one period")
    n = problem.model.n
    radii = [_b(meta["gamma1"]) * _b(meta["b"]) * _b(rho)] * n + \
        [_b(meta["gamma2"]) * _b(meta["b"]) * _b(rho)] * n + [_b(rho)] * n
    for k, r in enumerate(radii, start=1):
        if not (A(float(hi[k])) >= r and A(float(-lo[k])) >= r):
            raise InputError("proof", f"{name}: the box does not hold S({rho:g})")
    box = problem.model.theta_box
    th_lo, th_hi = lo[1 + 3 * n:], hi[1 + 3 * n:]
    if th_lo.size != box.shape[0] or not (np.all(th_lo <= box[:, 0])
                                          and np.all(th_hi >= box[:, 1])):
        raise InputError("proof", f"{name}: theta does not range over its box")


def gamma_norms_ball(gamma) -> tuple:
    """Balls of ||Gamma||_2 and ||Gamma^-1||_2 (Gamma symmetric positive definite)."""
    G = np.atleast_2d(np.asarray(gamma, dtype=float))
    lo, hi = _eigen_balls(G)
    if not lo > 0:
        raise InputError("gamma", "Gamma is not proved positive definite")
    return hi, 1 / lo


def eps_direction_ball(mu, ctx: dict, rows: list, gn, gi) -> tuple:
    """(upper bound of eps_dir(mu), upper bound of the direction-aware term or None when its
    inputs are not confirmed or kappa3 <= mu ||H||).  ``rows``: (rho, {quantity: confirmed
    value or None}); ``ctx``: the sharp chain's confirmed k2w, k3, K, gamma1, b."""
    m = _b(mu)
    rho = rho_sharp(mu, ctx["k2w"], ctx["k3"], ctx["K"])
    base = _upper(_b(ctx["gamma1"]) * _b(ctx["b"]) * rho)
    r_up = _upper(rho)
    env = {}
    for q in QUANTITIES:
        vals = [v[q] for r, v in rows if r > r_up and v.get(q) is not None]
        if q == "eta_star_dot":     # K: also the sharp certificate's K(r) above and kappa2_w
            vals += [k for r, k in ctx["K"] if r > r_up] + [ctx["k2w"]]
        env[q] = min(vals) if vals else None
    if any(v is None for v in env.values()):
        return base, None
    damp = _b(ctx["k3"]) - m * _b(env["H"])
    if not damp > 0:
        return base, None
    nu = (gn * _b(env["Rdot"]) * rho + m * _b(env["J"])) / damp
    term = _upper(_b(ctx["gamma1"]) * m * gi * (_b(env["eta_star_dot"]) + nu))
    return min(base, term), term


def check_direction(data: dict, confirmed: dict, problem, ctx: dict) -> list[dict]:
    """The items of the direction-aware bound (module docstring)."""
    d = data["theorems"]["direction"]
    eps = data["eps"]
    out = []
    gn, gi = gamma_norms_ball(problem.gamma)
    for key, label, ball in (("gamma_norm", "||Gamma||", gn),
                             ("gamma_inv_norm", "||Gamma^-1||", gi)):
        st = d.get(key)
        out.append(_item(f"{label} (direction)", st, _upper(ball),
                         st is not None and st >= _upper(ball),
                         "below the norm recomputed from Gamma's eigenvalues"))
    rows = [(float(r["rho"]), {q: confirmed.get(_name(q, r["rho"])) for q in QUANTITIES})
            for r in d.get("second_order") or []]
    mu_inv, ok_inv = ctx["mu_inv"], ctx["ok_inv"]

    def recompute(mu):
        return eps_direction_ball(mu, ctx, rows, gn, gi)[0]

    mu_s = d.get("mu_star")
    if mu_s is not None:
        e_at = recompute(mu_s)
        out.append(_item("mu* (direction): eps_direction(mu) <= eps for every mu <= mu*", mu_s,
                         e_at, ok_inv and mu_s <= mu_inv and e_at <= eps,
                         f"eps_direction <= {e_at:.6g} up to mu*, above eps = {eps:g}, or mu* "
                         "above mu_inv"))
        st = d.get("eps_at_mu_star")
        out.append(_item("eps at mu* (direction)", st, e_at,
                         st is not None and st >= e_at * (1 - 1e-12),
                         "below the recomputed bound"))
    bad = []
    for pt in d.get("eps_curve") or []:
        if pt["eps"] is None or pt["mu"] > mu_inv:
            continue
        if pt["eps"] < recompute(pt["mu"]) * (1 - 1e-12):
            bad.append(pt["mu"])
    out.append(_item("eps curve (direction)", len(d.get("eps_curve") or []), None, not bad,
                     f"{len(bad)} points below the recomputed eps"))
    q = data.get("mu_query") or {}
    st = (q.get("eps_guaranteed") or {}).get("direction")
    if st is not None:
        e = recompute(q["mu"]) if 0 < q["mu"] <= mu_inv else None
        ok = ok_inv and e is not None and st >= e * (1 - 1e-12) and (
            q.get("eps") is None or q["eps"] >= min(v for v in q["eps_guaranteed"].values()
                                                    if v is not None))
        out.append(_item(f"eps at mu = {q['mu']:g} (direction)", st, e, ok,
                         "below the recomputed bound (or the query's eps below its theorems')"))
    return out
