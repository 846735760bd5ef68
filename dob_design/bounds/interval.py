"""Sound, vectorised interval arithmetic for CasADi ``SX`` functions.

CasADi has no interval type, so :class:`IntervalFunction` reads the instruction list of an SX
:class:`casadi.Function` once, translates it into straight-line numpy source code (one statement
per instruction, one pair of local variables ``l<k>``/``h<k>`` per CasADi work-vector slot),
compiles it, and then evaluates that code on arrays of box bounds.  Every call therefore costs a
fixed number of numpy ufunc calls per instruction, independent of the number of boxes.

Soundness model
---------------
For every point ``x`` of an input box the returned interval contains

* the exact real value of the expression, and
* the value CasADi computes for it in IEEE double precision (same instruction sequence).

This is achieved by outward rounding.  Results of ``+ - * /`` and ``sqrt`` (correctly rounded
in IEEE arithmetic) are widened by a relative ``2**-51`` (2-4 ulps; plus the smallest subnormal
for ``* / sqrt``), a bound on the rounding error that is several times cheaper to apply than
:func:`numpy.nextafter`.  Results of libm functions (``sin``, ``exp``, ``pow``, ...) are widened
by a relative ``4e-15`` (about 18 ulps) plus an absolute ``1e-300``; this assumes numpy's and
CasADi's libm are accurate to a few ulps (measured: they differ by at most 5 ulps).  Sums and
differences that are exactly zero stay zero (a rounded sum is zero only if it is exactly zero),
so e.g. ``sqrt(x**2 + y**2)`` stays defined at the origin.  Extrema of ``sin``/``cos`` and poles
of ``tan`` inside an interval are detected with a relative slack of ``1e-12``, so they are never
missed, whatever the width of the interval.  Bounds always satisfy ``lo <= hi``, ``lo < +inf``
and ``hi > -inf``; no NaN is ever produced.

Points where an operation is undefined (division by an interval containing zero, a pole of
``tan``, ``sqrt``/``log``/``asin``/... of an argument that leaves the domain, ``pow`` of a
possibly negative base with a non-constant exponent) make the result ``[-inf, inf]``: the
enclosure then certifies nothing, which is the safe answer for a certifier.

:class:`CentredForm` adds the mean-value (centred) form for single-input functions, which is
much tighter than the plain enclosure on small boxes.
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple, Sequence

import casadi as ca
import numpy as np

from dob_design.errors import InputError
from dob_design.rigorous.rounding import down_add_array as _dn0
from dob_design.rigorous.rounding import down_array as _dn
from dob_design.rigorous.rounding import up_add_array as _up0
from dob_design.rigorous.rounding import up_array as _up

__all__ = ["IntervalFunction", "CentredForm", "enclose", "SUPPORTED_OPS", "MARGIN",
           "Instruction", "decode"]

_INF = math.inf
_MAXF = float(np.finfo(float).max)
_PI = math.pi
_TWO_PI = 2.0 * math.pi
_HALF_PI = 0.5 * math.pi
_PI_UP = float(np.nextafter(math.pi, math.inf))
_E51 = 2.0**-51
_TINY = 2.0**-1074  # smallest subnormal
_REL = 4e-15  # relative margin for libm results (numpy vs. glibc differ by <= 5 ulps)
_ABS = 1e-300  # absolute margin for libm results (subnormal range)
_TRIG_REL = 1e-12  # relative slack when deciding whether an interval contains an extremum/pole

#: Relative safety margin applied to every certified number computed from enclosures by numpy
#: linear algebra (eigenvalues, spectral norms), for its floating-point error.
MARGIN = 1e-10

_OP_NAMES = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}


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
    API: :class:`IntervalFunction` and :mod:`dob_design.bounds.affine` both read it).

    A product or quotient by a slot that holds a known finite constant becomes "mulc" /
    "divc" (nonzero constants) and a power by one "cpow"; ``x * x`` becomes "sq".
    """
    out = []
    consts: dict[int, float] = {}  # work slot -> finite constant currently stored there
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        name = _OP_NAMES.get(op, f"<op code {op}>")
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

_where = np.where
_fmin = np.fmin
_fmax = np.fmax
_minimum = np.minimum
_maximum = np.maximum
_abs = np.abs


# ----------------------------------------------------------------------------------------------
# Rounding helpers.  Arguments are ndarrays (never 0-d): constants are stored as shape-(1,) arrays.
# Helpers never modify their arguments; ``out=`` is only used on arrays they created.
# ----------------------------------------------------------------------------------------------


# _dn/_up (one correctly rounded op) and _dn0/_up0 (a sum: exact zeros stay zero) are the
# directed-rounding family of dob_design.rigorous.rounding.


def _dnr(v):
    """Lower bound for a libm result ``v``: relative + absolute margin; ``+inf`` -> max float."""
    return _fmin(v - (_abs(v) * _REL + _ABS), _MAXF)


def _upr(v):
    """Upper bound for a libm result ``v``; ``-inf`` -> -max float."""
    return _fmax(v + (_abs(v) * _REL + _ABS), -_MAXF)


def _viol(bad, lo, hi):
    """Set boxes flagged ``bad`` (domain violation / pole) to ``[-inf, inf]``."""
    if bad.any():
        lo = _where(bad, -_INF, lo)
        hi = _where(bad, _INF, hi)
    return lo, hi


