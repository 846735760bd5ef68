"""Invariance of Omega_w from a bound of V_w' itself on its boundary (the boundary-rate test).

With V_w = e' P_e e + (w/2) ||eta~||^2, B = [0; -R], R = M^-1 M_bar, and along the loop (23)
mu eta~' = -Gamma R eta~ - mu d/dt eta*, d/dt eta* = g(t, e, theta) + H(t, e, theta) eta~ (g, H
independent of mu, :mod:`dob_design.quasi_steady_state`):

    V_w' = -||e||^2 + eta~' b - (w/mu) eta~' Gamma R eta~ - w eta~' H eta~,
    b = 2 B' P_e e - w g,

exactly (P_e A_e + A_e' P_e = -I).  For fixed (t, e, theta) this is a quadratic in eta~.  On the
boundary V_w = l_w, ||eta~|| = c(e) = sqrt(2 (l_w - e' P_e e) / w), and with
kappa3 <= lambda_min(sym(Gamma R)) and ||H|| >= lambda_max(-sym H)

    V_w' <= -||e||^2 + c ||b|| + c^2 (w ||H|| - (w / mu) kappa3) = w kappa3 c^2 (phi - 1/mu),
    phi(t, e, theta) = (-||e||^2 + c ||b||) / (w kappa3 c^2) + ||H|| / kappa3     (c > 0).

So V_w' < 0 at every boundary point with c > 0 once 1/mu > sup phi (at c = 0, V_w' = -||e||^2 < 0,
e != 0 there), and Omega_w is positively invariant for every mu < 1 / sup phi: a scalar
maximisation, no bisection on mu.

Per (t, e) box (the kappa2 domain of Omega_w, :class:`~dob_design.bounds.kappa2.Kappa2Problem`
with the level l_w and the weight w), with ||b|| + w c ||H|| <= 2 ||R|| ||(P_e e)_2|| + w (||g|| +
||H|| c) <= beta := 2 r p + w U, where

* U >= max (||g|| + K c) over the box and the parameter box: the kappa2 box bound itself (its
  rho is c on this level set);
* r >= ||R|| over the box and the parameter box: the local bound of
  :class:`~dob_design.bounds.kappa2_local_h.LocalH` with D = I (||I T^-1|| = ||R||), capped by
  the certified c_MM;
* p >= ||(P_e e)_2|| and a2 <= ||e||^2 from interval enclosures, c in [c_lo, c_hi] from the
  enclosure of e' P_e e,

phi <= -A s^2 + B s with s = 1/c in [1/c_hi, 1/c_lo], A = a2 / (w kappa3), B = beta / (w kappa3):
a concave quadratic in s, maximised in closed form.  The bound stays finite where c_lo = 0 (boxes
on the outer ellipsoid e' P_e e = l_w, where a2 > 0), so those boxes need not be thin.  Every
step is rounded outward (:mod:`dob_design.rigorous.rounding`).  The maximum of phi is found by
the best-first branch and bound of :mod:`dob_design.bounds.branch_and_bound` with a box budget.

The verify checker (:mod:`dob_design.verify`) does not re-check this bound.
"""

from __future__ import annotations

import time
import types
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..rigorous.affine import AffineFunction, box_form_inputs
from ..rigorous.interval import IntervalFunction
from ..rigorous.rounding import down, down_array as _dn, up, up_array as _up
from .arrays import batched, map_stack
from .branch_and_bound import maximize
from .kappa2 import initial_splits
from .kappa2_local_h import LocalH
from .kappa2_problem import Kappa2Problem, feasible_e

__all__ = ["BoundaryRate", "BoundaryRateResult", "boundary_rate_mu", "METHOD", "T_REFINE"]

#: time cells of the starting grid per time cell of the kappa2 grid, for a budget of at least
#: REFINE_BOXES boxes (a smaller budget starts from the kappa2 grid itself)
T_REFINE = 4
REFINE_BOXES = 500_000

METHOD = ("boundary rate: V_w' bounded on the boundary of Omega_w as a quadratic in eta~ "
          "(sphere bound with kappa3 and ||H||), phi = (-||e||^2 + c ||b||) / (w kappa3 c^2) + "
          "||H|| / kappa3 maximised by branch and bound over (t, e) (kappa2 box bound of "
          "||g|| + ||H|| c, local bound of ||M^-1 M_bar||, interval geometry), mu_inv = 1 / max "
          "phi; not re-checked by verify")


