"""The Cholesky form of kappa2_E (dob_design/bounds/metric_cholesky.py): its factor and its
inequality against numpy at seeded points, its certificate against dense sampling and beside
the frame form, the problem a cluster's task rebuilds, and the K_E grid extended up to the
invariant mu."""

import math
import types

import casadi as ca
import numpy as np
import pytest

import dob_design as dd
from dob_design.bounds.kappa2_parts import part_problem
from dob_design.bounds.kappa2_problem import Kappa2Problem
from dob_design.bounds.metric_cholesky import CHOLESKY_BOXES, cholesky_factor, cholesky_qss
from dob_design.bounds.metric_kappa2 import metric_kappa2_sampled
from dob_design.energy_evidence import K_E_key
from dob_design.engine import problem_to_bytes
from dob_design.evidence import Evidence
from dob_design.problem_file import example_toml, load_problem
from dob_design.settings import Settings
from dob_design.theorems.sharp import rho_grid

W = 1 / 64
#: the small preset with one IPOPT start per search and kappa2_E's budget at the least for which
#: ``kappa2_E_form = auto`` takes the Cholesky form (CHOLESKY_BOXES; K_E(rho) keeps the
#: preset's 1,000 boxes: the frame form)
SMALL = Settings.small(kappa2_starts=1, K_starts=1, kappa2_boxes=CHOLESKY_BOXES)


@pytest.fixture(scope="module")
def paper():
    """The paper's example with K_E_extend (read by energy_grid and energy_constants only:
    kappa2_E and every K_E are those of the default)."""
    problem = dd.paper_problem(eps=0.1)
    ev = Evidence(problem, SMALL.replace(K_E_extend=True))
    return problem, ev, ev.structural["s_minus"]


def test_the_factor_is_numpys_cholesky_factor(tmp_path):
    """cholesky_factor of a symbolic SPD matrix at seeded points: L L' = S and L equal to
    numpy's lower factor (to rounding), for 2 and 3 joints' inertia."""
    rng = np.random.default_rng(3)
    for name in ("paper-2dof", "planar-3link"):
        path = tmp_path / f"{name}.toml"
        path.write_text(example_toml(name))
        model = load_problem(path).model
        q = ca.SX.sym("q", model.n)
        f = ca.Function("L", [q], [cholesky_factor(model.M(q, ca.DM(model.theta_nominal)))])
        for _ in range(20):
            qv = rng.uniform(-np.pi, np.pi, model.n)
            M = np.array(model.M(qv, model.theta_nominal))
            L = np.array(f(qv))
            assert np.allclose(L, np.linalg.cholesky(M), rtol=1e-12, atol=1e-12)
            assert np.allclose(L @ L.T, M, rtol=1e-12, atol=1e-12)


def test_the_majorant_bounds_the_metric_norm_at_seeded_points(paper):
    """At seeded points of Omega_E (numpy): with y = L' eta~, ||eta~||_{M_bar} = ||y||, and
    ||d/dt eta*||_{M_bar} <= ||L' g|| + ||L' D L^-T|| ||y|| / s_minus, the box bound's
    objective; tight to within a factor the checks measure."""
    problem, ev, s_minus = paper
    model, n, P = problem.model, problem.model.n, ev.lyapunov.P_e
    l_w = ev.energy_level(W)
    cq = cholesky_qss(ev.qss, W, s_minus)
    f = ev.qss.function("eta_star_dot")
    g_new, H_new = cq.function("g"), cq.function("H")
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(300):
        t = rng.uniform(0, ev.period)
        e = rng.normal(size=2 * n)
        e *= math.sqrt(rng.uniform(0, 1) * l_w / (e @ P @ e))
        y = rng.normal(size=n)
        y *= math.sqrt(2 * (l_w - e @ P @ e) / W) / np.linalg.norm(y)
        box = model.theta_box
        th = np.where(rng.random(box.shape[0]) < 0.5, box[:, 0], box[:, 1])
        Mb = np.array(model.M(problem.reference(t)[0] - e[:n], model.theta_nominal))
        L = np.linalg.cholesky(Mb)
        eta = np.linalg.solve(L.T, y)
        assert math.sqrt(eta @ Mb @ eta) == pytest.approx(np.linalg.norm(y), rel=1e-12)
        fv = np.array(f(t, e, eta, th)).ravel()
        lhs = math.sqrt(fv @ Mb @ fv)
        D = -s_minus * np.array(H_new(t, e, y, th))  # H = -D / s_minus
        rhs = (np.linalg.norm(np.array(g_new(t, e, y, th)).ravel())
               + np.linalg.norm(D, 2) * np.linalg.norm(y) / s_minus)
        assert lhs <= rhs * (1 + 1e-12)
        worst = max(worst, lhs / rhs)
    assert worst > 0.3


