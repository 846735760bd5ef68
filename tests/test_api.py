"""The Python API a user meets: the README's example as a doctest, the status enum, every
constant by name, the JSON round trip checked against the versioned schema, short reprs."""

import doctest
import json
import re
from pathlib import Path

import numpy as np
import pytest

import dob_design as dd
from dob_design.errors import InputError
from dob_design.schema import certificate_problem

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = Path(__file__).with_name("data") / "example_certificate.json"


def readme_example() -> str:
    """The ```python block of the README's "Python API" section."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Python API", 1)[1]
    m = re.search(r"```python\n(.*?)```", section, re.S)
    assert m is not None, "the README has no Python API example"
    return m.group(1)


@pytest.fixture(scope="module")
def readme_run():
    """Run the README example as a doctest; its names (problem, settings, cert) afterwards."""
    source = readme_example()
    code_lines = [ln for ln in source.splitlines() if ln.startswith(">>> ")]
    assert len(code_lines) <= 5, "the README example must stay at five lines"
    globs = {}
    test = doctest.DocTestParser().get_doctest(source, globs, "README", "README.md", 0)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    result = runner.run(test, clear_globs=False)
    return result, test.globs


def test_readme_example_runs_as_written(readme_run):
    result, globs = readme_run
    assert result.attempted >= 5 and result.failed == 0
    assert isinstance(globs["cert"], dd.Certificate)


@pytest.fixture(scope="module")
def cert(readme_run):
    return readme_run[1]["cert"]


def test_status_is_an_enum_with_the_json_strings(cert):
    assert isinstance(cert.status, dd.Status) and cert.status is dd.Status.CERTIFIED
    assert {s.value for s in dd.Status} == {"certified", "not certified", "not realisable",
                                            "failed validation"}
    assert cert.status == "certified" and f"{cert.status}" == "certified"
    assert json.loads(json.dumps(cert.to_json()))["status"] == "certified"
    # set by its string value (as the validation does), it stays an enum; a typo is refused
    cert2 = dd.Certificate.from_json(cert.to_json())
    cert2.status = "failed validation"
    assert cert2.status is dd.Status.FAILED_VALIDATION
    with pytest.raises(InputError, match="status"):
        cert2.status = "certifed"


def test_every_constant_by_name_matches_the_json(cert):
    data = cert.to_json()
    consts = cert.constants
    assert list(consts) == ["kappa1", "norm_Minv_Mbar", "kappa2", "kappa3", "delta_eta"]
    where = {"delta_eta": data["level_set"]["delta_eta"]}
    for name, b in consts.items():
        raw = where.get(name, data.get(name))
        assert isinstance(b, dd.Bound) and b.certified == raw["certified"]
        assert b.certified is not None
        # a sound enclosure lies on the far side of what sampling attained
        assert (b.certified >= b.sampled) if b.kind == "max" else (b.certified <= b.sampled)
    assert cert.design.mu_star == data["mu_star"] == cert.mu_star > 0
    # Theorem 2's design rule, recomputed independently from the certified constants:
    # mu* = eps_bar / (1 + ...) never exceeds eps_bar itself, and eps_bar = min(eps_bar1, 2)
    assert data["eps_bar"] == pytest.approx(min(data["eps_bar1"], data["eps_bar2"]), rel=1e-12)
    lam, l, k2 = data["lambda"], data["level_set"]["l"], consts["kappa2"].certified
    assert data["eps_bar1"] == pytest.approx(lam * l / k2 ** 2, rel=1e-9)


def test_json_round_trip_follows_the_schema(cert):
    data = json.loads(json.dumps(cert.to_json()))
    assert certificate_problem(data) is None
    back = dd.Certificate.from_json(json.dumps(data))
    assert back.to_json() == data and certificate_problem(back.to_json()) is None
    assert back.status is cert.status and back.mu_star == cert.mu_star
    for name, b in cert.constants.items():
        b2 = back.constants[name]
        assert (b2.kind, b2.sampled, b2.certified, b2.gap) == (b.kind, b.sampled, b.certified,
                                                              b.gap)
    assert set(back.designs) == set(cert.designs)
    assert back.design.theorem == cert.design.theorem == "theorem2"


def test_the_committed_example_reads_back(tmp_path):
    data = json.loads(EXAMPLE.read_text())
    for source in (EXAMPLE, EXAMPLE.read_text(), data):
        c = dd.Certificate.from_json(source)
        assert c.to_json() == data
    assert c.status.value == data["status"] and c.mu_star == data["design"]["mu_star"]
    assert c.constants["norm_Minv_Mbar"].certified == data["norm_Minv_Mbar"]["certified"]


def test_from_json_refuses_what_is_not_a_certificate(tmp_path):
    data = json.loads(EXAMPLE.read_text())
    del data["kappa2"]["certified"]
    with pytest.raises(InputError, match=r"kappa2\.certified: missing"):
        dd.Certificate.from_json(data)
    with pytest.raises(InputError, match="not valid JSON"):
        dd.Certificate.from_json("{not json")
    with pytest.raises(InputError, match="is not a file"):
        dd.Certificate.from_json(tmp_path / "absent.json")


def test_reprs_are_short_and_html_tables(cert):
    problem = dd.paper_problem()
    for obj in (problem, cert.constants["kappa2"], cert):
        text = repr(obj)
        assert len(text) < 200 and "\n" not in text and "array" not in text
        html = obj._repr_html_()
        assert html.startswith("<table>") and html.endswith("</table>")
    assert repr(problem).startswith("Problem('paper-2dof'") and "170 I" in repr(problem)
    assert "certified" in repr(cert) and "theorem" in repr(cert).lower()
    not_certified = dd.Bound("kappa1", "max", 1.5, None, "m", {}, reason="budget <spent>")
    assert "NOT CERTIFIED (budget <spent>)" in repr(not_certified)
    assert "&lt;spent&gt;" in not_certified._repr_html_()  # escaped


def test_theorem_objects_and_problem_loading(tmp_path):
    assert {t.name for ts in dd.THEOREMS.values() for t in ts} == {"sharp", "direction", "energy",
                                                                   "theorem2", "theorem1"}
    assert all(isinstance(t, dd.Theorem) for ts in dd.THEOREMS.values() for t in ts)
    assert isinstance(dd.THEOREMS["simplified"][0], dd.Sharp)
    from dob_design.problem_file import example_toml

    path = tmp_path / "arm.toml"
    path.write_text(example_toml("paper-2dof"))
    p = dd.load_problem(path)
    ref = dd.paper_problem()
    assert p.eps == ref.eps and np.array_equal(p.gamma, ref.gamma)
    with pytest.raises(InputError):
        dd.load_problem(tmp_path / "absent.toml")


def test_the_small_preset_lowers_budgets_only_and_takes_overrides():
    from dob_design.settings import SMALL

    full, small = dd.Settings(), dd.Settings.small()
    for name in dd.Settings.field_names():
        if name in SMALL:  # a work budget, smaller than the default
            assert name in dd.Settings.integer_fields() and getattr(small, name) < \
                getattr(full, name if name != "K_boxes" else "K_work"), name
        else:
            assert getattr(small, name) == getattr(full, name), name
    s = dd.Settings.small(seed=7, kappa2_boxes=5)
    assert (s.seed, s.kappa2_boxes, s.samples) == (7, 5, SMALL["samples"])
    with pytest.raises(InputError, match="samples"):
        dd.Settings.small(samples=1)
