"""Certified enclosures of R = M^-1 M_bar and T = M_bar^-1 M over boxes of (q, theta).

M = M(q, theta), M_bar = M(q, theta_nominal). R is behind kappa3 (and alpha2 of Theorem 1);
kappa1 = max ||2 P_e [0; -R]|| and ||R|| (alpha1, and the K of the kappa2 bound) are inverse
norms of matrices affine in T: ||W R|| = 1 / sigma_min(T V S^-1) for W = U S V' (thin SVD), and
||R|| = 1 / sigma_min(T). T is affine in theta and needs the inverse of the nominal M_bar only,
so its enclosure stays tight over wide parameter boxes even where M itself nearly degenerates.

Interval evaluation of a symbolic inverse (``ca.solve``) blows up for n >= 3 (the cofactor
expansion repeats every variable many times, and dividing by an interval determinant that nearly
touches zero gives nothing), so A^-1 B (A, B symmetric, A > 0: A = M, B = M_bar for R and the
other way round for T) is enclosed by a preconditioned residual argument. Per box with centre c,
with K ~ chol(A(c))^-1 and X0 ~ A(c)^-1 B(c) computed in floating point (any matrices would do):

* three matrices are enclosed together by their centred form, K and X0 fixed:
  E(x) = K A(x) K' - I (symmetric), Y(x) = K Res(x) and Z(x) = K' K Res(x), with the residual
  Res = B - A X0. All nearly vanish at c, so the correlations through q and theta are kept;
* if ||E||_2 <= eps < 1 on the box then K A K' = I + E is invertible, hence so are K and A, and
  A^-1 = K' (I + E)^-1 K, so exactly
  A^-1 B - X0 = A^-1 Res = K' (I + E)^-1 Y = Z - K' (I + E)^-1 E Y;
* ||(I + E)^-1 E||_2 <= eps / (1 - eps), so entrywise
  |A^-1 B - X0|_ij <= |Z|_ij + ||K e_i||_2 eps / (1 - eps) ||Y e_j||_2 =: D_ij.

eps comes from the interval matrix E = [mid +- rad]: ||E|| <= ||mid|| + ||rad||. Unlike a
Neumann series in |C A - I| this needs only A(x) within a factor of two of A(c) in the Loewner
order, however ill-conditioned A is. Float steps that feed a bound are rounded up: a sum of k
nonnegative products is multiplied by 1 + (k + 2) 2^-51 (its relative rounding error is at most
k 2^-53), plus 1e-300; the spectral norm of E is bounded in midpoint-radius arithmetic
(:func:`~dob_design.rigorous.midrad.spectral_norm_upper_batch`), the eigenvalue bounds of
the interval matrices likewise (:func:`~dob_design.rigorous.interval.weyl_lower`,
:func:`~dob_design.rigorous.interval.eig_lower`).
"""

from __future__ import annotations

import itertools

import casadi as ca
import numpy as np

from ..model.joints import joint_ranges as _joint_ranges
from .arrays import batched, map_stack, unvec, vec_batch
from ..rigorous.rounding import up_nonneg as _up_sum  # a float sum of k nonnegative products
from ..rigorous.rounding import down_array as _dn, up_array as _up
from ..rigorous import midrad
from .interval import CentredForm
from .interval import eig_lower as _eig_lower, weyl_lower as _weyl_lower

__all__ = ["RatioEnclosure", "AffineInRatio", "RatioSingularValues", "ModelMatrix"]


def _inverse_cholesky(A: np.ndarray) -> np.ndarray:
    """chol(A)^-1 per matrix of A (N, n, n); NaN where A is not numerically positive definite."""
    try:
        return np.linalg.inv(np.linalg.cholesky(A))
    except np.linalg.LinAlgError:
        out = np.full_like(A, np.nan)
        for k, Ak in enumerate(A):
            try:
                out[k] = np.linalg.inv(np.linalg.cholesky(Ak))
            except np.linalg.LinAlgError:
                pass
        return out


def _free_parameters(model) -> list[int]:
    """Parameters with a box of nonzero width that M depends on."""
    box = model.theta_box
    return [j for j in range(model.n_theta)
            if box[j, 0] < box[j, 1] and ca.depends_on(model.M_expr, model.theta[j])]


