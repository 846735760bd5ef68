"""Stage 6 of the pipeline: the constants of Theorem 2, each sampled and certified.

For every constant two numbers are produced (:class:`Bound`):

* ``sampled``: the worst value actually attained at a feasible point (seeded vectorised sampling,
  multi-start IPOPT for kappa2, and the box centres visited by branch and bound), with the point;
* ``certified``: a sound enclosure over the whole domain (upper bound of a max, lower bound of a
  min) from interval branch and bound over the CasADi expression graph
  (:mod:`dob_design.bounds.interval`) with M^-1 M_bar enclosed by a preconditioned residual
  (:mod:`dob_design.bounds.inertia_ratio`), Rohn's vertex theorem for symmetric interval matrices, or
  vertex enumeration where the dependence is affine. ``None`` with a ``reason`` when it could not
  be certified.

Domains: joint angles range over the problem's joint ranges (``Problem.joint_ranges``; by default
a full turn [-pi - 1e-9, pi + 1e-9] per revolute joint, which covers every angle since M, C, G are
2 pi periodic in q; a narrowed range is valid only when the level set stays inside it, checked by
:func:`dob_design.problem.level_set_in_joint_ranges`), the parameters over their box, t over one common period of the reference and the disturbance, and
(e, eta~) over Omega_l = {e' P_e e + |eta~|^2 / 2 <= l}.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..lyapunov import ErrorLyapunov
from ..quasi_steady_state import QuasiSteadyState
from .parts import PartsJob, Tasks, objective, run_parts
from .inertia_ratio import AffineInRatio, RatioSingularValues
from ..rigorous import midrad
from ..rigorous.rounding import down, down_array, up, up_array
from .interval import IntervalFunction
from .interval import eig_lower as _eig_lower

__all__ = ["Bound", "consistent", "kappa1_bound", "kappa3_bound", "inertia_ratio_norm_bound",
           "delta_eta_bound", "vertex_norm_bound", "theorem1_kappa3_bound", "theorem1_matrix", "matrix_min_eig_bound",
           "inverse_norm_bound", "inverse_norm_from_sigma", "sigma_target"]


@dataclass(repr=False)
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
    #: the branch and bound's partition for an independent checker (not part of to_json:
    #: the certificate writes it to a sidecar file, :mod:`dob_design.proof`)
    partition: dict | None = field(default=None, repr=False, compare=False)

    @property
    def gap(self) -> float | None:
        """Relative gap |certified - sampled| / |sampled| (None if not certified)."""
        if self.certified is None or self.sampled == 0:
            return None
        return abs(self.certified - self.sampled) / abs(self.sampled)

    def to_json(self) -> dict:
        return {"kind": self.kind, "sampled": self.sampled, "certified": self.certified,
                "method": self.method,
                "gap": self.gap, "reason": self.reason, "worst_case": self.worst_case,
                "time_s": self.time_s, **self.details}

    #: keys of :meth:`to_json` that are not details (``gap`` is derived)
    _JSON_KEYS = ("kind", "sampled", "certified", "method", "gap", "reason", "worst_case",
                  "time_s")

    @classmethod
    def from_json(cls, name: str, data: dict) -> "Bound":
        """The bound ``name`` from its :meth:`to_json` data (the inverse of :meth:`to_json`)."""
        return cls(name, data["kind"], data["sampled"], data["certified"], data["method"],
                   data["worst_case"], data.get("reason"), data.get("time_s", 0.0),
                   {k: v for k, v in data.items() if k not in cls._JSON_KEYS})

    def __repr__(self) -> str:
        from ..display import bound_repr

        return bound_repr(self)

    def _repr_html_(self) -> str:
        from ..display import bound_html

        return bound_html(self)


def initial_splits(labels, total: int = 4096, lo=None, hi=None) -> list[int]:
    """A uniform starting grid of about ``total`` cells over the joint angles for a full turn
    each (the root box is too wide in q for interval arithmetic to say anything; the parameters
    enter affinely and are split by the branch and bound where needed). With the domain
    ``lo``, ``hi`` a joint range narrower than a full turn gets proportionally fewer cells (the
    same cell width), so that a narrowed range does not spend the work budget on a finer grid."""
    dq = sum(kind == "q" for kind, _ in labels)
    k = max(1, int(round(total ** (1 / max(1, dq)))))
    out = []
    for i, (kind, _) in enumerate(labels):
        if kind != "q":
            out.append(1)
        elif lo is None or hi is None:
            out.append(k)
        else:
            share = min(1.0, (hi[i] - lo[i]) / (2 * np.pi))
            out.append(max(1, int(np.ceil(k * share - 1e-6))))
    return out


def _sensitivity(mf, X: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Median over the points X (d, N) of ||dS/dx_i||_F per free variable (central differences):
    steers the split dimension of the branch and bound (split the variable of largest
    sensitivity * width), never the bound itself."""
    out = []
    for i in np.flatnonzero(free):
        h = 1e-6 * (mf.hi[i] - mf.lo[i])
        Xp, Xm = X.copy(), X.copy()
        Xp[i] += h
        Xm[i] -= h
        dS = (mf.values(Xp) - mf.values(Xm)) / (2 * h)
        out.append(float(np.median(np.linalg.norm(dS, axis=(1, 2)))))
    out = np.array(out)
    return np.where(np.isfinite(out) & (out > 0), out, out[np.isfinite(out)].max(initial=1.0))


