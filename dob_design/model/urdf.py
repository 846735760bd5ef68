"""URDF arms: M(q, theta), C(q, dq, theta), G(q, theta) of a fixed-base arm read from a URDF file.

The rigid-body algorithms are adam-robotics' (``adam.casadi.KinDynComputations``, CasADi SX):
its composite-rigid-body M and its RNEA gravity torque give the nominal arm. The uncertain
parameters enter linearly, as the dynamics are linear in the inertial parameters:

* a payload rigidly attached to a named link, of mass ``m_payload`` with a known centre of mass
  and a known inertia per unit mass (a body of unknown mass but known shape and density
  distribution), adds ``m_payload`` times the dynamics of a 1 kg payload;
* per link, a mass scale ``s_m_<link>`` (mass with the centre of mass fixed: mass, first moment
  and the parallel-axis part) and an inertia scale ``s_I_<link>`` (the inertia about the centre
  of mass) add ``(s - 1)`` times that part of the link's dynamics.

Each part is computed by adam on the same URDF carrying that part's inertia alone. C follows
from M by its Christoffel symbols (:func:`~dob_design.model.planar.christoffel_C`), so
dM/dt - 2 C is skew-symmetric and C is linear in theta too; N = C dq + G is adam's RNEA (equal,
and far smaller an expression). Joint types: revolute and
continuous joints are the joints q; fixed joints merge their links into the parent.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import InputError
from .joints import full_turn
from .manipulator import Manipulator
from .planar import christoffel_C

__all__ = ["UrdfArm", "UrdfLink", "UrdfJoint", "Payload", "LinkScale", "read_urdf",
           "packaged_urdf", "PACKAGED_URDFS", "urdf_arm", "SUPPORTED_JOINT_TYPES",
           "check_physical_inertia", "GRAVITY"]

#: Joint types a URDF may use: the first two are joints q, fixed joints merge links.
SUPPORTED_JOINT_TYPES = ("revolute", "continuous", "fixed")

#: URDFs shipped with dob-design (``dob_design/problems/urdf``): name -> file name.
PACKAGED_URDFS = {"ur5": "ur5.urdf", "panda": "panda.urdf"}

#: Default gravity [m/s^2], along -z of the base frame.
GRAVITY = (0.0, 0.0, -9.81)


@dataclass(frozen=True)
class UrdfLink:
    """A link's inertial data in its own frame: mass [kg], centre of mass c [m], inertia about
    the centre of mass [kg m^2] (3 x 3, rotated from the URDF's inertial origin)."""

    name: str
    mass: float
    com: np.ndarray
    inertia: np.ndarray


@dataclass(frozen=True)
class UrdfJoint:
    name: str
    type: str
    parent: str
    child: str
    lower: float | None = None
    upper: float | None = None


@dataclass(frozen=True)
class UrdfArm:
    """A parsed URDF: its text, links (name -> :class:`UrdfLink`, or None without inertial
    data) and the joints q in chain order from the root."""

    source: str
    name: str
    text: str
    links: dict = field(repr=False)
    joints: tuple = ()
    root: str = ""

    @property
    def n(self) -> int:
        return len(self.joints)

    def joint_limits(self) -> np.ndarray:
        """(n, 2) ranges [rad] from the URDF: a full turn for continuous joints."""
        out = full_turn(self.n)
        for i, j in enumerate(self.joints):
            if j.type == "revolute":
                out[i] = j.lower, j.upper
        return out


@dataclass(frozen=True)
class Payload:
    """A rigid payload on ``link``: mass range [kg] (min, nominal, max, actual), centre of mass
    [m] and inertia about it at the nominal mass [kg m^2], both in the link's frame."""

    link: str
    mass: tuple
    com: np.ndarray
    inertia: np.ndarray


@dataclass(frozen=True)
class LinkScale:
    """Uncertain scales of one link's inertial data, each (min, nominal, max, actual) or None:
    ``mass`` scales mass, first moment and parallel-axis inertia (centre of mass fixed),
    ``inertia`` the inertia about the centre of mass."""

    link: str
    mass: tuple | None = None
    inertia: tuple | None = None


# ------------------------------------------------------------------------------ reading
def packaged_urdf(name: str) -> Path:
    """Path of a URDF shipped with dob-design (see :data:`PACKAGED_URDFS`)."""
    if name not in PACKAGED_URDFS:
        raise InputError("model.robot", f"unknown robot {name!r}; the packaged URDFs are "
                         f"{', '.join(PACKAGED_URDFS)} (or give urdf = \"path/to/arm.urdf\")")
    return Path(str(resources.files("dob_design") / "problems" / "urdf" / PACKAGED_URDFS[name]))


def _floats(text, count, where, default=None):
    if text is None:
        if default is None:
            raise InputError(where, "missing")
        return np.array(default, dtype=float)
    try:
        v = np.array([float(x) for x in text.split()])
    except ValueError:
        raise InputError(where, f"expected {count} numbers, got {text!r}") from None
    if v.size != count or not np.all(np.isfinite(v)):
        raise InputError(where, f"expected {count} finite numbers, got {text!r}")
    return v


def _rpy(r):
    """Rotation matrix of URDF roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = (math.cos(r[0]), math.sin(r[0]), math.cos(r[1]), math.sin(r[1]),
                              math.cos(r[2]), math.sin(r[2]))
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def check_physical_inertia(inertia, where: str, mass: float | None = None) -> np.ndarray:
    """A physical inertia about the centre of mass: symmetric, positive definite, and its
    principal moments satisfy the triangle inequality I_a + I_b >= I_c. Returns the matrix;
    raises :class:`~dob_design.errors.InputError` naming ``where``."""
    I = np.asarray(inertia, dtype=float)
    if mass is not None and not (math.isfinite(mass) and mass > 0):
        raise InputError(where, f"the mass must be a positive number, got {mass!r}")
    if I.shape != (3, 3) or not np.all(np.isfinite(I)):
        raise InputError(where, "the inertia must be a finite 3 x 3 matrix")
    w = np.linalg.eigvalsh((I + I.T) / 2)
    if w[0] <= 0:
        raise InputError(where, "the inertia is not positive definite (principal moments "
                         + ", ".join(f"{x:.6g}" for x in w) + " kg m^2)")
    tol = 1e-12 * w[2]
    if w[0] + w[1] < w[2] - tol:
        raise InputError(where, "the inertia breaks the triangle inequality of its principal "
                         f"moments: {w[0]:.6g} + {w[1]:.6g} < {w[2]:.6g} kg m^2 (no rigid body "
                         "has it)")
    return (I + I.T) / 2


def _inertia_from_attrs(el, where):
    keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    vals = {}
    for k in keys:
        try:
            vals[k] = float(el.get(k, "0"))
        except ValueError:
            raise InputError(where, f"{k} = {el.get(k)!r} is not a number") from None
    return np.array([[vals["ixx"], vals["ixy"], vals["ixz"]],
                     [vals["ixy"], vals["iyy"], vals["iyz"]],
                     [vals["ixz"], vals["iyz"], vals["izz"]]])


def read_urdf(path) -> UrdfArm:
    """Read and check a URDF: links, their inertial data, joints and the chain of joints q.

    Raises
    ------
    InputError
        Naming the file and the element: the file does not parse, a joint type is not one of
        :data:`SUPPORTED_JOINT_TYPES`, a joint names a missing link, an inertia is not physical,
        the links do not form one tree.
    """
    path = Path(path)
    src = str(path)
    if not path.is_file():
        raise InputError(src, "no such URDF file" if not path.exists() else "not a file")
    try:
        text = path.read_text(encoding="utf-8")
        root = ET.fromstring(text)
    except (ET.ParseError, UnicodeDecodeError) as exc:
        raise InputError(src, f"not a valid URDF (XML does not parse: {exc})") from None
    except OSError as exc:
        raise InputError(src, f"cannot be read ({exc.strerror})") from None
    if root.tag != "robot":
        raise InputError(src, f"not a valid URDF (root element <{root.tag}>, expected <robot>)")
    links = {}
    for el in root.findall("link"):
        name = el.get("name")
        if not name:
            raise InputError(src, "a <link> has no name")
        where = f"{src}: link {name!r}"
        if name in links:
            raise InputError(where, "defined twice")
        inert = el.find("inertial")
        if inert is None:
            links[name] = None
            continue
        m_el = inert.find("mass")
        try:
            mass = float(m_el.get("value")) if m_el is not None else math.nan
        except (TypeError, ValueError):
            mass = math.nan
        if not (math.isfinite(mass) and mass > 0):
            raise InputError(where, "its <inertial> needs <mass value> > 0")
        o = inert.find("origin")
        xyz = _floats(o.get("xyz") if o is not None else None, 3, f"{where} origin xyz", [0, 0, 0])
        rpy = _floats(o.get("rpy") if o is not None else None, 3, f"{where} origin rpy", [0, 0, 0])
        i_el = inert.find("inertia")
        if i_el is None:
            raise InputError(where, "its <inertial> has no <inertia>")
        R = _rpy(rpy)
        I = check_physical_inertia(_inertia_from_attrs(i_el, where), where)
        links[name] = UrdfLink(name, mass, xyz, R @ I @ R.T)
    joints, children = [], {}
    for el in root.findall("joint"):
        name = el.get("name") or "?"
        where = f"{src}: joint {name!r}"
        kind = el.get("type")
        if kind not in SUPPORTED_JOINT_TYPES:
            raise InputError(where, f"joint type {kind!r} is not supported (supported: "
                             f"{', '.join(SUPPORTED_JOINT_TYPES)})")
        p_el, c_el = el.find("parent"), el.find("child")
        parent = p_el.get("link") if p_el is not None else None
        child = c_el.get("link") if c_el is not None else None
        for role, ln in (("parent", parent), ("child", child)):
            if ln not in links:
                raise InputError(where, f"its {role} link {ln!r} is not a <link> of the file")
        if child in children:
            raise InputError(where, f"link {child!r} has two parent joints")
        lower = upper = None
        if kind == "revolute":
            lim = el.find("limit")
            try:
                lower, upper = float(lim.get("lower")), float(lim.get("upper"))
            except (AttributeError, TypeError, ValueError):
                raise InputError(where, "a revolute joint needs <limit lower upper> [rad] "
                                 "(use type continuous for a joint without limits)") from None
            if not (math.isfinite(lower) and math.isfinite(upper) and lower < upper):
                raise InputError(where, f"limit lower {lower:g} must be below upper {upper:g}")
        if kind != "fixed":
            axis = el.find("axis")
            ax = _floats(axis.get("xyz") if axis is not None else None, 3, f"{where} axis",
                         [1, 0, 0])
            if np.linalg.norm(ax) == 0:
                raise InputError(where, "its axis is the zero vector")
        j = UrdfJoint(name, kind, parent, child, lower, upper)
        joints.append(j)
        children[child] = j
    roots = [ln for ln in links if ln not in children]
    if len(roots) != 1:
        raise InputError(src, "the links must form one tree with one root; roots: "
                         + ", ".join(repr(r) for r in roots))
    by_parent = {}
    for j in joints:
        by_parent.setdefault(j.parent, []).append(j)
    q_joints, seen, stack = [], {roots[0]}, [roots[0]]
    while stack:  # depth first from the root, children in the file's order
        ln = stack.pop()
        for j in reversed(by_parent.get(ln, [])):
            stack.append(j.child)
        for j in by_parent.get(ln, []):
            seen.add(j.child)
            if j.type != "fixed":
                q_joints.append(j)
    if len(seen) != len(links):
        raise InputError(src, "some links are not connected to the root (a loop of joints)")
    if not q_joints:
        raise InputError(src, "the URDF has no revolute or continuous joint")
    return UrdfArm(source=src, name=root.get("name") or path.stem, text=text, links=links,
                   joints=tuple(q_joints), root=roots[0])


# ------------------------------------------------------------------------------ the model
_BODY = "dob_design_uncertain_body"


def _one_body_urdf(arm: UrdfArm, link: str, mass: float, com, inertia) -> str:
    """The arm's URDF text with every inertia removed and one body, of the given mass, centre
    of mass and inertia about it (in ``link``'s frame), fixed to ``link``."""
    root = ET.fromstring(arm.text)
    for el in root.findall("link"):
        for inert in el.findall("inertial"):
            el.remove(inert)
    body = ET.SubElement(root, "link", name=_BODY)
    inert = ET.SubElement(body, "inertial")
    ET.SubElement(inert, "origin", xyz=" ".join(repr(float(x)) for x in com), rpy="0 0 0")
    ET.SubElement(inert, "mass", value=repr(float(mass)))
    I = np.asarray(inertia, dtype=float)
    ET.SubElement(inert, "inertia", **{k: repr(float(I[a, b])) for k, (a, b) in zip(
        ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"),
        ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)))})
    joint = ET.SubElement(root, "joint", name=_BODY + "_joint", type="fixed")
    ET.SubElement(joint, "parent", link=link)
    ET.SubElement(joint, "child", link=_BODY)
    ET.SubElement(joint, "origin", xyz="0 0 0", rpy="0 0 0")
    return ET.tostring(root, encoding="unicode")


