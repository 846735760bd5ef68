"""Affine arithmetic (first-order Taylor forms with a rigorous remainder) over CasADi SX
instruction lists (decoded by :func:`dob_design.rigorous.sx.decode`): the numpy
implementation, the operation tuples it and the generated C run, and
:class:`AffineFunction`, which runs the same arithmetic as generated C
(:mod:`dob_design.rigorous.compiled`) when a compiler is available.
"""

from __future__ import annotations

import ctypes
import math

import casadi as ca
import numpy as np

from ..errors import InputError
from .compiled import DOUBLE_P as _dp
from .compiled import as_double_p as _ptr
from .compiled import build_library, c_source, content_key, memo, pool, split_runs
from .rounding import NONNEG_ABS
from .sx import decode

__all__ = ["AffineFunction", "box_form_inputs", "instructions", "segment_forms"]

# ----------------------------------------------------------------------------------------------
# Affine arithmetic (first-order Taylor forms with a rigorous remainder) over SX instruction lists
# ----------------------------------------------------------------------------------------------
#
# Over a box y = c + diag(r) eps, eps in [-1, 1]^d, every intermediate x of the straight-line code
# is enclosed by a form  x in x0 + sum_j x_j eps_j + [-xe, xe]  (xe >= 0), valid for every point of
# the box (the same eps for all intermediates, so correlations through the inputs are kept).
# Products and nonlinear functions push their second-order terms into xe (Lagrange remainders),
# so on small boxes the linear part is the exact first-order expansion and xe = O(r^2).
#
# Soundness model (as in interval.py): IEEE double with round-to-nearest, no FMA contraction.
# Every operation adds a bound of its own rounding error to xe: a result of k correctly rounded
# operations errs by at most k 2^-53 relative per term, covered by the 2^-52 / 2^-50 multiples of
# the magnitudes below; nonnegative sums of a few dozen terms are rounded up by the factor
# (1 + 2^-46) plus 1e-300 (absolute, subnormal range).  libm sin/cos are assumed accurate to a
# relative 4e-15 plus 1e-300 (the margin interval.py uses).  Overflow or an undefined operation
# (division by a form containing zero, sqrt of a negative range) makes xe infinite or NaN; the
# bound of that box is then +inf (nothing certified there).

_U2 = 2.0**-52
_U8 = 2.0**-50
_RU = 1.0 + (30 + 2) * 2.0**-51   # up_nonneg(x, 30): exactly 1 + 2^-46, as the C kernels
_TA = NONNEG_ABS
_LREL = 4e-15
_LABS = 1e-300

#: CasADi op codes the affine evaluator translates.
_AA_OPS = {ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST, ca.OP_ASSIGN, ca.OP_ADD, ca.OP_SUB,
           ca.OP_MUL, ca.OP_DIV, ca.OP_NEG, ca.OP_TWICE, ca.OP_SQ, ca.OP_INV, ca.OP_SIN,
           ca.OP_COS, ca.OP_SQRT}


def _ru(x):
    """:func:`~dob_design.rigorous.rounding.up_nonneg` with k = 30 (factor 1 + 2^-46, the
    generated C's ``ru``), inlined: the hot path of the affine evaluator."""
    return x * _RU + _TA


def _aa_add(a, b):
    c = a[0] + b[0]
    lin = a[1] + b[1]
    e = _ru(a[2] + b[2] + _U2 * (np.abs(c) + np.abs(lin).sum(axis=0)))
    return c, lin, e


def _aa_sub(a, b):
    c = a[0] - b[0]
    lin = a[1] - b[1]
    e = _ru(a[2] + b[2] + _U2 * (np.abs(c) + np.abs(lin).sum(axis=0)))
    return c, lin, e


def _aa_neg(a):
    return -a[0], -a[1], a[2]


def _aa_twice(a):
    return 2.0 * a[0], 2.0 * a[1], 2.0 * a[2]


