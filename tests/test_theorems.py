"""Theorem 2 arithmetic against hand-computed cases, and the Lyapunov solve by its residual."""

import math

import numpy as np
import pytest

from dob_design.lyapunov import error_lyapunov, level_set_l
from dob_design.theorems import theorem2_design, theorem2_eps_for_mu


def test_hand_computed_design():
    # kappa1 = 2, kappa2 = 10, kappa3 = 100, lambda_max = 1 (lambda = 0.5), lambda_min = 0.25,
    # l = 1, eps = 0.1: eps_bar1 = 5e-3, eps_bar2 = 0.5 * 0.25 * 0.01 / 100 = 1.25e-5,
    # mu* = 100 / (2 + 1 / (4 * 1.25e-5) + 1/4) = 100 / 20002.25
    r = theorem2_design(2.0, 10.0, 100.0, 0.5, 1.0, 0.25, 1.0, 0.1)
    assert r.eps_bar1 == pytest.approx(5e-3)
    assert r.eps_bar2 == pytest.approx(1.25e-5)
    assert r.eps_bar == pytest.approx(1.25e-5)
    assert r.mu_star == pytest.approx(100 / 20002.25, rel=1e-12)
    assert r.eps_guaranteed == pytest.approx(0.1)


def test_invariance_limits_eps_bar_when_l_is_small():
    r = theorem2_design(2.0, 10.0, 100.0, 0.5, 1.0, 0.25, 1e-4, 0.1)
    assert r.eps_bar == pytest.approx(0.5 * 1e-4 / 100)
    assert r.eps_guaranteed < 0.1


def test_nonpositive_kappa3_is_not_certifiable():
    r = theorem2_design(2.0, 10.0, -1.0, 0.5, 1.0, 0.25, 1.0, 0.1)
    assert r.mu_star is None and "kappa3" in r.reason


def test_eps_for_mu_inverts_design():
    args = (2.0, 10.0, 100.0, 0.5, 1.0, 0.25, 1.0)
    design = theorem2_design(*args, 0.1)
    back = theorem2_eps_for_mu(design.mu_star, *args)
    assert back.eps_guaranteed == pytest.approx(0.1, rel=1e-9)
    smaller = theorem2_eps_for_mu(design.mu_star / 2, *args)
    assert smaller.eps_guaranteed < 0.1
    too_big = theorem2_eps_for_mu(100.0, *args)  # kappa3 / mu = 1 < kappa1^2 / 2
    assert math.isinf(too_big.eps_guaranteed) and too_big.mu_star is None


@pytest.mark.parametrize("gains", [(2.0, 2.0), (np.diag([4.0, 1.0]), np.diag([3.0, 1.5]))])
def test_lyapunov_residual_and_level_set(gains):
    Kp, Kd = (np.asarray(g) * np.eye(2) if np.ndim(g) == 0 else g for g in gains)
    ly = error_lyapunov(Kp, Kd)
    A, P = ly.A_e, ly.P_e
    np.testing.assert_allclose(P @ A + A.T @ P, -np.eye(4), atol=1e-12)
    assert ly.residual < 1e-12 and ly.lambda_min > 0
    assert ly.lam == pytest.approx(1 / (2 * ly.lambda_max))
    # S_e(delta_e) x S_eta(delta_eta) lies inside Omega_l
    l = level_set_l(ly, 0.3, 2.0)
    rng = np.random.default_rng(1)
    for _ in range(200):
        e = rng.normal(size=4)
        e *= 0.3 / np.linalg.norm(e)
        eta = rng.normal(size=2)
        eta *= 2.0 / np.linalg.norm(eta)
        assert e @ P @ e + 0.5 * eta @ eta <= l + 1e-12


def test_paper_P_e():
    ly = error_lyapunov(2 * np.eye(2), 2 * np.eye(2))
    np.testing.assert_allclose(ly.P_e[:2, :2], 1.25 * np.eye(2))
    np.testing.assert_allclose(ly.P_e[:2, 2:], 0.25 * np.eye(2))
    np.testing.assert_allclose(ly.P_e[2:, 2:], 0.375 * np.eye(2))


def test_theorem2_reference_budget_never_reaches_the_sharp_constants():
    """Theorem 2's own kappa2 (the reference) gets at most theorem2_kappa2_boxes; kappa2_w of
    the sharp theorem keeps the full budget even at w = 1, where it is taken over the same
    Omega_l (a separate, tighter bound), and --audit (None) makes them one."""
    import dob_design as dd
    from dob_design.evidence import Evidence

    p = dd.paper_problem(eps=0.5)
    small = dict(samples=500, matrix_samples=500, kappa1_rtol=0.05, norm_rtol=0.05,
                 kappa2_boxes=8000, kappa2_parts=1, weight=1.0)
    ev = Evidence(p, dd.Settings(**small, theorem2_kappa2_boxes=2000))
    ref, full = ev.get("kappa2"), ev.kappa2_w(1.0)
    assert ref.details["max_boxes"] == 2000 and full.details["max_boxes"] == 8000
    assert full is not ref and full.certified <= ref.certified
    audit = Evidence(p, dd.Settings(**small, theorem2_kappa2_boxes=None))
    assert audit.kappa2_w(1.0) is audit.get("kappa2")
    assert audit.get("kappa2").details["max_boxes"] == 8000
    assert audit.get("kappa2").certified == full.certified
    with pytest.raises(dd.InputError, match="theorem2_kappa2_boxes"):
        dd.Settings(theorem2_kappa2_boxes=0)
