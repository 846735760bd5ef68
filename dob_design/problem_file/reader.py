"""Reading a problem file: its TOML checked against the declared schema, then every value read
into a :class:`~dob_design.problem.Problem` (the model of its kind, gains, signals, initial
condition, settings, implementation), each mistake one line naming its key path."""

from __future__ import annotations

from dataclasses import replace
from importlib import resources
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..implementation import Implementation
from ..model import PAPER_TABLE1, inertial_parameters, paper_two_link, planar_chain
from ..model.joints import joint_ranges
from ..model.urdf import (GRAVITY, PACKAGED_URDFS, LinkScale, Payload, packaged_urdf, read_urdf,
                          urdf_arm)
from ..problem import Problem
from ..settings import Settings
from ..signals import Sinusoid, sum_of_sinusoids
from .describe import paper_difference
from .document import (MAX_MAGNITUDE, Table, check_document, num_text, read_gain, read_integer,
                       read_list, read_number, read_range, read_vector, short)

try:  # tomllib is in the standard library from Python 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10 with the tomli backport
    import tomli as tomllib

__all__ = ["load_problem", "problem_from_dict", "default_toml", "example_toml", "EXAMPLES",
           "MAX_LINKS"]

#: Templates shipped in ``dob_design/problems``: example name -> file name.
EXAMPLES = {"paper-2dof": "default.toml", "planar-3link": "planar-3link.toml",
            "planar-3link-vertical": "planar-3link-vertical.toml", "ur5": "ur5.toml",
            "panda": "panda.toml"}


#: Planar chains beyond this many links make the symbolic model and the bounds impractical.
MAX_LINKS = 6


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
    check_document(data)  # keys, required keys and kinds of values: the declared schema
    top = Table(data, "")
    name = top.get("name", default_name)
    model_table = top.table("model")
    model, kind, limits = _model(model_table, base_dir)
    n = model.n
    joint_ranges = _joint_ranges(model_table.data.get("joint_ranges"), "model.joint_ranges", n,
                                 limits)
    ctrl = top.table("controller")
    Kp = read_gain(ctrl.get("Kp"), "controller.Kp", n)
    Kd = read_gain(ctrl.get("Kd"), "controller.Kd", n)
    gamma = read_gain(ctrl.get("gamma"), "controller.gamma", n)
    observer_init = ctrl.get("observer_init", "zero")
    reference = _signal(top.table("reference"), "reference", n, order=3)
    dist_table = top.table("disturbance", required=False)
    disturbance = (sum_of_sinusoids("none", n, [], order=1) if dist_table is None
                   else _signal(dist_table, "disturbance", n, order=1))
    init = top.table("initial")
    q0 = read_vector(init.get("q0"), "initial.q0", n)
    dq0 = read_vector(init.get("dq0"), "initial.dq0", n)
    eps = read_number(top.get("eps"), "eps", positive=True)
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
        differs = paper_difference(problem)
        if differs is not None:
            raise InputError("name", "'paper-2dof' names the paper's example and turns on the "
                             f"paper audit, but {differs} differs from it; choose another name")
    return problem


def _model(table: Table, base_dir=None):
    """(model, kind, joint limits or None): the limits bound ``model.joint_ranges``."""
    kind = table.get("kind")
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


def _paper_model(table: Table):
    params = table.table("parameters")
    rows = {}
    for name in PAPER_TABLE1:
        rows[name] = read_range(params.get(name), params.key(name))
    # M(q) > 0 for all q iff a3 > 0 and a3 (a1 - a3) - a2^2 cos^2 q2 > 0, worst at cos^2 q2 = 1;
    # that is linear in a1 and concave in a2 and a3, so over the box it is smallest at a corner.
    def det(a1, a2, a3):
        return a3 * (a1 - a3) - a2**2

    nom = {k: v[1] for k, v in rows.items()}
    if not (nom["a3"] > 0 and det(nom["a1"], nom["a2"], nom["a3"]) > 0):
        raise InputError("model.parameters", "the nominal inertia matrix M(q) is not positive "
                         "definite (needs a3 > 0 and a3 (a1 - a3) > a2^2; got "
                         f"a1 = {num_text(nom['a1'])}, a2 = {num_text(nom['a2'])}, a3 = {num_text(nom['a3'])})")
    for a1 in (rows["a1"][0], rows["a1"][2]):
        for a2 in (rows["a2"][0], rows["a2"][2]):
            for a3 in (rows["a3"][0], rows["a3"][2]):
                if not (a3 > 0 and det(a1, a2, a3) > 0):
                    raise InputError("model.parameters", "the inertia matrix M(q, theta) is not "
                                     "positive definite at the range corner a1 = "
                                     f"{num_text(a1)}, a2 = {num_text(a2)}, a3 = {num_text(a3)} (needs a3 > 0 "
                                     "and a3 (a1 - a3) > a2^2 over the ranges); narrow them")
    table_rows = {k: (lo, nomv, hi, act) for k, (lo, nomv, hi, act) in rows.items()}
    with _KeyPaths({"theta_box": "model.parameters", "theta_nominal": "model.parameters",
                     "theta_actual": "model.parameters"}):
        model = paper_two_link(table_rows)
    if table_rows != {k: tuple(map(float, v)) for k, v in PAPER_TABLE1.items()}:
        model = replace(model, description="2-DOF arm in the form of Ha & Back, Section 4, "
                        "with the parameters of this problem file")
    return model