def _aa_mulc(a, k):
    c = a[0] * k
    lin = a[1] * k
    e = _ru(abs(k) * a[2] + _U2 * (np.abs(c) + np.abs(lin).sum(axis=0)))
    return c, lin, e


def _aa_divc(a, k):
    c = a[0] / k
    lin = a[1] / k
    e = _ru(a[2] / abs(k) + _U2 * (np.abs(c) + np.abs(lin).sum(axis=0)))
    return c, lin, e


def _aa_mul(a, b):
    sa = np.abs(a[1]).sum(axis=0)
    sb = np.abs(b[1]).sum(axis=0)
    aa, ab = np.abs(a[0]), np.abs(b[0])
    c = a[0] * b[0]
    lin = a[0] * b[1] + b[0] * a[1]
    e = _ru(aa * b[2] + ab * a[2] + (sa + a[2]) * (sb + b[2])
            + _U2 * (np.abs(c) + aa * sb + ab * sa))
    return c, lin, e


def _aa_sq(a):
    R = np.abs(a[1]).sum(axis=0) + a[2]
    h = 0.5 * R * R
    c = a[0] * a[0] + h
    lin = (2.0 * a[0]) * a[1]
    e = _ru(2.0 * np.abs(a[0]) * a[2] + h + _U2 * (np.abs(c) + h + np.abs(lin).sum(axis=0)))
    return c, lin, e


def _aa_inv(a):
    x0 = a[0]
    sa = np.abs(a[1]).sum(axis=0)
    R = _ru(sa + a[2])
    m = np.abs(x0) - R
    m = m - np.abs(m) * _U8 - _TA  # rounded down: min |x| over the form
    bad = ~(m > 0)
    s = 1.0 / x0
    k = -(s * s)
    rem = _ru(R * R / (x0 * x0 * np.where(bad, 1.0, m)))
    remh = 0.5 * rem
    c = s + np.sign(x0) * remh
    lin = k * a[1]
    ak = np.abs(k)
    e = _ru(ak * a[2] + remh + _U8 * (np.abs(s) + np.abs(c) + remh + ak * (sa + a[2])))
    e = np.where(bad, np.inf, e)
    return c, lin, e


def _aa_sqrt(a):
    x0 = a[0]
    sa = np.abs(a[1]).sum(axis=0)
    R = _ru(sa + a[2])
    m = x0 - R
    m = m - np.abs(m) * _U8 - _TA
    bad = ~(m > 0)
    s = np.sqrt(np.where(bad, 1.0, x0))
    k = 0.5 / s
    # sqrt(x) = sqrt(x0) + (x - x0) / (2 sqrt(x0)) - (x - x0)^2 / (8 xi^1.5), xi >= m
    mm = np.where(bad, 1.0, m)
    rem = _ru(R * R / (8.0 * mm * np.sqrt(mm)))
    remh = 0.5 * rem
    c = s - remh
    lin = k * a[1]
    e = _ru(k * a[2] + remh + _U8 * (s + np.abs(c) + remh + k * (sa + a[2])))
    e = np.where(bad, np.inf, e)
    return c, lin, e


def _aa_trig(a, cosine):
    x0 = a[0]
    sa = np.abs(a[1]).sum(axis=0)
    R = _ru(sa + a[2])
    s0, c0 = np.sin(x0), np.cos(x0)
    if cosine:  # cos x = cos x0 - sin x0 (x - x0) - cos(xi) (x - x0)^2 / 2
        v0, d0 = c0, -s0
    else:       # sin x = sin x0 + cos x0 (x - x0) - sin(xi) (x - x0)^2 / 2
        v0, d0 = s0, c0
    M2 = np.minimum(1.0, np.abs(v0) + R + 2 * _LREL)
    rem = _ru(0.5 * R * R * M2)
    lin = d0 * a[1]
    ad = np.abs(d0)
    e = _ru(ad * a[2] + rem + _LREL * np.abs(v0) + _LABS
            + (_LREL * ad + _LABS) * (sa + a[2]) + _U2 * np.abs(lin).sum(axis=0))
    wide = ~(sa * (1 + _U2) + e <= 2.0)  # the form is wider than [-1, 1]: use that instead
    if wide.any():
        v0 = np.where(wide, 0.0, v0)
        lin = np.where(wide, 0.0, lin)
        e = np.where(wide, 1.0, e)
    return v0, lin, e


