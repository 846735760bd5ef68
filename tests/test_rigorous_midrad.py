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


# -- eigenvalue and singular-value bounds of symmetric interval matrices ---------------------


def _eigs(X):
    """The eigenvalues of a float symmetric matrix by mpmath at 40 digits (ascending)."""
    return sorted(mpmath.eigsy(mpmath.matrix(X.tolist()), eigvals_only=True))


def _sym_rand(rng, N, n, spread=1.0):
    A = rng.normal(size=(N, n, n)) * spread
    return (A + np.swapaxes(A, -1, -2)) * 0.5


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_eigenvalue_bounds_contain_mpmath_and_are_tight(n, rng):
    """Exact float matrices: both ends proved, within 2^-39 max|lambda| of mpmath's values."""
    X = _sym_rand(rng, 40, n) * np.exp2(rng.integers(-20, 20, 40))[:, None, None]
    lo, hi = midrad.eig_bounds_batch(midrad.exact(X))
    for k in range(X.shape[0]):
        w = _eigs(X[k])
        size = float(max(abs(w[0]), abs(w[-1])))
        assert lo[k] <= w[0] and hi[k] >= w[-1]
        assert float(w[0]) - lo[k] <= 2.0**-39 * size and hi[k] - float(w[-1]) <= 2.0**-39 * size
    np.testing.assert_array_equal(midrad.lambda_min_lower_batch(midrad.exact(X)), lo)
    np.testing.assert_array_equal(midrad.lambda_max_upper_batch(midrad.exact(X)), hi)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_interval_bounds_below_every_sampled_matrix(n, rng):
    """Interval matrices: the lower bound (Weyl, and Rohn's vertices) never above lambda_min of
    a symmetric matrix sampled in the set (mpmath), and within ||rad||_1 + 2^-39 of the
    midpoint's for the well-conditioned cases."""
    from dob_design.rigorous.interval import eig_lower, weyl_lower

    mid = _sym_rand(rng, 6, n) + 4 * np.eye(n)
    rad = np.abs(_sym_rand(rng, 6, n)) * 1e-2
    bw, br = weyl_lower(mid, rad), eig_lower(mid, rad)
    up_ = midrad.lambda_max_upper_batch((mid, rad))
    assert (br >= bw - 1e-12).all()  # Rohn is the exact minimum over the vertices
    for k in range(mid.shape[0]):
        w = _eigs(mid[k])
        assert float(w[0]) - bw[k] <= rad[k].sum(axis=1).max() + 2.0**-39 * float(w[-1])
        samples = [mid[k] + np.outer(z, z) * rad[k] * sgn
                   for z in itertools.product((-1.0, 1.0), repeat=n) for sgn in (-1, 1)]
        for _ in range(20):
            E = rng.uniform(-1, 1, (n, n))
            samples.append(mid[k] + (E + E.T) / 2 * rad[k])
        inside = [S for S in samples if (np.abs(S - mid[k]) <= rad[k]).all()]
        assert len(inside) >= 20  # the float samples that lie in the set
        for S in inside:
            ws = _eigs(S)
            assert br[k] <= ws[0] and bw[k] <= ws[0] and up_[k] >= ws[-1]


def test_adversarial_matrices_give_sound_bounds(rng):
    """Nearly singular, repeated eigenvalues, 1e-300 and 1e300 scales, a failed congruence
    (pad 0) and inf / NaN entries: each bound still holds (mpmath), or is infinite."""
    Q, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    cases = [Q @ np.diag([1e-17, 1.0, 2.0, 3.0]) @ Q.T,          # nearly singular
             Q @ np.diag([3.0, 3.0, 3.0, 3.0 + 1e-15]) @ Q.T,      # repeated eigenvalues
             Q @ np.diag([1e-300, 2e-300, 2e-300, 3e-300]) @ Q.T,  # underflow range
             Q @ np.diag([-1e300, 1e300, 2e300, 3e300]) @ Q.T,
             np.ones((4, 4)), np.zeros((4, 4))]
    X = np.stack([(C + C.T) / 2 for C in cases])
    lo, hi = midrad.eig_bounds_batch(midrad.exact(X))
    lo0, hi0 = midrad.eig_bounds_batch(midrad.exact(X), pads=(0.0,))  # Gershgorin's disks
    for k in range(X.shape[0]):
        w = _eigs(X[k])
        for a, b in ((lo[k], hi[k]), (lo0[k], hi0[k])):
            assert np.isfinite(a) and np.isfinite(b)
            assert a <= w[0] and b >= w[-1]
    assert lo[0] >= -1e-11 and lo[1] >= 3.0 - 1e-11  # the proof held where it should
    # a shift above lambda_min: the Cholesky factor breaks down, Gershgorin's disks remain
    lo_g, _ = midrad.eig_bounds_batch(midrad.exact(X[:2]), pads=(-0.25,))
    gersh = [min(X[k][i, i] - np.abs(X[k][i]).sum() + abs(X[k][i, i]) for i in range(4))
             for k in range(2)]
    for k in range(2):
        assert lo_g[k] <= _eigs(X[k])[0] and lo_g[k] == pytest.approx(gersh[k], rel=1e-12)
    bad = np.stack([np.diag([np.inf, 1.0]), np.diag([np.nan, 1.0]), np.eye(2)])
    lo, hi = midrad.eig_bounds_batch(midrad.exact(bad))
    assert lo[:2].tolist() == [-np.inf, -np.inf] and hi[:2].tolist() == [np.inf, np.inf]
    assert lo[2] <= 1.0 <= hi[2] and lo[2] > 1.0 - 1e-14
    assert midrad.sigma_min_lower_batch(midrad.exact(bad))[:2].tolist() == [0.0, 0.0]


def test_symmetric_part_and_bounds_enclose_exactly(rng):
    """The symmetric part of an interval matrix contains (X + X')/2 of every corner (exact
    fractions); from_bounds contains both ends."""
    A = _rand(rng, (3, 3))
    S = midrad.symmetric_part(A)
    assert (S[0] == S[0].T).all()
    for X in itertools.islice(_corners(A), 64):
        for i, j in itertools.product(range(3), repeat=2):
            assert _contains(S, (X[i][j] + X[j][i]) / 2, i, j)
    lo = rng.normal(size=50) * np.exp2(rng.integers(-40, 40, 50))
    hi = lo + np.abs(rng.normal(size=50)) * np.exp2(rng.integers(-60, 10, 50))
    hi[0] = np.nextafter(lo[0], np.inf)
    mid, rad = midrad.from_bounds(lo, hi)
    for a, b, m, r in zip(lo, hi, mid, rad):
        assert abs(Fraction(m) - Fraction(a)) <= Fraction(r) >= abs(Fraction(b) - Fraction(m))


@pytest.mark.parametrize("shape", [(30, 2, 2), (20, 4, 3), (10, 5, 5)])
def test_smallest_singular_values_below_mpmath_and_tight(shape, rng):
    X = rng.normal(size=shape)
    s = midrad.sigma_min_lower_batch(midrad.exact(X))
    R = np.full(shape, 1e-4)
    sr = midrad.sigma_min_lower_batch((X, R))
    for k in range(shape[0]):
        t = min(mpmath.svd_r(mpmath.matrix(X[k].tolist()), compute_uv=False))
        assert s[k] <= t and (float(t) - s[k]) <= 1e-10 * float(t) ** -1 + 1e-12
        for sgn in (-1.0, 1.0):  # two matrices of the interval
            tw = min(mpmath.svd_r(mpmath.matrix((X[k] + sgn * R[k]).tolist()), compute_uv=False))
            assert sr[k] <= tw
