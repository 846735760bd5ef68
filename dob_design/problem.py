"""A design problem: model, uncertainty, gains, reference, disturbance, initial condition, eps.

The embedded default is the paper's Section 4 example (:func:`paper_problem`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .closed_loop import PAPER_DQ0, PAPER_Q0, ClosedLoop
from .controller import make_controller, spd_matrix
from .errors import InputError
from .model import Manipulator, paper_two_link
from .signals import Signal, commensurate, disturbance as disturbance_by_name, paper_reference

__all__ = ["Problem", "paper_problem"]


@dataclass(frozen=True, eq=False)
class Problem:
    """Everything the certificate depends on.

    Attributes
    ----------
    model : Manipulator
    reference : Signal
        q_r(t) with three derivatives.
    disturbance : Signal
        tau_d(t) with one derivative.
    Kp, Kd : ndarray
        Outer-loop gains of (4).
    gamma : ndarray
        Observer gain Gamma (n x n, symmetric positive definite).
    q0, dq0 : ndarray
        Initial condition.
    eps : float
        Tracking tolerance of (2) [rad].
    observer_init : "zero" or "nominal"
        Initial state of the simplified DOB: eta(0) = 0 as in the paper, or the estimate of
        the nominal model, eta(0) = M_bar(q0)^-1 N_bar(q0, dq0) (the quasi-steady state of the
        nominal plant without disturbance), which keeps eta~(0), hence the level set, small
        when gravity is large.
    """

    model: Manipulator
    reference: Signal
    disturbance: Signal
    Kp: np.ndarray
    Kd: np.ndarray
    gamma: np.ndarray
    q0: np.ndarray
    dq0: np.ndarray
    eps: float = 0.1
    name: str = "problem"
    settings: dict = field(default_factory=dict)
    observer_init: str = "zero"

    def __post_init__(self):
        n = self.model.n
        object.__setattr__(self, "Kp", spd_matrix("Kp", self.Kp, n))
        object.__setattr__(self, "Kd", spd_matrix("Kd", self.Kd, n))
        object.__setattr__(self, "gamma", spd_matrix("gamma", self.gamma, n))
        for name in ("q0", "dq0"):
            v = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if v.size != n or not np.all(np.isfinite(v)):
                raise InputError(name, f"expected {n} finite values")
            object.__setattr__(self, name, v)
        eps = self.eps
        if not (isinstance(eps, (int, float)) and np.isfinite(eps) and eps > 0):
            raise InputError("eps", f"must be a positive number, got {eps!r}")
        if self.reference.n != n or self.reference.order < 3:
            raise InputError("reference", f"needs {n} components and three derivatives")
        if self.disturbance.n != n or self.disturbance.order < 1:
            raise InputError("disturbance", f"needs {n} components and one derivative")
        # frequencies as exact multiples of one base frequency: the loop repeats exactly
        ref, dist = commensurate(self.reference, self.disturbance)
        object.__setattr__(self, "reference", ref)
        object.__setattr__(self, "disturbance", dist)
        if self.observer_init not in ("zero", "nominal"):
            raise InputError("observer_init", f"must be 'zero' or 'nominal', got "
                             f"{self.observer_init!r}")

    @classmethod
    def from_file(cls, path) -> "Problem":
        """Read a problem file (TOML; ``dob-design init`` writes a commented template)."""
        from .problem_file import load_problem

        return load_problem(path)

    def with_(self, **changes) -> "Problem":
        """A copy with some fields replaced (validated again)."""
        return replace(self, **changes)

    @property
    def gamma_is_scalar(self) -> bool:
        g = self.gamma
        return bool(np.allclose(g, g[0, 0] * np.eye(self.model.n), rtol=0, atol=0))

    def observer_eta0(self) -> np.ndarray:
        """eta(0) of the simplified DOB (see ``observer_init``)."""
        if self.observer_init == "zero":
            return np.zeros(self.model.n)
        th = self.model.theta_nominal
        M_bar = np.array(self.model.M(self.q0, th))
        N_bar = np.array(self.model.N(self.q0, self.dq0, th)).ravel()
        return np.linalg.solve(M_bar, N_bar)

    def controller(self, name: str = "dob", mu: float = 1e-3, **options):
        """A controller of this problem's gains by CLI name."""
        if name == "dob":
            options.setdefault("eta0", self.observer_eta0())
        return make_controller(name, self.model.n, Kp=self.Kp, Kd=self.Kd, mu=mu,
                               gamma=self.gamma, **options)

    def closed_loop(self, controller, disturbance: Signal | None = None) -> ClosedLoop:
        return ClosedLoop.build(self.model, controller, self.reference,
                                self.disturbance if disturbance is None else disturbance)


def paper_problem(eps: float = 0.1, gamma=170.0, model: Manipulator | None = None) -> Problem:
    """The example of Section 4: 2-DOF arm, Kp = Kd = 2 I, Gamma = 170 I, eps = 0.1."""
    model = paper_two_link() if model is None else model
    return Problem(model=model, reference=paper_reference(),
                   disturbance=disturbance_by_name("sinusoid"), Kp=2 * np.eye(2),
                   Kd=2 * np.eye(2), gamma=gamma, q0=PAPER_Q0, dq0=PAPER_DQ0, eps=eps,
                   name="paper-2dof")
