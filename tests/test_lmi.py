"""Assumption 1 (m- I <= M(q, theta) <= m+ I) from the model's own expression of M.

The vertex LMI is re-verified without the solver (interval enclosures of the vertex matrices,
LDL' in ball arithmetic) and solver failures are refused; the branch and
bound (planar chains in relative angles) is checked against dense seeded numpy sampling of the
model's compiled M (independent of the code under test).
"""

import itertools

import casadi as ca
import cvxpy as cp
import numpy as np
import pytest

from dob_design.bounds.lmi import assumption1_lmi, multiaffine_inertia, trig_form
from dob_design.model import Manipulator, paper_two_link, planar_chain

PLANAR3 = ([3.0, 2.0, 1.0], [0.4, 0.35, 0.25], [0.2, 0.175, 0.125], [0.06, 0.035, 0.02])
# measured (seed 0, budget 100000 boxes each): 3-link arm with m3, h3, J3 +- 10 %:
# m- certified 0.0098047 vs sampled 0.0098137 (gap 9.2e-4) in ~30000 boxes, m+ 2.05882
# (gap 2e-10); the gap allowed below is about 5 times the one reached.
GAP_3LINK = 5e-3


def eigs_numpy(model, q, theta):
    """Sorted eigenvalues of M(q_k, theta_k) through the model's compiled function, (N, n)."""
    N, n = q.shape[0], model.n
    M = np.array(model.M.map(N)(q.T, theta.T)).reshape(n, N, n).transpose(1, 0, 2)
    return np.linalg.eigvalsh(M)


def dense_samples(model, rng, count, ranges=None):
    """Seeded q uniform over the ranges (a full turn by default) with q = 0 included, and theta
    at the box vertices (half) or uniform in the box."""
    ranges = np.tile([-np.pi, np.pi], (model.n, 1)) if ranges is None else np.asarray(ranges)
    q = ranges[:, 0] + (ranges[:, 1] - ranges[:, 0]) * rng.random((count, model.n))
    q[0] = np.clip(0.0, ranges[:, 0], ranges[:, 1])
    lo, hi = model.theta_box.T
    th = lo + (hi - lo) * rng.random((count, lo.size))
    vert = rng.random(count) < 0.5
    th[vert] = np.where(rng.random((int(vert.sum()), lo.size)) < 0.5, lo, hi)
    return q, th


@pytest.fixture(scope="module")
def planar3():
    return planar_chain(*PLANAR3, uncertainty=np.r_[np.zeros(6), 0.1, 0.1, 0.1])


# ------------------------------------------------------------------------------ the form of M
def test_multiaffine_form_is_derived_from_the_model(rng):
    model = paper_two_link()
    z, lo, hi, M, names = multiaffine_inertia(model)
    assert names == ["cos q2", "a1", "a2", "a3"]
    np.testing.assert_array_equal(lo, [-1.0, 12.75, 2.55, 4.25])
    np.testing.assert_array_equal(hi, [1.0, 17.25, 3.45, 5.75])
    f = ca.Function("Mz", [z], [M])
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 2)
        th = model.theta_box[:, 0] + np.ptp(model.theta_box, axis=1) * rng.random(6)
        zz = np.concatenate([[np.cos(q[1])], th[:3]])
        np.testing.assert_allclose(np.array(f(zz)), np.array(model.M(q, th)), atol=1e-12)


def test_trig_form_reads_the_expression_graph(planar3):
    # planar 2-link: cos q2 only -> multi-affine; 3-link: cos(q2 + q3) -> no such form
    two = planar_chain([1.0, 1.0], [1.0, 1.0], [0.5, 0.5], [0.1, 0.1])
    z, lo, hi, M, names = multiaffine_inertia(two)
    assert names == ["cos q2", "J1", "m2", "h2", "J2"]   # m1, h1 do not enter M
    assert trig_form(planar3) is None and multiaffine_inertia(planar3) is None
    # a model using q other than through cos/sin, and one that is not multi-affine
    q, dq, th = ca.SX.sym("q", 2), ca.SX.sym("dq", 2), ca.SX.sym("th", 2)
    Z = ca.SX.zeros(2, 2)
    G = ca.SX.zeros(2, 1)
    poly = ca.diag(ca.vertcat(th[0] + q[1] ** 2 / 100, th[1]))
    sq = ca.diag(ca.vertcat(th[0] + ca.cos(q[1]) ** 2, th[1]))
    for M in (poly, sq):
        m = Manipulator.from_expressions("m", q, dq, th, M, Z, G, ["a", "b"], [2.0, 1.0],
                                         [[1.5, 2.5], [0.5, 1.5]])
        assert multiaffine_inertia(m) is None


