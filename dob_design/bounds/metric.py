"""The nominal inertia matrix M_bar(q) as a metric: lambda_min, lambda_max and its rate beta.

The inertia-metric certificate (docs/energy.md) measures the observer error in
||x||_{M_bar(q)} = sqrt(x' M_bar(q) x). It needs, over a set of joint angles Q (the joint ranges,
or the angles the closed loop can reach):

* a positive lower bound of lambda_min(M_bar(q)) and an upper bound of lambda_max(M_bar(q))
  (:func:`metric_eigen_bounds`). Branch and bound over the joints M_bar depends on, read off the
  expression (``ca.depends_on``); a joint on which it depends only syntactically (its derivative
  vanishes at every seeded point, e.g. the UR5's last joint with an axially symmetric payload) is
  kept in the domain over its whole range but never split, so the bound stays sound whatever
  the derivative is. Per box with centre c: K = chol(M_bar(c))^-1 (floating point; any matrix
  would do) and the centred form of E(q) = K M_bar(q) K' - I, one expression with K substituted
  as a constant input, so the correlations through q are kept. With y = K^-T x,
  x' M_bar x = y' (I + E) y and ||x|| / ||K||_2 <= ||y|| <= ||K^-1||_2 ||x||, so

      lambda_min(M_bar(q)) >= lambda_min(I + [E]) / ||K||_2^2      (when lambda_min(I + [E]) > 0)
      lambda_max(M_bar(q)) <= lambda_max(I + [E]) ||K^-1||_2^2

  for every q in the box, lambda(I + [E]) by Rohn's vertex theorem for the symmetric interval
  matrix. The entrywise enclosure of M_bar itself would need boxes of the size
  lambda_min / ||dM_bar/dq||; E nearly vanishes at c, so boxes of a few tenths of a radian do.
  Where the affine evaluators compile (the default), E comes from the second-order form of
  M_bar over the box (:meth:`NominalMetric.enclose_affine`): its linear part at the vertices,
  its quadratic part bounded in the preconditioned frame, a third-order remainder.
* beta >= sup_x |x' M_bar' x| / x' M_bar x = ||M_bar^-1/2 M_bar' M_bar^-1/2||_2 (the rate of
  the metric: (w/2) |eta~' M_bar' eta~| <= (w/2) beta ||eta~||_{M_bar}^2), M_bar' = sum_i
  dM_bar/dq_i dq_i, over Q and the joint rates |dq_i| <= v_i (:func:`beta_bound`). Per box,
  with the same K: x = K' z turns the ratio into |z' K M_bar' K' z| / z' K M_bar K' z <=
  ||K M_bar' K'||_2 / lambda_min(K M_bar K'), the numerator from the affine forms of
  dM_bar/dq_i at the vertices of the rate box (:meth:`NominalMetric.beta_upper`), the
  denominator the lambda_min enclosure above; branch and bound over q. (Measured on the UR5
  example at w = 1/64: 3.99 certified against 2.00 sampled on 71,322 boxes at a gap of 1,
  with the second-order form; 17.6 at a gap of 10 on 16,122 boxes with M_bar's own affine
  form; the global max ||M_bar'|| / min lambda_min(M_bar) was 64,262.)

Eigenvalues, singular values and spectral norms of the enclosures are proved in
midpoint-radius arithmetic (:mod:`dob_design.rigorous.midrad`: a shift beyond the float
eigenvalue and the enclosed residual of a Cholesky factor, a congruence with the float
singular vectors and Gershgorin's test, Weyl's theorem for the radius).
"""

from __future__ import annotations

import itertools
import math
import time

import casadi as ca
import numpy as np

from .arrays import batched, unvec
from .parts import PartsJob, Tasks, objective, run_parts
from .constants import Bound, initial_splits
from .affine import box_form_inputs
from ..rigorous.rounding import down_array as _dn, up_array as _up
from ..rigorous import midrad
from .interval import IntervalFunction
from .interval import eig_lower as _eig_lower

__all__ = ["metric_joints", "NominalMetric", "metric_eigen_bounds", "beta_bound",
           "nominal_inertia"]

#: a joint whose derivative of M_bar stays below this, relative to ||M_bar||, at every seeded
#: point is covered unsplit (a branching choice only: the enclosure covers its whole range)
FLAT = 1e-12


def nominal_inertia(model) -> ca.SX:
    """M_bar(q) = M(q, theta_nominal) (dense)."""
    return ca.substitute(ca.densify(model.M_expr), model.theta, ca.DM(model.theta_nominal))


