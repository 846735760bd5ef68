"""kappa2_E = max ||d/dt eta*||_{M_bar(q)} over Omega_E by the kappa2 branch and bound, in a
constant frame of the inertia metric (docs/energy.md, step 2; dob_design/theorems/energy.py).

The kappa2 branch and bound (:func:`dob_design.bounds.kappa2.kappa2_bound`) bounds ||d/dt eta*||
over {e' P_e e + (weight/2) ||eta~||^2 <= l}, one period and the parameter box. The inertia
metric needs ||.||_{M_bar(q)}, q = q_r(t) - e1, over {e' P_e e + (w/2) ||eta~||_{M_bar(q)}^2 <=
l}. A symbolic Cholesky factor L(q) of M_bar(q) would make both Euclidean exactly, but its
pivots (down to lambda_min(M_bar) ~ 0.002 against entries ~ 7 on the UR5) are enclosed positive
only on tiny boxes of e1: on the 13-dimensional (t, e) domain the affine square roots stay
undefined and the bound unbounded. A constant frame instead (:func:`metric_frame`): two float
matrices A ~ L0^-T and B ~ L0', L0 the Cholesky factor of M_bar at the centre of the joint
angles Omega_E reaches, and G(q) = A' M_bar(q) A with certified

    g_min <= lambda_min(G(q)),  lambda_max(G(q)) <= g_max   over those joint angles

(:func:`~dob_design.bounds.metric.metric_eigen_bounds` with ``transform=A``), and
f >= ||B A - I||_2 < 1 (the float inverse). With eta~ = A y:

* the set: ||eta~||_{M_bar}^2 = y' G y >= g_min ||y||^2, so Omega_E lies in
  {e' P_e e + (w g_min / 2) ||y||^2 <= l};
* the objective: ||x||_{M_bar} = ||M_bar^1/2 A (B A)^-1 B x|| <= sqrt(g_max) / (1 - f) ||B x||;
* the structure, the majorant problem (the default, :func:`frame_problem` with ``s_minus``):
  with H = D (-M^-1 M_bar) (D = d eta*/d e2, proved on the graph) and F = G^1/2 A^-1 (F'F =
  M_bar, so ||x||_{M_bar} = ||F x||),

      ||H eta~||_{M_bar} = ||(F D F^-1) (F M^-1 F') F eta~|| <= ||F D F^-1|| ||eta~||_{M_bar} / s_minus,

  since F M^-1 F' is symmetric with the eigenvalues of M^-1 M_bar, in [1/s_plus, 1/s_minus]
  (docs/energy.md, step 1), and ||F D F^-1|| <= sqrt(g_max / g_min) ||A^-1 D A|| <=
  sqrt(g_max / g_min) ||B D A|| / (1 - f). With ||eta~||_{M_bar} <= rho / sqrt(w), rho =
  sqrt(2 (l - e' P_e e)), every (t, e) contributes at most sqrt(g_max) / (1 - f) (||B g|| +
  (||B D A|| / s_minus) rho / sqrt(w g_min)): the kappa2 bound of the Euclidean problem with
  g -> B g, D -> B D A, c_MM = 1 / s_minus, level-set weight w g_min (its objective B g + H y
  with H = -(B D A) / s_minus, which that bound dominates), times sqrt(g_max) / (1 - f);
* without s_minus (or where H = D (-M^-1 M_bar) is not proved): B d/dt eta* = B g + (B H A) y
  and B H A = (B D)(-M^-1 M_bar A) with ||M^-1 M_bar A|| <= ||M^-1 M_bar^1/2|| ||M_bar^1/2 A||
  <= b_E sqrt(g_max): the branch and bound of the quasi-steady state (B g, B H A, B eta*) over
  that set with c_MM = b_E sqrt(g_max), times sqrt(g_max) / (1 - f), bounds kappa2_E. On the
  UR5 example this K is about ten times the majorant's (benchmarks/ur5_box_enclosure.py: the
  box bound at point-sized boxes 21.8 against 2.07 times the value attained there).

The quasi-steady state of the frame is derived with every solve with M and M_bar written
A (A' X A)^-1 A' b (:func:`~dob_design.quasi_steady_state.preconditioned_solve`, an LDL'
solve of A' X A): CasADi's own solve of the UR5's M is enclosed only on tiny boxes, that of
A' M A ~ I on larger ones (docs/method.md, the 13-dimensional search). Everything stays a polynomial in the original
expressions with constant matrices; the price is the factor sqrt(g_max / g_min) of the frame's distortion over the
joint angles (sampled on the UR5 example at w = 1/64: G in [0.45, 2.03]).
"""

from __future__ import annotations

import dataclasses
import math
import time

import casadi as ca
import numpy as np
from flint import arb_mat

