"""Problem files (dob_design/problem_file.py) and the CLI commands that read them.

The embedded template must be the paper's example to the last bit (same certificate); every
mistake in a file must be answered by one line naming its key path and exit code 2, which a
property test checks on random and mutated files.
"""

import copy
import json
import math
import re
import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from dob_design.cli import main
from dob_design.errors import InputError
from dob_design.problem import paper_problem
from dob_design.problem_file import (EXAMPLES, default_toml, describe, example_toml,
                                     is_paper_example, load_problem, problem_from_dict)
from dob_design.settings import Settings

# small work budgets (boxes and samples, never seconds): the same certificates on any machine;
# Theorem 2 only: these tests compare its constants (kappa1, kappa2, kappa3, ||M^-1 M_bar||,
# delta_eta) and the paper audit, not the sharp or inertia-metric theorems
CERTIFY_FAST = dict(settings=Settings(seed=0, samples=3000, matrix_samples=3000,
                                      kappa1_boxes=20_000, norm_boxes=20_000,
                                      kappa3_boxes=20_000, kappa2_boxes=20_000),
                    validate_design=False, theorem="theorem2")


def run(args, capsys):
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def one_line_error(err: str) -> str:
    """The field of the single 'dob-design: error: FIELD: ...' line on stderr."""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    m = re.match(r"dob-design: error: (\S+): .+", lines[0])
    assert m, lines[0]
    return m.group(1)


def paper_doc() -> dict:
    return tomllib.loads(default_toml())


def planar_doc() -> dict:
    return tomllib.loads(example_toml("planar-3link"))