def metric_joints(model, samples: int = 64, seed: int = 0) -> dict:
    """The joints M_bar depends on: ``{"depends": [...], "split": [...], "flat": [...]}``
    (0-based indices). ``depends``: those the expression reads (``ca.depends_on``), which the
    branch and bound covers and splits; ``flat``: among them, those whose derivative
    dM_bar/dq_i is below ``FLAT`` ||M_bar|| at every seeded point (M_bar is constant in them
    up to rounding, but the expression does not show it, so they are split all the same);
    ``split``: the others."""
    Mb = nominal_inertia(model)
    dep = [i for i in range(model.n) if ca.depends_on(Mb, model.q[i])]
    rng = np.random.default_rng([seed, 7])
    Q = rng.uniform(-math.pi, math.pi, (model.n, samples))
    flat = []
    if dep:
        J = ca.jacobian(ca.vec(Mb), ca.vertcat(*[model.q[i] for i in dep]))
        f = ca.Function("dMbar", [model.q], [J, ca.vec(Mb)]).map(samples)
        Jv, Mv = (np.array(v) for v in f(Q))
        Jv = Jv.reshape(Jv.shape[0], samples, len(dep))
        scale = np.abs(Mv).max()
        flat = [i for k, i in enumerate(dep) if np.abs(Jv[:, :, k]).max() <= FLAT * scale]
    return {"depends": dep, "split": [i for i in dep if i not in flat], "flat": flat}



def _preconditioner_norms(K: np.ndarray) -> tuple:
    """Upper bounds of ||K||^2 and ||K^-1||^2 per preconditioner K (N, n, n), proved in
    midpoint-radius arithmetic (inf where K is not proved invertible)."""
    smax = midrad.spectral_norm_upper_batch(midrad.exact(K))
    smin = midrad.sigma_min_lower_batch(midrad.exact(K))
    k2 = _up(smax * smax)
    with np.errstate(all="ignore"):
        s2 = _dn(smin * smin)
        kinv2 = np.where(s2 > 0, _up(1.0 / np.where(s2 > 0, s2, 1.0)), np.inf)
    return k2, kinv2


def _sym(A: np.ndarray) -> np.ndarray:
    """(A + A') / 2 per stack: an enclosure of a symmetric matrix entry by entry stays one."""
    return (A + A.transpose(0, 2, 1)) / 2


def _rate_signs(d: int):
    """Vertices of [-1, 1]^d up to a common sign (the norms below are even in dq)."""
    for rest in itertools.product((-1.0, 1.0), repeat=max(0, d - 1)):
        yield (1.0,) + rest


def _combination_norm_upper(coeffs, mats) -> np.ndarray:
    """||sum_i c_i A_i||_2 of symmetric float matrices A_i (N, n, n) rounded up: the float sum
    with its rounding (at most gamma_(2k) sum |c_i| |A_i| for k terms) as a radius, the
    spectral norm max(-lambda_min, lambda_max) of that interval matrix proved by
    :func:`~dob_design.rigorous.midrad.eig_bounds_batch`."""
    S = sum(c * A for c, A in zip(coeffs, mats))
    mag = sum(abs(c) * np.abs(A) for c, A in zip(coeffs, mats))
    rad = _up(mag * (2 * len(mats) + 2) * 2.0**-52)
    lo, hi = midrad.eig_bounds_batch((S, rad))
    return np.maximum(-lo, hi)


