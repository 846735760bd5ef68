"""Certified facts of P_e and the peak-to-peak gains of the nominal error loop, against
closed forms, exact rational arithmetic, mpmath at 50 digits and independent quadratures."""

import math
from fractions import Fraction

import mpmath
import numpy as np
import pytest
from scipy.integrate import quad

from dob_design.errors import SolverError
from dob_design.lyapunov import error_lyapunov, level_set_l, peak_gains

#: integral_0^inf exp(-t) |sin t| dt and integral_0^inf exp(-t) |cos t - sin t| dt
GAMMA1 = 1 / math.tanh(math.pi / 2) / 2
BREAKS = [0.0] + [math.pi / 4 + k * math.pi for k in range(14)]  # zeros of cos t - sin t


def _gamma2():
    """Kp = Kd = 2 I: the integral on each arch between zeros of cos - sin (smooth pieces)."""
    mpmath.mp.dps = 30
    f = lambda t: mpmath.exp(-t) * abs(mpmath.cos(t) - mpmath.sin(t))  # noqa: E731
    pts = [mpmath.mpf(0)] + [mpmath.pi / 4 + k * mpmath.pi for k in range(60)]
    return float(mpmath.fsum(mpmath.quad(f, [a, b]) for a, b in zip(pts, pts[1:])))


GAMMA2 = _gamma2()
COUPLED = (np.array([[4.0, 1.0], [1.0, 3.0]]), np.array([[3.0, 0.5], [0.5, 2.5]]))


def _exact_pd(S) -> bool:
    """Positive definiteness of a rational matrix by exact LDL' (Sylvester)."""
    S = [row[:] for row in S]
    n = len(S)
    for j in range(n):
        if S[j][j] <= 0:
            return False
        for i in range(j + 1, n):
            f = S[i][j] / S[j][j]
            for k in range(j, n):
                S[i][k] -= f * S[j][k]
    return True


@pytest.mark.parametrize("gains", [(2 * np.eye(2), 2 * np.eye(2)), COUPLED,
                                   (np.diag([9.0, 4.0, 1.0]), np.diag([6.0, 4.0, 2.0]))])
def test_lyapunov_inequality_and_eigenvalues_hold_exactly(gains):
    """P_e A_e + A_e' P_e <= -I in exact rationals; lambda_min/max(P_e) enclosed (mpmath at
    50 digits) by intervals at most 1e-14 relative wide; the residual bound covers the
    exact residual norm."""
    ly = error_lyapunov(*gains)
    P = [[Fraction(v) for v in row] for row in ly.P_e]
    A = [[Fraction(v) for v in row] for row in ly.A_e]
    m = len(P)
    S = [[-sum(P[i][k] * A[k][j] + A[k][i] * P[k][j] for k in range(m)) - (i == j)
          for j in range(m)] for i in range(m)]
    assert _exact_pd(S)
    mpmath.mp.dps = 50
    w = sorted(mpmath.eigsy(mpmath.matrix(ly.P_e.tolist()))[0])
    e = ly.eigen
    assert e.min_lo <= w[0] <= e.min_hi and e.max_lo <= w[-1] <= e.max_hi
    assert e.min_hi - e.min_lo <= 1e-14 * e.max_hi and e.max_hi - e.max_lo <= 1e-14 * e.max_hi
    assert (ly.lambda_min, ly.lambda_max) == (e.min_lo, e.max_hi)
    assert ly.lam <= 1 / (2 * w[-1]) and ly.lam >= (1 - 1e-14) / (2 * w[-1])
    # the residual P A + A' P + (1 + 1e-9) I = -S - I + fl(1 + 1e-9) I, symmetric
    rhs = Fraction(1.0 + 1e-9)
    R = mpmath.matrix(m, m)
    for i in range(m):
        for j in range(m):
            x = -S[i][j] + (rhs - 1) * (i == j)
            R[i, j] = mpmath.mpf(x.numerator) / x.denominator
    exact_res = max(abs(x) for x in mpmath.eigsy(R)[0])
    assert exact_res <= ly.residual <= 1e-9