# ------------------------------------------------------------------------------ vertex LMI
def test_paper_arm_numbers_unchanged(rng):
    model = paper_two_link()
    res = assumption1_lmi(model)
    assert res["certified"] and res["status"] == cp.OPTIMAL
    assert "16 vertices of (cos q2, a1, a2, a3)" in res["method"]
    assert round(res["m_minus"], 4) == 1.0606 and round(res["m_plus"], 2) == 27.96
    lo, hi = model.theta_box.T
    q = rng.uniform(-np.pi, np.pi, (2000, 2))
    th = lo + (hi - lo) * rng.random((2000, 6))
    w = eigs_numpy(model, q, th)
    assert res["m_minus"] <= w[:, 0].min() and w[:, -1].max() <= res["m_plus"]
    # tight: the extreme eigenvalues are attained at vertices of the multi-affine box
    z, zlo, zhi, M, _ = multiaffine_inertia(model)
    f = ca.Function("Mz", [z], [M])
    eigs = [np.linalg.eigvalsh(np.array(f(np.array(v)))) for v in itertools.product(*zip(zlo, zhi))]
    assert min(e[0] for e in eigs) - res["m_minus"] < 1e-5  # the back-off of the candidate


def test_inaccurate_or_failed_solver_is_never_certified():
    model = paper_two_link()
    for status in (cp.OPTIMAL_INACCURATE, cp.INFEASIBLE, cp.SOLVER_ERROR):
        res = assumption1_lmi(model, solve=lambda prob, s=status: s)
        assert not res["certified"] and res["m_minus"] is None and status in res["reason"]


def test_wrong_candidate_fails_verification():
    model = paper_two_link()

    def lying_solver(prob):
        prob.solve(solver=cp.CLARABEL)
        for v in prob.variables():
            v.value = np.array(v.value) * 1.5 + 1.0  # a candidate no vertex supports
        return cp.OPTIMAL

    res = assumption1_lmi(model, solve=lying_solver)
    assert not res["certified"] and "ball-arithmetic proof" in res["reason"]


def test_vertex_proof_is_exact_at_the_boundary():
    """[[2, 1], [1, 2]] has eigenvalues 1 and 3 exactly: the proof holds for any m- < 1 and
    m+ > 3 one ulp away, and fails at 1 and 3 themselves (singular, not definite) and beyond."""
    from dob_design.bounds.lmi import verify_vertex_lmi
    from dob_design.rigorous import ball_matrix

    S = [ball_matrix([[2.0, 1.0], [1.0, 2.0]])]
    below, above = np.nextafter(1.0, 0.0), np.nextafter(3.0, 4.0)
    assert verify_vertex_lmi(S, below, above)
    assert not verify_vertex_lmi(S, 1.0, above) and not verify_vertex_lmi(S, below, 3.0)
    assert not verify_vertex_lmi(S, np.nextafter(1.0, 2.0), above)
    assert not verify_vertex_lmi(S, below, np.inf)


def test_planar_two_link_by_vertex_lmi(rng):
    model = planar_chain([1.0, 1.0], [1.0, 1.0], [0.5, 0.5], [0.1, 0.1])
    res = assumption1_lmi(model)
    assert res["certified"] and "vertex LMI" in res["method"]
    w = eigs_numpy(model, *dense_samples(model, rng, 20000))
    assert res["m_minus"] <= w[:, 0].min() and w[:, -1].max() <= res["m_plus"]
    assert w[:, 0].min() - res["m_minus"] < 1e-4 * max(1.0, res["m_minus"]) + 1e-5