# ------------------------------------------------------------------------------ a TOML writer
def _key(k) -> str:
    return json.dumps(str(k), ensure_ascii=False)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dumps(doc: dict) -> str:
    """TOML text of a document: top-level tables as [sections], everything below inline."""
    lines = [f"{_key(k)} = {_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"[{_key(k)}]")
            lines += [f"{_key(kk)} = {_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


def write(tmp_path, doc, name="problem.toml"):
    path = tmp_path / name
    path.write_text(dumps(doc) if isinstance(doc, dict) else doc, encoding="utf-8")
    return path


def test_init_offers_every_packaged_example():
    from dob_design.cli import ExampleName

    assert {e.value for e in ExampleName} == set(EXAMPLES)
    for name in EXAMPLES:
        assert problem_from_dict(tomllib.loads(example_toml(name))).name == name


def test_the_declared_schema_describes_every_packaged_example():
    """The schema is a valid JSON Schema, every packaged example follows it (jsonschema itself,
    not the reader), its [settings] keys are the fields of Settings, and a key it does not
    declare is refused in every fixed table, named with its key path."""
    import jsonschema

    from dob_design.problem_file import check_document, problem_file_schema

    schema = problem_file_schema()
    validator = jsonschema.validators.validator_for(schema)
    validator.check_schema(schema)
    for name in EXAMPLES:
        doc = tomllib.loads(example_toml(name))
        assert list(validator(schema).iter_errors(doc)) == [], name
        check_document(doc)
    assert set(schema["properties"]["settings"]["properties"]) == \
        set(Settings.field_names()) | {"time_budget"}
    doc = paper_doc()
    tables = [(), ("controller",), ("initial",), ("model",), ("model", "parameters"),
              ("model", "parameters", "a1"), ("reference", "joints", 0),
              ("reference", "joints", 0, "sinusoids", 0), ("settings",)]
    for path in tables:
        bad = copy.deepcopy(doc)
        _get(bad, path)["zz_unknown"] = 1.0
        with pytest.raises(InputError) as info:
            check_document(bad)
        key = "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in path)
        assert info.value.field == (key + ".zz_unknown").lstrip("."), info.value.field
        assert info.value.problem.startswith("unknown key"), info.value.problem


def test_writer_round_trips_the_examples():
    for name in EXAMPLES:
        doc = tomllib.loads(example_toml(name))
        assert tomllib.loads(dumps(doc)) == doc


# ------------------------------------------------------------------------------ the template
def assert_same_problem(a, b):
    ma, mb = a.model, b.model
    assert (a.name, ma.name, ma.n, ma.theta_names) == (b.name, mb.name, mb.n, mb.theta_names)
    for attr in ("theta_nominal", "theta_box", "theta_actual"):
        np.testing.assert_array_equal(getattr(ma, attr), getattr(mb, attr))
    for attr in ("Kp", "Kd", "gamma", "q0", "dq0"):
        np.testing.assert_array_equal(getattr(a, attr), getattr(b, attr))
    assert a.eps == b.eps
    t = np.linspace(0.0, 40.0, 161)
    for sa, sb in ((a.reference, b.reference), (a.disturbance, b.disturbance)):
        assert (sa.name, sa.order, sa.period, sa.components, sa.offset) == \
               (sb.name, sb.order, sb.period, sb.components, sb.offset)
        for va, vb in zip(sa.evaluate(t), sb.evaluate(t)):
            np.testing.assert_array_equal(va, vb)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, dq = rng.uniform(-np.pi, np.pi, ma.n), rng.normal(size=ma.n)
        th = ma.theta_box[:, 0] + rng.random(ma.n_theta) * np.diff(ma.theta_box, axis=1)[:, 0]
        np.testing.assert_array_equal(np.array(ma.M(q, th)), np.array(mb.M(q, th)))
        np.testing.assert_array_equal(np.array(ma.N(q, dq, th)), np.array(mb.N(q, dq, th)))


def test_init_writes_the_embedded_default(tmp_path, capsys):
    path = tmp_path / "paper.toml"
    code, out, _ = run(["init", path], capsys)
    assert code == 0 and "wrote" in out
    assert path.read_text(encoding="utf-8") == default_toml()
    problem = load_problem(path)
    assert_same_problem(problem, paper_problem())
    assert is_paper_example(problem) and problem.settings["samples"] == 100_000


def test_a_switch_of_the_settings_reads_true_and_false(tmp_path):
    """A boolean field of Settings (K_E_extend) is read as TOML's true or false."""
    for value in (True, False):
        path = tmp_path / f"{value}.toml"
        path.write_text(default_toml().replace("\n[settings]\n", "\n[settings]\nK_E_extend = "
                                               f"{str(value).lower()}\n"), encoding="utf-8")
        problem = load_problem(path)
        assert problem.settings["K_E_extend"] is value
        assert Settings(**problem.settings).K_E_extend is value


def test_init_refuses_to_overwrite_unless_forced(tmp_path, capsys):
    path = tmp_path / "mine.toml"
    path.write_text("# my own problem\n")
    code, _, err = run(["init", path], capsys)
    assert code == 2 and one_line_error(err) == "PATH" and "--force" in err
    assert path.read_text() == "# my own problem\n"
    code, _, _ = run(["init", path, "--force", "--example", "planar-3link"], capsys)
    assert code == 0 and path.read_text(encoding="utf-8") == example_toml("planar-3link")
    code, _, err = run(["init", tmp_path / "no" / "dir.toml"], capsys)
    assert code == 2 and one_line_error(err) == "PATH"


def test_check_says_what_the_file_describes(tmp_path, capsys):
    path = tmp_path / "arm.toml"
    run(["init", path, "--example", "planar-3link"], capsys)
    code, out, err = run(["check", path], capsys)
    assert code == 0 and err == ""
    for text in ("3-DOF", "m3", "J3", "diag(170, 120, 80)", "Kp = 4 I", "common period: 20 s",
                 "8 box vertices", "eps = 0.05", "ok"):
        assert text in out, text
    problem = load_problem(path)
    assert problem.model.n == 3 and not problem.gamma_is_scalar
    np.testing.assert_allclose(problem.model.theta_box[6], [0.9, 1.1])  # m3 +- 10 %
    np.testing.assert_allclose(problem.model.theta_box[0], [3.0, 3.0])  # m1 known
    assert problem.model.theta_actual[6] == 1.08 and problem.observer_init == "nominal"


def test_describe_the_paper_problem():
    text = describe(paper_problem())
    assert "a1" in text and "17.25" in text and "common period: 40 s" in text
    assert "paper audit" in text.replace("audits", "paper audit")


def _set(doc, path, value):
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return doc


def _drop(doc, path):
    node = doc
    for k in path[:-1]:
        node = node[k]
    del node[path[-1]]
    return doc


def _wide_paper_box(doc):
    doc["name"] = "wide a3"
    doc["model"]["parameters"]["a3"] = {"min": 2.5, "nominal": 5.0, "max": 5.75}
    return doc


BAD = [
    # (base, edit, field, words in the message)
    ("paper", lambda d: _drop(d, ("controller", "Kp")), "controller.Kp", "missing"),
    ("paper", lambda d: _set(_drop(d, ("controller", "gamma")), ("controller", "gama"), 170.0),
     "controller.gama", "did you mean 'gamma'"),
    ("paper", lambda d: _set(d, ("modle",), d.pop("model")), "modle", "did you mean 'model'"),
    ("paper", lambda d: _set(d, ("eps",), "abc"), "eps", "expected a number"),
    ("paper", lambda d: _set(d, ("eps",), True), "eps", "boolean"),
    ("paper", lambda d: _set(d, ("eps",), 0.0), "eps", "must be positive"),
    ("paper", lambda d: _set(d, ("eps",), -0.1), "eps", "must be positive"),
    ("paper", lambda d: _set(d, ("eps",), math.nan), "eps", "finite"),
    ("paper", lambda d: _set(d, ("model", "parameters", "a1"),
                             {"min": 17.25, "nominal": 15.0, "max": 12.75}),
     "model.parameters.a1", "min 17.25 is greater than max 12.75"),
    ("paper", lambda d: _set(d, ("model", "parameters", "a1", "nominal"), 20.0),
     "model.parameters.a1.nominal", "outside"),
    ("paper", lambda d: _set(d, ("model", "parameters", "a1", "actual"), 30.0),
     "model.parameters.a1.actual", "outside"),
    ("paper", lambda d: _set(d, ("model", "parameters", "a2"), 9.0),
     "model.parameters", "nominal inertia matrix"),
    ("paper", lambda d: _set(d, ("model", "parameters", "a3"),
                             {"min": 0.5, "nominal": 5.0, "max": 5.75}),
     "model.parameters", "range corner"),
    ("paper", lambda d: _set(d, ("model", "parameters", "b"), {"nominal": 3.5, "relative": 1.5}),
     "model.parameters.b.relative", "less than 1"),
    ("paper", lambda d: _set(d, ("model", "kind"), "planr"), "model.kind", "'planar'"),
    ("paper", lambda d: _set(d, ("controller", "gamma"), [[1.0, 2.0], [2.0, 1.0]]),
     "controller.gamma", "positive definite"),
    ("paper", lambda d: _set(d, ("controller", "Kd"), [2.0, 2.0, 2.0]), "controller.Kd",
     "expected 2"),
    ("paper", lambda d: _set(d, ("initial", "q0"), [0.1]), "initial.q0", "expected 2"),
    ("paper", lambda d: _set(d, ("reference", "joints", 0, "sinusoids", 0, "omega"), "pi/"),
     "reference.joints[0].sinusoids[0].omega", "arithmetic in pi"),
    ("paper", lambda d: _set(d, ("disturbance", "joints", 1, "sinusoids", 0, "amplitude"),
                             math.inf), "disturbance.joints[1].sinusoids[0].amplitude", "finite"),
    ("paper", lambda d: _set(d, ("settings", "samples"), 5), "settings.samples", ">= 100"),
    ("paper", lambda d: _set(d, ("settings", "time_budget"), "soon"), "settings.time_budget",
     "expected a number"),
    ("paper", lambda d: _set(d, ("settings", "kappa2_E_form"), "fast"),
     "settings.kappa2_E_form", "must be one of auto, cholesky, frame, torque, both"),
    ("paper", lambda d: _set(d, ("settings", "kappa2_E_form"), 3), "settings.kappa2_E_form",
     "expected a string"),
    ("paper", lambda d: _set(d, ("settings", "beta_rtol"), -1.0), "settings.beta_rtol",
     "positive"),
    ("paper", lambda d: _set(d, ("settings", "K_E_extend"), 1), "settings.K_E_extend",
     "expected true or false"),
    ("paper", lambda d: _set(d, ("model", "parameters", "g1", "max"), 9.5), "name",
     "paper audit"),
    ("planar", lambda d: _set(d, ("model", "links", "masses", 1), -1), "model.links.masses[1]",
     "must be positive, got -1"),
    ("planar", lambda d: _set(d, ("model", "links", "lengths", 0), 0.0),
     "model.links.lengths[0]", "must be positive"),
    ("planar", lambda d: _set(d, ("model", "links", "inertias", 2), -0.01),
     "model.links.inertias[2]", "must be positive"),
    ("planar", lambda d: _set(d, ("model", "links", "coms", 2), 0.3), "model.links.coms[2]",
     "beyond the end of link 3"),
    ("planar", lambda d: _set(d, ("model", "links", "coms"), [0.2, 0.175]),
     "model.links.coms", "expected 3"),
    ("planar", lambda d: _set(d, ("model", "uncertainty", "relative"), 0.8),
     "model.uncertainty", "not positive definite"),
    ("planar", lambda d: _set(d, ("model", "uncertainty", "relative", "m4"), 0.1),
     "model.uncertainty.relative.m4", "expected one of: default, m1, h1, J1"),
    ("planar", lambda d: _set(d, ("model", "uncertainty", "ranges"), {"m3": [1.4, 0.8]}),
     "model.uncertainty.ranges.m3", "greater than max"),
    ("planar", lambda d: _set(d, ("model", "uncertainty", "ranges"), {"m2": [2.5, 3.0]}),
     "model.uncertainty.ranges.m2", "nominal"),
    ("planar", lambda d: _set(d, ("model", "actual", "masses"), [3.0, 2.0, 2.0]),
     "model.actual", "m3 = 2 lies outside"),
    ("planar", lambda d: _set(d, ("controller", "observer_init"), "warm"),
     "controller.observer_init", 'expected "zero" or "nominal"'),
    ("paper", lambda d: _set(d, ("controller", "observer_init"), "nominal"), "name",
     "controller.observer_init differs"),
    ("planar", lambda d: _set(d, ("model", "parameters"), {}), "model.parameters",
     "not used by kind = 'planar'"),
    ("planar", lambda d: _set(d, ("controller", "gamma"), [170.0, -1.0, 80.0]),
     "controller.gamma[1]", "must be positive"),
    # joint ranges
    ("planar", lambda d: _set(d, ("model", "joint_ranges"), [[-1.0, 1.0]]),
     "model.joint_ranges", "expected 3 pairs [min, max]"),
    ("planar", lambda d: _set(d, ("model", "joint_ranges"), "all"),
     "model.joint_ranges", "expected a list of 3 pairs"),
    ("planar", lambda d: _set(d, ("model", "joint_ranges"), [[-1, 1], [1.0, -1.0], [-1, 1]]),
     "model.joint_ranges[1]", "min 1 must be below max -1"),
    ("planar", lambda d: _set(d, ("model", "joint_ranges"), [[-1, 1], [0.5, 0.5], [-1, 1]]),
     "model.joint_ranges[1]", "must be below"),
    ("planar", lambda d: _set(d, ("model", "joint_ranges"), [[-1, 1], [-1, 1], [-1, math.inf]]),
     "model.joint_ranges[2][1]", "finite"),
    ("planar", lambda d: _set(d, ("model", "joint_ranges"), [[-1, 1], [-1, 1], [math.nan, 1]]),
     "model.joint_ranges[2][0]", "finite"),
    ("planar", lambda d: _set(d, ("model", "joint_ranges"), [[-1, 1], [-1], [-1, 1]]),
     "model.joint_ranges[1]", "expected 2 numbers [min, max]"),
    ("planar", lambda d: _set(d, ("model", "joint_ranges"), [["-pi/", 1], [-1, 1], [-1, 1]]),
     "model.joint_ranges[0][0]", "arithmetic in pi"),
    ("paper", lambda d: _set(d, ("model", "joint_ranges"), [[-1, 1], [-1, 1]]), "name",
     "model.joint_ranges differs"),
]


@pytest.mark.parametrize("base, edit, field, words", BAD,
                         ids=[f"{b}-{f}-{i}" for i, (b, _, f, _) in enumerate(BAD)])
def test_bad_file_is_one_line_naming_the_key(base, edit, field, words, tmp_path, capsys):
    doc = edit(paper_doc() if base == "paper" else planar_doc())
    code, out, err = run(["check", write(tmp_path, doc)], capsys)
    assert code == 2 and one_line_error(err) == field and words in err, err
    assert out == ""


def test_joint_ranges_key(tmp_path, capsys):
    doc = planar_doc()
    code, out, _ = run(["check", write(tmp_path, doc)], capsys)
    assert code == 0 and "joint ranges: a full turn per joint, [-pi - 1e-09, pi + 1e-09]" in out
    assert np.array_equal(load_problem(write(tmp_path, doc)).joint_ranges,
                          np.tile([-math.pi - 1e-9, math.pi + 1e-9], (3, 1)))
    doc["model"]["joint_ranges"] = [["-pi", "pi"], [-1.2, "pi/2"], [-10.0, 10.0]]
    code, out, _ = run(["check", write(tmp_path, doc)], capsys)
    assert code == 0 and "q1 in a full turn, q2 in [-1.2, 1.5708], q3 in a full turn" in out
    r = load_problem(write(tmp_path, doc)).joint_ranges
    assert r[1].tolist() == [-1.2, math.pi / 2] and r[2, 0] < -math.pi and r[2, 1] > math.pi
    # the commented line of each template is valid once uncommented
    for name in EXAMPLES:
        text = example_toml(name)
        line = next(ln for ln in text.splitlines() if ln.startswith("# joint_ranges = "))
        p = problem_from_dict(tomllib.loads(text.replace(line, line[2:]).replace(
            'name = "paper-2dof"', 'name = "paper-2dof-narrow"')))
        assert np.all(p.joint_ranges[:, 0] < p.joint_ranges[:, 1])


def test_unreadable_files(tmp_path, capsys):
    code, _, err = run(["check", write(tmp_path, "eps = = 1\n")], capsys)
    assert code == 2 and "not valid TOML" in err and "line 1" in err
    one_line_error(err)
    code, _, err = run(["check", tmp_path / "missing.toml"], capsys)
    assert code == 2 and one_line_error(err) == "PATH"
    code, _, err = run(["tune", "--problem", tmp_path / "missing.toml"], capsys)
    assert code == 2 and one_line_error(err) == "--problem"


def test_tune_rejects_a_bad_override_before_writing(tmp_path, capsys):
    path = write(tmp_path, paper_doc())
    out = tmp_path / "cert.json"
    code, _, err = run(["tune", "--problem", path, "--eps", "-1", "--json", out], capsys)
    assert code == 2 and one_line_error(err) == "eps" and not out.exists()


def test_simulate_a_problem_file(tmp_path, capsys):
    arm = tmp_path / "arm.toml"
    run(["init", arm, "--example", "planar-3link"], capsys)
    out = tmp_path / "sim.json"
    code, text, _ = run(["simulate", "--problem", arm, "--mu", "1e-4", "--t-final", "10",
                         "--json", out], capsys)
    assert code == 0 and "planar-3link" in text
    data = json.loads(out.read_text())
    assert data["problem"] == "planar-3link" and data["disturbance"] == "payload and friction"
    assert data["steady_state_error"] < 0.05
    assert data["gamma"] == np.diag([170.0, 120.0, 80.0]).tolist()


# ------------------------------------------------------------------------------ property test
_TOP = ("name", "eps", "model", "controller", "reference", "disturbance", "initial", "settings")
_NAMES = st.text(alphabet="abcdefghijklmnopqrstuvwxyzKpJ_0123456789", min_size=1, max_size=8)
_SCALARS = st.one_of(st.booleans(), st.integers(-5, 5), st.floats(allow_nan=True),
                     st.sampled_from(["abc", "pi/6", "", "2*pi", "pi/0", "planar",
                                      "paper-2dof"]))
_VALUES = st.recursive(_SCALARS, lambda kids: st.lists(kids, max_size=4)
                       | st.dictionaries(_NAMES, kids, max_size=4), max_leaves=12)


def _paths(node, prefix=()):
    out = []
    items = node.items() if isinstance(node, dict) else (
        enumerate(node) if isinstance(node, list) else ())
    for k, v in items:
        out.append(prefix + (k,))
        out += _paths(v, prefix + (k,))
    return out


def _parent(doc, path):
    node = doc
    for k in path[:-1]:
        node = node[k]
    return node


def _mutate(doc, data):
    paths = _paths(doc)
    op = data.draw(st.sampled_from(["drop", "rename", "type", "number", "minmax", "length",
                                    "graft"]))
    if op == "graft":
        tables = [()] + [p for p in paths if isinstance(_get(doc, p), dict)]
        where = data.draw(st.sampled_from(tables))
        key = data.draw(st.sampled_from(_TOP + ("kind", "Kp", "joints", "relative")) | _NAMES)
        _get(doc, where)[key] = data.draw(_VALUES)
        return
    if not paths:
        return
    if op in ("drop", "rename", "type"):
        path = data.draw(st.sampled_from(paths))
        parent = _parent(doc, path)
        if op == "drop":
            del parent[path[-1]]
        elif op == "rename" and isinstance(parent, dict):
            new = data.draw(st.sampled_from([path[-1][:-1], path[-1] + "s", path[-1].upper(),
                                             path[-1][1:] + path[-1][:1]]) | _NAMES)
            if new:
                parent[new] = parent.pop(path[-1])
        else:
            parent[path[-1]] = data.draw(_VALUES)
    elif op == "number":
        nums = [p for p in paths if isinstance(_get(doc, p), (int, float))
                and not isinstance(_get(doc, p), bool)]
        if nums:
            path = data.draw(st.sampled_from(nums))
            v = _get(doc, path)
            _parent(doc, path)[path[-1]] = data.draw(st.sampled_from(
                [-v, 0, -1, 0.0, math.nan, math.inf, -math.inf, v * 1e12, 1e-300, v + 1]))
    elif op == "minmax":
        boxes = [p for p in paths if isinstance(_get(doc, p), dict)
                 and {"min", "max"} <= set(_get(doc, p))]
        if boxes:
            box = _get(doc, data.draw(st.sampled_from(boxes)))
            box["min"], box["max"] = box["max"], box["min"]
    elif op == "length":
        lists = [p for p in paths if isinstance(_get(doc, p), list) and _get(doc, p)]
        if lists:
            seq = _get(doc, data.draw(st.sampled_from(lists)))
            if data.draw(st.booleans()):
                seq.append(copy.deepcopy(seq[-1]))
            else:
                seq.pop()


def _get(doc, path):
    node = doc
    for k in path:
        node = node[k]
    return node


def _names_a_key(doc, field: str) -> bool:
    """True when the field is a key path of the document, or a missing key of a table in it."""
    tokens = [int(i) if i else k for k, i in re.findall(r"([^.\[\]]+)|\[(\d+)\]", field)]
    node = doc
    for pos, tok in enumerate(tokens):
        if isinstance(node, dict) and tok in node:
            node = node[tok]
        elif isinstance(node, list) and isinstance(tok, int) and tok < len(node):
            node = node[tok]
        else:
            return pos == len(tokens) - 1
    return True


@settings(max_examples=60, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_random_and_mutated_files_get_exit_0_or_one_line_naming_a_key(data, tmp_path_factory,
                                                                      capsys):
    kind = data.draw(st.sampled_from(["paper", "paper", "planar", "random"]))
    if kind == "random":
        doc = data.draw(st.dictionaries(st.sampled_from(_TOP) | _NAMES, _VALUES, max_size=6))
    else:
        doc = paper_doc() if kind == "paper" else planar_doc()
        for _ in range(data.draw(st.integers(1, 3))):
            _mutate(doc, data)
    path = write(tmp_path_factory.mktemp("fuzz"), doc)
    capsys.readouterr()
    code = main(["check", str(path)])
    out = capsys.readouterr()
    assert code in (0, 2)
    assert "Traceback" not in out.err + out.out
    event(f"{kind}: exit {code}")
    if code == 2:
        field = one_line_error(out.err)
        event(f"error at {field.split('[')[0]}")
        assert _names_a_key(doc, field), (field, out.err, doc)
    else:
        assert out.err == "" and "ok" in out.out


# ------------------------------------------------------------------------------ certificates
@pytest.fixture(scope="module")
def paper_certificates():
    """The paper's example certified from paper_problem() and from the template."""
    from dob_design.certificate import certify

    a = certify(paper_problem(), **CERTIFY_FAST).to_json()
    b = certify(problem_from_dict(paper_doc()), **CERTIFY_FAST).to_json()
    return a, b


@pytest.mark.slow
def test_template_gives_the_papers_certificate(paper_certificates):
    a, b = paper_certificates
    for key in ("kappa1", "kappa3", "norm_Minv_Mbar"):
        assert (a[key]["sampled"], a[key]["certified"]) == (b[key]["sampled"], b[key]["certified"])
        assert a[key]["certified"] is not None
    la, lb = a["level_set"], b["level_set"]
    assert (la["l"], la["delta_e"]) == (lb["l"], lb["delta_e"])
    for key in ("sampled", "certified", "worst_case"):
        assert la["delta_eta"][key] == lb["delta_eta"][key]
    for key in ("lambda", "P_e", "theta_box", "theta_nominal", "theta_actual", "Kp", "Kd",
                "gamma", "eps", "problem", "assumption_1"):
        assert a[key] == b[key], key
    assert a["paper_audit"] is not None and b["paper_audit"] is not None


@pytest.mark.slow
def test_a_smaller_box_gives_a_different_consistent_certificate(paper_certificates):
    from dob_design.certificate import certify

    doc = paper_doc()
    doc["name"] = "paper-2dof-10pct"
    for name, spec in doc["model"]["parameters"].items():
        doc["model"]["parameters"][name] = {"nominal": spec["nominal"], "relative": 0.10}
    problem = problem_from_dict(doc)
    np.testing.assert_allclose(problem.model.theta_box[0], [13.5, 16.5])
    small = certify(problem, **CERTIFY_FAST).to_json()
    _, big = paper_certificates
    for cert in (small, big):
        for key, kind in (("kappa1", "max"), ("kappa2", "max"), ("kappa3", "min")):
            b = cert[key]
            if b["certified"] is not None:
                assert (b["certified"] >= b["sampled"]) if kind == "max" else \
                    (b["certified"] <= b["sampled"])
    # A box inside the other: kappa3 (a minimum over it) up, kappa1 and delta_eta (maxima) down.
    assert small["kappa3"]["certified"] > big["kappa3"]["certified"]
    assert small["kappa1"]["certified"] < big["kappa1"]["certified"]
    assert (small["level_set"]["delta_eta"]["certified"]
            < big["level_set"]["delta_eta"]["certified"])
    assert small["paper_audit"] is None and small["problem"]["name"] == "paper-2dof-10pct"
    assert small["problem"]["description"] != big["problem"]["description"]


@pytest.mark.slow
def test_an_uncertifiable_problem_is_one_line_naming_eps(tmp_path, capsys):
    doc = _wide_paper_box(paper_doc())
    # small work budgets: kappa3 <= 0 is attained whatever the other constants reach
    doc["settings"].update(matrix_samples=3000, kappa1_boxes=5000, norm_boxes=5000)
    path = write(tmp_path, doc)
    code, _, _ = run(["check", path], capsys)
    assert code == 0  # a valid problem: M > 0 on the box, only Theorem 2 cannot hold
    out = tmp_path / "cert.json"
    # the Euclidean sharp theorem (the inertia metric certifies this box: tests/test_energy.py)
    code, _, err = run(["tune", "--problem", path, "--kappa2-boxes", "20000", "--samples", "3000",
                        "--no-validate", "--theorem", "sharp", "--json", out], capsys)
    # the run happened and certifies nothing: exit 1, one line, the certificate says why
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("dob-design: not certified: no mu certifies eps = 0.1")
    assert "kappa3 <= 0" in lines[0]
    assert json.loads(out.read_text())["status"] == "not certified"


@pytest.mark.slow
def test_three_link_arm_through_tune_validation_and_report(tmp_path, capsys):
    # The packaged example: a horizontal 3-link arm, payload link uncertain (8 box vertices),
    # with small work budgets from the file's [settings] (every Settings field is accepted
    # there). With them kappa2 is loose (measured 910 against the attained 46), and so the
    # design needs Gamma/mu* = 4.0e7 rad/s at eps = 0.5: the file raises max_bandwidth to 1e8
    # (at eps = 0.05 no affordable budget gets below the default 1e7).
    doc = planar_doc()
    # one IPOPT start for kappa2 and two boundary starts: the same mu* as eight and eight.
    # Theorem 2 alone: with these budgets it is the design of every theorem that applies (the
    # same mu*); the sharp theorem on this arm: tests/test_direction.py
    doc["settings"].update(samples=5000, matrix_samples=5000, kappa1_boxes=20_000,
                           norm_boxes=20_000, kappa2_boxes=20_000, max_bandwidth=1e8,
                           validation_runs=10, kappa2_starts=1, boundary_starts=2,
                           kappa3_boxes=20_000, limit_steps=3, limit_runs=2)
    arm = write(tmp_path, doc, "arm.toml")
    cert_path = tmp_path / "cert.json"
    args = ["tune", "--problem", arm, "--eps", "0.5", "--random-plants", "2", "--theorem",
            "theorem2", "--json", cert_path]
    report = tmp_path / "out"
    # the certificate into the report's directory, which tune creates
    cert_path = report / "cert.json"
    args[args.index("--json") + 1] = cert_path
    args += ["--report", report]
    code, out, err = run(args, capsys)
    assert code == 0, err
    cert = json.loads(cert_path.read_text())
    assert cert["problem"]["name"] == "planar-3link" and cert["problem"]["n"] == 3
    assert cert["gamma"] == np.diag([170.0, 120.0, 80.0]).tolist()  # certified as given
    assert cert["eps"] == 0.5 and len(cert["theta_names"]) == 9 and cert["paper_audit"] is None
    repro = cert["reproducibility"]
    assert (repro["kappa2_boxes"], repro["max_bandwidth"], repro["random_plants"]) == \
        (20_000, 1e8, 2)
    for key, kind in (("kappa1", "max"), ("kappa2", "max"), ("kappa3", "min"),
                      ("norm_Minv_Mbar", "max")):
        b = cert[key]
        assert b["certified"] is not None, (key, b["reason"])
        assert (b["certified"] >= b["sampled"]) if kind == "max" else \
            (b["certified"] <= b["sampled"])
    assert cert["kappa3"]["sampled"] > 0
    assert cert["certified"] is True and cert["status"] == "certified", cert["verdict"]
    assert cert["design"]["theorem"] == "theorem2" and set(cert["theorems"]) == {"theorem2"}
    # what these budgets reach (measured: mu* = 4.322e-6, Gamma/mu* = 3.933e7 rad/s)
    assert cert["mu_star"] >= 4.1e-6 and cert["bandwidth_star"] <= 4.2e7
    assert "diag(Gamma)/mu* [1/s]" in out
    v = cert["validation"]
    assert v["mu"] == cert["mu_star"] and v["failed_runs"] == 0
    assert v["within_eps"] and v["max_steady_state_error"] <= 0.5
    # 8 vertices, actual, nominal, 2 random plants and the 4 worst cases of the bounds
    assert v["vertices"]["total"] == 8 and v["runs"] == 8 + 2 + 2 + 4 + 2  # 2 boundary starts
    html = (report / "tuning-report.html").read_text(encoding="utf-8")
    assert (report / "tuning-report.pdf").stat().st_size > 0
    assert "planar 3-link" in html
    code, _, err = run(["report", cert_path, "--out", tmp_path / "again", "--problem",
                        write(tmp_path, paper_doc(), "paper.toml")], capsys)
    assert code == 2 and one_line_error(err) == "--problem"
    assert not (tmp_path / "again").exists()
    code, _, err = run(["report", cert_path, "--out", tmp_path / "again", "--problem", arm],
                       capsys)
    assert code == 0 and (tmp_path / "again" / "tuning-report.pdf").read_bytes()[:4] == b"%PDF", err