class NominalMetric:
    """Preconditioned enclosures of M_bar(q) over boxes of the joints it depends on (module
    docstring). ``lo``, ``hi``: the domain of those joints; ``split``: which may be split."""

    def __init__(self, model, domain, joints: dict | None = None, transform=None):
        self.model, self.n = model, model.n
        # G(q) = A' M_bar(q) A for a constant float matrix A (``transform``): the metric in
        # the coordinates eta~ = A y (dob_design.bounds.metric_kappa2); None: M_bar itself
        self.A = None if transform is None else np.array(transform, dtype=float)
        self.joints = metric_joints(model) if joints is None else joints
        dep = self.joints["depends"]
        domain = np.asarray(domain, dtype=float)
        self.labels = [("q", i) for i in dep]
        self.lo, self.hi = domain[dep, 0].copy(), domain[dep, 1].copy()
        # every joint M_bar reads is split: a joint whose derivative vanishes only by
        # cancellation (the UR5's q6) still widens the enclosure over a wide range
        self.split = np.ones(len(dep), bool)
        n = self.n
        x = ca.vertcat(*[model.q[i] for i in dep]) if dep else ca.SX.sym("unused", 1)
        Mb = nominal_inertia(model)
        if self.A is not None:
            Mb = ca.mtimes(ca.mtimes(ca.DM(self.A).T, Mb), ca.DM(self.A))
        self._Mb = batched(ca.Function("Mbar", [x], [ca.vec(Mb)]), {})
        K = ca.SX.sym("K", n, n)
        E = ca.vec(ca.mtimes(ca.mtimes(K, Mb), K.T) - ca.DM.eye(n))
        J = ca.densify(ca.jacobian(E, x))
        self._EJ = IntervalFunction(ca.Function("E_J", [x, ca.vec(K)], [E, ca.vec(J)]))
        self.d = len(dep)

    def _affine(self):
        """The affine-arithmetic evaluator of vec(M_bar) (generated C), or None."""
        if not hasattr(self, "_aa"):
            from ..errors import InputError
            from .affine import AffineFunction

            self._aa = None
            if self.d:
                x = ca.vertcat(*[self.model.q[i] for i in self.joints["depends"]])
                try:
                    aa = AffineFunction(ca.Function("Mbar_aa", [x], [ca.vec(
                        nominal_inertia(self.model))]))
                    self._aa = aa if aa.compiled else None
                except InputError:
                    self._aa = None
        return self._aa

    def enclose_affine(self, L: np.ndarray, H: np.ndarray, with_K: bool = False,
                       rate_forms=None):
        """As :meth:`enclose` (and the preconditioners K (N, n, n) with ``with_K``), from the
        second-order form of M_bar over each box
        (:func:`~dob_design.rigorous.affine.segment_forms`: M_bar at the centre and the affine
        form of dM_bar/dq over the box, ``rate_forms`` when the caller has them, integrated
        along the segment from the centre):

            M_bar(c + R eps) = M_bar(c) + sum_i eps_i M_i + sum_ik eps_i eps_k M_ik + D,

        |D| <= rem entrywise, of third order in the width. So K M_bar K' - I = E0 + sum_i eps_i
        A_i + Q + K D K' with A_i = K M_i K' and Q the quadratic part. lambda_min(I + E0 +
        sum_i eps_i A_i) is concave in eps, so its minimum over the eps box is at a vertex (all
        2^d evaluated; lambda_max convex, its maximum likewise); ||Q|| <= sum_i ||B_ii|| +
        sum_{i<k} ||B_ik + B_ki||, B_ik = K M_ik K', bounded in the preconditioned frame, so
        the signs of the second-order terms are kept; ||K D K'||_2 <= || |K| |D| |K|' ||_2.
        (M_bar's own affine form puts every second-order term into its entrywise remainder,
        which |K| amplifies by up to ||K||^2 = 1 / lambda_min(M_bar), about 400 on the UR5: on
        a UR5 box 0.1 rad wide it proved lambda_min(K M_bar K') >= 0.39 where 0.85 is
        attained, this form 0.71.) The float products are covered by gamma_(2n+2) |K| |X| |K|'
        added to the remainder; with a ``transform`` A every part is first taken congruent by
        A, likewise."""
        from ..rigorous.affine import segment_forms
        from .affine import box_form_inputs

        n, N, d = self.n, L.shape[1], self.d
        u = 2.0**-53
        C, R = box_form_inputs(L, H)
        f0, fl, fq, fr = segment_forms(self._affine(), self._rate_affine(), C, R,
                                       rate_forms)
        P, rem = unvec(f0, n), unvec(fr, n)             # rem: |D| and the roundings
        lin = [unvec(fl[:, i, :], n) for i in range(d)]
        quad = {(i, k): unvec(fq[:, i, k, :], n) for i in range(d) for k in range(d)}
        if self.A is not None:
            # the parts of A' M_bar A: each congruent by A, the float products covered by
            # gamma_(2n+2) |A|' |X| |A| added to the remainder
            A, Aa = self.A, np.abs(self.A)
            ga = (2 * n + 2) * u * 1.01
            mag = np.abs(P) + sum(np.abs(X) for X in lin) + sum(np.abs(X) for X in quad.values())
            rem = Aa.T @ (rem + ga * mag) @ Aa
            rem = _up(rem * (1 + 2.0**-50 * (2 * n + d * d + d + 4)) + 1e-300)
            P = A.T @ P @ A
            lin = [A.T @ X @ A for X in lin]
            quad = {key: A.T @ X @ A for key, X in quad.items()}
        try:
            K = np.linalg.inv(np.linalg.cholesky((P + P.transpose(0, 2, 1)) / 2))
        except np.linalg.LinAlgError:
            K = np.full((N, n, n), np.nan)
        finite = [np.isfinite(X).all(axis=(1, 2)) for X in [K, rem] + lin + list(quad.values())]
        ok = np.logical_and.reduce(finite)
        K = np.where(ok[:, None, None], K, np.eye(n))
        Ka = np.abs(K)
        KT, KaT = K.transpose(0, 2, 1), Ka.transpose(0, 2, 1)
        g = (2 * n + 2) * u * 1.01

        def congr(X):
            X = np.where(ok[:, None, None], X, 0.0)
            return K @ X @ KT, g * (Ka @ np.abs(X) @ KaT)

        E0, err = congr(P)
        E0 = E0 - np.eye(n)[None]
        err = err + Ka @ np.where(ok[:, None, None], rem, 0.0) @ KaT
        Ai = []
        for X in lin:
            Aj, ej = congr(X)
            Ai.append(_sym(Aj))
            err = err + ej
        qnorm = np.zeros(N)
        for i in range(d):
            for k in range(i, d):
                pair = [quad[i, k]] if k == i else [quad[i, k], quad[k, i]]
                parts = []
                for X in pair:
                    B, eb = congr(X)
                    parts.append(_sym(B))
                    err = err + eb + 2 * u * np.abs(parts[-1])   # and the symmetrisation
                qnorm = _up(qnorm + _combination_norm_upper([1.0] * len(parts), parts))
        # err (the remainders and the float congruences, |Delta| <= err entrywise for the
        # symmetric difference Delta): float sums of nonnegative terms, at most
        # 2n + d^2 + d + 8 roundings deep; by Weyl the eigenvalues move by at most
        # ||Delta||_2 + ||Q||_2 <= lambda_max((err + err') / 2) + qnorm, proved once for all
        # vertices
        err = _up(err * (1 + (2 * n + d * d + d + 10) * 2.0**-52))
        enorm = _up(midrad.lambda_max_upper_batch(midrad.exact(err)) + qnorm)
        I0 = np.eye(n)[None] + _sym(E0)
        # the matrices at the vertices of the eps box, each I0 + sum_j s_j A_j formed in
        # floating point: that rounding, the subtraction of I and the symmetrisations (each at
        # most u |.|) are covered by (2d + 8) u (1 + |I0| + sum |A_j|)
        mag = 1.0 + np.abs(I0) + sum(np.abs(Aj) for Aj in Ai)
        rad = _up(mag * (d + 4) * 2.0**-52)
        lmin = np.full(N, np.inf)
        lmax = np.full(N, -np.inf)
        for signs in itertools.product((-1.0, 1.0), repeat=d):
            S = I0.copy()
            for sj, Aj in zip(signs, Ai):
                S += sj * Aj
            lo, hi = midrad.eig_bounds_batch((S, rad))
            lmin = np.minimum(lmin, lo)
            lmax = np.maximum(lmax, hi)
        with np.errstate(invalid="ignore"):
            lmin, lmax = _dn(lmin - enorm), _up(lmax + enorm)
        lmin = np.where(ok & ~np.isnan(lmin), lmin, -np.inf)
        lmax = np.where(ok & ~np.isnan(lmax), lmax, np.inf)
        return (lmin, lmax) + _preconditioner_norms(K) + ((K,) if with_K else ())

    def values(self, X: np.ndarray) -> np.ndarray:
        """M_bar at points X (d, N) -> (N, n, n)."""
        return unvec(self._Mb(X)[0], self.n)

    def point(self, x) -> dict:
        q = np.zeros(self.n)
        for (_, i), v in zip(self.labels, x):
            q[i] = v
        return {"q": q.tolist()}

    def enclose(self, L: np.ndarray, H: np.ndarray):
        """Per box: (bound of lambda_min(I + E) from below, of lambda_max(I + E) from above,
        ||K||_2^2 rounded up, ||K^-1||_2^2 rounded up), each (N,)."""
        n, N = self.n, L.shape[1]
        c = np.clip(0.5 * L + 0.5 * H, L, H)
        with np.errstate(all="ignore"):
            r = _up(np.maximum(c - L, H - c))
        Mc = self.values(c)
        try:
            K = np.linalg.inv(np.linalg.cholesky(Mc))
        except np.linalg.LinAlgError:
            K = np.stack([np.linalg.inv(np.linalg.cholesky(A)) if np.all(
                np.linalg.eigvalsh(A) > 0) else np.full((n, n), np.nan) for A in Mc])
        ok = np.isfinite(K).all(axis=(1, 2))
        K = np.where(ok[:, None, None], K, np.eye(n))
        Kv = K.transpose(0, 2, 1).reshape(N, n * n).T  # column-major vec per box
        (el, eh), _ = self._EJ([c, Kv], [c, Kv])
        (pl, ph), (jl, jh) = self._EJ([L, Kv], [H, Kv])
        m = n * n
        jm = np.maximum(np.abs(jl), np.abs(jh)).reshape(self.d, m, N)  # (d, m, N): col-major
        with np.errstate(all="ignore"):
            prod = jm * r[:, None, :]
            prod[prod != prod] = np.inf
            rad = _up(prod.sum(axis=0) * (1 + (self.d + 2) * 2.0**-51) + 1e-300)
            lo = np.maximum(_dn(el - rad), pl)
            hi = np.minimum(_up(eh + rad), ph)
        lo3, hi3 = unvec(lo, n), unvec(hi, n)
        mid, rd = (lo3 + hi3) / 2, (hi3 - lo3) / 2
        with np.errstate(all="ignore"):
            rd = _up(np.maximum(hi3 - mid, mid - lo3))
        fin = ok & np.isfinite(mid).all(axis=(1, 2)) & np.isfinite(rd).all(axis=(1, 2))
        eye = np.eye(n)[None]
        lmin = np.full(N, -np.inf)
        lmax = np.full(N, np.inf)
        if fin.any():
            M = eye + mid[fin]  # rounded: u |M| joins the radius
            rM = _up(rd[fin] + _up(np.abs(M) * 2.0**-53))
            lmin[fin] = _eig_lower(M, rM)
            lmax[fin] = -_eig_lower(-M, rM)
        return (lmin, lmax) + _preconditioner_norms(K)

    def _enclosures(self, L, H) -> list:
        """The affine enclosure where its evaluator compiles (measured on the UR5 example: about
        five times cheaper and far tighter than the centred form), else the centred form."""
        if self._affine() is not None:
            return [self.enclose_affine(L, H)]
        return [self.enclose(L, H)]

    def lambda_min_lower(self, L, H):
        return np.max([self._lmin_from(*r) for r in self._enclosures(L, H)], axis=0)

    @staticmethod
    def _lmin_from(lmin, lmax, k2, kinv2):
        with np.errstate(all="ignore"):
            out = np.where(lmin > 0, _dn(lmin / k2), _dn(lmin * kinv2))
        return np.where(np.isnan(out), -np.inf, out)

    def lambda_max_upper(self, L, H):
        return np.min([self._lmax_from(*r) for r in self._enclosures(L, H)], axis=0)

    @staticmethod
    def _lmax_from(lmin, lmax, k2, kinv2):
        with np.errstate(all="ignore"):
            out = _up(lmax * kinv2)
        return np.where(np.isnan(out), np.inf, out)

    # -- the rate of the metric (beta) ---------------------------------------------------

    def _rate_expr(self) -> ca.SX:
        """vec of [dM_bar/dq_i for the joints M_bar reads], one column-major block each."""
        Mb = nominal_inertia(self.model)
        return ca.densify(ca.vertcat(*[ca.vec(ca.jacobian(ca.vec(Mb), self.model.q[i]))
                                       for i in self.joints["depends"]]))

    def _rate_affine(self):
        """The affine evaluator of vec(dM_bar/dq) (generated C, numpy where it does not
        compile; the common subexpressions merged by CasADi's ``cse``)."""
        if not hasattr(self, "_raa"):
            from .affine import AffineFunction

            x = ca.vertcat(*[self.model.q[i] for i in self.joints["depends"]])
            self._raa = AffineFunction(ca.Function("dMbar_aa", [x], [ca.cse(self._rate_expr())]))
            x2 = ca.vertcat(*[self.model.q[i] for i in self.joints["depends"]])
            self._rnum = batched(ca.Function("dMbar", [x2], [self._rate_expr(), ca.vec(
                nominal_inertia(self.model))]), {})
        return self._raa

    def _blocks(self, flat: np.ndarray) -> list:
        """(n*n*d, N) -> d symmetrised stacks (N, n, n)."""
        m = self.n * self.n
        return [_sym(unvec(flat[i * m:(i + 1) * m], self.n)) for i in range(self.d)]

    def beta_at(self, X: np.ndarray, v: np.ndarray) -> np.ndarray:
        """max |lambda(M_bar', M_bar)| at the points X (d, N), over the vertices of the rate
        box |dq_i| <= v_i (the norm is convex in dq), in floating point (values attained)."""
        self._rate_affine()
        Dv, Mv = self._rnum(X)
        Mb = _sym(unvec(Mv, self.n))
        K = np.linalg.inv(np.linalg.cholesky(Mb))
        A = [K @ D @ K.transpose(0, 2, 1) for D in self._blocks(Dv)]
        best = np.zeros(X.shape[1])
        for s in _rate_signs(self.d):
            S = sum(si * vi * Ai for si, vi, Ai in zip(s, v, A))
            best = np.maximum(best, np.abs(np.linalg.eigvalsh(_sym(S))).max(axis=1))
        return best

    def beta_upper(self, L: np.ndarray, H: np.ndarray, v: np.ndarray,
                   lambda_min: float) -> np.ndarray:
        """Per box of q (d, N) an upper bound of max |x' M_bar' x| / x' M_bar x over the box
        and |dq_i| <= v_i. With K the preconditioner of :meth:`enclose_affine` and x = K' z,
        the ratio is |z' K M_bar' K' z| / z' K M_bar K' z <= ||K M_bar' K'|| / lambda_min(K
        M_bar K'), the denominator from :meth:`enclose_affine` (or lambda_min / ||K^-1||^2).
        The affine form dM_bar/dq_i = D_i0 + sum_j eps_j D_ij + Delta_i, |Delta_i| <= De_i,
        gives K M_bar' K' = sum_i dq_i (A_i0 + sum_j eps_j A_ij + K Delta_i K'), A = K D K', so
        ||K M_bar' K'|| <= max over rate vertices of (||sum_i dq_i A_i0|| + sum_j ||sum_i dq_i
        A_ij||) + ||sum_i v_i |K| De_i |K|'|| (a convex function of dq is largest at a vertex;
        the spectral norm is monotone on nonnegative matrices), the float congruences covered
        by gamma_(2n+2) |K| |X| |K|' in the last term."""
        n, N = self.n, L.shape[1]
        C, R = box_form_inputs(L, H)
        forms = self._rate_affine().forms(C, R)
        c, lin, e = forms
        lmin, _, _, kinv2, K = self.enclose_affine(L, H, with_K=True, rate_forms=forms)
        with np.errstate(all="ignore"):
            lam = np.maximum(lmin, _dn(lambda_min / kinv2))
        Ka = np.abs(K)
        g = (2 * n + 2) * 2.0**-53 * 1.01
        KT, KaT = K.transpose(0, 2, 1), Ka.transpose(0, 2, 1)
        A0 = [K @ X @ KT for X in self._blocks(c)]
        Aj = [[K @ X @ KT for X in self._blocks(lin[:, j, :])] for j in range(self.d)]
        rem = np.zeros((N, n, n))
        for i, (X0, Xe) in enumerate(zip(self._blocks(c), self._blocks(e))):
            Xa = np.abs(X0) * g + Xe + g * sum(np.abs(self._blocks(lin[:, j, :])[i])
                                              for j in range(self.d))
            rem += v[i] * (Ka @ Xa @ KaT)
        with np.errstate(all="ignore"):
            # rem: float sums of nonnegative terms, at most 3n + d + 6 roundings deep
            rem = _up(rem * (1 + (3 * n + self.d + 8) * 2.0**-52))
            top = midrad.lambda_max_upper_batch(midrad.exact(rem))
            best = np.zeros(N)
            for s in _rate_signs(self.d):
                c = [si * vi for si, vi in zip(s, v)]
                tot = _combination_norm_upper(c, A0)
                for row in Aj:
                    tot = _up(tot + _combination_norm_upper(c, row))
                best = np.maximum(best, tot)
            num = _up((best + top) * (1 + (self.d + 2) * 2.0**-50))
            out = np.where(lam > 0, _up(num / np.where(lam > 0, lam, 1.0)), np.inf)
        return np.where(np.isfinite(out), out, np.inf)

    def samples(self, rng, count: int) -> np.ndarray:
        return rng.uniform(self.lo[:, None], self.hi[:, None], (self.d, count))