def _links(table: Table):
    links = table.table("links")
    masses_raw = read_list(links.get("masses"), links.key("masses"), what="masses (one per link)")
    n = len(masses_raw)
    if not 1 <= n <= MAX_LINKS:
        raise InputError(links.key("masses"), f"expected 1 to {MAX_LINKS} links, got {n}")
    out = {}
    for key in ("masses", "lengths", "coms", "inertias"):
        out[key] = read_vector(links.get(key), links.key(key), n, positive=True,
                           what="values (one per link)")
    for i in range(n):
        if out["coms"][i] > out["lengths"][i]:
            raise InputError(f"model.links.coms[{i}]", f"centre of mass {num_text(out['coms'][i])} m "
                             f"lies beyond the end of link {i + 1} (length "
                             f"{num_text(out['lengths'][i])} m)")
    return out


def _planar_model(table: Table):
    links = _links(table)
    n = links["masses"].size
    gravity = read_number(table.get("gravity", 9.81), table.key("gravity"), nonnegative=True)
    names = [f"{k}{i + 1}" for i in range(n) for k in ("m", "h", "J")]
    with np.errstate(all="ignore"):
        nominal = inertial_parameters(links["masses"], links["coms"], links["inertias"])
    if not np.all(np.isfinite(nominal)) or np.abs(nominal).max() > MAX_MAGNITUDE:
        raise InputError("model.links", "the inertial parameters m lc and I + m lc^2 are too "
                         "large")
    box = _planar_box(table.table("uncertainty"), names, nominal)
    actual = _planar_actual(table, links, names, box)
    mapping = {"masses": "model.links.masses", "lengths": "model.links.lengths",
               "coms": "model.links.coms", "inertias": "model.links.inertias",
               "uncertainty": "model.uncertainty", "theta_box": "model.uncertainty",
               "theta_nominal": "model.links", "theta_actual": "model.actual"}
    with _KeyPaths(mapping):
        model = planar_chain(links["masses"], links["lengths"], links["coms"], links["inertias"],
                             uncertainty=0.0, actual=actual, gravity=gravity)
        model = model.with_box(box)  # checks M > 0 on the box (check_inertia_positive)
    desc = (f"planar {n}-link chain: masses {short(links['masses'])} kg, lengths "
            f"{short(links['lengths'])} m, centres of mass {short(links['coms'])} m, inertias "
            f"{short(links['inertias'])} kg m^2")
    return replace(model, description=desc)


