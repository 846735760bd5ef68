"""Tests of dob_design.rigorous.interval: soundness by sampling, exactness, tightness, errors."""

import math
import zlib

import casadi as ca
import numpy as np
import pytest

from dob_design.rigorous.interval import SUPPORTED_OPS, CentredForm, IntervalFunction, enclose

N_SAMPLES = 2000


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------


def _sample_points(rng, lo, hi, n):
    """n points per box (lo, hi shaped (d, B)); returns (d, B, n) incl. both corners."""
    d, B = lo.shape
    u = rng.uniform(size=(d, B, n))
    u[:, :, 0] = 0.0
    u[:, :, 1] = 1.0
    if n > 2:  # a few mixed corners
        u[:, :, 2:6] = rng.integers(0, 2, size=(d, B, 4))
    pts = lo[:, :, None] + u * (hi - lo)[:, :, None]
    return np.clip(pts, lo[:, :, None], hi[:, :, None])


def _check_encloses(f, lo, hi, rng, n=N_SAMPLES, enclosure=None):
    """f: SX Function with one dense vector input; lo, hi: (d, B).  Returns the enclosure."""
    xs = f.sx_in(0)
    y = f.call([xs])[0]
    g = ca.Function("g", [xs], [ca.vertcat(*y.nonzeros())])  # output nonzeros as a column
    if enclosure is None:
        (enclosure,) = IntervalFunction(f)([lo], [hi])
    d, B = lo.shape
    pts = _sample_points(rng, lo, hi, n).reshape(d, B * n)
    vals = np.asarray(g.map(B * n)(pts))  # (m, B*n)
    m = vals.shape[0]
    vals = vals.reshape(m, B, n)
    elo, ehi = enclosure
    assert elo.shape == (m, B) and ehi.shape == (m, B)
    assert not np.isnan(elo).any() and not np.isnan(ehi).any()
    finite = ~np.isnan(vals)
    below = finite & (vals < elo[:, :, None])
    above = finite & (vals > ehi[:, :, None])
    if below.any() or above.any():
        i, b, s = np.argwhere(below | above)[0]
        raise AssertionError(
            f"value {vals[i, b, s]!r} at {pts.reshape(d, B, n)[:, b, s]} outside "
            f"[{elo[i, b]!r}, {ehi[i, b]!r}] (output nz {i}, box {b})"
        )
    return enclosure


def _boxes(rng, centre_lo, centre_hi, widths, n_random=6):
    """Boxes with random centres in [centre_lo, centre_hi] (arrays (d,)) and given half widths,
    plus degenerate boxes (lo == hi)."""
    centre_lo = np.asarray(centre_lo, float)
    centre_hi = np.asarray(centre_hi, float)
    los, his = [], []
    for w in widths:
        c = rng.uniform(centre_lo[:, None], centre_hi[:, None], size=(len(centre_lo), n_random))
        r = np.abs(w) * rng.uniform(0.2, 1.0, size=c.shape)
        los.append(c - r)
        his.append(c + r)
    c = rng.uniform(centre_lo[:, None], centre_hi[:, None], size=(len(centre_lo), 3))
    los.append(c)
    his.append(c.copy())
    return np.hstack(los), np.hstack(his)


def _fun(expr_fn, d):
    x = ca.SX.sym("x", d)
    return ca.Function("f", [x], [expr_fn(x)])


def _mass2(q, a1, a2, a3):
    c = ca.cos(q)
    return ca.vertcat(
        ca.horzcat(a1 + 2 * a2 * c, a3 + a2 * c),
        ca.horzcat(a3 + a2 * c, a3),
    )


