"""Generalized eigenvalue bounds of (M, M_bar) from the structure of the uncertainty.

The inertia-metric certificate (docs/energy.md, step 1) needs constants 0 < s_minus <= 1 <=
s_plus with

    s_minus M_bar(q) <= M(q, theta) <= s_plus M_bar(q)   for every q and every theta of the box

(Loewner order; M_bar = M(q, theta_nominal)). Two ways to certify them:

* *Physical bodies.* When the model declares M = M_0 + sum_k theta_k M_k with M_0 and every
  M_k the inertia matrix of a physical body (``Manipulator.physical_bodies``: URDF payloads and
  link scales, :func:`~dob_design.model.urdf.urdf_arm`), x' M x is a sum of the same
  non-negative terms as x' M_bar x, each multiplied by 1 or theta_k / theta_bar_k, so exactly

      s_minus = min(1, min_k theta_k_min / theta_bar_k),  s_plus = max(1, max_k theta_k_max / theta_bar_k)

  (theta_bar_k > 0, theta_k_min >= 0), for every q, with no branch and bound.
* *Vertex check.* Where M is multi-affine in z = (cos q_j, sin q_j, theta)
  (:func:`~dob_design.bounds.lmi.multiaffine_inertia`; the paper's arm: z = (cos q2, a1, a2,
  a3)), so is A(z) = M(z) - s M_bar(z) for a fixed s, and the PSD cone is convex: A >= 0 on the
  box iff at its vertices. The candidates are the extreme generalized eigenvalues of
  (M(v), M_bar(v)) over the vertices v (scipy), backed off by a relative 1e-9; each vertex
  matrix M(v) - s M_bar(v) (and s M_bar(v) - M(v)) is enclosed by interval evaluation at the
  vertex and proved positive definite by an LDL' factorisation in ball arithmetic
  (:func:`dob_design.rigorous.balls.is_positive_definite`).

Any other model is not certified, with a one-line reason. Every result carries the extremes
attained at seeded points (generalized eigenvalues of (M, M_bar) at random angles and box
vertices), which a certified value must enclose.
"""

from __future__ import annotations

import itertools

import casadi as ca
import numpy as np

from ..model.joints import joint_ranges as _joint_ranges
from ..rigorous.balls import is_positive_definite, precision
from ..rigorous.rounding import down, up
from .interval import IntervalFunction
from .lmi import multiaffine_inertia

__all__ = ["structural_bounds", "generalized_eigenvalues", "NOT_STRUCTURED"]

#: relative back-off of the vertex candidates before the proof
BACKOFF = 1e-9

NOT_STRUCTURED = ("M(q, theta) is neither declared a sum of physical bodies (M_0 + sum theta_k "
                  "M_k, every part an inertia matrix) nor multi-affine in (cos q_j, sin q_j, "
                  "theta): s_minus, s_plus are not certified")


def generalized_eigenvalues(model, Q: np.ndarray, TH: np.ndarray) -> np.ndarray:
    """Eigenvalues of M_bar(q)^-1 M(q, theta) (scipy ``eigh(M, M_bar)``) at the points
    (Q[:, k], TH[:, k]); shape (N, n), ascending per row."""
    from scipy.linalg import eigh

    n, N = model.n, Q.shape[1]
    f = model.M.map(N)
    M = np.array(f(Q, TH)).reshape(n, N, n).transpose(1, 0, 2)
    Mb = np.array(f(Q, np.repeat(model.theta_nominal[:, None], N, axis=1)))
    Mb = Mb.reshape(n, N, n).transpose(1, 0, 2)
    return np.array([eigh(M[k], Mb[k], eigvals_only=True) for k in range(N)])


def _sampled(model, ranges, rng, samples: int, max_vertices: int = 256):
    """The smallest and largest generalized eigenvalue at seeded angles, with theta at seeded
    box vertices (where the extremes lie when M is affine in theta) and uniform in the box."""
    box = model.theta_box
    Q = rng.uniform(ranges[:, :1], ranges[:, 1:], (model.n, samples))
    corner = rng.integers(0, 2, (model.n_theta, samples)).astype(bool)
    TH = np.where(corner, box[:, 1:2], box[:, 0:1])
    half = samples // 4
    TH[:, :half] = rng.uniform(box[:, :1], box[:, 1:], (model.n_theta, half))
    w = generalized_eigenvalues(model, Q, TH)
    k_lo, k_hi = np.unravel_index(np.argmin(w), w.shape)[0], np.unravel_index(
        np.argmax(w), w.shape)[0]
    return (float(w.min()), float(w.max()),
            {"s_minus": {"q": Q[:, k_lo].tolist(), "theta": TH[:, k_lo].tolist()},
             "s_plus": {"q": Q[:, k_hi].tolist(), "theta": TH[:, k_hi].tolist()}})


def _physical(model) -> tuple[float, float, str] | str:
    """(s_minus, s_plus, method) from the declared bodies, or the reason they do not apply."""
    bodies = model.physical_bodies
    box, nom = model.theta_box, model.theta_nominal
    others = [j for j in range(model.n_theta) if j not in bodies
              and ca.depends_on(model.M_expr, model.theta[j])]
    if others:
        return (f"M depends on {', '.join(model.theta_names[j] for j in others)}, which is "
                "not declared a body's parameter")
    lo, hi = [1.0], [1.0]
    for k in bodies:
        name = model.theta_names[k]
        if not nom[k] > 0:
            return f"the nominal {name} = {nom[k]:g} is not positive (no ratio to it)"
        if not box[k, 0] >= 0:
            return f"{name} may be negative (min {box[k, 0]:g}): not a physical body"
        lo.append(down(box[k, 0] / nom[k]))
        hi.append(up(box[k, 1] / nom[k]))
    names = ", ".join(model.theta_names[k] for k in bodies) or "none"
    return (min(lo), max(hi), "M = M_0 + sum_k theta_k M_k with M_0, M_k inertia matrices of "
            f"physical bodies ({names}): s = theta_k / theta_bar_k at the box ends, exact")


