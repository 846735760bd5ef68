"""The cap of ||A' D_Z A|| (dob_design/bounds/torque_rate.py): D_Z as a function of (q, dq,
theta) against the derivative of the torque in e2, its bilinear expansion against the function
itself, the certified cap and each box bound against dense sampling, and the cap's use in the
torque form's drift."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

import dob_design as dd
from dob_design.bounds.kappa2_problem import Kappa2Problem
from dob_design.bounds.metric_torque import torque_problems
from dob_design.bounds.torque_rate import TorqueRate, _rate_task, torque_rate_bound
from dob_design.engine import problem_to_bytes
from dob_design.problem_file import example_toml, load_problem
from dob_design.quasi_steady_state import derive

DOMAIN = np.array([[-1.0, 1.0], [-0.5, 1.5]])
RATES = np.array([2.0, 3.0])


@pytest.fixture(scope="module")
def paper():
    problem = dd.paper_problem(eps=0.1)
    qss = derive(problem)
    A = np.array([[1.2, 0.3], [-0.1, 0.8]])
    return problem, qss, A


def _theta(rng, model, k):
    box = model.theta_box
    return box[:, :1] + rng.uniform(size=(box.shape[0], k)) * (box[:, 1:] - box[:, :1])


@pytest.mark.parametrize("name", ["paper-2dof", "planar-3link"])
def test_the_rate_is_the_torques_derivative_in_e2(name, tmp_path):
    path = tmp_path / "p.toml"
    path.write_text(example_toml(name))
    problem = load_problem(path)
    qss, n = derive(problem), problem.model.n
    assert qss.torque_rate is not None
    D = ca.Function("D", [qss.t, qss.e, qss.theta], [ca.jacobian(qss.torque, qss.e)[:, n:]])
    ref = ca.Function("ref", [qss.t], list(problem.reference.derivatives[:2]))
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(20):
        t, e = rng.uniform(0, 10), rng.normal(size=2 * n) * 0.4
        th = _theta(rng, problem.model, 1)[:, 0]
        qr, dqr = (np.array(v).ravel() for v in ref(t))
        X = np.array(D(t, e, th))
        Y = np.array(qss.torque_rate(qr - e[:n], dqr - e[n:], th))
        worst = max(worst, np.abs(X - Y).max() / max(1.0, np.abs(X).max()))
    assert worst < 1e-12


def test_the_bilinear_expansion_is_exact(paper):
    problem, qss, A = paper
    tr = TorqueRate(qss, A, DOMAIN, RATES)
    assert tr.reason is None and tr.depends == [1]        # the paper's M, C read q2 only
    f = tr.coefficients
    rng = np.random.default_rng(2)
    n = tr.n
    for _ in range(10):
        q = rng.uniform(DOMAIN[:, 0], DOMAIN[:, 1])
        dq = rng.uniform(-RATES, RATES)
        th = _theta(rng, problem.model, 1)[:, 0]
        dth = th - problem.model.theta_nominal
        coeffs = np.array(f(q[tr.depends])).reshape(tr.m, n * n)
        phi = np.concatenate([[1.0], dq, dth, np.outer(dq, dth).ravel()])
        got = (phi @ coeffs).reshape(n, n, order="F")
        want = A.T @ np.array(qss.torque_rate(q, dq, th)) @ A
        assert np.abs(got - want).max() <= 1e-10 * max(1.0, np.abs(want).max())


def test_each_box_bound_lies_above_the_box(paper):
    problem, qss, A = paper
    tr = TorqueRate(qss, A, DOMAIN, RATES)
    rng = np.random.default_rng(5)
    n, k = tr.n, 40
    for width in (1e-3, 0.05, 0.4):
        c = rng.uniform(DOMAIN[1, 0] + width, DOMAIN[1, 1] - width, (1, k))
        L, H = c - width, c + width
        ub = tr.upper(L, H)
        assert np.all(np.isfinite(ub))
        for j in range(k):
            q = np.zeros((n, 200))
            q[1] = rng.uniform(L[0, j], H[0, j], 200)
            dq = rng.uniform(-RATES[:, None], RATES[:, None], (n, 200))
            th = _theta(rng, problem.model, 200)
            vals = [np.linalg.norm(A.T @ np.array(qss.torque_rate(q[:, i], dq[:, i], th[:, i]))
                                   @ A, 2) for i in range(200)]
            assert max(vals) <= ub[j]
        # the vertex values at the centres come within a few per cent of the box bound on
        # narrow boxes (the bound is useful, not only sound)
        if width == 1e-3:
            assert np.all(ub <= 1.02 * tr.values(c))


def test_chunked_box_bounds_equal_one_batch(paper, monkeypatch):
    # a seven-joint arm's vertex combinations are bounded in chunks to bound the memory: the
    # chunks must give every box exactly its one-batch bound
    import dob_design.bounds.torque_rate as tr_mod

    problem, qss, A = paper
    tr = TorqueRate(qss, A, DOMAIN, RATES)
    rng = np.random.default_rng(11)
    c = rng.uniform(DOMAIN[1, 0] + 0.05, DOMAIN[1, 1] - 0.05, (1, 37))
    w = rng.uniform(1e-3, 0.05, (1, 37))
    whole = tr.upper(c - w, c + w)
    per_box = tr.phi.shape[0] * tr.n ** 2 * 9 * 8
    monkeypatch.setattr(tr_mod, "CHUNK_BYTES", 5 * per_box)   # chunks of 5 boxes
    chunked = tr.upper(c - w, c + w)
    assert chunked.shape == (37,)
    np.testing.assert_array_equal(chunked, whole)


def test_the_certified_cap_lies_above_dense_samples(paper):
    problem, qss, A = paper
    rng = np.random.default_rng(7)
    b = torque_rate_bound(qss, A, DOMAIN, RATES, rng, rtol=0.01, max_boxes=5000)
    assert b.certified is not None and b.certified >= b.sampled
    n, k = problem.model.n, 20000
    q = np.zeros((n, k))
    q[1] = rng.uniform(DOMAIN[1, 0], DOMAIN[1, 1], k)
    q[0] = rng.uniform(DOMAIN[0, 0], DOMAIN[0, 1], k)
    dq = rng.uniform(-RATES[:, None], RATES[:, None], (n, k))
    th = _theta(rng, problem.model, k)
    f = qss.torque_rate.map(k)
    D = np.array(f(q, dq, th)).reshape(n, k, n).transpose(1, 0, 2)
    dense = np.linalg.norm(A.T @ D @ A, 2, axis=(1, 2)).max()
    assert dense <= b.certified
    assert b.certified <= 1.02 * b.sampled                 # converged to the 1 % gap asked


def test_a_rate_quadratic_in_dq_gets_no_cap(paper):
    problem, qss, A = paper
    n, p = problem.model.n, problem.model.n_theta
    q, dq, th = ca.SX.sym("q", n), ca.SX.sym("dq", n), ca.SX.sym("theta", p)
    bent = ca.Function("D_Z", [q, dq, th], [qss.torque_rate(q, dq, th) + ca.diag(dq * dq)])
    tr = TorqueRate(dataclasses.replace(qss, torque_rate=bent), A, DOMAIN, RATES)
    assert tr.reason is not None and "affine" in tr.reason
    b = torque_rate_bound(dataclasses.replace(qss, torque_rate=bent), A, DOMAIN, RATES,
                          np.random.default_rng(0))
    assert b.certified is None and b.reason


def test_a_clusters_task_rebuilds_the_same_bound(paper):
    problem, qss, A = paper
    tr = TorqueRate(qss, A, DOMAIN, RATES)
    upper, _ = _rate_task({"problem": problem_to_bytes(problem), "A": A, "domain": DOMAIN,
                           "rates": RATES})
    L = np.array([[-0.5, 0.0, 1.0]])
    H = L + 0.1
    assert np.array_equal(upper(L, H), tr.upper(L, H))


def test_the_drift_takes_the_cap(paper):
    problem, qss, A = paper
    (drift, _), why = torque_problems(qss, A, 0.05, 0.9, d_cap=2.0)
    assert why is None and drift.D_cap == 2.0
    import types

    lyap = types.SimpleNamespace(P_e=np.eye(4) * 1.5)
    capped = Kappa2Problem(drift, lyap, 0.3, 10.0, 1 / 0.9)
    free = Kappa2Problem(dataclasses.replace(drift, D_cap=None), lyap, 0.3, 10.0, 1 / 0.9)
    assert np.isfinite(capped.K_cap) and capped.K_cap >= capped.c_MM * 2.0
    assert free.K_cap == np.inf
    rng = np.random.default_rng(4)
    c = rng.uniform(capped.lo, capped.hi, (30, capped.lo.size)).T * 0.3
    L, H = c - 0.2 * (capped.hi - capped.lo)[:, None], c + 0.2 * (capped.hi - capped.lo)[:, None]
    a, b = capped.upper(L, H), free.upper(L, H)
    ok = np.isfinite(b)
    assert np.all(a[ok] <= b[ok])