def _mass3(x):
    """Mass matrix of a 3-link planar arm; x = [q1, q2, q3, m1, m2, m3] (unit lengths)."""
    q = x[0:3]
    m = x[3:6]
    lc, li = 0.5, 1.0
    th = [q[0], q[0] + q[1], q[0] + q[1] + q[2]]
    M = ca.SX(3, 3)
    for i in range(3):
        # Jacobian of the centre of mass of link i
        Jv = ca.SX(2, 3)
        for j in range(i + 1):
            sx = 0
            sy = 0
            for k in range(j, i + 1):
                lk = lc if k == i else li
                sx += -lk * ca.sin(th[k])
                sy += lk * ca.cos(th[k])
            Jv[0, j] = sx
            Jv[1, j] = sy
        Jw = ca.SX(1, 3)
        for j in range(i + 1):
            Jw[0, j] = 1
        M += m[i] * ca.mtimes(Jv.T, Jv) + m[i] / 12 * ca.mtimes(Jw.T, Jw)
    return M


def _forward_dyn2(x):
    """qdd of a 2-link arm; x = [q1, q2, qd1, qd2, tau1, tau2, a1, a2, a3, b1, b2]."""
    q1, q2, qd1, qd2, t1, t2, a1, a2, a3, b1, b2 = ca.vertsplit(x)
    M = _mass2(q2, a1, a2, a3)
    s2 = ca.sin(q2)
    h = ca.vertcat(-a2 * s2 * (2 * qd1 * qd2 + qd2**2), a2 * s2 * qd1**2)
    g = ca.vertcat(b1 * ca.cos(q1) + b2 * ca.cos(q1 + q2), b2 * ca.cos(q1 + q2))
    return ca.mtimes(ca.inv(M), ca.vertcat(t1, t2) - h - g)


# ----------------------------------------------------------------------------------------------
# soundness by sampling
# ----------------------------------------------------------------------------------------------

SCALAR_CASES = {
    # name: (expression, centre range, half widths)
    "sin": (ca.sin, (-7.0, 7.0), [1e-6, 0.3, 2.0, 10.0]),
    "cos": (ca.cos, (-7.0, 7.0), [1e-6, 0.3, 2.0, 10.0]),
    "tan": (ca.tan, (-1.2, 1.2), [1e-6, 0.05, 0.3]),
    "atan": (ca.atan, (-5.0, 5.0), [1e-6, 1.0, 20.0]),
    "exp": (ca.exp, (-5.0, 5.0), [1e-6, 1.0, 4.0]),
    "log": (ca.log, (2.0, 10.0), [1e-6, 0.5, 1.9]),
    "sqrt": (ca.sqrt, (2.0, 10.0), [1e-6, 0.5, 2.0]),
    "x*x": (lambda x: x * x, (-2.0, 2.0), [1e-6, 0.5, 3.0]),
    "x^3": (lambda x: x**3, (-2.0, 2.0), [1e-6, 0.5, 3.0]),
    "x^-3": (lambda x: ca.constpow(x, -3), (1.0, 3.0), [1e-6, 0.5, 0.9]),
    "x^-2": (lambda x: ca.constpow(x, -2), (-3.0, 3.0), [1e-6, 0.5]),
    "x^2.5": (lambda x: x**2.5, (1.0, 3.0), [1e-6, 0.5, 1.0]),
    "x^-0.5": (lambda x: x**-0.5, (1.0, 3.0), [1e-6, 0.5, 1.0]),
    "inv": (lambda x: 1 / x, (1.0, 3.0), [1e-6, 0.5, 0.9]),
    "asin": (ca.asin, (-0.5, 0.5), [1e-6, 0.2, 0.45]),
    "acos": (ca.acos, (-0.5, 0.5), [1e-6, 0.2, 0.45]),
    "sinh": (ca.sinh, (-3.0, 3.0), [1e-6, 1.0]),
    "cosh": (ca.cosh, (-3.0, 3.0), [1e-6, 1.0, 3.0]),
    "tanh": (ca.tanh, (-3.0, 3.0), [1e-6, 1.0, 5.0]),
    "asinh": (ca.asinh, (-3.0, 3.0), [1e-6, 1.0]),
    "acosh": (ca.acosh, (2.0, 4.0), [1e-6, 0.9]),
    "atanh": (ca.atanh, (-0.5, 0.5), [1e-6, 0.4]),
    "erf": (ca.erf, (-2.0, 2.0), [1e-6, 1.0]),
    "expm1": (ca.expm1, (-2.0, 2.0), [1e-6, 1.0]),
    "log1p": (ca.log1p, (0.0, 2.0), [1e-6, 0.9]),
    "fabs": (ca.fabs, (-2.0, 2.0), [1e-6, 1.0, 3.0]),
    "sign": (ca.sign, (-2.0, 2.0), [1e-6, 1.0, 3.0]),
    "floor/ceil": (lambda x: ca.floor(x) + ca.ceil(2 * x), (-2.0, 2.0), [1e-6, 1.0]),
    "sin of sum": (lambda x: ca.sin(x + 0.3) * ca.cos(2 * x - 1.0), (-4.0, 4.0), [1e-6, 0.2, 1.0]),
    "if_else": (lambda x: ca.if_else(x > 0.5, x**2, -x), (-1.0, 2.0), [1e-6, 0.3, 1.0]),
}


