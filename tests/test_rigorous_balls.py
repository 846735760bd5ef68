"""Ball-arithmetic helpers against exact fractions and mpmath at 50 digits: each enclosure
contains the truth, is tight, and a case that must fail is not proved."""

from fractions import Fraction

import mpmath
import numpy as np
import pytest
from flint import arb

from dob_design.rigorous import (ball, ball_matrix, eigenvalue_bounds, is_positive_definite,
                                 lower, spectral_norm_upper, upper)
from dob_design.rigorous.balls import lower_array, upper_array
from dob_design.rigorous.rounding import down, up



@pytest.fixture(autouse=True)
def _digits():
    """mpmath's precision is global: each test sets its own (50 digits)."""
    with mpmath.workdps(50):
        yield


def _exact(x: arb) -> Fraction:
    m, e = (int(v) for v in x.mid().man_exp())
    return Fraction(m) * Fraction(2) ** e


def test_floats_convert_exactly(rng):
    for x in rng.normal(size=50) * np.exp2(rng.integers(-1000, 1000, 50)):
        b = ball(x)
        assert b.rad() == 0 and _exact(b) == Fraction(x)
    assert ball(Fraction(1, 3)).contains(arb(1) / 3)
    A = rng.normal(size=(3, 2))
    M = ball_matrix(A)
    assert all(_exact(M[i, j]) == Fraction(A[i, j]) for i in range(3) for j in range(2))


def test_upper_and_lower_are_the_nearest_safe_floats():
    third = arb(1) / 3
    hi, lo = upper(third), lower(third)
    assert Fraction(lo) < Fraction(1, 3) < Fraction(hi)
    # the nearest safe floats: one step inward is no longer a bound of the ball
    assert Fraction(down(hi)) < _exact(third.upper()) and Fraction(up(lo)) > _exact(third.lower())
    assert upper(0.1) == 0.1 == lower(0.1)       # an exact float is its own bound
    assert upper(arb(2) ** 2000) == np.inf and lower(-(arb(2) ** 2000)) == -np.inf
    assert upper(arb("nan")) == np.inf and lower(arb("nan")) == -np.inf
    wide = arb(1, 0.5)
    assert lower(wide) <= 0.5 and upper(wide) >= 1.5


def _spd(rng, n, cond):
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (Q * np.geomspace(1.0, 1.0 / cond, n)) @ Q.T


def _mp_eigs(A):
    return sorted(mpmath.eigsy(mpmath.matrix(A.tolist()))[0])


@pytest.mark.parametrize("n, cond", [(2, 10.0), (4, 1e3), (6, 1e8)])
def test_positive_definite_matrices_are_proved(n, cond, rng):
    A = _spd(rng, n, cond)
    A = (A + A.T) / 2
    assert is_positive_definite(A)
    w = _mp_eigs(A)
    assert not is_positive_definite(A - float(w[0]) * 1.0000001 * np.eye(n))  # indefinite


def test_singular_indefinite_and_wide_matrices_are_not_proved():
    assert is_positive_definite([[1.0, 1.0], [1.0, 1.0 + 2.0**-40]])   # det 2^-40 > 0
    assert not is_positive_definite([[1.0, 1.0], [1.0, 1.0]])          # singular
    assert not is_positive_definite([[1.0, 2.0], [2.0, 1.0]])          # indefinite
    wide = ball_matrix([[1.0, 0.0], [0.0, 1.0]])
    wide[1, 0] = arb(0, 2)                                             # contains [[1, 2], [2, 1]]
    assert not is_positive_definite(wide)
    with pytest.raises(ValueError):
        is_positive_definite(np.ones((2, 3)))


@pytest.mark.parametrize("A", [np.diag([3.0, 3.0, 1.0]), np.array([[2.0, 1.0], [1.0, 2.0]]),
                               "random"])
def test_eigenvalue_enclosures_contain_mpmath_and_are_tight(A, rng):
    if isinstance(A, str):
        B = rng.normal(size=(6, 6))
        A = (B + B.T) / 2
    e = eigenvalue_bounds(A)
    w = _mp_eigs(A)
    scale = float(max(abs(w[0]), abs(w[-1])))
    assert e.min_lo <= w[0] <= e.min_hi and e.max_lo <= w[-1] <= e.max_hi
    assert e.min_hi - e.min_lo <= 1e-14 * scale and e.max_hi - e.max_lo <= 1e-14 * scale


def test_spectral_norm_upper_bound(rng):
    for shape in ((2, 2), (5, 3), (3, 5)):
        X = rng.normal(size=shape)
        truth = mpmath.svd_r(mpmath.matrix(X.tolist()), compute_uv=False)
        s = max(truth)
        b = spectral_norm_upper(X)
        assert b >= s and b <= float(s) * (1 + 1e-13)
    # a ball matrix: the bound covers every corner of the balls
    M = ball_matrix(np.eye(2))
    M[0, 1] = arb(0, 0.25)
    b = spectral_norm_upper(M)
    for c in (-0.25, 0.25):
        assert b >= np.linalg.norm(np.array([[1.0, c], [0.0, 1.0]]), 2)
    assert spectral_norm_upper(np.zeros((2, 2))) <= 1e-7


def test_elementwise_bounds_of_ball_matrices():
    M = ball_matrix(np.eye(2)) / 3
    hi, lo = upper_array(M), lower_array(M)
    assert Fraction(hi[0, 0]) > Fraction(1, 3) > Fraction(lo[0, 0]) and hi[0, 1] == 0.0