def _fixed_M(model) -> ca.SX:
    """M with the parameters of zero width substituted by their value."""
    box = model.theta_box
    fixed = [j for j in range(model.n_theta) if box[j, 0] == box[j, 1]]
    M = ca.densify(model.M_expr)
    if fixed:
        M = ca.substitute(M, ca.vertcat(*[model.theta[j] for j in fixed]), ca.DM(box[fixed, 0]))
    return M


def _domain_point(model, labels, x, offsets=False) -> dict:
    """Variables x in the order of ``labels`` as {"q": [...], "theta": [...]}; variables not
    listed are 0 (angles) or nominal (parameters). With ``offsets`` the parameter coordinates
    are offsets from the nominal values (clipped back into the box, which the outward-rounded
    offset box exceeds by a few ulps)."""
    q = np.zeros(model.n)
    th = model.theta_nominal.copy()
    for (kind, i), v in zip(labels, x):
        if kind == "q":
            q[i] = v
        else:
            th[i] = float(np.clip(th[i] + v, *model.theta_box[i])) if offsets else v
    return {"q": q.tolist(), "theta": th.tolist()}


class RatioEnclosure:
    """A^-1 B over boxes of the variables M depends on (see the module docstring), for

    * ``inverse="M"``: R = M^-1 M_bar;
    * ``inverse="M_bar"``: T = M_bar^-1 M;
    * ``inverse="basis"``: M_bar^-1 [M_1, ..., M_k] with M = M_bar + sum_j (theta_j -
      theta_nominal_j) M_j over the free parameters (M affine in theta), an n x nk matrix of q
      alone.

    Variables: the joint angles M depends on (over ``joint_ranges``, (n, 2) [lo, hi] per joint;
    a full turn [-pi - 1e-9, pi + 1e-9] by default, see :mod:`dob_design.model.joints`) and,
    except for ``"basis"``, the parameters with a box of nonzero width that M depends on;
    parameters of zero width are fixed at their value.

    Attributes
    ----------
    labels : list of ("q", i) or ("theta", j)
    x : casadi.SX
        The variables, in the order of ``labels``.
    lo, hi : ndarray
        Their domain.
    """

    def __init__(self, model, inverse: str = "M", joint_ranges=None):
        if inverse not in ("M", "M_bar", "basis"):
            raise ValueError(f"inverse must be 'M', 'M_bar' or 'basis', got {inverse!r}")
        self.model, self.n, self.inverse = model, model.n, inverse
        self.joint_ranges = _joint_ranges(joint_ranges, model.n)
        M = _fixed_M(model)
        M_bar = ca.substitute(ca.densify(model.M_expr), model.theta, ca.DM(model.theta_nominal))
        free = _free_parameters(model)
        syms, lo, hi, labels = [], [], [], []
        for i in range(model.n):
            if ca.depends_on(M, model.q[i]):
                syms.append(model.q[i]); lo.append(self.joint_ranges[i, 0])
                hi.append(self.joint_ranges[i, 1])
                labels.append(("q", i))
        if inverse != "basis":
            for j in free:
                syms.append(model.theta[j]); lo.append(model.theta_box[j, 0])
                hi.append(model.theta_box[j, 1]); labels.append(("theta", j))
        self.labels = labels
        self.x = ca.vertcat(*syms) if syms else ca.SX(0, 1)
        self.lo, self.hi = np.array(lo, float), np.array(hi, float)
        self.d = self.lo.size
        n = self.n
        if inverse == "basis":
            parts = [ca.densify(ca.jacobian(ca.vec(M), model.theta[j]).reshape((n, n)))
                     for j in free]
            A, B = M_bar, ca.horzcat(*parts)
        else:
            A, B = (M, M_bar) if inverse == "M" else (M_bar, M)
        self.cols = B.shape[1]
        K = ca.SX.sym("K", n, n)
        X0 = ca.SX.sym("X0", n, self.cols)
        self._pair_batched = batched(ca.Function("A_B", [self.x], [A, B]), {})
        z = ca.vertcat(self.x, ca.vec(K), ca.vec(X0))
        Y = ca.mtimes(K, B - ca.mtimes(A, X0))
        self._res_enc = CentredForm(ca.Function("preconditioned", [z], [ca.vertcat(
            ca.vec(ca.mtimes(ca.mtimes(K, A), K.T) - ca.DM.eye(n)), ca.vec(Y),
            ca.vec(ca.mtimes(K.T, Y)))]))

    def describe(self) -> str:
        what = {"M": "M^-1 M_bar", "M_bar": "M_bar^-1 M", "basis": "M_bar^-1 M_j"}[self.inverse]
        return f"{what} enclosed by a preconditioned residual"

    def _matrices(self, X: np.ndarray):
        """A and B at points X (d, N) -> arrays (N, n, n) and (N, n, cols)."""
        As, Bs = self._pair_batched(X)
        return map_stack(As, self.n, self.n), map_stack(Bs, self.n, self.cols)

    def values(self, X: np.ndarray) -> np.ndarray:
        """A^-1 B at points X (d, N) -> (N, n, n) (floating point)."""
        A, B = self._matrices(X)
        return np.linalg.solve(A, B)

    def _centre(self, L, H):
        """K, X0 at the box centres and the fixed inputs of the residual function."""
        c = np.clip(0.5 * L + 0.5 * H, L, H)
        Ac, Bc = self._matrices(c)
        with np.errstate(all="ignore"):
            K = _inverse_cholesky(Ac)
            X0 = np.linalg.solve(Ac, Bc)
        fixed = np.nan_to_num(np.concatenate([vec_batch(K), vec_batch(X0)]))
        ok = np.isfinite(X0).all(axis=(1, 2)) & np.isfinite(K).all(axis=(1, 2))
        return K, np.where(np.isfinite(X0), X0, 0.0), fixed, ok

    def _factor(self, elo, ehi, K, ok):
        """eps / (1 - eps) from the enclosure of E = K A K' - I (n*n, N), and ||K e_i||."""
        n = self.n
        eps = midrad.spectral_norm_upper_batch(midrad.from_bounds(unvec(elo, n), unvec(ehi, n)),
                                               radius="proved")
        ok = ok & np.isfinite(eps) & (eps < 1.0)
        factor = np.where(ok, _up_sum(eps, 1) / _dn(1.0 - np.where(ok, eps, 0.0)), np.inf)
        k_cols = _up_sum(np.sqrt(_up_sum((K**2).sum(axis=1), n)), 1)     # (N, n): ||K e_i||
        return factor, k_cols, ok

    @staticmethod
    def _deviation(Z, Y, factor, k_cols, n):
        """D = |Z| + factor ||K e_i|| ||Y e_j|| from magnitudes |Z|, |Y| (..., n, cols)."""
        y_cols = _up_sum(np.sqrt(_up_sum((Y**2).sum(axis=-2), n)), 1)    # (..., cols)
        extra = factor[(...,) + (None,) * (Y.ndim - 1)] * k_cols[..., :, None]
        return _up_sum(Z + _up_sum(extra * y_cols[..., None, :], 2), 1)

    def box(self, L: np.ndarray, H: np.ndarray):
        """Enclose A^-1 B over the boxes [L, H] (d, N): returns X0, D (N, n, cols) with
        |A(x)^-1 B(x) - X0| <= D entrywise for every x in the box (D = inf where nothing is
        proved)."""
        n, k, m = self.n, self.n * self.n, self.n * self.cols
        K, X0, fixed, ok = self._centre(L, H)
        with np.errstate(all="ignore"):
            rlo, rhi = self._res_enc.box(np.concatenate([L, fixed]), np.concatenate([H, fixed]))
            factor, k_cols, ok = self._factor(rlo[:k], rhi[:k], K, ok)
            mag = np.maximum(np.abs(rlo[k:]), np.abs(rhi[k:]))
            Y, Z = unvec(mag[:m], n, self.cols), unvec(mag[m:], n, self.cols)
            D = self._deviation(Z, Y, factor, k_cols, n)
        D = np.where(ok[:, None, None] & np.isfinite(D), D, np.inf)
        return X0, D

    def first_order(self, L: np.ndarray, H: np.ndarray):
        """The pieces of :meth:`box` before magnitudes are taken, for combining the columns of
        B linearly first (``"basis"``: N(delta) = I + sum_j delta_j A^-1 B_j keeps the
        first-order cancellations between the B_j).

        Returns X0 (N, n, cols), factor (N,), k_cols (N, n), ok (N,), and for Y and for Z a
        pair (mid, rad) of the value at the centre (N, n, cols) and a pair (mid, rad) of the
        Jacobian over the box (N, n, cols, d), and the radius r (N, d) of the box about its
        centre: for every x in the box  Y(x) in Yc + JY (x - c).
        """
        n, k, m, d, N = self.n, self.n * self.n, self.n * self.cols, self.d, L.shape[1]
        K, X0, fixed, ok = self._centre(L, H)
        with np.errstate(all="ignore"):
            lo, hi = np.concatenate([L, fixed]), np.concatenate([H, fixed])
            c, cl, ch, jl, jh = self._res_enc.first_order(lo, hi, np.arange(d))
            r = _up(np.maximum(c[:d] - L, H - c[:d])).T                      # (N, d)
            spread = _up_sum(np.einsum("kdN,Nd->kN", np.maximum(np.abs(jl[:k]), np.abs(jh[:k])),
                                       r), d)
            factor, k_cols, ok = self._factor(_dn(cl[:k] - spread), _up(ch[:k] + spread), K, ok)

            def centre(a, b):
                return (unvec((a + b) / 2, n, self.cols), _up(unvec((b - a) / 2, n, self.cols)))

            def jac(a, b):
                J = lambda x: x.reshape(self.cols, n, d, N).transpose(3, 1, 0, 2)
                return J((a + b) / 2), _up(J((b - a) / 2))

            parts = {}
            for name, sl in (("Y", slice(k, k + m)), ("Z", slice(k + m, k + 2 * m))):
                parts[name] = (centre(cl[sl], ch[sl]), jac(jl[sl], jh[sl]))
        ok = ok & np.all([np.isfinite(x).all(axis=tuple(range(1, x.ndim)))
                          for p in parts.values() for pair in p for x in pair], axis=0)
        return X0, factor, k_cols, ok, parts["Y"], parts["Z"], r