def _extreme_objective(mf: NominalMetric, kind: str):
    """(upper, attained) of the branch and bound of min lambda_min ("min", maximised negated)
    or max lambda_max ("max") of the metric ``mf`` over boxes of its joints."""
    sign = 1.0 if kind == "max" else -1.0
    pick = (lambda w: w[:, -1]) if kind == "max" else (lambda w: w[:, 0])

    def upper(L, H):
        return (mf.lambda_max_upper(L, H) if kind == "max" else -mf.lambda_min_lower(L, H))

    def attained(L, H):
        c = 0.5 * (L + H)
        return sign * pick(np.linalg.eigvalsh(mf.values(c))), c
    return upper, attained


def _metric_task(task):
    """(upper, attained) of a task of :func:`metric_eigen_bounds` or :func:`beta_bound`
    (:func:`~dob_design.bounds.parts.part_task`), rebuilt from the problem on a cluster."""
    def rebuild(t):
        from ..engine import problem_from_bytes

        mf = NominalMetric(problem_from_bytes(t["problem"]).model, t["domain"], t["joints"],
                           t["transform"])
        if (mf._affine() is not None) != t["affine"]:
            from ..errors import SolverError

            raise SolverError("the metric's affine evaluator compiled in one process and not "
                              "in the other: their enclosures would differ")
        if t["kind"] == "beta":
            return _beta_objective(mf, t["rates"], t["lambda_min"])
        return _extreme_objective(mf, t["kind"])
    def key(t):
        return ("metric", t["kind"], repr(t["joints"]), t["domain"].tobytes(),
                None if t["transform"] is None else t["transform"].tobytes(),
                None if t.get("rates") is None else t["rates"].tobytes(), t.get("lambda_min"))
    return objective(task, key, rebuild)