@pytest.mark.parametrize("name", sorted(SCALAR_CASES))
def test_scalar_functions_enclose_samples(name):
    expr, (clo, chi), widths = SCALAR_CASES[name]
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    f = _fun(lambda x: expr(x[0]), 1)
    lo, hi = _boxes(rng, [clo], [chi], widths)
    _check_encloses(f, lo, hi, rng)


BINARY_CASES = {
    "polynomial": (
        lambda x: 3 * x[0] ** 3 - 2 * x[0] * x[1] ** 2 + x[1] ** 4 - 5 + x[0] * x[1],
        ([-2, -2], [2, 2]),
        [1e-6, 0.1, 1.0],
    ),
    "division": (
        lambda x: (x[0] + 1) / (x[1] ** 2 + 0.5) - x[0] / (x[1] + 3.0),
        ([-2, -1], [2, 1]),
        [1e-6, 0.1, 0.9],
    ),
    "atan2": (lambda x: ca.atan2(x[0], x[1]), ([-2, -2], [2, 2]), [1e-6, 0.1, 1.0]),
    "hypot": (lambda x: ca.hypot(x[0], x[1]), ([-2, -2], [2, 2]), [1e-6, 0.1, 1.0]),
    "norm": (lambda x: ca.norm_2(x), ([-2, -2], [2, 2]), [1e-6, 0.1, 3.0]),
    "fmin/fmax": (lambda x: ca.fmin(x[0], x[1]) - 2 * ca.fmax(x[0], -x[1]), ([-2, -2], [2, 2]),
                  [1e-6, 1.0]),
    "pow": (lambda x: x[0] ** x[1], ([0.5, -2], [3, 2]), [1e-6, 0.1, 0.45]),
    "fmod": (lambda x: ca.fmod(x[0], x[1]), ([-5, 1], [5, 3]), [1e-6, 0.3, 2.0]),
    "remainder": (lambda x: ca.remainder(x[0], x[1]), ([-5, 1], [5, 3]), [1e-6, 0.3, 2.0]),
    "copysign": (lambda x: ca.copysign(x[0], x[1]), ([-2, -2], [2, 2]), [1e-6, 1.0]),
    "logic": (
        lambda x: ca.if_else(ca.logic_and(x[0] < x[1], ca.logic_not(x[0] == 0.25)), x[0], x[1])
        + ca.logic_or(x[0] >= 1, x[1] != 0.5) + (x[0] <= x[1]),
        ([-1, -1], [1, 1]),
        [1e-6, 0.1, 1.0],
    ),
}


@pytest.mark.parametrize("name", sorted(BINARY_CASES))
def test_binary_functions_enclose_samples(name):
    expr, (clo, chi), widths = BINARY_CASES[name]
    rng = np.random.default_rng(99)
    f = _fun(expr, 2)
    lo, hi = _boxes(rng, clo, chi, widths)
    _check_encloses(f, lo, hi, rng)


def _param_box_centres():
    #        q1    q2    qd1   qd2  tau1  tau2  a1   a2   a3   b1    b2
    lo = [-3.0, -3.0, -2.0, -2.0, -5.0, -5.0, 3.4, 0.7, 0.95, 9.0, 3.0]
    hi = [3.0, 3.0, 2.0, 2.0, 5.0, 5.0, 3.6, 0.9, 1.05, 11.0, 4.0]
    return lo, hi


