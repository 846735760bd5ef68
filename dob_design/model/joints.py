"""Joint ranges: the interval of every joint angle over which the matrix constants and
Assumption 1 are taken.

Every joint is revolute and M(q, theta) is 2 pi periodic in each joint angle, so a range of a
full turn covers every angle. ``pi`` as a double lies below pi (by about 1.2e-16), so
``[-pi, pi]`` in floating point misses a sliver of the circle: the full turn is stated as
``[-pi - FULL_TURN_MARGIN, pi + FULL_TURN_MARGIN]``. A stated range at least a full turn wide
(up to ``FULL_TURN_MARGIN``, so that ``[-pi, pi]`` and ``[0, 2 pi]`` count) is replaced by that
full turn: by periodicity the constants over it hold for every angle.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError

__all__ = ["FULL_TURN_MARGIN", "full_turn", "joint_ranges", "is_full_turn", "is_periodic"]

#: Widening of the full turn [-pi, pi] on each side [rad].
FULL_TURN_MARGIN = 1e-9

_FULL = (-math.pi - FULL_TURN_MARGIN, math.pi + FULL_TURN_MARGIN)


def full_turn(n: int) -> np.ndarray:
    """The default ranges, a full turn per joint: shape (n, 2), rows [-pi - 1e-9, pi + 1e-9]."""
    return np.tile(np.array(_FULL), (n, 1))


def is_full_turn(ranges) -> np.ndarray:
    """Per joint, whether its (normalised) range is the full turn."""
    r = np.asarray(ranges, dtype=float).reshape(-1, 2)
    return (r[:, 0] <= _FULL[0]) & (r[:, 1] >= _FULL[1])


def joint_ranges(value, n: int, field: str = "joint_ranges") -> np.ndarray:
    """Validate and normalise joint ranges: ``None`` (a full turn per joint) or n pairs
    ``[lo, hi]`` [rad] with lo < hi, finite. A pair at least a full turn wide (within
    ``FULL_TURN_MARGIN``) becomes the full turn (M is 2 pi periodic). Returns (n, 2) floats;
    raises :class:`~dob_design.errors.InputError` naming ``field`` (``field[i]`` for one pair).
    """
    if value is None:
        return full_turn(n)
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(field, f"expected {n} pairs [min, max] of numbers (one per joint)") \
            from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InputError(field, f"expected {n} pairs [min, max] (one per joint), got an array "
                         f"of shape {arr.shape}")
    if arr.shape[0] != n:
        raise InputError(field, f"expected {n} pairs [min, max] (one per joint), got "
                         f"{arr.shape[0]}")
    out = np.empty((n, 2))
    for i, (lo, hi) in enumerate(arr):
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise InputError(f"{field}[{i}]", f"must be finite numbers [rad], got [{lo}, {hi}]")
        if not lo < hi:
            raise InputError(f"{field}[{i}]", f"min {lo:.10g} must be below max {hi:.10g}")
        if hi - lo >= 2 * math.pi - FULL_TURN_MARGIN:
            out[i] = _FULL
        else:
            out[i] = lo, hi
    return out


def is_periodic(model) -> bool:
    """Whether M(q, theta) is proved 2 pi periodic in every joint angle, read off the CasADi
    expression graph of ``model.M_expr``: every joint angle may only enter integer-linear
    combinations (sums, differences, negations, products with integer constants, plus terms
    free of q) that are arguments of sin or cos. A full-turn range covers every angle only then.
    """
    import casadi as ca

    f = ca.Function("M_periodic", [model.q, model.theta], [ca.densify(model.M_expr)])
    FREE, ANGLE, PERIODIC = 0, 1, 2
    kind: dict = {}
    const: dict = {}
    linear = (ca.OP_ADD, ca.OP_SUB)
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        i, o = f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_OUTPUT:
            if kind[i[0]] == ANGLE:
                return False
            continue
        w = o[0]
        const.pop(w, None)
        if op == ca.OP_INPUT:
            kind[w] = ANGLE if i[0] == 0 else FREE
            continue
        if op == ca.OP_CONST:
            kind[w] = FREE
            const[w] = float(f.instruction_constant(k))
            continue
        ks = [kind[a] for a in i]
        if ANGLE not in ks:
            kind[w] = max(ks) if ks else FREE
            if op == ca.OP_ASSIGN and i[0] in const:
                const[w] = const[i[0]]
            continue
        if op in (ca.OP_SIN, ca.OP_COS):
            kind[w] = PERIODIC
        elif op in (ca.OP_ASSIGN, ca.OP_NEG, ca.OP_TWICE):
            kind[w] = ANGLE
        elif op in linear and PERIODIC not in ks:
            kind[w] = ANGLE
        elif op == ca.OP_MUL and len(i) == 2:
            other = i[1] if ks[0] == ANGLE else i[0]
            c = const.get(other)
            if kind[other] == FREE and c is not None and math.isfinite(c) and c == round(c):
                kind[w] = ANGLE
            else:
                return False
        else:
            return False
    return True