def _metric_job(tasks: Tasks | None, mf: NominalMetric, kind: str, upper, attained, name,
                grid, rtol, max_boxes, incumbent, domain, **data) -> PartsJob:
    """The branch and bound of one metric constant as a job of fixed sub-domains
    (:mod:`dob_design.bounds.parts`)."""
    tasks = Tasks() if tasks is None else tasks
    common = {**tasks.carry(_metric_task, upper, attained, kind=kind, joints=mf.joints,
                            domain=np.asarray(domain, dtype=float), transform=mf.A,
                            affine=mf._affine() is not None, **data),
              "rtol": rtol, "batch": 1024, "scale": None, "attain_fraction": 1.0,
              "incumbent": incumbent, "split": mf.split, "record": False}
    return PartsJob(common, mf.lo, mf.hi, [int(g) for g in grid], tasks.count(max_boxes),
                    max_boxes, label=name, axes=None, group="metric branch and bound")


def _extreme_prepare(name, mf: NominalMetric, kind, rng, samples, rtol, max_boxes,
                     cell: float | None, domain, tasks: Tasks | None):
    """min lambda_min (kind "min") or max lambda_max (kind "max") of M_bar over the domain:
    the Bound itself (a constant M_bar), or (its job, what :func:`_extreme_finish` needs)."""
    start = time.perf_counter()
    sign = 1.0 if kind == "max" else -1.0
    pick = (lambda w: w[:, -1]) if kind == "max" else (lambda w: w[:, 0])
    if mf.d == 0:  # a constant M_bar
        w = pick(np.linalg.eigvalsh(mf.values(np.zeros((1, 1)))))[0]
        b = (mf.lambda_max_upper if kind == "max" else mf.lambda_min_lower)(
            np.zeros((1, 1)), np.zeros((1, 1)))[0]
        return Bound(name, kind, float(w), float(b), "M_bar constant", {"q": []},
                     details={"boxes": 1, "converged": True, "joints": mf.joints})
    Xs = mf.samples(rng, samples)
    vals = pick(np.linalg.eigvalsh(mf.values(Xs)))
    k = int(np.argmax(sign * vals))
    upper, attained = _extreme_objective(mf, kind)
    grid = initial_splits(mf.labels, 4096, mf.lo, mf.hi)
    if cell is not None:  # start from cells of this width (rad) at least
        grid = np.maximum(grid, np.ceil((mf.hi - mf.lo) / cell - 1e-9)).astype(int)
    job = _metric_job(tasks, mf, kind, upper, attained, name, grid, rtol, max_boxes,
                      (sign * vals[k], Xs[:, k]), domain)
    return job, (name, mf, kind, float(vals[k]), Xs[:, k], start)