#: The name of each operation of the arithmetic below, by CasADi op code.
_AA_NAMES = {ca.OP_ADD: "add", ca.OP_SUB: "sub", ca.OP_MUL: "mul", ca.OP_DIV: "div",
             ca.OP_NEG: "neg", ca.OP_TWICE: "twice", ca.OP_SQ: "sq", ca.OP_INV: "inv",
             ca.OP_SIN: "sin", ca.OP_COS: "cos", ca.OP_SQRT: "sqrt"}


def instructions(f: ca.Function):
    """The instruction list (:func:`dob_design.rigorous.sx.decode`) as the tuples this
    arithmetic and its generated C run: MUL/DIV by a known constant are mulc/divc, x*x sq."""
    ops = []
    for ins in decode(f):
        if ins.op not in _AA_OPS:
            raise InputError("f", f"affine arithmetic: unsupported CasADi operation "
                                  f"{ins.name} in '{f.name()}'")
        w = ins.out[0]
        if ins.kind == "output":
            ops.append(("out", ins.out[0], ins.out[1], ins.args[0]))
        elif ins.kind == "input":
            ops.append(("in", w, ins.args[0], ins.args[1]))
        elif ins.kind == "const":
            ops.append(("const", w, ins.const))
        elif ins.kind == "copy":
            ops.append(("copy", w, ins.args[0]))
        elif ins.kind in ("mulc", "divc"):
            ops.append((ins.kind, w, ins.args[0], ins.const))
        elif ins.kind == "sq":
            ops.append(("sq", w, ins.args[0]))
        else:
            name = _AA_NAMES[ins.op]
            ops.append((name, w, ins.args[0]) + ((ins.args[1],) if name in
                                                 ("add", "sub", "mul", "div") else ()))
    return ops


#: the instruction lists decoded in this process, by the content of the function (its
#: serialisation): the kappa2 searches over nested level sets decode the same g, D and T once
#: (the compiled kernel is looked up by its source, :func:`~.compiled.build_library`)
_DECODED: dict = {}


def box_form_inputs(L, H):
    """Centres and radii with [L, H] inside [C - R, C + R] in exact arithmetic."""
    C = 0.5 * L + 0.5 * H
    C = np.minimum(np.maximum(C, L), H)
    R = np.maximum(C - L, H - C)
    R = R + R * _U8 + _TA
    return C, R