def _mig(al, ah):
    """Smallest magnitude over ``[al, ah]`` (0 if the interval contains 0)."""
    return _maximum(_maximum(al, -ah), 0.0)


def _mag(al, ah):
    """Largest magnitude over ``[al, ah]``."""
    return _maximum(-al, ah)


def _as_f(b):
    return b.astype(float)


# ----------------------------------------------------------------------------------------------
# Arithmetic
# ----------------------------------------------------------------------------------------------


def _add(al, ah, bl, bh):
    return _dn0(al + bl), _up0(ah + bh)


def _sub(al, ah, bl, bh):
    return _dn0(al - bh), _up0(ah - bl)


def _neg(al, ah):
    return -ah, -al


def _twice(al, ah):
    # 2*x is exact unless it overflows; keep the lo < +inf / hi > -inf invariant.
    return _fmin(al + al, _MAXF), _fmax(ah + ah, -_MAXF)


def _mul(al, ah, bl, bh):
    p1 = al * bl
    p2 = al * bh
    p3 = ah * bl
    p4 = ah * bh
    # fmin/fmax ignore the NaNs of 0*inf, which is the interval convention 0*inf = 0 as long as
    # some other product is defined; all four are NaN only for [0,0]*[-inf,inf] (result 0).
    lo = _fmin(_fmin(p1, p2), _fmin(p3, p4))
    hi = _fmax(_fmax(p1, p2), _fmax(p3, p4))
    nan = lo != lo
    if nan.any():
        lo[nan] = 0.0
        hi[nan] = 0.0
    return _dn(lo), _up(hi)


def _mulc(al, ah, c):
    """Multiplication by the finite nonzero constant ``c`` (a Python float)."""
    if c > 0.0:
        return _dn(al * c), _up(ah * c)
    return _dn(ah * c), _up(al * c)


def _div(al, ah, bl, bh):
    q1 = al / bl
    q2 = al / bh
    q3 = ah / bl
    q4 = ah / bh
    lo = _dn(_fmin(_fmin(q1, q2), _fmin(q3, q4)))
    hi = _up(_fmax(_fmax(q1, q2), _fmax(q3, q4)))
    return _viol((bl <= 0.0) & (bh >= 0.0), lo, hi)


def _divc(al, ah, c):
    """Division by the finite nonzero constant ``c``."""
    if c > 0.0:
        return _dn(al / c), _up(ah / c)
    return _dn(ah / c), _up(al / c)


def _inv(al, ah):
    lo = _dn(1.0 / ah)
    hi = _up(1.0 / al)
    return _viol((al <= 0.0) & (ah >= 0.0), lo, hi)


def _sq(al, ah):
    m = _mig(al, ah)
    M = _mag(al, ah)
    return _maximum(_dn(m * m), 0.0), _up(M * M)


def _fabs(al, ah):
    return _mig(al, ah), _mag(al, ah)


def _fmin2(al, ah, bl, bh):
    return _minimum(al, bl), _minimum(ah, bh)


def _fmax2(al, ah, bl, bh):
    return _maximum(al, bl), _maximum(ah, bh)


def _sqrt(al, ah):
    lo = _maximum(_dn(np.sqrt(_maximum(al, 0.0))), 0.0)
    hi = _up(np.sqrt(_maximum(ah, 0.0)))
    return _viol(al < 0.0, lo, hi)


# ----------------------------------------------------------------------------------------------
# Monotone libm functions
# ----------------------------------------------------------------------------------------------


def _exp(al, ah):
    return _maximum(_dnr(np.exp(al)), 0.0), _upr(np.exp(ah))


def _expm1(al, ah):
    return _maximum(_dnr(np.expm1(al)), -1.0), _upr(np.expm1(ah))


def _log(al, ah):
    lo = _dnr(np.log(_maximum(al, 0.0)))
    hi = _upr(np.log(_maximum(ah, 0.0)))
    return _viol(al < 0.0, lo, hi)


def _log1p(al, ah):
    lo = _dnr(np.log1p(_maximum(al, -1.0)))
    hi = _upr(np.log1p(_maximum(ah, -1.0)))
    return _viol(al < -1.0, lo, hi)


def _atan(al, ah):
    return _dnr(np.arctan(al)), _upr(np.arctan(ah))


def _sinh(al, ah):
    return _dnr(np.sinh(al)), _upr(np.sinh(ah))


def _tanh(al, ah):
    return _maximum(_dnr(np.tanh(al)), -1.0), _minimum(_upr(np.tanh(ah)), 1.0)


def _asinh(al, ah):
    return _dnr(np.arcsinh(al)), _upr(np.arcsinh(ah))


def _cosh(al, ah):
    return _maximum(_dnr(np.cosh(_mig(al, ah))), 1.0), _upr(np.cosh(_mag(al, ah)))


def _asin(al, ah):
    lo = _dnr(np.arcsin(np.clip(al, -1.0, 1.0)))
    hi = _upr(np.arcsin(np.clip(ah, -1.0, 1.0)))
    return _viol((al < -1.0) | (ah > 1.0), lo, hi)