def _extreme_finish(res, info, name, mf, kind, sampled_value, sampled_point, start) -> Bound:
    sign = 1.0 if kind == "max" else -1.0
    if res.best > sign * sampled_value:
        sampled, pt = sign * res.best, res.best_point
    else:
        sampled, pt = sampled_value, sampled_point
    certified = sign * res.upper
    certified = max(certified, sampled) if kind == "max" else min(certified, sampled)
    dep = [f"q{i + 1}" for i in mf.joints["depends"]]
    flat = [f"q{i + 1}" for i in mf.joints["flat"]]
    method = (f"branch and bound over {', '.join(dep)}"
              + (f" ({', '.join(flat)}: dM_bar/dq vanishes at every seeded point, but only "
                 "by cancellation in the expression)" if flat else "")
              + ("; per box the second-order form of M_bar (the affine form of dM_bar/dq "
                 "integrated from the centre), K M_bar K' - I at the vertices of its linear "
                 "part (concavity) minus the norms of its quadratic part and remainder"
                 if mf._affine() is not None
                 else "; per box Rohn's theorem on the centred form of K M_bar(q) K' - I")
              + ", K = chol(M_bar(centre))^-1")
    return Bound(name, kind, float(sampled), float(certified), method, mf.point(pt),
                 time_s=time.perf_counter() - start,
                 details={"boxes": res.boxes, "max_boxes": res.max_boxes,
                          "converged": res.converged, "note": res.note(),
                          "joints": {k: [i + 1 for i in v] for k, v in mf.joints.items()},
                          "domain": [[float(a), float(b)] for a, b in zip(mf.lo, mf.hi)],
                          "sub_domains": info})


