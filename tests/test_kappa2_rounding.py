"""Directed rounding of the kappa2 box bound, checked against exact (mpmath) evaluation at
seeded and adversarial inputs: the contraction's outer roots, the 2x2 spectral-norm bound, the
corner-free convex maximum and its undefined inputs."""

import itertools
from fractions import Fraction

import mpmath
import numpy as np
import pytest

from dob_design.bounds.kappa2_problem import Kappa2Problem
from dob_design.bounds.kappa2_steps import inv_sqrt_up, mul_up, offset_box, outer_roots
from dob_design.bounds.kappa2_wide import convex_box_max, spectral_upper

mpmath.mp.prec = 200
MP = mpmath.mpf


def _spd(rng, m, cond):
    Q, _ = np.linalg.qr(rng.normal(size=(m, m)))
    P = Q @ np.diag(np.geomspace(1.0, cond, m)) @ Q.T
    return (P + P.T) / 2


def _exact_xrange(P, l, i, e):
    """Exact range of x with e_i = x, the others at the floats e, and e' P e <= l."""
    m = P.shape[0]
    Pm = [[MP(float(P[a, b])) for b in range(m)] for a in range(m)]
    others = [k for k in range(m) if k != i]
    b = sum(Pm[i][k] * MP(float(e[k])) for k in others)
    rest = sum(Pm[a][c] * MP(float(e[a])) * MP(float(e[c])) for a in others for c in others)
    disc = b * b - Pm[i][i] * (rest - MP(l))
    if disc < 0:
        return None
    r = mpmath.sqrt(disc)
    return (-b - r) / Pm[i][i], (-b + r) / Pm[i][i]


def test_contract_keeps_every_feasible_point_exactly():
    rng = np.random.default_rng(11)
    m, l = 4, 0.7
    prob = object.__new__(Kappa2Problem)
    prob.P, prob.l = _spd(rng, m, 1e4), l
    w, U = np.linalg.eigh(prob.P)
    for trial in range(40):
        i = trial % m
        others = [k for k in range(m) if k != i]
        # the other coordinates on the weakest direction of P_{-i,-i} (where r_lo is tight),
        # scaled to the boundary, or random
        sub = np.delete(np.delete(prob.P, i, 0), i, 1)
        if trial % 2 == 0:
            v = np.linalg.eigh(sub)[1][:, 0]
        else:
            v = rng.normal(size=m - 1)
        e = np.zeros(m)
        e[others] = v * np.sqrt(l / (v @ sub @ v)) * rng.uniform(0.5, 1.0)
        rng_x = _exact_xrange(prob.P, l, i, e)
        if rng_x is None:
            continue
        lo = np.full((1 + m, 1), -10.0)
        hi = np.full((1 + m, 1), 10.0)
        lo[1:, 0][others] = e[others]
        hi[1:, 0][others] = e[others]
        L, H, ok = prob.contract(lo, hi)
        assert ok[0]
        assert MP(float(L[1 + i, 0])) <= rng_x[0] and MP(float(H[1 + i, 0])) >= rng_x[1]


def test_outer_roots_enclose_the_exact_roots():
    rng = np.random.default_rng(5)
    for trial in range(200):
        k = int(rng.integers(1, 8))
        scale = 10.0 ** rng.uniform(-8, 8, size=(k, 1))
        tlo = rng.normal(size=(k, 1)) * scale
        thi = tlo + np.abs(rng.normal(size=(k, 1))) * scale * 10.0 ** rng.uniform(-16, 0)
        if trial % 3 == 0:  # cancellation: the sum of the terms near zero
            tlo[-1] = -tlo[:-1].sum(axis=0)
            thi[-1] = -thi[:-1].sum(axis=0)
        mig = np.abs(rng.normal(size=(k, 1)))
        m2 = (mig**2).sum(axis=0)
        lam, pii, l = float(rng.uniform(0.1, 2)), float(rng.uniform(0.1, 3)), float(rng.uniform(0.5, 4))
        xm, xp = outer_roots(tlo, thi, m2, lam, pii, l)
        bl = mpmath.fsum(MP(float(t)) for t in tlo[:, 0])
        bh = mpmath.fsum(MP(float(t)) for t in thi[:, 0])
        rl = MP(lam) * mpmath.fsum(MP(float(x)) ** 2 for x in mig[:, 0])
        cc = MP(pii) * (MP(l) - rl)
        if cc < 0:
            continue
        assert MP(float(xp[0])) >= (-bl + mpmath.sqrt(bl * bl + cc)) / MP(pii)
        assert MP(float(xm[0])) <= (-bh - mpmath.sqrt(bh * bh + cc)) / MP(pii)