def _acos(al, ah):
    lo = _maximum(_dnr(np.arccos(np.clip(ah, -1.0, 1.0))), 0.0)
    hi = _upr(np.arccos(np.clip(al, -1.0, 1.0)))
    return _viol((al < -1.0) | (ah > 1.0), lo, hi)


def _atanh(al, ah):
    lo = _dnr(np.arctanh(np.clip(al, -1.0, 1.0)))
    hi = _upr(np.arctanh(np.clip(ah, -1.0, 1.0)))
    return _viol((al < -1.0) | (ah > 1.0), lo, hi)


def _acosh(al, ah):
    lo = _maximum(_dnr(np.arccosh(_maximum(al, 1.0))), 0.0)
    hi = _upr(np.arccosh(_maximum(ah, 1.0)))
    return _viol(al < 1.0, lo, hi)


def _erf(al, ah):
    from scipy.special import erf

    return _maximum(_dnr(erf(al)), -1.0), _minimum(_upr(erf(ah)), 1.0)


def _floor(al, ah):
    return np.floor(al), np.floor(ah)


def _ceil(al, ah):
    return np.ceil(al), np.ceil(ah)


def _sign(al, ah):
    return np.sign(al), np.sign(ah)


# ----------------------------------------------------------------------------------------------
# Periodic functions
# ----------------------------------------------------------------------------------------------


def _slack(al, ah):
    return _TRIG_REL * _maximum(_maximum(_abs(al), _abs(ah)), 1.0)


def _hits(al, ah, d, phase, period):
    """Whether ``[al - d, ah + d]`` contains a point ``phase + k * period`` (k integer).

    The slack ``d`` (relative 1e-12) dominates the rounding error of the test, so a point that
    truly lies in ``[al, ah]`` is never missed; infinite bounds always hit.
    """
    k = np.ceil((al - d - phase) / period)
    return phase + k * period <= ah + d


def _sin(al, ah):
    d = _slack(al, ah)
    sa = np.sin(al)
    sb = np.sin(ah)
    lo = _where(_hits(al, ah, d, -_HALF_PI, _TWO_PI), -1.0, _maximum(_dnr(_fmin(sa, sb)), -1.0))
    hi = _where(_hits(al, ah, d, _HALF_PI, _TWO_PI), 1.0, _minimum(_upr(_fmax(sa, sb)), 1.0))
    return lo, hi


def _cos(al, ah):
    d = _slack(al, ah)
    ca_ = np.cos(al)
    cb = np.cos(ah)
    lo = _where(_hits(al, ah, d, _PI, _TWO_PI), -1.0, _maximum(_dnr(_fmin(ca_, cb)), -1.0))
    hi = _where(_hits(al, ah, d, 0.0, _TWO_PI), 1.0, _minimum(_upr(_fmax(ca_, cb)), 1.0))
    return lo, hi


def _tan(al, ah):
    pole = _hits(al, ah, _slack(al, ah), _HALF_PI, _PI)
    return _viol(pole, _dnr(np.tan(al)), _upr(np.tan(ah)))


def _atan2(yl, yh, xl, xh):
    # Off the branch cut {x <= 0, y = 0} atan2 is continuous on the box and its extremes are
    # attained at corners (the box lies in a half plane where the angle is quasi-linear).
    c1 = np.arctan2(yl, xl)
    c2 = np.arctan2(yl, xh)
    c3 = np.arctan2(yh, xl)
    c4 = np.arctan2(yh, xh)
    lo = _dnr(_minimum(_minimum(c1, c2), _minimum(c3, c4)))
    hi = _upr(_maximum(_maximum(c1, c2), _maximum(c3, c4)))
    cut = (xl <= 0.0) & (yl <= 0.0) & (yh >= 0.0)
    if cut.any():
        lo = _where(cut, -_PI_UP, lo)
        hi = _where(cut, _PI_UP, hi)
    return lo, hi


def _hypot(al, ah, bl, bh):
    lo = _maximum(_dnr(np.hypot(_mig(al, ah), _mig(bl, bh))), 0.0)
    hi = _upr(np.hypot(_mag(al, ah), _mag(bl, bh)))
    return lo, hi


def _fmod(xl, xh, yl, yh):
    # fmod is exact; it has the sign of x and |fmod(x, y)| <= min(|x|, |y|) (< |y|).
    M = _mag(yl, yh)
    lo = _where(xl >= 0.0, 0.0, _maximum(xl, -M))
    hi = _where(xh <= 0.0, 0.0, _minimum(xh, M))
    same = _mag(xl, xh) < _mig(yl, yh)  # then fmod(x, y) == x
    lo = _where(same, xl, lo)
    hi = _where(same, xh, hi)
    return _viol((yl <= 0.0) & (yh >= 0.0), lo, hi)


def _remainder(xl, xh, yl, yh):
    # IEEE remainder is exact and |remainder(x, y)| <= min(|x|, |y| / 2).
    B = _minimum(_mag(xl, xh), _up(_mag(yl, yh) * 0.5))
    same = _mag(xl, xh) < _dn(_mig(yl, yh) * 0.5)  # then remainder(x, y) == x
    lo = _where(same, xl, -B)
    hi = _where(same, xh, B)
    return _viol((yl <= 0.0) & (yh >= 0.0), lo, hi)