def _urdf_model(table: Table, base_dir):
    """``kind = "urdf"``: a packaged ``robot`` or a ``urdf`` path (relative to the problem
    file), gravity, a payload and link scales; returns (model, the URDF's joint limits)."""
    if ("robot" in table.data) == ("urdf" in table.data):
        raise InputError("model", "give one of robot = \"NAME\" (a packaged URDF: "
                         f"{', '.join(PACKAGED_URDFS)}) or urdf = \"path/to/arm.urdf\"")
    if "robot" in table.data:
        robot = table.get("robot")
        path = packaged_urdf(robot)
        shown = f"dob-design's packaged {path.name}"
    else:
        raw = table.get("urdf")
        path = Path(raw)
        shown = raw
        if not path.is_absolute() and base_dir is not None:
            path = Path(base_dir) / path
        if not path.is_file():
            raise InputError("model.urdf", f"{path}: no such URDF file")
    arm = read_urdf(path)
    gravity = (read_vector(table.get("gravity"), "model.gravity", 3, what="components [m/s^2]")
               if "gravity" in table.data else np.array(GRAVITY))
    payload = None
    pt = table.table("payload", required=False)
    if pt is not None:
        link = pt.get("link")
        if link not in arm.links:
            raise InputError("model.payload.link", f"link {link!r} is not in {arm.source} "
                             f"(its links: {', '.join(arm.links)})")
        mass = read_range(pt.get("mass"), "model.payload.mass")
        if mass[0] <= 0:
            raise InputError("model.payload.mass", f"must stay positive, got min {num_text(mass[0])}")
        com = read_vector(pt.get("com", [0.0, 0.0, 0.0]), "model.payload.com", 3,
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
            t = Table(spec, key)
            parts = {}
            for part in ("mass", "inertia"):
                if part in t.data:
                    parts[part] = read_range(t.data[part], t.key(part))
                    if parts[part][0] <= 0:
                        raise InputError(t.key(part), "a scale must stay positive, got min "
                                         f"{num_text(parts[part][0])}")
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
        rows = read_list(value, path, 3, "rows")
        I = np.array([read_vector(r, f"{path}[{i}]", 3, what="entries per row")
                      for i, r in enumerate(rows)])
        if not np.array_equal(I, I.T):
            raise InputError(path, "the inertia matrix must be symmetric")
        return I
    v = read_vector(value, path, 6, what="values [ixx, iyy, izz, ixy, ixz, iyz] [kg m^2] (or a "
                "3 x 3 list of rows)")
    return np.array([[v[0], v[3], v[4]], [v[3], v[1], v[5]], [v[4], v[5], v[2]]])


def _planar_box(unc: Table, names, nominal) -> np.ndarray:
    if "relative" not in unc.data and "ranges" not in unc.data:
        raise InputError(unc.path, "give relative and/or ranges (relative = 0 for a model "
                         "known exactly)")
    rel = np.zeros(nominal.size)
    spec = unc.get("relative", 0.0)
    if isinstance(spec, dict):
        t = Table(spec, unc.key("relative"), ("default", *names))
        rel[:] = _relative(t.get("default", 0.0), t.key("default"))
        for i, nm in enumerate(names):
            if nm in spec:
                rel[i] = _relative(spec[nm], t.key(nm))
    else:
        rel[:] = _relative(spec, unc.key("relative"))
    box = np.stack([nominal * (1 - rel), nominal * (1 + rel)], axis=1)
    ranges = unc.get("ranges", None)
    if ranges is not None:
        t = Table(ranges, unc.key("ranges"), names)
        for i, nm in enumerate(names):
            if nm not in ranges:
                continue
            path = t.key(nm)
            pair = read_list(ranges[nm], path, 2, "numbers [min, max]")
            lo, hi = read_number(pair[0], f"{path}[0]"), read_number(pair[1], f"{path}[1]")
            if lo > hi:
                raise InputError(path, f"min {num_text(lo)} is greater than max {num_text(hi)}")
            if lo <= 0:
                raise InputError(f"{path}[0]", "must be positive (masses, first moments m lc "
                                 f"and inertias are positive), got {num_text(lo)}")
            if not lo <= nominal[i] <= hi:
                raise InputError(path, f"the nominal {nm} = {num_text(nominal[i])} (from model.links) "
                                 f"lies outside [{num_text(lo)}, {num_text(hi)}]")
            box[i] = lo, hi
    return box


def _relative(value, path) -> float:
    r = read_number(value, path, nonnegative=True)
    if r >= 1:
        raise InputError(path, f"a relative half-width must be less than 1, got {num_text(r)}")
    return r


def _planar_actual(table: Table, links, names, box):
    act = table.table("actual", required=False)
    if act is None:
        return None
    n = links["masses"].size
    phys = {}
    for key in ("masses", "coms", "inertias"):
        phys[key] = (read_vector(act.get(key), act.key(key), n, positive=True,
                             what="values (one per link)") if key in act.data else links[key])
    for i in range(n):
        if phys["coms"][i] > links["lengths"][i]:
            raise InputError(f"model.actual.coms[{i}]", f"centre of mass {num_text(phys['coms'][i])} m "
                             f"lies beyond the end of link {i + 1}")
    with np.errstate(all="ignore"):
        theta = inertial_parameters(phys["masses"], phys["coms"], phys["inertias"])
    for i, nm in enumerate(names):
        lo, hi = box[i]
        if not (np.isfinite(theta[i]) and lo <= theta[i] <= hi):
            raise InputError("model.actual", f"{nm} = {num_text(theta[i])} lies outside its range "
                             f"[{num_text(lo)}, {num_text(hi)}] (from model.uncertainty)")
    return theta


def _joint_ranges(value, path, n, limits=None):
    """``[[lo, hi], ...]`` [rad], one pair per joint (numbers or arithmetic in pi), lo < hi;
    None (key absent) gives a full turn per joint, or ``limits`` (a URDF's joint limits), which
    a stated pair may only narrow. A pair a full turn wide or wider becomes the full turn (M is
    2 pi periodic; see :mod:`dob_design.model.joints`)."""
    if value is None:
        return None if limits is None else joint_ranges(limits, n, path)
    pairs = read_list(value, path, n, "pairs [min, max] (one per joint)")
    out = []
    for i, pair in enumerate(pairs):
        key = f"{path}[{i}]"
        pair = read_list(pair, key, 2, "numbers [min, max]")
        lo, hi = read_number(pair[0], f"{key}[0]"), read_number(pair[1], f"{key}[1]")
        if not lo < hi:
            raise InputError(key, f"min {num_text(lo)} must be below max {num_text(hi)}")
        if limits is not None and not (limits[i][0] <= lo and hi <= limits[i][1]):
            raise InputError(key, f"[{num_text(lo)}, {num_text(hi)}] is not inside the URDF's limits "
                             f"[{num_text(limits[i][0])}, {num_text(limits[i][1])}] of joint {i + 1}; a "
                             "problem file may only narrow them")
        out.append((lo, hi))
    return joint_ranges(out, n, path)


# ------------------------------------------------------------------------------ signals
def _signal(table: Table, path: str, n: int, order: int):
    t = table
    name = t.get("name", path)
    joints = read_list(t.get("joints"), t.key("joints"), n, "joint tables (one per joint)")
    offset, comps = np.zeros(n), []
    for j, raw in enumerate(joints):
        jt = Table(raw, f"{path}.joints[{j}]")
        offset[j] = read_number(jt.get("offset", 0.0), jt.key("offset"))
        sins = read_list(jt.get("sinusoids", []), jt.key("sinusoids"), what="sinusoid tables")
        for k, s in enumerate(sins):
            st = Table(s, f"{jt.key('sinusoids')}[{k}]")
            comps.append(Sinusoid(j, read_number(st.get("amplitude"), st.key("amplitude")),
                                  read_number(st.get("omega"), st.key("omega")),
                                  read_number(st.get("phase", 0.0), st.key("phase"))))
    return sum_of_sinusoids(name.strip(), n, comps, offset=offset, order=order)


def _settings(table: Table | None) -> dict:
    """The ``[settings]`` table: any field of :class:`~dob_design.settings.Settings` (what the
    file leaves out keeps the default); ``time_budget`` is the wall-clock safety cap [s]."""
    if table is None:
        return {}
    t = table
    out = {}
    for key, value in t.data.items():
        field = "wall_clock_cap_s" if key == "time_budget" else key
        if field in Settings.integer_fields():
            out[field] = read_integer(value, t.key(key), 0)
        elif field in Settings.text_fields():
            if not isinstance(value, str):
                raise InputError(t.key(key), f"expected a string, got {value!r}")
            out[field] = value
        elif field in Settings.flag_fields():
            if not isinstance(value, bool):
                raise InputError(t.key(key), f"expected true or false, got {value!r}")
            out[field] = value
        else:
            out[field] = read_number(value, t.key(key), positive=True)
        try:
            Settings(**{field: out[field]})
        except InputError as exc:
            raise InputError(t.key(key), exc.problem) from None
    return out


def _implementation(table: Table | None, n: int) -> Implementation:
    """The ``[implementation]`` table: control rate [Hz], measurement-error bounds of q [rad]
    and dq [rad/s] (or encoder counts per turn and a differentiation scheme) and torque limits
    [N m]; each per-joint value a number (every joint) or a list of n numbers."""
    if table is None:
        return Implementation()
    t = table

    def joints(key):
        if key not in t.data:
            return None
        value = t.data[key]
        if isinstance(value, list):
            return read_vector(value, t.key(key), n, positive=True)
        return read_number(value, t.key(key), positive=True)

    rate = read_number(t.data["rate"], t.key("rate"), positive=True) if "rate" in t.data else None
    diff = t.data.get("differentiation")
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
