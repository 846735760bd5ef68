"""What a problem file states, in plain text (``dob-design check``), and whether it is the
paper's Section 4 example (which turns on the paper audit)."""

from __future__ import annotations

import numpy as np

from ..implementation import Implementation
from ..model.joints import FULL_TURN_MARGIN, is_full_turn
from ..problem import Problem, paper_problem
from ..settings import Settings
from ..signals import common_period
from .document import short

__all__ = ["describe", "is_paper_example", "paper_difference"]

_PAPER_UNITS = {"a1": "kg m^2", "a2": "kg m^2", "a3": "kg m^2", "b": "kg m^2", "g1": "N m",
                "g2": "N m"}


# ------------------------------------------------------------------------------ the paper
def paper_difference(problem: Problem) -> str | None:
    """The first key in which ``problem`` differs from the paper's example (eps, Gamma and the
    settings may differ, as for ``paper_problem(eps, gamma)``), or None."""
    ref = paper_problem()
    m, r = problem.model, ref.model
    if m.name != r.name:
        return "model.kind"
    if problem.observer_init != ref.observer_init:
        return "controller.observer_init"
    if not np.array_equal(problem.joint_ranges, ref.joint_ranges):
        return "model.joint_ranges"
    for i, nm in enumerate(r.theta_names):
        if not (np.array_equal(m.theta_box[i], r.theta_box[i])
                and m.theta_nominal[i] == r.theta_nominal[i]
                and m.theta_actual[i] == r.theta_actual[i]):
            return f"model.parameters.{nm}"
    for key, a, b in (("controller.Kp", problem.Kp, ref.Kp), ("controller.Kd", problem.Kd, ref.Kd),
                      ("initial.q0", problem.q0, ref.q0), ("initial.dq0", problem.dq0, ref.dq0)):
        if not np.array_equal(a, b):
            return key
    for key, a, b in (("reference", problem.reference, ref.reference),
                      ("disturbance", problem.disturbance, ref.disturbance)):
        if a.components != b.components or tuple(a.offset) != tuple(b.offset):
            return key
    return None


def is_paper_example(problem: Problem) -> bool:
    """True when ``problem`` is the paper's Section 4 example (any eps and Gamma)."""
    return problem.model.name == "paper-2dof" and paper_difference(problem) is None


# ------------------------------------------------------------------------------ describe
def _theta_unit(name: str) -> str:
    if name in _PAPER_UNITS:
        return _PAPER_UNITS[name]
    if name.startswith("s_"):
        return "(scale)"
    return {"m": "kg", "h": "kg m", "J": "kg m^2"}.get(name[:1], "")


def _matrix_text(a: np.ndarray) -> str:
    n = a.shape[0]
    if np.array_equal(a, a[0, 0] * np.eye(n)):
        return f"{a[0, 0]:g} I"
    if np.array_equal(a, np.diag(np.diag(a))):
        return "diag(" + ", ".join(f"{v:g}" for v in np.diag(a)) + ")"
    return "[" + "; ".join(", ".join(f"{v:g}" for v in row) for row in a) + "]"


def _signal_lines(signal, unit: str) -> list[str]:
    lines = []
    for j in range(signal.n):
        terms = [f"{signal.offset[j]:.6g}"] if signal.offset and signal.offset[j] != 0 else []
        for c in signal.components:
            if c.joint == j:
                phase = f" + {c.phase:.6g}" if c.phase > 0 else (
                    f" - {-c.phase:.6g}" if c.phase < 0 else "")
                terms.append(f"{c.amplitude:.6g} sin({c.omega:.6g} t{phase})")
        lines.append(f"    joint {j + 1}: " + (" + ".join(terms) if terms else "0") + f" [{unit}]")
    return lines


def _joint_range_line(problem: Problem) -> str:
    r, full = problem.joint_ranges, is_full_turn(problem.joint_ranges)
    if full.all():
        return (f"  joint ranges: a full turn per joint, [-pi - {FULL_TURN_MARGIN:g}, pi + "
                f"{FULL_TURN_MARGIN:g}] rad (kappa1, kappa3, ||M^-1 M_bar||, Assumption 1 "
                "are taken over them)")
    parts = [f"q{i + 1} in " + ("a full turn" if full[i] else f"[{r[i, 0]:.6g}, {r[i, 1]:.6g}]")
             for i in range(r.shape[0])]
    return ("  joint ranges [rad]: " + ", ".join(parts) + " (kappa1, kappa3, ||M^-1 M_bar||, "
            "Assumption 1 are taken over them; tune checks that the level set stays inside)")


def _implementation_line(impl: Implementation) -> str:
    parts = []
    if impl.rate is not None:
        parts.append(f"control rate {impl.rate:g} Hz")
    if impl.counts is not None:
        parts.append(f"encoders {short(impl.counts)} counts per turn")
    for name, v, unit in (("|q - q_meas|", impl.q_error, "rad"),
                          ("|dq - dq_meas|", impl.dq_error, "rad/s"),
                          ("torque limits", impl.torque_limits, "N m")):
        if v is not None:
            parts.append(f"{name} <= {short(v)} {unit}" if name[0] == "|" else
                         f"{name} {short(v)} {unit}")
    assumed = impl.assumptions()
    text = "implementation: " + ("; ".join(parts) if parts else "none stated")
    return text + ("" if not assumed else "; the design assumes " + ", ".join(assumed))


