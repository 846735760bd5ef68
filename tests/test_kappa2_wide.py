"""The corner-free kappa2 box bound (dob_design/bounds/kappa2_wide.py).

Independent truths: the exact maximum over the 2^d corners of the eps box (the maximum of a
convex function over a box), the exact objective at dense seeded points of every box, and the
corner bound of the same affine forms (the closed form may only be looser, by second order).
"""

from pathlib import Path

import itertools

import numpy as np
import pytest

import dob_design
from dob_design.bounds import kappa2 as K2
from dob_design.bounds import kappa2_problem as K2P
from dob_design.bounds.constants import Bound
from dob_design.bounds.kappa2_wide import convex_box_max
from dob_design.lyapunov import error_lyapunov
from dob_design.quasi_steady_state import derive

L_PAPER = 2.735927708164806
C_MM = 2.1680553156051325  # certified ||M^-1 M_bar|| of the paper's model (constants.py)


def test_convex_box_max_dominates_the_corners_and_is_tight_on_small_boxes():
    rng = np.random.default_rng(21)
    n, d, N = 3, 6, 3000
    c = rng.normal(size=(n, N))
    scale = 10.0 ** rng.uniform(-4, 0.5, N)
    L = rng.normal(size=(n, d, N)) * scale
    a = rng.normal(size=(d, N)) * 0.3 * scale
    c[:, :50] = 0.0                                   # the centre at the origin
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=d))).T
    exact = (np.linalg.norm(c[:, None] + np.einsum("ijN,jc->icN", L, corners), axis=0)
             + np.einsum("jN,jc->cN", a, corners)).max(axis=0)
    b = convex_box_max(c, L, a)
    assert np.all(b >= exact)
    # second order away from c = 0: the relative loss ~ (radius / ||c||)
    small = (scale < 1e-3) & (np.arange(N) >= 50)
    assert np.max(b[small] / exact[small]) < 1 + 1e-2
    assert np.median(b / exact) < 1.1


def _boxes(prob, rng, count, lo_exp, hi_exp):
    """Seeded small boxes about feasible (t, e) points."""
    t, e, _, _ = prob.samples(rng, count)
    y = np.concatenate([t[None], e])
    r = np.abs(rng.normal(size=y.shape)) * 10.0 ** rng.uniform(lo_exp, hi_exp, count)
    L = np.clip(y - r * rng.random(y.shape), prob.lo[:, None], prob.hi[:, None])
    H = np.clip(y + r * rng.random(y.shape), prob.lo[:, None], prob.hi[:, None])
    return L, H


def _dense_max(prob, L, H, rng, per_box):
    """The largest exact ||d/dt eta*|| at seeded points of each box (t, e uniform in the box
    and on its corners, e scaled into the level set; eta~ aligned as in ``attained``; theta at
    parameter vertices), or -inf where the box holds no sampled feasible point."""
    N = L.shape[1]
    best = np.full(N, -np.inf)
    for k in range(per_box):
        u = rng.random(L.shape)
        if k % 2:
            u = np.round(u)
        Y = L + (H - L) * u
        e, rho = K2P.feasible_e(Y[1:], prob.P, prob.l)
        inside = np.all((e >= L[1:]) & (e <= H[1:]), axis=0)
        vals, _ = prob.attained(np.concatenate([Y[:1], e]), np.concatenate([Y[:1], e]))
        best = np.where(inside, np.maximum(best, vals), best)
    return best


def _check(prob, rng, count, lo_exp, hi_exp, tight):
    L, H = _boxes(prob, rng, count, lo_exp, hi_exp)
    sampled = _dense_max(prob, L, H, rng, 8)
    prob.corner_free = True
    wide = prob.upper(L, H)
    assert np.all(wide >= sampled)
    prob.corner_free = False
    corners = prob.upper(L, H, numpy=True)
    ok = np.isfinite(corners) & (corners > 0)
    # the same affine forms: the closed form is never below the corners' exact maximum
    assert np.all(wide[ok] >= corners[ok] * (1 - 1e-12))
    assert np.median(wide[ok] / corners[ok]) < tight
    return wide, corners


@pytest.fixture(scope="module")
def paper():
    from dob_design.problem import paper_problem

    p = paper_problem()
    qss = derive(p)
    lyap = error_lyapunov(p.Kp, p.Kd)
    return qss, lyap


def test_paper_arm_boxes(paper):
    qss, lyap = paper
    prob = K2.Kappa2Problem(qss, lyap, L_PAPER, 40.0, C_MM)
    _check(prob, np.random.default_rng(5), 1500, -4, -1.5, 1.001)


def test_three_link_boxes():
    from dob_design.problem_file import load_problem

    p = load_problem(Path(dob_design.__file__).parent / "problems" / "planar-3link.toml")
    qss = derive(p)
    lyap = error_lyapunov(p.Kp, p.Kd)
    period = p.closed_loop(p.controller("ctc")).period
    prob = K2.Kappa2Problem(qss, lyap, 0.05, float(period), 3.0)
    assert prob.d_aa.d == 7
    _check(prob, np.random.default_rng(9), 600, -4, -2, 1.001)


def test_paper_arm_search_agrees_with_the_corners(paper, monkeypatch):
    """The whole branch and bound with the closed form (forced on 5 dimensions) against the
    corner kernel on the same budget: sound (never below the attained value) and at most
    slightly looser (measured with 300,000 boxes: 110.05 against 100.02, the corner kernel
    with the local bound of ||H||, which the closed form does without)."""
    qss, lyap = paper
    cmm = Bound("norm_Minv_Mbar", "max", C_MM, C_MM, "test", {})
    out = {}
    for wide in (False, True):
        monkeypatch.setattr(K2P, "WIDE_DIMS", 1 if wide else 13)
        out[wide] = K2.kappa2_bound(qss, lyap, 0.3, 40.0, cmm, np.random.default_rng(3),
                                    samples=2000, starts=1, max_boxes=6_000)
    corners, wide = out[False], out[True]
    assert wide.certified is not None, wide.reason
    assert wide.certified >= wide.sampled
    assert wide.certified <= 1.25 * corners.certified


def test_starting_grid_of_a_six_joint_arm_halves_the_steepest_axes():
    """A 6-joint arm over a 20 s period: 20 t cells, and 2 cells on the 9 error axes of
    largest a_j (hi_j - lo_j)^2 (2^12 cells per t cell would be 81,920 boxes)."""
    from types import SimpleNamespace

    rng = np.random.default_rng(4)
    width = rng.uniform(0.1, 1.0, 13)
    curv = rng.uniform(0.0, 5.0, 13)
    prob = SimpleNamespace(period=20.0, n=6, lo=-width / 2, hi=width / 2, split_curvature=curv)
    grid = K2.initial_splits(prob)
    assert grid[0] == 20 and int(np.prod(grid)) == 10240
    growth = curv[1:] * width[1:] ** 2
    halved = {j for j, g in enumerate(grid[1:]) if g == 2}
    assert halved == set(np.argsort(-growth)[:9].tolist())
    assert all(g in (1, 2) for g in grid[1:])
    # within a quarter of a small work budget: 2,000 boxes leave 500 cells, 4 axes halved
    small = K2.initial_splits(prob, boxes=2000)
    assert small[0] == 20 and int(np.prod(small)) == 320
