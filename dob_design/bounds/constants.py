"""Stage 6 of the pipeline: the constants of Theorem 2, each sampled and certified.

For every constant two numbers are produced (:class:`Bound`):

* ``sampled``: the worst value actually attained at a feasible point (seeded vectorised sampling,
  multi-start IPOPT for kappa2, and the box centres visited by branch and bound), with the point;
* ``certified``: a sound enclosure over the whole domain (upper bound of a max, lower bound of a
  min) from interval branch and bound over the CasADi expression graph
  (:mod:`dob_design.bounds.interval`), Rohn's vertex theorem for symmetric interval matrices, or
  vertex enumeration where the dependence is affine. ``None`` with a ``reason`` when it could not
  be certified.

Domains: joint angles range over [-pi, pi] (revolute joints; M, C, G are 2 pi periodic in q), the
parameters over their box, t over one common period of the reference and the disturbance, and
(e, eta~) over Omega_l = {e' P_e e + |eta~|^2 / 2 <= l}.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..errors import InputError
from ..lyapunov import ErrorLyapunov
from ..quasi_steady_state import QuasiSteadyState
from .branch_and_bound import maximize
from .interval import CentredForm, IntervalFunction

__all__ = ["Bound", "kappa1_bound", "kappa3_bound", "inertia_ratio_norm_bound",
           "delta_eta_bound", "vertex_norm_bound", "theorem1_kappa3_bound", "theorem1_matrix", "matrix_norm_bound",
           "matrix_min_eig_bound", "MARGIN"]

#: Relative safety margin applied to every certified number on top of outward rounding, for the
#: floating-point error of the numpy eigenvalue and norm computations on the enclosures.
MARGIN = 1e-10


@dataclass
class Bound:
    """A constant with its sampled (attained) and certified values.

    ``kind`` is ``"max"`` (certified >= sampled) or ``"min"`` (certified <= sampled).
    """

    name: str
    kind: str
    sampled: float
    certified: float | None
    method: str
    worst_case: dict
    reason: str | None = None
    time_s: float = 0.0
    details: dict = field(default_factory=dict)

    @property
    def gap(self) -> float | None:
        """Relative gap |certified - sampled| / |sampled| (None if not certified)."""
        if self.certified is None or self.sampled == 0:
            return None
        return abs(self.certified - self.sampled) / abs(self.sampled)

    @property
    def is_certified(self) -> bool:
        return self.certified is not None

    def to_json(self) -> dict:
        return {"kind": self.kind, "sampled": self.sampled, "certified": self.certified,
                "method": self.method,
                "gap": self.gap, "reason": self.reason, "worst_case": self.worst_case,
                "time_s": self.time_s, **self.details}


def _batched(f: ca.Function, cache: dict):
    """Evaluate ``f`` column-wise on arrays (k, N) through a cached ``f.map(N)``."""
    def run(*args):
        N = args[0].shape[1]
        if N not in cache:
            cache[N] = f.map(N)
        out = cache[N](*args)
        return [np.array(o) for o in out] if isinstance(out, (list, tuple)) else [np.array(out)]
    return run


def _stack(flat: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """(rows*cols, N) column-major nonzeros -> (N, rows, cols)."""
    return flat.reshape(cols, rows, -1).transpose(2, 1, 0)


def _mapped(flat: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """casadi map output (rows, cols*N) -> (N, rows, cols)."""
    return flat.reshape(rows, -1, cols).transpose(1, 0, 2)


class _MatrixOverQTheta:
    """A dense matrix expression of (q, theta) restricted to the variables it depends on."""

    def __init__(self, model, expr: ca.SX, name: str):
        expr = ca.densify(expr)
        self.rows, self.cols = expr.shape
        syms, lo, hi, labels = [], [], [], []
        for i in range(model.n):
            if ca.depends_on(expr, model.q[i]):
                syms.append(model.q[i]); lo.append(-np.pi); hi.append(np.pi)
                labels.append(("q", i))
        for j in range(model.n_theta):
            if ca.depends_on(expr, model.theta[j]):
                syms.append(model.theta[j]); lo.append(model.theta_box[j, 0])
                hi.append(model.theta_box[j, 1]); labels.append(("theta", j))
        self.model, self.labels = model, labels
        self.x = ca.vertcat(*syms) if syms else ca.SX(0, 1)
        self.lo, self.hi = np.array(lo), np.array(hi)
        self.f = ca.Function(name, [self.x], [expr])
        self.enclosure = CentredForm(self.f)
        self._eval = _batched(self.f, {})

    def values(self, X: np.ndarray) -> np.ndarray:
        """Exact values at points X (d, N) -> (N, rows, cols)."""
        return _mapped(self._eval(X)[0], self.rows, self.cols)

    def interval(self, L, H):
        lo, hi = self.enclosure.box(L, H)
        return _stack(lo, self.rows, self.cols), _stack(hi, self.rows, self.cols)

    def point(self, x: np.ndarray) -> dict:
        """A point of the domain as {"q": [...], "theta": [...]}, unused variables nominal/0."""
        q = np.zeros(self.model.n)
        th = self.model.theta_nominal.copy()
        for (kind, i), v in zip(self.labels, x):
            (q if kind == "q" else th)[i] = v
        return {"q": q.tolist(), "theta": th.tolist()}

    def samples(self, rng, count: int) -> np.ndarray:
        """Seeded samples: uniform, plus parameter-box vertices with random angles."""
        d = self.lo.size
        X = self.lo[:, None] + (self.hi - self.lo)[:, None] * rng.random((d, count))
        is_theta = np.array([k == "theta" for k, _ in self.labels], bool)
        vert = rng.random((d, count // 2)) < 0.5
        Xv = X[:, : count // 2]
        Xv[is_theta] = np.where(vert[is_theta], self.lo[is_theta, None], self.hi[is_theta, None])
        return X


def _initial_splits(d: int, total: int = 4096) -> list[int]:
    """A uniform starting grid of about ``total`` cells over d dimensions (the root box is
    usually too wide for interval arithmetic to say anything)."""
    k = max(1, int(round(total ** (1 / max(1, d)))))
    return [k] * d


def matrix_norm_bound(name, mf: _MatrixOverQTheta, rng, samples, rtol, time_budget,
                      scale=1.0, method_extra="") -> Bound:
    """max ||scale * X(q, theta)||_2 over the domain: sampled and certified by branch and bound.

    Per box: ``||X|| <= ||mid|| + || rad ||`` for the interval matrix [mid - rad, mid + rad]
    (|Delta| <= rad entrywise implies ||Delta||_2 <= ||rad||_2).
    """
    start = time.perf_counter()
    Xs = mf.samples(rng, samples)
    vals = np.linalg.norm(mf.values(Xs), ord=2, axis=(1, 2))
    k = int(np.argmax(vals))

    def upper(L, H):
        lo, hi = mf.interval(L, H)
        ok = np.isfinite(lo).all(axis=(1, 2)) & np.isfinite(hi).all(axis=(1, 2))
        ub = np.full(ok.size, np.inf)
        mid, rad = (lo[ok] + hi[ok]) / 2, (hi[ok] - lo[ok]) / 2
        ub[ok] = (np.linalg.norm(mid, ord=2, axis=(1, 2))
                  + np.linalg.norm(rad, ord=2, axis=(1, 2))) * (1 + MARGIN)
        return ub

    def attained(L, H):
        C = (L + H) / 2
        return np.linalg.norm(mf.values(C), ord=2, axis=(1, 2)), C

    res = maximize(upper, attained, mf.lo, mf.hi, rtol=rtol, time_budget=time_budget,
                   initial_splits=_initial_splits(mf.lo.size))
    best, pt = (res.best, res.best_point) if res.best >= vals[k] else (float(vals[k]), Xs[:, k])
    certified = scale * max(res.upper, best)
    return Bound(name, "max", scale * best, certified,
                 "interval branch and bound (centred form) over (q, theta), norm of interval "
                 "matrix <= ||mid|| + ||rad||" + method_extra, mf.point(pt), reason=None,
                 time_s=time.perf_counter() - start,
                 details={"boxes": res.boxes, "converged": res.converged,
                          "note": None if res.converged else f"time budget at gap {res.gap:.3g}"})


def _rohn_signs(n):
    return np.array([(1.0,) + z for z in itertools.product((1.0, -1.0), repeat=n - 1)])


def matrix_min_eig_bound(name, mf: _MatrixOverQTheta, rng, samples, rtol, time_budget,
                         vertex_theta=False, method="") -> Bound:
    """min lambda_min(S(q, theta)) of a symmetric matrix expression, sampled and certified.

    Per box, Rohn's theorem: the symmetric interval matrix [mid - rad, mid + rad] has all
    eigenvalues >= min over z in {+-1}^n of lambda_min(mid - diag(z) rad diag(z)).
    With ``vertex_theta`` the parameters are not split but enumerated at the vertices of their
    box (valid when the minimum over the box is attained at a vertex; the caller proves it).
    """
    start = time.perf_counter()
    n = mf.rows
    Z = _rohn_signs(n)
    is_theta = np.array([k == "theta" for k, _ in mf.labels], bool)
    if vertex_theta and is_theta.any():
        axes = [np.array([mf.lo[i], mf.hi[i]]) for i in np.flatnonzero(is_theta)]
        V = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")])  # (p, nv)
    else:
        V = np.zeros((0, 1))
    nv = V.shape[1]
    free = ~is_theta if vertex_theta else np.ones_like(is_theta)

    def full(L):  # free-variable boxes (f, N) -> all variables (d, N * nv), vertex-major
        N = L.shape[1]
        out = np.empty((mf.lo.size, nv * N))
        out[free] = np.tile(L, (1, nv))
        if vertex_theta and is_theta.any():
            out[is_theta] = np.repeat(V, N, axis=1)
        return out

    def lower_eig(L, H):
        lo, hi = mf.interval(full(L), full(H))
        ok = np.isfinite(lo).all(axis=(1, 2)) & np.isfinite(hi).all(axis=(1, 2))
        lb = np.full(ok.size, -np.inf)
        lo, hi = lo[ok], hi[ok]
        mid, rad = (lo + hi) / 2, (hi - lo) / 2
        mid = (mid + mid.transpose(0, 2, 1)) / 2
        rad = np.maximum(rad, rad.transpose(0, 2, 1))
        b = np.full(mid.shape[0], np.inf)
        for z in Z:
            b = np.minimum(b, np.linalg.eigvalsh(mid - (z[:, None] * z[None, :]) * rad)[:, 0])
        scale = np.abs(mid).sum(axis=(1, 2)) + np.abs(rad).sum(axis=(1, 2))
        lb[ok] = b - MARGIN * scale
        return lb.reshape(nv, -1).min(axis=0)

    def eig_at(C):  # exact lambda_min at free-variable points, minimised over the vertices
        X = full(C)
        w = np.linalg.eigvalsh(mf.values(X))[:, 0].reshape(nv, -1)
        k = np.argmin(w, axis=0)
        cols = np.arange(C.shape[1])
        return w[k, cols], X.reshape(X.shape[0], nv, -1)[:, k, cols]

    Xs = mf.samples(rng, max(1, samples // nv))[free]
    vals, pts = eig_at(Xs)
    k = int(np.argmin(vals))
    res = maximize(lambda L, H: -lower_eig(L, H),
                   lambda L, H: (lambda w, p: (-w, p))(*eig_at((L + H) / 2)),
                   mf.lo[free], mf.hi[free], rtol=rtol, time_budget=time_budget,
                   initial_splits=_initial_splits(int(free.sum())))
    if -res.best <= vals[k]:
        sampled, pt = -res.best, res.best_point
    else:
        sampled, pt = float(vals[k]), pts[:, k]
    certified = min(-res.upper, sampled)
    return Bound(name, "min", sampled, certified,
                 "interval branch and bound (centred form) with Rohn's vertex theorem for the "
                 "symmetric interval matrix" + method, mf.point(pt),
                 time_s=time.perf_counter() - start,
                 details={"boxes": res.boxes, "converged": res.converged,
                          "note": None if res.converged else f"time budget at gap {res.gap:.3g}"})


def _affine_in_theta(model, expr) -> bool:
    return not ca.depends_on(ca.jacobian(ca.vec(expr), model.theta), model.theta)


def inertia_ratio(model) -> ca.SX:
    """``M(q, theta)^-1 M(q, theta_nominal)`` in the model's symbols, the matrix behind kappa1,
    kappa3 and alpha1, alpha2."""
    M_bar = ca.substitute(model.M_expr, model.theta, ca.DM(model.theta_nominal))
    return ca.solve(model.M_expr, M_bar)


def kappa1_bound(qss: QuasiSteadyState, lyap: ErrorLyapunov, rng, samples=20000, rtol=5e-3,
                 time_budget=10.0) -> Bound:
    """kappa1 = max over q, theta of ||2 P_e B||, B = [0; -M^-1 M_bar]."""
    model, n = qss.problem.model, qss.problem.model.n
    W = 2 * lyap.P_e[:, n:]
    expr = -ca.mtimes(W, inertia_ratio(model))  # 2 P_e B, B = [0; -M^-1 M_bar], in (q, theta)
    mf = _MatrixOverQTheta(model, expr, "kappa1_matrix")
    return matrix_norm_bound("kappa1", mf, rng, samples, rtol, time_budget)


def inertia_ratio_norm_bound(model, rng, samples=20000, rtol=5e-3, time_budget=10.0,
                             name="norm_Minv_Mbar") -> Bound:
    """max over q, theta of ||M^-1 M_bar|| (spectral norm; alpha1 of Theorem 1)."""
    mf = _MatrixOverQTheta(model, inertia_ratio(model), "inertia_ratio")
    return matrix_norm_bound(name, mf, rng, samples, rtol, time_budget)


def kappa3_bound(qss: QuasiSteadyState, rng, samples=20000, rtol=1e-3, time_budget=10.0,
                 gamma=None) -> Bound:
    """kappa3 = min over q, theta of lambda_min of the symmetric part of Gamma M^-1 M_bar.

    (The quadratic form eta~' Gamma M^-1 M_bar eta~ is what the proof bounds; the eigenvalues of
    the non-symmetric Gamma M^-1 M_bar do not bound it.)
    """
    model = qss.problem.model
    Gamma = qss.problem.gamma if gamma is None else gamma
    X = ca.mtimes(Gamma, inertia_ratio(model))
    mf = _MatrixOverQTheta(model, (X + X.T) / 2, "kappa3_matrix")
    # With w = M^-1 M_bar x, S >= k I  <=>  sym(M M_bar^-1 Gamma) - k M M_bar^-2 M >= 0, which is
    # operator concave in theta when M is affine in theta: the minimum sits at a box vertex.
    vertex = _affine_in_theta(model, model.M_expr)
    return matrix_min_eig_bound(
        "kappa3", mf, rng, samples, rtol, time_budget, vertex_theta=vertex,
        method=" over q, at the vertices of the parameter box (concavity in theta)" if vertex
        else " over (q, theta)")


def vertex_norm_bound(name: str, model, expr: ca.SX, what: str) -> Bound:
    """max over the parameter box of ||expr(theta)|| for an expression affine in theta.

    Its norm is convex in theta, so the maximum over the box is attained at a vertex:
    enumerating the vertices is exact.
    """
    start = time.perf_counter()
    if not _affine_in_theta(model, expr):
        return Bound(name, "max", np.nan, None, "none", {},
                     reason=f"{what} is not affine in theta for this model")
    f = ca.Function(name, [model.theta], [expr])
    V = model.box_vertices().T
    vals = np.linalg.norm(np.array(f.map(V.shape[1])(V)), axis=0)
    k = int(np.argmax(vals))
    return Bound(name, "max", float(vals[k]), float(vals[k]) * (1 + MARGIN),
                 f"vertex enumeration ({what} affine in theta, its norm convex)",
                 {"theta": V[:, k].tolist()}, time_s=time.perf_counter() - start)


def delta_eta_bound(qss: QuasiSteadyState, e0: np.ndarray, t0: float = 0.0) -> Bound:
    """delta_eta = max over the parameter box of ||eta*(0)||, eta~(0) = -eta*(0) (exact)."""
    expr = ca.substitute(qss.eta_star_closed, ca.vertcat(qss.t, qss.e), ca.vertcat(t0, e0))
    return vertex_norm_bound("delta_eta", qss.problem.model, expr, "eta*(0)")


def theorem1_matrix(fqss, alpha) -> ca.SX:
    """-(P_psi A_psi + A_psi' P_psi)/2 of Theorem 1 in (q, theta); alpha may be symbolic.

    A_psi = [[-Gz, -R], [-(Gz - Gc) Gz, -Gz R]], R = M^-1 M_bar (tested against the derived
    Jacobian of the fast dynamics), P_psi = diag(I, alpha I).
    """
    model = fqss.problem.model
    n = model.n
    Gz, Gc = fqss.gamma_zeta, fqss.gamma_chi
    R = inertia_ratio(model)
    A = ca.vertcat(ca.horzcat(-ca.DM(Gz), -R),
                   ca.horzcat(-ca.DM((Gz - Gc) @ Gz), -ca.mtimes(ca.DM(Gz), R)))
    P = ca.diag(ca.vertcat(ca.SX.ones(n), alpha * ca.SX.ones(n)))
    PA = ca.mtimes(P, A)
    return -(PA + PA.T) / 2


def theorem1_kappa3_bound(fqss, alpha: float, rng, samples=20000, rtol=0.02,
                          time_budget=15.0) -> Bound:
    """kappa3 of Theorem 1: min over q, theta of lambda_min(-(P_psi A_psi + A_psi' P_psi)/2)."""
    mf = _MatrixOverQTheta(fqss.problem.model, theorem1_matrix(fqss, float(alpha)),
                           "theorem1_kappa3")
    return matrix_min_eig_bound("kappa3", mf, rng, samples, rtol, time_budget,
                                method=" over (q, theta)")
