"""The direct invariance test (dob_design.bounds.invariance) against dense numpy evaluation of
its inequality on the boundary, and against Young's closed form."""

import math

import numpy as np

from dob_design.bounds.invariance import InvarianceData, mu_direct, prove_decrease
from dob_design.theorems.sharp import mu_invariance

# the paper's example near the design (P_e of Kp = Kd = 2 I; kappa2_w over Omega_w, w = 1/8)
PAPER = InvarianceData(kappa1=1.9597, kappa3=86.72, kappa2_w=24.79, w=0.125,
                       lambda_min=0.30861, lambda_max=1.31639, l_w=0.48420)


def dense_max(d: InvarianceData, mu: float, nc=4001, na=801) -> float:
    """max of -a^2 + kappa1 a c - (w kappa3/mu) c^2 + w kappa2_w c over a dense grid of the
    boundary's image {(a, c): lambda_min a^2 <= l_w - w c^2/2 <= lambda_max a^2}."""
    c = np.linspace(0.0, math.sqrt(2 * d.l_w / d.w), nc)[:, None]
    s = np.maximum(d.l_w - d.w * c**2 / 2, 0.0)
    a = np.sqrt(s / d.lambda_max) + (np.sqrt(s / d.lambda_min) - np.sqrt(s / d.lambda_max)) \
        * np.linspace(0.0, 1.0, na)[None, :]
    f = -a**2 + d.kappa1 * a * c - (d.w * d.kappa3 / mu) * c**2 + d.w * d.kappa2_w * c
    return float(f.max())


def random_data(rng):
    lmin = rng.uniform(0.1, 1.0)
    w = 2.0 ** rng.integers(-6, 3)
    return InvarianceData(kappa1=rng.uniform(0.2, 5), kappa3=rng.uniform(1, 200),
                          kappa2_w=rng.uniform(1, 200), w=w, lambda_min=lmin,
                          lambda_max=lmin * rng.uniform(1, 8), l_w=rng.uniform(0.05, 10))


def test_proved_mu_is_negative_on_the_boundary_and_tight():
    rng = np.random.default_rng(11)
    for d in [PAPER] + [random_data(rng) for _ in range(6)]:
        r = mu_direct(d)
        mu, refuted = r["mu"], r["mu_refuted"]
        assert mu is not None and refuted > mu
        assert refuted <= mu * (1 + 2e-4)
        assert dense_max(d, mu) < 0                 # the claim, on an independent grid
        # just above the bisection bracket the inequality fails somewhere: the test is sharp
        assert dense_max(d, refuted * 1.01) > 0
        assert prove_decrease(d, mu)["proved"] and not prove_decrease(d, refuted * 1.01)["proved"]


def test_direct_test_is_at_least_youngs_bound():
    rng = np.random.default_rng(5)
    for d in [PAPER] + [random_data(rng) for _ in range(8)]:
        lam = 1 / (2 * d.lambda_max)
        young = mu_invariance(d.kappa1, d.kappa3, d.kappa2_w, d.w, lam, d.lambda_max, d.l_w)
        assert mu_direct(d, mu_lo=young)["mu"] >= young
    # on the paper's example the direct test is worth ~20 % over Young
    young = mu_invariance(PAPER.kappa1, PAPER.kappa3, PAPER.kappa2_w, PAPER.w,
                          1 / (2 * PAPER.lambda_max), PAPER.lambda_max, PAPER.l_w)
    assert mu_direct(PAPER)["mu"] > 1.1 * young


def test_no_proof_without_damping_or_budget():
    bad = InvarianceData(1.0, 0.0, 10.0, 1.0, 0.5, 1.0, 1.0)     # kappa3 = 0: no decrease
    assert not prove_decrease(bad, 1e-3)["proved"]
    r = prove_decrease(PAPER, 0.5, max_boxes=1)
    assert not r["proved"] and r["boxes"] == 1 and r["upper"] >= 0
    assert prove_decrease(PAPER, 0.5)["proved"]
    assert not prove_decrease(PAPER, 50.0)["proved"]


def test_boundary_ranges_are_rounded_outward_in_exact_arithmetic():
    """Near c = c_max, l_w - w c^2 / 2 cancels: its float value can be positive where the exact
    one is negative.  The ranges of ||e|| must still hold exactly (checked with fractions), and
    the box bound must dominate f at exact rational points of the region."""
    from fractions import Fraction as F

    from dob_design.bounds.invariance import a_range, boundary_bound

    rng = np.random.default_rng(3)
    cancelled = 0
    for _ in range(4000):
        d = random_data(rng)
        d = InvarianceData(d.kappa1, d.kappa3, d.kappa2_w, rng.uniform(0.1, 4), d.lambda_min,
                           d.lambda_max, d.l_w)   # w not a power of two: c^2 w / 2 rounds
        c = math.sqrt(2 * d.l_w / d.w) * (1 + rng.uniform(-4e-16, 4e-16))
        s_float = d.l_w - d.w * c * c / 2
        s_exact = F(d.l_w) - F(d.w) * F(c) ** 2 / 2
        if s_float > 0 >= s_exact:
            cancelled += 1
        a_lo, a_hi = a_range(d, c, c)
        assert F(a_lo) ** 2 * F(d.lambda_max) <= max(s_exact, F(0))
        assert F(a_hi) ** 2 * F(d.lambda_min) >= s_exact
        c_lo = c * rng.uniform(0, 1)
        lo2, hi2 = a_range(d, c_lo, c)
        s_hi = F(d.l_w) - F(d.w) * F(c_lo) ** 2 / 2
        assert F(hi2) ** 2 * F(d.lambda_min) >= s_hi
        mu = 10.0 ** rng.uniform(-4, 0)
        ub = F(boundary_bound(d, mu, c_lo, c))
        for a in (F(lo2), F(hi2), (F(lo2) + F(hi2)) / 2, F(d.kappa1) * F(c) / 2):
            if not F(lo2) <= a <= F(hi2):
                continue
            for cc in (F(c_lo), F(c)):
                f = (-a * a + F(d.kappa1) * a * cc - F(d.w) * F(d.kappa3) / F(mu) * cc * cc
                     + F(d.w) * F(d.kappa2_w) * cc)
                assert ub >= f
    assert cancelled > 0  # the cancellation case was exercised


def test_compiled_walk_is_the_python_walk():
    """The generated-C branch and bound (the default where a compiler exists) against the
    Python walk, whose bound the tests above check against exact arithmetic and a dense grid:
    the same verdict, box count and bound on proved runs, on runs stopped by the budget and on
    runs stopped at a point where the bound is >= 0 (around each mu the test decides)."""
    import os

    import pytest

    from dob_design.bounds import invariance

    if invariance._c_walk() is None:
        if os.environ.get("CI"):
            raise AssertionError("CI has a C compiler: the compiled walk must be exercised")
        pytest.skip("no C compiler")
    rng = np.random.default_rng(17)
    kinds = set()
    for d in [PAPER] + [random_data(rng) for _ in range(25)]:
        mu0 = mu_direct(d, max_boxes=2000)["mu"]
        for mu in (mu0 * f for f in (0.5, 1.0, 1.0001, 1.5, 10.0)):
            for budget in (1, 7, 300, 20000):
                c = prove_decrease(d, mu, budget)
                p = prove_decrease(d, mu, budget, compiled=False)
                assert c == p
                kinds.add("proved" if p["proved"] else
                          "budget" if p["boxes"] == budget else "point")
    assert kinds == {"proved", "budget", "point"}
