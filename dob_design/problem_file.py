"""Problem files: a whole design problem as one commented TOML file.

A problem file states the model (the paper's 2-DOF parametrisation with its own numbers, a
planar n-link chain from link masses, lengths, centres of mass and inertias, or an arm read from
a URDF file with an uncertain payload and link scales), the uncertainty box
and the "actual" plant for validation, the gains Kp, Kd and Gamma, the reference and the
disturbance (sums of sinusoids plus constants), the initial condition, eps and the certification
settings. ``dob-design init`` writes the commented template :func:`default_toml` (the paper's
Section 4 example); loading it gives the same problem as :func:`~dob_design.problem.paper_problem`.

Every rejected input raises :class:`~dob_design.errors.InputError` whose field is the key path in
the file (``model.links.masses[1]``), so the CLI answers each mistake with one line.

Numbers may be written as TOML numbers or as short arithmetic in ``pi`` (``"pi/6"``,
``"-pi/2"``, ``"2*pi/5"``); nothing else is evaluated.
"""

from __future__ import annotations

import ast
import difflib
import math
import operator
from dataclasses import replace
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import InputError
from .implementation import Implementation
from .model import PAPER_TABLE1, inertial_parameters, paper_two_link, planar_chain
from .model.joints import FULL_TURN_MARGIN, is_full_turn, joint_ranges
from .model.urdf import (GRAVITY, PACKAGED_URDFS, LinkScale, Payload, packaged_urdf, read_urdf,
                         urdf_arm)
from .problem import Problem, paper_problem
from .settings import Settings
from .signals import Sinusoid, common_period, sum_of_sinusoids

try:  # tomllib is in the standard library from Python 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10 with the tomli backport
    import tomli as tomllib

__all__ = ["load_problem", "problem_from_dict", "default_toml", "example_toml", "EXAMPLES",
           "describe", "is_paper_example"]

#: Templates shipped in ``dob_design/problems``: example name -> file name.
EXAMPLES = {"paper-2dof": "default.toml", "planar-3link": "planar-3link.toml",
            "planar-3link-vertical": "planar-3link-vertical.toml", "ur5": "ur5.toml",
            "panda": "panda.toml"}

#: No quantity of a manipulator in SI units comes near this; larger numbers only overflow later.
MAX_MAGNITUDE = 1e9

#: Planar chains beyond this many links make the symbolic model and the bounds impractical.
MAX_LINKS = 6

_TOP_KEYS = ("name", "eps", "model", "controller", "reference", "disturbance", "initial",
             "settings", "implementation")
_MISSING = object()


# ------------------------------------------------------------------------------ templates
def example_toml(name: str = "paper-2dof") -> str:
    """The text of a packaged example problem file (see :data:`EXAMPLES`)."""
    if name not in EXAMPLES:
        raise InputError("--example", f"unknown example {name!r}; use one of "
                         f"{', '.join(EXAMPLES)}")
    return (resources.files("dob_design") / "problems" / EXAMPLES[name]).read_text(
        encoding="utf-8")


def default_toml() -> str:
    """The commented template ``dob-design init`` writes: the paper's Section 4 example."""
    return example_toml("paper-2dof")