class AffineInRatio:
    """A matrix expression E(R) affine in R = M^-1 M_bar (or in T = M_bar^-1 M), over (q, theta).

    ``build(R)`` returns the expression for a symbolic n x n matrix R. Over a box,
    R in [X0 - D, X0 + D] gives E in E(X0) +- |dE/dR| vec(D), exact for an affine map up to the
    outward-rounded float error of evaluating E(X0).

    Provides what :func:`dob_design.bounds.constants.matrix_min_bound` uses: ``labels``, ``lo``, ``hi``,
    ``rows``, ``cols``, ``values``, ``interval``, ``point``, ``samples``.
    """

    def __init__(self, model, build, name: str, inverse: str = "M", joint_ranges=None):
        self.model = model
        self.ratio = RatioEnclosure(model, inverse, joint_ranges)
        n = model.n
        Rs = ca.SX.sym("R", n, n)
        expr = ca.densify(build(Rs))
        if ca.depends_on(ca.jacobian(ca.vec(expr), ca.vec(Rs)), ca.vec(Rs)):
            raise ValueError(f"{name}: the expression is not affine in R")
        self.rows, self.cols = expr.shape
        self.name = name
        self._E = batched(ca.Function(name, [ca.vec(Rs)], [ca.vec(expr)]), {})
        self._J = np.abs(np.array(ca.evalf(ca.jacobian(ca.vec(expr), ca.vec(Rs)))))
        self._Jk = int(max(1, (self._J > 0).sum(axis=1).max(initial=1)))
        self._E0 = np.abs(np.array(ca.evalf(ca.substitute(ca.vec(expr), ca.vec(Rs),
                                                          ca.DM.zeros(n * n))))).ravel()
        self.labels, self.lo, self.hi = self.ratio.labels, self.ratio.lo, self.ratio.hi

    def describe(self) -> str:
        return self.ratio.describe()

    def _apply(self, R: np.ndarray) -> np.ndarray:
        """E at matrices R (N, n, n) -> (N, rows, cols)."""
        return unvec(self._E(vec_batch(R))[0], self.rows, self.cols)

    def values(self, X: np.ndarray) -> np.ndarray:
        """E(R(x)) at points X (d, N) -> (N, rows, cols)."""
        return self._apply(self.ratio.values(X))

    def interval(self, L, H):
        """Lower and upper bounds of E over the boxes [L, H] (d, N), each (N, rows, cols)."""
        X0, D = self.ratio.box(L, H)
        N = X0.shape[0]
        with np.errstate(all="ignore"):
            mid = self._apply(X0)
            vecD, vecX = vec_batch(D).T, np.abs(vec_batch(X0).T)
            rad = _up_sum(vecD @ self._J.T, self._Jk)
            # float error of E(X0): at most (k + 2) 2^-52 (|E(0)| + |dE/dR| |vec X0|)
            rad = rad + _up_sum((self._E0 + vecX @ self._J.T) * ((self._Jk + 3) * 2.0**-52),
                                self._Jk)
            rad = rad.reshape(N, self.cols, self.rows).transpose(0, 2, 1)
            lo, hi = _dn(mid - rad), _up(mid + rad)
        bad = ~np.isfinite(rad)
        return np.where(bad, -np.inf, lo), np.where(bad, np.inf, hi)

    def point(self, x: np.ndarray) -> dict:
        """A point of the domain as {"q": [...], "theta": [...]}, unused variables nominal/0."""
        return _domain_point(self.model, self.labels, x)

    def samples(self, rng, count: int) -> np.ndarray:
        """Seeded samples: uniform, half of them at parameter-box vertices."""
        d = self.lo.size
        X = self.lo[:, None] + (self.hi - self.lo)[:, None] * rng.random((d, count))
        is_theta = np.array([k == "theta" for k, _ in self.labels], bool)
        vert = rng.random((d, count // 2)) < 0.5
        Xv = X[:, : count // 2]
        Xv[is_theta] = np.where(vert[is_theta], self.lo[is_theta, None], self.hi[is_theta, None])
        return X


class RatioSingularValues:
    """Lower bounds of sigma_min(N)^2, N(q, theta) = M_bar^-1 M Q (Q constant), over boxes.

    The norms of R are inverse singular values of such N: ||R|| = 1 / sigma_min(T) and
    ||W R|| = 1 / sigma_min(T V S^-1) (see the module docstring). N is affine in theta,
    N = (I + sum_j delta_j B_j) Q, delta = theta - theta_nominal, with B_j = M_bar^-1 M_j over
    the q part of the box (``RatioEnclosure(model, "basis")``, its first-order parts combined
    with the delta_j before magnitudes are taken). F = N'N is operator convex in theta, so it
    lies above its tangent at the centre c of the parameter box:

        F(theta) >= Tg(theta) = N_c' N(theta) + N(theta)' N_c - N_c' N_c,

    (the difference is (N(theta) - N_c)'(N(theta) - N_c) >= 0, second order in the box), and
    Tg is affine in theta, so lambda_min(Tg) is concave and smallest at a vertex of the box.
    Per box: sigma_min(N)^2 >= min over the 2^k vertices v of lambda_min([Tg(v)]) by Rohn's
    theorem on the interval matrices [Tg(v)] (midpoint-radius products of the enclosures of
    N_c and N(v) over the q part, every float step rounded outward). Only the joint angles and
    the k free parameters of M are variables.
    """

    def __init__(self, model, Q: np.ndarray, joint_ranges=None):
        self.model, self.n = model, model.n
        self.Q = np.asarray(Q, dtype=float)
        self.absQ = np.abs(self.Q)
        self.basis = RatioEnclosure(model, "basis", joint_ranges)
        self.free = _free_parameters(model)
        self.k = len(self.free)
        self.labels = self.basis.labels + [("theta", j) for j in self.free]
        # parameter coordinates: offsets from the nominal values, rounded outward (a slightly
        # larger box), so that the vertices used below are exact floats
        nom = model.theta_nominal[self.free]
        self.lo = np.concatenate([self.basis.lo, _dn(model.theta_box[self.free, 0] - nom)])
        self.hi = np.concatenate([self.basis.hi, _up(model.theta_box[self.free, 1] - nom)])
        self.dq = self.basis.d
        self.signs = np.array(list(itertools.product((-1.0, 1.0), repeat=self.k))).reshape(
            -1, self.k)  # (2^k, k)

    def describe(self) -> str:
        return (f"{self.basis.describe()}; tangent of N'N at the centre of the parameter box, "
                f"Rohn's theorem at its {2 ** self.k} vertices")

    def _combine(self, B: np.ndarray, t: np.ndarray) -> np.ndarray:
        """sum_j t_j B_j for B (N, n, n k, *rest) and t (N, k) or (N, V, k)
        -> (N, n, n, *rest) or (N, V, n, n, *rest)."""
        n, k, N = self.n, self.k, B.shape[0]
        rest = B.shape[3:]
        Bs = B.reshape((N, n, k, n) + rest)                    # [N, row, part, col, ...]
        Bs = np.moveaxis(Bs, 2, 1).reshape(N, k, -1)           # [N, part, row col ...]
        tt = t[:, None, :] if t.ndim == 2 else t               # (N, V, k)
        out = np.matmul(tt, Bs).reshape((N, tt.shape[1], n, n) + rest)
        return out[:, 0] if t.ndim == 2 else out

    def _form(self, mid, rad, t):
        """Enclosure (mid, rad) of sum_j t_j X_j for X_j in [mid_j +- rad_j], float error
        included."""
        at = np.abs(t)
        u = (self.k + 2) * 2.0**-52
        return self._combine(mid, t), _up_sum(self._combine(rad, at)
                                              + u * self._combine(np.abs(mid), at), self.k)

    def values(self, X: np.ndarray) -> np.ndarray:
        """N at points X (d, N) -> (N, n, cols of Q)."""
        Mb, B = self.basis._matrices(X[: self.dq])
        T = np.eye(self.n) + self._combine(np.linalg.solve(Mb, B), X[self.dq:].T)
        return T @ self.Q

    def _N(self, t, X0, factor, k_cols, Yp, Zp, r):
        """Enclosure (mid, rad) of N = (I + sum_j t_j B_j) Q over the q part of the boxes."""
        n = self.n
        mid, rad = self._form(X0, np.zeros_like(X0), t)
        mags = []
        for (cm, cr), (jm, jr) in (Yp, Zp):
            vm, vr = self._form(cm, cr, t)
            gm, gr = self._form(jm, jr, t)
            rr = r.reshape(r.shape[:1] + (1,) * (gm.ndim - 2) + r.shape[1:])
            mags.append(_up_sum(np.abs(vm) + vr + ((np.abs(gm) + gr) * rr).sum(axis=-1),
                                self.dq + 2))
        D = RatioEnclosure._deviation(mags[1], mags[0], factor, k_cols, n)
        mid = np.eye(n) + mid
        u = (n + 2) * 2.0**-52
        return mid @ self.Q, _up_sum((D + rad + u * np.abs(mid)) @ self.absQ, n)

    def lower_sq(self, L: np.ndarray, H: np.ndarray) -> np.ndarray:
        """Lower bound of min sigma_min(N)^2 over each box [L, H] (d, N); -inf where unproved.
        The parameter coordinates are offsets from the nominal values (exact floats)."""
        dq, n, N = self.dq, self.n, L.shape[1]
        X0, factor, k_cols, ok, Yp, Zp, r = self.basis.first_order(L[:dq], H[:dq])
        tc = np.clip(0.5 * (L[dq:] + H[dq:]), L[dq:], H[dq:]).T            # (N, k): tangent point
        tv = np.where(self.signs[None] > 0, H[dq:].T[:, None, :], L[dq:].T[:, None, :])  # vertices
        with np.errstate(all="ignore"):
            a, ra = self._N(tc, X0, factor, k_cols, Yp, Zp, r)                    # (N, n, c)
            b, rb = self._N(tv, X0, factor, k_cols[:, None], Yp, Zp, r)             # (N, V, n, c)
            aT, absaT, raT = (np.swapaxes(x, -1, -2)[:, None] for x in (a, np.abs(a), ra))
            ab = aT @ b
            mid = ab + np.swapaxes(ab, -1, -2) - aT @ a[:, None]
            r_ab = absaT @ rb + raT @ np.abs(b) + raT @ rb
            r_aa = 2 * (absaT @ ra[:, None]) + raT @ ra[:, None]
            u = (n + 4) * 2.0**-52
            flt = u * (absaT @ np.abs(b) + np.swapaxes(absaT @ np.abs(b), -1, -2)
                       + absaT @ np.abs(a)[:, None])
            rad = _up_sum(r_ab + np.swapaxes(r_ab, -1, -2) + r_aa + flt, 3 * n)
            V = self.signs.shape[0]
            c = self.Q.shape[1]
            mid, rad = mid.reshape(N * V, c, c), rad.reshape(N * V, c, c)
            lb = _weyl_lower(mid, rad).reshape(N, V)
            # Rohn's sharper rule where it decides the box: at its few smallest vertices
            few = min(V, 8)
            idx = np.argpartition(lb, few - 1, axis=1)[:, :few] if few < V else np.tile(
                np.arange(V), (N, 1))
            flat = (np.arange(N)[:, None] * V + idx).ravel()
            sharp = np.maximum(_eig_lower(mid[flat], rad[flat]), lb.ravel()[flat])
            lb[np.arange(N)[:, None], idx] = sharp.reshape(N, few)
        lb = np.where(np.isfinite(lb), lb, -np.inf).min(axis=1)
        return np.where(ok, lb, -np.inf)

    def point(self, x: np.ndarray) -> dict:
        """A point as {"q": [...], "theta": [...]} (offsets added to the nominal values)."""
        return _domain_point(self.model, self.labels, x, offsets=True)

    samples = AffineInRatio.samples



class ModelMatrix:
    """A symmetric matrix expression S(q, theta) in the model's symbols (M itself for
    Assumption 1), enclosed over boxes by its centred form (:class:`CentredForm`, outward
    rounded).

    Variables: the joint angles S depends on (over ``joint_ranges``, a full turn per joint by
    default) and the parameters with a box of nonzero width that S depends on; parameters of zero
    width are fixed at their value. Provides what
    :func:`dob_design.bounds.constants.matrix_min_eig_bound` uses: ``labels``, ``lo``, ``hi``,
    ``values``, ``interval``, ``point``, ``samples``, ``describe``.
    """

    def __init__(self, model, expr, name: str, joint_ranges=None):
        self.model, self.name = model, name
        ranges = _joint_ranges(joint_ranges, model.n)
        box = model.theta_box
        S = ca.densify(ca.SX(expr))
        fixed = [j for j in range(model.n_theta) if box[j, 0] == box[j, 1]]
        if fixed:
            S = ca.substitute(S, ca.vertcat(*[model.theta[j] for j in fixed]),
                              ca.DM(box[fixed, 0]))
        syms, lo, hi, labels = [], [], [], []
        for i in range(model.n):
            if ca.depends_on(S, model.q[i]):
                syms.append(model.q[i]); lo.append(ranges[i, 0]); hi.append(ranges[i, 1])
                labels.append(("q", i))
        for j in range(model.n_theta):
            if box[j, 0] < box[j, 1] and ca.depends_on(S, model.theta[j]):
                syms.append(model.theta[j]); lo.append(box[j, 0]); hi.append(box[j, 1])
                labels.append(("theta", j))
        self.labels = labels
        x = ca.vertcat(*syms) if syms else ca.SX.sym("unused", 1)
        self.lo, self.hi = np.array(lo, float), np.array(hi, float)
        self.rows, self.cols = S.shape
        f = ca.Function("model_matrix", [x], [ca.vec(S)])
        self._values = batched(f, {})
        self._enc = CentredForm(f)

    def describe(self) -> str:
        return f"{self.name} enclosed by its centred form"

    def values(self, X: np.ndarray) -> np.ndarray:
        """S at points X (d, N) -> (N, rows, cols) (floating point)."""
        return unvec(self._values(X)[0], self.rows, self.cols)

    def interval(self, L, H):
        """Lower and upper bounds of S over the boxes [L, H] (d, N), each (N, rows, cols)."""
        lo, hi = self._enc.box(L, H)
        return unvec(lo, self.rows, self.cols), unvec(hi, self.rows, self.cols)

    def point(self, x: np.ndarray) -> dict:
        """A point of the domain as {"q": [...], "theta": [...]}, unused variables nominal/0."""
        return _domain_point(self.model, self.labels, x)

    samples = AffineInRatio.samples