def test_2x2_symbolic_inverse_encloses_samples():
    rng = np.random.default_rng(7)
    x = ca.SX.sym("x", 4)  # q, a1, a2, a3
    Minv = ca.inv(_mass2(x[0], x[1], x[2], x[3]))
    f = ca.Function("Minv", [x], [Minv])
    lo, hi = _boxes(rng, [-3.0, 3.4, 0.7, 0.95], [3.0, 3.6, 0.9, 1.05], [1e-6, 0.05, 0.3])
    lo[0, :6] -= 3.0  # some very wide angle ranges
    hi[0, :6] += 3.0
    _check_encloses(f, lo, hi, rng)


def test_3x3_symbolic_inverse_and_product_enclose_samples():
    rng = np.random.default_rng(8)
    x = ca.SX.sym("x", 6)
    M = _mass3(x)
    B = ca.vertcat(ca.horzcat(1, ca.sin(x[0]), 0), ca.horzcat(0, 2, x[4]), ca.horzcat(x[5], 0, 1))
    f = ca.Function("f", [x], [ca.vertcat(ca.vec(ca.inv(M)), ca.vec(ca.mtimes(ca.inv(M), B)))])
    # q2, q3 away from 0 / pi keeps M well conditioned; masses in [0.8, 1.2]
    lo, hi = _boxes(rng, [-3, 0.6, 0.6, 0.9, 0.9, 0.9], [3, 2.4, 2.4, 1.1, 1.1, 1.1],
                    [1e-6, 0.01, 0.05])
    _check_encloses(f, lo, hi, rng)


def test_forward_dynamics_and_solve_enclose_samples():
    rng = np.random.default_rng(9)
    x = ca.SX.sym("x", 11)
    qdd = _forward_dyn2(x)
    M = _mass2(x[1], x[6], x[7], x[8])
    f = ca.Function("fd", [x], [ca.vertcat(qdd, ca.solve(M, x[4:6]))])
    clo, chi = _param_box_centres()
    lo, hi = _boxes(rng, clo, chi, [1e-6, 0.01, 0.1])
    _check_encloses(f, lo, hi, rng)


def test_sampling_check_detects_a_too_narrow_enclosure():
    rng = np.random.default_rng(5)
    f = _fun(lambda x: ca.sin(x[0]), 1)
    lo, hi = np.array([[0.0]]), np.array([[math.pi]])
    with pytest.raises(AssertionError):
        _check_encloses(f, lo, hi, rng, enclosure=(np.array([[0.0]]), np.array([[0.999]])))


def test_x_times_x_vs_sq():
    x = ca.SX.sym("x")
    y = ca.SX.sym("y")
    # x*x is a square (CasADi itself emits OP_SQ); x*y with y := x is the naive product
    fsq = IntervalFunction(ca.Function("f", [x], [x * x]))
    fnaive = IntervalFunction(ca.Function("g", [x, y], [x * y]))
    (l1, h1), = fsq([[[-1.0]]], [[[2.0]]])
    (l2, h2), = fnaive([[[-1.0]], [[-1.0]]], [[[2.0]], [[2.0]]])
    assert l1[0, 0] == 0.0 and abs(h1[0, 0] - 4.0) < 1e-14
    assert l2[0, 0] <= -2.0 and h2[0, 0] >= 4.0


# ----------------------------------------------------------------------------------------------
# exactness, rounding, special values
# ----------------------------------------------------------------------------------------------


def _enc1(expr, lo, hi):
    x = ca.SX.sym("x")
    (l, h), = IntervalFunction(ca.Function("f", [x], [expr(x)]))([[[lo]]], [[[hi]]])
    return l[0, 0], h[0, 0]