def _copysign(xl, xh, yl, yh):
    m = _mig(xl, xh)
    M = _mag(xl, xh)
    pos = yl > 0.0
    neg = yh < 0.0
    lo = _where(pos, m, -M)
    hi = _where(neg, -m, M)
    return lo, hi


# ----------------------------------------------------------------------------------------------
# Powers
# ----------------------------------------------------------------------------------------------


def _ipow(al, ah, n):
    """``pow(x, n)`` for a constant integer ``n`` (Python float), exact in shape."""
    if n == 0.0:
        return np.ones_like(al), np.ones_like(al)
    if n == 1.0:
        return al, ah
    even = math.fmod(n, 2.0) == 0.0
    if even:
        m = _mig(al, ah)
        M = _mag(al, ah)
        if n > 0:
            return _maximum(_dnr(np.power(m, n)), 0.0), _upr(np.power(M, n))
        return _maximum(_dnr(np.power(M, n)), 0.0), _upr(np.power(m, n))
    if n > 0:
        return _dnr(np.power(al, n)), _upr(np.power(ah, n))
    lo = _dnr(np.power(ah, n))
    hi = _upr(np.power(al, n))
    return _viol((al <= 0.0) & (ah >= 0.0), lo, hi)


def _rpow(al, ah, y):
    """``pow(x, y)`` for a constant non-integer ``y``: defined for ``x >= 0`` only."""
    xl = _maximum(al, 0.0)
    xh = _maximum(ah, 0.0)
    if y > 0:
        lo = _maximum(_dnr(np.power(xl, y)), 0.0)
        hi = _upr(np.power(xh, y))
    else:
        lo = _maximum(_dnr(np.power(xh, y)), 0.0)
        hi = _upr(np.power(xl, y))
    return _viol(al < 0.0, lo, hi)


def _cpow(al, ah, y):
    """``pow(x, y)`` for the constant ``y`` (dispatch integer / non-integer)."""
    if y == math.floor(y) and abs(y) < 2.0**53:
        return _ipow(al, ah, y)
    return _rpow(al, ah, y)


def _pow(xl, xh, yl, yh):
    """General ``pow(x, y) = exp(y log x)`` for a nonnegative base."""
    ll, lh = _log(_maximum(xl, 0.0), _maximum(xh, 0.0))
    ml, mh = _mul(yl, yh, ll, lh)
    el, eh = _exp(ml, mh)
    # extra margin for the error of libm pow itself
    return _viol(xl < 0.0, _maximum(_dnr(el), 0.0), _upr(eh))


# ----------------------------------------------------------------------------------------------
# Comparisons, logic and conditionals (results are 0/1 intervals)
# ----------------------------------------------------------------------------------------------


def _lt(al, ah, bl, bh):
    return _as_f(ah < bl), _as_f(al < bh)


def _le(al, ah, bl, bh):
    return _as_f(ah <= bl), _as_f(al <= bh)


def _eq(al, ah, bl, bh):
    surely = (al == ah) & (bl == bh) & (al == bl)
    maybe = (al <= bh) & (bl <= ah)
    return _as_f(surely), _as_f(maybe)


def _ne(al, ah, bl, bh):
    lo, hi = _eq(al, ah, bl, bh)
    return 1.0 - hi, 1.0 - lo


def _nonzero_all(al, ah):
    return (al > 0.0) | (ah < 0.0)


def _zero_all(al, ah):
    return (al == 0.0) & (ah == 0.0)


def _not(al, ah):
    return _as_f(_zero_all(al, ah)), _as_f((al <= 0.0) & (ah >= 0.0))


def _and(al, ah, bl, bh):
    lo = _nonzero_all(al, ah) & _nonzero_all(bl, bh)
    hi = ~(_zero_all(al, ah) | _zero_all(bl, bh))
    return _as_f(lo), _as_f(hi)


def _or(al, ah, bl, bh):
    lo = _nonzero_all(al, ah) | _nonzero_all(bl, bh)
    hi = ~(_zero_all(al, ah) & _zero_all(bl, bh))
    return _as_f(lo), _as_f(hi)


def _if_else_zero(cl, ch, xl, xh):
    """``c ? x : 0`` (CasADi ``if_else_zero``)."""
    take = _nonzero_all(cl, ch)
    zero = _zero_all(cl, ch)
    lo = _where(take, xl, _where(zero, 0.0, _minimum(xl, 0.0)))
    hi = _where(take, xh, _where(zero, 0.0, _maximum(xh, 0.0)))
    return lo, hi


