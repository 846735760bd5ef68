"""The vertex LMI of Assumption 1: re-verified without the solver, and solver failures refused."""

import casadi as ca
import cvxpy as cp
import numpy as np

from dob_design.bounds.lmi import assumption1_lmi, multiaffine_inertia
from dob_design.model import paper_two_link, planar_chain


def test_multiaffine_form_equals_model(rng):
    model = paper_two_link()
    z, lo, hi, M = multiaffine_inertia(model)
    f = ca.Function("Mz", [z], [M])
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 2)
        th = model.theta_box[:, 0] + np.ptp(model.theta_box, axis=1) * rng.random(6)
        zz = np.concatenate([[np.cos(q[1])], th[:3]])
        np.testing.assert_allclose(np.array(f(zz)), np.array(model.M(q, th)), atol=1e-12)


def test_certificate_holds_at_random_points(rng):
    model = paper_two_link()
    res = assumption1_lmi(model)
    assert res["certified"] and res["status"] == cp.OPTIMAL
    lo, hi = model.theta_box.T
    for _ in range(2000):
        q = rng.uniform(-np.pi, np.pi, 2)
        th = lo + (hi - lo) * rng.random(6)
        w = np.linalg.eigvalsh(np.array(model.M(q, th)))
        assert res["m_minus"] <= w[0] and w[-1] <= res["m_plus"]
    # tight: the extreme eigenvalues are attained at vertices of the multi-affine box
    z, zlo, zhi, M = multiaffine_inertia(model)
    f = ca.Function("Mz", [z], [M])
    import itertools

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
        var = [v for v in prob.variables()]
        for v in var:
            v.value = np.array(v.value) * 1.5 + 1.0  # a candidate no vertex supports
        return cp.OPTIMAL

    res = assumption1_lmi(model, solve=lying_solver)
    assert not res["certified"] and "eigenvalue check" in res["reason"]


def test_model_without_multiaffine_form():
    res = assumption1_lmi(planar_chain([1.0, 1.0], [1.0, 1.0], [0.5, 0.5], [0.1, 0.1]))
    assert not res["certified"] and "no multi-affine form" in res["reason"]
