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

import ctypes
import math
import numbers
from dataclasses import dataclass

from ..rigorous.compiled import DOUBLE_P, build_library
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


def _box_bound(d: InvarianceData, mu: float):
    """The bound of :func:`boundary_bound` as a function ``(c_lo, c_hi) -> float`` for one
    (d, mu), with the box-independent products rounded once and :func:`math.nextafter` called
    directly: the branch and bound spends its time here.  ``nextafter(x, +-inf)`` is
    :func:`~dob_design.rigorous.rounding.up` / ``down`` (both leave infinities of their own
    direction and NaN unchanged), and ``x if x > 0.0 else 0.0`` is ``max(0.0, x)``, so every
    operation is the rounded one of :func:`a_range` and :func:`boundary_bound`, bit for bit."""
    nx, inf = math.nextafter, math.inf
    sqrt = math.sqrt
    l_w, w, k1 = d.l_w, d.w, d.kappa1
    lam_max, lam_min = d.lambda_max, d.lambda_min
    wk2 = up(d.w * d.kappa2_w)
    wk3_mu = down(down(d.w * d.kappa3) / mu)

    def a_bounds(c_lo, c_hi):
        s_lo = nx(l_w - nx(0.5 * nx(w * nx(c_hi * c_hi, inf), inf), inf), -inf)
        s_lo = s_lo if s_lo > 0.0 else 0.0
        s_hi = nx(l_w - nx(0.5 * nx(w * nx(c_lo * c_lo, -inf), -inf), -inf), inf)
        s_hi = s_hi if s_hi > 0.0 else 0.0
        q = nx(s_lo / lam_max, -inf)
        a_lo = nx(sqrt(q if q > 0.0 else 0.0), -inf)
        a_lo = a_lo if a_lo > 0.0 else 0.0
        return a_lo, nx(sqrt(nx(s_hi / lam_min, inf)), inf)

    def bound(c_lo, c_hi):
        a_lo, a_hi = a_bounds(c_lo, c_hi)
        # max over a in [a_lo, a_hi] of -a^2 + m a, m = kappa1 c_hi (kappa1 a c <= m a, a >= 0):
        # at most m^2 / 4 anywhere; at an end when the vertex m / 2 lies provably outside
        m = k1 * c_hi
        m_up = nx(m, inf)
        if m_up / 2 < a_lo:
            quad = nx(nx(m_up * a_lo, inf) - nx(a_lo * a_lo, -inf), inf)
        elif nx(m, -inf) / 2 > a_hi:
            quad = nx(nx(m_up * a_hi, inf) - nx(a_hi * a_hi, -inf), inf)
        else:
            quad = nx(nx(m_up * m_up, inf) / 4, inf)
        # -(w kappa3 / mu) c^2 + w kappa2_w c <= -(w kappa3 / mu) c_lo^2 + w kappa2_w c_hi
        drift = nx(wk2 * c_hi, inf)
        damping = nx(wk3_mu * nx(c_lo * c_lo, -inf), -inf)
        return nx(quad + nx(drift - damping, inf), inf)

    return a_bounds, bound


def a_range(d: InvarianceData, c_lo: float, c_hi: float) -> tuple[float, float]:
    """Bounds of ||e|| on the boundary for ||eta~|| in [c_lo, c_hi]: e' P_e e = l_w - w c^2/2
    lies in [s_lo, s_hi], every operation rounded outward."""
    return _box_bound(d, 1.0)[0](float(c_lo), float(c_hi))


def boundary_bound(d: InvarianceData, mu: float, c_lo: float, c_hi: float) -> float:
    """An upper bound of f over the boundary points with ||eta~|| in [c_lo, c_hi] (0 <= c_lo),
    every operation rounded outward (:mod:`dob_design.rigorous.rounding`)."""
    return _box_bound(d, mu)[1](float(c_lo), float(c_hi))


