"""Ball arithmetic (python-flint's ``arb`` / ``arb_mat``): exact conversion in, directed
conversion out, and matrix facts proved over balls.

A ball ``[m +/- r]`` contains the exact result of every operation applied to it (Arb rounds
its radius outward); a float is a dyadic rational, so :func:`ball` and :func:`ball_matrix`
convert exactly.  :func:`upper` / :func:`lower` turn a ball into a float bound of every number
it contains, with an exact comparison of the endpoint and the float (so the bound is the
nearest float on the safe side).

Matrix facts (the matrices are small: 2n x 2n with n the number of joints):

* :func:`is_positive_definite`: an LDL' factorisation in ball arithmetic with every pivot's
  lower end > 0 proves every symmetric matrix whose lower triangle lies in the balls positive
  definite (Sylvester: the pivots are the ratios of consecutive leading principal minors);
* :func:`eigenvalue_bounds`: two-sided enclosures of lambda_min and lambda_max of a symmetric
  matrix (PD proofs of ``A - lo I`` and ``hi I - A`` for the outer ends, Rayleigh quotients
  of the float eigenvectors for the inner ends);
* :func:`spectral_norm_upper`: ``||M||_2 <= sqrt(hi)`` with ``hi I - M' M`` proved PD.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
from flint import arb, arb_mat, ctx

from .rounding import down, up

__all__ = ["ball", "ball_matrix", "upper", "lower", "upper_array", "lower_array",
           "midpoint_array", "precision", "is_positive_definite", "EigenBounds",
           "eigenvalue_bounds", "spectral_norm_upper", "PREC"]

#: working precision (bits) of the matrix proofs: a shift of 2^-50 relative to the scale is
#: resolved with ample room, so the enclosures are tight to about 1e-15 relative
PREC = 128


@contextmanager
def precision(bits: int = PREC):
    """Run a block with Arb's working precision set to ``bits`` (restored afterwards)."""
    with ctx.workprec(int(bits)):
        yield


def ball(x) -> arb:
    """The exact ball of a float, int or :class:`fractions.Fraction` (radius 0 for a float or
    int; a Fraction with a non-dyadic denominator is enclosed at the working precision)."""
    if isinstance(x, arb):
        return x
    if isinstance(x, Fraction):
        return arb(x.numerator) / x.denominator
    if isinstance(x, (int, np.integer)):
        return arb(int(x))
    return arb(float(x))


def ball_matrix(A) -> arb_mat:
    """The exact ball matrix of a float array (an :class:`arb_mat` is returned unchanged)."""
    if isinstance(A, arb_mat):
        return A
    A = np.atleast_2d(np.asarray(A, dtype=float))
    if A.ndim != 2:
        raise ValueError(f"ball_matrix: expected a matrix, got shape {A.shape}")
    return arb_mat([[arb(float(v)) for v in row] for row in A])


def _exact(x: arb) -> Fraction:
    """The exact dyadic value of an exact ball (an Arb endpoint)."""
    m, e = x.man_exp()
    m, e = int(m), int(e)
    return Fraction(m * 2**e) if e >= 0 else Fraction(m, 2**-e)


def _to_float_up(x: arb) -> float:
    """The least float >= the exact value of an exact ball."""
    q = _exact(x)
    try:
        f = float(q)  # correctly rounded
    except OverflowError:
        return float("inf") if q > 0 else -float(np.finfo(float).max)
    return f if Fraction(f) >= q else up(f)


def upper(x) -> float:
    """A float >= every number in the ball ``x`` (``+inf`` if ``x`` is not finite or NaN)."""
    x = ball(x)
    if not x.is_finite():
        return float("inf")
    return _to_float_up(x.upper())


def lower(x) -> float:
    """A float <= every number in the ball ``x`` (``-inf`` if ``x`` is not finite or NaN)."""
    x = ball(x)
    if not x.is_finite():
        return -float("inf")
    return -_to_float_up(-x.lower())


def upper_array(M) -> np.ndarray:
    """Elementwise :func:`upper` of a ball matrix."""
    M = ball_matrix(M)
    return np.array([[upper(M[i, j]) for j in range(M.ncols())] for i in range(M.nrows())])


def lower_array(M) -> np.ndarray:
    """Elementwise :func:`lower` of a ball matrix."""
    M = ball_matrix(M)
    return np.array([[lower(M[i, j]) for j in range(M.ncols())] for i in range(M.nrows())])


def midpoint_array(M) -> np.ndarray:
    """The midpoints of a ball matrix rounded to floats (an estimate, not a bound)."""
    M = ball_matrix(M)
    return np.array([[float(M[i, j].mid()) for j in range(M.ncols())]
                     for i in range(M.nrows())])