def metric_eigen_bounds(model, domain, rng, samples: int = 4000, rtol: float = 0.05,
                        max_boxes: int = 200_000, joints: dict | None = None,
                        maximum: bool = True, transform=None, cell: float | None = 0.1,
                        tasks: Tasks | None = None):
    """(Bound of min lambda_min(M_bar), Bound of max lambda_max(M_bar) or None without
    ``maximum``) over the joint angles ``domain`` ((n, 2) [lo, hi] per joint), by the branch
    and bound of the module docstring; with ``transform`` A, of A' M_bar A. The search starts
    from cells at most ``cell`` rad wide (None: a grid of 4096 cells a full turn): the
    preconditioned enclosure is useful only on boxes about that wide (UR5 example, Omega_E at
    w = 1/64: 56,895 boxes and 17 s from 0.1 rad cells, 231,254 boxes and 54 s from the coarse
    grid, 321,100 boxes from 0.07 rad cells). Both searches run as one list of engine tasks in
    fixed sub-domains (``tasks``, :class:`~dob_design.bounds.parts.Tasks`; ``model`` must be
    ``tasks.problem.model`` on a cluster; by default one sub-domain each, in this process)."""
    mf = NominalMetric(model, domain, joints, transform)
    kinds = [("lambda_min_Mbar", "min")] + ([("lambda_max_Mbar", "max")] if maximum else [])
    prepared = [_extreme_prepare(name, mf, kind, rng, samples, rtol, max_boxes, cell, domain,
                                 tasks) for name, kind in kinds]
    live = [p for p in prepared if not isinstance(p, Bound)]
    results = iter(run_parts([job for job, _ in live], None if tasks is None else tasks.engine))
    out = [p if isinstance(p, Bound) else _extreme_finish(*next(results), *p[1])
           for p in prepared]
    return out[0], (out[1] if maximum else None)


