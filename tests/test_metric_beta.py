"""The rate of the inertia metric, beta >= max |x' M_bar' x| / x' M_bar x
(dob_design/bounds/metric.py), against finite differences of M_bar along sampled velocities and
dense sampling: per box and over the domain, never below a value attained."""

import math

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import eigh

from dob_design.bounds.metric import NominalMetric, beta_bound, metric_eigen_bounds, \
    nominal_inertia
from dob_design.model.joints import full_turn
from dob_design.problem_file import example_toml, load_problem


@pytest.fixture(scope="module", params=["paper-2dof", "planar-3link"])
def model(request, tmp_path_factory):
    path = tmp_path_factory.mktemp(request.param) / "p.toml"
    path.write_text(example_toml(request.param))
    return load_problem(path).model


def _fd_ratio(model, q, dq, h=1e-6):
    """max |lambda(M_bar', M_bar)| with M_bar' by central differences along dq."""
    Mb = ca.Function("Mb", [model.q], [nominal_inertia(model)])
    X = (np.array(Mb(q + h * dq)) - np.array(Mb(q - h * dq))) / (2 * h)
    return float(np.abs(eigh((X + X.T) / 2, np.array(Mb(q)), eigvals_only=True)).max())


def test_beta_bounds_finite_differences_and_dense_sampling(model):
    rng = np.random.default_rng(8)
    dom, rates = full_turn(model.n), np.linspace(1.5, 2.5, model.n)
    lo, _ = metric_eigen_bounds(model, dom, rng, samples=500, maximum=False)
    b = beta_bound(model, dom, rates, lo.certified, rng, samples=200, max_boxes=20_000)
    assert b.certified is not None and b.certified >= b.sampled > 0
    worst = 0.0
    for _ in range(1500):
        q = rng.uniform(-math.pi, math.pi, model.n)
        # rates at a vertex of the rate box half the time (where the maximum over dq lies)
        dq = rates * (rng.choice([-1.0, 1.0], model.n) if rng.random() < 0.5
                      else rng.uniform(-1, 1, model.n))
        worst = max(worst, _fd_ratio(model, q, dq))
    assert worst <= b.certified
    assert worst > 0.5 * b.sampled               # the sampled value is a real one
    assert b.certified <= 11 * max(worst, b.sampled)  # the target gap of the search


def test_beta_per_box_encloses_the_box_and_the_vertex_maximum(model):
    """On seeded boxes: the bound of each box is above finite differences at points inside it,
    and beta_at (the maximum over the rate vertices) is above finite differences at any rate."""
    rng = np.random.default_rng(3)
    mf = NominalMetric(model, full_turn(model.n))
    dep = mf.joints["depends"]
    v = np.linspace(1.0, 2.0, model.n)[dep]
    C = mf.samples(rng, 40)
    for h in (0.02, 0.1):
        ub = mf.beta_upper(C - h, C + h, v, 1e-300)
        assert np.all(ub > 0)
        for k in range(C.shape[1]):
            x = C[:, k] + rng.uniform(-h, h, mf.d)
            q = np.zeros(model.n)
            q[dep] = x
            dq = np.zeros(model.n)
            dq[dep] = v * rng.uniform(-1, 1, mf.d)
            fd = _fd_ratio(model, q, dq)
            assert fd <= ub[k]
            assert fd <= mf.beta_at(x[:, None], v)[0] * (1 + 1e-5)
    # small boxes: the bound is close to the value at the centre
    ub = mf.beta_upper(C - 1e-3, C + 1e-3, v, 1e-300)
    at = mf.beta_at(C, v)
    assert np.all(ub <= 1.1 * at + 0.01 * at.max())  # where M_bar' vanishes at the centre
