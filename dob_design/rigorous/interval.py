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

This is achieved by outward rounding (the operations: :mod:`dob_design.rigorous.interval_ops`).  Results of ``+ - * /`` and ``sqrt`` (correctly rounded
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
from typing import Sequence

import casadi as ca
import numpy as np

from ..errors import InputError
from .interval_ops import BINARY as _BINARY
from . import midrad
from .interval_ops import HELPERS
from .interval_ops import LIBM_ABS as _ABS
from .interval_ops import SPECIAL as _SPECIAL
from .interval_ops import UNARY as _UNARY
from .rounding import down_array as _dn
from .rounding import up_array as _up
from .sx import OP_NAMES as _OP_NAMES
from .sx import Instruction, decode  # noqa: F401 (re-exported)

__all__ = ["IntervalFunction", "CentredForm", "enclose", "SUPPORTED_OPS",
           "Instruction", "decode", "eig_lower", "weyl_lower"]

_INF = math.inf
_MAXF = float(np.finfo(float).max)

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

_HELPERS = HELPERS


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

    def _columns(self, a, b):
        """Two float arrays as columns (n, N) of one shape (a vector is one column)."""
        a, b = (np.asarray(x, dtype=float) for x in (a, b))
        a, b = (x.reshape(self.n, 1) if x.ndim < 2 else x for x in (a, b))
        return np.broadcast_arrays(a, b)

    def _point_box(self, c, r):
        c, r = self._columns(c, r)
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
            reff = _up(np.maximum(c - blo, bhi - c))  # box is inside [c - reff, c + reff]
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
        lo, hi = self._columns(lo, hi)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= hi)):
            raise InputError("lo/hi", "box bounds must be finite with lo <= hi")
        with np.errstate(all="ignore"):
            c = np.clip(0.5 * lo + 0.5 * hi, lo, hi)
            reff = _up(np.maximum(c - lo, hi - c))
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
            prod = np.maximum(-jl, jh) * reff[self._cols]
            prod[prod != prod] = _INF  # 0 * inf: unbounded derivative, give up on this term
            rad = np.asarray(self._S @ prod) * self._grow + self._tiny
            # pad: rounding-error allowance for floating-point evaluation (see class docstring)
            R = _up(rad + (ch - cl))
            lo = _dn(cl - R)
            hi = _up(ch + R)
        lo = np.maximum(lo, pl)
        hi = np.minimum(hi, ph)
        return lo, hi


# ----------------------------------------------------------------------------------------------
# Symmetric interval matrices [mid - rad, mid + rad], stacked (N, n, n): lower bounds of
# lambda_min over every symmetric matrix in them, proved in midpoint-radius arithmetic
# (dob_design.rigorous.midrad).
# ----------------------------------------------------------------------------------------------


def _rohn_signs(n):
    return np.array([(1.0,) + z for z in itertools.product((1.0, -1.0), repeat=n - 1)])


def eig_lower(mid, rad):
    """Rohn: the symmetric matrices of [mid - rad, mid + rad] have all eigenvalues >=
    min over z in {+-1}^n of lambda_min(mid_s - diag(z) rad_s diag(z)) (mid_s, rad_s: the
    enclosure of the symmetric part, :func:`~dob_design.rigorous.midrad.symmetric_part`);
    each vertex matrix is formed in floating point with its rounding as a radius and bounded by
    :func:`~dob_design.rigorous.midrad.lambda_min_lower_batch`.  -inf where an entry is not
    finite (nothing proved)."""
    mid, rad = midrad.symmetric_part((mid, rad))
    b = np.full(mid.shape[0], np.inf)
    for z in _rohn_signs(mid.shape[1]):
        vm = mid - (z[:, None] * z[None, :]) * rad  # the products by +-1 are exact
        b = np.minimum(b, midrad.lambda_min_lower_batch((vm, _up(np.abs(vm) * 2.0**-53)),
                                                         symmetric=True))
    return np.where(np.isnan(b), -np.inf, b)


def weyl_lower(mid, rad):
    """lambda_min over the symmetric matrices of [mid +- rad] >= lambda_min(mid_s) -
    ||rad_s||_2 (:func:`~dob_design.rigorous.midrad.lambda_min_lower_batch`); -inf where an
    entry is not finite."""
    return midrad.lambda_min_lower_batch((mid, rad))
