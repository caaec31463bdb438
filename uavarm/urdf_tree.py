"""Read a URDF's kinematic tree and check it before Pinocchio sees it.

Pinocchio's URDF parser reports every problem as the same ``ValueError`` and prints the useful
detail to stderr, so uavarm reads the tree itself first: this module turns the XML into a typed
:class:`UrdfTree` and raises :class:`~uavarm.errors.ModelError` with a message that names the file
and the element for anything uavarm cannot model.
"""

from __future__ import annotations

import functools
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uavarm.errors import ModelError
from uavarm.limits import MAX_URDF_LINKS, PITCH_LIMIT_BELOW

JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed", "floating", "planar")
MAX_LINKS = MAX_URDF_LINKS  # links (and joints) a URDF may have: published ones have < 50
_PSD_TOL = 1e-12  # relative tolerance of the smallest principal moment (rounding of a point mass)


@dataclass(frozen=True)
class UrdfInertial:
    """The ``<inertial>`` of a link: mass [kg], centre of mass [m] and inertia [kg m^2]."""

    mass: float
    com: NDArray[np.float64]  # (3,) [m] in the link frame
    rpy: NDArray[np.float64]  # (3,) [rad] orientation of the inertia frame
    inertia: NDArray[np.float64]  # (3, 3) [kg m^2] about the centre of mass, inertia frame axes


@dataclass(frozen=True)
class UrdfJoint:
    """One ``<joint>``: kind, parent and child links, origin, axis and limits (SI units)."""

    name: str
    kind: str
    parent: str
    child: str
    xyz: NDArray[np.float64]  # (3,) [m]
    rpy: NDArray[np.float64]  # (3,) [rad]
    axis: NDArray[np.float64]  # (3,) unit vector in the joint frame
    lower: float | None  # [rad] or [m]
    upper: float | None
    effort: float | None  # [N m] or [N]
    velocity: float | None  # [rad/s] or [m/s]


@dataclass(frozen=True)
class UavElement:
    """The optional ``<uav rotor_arm=.. max_thrust_per_side=.. pitch_limit=../>`` element."""

    rotor_arm: float | None  # [m]
    max_thrust_per_side: float | None  # [N]
    pitch_limit: float | None  # [rad]


@dataclass(frozen=True)
class UrdfTree:
    """A URDF's links and joints as a checked tree with a single root."""

    source: str  # file path or "<string>", for messages
    name: str
    links: dict[str, UrdfInertial | None]  # None: the link has no <inertial>
    joints: dict[str, UrdfJoint]
    root: str
    uav: UavElement

    @functools.cached_property
    def _children(self) -> dict[str, list[str]]:
        """Joint names by parent link, in file order."""
        out: dict[str, list[str]] = {}
        for j in self.joints.values():
            out.setdefault(j.parent, []).append(j.name)
        return out

    @functools.cached_property
    def _parents(self) -> dict[str, str]:
        """The joint name above each child link."""
        return {j.child: j.name for j in self.joints.values()}

    def child_joints(self, link: str) -> list[UrdfJoint]:
        """Joints whose parent is ``link``, in file order."""
        return [self.joints[n] for n in self._children.get(link, ())]

    def parent_joint(self, link: str) -> UrdfJoint | None:
        """The joint whose child is ``link`` (None for the root)."""
        name = self._parents.get(link)
        return None if name is None else self.joints[name]

    def path_from_root(self, link: str) -> list[UrdfJoint]:
        """Joints from the root down to ``link``, root first."""
        path = []
        while link in self._parents:
            j = self.joints[self._parents[link]]
            path.append(j)
            link = j.parent
        return path[::-1]

    def descendants(self, link: str) -> list[str]:
        """Every link below ``link``, depth first in file order (iterative: any depth)."""
        out: list[str] = []
        stack = [j.child for j in reversed(self.child_joints(link))]
        while stack:
            c = stack.pop()
            out.append(c)
            stack.extend(j.child for j in reversed(self.child_joints(c)))
        return out


def _floats(text: str | None, n: int, what: str, source: str, default: float = 0.0) -> NDArray:
    if text is None:
        return np.full(n, default)
    try:
        vals = np.array([float(v) for v in text.split()])
    except ValueError:
        raise ModelError(f"{source}: {what} = {text!r} is not {n} numbers") from None
    if vals.shape != (n,) or not np.all(np.isfinite(vals)):
        raise ModelError(f"{source}: {what} = {text!r} is not {n} finite numbers")
    return vals