def test_scale_and_product_rounded_up_exactly():
    rng = np.random.default_rng(2)
    ws = [1.0, 2.0, 3.0, 4.0, 0.37, 1e-5, 1e5] + list(10.0 ** rng.uniform(-6, 6, 200))
    for w in ws:
        x = inv_sqrt_up(float(w))
        assert Fraction(x) ** 2 * Fraction(float(w)) >= 1
    assert inv_sqrt_up(1.0) == 1.0 and inv_sqrt_up(4.0) == 0.5
    for a, b in 10.0 ** rng.uniform(-5, 5, (200, 2)):
        assert Fraction(mul_up(a, b)) >= Fraction(a) * Fraction(b)
    assert mul_up(2.1680553156051325, 1.0) == 2.1680553156051325


def test_offset_box_contains_the_exact_offsets():
    rng = np.random.default_rng(4)
    nom = rng.normal(size=300) * 10.0 ** rng.uniform(-3, 3, 300)
    lo = nom - np.abs(rng.normal(size=300)) * 10.0 ** rng.uniform(-9, 1, 300)
    hi = nom + np.abs(rng.normal(size=300)) * 10.0 ** rng.uniform(-9, 1, 300)
    vlo, vhi = offset_box(lo, hi, nom)
    for j in range(300):
        assert Fraction(float(vlo[j])) <= Fraction(float(lo[j])) - Fraction(float(nom[j]))
        assert Fraction(float(vhi[j])) >= Fraction(float(hi[j])) - Fraction(float(nom[j]))
    # exact differences stay as they are
    assert np.array_equal(offset_box(np.array([0.5]), np.array([1.5]), np.array([1.0]))[0], [-0.5])


def _exact_spec(A):
    M = mpmath.matrix([[MP(float(x)) for x in row] for row in A])
    F = sum(x * x for x in M)
    D = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    return mpmath.sqrt((F + mpmath.sqrt(F * F - 4 * D * D)) / 2)


@pytest.mark.parametrize("scale", [1e-170, 1e-160, 1e-100, 1.0, 1e100, 1e150])
def test_spectral_upper_2x2_against_exact(scale):
    rng = np.random.default_rng(3)
    mats = [rng.normal(size=(2, 2)) for _ in range(50)]
    mats += [np.eye(2), np.array([[1.0, 0.0], [0.0, 0.0]]),           # repeated / rank one
             np.array([[1.0, 1.0], [-1.0, 1.0]]), np.array([[1.0, 1e-9], [0.0, 1.0]])]
    A = np.stack(mats) * scale
    ub = spectral_upper(A)
    for a, u in zip(A, ub):
        assert MP(float(u)) >= _exact_spec(a)


def _exact_convex_max(c, L, a):
    best = None
    for s in itertools.product((-1, 1), repeat=L.shape[1]):
        x = [MP(float(c[i])) + mpmath.fsum(MP(float(L[i, j])) * s[j] for j in range(L.shape[1]))
             for i in range(L.shape[0])]
        v = mpmath.sqrt(mpmath.fsum(t * t for t in x)) + mpmath.fsum(
            MP(float(a[j])) * s[j] for j in range(L.shape[1]))
        best = v if best is None or v > best else best
    return best