def test_the_cholesky_form_certifies_kappa2_E_above_dense_samples_and_below_the_frame(paper):
    """kappa2_E by the Cholesky form (auto on two joints at this budget): certified, above
    the largest ||d/dt eta*||_{M_bar} at 20,000 seeded points of Omega_E, and below the frame
    form's at the same budget (measured: 232.8 against 317.7 at 100,000 boxes, 73.9 against
    107.8 at 1,000,000); a K_E(rho) with that budget too, above dense sampling of its set;
    below CHOLESKY_BOXES auto takes the frame form."""
    problem, ev, _ = paper
    k = ev.kappa2_E(W)
    assert k.details["form"] == "cholesky" and k.certified is not None
    dense, _ = metric_kappa2_sampled(ev.qss, ev.lyapunov.P_e, ev.energy_level(W), ev.period,
                                     W, np.random.default_rng(5), 20_000)
    assert dense <= k.certified
    frame = Evidence(problem, SMALL.replace(kappa2_E_form="frame")).kappa2_E(W)
    assert frame.certified is not None and k.certified < 0.85 * frame.certified
    assert "form" not in frame.details
    big_K = Evidence(problem, SMALL.replace(K_boxes=CHOLESKY_BOXES))
    (K,) = big_K.K_E_all([0.01], W)
    assert big_K.bounds[K_E_key(0.01, W)].details["form"] == "cholesky"
    dense_K, _ = metric_kappa2_sampled(ev.qss, ev.lyapunov.P_e, ev.K_E_level(0.01, W),
                                       ev.period, 1.0, np.random.default_rng(6), 20_000)
    assert dense_K <= K
    (K_small,) = ev.K_E_all([0.01], W)
    assert "form" not in ev.bounds[K_E_key(0.01, W)].details  # the frame form
    assert dense_K <= K_small


def test_a_clusters_task_rebuilds_the_same_cholesky_problem(paper):
    """part_problem (a cluster's task: the problem's bytes and ("cholesky", s_minus)) gives the
    box bounds of the problem built in this process, box for box."""
    problem, ev, s_minus = paper
    l_w, P = ev.energy_level(W), ev.lyapunov.P_e
    local = Kappa2Problem(cholesky_qss(ev.qss, W, s_minus), types.SimpleNamespace(P_e=P), l_w,
                          ev.period, 1 / s_minus)
    task = dict(problem=problem_to_bytes(problem), P=P, l=l_w, fast_weight=local.weight,
                period=float(ev.period), c_MM=1 / s_minus, use_c=True, local_h=False,
                local_h_ratio=None, split_curvature=None, grid=[1, 1, 1, 1, 1],
                domain=(local.lo, local.hi), frame=("cholesky", s_minus))
    rebuilt = part_problem(task)
    rng = np.random.default_rng(8)
    c = rng.uniform(local.lo, local.hi, (20, local.lo.size)).T
    half = 0.01 * (local.hi - local.lo)[:, None]
    L, H = np.maximum(c - half, local.lo[:, None]), np.minimum(c + half, local.hi[:, None])
    assert np.array_equal(rebuilt.upper(L, H), local.upper(L, H))


def test_the_K_E_grid_reaches_rho_1_of_the_invariant_mu(paper):
    """With K_E_extend (off by default) the K_E grid extends the sharp theorem's above 2
    rho_eps, by factors RHO_STEP_E, until
    one value lies above rho_1 = mu_inv kappa2_E / (kappa3_E - mu_inv beta / 2) (at most
    RHO_EXTRA more), and the theorem's K holds a certified value at every grid value."""
    from dob_design.theorems.energy import RHO_STEP_E
    from dob_design.theorems.sharp import RHO_EXTRA

    problem, ev, _ = paper
    plain = Evidence(problem, SMALL)
    assert plain.energy_grid(W) == rho_grid(plain.problem.eps, plain.gains.gamma1,
                                            plain.energy_b(W))  # off by default
    c = ev.energy_constants(W)
    grid = ev.energy_grid(W)
    base = rho_grid(ev.problem.eps, ev.gains.gamma1, c.b)
    mu = c.mu_inv
    rho_1 = mu * c.kappa2 / c.rate(mu)
    assert set(base) <= set(grid)
    extra = sorted(set(grid) - set(base))
    if rho_1 >= max(base):
        assert extra and (extra[-1] > rho_1 or len(extra) == RHO_EXTRA)
        steps = np.array(extra[1:]) / np.array(extra[:-1])
        assert np.allclose(steps, RHO_STEP_E, rtol=1e-12)
    else:
        assert not extra
    assert [r for r, _ in c.K] == list(grid)


def test_under_auto_the_frame_form_takes_a_bound_the_cholesky_form_leaves_uncertified(
        monkeypatch):
    """A Cholesky search that certifies nothing (here made so: its Bound without a certified
    value) gives way to the frame form under ``auto``, which keeps the reason beside its own
    bound; with ``kappa2_E_form = cholesky`` the bound stays uncertified, with that reason."""
    import dob_design.bounds.metric_cholesky as mc
    from dob_design.bounds import Bound

    monkeypatch.setattr(mc, "CHOLESKY_BOXES", 1000)  # auto takes the form at this budget
    real = Evidence.kappa2_many

    def failing(self, step, items, engine, method=""):
        out = real(self, step, items, engine, method)
        return [Bound(b.name, b.kind, b.sampled, None, b.method, b.worst_case,
                      reason="a pivot is not enclosed positive", details=b.details)
                if isinstance((sp.get("frame") or (None,))[0], str) else b
                for (_, sp), b in zip(items, out)]

    monkeypatch.setattr(Evidence, "kappa2_many", failing)
    small = Settings.small(kappa2_starts=1, K_starts=1, kappa2_boxes=10_240)
    problem = dd.paper_problem(eps=0.1)
    k = Evidence(problem, small).kappa2_E(W)
    assert k.certified is not None and "form" not in k.details  # the frame form's bound
    assert k.details["forms"] == {"cholesky": None, "frame": k.certified}
    assert k.details["cholesky_reason"] == "a pivot is not enclosed positive"
    only = Evidence(problem, small.replace(kappa2_E_form="cholesky")).kappa2_E(W)
    assert only.certified is None and only.reason == "a pivot is not enclosed positive"
