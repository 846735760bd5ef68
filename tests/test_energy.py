"""The inertia-metric certificate (docs/energy.md): structural bounds, lambda(M_bar), beta and
the invariance of Omega_E, each against an independent computation."""

import math

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import eigh

import dob_design as dd
from dob_design.bounds.metric import metric_eigen_bounds, metric_joints, nominal_inertia
from dob_design.bounds.structural import structural_bounds
from dob_design.evidence import Evidence
from dob_design.model.joints import full_turn
from dob_design.problem_file import EXAMPLES, load_problem, example_toml
from dob_design.settings import Settings
from dob_design.theorems.energy import Energy, eps_energy

SMALL = Settings(samples=2000, matrix_samples=2000, kappa1_boxes=20000, norm_boxes=20000,
                 kappa3_boxes=20000, kappa2_boxes=20000, weight_samples=500, K_samples=500,
                 K_boxes=2000)


def _example(name, tmp_path_factory):
    path = tmp_path_factory.mktemp(name) / f"{name}.toml"
    path.write_text(example_toml(name))
    return load_problem(path)


@pytest.fixture(scope="module")
def ur5(tmp_path_factory):
    return _example("ur5", tmp_path_factory)


def _gen_eigs(model, Q, TH):
    out = []
    for q, th in zip(Q.T, TH.T):
        M = np.array(model.M(q, th))
        Mb = np.array(model.M(q, model.theta_nominal))
        out.append(eigh(M, Mb, eigvals_only=True))
    return np.array(out)


def _seeded_points(model, seed, count):
    rng = np.random.default_rng(seed)
    box = model.theta_box
    Q = rng.uniform(-math.pi, math.pi, (model.n, count))
    TH = rng.uniform(box[:, :1], box[:, 1:], (model.n_theta, count))
    corner = rng.random(count) < 0.5
    TH[:, corner] = np.where(rng.random((model.n_theta, corner.sum())) < 0.5,
                             box[:, :1], box[:, 1:])
    return Q, TH


def test_vertex_check_encloses_the_generalized_eigenvalues_and_is_tight(paper_model):
    r = structural_bounds(paper_model)
    assert r["certified"], r["reason"]
    w = _gen_eigs(paper_model, *_seeded_points(paper_model, 11, 3000))
    assert r["s_minus"] <= w.min() and w.max() <= r["s_plus"]
    # tight: the extremes sit at cos q2 = +-1 and a vertex of (a1, a2, a3)
    V = paper_model.box_vertices()
    grid = [np.stack([np.zeros(len(V)), np.full(len(V), c)]) for c in (0.0, math.pi)]
    w = np.concatenate([_gen_eigs(paper_model, g, V.T) for g in grid])
    assert w.min() - r["s_minus"] <= 1e-8 and r["s_plus"] - w.max() <= 1e-8


def test_physical_bodies_give_the_box_ratios(ur5):
    m = ur5.model
    assert m.physical_bodies == (0,)
    r = structural_bounds(m, ur5.joint_ranges)
    assert r["certified"] and r["method"].startswith("M = M_0")
    assert r["s_minus"] <= 0.9 <= r["s_minus"] * (1 + 1e-15)
    assert r["s_plus"] >= 1.1 >= r["s_plus"] * (1 - 1e-15)
    w = _gen_eigs(m, *_seeded_points(m, 12, 400))
    assert r["s_minus"] <= w.min() and w.max() <= r["s_plus"]
    assert w.min() > 0.9 and w.max() < 1.1  # M_0 (the arm) is not scaled: not attained


