"""The [implementation] section and the design window of the discretised observer."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from dob_design.cli import main
from dob_design.implementation import Implementation
from dob_design.implementation.window import design_window, discrete_linearisation
from dob_design.problem import paper_problem
from dob_design.problem_file import example_toml, problem_from_dict

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib


def paper_doc() -> dict:
    return tomllib.loads(example_toml("paper-2dof"))


def one_line(capsys, args) -> str:
    code = main([str(a) for a in args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    m = re.match(r"dob-design: error: (\S+): .+", err[0])
    assert m, err[0]
    return m.group(1)


# ------------------------------------------------------------------------------ the section
def test_default_file_states_rate_encoders_and_limits():
    p = problem_from_dict(paper_doc())
    im = p.implementation
    assert im.rate == 1000.0 and im.assumptions() == []
    # 20-bit encoder: q within one count, the backward difference within one count per sample
    np.testing.assert_allclose(im.q_error, 2 * math.pi / 2**20, rtol=0)
    np.testing.assert_allclose(im.dq_error, 2 * math.pi / 2**20 * 1000.0, rtol=1e-15)
    np.testing.assert_array_equal(im.torque_limits, [150.0, 60.0])
    # paper_problem() states the same as the file
    ref = paper_problem().implementation
    for key in ("rate", "q_error", "dq_error", "torque_limits"):
        np.testing.assert_array_equal(getattr(ref, key), getattr(im, key))
    ur5 = tomllib.loads(example_toml("ur5"))["implementation"]
    assert ur5["rate"] == 500.0 and len(ur5["torque_limits"]) == 6


def test_absent_section_says_what_is_assumed():
    doc = paper_doc()
    del doc["implementation"]
    im = problem_from_dict(doc).implementation
    assert not im.stated
    assert [a.split(" ")[0] for a in im.assumptions()] == ["continuous", "exact", "no"]


def test_direct_bounds_and_scalars():
    doc = paper_doc()
    doc["implementation"] = {"rate": 250, "q_error": 1e-5, "dq_error": [1e-2, 2e-2],
                             "torque_limits": 30}
    im = problem_from_dict(doc).implementation
    np.testing.assert_array_equal(im.q_error, [1e-5, 1e-5])
    np.testing.assert_array_equal(im.dq_error, [1e-2, 2e-2])
    np.testing.assert_array_equal(im.torque_limits, [30.0, 30.0])
    assert im.period == 1 / 250
    # validating again gives the same (the derived encoder bounds pass)
    p = problem_from_dict(paper_doc())
    assert p.with_(eps=0.2).implementation.dq_error.tolist() == p.implementation.dq_error.tolist()


@pytest.mark.parametrize("section, field", [
    ({"rate": -1.0}, "implementation.rate"),
    ({"rate": "fast"}, "implementation.rate"),
    ({"torque_limits": [1.0, 2.0, 3.0]}, "implementation.torque_limits"),
    ({"torque_limits": [1.0, 0.0]}, "implementation.torque_limits[1]"),
    ({"encoder_counts": 1000.5}, "implementation.encoder_counts"),
    ({"encoder_counts": 4096, "q_error": 1e-3}, "implementation.q_error"),
    ({"differentiation": "backward"}, "implementation.differentiation"),
    ({"encoder_counts": 4096, "differentiation": "central"}, "implementation.differentiation"),
    ({"encoder_counts": 4096, "differentiation": "backward"}, "implementation.differentiation"),
    ({"rates": 1000}, "implementation.rates"),
])
def test_bad_sections_are_one_line_naming_the_key(tmp_path, capsys, section, field):
    from tests.test_problem_file import dumps

    doc = paper_doc()
    doc["implementation"] = section
    path = tmp_path / "p.toml"
    path.write_text(dumps(doc))
    assert one_line(capsys, ["check", path]) == field


def test_implementation_field_of_the_api_is_validated():
    from dob_design.errors import InputError

    with pytest.raises(InputError, match="implementation.torque_limits"):
        paper_problem().with_(implementation=Implementation(torque_limits=[1.0]))


# ------------------------------------------------------------------------------ the window
def _data(b=2.0, k3=80.0, mu_star=0.8, gamma=170.0, n=2):
    g = gamma * np.eye(n) if np.ndim(gamma) == 0 else np.diag(gamma)
    return {"gamma": g.tolist(), "mu_star": mu_star, "norm_Minv_Mbar": {"certified": b},
            "kappa3": {"certified": k3}, "theorems": {}}


def test_window_rule_scalar_gamma():
    w = design_window(_data(), 1000.0)
    # mu_min = T gamma b, mu_stab = T gamma b / 2, both rounded up by at most a few ulps
    assert w["mu_min"] == pytest.approx(1e-3 * 170 * 2.0, rel=1e-14) and w["mu_min"] >= 0.34
    assert w["mu_stab"] == pytest.approx(0.17, rel=1e-14)
    assert w["window"] == [w["mu_min"], 0.8] and w["empty"] is False
    assert w["recommended_mu"] == pytest.approx(math.sqrt(0.34 * 0.8), rel=1e-12)
    assert w["mu_min"] <= w["recommended_mu"] <= 0.8
    empty = design_window(_data(), 100.0)   # 10 ms: mu_min = 3.4 > mu*
    assert empty["empty"] and empty["window"] is None and "exceeds mu*" in empty["reason"]
    cont = design_window(_data(), None)
    assert cont["mu_min"] is None and cont["recommended_mu"] == 0.8 and "continuous" in \
        cont["reason"]


def test_window_rule_general_gamma_is_the_euclidean_contraction():
    w = design_window(_data(gamma=[170.0, 120.0], k3=50.0), 1000.0)
    a = 170.0 * 2.0
    assert w["mu_min"] == pytest.approx(1e-3 * a * a / 50.0, rel=1e-11)
    # at mu_min: 1 - 2 h k3 + h^2 a^2 = 1 - h k3 < 1 (contraction) for h = T/mu_min
    h = 1e-3 / w["mu_min"]
    assert 1 - 2 * h * 50 + (h * a) ** 2 == pytest.approx(1 - h * 50, rel=1e-12)


def _fast_eigenvalues(problem, mu, q, theta):
    ev = np.linalg.eigvals(discrete_linearisation(problem, mu, 1000.0, q, theta))
    # the slow modes lie within 2e-3 of 1 (exp(A_e T)); the fast ones are the rest
    return ev[np.abs(ev - 1) > 5e-3]


@pytest.mark.parametrize("q, vertex", [([0.3, 1.0], 0), ([-2.0, 0.1], 63), ([1.0, 2.8], 21)])
def test_stability_rule_against_eigenvalues_of_the_sampled_data_map(q, vertex):
    """The frozen rule's poles 1 - T gamma lambda(R) / mu against the eigenvalues of the
    Jacobian of the exact sampled-data map (cvodes over one sample) at an equilibrium."""
    p = paper_problem()
    m = p.model
    theta = m.box_vertices()[vertex]
    q = np.array(q)
    R = np.linalg.solve(np.array(m.M(q, theta)), np.array(m.M(q, m.theta_nominal)))
    lam = np.sort(np.linalg.eigvals(R).real)
    b = np.linalg.norm(R, 2)                # the rule's b (>= lambda_max) at this point
    w = design_window(_data(b=b, mu_star=10.0), 1000.0)
    # predicted fast poles at mu_min: 1 - T gamma lambda / mu_min in [0, 1)
    ev = _fast_eigenvalues(p, w["mu_min"], q, theta)
    assert ev.size == 2 and np.all(np.abs(ev.imag) < 1e-9)
    pred = 1 - 1e-3 * 170 * lam / w["mu_min"]
    np.testing.assert_allclose(np.sort(ev.real), np.sort(pred), atol=5e-3)
    assert np.all(ev.real >= -5e-3) and np.all(ev.real < 1)
    # stability boundary: spectral radius 1 at mu = T gamma lambda_max / 2 (to 1 %), which the
    # rule's mu_stab (with b >= lambda_max) never undercuts
    crit = 1e-3 * 170 * lam[-1] / 2
    for f, stable in ((1.01, True), (0.99, False)):
        rad = np.abs(np.linalg.eigvals(discrete_linearisation(p, f * crit, 1000.0, q,
                                                               theta))).max()
        assert (rad < 1) == stable, (f, rad)
    assert w["mu_stab"] >= crit * (1 - 1e-12)


# ------------------------------------------------------------------------------ torque peak
@pytest.fixture(scope="module")
def peak_setup():
    from dob_design.implementation.torque import torque_peak
    from dob_design.lyapunov import error_lyapunov

    p = paper_problem()
    ly = error_lyapunov(p.Kp, p.Kd)
    w, l_w = 0.125, 0.4842
    res = torque_peak(p, ly.P_e, l_w, w, 40.0, limits=[150.0, 60.0], samples=5000,
                      max_boxes=30_000, rtol=0.05)
    return p, ly.P_e, w, l_w, res


def _independent_torque_samples(p, P, w, l_w, count, seed):
    """|tau_i| at seeded states of Omega_w from the controller law itself (the closed loop's
    outputs), the observer at eta = eta* + eta~ with ||eta~|| on the boundary, in the direction
    that increases |tau_i| (tau is affine in xi with coefficient M_bar)."""
    from dob_design.implementation.analysis import eta_star_at

    m, n = p.model, p.model.n
    mu = 0.5
    loop = p.closed_loop(p.controller("dob", mu=mu))
    rng = np.random.default_rng(seed)
    Lc = np.linalg.cholesky(np.linalg.inv(P))
    verts = m.box_vertices()
    best = np.zeros(n)
    for _ in range(count):
        t = rng.uniform(0, 40.0)
        u = rng.normal(size=2 * n)
        e = Lc @ (u / np.linalg.norm(u)) * math.sqrt(rng.random() ** 2 * l_w)
        theta = verts[rng.integers(len(verts))]
        rho = math.sqrt(max(0.0, 2 * (l_w - e @ P @ e) / w))
        qr, dqr = p.reference(t)[:2]
        q, dq = qr - e[:n], dqr - e[n:]
        eta = eta_star_at(p, t, e, theta)
        x = np.concatenate([q, dq, p.gamma @ dq / mu + eta])
        tau0 = np.array(loop.outputs(t, x, theta)[2]).ravel()
        Mb = np.array(m.M(q, m.theta_nominal))
        best = np.maximum(best, np.abs(tau0) + np.linalg.norm(Mb, axis=1) * rho)
    return best


def test_torque_peak_encloses_dense_sampling_and_is_tight(peak_setup):
    p, P, w, l_w, res = peak_setup
    dense = _independent_torque_samples(p, P, w, l_w, 3000, seed=11)
    for i, row in enumerate(res["joints"]):
        assert row["certified"] is not None
        assert dense[i] <= row["certified"]            # sampled <= certified
        assert row["sampled"] <= row["certified"]
        # tight within 1.25 at this small budget (30,000 boxes; 5 % at the default budget)
        assert row["certified"] <= 1.25 * max(dense[i], row["sampled"]), (row, dense[i])
    # the module's own identity tau = M v + N - tau_d + M_bar eta~ agrees with the law
    assert res["joints"][0]["sampled"] >= 0.95 * dense[0]


def test_torque_peak_flags_a_limit_below_it(peak_setup):
    p, P, w, l_w, res = peak_setup
    assert res["deployable"] is True and all(r["within_limit"] for r in res["joints"])
    from dob_design.implementation.torque import torque_peak

    low = torque_peak(p, P, l_w, w, 40.0, limits=[50.0, 60.0], samples=2000, max_boxes=2000)
    assert low["deployable"] is False and low["joints"][0]["within_limit"] is False


# ------------------------------------------------------------------------------ sampled data
def test_sampled_loop_converges_to_the_continuous_loop():
    """At a high rate without noise and limits the sampled-data loop approaches the
    continuous-time simulation (cvodes on the ODE of the controller)."""
    from dob_design.implementation.sampled import SampledLoop
    from dob_design.simulation import simulate

    p = paper_problem(implementation=None)
    mu = 0.5
    cont = simulate(p.closed_loop(p.controller("dob", mu=mu)), t_final=2.0, dt=0.01,
                    plant="actual", q0=p.q0, dq0=p.dq0, rtol=1e-10, atol=1e-12)
    errs = []
    for rate in (1000.0, 4000.0):
        r = SampledLoop(p, mu, rate).run(p.model.theta_actual, p.q0, p.dq0, None, 2.0)
        stride = int(round(0.01 * rate))
        q = r["z"][:2, ::stride]
        errs.append(np.abs(q - cont.q[:, :q.shape[1]]).max())
    # first order in T: four times the rate, about a quarter of the difference
    assert errs[1] < 0.4 * errs[0] and errs[1] < 2e-4, errs


def test_sampled_runs_noise_saturation_and_instability_below_mu_stab():
    from dob_design.implementation import Implementation
    from dob_design.implementation.sampled import SampledLoop, sampled_runs

    p = paper_problem().with_(implementation=Implementation(
        rate=1000.0, q_error=1e-4, dq_error=0.05, torque_limits=[20.0, 8.0]))
    cases = [{"label": "actual", "theta": p.model.theta_actual, "q0": p.q0, "dq0": p.dq0}]
    res = sampled_runs(p, 0.5, cases, 2.0, seed=3, certified_bound=0.1)
    assert res["label"].startswith("simulated") and res["noise"].startswith("seeded")
    assert res["max_torque"][0] <= 20.0 and res["max_torque"][1] <= 8.0
    assert res["runs_detail"][0]["saturated_share"] > 0
    again = sampled_runs(p, 0.5, cases, 2.0, seed=3, certified_bound=0.1)
    assert again["max_steady_state_error"] == res["max_steady_state_error"]   # seeded
    # below the stability limit T gamma lambda_max / 2 the sampled loop diverges, above it not
    q = paper_problem(implementation=None)
    lam = 1.2   # lambda_max(M^-1 M_bar) of the actual plant stays below this along the run
    from dob_design.errors import SolverError

    try:
        bad = SampledLoop(q, 0.6 * 1e-3 * 170 * lam / 2, 1000.0).run(
            q.model.theta_actual, q.q0, q.dq0, None, 0.5)
        diverged = not np.all(np.isfinite(bad["tau"])) or np.abs(bad["tau"]).max() > 1e3
    except SolverError:            # cvodes gives up on the exploding state
        diverged = True
    good = SampledLoop(q, 2.0 * 1e-3 * 170 * lam, 1000.0).run(
        q.model.theta_actual, q.q0, q.dq0, None, 0.5)
    assert diverged and np.abs(good["tau"]).max() < 100


# ------------------------------------------------------------------------------ the section
def test_section_in_the_certificate_round_trips():
    import json
    from pathlib import Path

    from dob_design.certificate import Certificate
    from dob_design.implementation.analysis import implementation_section
    from dob_design.schema import certificate_problem

    data = json.loads((Path(__file__).parent / "data" / "example_certificate.json").read_text())
    p = paper_problem(eps=data["eps"])
    sec = implementation_section(p, data, torque_boxes=2000, torque_samples=2000, runs=1,
                                 t_final=1.0)
    data["implementation"] = json.loads(json.dumps(sec))
    assert certificate_problem(data) is None
    c = Certificate.from_json(json.dumps(data))
    assert c.implementation == data["implementation"]
    assert c.to_json() == data
    # this small fixture's mu* lies below mu_min at 1 kHz: the window is empty and said so
    w = sec["window"]
    assert w["empty"] and w["mu_min"] > data["mu_star"] and "exceeds mu*" in w["reason"]
    assert sec["deployable"] is False and sec["verdict"].startswith("Not deployable")
    assert sec["sampled_data"]["mu"] == data["mu_star"]
    bad = copy_with(data, ("implementation", "deployable"), "yes")
    assert certificate_problem(bad).startswith("implementation.deployable")


def copy_with(data, path, value):
    import copy as _copy

    out = _copy.deepcopy(data)
    out[path[0]][path[1]] = value
    return out


@pytest.mark.parametrize("args, field", [
    (["--torque-limits", "1,2,3"], "--torque-limits"),
    (["--rate", "-5"], "--rate"),
    (["--dq-error", "x"], "--dq-error"),
    (["--sampled-runs", "-1"], "--sampled-runs"),
])
def test_tune_implementation_options_are_checked_first(capsys, args, field):
    assert one_line(capsys, ["tune", *args]) == field


def test_tune_options_replace_the_stated_values():
    from dob_design.cli.common import implementation_options

    p = paper_problem()
    q = implementation_options(p, 500.0, None, None, "10")
    assert q.implementation.rate == 500.0
    np.testing.assert_array_equal(q.implementation.torque_limits, [10.0, 10.0])
    # the encoder's dq bound follows the new rate
    np.testing.assert_allclose(q.implementation.dq_error, 2 * math.pi / 2**20 * 500.0)
    r = implementation_options(p, None, "1e-5", "0.01,0.02", None)
    np.testing.assert_array_equal(r.implementation.dq_error, [0.01, 0.02])
    assert r.implementation.counts is None


def test_report_templates_show_the_implementation():
    """Both templates render the section: the window, the torque rows, the verdict and the
    build command (the typst source is checked as text; test_report compiles PDFs)."""
    import json
    from pathlib import Path

    from dob_design.implementation.analysis import implementation_section
    from dob_design.report import report_view
    from dob_design.report.render import template_environments

    data = json.loads((Path(__file__).parent / "data" / "example_certificate.json").read_text())
    p = paper_problem(eps=data["eps"])
    data["implementation"] = json.loads(json.dumps(implementation_section(
        p, data, torque_boxes=1000, torque_samples=1000, runs=0)))
    view = report_view(data)
    html_env, typ_env = template_environments()
    for env, name in ((html_env, "report.html.j2"), (typ_env, "report.typ.j2")):
        text = env.get_template(name).render(v=view, figs={})
        plain = text.replace("\\", "")        # typst escapes punctuation with a backslash
        assert "From the certificate to the robot" in plain
        assert "design window [mu_min, mu*]" in plain and "torque peak, joint 2" in plain
        assert "Not deployable" in plain and "dob-design export" in plain
    data["implementation"] = None
    assert report_view(data)["implementation"] is None


def test_torque_peak_in_the_inertia_metric_encloses_sampling():
    """Omega_E of the inertia-metric theorem: ||eta~||_M_bar <= rho, so the largest
    (M_bar eta~)_i is rho sqrt((M_bar)_ii), at eta~ = rho e_i / sqrt((M_bar)_ii)."""
    from dob_design.implementation.torque import TorquePeakProblem, torque_peak
    from dob_design.lyapunov import error_lyapunov

    p = paper_problem()
    P = error_lyapunov(p.Kp, p.Kd).P_e
    res = torque_peak(p, P, 0.3, 0.5, 40.0, samples=3000, max_boxes=20_000,
                      metric="inertia")
    prob = TorquePeakProblem(p, P, 0.3, 0.5, 40.0, metric="inertia")
    Y = prob.samples(np.random.default_rng(8), 3000)
    m, n = p.model, 2
    best = np.zeros(n)
    for y in Y.T:
        t, e, th = y[0], y[1:5], y[5:]
        qr, dqr, ddqr = p.reference(t)[:3]
        q, dq = qr - e[:n], dqr - e[n:]
        Mb = np.array(m.M(q, m.theta_nominal))
        rho = math.sqrt(max(0.0, 2 * (0.3 - e @ P @ e) / 0.5))
        v = ddqr + p.Kp @ e[:n] + p.Kd @ e[n:]
        g = (np.array(m.M(q, th)) @ v + np.array(m.N(q, dq, th)).ravel()
             - np.asarray(p.disturbance(t)[0]).ravel())
        for i in range(n):
            eta = rho * np.eye(n)[i] / math.sqrt(Mb[i, i]) * np.sign(g[i])
            assert eta @ Mb @ eta <= rho**2 * (1 + 1e-12)
            best[i] = max(best[i], abs(g[i] + (Mb @ eta)[i]))
    for i, row in enumerate(res["joints"]):
        assert best[i] <= row["certified"] <= 1.3 * max(best[i], row["sampled"])
    assert res["level_set"]["metric"] == "inertia"


def test_without_an_implementation_the_section_says_what_is_assumed():
    import json
    from pathlib import Path

    from dob_design.implementation.analysis import implementation_section

    data = json.loads((Path(__file__).parent / "data" / "example_certificate.json").read_text())
    p = paper_problem(eps=data["eps"], implementation=None)
    sec = implementation_section(p, data, torque_boxes=500, torque_samples=500, runs=3)
    assert sec["window"]["mu_min"] is None and sec["recommended_mu"] == data["mu_star"]
    assert sec["sampled_data"] is None and sec["sampled_data_reason"] == "no control rate stated"
    assert all(r["limit"] is None for r in sec["torque_peak"]["joints"])
    assert sec["deployable"] is None and sec["verdict"].startswith("Deployability not assessed")
    assert "the design assumes continuous time" in sec["verdict"]
    assert "exact measurements" in sec["verdict"] and "no torque saturation" in sec["verdict"]
