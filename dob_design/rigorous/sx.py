"""The one decoder of CasADi's SX instruction API: every arithmetic built on an SX function
(intervals, affine forms, generated C, the verifier's balls) reads its instruction list
through :func:`decode`."""

from __future__ import annotations

import math
from typing import NamedTuple

import casadi as ca

__all__ = ["Instruction", "decode", "OP_NAMES"]

OP_NAMES = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}


class Instruction(NamedTuple):
    """One instruction of an SX function, decoded once for every arithmetic built on it.

    ``kind`` is "input" (``out`` = (w,), ``args`` = (input index, nonzero)), "output"
    (``out`` = (output index, nonzero), ``args`` = (w,)), "const" (``const`` the value),
    "copy", or an operation: "sq" (x * x), "mulc" / "divc" (x times / over a finite nonzero
    constant ``const``), "cpow" (x to a finite constant power ``const``), else "op" (``op``
    applied to ``args``).  ``out`` and ``args`` are work-vector slots otherwise.
    """

    k: int
    op: int
    name: str
    kind: str
    out: tuple
    args: tuple
    const: float | None = None


def decode(f: ca.Function) -> list[Instruction]:
    """The instruction list of the SX function ``f`` (the one decoder of CasADi's instruction
    API: :class:`~dob_design.bounds.interval.IntervalFunction`, :mod:`dob_design.bounds.affine`
    and :mod:`dob_design.rigorous.ball_sx` read it).

    A product or quotient by a slot that holds a known finite constant becomes "mulc" /
    "divc" (nonzero constants) and a power by one "cpow"; ``x * x`` becomes "sq".
    """
    out = []
    consts: dict[int, float] = {}  # work slot -> finite constant currently stored there
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        name = OP_NAMES.get(op, f"<op code {op}>")
        i = tuple(f.instruction_input(k))
        o = tuple(f.instruction_output(k))
        if op == ca.OP_OUTPUT:
            out.append(Instruction(k, op, name, "output", o[:2], i[:1]))
            continue
        w = o[0]
        # the operands are read before the result overwrites its slot (w may be one of them)
        known = [consts.get(x) for x in i] if op not in (ca.OP_INPUT, ca.OP_CONST) else []
        consts.pop(w, None)
        if op == ca.OP_INPUT:
            out.append(Instruction(k, op, name, "input", (w,), i[:2]))
            continue
        if op == ca.OP_CONST:
            c = float(f.instruction_constant(k))
            if math.isfinite(c):
                consts[w] = c
            out.append(Instruction(k, op, name, "const", (w,), (), c))
            continue
        if op == ca.OP_ASSIGN:
            if known[0] is not None:
                consts[w] = known[0]
            out.append(Instruction(k, op, name, "copy", (w,), i[:1]))
            continue
        a = i[0]
        b = i[1] if len(i) > 1 else None
        ca_ = known[0]
        cb = known[1] if b is not None else None
        if op in (ca.OP_POW, ca.OP_CONSTPOW) and cb is not None:
            ins = Instruction(k, op, name, "cpow", (w,), (a,), cb)
        elif op == ca.OP_MUL and a == b:
            ins = Instruction(k, op, name, "sq", (w,), (a,))
        elif op == ca.OP_MUL and cb is not None and cb != 0.0:
            ins = Instruction(k, op, name, "mulc", (w,), (a,), cb)
        elif op == ca.OP_MUL and ca_ is not None and ca_ != 0.0:
            ins = Instruction(k, op, name, "mulc", (w,), (b,), ca_)
        elif op == ca.OP_DIV and cb is not None and cb != 0.0:
            ins = Instruction(k, op, name, "divc", (w,), (a,), cb)
        else:
            ins = Instruction(k, op, name, "op", (w,), i)
        out.append(ins)
    return out