# op code -> (helper name, arity)
_UNARY = {
    ca.OP_NEG: "_neg",
    ca.OP_SQ: "_sq",
    ca.OP_TWICE: "_twice",
    ca.OP_INV: "_inv",
    ca.OP_SQRT: "_sqrt",
    ca.OP_EXP: "_exp",
    ca.OP_LOG: "_log",
    ca.OP_SIN: "_sin",
    ca.OP_COS: "_cos",
    ca.OP_TAN: "_tan",
    ca.OP_ASIN: "_asin",
    ca.OP_ACOS: "_acos",
    ca.OP_ATAN: "_atan",
    ca.OP_SINH: "_sinh",
    ca.OP_COSH: "_cosh",
    ca.OP_TANH: "_tanh",
    ca.OP_ASINH: "_asinh",
    ca.OP_ACOSH: "_acosh",
    ca.OP_ATANH: "_atanh",
    ca.OP_FABS: "_fabs",
    ca.OP_SIGN: "_sign",
    ca.OP_FLOOR: "_floor",
    ca.OP_CEIL: "_ceil",
    ca.OP_ERF: "_erf",
    ca.OP_LOG1P: "_log1p",
    ca.OP_EXPM1: "_expm1",
    ca.OP_NOT: "_not",
}
_BINARY = {
    ca.OP_ADD: "_add",
    ca.OP_SUB: "_sub",
    ca.OP_MUL: "_mul",
    ca.OP_DIV: "_div",
    ca.OP_POW: "_pow",
    ca.OP_CONSTPOW: "_pow",
    ca.OP_FMIN: "_fmin2",
    ca.OP_FMAX: "_fmax2",
    ca.OP_ATAN2: "_atan2",
    ca.OP_HYPOT: "_hypot",
    ca.OP_FMOD: "_fmod",
    ca.OP_REMAINDER: "_remainder",
    ca.OP_COPYSIGN: "_copysign",
    ca.OP_LT: "_lt",
    ca.OP_LE: "_le",
    ca.OP_EQ: "_eq",
    ca.OP_NE: "_ne",
    ca.OP_AND: "_and",
    ca.OP_OR: "_or",
    ca.OP_IF_ELSE_ZERO: "_if_else_zero",
}
_SPECIAL = (ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST, ca.OP_ASSIGN)

#: Names of the CasADi operation codes :class:`IntervalFunction` can translate.
SUPPORTED_OPS = frozenset(_OP_NAMES[c] for c in (*_UNARY, *_BINARY, *_SPECIAL))

# Operations at which a function can jump (the mean-value form is invalid across them).
_DISCONTINUOUS = frozenset(
    _OP_NAMES[c]
    for c in (
        ca.OP_FLOOR, ca.OP_CEIL, ca.OP_SIGN, ca.OP_FMOD, ca.OP_REMAINDER, ca.OP_COPYSIGN,
        ca.OP_IF_ELSE_ZERO, ca.OP_LT, ca.OP_LE, ca.OP_EQ, ca.OP_NE, ca.OP_NOT, ca.OP_AND,
        ca.OP_OR, ca.OP_ATAN2,
    )
)

_HELPERS = {
    name: obj
    for name, obj in globals().items()
    if name.startswith("_") and callable(obj) and name not in ("_as_f",)
}


def _require_sx(f, what: str = "f") -> None:
    if not isinstance(f, ca.Function):
        raise InputError(what, f"expected a casadi.Function, got {type(f).__name__}")
    if not f.is_a("SXFunction"):
        raise InputError(
            what,
            f"IntervalFunction needs an SX function, got a {f.class_name()} "
            f"(for an MXFunction call f.expand() first)",
        )