def test_narrow_joint_range_in_the_vertex_lmi(rng):
    model = paper_two_link()
    ranges = [[-1.0, 1.0], [1.0, 2.5]]   # cos q2 in [cos 2.5, cos 1]: the arm never stretched
    res = assumption1_lmi(model, joint_ranges=ranges)
    full = assumption1_lmi(model)
    assert res["certified"] and res["joint_ranges"] == ranges
    assert res["m_minus"] > 1.5 * full["m_minus"] and res["m_plus"] < full["m_plus"]
    w = eigs_numpy(model, *dense_samples(model, rng, 20000, ranges))
    assert res["m_minus"] <= w[:, 0].min() and w[:, -1].max() <= res["m_plus"]
    assert w[:, 0].min() - res["m_minus"] < 1e-3 * res["m_minus"]


# ------------------------------------------------------------------------------ branch and bound
def test_three_link_arm_by_branch_and_bound(planar3, rng):
    res = assumption1_lmi(planar3, max_boxes=100_000)
    assert res["certified"], res["reason"]
    assert "branch and bound" in res["method"] and "vertices of the parameter box" in res["method"]
    # independent truth: dense seeded sampling of the compiled M (q1 does not enter M)
    w = eigs_numpy(planar3, *dense_samples(planar3, rng, 200_000))
    assert res["m_minus"] <= w[:, 0].min() and w[:, -1].max() <= res["m_plus"]
    assert res["m_minus"] <= res["m_minus_sampled"] and res["m_plus"] >= res["m_plus_sampled"]
    assert (w[:, 0].min() - res["m_minus"]) / w[:, 0].min() < GAP_3LINK
    assert (res["m_plus"] - w[:, -1].max()) / w[:, -1].max() < GAP_3LINK
    assert res["gap_minus"] < GAP_3LINK and max(res["boxes"]) <= 100_000 + 2048


def test_branch_and_bound_budget_too_small_is_not_certified(planar3):
    res = assumption1_lmi(planar3, max_boxes=1, samples=200)
    assert not res["certified"] and res["m_minus"] is None
    assert "work budget" in res["reason"] and res["status"] == "work budget spent"


def _diagonal_model(m11, box):
    q, dq, th = ca.SX.sym("q", 2), ca.SX.sym("dq", 2), ca.SX.sym("th", 1)
    M = ca.diag(ca.vertcat(m11(q, th[0]), 1.0))
    return Manipulator.from_expressions("m", q, dq, th, M, ca.SX.zeros(2, 2), ca.SX.zeros(2, 1),
                                        ["a"], [float(np.mean(box))], [box])


def test_branch_and_bound_matches_an_analytic_minimum():
    # M = diag(a + cos^2 q2 - 0.9, 1), a in [1, 1.4] (not multi-affine in cos q2): m- = 0.1 at
    # a = 1, cos q2 = 0; m+ = 1.5; over q2 in [-0.5, 0.5]: m- = 0.1 + cos^2 0.5
    m = _diagonal_model(lambda q, a: a + ca.cos(q[1]) ** 2 - 0.9, [1.0, 1.4])
    res = assumption1_lmi(m, max_boxes=20_000, samples=2000)
    assert res["certified"] and "branch and bound" in res["method"]
    assert 0.1 - 1e-3 < res["m_minus"] <= 0.1 and 1.5 <= res["m_plus"] < 1.5 + 1e-3
    res = assumption1_lmi(m, joint_ranges=[[-1, 1], [-0.5, 0.5]], max_boxes=20_000, samples=2000)
    exact = 0.1 + np.cos(0.5) ** 2
    assert res["certified"] and exact - 1e-3 < res["m_minus"] <= exact


def test_dip_missed_by_sampling_is_refused():
    # M11 = a - 1 + 1e8 (1 - cos(q2 - 1)) < 0 only for |q2 - 1| < 4.5e-5 at a = 0.9: the seeded
    # positivity check of the data misses it, the branch and bound does not
    m = _diagonal_model(lambda q, a: a - 1 + 1e8 * (1 - ca.cos(q[1] - 1)), [0.9, 1.2])
    res = assumption1_lmi(m, max_boxes=20_000, samples=2000)
    assert not res["certified"] and res["m_minus"] is None
    assert "not positive definite" in res["reason"]