def _dynamics(arm: UrdfArm, description: str, q: ca.SX, dq: ca.SX, gravity):
    """adam's M(q) (CRBA), N(q, dq) = C dq + G and G(q) (RNEA) of a URDF (a path or its
    text), fixed base at the identity."""
    try:
        import adam
        from adam.casadi import KinDynComputations
    except ImportError:
        raise InputError(arm.source, "URDF arms need the urdf extra: pip install "
                         "'dob-design[urdf]'") from None

    names = [j.name for j in arm.joints]
    g6 = np.concatenate([np.asarray(gravity, dtype=float), np.zeros(3)])
    try:
        kd = KinDynComputations(description, names, gravity=g6)
    except Exception as exc:  # adam's URDF reader: report, never a traceback
        raise InputError(arm.source, f"adam-robotics cannot read this URDF: {exc}") from None
    kd.set_frame_velocity_representation(adam.Representations.BODY_FIXED_REPRESENTATION)
    H, v_b = ca.SX.eye(4), ca.SX.zeros(6)
    M = kd.mass_matrix_fun()(H, q)[6:, 6:]
    N = kd.bias_force_fun()(H, q, v_b, dq)[6:]
    G = kd.gravity_term_fun()(H, q)[6:]
    return M, N, G


def urdf_arm(arm: UrdfArm, gravity=GRAVITY, payload: Payload | None = None,
             scales=(), name: str | None = None, description: str | None = None) -> Manipulator:
    """The :class:`Manipulator` of a URDF arm with an uncertain payload and link scales.

    Every term is adam's: the nominal arm, and each uncertain part as the dynamics of the same
    URDF carrying that part's inertia alone (M, N and G are linear in the inertias), so
    ``M = M_0 + sum_k (theta_k - theta_k0) M_k`` and likewise N and G (theta_k0 = 0 for the
    payload, whose part is per kg, and 1 for a scale). N comes from the RNEA (an expression a
    tenth the size of C dq from the Christoffel symbols, equal to it: tests/test_urdf.py).

    Parameters
    ----------
    arm : UrdfArm
        From :func:`read_urdf`.
    gravity : array_like, shape (3,)
        Gravity in the base frame [m/s^2].
    payload : Payload, optional
        theta ``m_payload`` [kg], its range and actual value.
    scales : sequence of LinkScale
        theta ``s_m_<link>`` and ``s_I_<link>`` (dimensionless, nominal 1 for the URDF's data).
    """
    n = arm.n
    q = ca.SX.sym("q", n)
    dq = ca.SX.sym("dq", n)
    g = np.asarray(gravity, dtype=float).reshape(-1)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise InputError("model.gravity", "expected 3 finite numbers [m/s^2]")
    rows, parts = [], []  # (name, min, nominal, max, actual), (link, mass, com, inertia, offset)
    if payload is not None:
        if payload.link not in arm.links:
            raise InputError("model.payload.link", _missing_link(payload.link, arm))
        m_nom = payload.mass[1]
        I = check_physical_inertia(payload.inertia, "model.payload.inertia", m_nom)
        rows.append(("m_payload", *payload.mass))
        parts.append((payload.link, 1.0, payload.com, I / m_nom, 0.0))
    for s in scales:
        link = arm.links.get(s.link, False)
        if link is False:
            raise InputError(f"model.scales.{s.link}", _missing_link(s.link, arm))
        if link is None:
            raise InputError(f"model.scales.{s.link}", f"link {s.link!r} of {arm.source} has no "
                             "<inertial> to scale")
        if s.mass is not None:
            rows.append((f"s_m_{s.link}", *s.mass))
            parts.append((s.link, link.mass, link.com, np.zeros((3, 3)), 1.0))
        if s.inertia is not None:
            rows.append((f"s_I_{s.link}", *s.inertia))
            parts.append((s.link, 0.0, link.com, link.inertia, 1.0))
    theta = ca.SX.sym("theta", len(rows))
    M, N, G = _dynamics(arm, arm.source, q, dq, g)
    for k, (link, mass, com, inertia, offset) in enumerate(parts):
        Mk, Nk, Gk = _dynamics(arm, _one_body_urdf(arm, link, mass, com, inertia), q, dq, g)
        M = M + (theta[k] - offset) * Mk
        N = N + (theta[k] - offset) * Nk
        G = G + (theta[k] - offset) * Gk
    # M does not depend on q_1: turning the whole arm about the first joint's fixed axis leaves
    # every body-fixed Jacobian, hence the kinetic energy, unchanged. adam's expression still
    # carries q_1 (terms that cancel), which would only loosen every interval enclosure.
    M = ca.cse(ca.substitute((M + M.T) / 2, q[0], ca.SX(0)))
    C = ca.cse(christoffel_C(M, q, dq))
    N, G = ca.cse(N), ca.cse(G)  # shared subexpressions once: fewer operations, same values
    table = np.array([r[1:] for r in rows], dtype=float).reshape(-1, 4)
    # M = M_0 + sum_k theta_k M_k with every M_k the inertia matrix of one body (the payload
    # per kg; a point mass at a link's centre of mass; a link's rotational inertia) and M_0 that
    # of the bodies left once the scaled parts are taken out: a body of the arm if every link
    # is scaled at most once per part (then the parts of a link sum to at most its own data)
    keys = [(link, float(mass) > 0) for link, mass, _, _, off in parts if off == 1.0]
    bodies = tuple(range(len(rows))) if len(keys) == len(set(keys)) else None
    desc = description or (f"URDF arm {arm.name!r} ({n} joints, {arm.source}), gravity "
                           f"[{', '.join(f'{x:g}' for x in g)}] m/s^2")
    return Manipulator.from_expressions(
        name or arm.name, q, dq, theta, M, C, G, [r[0] for r in rows], table[:, 1],
        table[:, [0, 2]], table[:, 3], description=desc, N=N, physical_bodies=bodies)


def _missing_link(link, arm: UrdfArm) -> str:
    return (f"link {link!r} is not in {arm.source} (its links: "
            f"{', '.join(arm.links)})")