class IntervalFunction:
    """Interval extension of an SX casadi.Function, vectorised over boxes.

    The instruction list of `f` is translated once into straight-line numpy code (see the
    module docstring for the soundness model); each call evaluates that code on whole arrays of
    box bounds.

    Parameters
    ----------
    f : casadi.Function
        An SX function (``f.is_a("SXFunction")``).  MX functions must be expanded first.

    Raises
    ------
    ValueError
        (:class:`dob_design.errors.InputError`) if `f` is not an SX function or contains an
        operation that has no interval extension here; the message names the operation.

    Attributes
    ----------
    source : str
        The generated Python source (useful for debugging).
    ops_used : frozenset of str
        Names of the CasADi op codes that occur in `f`.
    nnz_in, nnz_out : tuple of int
        Number of structural nonzeros of each input/output.

    Examples
    --------
    >>> import casadi as ca, numpy as np
    >>> x = ca.SX.sym("x")
    >>> F = IntervalFunction(ca.Function("f", [x], [ca.sin(x)]))
    >>> [(lo, hi)] = F([np.array([[0.0]])], [np.array([[np.pi]])])
    >>> bool(lo[0, 0] <= 0.0 and hi[0, 0] == 1.0)
    True
    """

    def __init__(self, f: ca.Function):
        _require_sx(f)
        self.name = f.name()
        self.nnz_in = tuple(f.nnz_in(i) for i in range(f.n_in()))
        self.nnz_out = tuple(f.nnz_out(i) for i in range(f.n_out()))
        self.source, namespace, self.ops_used = self._translate(f)
        code = compile(self.source, f"<interval:{self.name}>", "exec")
        exec(code, namespace)
        self._fn = namespace["_ivf"]

    @staticmethod
    def _translate(f):
        namespace = dict(_HELPERS)
        namespace["np"] = np
        lines = ["def _ivf(IL, IH, OL, OH):"]
        n_const = 0
        used = set()
        for ins in decode(f):
            used.add(ins.name)
            kind, op, w = ins.kind, ins.op, ins.out[0]
            a = ins.args[0] if ins.args else None
            if kind == "output":
                lines.append(f" OL[{ins.out[0]}][{ins.out[1]}] = l{a}; "
                             f"OH[{ins.out[0]}][{ins.out[1]}] = h{a}")
            elif kind == "input":
                lines.append(f" l{w} = IL[{ins.args[0]}][{ins.args[1]}]; "
                             f"h{w} = IH[{ins.args[0]}][{ins.args[1]}]")
            elif kind == "const":
                c = ins.const
                if math.isnan(c):
                    lo_c, hi_c = -_INF, _INF
                else:
                    lo_c, hi_c = min(c, _MAXF), max(c, -_MAXF)
                cl, ch = f"_CL{n_const}", f"_CH{n_const}"
                namespace[cl] = np.full(1, lo_c)
                namespace[ch] = np.full(1, hi_c)
                n_const += 1
                lines.append(f" l{w} = {cl}; h{w} = {ch}")
            elif kind == "copy":
                lines.append(f" l{w} = l{a}; h{w} = h{a}")
            elif kind in ("cpow", "mulc", "divc"):
                helper = {"cpow": "_cpow", "mulc": "_mulc", "divc": "_divc"}[kind]
                lines.append(f" l{w}, h{w} = {helper}(l{a}, h{a}, {ins.const!r})")
            elif kind == "sq":
                lines.append(f" l{w}, h{w} = _sq(l{a}, h{a})")
            elif op in _UNARY:
                lines.append(f" l{w}, h{w} = {_UNARY[op]}(l{a}, h{a})")
            elif op in _BINARY:
                b = ins.args[1]
                lines.append(f" l{w}, h{w} = {_BINARY[op]}(l{a}, h{a}, l{b}, h{b})")
            else:
                raise InputError(
                    "f",
                    f"unsupported CasADi operation {ins.name} (code {op}) in instruction "
                    f"{ins.k} of function '{f.name()}'; supported: "
                    f"{', '.join(sorted(SUPPORTED_OPS))}",
                )
        lines.append(" return None")
        return "\n".join(lines) + "\n", namespace, frozenset(used)

    def _prepare(self, lo, hi):
        if len(lo) != len(self.nnz_in) or len(hi) != len(self.nnz_in):
            raise InputError(
                "lo/hi", f"expected {len(self.nnz_in)} arrays each (one per input of '{self.name}')"
            )
        IL, IH, widths = [], [], []
        for idx, (a, b, nnz) in enumerate(zip(lo, hi, self.nnz_in)):
            a = np.asarray(a, dtype=float)
            b = np.asarray(b, dtype=float)
            if a.ndim < 2:
                a = a.reshape(nnz, 1)
            if b.ndim < 2:
                b = b.reshape(nnz, 1)
            if a.ndim != 2 or b.ndim != 2 or a.shape[0] != nnz or b.shape[0] != nnz:
                raise InputError(
                    f"lo/hi[{idx}]",
                    f"expected arrays of shape ({nnz}, N) or ({nnz}, 1), "
                    f"got {a.shape} and {b.shape}",
                )
            if not (np.all(a <= b) and np.all(a < _INF) and np.all(b > -_INF)):
                raise InputError(
                    f"lo/hi[{idx}]", "every box needs lo <= hi, no NaN, lo < +inf and hi > -inf"
                )
            IL.append(a)
            IH.append(b)
            widths += [a.shape[1], b.shape[1]]
        try:
            (N,) = np.broadcast_shapes(*((w,) for w in widths)) if widths else (1,)
        except ValueError:
            raise InputError("lo/hi", f"numbers of boxes do not broadcast: {widths}") from None
        return IL, IH, N

    def __call__(self, lo: Sequence, hi: Sequence):
        """Enclose every output over a batch of boxes.

        Parameters
        ----------
        lo, hi : sequence of array_like
            One array per input of the function, shaped ``(nnz_in[i], N)`` or broadcastable
            ``(nnz_in[i], 1)`` (a 1-D array of length ``nnz_in[i]`` is one box); the nonzeros
            are in CasADi order (column-major over the sparsity pattern).  Column ``j`` of all
            inputs together is box ``j``.

        Returns
        -------
        list of tuple of ndarray
            One ``(lo, hi)`` pair per output, each shaped ``(nnz_out[i], N)``, nonzeros in CasADi
            order.  Entries may be infinite (unbounded / undefined somewhere in the box).
        """
        IL, IH, N = self._prepare(lo, hi)
        OL = [np.zeros((n, N)) for n in self.nnz_out]
        OH = [np.zeros((n, N)) for n in self.nnz_out]
        with np.errstate(all="ignore"):
            self._fn(IL, IH, OL, OH)
        return list(zip(OL, OH))


def enclose(f: ca.Function, lo: Sequence, hi: Sequence):
    """One-shot convenience: ``IntervalFunction(f)(lo, hi)``.

    Parameters
    ----------
    f : casadi.Function
        SX function.
    lo, hi : sequence of array_like
        As for :meth:`IntervalFunction.__call__`.

    Returns
    -------
    list of tuple of ndarray
        As for :meth:`IntervalFunction.__call__`.  Build an :class:`IntervalFunction` once
        instead when enclosing repeatedly (translation costs far more than one call).
    """
    return IntervalFunction(f)(lo, hi)


