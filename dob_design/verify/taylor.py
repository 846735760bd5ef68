"""First-order Taylor forms over boxes, the checker's own (numpy, every rounding bounded).

A form over the box ``y = C + R eps`` (eps in [-1, 1]^d) is ``(c, A, e)``: for every eps the
exact value of the function lies in ``c + A . eps + [-e, e]`` (c a float, A floats (d,), e >= 0
bounds the higher-order terms and every rounding error).  :class:`TaylorFunction` evaluates a
CasADi SX function on forms, instruction by instruction (:func:`dob_design.rigorous.sx.decode`),
batched over boxes: written for the verifier, independent of tune's affine evaluator
(:mod:`dob_design.bounds.affine`, generated C).  Rules (t = x - c_x, |t| <= r_x =
sum |A_x| + e_x):

* x +- y, k x, x / k: linear; x y = c_x c_y + c_x l_y + c_y l_x + (rest), |rest| <=
  |c_x| e_y + |c_y| e_x + r_x r_y; x^2: the square of the linear part lies in [0, r^2]
  (centred: c + r^2/2, +- r^2/2);
* 1/y = 1/c - t/c^2 + t^2 / (c^2 y), 0 <= sign(c) t^2 / (c^2 y) <= r^2 / (c^2 (|c| - r))
  (|c| > r, else unbounded): that one-sided remainder is centred;
* sin, cos: Taylor to first order about c, the second derivative bounded by
  min(1, |f(c)| + r) on the box; libm results widened as in
  :mod:`dob_design.bounds.interval` (relative 4e-15 + 1e-300).

Every float operation errs by at most 2^-52 of its rounded result (+ 2^-1074): those bounds
go into e, summed with :func:`~dob_design.rigorous.rounding.up_nonneg`.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..errors import SolverError
from ..rigorous.interval_ops import LIBM_ABS, LIBM_REL
from ..rigorous.rounding import down_array as dn, up_array as up, up_nonneg
from ..rigorous.sx import decode

__all__ = ["TaylorFunction"]

U2 = 2.0**-52


def _sabs(A):
    """sum_i |A_i| over the coefficient axis 0 (a nonnegative sum of d terms)."""
    return np.abs(A).sum(axis=0)


def _rad(f, d):
    c, A, e = f
    return up_nonneg(_sabs(A) + e, d + 1)


def _round(c, A):
    """Bound of the rounding error of forming c and A (one operation each, relative)."""
    return U2 * (np.abs(c) + _sabs(A))


class TaylorFunction:
    """A CasADi SX function ``f(y)`` (one input, dense outputs) on first-order Taylor forms
    (module docstring).  Call with centres C (d, N) and radii R (d, N) (the box C + R eps);
    returns, per output, (c (m, N), A (d, m, N), e (m, N)).

    Raises
    ------
    SolverError
        When the function uses an operation these forms do not cover (the caller falls back).
    """

    OPS = {ca.OP_ADD: "add", ca.OP_SUB: "sub", ca.OP_MUL: "mul", ca.OP_DIV: "div",
           ca.OP_NEG: "neg", ca.OP_TWICE: "twice", ca.OP_SIN: "sin", ca.OP_COS: "cos",
           ca.OP_SQ: "sq", ca.OP_INV: "inv"}

    def __init__(self, f: ca.Function):
        if f.n_in() != 1:
            raise SolverError("verify: Taylor forms need a function of one input")
        self.prog = decode(f)
        self.d = f.nnz_in(0)
        self.nnz_out = [f.nnz_out(i) for i in range(f.n_out())]
        for ins in self.prog:
            if ((ins.kind == "op" and ins.op not in self.OPS)
                    or (ins.kind == "cpow" and ins.const not in (1.0, 2.0))):
                raise SolverError(f"verify: operation {ins.name} has no Taylor form here")

    def __call__(self, C, R):
        d = self.d
        C = np.asarray(C, float)
        R = np.asarray(R, float)
        N = C.shape[1]
        zeroA = np.zeros((d, N))
        zero = np.zeros(N)
        w: dict = {}
        out = [(np.zeros((m, N)), np.zeros((d, m, N)), np.zeros((m, N))) for m in self.nnz_out]
        for ins in self.prog:
            kind = ins.kind
            if kind == "input":
                i = ins.args[1]
                A = zeroA.copy()
                A[i] = R[i]
                w[ins.out[0]] = (C[i], A, zero)
            elif kind == "output":
                c, A, e = w[ins.args[0]]
                o, k = ins.out
                out[o][0][k], out[o][1][:, k], out[o][2][k] = c, A, e
            elif kind == "const":
                v = ins.const
                w[ins.out[0]] = ((np.full(N, v), zeroA, zero) if np.isfinite(v) else
                                 (zero, zeroA, np.full(N, np.inf)))
            elif kind == "copy":
                w[ins.out[0]] = w[ins.args[0]]
            elif kind == "mulc":
                w[ins.out[0]] = self._mulc(w[ins.args[0]], ins.const)
            elif kind == "divc":
                x = w[ins.args[0]]
                w[ins.out[0]] = self._divc(x, ins.const)
            elif kind == "sq":
                w[ins.out[0]] = self._sq(w[ins.args[0]])
            elif kind == "cpow":
                p = ins.const
                x = w[ins.args[0]]
                w[ins.out[0]] = self._sq(x) if p == 2 else x      # p is 1 or 2 (checked)
            else:
                name = self.OPS[ins.op]
                a = w[ins.args[0]]
                if name in ("add", "sub", "mul", "div"):
                    b = w[ins.args[1]]
                    w[ins.out[0]] = getattr(self, "_" + name)(a, b)
                else:
                    w[ins.out[0]] = getattr(self, "_" + name)(a)
        return out

    # -- the rules ------------------------------------------------------------------------------

    def _add(self, x, y, sign=1.0):
        c = x[0] + sign * y[0]
        A = x[1] + sign * y[1]
        e = up_nonneg(x[2] + y[2] + _round(c, A), self.d + 4)
        return c, A, e

    def _sub(self, x, y):
        return self._add(x, y, -1.0)

    def _neg(self, x):
        return -x[0], -x[1], x[2]

    def _twice(self, x):
        return 2.0 * x[0], 2.0 * x[1], up(2.0 * x[2])

    def _mulc(self, x, k):
        c = k * x[0]
        A = k * x[1]
        return c, A, up_nonneg(abs(k) * x[2] + _round(c, A), self.d + 4)

    def _divc(self, x, k):
        c = x[0] / k
        A = x[1] / k
        return c, A, up_nonneg(x[2] / abs(k) + _round(c, A), self.d + 4)

    def _mul(self, x, y):
        d = self.d
        c1, A1, e1 = x
        c2, A2, e2 = y
        c = c1 * c2
        P, Q = c1 * A2, c2 * A1
        A = P + Q
        r1, r2 = _rad(x, d), _rad(y, d)
        rnd = U2 * np.abs(c) + 2.0**-51 * (_sabs(P) + _sabs(Q))
        e = up_nonneg(np.abs(c1) * e2 + np.abs(c2) * e1 + r1 * r2 + rnd, 2 * d + 10)
        return c, A, e

    def _sq(self, x):
        d = self.d
        c1, A1, e1 = x
        r1 = _rad(x, d)
        h = 0.5 * (r1 * r1)
        c = c1 * c1 + h
        A = 2.0 * c1 * A1
        rnd = 2.0**-51 * (np.abs(c) + _sabs(A))
        e = up_nonneg(2.0 * np.abs(c1) * e1 + h + rnd, d + 10)
        return c, A, e

    def _inv(self, y):
        d = self.d
        c2, A2, e2 = y
        r2 = _rad(y, d)
        m = dn(np.abs(c2) - r2)                    # >= 0 only if the box keeps y from 0
        s = dn(c2 * c2)
        ok = (m > 0) & (s > 0)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            # t^2 / (c^2 y) has the sign of c on the box: its range [0, q] sign(c) is
            # centred (c shifted by q/2, e gets q/2), which halves that remainder
            h = 0.5 * up_nonneg((r2 * r2) / s / m, 3)
            c = 1.0 / c2 + np.sign(c2) * h
            A = -A2 / (c2 * c2)
            rest = e2 / s + h
            e = up_nonneg(rest + U2 * np.abs(c) + 2.0**-50 * _sabs(A), d + 12)
        c = np.where(ok, c, 0.0)
        A = np.where(ok, A, 0.0)
        e = np.where(ok & np.isfinite(e), e, np.inf)
        return c, A, e

    def _div(self, x, y):
        return self._mul(x, self._inv(y))

    def _trig(self, x, fn, dfn):
        d = self.d
        c1, A1, e1 = x
        r1 = _rad(x, d)
        f0 = fn(c1)
        g0 = dfn(c1)
        ferr = LIBM_REL * np.abs(f0) + LIBM_ABS
        gerr = LIBM_REL * np.abs(g0) + LIBM_ABS
        A = g0 * A1
        curv = np.minimum(1.0, up(np.abs(f0) + ferr + r1))   # |f''| = |f| <= |f(c)| + r
        e = up_nonneg(ferr + (np.abs(g0) + gerr) * e1 + gerr * _sabs(A1)
                      + 0.5 * curv * r1 * r1 + U2 * _sabs(A), d + 12)
        return f0, A, e

    def _sin(self, x):
        return self._trig(x, np.sin, np.cos)

    def _cos(self, x):
        return self._trig(x, np.cos, lambda v: -np.sin(v))