def _min_eig_setup(mf, vertex_theta: bool) -> dict:
    """The variables and the objective of :func:`matrix_min_eig_bound` over the matrix ``mf``:
    ``V`` (the parameter-box vertices, (p, nv)), ``free`` (the variables split), ``vertex``,
    and ``upper``, ``attained`` of the branch and bound (the minimum maximised negated)."""
    is_theta = np.array([k == "theta" for k, _ in mf.labels], bool)
    vertex = vertex_theta and bool(is_theta.any())
    if vertex:
        axes = [np.array([mf.lo[i], mf.hi[i]]) for i in np.flatnonzero(is_theta)]
        V = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")])  # (p, nv)
    else:
        V = np.zeros((0, 1))
    nv = V.shape[1]
    free = ~is_theta if vertex else np.ones_like(is_theta)

    def full(Y):  # (free variables; vertex index cell) (f + 1, N) -> all variables (d, N)
        X = np.empty((mf.lo.size, Y.shape[1]))
        X[free] = Y[:-1]
        if vertex:
            X[is_theta] = V[:, np.clip(np.floor(Y[-1]).astype(int), 0, nv - 1)]
        return X

    def lower(L, H):
        lo, hi = mf.interval(full(L), _with_free(L, H))
        ok = np.isfinite(lo).all(axis=(1, 2)) & np.isfinite(hi).all(axis=(1, 2))
        lb = np.full(ok.size, -np.inf)
        if ok.any():
            lb[ok] = _eig_lower(*midrad.from_bounds(lo[ok], hi[ok]))
        return lb

    def _with_free(L, H):  # the upper corner of the free variables, the same vertex as L
        return full(np.vstack([H[:-1], L[-1:]]))

    def attained(L, H):
        X = full((L + H) / 2)
        return -np.linalg.eigvalsh(mf.values(X))[:, 0], X

    return {"V": V, "free": free, "vertex": vertex, "upper": lambda L, H: -lower(L, H),
            "attained": attained}


def ratio_matrix(model, spec: tuple):
    """The symmetric matrix of a matrix branch and bound from plain data (what a cluster's
    worker rebuilds it from): ``("kappa3", Gamma, joint_ranges)`` sym(Gamma M^-1 M_bar),
    ``("theorem1", Gamma_zeta, Gamma_chi, alpha, joint_ranges)`` the matrix of Theorem 1
    (:func:`theorem1_matrix`), ``("M", sign, joint_ranges)`` sign M (Assumption 1)."""
    from .inertia_ratio import ModelMatrix

    kind, *args = spec
    if kind == "kappa3":
        G = ca.DM(np.asarray(args[0], dtype=float))
        return AffineInRatio(model, lambda R: (ca.mtimes(G, R) + ca.mtimes(G, R).T) / 2,
                             "kappa3_matrix", joint_ranges=args[1])
    if kind == "theorem1":
        import types

        fq = types.SimpleNamespace(problem=types.SimpleNamespace(model=model),
                                   gamma_zeta=np.asarray(args[0], dtype=float),
                                   gamma_chi=np.asarray(args[1], dtype=float))
        return AffineInRatio(model, lambda R: theorem1_matrix(fq, float(args[2]), R),
                             "theorem1_kappa3", joint_ranges=args[3])
    plus = float(args[0]) > 0
    return ModelMatrix(model, model.M_expr if plus else -model.M_expr, "M" if plus else "-M",
                       args[1])


