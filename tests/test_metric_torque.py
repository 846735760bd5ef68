"""The torque form of kappa2_E (dob_design/bounds/metric_torque.py): its identities and its
inequality against numpy at seeded points, its certificate against dense sampling, and the
problems a cluster's task rebuilds."""

import math

import numpy as np
import pytest

import dob_design as dd
from dob_design.bounds.kappa2_parts import part_problem
from dob_design.bounds.kappa2_problem import Kappa2Problem
from dob_design.bounds.metric_torque import TORQUE_PROBLEMS, torque_problems
from dob_design.engine import problem_to_bytes
from dob_design.evidence import Evidence
from dob_design.problem_file import example_toml, load_problem
from dob_design.quasi_steady_state import derive
from dob_design.settings import Settings

W = 1 / 64
#: the small preset with one IPOPT start per search and kappa2_E's budget cut to the starting
#: grid of the paper's arm (10,240 cells: the bounds of the starting cells only, as for every
#: K_E of the preset), loose but certified: what the checks below compare
SMALL = Settings.small(kappa2_E_form="torque", kappa2_starts=1, K_starts=1, kappa2_boxes=10_240)


@pytest.fixture(scope="module")
def paper():
    problem = dd.paper_problem(eps=0.1)
    ev = Evidence(problem, SMALL)
    fr = ev.energy_frame(W)
    s_minus = ev.structural["s_minus"]
    weight = W * fr["g_min"].certified
    (drift, size), why = torque_problems(ev.qss, fr["A"], weight, s_minus)
    assert why is None
    return problem, ev, fr, s_minus, drift, size


def _point(rng, problem, ev, l_w):
    """A seeded point of Omega_E: (t, e, eta~, theta, M_bar)."""
    model, n, P = problem.model, problem.model.n, ev.lyapunov.P_e
    t = rng.uniform(0, ev.period)
    e = rng.normal(size=2 * n)
    e *= math.sqrt(rng.uniform(0, 1) * l_w / (e @ P @ e))
    Mb = np.array(model.M(problem.reference(t)[0] - e[:n], model.theta_nominal))
    eta = rng.normal(size=n)
    eta *= math.sqrt(2 * (l_w - e @ P @ e) / W / (eta @ Mb @ eta))
    box = model.theta_box
    th = np.where(rng.random(box.shape[0]) < 0.5, box[:, 0], box[:, 1])
    return t, e, eta, th, Mb


@pytest.mark.parametrize("name", ["paper-2dof", "planar-3link"])
def test_the_torque_is_M_bar_times_the_closed_form(name, tmp_path):
    path = tmp_path / "p.toml"
    path.write_text(example_toml(name))
    problem = load_problem(path)
    qss, model, n = derive(problem), problem.model, problem.model.n
    import casadi as ca

    Zf = ca.Function("Z", [qss.t, qss.e, qss.theta], [qss.torque])
    star = qss.function("eta_star_closed")
    rng = np.random.default_rng(3)
    for _ in range(20):
        t, e = rng.uniform(0, 10), 0.1 * rng.normal(size=2 * n)
        th = rng.uniform(model.theta_box[:, 0], model.theta_box[:, 1])
        Mb = np.array(model.M(problem.reference(t)[0] - e[:n], model.theta_nominal))
        z = np.array(Zf(t, e, th)).ravel()
        x = Mb @ np.array(star(t, e, np.zeros(n), th)).ravel()
        assert np.allclose(z, x, rtol=1e-12, atol=1e-12 * np.abs(z).max())