from ..rigorous.balls import ball_matrix, precision, spectral_norm_upper
from ..rigorous.rounding import down, up
from .constants import Bound
from .metric import NominalMetric, metric_eigen_bounds

__all__ = ["metric_frame", "metric_qss", "metric_kappa2_sampled", "frame_problem", "frame_bound",
           "MAJORANT"]


def _inverse_defect(B: np.ndarray, A: np.ndarray) -> float:
    """f >= ||B A - I||_2: the product formed in ball arithmetic (it contains the exact product
    of the two float matrices), its spectral norm bounded by a proof of positive definiteness
    (:func:`~dob_design.rigorous.balls.spectral_norm_upper`)."""
    n = A.shape[0]
    with precision():
        D = ball_matrix(B) * ball_matrix(A) - arb_mat(n, n, [float(i == j) for i in range(n)
                                                             for j in range(n)])
    return spectral_norm_upper(D)


def metric_frame(model, domain, rng, samples: int = 2000, max_boxes: int = 200_000,
                 rtol: float = 0.5, joints: dict | None = None, tasks=None) -> dict:
    """The constant frame of the module docstring over the joint angles ``domain`` ((n, 2)):
    ``{"A", "B", "f", "g_min": Bound, "g_max": Bound, "centre"}`` (the branch and bounds of
    g_min, g_max as the engine tasks of ``tasks``, :func:`metric_eigen_bounds`)."""
    start = time.perf_counter()
    mf = NominalMetric(model, domain, joints)
    c = 0.5 * (mf.lo + mf.hi)
    L0 = np.linalg.cholesky(mf.values(c[:, None])[0])
    B = L0.T.copy()
    A = np.linalg.inv(B)
    lo, hi = metric_eigen_bounds(model, domain, rng, samples=samples, rtol=rtol,
                                 max_boxes=max_boxes, joints=mf.joints, transform=A,
                                 tasks=tasks)
    lo.name, hi.name = "g_min", "g_max"
    return {"A": A, "B": B, "f": _inverse_defect(B, A), "g_min": lo, "g_max": hi,
            "centre": mf.point(c)["q"], "time_s": time.perf_counter() - start}


def metric_qss(qss, A: np.ndarray, B: np.ndarray, weight: float, s_minus: float | None = None):
    """The quasi-steady state in the frame eta~ = A y, output B d/dt eta*: ``eta_star_dot`` =
    B f(eta~ = A y), ``g`` = B g (still affine in theta), ``H`` = B H A, ``eta_star_closed`` =
    B eta* (its e2-Jacobian B D), the level-set weight ``weight`` (w g_min for Omega_E). The
    local bound of ||H|| through the factor H = D (-M^-1 M_bar) (``h_factor_proved``) does not
    hold for B H A, so it is switched off: the branch and bound then uses ||B H A|| <= c_MM
    ||B D|| with the c_MM of the module docstring.

    With ``s_minus`` (and ``qss.h_factor_proved``): the majorant problem of the module
    docstring instead, ``H`` = -(B D A) / s_minus, ``eta_star_dot`` = B g + H y, ``D`` = B D A
    (c_MM = 1 / s_minus)."""
    Ad, Bd = ca.DM(A), ca.DM(B)
    y = qss.eta_tilde
    common = dict(g=ca.mtimes(Bd, qss.g), eta_star_closed=ca.mtimes(Bd, qss.eta_star_closed),
                  functions={}, fast_weight=float(weight), h_factor_proved=False)
    if s_minus is None:
        esd = ca.mtimes(Bd, ca.substitute(qss.eta_star_dot, y, ca.mtimes(Ad, y)))
        return dataclasses.replace(qss, eta_star_dot=esd,
                                   H=ca.mtimes(ca.mtimes(Bd, qss.H), Ad), **common)
    n = qss.problem.model.n
    BDA = ca.mtimes(ca.mtimes(Bd, ca.jacobian(qss.eta_star_closed, qss.e)[:, n:]), Ad)
    H = -BDA / float(s_minus)
    return dataclasses.replace(qss, eta_star_dot=common["g"] + ca.mtimes(H, y), H=H,
                               D=ca.densify(BDA), **common)