def test_scales_of_every_part_make_the_physical_bound_exact(tmp_path):
    """With every inertial part scaled and no payload, M_0 = 0: at the all-low vertex
    M = 0.9 M_bar exactly, so every generalized eigenvalue equals s_minus."""
    from dob_design.model.urdf import LinkScale, packaged_urdf, read_urdf, urdf_arm

    arm = read_urdf(packaged_urdf("ur5"))
    links = [k for k, v in arm.links.items() if v is not None]
    spec = (0.9, 1.0, 1.1, 1.0)
    m = urdf_arm(arm, scales=[LinkScale(k, mass=spec, inertia=spec) for k in links])
    r = structural_bounds(m, samples=200)
    assert r["certified"]
    Q = np.random.default_rng(4).uniform(-3, 3, (m.n, 20))
    w = _gen_eigs(m, Q, np.full((m.n_theta, 20), 0.9))
    assert np.allclose(w, 0.9, rtol=1e-9, atol=0) and r["s_minus"] <= w.min() + 1e-12
    assert abs(r["s_minus"] - 0.9) <= 1e-15


def test_models_of_another_form_are_not_certified(tmp_path_factory):
    p = _example("planar-3link", tmp_path_factory)
    r = structural_bounds(p.model, samples=200)
    assert not r["certified"] and r["s_minus"] is None
    assert "neither declared a sum of physical bodies" in r["reason"]
    assert np.isfinite(r["s_minus_sampled"])


def test_joints_of_M_bar_found_from_the_expression(ur5, paper_model):
    j = metric_joints(ur5.model)
    assert j["depends"] == [1, 2, 3, 4, 5]  # q2..q6 (q1 substituted out by the URDF model)
    assert j["split"] == [1, 2, 3, 4]      # q2..q5
    assert j["flat"] == [5]                # q6: read by the expression, derivative zero
    assert metric_joints(paper_model) == {"depends": [1], "split": [1], "flat": []}


@pytest.mark.parametrize("name", ["paper-2dof", "planar-3link"])
def test_lambda_bounds_enclose_dense_sampling(name, tmp_path_factory):
    model = _example(name, tmp_path_factory).model
    rng = np.random.default_rng(5)
    lo, hi = metric_eigen_bounds(model, full_turn(model.n), rng, samples=500,
                                 max_boxes=40_000)
    assert lo.certified is not None and lo.certified > 0
    Q = np.random.default_rng(6).uniform(-math.pi, math.pi, (model.n, 20000))
    Mb = np.array(model.M.map(Q.shape[1])(Q, np.repeat(model.theta_nominal[:, None],
                                                         Q.shape[1], 1)))
    w = np.linalg.eigvalsh(Mb.reshape(model.n, -1, model.n).transpose(1, 0, 2))
    assert lo.certified <= w[:, 0].min() and lo.sampled >= lo.certified
    assert hi.certified >= w[:, -1].max()
    assert lo.certified >= 0.5 * w[:, 0].min()   # useful, not only sound


@pytest.fixture(scope="module")
def paper_energy():
    problem = dd.paper_problem(eps=0.1)
    ev = Evidence(problem, SMALL)
    th = Energy()
    assert th.missing(ev) == []
    th.weight(ev)
    return problem, ev, th, th.constants(ev)


def test_energy_design_arithmetic(paper_energy):
    problem, ev, th, c = paper_energy
    assert c.mu_inv is not None and c.mu_inv > 0
    mus = np.geomspace(c.mu_inv * 1e-4, c.mu_inv, 12)
    eps = [eps_energy(m, c) for m in mus]
    assert all(e is not None for e in eps) and all(a <= b for a, b in zip(eps, eps[1:]))
    assert eps_energy(c.mu_inv * 1.01, c) is None
    d = th.design(ev, 0.1)
    assert d.mu_star is not None and d.details["metric"] == "inertia"
    assert eps_energy(d.mu_star, c) <= 0.1


