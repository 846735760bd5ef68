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


def _first_order_lambda(mf, L, H):
    """Reference: (lambda_min, lambda_max) of K M_bar K' over each box from M_bar's own affine
    form M0 + sum_j eps_j M_j +- Me (the remainder entrywise, amplified by |K|), K from M0 in
    floating point, the vertices of the eps box evaluated in floating point (no rounding
    control: a comparison of tightness, not a proof)."""
    import itertools

    from dob_design.bounds.affine import AffineFunction, box_form_inputs
    from dob_design.bounds.arrays import unvec

    x = ca.vertcat(*[mf.model.q[i] for i in mf.joints["depends"]])
    aa = AffineFunction(ca.Function("Mb", [x], [ca.vec(nominal_inertia(mf.model))]))
    C, R = box_form_inputs(L, H)
    c, lin, e = aa.forms(C, R)
    n = mf.n
    M0, Me = unvec(c, n), unvec(e, n)
    K = np.linalg.inv(np.linalg.cholesky((M0 + M0.transpose(0, 2, 1)) / 2))
    KT = K.transpose(0, 2, 1)
    Ka = np.abs(K)
    enorm = np.linalg.eigvalsh(Ka @ Me @ Ka.transpose(0, 2, 1))[:, -1]
    lo, hi = np.full(C.shape[1], np.inf), np.full(C.shape[1], -np.inf)
    for s in itertools.product((-1.0, 1.0), repeat=mf.d):
        S = K @ (M0 + sum(sj * unvec(lin[:, j, :], n) for j, sj in enumerate(s))) @ KT
        w = np.linalg.eigvalsh((S + S.transpose(0, 2, 1)) / 2)
        lo, hi = np.minimum(lo, w[:, 0]), np.maximum(hi, w[:, -1])
    return lo - enorm, hi + enorm, K


@pytest.mark.parametrize("transform", [False, True])
def test_second_order_enclosure_holds_on_every_box(model, transform):
    """The eigenvalues of K M_bar K' (and of A' M_bar A with a transform A) at points inside
    seeded boxes of widths 0.1 to 2 rad lie within the enclosure of the box."""
    rng = np.random.default_rng(11)
    A = None
    if transform:
        Mb = ca.Function("Mb", [model.q], [nominal_inertia(model)])
        A = np.linalg.inv(np.linalg.cholesky(np.array(Mb(np.full(model.n, 0.3))))).T
    mf = NominalMetric(model, full_turn(model.n), transform=A)
    for h in (0.05, 0.2, 0.5, 1.0):
        C = mf.samples(rng, 16)
        lo, hi, _, _, K = mf.enclose_affine(C - h, C + h, with_K=True)
        assert np.all(lo < hi)
        for j in range(C.shape[1]):
            X = C[:, j:j + 1] + rng.uniform(-h, h, (mf.d, 400))
            X[:, :2] = C[:, j:j + 1] + h * np.sign(rng.uniform(-1, 1, (mf.d, 2)))  # vertices
            w = np.linalg.eigvalsh(K[j] @ mf.values(X) @ K[j].T)
            assert lo[j] <= w[:, 0].min() and w[:, -1].max() <= hi[j]


def test_second_order_enclosure_beats_the_first_order_form_on_small_boxes(model):
    """On boxes up to 0.4 rad wide the enclosure of K M_bar K' lies inside that of M_bar's own
    affine form (whose second-order terms sit in the entrywise remainder), and closes on the
    attained eigenvalues as the box shrinks."""
    rng = np.random.default_rng(12)
    mf = NominalMetric(model, full_turn(model.n))
    excess = {}
    for h in (0.05, 0.2):
        C = mf.samples(rng, 24)
        lo, hi, _, _, K = mf.enclose_affine(C - h, C + h, with_K=True)
        lo1, hi1, K1 = _first_order_lambda(mf, C - h, C + h)
        assert np.allclose(K, K1, rtol=1e-6, atol=1e-9)
        assert np.all(lo >= lo1) and np.all(hi <= hi1)
        X = C[:, :, None] + rng.uniform(-h, h, (mf.d, C.shape[1], 300))
        att = np.array([np.linalg.eigvalsh(K[j] @ mf.values(X[:, j]) @ K[j].T)[:, 0].min()
                        for j in range(C.shape[1])])
        assert np.mean(att - lo) < 0.8 * np.mean(att - lo1)   # 0.63-0.67 measured
        excess[h] = np.max(att - lo)
    assert excess[0.05] < excess[0.2] / 8      # second order in the width
