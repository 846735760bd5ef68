"""The interval operations of :mod:`dob_design.rigorous.interval`: one function per CasADi
operation, on arrays of lower and upper bounds, with outward rounding.

Each operation keeps the soundness model of :mod:`dob_design.rigorous.interval` (outward
rounding of every result, [-inf, inf] where an operation is undefined, never NaN).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from .rounding import down_add_array as _dn0
from .rounding import down_array as _dn
from .rounding import up_add_array as _up0
from .rounding import up_array as _up

__all__ = ["HELPERS", "UNARY", "BINARY", "SPECIAL", "LIBM_ABS"]

_INF = math.inf
_MAXF = float(np.finfo(float).max)
_PI = math.pi
_TWO_PI = 2.0 * math.pi
_HALF_PI = 0.5 * math.pi
_PI_UP = float(np.nextafter(math.pi, math.inf))
_REL = 4e-15  # relative margin for libm results (numpy vs. glibc differ by <= 5 ulps)
_ABS = 1e-300  # absolute margin for libm results (subnormal range)
_TRIG_REL = 1e-12  # relative slack when deciding whether an interval contains an extremum/pole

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


#: op code -> name of its helper (one operand, two operands) and the codes handled inline
UNARY, BINARY, SPECIAL = _UNARY, _BINARY, _SPECIAL
#: relative and absolute margins of libm results
LIBM_REL, LIBM_ABS = _REL, _ABS
#: the helpers by name: the namespace the generated interval code runs in
HELPERS = {name: obj for name, obj in globals().items()
           if name.startswith("_") and not name.startswith("__") and callable(obj)
           and name != "_as_f"}