def _interval_ball(lo: np.ndarray, hi: np.ndarray):
    """The ball matrix [lo, hi] (midpoints and radii rounded outward)."""
    from flint import arb, arb_mat

    n = lo.shape[0]
    mid = 0.5 * lo + 0.5 * hi
    rad = np.maximum(hi - mid, mid - lo)
    return arb_mat(n, n, [arb(float(mid[i, j]), up(rad[i, j])) if rad[i, j] > 0
                          else arb(float(mid[i, j])) for i in range(n) for j in range(n)])


def _vertex(model, ranges) -> tuple[float, float, str] | str:
    """(s_minus, s_plus, method) by the vertex check, or the reason it does not apply."""
    form = multiaffine_inertia(model, ranges)
    if form is None:
        return NOT_STRUCTURED
    z, lo, hi, M, names = form
    M_bar = ca.substitute(M, model.theta, ca.DM(model.theta_nominal))
    n = model.n
    f = ca.Function("M_Mbar_z", [z], [ca.vec(M), ca.vec(M_bar)])
    enc = IntervalFunction(f)
    axes = [np.unique([a, b]) for a, b in zip(lo, hi)]
    V = np.array(list(itertools.product(*axes))).T  # (d, nv)
    (ml, mh), (bl, bh) = enc([V], [V])
    from scipy.linalg import eigh

    pairs = []
    for k in range(V.shape[1]):
        Mi = (ml[:, k].reshape(n, n, order="F"), mh[:, k].reshape(n, n, order="F"))
        Bi = (bl[:, k].reshape(n, n, order="F"), bh[:, k].reshape(n, n, order="F"))
        if not (np.all(np.isfinite(Mi)) and np.all(np.isfinite(Bi))):
            return "M is not finite at a vertex of the box"
        pairs.append((Mi, Bi))
    w = np.array([eigh((a[0] + a[1]) / 2, (b[0] + b[1]) / 2, eigvals_only=True)
                  for a, b in pairs])
    s_lo = float(w.min()) * (1 - BACKOFF)
    s_hi = float(w.max()) * (1 + BACKOFF)
    if not s_lo > 0:
        return f"M - s M_bar >= 0 fails for every s > 0 at a vertex (s_minus sampled {w.min():.4g})"

    def scaled(B, s):  # the interval s [B_lo, B_hi], s > 0, rounded outward
        return (B[0] * s - (np.abs(B[0] * s) * 2.0**-51 + 2.0**-1074),
                B[1] * s + (np.abs(B[1] * s) * 2.0**-51 + 2.0**-1074))

    with precision():
        for (Ml, Mh), B in pairs:
            lo_s, hi_s = scaled(B, s_lo)
            lo_p, hi_p = scaled(B, s_hi)
            # [M] - s_lo [M_bar] and s_hi [M_bar] - [M], differences in ball arithmetic
            if not (is_positive_definite(_interval_ball(Ml, Mh) - _interval_ball(lo_s, hi_s))
                    and is_positive_definite(_interval_ball(lo_p, hi_p)
                                             - _interval_ball(Ml, Mh))):
                return "the vertex candidates failed the positive-definiteness proof"
    return (s_lo, s_hi, f"vertex check over {V.shape[1]} vertices of ({', '.join(names)}) "
            "(M - s M_bar multi-affine): generalized eigenvalues at the vertices, backed off "
            f"by {BACKOFF:g} relative, each vertex matrix proved positive definite by LDL' in "
            "ball arithmetic")


def structural_bounds(model, joint_ranges=None, seed: int = 0, samples: int = 4000) -> dict:
    """Certified s_minus, s_plus with s_minus M_bar <= M <= s_plus M_bar (module docstring).

    Parameters
    ----------
    model : Manipulator
    joint_ranges : array_like, shape (n, 2), optional
        The ranges of the angles (a full turn per joint by default); the physical-body bounds
        hold for every angle.
    seed, samples
        Of the sampled extremes.

    Returns
    -------
    dict
        ``{"certified": bool, "s_minus", "s_plus" (None unless certified), "s_minus_sampled",
        "s_plus_sampled", "worst_case", "method", "reason"}``.
    """
    ranges = _joint_ranges(joint_ranges, model.n)
    rng = np.random.default_rng([seed, 19])
    s_lo_att, s_hi_att, worst = _sampled(model, ranges, rng, samples)
    out = {"certified": False, "s_minus": None, "s_plus": None,
           "s_minus_sampled": s_lo_att, "s_plus_sampled": s_hi_att, "worst_case": worst,
           "method": None, "reason": None}
    res = _physical(model) if model.physical_bodies is not None else None
    if not isinstance(res, tuple):
        why = res
        res = _vertex(model, ranges)
        if not isinstance(res, tuple) and why is not None:
            res = f"{why}; {res}"
    if not isinstance(res, tuple):
        out["reason"] = res
        return out
    s_lo, s_hi, method = res
    out["method"] = method
    # the sampled values are floating-point eigenvalues (errors of a few ulps, relative to the
    # scale 1): a certified value beyond them by more than that is a bug, never a bound
    tol = 1e-12
    if not (s_lo <= s_lo_att + tol and s_hi >= s_hi_att - tol):
        out["reason"] = (f"the certified [{s_lo:.6g}, {s_hi:.6g}] does not enclose the attained "
                         f"[{s_lo_att:.6g}, {s_hi_att:.6g}]")
        return out
    out.update(certified=True, s_minus=float(s_lo), s_plus=float(s_hi))
    return out