# ------------------------------------------------------------------------------ reading
def load_problem(path) -> Problem:
    """Read and validate a problem file.

    Raises
    ------
    InputError
        The file is missing, is not TOML, or a value is wrong; the field is the key path.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(str(path), "no such file" if not path.exists() else "not a file")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(str(path), "not UTF-8 text") from None
    except OSError as exc:
        raise InputError(str(path), f"cannot be read ({exc.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(str(path), f"not valid TOML: {exc}") from None
    return problem_from_dict(data, default_name=path.stem, base_dir=path.parent)


def problem_from_dict(data: dict, default_name: str = "problem", base_dir=None) -> Problem:
    """Build a :class:`Problem` from the parsed TOML of a problem file (see :func:`default_toml`).

    Parameters
    ----------
    data : dict
        Parsed TOML (tables as dicts).
    default_name : str
        Name when the file has no ``name`` key (``load_problem`` uses the file's stem).
    base_dir : path, optional
        Directory a relative ``model.urdf`` path is read from (``load_problem``: the file's
        directory; default: the working directory).
    """
    top = _Table(data, "", _TOP_KEYS)
    name = top.get("name", None)
    if name is None:
        name = default_name
    elif not isinstance(name, str) or not name.strip():
        raise InputError("name", f"expected a non-empty string, got {_what(name)}")
    model_table = top.table("model")
    model, kind, limits = _model(model_table, base_dir)
    n = model.n
    joint_ranges = _joint_ranges(model_table.data.get("joint_ranges"), "model.joint_ranges", n,
                                 limits)
    ctrl = top.table("controller", keys=("Kp", "Kd", "gamma", "observer_init"))
    Kp = _gain(ctrl.get("Kp"), "controller.Kp", n)
    Kd = _gain(ctrl.get("Kd"), "controller.Kd", n)
    gamma = _gain(ctrl.get("gamma"), "controller.gamma", n)
    observer_init = ctrl.get("observer_init", "zero")
    if observer_init not in ("zero", "nominal"):
        raise InputError("controller.observer_init",
                         f"expected \"zero\" or \"nominal\", got {_what(observer_init)}")
    reference = _signal(top.table("reference"), "reference", n, order=3)
    dist_table = top.table("disturbance", required=False)
    disturbance = (sum_of_sinusoids("none", n, [], order=1) if dist_table is None
                   else _signal(dist_table, "disturbance", n, order=1))
    init = top.table("initial", keys=("q0", "dq0"))
    q0 = _vector(init.get("q0"), "initial.q0", n)
    dq0 = _vector(init.get("dq0"), "initial.dq0", n)
    eps = _number(top.get("eps"), "eps", positive=True)
    settings = _settings(top.table("settings", required=False))
    implementation = _implementation(top.table("implementation", required=False), n)
    fields = {"Kp": "controller.Kp", "Kd": "controller.Kd", "gamma": "controller.gamma",
              "q0": "initial.q0", "dq0": "initial.dq0", "joint_ranges": "model.joint_ranges"}
    try:
        problem = Problem(model=model, reference=reference, disturbance=disturbance, Kp=Kp,
                          Kd=Kd, gamma=gamma, q0=q0, dq0=dq0, eps=eps, name=name.strip(),
                          settings=settings, observer_init=observer_init,
                          joint_ranges=joint_ranges, implementation=implementation)
    except InputError as exc:  # the same checks as above; keep the key path of the file
        raise InputError(fields.get(exc.field, exc.field), exc.problem) from None
    if problem.name == "paper-2dof":
        differs = _paper_difference(problem)
        if differs is not None:
            raise InputError("name", "'paper-2dof' names the paper's example and turns on the "
                             f"paper audit, but {differs} differs from it; choose another name")
    return problem


class _Table:
    """A TOML table being read: key paths for messages, unknown keys reported with a guess."""

    def __init__(self, data, path: str, keys=None):
        if not isinstance(data, dict):
            raise InputError(path or "file", f"expected a table, got {_what(data)}")
        self.data, self.path = data, path
        if keys is not None:
            for key in data:
                if key not in keys:
                    raise InputError(self.key(key), _unknown(key, keys))

    def key(self, key) -> str:
        return f"{self.path}.{key}" if self.path else str(key)

    def get(self, key, default=_MISSING):
        if key in self.data:
            return self.data[key]
        if default is _MISSING:
            raise InputError(self.key(key), "missing required key")
        return default

    def table(self, key, keys=None, required=True) -> "_Table | None":
        value = self.get(key, _MISSING if required else None)
        return None if value is None else _Table(value, self.key(key), keys)


def _unknown(key, keys) -> str:
    lowered = {str(k).lower(): k for k in keys}
    guess = difflib.get_close_matches(str(key).lower(), list(lowered), n=1, cutoff=0.6)
    if guess:
        return f"unknown key; did you mean {lowered[guess[0]]!r}?"
    return f"unknown key (expected one of: {', '.join(map(str, keys))})"


def _what(value) -> str:
    """How a wrong value is named in a message: its TOML type and, if short, the value."""
    kind = {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "a list", dict: "a table"}.get(type(value), f"a {type(value).__name__}")
    shown = repr(value)
    return f"{kind} {shown}" if len(shown) <= 40 and not isinstance(value, dict) else kind


def _g(x: float) -> str:
    return f"{x:.10g}"


_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
        ast.Div: operator.truediv}


def _expression(text: str, path: str) -> float:
    """Evaluate arithmetic in numbers and ``pi`` (+ - * / and parentheses), nothing else."""
    bad = InputError(path, "expected a number or arithmetic in pi such as \"pi/6\", "
                     f"got {_what(text)}")
    if len(text) > 100:
        raise bad

    def ev(node):
        if isinstance(node, ast.Constant) and type(node.value) in (int, float):
            return float(node.value)
        if isinstance(node, ast.Name) and node.id == "pi":
            return math.pi
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            v = ev(node.operand)
            return -v if isinstance(node.op, ast.USub) else v
        if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
            a, b = ev(node.left), ev(node.right)
            if isinstance(node.op, ast.Div) and b == 0:
                raise InputError(path, f"division by zero in {text!r}")
            return _OPS[type(node.op)](a, b)
        raise bad

    try:
        return ev(ast.parse(text.strip(), mode="eval").body)
    except (SyntaxError, ValueError, OverflowError, RecursionError):
        raise bad from None


def _number(value, path, positive=False, nonnegative=False) -> float:
    if isinstance(value, str):
        x = _expression(value, path)
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        try:
            x = float(value)
        except OverflowError:
            x = math.inf
    else:
        raise InputError(path, f"expected a number, got {_what(value)}")
    if not math.isfinite(x):
        raise InputError(path, f"must be a finite number, got {value!r}")
    if abs(x) > MAX_MAGNITUDE:
        raise InputError(path, f"must be at most {MAX_MAGNITUDE:g} in magnitude, got {_g(x)}")
    if positive and x <= 0:
        raise InputError(path, f"must be positive, got {_g(x)}")
    if nonnegative and x < 0:
        raise InputError(path, f"must not be negative, got {_g(x)}")
    return x


def _integer(value, path, minimum) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(path, f"expected an integer, got {_what(value)}")
    if value < minimum:
        raise InputError(path, f"must be an integer >= {minimum}, got {value}")
    return value


def _list(value, path, length=None, what="values") -> list:
    if not isinstance(value, list):
        count = f"{length} " if length is not None else ""
        raise InputError(path, f"expected a list of {count}{what}, got {_what(value)}")
    if length is not None and len(value) != length:
        raise InputError(path, f"expected {length} {what}, got {len(value)}")
    return value


def _vector(value, path, n, positive=False, what="values (one per joint)") -> np.ndarray:
    items = _list(value, path, n, what)
    return np.array([_number(v, f"{path}[{i}]", positive=positive) for i, v in enumerate(items)])


def _gain(value, path, n):
    """A scalar (times I), a list of n diagonal entries or an n x n matrix (list of rows)."""
    if not isinstance(value, list):
        return _number(value, path, positive=True)
    if value and all(isinstance(row, list) for row in value):
        rows = _list(value, path, n, "rows")
        return np.array([_vector(row, f"{path}[{i}]", n, what="entries per row")
                         for i, row in enumerate(rows)])
    return _vector(value, path, n, positive=True, what="diagonal entries (one per joint)")


# ------------------------------------------------------------------------------ model
_PAPER_UNITS = {"a1": "kg m^2", "a2": "kg m^2", "a3": "kg m^2", "b": "kg m^2", "g1": "N m",
                "g2": "N m"}


_MODEL_KEYS = {"paper-2dof": ("kind", "parameters", "joint_ranges"),
               "planar": ("kind", "links", "uncertainty", "actual", "gravity", "joint_ranges"),
               "urdf": ("kind", "robot", "urdf", "gravity", "payload", "scales", "joint_ranges")}


def _model(table: _Table, base_dir=None):
    """(model, kind, joint limits or None): the limits bound ``model.joint_ranges``."""
    every = tuple(dict.fromkeys(k for keys in _MODEL_KEYS.values() for k in keys))
    table = _Table(table.data, "model", every)
    kind = table.get("kind")
    if not isinstance(kind, str):
        raise InputError("model.kind", f"expected a string, got {_what(kind)}")
    if kind not in _MODEL_KEYS:
        raise InputError("model.kind", _unknown(kind, tuple(_MODEL_KEYS)).replace(
            "unknown key", f"unknown model kind {kind!r}"))
    for key in table.data:
        if key not in _MODEL_KEYS[kind]:
            raise InputError(table.key(key), f"not used by kind = {kind!r} (its keys: "
                             f"{', '.join(_MODEL_KEYS[kind])})")
    if kind == "paper-2dof":
        return _paper_model(table), kind, None
    if kind == "urdf":
        model, limits = _urdf_model(table, base_dir)
        return model, kind, limits
    return _planar_model(table), kind, None


class _KeyPaths:
    """Re-raise a model's InputError under the key path of the file."""

    def __init__(self, mapping):
        self.mapping = mapping

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if isinstance(exc, InputError) and not exc.field.startswith("model"):
            field = self.mapping.get(exc.field.split(".")[0], "model")
            raise InputError(field, exc.problem) from None
        return False


def _range_spec(value, path):
    """(min, nominal, max, actual) from a number (known exactly) or a range table."""
    if not isinstance(value, dict):
        x = _number(value, path)
        return x, x, x, x
    t = _Table(value, path, ("min", "nominal", "max", "relative", "actual"))
    nominal = _number(t.get("nominal"), t.key("nominal"))
    has_range = "min" in value or "max" in value
    if "relative" in value and has_range:
        raise InputError(t.key("relative"), "give either min and max or relative, not both")
    if "relative" in value:
        r = _number(value["relative"], t.key("relative"), nonnegative=True)
        if r >= 1:
            raise InputError(t.key("relative"), f"must be less than 1, got {_g(r)}")
        lo, hi = nominal - r * abs(nominal), nominal + r * abs(nominal)
    elif has_range:
        lo, hi = _number(t.get("min"), t.key("min")), _number(t.get("max"), t.key("max"))
        if lo > hi:
            raise InputError(path, f"min {_g(lo)} is greater than max {_g(hi)}")
        if not lo <= nominal <= hi:
            raise InputError(t.key("nominal"), f"{_g(nominal)} lies outside its range "
                             f"[min, max] = [{_g(lo)}, {_g(hi)}]")
    else:
        raise InputError(path, "give min and max, or relative (or a plain number for a "
                         "parameter known exactly)")
    actual = _number(value["actual"], t.key("actual")) if "actual" in value else nominal
    if not lo <= actual <= hi:
        raise InputError(t.key("actual"), f"{_g(actual)} lies outside its range "
                         f"[{_g(lo)}, {_g(hi)}]")
    return lo, nominal, hi, actual


def _paper_model(table: _Table):
    params = table.table("parameters", keys=tuple(PAPER_TABLE1))
    rows = {}
    for name in PAPER_TABLE1:
        rows[name] = _range_spec(params.get(name), params.key(name))
    # M(q) > 0 for all q iff a3 > 0 and a3 (a1 - a3) - a2^2 cos^2 q2 > 0, worst at cos^2 q2 = 1;
    # that is linear in a1 and concave in a2 and a3, so over the box it is smallest at a corner.
    def det(a1, a2, a3):
        return a3 * (a1 - a3) - a2**2

    nom = {k: v[1] for k, v in rows.items()}
    if not (nom["a3"] > 0 and det(nom["a1"], nom["a2"], nom["a3"]) > 0):
        raise InputError("model.parameters", "the nominal inertia matrix M(q) is not positive "
                         "definite (needs a3 > 0 and a3 (a1 - a3) > a2^2; got "
                         f"a1 = {_g(nom['a1'])}, a2 = {_g(nom['a2'])}, a3 = {_g(nom['a3'])})")
    for a1 in (rows["a1"][0], rows["a1"][2]):
        for a2 in (rows["a2"][0], rows["a2"][2]):
            for a3 in (rows["a3"][0], rows["a3"][2]):
                if not (a3 > 0 and det(a1, a2, a3) > 0):
                    raise InputError("model.parameters", "the inertia matrix M(q, theta) is not "
                                     "positive definite at the range corner a1 = "
                                     f"{_g(a1)}, a2 = {_g(a2)}, a3 = {_g(a3)} (needs a3 > 0 "
                                     "and a3 (a1 - a3) > a2^2 over the ranges); narrow them")
    table_rows = {k: (lo, nomv, hi, act) for k, (lo, nomv, hi, act) in rows.items()}
    with _KeyPaths({"theta_box": "model.parameters", "theta_nominal": "model.parameters",
                     "theta_actual": "model.parameters"}):
        model = paper_two_link(table_rows)
    if table_rows != {k: tuple(map(float, v)) for k, v in PAPER_TABLE1.items()}:
        model = replace(model, description="2-DOF arm in the form of Ha & Back, Section 4, "
                        "with the parameters of this problem file")
    return model


def _links(table: _Table):
    links = table.table("links", keys=("masses", "lengths", "coms", "inertias"))
    masses_raw = _list(links.get("masses"), links.key("masses"), what="masses (one per link)")
    n = len(masses_raw)
    if not 1 <= n <= MAX_LINKS:
        raise InputError(links.key("masses"), f"expected 1 to {MAX_LINKS} links, got {n}")
    out = {}
    for key in ("masses", "lengths", "coms", "inertias"):
        out[key] = _vector(links.get(key), links.key(key), n, positive=True,
                           what="values (one per link)")
    for i in range(n):
        if out["coms"][i] > out["lengths"][i]:
            raise InputError(f"model.links.coms[{i}]", f"centre of mass {_g(out['coms'][i])} m "
                             f"lies beyond the end of link {i + 1} (length "
                             f"{_g(out['lengths'][i])} m)")
    return out


def _planar_model(table: _Table):
    links = _links(table)
    n = links["masses"].size
    gravity = _number(table.get("gravity", 9.81), table.key("gravity"), nonnegative=True)
    names = [f"{k}{i + 1}" for i in range(n) for k in ("m", "h", "J")]
    with np.errstate(all="ignore"):
        nominal = inertial_parameters(links["masses"], links["coms"], links["inertias"])
    if not np.all(np.isfinite(nominal)) or np.abs(nominal).max() > MAX_MAGNITUDE:
        raise InputError("model.links", "the inertial parameters m lc and I + m lc^2 are too "
                         "large")
    box = _planar_box(table.table("uncertainty", keys=("relative", "ranges")), names, nominal)
    actual = _planar_actual(table, links, names, box)
    mapping = {"masses": "model.links.masses", "lengths": "model.links.lengths",
               "coms": "model.links.coms", "inertias": "model.links.inertias",
               "uncertainty": "model.uncertainty", "theta_box": "model.uncertainty",
               "theta_nominal": "model.links", "theta_actual": "model.actual"}
    with _KeyPaths(mapping):
        model = planar_chain(links["masses"], links["lengths"], links["coms"], links["inertias"],
                             uncertainty=0.0, actual=actual, gravity=gravity)
        model = model.with_box(box)  # checks M > 0 on the box (check_inertia_positive)
    desc = (f"planar {n}-link chain: masses {_short(links['masses'])} kg, lengths "
            f"{_short(links['lengths'])} m, centres of mass {_short(links['coms'])} m, inertias "
            f"{_short(links['inertias'])} kg m^2")
    return replace(model, description=desc)


def _urdf_model(table: _Table, base_dir):
    """``kind = "urdf"``: a packaged ``robot`` or a ``urdf`` path (relative to the problem
    file), gravity, a payload and link scales; returns (model, the URDF's joint limits)."""
    if ("robot" in table.data) == ("urdf" in table.data):
        raise InputError("model", "give one of robot = \"NAME\" (a packaged URDF: "
                         f"{', '.join(PACKAGED_URDFS)}) or urdf = \"path/to/arm.urdf\"")
    if "robot" in table.data:
        robot = table.get("robot")
        if not isinstance(robot, str):
            raise InputError("model.robot", f"expected a string, got {_what(robot)}")
        path = packaged_urdf(robot)
        shown = f"dob-design's packaged {path.name}"
    else:
        raw = table.get("urdf")
        if not isinstance(raw, str) or not raw.strip():
            raise InputError("model.urdf", f"expected a path (string), got {_what(raw)}")
        path = Path(raw)
        shown = raw
        if not path.is_absolute() and base_dir is not None:
            path = Path(base_dir) / path
        if not path.is_file():
            raise InputError("model.urdf", f"{path}: no such URDF file")
    arm = read_urdf(path)
    gravity = (_vector(table.get("gravity"), "model.gravity", 3, what="components [m/s^2]")
               if "gravity" in table.data else np.array(GRAVITY))
    payload = None
    pt = table.table("payload", keys=("link", "mass", "com", "inertia"), required=False)
    if pt is not None:
        link = pt.get("link")
        if not isinstance(link, str):
            raise InputError("model.payload.link", f"expected a link name, got {_what(link)}")
        if link not in arm.links:
            raise InputError("model.payload.link", f"link {link!r} is not in {arm.source} "
                             f"(its links: {', '.join(arm.links)})")
        mass = _range_spec(pt.get("mass"), "model.payload.mass")
        if mass[0] <= 0:
            raise InputError("model.payload.mass", f"must stay positive, got min {_g(mass[0])}")
        com = _vector(pt.get("com", [0.0, 0.0, 0.0]), "model.payload.com", 3,
                      what="coordinates [m] in the link's frame")
        inertia = _inertia(pt.get("inertia"), "model.payload.inertia")
        payload = Payload(link, mass, com, inertia)
    scales = []
    st = table.table("scales", required=False)
    if st is not None:
        for link, spec in st.data.items():
            key = st.key(link)
            if link not in arm.links:
                raise InputError(key, f"link {link!r} is not in {arm.source} (its links: "
                                 f"{', '.join(arm.links)})")
            t = _Table(spec, key, ("mass", "inertia"))
            parts = {}
            for part in ("mass", "inertia"):
                if part in t.data:
                    parts[part] = _range_spec(t.data[part], t.key(part))
                    if parts[part][0] <= 0:
                        raise InputError(t.key(part), "a scale must stay positive, got min "
                                         f"{_g(parts[part][0])}")
            if not parts:
                raise InputError(key, "give mass and/or inertia scales")
            scales.append(LinkScale(link, **parts))
    try:
        model = urdf_arm(arm, gravity=gravity, payload=payload, scales=scales, description=(
            f"URDF arm {arm.name!r} ({arm.n} joints, {shown}), gravity "
            f"[{', '.join(f'{x:g}' for x in gravity)}] m/s^2"
            + (f", payload on {payload.link}" if payload else "")))
    except InputError as exc:  # the box checks of the model: keep the URDF's own fields
        if exc.field.startswith("theta_"):
            raise InputError("model", exc.problem) from None
        raise
    return model, arm.joint_limits()


def _inertia(value, path) -> np.ndarray:
    """A 3 x 3 inertia [kg m^2] (list of rows) or [ixx, iyy, izz, ixy, ixz, iyz]; checked to be
    physical (positive definite, triangle inequality) when the model is built."""
    if isinstance(value, list) and value and all(isinstance(r, list) for r in value):
        rows = _list(value, path, 3, "rows")
        I = np.array([_vector(r, f"{path}[{i}]", 3, what="entries per row")
                      for i, r in enumerate(rows)])
        if not np.array_equal(I, I.T):
            raise InputError(path, "the inertia matrix must be symmetric")
        return I
    v = _vector(value, path, 6, what="values [ixx, iyy, izz, ixy, ixz, iyz] [kg m^2] (or a "
                "3 x 3 list of rows)")
    return np.array([[v[0], v[3], v[4]], [v[3], v[1], v[5]], [v[4], v[5], v[2]]])


def _short(v) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"


def _planar_box(unc: _Table, names, nominal) -> np.ndarray:
    if "relative" not in unc.data and "ranges" not in unc.data:
        raise InputError(unc.path, "give relative and/or ranges (relative = 0 for a model "
                         "known exactly)")
    rel = np.zeros(nominal.size)
    spec = unc.get("relative", 0.0)
    if isinstance(spec, dict):
        t = _Table(spec, unc.key("relative"), ("default", *names))
        rel[:] = _relative(t.get("default", 0.0), t.key("default"))
        for i, nm in enumerate(names):
            if nm in spec:
                rel[i] = _relative(spec[nm], t.key(nm))
    else:
        rel[:] = _relative(spec, unc.key("relative"))
    box = np.stack([nominal * (1 - rel), nominal * (1 + rel)], axis=1)
    ranges = unc.get("ranges", None)
    if ranges is not None:
        t = _Table(ranges, unc.key("ranges"), names)
        for i, nm in enumerate(names):
            if nm not in ranges:
                continue
            path = t.key(nm)
            pair = _list(ranges[nm], path, 2, "numbers [min, max]")
            lo, hi = _number(pair[0], f"{path}[0]"), _number(pair[1], f"{path}[1]")
            if lo > hi:
                raise InputError(path, f"min {_g(lo)} is greater than max {_g(hi)}")
            if lo <= 0:
                raise InputError(f"{path}[0]", "must be positive (masses, first moments m lc "
                                 f"and inertias are positive), got {_g(lo)}")
            if not lo <= nominal[i] <= hi:
                raise InputError(path, f"the nominal {nm} = {_g(nominal[i])} (from model.links) "
                                 f"lies outside [{_g(lo)}, {_g(hi)}]")
            box[i] = lo, hi
    return box


def _relative(value, path) -> float:
    r = _number(value, path, nonnegative=True)
    if r >= 1:
        raise InputError(path, f"a relative half-width must be less than 1, got {_g(r)}")
    return r


def _planar_actual(table: _Table, links, names, box):
    act = table.table("actual", keys=("masses", "coms", "inertias"), required=False)
    if act is None:
        return None
    n = links["masses"].size
    phys = {}
    for key in ("masses", "coms", "inertias"):
        phys[key] = (_vector(act.get(key), act.key(key), n, positive=True,
                             what="values (one per link)") if key in act.data else links[key])
    for i in range(n):
        if phys["coms"][i] > links["lengths"][i]:
            raise InputError(f"model.actual.coms[{i}]", f"centre of mass {_g(phys['coms'][i])} m "
                             f"lies beyond the end of link {i + 1}")
    with np.errstate(all="ignore"):
        theta = inertial_parameters(phys["masses"], phys["coms"], phys["inertias"])
    for i, nm in enumerate(names):
        lo, hi = box[i]
        if not (np.isfinite(theta[i]) and lo <= theta[i] <= hi):
            raise InputError("model.actual", f"{nm} = {_g(theta[i])} lies outside its range "
                             f"[{_g(lo)}, {_g(hi)}] (from model.uncertainty)")
    return theta


def _joint_ranges(value, path, n, limits=None):
    """``[[lo, hi], ...]`` [rad], one pair per joint (numbers or arithmetic in pi), lo < hi;
    None (key absent) gives a full turn per joint, or ``limits`` (a URDF's joint limits), which
    a stated pair may only narrow. A pair a full turn wide or wider becomes the full turn (M is
    2 pi periodic; see :mod:`dob_design.model.joints`)."""
    if value is None:
        return None if limits is None else joint_ranges(limits, n, path)
    pairs = _list(value, path, n, "pairs [min, max] (one per joint)")
    out = []
    for i, pair in enumerate(pairs):
        key = f"{path}[{i}]"
        pair = _list(pair, key, 2, "numbers [min, max]")
        lo, hi = _number(pair[0], f"{key}[0]"), _number(pair[1], f"{key}[1]")
        if not lo < hi:
            raise InputError(key, f"min {_g(lo)} must be below max {_g(hi)}")
        if limits is not None and not (limits[i][0] <= lo and hi <= limits[i][1]):
            raise InputError(key, f"[{_g(lo)}, {_g(hi)}] is not inside the URDF's limits "
                             f"[{_g(limits[i][0])}, {_g(limits[i][1])}] of joint {i + 1}; a "
                             "problem file may only narrow them")
        out.append((lo, hi))
    return joint_ranges(out, n, path)


# ------------------------------------------------------------------------------ signals
def _signal(table: _Table, path: str, n: int, order: int):
    t = _Table(table.data, path, ("name", "joints"))
    name = t.get("name", path)
    if not isinstance(name, str) or not name.strip():
        raise InputError(t.key("name"), f"expected a non-empty string, got {_what(name)}")
    joints = _list(t.get("joints"), t.key("joints"), n, "joint tables (one per joint)")
    offset, comps = np.zeros(n), []
    for j, raw in enumerate(joints):
        jt = _Table(raw, f"{path}.joints[{j}]", ("offset", "sinusoids"))
        offset[j] = _number(jt.get("offset", 0.0), jt.key("offset"))
        sins = _list(jt.get("sinusoids", []), jt.key("sinusoids"), what="sinusoid tables")
        for k, s in enumerate(sins):
            st = _Table(s, f"{jt.key('sinusoids')}[{k}]", ("amplitude", "omega", "phase"))
            comps.append(Sinusoid(j, _number(st.get("amplitude"), st.key("amplitude")),
                                  _number(st.get("omega"), st.key("omega")),
                                  _number(st.get("phase", 0.0), st.key("phase"))))
    return sum_of_sinusoids(name.strip(), n, comps, offset=offset, order=order)


def _settings(table: _Table | None) -> dict:
    """The ``[settings]`` table: any field of :class:`~dob_design.settings.Settings` (what the
    file leaves out keeps the default); ``time_budget`` is the wall-clock safety cap [s]."""
    if table is None:
        return {}
    names = Settings.field_names()
    t = _Table(table.data, "settings", names + ("time_budget",))
    out = {}
    for key, value in t.data.items():
        field = "wall_clock_cap_s" if key == "time_budget" else key
        if field in Settings.integer_fields():
            out[field] = _integer(value, t.key(key), 0)
        else:
            out[field] = _number(value, t.key(key), positive=True)
        try:
            Settings(**{field: out[field]})
        except InputError as exc:
            raise InputError(t.key(key), exc.problem) from None
    return out


_IMPLEMENTATION_KEYS = ("rate", "q_error", "dq_error", "encoder_counts", "differentiation",
                        "torque_limits")


def _implementation(table: _Table | None, n: int) -> Implementation:
    """The ``[implementation]`` table: control rate [Hz], measurement-error bounds of q [rad]
    and dq [rad/s] (or encoder counts per turn and a differentiation scheme) and torque limits
    [N m]; each per-joint value a number (every joint) or a list of n numbers."""
    if table is None:
        return Implementation()
    t = _Table(table.data, "implementation", _IMPLEMENTATION_KEYS)

    def joints(key):
        if key not in t.data:
            return None
        value = t.data[key]
        if isinstance(value, list):
            return _vector(value, t.key(key), n, positive=True)
        return _number(value, t.key(key), positive=True)

    rate = _number(t.data["rate"], t.key("rate"), positive=True) if "rate" in t.data else None
    diff = t.data.get("differentiation")
    if diff is not None and not isinstance(diff, str):
        raise InputError(t.key("differentiation"), f"expected a string, got {_what(diff)}")
    counts = joints("encoder_counts")
    if counts is not None and not np.all(np.asarray(counts) == np.round(counts)):
        raise InputError(t.key("encoder_counts"), "expected whole numbers of counts per turn, "
                         f"got {t.data['encoder_counts']!r}")
    names = {"counts": "encoder_counts"}
    q_err, dq_err, limits = joints("q_error"), joints("dq_error"), joints("torque_limits")
    try:
        return Implementation(rate=rate, q_error=q_err, dq_error=dq_err, torque_limits=limits,
                              counts=counts, differentiation=diff).validated(n)
    except InputError as exc:
        raise InputError(t.key(names.get(exc.field, exc.field)), exc.problem) from None


# ------------------------------------------------------------------------------ the paper
def _paper_difference(problem: Problem) -> str | None:
    """The first key in which ``problem`` differs from the paper's example (eps, Gamma and the
    settings may differ, as for ``paper_problem(eps, gamma)``), or None."""
    ref = paper_problem()
    m, r = problem.model, ref.model
    if m.name != r.name:
        return "model.kind"
    if problem.observer_init != ref.observer_init:
        return "controller.observer_init"
    if not np.array_equal(problem.joint_ranges, ref.joint_ranges):
        return "model.joint_ranges"
    for i, nm in enumerate(r.theta_names):
        if not (np.array_equal(m.theta_box[i], r.theta_box[i])
                and m.theta_nominal[i] == r.theta_nominal[i]
                and m.theta_actual[i] == r.theta_actual[i]):
            return f"model.parameters.{nm}"
    for key, a, b in (("controller.Kp", problem.Kp, ref.Kp), ("controller.Kd", problem.Kd, ref.Kd),
                      ("initial.q0", problem.q0, ref.q0), ("initial.dq0", problem.dq0, ref.dq0)):
        if not np.array_equal(a, b):
            return key
    for key, a, b in (("reference", problem.reference, ref.reference),
                      ("disturbance", problem.disturbance, ref.disturbance)):
        if a.components != b.components or tuple(a.offset) != tuple(b.offset):
            return key
    return None


def is_paper_example(problem: Problem) -> bool:
    """True when ``problem`` is the paper's Section 4 example (any eps and Gamma)."""
    return problem.model.name == "paper-2dof" and _paper_difference(problem) is None


# ------------------------------------------------------------------------------ describe
def _theta_unit(name: str) -> str:
    if name in _PAPER_UNITS:
        return _PAPER_UNITS[name]
    if name.startswith("s_"):
        return "(scale)"
    return {"m": "kg", "h": "kg m", "J": "kg m^2"}.get(name[:1], "")


def _matrix_text(a: np.ndarray) -> str:
    n = a.shape[0]
    if np.array_equal(a, a[0, 0] * np.eye(n)):
        return f"{a[0, 0]:g} I"
    if np.array_equal(a, np.diag(np.diag(a))):
        return "diag(" + ", ".join(f"{v:g}" for v in np.diag(a)) + ")"
    return "[" + "; ".join(", ".join(f"{v:g}" for v in row) for row in a) + "]"


def _signal_lines(signal, unit: str) -> list[str]:
    lines = []
    for j in range(signal.n):
        terms = [f"{signal.offset[j]:.6g}"] if signal.offset and signal.offset[j] != 0 else []
        for c in signal.components:
            if c.joint == j:
                phase = f" + {c.phase:.6g}" if c.phase > 0 else (
                    f" - {-c.phase:.6g}" if c.phase < 0 else "")
                terms.append(f"{c.amplitude:.6g} sin({c.omega:.6g} t{phase})")
        lines.append(f"    joint {j + 1}: " + (" + ".join(terms) if terms else "0") + f" [{unit}]")
    return lines


def _joint_range_line(problem: Problem) -> str:
    r, full = problem.joint_ranges, is_full_turn(problem.joint_ranges)
    if full.all():
        return (f"  joint ranges: a full turn per joint, [-pi - {FULL_TURN_MARGIN:g}, pi + "
                f"{FULL_TURN_MARGIN:g}] rad (kappa1, kappa3, ||M^-1 M_bar||, Assumption 1 "
                "are taken over them)")
    parts = [f"q{i + 1} in " + ("a full turn" if full[i] else f"[{r[i, 0]:.6g}, {r[i, 1]:.6g}]")
             for i in range(r.shape[0])]
    return ("  joint ranges [rad]: " + ", ".join(parts) + " (kappa1, kappa3, ||M^-1 M_bar||, "
            "Assumption 1 are taken over them; tune checks that the level set stays inside)")


def _implementation_line(impl: Implementation) -> str:
    parts = []
    if impl.rate is not None:
        parts.append(f"control rate {impl.rate:g} Hz")
    if impl.counts is not None:
        parts.append(f"encoders {_short(impl.counts)} counts per turn")
    for name, v, unit in (("|q - q_meas|", impl.q_error, "rad"),
                          ("|dq - dq_meas|", impl.dq_error, "rad/s"),
                          ("torque limits", impl.torque_limits, "N m")):
        if v is not None:
            parts.append(f"{name} <= {_short(v)} {unit}" if name[0] == "|" else
                         f"{name} {_short(v)} {unit}")
    assumed = impl.assumptions()
    text = "implementation: " + ("; ".join(parts) if parts else "none stated")
    return text + ("" if not assumed else "; the design assumes " + ", ".join(assumed))


def describe(problem: Problem) -> str:
    """What a problem states, in plain text: model, box, gains, signals, initial condition, eps."""
    m = problem.model
    out = [f"problem {problem.name!r}: {m.n}-DOF model {m.name!r}", f"  {m.description}"]
    free = int(np.sum(m.theta_box[:, 0] < m.theta_box[:, 1]))
    out.append(f"  parameters theta ({free} of {m.n_theta} uncertain):")
    out.append(f"    {'name':6} {'min':>11} {'nominal':>11} {'max':>11} {'actual':>11}  unit")
    for i, nm in enumerate(m.theta_names):
        lo, hi = m.theta_box[i]
        out.append(f"    {nm:6} {lo:11.5g} {m.theta_nominal[i]:11.5g} {hi:11.5g} "
                   f"{m.theta_actual[i]:11.5g}  {_theta_unit(nm)}")
    out.append(_joint_range_line(problem))
    out.append(f"controller (simplified DOB (21)-(22)): Kp = {_matrix_text(problem.Kp)} [1/s^2], "
               f"Kd = {_matrix_text(problem.Kd)} [1/s], Gamma = {_matrix_text(problem.gamma)} "
               "[1/s] (observer bandwidth Gamma/mu)")
    ref, dist = problem.reference, problem.disturbance
    rb, db = ref.amplitude_bounds(), dist.amplitude_bounds()
    period = (None if ref.period is None or dist.period is None
              else common_period([c.omega for c in ref.components + dist.components]))
    out.append(f"reference q_r(t) {ref.name!r}:")
    out.extend(_signal_lines(ref, "rad"))
    if rb is not None:
        out.append(f"    bounds: ||q_r|| <= {rb[0]:.4g} rad, ||dq_r|| <= {rb[1]:.4g} rad/s, "
                   f"||ddq_r|| <= {rb[2]:.4g} rad/s^2, ||q_r^(3)|| <= {rb[3]:.4g} rad/s^3")
    out.append(f"disturbance tau_d(t) {dist.name!r}:")
    out.extend(_signal_lines(dist, "N m"))
    if db is not None:
        out.append(f"    bounds: ||tau_d|| <= {db[0]:.4g} N m, ||dtau_d/dt|| <= {db[1]:.4g} N m/s")
    out.append("  common period: " + (f"{period:.6g} s" if period else
               "constant signals" if period == 0 else
               "none (incommensurate frequencies: kappa2 cannot be certified)"))
    qr = ref(0.0)
    e0 = np.concatenate([qr[0] - problem.q0, qr[1] - problem.dq0])
    out.append(f"initial condition: q0 = {_short(problem.q0)} rad, dq0 = {_short(problem.dq0)} "
               f"rad/s, ||e(0)|| = {np.linalg.norm(e0):.4g}")
    out.append(f"tolerance: eps = {problem.eps:g} rad (limsup ||q_r - q|| <= eps)")
    out.append(_implementation_line(problem.implementation))
    from .validation import VALIDATION_VERTICES  # describing only; parsing does not need it

    s = Settings(**problem.settings)
    vertices = 2**free
    shown = (f"{vertices} box vertices" if vertices <= VALIDATION_VERTICES else
             f"{VALIDATION_VERTICES} of the {vertices} box vertices (seeded subset)")
    out.append(f"settings: samples {s.samples}, seed {s.seed}, kappa2 budget "
               f"{s.kappa2_boxes} boxes at gap {s.kappa2_rtol:g}, wall-clock cap "
               f"{s.wall_clock_cap_s:g} s; validation simulates {shown} + actual + nominal + "
               f"the worst cases of the bounds + {s.random_plants} random plants")
    with np.errstate(all="ignore"):  # a note on absurd numbers must not fail the description
        out.extend(_notes(problem, vertices))
    return "\n".join(out)


def _notes(problem: Problem, vertices: int) -> list[str]:
    notes = []
    m = problem.model
    if problem.name == "paper-2dof":
        notes.append("note: this is the paper's Section 4 example; tune audits its published "
                     "constants")
    names = m.theta_names
    n = m.n
    if names == tuple(f"{k}{i + 1}" for i in range(n) for k in ("m", "h", "J")):
        # I_i = J_i - h_i^2 / m_i >= 0 is physical; the box is a box in (m, h, J), not in I.
        for i in range(n):
            mlo = m.theta_box[3 * i, 0]
            hhi = m.theta_box[3 * i + 1, 1]
            jlo = m.theta_box[3 * i + 2, 0]
            if jlo - hhi**2 / mlo < 0:
                notes.append(f"note: at a corner of the box link {i + 1} has I = J - h^2/m = "
                             f"{jlo - hhi**2 / mlo:.3g} kg m^2 < 0 (not physical); M(q) was "
                             "still found positive definite at every vertex sampled")
    if vertices > 64:
        notes.append(f"note: {vertices} box vertices multiply the cost of kappa2 and of the "
                     "matrix constants; fix parameters that are known (relative = 0)")
    return notes