def test_the_torque_form_inequality_holds_at_seeded_points(paper):
    """At seeded points of Omega_E, against numpy and central differences: M_bar d/dt eta* =
    Z' - M_bar' eta* (M_bar' by differences of M_bar(q(t)) along the loop's dq), D_Z by
    differences of Z in e2, the pointwise beta below the certified one, and ||d/dt
    eta*||_{M_bar} below (||A' g_Z|| + ||A' D_Z A|| c / (s_minus g_min^1/2) + beta ||A' Z||) /
    g_min^1/2, the inequality of the torque form (not vacuous: the worst ratio is recorded)."""
    import casadi as ca

    problem, ev, fr, s_minus, drift, size = paper
    model, n = problem.model, problem.model.n
    A, gmin = fr["A"], fr["g_min"].certified
    beta = ev.energy_beta(W).certified
    qss, l_w = ev.qss, ev.energy_level(W)
    Zf = ca.Function("Z", [qss.t, qss.e, qss.theta], [qss.torque])
    gf = drift.function("g")
    Df = ca.Function("D", [drift.t, drift.e, drift.theta], [drift.D])
    f_e = qss.function("eta_star_dot")
    e_dot = qss.function("e_dot")
    rng = np.random.default_rng(41)
    worst, h = 0.0, 1e-6
    for _ in range(40):
        t, e, eta, th, Mb = _point(rng, problem, ev, l_w)
        z = np.array(Zf(t, e, th)).ravel()
        ed = np.array(e_dot(t, e, eta, th)).ravel()
        # along the loop: d/dt Z and d/dt M_bar by central differences in time
        zd = (np.array(Zf(t + h, e + h * ed, th)).ravel()
              - np.array(Zf(t - h, e - h * ed, th)).ravel()) / (2 * h)

        def Mbar(s, x):
            return np.array(model.M(problem.reference(s)[0] - x[:n], model.theta_nominal))
        Mbd = (Mbar(t + h, e + h * ed) - Mbar(t - h, e - h * ed)) / (2 * h)
        star = np.linalg.solve(Mb, z)
        x = np.array(f_e(t, e, eta, th)).ravel()
        assert np.allclose(Mb @ x, zd - Mbd @ star, rtol=1e-5, atol=1e-6 * np.abs(zd).max())
        DZ = np.stack([(np.array(Zf(t, e + h * np.eye(2 * n)[n + j], th)).ravel()
                        - np.array(Zf(t, e - h * np.eye(2 * n)[n + j], th)).ravel()) / (2 * h)
                       for j in range(n)], axis=1)
        assert np.allclose(np.array(Df(t, e, th)), A.T @ DZ @ A, rtol=1e-5, atol=1e-7)
        Li = np.linalg.inv(np.linalg.cholesky(Mb))
        beta_pt = np.linalg.norm(Li @ Mbd @ Li.T, 2)
        assert beta_pt <= beta
        c = math.sqrt(eta @ Mb @ eta)
        lhs = math.sqrt(x @ Mb @ x)
        g = np.array(gf(t, e, np.zeros(n), th)).ravel()
        rhs = (np.linalg.norm(g) + np.linalg.norm(A.T @ DZ @ A, 2) * c
               / (s_minus * math.sqrt(gmin)) + beta * np.linalg.norm(A.T @ z)) / math.sqrt(gmin)
        assert lhs <= rhs
        worst = max(worst, lhs / rhs)
    assert worst > 0.1


def test_the_torque_form_certifies_kappa2_E_above_dense_samples(paper):
    """kappa2_E and a K_E of the torque form: certified, above the largest ||d/dt eta*||_{M_bar}
    at 20,000 seeded points of the set, and the form ``both`` keeps the smaller of the two."""
    from dob_design.bounds.metric_kappa2 import metric_kappa2_sampled

    problem, ev, fr, *_ = paper
    k = ev.kappa2_E(W)
    assert k.details["form"] == "torque" and k.certified is not None
    dense, _ = metric_kappa2_sampled(ev.qss, ev.lyapunov.P_e, ev.energy_level(W), ev.period,
                                     W, np.random.default_rng(5), 20_000)
    assert dense <= k.certified < 20 * dense
    (K,) = ev.K_E_all([0.01], W)
    dense_K, _ = metric_kappa2_sampled(ev.qss, ev.lyapunov.P_e, ev.K_E_level(0.01, W),
                                       ev.period, 1.0, np.random.default_rng(6), 20_000)
    assert dense_K <= K
    both = Evidence(problem, SMALL.replace(kappa2_E_form="both"))
    kb = both.kappa2_E(W)
    forms = kb.details["forms"]
    assert forms["torque"] == k.certified and forms["frame"] is not None
    assert kb.certified == min(forms.values())
    frame = Evidence(problem, SMALL.replace(kappa2_E_form="frame")).kappa2_E(W)
    assert frame.certified == forms["frame"] and "form" not in frame.details


def test_a_clusters_task_rebuilds_the_same_torque_problems(paper):
    """part_problem (a cluster's task: the problem's bytes and the frame (A, B, s_minus,
    part, D_cap)) gives the box bounds of the problems built in this process, box for box,
    the drift's cap of ||D|| included."""
    problem, ev, fr, s_minus, _, _ = paper
    import types

    l_w, P = ev.energy_level(W), ev.lyapunov.P_e
    cap = ev.torque_rate_cap(fr["A"], l_w).certified
    (drift, size), _ = torque_problems(ev.qss, fr["A"], W * fr["g_min"].certified, s_minus,
                                       d_cap=cap)
    rng = np.random.default_rng(8)
    for part, q in zip(TORQUE_PROBLEMS, (drift, size)):
        local = Kappa2Problem(q, types.SimpleNamespace(P_e=P), l_w, ev.period, 1 / s_minus)
        task = dict(problem=problem_to_bytes(problem), P=P, l=l_w, fast_weight=local.weight,
                    period=float(ev.period), c_MM=1 / s_minus, use_c=True, local_h=False,
                    local_h_ratio=None, split_curvature=None, grid=[1, 1, 1, 1, 1],
                    domain=(local.lo, local.hi),
                    frame=(fr["A"], fr["B"], s_minus, part, cap))
        rebuilt = part_problem(task)
        assert rebuilt.K_cap == local.K_cap and (part == "size") == (local.K_cap == np.inf)
        c = rng.uniform(local.lo, local.hi, (20, local.lo.size)).T
        half = 0.01 * (local.hi - local.lo)[:, None]
        L, H = np.maximum(c - half, local.lo[:, None]), np.minimum(c + half, local.hi[:, None])
        assert np.array_equal(rebuilt.upper(L, H), local.upper(L, H))
