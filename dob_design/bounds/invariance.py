"""Direct proof that a weighted level set of the simplified DOB's loop is invariant.

With V_w = e' P_e e + (w/2) ||eta~||^2 and Omega_w = {V_w <= l_w}, along (23)

    V_w' <= -||e||^2 + kappa1 ||e|| ||eta~|| - (w kappa3 / mu) ||eta~||^2 + w kappa2_w ||eta~||
         =: f(||e||, ||eta~||)

(kappa1 >= ||2 P_e B||, kappa3 <= lambda_min(sym(Gamma M^-1 M_bar)), kappa2_w >= ||d/dt eta*||
over Omega_w).  On the boundary V_w = l_w a point with ||eta~|| = c has e' P_e e = l_w - w c^2 / 2,
so ||e||^2 lies in [(l_w - w c^2/2) / lambda_max, (l_w - w c^2/2) / lambda_min]: the boundary maps
into a region of the (a, c) = (||e||, ||eta~||) plane.  If f < 0 on all of that region, V_w
decreases wherever a trajectory meets the boundary, so no trajectory that starts in Omega_w leaves
it (for every t and every plant of the box).

Unlike the Young-inequality condition (:func:`dob_design.theorems.sharp.mu_invariance`), this test
keeps the cross term kappa1 a c exact and uses where on the boundary a and c can be.  It is a
branch and bound over c in [0, sqrt(2 l_w / w)]: on a c-interval the maximum over a of
-a^2 + kappa1 c_hi a is a concave quadratic maximised in closed form, and the remaining terms are
bounded by monotonicity.  Every operation is rounded outward (no margin on a float).  f grows
with mu, so the largest proved mu is found by bisection (a proved mu proves every smaller one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..rigorous.rounding import down, up

__all__ = ["InvarianceData", "boundary_bound", "prove_decrease", "mu_direct", "largest_proved"]


@dataclass(frozen=True)
class InvarianceData:
    """The certified constants the direct test reads (kappa1, kappa3, kappa2_w: certified bounds;
    lambda_min, lambda_max: outward-rounded eigenvalues of P_e; w, l_w: the level set)."""

    kappa1: float
    kappa3: float
    kappa2_w: float
    w: float
    lambda_min: float
    lambda_max: float
    l_w: float

    @property
    def c_max(self) -> float:
        """The largest ||eta~|| on Omega_w, sqrt(2 l_w / w), rounded up."""
        return up(math.sqrt(up(up(2 * self.l_w) / self.w)))


def a_range(d: InvarianceData, c_lo: float, c_hi: float) -> tuple[float, float]:
    """Bounds of ||e|| on the boundary for ||eta~|| in [c_lo, c_hi]: e' P_e e = l_w - w c^2/2
    lies in [s_lo, s_hi], every operation rounded outward."""
    s_lo = max(0.0, down(d.l_w - up(0.5 * up(d.w * up(c_hi * c_hi)))))
    s_hi = max(0.0, up(d.l_w - down(0.5 * down(d.w * down(c_lo * c_lo)))))
    a_lo = max(0.0, down(math.sqrt(max(0.0, down(s_lo / d.lambda_max)))))
    return a_lo, up(math.sqrt(up(s_hi / d.lambda_min)))


def boundary_bound(d: InvarianceData, mu: float, c_lo: float, c_hi: float) -> float:
    """An upper bound of f over the boundary points with ||eta~|| in [c_lo, c_hi] (0 <= c_lo),
    every operation rounded outward (:mod:`dob_design.rigorous.rounding`)."""
    a_lo, a_hi = a_range(d, c_lo, c_hi)
    # max over a in [a_lo, a_hi] of -a^2 + m a, m = kappa1 c_hi (kappa1 a c <= m a, a >= 0): at
    # most m^2 / 4 anywhere; at an end when the vertex m / 2 lies provably outside the range
    m_up, m_dn = up(d.kappa1 * c_hi), down(d.kappa1 * c_hi)
    if m_up / 2 < a_lo:
        quad = up(up(m_up * a_lo) - down(a_lo * a_lo))
    elif m_dn / 2 > a_hi:
        quad = up(up(m_up * a_hi) - down(a_hi * a_hi))
    else:
        quad = up(up(m_up * m_up) / 4)
    # -(w kappa3 / mu) c^2 + w kappa2_w c <= -(w kappa3 / mu) c_lo^2 + w kappa2_w c_hi
    drift = up(up(d.w * d.kappa2_w) * c_hi)
    damping = down(down(down(d.w * d.kappa3) / mu) * down(c_lo * c_lo))
    return up(quad + up(drift - damping))


def prove_decrease(d: InvarianceData, mu: float, max_boxes: int = 20000) -> dict:
    """Branch and bound over c: {"proved": bool, "boxes": int, "upper": the largest bound of a
    box left unresolved (or the largest of all when proved, always < 0 then)}.

    A box whose bound is negative is done; one whose bound is >= 0 is bisected, until
    ``max_boxes`` boxes have been bounded (then "proved" is False).
    """
    if not (mu > 0 and d.kappa3 > 0):
        return {"proved": False, "boxes": 0, "upper": math.inf}
    stack = [(0.0, d.c_max)]
    boxes, worst = 0, -math.inf
    while stack:
        if boxes >= max_boxes:
            return {"proved": False, "boxes": boxes,
                    "upper": max(boundary_bound(d, mu, lo, hi) for lo, hi in stack)}
        lo, hi = stack.pop()
        ub = boundary_bound(d, mu, lo, hi)
        boxes += 1
        if ub < 0:
            worst = max(worst, ub)
            continue
        mid = 0.5 * (lo + hi)
        if not lo < mid < hi:       # cannot split further: a point where the bound is >= 0
            return {"proved": False, "boxes": boxes, "upper": ub}
        stack += [(mid, hi), (lo, mid)]
    return {"proved": True, "boxes": boxes, "upper": worst}


def largest_proved(proved, start: float, mu_lo: float | None = None, rel: float = 1e-4,
                   iterations: int = 200) -> dict:
    """The largest mu for which ``proved(mu)`` holds, for a test that holds for every mu below
    a proved one, by bisection on log mu.

    ``mu_lo`` is a starting point below the answer (it is itself proved before use); without
    it the search steps down from ``start`` by factors of 4.  Returns {"mu": proved mu or None,
    "mu_refuted": the smallest mu tried that the test did not prove, "bisections": steps}.
    """
    lo = mu_lo if mu_lo is not None and mu_lo > 0 else None
    if lo is not None and not proved(lo):
        lo = None
    if lo is None:
        lo = start
        for _ in range(iterations):
            if proved(lo):
                break
            lo /= 4
        else:
            return {"mu": None, "mu_refuted": lo, "bisections": 0}
    hi = 2 * lo
    steps = 0
    while proved(hi):
        lo, hi = hi, 2 * hi
        steps += 1
        if steps > iterations:
            break
    while hi - lo > rel * lo and steps < iterations:
        mid = math.sqrt(lo * hi)
        if proved(mid):
            lo = mid
        else:
            hi = mid
        steps += 1
    return {"mu": lo, "mu_refuted": hi, "bisections": steps}


def mu_direct(d: InvarianceData, mu_lo: float | None = None, rel: float = 1e-4,
              max_boxes: int = 20000, iterations: int = 200) -> dict:
    """The largest mu the direct test proves (:func:`largest_proved`; the test fails for mu
    large enough: at a = 0, c = c_max the bound tends to w kappa2_w c_max > 0), searched down
    from the c-scale mu kappa3 c_max / kappa2_w.  Returns {"mu", "mu_refuted", "boxes": total
    boxes, "bisections"}.
    """
    boxes = 0

    def proved(mu):
        nonlocal boxes
        r = prove_decrease(d, mu, max_boxes)
        boxes += r["boxes"]
        return r["proved"]

    out = largest_proved(proved, d.kappa3 / max(d.kappa2_w, 1e-300) * d.c_max, mu_lo, rel,
                         iterations)
    return {**out, "boxes": boxes}