def _float_attr(el: ET.Element, key: str, what: str, source: str) -> float | None:
    text = el.get(key)
    if text is None:
        return None
    try:
        v = float(text)
    except ValueError:
        raise ModelError(f"{source}: {what} {key}={text!r} is not a number") from None
    if not math.isfinite(v):
        raise ModelError(f"{source}: {what} {key}={text!r} is not finite")
    return v


def _rpy_matrix(rpy: NDArray) -> NDArray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _inertial(link: ET.Element, name: str, source: str) -> UrdfInertial | None:
    el = link.find("inertial")
    if el is None:
        return None
    what = f"link '{name}'"
    mass_el = el.find("mass")
    if mass_el is None:
        raise ModelError(f"{source}: {what} has an <inertial> without <mass>")
    mass = _float_attr(mass_el, "value", f"{what} <mass>", source)
    if mass is None or mass < 0.0:
        raise ModelError(f"{source}: {what} has mass {mass_el.get('value')!r}; it must be >= 0")
    origin = el.find("origin")
    com = _floats(origin.get("xyz") if origin is not None else None, 3, f"{what} inertial xyz",
                  source)
    rpy = _floats(origin.get("rpy") if origin is not None else None, 3, f"{what} inertial rpy",
                  source)
    iel = el.find("inertia")
    if iel is None:
        raise ModelError(f"{source}: {what} has an <inertial> without <inertia>")
    keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    vals = {}
    for k in keys:
        v = _float_attr(iel, k, f"{what} <inertia>", source)
        vals[k] = 0.0 if v is None else v
    inertia = np.array([[vals["ixx"], vals["ixy"], vals["ixz"]],
                        [vals["ixy"], vals["iyy"], vals["iyz"]],
                        [vals["ixz"], vals["iyz"], vals["izz"]]])
    if mass == 0.0:  # a massless frame (gripper, EE): zero inertia too, then as if no <inertial>
        if np.any(inertia != 0.0):
            raise ModelError(f"{source}: {what} has mass 0 but a non-zero inertia "
                             f"(ixx={vals['ixx']}, iyy={vals['iyy']}, izz={vals['izz']}); a "
                             f"massless link has a zero inertia")
        return None
    eig = np.linalg.eigvalsh(inertia)
    if eig[0] < -_PSD_TOL * max(float(eig[2]), 1e-300):
        raise ModelError(f"{source}: {what} has an inertia that is not positive semi-definite "
                         f"(ixx={vals['ixx']}, iyy={vals['iyy']}, izz={vals['izz']}, smallest "
                         f"principal moment {eig[0]:.3g} kg m^2)")
    if eig[2] > eig[0] + eig[1] + 1e-12 * max(eig[2], 1.0):
        raise ModelError(f"{source}: {what} has principal moments "
                         f"{', '.join(f'{e:.4g}' for e in eig)} kg m^2 that break the "
                         f"triangle inequality (no rigid body has them)")
    return UrdfInertial(mass, com, rpy, inertia)


def _joint(el: ET.Element, source: str) -> UrdfJoint:
    name = el.get("name")
    if not name:
        raise ModelError(f"{source}: a <joint> has no name")
    what = f"joint '{name}'"
    kind = el.get("type")
    if kind not in JOINT_TYPES:
        raise ModelError(f"{source}: {what} has type {kind!r}; URDF knows "
                         f"{', '.join(JOINT_TYPES)}")
    parent_el, child_el = el.find("parent"), el.find("child")
    parent = parent_el.get("link") if parent_el is not None else None
    child = child_el.get("link") if child_el is not None else None
    if not parent or not child:
        raise ModelError(f"{source}: {what} needs <parent link=...> and <child link=...>")
    origin = el.find("origin")
    xyz = _floats(origin.get("xyz") if origin is not None else None, 3, f"{what} origin xyz",
                  source)
    rpy = _floats(origin.get("rpy") if origin is not None else None, 3, f"{what} origin rpy",
                  source)
    axis_el = el.find("axis")
    axis = _floats(axis_el.get("xyz") if axis_el is not None else None, 3, f"{what} axis", source,
                   default=np.nan)
    if axis_el is None:
        axis = np.array([1.0, 0.0, 0.0])  # the URDF default
    norm = float(np.linalg.norm(axis))
    if kind in ("revolute", "continuous", "prismatic") and norm < 1e-12:
        raise ModelError(f"{source}: {what} has a zero axis")
    axis = axis / norm if norm > 0 else axis
    lim = el.find("limit")
    lower = upper = effort = velocity = None
    if lim is not None:
        lower = _float_attr(lim, "lower", f"{what} <limit>", source)
        upper = _float_attr(lim, "upper", f"{what} <limit>", source)
        effort = _float_attr(lim, "effort", f"{what} <limit>", source)
        velocity = _float_attr(lim, "velocity", f"{what} <limit>", source)
    if kind in ("revolute", "prismatic"):
        if lim is None:
            raise ModelError(f"{source}: {what} is {kind} but has no <limit>")
        if effort is None or velocity is None:
            raise ModelError(f"{source}: {what} <limit> needs effort and velocity")
        for key, v in (("effort", effort), ("velocity", velocity)):
            if v < 0.0:
                raise ModelError(f"{source}: {what} <limit> {key}={v} must be >= 0")
        lower = 0.0 if lower is None else lower
        upper = 0.0 if upper is None else upper
    return UrdfJoint(name, kind, parent, child, xyz, rpy, axis, lower, upper, effort, velocity)


