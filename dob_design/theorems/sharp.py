"""The sharp certificate of the simplified DOB: an ultimate bound linear in mu.

With V_w = e' P_e e + (w/2) ||eta~||^2 and Omega_w = {V_w <= l_w}, l_w = lambda_max(P_e)
delta_e^2 + (w/2) delta_eta^2 (docs/method.md):

1. *Invariance.*  Along (23), V_w' <= -||e||^2 + kappa1 ||e|| ||eta~|| - (w kappa3/mu) ||eta~||^2
   + w kappa2_w ||eta~||; Young's inequality twice gives V_w' <= -lambda V_w + w eps_bar kappa2_w^2
   when mu <= kappa3 / (kappa1^2/(2w) + 1/(4 eps_bar) + 1/(4 lambda_max)), and Omega_w is
   invariant when eps_bar = lambda l_w / (w kappa2_w^2):

       mu_inv(w) = kappa3 / (kappa1^2 / (2 w) + w kappa2_w^2 / (4 lambda l_w) + 1 / (4 lambda_max))

   The direct test (:mod:`dob_design.bounds.invariance`) proves V_w' < 0 on the boundary of
   Omega_w from the same norm bounds without Young's inequality, by branch and bound, and finds
   its mu by bisection; the larger of the two proved values is used, and the certificate says
   which test decided.  The boundary-rate test (:mod:`dob_design.bounds.boundary_rate`, when
   ``Settings.boundary_boxes`` > 0) bounds V_w' itself on the boundary, as a quadratic in
   eta~ with the structure d/dt eta* = g + H eta~, by branch and bound over (t, e): mu_inv
   = 1 / max phi with no bisection; it decides when its mu is the largest (verify does not
   re-check it).  The weight w is chosen on a grid of powers of two by the direct test
   with kappa2_w sampled, then kappa2_w is certified at the chosen w.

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

Every scalar chain is evaluated in ball arithmetic and converted outward
(:mod:`dob_design.rigorous.balls`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property

from ..bounds.invariance import InvarianceData, mu_direct
from .base import Design, Theorem
from ..rigorous.balls import ball, lower, upper
from ..settings import Settings

__all__ = ["SharpConstants", "mu_invariance", "rho_limit", "eps_sharp", "mu_star_sharp",
           "largest_mu",
           "Sharp", "rho_grid", "choose_weight", "WEIGHTS", "settling_time"]


def mu_invariance(kappa1: float, kappa3: float, kappa2_w: float, w: float, lam: float,
                  lambda_max: float, l_w: float) -> float | None:
    """mu_inv(w): the largest mu for which Omega_w is proved invariant (step 1); None when
    kappa3 <= 0."""
    if not kappa3 > 0:
        return None
    k1, k2, w, lam, lm, lw = (ball(x) for x in (kappa1, kappa2_w, w, lam, lambda_max, l_w))
    denom = k1 * k1 / (2 * w) + w * k2 * k2 / (4 * lam * lw) + 1 / (4 * lm)
    return lower(ball(kappa3) / denom)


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
    lambda_min: float | None = None
    direct: bool = True
    direct_boxes: int = Settings.direct_boxes  # the direct test's budget per mu
    #: the boundary-rate test's record (:meth:`dob_design.evidence.Evidence.boundary_rate`;
    #: None: not run).  Its mu is certified by its own branch and bound over (t, e), not by
    #: the scalar constants above, and verify does not re-check it.
    boundary: dict | None = None

    @classmethod
    def from_certificate(cls, data: dict, attained: bool = False) -> "SharpConstants":
        """The inputs of the sharp theorem stored in a certificate's JSON; ``attained=True``
        takes the sampled values instead of the certified ones (optimistic: NOT a
        certificate)."""
        t, pick = data["theorems"]["sharp"], "sampled" if attained else "certified"
        return cls(kappa1=data["kappa1"][pick], kappa3=data["kappa3"][pick],
                   kappa2_w=t["kappa2_w_bound"][pick], b=data["norm_Minv_Mbar"][pick],
                   gamma1=t["gamma1"], gamma2=t["gamma2"], w=t["w"], lam=data["lambda"],
                   lambda_max=data["lambda_max_P_e"], l_w=t["l_w"],
                   K=tuple((k["rho"], k[pick]) for k in t["K"]),
                   lambda_min=data["lambda_min_P_e"],
                   direct_boxes=(data.get("reproducibility") or {}).get("direct_boxes", Settings.direct_boxes),
                   boundary=(t.get("invariance") or {}).get("boundary"))

    @cached_property
    def invariance(self) -> dict:
        """The invariance tests: {"young": mu_inv of Young's inequality, "direct": mu of the
        norm-bound boundary branch and bound (None when not run), "boundary_rate": mu of the
        boundary-rate test (None when not run), "boundary": its record, "decided": which is
        used ("young", "direct" or "boundary rate"), "mu": the largest proved}."""
        young = mu_invariance(self.kappa1, self.kappa3, self.kappa2_w, self.w, self.lam,
                              self.lambda_max, self.l_w)
        out = {"young": young, "direct": None, "direct_refuted": None, "direct_boxes": 0,
               "decided": "young", "mu": young}
        if self.direct and self.lambda_min is not None and young is not None:
            r = mu_direct(InvarianceData(self.kappa1, self.kappa3, self.kappa2_w, self.w,
                                         self.lambda_min, self.lambda_max, self.l_w),
                          mu_lo=young, max_boxes=self.direct_boxes)
            out.update(direct=r["mu"], direct_refuted=r["mu_refuted"], direct_boxes=r["boxes"])
            if r["mu"] is not None and r["mu"] > young:
                out.update(decided="direct", mu=r["mu"])
        br = self.boundary
        out.update(boundary_rate=None if br is None else br.get("mu"), boundary=br)
        if br is not None and br.get("mu") is not None and (out["mu"] is None
                                                             or br["mu"] > out["mu"]):
            out.update(decided="boundary rate", mu=br["mu"])
        return out

    @property
    def mu_inv(self) -> float | None:
        return self.invariance["mu"]

    @cached_property
    def K_monotone(self) -> tuple:
        """The grid of K made nondecreasing in rho: K~(r_j) = min(kappa2_w, min_{i >= j}
        K(r_i)), sound because S(r_j) lies in S(r_i) for r_i >= r_j.  Certified values of a
        branch and bound need not be monotone in rho; with K~ every step of :func:`rho_limit`
        is nondecreasing in mu, hence so are rho_inf(mu) and eps_sharp(mu), and the bisection
        of :func:`mu_star_sharp` is sound."""
        out, low = [], self.kappa2_w
        for r, k in sorted(self.K, reverse=True):
            low = min(low, k)
            out.append((r, low))
        return tuple(reversed(out))

    def K_above(self, rho: float) -> float:
        """A certified bound of max ||d/dt eta*|| over S(rho') for some rho' > rho: K~ at the
        smallest grid value strictly above rho (kappa2_w above the grid); nondecreasing in
        rho."""
        for r, k in self.K_monotone:
            if r > rho:
                return k
        return self.kappa2_w


def rho_limit(mu: float, c: SharpConstants, max_iter: int = 200) -> tuple[float, list]:
    """The fixed point rho_inf(mu) of step 4 and the iterates [rho_1, rho_2, ...]."""
    rho = _observer_limit(mu, c.kappa2_w, c)
    trace = [rho]
    for _ in range(max_iter):
        nxt = min(rho, _observer_limit(mu, c.K_above(rho), c))
        if nxt >= rho:
            break
        rho = nxt
        trace.append(rho)
    return rho, trace


def _observer_limit(mu: float, K: float, c: SharpConstants) -> float:
    """mu K / kappa3 rounded up (step 2's limit of ||eta~||); nondecreasing in mu and K."""
    return upper(ball(mu) * ball(K) / ball(c.kappa3))


def eps_sharp(mu: float, c: SharpConstants) -> float | None:
    """The certified ultimate bound of ||q_r - q|| at this mu, None above mu_inv."""
    mu_inv = c.mu_inv
    if mu_inv is None or not (0 < mu <= mu_inv):
        return None
    return upper(ball(c.gamma1) * ball(c.b) * ball(rho_limit(mu, c)[0]))


def settling_time(mu: float, eps: float, c: SharpConstants, max_iter: int = 200) -> dict:
    """A certified time T after which ||q_r - q(t)|| <= eps, for 0 < mu <= mu_inv and
    eps > eps_sharp(mu) (step 5): {"T": T or None, "reason", "stages": [...]}.

    The shrinking-set argument of :func:`rho_limit` with explicit times.  In Omega_w,
    ||eta~|| <= c0 = sqrt(2 l_w / w) and ||e|| <= E0 = sqrt(l_w / lambda_min) at all times; the
    error loop's transition matrix obeys ||exp(A_e t)|| <= sqrt(lambda_max / lambda_min)
    exp(-t / (2 lambda_max)) (from P_e).  While ||d/dt eta*|| <= K from time s on,
    ||eta~(t)|| <= exp(-kappa3 (t - s) / mu) ||eta~(s)|| + mu K / kappa3 (step 2), and
    ||e_i(t)|| <= ||exp(A_e (t - s))|| E0 + gamma_i b sup_{t' >= s} ||eta~(t')|| (step 3).
    Stage k: with rho_k = mu K_k / kappa3 and g the smallest grid value above rho_k,
    ||eta~|| falls below h = (rho_k + g) / 2 after a logarithmic time, then ||e_i|| below
    gamma_i b g, so the state is in S(g) and K(g) holds from then on.  The last stage waits
    until ||eta~|| <= h_f = (rho_inf + eps / (gamma1 b)) / 2 and the transient of e1 is below
    eps - gamma1 b h_f.  Each wait is rounded up.
    """
    mu_inv = c.mu_inv
    if c.lambda_min is None or mu_inv is None or not (0 < mu <= mu_inv):
        return {"T": None, "reason": "mu is not proved invariant", "stages": []}
    e_lim = eps_sharp(mu, c)
    if not e_lim < eps:
        return {"T": None, "reason": f"eps_sharp(mu) = {e_lim:.4g} is not below eps",
                "stages": []}
    lmax, lmin = ball(c.lambda_max), ball(c.lambda_min)
    kP = (lmax / lmin).sqrt()
    E0 = (ball(c.l_w) / lmin).sqrt()
    g_min = min(c.gamma1, c.gamma2)
    rate = ball(mu) / ball(c.kappa3)

    def wait_eta(R, rho, h):        # time until exp(-kappa3 t / mu) R + rho <= h
        room = ball(h) - ball(rho)
        if not lower(room) > 0:
            return math.inf
        return 0.0 if R <= lower(room) else max(0.0, upper(rate * (ball(R) / room).log()))

    def wait_e(margin):             # time until kP exp(-t / (2 lambda_max)) E0 <= margin
        if not lower(margin) > 0:
            return math.inf
        if upper(kP * E0) <= lower(margin):
            return 0.0
        return max(0.0, upper(2 * lmax * (kP * E0 / margin).log()))

    t, R = 0.0, upper((2 * ball(c.l_w) / ball(c.w)).sqrt())  # from t on: ||eta~(t)|| <= R
    rho = _observer_limit(mu, c.kappa2_w, c)  # ... and the limit of the observer bound
    stages = []
    for _ in range(max_iter):
        g = next((r for r, _ in c.K if r > rho), None)
        if g is None:
            break
        nxt = _observer_limit(mu, c.K_above(rho), c)
        if nxt >= rho:
            break
        h = 0.5 * (rho + g)
        t_eta = wait_eta(R, rho, h)
        t_e = wait_e(ball(g_min) * ball(c.b) * (ball(g) - ball(h)))
        t = upper(ball(t) + ball(t_eta) + ball(t_e))
        stages.append({"set_rho": g, "K": c.K_above(rho), "t": t})
        R, rho = h, nxt
    h_f = 0.5 * (rho + eps / (c.gamma1 * c.b))
    t_eta = wait_eta(R, rho, h_f)
    T = upper(ball(t) + ball(t_eta) + ball(wait_e(ball(eps) - ball(c.gamma1) * ball(c.b)
                                                   * ball(h_f))))
    if not math.isfinite(T):
        return {"T": None, "reason": "the bound reaches eps only in the limit (mu sits on the "
                "edge of a K(rho) grid cell)", "stages": stages}
    return {"T": T, "reason": None, "stages": stages}


def largest_mu(eps: float, mu_inv: float | None, eps_of, iterations: int = 200,
               without: str = "kappa3 <= 0") -> tuple[float | None, str]:
    """The largest mu <= mu_inv with eps_of(mu) <= eps, for a certified bound eps_of that is
    nondecreasing in mu (bisection on log mu: every 0 < mu <= mu* then has eps_of(mu) <= eps),
    and what limits it: "invariance", "eps", or ``without`` when no mu is invariant."""
    if mu_inv is None:
        return None, without
    if eps_of(mu_inv) <= eps:
        return mu_inv, "invariance"
    lo, hi = math.log(mu_inv) - 80.0, math.log(mu_inv)
    if eps_of(math.exp(lo)) > eps:
        return None, "eps"
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if eps_of(math.exp(mid)) <= eps:
            lo = mid
        else:
            hi = mid
    return math.exp(lo), "eps"


def mu_star_sharp(eps: float, c: SharpConstants, iterations: int = 200) -> tuple[float | None, str]:
    """The design: the largest mu <= mu_inv with eps_sharp(mu) <= eps, and what limits it:
    "invariance" or "eps" (:func:`largest_mu`; eps_sharp is nondecreasing in mu through
    :attr:`SharpConstants.K_monotone`)."""
    return largest_mu(eps, c.mu_inv, lambda mu: eps_sharp(mu, c), iterations)


#: rho values of K(rho) near the reference itself (for the eps-mu curve at small mu)
RHO_FIXED = (1e-4, 1e-3, 1e-2)
#: rho values of K(rho) relative to rho_eps = eps / (gamma1 b), where the fixed point of the
#: design lies: the iteration steps down through them from rho_1 = mu kappa2_w / kappa3
RHO_NEAR_EPS = (1.1, 1.25, 1.5, 2.0, 3.0)
#: fractions of mu* at which the certified settling time is reported
SETTLING_FRACTIONS = (1.0, 0.9, 0.5, 0.1)
#: level-set weights w tried (powers of two, so the choice is exact in floating point)
WEIGHTS = tuple(2.0**k for k in range(-12, 3))


#: factor between the rho values of K(rho) added above the last but one of RHO_NEAR_EPS (at
#: most RHO_EXTRA of them) while rho_1 = mu_inv kappa2_w / kappa3 lies above the grid: the
#: iteration of step 4 starts there, and needs a grid value close above each iterate
RHO_STEP = 1.06
RHO_EXTRA = 40


def rho_grid(eps: float, gamma1: float, b: float, rho_top: float | None = None,
             step: float = RHO_STEP) -> tuple:
    """The rho values at which K(rho) is certified for a design at tolerance eps; with
    ``rho_top`` (the largest rho_1 of the invariant mu) above the last of RHO_NEAR_EPS, values
    by factors ``step`` above the last but one until one lies above ``rho_top`` (at most
    RHO_EXTRA)."""
    r = eps / (gamma1 * b)
    out = set(RHO_FIXED) | {r * f for f in RHO_NEAR_EPS}
    x = r * RHO_NEAR_EPS[-2]
    extend = rho_top is not None and rho_top >= r * RHO_NEAR_EPS[-1]
    for _ in range(RHO_EXTRA if extend else 0):
        if x > rho_top:
            break
        x *= step
        out.add(x)
    return tuple(sorted(out))


def choose_weight(ev) -> tuple[float, list[dict]]:
    """The weight w of Omega_w: ``settings.weight`` if given, else the w of :data:`WEIGHTS`
    with the largest invariance mu (direct test) for the certified kappa1, kappa3 and kappa2_w
    sampled at seeded points of Omega_w.  Returns w and the rows of the search."""
    if ev.settings.weight is not None:
        return float(ev.settings.weight), []
    ly = ev.lyapunov
    k1, k3 = ev.get("kappa1").certified, ev.get("kappa3").certified
    rows = []
    for w in WEIGHTS:
        k2 = ev.kappa2_w_sampled(w)
        c = SharpConstants(kappa1=k1, kappa3=k3, kappa2_w=k2, b=1.0, gamma1=1.0, gamma2=1.0,
                           w=w, lam=ly.lam, lambda_max=ly.lambda_max, l_w=ev.l_w(w), K=(),
                           lambda_min=ly.lambda_min, direct_boxes=ev.settings.direct_boxes)
        rows.append({"w": w, "l_w": c.l_w, "kappa2_w_sampled": k2, "mu_inv": c.mu_inv})
    best = max(rows, key=lambda r: -1.0 if r["mu_inv"] is None else r["mu_inv"])
    return best["w"], rows


class Sharp(Theorem):
    """The sharp certificate: invariance of a weighted level set Omega_w, then shrinking sets."""

    name = "sharp"
    title = "sharp"
    form = "simplified"
    needs = ("delta_eta", "kappa1", "kappa3", "norm_Minv_Mbar")

    def weight(self, ev) -> tuple[float, list[dict]]:
        return ev.once("sharp weight", lambda: choose_weight(ev))

    def grid(self, ev) -> tuple:
        """The rho grid of K(rho): :func:`rho_grid`, extended up to rho_1 = mu_inv kappa2_w /
        kappa3 when that lies above it (an invariance mu from the boundary-rate test)."""
        def make():
            base = self.base(ev)
            mu = None if base is None else base.mu_inv
            top = None if mu is None else upper(ball(mu) * ball(base.kappa2_w)
                                                / ball(base.kappa3))
            return rho_grid(ev.problem.eps, ev.gains.gamma1, ev.get("norm_Minv_Mbar").certified,
                            top)
        return ev.once("sharp grid", make)

    def base(self, ev) -> SharpConstants | None:
        """The constants without K(rho) (their invariance tests do not read K), or None while
        kappa2_w, kappa1 or kappa3 is not certified."""
        w = self.weight(ev)[0]
        k1, k3, b = (ev.get(k).certified for k in ("kappa1", "kappa3", "norm_Minv_Mbar"))
        if k1 is None or k3 is None or b is None or ev.kappa2_w(w).certified is None:
            return None
        ly, g = ev.lyapunov, ev.gains
        return ev.once(("sharp base", w), lambda: SharpConstants(
            kappa1=k1, kappa3=k3, kappa2_w=ev.kappa2_w(w).certified, b=b,
            gamma1=g.gamma1, gamma2=g.gamma2, w=w, lam=ly.lam, lambda_max=ly.lambda_max,
            l_w=ev.l_w(w), K=(), lambda_min=ly.lambda_min,
            direct_boxes=ev.settings.direct_boxes, boundary=ev.boundary_rate(w)))

    def constants(self, ev) -> SharpConstants:
        w = self.weight(ev)[0]
        K = tuple((rho, ev.K(rho, w).certified) for rho in self.grid(ev))

        def make():
            base = self.base(ev)
            c = dataclasses.replace(base, K=K)
            c.__dict__["invariance"] = base.invariance  # the tests do not read K
            return c
        return ev.once(("sharp constants", w, K), make)

    def missing(self, ev) -> list[str]:
        out = super().missing(ev)
        if out:
            return out
        w = self.weight(ev)[0]
        out = self.joint_ranges(ev, w)
        if out:
            return out
        k2 = ev.kappa2_w(w)
        if k2.certified is None:
            return [f"{k2.name} ({k2.reason})"]
        return [f"K({rho:.4g}) ({k.reason})" for rho, k in zip(self.grid(ev),
                                                               ev.K_all(self.grid(ev), w))
                if k.certified is None]

    def joint_ranges(self, ev, w: float) -> list[str]:
        """The joint-range check of every level set this theorem relies on: Omega_w (the
        invariant set) and the level set of each K(rho) (the matrix constants inside the
        kappa2 bound hold over the joint ranges only)."""
        sets = [(f"Omega_w (w = {w:g})", ev.l_w(w))]
        sets += [(f"K({rho:.4g}) level set", ev.K_level(rho, w)) for rho in self.grid(ev)]
        return [f"joint ranges ({name}: {jr['reason']})" for name, level in sets
                for jr in [ev.joint_ranges_check(name, level)] if not jr["ok"]]

    def design(self, ev, eps: float) -> Design:
        missing = self.missing(ev)
        if missing:
            return Design(self.name, self.title, None, reason="; ".join(missing))
        c = self.constants(ev)
        mu, limit = mu_star_sharp(eps, c)
        inv = c.invariance
        w, rows = self.weight(ev)
        test = {"direct": "direct: V_w' < 0 on the boundary of Omega_w, branch and bound over "
                          "||eta~|| with the norm bounds, mu by bisection",
                "boundary rate": "boundary rate: V_w' < 0 on the boundary of Omega_w, V_w' "
                                 "bounded as a quadratic in eta~ by branch and bound over (t, e) "
                                 "(not re-checked by verify)"}.get(inv["decided"],
                                                                   "Young's inequality (closed "
                                                                   "form)")
        details = {"w": w, "weight_search": rows, "mu_invariance": c.mu_inv,
                   "invariance_test": test, "invariance": dict(inv),
                   "gamma1": c.gamma1, "gamma2": c.gamma2, "b": c.b, "kappa2_w": c.kappa2_w,
                   "kappa2_w_bound": ev.kappa2_w(w).to_json(), "l_w": c.l_w,
                   "K": [{"rho": rho, "sampled": ev.K(rho, w).sampled,
                          "certified": ev.K(rho, w).certified, "l_rho": ev.K_level(rho, w)}
                         for rho in self.grid(ev)],
                   "eps_at_mu_star": None if mu is None else eps_sharp(mu, c),
                   "joint_ranges": {k: {"ok": v["ok"], "level": v["level"],
                                        "reason": v["reason"]}
                                    for k, v in ev.joint_checks.items()}}
        # the certified settling time at mu* and below it (at mu* itself the bound often
        # reaches eps only in the limit: mu* is where the fixed point meets eps)
        rows = []
        for f in SETTLING_FRACTIONS if mu is not None else ():
            st = settling_time(mu * f, eps, c)
            rows.append({"fraction": f, "mu": mu * f, "T": st["T"], "reason": st["reason"]})
        details.update(settling_time=next((r for r in rows if r["T"] is not None), None),
                       settling_times=rows)
        return Design(self.name, self.title, mu, limit=limit if mu is not None else None,
                      reason=None if mu is not None else f"no mu certifies eps ({limit})",
                      details=details)

    def guarantee(self, ev, mu: float):
        missing = self.missing(ev)
        if missing:
            return None, "; ".join(missing)
        c = self.constants(ev)
        e = eps_sharp(mu, c)
        if e is None and c.mu_inv is None:
            return None, "kappa3 <= 0: Omega_w is not proved invariant for any mu"
        if e is None:
            return None, (f"mu = {mu:g} is above mu_inv = {c.mu_inv:.4g}: Omega_w (w = {c.w:g}) "
                          "is not proved invariant")
        return e, None