#: :func:`prove_decrease` in C: the operations of :func:`_box_bound` in the same order, each
#: rounded with nextafter (the library is built without contraction to fused multiply-adds
#: and without fast-math, :data:`~dob_design.rigorous.compiled.CFLAGS`), and the same
#: depth-first walk (upper half pushed first); returns 1 proved, 0 not proved, -1 when the
#: stack of ``cap`` boxes would overflow (the Python walk then runs)
_C_SOURCE = r"""
#include <math.h>
#define UP(x) nextafter((x), INFINITY)
#define DN(x) nextafter((x), -INFINITY)
#define POS(x) ((x) > 0.0 ? (x) : 0.0)
static double bound(const double *k, double c_lo, double c_hi) {
  double l_w = k[0], w = k[1], k1 = k[2], lam_max = k[3], lam_min = k[4], wk2 = k[5], wk3 = k[6];
  double s_lo = DN(l_w - UP(0.5 * UP(w * UP(c_hi * c_hi)))); s_lo = POS(s_lo);
  double s_hi = UP(l_w - DN(0.5 * DN(w * DN(c_lo * c_lo)))); s_hi = POS(s_hi);
  double q = DN(s_lo / lam_max);
  double a_lo = DN(sqrt(POS(q))); a_lo = POS(a_lo);
  double a_hi = UP(sqrt(UP(s_hi / lam_min)));
  double m = k1 * c_hi, m_up = UP(m), quad;
  if (m_up / 2 < a_lo) quad = UP(UP(m_up * a_lo) - DN(a_lo * a_lo));
  else if (DN(m) / 2 > a_hi) quad = UP(UP(m_up * a_hi) - DN(a_hi * a_hi));
  else quad = UP(UP(m_up * m_up) / 4);
  double drift = UP(wk2 * c_hi), damping = DN(wk3 * DN(c_lo * c_lo));
  return UP(quad + UP(drift - damping));
}
int prove_decrease(const double *k, double c_max, long long max_boxes, long long cap,
                   double *slo, double *shi, long long *boxes_out, double *upper) {
  long long sp = 1, boxes = 0;
  double worst = -INFINITY;
  slo[0] = 0.0; shi[0] = c_max;
  while (sp > 0) {
    if (boxes >= max_boxes) {
      double u = bound(k, slo[0], shi[0]);
      for (long long i = 1; i < sp; i++) { double b = bound(k, slo[i], shi[i]); if (b > u) u = b; }
      *boxes_out = boxes; *upper = u; return 0;
    }
    sp--;
    double lo = slo[sp], hi = shi[sp];
    double ub = bound(k, lo, hi);
    boxes++;
    if (ub < 0) { if (ub > worst) worst = ub; continue; }
    double mid = 0.5 * (lo + hi);
    if (!(lo < mid && mid < hi)) { *boxes_out = boxes; *upper = ub; return 0; }
    if (sp + 2 > cap) return -1;
    slo[sp] = mid; shi[sp] = hi; sp++;
    slo[sp] = lo; shi[sp] = mid; sp++;
  }
  *boxes_out = boxes; *upper = worst; return 1;
}
"""
#: boxes the C walk's stack holds (its depth is at most about 1,100 bisections of a float)
_C_STACK = 4096
_C_FN: list = []


def _c_walk():
    """The compiled walk (None without a C compiler; built and loaded once per process)."""
    if not _C_FN:
        lib = build_library(_C_SOURCE, "invariance")
        fn = None if lib is None else lib.prove_decrease
        if fn is not None:
            fn.restype = ctypes.c_int
            fn.argtypes = [DOUBLE_P, ctypes.c_double, ctypes.c_longlong, ctypes.c_longlong,
                           DOUBLE_P, DOUBLE_P, ctypes.POINTER(ctypes.c_longlong), DOUBLE_P]
        _C_FN.append(fn)
    return _C_FN[0]


def _prove_decrease_c(d: InvarianceData, mu: float, max_boxes: int) -> dict | None:
    """:func:`prove_decrease` by the compiled walk, or None where it does not apply (no
    compiler, a budget that is not an integer, non-positive eigenvalue bounds, for which the
    Python walk raises, or a stack overflow)."""
    fn = _c_walk()
    if (fn is None or not isinstance(max_boxes, numbers.Integral) or isinstance(max_boxes, bool)
            or not (d.lambda_min > 0 and d.lambda_max > 0)):
        return None
    k = (ctypes.c_double * 7)(float(d.l_w), float(d.w), float(d.kappa1), float(d.lambda_max),
                              float(d.lambda_min), up(d.w * d.kappa2_w),
                              down(down(d.w * d.kappa3) / mu))
    slo, shi = (ctypes.c_double * _C_STACK)(), (ctypes.c_double * _C_STACK)()
    boxes, upper = ctypes.c_longlong(0), ctypes.c_double(0.0)
    r = fn(k, float(d.c_max), int(max_boxes), _C_STACK, slo, shi, ctypes.byref(boxes),
           ctypes.byref(upper))
    if r < 0:
        return None
    return {"proved": r == 1, "boxes": int(boxes.value), "upper": float(upper.value)}


def prove_decrease(d: InvarianceData, mu: float, max_boxes: int = 20000,
                   compiled: bool = True) -> dict:
    """Branch and bound over c: {"proved": bool, "boxes": int, "upper": the largest bound of a
    box left unresolved (or the largest of all when proved, always < 0 then)}.

    A box whose bound is negative is done; one whose bound is >= 0 is bisected, until
    ``max_boxes`` boxes have been bounded (then "proved" is False).  The walk runs in generated
    C when a compiler is available (``compiled``; the same rounded operations in the same
    order, so the same result), else here.
    """
    if not (mu > 0 and d.kappa3 > 0):
        return {"proved": False, "boxes": 0, "upper": math.inf}
    if compiled:
        out = _prove_decrease_c(d, mu, max_boxes)
        if out is not None:
            return out
    bound = _box_bound(d, mu)[1]
    stack = [(0.0, d.c_max)]
    pop, push = stack.pop, stack.append
    boxes, worst = 0, -math.inf
    while stack:
        if boxes >= max_boxes:
            return {"proved": False, "boxes": boxes,
                    "upper": max(bound(lo, hi) for lo, hi in stack)}
        lo, hi = pop()
        ub = bound(lo, hi)
        boxes += 1
        if ub < 0:
            if ub > worst:
                worst = ub
            continue
        mid = 0.5 * (lo + hi)
        if not lo < mid < hi:       # cannot split further: a point where the bound is >= 0
            return {"proved": False, "boxes": boxes, "upper": ub}
        push((mid, hi))
        push((lo, mid))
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