def test_known_ranges():
    l, h = _enc1(ca.sin, 0.0, math.pi)
    assert -1e-15 < l <= 0.0 and h == 1.0
    l, h = _enc1(lambda x: x**2, -1.0, 2.0)
    assert l == 0.0 and 4.0 <= h < 4.0 + 1e-14
    l, h = _enc1(ca.cos, -0.1, 0.1)
    assert h == 1.0 and abs(l - math.cos(0.1)) < 1e-14 and l <= math.cos(0.1)
    l, h = _enc1(ca.sin, -10.0, 10.0)
    assert (l, h) == (-1.0, 1.0)
    l, h = _enc1(ca.cos, 0.0, 7.0)  # contains pi and 2*pi
    assert (l, h) == (-1.0, 1.0)
    l, h = _enc1(ca.sin, 1.0, 1.5)  # monotone part
    assert abs(l - math.sin(1.0)) < 1e-14 and abs(h - math.sin(1.5)) < 1e-14
    l, h = _enc1(ca.sin, 1e8, 1e8 + 7.0)  # large arguments, width > 2 pi
    assert (l, h) == (-1.0, 1.0)
    l, h = _enc1(ca.exp, 0.0, 1.0)
    assert l <= 1.0 <= l + 2e-14 and math.e <= h <= math.e + 2e-14


def test_outward_rounding_on_degenerate_boxes():
    # degenerate boxes: the enclosure must contain the float value and be a few ulps wide
    rng = np.random.default_rng(3)
    x = ca.SX.sym("x", 2)
    e = ca.vertcat(x[0] * 3 + x[1] / 7, ca.sin(x[0]) * ca.exp(x[1]), ca.sqrt(x[0] ** 2 + x[1] ** 2))
    f = ca.Function("f", [x], [e])
    pts = rng.uniform(-2, 2, size=(2, 200))
    (lo, hi), = IntervalFunction(f)([pts], [pts])
    val = np.asarray(f.map(200)(pts))
    assert np.all(lo <= val) and np.all(val <= hi)
    assert np.all(lo < hi)  # results were actually widened
    assert np.all(hi - lo <= 1e-13 * np.maximum(1.0, np.abs(val)))


def test_undefined_points_give_unbounded_results():
    inf = math.inf
    assert _enc1(lambda x: 1 / x, -1.0, 1.0) == (-inf, inf)
    assert _enc1(lambda x: 2 / (x - 1), 0.0, 1.0) == (-inf, inf)
    assert _enc1(ca.tan, 1.0, 2.0) == (-inf, inf)  # pole at pi/2
    assert _enc1(ca.tan, 1.0, 5.0) == (-inf, inf)
    assert _enc1(ca.sqrt, -1.0, 4.0) == (-inf, inf)
    assert _enc1(ca.log, -1.0, 4.0) == (-inf, inf)
    assert _enc1(ca.asin, 0.0, 1.5) == (-inf, inf)
    l, h = _enc1(ca.tan, 1.0, 1.5)
    assert math.isfinite(l) and math.isfinite(h)
    l, h = _enc1(ca.sqrt, 0.0, 4.0)  # boundary of the domain is fine
    assert l == 0.0 and 2.0 <= h < 2.0 + 1e-14


def test_norm_at_origin_is_finite():
    x = ca.SX.sym("x", 3)
    (l, h), = enclose(ca.Function("f", [x], [ca.norm_2(x)]), [-np.ones((3, 1))], [np.ones((3, 1))])
    assert l[0, 0] == 0.0 and math.sqrt(3) <= h[0, 0] < math.sqrt(3) + 1e-14


def test_zero_times_unbounded_is_zero():
    x = ca.SX.sym("x")
    y = ca.SX.sym("y")
    F = IntervalFunction(ca.Function("f", [x, y], [x * ca.tan(y)]))
    (l, h), = F([[[0.0]], [[1.0]]], [[[0.0]], [[2.0]]])
    assert abs(l[0, 0]) < 1e-300 and abs(h[0, 0]) < 1e-300
    assert not np.isnan(l).any()