def test_omega_E_invariance_holds_on_the_exact_vector_field(paper_energy):
    """V_E' on the boundary of Omega_E at seeded (t, e, eta~, box vertex), from the exact
    closed-loop vector field: V_E' = A + B / mu with A = 2 e' P_e e' - w eta~' M_bar d/dt eta*
    + (w/2) eta~' M_bar' eta~ and B = w eta~' M_bar F (F = mu d/dt eta). Every mu the test
    proves must keep V_E' < 0 there: the sampled critical mu min(-B/A) lies above mu_inv."""
    problem, ev, th, c = paper_energy
    model, n, N = problem.model, problem.model.n, 20_000
    w, l_w = c.w, c.l_w
    es, edot, esd, F = (ev.qss.function(k).map(N) for k in
                        ("eta_star_closed", "e_dot", "eta_star_dot", "F"))
    Mb = nominal_inertia(model)
    Mdot = ca.reshape(ca.mtimes(ca.jacobian(ca.vec(Mb), model.q), model.dq), n, n)
    fM = ca.Function("M_Mdot", [model.q, model.dq], [ca.vec(Mb), ca.vec(Mdot)]).map(N)
    rng = np.random.default_rng(3)
    t = rng.uniform(0, ev.period, N)
    e, y = rng.normal(size=(2 * n, N)), rng.normal(size=(n, N))
    share = rng.random(N)
    P = ev.lyapunov.P_e
    e *= np.sqrt(share * l_w / np.einsum("in,ij,jn->n", e, P, e))
    ref = [problem.reference(float(s)) for s in t]
    q = np.stack([r[0] for r in ref], 1) - e[:n]
    dq = np.stack([r[1] for r in ref], 1) - e[n:]
    Mv, Md = (np.array(a).reshape(n, n, N) for a in fM(q, dq))
    L = np.linalg.cholesky(Mv.transpose(2, 0, 1))
    y *= np.sqrt(2 * (1 - share) * l_w / w) / np.linalg.norm(y, axis=0)
    et = np.linalg.solve(L.transpose(0, 2, 1), y.T[:, :, None])[:, :, 0].T  # et' M_bar et = |y|^2
    V = model.box_vertices()
    th_ = V[rng.integers(len(V), size=N)].T
    T = t[None]
    star = np.array(es(T, e, np.zeros((n, N)), th_))
    Mx = lambda A, x: np.einsum("ijn,jn->in", A, x)  # noqa: E731
    A = (2 * np.einsum("in,ij,jn->n", e, P, np.array(edot(T, e, et, th_)))
         - w * (et * Mx(Mv, np.array(esd(T, e, et, th_)))).sum(0)
         + 0.5 * w * (et * Mx(Md, et)).sum(0))
    B = w * (et * Mx(Mv, np.array(F(T, e, star + et, th_)))).sum(0)
    assert np.allclose((et * Mx(Mv, et)).sum(0) * w / 2 + np.einsum("in,ij,jn->n", e, P, e),
                       l_w)                      # the points lie on the boundary
    assert np.all(B < 0)
    crit = np.where(A > 0, -B / np.where(A > 0, A, 1.0), np.inf)
    assert np.isfinite(crit).any()
    assert crit.min() > c.mu_inv


def test_examples_are_listed():
    assert "panda" in EXAMPLES


def test_metric_frame_bounds_the_M_bar_norm(paper_energy):
    """The constant frame of kappa2_E (bounds/metric_kappa2.py) against numpy at seeded points
    of Omega_E: A' M_bar A within [g_min, g_max] (dense sampling of the joint angles), the
    point y = A^-1 eta~ in the enlarged level set, ||f||_{M_bar} <= sqrt(g_max) / (1 - f)
    ||B f|| for f = d/dt eta*, and the frame's quasi-steady state equal to B f(A y)."""
    from dob_design.bounds.metric_kappa2 import metric_qss

    problem, ev, _, c = paper_energy
    model, n, w = problem.model, problem.model.n, c.w
    fr = ev.energy_frame(w)
    A, B, gmin, gmax = fr["A"], fr["B"], fr["g_min"].certified, fr["g_max"].certified
    assert 0 < gmin <= fr["g_min"].sampled and fr["g_max"].sampled <= gmax and fr["f"] < 1e-12
    dom = ev.energy_domain(w)[0]
    rng = np.random.default_rng(21)
    Q = rng.uniform(dom[:, :1], dom[:, 1:], (n, 4000))
    G = [A.T @ np.array(model.M(q, model.theta_nominal)) @ A for q in Q.T]
    wv = np.linalg.eigvalsh(np.array(G))
    assert gmin <= wv[:, 0].min() and wv[:, -1].max() <= gmax
    mq = metric_qss(ev.qss, A, B, w * gmin)
    f_m, f_e = mq.function("eta_star_dot"), ev.qss.function("eta_star_dot")
    l_w, P = ev.energy_level(w), ev.lyapunov.P_e
    for _ in range(50):
        t, th = rng.uniform(0, ev.period), rng.uniform(model.theta_box[:, 0], model.theta_box[:, 1])
        e = rng.normal(size=2 * n)
        e *= math.sqrt(rng.uniform(0, 1) * l_w / (e @ P @ e))
        q = problem.reference(t)[0] - e[:n]
        Mb = np.array(model.M(q, model.theta_nominal))
        eta = rng.normal(size=n)
        eta *= math.sqrt(2 * (l_w - e @ P @ e) / w / (eta @ Mb @ eta))   # on the boundary
        y = np.linalg.solve(A, eta)
        assert e @ P @ e + w * gmin / 2 * (y @ y) <= l_w * (1 + 1e-9)
        f = np.array(f_e(t, e, eta, th)).ravel()
        fm = np.array(f_m(t, e, y, th)).ravel()
        assert np.allclose(fm, B @ f, rtol=1e-9, atol=1e-9 * np.abs(B @ f).max())
        assert math.sqrt(f @ Mb @ f) <= math.sqrt(gmax) / (1 - fr["f"]) * np.linalg.norm(fm)