@dataclass
class BoundaryRateResult:
    """Outcome of :func:`boundary_rate_mu`: ``mu`` the proved invariance mu (None: no bound),
    ``phi_upper`` the certified bound of sup phi, ``phi_sampled`` the largest phi attained,
    ``boxes`` the box bounds spent, ``converged`` whether the gap was reached within the
    budget, ``time_s`` informative only."""

    mu: float | None
    phi_upper: float
    phi_sampled: float
    boxes: int
    converged: bool
    time_s: float
    reason: str | None = None
    worst: dict | None = None

    def to_json(self) -> dict:
        return {"mu": self.mu, "phi_upper": self.phi_upper, "phi_sampled": self.phi_sampled,
                "mu_sampled": None if not self.phi_sampled > 0 else 1.0 / self.phi_sampled,
                "boxes": self.boxes, "converged": self.converged, "time_s": self.time_s,
                "reason": self.reason, "worst": self.worst, "method": METHOD,
                "verified_by_verify": False}


class BoundaryRate:
    """phi of the module docstring over one period, the e-ellipsoid e' P_e e <= l_w and the
    parameter box: :meth:`upper` per (t, e) box, :meth:`point_values` at points.

    ``qss_w`` is the quasi-steady state with ``fast_weight = w``; ``kappa3`` and ``c_MM`` are
    certified bounds (kappa3 <= lambda_min(sym(Gamma M^-1 M_bar)), c_MM >= ||M^-1 M_bar||).
    """

    def __init__(self, qss_w, lyap, l_w: float, period: float, kappa3: float, c_MM: float,
                 use_c: bool = True, max_boxes: int | None = None):
        self.k2 = Kappa2Problem(qss_w, lyap, l_w, period, c_MM, use_c=use_c)
        self.w, self.l, self.kappa3, self.c_MM = float(qss_w.fast_weight), l_w, kappa3, c_MM
        n = self.n = self.k2.n
        self.P = lyap.P_e
        y = ca.vertcat(qss_w.t, qss_w.e)
        eye = ca.SX.eye(n)
        # ||R|| = ||I T^-1||: the local bound of ||H|| = ||D T^-1|| with D = I
        self.r_local = LocalH.build(qss_w, y, eye, c_MM) if use_c else None
        self.i_aa = None
        if self.r_local is not None:
            iaug = ca.Function("I_aug", [y], [ca.densify(ca.vertcat(
                ca.vec(eye), ca.vec(ca.jacobian(ca.vec(eye), qss_w.theta))))])
            self.i_aa = AffineFunction(iaug, use_c=True)
        ee = ca.SX.sym("e", 2 * n)
        self.geo = IntervalFunction(ca.Function("geo", [ee], [
            ca.sumsqr(ee), ca.sumsqr(ca.mtimes(ca.DM(self.P[n:, :]), ee))]))
        z = [qss_w.t, qss_w.e, qss_w.eta_tilde, qss_w.theta]
        self.pieces = batched(ca.Function("pieces", z, [qss_w.g, ca.densify(qss_w.H),
                                                         ca.densify(qss_w.B)]), {})
        self.lo, self.hi = self.k2.lo, self.k2.hi
        self.V = self.k2.V + self.k2.theta_nominal[:, None]      # the parameter vertices
        # the kappa2 starting grid, with T_REFINE times the time cells for a search of at
        # least REFINE_BOXES boxes (the box bound grows fastest along t; steering only); the
        # local ||H|| bound caches by it
        self.grid = initial_splits(self.k2)
        if max_boxes is None or max_boxes >= REFINE_BOXES:
            self.grid[0] *= T_REFINE
        self.k2.grid_cells = np.array(self.grid, dtype=float)
        self._shim = types.SimpleNamespace(grid_cells=self.k2.grid_cells, lo=self.lo,
                                           hi=self.hi, h_levels_up=1,
                                           contract=self.k2.contract, d_aa=self.i_aa)

    # -- points -------------------------------------------------------------------------------

    def point_values(self, t, e, theta) -> np.ndarray:
        """phi at points (t (N,), e (2n, N), theta (p, N)) with c > 0 (-inf where c = 0)."""
        n, w, k3 = self.n, self.w, self.kappa3
        N = t.size
        g, H, B = self.pieces(t.reshape(1, -1), e, np.zeros((n, N)), theta)
        H, B = map_stack(H, n, n), map_stack(B, n, n)
        Pe2 = (self.P @ e)[n:]
        b = 2 * np.einsum("Nji,jN->iN", B, Pe2) - w * g
        a2 = (e**2).sum(axis=0)
        c2 = 2 * (self.l - np.einsum("iN,ij,jN->N", e, self.P, e)) / w
        c = np.sqrt(np.maximum(c2, 0.0))
        hn = np.linalg.norm(H, ord=2, axis=(1, 2))
        with np.errstate(divide="ignore", invalid="ignore"):
            phi = (-a2 + c * np.linalg.norm(b, axis=0)) / (w * k3 * c2) + hn / k3
        return np.where(c2 > 0, phi, -np.inf)

    def best_vertex(self, t, e, k: int | None = None):
        """phi at parameter vertices of each point (t, e): the largest and its theta.  All
        vertices, or (``k``) the k of largest ||g|| at the point (g is affine in theta, cheap;
        a choice of points only: every value returned is attained)."""
        N, V = t.size, self.V
        nv = V.shape[1]
        if k is not None and k < nv:
            n, p = self.n, V.shape[0]
            (ga,) = self.k2.g_exact(np.concatenate([t[None], e]))
            gv = ga[:n, None, :] + np.einsum("ipN,pv->ivN", ga[n:].reshape(p, n, N)
                                             .transpose(1, 0, 2), self.k2.V)
            pick = np.argsort(-(gv**2).sum(axis=0), axis=0, kind="stable")[:k]   # (k, N)
        else:
            pick = np.tile(np.arange(nv)[:, None], (1, N))
        kk = pick.shape[0]
        th = V[:, pick.T.ravel()]
        vals = self.point_values(np.repeat(t, kk), np.repeat(e, kk, axis=1), th).reshape(N, kk)
        j = vals.argmax(axis=1)
        return vals[np.arange(N), j], V[:, pick[j, np.arange(N)]]

    def attained(self, L, H):
        """phi at the (feasible) centre of each box, at the parameter vertex of largest
        ||g||."""
        C = 0.5 * (L + H)
        e, _ = feasible_e(C[1:], self.P, self.l)
        vals, th = self.best_vertex(C[0], e, k=1)
        return vals, np.concatenate([C[:1], e, th])

    def samples(self, rng, count: int):
        """Seeded points (t, e) of the domain (the kappa2 samples' t and e)."""
        t, e, _, _ = self.k2.samples(rng, count)
        return t, e

    def sensitivity(self, centres: np.ndarray, frac: float = 0.01) -> np.ndarray:
        """Per dimension, the median growth of the box bound when a point box at ``centres``
        (d, k) is widened by ``frac`` of the domain in that dimension alone, per unit width:
        the scale that steers the split dimension (no effect on soundness)."""
        u0 = self.upper(centres, centres)
        width = self.hi - self.lo
        out = np.zeros(centres.shape[0])
        for j in range(centres.shape[0]):
            R = np.zeros_like(centres)
            R[j] = frac * width[j]
            du = self.upper(centres - R, centres + R) - u0
            ok = np.isfinite(du)
            out[j] = max(float(np.median(du[ok])) if ok.any() else 0.0, 0.0) / (2 * frac
                                                                               * width[j])
        return out + 1e-12 / width

    # -- boxes --------------------------------------------------------------------------------

    def r_bound(self, L, H, C, R) -> np.ndarray:
        """r >= ||M^-1 M_bar|| over each (t, e) box and the parameter box (at most c_MM)."""
        r = np.full(L.shape[1], float(self.c_MM))
        if self.r_local is not None and L.shape[1]:
            r = np.minimum(r, self.r_local.cached(self._shim, L, H, C, R, self.i_aa.raw(C, R)))
        return r

    def upper(self, L, H, scores: bool = False):
        """A sound upper bound of phi over each (t, e) box and the parameter box (-inf for a
        box outside e' P_e e <= l_w), every step rounded outward; ``scores``: also the kappa2
        bound's split scores (d, N), which steer the search only."""
        L, H, ok = self.k2.contract(np.asarray(L, float), np.asarray(H, float))
        N = L.shape[1]
        out = np.full(N, -np.inf)
        U, sc = self.k2.upper(L, H, scores=True)
        sc = np.zeros(L.shape) if sc is None else np.where(np.isfinite(sc), sc, 0.0)
        idx = np.flatnonzero(ok & (U > -np.inf))
        if not idx.size:
            return (out, sc) if scores else out
        L, H, U = L[:, idx], H[:, idx], U[idx]
        C, R = box_form_inputs(L, H)
        r = self.r_bound(L, H, C, R)
        (a2, _), (_, p2) = self.geo([L[1:]], [H[1:]])
        (qlo, qhi), = self.k2.quad_enc([L[1:]], [H[1:]])
        a2, p2, qlo, qhi = (np.asarray(x, float).ravel() for x in (a2, p2, qlo, qhi))
        w, l = self.w, self.l
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            c_hi = _up(np.sqrt(_up(_up(2 * _up(l - qlo)) / w)))
            c2_lo = np.maximum(_dn(_dn(2 * _dn(l - qhi)) / w), 0.0)
            c_lo = np.where(c2_lo > 0, _dn(np.sqrt(c2_lo)), 0.0)
            p = _up(np.sqrt(np.maximum(p2, 0.0)))
            beta = _up(_up(2 * _up(r * p)) + _up(w * np.maximum(U, 0.0)))
            # w kappa3 rounded down under B and up under A: A <= ||e||^2 / (w kappa3), B >= beta /
            # (w kappa3)
            den = down(w * self.kappa3) if self.kappa3 > 0 else 0.0
            A = _dn(np.maximum(a2, 0.0) / up(w * self.kappa3))
            Bc = _up(beta / den)
            s_lo = _dn(1.0 / c_hi)                       # s = 1/c lies in [s_lo, s_hi]
            s_hi = np.where(c_lo > 0, _up(1.0 / c_lo), np.inf)

            def value(s):                                # an upper bound of -A s^2 + B s
                return _up(_up(Bc * s) - _dn(A * _dn(s * s)))
            vertex = np.where(A > 0, _up(_up(Bc * Bc) / _dn(4 * A)), np.inf)
            s_star = Bc / np.where(A > 0, 2 * A, 1.0)
            # the vertex s* = B / (2 A) counts where it may lie in [s_lo, s_hi] (A = 0: the
            # bound B s is largest at s_hi)
            inside = (A > 0) & (s_star * (1 + 1e-12) >= s_lo) & (s_star * (1 - 1e-12) <= s_hi)
            ends = np.maximum(value(s_lo), np.where(np.isfinite(s_hi), value(s_hi),
                                                    np.where((A > 0) | (Bc <= 0), -np.inf,
                                                             np.inf)))
            ub = np.where(inside, np.maximum(vertex, ends), ends)
        ub = np.where(np.isnan(ub) | (den <= 0), np.inf, ub)
        out[idx] = ub
        return (out, sc) if scores else out


