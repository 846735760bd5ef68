"""kappa2: structure identities, soundness of the certified bound, consistency checks.

Seeded and short: the certified value on short budgets is loose but must be an upper bound of
every value at fresh random feasible points, including V = l and parameter-box vertices.
"""

import casadi as ca
import numpy as np
import pytest

from dob_design.bounds import kappa2 as K2
from dob_design.bounds import kappa2_problem as K2P
from dob_design.bounds.arrays import map_stack
from dob_design.bounds.constants import Bound
from dob_design.errors import InputError
from dob_design.rigorous.affine import box_form_inputs
from dob_design.lyapunov import error_lyapunov
from dob_design.quasi_steady_state import derive

L_PAPER = 2.735927708164806
C_MM = 2.1680553156051325  # certified ||M^-1 M_bar|| of the paper's model (constants.py)


@pytest.fixture(scope="module")
def setup():
    from dob_design.problem import paper_problem

    p = paper_problem()
    qss = derive(p)
    lyap = error_lyapunov(p.Kp, p.Kd)
    return p, qss, lyap


@pytest.fixture(scope="module")
def prob(setup):
    _, qss, lyap = setup
    return K2.Kappa2Problem(qss, lyap, L_PAPER, 40.0, C_MM)


def _cmm():
    return Bound("norm_Minv_Mbar", "max", C_MM, C_MM, "test", {})


def _fresh_points(prob, rng, count, level=L_PAPER):
    """Feasible points: uniform in Omega_l (l = ``level``), on V = l, and at parameter-box
    vertices."""
    n, p = prob.n, prob.p
    t = rng.uniform(0, prob.period, count)
    Lc = np.linalg.cholesky(np.linalg.inv(prob.P))
    u = rng.normal(size=(2 * n + n, count))
    u /= np.linalg.norm(u, axis=0)
    r = np.where(rng.random(count) < 0.5, 1.0, rng.random(count) ** 0.25)  # half on V = l
    # V = e' P e + |eta|^2 / 2 = l r^2: split the unit direction between e and eta~
    e = Lc @ u[:2 * n] * np.sqrt(level) * r
    eta = u[2 * n:] * np.sqrt(2 * level) * r
    V = np.einsum("iN,ij,jN->N", e, prob.P, e) + 0.5 * (eta**2).sum(axis=0)
    s = np.sqrt(np.minimum(1.0, level / V)) * (1 - 1e-12)
    e, eta = e * s, eta * s
    theta = prob.theta_lo[:, None] + (prob.theta_hi - prob.theta_lo)[:, None] * rng.random(
        (p, count))
    vert = rng.random(count) < 0.5
    corner = rng.random((p, count)) < 0.5
    theta[:, vert] = np.where(corner, prob.theta_lo[:, None], prob.theta_hi[:, None])[:, vert]
    return t, e, eta, theta


def test_structure_identity(setup):
    p, qss, _ = setup
    n = p.model.n
    rng = np.random.default_rng(3)
    f = qss.function("eta_star_dot")
    g = qss.function("g")
    Hf = qss.function("H")
    D = ca.Function("D", [qss.t, qss.e, qss.theta],
                    [ca.jacobian(qss.eta_star_closed, qss.e)[:, n:]])
    q = p.reference.derivatives[0] - qss.e[:n]
    Mb = p.model.M(q, ca.DM(p.model.theta_nominal))
    M = p.model.M(q, qss.theta)
    B = ca.Function("B", [qss.t, qss.e, qss.theta], [-ca.solve(M, Mb)])
    lo, hi = p.model.theta_box[:, 0], p.model.theta_box[:, 1]
    for _ in range(50):
        t = rng.uniform(0, 40)
        e = rng.normal(size=2 * n)
        eta = rng.normal(size=n)
        th = lo + (hi - lo) * rng.random(lo.size)
        lhs = np.array(f(t, e, eta, th)).ravel()
        Hv = np.array(Hf(t, e, eta, th))
        rhs = np.array(g(t, e, eta, th)).ravel() + Hv @ eta
        assert np.allclose(lhs, rhs, rtol=1e-10, atol=1e-9)
        assert np.allclose(Hv, np.array(D(t, e, th)) @ np.array(B(t, e, th)),
                           rtol=1e-10, atol=1e-9)