def _spec_key(spec) -> tuple:
    return tuple(np.asarray(a, dtype=float).tobytes() if a is not None and not isinstance(
        a, str) else a for a in spec)


def _matrix_task(task):
    """(upper, attained) of a task of :func:`matrix_min_eig_bound` or
    :func:`inverse_norm_bound` (:func:`~dob_design.bounds.parts.part_task`), rebuilt from the
    problem on a cluster."""
    def rebuild(t):
        from ..engine import problem_from_bytes

        model = problem_from_bytes(t["problem"]).model
        if t["kind"] == "inverse_norm":
            return _inverse_norm_objective(RatioSingularValues(model, t["Q"], t["joint_ranges"]),
                                           t["sens"], t["best"])
        s = _min_eig_setup(ratio_matrix(model, t["spec"]), t["vertex_theta"])
        return s["upper"], s["attained"]

    def key(t):
        if t["kind"] == "inverse_norm":
            return ("inverse_norm", t["Q"].tobytes(), _spec_key((t["joint_ranges"],)),
                    t["sens"].tobytes(), t["best"])
        return ("min_eig", _spec_key(t["spec"]), t["vertex_theta"])
    return objective(task, key, rebuild)


def _matrix_parts(tasks, upper, attained, lo, hi, grid, rtol, max_boxes, incumbent, label,
                  scale=None, split=None, **data):
    """A matrix branch and bound in fixed sub-domains (:mod:`dob_design.bounds.parts`; a
    cluster's task rebuilds it from ``data``, in this process when there is none): the
    :func:`~dob_design.bounds.parts.run_parts` result."""
    tasks = Tasks() if tasks is None else tasks
    if tasks.remote and not data:
        tasks = dataclasses.replace(tasks, engine=None)
    common = {**tasks.carry(_matrix_task, upper, attained, **data), "rtol": rtol,
              "batch": 1024, "scale": scale, "attain_fraction": 1.0, "incumbent": incumbent,
              "record": True}
    if split is not None:
        common["split"] = split
    job = PartsJob(common, lo, hi, [int(g) for g in grid], tasks.count(max_boxes), max_boxes,
                   label=label, axes=None, group="matrix branch and bound")
    return run_parts([job], tasks.engine)[0]


