"""A design problem: model, uncertainty, gains, reference, disturbance, initial condition, eps.

The embedded default is the paper's Section 4 example (:func:`paper_problem`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .closed_loop import PAPER_DQ0, PAPER_Q0, ClosedLoop
from .controller import make_controller, spd_matrix
from .errors import InputError
from .implementation.spec import Implementation
from .rigorous.rounding import down, up, up_sum as _sum_up
from .model import Manipulator, paper_two_link
from .model.joints import FULL_TURN_MARGIN, is_full_turn, is_periodic, joint_ranges as _joint_ranges
from .signals import Signal, commensurate, disturbance as disturbance_by_name, paper_reference

__all__ = ["Problem", "paper_problem", "level_set_in_joint_ranges"]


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
    joint_ranges : ndarray, shape (n, 2)
        [lo, hi] of every joint angle [rad] over which kappa1, kappa3, ||M^-1 M_bar|| and
        Assumption 1 are taken; a full turn [-pi - 1e-9, pi + 1e-9] per joint by default (see
        :mod:`dob_design.model.joints`). A narrower range is only used by a certificate when
        the level set keeps every joint inside it (:func:`level_set_in_joint_ranges`).
    implementation : Implementation
        Control rate, measurement-error bounds and torque limits (all optional; see
        :mod:`dob_design.implementation`).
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
    joint_ranges: np.ndarray | None = None
    implementation: Implementation = field(default_factory=Implementation)

    def __post_init__(self):
        n = self.model.n
        impl = Implementation() if self.implementation is None else self.implementation
        if not isinstance(impl, Implementation):
            raise InputError("implementation", "expected a dob_design.implementation."
                             f"Implementation, got {type(impl).__name__}")
        try:
            object.__setattr__(self, "implementation", impl.validated(n))
        except InputError as exc:
            raise InputError(f"implementation.{exc.field}", exc.problem) from None
        object.__setattr__(self, "joint_ranges", _joint_ranges(self.joint_ranges, n))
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


def reference_range(signal: Signal) -> np.ndarray | None:
    """Per joint, [lo, hi] containing q_r(t) for every t: offset -+ the sum of the amplitudes of
    its sinusoids (rounded outward); None when the signal is not a sum of sinusoids."""
    if not signal.components and not signal.offset:
        return None
    offset = np.asarray(signal.offset if signal.offset else [0.0] * signal.n, dtype=float)
    out = np.empty((signal.n, 2))
    for j in range(signal.n):
        amp = _sum_up([abs(c.amplitude) for c in signal.components if c.joint == j])
        hi, lo = offset[j] + amp, offset[j] - amp
        out[j] = lo - abs(lo) * 2.0**-51 - 2.0**-1074, hi + abs(hi) * 2.0**-51 + 2.0**-1074
    return out


def inverse_diagonal_upper(P: np.ndarray) -> np.ndarray:
    """Upper bounds of the diagonal of P^-1 for a symmetric positive definite P.

    With X ~ P^-1 from floating point and E = I - P X, ||E||_2 <= eta < 1 gives
    P^-1 = X (I - E)^-1, so |P^-1 - X|_ii <= ||X||_2 eta / (1 - eta); E and the norms are
    enclosed in midpoint-radius arithmetic (:mod:`dob_design.rigorous.midrad`), every scalar
    step rounded up; inf where eta < 1/2 is not proved.
    """
    from .rigorous import midrad
    from .rigorous.rounding import down, up, up_array

    m = P.shape[0]
    try:
        X = np.linalg.inv(P)
    except np.linalg.LinAlgError:  # singular in floating point: nothing proved
        return np.full(m, np.inf)
    X = (X + X.T) / 2
    E = midrad.sub(midrad.exact(np.eye(m)), midrad.matmul(midrad.exact(P), midrad.exact(X)))
    eta = float(midrad.spectral_norm_upper_batch(E))
    if not eta < 0.5:
        return np.full(m, np.inf)
    extra = up(up(float(midrad.spectral_norm_upper_batch(midrad.exact(X))) * eta)
               / down(1 - eta))
    return up_array(np.diag(X) + extra)


def level_set_in_joint_ranges(problem: Problem, P_e: np.ndarray, l: float) -> dict:
    """Whether the closed loop stays inside the joint ranges of ``problem`` on the level set.

    The constants are taken over ``problem.joint_ranges``; a narrowed range is only valid if the
    closed loop cannot leave it. On Omega_l, e' P_e e <= l, so |e1_i| <= r_i =
    sqrt(l (P_e^-1)_ii), and q = q_r(t) - e1 lies in [min q_r_i - r_i, max q_r_i + r_i], with
    min/max q_r_i bounded by offset -+ the amplitudes of its sinusoids. A joint whose range is a
    full turn needs no check when M is proved 2 pi periodic in q
    (:func:`~dob_design.model.joints.is_periodic`; otherwise every joint is checked). All bounds
    are rounded outward.

    Parameters
    ----------
    problem : Problem
    P_e : ndarray, shape (2n, 2n)
        The Lyapunov matrix of V = e' P_e e + ...
    l : float
        The level of the invariant set Omega_l (e' P_e e <= l on it).

    Returns
    -------
    dict
        ``{"ok": bool, "reason": str | None, "joints": [per joint {"joint", "range",
        "full_turn", "q_r", "r", "reach"}]}``; ``reason`` names the first joint the level set
        leaves.
    """
    n = problem.model.n
    periodic = is_periodic(problem.model)
    full = is_full_turn(problem.joint_ranges) & periodic
    rows = [{"joint": i + 1, "range": problem.joint_ranges[i].tolist(),
             "full_turn": bool(full[i]), "q_r": None, "r": None, "reach": None}
            for i in range(n)]
    out = {"ok": True, "reason": None, "joints": rows,
           "method": "q = q_r - e1, |e1_i| <= sqrt(l (P_e^-1)_ii) on e' P_e e <= l, q_r within "
                     "offset -+ sum of amplitudes; a full turn needs no check when M is 2 pi "
                     f"periodic (full turn = [-pi - {FULL_TURN_MARGIN:g}, pi + "
                     f"{FULL_TURN_MARGIN:g}])", "periodic": periodic}
    if full.all():
        return out
    qr = reference_range(problem.reference)
    l = float(l)
    if qr is None or not (np.isfinite(l) and l >= 0):
        out["ok"] = False
        out["reason"] = ("the reference is not a sum of sinusoids, so its range is not bounded"
                         if qr is None else f"the level l = {l!r} is not a finite number")
        return out
    diag = inverse_diagonal_upper(np.asarray(P_e, dtype=float))[:n]
    for i in range(n):
        r = up(math.sqrt(up(l * diag[i]))) if np.isfinite(diag[i]) else math.inf
        lo, hi = down(qr[i, 0] - r), up(qr[i, 1] + r)
        rows[i].update(q_r=qr[i].tolist(), r=float(r), reach=[float(lo), float(hi)])
        if full[i]:
            continue
        a, b = problem.joint_ranges[i]
        if out["ok"] and not (a <= lo and hi <= b):
            out["ok"] = False
            where = lo if lo < a else hi
            out["reason"] = (f"the level set reaches q_{i + 1} = {where:.6g} rad, outside the "
                             f"joint range [{a:.6g}, {b:.6g}] of joint {i + 1} (q_r in "
                             f"[{qr[i, 0]:.6g}, {qr[i, 1]:.6g}], |e1_{i + 1}| <= {r:.4g} on "
                             "the level set)")
    return out


#: The implementation the default problem file states for the paper's arm (the paper gives
#: none): 1 kHz, 20-bit encoders with dq by the backward difference, 150 and 60 N m.
PAPER_IMPLEMENTATION = Implementation(rate=1000.0, counts=2.0**20, differentiation="backward",
                                      torque_limits=[150.0, 60.0])


def paper_problem(eps: float = 0.1, gamma=170.0, model: Manipulator | None = None,
                  implementation: Implementation | None = PAPER_IMPLEMENTATION) -> Problem:
    """The example of Section 4: 2-DOF arm, Kp = Kd = 2 I, Gamma = 170 I, eps = 0.1, with the
    implementation of the default problem file (``implementation=None``: continuous time,
    exact measurements, no limits)."""
    model = paper_two_link() if model is None else model
    return Problem(model=model, reference=paper_reference(),
                   disturbance=disturbance_by_name("sinusoid"), Kp=2 * np.eye(2),
                   Kd=2 * np.eye(2), gamma=gamma, q0=PAPER_Q0, dq0=PAPER_DQ0, eps=eps,
                   name="paper-2dof", implementation=implementation)
