"""Manipulator models: symbolic M(q, theta), C(q, dq, theta), G(q, theta) and an uncertainty box.

A model is immutable data plus named CasADi functions compiled once at construction. Symbolic
expressions (``SX``) stay available for the derivations of the quasi-steady state and the bounds;
numeric evaluation goes through the compiled functions.

Conventions: ``q``, ``dq`` are joint positions and velocities (n,), ``theta`` the physical
parameters (p,), ordered as ``theta_names``. Dynamics (paper eq. (1)):
``M(q) ddq + C(q, dq) dq + G(q) = tau + tau_d``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..errors import InputError

__all__ = ["Manipulator", "check_inertia_positive"]


def _as_vector(name: str, value, length: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (length,):
        raise InputError(name, f"expected {length} values, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise InputError(name, "values must be finite numbers")
    return arr


@dataclass(frozen=True, eq=False)
class Manipulator:
    """An n-DOF manipulator with uncertain parameters.

    Build it with :meth:`from_expressions` (or a factory such as
    :func:`dob_design.model.paper_two_link`), which checks the data and compiles the functions.

    Attributes
    ----------
    name : str
    n : int
        Degrees of freedom.
    theta_names : tuple of str
    theta_nominal, theta_actual : ndarray, shape (p,)
        Nominal parameters (used by the controller) and the "actual" plant used for validation.
    theta_box : ndarray, shape (p, 2)
        Lower and upper bounds of every parameter; contains the nominal values.
    q, dq, theta : casadi.SX
        Symbols the expressions are written in.
    M_expr, C_expr, G_expr : casadi.SX
        Symbolic inertia matrix, Coriolis matrix and gravity vector.
    M, C, G, N : casadi.Function
        Compiled ``M(q, theta)``, ``C(q, dq, theta)``, ``G(q, theta)`` and
        ``N(q, dq, theta) = C dq + G``.
    """

    name: str
    n: int
    theta_names: tuple[str, ...]
    theta_nominal: np.ndarray
    theta_box: np.ndarray
    theta_actual: np.ndarray
    q: ca.SX = field(repr=False)
    dq: ca.SX = field(repr=False)
    theta: ca.SX = field(repr=False)
    M_expr: ca.SX = field(repr=False)
    C_expr: ca.SX = field(repr=False)
    G_expr: ca.SX = field(repr=False)
    M: ca.Function = field(repr=False)
    C: ca.Function = field(repr=False)
    G: ca.Function = field(repr=False)
    N: ca.Function = field(repr=False)
    description: str = ""
    physical_bodies: tuple | None = None

    @classmethod
    def from_expressions(cls, name, q, dq, theta, M, C, G, theta_names, theta_nominal,
                         theta_box, theta_actual=None, description="", N=None,
                         physical_bodies=None):
        """Check the data and compile the model functions.

        Parameters
        ----------
        q, dq, theta : casadi.SX
            Column symbols of length n, n and p.
        M, C, G : casadi.SX
            Expressions of shape (n, n), (n, n), (n, 1) in those symbols.
        theta_names : sequence of str, length p
        theta_nominal : array_like, shape (p,)
        theta_box : array_like, shape (p, 2)
            ``[lo, hi]`` per parameter.
        theta_actual : array_like, shape (p,), optional
            Defaults to the nominal values.
        N : casadi.SX, optional
            ``C dq + G`` as an equal but cheaper expression (e.g. a recursive Newton-Euler
            pass); by default formed from C and G. The caller answers for the equality.
        physical_bodies : sequence of int, optional
            See the class attributes; the caller answers for the physics.
        """
        n = q.numel()
        p = theta.numel()
        if dq.numel() != n or M.shape != (n, n) or C.shape != (n, n) or G.shape != (n, 1):
            raise InputError("model", "M, C, G and the symbols have inconsistent sizes")
        names = tuple(str(s) for s in theta_names)
        if len(names) != p or len(set(names)) != p:
            raise InputError("theta_names", f"expected {p} distinct names, got {list(names)}")
        nominal = _as_vector("theta_nominal", theta_nominal, p)
        box = np.asarray(theta_box, dtype=float)
        if box.shape != (p, 2) or not np.all(np.isfinite(box)):
            raise InputError("theta_box", f"expected {p} finite [min, max] pairs")
        for i, nm in enumerate(names):
            lo, hi = box[i]
            if lo > hi:
                raise InputError(f"theta_box.{nm}", f"min {lo:g} is greater than max {hi:g}")
            if not lo <= nominal[i] <= hi:
                raise InputError(f"theta_nominal.{nm}",
                                 f"nominal {nominal[i]:g} lies outside its range [{lo:g}, {hi:g}]")
        actual = nominal.copy() if theta_actual is None else _as_vector("theta_actual", theta_actual, p)
        if physical_bodies is not None:
            physical_bodies = tuple(sorted({int(k) for k in physical_bodies}))
            if any(not 0 <= k < p for k in physical_bodies):
                raise InputError("physical_bodies", f"parameter indices must lie in [0, {p})")
        M = (M + M.T) / 2  # exact symmetry; a symbolic derivation may differ by rounding order
        N = ca.mtimes(C, dq) + G if N is None else N
        if N.shape != (n, 1):
            raise InputError("model", "N must be a column of n entries")
        funcs = dict(
            M=ca.Function("M", [q, theta], [M], ["q", "theta"], ["M"]),
            C=ca.Function("C", [q, dq, theta], [C], ["q", "dq", "theta"], ["C"]),
            G=ca.Function("G", [q, theta], [G], ["q", "theta"], ["G"]),
            N=ca.Function("N", [q, dq, theta], [N], ["q", "dq", "theta"], ["N"]),
        )
        model = cls(name=name, n=n, theta_names=names, theta_nominal=nominal, theta_box=box,
                    theta_actual=actual, q=q, dq=dq, theta=theta, M_expr=M, C_expr=C, G_expr=G,
                    description=description, physical_bodies=physical_bodies, **funcs)
        model._check_inertia()
        return model

    @property
    def n_theta(self) -> int:
        return len(self.theta_names)

    def N_expr(self):
        """Symbolic ``N(q, dq, theta) = C dq + G`` (the expression of the compiled ``N``)."""
        return self.N(self.q, self.dq, self.theta)

    def box_vertices(self) -> np.ndarray:
        """All 2^p vertices of the parameter box, shape (2^p, p); fixed parameters counted once."""
        axes = [np.unique(self.theta_box[i]) for i in range(self.n_theta)]
        grids = np.meshgrid(*axes, indexing="ij")
        return np.stack([g.reshape(-1) for g in grids], axis=1)

    def parameters(self, plant) -> np.ndarray:
        """Resolve ``"nominal"``, ``"actual"`` or a parameter vector to a vector of length p."""
        if isinstance(plant, str):
            if plant == "nominal":
                return self.theta_nominal.copy()
            if plant == "actual":
                return self.theta_actual.copy()
            raise InputError("plant", f"unknown plant {plant!r}; use 'nominal', 'actual' or values")
        return _as_vector("plant", plant, self.n_theta)

    def with_box(self, box, name=None) -> "Manipulator":
        """The same model with another uncertainty box."""
        return Manipulator.from_expressions(
            name or self.name, self.q, self.dq, self.theta, self.M_expr, self.C_expr, self.G_expr,
            self.theta_names, self.theta_nominal, box, self.theta_actual, self.description,
            N=self.N_expr(), physical_bodies=self.physical_bodies)

    def _check_inertia(self) -> None:
        check_inertia_positive(self)


def _g(x: float) -> str:
    return f"{x:.10g}"


def check_inertia_positive(model: Manipulator, box=None, evaluations: int = 16384,
                           max_vertices: int = 4096, plant=None) -> None:
    """M(q, theta) > 0 on the parameter box: the one positivity check of the input data (a
    model's construction and the problem files both call it; Assumption 1 is certified later,
    :func:`dob_design.bounds.lmi.assumption1_lmi`).

    Exact in theta when M is affine in theta (lambda_min is then concave, smallest at a vertex):
    the nominal parameters and every vertex of the box in the parameters M depends on (a seeded
    subset of ``max_vertices`` beyond that), each at seeded joint angles over a full turn
    (``evaluations`` in all; q = 0, the arm stretched out, among them); sampled in q.
    With ``plant`` (a parameter vector), that one plant instead of the box.

    Raises
    ------
    InputError
        ``theta_nominal`` when the nominal M is not positive definite at an angle sampled,
        ``theta_box`` when M is not at a box vertex (naming the vertex and the angles),
        ``plant`` when M is not at the plant given.
    """
    box = model.theta_box if box is None else np.asarray(box, dtype=float)
    rng = np.random.default_rng(0)
    free = np.array([j for j in range(model.n_theta) if box[j, 0] < box[j, 1]
                     and ca.depends_on(model.M_expr, model.theta[j])], dtype=int)
    if 2 ** free.size <= max_vertices:
        signs = np.array(np.meshgrid(*[[0, 1]] * free.size, indexing="ij")).reshape(
            free.size, -1) if free.size else np.zeros((0, 1), int)
    else:
        signs = rng.integers(0, 2, (free.size, max_vertices))
    V = np.repeat(model.theta_nominal[:, None], signs.shape[1] + 1, axis=1)
    V[free, 1:] = np.where(signs == 1, box[free, 1:2], box[free, 0:1])
    if plant is not None:
        V = np.asarray(plant, dtype=float).reshape(-1, 1)
    nv = V.shape[1]
    q_samples = max(8, evaluations // nv)
    Q = rng.uniform(-np.pi, np.pi, (model.n, q_samples))
    Q[:, 0] = 0.0  # the arm stretched out
    n = model.n
    M = np.array(model.M.map(nv * q_samples)(np.tile(Q, (1, nv)), np.repeat(V, q_samples, axis=1)))
    M = M.reshape(n, -1, n).transpose(1, 0, 2)
    if not np.all(np.isfinite(M)):
        raise InputError("theta_box", "the inertia matrix is not finite over the box")
    w = np.linalg.eigvalsh((M + M.transpose(0, 2, 1)) / 2)[:, 0]
    k = int(np.argmin(w))
    if w[k] <= 0:
        q = "[" + ", ".join(f"{x:.4g}" for x in Q[:, k % q_samples]) + "]"
        if plant is not None:
            raise InputError("plant", "the inertia matrix M(q, theta) of this plant is not "
                             f"positive definite (q = {q} rad): not a physical plant")
        if k < q_samples:
            raise InputError("theta_nominal", "the nominal inertia matrix M(q) is not positive "
                             f"definite (q = {q} rad)")
        where = ", ".join(f"{nm} = {_g(v)}" for nm, v in zip(model.theta_names,
                                                            V[:, k // q_samples]))
        raise InputError("theta_box", "the inertia matrix M(q, theta) is not positive "
                         f"definite at the box vertex {where} (q = {q} rad): the box holds "
                         "non-physical parameters; narrow it")