class AffineFunction:
    """Affine-arithmetic enclosure of an SX function of one dense input over boxes.

    ``forms(L, H)`` returns ``(c, lin, e)`` shaped (m, N), (m, d, N), (m, N): every output k at
    every point ``C + R eps`` of box j lies in ``c[k, j] + lin[k, :, j] @ eps +- e[k, j]``, with
    ``C, R = box_form_inputs(L, H)``.  Generated C when a compiler is available (``compiled``),
    otherwise the numpy implementation of the same operations.
    """

    def __init__(self, f: ca.Function, use_c: bool = True, threads: int | None = None):
        if f.n_in() != 1 or f.n_out() != 1 or not f.sparsity_in(0).is_dense():
            raise InputError("f", "affine evaluation needs one dense input and one output")
        self.name = f.name()
        self.d, self.m, self.sz_w = f.nnz_in(0), f.nnz_out(0), f.sz_w()
        self.threads = None if threads is None else max(1, int(threads))
        self.ops = memo(_DECODED, content_key(f), lambda: instructions(f), 256)
        self._fn = None
        if use_c:
            cname = "aa_" + "".join(ch if ch.isalnum() else "_" for ch in self.name)
            lib = build_library(c_source(self.ops, cname, self.d, self.sz_w, self.m), cname)
            if lib is not None:
                fn = getattr(lib, cname)
                fn.restype = None
                fn.argtypes = [ctypes.c_long, _dp, _dp, _dp]
                self._fn = fn

    @property
    def compiled(self) -> bool:
        return self._fn is not None

    def raw(self, C, R) -> np.ndarray:
        """Forms as one array (N, m, d + 2): [c, lin..., e] (compiled path only)."""
        C = np.ascontiguousarray(C, dtype=float)
        R = np.ascontiguousarray(R, dtype=float)
        N = C.shape[1]
        out = np.empty((N, self.m, self.d + 2))
        if N == 0:
            return out

        def run(a, b):
            # column slices of C, R are strided: copy them (rows of ``out`` are contiguous)
            Cs = np.ascontiguousarray(C[:, a:b])
            Rs = np.ascontiguousarray(R[:, a:b])
            self._fn(b - a, _ptr(Cs), _ptr(Rs), out[a:b].ctypes.data_as(_dp))

        split_runs(run, N) if self.threads is None else self._run_fixed(run, N)
        return out


    def _run_fixed(self, run, N):
        parts = min(self.threads, max(1, N // 256))
        cuts = [N * i // parts for i in range(parts + 1)]
        list(pool().map(lambda i: run(cuts[i], cuts[i + 1]), range(parts)))

    def forms(self, C, R, numpy: bool = False):
        if self._fn is not None and not numpy:
            out = self.raw(C, R)
            return _unbounded_where_undefined(out[:, :, 0].T, out[:, :, 1:-1].transpose(1, 2, 0),
                                              out[:, :, -1].T)
        return self.forms_numpy(C, R)

    def forms_numpy(self, C, R):
        C = np.asarray(C, dtype=float)
        R = np.asarray(R, dtype=float)
        d, N = self.d, C.shape[1]
        w: dict = {}
        zero_l = np.zeros((d, N))
        zero = np.zeros(N)
        outs = [None] * self.m
        with np.errstate(all="ignore"):
            for op in self.ops:
                kind, s = op[0], op[1]
                if kind == "out":
                    outs[op[2]] = w[op[3]]
                elif kind == "in":
                    lin = np.zeros((d, N))
                    lin[op[3]] = R[op[3]]
                    w[s] = (C[op[3]].copy(), lin, zero)
                elif kind == "const":
                    c = op[2]
                    if math.isfinite(c):
                        w[s] = (np.full(N, c), zero_l, zero)
                    else:
                        w[s] = (zero, zero_l, np.full(N, np.inf))
                elif kind == "copy":
                    w[s] = w[op[2]]
                elif kind == "add":
                    w[s] = _aa_add(w[op[2]], w[op[3]])
                elif kind == "sub":
                    w[s] = _aa_sub(w[op[2]], w[op[3]])
                elif kind == "mul":
                    w[s] = _aa_mul(w[op[2]], w[op[3]])
                elif kind == "div":
                    w[s] = _aa_mul(w[op[2]], _aa_inv(w[op[3]]))
                elif kind == "mulc":
                    w[s] = _aa_mulc(w[op[2]], op[3])
                elif kind == "divc":
                    w[s] = _aa_divc(w[op[2]], op[3])
                elif kind == "neg":
                    w[s] = _aa_neg(w[op[2]])
                elif kind == "twice":
                    w[s] = _aa_twice(w[op[2]])
                elif kind == "sq":
                    w[s] = _aa_sq(w[op[2]])
                elif kind == "inv":
                    w[s] = _aa_inv(w[op[2]])
                elif kind == "sqrt":
                    w[s] = _aa_sqrt(w[op[2]])
                elif kind == "sin":
                    w[s] = _aa_trig(w[op[2]], False)
                elif kind == "cos":
                    w[s] = _aa_trig(w[op[2]], True)
                else:  # pragma: no cover - _instructions only emits the kinds above
                    raise InputError("f", f"internal: unknown affine op {kind}")
        return _unbounded_where_undefined(np.stack([o[0] for o in outs]),
                                          np.stack([o[1] for o in outs]),
                                          np.stack([o[2] for o in outs]))


def _unbounded_where_undefined(c, lin, e):
    """Forms with a non-finite part (overflow, NaN of an undefined operation) become
    ``0 +- inf``: the enclosure of that box certifies nothing (both evaluator paths)."""
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(c) | ~np.isfinite(lin).all(axis=1) | ~(e < np.inf)
    return (np.where(bad, 0.0, c), np.where(bad[:, None], 0.0, lin), np.where(bad, np.inf, e))


def segment_forms(value: "AffineFunction", jacobian: "AffineFunction", C, R,
                  jacobian_forms=None):
    """Second-order forms of f over the boxes C + R eps, eps in [-1, 1]^d, from ``value``, the
    affine evaluator of f (m outputs), at the centres and ``jacobian``, that of its Jacobian
    (d blocks of m outputs, block i = df/dx_i), over the boxes: the Jacobian's form at the
    points C + s R eps of the segment from the centre has its eps scaled by s, so integrating
    df/dx_i (C + s R eps) R_i eps_i over s in [0, 1] gives, for every point of the box,

        f(C + R eps) = f0 + sum_i eps_i lin_i + sum_ik eps_i eps_k quad_ik + delta,
        lin_i = R_i J_i0,  quad_ik = R_i J_ik / 2,  |delta| <= rem = e0 + sum_i R_i Je_i

    (J_i0 + sum_k J_ik eps_k +- Je_i the Jacobian's form, f0 +- e0 the value's at the centre),
    the rounding of the float products in ``rem`` (``jacobian_forms``: the Jacobian's forms
    over these boxes when the caller has them). The remainder is of third order in the
    width, where an affine form's own remainder (the second-order terms of every operation,
    taken in absolute value) is of second order. Returns (f0 (m, N), lin (m, d, N), quad
    (m, d, d, N), rem (m, N)); a part that is not finite makes ``rem`` infinite."""
    C = np.asarray(C, dtype=float)
    R = np.asarray(R, dtype=float)
    d, N = C.shape
    m = value.m
    if jacobian.m != m * d:
        raise InputError("jacobian", f"expected {m * d} outputs (d blocks of {m}), got "
                         f"{jacobian.m}")
    f0, _, e0 = value.forms(C, np.zeros_like(R))
    jc, jl, je = jacobian.forms(C, R) if jacobian_forms is None else jacobian_forms
    jc, jl, je = jc.reshape(d, m, N), jl.reshape(d, m, d, N), je.reshape(d, m, N)
    with np.errstate(all="ignore"):
        lin = (jc * R[:, None, :]).transpose(1, 0, 2)                      # (m, d, N)
        quad = (jl * (0.5 * R)[:, None, None, :]).transpose(1, 0, 2, 3)    # (m, d, d, N)
        rem = (e0 + (je * R[:, None, :]).sum(axis=0)
               + 2.0**-52 * (np.abs(lin).sum(axis=1) + np.abs(quad).sum(axis=(1, 2))))
        # float sums of nonnegative terms, at most 2 d^2 + 4 roundings deep
        rem = rem * (1 + (2 * d * d + 8) * 2.0**-52) + _LABS
    bad = ~(np.isfinite(f0) & np.isfinite(lin).all(axis=1) & np.isfinite(quad).all(axis=(1, 2))
            & (rem < np.inf))
    rem = np.where(bad, np.inf, rem)
    return (np.where(bad, 0.0, f0), np.where(bad[:, None], 0.0, lin),
            np.where(bad[:, None, None], 0.0, quad), rem)
