"""Theorem 1 (full DOB): derivation against closed forms and the paper's A_psi, alpha choice."""

import casadi as ca
import numpy as np
import pytest

from dob_design.bounds.constants import theorem1_matrix
from dob_design.problem import paper_problem
from dob_design.quasi_steady_state import derive, derive_full
from dob_design.theorems.theorem1 import condition18

GZ = np.array([[170.0, 10.0], [10.0, 150.0]])
GC = np.array([[160.0, 0.0], [0.0, 140.0]])


@pytest.fixture(scope="module")
def fq():
    return derive_full(paper_problem(), gamma_zeta=GZ, gamma_chi=GC)


def point(model, rng):
    lo, hi = model.theta_box.T
    return rng.uniform(0, 40), rng.normal(size=4) * 0.4, rng.normal(size=4), lo + (hi - lo) * rng.random(6)


def val(f, *a):
    return np.array(f(*a))


def test_quasi_steady_state_closed_forms(fq, rng):
    for _ in range(30):
        t, e, psi, th = point(fq.problem.model, rng)
        for a, b in (("xi_star", "xi_star_closed"), ("chi_star", "chi_star_closed")):
            np.testing.assert_allclose(val(fq.function(a), t, e, psi, th),
                                       val(fq.function(b), t, e, psi, th), rtol=1e-9, atol=1e-9)


def test_A_psi_matches_the_paper_form(fq, rng):
    model = fq.problem.model
    A = fq.function("A_psi")
    S = ca.Function("S", [model.q, model.theta], [theorem1_matrix(fq, 0.7)])
    for _ in range(30):
        t, e, psi, th = point(model, rng)
        q = fq.problem.reference(t)[0] - e[:2]
        R = np.linalg.solve(np.array(model.M(q, th)), np.array(model.M(q, model.theta_nominal)))
        paper = np.block([[-GZ, -R], [-(GZ - GC) @ GZ, -GZ @ R]])
        np.testing.assert_allclose(val(A, t, e, psi, th), paper, rtol=1e-9, atol=1e-8)
        P = np.diag([1, 1, 0.7, 0.7])
        np.testing.assert_allclose(np.array(S(q, th)), -(P @ paper + paper.T @ P) / 2, atol=1e-8)


def test_fast_dynamics_are_affine_and_mu_free(fq, rng):
    F = fq.function("F")
    model = fq.problem.model
    for _ in range(10):
        t, e, fast, th = point(model, rng)
        a, b = val(F, t, e, fast, th), val(F, t, e, 2 * fast, th)
        c = val(F, t, e, np.zeros(4), th)
        np.testing.assert_allclose(b - c, 2 * (a - c), rtol=1e-8, atol=1e-8)


def test_blocks_are_the_simplified_eta_star_dot_and_xi_star_dot(rng):
    p = paper_problem()
    simple, full = derive(p), derive_full(p)
    b1, b2 = full.block(0.25, 0), full.block(0.25, 1)
    f = full.psi_star_dot_function()
    for _ in range(20):
        t, e, psi, th = point(p.model, rng)
        a = val(simple.function("eta_star_dot"), t, e, psi[2:], th).ravel()
        np.testing.assert_allclose(val(b2.function("eta_star_dot"), t, e, psi[2:], th).ravel(),
                                   a, rtol=1e-9, atol=1e-9)
        both = val(f, t, e, psi[2:], th).ravel()
        np.testing.assert_allclose(both[2:], a, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(val(b1.function("eta_star_dot"), t, e, psi[2:], th).ravel(),
                                   both[:2], rtol=1e-9, atol=1e-12)
    assert b1.fast_weight == b2.fast_weight == 0.25


def test_condition18_equal_gains():
    c = condition18(2.0, 80.0, 170 * np.eye(2), 170 * np.eye(2))
    assert c["alpha_min"] == pytest.approx(4.0 / (4 * 170 * 80)) and c["alpha_max"] is None


@pytest.mark.slow
def test_weighted_kappa2_encloses_random_points(rng):
    """kappa2 of Theorem 1 (level-set weight alpha on psi2) against fresh feasible points."""
    from dob_design.bounds import inertia_ratio_norm_bound, kappa2_bound
    from dob_design.lyapunov import error_lyapunov

    p = paper_problem()
    alpha, l = 0.02, 0.8
    w = derive_full(p).block(alpha, 1)
    ly = error_lyapunov(p.Kp, p.Kd)
    cmm = inertia_ratio_norm_bound(p.model, np.random.default_rng(1), samples=2000)
    b = kappa2_bound(w, ly, l, 40.0, cmm, np.random.default_rng(2), samples=20000,
                     max_boxes=50_000)
    assert b.certified is not None and b.certified >= b.sampled
    # what 50000 boxes reach (measured: 195.56 against the attained 51.48; 20000 boxes reach
    # 362.6, 100000 reach 148.2)
    assert b.certified <= 200.0
    f = w.function("eta_star_dot")
    lo, hi = p.model.theta_box.T
    Lc = np.linalg.cholesky(np.linalg.inv(ly.P_e))
    N = 20000
    u = rng.normal(size=(4, N))
    u /= np.linalg.norm(u, axis=0)
    share = rng.random(N)
    e = Lc @ u * np.sqrt(share * l) * (1 - 1e-9)
    v = rng.normal(size=(2, N))
    v /= np.linalg.norm(v, axis=0)
    psi2 = v * np.sqrt(2 * (1 - share) * l / alpha)  # on V = l exactly
    th = np.where(rng.random((6, N)) < 0.5, lo[:, None], hi[:, None])
    vals = np.linalg.norm(np.array(f.map(N)(rng.uniform(0, 40, (1, N)), e, psi2, th)), axis=0)
    assert vals.max() <= b.certified