def test_the_certificate_names_the_metric_that_decided():
    from dob_design.certificate import metric_choice
    from dob_design.theorems.base import Design

    sharp = Design("sharp", "sharp", 0.78)
    energy = Design("energy", "inertia metric", 0.4)
    out = metric_choice({"sharp": sharp, "energy": energy}, sharp)
    assert out["metric"] == "euclidean" and "0.78" in out["metric_reason"]
    assert out["mu_star_inertia"] == 0.4
    energy = Design("energy", "inertia metric", None, reason="lambda_min(M_bar) not positive")
    sharp = Design("sharp", "sharp", None, reason="kappa3")
    out = metric_choice({"sharp": sharp, "energy": energy}, sharp)
    assert out["metric"] is None and "lambda_min(M_bar) not positive" in out["metric_reason"]
    energy = Design("energy", "inertia metric", 1e-3)
    out = metric_choice({"sharp": sharp, "energy": energy}, energy)
    assert out["metric"] == "inertia" and "not certified" in out["metric_reason"]
    assert metric_choice({"sharp": sharp}, sharp) is None


def test_the_inertia_metric_certifies_a_box_the_euclidean_metric_cannot():
    """a3 in [2.5, 5.75]: Gamma M^-1 M_bar is indefinite somewhere (kappa3 < 0, no Euclidean
    certificate), while gamma / s_plus > 0. The inertia metric certifies a mu*, and the
    simulation at mu* (box vertices, boundary starts) stays below its certified bound."""
    from dob_design.certificate import certify
    from dob_design.problem_file import problem_from_dict
    import tomllib

    doc = tomllib.loads(example_toml("paper-2dof"))
    doc["name"] = "wide a3"
    doc["model"]["parameters"]["a3"] = {"min": 2.5, "nominal": 5.0, "max": 5.75}
    problem = problem_from_dict(doc)
    # the weight of Omega_E its search chooses, given (no search); one IPOPT start per search;
    # kappa1 and ||M^-1 M_bar|| (of the Euclidean theorems, which this box defeats) on their
    # starting grids only (4,096 cells: not certified there either, as with 20,000 boxes)
    s = SMALL.replace(weight=2.0**-5, kappa2_starts=1, K_starts=1, validation_runs=5,
                      random_plants=2, limit_steps=0, kappa1_boxes=4096, norm_boxes=4096)
    d = certify(problem, settings=s, validate_design=True).to_json()
    assert d["kappa3"]["sampled"] < 0
    assert d["status"] == "certified" and d["design"]["metric"] == "inertia"
    v = d["validation"]["against_certificates"]
    assert [x["theorem"] for x in v] == ["energy"] and all(x["holds"] for x in v)
    assert d["validation"]["max_steady_state_error"] <= v[0]["certified"]
    assert d["theorems"]["theorem2"]["mu_star"] is None   # no Euclidean certificate