def describe(problem: Problem) -> str:
    """What a problem states, in plain text: model, box, gains, signals, initial condition, eps."""
    m = problem.model
    out = [f"problem {problem.name!r}: {m.n}-DOF model {m.name!r}", f"  {m.description}"]
    free = int(np.sum(m.theta_box[:, 0] < m.theta_box[:, 1]))
    out.append(f"  parameters theta ({free} of {m.n_theta} uncertain):")
    out.append(f"    {'name':6} {'min':>11} {'nominal':>11} {'max':>11} {'actual':>11}  unit")
    for i, nm in enumerate(m.theta_names):
        lo, hi = m.theta_box[i]
        out.append(f"    {nm:6} {lo:11.5g} {m.theta_nominal[i]:11.5g} {hi:11.5g} "
                   f"{m.theta_actual[i]:11.5g}  {_theta_unit(nm)}")
    out.append(_joint_range_line(problem))
    out.append(f"controller (simplified DOB (21)-(22)): Kp = {_matrix_text(problem.Kp)} [1/s^2], "
               f"Kd = {_matrix_text(problem.Kd)} [1/s], Gamma = {_matrix_text(problem.gamma)} "
               "[1/s] (observer bandwidth Gamma/mu)")
    ref, dist = problem.reference, problem.disturbance
    rb, db = ref.amplitude_bounds(), dist.amplitude_bounds()
    period = (None if ref.period is None or dist.period is None
              else common_period([c.omega for c in ref.components + dist.components]))
    out.append(f"reference q_r(t) {ref.name!r}:")
    out.extend(_signal_lines(ref, "rad"))
    if rb is not None:
        out.append(f"    bounds: ||q_r|| <= {rb[0]:.4g} rad, ||dq_r|| <= {rb[1]:.4g} rad/s, "
                   f"||ddq_r|| <= {rb[2]:.4g} rad/s^2, ||q_r^(3)|| <= {rb[3]:.4g} rad/s^3")
    out.append(f"disturbance tau_d(t) {dist.name!r}:")
    out.extend(_signal_lines(dist, "N m"))
    if db is not None:
        out.append(f"    bounds: ||tau_d|| <= {db[0]:.4g} N m, ||dtau_d/dt|| <= {db[1]:.4g} N m/s")
    out.append("  common period: " + (f"{period:.6g} s" if period else
               "constant signals" if period == 0 else
               "none (incommensurate frequencies: kappa2 cannot be certified)"))
    qr = ref(0.0)
    e0 = np.concatenate([qr[0] - problem.q0, qr[1] - problem.dq0])
    out.append(f"initial condition: q0 = {short(problem.q0)} rad, dq0 = {short(problem.dq0)} "
               f"rad/s, ||e(0)|| = {np.linalg.norm(e0):.4g}")
    out.append(f"tolerance: eps = {problem.eps:g} rad (limsup ||q_r - q|| <= eps)")
    out.append(_implementation_line(problem.implementation))
    from ..validation import VALIDATION_VERTICES  # describing only; parsing does not need it

    s = Settings(**problem.settings)
    vertices = 2**free
    shown = (f"{vertices} box vertices" if vertices <= VALIDATION_VERTICES else
             f"{VALIDATION_VERTICES} of the {vertices} box vertices (seeded subset)")
    out.append(f"settings: samples {s.samples}, seed {s.seed}, kappa2 budget "
               f"{s.kappa2_boxes} boxes at gap {s.kappa2_rtol:g}, wall-clock cap "
               f"{s.wall_clock_cap_s:g} s; validation simulates {shown} + actual + nominal + "
               f"the worst cases of the bounds + {s.random_plants} random plants")
    with np.errstate(all="ignore"):  # a note on absurd numbers must not fail the description
        out.extend(_notes(problem, vertices))
    return "\n".join(out)


def _notes(problem: Problem, vertices: int) -> list[str]:
    notes = []
    m = problem.model
    if problem.name == "paper-2dof":
        notes.append("note: this is the paper's Section 4 example; tune audits its published "
                     "constants")
    names = m.theta_names
    n = m.n
    if names == tuple(f"{k}{i + 1}" for i in range(n) for k in ("m", "h", "J")):
        # I_i = J_i - h_i^2 / m_i >= 0 is physical; the box is a box in (m, h, J), not in I.
        for i in range(n):
            mlo = m.theta_box[3 * i, 0]
            hhi = m.theta_box[3 * i + 1, 1]
            jlo = m.theta_box[3 * i + 2, 0]
            if jlo - hhi**2 / mlo < 0:
                notes.append(f"note: at a corner of the box link {i + 1} has I = J - h^2/m = "
                             f"{jlo - hhi**2 / mlo:.3g} kg m^2 < 0 (not physical); M(q) was "
                             "still found positive definite at every vertex sampled")
    if vertices > 64:
        notes.append(f"note: {vertices} box vertices multiply the cost of kappa2 and of the "
                     "matrix constants; fix parameters that are known (relative = 0)")
    return notes
