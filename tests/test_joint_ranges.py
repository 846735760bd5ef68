"""Joint ranges (Problem.joint_ranges): the default full turn, their validation, the constants
taken over them, and the check that the level set keeps the closed loop inside them."""

import math

import numpy as np
import pytest

from dob_design.bounds.constants import inertia_ratio_norm_bound, kappa3_bound
from dob_design.bounds.inertia_ratio import RatioEnclosure
from dob_design.errors import InputError
from dob_design.lyapunov import error_lyapunov, level_set_l
from dob_design.model import FULL_TURN_MARGIN, full_turn
from dob_design.problem import level_set_in_joint_ranges, paper_problem
from dob_design.problem_file import describe
from dob_design.quasi_steady_state import derive
from dob_design.settings import Settings


@pytest.fixture(scope="module")
def paper():
    return paper_problem()


def test_default_is_a_full_turn_that_covers_the_circle(paper):
    r = paper.joint_ranges
    assert r.shape == (2, 2) and np.array_equal(r, full_turn(2))
    assert np.all(r[:, 0] < -math.pi) and np.all(r[:, 1] > math.pi)   # pi as a double < pi
    assert np.all(r[:, 1] - r[:, 0] >= 2 * math.pi + FULL_TURN_MARGIN)
    assert "joint ranges: a full turn per joint, [-pi - 1e-09, pi + 1e-09] rad" in describe(paper)
    enc = RatioEnclosure(paper.model, "M")
    assert enc.labels[0] == ("q", 1) and enc.lo[0] == r[1, 0] and enc.hi[0] == r[1, 1]


def test_ranges_are_validated_and_normalised(paper):
    p = paper.with_(joint_ranges=[[-1, 1], [-math.pi, math.pi]])   # [-pi, pi]: a full turn
    np.testing.assert_array_equal(p.joint_ranges, [[-1, 1], full_turn(1)[0]])
    p = paper.with_(joint_ranges=[[-10, 10], [0, 2 * math.pi]])    # wider / a shifted turn
    np.testing.assert_array_equal(p.joint_ranges, full_turn(2))
    assert "q1 in [-0.5, 1.5], q2 in a full turn" in describe(
        paper.with_(joint_ranges=[[-0.5, 1.5], [-4, 4]]))
    for bad, field, words in (([[-1, 1]], "joint_ranges", "expected 2 pairs"),
                              ([[1, -1], [-1, 1]], "joint_ranges[0]", "must be below"),
                              ([[0, 0], [-1, 1]], "joint_ranges[0]", "must be below"),
                              ([[-1, 1], [-1, math.inf]], "joint_ranges[1]", "finite"),
                              ([[-1, 1], [math.nan, 1]], "joint_ranges[1]", "finite"),
                              ([1, 2], "joint_ranges", "pairs")):
        with pytest.raises(InputError) as exc:
            paper.with_(joint_ranges=bad)
        assert exc.value.field == field and words in str(exc.value), str(exc.value)


def _level(problem):
    ly = error_lyapunov(problem.Kp, problem.Kd)
    qr = problem.reference(0.0)
    e0 = np.concatenate([qr[0] - problem.q0, qr[1] - problem.dq0])
    return ly, level_set_l(ly, float(np.linalg.norm(e0)), 1.0)


def test_level_set_check_is_sound_and_tight(paper, rng):
    ly, l = _level(paper)
    full = level_set_in_joint_ranges(paper, ly.P_e, l)
    assert full["ok"] and full["reason"] is None
    # a range the level set leaves is refused, naming the joint and the angle reached
    narrow = paper.with_(joint_ranges=[[-1.0, 1.0], [-4.0, 4.0]])
    res = level_set_in_joint_ranges(narrow, ly.P_e, l)
    assert not res["ok"]
    assert res["reason"].startswith("the level set reaches q_1 = ")
    assert "outside the joint range [-1, 1] of joint 1" in res["reason"]
    lo, hi = res["joints"][0]["reach"]
    # independent truth: points of the ellipsoid e' P_e e = l at times over a period
    n = 2
    L = np.linalg.cholesky(ly.P_e)
    u = rng.normal(size=(2 * n, 20000))
    u /= np.linalg.norm(u, axis=0)
    e = np.linalg.solve(L.T, u) * np.sqrt(l)          # e' P_e e = l
    t = rng.uniform(0, 10, 20000)
    q = paper.reference.evaluate(t)[0] - e[:n]
    assert lo <= q[0].min() and q[0].max() <= hi
    assert q[0].max() > hi - 0.05 * (hi - lo)          # the bound is tight, not vacuous
    # a range wide enough is accepted
    wide = paper.with_(joint_ranges=[[lo - 1e-6, hi + 1e-6], [-4.0, 4.0]])
    assert level_set_in_joint_ranges(wide, ly.P_e, l)["ok"]
    assert not level_set_in_joint_ranges(wide, ly.P_e, l * 1.01)["ok"]


def test_narrow_range_changes_the_constants(paper):
    # kappa3 is smallest near q2 = 0 (the arm stretched out); over q2 in [1, 2] it is larger,
    # and ||M^-1 M_bar|| smaller (small budgets: both bounds are certified, with a gap)
    narrow = paper.with_(joint_ranges=[[-1.0, 1.0], [1.0, 2.0]])
    out = {}
    for name, p in (("full", paper), ("narrow", narrow)):
        k3 = kappa3_bound(derive(p), np.random.default_rng(0), samples=2000, max_boxes=5000)
        nm = inertia_ratio_norm_bound(p.model, np.random.default_rng(0), samples=2000,
                                      max_boxes=20000, joint_ranges=p.joint_ranges)
        out[name] = (k3, nm)
        assert k3.certified <= k3.sampled and nm.certified >= nm.sampled
        if name == "narrow":
            assert 1.0 <= k3.worst_case["q"][1] <= 2.0 and 1.0 <= nm.worst_case["q"][1] <= 2.0
    (k3f, nmf), (k3n, nmn) = out["full"], out["narrow"]
    assert k3n.certified >= k3f.certified * 1.1 and k3n.sampled >= k3f.sampled
    assert nmn.certified <= nmf.certified and nmn.sampled <= nmf.sampled


