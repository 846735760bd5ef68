"""Both sides of every bound: nothing attained beyond a certified value, at fresh random points."""

import numpy as np
import pytest

from dob_design.bounds import (delta_eta_bound, inertia_ratio_norm_bound, kappa1_bound,
                               kappa3_bound)
from dob_design.evidence import consistent as _consistent
from dob_design.lyapunov import error_lyapunov
from dob_design.problem import paper_problem
from dob_design.quasi_steady_state import derive


@pytest.fixture(scope="module")
def setup():
    p = paper_problem()
    return p, derive(p), error_lyapunov(p.Kp, p.Kd)


def random_q_theta(model, rng, count, vertex_share=0.5):
    lo, hi = model.theta_box.T
    th = lo + (hi - lo) * rng.random((count, lo.size))
    corner = rng.random((count, lo.size)) < 0.5
    vert = rng.random(count) < vertex_share
    th[vert] = np.where(corner, lo, hi)[vert]
    q = rng.uniform(-np.pi, np.pi, (count, model.n))
    return q, th


def test_kappa1_encloses_random_points(setup, rng):
    p, qss, ly = setup
    b = kappa1_bound(qss, ly, np.random.default_rng(3), samples=2000, max_boxes=100_000)
    assert b.certified >= b.sampled and b.gap < 0.01
    assert b.details["converged"]  # measured: 23556 of the 100000 boxes
    W = 2 * ly.P_e[:, 2:]
    Mb = lambda q: np.array(p.model.M(q, p.model.theta_nominal))
    q, th = random_q_theta(p.model, rng, 20000)
    worst = max(np.linalg.norm(W @ np.linalg.solve(np.array(p.model.M(qq, tt)), Mb(qq)), 2)
                for qq, tt in zip(q[:3000], th[:3000]))
    assert worst <= b.certified
    assert worst >= 0.95 * b.sampled  # sampling gets close: the bound is tight, not vacuous


def test_kappa3_lower_bound_and_vertex_argument(setup, rng):
    p, qss, _ = setup
    b = kappa3_bound(qss, np.random.default_rng(3), samples=2000, max_boxes=100_000)
    assert b.certified <= b.sampled and b.gap < 0.01
    G = p.gamma
    q, th = random_q_theta(p.model, rng, 3000, vertex_share=0.0)  # interior points only
    for qq, tt in zip(q, th):
        X = G @ np.linalg.solve(np.array(p.model.M(qq, tt)), np.array(p.model.M(qq, p.model.theta_nominal)))
        assert np.linalg.eigvalsh((X + X.T) / 2)[0] >= b.certified
    # the eigenvalue of the non-symmetric matrix is not the constant the proof needs
    qq, tt = np.array(b.worst_case["q"]), np.array(b.worst_case["theta"])
    X = G @ np.linalg.solve(np.array(p.model.M(qq, tt)), np.array(p.model.M(qq, p.model.theta_nominal)))
    assert np.linalg.eigvals(X).real.min() > np.linalg.eigvalsh((X + X.T) / 2)[0] + 1


def test_inertia_ratio_norm(setup, rng):
    p, _, _ = setup
    b = inertia_ratio_norm_bound(p.model, np.random.default_rng(4), samples=2000,
                                 max_boxes=100_000)
    # converges (measured: 23088 boxes) to its default gap of 0.5 %
    assert b.details["converged"] and b.certified >= b.sampled and b.gap <= 5e-3
    q, th = random_q_theta(p.model, rng, 3000)
    for qq, tt in zip(q, th):
        X = np.linalg.solve(np.array(p.model.M(qq, tt)), np.array(p.model.M(qq, p.model.theta_nominal)))
        assert np.linalg.norm(X, 2) <= b.certified


def test_delta_eta_vertices_dominate_interior(setup, rng):
    p, qss, _ = setup
    qr = p.reference(0.0)
    e0 = np.concatenate([qr[0] - p.q0, qr[1] - p.dq0])
    b = delta_eta_bound(qss, e0)
    f = qss.function("eta_star_closed")
    lo, hi = p.model.theta_box.T
    for _ in range(500):
        th = lo + (hi - lo) * rng.random(6)
        assert np.linalg.norm(np.array(f(0.0, e0, np.zeros(2), th))) <= b.certified


def test_inconsistent_enclosure_is_withdrawn():
    from dob_design.bounds import Bound

    broken = Bound("kappa2", "max", sampled=80.0, certified=40.0, method="injected", worst_case={})
    assert _consistent(broken).certified is None and "not an enclosure" in broken.reason
    broken = Bound("kappa3", "min", sampled=80.0, certified=90.0, method="injected", worst_case={})
    assert _consistent(broken).certified is None
    unbounded = Bound("kappa2", "max", sampled=80.0, certified=np.inf, method="x", worst_case={})
    assert _consistent(unbounded).certified is None


def test_vertex_norm_encloses_the_exact_norm():
    """expr = (theta1 / 3, theta2 / 10) at the vertices of [0.1, 0.7] x [0.3, 0.9]: neither the
    quotients nor the norm are floats; the certified value is >= the exact rational norm (checked
    in fractions) and within 1e-14 of it; the float evaluation is reported as sampled."""
    from fractions import Fraction

    import casadi as ca

    from dob_design.bounds.constants import vertex_norm_bound
    from dob_design.model import Manipulator

    q, dq, th = ca.SX.sym("q", 2), ca.SX.sym("dq", 2), ca.SX.sym("th", 2)
    model = Manipulator.from_expressions("m", q, dq, th, ca.SX.eye(2), ca.SX.zeros(2, 2),
                                         ca.SX.zeros(2, 1), ["a", "b"], [0.4, 0.6],
                                         [[0.1, 0.7], [0.3, 0.9]])
    b = vertex_norm_bound("x", model, ca.vertcat(th[0] / 3, th[1] / 10), "x")
    exact2 = (Fraction(0.7) / 3) ** 2 + (Fraction(0.9) / 10) ** 2
    assert Fraction(b.certified) ** 2 >= exact2
    assert b.certified <= float(exact2) ** 0.5 * (1 + 1e-14)
    assert b.sampled <= b.certified and b.worst_case["theta"] == [0.7, 0.9]
    # not affine in theta: not certified
    assert vertex_norm_bound("x", model, ca.vertcat(th[0] ** 2, th[1]), "x").certified is None