def metric_kappa2_sampled(qss, P: np.ndarray, level: float, period: float, weight: float, rng,
                          samples: int) -> tuple:
    """max ||d/dt eta*||_{M_bar(q)} at seeded points of {e' P e + (weight/2)
    ||eta~||_{M_bar(q)}^2 <= level} (values attained) and the point."""
    from .kappa2_problem import level_set_samples

    p, model = qss.problem, qss.problem.model
    n = model.n
    t, e, y, th = level_set_samples(rng, samples, float(period), P, level, weight,
                                    model.theta_box[:, 0], model.theta_box[:, 1])
    q = p.reference.evaluate(t)[0] - e[:n]  # q_r at every sampled t, one map call
    Mb = np.array(model.M.map(samples)(q, np.repeat(model.theta_nominal[:, None], samples, 1)))
    Mb = Mb.reshape(n, samples, n).transpose(1, 0, 2)
    Lc = np.linalg.cholesky(Mb)
    # eta~ = L^-T y has ||eta~||_{M_bar} = ||y||: a point of the set
    eta = np.linalg.solve(Lc.transpose(0, 2, 1), y.T[:, :, None])[:, :, 0].T
    f = np.array(qss.function("eta_star_dot").map(samples)(t.reshape(1, -1), e, eta, th))
    v = np.sqrt(np.einsum("in,nij,jn->n", f, Mb, f))
    k = int(np.argmax(v))
    return float(v[k]), {"t": float(t[k]), "e": e[:, k].tolist(), "eta_tilde": eta[:, k].tolist(),
                         "theta": th[:, k].tolist()}


def frame_problem(qss, frame: dict, b_E: Bound, weight: float, s_minus: float | None = None):
    """The Euclidean kappa2 problem of the frame (module docstring): ``(mq, c_MM, scale)``
    with ``mq`` the quasi-steady state in the frame (level-set weight ``weight`` g_min),
    ``c_MM`` = b_E sqrt(g_max) and ``scale`` = sqrt(g_max) / (1 - f), by which the inner
    bound is multiplied; or ``(None, reason)`` when the frame or b_E is not certified."""
    gmin, gmax, f = frame["g_min"].certified, frame["g_max"].certified, frame["f"]
    if gmin is None or not gmin > 0 or gmax is None or not math.isfinite(gmax) or not f < 1:
        return None, (f"the metric frame: g_min = {gmin}, g_max = {gmax}, "
                      f"||B A - I|| <= {f:.3g}")
    if b_E.certified is None:
        return None, "b_E not certified"
    sg = up(math.sqrt(gmax))
    cMM = Bound("b_E sqrt(g_max)", "max", b_E.sampled, up(b_E.certified * sg), "", {})
    # the same quasi-steady state with every solve with M, M_bar preconditioned by A (its
    # cofactor inverse is enclosed on boxes of useful size only then: preconditioned_solve)
    from ..quasi_steady_state import derive

    pre = derive(qss.problem, precondition=frame["A"])
    if s_minus is not None and s_minus > 0 and pre.h_factor_proved:
        # the majorant problem (module docstring); otherwise the global c_MM
        cMM = Bound(MAJORANT, "max", 1.0 / s_minus, up(1.0 / s_minus), "", {})
    else:
        s_minus = None
    mq = metric_qss(pre, frame["A"], frame["B"], down(weight * gmin), s_minus)
    return (mq, cMM, up(sg / down(1 - f))), None


#: the name of c_MM in the majorant problem (frame_problem)
MAJORANT = "1 / s_minus"


def frame_bound(inner: Bound | None, frame: dict, scale: float | None, reason: str | None,
                sampled: float, worst_case: dict, time_s: float,
                c_MM_name: str = MAJORANT) -> Bound:
    """kappa2_E from the inner bound of the frame's problem (``inner`` None with ``reason``
    when the problem could not be set up); ``c_MM_name`` the name of the c_MM it used."""
    base = dict(name="kappa2_E", kind="max", sampled=sampled, worst_case=worst_case,
                time_s=time_s)
    if inner is None:
        return Bound(**base, certified=None, method="", reason=reason)
    gmin, gmax = frame["g_min"].certified, frame["g_max"].certified
    certified = None if inner.certified is None else up(inner.certified * scale)
    return Bound(**base, certified=certified,
                 method=(f"in a constant frame of the inertia metric (eta~ = A y, A ~ "
                         f"chol(M_bar(q_c))^-T; A' M_bar A in [{gmin:.4g}, {gmax:.4g}]): "
                         f"sqrt(g_max) / (1 - ||BA - I||) x the kappa2 branch and bound of "
                         + ("||B g + H y||, H = -(B D A) / s_minus (||M_bar^1/2 M^-1 "
                            "M_bar^1/2|| <= 1 / s_minus), " if c_MM_name == MAJORANT else
                            "||B d/dt eta*||, ||B H A|| <= b_E sqrt(g_max) ||B D||, ")
                         + "over the level set with weight w g_min: " + inner.method),
                 reason=inner.reason,
                 details={**inner.details, "inner": {"sampled": inner.sampled,
                                                     "certified": inner.certified},
                          "frame_scale": scale, "g_min": gmin, "g_max": gmax,
                          "f": frame["f"]})