def boundary_rate_mu(br: BoundaryRate, rng, samples: int = 20_000, max_boxes: int = 200_000,
                     rtol: float = 0.02, batch: int = 1024) -> BoundaryRateResult:
    """The certified invariance mu of the boundary-rate test: 1 / (a certified upper bound of
    sup phi), from seeded samples (the incumbent) and the branch and bound over the kappa2
    starting grid, within ``max_boxes`` box bounds (a work budget, never seconds)."""
    start = time.perf_counter()
    if not br.kappa3 > 0:
        return BoundaryRateResult(None, np.inf, -np.inf, 0, False, 0.0, reason="kappa3 <= 0")
    t, e = br.samples(rng, samples)
    vals, th = br.best_vertex(t, e, k=4)
    k = int(np.argmax(vals))
    incumbent = (float(vals[k]), np.concatenate([t[k:k + 1], e[:, k], th[:, k]]))
    top = np.argsort(-vals, kind="stable")[:256]
    scale = br.sensitivity(np.concatenate([t[None, top], e[:, top]]))
    res = maximize(br.upper, br.attained, br.lo, br.hi, rtol=rtol, max_boxes=max_boxes,
                   batch=batch, initial_splits=br.grid, attain_fraction=0.25,
                   incumbent=incumbent, scale=scale)
    phi_up = float(max(res.upper, res.best))
    best = float(res.best)
    n = br.n
    pt = res.best_point
    worst = None if pt is None else {"t": float(pt[0]), "e": pt[1:1 + 2 * n].tolist(),
                                     "theta": pt[1 + 2 * n:].tolist()}
    if not np.isfinite(phi_up):
        return BoundaryRateResult(None, phi_up, best, res.boxes, res.converged,
                                  time.perf_counter() - start, reason="the bound of phi is not "
                                  "finite within the box budget", worst=worst)
    # phi_up <= 0: every mu is proved; 1 / 2^-40 stands for it (any positive mu is sound)
    mu = down(1.0 / up(max(phi_up, 2.0**-40)))
    return BoundaryRateResult(mu, phi_up, best, res.boxes, res.converged,
                              time.perf_counter() - start, worst=worst)