def is_positive_definite(M, prec: int = PREC) -> bool:
    """Prove positive definiteness: True only if every symmetric matrix whose lower triangle
    lies in the balls of ``M`` is positive definite.

    LDL' without square roots in ball arithmetic: ``d_j = M_jj - sum_k L_jk^2 d_k`` and
    ``L_ij = (M_ij - sum_k L_ik L_jk d_k) / d_j``; the proof holds if every ``d_j`` has a
    lower end > 0.  False means "not proved" (indefinite, singular, or balls too wide).
    """
    with precision(prec):
        M = ball_matrix(M)
        n = M.nrows()
        if M.ncols() != n:
            raise ValueError(f"is_positive_definite: matrix is {n} x {M.ncols()}, not square")
        L = [[arb(0)] * n for _ in range(n)]
        d = [arb(0)] * n
        for j in range(n):
            s = M[j, j]
            for k in range(j):
                s -= L[j][k] * L[j][k] * d[k]
            if not (s.is_finite() and s > 0):  # arb's > holds only if it holds for all points
                return False
            d[j] = s
            for i in range(j + 1, n):
                t = M[i, j]
                for k in range(j):
                    t -= L[i][k] * L[j][k] * d[k]
                L[i][j] = t / s
        return True


@dataclass(frozen=True)
class EigenBounds:
    """Proved enclosures ``min_lo <= lambda_min <= min_hi`` and
    ``max_lo <= lambda_max <= max_hi`` of a symmetric matrix."""

    min_lo: float
    min_hi: float
    max_lo: float
    max_hi: float


def _shift_proof(M: arb_mat, est: float, scale: float, sign: int, prec: int) -> float:
    """The float ``b`` nearest to ``est`` for which ``sign (M - b I)`` is proved PD: a lower
    bound of lambda_min (sign +1) or an upper bound of lambda_max (sign -1)."""
    n = M.nrows()
    gap = scale * 2.0**-50
    for _ in range(60):
        b = est - sign * gap
        b = down(b) if sign > 0 else up(b)
        with precision(prec):
            S = M - arb_mat(n, n, [arb(b) if i == j else arb(0)
                                   for i in range(n) for j in range(n)])
            if sign < 0:
                S = -S
        if is_positive_definite(S, prec):
            return b
        gap *= 4.0
    return -float("inf") if sign > 0 else float("inf")


def _rayleigh(M: arb_mat, v: np.ndarray, prec: int) -> arb:
    """The ball of ``v' M v / v' v`` for a float vector v (exact inputs)."""
    with precision(prec):
        x = ball_matrix(v.reshape(-1, 1))
        return (x.transpose() * M * x)[0, 0] / (x.transpose() * x)[0, 0]


def eigenvalue_bounds(A, prec: int = PREC) -> EigenBounds:
    """Enclose lambda_min and lambda_max of a symmetric matrix (float array or ball matrix,
    of which the lower triangle is used).

    A float estimate (numpy's ``eigh`` of the midpoints) is turned into bounds: the outer
    ends by PD proofs of ``A - lo I`` and ``hi I - A`` (shift 2^-50 of the scale, widened
    until the proof holds), the inner ends by the Rayleigh quotients of the float
    eigenvectors (lambda_min <= v' A v / v' v <= lambda_max for every v != 0).  A ball matrix
    encloses the eigenvalues of every symmetric matrix in it only for the outer ends; the
    inner ends then hold for some matrix in the ball (they bound the midpoint's eigenvalues
    if the balls are exact).
    """
    with precision(prec):
        M = ball_matrix(A)
        n = M.nrows()
        # symmetrise from the lower triangle: the proofs read only that triangle
        M = arb_mat(n, n, [M[max(i, j), min(i, j)] for i in range(n) for j in range(n)])
    mid = midpoint_array(M)
    w, V = np.linalg.eigh(mid)
    scale = float(np.abs(w).max()) or 1.0
    min_lo = _shift_proof(M, float(w[0]), scale, +1, prec)
    max_hi = _shift_proof(M, float(w[-1]), scale, -1, prec)
    min_hi = min(upper(_rayleigh(M, V[:, 0], prec)), max_hi)
    max_lo = max(lower(_rayleigh(M, V[:, -1], prec)), min_lo)
    return EigenBounds(min_lo, min_hi, max_lo, max_hi)


def spectral_norm_upper(M, prec: int = PREC) -> float:
    """An upper bound of ``||M||_2`` for every matrix in the ball matrix ``M``: ``sqrt(hi)``
    rounded up, where ``hi I - M' M`` is proved positive definite (M' M is formed in ball
    arithmetic, so it contains X' X for every X in the balls)."""
    with precision(prec):
        M = ball_matrix(M)
        G = M.transpose() * M
    hi = eigenvalue_bounds(G, prec).max_hi
    if not np.isfinite(hi):
        return float("inf")
    if hi <= 0:
        return 0.0
    with precision(prec):
        return upper(ball(hi).sqrt())