def test_level_set_is_an_upper_bound():
    ly = error_lyapunov(*COUPLED)
    l_w = level_set_l(ly, 0.3, 0.7, w=3.0)
    exact = Fraction(ly.lambda_max) * Fraction(0.3) ** 2 + Fraction(3) * Fraction(0.7) ** 2 / 2
    assert Fraction(l_w) >= exact and l_w <= float(exact) * (1 + 1e-15)


def test_a_loop_that_is_not_hurwitz_is_not_certified():
    """Kp = -I: the Lyapunov equation has a solution, but P_e is not positive definite."""
    with pytest.raises(SolverError):
        error_lyapunov(-np.eye(2), 2 * np.eye(2))


@pytest.mark.parametrize("n", [2, 3])
def test_decoupled_loop_matches_the_closed_forms(n):
    """Kp = Kd = 2 I: H1 = exp(-t) sin t I, H2 = exp(-t)(cos t - sin t) I; the certified
    gains lie above the exact values and within 1e-6 relative of them."""
    g = peak_gains(error_lyapunov(2 * np.eye(n), 2 * np.eye(n)))
    assert GAMMA1 <= g.gamma1 <= GAMMA1 * (1 + 1e-6)
    assert GAMMA2 <= g.gamma2 <= GAMMA2 * (1 + 1e-6)
    assert g.tail <= 1e-8 * g.gamma1 and g.quadrature > 0


def _reference(ly, rows, horizon=60.0):
    """An independent quadrature of ||C exp(A t) B||: exp(A t) from the eigendecomposition of
    A (numpy), adaptive quad on pieces of length 1/2; the sum and its error estimate."""
    n = ly.A_e.shape[0] // 2
    w, V = np.linalg.eig(ly.A_e)
    VB = np.linalg.solve(V, np.vstack([np.zeros((n, n)), np.eye(n)]))

    def norm_h(t):
        return np.linalg.norm(((V * np.exp(w * t)) @ VB).real[rows], 2)

    total, err = 0.0, 0.0
    for a in np.arange(0.0, horizon, 0.5):
        v, e = quad(norm_h, a, a + 0.5, epsabs=1e-13, epsrel=1e-13, limit=200)
        total, err = total + v, err + e
    return total, err


@pytest.mark.parametrize("gains", [COUPLED,
                                   (np.array([[5.0, 1.0, 0.5], [1.0, 4.0, 0.0], [0.5, 0.0, 3.0]]),
                                    np.array([[3.0, 0.2, 0.0], [0.2, 2.0, 0.3], [0.0, 0.3, 2.5]]))])
def test_coupled_gains_bound_an_independent_quadrature(gains):
    """Non-diagonal Kp, Kd: the certified gains lie above an independent quadrature of
    ||H_i(t)|| (less its error estimate) and within 1e-5 relative of it."""
    ly = error_lyapunov(*gains)
    g = peak_gains(ly)
    n = gains[0].shape[0]
    for cert, rows in ((g.gamma1, slice(0, n)), (g.gamma2, slice(n, 2 * n))):
        ref, err = _reference(ly, rows)
        assert ref - err - 1e-12 <= cert <= ref * (1 + 1e-5)


def test_a_coarser_grid_gives_a_larger_but_still_valid_bound():
    ly = error_lyapunov(2 * np.eye(2), 2 * np.eye(2))
    fine, coarse = peak_gains(ly), peak_gains(ly, step=2e-2)
    assert coarse.gamma1 > fine.gamma1 >= GAMMA1 and coarse.gamma2 > fine.gamma2 >= GAMMA2
    assert coarse.gamma1 <= GAMMA1 * (1 + 1e-3)
    assert coarse.quadrature > fine.quadrature