def test_certificate_refuses_a_range_the_level_set_leaves(paper):
    from dob_design.certificate import certify

    s = Settings(samples=1000, matrix_samples=1000, kappa1_boxes=2000, norm_boxes=2000,
                 kappa3_boxes=2000, kappa2_boxes=5000)
    p = paper.with_(joint_ranges=[[-1.0, 1.0], [-1.0, 1.5]])
    cert = certify(p, s, validate_design=False, audit=False)
    assert not cert.certified
    assert "joint ranges (the level set reaches q_1 = " in cert.verdict
    data = cert.to_json()
    assert data["problem"]["joint_ranges"] == [[-1.0, 1.0], [-1.0, 1.5]]
    assert data["assumption_1"]["joint_ranges"] == [[-1.0, 1.0], [-1.0, 1.5]]
    assert not data["assumption_1"]["level_set_in_joint_ranges"]["ok"]


def test_full_turn_is_only_skipped_for_a_periodic_M(paper):
    import casadi as ca

    from dob_design.model import Manipulator
    from dob_design.model.joints import is_periodic

    assert is_periodic(paper.model)
    q, dq, th = ca.SX.sym("q", 2), ca.SX.sym("dq", 2), ca.SX.sym("th", 1)
    for M, periodic in ((ca.diag(ca.vertcat(th[0] + 0.1 * ca.cos(2 * q[1] - q[0] + 0.3), 1)), True),
                        (ca.diag(ca.vertcat(th[0] + 0.1 * ca.cos(q[1] / 2), 1)), False),
                        (ca.diag(ca.vertcat(th[0] + q[1] ** 2 / 100, 1)), False)):
        m = Manipulator.from_expressions("m", q, dq, th, M, ca.SX.zeros(2, 2),
                                         ca.SX.zeros(2, 1), ["a"], [2.0], [[1.5, 2.5]])
        assert is_periodic(m) == periodic
        p = paper.with_(model=m)
        ly, l = _level(p)
        res = level_set_in_joint_ranges(p, ly.P_e, 16 * l)
        assert res["joints"][0]["reach"] is None or res["joints"][0]["reach"][1] > math.pi
        assert res["ok"] == periodic
        if not periodic:
            assert "outside the joint range" in res["reason"]


def test_every_level_set_of_the_sharp_theorem_is_checked(paper):
    """Joint ranges that hold Omega_l but not the larger Omega_w (w = 4): the sharp theorem
    must refuse the design instead of using constants taken over ranges the loop can leave."""
    from dob_design.evidence import Evidence
    from dob_design.theorems.sharp import Sharp

    s = Settings(samples=500, matrix_samples=500, kappa2_boxes=2000, kappa1_rtol=0.5,
                 norm_rtol=0.5, weight=4.0)
    ev = Evidence(paper, s)
    l, l_w = ev.l, ev.l_w(4.0)
    assert l_w > 1.5 * l
    reach_l = level_set_in_joint_ranges(paper.with_(joint_ranges=[[-1, 1], [-1, 1]]),
                                        ev.lyapunov.P_e, l)["joints"]
    reach_w = level_set_in_joint_ranges(paper.with_(joint_ranges=[[-1, 1], [-1, 1]]),
                                        ev.lyapunov.P_e, l_w)["joints"]
    ranges = [[0.5 * (a["reach"][0] + b["reach"][0]), 0.5 * (a["reach"][1] + b["reach"][1])]
              for a, b in zip(reach_l, reach_w)]
    narrowed = paper.with_(joint_ranges=ranges)
    ev = Evidence(narrowed, s)
    assert ev.conditions() == [] or all("Assumption" in c for c in ev.conditions())
    missing = Sharp().missing(ev)
    assert any(m.startswith("joint ranges (Omega_w (w = 4)") for m in missing), missing
    assert ev.joint_checks["Omega_l"]["ok"] and not ev.joint_checks["Omega_w (w = 4)"]["ok"]
    d = Sharp().design(ev, narrowed.eps)
    assert d.mu_star is None and "Omega_w" in d.reason


def test_inverse_diagonal_upper_bounds_the_exact_inverse(rng):
    """Against Arb's inverse of the float matrix: an upper bound, within 1e-10 relative (the loss
    is about cond(P) n u); a numerically singular matrix gives inf."""
    from flint import arb_mat

    from dob_design.problem import inverse_diagonal_upper
    from dob_design.rigorous import precision

    A = rng.normal(size=(6, 6))
    P = A @ A.T + 0.1 * np.eye(6)
    b = inverse_diagonal_upper(P)
    with precision():
        exact = arb_mat(P.tolist()).inv()
    for i in range(6):
        assert b[i] >= float(exact[i, i].upper()) and b[i] <= float(exact[i, i].mid()) * (1 + 1e-10)
    for S in (np.ones((3, 3)), np.array([[1.0, 1.0], [1.0, 1.0 + 2.0**-52]])):
        assert np.isinf(inverse_diagonal_upper(S)).all()