def _beta_objective(mf: NominalMetric, v: np.ndarray, lambda_min: float):
    """(upper, attained) of the branch and bound of beta (:func:`beta_bound`)."""
    return (lambda L, H: mf.beta_upper(L, H, v, lambda_min),
            lambda L, H: (mf.beta_at(0.5 * (L + H), v), 0.5 * (L + H)))


def beta_bound(model, domain, rates, lambda_min: float, rng, samples: int = 2000,
               rtol: float = 10.0, max_boxes: int = 200_000, cell: float = 0.14,
               joints: dict | None = None, tasks: Tasks | None = None) -> Bound:
    """beta >= sup |x' M_bar' x| / x' M_bar x = max |lambda(M_bar', M_bar)| over the joint
    angles ``domain`` ((n, 2)) and the joint rates |dq_i| <= ``rates[i]``, M_bar' = sum_i
    dM_bar/dq_i dq_i: the branch and bound over boxes of q of
    :meth:`NominalMetric.beta_upper` (module docstring), in the fixed sub-domains of ``tasks``
    (as :func:`metric_eigen_bounds`). ``lambda_min``: a certified lower bound
    of lambda_min(M_bar) over the domain, a second lower bound of lambda_min(K M_bar K') per
    box (lambda_min / ||K^-1||^2). The sampled value: the generalized eigenvalues at seeded
    points, maximised over the vertices of the rate box."""
    start = time.perf_counter()
    mf = NominalMetric(model, domain, joints)
    rates = np.asarray(rates, dtype=float)
    if mf.d == 0:
        return Bound("beta", "max", 0.0, 0.0, "M_bar constant", {})
    if not lambda_min > 0:
        return Bound("beta", "max", 0.0, None, "", {},
                     reason="lambda_min(M_bar) not positive")
    v = rates[mf.joints["depends"]]
    Xs = mf.samples(rng, samples)
    vals = mf.beta_at(Xs, v)
    k = int(np.argmax(vals))
    # the enclosure of lambda_min(K M_bar K') is positive only on boxes of a tenth of a
    # radian or so (UR5), so the search starts from cells of that width
    grid = np.maximum(1, np.ceil((mf.hi - mf.lo) / cell - 1e-9)).astype(int)
    job = _metric_job(tasks, mf, "beta", *_beta_objective(mf, v, lambda_min), "beta", grid,
                      rtol, max_boxes, (float(vals[k]), Xs[:, k]), domain, rates=v,
                      lambda_min=float(lambda_min))
    res, info = run_parts([job], None if tasks is None else tasks.engine)[0]
    sampled, pt = (float(res.best), res.best_point) if res.best > vals[k] else (
        float(vals[k]), Xs[:, k])
    certified = max(float(res.upper), sampled) if np.isfinite(res.upper) else None
    method = (f"max over boxes of ({', '.join(f'q{i + 1}' for i in mf.joints['depends'])}) of "
              "||K M_bar' K'|| / lambda_min(K M_bar K'), K = chol(M_bar(centre))^-1, affine "
              "forms of dM_bar/dq (rate-box vertices) and of M_bar; |dq_i| <= "
              f"[{', '.join(f'{r:.4g}' for r in rates)}] rad/s")
    return Bound("beta", "max", sampled, certified, method, mf.point(pt),
                 reason=None if certified is not None else "no box bounded",
                 time_s=time.perf_counter() - start,
                 details={"boxes": res.boxes, "max_boxes": res.max_boxes,
                          "converged": res.converged, "note": res.note(),
                          "lambda_min": lambda_min, "rates": rates.tolist(),
                          "domain": [[float(a), float(b)] for a, b in zip(mf.lo, mf.hi)],
                          "sub_domains": info})
