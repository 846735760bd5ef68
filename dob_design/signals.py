"""Reference trajectories q_r(t) and disturbance torques tau_d(t) as symbolic functions of t.

A :class:`Signal` is a vector expression in the time symbol with its derivatives taken
symbolically. References need derivatives up to third order (Assumption 2: q_r, dq_r, ddq_r,
q_r^(3)); disturbances up to first order. Sums of sinusoids know the period over which they repeat.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction

import casadi as ca
import numpy as np

from .errors import InputError

__all__ = ["Signal", "Sinusoid", "sum_of_sinusoids", "paper_reference", "paper_disturbance",
           "constant_disturbance", "no_disturbance", "disturbance", "common_period",
           "commensurate", "PERIOD_MARGIN"]

#: The time symbol every signal is written in.
T_SYM = ca.SX.sym("t")


@dataclass(frozen=True)
class Sinusoid:
    """``amplitude * sin(omega t + phase)`` on one joint (omega = 0 gives a constant
    ``amplitude * sin(phase)``; use :func:`sum_of_sinusoids` offsets for constants)."""

    joint: int
    amplitude: float
    omega: float
    phase: float = 0.0


def common_period(omegas, max_period: float = 1e4) -> float | None:
    """Smallest T > 0 with omega_k T / (2 pi) integer for every nonzero omega_k, or None.

    Frequencies are matched as rationals of each other to 1e-9 relative; ``None`` when no common
    period up to ``max_period`` exists (incommensurate frequencies).
    """
    omegas = [abs(float(w)) for w in omegas if w != 0]
    if not omegas:
        return 0.0
    ref = omegas[0]
    fracs = []
    for w in omegas:
        f = Fraction(w / ref).limit_denominator(10000)
        if abs(float(f) - w / ref) > 1e-9 * max(1.0, w / ref):
            return None
        fracs.append(f)
    num = math.gcd(*[f.numerator for f in fracs])
    den = math.lcm(*[f.denominator for f in fracs])
    omega0 = ref * num / den  # every omega_k is an integer multiple of omega0
    period = 2 * math.pi / omega0
    return period if period <= max_period else None


#: Relative widening of the one-period time window over which the constants are bounded: the
#: period 2 pi / omega0 is computed in floating point (relative error below 1e-15).
PERIOD_MARGIN = 1e-12

#: Significant bits kept in the base frequency omega0 of commensurate signals, so that every
#: frequency n omega0 with n < 2^(53 - _BASE_BITS) is a double exactly.
_BASE_BITS = 40


def _snap(x: float, bits: int = _BASE_BITS) -> float:
    """x rounded to ``bits`` significant bits (relative change at most 2^-bits)."""
    m, e = math.frexp(x)
    return math.ldexp(round(m * 2**bits) / 2**bits, e)


def commensurate(*signals: "Signal") -> tuple["Signal", ...]:
    """The signals with their frequencies made exact integer multiples of one base frequency.

    Frequencies that are rational multiples of each other (to the 1e-9 of
    :func:`common_period`) are replaced by ``n_k omega0`` with omega0 rounded to 40 significant
    bits, so each ``n_k omega0`` is a double exactly and the signals, as evaluated, repeat
    exactly with the period ``2 pi / omega0`` (the relative change of each frequency is below
    1e-9).  Signals without sinusoids, or whose frequencies share no period, are returned as
    they are.
    """
    comps = [c for sig in signals for c in sig.components]
    omegas = [abs(c.omega) for c in comps if c.omega != 0]
    period = common_period(omegas)
    if not omegas or period is None:
        return signals
    omega0 = _snap(2 * math.pi / period)
    out = []
    for sig in signals:
        if not sig.components:
            out.append(sig)
            continue
        new = []
        for c in sig.components:
            k = round(abs(c.omega) / omega0)
            if c.omega != 0 and not (0 < k < 2 ** (53 - _BASE_BITS)):
                return signals
            w = math.copysign(k * omega0, c.omega) if c.omega != 0 else 0.0
            new.append(Sinusoid(c.joint, c.amplitude, w, c.phase))
        out.append(sum_of_sinusoids(sig.name, sig.n, new, offset=list(sig.offset) or None,
                                    order=sig.order))
    return tuple(out)


def _fname(name: str) -> str:
    """A valid CasADi function name derived from a display name."""
    cleaned = "".join(ch if ch.isalnum() else "_" for ch in name).strip("_")
    while "__" in cleaned:
        cleaned = cleaned.replace("__", "_")
    return "s_" + (cleaned or "signal")


@dataclass(frozen=True, eq=False)
class Signal:
    """A vector signal s(t) with symbolic derivatives.

    Attributes
    ----------
    name : str
    expr : casadi.SX, shape (n, 1)
        The signal in :data:`T_SYM`.
    order : int
        Highest derivative provided.
    period : float or None
        Period over which the signal repeats (0 for a constant); None if it does not repeat.
    derivatives : tuple of casadi.SX
        ``(s, s', ..., s^(order))``.
    function : casadi.Function
        ``t -> (s, s', ..., s^(order))``.
    """

    name: str
    expr: ca.SX = field(repr=False)
    order: int
    period: float | None
    derivatives: tuple = field(repr=False)
    function: ca.Function = field(repr=False)
    components: tuple = ()
    offset: tuple = ()

    @classmethod
    def from_expression(cls, name, expr, order, period=None, components=(), offset=()):
        if not isinstance(expr, ca.SX):
            expr = ca.SX(expr)
        ders = [expr]
        for _ in range(order):
            ders.append(ca.jacobian(ders[-1], T_SYM))
        out_names = ["s"] + [f"d{k}s" for k in range(1, order + 1)]
        fn = ca.Function(_fname(name), [T_SYM], ders, ["t"], out_names)
        return cls(name, expr, order, period, tuple(ders), fn, tuple(components), tuple(offset))

    @property
    def n(self) -> int:
        return self.expr.numel()

    def __call__(self, t):
        """Values ``(s, s', ...)`` at a scalar t, as 1-D numpy arrays."""
        # a dense column's nonzeros are its values in order: half the time of np.array(DM)
        # (this is called once per sampled point by the sampled bounds)
        return tuple(np.array(v.nonzeros()) if v.is_dense() else np.array(v).reshape(-1)
                     for v in self.function.call([float(t)]))

    def evaluate(self, t) -> list[np.ndarray]:
        """Values on a time grid: list of arrays shaped (n, len(t)), one per derivative."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = self.function.map(t.size)(t.reshape(1, -1))
        out = out if isinstance(out, (list, tuple)) else [out]
        return [np.array(v) for v in out]

    def describe(self, unit: str = "") -> str:
        """The signal as a formula per component, e.g. ``[0.5236 sin(0.6283 t); 0.2618 + ...]``."""
        if not self.components and not self.offset:
            return str(self.expr)
        parts = []
        offset = list(self.offset) or [0.0] * self.n
        for j in range(self.n):
            terms = [f"{offset[j]:.4g}"] if offset[j] else []
            for c in self.components:
                if c.joint == j:
                    ph = f" + {c.phase:.4g}" if c.phase else ""
                    terms.append(f"{c.amplitude:.4g} sin({c.omega:.4g} t{ph})")
            parts.append(" + ".join(terms) or "0")
        return "[" + "; ".join(parts) + "]" + (f" {unit}" if unit else "")

    def amplitude_bounds(self) -> np.ndarray | None:
        """Per derivative k, a bound on ||s^(k)(t)|| valid for all t (triangle inequality)."""
        if not self.components and not self.offset:
            return None
        bounds = []
        for k in range(self.order + 1):
            per_joint = np.zeros(self.n)
            if k == 0:
                per_joint += np.abs(np.asarray(self.offset, dtype=float))
            for c in self.components:
                per_joint[c.joint] += abs(c.amplitude) * abs(c.omega) ** k
            bounds.append(float(np.linalg.norm(per_joint)))
        return np.array(bounds)


def sum_of_sinusoids(name, n, components, offset=None, order=3) -> Signal:
    """Signal ``offset_j + sum a sin(omega t + phase)`` per joint j (all omegas in rad/s)."""
    offset = np.zeros(n) if offset is None else np.asarray(offset, dtype=float).reshape(-1)
    if offset.size != n:
        raise InputError(f"{name}.offset", f"expected {n} values, got {offset.size}")
    comps = []
    expr = ca.SX(offset.reshape(-1, 1))
    for c in components:
        c = c if isinstance(c, Sinusoid) else Sinusoid(*c)
        if not 0 <= c.joint < n:
            raise InputError(f"{name}.joint", f"joint index {c.joint} outside 0..{n - 1}")
        for field_name in ("amplitude", "omega", "phase"):
            if not np.isfinite(getattr(c, field_name)):
                raise InputError(f"{name}.{field_name}", "must be a finite number")
        expr[c.joint] = expr[c.joint] + c.amplitude * ca.sin(c.omega * T_SYM + c.phase)
        comps.append(c)
    period = common_period([c.omega for c in comps])
    return Signal.from_expression(name, expr, order, period, comps, offset.tolist())


def paper_reference(order: int = 3) -> Signal:
    """q_r(t) = [pi/6 sin(pi t / 5); pi/12 + pi/6 cos(pi t / 5)] (Section 4)."""
    w1 = np.pi / 5
    return sum_of_sinusoids("paper-reference", 2,
                            [Sinusoid(0, np.pi / 6, w1), Sinusoid(1, np.pi / 6, w1, np.pi / 2)],
                            offset=[0.0, np.pi / 12], order=order)


def paper_disturbance(order: int = 1) -> Signal:
    """tau_d(t) = [1.5 sin(pi t/20) + 2 sin(pi t/2); 1.5 cos(pi t)] N m (Section 4)."""
    return sum_of_sinusoids("sinusoid", 2,
                            [Sinusoid(0, 1.5, np.pi / 20), Sinusoid(0, 2.0, np.pi / 2),
                             Sinusoid(1, 1.5, np.pi, np.pi / 2)], order=order)


def constant_disturbance(value=(5.0, 3.0), order: int = 1) -> Signal:
    """A constant disturbance, [5; 3] N m by default (Fig. 7, top)."""
    value = np.asarray(value, dtype=float).reshape(-1)
    return sum_of_sinusoids("constant", value.size, [], offset=value, order=order)


def no_disturbance(n: int = 2, order: int = 1) -> Signal:
    return sum_of_sinusoids("none", n, [], order=order)


def disturbance(kind: str, n: int = 2) -> Signal:
    """One of the paper's disturbance classes by name: ``none``, ``constant``, ``sinusoid``."""
    if kind == "none":
        return no_disturbance(n)
    if n == 2 and kind == "constant":
        return constant_disturbance()
    if n == 2 and kind == "sinusoid":
        return paper_disturbance()
    raise InputError("disturbance", f"unknown disturbance {kind!r} for a {n}-DOF model; "
                     "use 'none', 'constant' or 'sinusoid' (2-DOF), or a problem file")