def matrix_min_eig_bound(name, mf: AffineInRatio, rng, samples, rtol, max_boxes,
                         vertex_theta=False, method="", spec: tuple | None = None,
                         tasks: Tasks | None = None) -> Bound:
    """min over the domain of lambda_min(S) of a symmetric matrix expression S(q, theta),
    sampled and certified by branch and bound with Rohn's rule (:func:`_eig_lower`) per box.

    With ``vertex_theta`` the parameters are not split but enumerated at the vertices of their
    box (valid when the minimum over the box is attained at a vertex; the caller proves it):
    the vertex index is one more (unsplit) dimension of the branch and bound, so a vertex whose
    values stay far above the minimum is pruned on a coarse grid of the joint angles.  The
    search runs in the fixed sub-domains of ``tasks`` (:class:`~dob_design.bounds.parts.Tasks`;
    on a cluster only with ``spec``, the :func:`ratio_matrix` of ``mf``, in this process
    without it).
    """
    start = time.perf_counter()
    st = _min_eig_setup(mf, vertex_theta)
    V, free, vertex = st["V"], st["free"], st["vertex"]
    nv = V.shape[1]
    Xs = mf.samples(rng, samples)
    vals = np.linalg.eigvalsh(mf.values(Xs))[:, 0]
    k = int(np.argmin(vals))
    labels = [lb for lb, f in zip(mf.labels, free) if f]
    scale = np.append(_sensitivity(mf, Xs[:, np.argsort(vals)[:200]], free), 0.0)
    grid = initial_splits(labels, max(64, 4096 // nv), mf.lo[free], mf.hi[free]) + [nv]
    lo, hi = np.append(mf.lo[free], 0.0), np.append(mf.hi[free], float(nv))
    data = {} if spec is None else {"kind": "min_eig", "spec": spec,
                                    "vertex_theta": bool(vertex_theta)}
    res, info = _matrix_parts(tasks, st["upper"], st["attained"], lo, hi, grid, rtol, max_boxes,
                              (-vals[k], Xs[:, k]), name, scale=scale,
                              split=np.append(np.ones(int(free.sum()), bool), False), **data)
    if -res.best < vals[k]:
        sampled, pt = -res.best, res.best_point
    else:
        sampled, pt = float(vals[k]), Xs[:, k]
    certified = min(-res.upper, sampled)
    partition = {"objective": "min_eig", "lo": lo, "hi": hi, "grid": list(grid),
                 "labels": [list(lb) for lb in labels] + [["vertex", "index"]],
                 "vertices": V, "vertex_dims": [i for k, i in mf.labels if k == "theta"] if vertex
                 else [], "free": free, "domain": (mf.lo, mf.hi),
                 "parts": res.partition["parts"]}
    return Bound(name, "min", sampled, certified,
                 f"interval branch and bound ({mf.describe()}) with Rohn's vertex theorem "
                 "for the symmetric interval matrix" + method,
                 mf.point(pt), time_s=time.perf_counter() - start,
                 details={"boxes": res.boxes, "max_boxes": res.max_boxes,
                          "converged": res.converged, "note": res.note(),
                          "sub_domains": info},
                 partition=partition)


def inverse_norm_from_sigma(sigma_lo: float, scale: float = 1.0) -> float:
    """``scale / sigma_lo`` rounded up: the certified inverse norm from a proved lower bound of
    sigma_min (``scale``: a proved upper bound of ``||W Q||``, 1 for ``||R||``)."""
    return up(scale / sigma_lo)


def sigma_target(certified: float, scale: float = 1.0) -> float:
    """The sigma_min every leaf must reach for the inverse norm ``certified``: ``scale /
    certified`` rounded down (the inverse of :func:`inverse_norm_from_sigma`)."""
    return down(scale / certified)


def _inverse_norm_objective(sv: RatioSingularValues, sens: np.ndarray, best: float):
    """(upper, attained) of :func:`inverse_norm_bound`: -sigma_min bounded from above, with
    split scores from the sensitivities ``sens`` and the smallest sampled sigma ``best``."""
    is_q = np.array([kind == "q" for kind, _ in sv.labels])

    def upper(L, H):  # of -sigma_min^2 ... as -sigma lower bound, with split scores
        lb = sv.lower_sq(L, H)
        w = (H - L) * sens[:, None]
        scores = np.where(is_q[:, None], w, w**2 / (2 * best))
        return -down_array(np.sqrt(np.maximum(lb, 0.0))), scores

    def attained(L, H):
        C = (L + H) / 2
        return -np.linalg.svd(sv.values(C), compute_uv=False)[:, -1], C
    return upper, attained


def inverse_norm_bound(name, model, Q: np.ndarray, rng, samples, rtol, max_boxes,
                       what: str, joint_ranges=None, scale: float = 1.0,
                       tasks: Tasks | None = None) -> Bound:
    """max over (q, theta) of ``scale ||N^-1||_2 = scale / min sigma_min(N)``, N = M_bar^-1 M Q,
    sampled and certified by branch and bound with
    :class:`~dob_design.bounds.inertia_ratio.RatioSingularValues` (needs M affine in theta);
    q over ``joint_ranges`` (a full turn per joint by default).  ``scale`` is a proved upper
    bound of ``||W Q||`` when the constant is ``||W T^-1|| <= ||W Q|| ||(T Q)^-1||`` (kappa1),
    1 for ``||T^-1||``.  The search runs in the fixed sub-domains of ``tasks``
    (:class:`~dob_design.bounds.parts.Tasks`; ``model`` is ``tasks.problem.model``)."""
    start = time.perf_counter()
    if not affine_in_theta(model, model.M_expr):
        return Bound(name, "max", np.nan, None, "none", {},
                     reason="M is not affine in theta for this model")
    sv = RatioSingularValues(model, Q, joint_ranges)
    free = np.ones(sv.lo.size, bool)
    sigma = lambda X: np.linalg.svd(sv.values(X), compute_uv=False)[:, -1]
    Xs = sv.samples(rng, samples)
    vals = sigma(Xs)
    k = int(np.argmin(vals))
    sens = _sensitivity(sv, Xs[:, np.argsort(vals)[:200]], free)
    best = max(float(vals[k]), 1e-12)
    grid = initial_splits(sv.labels, 4096, sv.lo, sv.hi)
    res, info = _matrix_parts(
        tasks, *_inverse_norm_objective(sv, sens, best), sv.lo, sv.hi, grid, rtol, max_boxes,
        (-vals[k], Xs[:, k]), name, kind="inverse_norm", Q=np.asarray(Q, dtype=float),
        joint_ranges=None if joint_ranges is None else np.asarray(joint_ranges, dtype=float),
        sens=sens, best=best)
    if -res.best < vals[k]:
        s_min, pt = -res.best, res.best_point
    else:
        s_min, pt = float(vals[k]), Xs[:, k]
    s_lo = min(-res.upper, s_min)
    certified, reason = None, None
    if s_lo > 0:
        certified = inverse_norm_from_sigma(s_lo, scale)
    else:
        reason = f"no positive lower bound of sigma_min({what}) within the work budget"
    return Bound(name, "max", 1.0 / s_min, certified,
                 f"1 / min sigma_min({what}) by interval branch and bound ({sv.describe()})",
                 sv.point(pt), reason=reason, time_s=time.perf_counter() - start,
                 details={"boxes": res.boxes, "max_boxes": res.max_boxes,
                          "converged": res.converged,
                          "sigma_min": {"sampled": s_min, "certified": s_lo},
                          "note": res.note(), "sub_domains": info},
                 partition={"objective": "inverse_norm", "lo": sv.lo, "hi": sv.hi,
                            "grid": list(grid), "labels": [list(lb) for lb in sv.labels],
                            "Q": np.asarray(Q, dtype=float), "theta_offsets": True,
                            "scale": float(scale), "parts": res.partition["parts"]})


def affine_in_theta(model, expr) -> bool:
    """Whether ``expr`` is affine in the model's parameters theta (its Jacobian in theta does
    not depend on theta): then a bound over the parameter box is attained at its vertices."""
    return not ca.depends_on(ca.jacobian(ca.vec(expr), model.theta), model.theta)


def inertia_ratio(model) -> ca.SX:
    """``M(q, theta)^-1 M(q, theta_nominal)`` in the model's symbols, the matrix behind kappa1,
    kappa3 and alpha1, alpha2 (symbolic; the bounds enclose it by
    :class:`~dob_design.bounds.inertia_ratio.InertiaRatioEnclosure`)."""
    M_bar = ca.substitute(model.M_expr, model.theta, ca.DM(model.theta_nominal))
    return ca.solve(model.M_expr, M_bar)


def kappa1_bound(qss: QuasiSteadyState, lyap: ErrorLyapunov, rng, samples=20000, rtol=5e-3,
                 max_boxes=1_000_000, tasks: Tasks | None = None) -> Bound:
    """kappa1 = max over q, theta of ||2 P_e B||, B = [0; -M^-1 M_bar].

    With W = 2 P_e[:, n:] ~ U S V' (float thin SVD; W has full column rank since P_e > 0),
    Q = V S^-1 (the float matrix) and T = M_bar^-1 M: ``||W M^-1 M_bar|| = ||W T^-1|| <=
    ||W Q|| / sigma_min(T Q)`` (T Q nonsingular makes Q so; ``W T^-1 = (W Q)(T Q)^-1``), with
    ``||W Q||`` (about 1) bounded in midpoint-radius arithmetic.  ``tasks``: as
    :func:`inverse_norm_bound`.
    """
    model, n = qss.problem.model, qss.problem.model.n
    W = 2 * lyap.P_e[:, n:]  # exact (a power-of-two scaling)
    _, S, Vt = np.linalg.svd(W, full_matrices=False)
    Q = Vt.T / S[None, :]
    scale = float(midrad.spectral_norm_upper_batch(midrad.matmul(midrad.exact(W),
                                                                 midrad.exact(Q))))
    return inverse_norm_bound("kappa1", model, Q, rng, samples, rtol,
                              max_boxes, "M_bar^-1 M V S^-1", qss.problem.joint_ranges,
                              scale=scale, tasks=tasks)


def inertia_ratio_norm_bound(model, rng, samples=20000, rtol=5e-3, max_boxes=1_000_000,
                             name="norm_Minv_Mbar", joint_ranges=None,
                             tasks: Tasks | None = None) -> Bound:
    """max over q, theta of ||M^-1 M_bar|| = 1 / min sigma_min(M_bar^-1 M) (spectral norm;
    alpha1 of Theorem 1); q over ``joint_ranges`` (pass ``problem.joint_ranges``; a full turn
    per joint by default, valid for every problem); ``tasks``: as :func:`inverse_norm_bound`."""
    return inverse_norm_bound(name, model, np.eye(model.n), rng, samples, rtol, max_boxes,
                              "M_bar^-1 M", joint_ranges, tasks=tasks)


def kappa3_bound(qss: QuasiSteadyState, rng, samples=20000, rtol=1e-3, max_boxes=1_000_000,
                 gamma=None, tasks: Tasks | None = None) -> Bound:
    """kappa3 = min over q, theta of lambda_min of the symmetric part of Gamma M^-1 M_bar.

    (The quadratic form eta~' Gamma M^-1 M_bar eta~ is what the proof bounds; the eigenvalues of
    the non-symmetric Gamma M^-1 M_bar do not bound it.)  ``tasks``: as
    :func:`matrix_min_eig_bound`.
    """
    model = qss.problem.model
    jr = qss.problem.joint_ranges
    spec = ("kappa3", np.asarray(qss.problem.gamma if gamma is None else gamma, dtype=float),
            None if jr is None else np.asarray(jr, dtype=float))
    mf = ratio_matrix(model, spec)
    # With w = M^-1 M_bar x, S >= k I  <=>  sym(M M_bar^-1 Gamma) - k M M_bar^-2 M >= 0, which is
    # operator concave in theta when M is affine in theta: the minimum sits at a box vertex.
    vertex = affine_in_theta(model, model.M_expr)
    return matrix_min_eig_bound(
        "kappa3", mf, rng, samples, rtol, max_boxes, vertex_theta=vertex,
        method=" over q, at the vertices of the parameter box (concavity in theta)" if vertex
        else " over (q, theta)", spec=spec, tasks=tasks)


def vertex_norm_bound(name: str, model, expr: ca.SX, what: str) -> Bound:
    """max over the parameter box of ||expr(theta)|| for an expression affine in theta.

    Its norm is convex in theta, so the maximum over the box is attained at a vertex:
    enumerating the vertices is exact.  The certified value encloses the exact norms: expr at
    each vertex by the interval evaluator of :mod:`~dob_design.bounds.interval` on degenerate
    boxes, the norm of the componentwise magnitudes rounded upward
    (:mod:`dob_design.rigorous.rounding`); ``sampled`` is the float evaluation.
    """
    start = time.perf_counter()
    if not affine_in_theta(model, expr):
        return Bound(name, "max", np.nan, None, "none", {},
                     reason=f"{what} is not affine in theta for this model")
    f = ca.Function(name, [model.theta], [ca.densify(expr)])
    V = model.box_vertices().T
    vals = np.linalg.norm(np.array(f.map(V.shape[1])(V)), axis=0)
    k = int(np.argmax(vals))
    try:
        lo, hi = IntervalFunction(f)([V], [V])[0]
    except ValueError as exc:  # an operation without an interval extension
        return Bound(name, "max", float(vals[k]), None, "none", {"theta": V[:, k].tolist()},
                     reason=f"{what} cannot be enclosed: {exc}")
    mag = np.maximum(np.abs(lo), np.abs(hi))
    sq = np.zeros(mag.shape[1])
    for row in mag:
        sq = up_array(sq + up_array(row * row))
    cert = float(up_array(np.sqrt(sq)).max())
    return Bound(name, "max", float(vals[k]), cert if np.isfinite(cert) else None,
                 f"vertex enumeration ({what} affine in theta, its norm convex; vertex values "
                 "enclosed by interval arithmetic, norm rounded up)",
                 {"theta": V[:, k].tolist()},
                 reason=None if np.isfinite(cert) else f"{what}: no finite enclosure",
                 time_s=time.perf_counter() - start)


def delta_eta_bound(qss: QuasiSteadyState, e0: np.ndarray, t0: float = 0.0,
                    eta0=None) -> Bound:
    """delta_eta = max over the parameter box of ||eta~(0)|| = ||eta(0) - eta*(0)|| (exact),
    eta(0) = ``eta0`` (zero, the paper's start, by default)."""
    eta_star0 = ca.substitute(qss.eta_star_closed, ca.vertcat(qss.t, qss.e),
                              ca.vertcat(t0, e0))
    eta0 = np.zeros(qss.problem.model.n) if eta0 is None else np.asarray(eta0, dtype=float)
    return vertex_norm_bound("delta_eta", qss.problem.model, ca.DM(eta0) - eta_star0,
                             "eta~(0) = eta(0) - eta*(0)")


def theorem1_matrix(fqss, alpha, R=None) -> ca.SX:
    """-(P_psi A_psi + A_psi' P_psi)/2 of Theorem 1; alpha may be symbolic.

    A_psi = [[-Gz, -R], [-(Gz - Gc) Gz, -Gz R]], R = M^-1 M_bar (tested against the derived
    Jacobian of the fast dynamics), P_psi = diag(I, alpha I). In (q, theta) by default, or in a
    given (symbolic) R.
    """
    model = fqss.problem.model
    n = model.n
    Gz, Gc = fqss.gamma_zeta, fqss.gamma_chi
    R = inertia_ratio(model) if R is None else R
    A = ca.vertcat(ca.horzcat(-ca.DM(Gz), -R),
                   ca.horzcat(-ca.DM((Gz - Gc) @ Gz), -ca.mtimes(ca.DM(Gz), R)))
    P = ca.diag(ca.vertcat(ca.SX.ones(n), alpha * ca.SX.ones(n)))
    PA = ca.mtimes(P, A)
    return -(PA + PA.T) / 2


def theorem1_kappa3_bound(fqss, alpha: float, rng, samples=20000, rtol=0.02,
                          max_boxes=1_000_000, tasks: Tasks | None = None) -> Bound:
    """kappa3 of Theorem 1: min over q, theta of lambda_min(-(P_psi A_psi + A_psi' P_psi)/2)
    (``tasks``: as :func:`matrix_min_eig_bound`)."""
    jr = fqss.problem.joint_ranges
    spec = ("theorem1", np.asarray(fqss.gamma_zeta, dtype=float),
            np.asarray(fqss.gamma_chi, dtype=float), float(alpha),
            None if jr is None else np.asarray(jr, dtype=float))
    return matrix_min_eig_bound("kappa3", ratio_matrix(fqss.problem.model, spec), rng, samples,
                                rtol, max_boxes, method=" over (q, theta)", spec=spec,
                                tasks=tasks)


def consistent(bound: Bound) -> Bound:
    """Withdraw a certified value that is not finite or lies on the wrong side of an attained
    one (a bug or an exhausted budget, never a bound)."""
    if bound.certified is None:
        return bound
    if not math.isfinite(bound.certified):
        bound.reason = (f"the enclosure is unbounded ({bound.certified}) after "
                        f"{bound.details.get('boxes', '?')} boxes: the work budget did not "
                        "suffice")
        bound.certified = None
        return bound
    if not math.isfinite(bound.sampled):
        bound.reason = "no value was attained at a feasible point, so nothing checks the bound"
        bound.certified = None
        return bound
    wrong = (bound.certified < bound.sampled if bound.kind == "max"
             else bound.certified > bound.sampled)
    if wrong:
        bound.reason = (f"certified value {bound.certified:.6g} is not an enclosure of the "
                        f"attained value {bound.sampled:.6g}")
        bound.certified = None
    return bound
