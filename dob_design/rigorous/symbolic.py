"""Symbolic proofs on CasADi SX expression graphs (domain-free).

:func:`prove_affine` proves that an expression ``f(x, y)`` is affine in ``x``:
``f(x, y) = f(0, y) + J(y) x`` with ``J = df/dx``, for every ``(x, y)`` at which f is defined on
the segment from ``(0, y)`` to ``(x, y)``.  Two structural facts of the graph suffice:

1. every operation whose value depends on x is smooth where defined (``+ - * /``, powers with
   constant exponents, ``sqrt exp log`` and the trigonometric and hyperbolic functions; no
   ``floor``, ``fabs``, ``fmin``, comparisons or ``if_else``, whose CasADi derivative is not the
   derivative of the function everywhere), and
2. the Jacobian ``J = df/dx``, built from the same graph by CasADi's exact symbolic
   differentiation, does not depend on x structurally (``casadi.depends_on`` is False).

Then ``s -> f(s x, y)`` is continuously differentiable with constant derivative ``J(y) x`` on the
segment, so ``f(x, y) - f(0, y) = J(y) x`` (fundamental theorem of calculus).  Structural
independence is conservative: a proof is never claimed for a graph that merely cancels.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

__all__ = ["AffineProof", "prove_affine", "SMOOTH_OPS"]

#: operations that are smooth on their domain and that CasADi differentiates exactly there
SMOOTH_OPS = frozenset(getattr(ca, f"OP_{name}") for name in (
    "ASSIGN", "ADD", "SUB", "MUL", "DIV", "NEG", "SQ", "TWICE", "INV", "CONSTPOW", "SQRT",
    "EXP", "EXPM1", "LOG", "LOG1P", "SIN", "COS", "TAN", "ASIN", "ACOS", "ATAN", "ATAN2",
    "SINH", "COSH", "TANH", "ASINH", "ACOSH", "ATANH", "ERF", "HYPOT", "POW"))


@dataclass(frozen=True)
class AffineProof:
    """The outcome of :func:`prove_affine`: ``proved`` and the method (or why not)."""

    proved: bool
    method: str


def prove_affine(expr: ca.SX, x: ca.SX, name: str = "f", var: str = "x") -> AffineProof:
    """Prove ``expr`` affine in the symbols ``x`` (module docstring); ``name`` and ``var``
    label the method string."""
    expr, x = ca.SX(expr), ca.SX(x)
    if not x.is_valid_input():
        raise ValueError(f"prove_affine: {var} must be a vector of symbols")
    xs = ca.symvar(x)
    rest = [v for v in ca.symvar(expr) if not any(ca.is_equal(v, w) for w in xs)]
    f = ca.Function("affine_check", [ca.vec(x)] + rest, [ca.densify(ca.vec(expr))])
    dep: dict[int, bool] = {}
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        i, o = f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_OUTPUT:
            continue
        if op == ca.OP_INPUT:
            dep[o[0]] = i[0] == 0
            continue
        if op in (ca.OP_CONST, ca.OP_PARAMETER):
            dep[o[0]] = False
            continue
        d = any(dep.get(a, False) for a in i)
        if d and op not in SMOOTH_OPS:
            return AffineProof(False, f"{name} is not proved affine in {var}: a non-smooth "
                                      f"operation (CasADi op {op}) acts on {var}")
        for slot in o:
            dep[slot] = d
    J = ca.jacobian(ca.vec(expr), ca.vec(x))
    if ca.depends_on(J, ca.vec(x)):
        return AffineProof(False, f"{name} is not proved affine in {var}: its Jacobian in {var} "
                                  f"depends on {var}")
    return AffineProof(True, f"{name} affine in {var}, proved symbolically (its Jacobian in "
                             f"{var} structurally independent of {var}, smooth operations only)")
