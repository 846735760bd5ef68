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

__all__ = ["Manipulator"]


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

    @classmethod
    def from_expressions(cls, name, q, dq, theta, M, C, G, theta_names, theta_nominal,
                         theta_box, theta_actual=None, description=""):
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
        M = (M + M.T) / 2  # exact symmetry; a symbolic derivation may differ by rounding order
        N = ca.mtimes(C, dq) + G
        funcs = dict(
            M=ca.Function("M", [q, theta], [M], ["q", "theta"], ["M"]),
            C=ca.Function("C", [q, dq, theta], [C], ["q", "dq", "theta"], ["C"]),
            G=ca.Function("G", [q, theta], [G], ["q", "theta"], ["G"]),
            N=ca.Function("N", [q, dq, theta], [N], ["q", "dq", "theta"], ["N"]),
        )
        model = cls(name=name, n=n, theta_names=names, theta_nominal=nominal, theta_box=box,
                    theta_actual=actual, q=q, dq=dq, theta=theta, M_expr=M, C_expr=C, G_expr=G,
                    description=description, **funcs)
        model._check_inertia()
        return model

    @property
    def n_theta(self) -> int:
        return len(self.theta_names)

    def N_expr(self):
        """Symbolic ``N(q, dq, theta) = C dq + G``."""
        return ca.mtimes(self.C_expr, self.dq) + self.G_expr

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
            self.theta_names, self.theta_nominal, box, self.theta_actual, self.description)

    def _check_inertia(self, samples: int = 64) -> None:
        # Assumption 1 needs M > 0 on the box; a cheap seeded check catches bad data early.
        rng = np.random.default_rng(0)
        for th in (self.theta_nominal, *self.box_vertices()[:32]):
            for _ in range(max(1, samples // 32)):
                qv = rng.uniform(-np.pi, np.pi, self.n)
                w = np.linalg.eigvalsh(np.array(self.M(qv, th)))
                if w[0] <= 0:
                    raise InputError("theta_box", "the inertia matrix is not positive definite "
                                     f"at theta={np.round(th, 6).tolist()}, q={np.round(qv, 3).tolist()}")
