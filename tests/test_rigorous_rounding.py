"""The directed-rounding family against exact rational arithmetic (fractions)."""

import math
from fractions import Fraction

import numpy as np
import pytest

from dob_design.rigorous.rounding import (MAXF, down, down_add_array, down_array, up,
                                          up_add_array, up_array, up_nonneg, up_sum)


def _floats(rng, count):
    """Seeded floats over the whole exponent range, subnormals and zeros included."""
    x = rng.normal(size=count) * np.exp2(rng.integers(-1070, 1000, count))
    x[:5] = [0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308]
    return x


@pytest.mark.parametrize("op", ["add", "sub", "mul", "div"])
def test_array_bounds_contain_the_exact_result(op, rng):
    a, b = _floats(rng, 1500), _floats(rng, 1500)
    b[b == 0] = 1.0
    with np.errstate(all="ignore"):
        r = {"add": a + b, "sub": a - b, "mul": a * b, "div": a / b}[op]
    ok = np.isfinite(r)
    hi, lo = up_array(r), down_array(r)
    if op in ("add", "sub"):
        hi, lo = up_add_array(r), down_add_array(r)
    for x, y, h, l_ in zip(a[ok], b[ok], hi[ok], lo[ok]):
        X, Y = Fraction(x), Fraction(y)
        exact = {"add": X + Y, "sub": X - Y, "mul": X * Y, "div": X / Y}[op]
        assert Fraction(l_) <= exact <= Fraction(h)


def test_scalar_steps_are_one_ulp_and_exact(rng):
    for x in _floats(rng, 200):
        assert up(x) == math.nextafter(x, math.inf) and down(x) == math.nextafter(x, -math.inf)
    r = 1.0 / 3.0
    assert Fraction(down(r)) < Fraction(1, 3) < Fraction(up(r))
    assert up(math.inf) == math.inf and math.isnan(up(math.nan))


def test_array_widening_is_tight_and_handles_infinities_and_nan():
    x = np.array([1.0, -1.0, 1e300, np.inf, -np.inf, np.nan, 0.0])
    hi, lo = up_array(x), down_array(x)
    assert hi[0] > 1.0 and hi[0] <= 1.0 + 4 * 2.0**-52 and lo[1] < -1.0
    assert hi[3] == np.inf and hi[4] == -MAXF and lo[3] == MAXF and lo[4] == -np.inf
    assert np.isnan(hi[5]) and np.isnan(lo[5])   # NaN is never turned into a finite bound
    assert up_add_array(np.zeros(3)).tolist() == [0.0] * 3 and hi[6] > 0
    y = x.copy()
    up_array(y)
    np.testing.assert_array_equal(y, x)          # the argument is not modified


def test_nonnegative_chains_and_sums(rng):
    """up_nonneg covers a float dot product of k nonnegative terms; up_sum an fsum."""
    for k in (1, 4, 30):
        a, b = rng.random((2, 50, k)) * np.exp2(rng.integers(-40, 40, (2, 50, 1)))
        s = np.zeros(50)
        for j in range(k):
            s = s + a[:, j] * b[:, j]
        bound = up_nonneg(s, 2 * k)
        for i in range(50):
            exact = sum(Fraction(x) * Fraction(y) for x, y in zip(a[i], b[i]))
            assert exact <= Fraction(bound[i]) <= exact * (1 + Fraction(4 * (2 * k + 3), 2**51))
    v = [0.1, 0.2, 0.3, 1e-17]
    assert Fraction(up_sum(v)) >= sum(Fraction(t) for t in v)