def test_affine_forms_enclose_and_c_matches_numpy(prob):
    rng = np.random.default_rng(5)
    N = 2000
    Cb = prob.lo[:, None] + (prob.hi - prob.lo)[:, None] * rng.random((5, N))
    Rb = np.abs(rng.normal(size=(5, N))) * 10.0 ** rng.uniform(-4, -1, N)
    C, R = box_form_inputs(Cb - Rb, Cb + Rb)
    c, lin, e = prob.g_aa.forms(C, R, numpy=True)
    assert prob.g_aa.compiled  # a C compiler is part of the set-up: the C path must be tested
    c2, lin2, e2 = prob.g_aa.forms(C, R)
    assert np.array_equal(c, c2) and np.array_equal(lin, lin2) and np.array_equal(e, e2)
    for _ in range(5):
        eps = rng.uniform(-1, 1, (5, N))
        eps[:, : N // 3] = np.sign(eps[:, : N // 3])
        Y = C + R * eps
        (gv,) = prob.g_exact(Y)
        pred = c + np.einsum("mdN,dN->mN", lin, (Y - C) / R)
        assert np.all(np.abs(gv - pred) <= e)


def test_box_bound_c_and_numpy_dominate_points(prob):
    rng = np.random.default_rng(7)
    t, e, eta, th = _fresh_points(prob, rng, 4000)
    vals = prob.point_values(t, e, eta, th)
    y = np.concatenate([t[None], e])
    r = np.abs(rng.normal(size=y.shape)) * 10.0 ** rng.uniform(-4, -1.5, y.shape[1])
    L = np.clip(y - r * rng.random(y.shape), prob.lo[:, None], prob.hi[:, None])
    H = np.clip(y + r * rng.random(y.shape), prob.lo[:, None], prob.hi[:, None])
    ub_np = prob.upper(L, H, numpy=True)
    assert np.all(ub_np >= vals)
    assert prob.compiled  # a C compiler is part of the set-up: the C path must be tested
    ub_c = prob.upper(L, H)
    assert np.all(ub_c >= vals)
    # the C path adds the local bound of ||H|| (tighter, never looser, and useful: measured
    # a median of 0.76 of the bound without it on these small boxes)
    assert np.all(ub_c <= ub_np * (1 + 1e-9))
    assert np.median(ub_c / ub_np) < 0.9
    hb, prob.local_h = prob.local_h, None
    try:  # without it the C and numpy paths compute the same bound
        assert np.allclose(prob.upper(L, H), ub_np, rtol=1e-9)
    finally:
        prob.local_h = hb


def test_local_h_bound_dominates_points(prob):
    """K_H >= ||H(t, e, theta)|| at random points of random boxes and of the parameter box."""
    assert prob.local_h is not None  # the paper's model has the compiled local bound of ||H||
    rng = np.random.default_rng(13)
    N = 3000
    t, e, _, _ = _fresh_points(prob, rng, N)
    y = np.concatenate([t[None], e])
    r = np.abs(rng.normal(size=y.shape)) * 10.0 ** rng.uniform(-4, -1.5, N)
    L, H = y - r, y + r
    C, R = box_form_inputs(L, H)
    KH = prob.local_h.bound(C, R, prob.d_aa.raw(C, R))
    assert np.all(np.isfinite(KH))
    hmax = np.zeros(N)
    for _ in range(4):
        Y = L + (H - L) * rng.random(L.shape)
        th = prob.theta_lo[:, None] + (prob.theta_hi - prob.theta_lo)[:, None] * rng.random(
            (prob.p, N))
        corner = rng.random(th.shape) < 0.5
        vert = rng.random(N) < 0.5
        th[:, vert] = np.where(corner, prob.theta_lo[:, None], prob.theta_hi[:, None])[:, vert]
        (Hm,) = prob.H_exact(np.concatenate([Y, th]))
        Hn = np.linalg.norm(map_stack(Hm, prob.n, prob.n), ord=2, axis=(1, 2))
        assert np.all(Hn <= KH)
        hmax = np.maximum(hmax, Hn)
    # and tight: c_MM ||D|| overestimates ||H|| about twofold at the maximiser
    assert np.median(KH / hmax) < 1.5


def test_kernels_built_for_the_sizes_match_the_generic_build(prob):
    """The vertex and ||H|| kernels built for the problem's sizes (compile-time constants) give
    bit for bit the bounds and split scores of the generic build of the same source, and a
    kernel called with other sizes bounds nothing (+inf, never a wrong bound)."""
    from dob_design.bounds.kappa2_kernel import C_BOUND, C_HBOUND
    from dob_design.rigorous.compiled import build_library

    rng = np.random.default_rng(21)
    t, e, _, _ = _fresh_points(prob, rng, 3000)
    y = np.concatenate([t[None], e])
    r = np.abs(rng.normal(size=y.shape)) * 10.0 ** rng.uniform(-4, -1.5, y.shape[1])
    L = np.clip(y - r, prob.lo[:, None], prob.hi[:, None])
    H = np.clip(y + r, prob.lo[:, None], prob.hi[:, None])
    C, R = box_form_inputs(L, H)
    df = prob.d_aa.raw(C, R)
    wc, gw, whi = prob._geometry(L, H, C, R)
    hb = prob.local_h
    KH = hb.bound(C, R, df) * prob.radius_scale
    ub, sc = prob._vertex_bound_c(C, R, KH, wc, gw, whi, dforms=df)
    assert np.isfinite(ub).mean() > 0.9
    vfn, hfn, tree = prob._bound_fn, hb.fn, prob._vtree
    vgen = build_library(C_BOUND, "k2_bound")
    hgen = build_library(C_HBOUND, "k2_hbound")
    try:
        hb.fn = hgen.k2_hbound
        hb.fn.restype, hb.fn.argtypes = None, hfn.argtypes
        assert np.array_equal(hb.bound(C, R, df) * prob.radius_scale, KH)
        prob._bound_fn = vgen.k2_vertex_bound
        prob._bound_fn.restype, prob._bound_fn.argtypes = None, vfn.argtypes
        ub_g, sc_g = prob._vertex_bound_c(C, R, KH, wc, gw, whi, dforms=df)
        assert np.array_equal(ub_g, ub) and np.array_equal(sc_g, sc)
        # the specialised vertex kernel refuses a tree of another size
        prob._bound_fn, prob._vtree = vfn, (tree[0][:-1],) + tree[1:]
        ub_x, _ = prob._vertex_bound_c(C, R, KH, wc, gw, whi, dforms=df)
        assert np.all(ub_x == np.inf)
    finally:
        prob._bound_fn, hb.fn, prob._vtree = vfn, hfn, tree


def test_deterministic_across_thread_counts(setup, monkeypatch):
    """Same certified value with 1 and 2 threads (the threads only partition per-box work)."""
    _, qss, lyap = setup
    out = []
    for threads in ("1", "2"):
        monkeypatch.setenv("DOB_DESIGN_THREADS", threads)
        k = K2.kappa2_bound(qss, lyap, L_PAPER, 40.0, _cmm(), np.random.default_rng(4),
                            samples=5000, starts=2, max_boxes=20_000)
        out.append((k.certified, k.sampled, k.details["boxes"]))
    assert out[0] == out[1]


def test_the_same_bounds_on_forked_processes_and_together(setup):
    """Several bounds certified together (one task list per round) on a local engine of two
    forked processes equal each certified alone in this process: the bound, the attained value,
    the boxes and every sub-domain, in the order asked."""
    from dob_design.engine import Engine

    _, qss, lyap = setup
    specs = [dict(qss=qss, lyap=lyap, l=l, period=40.0, c_MM=_cmm(), samples=3000, starts=1,
                  max_boxes=12_000, parts=3, part_boxes=4_000, rtol=rtol)
             for l, rtol in ((L_PAPER, 0.03), (0.05, 0.05), (1e-4, 0.05))]

    def key(b):
        return (b.certified, b.sampled, b.details["boxes"], b.details["sub_domains"],
                b.partition["parts"][0]["claims"].tobytes())
    alone = [key(K2.kappa2_bound(rng=np.random.default_rng(7), **s)) for s in specs]
    engine = Engine(processes=2)
    together = K2.kappa2_bounds([dict(s, rng=np.random.default_rng(7)) for s in specs], engine)
    assert [key(b) for b in together] == alone
    assert engine.workers == 2 and len({t["pid"] for t in engine.tasks}) >= 1
    assert sum(t["group"] == "kappa2 branch and bound" for t in engine.tasks) >= 9


def test_certified_dominates_fresh_points(setup):
    _, qss, lyap = setup
    k = K2.kappa2_bound(qss, lyap, L_PAPER, 40.0, _cmm(), np.random.default_rng(0),
                        samples=20000, max_boxes=200_000)
    assert k.certified is not None, k.reason
    assert k.certified >= k.sampled
    # what this budget must reach on the paper's example (measured 1.508; 2.11 at 100,000
    # boxes, 1.268 at 300,000; the local bound of ||H|| pays off deeper, from about 300,000
    # boxes: test_box_bound_c_and_numpy_dominate_points checks it on small boxes)
    assert k.certified <= 1.55 * k.sampled
    prob = K2.Kappa2Problem(qss, lyap, L_PAPER, 40.0, C_MM)
    rng = np.random.default_rng(11)
    t, e, eta, th = _fresh_points(prob, rng, 20000)
    vals = prob.point_values(t, e, eta, th)
    assert np.all(vals <= k.certified)
    # the sampled value is attained at its reported point
    wc = k.worst_case
    v = prob.point_values(np.array([wc["t"]]), np.array(wc["e"])[:, None],
                          np.array(wc["eta_tilde"])[:, None], np.array(wc["theta"])[:, None])
    assert v[0] == pytest.approx(k.sampled, rel=1e-9)
    assert np.array(wc["e"]) @ prob.P @ np.array(wc["e"]) \
        + 0.5 * np.sum(np.array(wc["eta_tilde"]) ** 2) <= L_PAPER * (1 + 1e-12)


def _calibrated_grid(qss, lyap, level):
    prob = K2.Kappa2Problem(qss, lyap, level, 40.0, C_MM)
    t, e, _, _ = prob.samples(np.random.default_rng(2), 256)
    prob.calibrate_splits(np.concatenate([t[None], e]))
    return prob, K2.initial_splits(prob)


def test_a_small_level_set_is_cut_in_time_only_and_converges_in_few_boxes(setup):
    """The K(rho) level of rho = 1e-4 on the paper's arm: its e ranges are a few ten-thousandths
    of a radian wide, so the bound grows less over the whole e range than over a time cell and
    the starting grid cuts time only; the search then reaches a 2 % gap in a few hundred boxes
    (68,474 boxes to a 5 % gap from the grid [40, 4, 4, 4, 4]) and stays above seeded points
    of the level set. Omega_l itself keeps error cells."""
    _, qss, lyap = setup
    level = 5.1748603407123486e-08
    prob, grid = _calibrated_grid(qss, lyap, level)
    assert grid[1:] == [1, 1, 1, 1] and grid[0] >= 40
    assert max(_calibrated_grid(qss, lyap, L_PAPER)[1][1:]) > 1
    k = K2.kappa2_bound(qss, lyap, level, 40.0, _cmm(), np.random.default_rng(0), samples=5000,
                        starts=2, rtol=0.02, max_boxes=100_000)
    assert k.certified is not None and k.details["converged"], k.reason
    assert k.details["boxes"] <= 2000 and k.certified <= 1.02 * k.sampled
    t, e, eta, th = _fresh_points(prob, np.random.default_rng(12), 20000, level=level)
    assert np.all(prob.point_values(t, e, eta, th) <= k.certified)


def test_reduced_problem_numpy_fallback(setup):
    _, qss, lyap = setup
    l = 0.3
    k = K2.kappa2_bound(qss, lyap, l, 40.0, _cmm(), np.random.default_rng(1), samples=5000,
                        starts=2, max_boxes=20_000, use_c=False)
    assert k.certified is not None and np.isfinite(k.certified), k.reason
    assert k.certified >= k.sampled
    assert k.details["compiled"] is False


def test_broken_bound_is_caught(setup):
    _, qss, lyap = setup

    def halve(upper):
        def broken(L, H):
            ub, sc = upper(L, H)
            return 0.5 * ub, sc
        return broken

    k = K2.kappa2_bound(qss, lyap, L_PAPER, 40.0, _cmm(), np.random.default_rng(2),
                        samples=5000, starts=2, max_boxes=20_000, _upper_hook=halve)
    assert k.certified is None
    assert "consistency check failed" in k.reason


def test_centred_form_fallback_is_sound(setup, monkeypatch):
    """Where the affine evaluator cannot translate an expression (InputError), kappa2 falls
    back to the centred form: still an upper bound of every value at fresh feasible points."""
    _, qss, lyap = setup

    def refuse(*args, **kwargs):
        raise InputError("f", "not translatable (test)")

    monkeypatch.setattr(K2P, "AffineFunction", refuse)
    prob = K2.Kappa2Problem(qss, lyap, 0.3, 40.0, C_MM)
    assert prob.method == "centred" and not prob.compiled
    k = K2.kappa2_bound(qss, lyap, 0.3, 40.0, _cmm(), np.random.default_rng(5), samples=3000,
                        starts=1, max_boxes=5000)
    assert k.certified is not None and np.isfinite(k.certified), k.reason
    assert "centred form" in k.method and k.certified >= k.sampled
    rng = np.random.default_rng(17)
    t, e, eta, th = _fresh_points(prob, rng, 5000)   # in Omega(L_PAPER): scale into Omega(0.3)
    s = np.sqrt(0.3 / L_PAPER) * (1 - 1e-12)
    vals = prob.point_values(t, e * s, eta * s, th)
    assert np.all(vals <= k.certified)


def test_a_loop_without_the_proved_factor_of_H_gets_no_bound(setup):
    """K = c_MM ||D|| bounds ||H|| only where H = D (-M^-1 M_bar) is proved on the graph
    (``k_factor_proved``): without that proof the box bound refuses to be built, and a
    frame's quasi-steady state keeps the flag of the one it was made from."""
    import dataclasses

    from dob_design.bounds.metric_kappa2 import metric_qss
    from dob_design.errors import SolverError

    _, qss, lyap = setup
    assert qss.k_factor_proved and qss.h_factor_proved
    with pytest.raises(SolverError, match="not proved"):
        K2.Kappa2Problem(dataclasses.replace(qss, k_factor_proved=False), lyap, L_PAPER, 40.0,
                         C_MM)
    n = qss.problem.model.n
    mq = metric_qss(qss, np.eye(n), np.eye(n), 1.0)
    assert mq.k_factor_proved and not mq.h_factor_proved