class CentredForm:
    """Centred (mean-value) form enclosure of an SX function with one vector input.

    Over the box ``[c - r, c + r]`` the enclosure is ``f(c) +- |J|max @ r``, where ``f(c)`` is
    enclosed rigorously by interval evaluation at the point ``c`` and ``|J|max`` is the largest
    magnitude of each Jacobian entry over the box (interval enclosure of ``jacobian(f, x)``).
    The result is intersected with the plain interval enclosure, so it is never worse; its
    overestimation of the true range is ``O(r**2)`` instead of the plain form's ``O(r)``, which
    matters for expressions in which variables occur repeatedly.  (``f(c)`` is enclosed by
    interval evaluation rather than by a floating-point value widened by a fixed relative
    margin, because under cancellation the rounding error of ``f(c)`` is not small relative to
    ``f(c)``.)

    The mean-value theorem needs ``f`` continuous on the box with a derivative (almost
    everywhere) inside the Jacobian enclosure: ``fabs``, ``fmin``, ``fmax`` are fine, poles and
    domain boundaries give infinite Jacobian bounds (then the plain form is returned), but
    functions containing discontinuous operations (``floor``, ``sign``, comparisons,
    ``if_else``, ``fmod``, ``atan2``, ...) are rejected.

    The mean-value theorem bounds the exact real-valued function.  To also cover the
    floating-point evaluation at points other than ``c``, the bound is padded on each side by the
    width of the enclosure of ``f(c)`` (a rigorous bound of the accumulated rounding error at
    ``c``, and in practice at nearby points); the plain-form part is rigorous for both.

    Parameters
    ----------
    f : casadi.Function
        SX function with exactly one dense input ``x`` (any shape, used as ``vec(x)``) and one
        output (any sparsity; its nonzeros, in CasADi order, are enclosed).

    Raises
    ------
    ValueError
        (:class:`dob_design.errors.InputError`) for non-SX functions, unsupported operations,
        or the wrong number of inputs/outputs.
    """

    def __init__(self, f: ca.Function):
        _require_sx(f)
        if f.n_in() != 1 or f.n_out() != 1:
            raise InputError("f", f"CentredForm needs exactly one input and one output, got "
                                  f"{f.n_in()} and {f.n_out()}")
        if not f.sparsity_in(0).is_dense():
            raise InputError("f", "CentredForm needs a dense input")
        x = f.sx_in(0)
        y = f.call([x])[0]
        ynz = ca.vertcat(*y.nonzeros()) if y.nnz() else ca.SX(0, 1)
        J = ca.jacobian(ynz, ca.vec(x))
        self.n = x.numel()
        self.m = ynz.numel()
        self._F = IntervalFunction(f)
        bad = sorted(self._F.ops_used & _DISCONTINUOUS)
        if bad:
            raise InputError(
                "f",
                f"CentredForm needs a continuous function; '{f.name()}' contains the "
                f"discontinuous operations {', '.join(bad)} (use IntervalFunction instead)",
            )
        # value and Jacobian over the box in one pass, sharing common subexpressions
        self._FJ = IntervalFunction(ca.Function(f.name() + "_val_jac", [x], [ynz, J]))
        sp = J.sparsity()
        rows = np.asarray(sp.row(), dtype=np.int64)
        self._rows = rows
        self._cols = np.asarray(sp.get_col(), dtype=np.int64)
        from scipy.sparse import csr_matrix

        nz = len(rows)
        self._S = csr_matrix((np.ones(nz), (rows, np.arange(nz))), shape=(self.m, nz))
        kmax = int(np.bincount(rows, minlength=self.m).max()) if nz else 0
        # float sum of k nonnegative products: relative error <= k*2^-53 (+ underflow)
        self._grow = 1.0 + (kmax + 2) * 2.0**-52
        self._tiny = (kmax + 1) * _ABS

    def _point_box(self, c, r):
        c = np.asarray(c, dtype=float)
        r = np.asarray(r, dtype=float)
        if c.ndim < 2:
            c = c.reshape(self.n, 1)
        if r.ndim < 2:
            r = r.reshape(self.n, 1)
        c, r = np.broadcast_arrays(c, r)
        if c.shape[0] != self.n:
            raise InputError("c/r", f"expected shape ({self.n}, N), got {c.shape}")
        if not (np.all(np.isfinite(c)) and np.all(r >= 0.0)):
            raise InputError("c/r", "c must be finite and r >= 0 (no NaN)")
        return c, r

    def __call__(self, c, r):
        """Enclose the output over the boxes ``[c - r, c + r]``.

        Parameters
        ----------
        c, r : array_like
            Centres and radii, shaped ``(n, N)`` (or ``(n,)`` / ``(n, 1)``, broadcast).

        Returns
        -------
        lo, hi : ndarray
            Shaped ``(m, N)`` with ``m`` the number of output nonzeros.
        """
        c, r = self._point_box(c, r)
        with np.errstate(all="ignore"):
            blo = _dn(c - r)
            bhi = _up(c + r)
            reff = _up(_maximum(c - blo, bhi - c))  # box is inside [c - reff, c + reff]
        return self._enclose(c, blo, bhi, reff)

    def box(self, lo, hi):
        """Enclose the output over the boxes ``[lo, hi]`` (centre and radius derived).

        Parameters
        ----------
        lo, hi : array_like
            Box bounds shaped ``(n, N)`` (or broadcastable), finite, ``lo <= hi``.

        Returns
        -------
        lo, hi : ndarray
            Shaped ``(m, N)``.
        """
        lo = np.asarray(lo, dtype=float)
        hi = np.asarray(hi, dtype=float)
        if lo.ndim < 2:
            lo = lo.reshape(self.n, 1)
        if hi.ndim < 2:
            hi = hi.reshape(self.n, 1)
        lo, hi = np.broadcast_arrays(lo, hi)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= hi)):
            raise InputError("lo/hi", "box bounds must be finite with lo <= hi")
        with np.errstate(all="ignore"):
            c = np.clip(0.5 * lo + 0.5 * hi, lo, hi)
            reff = _up(_maximum(c - lo, hi - c))
        return self._enclose(c, lo, hi, reff)

    def first_order(self, lo, hi, columns):
        """The parts of the centred form over the boxes [lo, hi] (n, N), for callers that
        combine several outputs linearly before taking magnitudes (which keeps first-order
        cancellations): for every x in a box, f(x) = f(c) + J(x - c) with f(c) in [cl, ch]
        and J in [jl, jh] entrywise (mean-value theorem; exact real values).

        Returns c (n, N), cl, ch (m, N), and jl, jh (m, len(columns), N), the Jacobian
        enclosure restricted to the given input columns (the other inputs must have zero
        width).
        """
        lo = np.asarray(lo, dtype=float)
        hi = np.asarray(hi, dtype=float)
        c = np.clip(0.5 * lo + 0.5 * hi, lo, hi)
        (_, _), (jl, jh) = self._FJ([lo], [hi])
        (cl, ch), = self._F([c], [c])
        columns = np.asarray(columns, dtype=np.int64)
        m, N = self.m, lo.shape[1]
        JL = np.zeros((m, columns.size, N))
        JH = np.zeros((m, columns.size, N))
        for k, col in enumerate(columns):
            sel = np.flatnonzero(self._cols == col)
            out_rows = self._rows[sel]
            JL[out_rows, k] = jl[sel]
            JH[out_rows, k] = jh[sel]
        return c, cl, ch, JL, JH

    def _enclose(self, c, blo, bhi, reff):
        (pl, ph), (jl, jh) = self._FJ([blo], [bhi])
        (cl, ch), = self._F([c], [c])
        with np.errstate(all="ignore"):
            prod = _mag(jl, jh) * reff[self._cols]
            prod[prod != prod] = _INF  # 0 * inf: unbounded derivative, give up on this term
            rad = np.asarray(self._S @ prod) * self._grow + self._tiny
            # pad: rounding-error allowance for floating-point evaluation (see class docstring)
            R = _up(rad + (ch - cl))
            lo = _dn(cl - R)
            hi = _up(ch + R)
        lo = _maximum(lo, pl)
        hi = _minimum(hi, ph)
        return lo, hi