def test_broadcasting_shapes_and_multiple_inputs_outputs():
    a = ca.SX.sym("a", 2)
    b = ca.SX.sym("b")
    S = ca.SX.sym("S", ca.Sparsity.lower(2))  # sparse input, 3 nonzeros
    f = ca.Function("f", [a, b, S], [a * b, ca.sum1(ca.vec(S)) + b, ca.SX(2, 1)])
    F = IntervalFunction(f)
    N = 5
    lo_a = np.tile([[0.0], [1.0]], (1, N))
    outs = F([lo_a, np.array([[2.0]]), np.zeros((3, 1))],
             [lo_a + 0.5, np.array([[3.0]]), np.ones((3, 1))])
    assert [o[0].shape for o in outs] == [(2, N), (1, N), (0, N)]
    (l, h) = outs[0]
    assert np.all(l <= [[0.0], [2.0]]) and np.all(h >= [[1.5], [4.5]])
    assert np.all(outs[1][0] <= 2.0) and np.all(outs[1][1] >= 6.0)
    with pytest.raises(ValueError):
        F([lo_a, [[2.0]], np.zeros((2, 1))], [lo_a, [[3.0]], np.ones((2, 1))])
    with pytest.raises(ValueError, match="lo <= hi"):
        F([lo_a, [[2.0]], np.zeros((3, 1))], [lo_a - 1, [[3.0]], np.ones((3, 1))])


# ----------------------------------------------------------------------------------------------
# tightness
# ----------------------------------------------------------------------------------------------


def test_width_shrinks_linearly_with_box():
    x = ca.SX.sym("x", 11)
    f = ca.Function("fd", [x], [_forward_dyn2(x)])
    F = IntervalFunction(f)
    C = CentredForm(f)
    c = np.array([[0.3, -0.7, 0.5, -0.2, 1.0, -1.0, 3.5, 0.8, 1.0, 10.0, 3.5]]).T
    eps = np.array([1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6])
    r = c * 0 + np.abs(c) * eps  # relative half widths, (11, 6)
    (lo, hi), = F([c - r], [c + r])
    w = (hi - lo).max(axis=0)
    assert np.all(np.diff(w) < 0)
    assert np.all(w[1:] <= 100.0 * eps[1:] * np.abs(c).max())  # width <= C * box width
    assert w[-1] < 1e-3
    cl, ch = C(c, r)
    wc = (ch - cl).max(axis=0)
    assert np.all(wc <= w * (1 + 1e-12)) and np.all(wc[1:] < 0.5 * w[1:])


# ----------------------------------------------------------------------------------------------
# centred form
# ----------------------------------------------------------------------------------------------


def test_centred_form_dependency_heavy():
    x = ca.SX.sym("x")
    f = ca.Function("f", [x], [x - x * x + x])
    c = np.array([[0.3, 0.8, 2.0]])
    r = np.array([[0.01, 0.001, 0.05]])
    lo, hi = CentredForm(f)(c, r)
    (pl, ph), = IntervalFunction(f)([c - r], [c + r])
    assert np.all(hi - lo < 0.75 * (ph - pl))
    rng = np.random.default_rng(11)
    _check_encloses(f, c - r, c + r, rng, enclosure=(lo, hi))
    # box() gives the same
    lo2, hi2 = CentredForm(f).box(c - r, c + r)
    assert np.allclose(lo2, lo, rtol=0, atol=1e-12) and np.allclose(hi2, hi, rtol=0, atol=1e-12)


def test_centred_form_nonsmooth_continuous_and_rejects_discontinuous():
    rng = np.random.default_rng(13)
    f = _fun(lambda x: ca.fabs(x[0]) * 2 - ca.fmin(x[0], x[1]) + ca.fmax(x[1] ** 2, 0.5 - x[0]), 2)
    lo, hi = _boxes(rng, [-1, -1], [1, 1], [1e-6, 0.05, 0.5])
    _check_encloses(f, lo, hi, rng, enclosure=CentredForm(f).box(lo, hi))
    for expr in (ca.floor, ca.sign, lambda v: ca.if_else(v > 0, v, v + 1)):
        with pytest.raises(ValueError, match="discontinuous"):
            CentredForm(_fun(lambda x: expr(x[0]), 1))