def test_inverse_defect_bounds_the_exact_residual():
    """f >= ||B A - I||_2, the residual formed exactly in rationals and its largest singular
    value computed by mpmath at 40 digits, for float inverses and perturbed ones; f is within
    1e-12 (relative) of that exact 2-norm."""
    from fractions import Fraction

    import mpmath

    from dob_design.bounds.metric_kappa2 import _inverse_defect

    rng = np.random.default_rng(5)
    for n, noise in [(2, 0.0), (6, 0.0), (6, 1e-6), (7, 1e-3)]:
        L = np.tril(rng.normal(size=(n, n))) + 3 * np.eye(n)
        B = L.T.copy()
        A = np.linalg.inv(B) + noise * rng.normal(size=(n, n))
        R = [[sum(Fraction(B[i, k]) * Fraction(A[k, j]) for k in range(n)) - (i == j)
              for j in range(n)] for i in range(n)]
        with mpmath.workdps(40):
            s = max(mpmath.svd_r(mpmath.matrix([[mpmath.mpf(x.numerator) / x.denominator
                                                 for x in row] for row in R]),
                                 compute_uv=False))
        f = _inverse_defect(B, A)
        assert f >= float(s) and f <= float(s) * (1 + 1e-12) + 1e-300


def _frame_setup(paper_energy):
    from dob_design.bounds import Bound
    from dob_design.bounds.metric_kappa2 import frame_problem

    problem, ev, _, c = paper_energy
    w = c.w
    fr = ev.energy_frame(w)
    bE = Bound("b_E", "max", ev.energy_b(w, sampled=True), ev.energy_b(w), "", {})
    s_minus = ev.structural["s_minus"]
    (mq, cMM, scale), reason = frame_problem(ev.qss, fr, bE, w, s_minus=s_minus)
    assert reason is None
    return problem, ev, w, fr, s_minus, mq, cMM, scale


def _omega_E_point(rng, problem, ev, w):
    """A seeded point (t, e, eta~ on the boundary of Omega_E, theta in the box, M_bar(q))."""
    model, n = problem.model, problem.model.n
    l_w, P = ev.energy_level(w), ev.lyapunov.P_e
    t = rng.uniform(0, ev.period)
    th = rng.uniform(model.theta_box[:, 0], model.theta_box[:, 1])
    e = rng.normal(size=2 * n)
    e *= math.sqrt(rng.uniform(0, 1) * l_w / (e @ P @ e))
    Mb = np.array(model.M(problem.reference(t)[0] - e[:n], model.theta_nominal))
    eta = rng.normal(size=n)
    eta *= math.sqrt(2 * (l_w - e @ P @ e) / w / (eta @ Mb @ eta))
    return t, e, eta, th, Mb


