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
    np.testing.assert_array_equal(im.torque_limits, [100.0, 50.0])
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