# ----------------------------------------------------------------------------------------------
# Symmetric interval matrices [mid - rad, mid + rad], stacked (N, n, n): lower bounds of
# lambda_min over every symmetric matrix in them (float errors covered by MARGIN).
# ----------------------------------------------------------------------------------------------


def _symmetric(mid, rad):
    """Symmetrised midpoint and radius (an enclosure of the symmetric matrices in the interval
    matrix), zeroed where an entry is not finite; ``bad`` flags those."""
    bad = ~(np.isfinite(mid).all(axis=(1, 2)) & np.isfinite(rad).all(axis=(1, 2)))
    mid = np.where(bad[:, None, None], 0.0, (mid + mid.transpose(0, 2, 1)) / 2)
    rad = np.where(bad[:, None, None], 0.0, np.maximum(rad, rad.transpose(0, 2, 1)))
    return bad, mid, rad


def _rohn_signs(n):
    return np.array([(1.0,) + z for z in itertools.product((1.0, -1.0), repeat=n - 1)])


def _eig_lower(mid, rad):
    """Rohn: the symmetric interval matrix [mid - rad, mid + rad] has all eigenvalues >=
    min over z in {+-1}^n of lambda_min(mid - diag(z) rad diag(z)); -inf where an entry is not
    finite (nothing proved)."""
    bad, mid, rad = _symmetric(mid, rad)
    b = np.full(mid.shape[0], np.inf)
    for z in _rohn_signs(mid.shape[1]):
        b = np.minimum(b, np.linalg.eigvalsh(mid - (z[:, None] * z[None, :]) * rad)[:, 0])
    b = b - MARGIN * (np.abs(mid).sum(axis=(1, 2)) + np.abs(rad).sum(axis=(1, 2)))
    return np.where(bad, -np.inf, b)


def _weyl_lower(mid, rad):
    """lambda_min over the symmetric interval matrix [mid +- rad] >= lambda_min(mid) - ||rad||_2,
    ||rad||_2 <= sqrt(||rad||_1 ||rad||_inf); float errors covered by the relative MARGIN; -inf
    where an entry is not finite."""
    bad, mid, rad = _symmetric(mid, rad)
    r = np.sqrt(rad.sum(axis=1).max(axis=1) * rad.sum(axis=2).max(axis=1)) * (1 + MARGIN)
    b = np.linalg.eigvalsh(mid)[:, 0] - r - MARGIN * (np.abs(mid).sum(axis=(1, 2)) + r)
    return np.where(bad, -np.inf, b)