def parse_urdf(text: str, source: str = "<string>") -> UrdfTree:
    """Parse URDF text into a checked :class:`UrdfTree`.

    Parameters
    ----------
    text
        The URDF XML.
    source
        The file it came from, used in messages.

    Raises
    ------
    ModelError
        Malformed XML, no ``<robot>``, an unknown joint type, a joint naming a link that does not
        exist, a link with two parents, not exactly one root, a non-positive mass or an inertia
        that is not positive definite, a revolute or prismatic joint without limits.
    """
    if not text.strip():
        raise ModelError(f"{source}: the file is empty")
    try:
        root_el = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ModelError(f"{source}: not valid XML ({exc})") from None
    if root_el.tag != "robot":
        raise ModelError(f"{source}: the root element is <{root_el.tag}>, not <robot>")
    links: dict[str, UrdfInertial | None] = {}
    for el in root_el.findall("link"):
        name = el.get("name")
        if not name:
            raise ModelError(f"{source}: a <link> has no name")
        if name in links:
            raise ModelError(f"{source}: link '{name}' is defined twice")
        links[name] = _inertial(el, name, source)
    if not links:
        raise ModelError(f"{source}: the robot has no <link>")
    if len(links) > MAX_LINKS or len(root_el.findall("joint")) > MAX_LINKS:
        raise ModelError(f"{source}: {len(links)} links and {len(root_el.findall('joint'))} "
                         f"joints; uavarm reads at most {MAX_LINKS} of each")
    joints: dict[str, UrdfJoint] = {}
    parents: dict[str, str] = {}
    for el in root_el.findall("joint"):
        j = _joint(el, source)
        if j.name in joints:
            raise ModelError(f"{source}: joint '{j.name}' is defined twice")
        for role, link in (("parent", j.parent), ("child", j.child)):
            if link not in links:
                raise ModelError(f"{source}: joint '{j.name}' names {role} link '{link}', "
                                 f"which does not exist")
        if j.child in parents:
            raise ModelError(f"{source}: link '{j.child}' is the child of two joints "
                             f"('{parents[j.child]}' and '{j.name}')")
        parents[j.child] = j.name
        joints[j.name] = j
    roots = [name for name in links if name not in parents]
    if len(roots) != 1:
        raise ModelError(f"{source}: a URDF tree has one root link; found {len(roots)} "
                         f"({', '.join(roots) or 'a loop'})")
    # every link must hang from the root (no loops)
    children: dict[str, list[str]] = {}
    for j in joints.values():
        children.setdefault(j.parent, []).append(j.name)
    seen, stack = {roots[0]}, [roots[0]]
    while stack:
        for name in children.get(stack.pop(), ()):
            if joints[name].child not in seen:
                seen.add(joints[name].child)
                stack.append(joints[name].child)
    if len(seen) != len(links):
        loose = sorted(set(links) - seen)
        raise ModelError(f"{source}: links {', '.join(loose)} are not connected to the root "
                         f"'{roots[0]}' (a loop?)")
    uav_el = root_el.find("uav")
    if uav_el is not None:
        vals = {}
        for key in ("rotor_arm", "max_thrust_per_side", "pitch_limit"):
            v = _float_attr(uav_el, key, "<uav>", source)
            if v is not None and v <= 0.0:
                raise ModelError(f"{source}: <uav> {key}={v} must be > 0")
            if key == "pitch_limit" and v is not None and v >= PITCH_LIMIT_BELOW:
                raise ModelError(f"{source}: <uav> pitch_limit={v} rad must be below pi/2 "
                                 f"(a vehicle pitched level with gravity has no lift)")
            vals[key] = v
        uav = UavElement(**vals)
    else:
        uav = UavElement(None, None, None)
    return UrdfTree(source, root_el.get("name", ""), links, joints, roots[0], uav)


def joint_rotation(j: UrdfJoint) -> NDArray[np.float64]:
    """Rotation matrix of a joint's origin (parent frame to joint frame)."""
    return _rpy_matrix(j.rpy)
