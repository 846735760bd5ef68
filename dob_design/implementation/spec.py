"""What a problem states about its implementation: control rate, measurement errors, limits.

Every field is optional.  Without a rate the design is a continuous-time one; without error
bounds it assumes exact measurements; without limits it assumes unlimited torque
(:meth:`Implementation.assumptions` says so in words).

Encoder data may replace the error bounds: with ``counts`` per turn the reading of q is the
count below the true angle, so 0 <= q - q_meas < 2 pi / counts, and |q - q_meas| <= 2 pi / counts;
the backward difference dq_meas = (q_meas,k - q_meas,k-1) / T then errs by less than
2 pi / (counts T) from quantisation (its lag, T/2 max |q''|, is a property of the motion and is
not part of this bound; the sampled-data simulation of :mod:`.sampled` measures dq exactly and
adds noise inside the bound).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = ["Implementation", "DIFFERENTIATION"]

#: Differentiation schemes from which a velocity error bound follows (encoder counts given).
DIFFERENTIATION = ("backward",)


def _per_joint(name: str, value, n: int, positive: bool = True) -> np.ndarray | None:
    if value is None:
        return None
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    arr = arr.reshape(-1)
    if arr.size != n:
        raise InputError(name, f"expected a number or {n} values (one per joint), got "
                         f"{arr.size}")
    if not np.all(np.isfinite(arr)) or (positive and not np.all(arr > 0)) or np.any(arr < 0):
        raise InputError(name, f"must be {'positive' if positive else 'nonnegative'} finite "
                         f"numbers, got {arr.tolist()}")
    return arr


@dataclass(frozen=True, eq=False)
class Implementation:
    """The problem's ``[implementation]`` section.

    Attributes
    ----------
    rate : float or None
        Control rate [Hz]: controller and observer are updated every T = 1 / rate seconds.
    q_error, dq_error : ndarray or None
        Bounds of the measurement errors |q - q_meas| [rad] and |dq - dq_meas| [rad/s] per joint.
    counts : ndarray or None
        Encoder counts per turn per joint (then q_error = 2 pi / counts and, with
        ``differentiation = "backward"`` and a rate, dq_error = 2 pi / (counts T)).
    differentiation : str or None
        How dq is obtained from the encoder ("backward": backward difference).
    torque_limits : ndarray or None
        |tau_i| <= torque_limits[i] [N m]: the actuators saturate there.
    """

    rate: float | None = None
    q_error: np.ndarray | None = None
    dq_error: np.ndarray | None = None
    torque_limits: np.ndarray | None = None
    counts: np.ndarray | None = None
    differentiation: str | None = None

    def validated(self, n: int) -> "Implementation":
        """A copy with every field checked and expanded to one value per joint."""
        rate = self.rate
        if rate is not None:
            if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not (
                    math.isfinite(rate) and rate > 0):
                raise InputError("rate", f"must be a positive number of Hz, got {rate!r}")
            rate = float(rate)
        counts = _per_joint("counts", self.counts, n)
        if counts is not None and not np.all(counts == np.round(counts)):
            raise InputError("counts", f"must be whole numbers of counts per turn, got "
                             f"{counts.tolist()}")
        diff = self.differentiation
        if diff is not None and diff not in DIFFERENTIATION:
            raise InputError("differentiation", f"unknown scheme {diff!r}; use "
                             + ", ".join(repr(d) for d in DIFFERENTIATION))
        if diff is not None and counts is None:
            raise InputError("differentiation", "needs encoder counts (counts) to bound dq")
        q_err = _per_joint("q_error", self.q_error, n, positive=False)
        dq_err = _per_joint("dq_error", self.dq_error, n, positive=False)
        # (validating twice gives the same: derived bounds equal to what they follow from pass)
        if counts is not None:
            derived = 2 * math.pi / counts
            if q_err is not None and not np.array_equal(q_err, derived):
                raise InputError("q_error", "give either q_error or encoder counts, not both")
            q_err = derived
            if diff is not None:
                if rate is None:
                    raise InputError("differentiation", "needs the control rate (rate) to "
                                     "bound dq")
                derived = 2 * math.pi / counts * rate
                if dq_err is not None and not np.array_equal(dq_err, derived):
                    raise InputError("dq_error", "give either dq_error or a differentiation "
                                     "scheme, not both")
                dq_err = derived
        limits = _per_joint("torque_limits", self.torque_limits, n)
        return Implementation(rate, q_err, dq_err, limits, counts, diff)

    @property
    def period(self) -> float | None:
        """The sampling period T = 1 / rate [s] (None: continuous time)."""
        return None if self.rate is None else 1.0 / self.rate

    @property
    def stated(self) -> bool:
        return any(v is not None for v in (self.rate, self.q_error, self.dq_error,
                                           self.torque_limits))

    def assumptions(self) -> list[str]:
        """What the design assumes because the problem does not state it."""
        out = []
        if self.rate is None:
            out.append("continuous time (no control rate stated)")
        if self.q_error is None and self.dq_error is None:
            out.append("exact measurements of q and dq (no error bounds stated)")
        elif self.q_error is None or self.dq_error is None:
            out.append("an exact measurement of " + ("q" if self.q_error is None else "dq"))
        if self.torque_limits is None:
            out.append("no torque saturation (no limits stated)")
        return out

    def to_json(self) -> dict:
        def lst(a):
            return None if a is None else np.asarray(a, dtype=float).tolist()

        return {"rate": self.rate, "period": self.period, "q_error": lst(self.q_error),
                "dq_error": lst(self.dq_error), "torque_limits": lst(self.torque_limits),
                "counts": lst(self.counts), "differentiation": self.differentiation,
                "assumptions": self.assumptions()}