def test_metric_majorant_bounds_the_H_term(paper_energy):
    """The majorant of kappa2_E (bounds/metric_kappa2.py, K = ||B D A|| / s_minus) against
    numpy at seeded points of Omega_E: D of the majorant equals B D A with D = d eta*/d e2 by
    central differences of the Euclidean eta*; the generalized eigenvalues of (M, M_bar) lie
    in [s_minus, s_plus] (so ||M_bar^1/2 M^-1 M_bar^1/2|| <= 1 / s_minus); H of the Euclidean
    quasi-steady state is D (-M^-1 M_bar); and ||H eta~||_{M_bar} <= sqrt(g_max / g_min) /
    (1 - f) ||B D A|| ||eta~||_{M_bar} / s_minus, the inequality the majorant rests on."""
    problem, ev, w, fr, s_minus, mq, cMM, scale = _frame_setup(paper_energy)
    model, n = problem.model, problem.model.n
    A, B, gmin, gmax, f = fr["A"], fr["B"], fr["g_min"].certified, fr["g_max"].certified, fr["f"]
    assert cMM.certified >= 1 / s_minus
    Df = ca.Function("D", [mq.t, mq.e, mq.theta], [mq.D])
    star = ev.qss.function("eta_star_closed")
    Hf = ev.qss.function("H")
    rng = np.random.default_rng(23)
    worst = 0.0
    for _ in range(40):
        t, e, eta, th, Mb = _omega_E_point(rng, problem, ev, w)
        h = 1e-6
        D = np.stack([(np.array(star(t, e + h * np.eye(2 * n)[n + j], eta, th)).ravel()
                       - np.array(star(t, e - h * np.eye(2 * n)[n + j], eta, th)).ravel())
                      / (2 * h) for j in range(n)], axis=1)
        BDA = np.array(Df(t, e, th))
        assert np.allclose(BDA, B @ D @ A, rtol=1e-5, atol=1e-5 * np.abs(BDA).max())
        M = np.array(model.M(problem.reference(t)[0] - e[:n], th))
        assert s_minus * (1 - 1e-12) <= eigh(M, Mb, eigvals_only=True).min()
        H = np.array(Hf(t, e, eta, th))
        assert np.allclose(H, -D @ np.linalg.solve(M, Mb), rtol=1e-5, atol=1e-6 * np.abs(H).max())
        x = H @ eta
        lhs = math.sqrt(x @ Mb @ x)
        rhs = (math.sqrt(gmax / gmin) / (1 - f) * np.linalg.norm(BDA, 2)
               * math.sqrt(eta @ Mb @ eta) / s_minus)
        assert lhs <= rhs
        worst = max(worst, lhs / rhs)
    assert worst > 0.05  # the inequality is not vacuous at these points


def test_metric_majorant_box_bound_above_dense_samples(paper_energy):
    """The box bound of the majorant times the frame's scale never lies below
    ||d/dt eta*||_{M_bar(q)} (the Euclidean quasi-steady state, numpy metric) at dense seeded
    points of small (t, e) boxes: eta~ on the boundary of Omega_E, theta at the box vertices
    and inside."""
    import types

    from dob_design.bounds.kappa2_problem import Kappa2Problem

    problem, ev, w, fr, s_minus, mq, cMM, scale = _frame_setup(paper_energy)
    model, n = problem.model, problem.model.n
    l_w, P = ev.energy_level(w), ev.lyapunov.P_e
    prob = Kappa2Problem(mq, types.SimpleNamespace(P_e=P), l_w, ev.period, cMM.certified)
    f_e = ev.qss.function("eta_star_dot")
    rng = np.random.default_rng(29)
    width = prob.hi - prob.lo
    verts = model.box_vertices()
    tight = np.inf
    for k in range(12):
        t0, e0, _, _, _ = _omega_E_point(rng, problem, ev, w)
        c = np.concatenate([[t0], e0])
        half = 0.5 * (1e-3 if k % 2 else 1e-2) * width
        L, H = np.maximum(c - half, prob.lo), np.minimum(c + half, prob.hi)
        ub = scale * prob.upper(L[:, None], H[:, None])[0]
        assert np.isfinite(ub)
        pts = []          # (t, e, eta~, theta, M_bar) of every seeded point, evaluated at once
        for _ in range(60):
            y = rng.uniform(L, H)
            t, e = y[0], y[1:]
            if e @ P @ e > l_w:
                continue
            Mb = np.array(model.M(problem.reference(t)[0] - e[:n], model.theta_nominal))
            for th in list(verts) + [rng.uniform(model.theta_box[:, 0], model.theta_box[:, 1])]:
                eta = rng.normal(size=n)
                eta *= math.sqrt(2 * (l_w - e @ P @ e) / w / (eta @ Mb @ eta))
                pts.append((t, e, eta, th, Mb))
        t, e, eta, th, Mb = (np.array(a) for a in zip(*pts))
        x = np.array(f_e.map(len(pts))(t, e.T, eta.T, th.T)).T         # (N, n)
        best = np.sqrt(np.einsum("ki,kij,kj->k", x, Mb, x)).max()
        assert best <= ub
        tight = min(tight, ub / best)
    assert tight < 10  # and the bound is not vacuous on small boxes