def test_centred_form_encloses_samples_of_dynamics():
    rng = np.random.default_rng(12)
    x = ca.SX.sym("x", 11)
    f = ca.Function("fd", [x], [_forward_dyn2(x)])
    C = CentredForm(f)
    clo, chi = _param_box_centres()
    lo, hi = _boxes(rng, clo, chi, [1e-6, 0.01, 0.1])
    enc = C.box(lo, hi)
    _check_encloses(f, lo, hi, rng, enclosure=enc)
    c = 0.5 * (lo + hi)
    enc2 = C(c, 0.5 * (hi - lo))
    _check_encloses(f, lo, hi, rng, enclosure=enc2)


# ----------------------------------------------------------------------------------------------
# errors
# ----------------------------------------------------------------------------------------------


def test_unsupported_op_raises_value_error_naming_it():
    x = ca.SX.sym("x")
    f = ca.Function("f", [x], [ca.erfinv(x) + 1])
    with pytest.raises(ValueError, match="OP_ERFINV"):
        IntervalFunction(f)
    assert "OP_ERFINV" not in SUPPORTED_OPS and "OP_SIN" in SUPPORTED_OPS


def test_mx_function_raises_value_error():
    x = ca.MX.sym("x", 2)
    f = ca.Function("f", [x], [ca.sin(x) * 2])
    with pytest.raises(ValueError, match="SX"):
        IntervalFunction(f)
    with pytest.raises(ValueError, match="SX"):
        CentredForm(f)
    IntervalFunction(f.expand())  # expanded is fine


# ------------------------------------------------------------------ the one instruction decoder
def test_decode_classifies_constant_operands_read_before_the_result_is_written():
    from dob_design.rigorous.affine import instructions
    from dob_design.rigorous.sx import decode

    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    f = ca.Function("f", [x, y], [ca.vertcat(3.0 * x, x / 4.0, x ** 2.5, x * y, ca.sin(x) + x,
                                             -1.5 * ca.sin(y))])
    dec = decode(f)
    ops = [ins for ins in dec if ins.kind not in ("input", "output", "const", "copy")]
    assert [(i.kind, i.const) for i in ops if i.kind != "op"] == [
        ("mulc", 3.0), ("divc", 4.0), ("cpow", 2.5), ("mulc", -1.5)]
    assert {i.name for i in ops if i.kind == "op"} == {"OP_MUL", "OP_SIN", "OP_ADD"}
    # CasADi reuses slots: 3 * x writes its result over the slot of the constant 3, which must
    # still count as a constant (the decoder reads the operands first)
    mulc = ops[0]
    const = next(i for i in dec if i.kind == "const" and i.const == 3.0)
    assert mulc.out == const.out
    # the affine arithmetic runs the same decoded list (one tuple per instruction, same slots)
    g = ca.Function("g", [x, y], [ca.vertcat(3.0 * x, x / 4.0, x * x, x * y, ca.sin(x) + x)])
    aa = instructions(g)
    assert len(aa) == len(decode(g))
    assert [t[0] for t in aa if t[0] in ("mulc", "divc")] == \
        [ins.kind for ins in decode(g) if ins.kind in ("mulc", "divc")] == ["mulc", "divc"]
    assert [t[0] for t in aa].count("sq") == 1  # CasADi's own OP_SQ for x * x


def test_product_by_a_constant_slot_is_bit_identical_to_the_interval_product(rng):
    """Decoding x * c as "mulc" instead of a product with the point interval [c, c] changes
    no enclosure: both round the same two products outward."""
    from dob_design.rigorous.interval_ops import HELPERS
    _divc, _div, _mul, _mulc = (HELPERS[k] for k in ("_divc", "_div", "_mul", "_mulc"))

    lo = rng.normal(size=2000) * 10.0 ** rng.integers(-8, 8, 2000)
    hi = lo + np.abs(rng.normal(size=2000)) * 10.0 ** rng.integers(-8, 8, 2000)
    lo[:5], hi[5:10] = -np.inf, np.inf
    for c in (2.0, -0.37, 1e-300, -7.5e12, 0.6283185307183885):
        C = np.full(lo.size, c)
        for got, want in ((_mulc(lo, hi, c), _mul(lo, hi, C, C)),
                          (_mulc(lo, hi, c), _mul(C, C, lo, hi)),
                          (_divc(lo, hi, c), _div(lo, hi, C, C))):
            assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
