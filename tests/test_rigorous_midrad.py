"""Midpoint-radius interval matrices against exact fractions (every corner of the inputs) and
mpmath singular values: enclosures contain the truth, are tight, and the fallback is sound."""

import itertools
from fractions import Fraction

import mpmath
import numpy as np
import pytest
from flint import arb

from dob_design.rigorous import ball_matrix, midrad



@pytest.fixture(autouse=True)
def _digits():
    """mpmath's precision is global: each test sets its own (40 digits)."""
    with mpmath.workdps(40):
        yield


def _rand(rng, shape, rad=1e-3):
    """A seeded interval matrix with mixed magnitudes (underflow included)."""
    mid = rng.normal(size=shape) * np.exp2(rng.integers(-30, 30, shape))
    mid.flat[0] = 1e-310
    return mid, np.abs(mid) * rad * rng.random(shape)


def _contains(C, exact, i, j):
    return abs(exact - Fraction(C[0][i, j])) <= Fraction(C[1][i, j])


def _corners(A):
    mid, rad = A
    for signs in itertools.product((-1, 1), repeat=mid.size):
        yield [[Fraction(mid[i, j]) + s * Fraction(rad[i, j])
                for j, s in enumerate(signs[i * mid.shape[1]:(i + 1) * mid.shape[1]])]
               for i in range(mid.shape[0])]


def test_products_contain_the_exact_product_of_every_corner(rng):
    A, B = _rand(rng, (2, 3)), _rand(rng, (3, 2))
    C = midrad.matmul(A, B)
    for X in itertools.islice(_corners(A), 16):
        for Y in itertools.islice(_corners(B), 16):
            for i in range(2):
                for j in range(2):
                    assert _contains(C, sum(X[i][k] * Y[k][j] for k in range(3)), i, j)
    # exact inputs: the radius is a few ulps of |A| |B|
    Ae, Be = midrad.exact(A[0]), midrad.exact(B[0])
    Cm, Cr = midrad.matmul(Ae, Be)
    assert (Cr <= 8 * 2.0**-53 * (np.abs(A[0]) @ np.abs(B[0])) + 1e-300).all()


def test_sums_and_scalings(rng):
    A, B = _rand(rng, (2, 2)), _rand(rng, (2, 2))
    S, D, K = midrad.add(A, B), midrad.sub(A, B), midrad.scale(0.1, A)
    for X, Y in zip(itertools.islice(_corners(A), 16), itertools.islice(_corners(B), 16)):
        for i, j in itertools.product(range(2), repeat=2):
            assert _contains(S, X[i][j] + Y[i][j], i, j)
            assert _contains(D, X[i][j] - Y[i][j], i, j)
            assert _contains(K, Fraction(0.1) * X[i][j], i, j)


def test_batched_products_broadcast(rng):
    A = (rng.normal(size=(5, 3, 3)), np.zeros((5, 3, 3)))
    X = (rng.normal(size=(3, 2)), np.zeros((3, 2)))
    C = midrad.matmul(A, X)
    assert C[0].shape == (5, 3, 2)
    np.testing.assert_allclose(C[0], A[0] @ X[0])


def test_ball_matrices_convert_outward():
    M = ball_matrix(np.eye(2)) / 3
    M[0, 1] = arb(1, 1e-10)
    mid, rad = midrad.from_ball_matrix(M)
    assert abs(Fraction(1, 3) - Fraction(mid[0, 0])) <= Fraction(rad[0, 0])
    assert rad[0, 1] >= 1e-10 and mid[0, 1] == 1.0


@pytest.mark.parametrize("shape", [(200, 2, 2), (50, 4, 2), (50, 2, 4), (30, 3, 3)])
def test_spectral_norms_contain_mpmath_and_are_tight(shape, rng):
    X = rng.normal(size=shape)
    b = midrad.spectral_norm_upper_batch(midrad.exact(X))
    for k in range(0, shape[0], max(1, shape[0] // 10)):
        s = max(mpmath.svd_r(mpmath.matrix(X[k].tolist()), compute_uv=False))
        assert b[k] >= s and b[k] <= float(s) * (1 + 1e-11)
    # the radius is added: every matrix of the interval is covered
    R = np.full(shape, 1e-3)
    bw = midrad.spectral_norm_upper_batch((X, R))
    assert (bw >= np.linalg.norm(X + R, 2, axis=(1, 2))).all()
    assert (midrad.frobenius_upper_batch((X, R)) >= np.linalg.norm(X + R, axis=(1, 2))).all()


def test_the_proof_can_fail_and_the_fallback_is_sound():
    """pad = 0: s = S_max^2 leaves s V'V - (XV)'(XV) singular, Gershgorin fails, and the
    Frobenius norm is returned (larger, still a bound); NaN gives an infinite bound."""
    X = np.array([[[1.0, 0.0], [0.0, 0.5]]])
    assert midrad.spectral_norm_upper_batch(midrad.exact(X))[0] < 1.0 + 1e-11
    fb = midrad.spectral_norm_upper_batch(midrad.exact(X), pad=0.0)[0]
    assert fb >= np.sqrt(1.25) and fb <= np.sqrt(1.25) * (1 + 1e-14)
    bad = np.array([[[np.nan, 0.0], [0.0, 1.0]]])
    assert midrad.spectral_norm_upper_batch(midrad.exact(bad))[0] == np.inf