def test_convex_box_max_bounds_the_exact_corner_maximum():
    rng = np.random.default_rng(8)
    n, d, N = 3, 4, 60
    c = rng.normal(size=(n, N)) * 10.0 ** rng.uniform(-3, 3, size=N)
    L = rng.normal(size=(n, d, N)) * 10.0 ** rng.uniform(-4, 1, size=N)
    a = rng.normal(size=(d, N)) * 10.0 ** rng.uniform(-4, 1, size=N)
    c[:, 0] = 0.0                        # s = ||c|| = 0
    L[:, :, 1] = 0.0                     # Q = 0
    a[:, 2] = 0.0
    c[:, 3], L[:, :, 3], a[:, 3] = 0.0, 0.0, 0.0
    c[:, 4] = 1e-12; L[:, :, 4] = 1.0    # ||c|| small against the box
    a[:, 5] = -np.einsum("i,ij->j", c[:, 5], L[:, :, 5]) / np.linalg.norm(c[:, 5])  # L'c/||c|| + a ~ 0
    ub = convex_box_max(c, L, a)
    for k in range(N):
        assert MP(float(ub[k])) >= _exact_convex_max(c[:, k], L[:, :, k], a[:, k]), k


def test_convex_box_max_undefined_inputs_bound_nothing():
    c = np.ones((2, 4))
    L = np.ones((2, 3, 4))
    a = np.ones((3, 4))
    c[0, 0] = np.nan
    L[1, 2, 1] = np.inf
    a[0, 2] = np.nan
    c[1, 3] = np.inf
    ub = convex_box_max(c, L, a)
    assert not np.isfinite(ub).any() and not (ub == -np.inf).any()


def test_box_geometry_bounds_the_exact_quadratic_form():
    """qlo <= e' P e and w(C + R eps) <= wc + gw . eps at seeded points of boxes whose centre
    makes P C cancel (ill-conditioned P), against exact rational evaluation."""
    import casadi as ca

    from dob_design.rigorous.interval import IntervalFunction

    rng = np.random.default_rng(9)
    n = 2
    m = 2 * n
    prob = object.__new__(Kappa2Problem)
    prob.n, prob.l = n, 0.9
    prob.P = _spd(rng, m, 1e6)
    prob.Pabs = np.abs(prob.P)
    ee = ca.SX.sym("e", m)
    prob.quad_enc = IntervalFunction(ca.Function("quad", [ee], [ca.bilin(prob.P, ee, ee)]))
    w, U = np.linalg.eigh(prob.P)
    N = 40
    C = np.zeros((1 + m, N))
    C[1:] = U[:, :1] * rng.uniform(0.1, 0.9, N) * np.sqrt(prob.l / w[0])  # P C small: cancels
    C[1:, N // 2:] = rng.normal(size=(m, N - N // 2)) * 0.01
    R = np.zeros((1 + m, N))
    R[1:] = 10.0 ** rng.uniform(-9, -1, (m, N))
    L, H = C - R, C + R
    wc, gw, whi = prob._geometry(L, H, C, R)
    Pf = [[Fraction(float(x)) for x in row] for row in prob.P]
    for k in range(N):
        for _ in range(8):
            eps = rng.choice([-1.0, 1.0], size=m) if _ < 4 else rng.uniform(-1, 1, m)
            y = [Fraction(float(C[1 + i, k])) + Fraction(float(R[1 + i, k])) * Fraction(float(eps[i]))
                 for i in range(m)]
            q = sum(Pf[i][j] * y[i] * y[j] for i in range(m) for j in range(m))
            wex = 2 * (Fraction(prob.l) - q)
            lin = Fraction(float(wc[k])) + sum(Fraction(float(gw[1 + i, k])) * Fraction(float(eps[i]))
                                               for i in range(m))
            assert wex <= lin, k
            if q <= prob.l:
                assert Fraction(float(whi[k])) >= wex, k
