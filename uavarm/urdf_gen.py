"""Write aerial-manipulator URDF variants from parameters.

A variant is a planar quadrotor body carrying a serial arm of revolute joints about ±y. Links are
uniform thin rods: centre of mass at mid-length, transverse inertia m·l²/12, and the small
long-axis inertia m·r²/2 of a rod of radius ``rod_radius`` (so the inertia stays positive
definite). The shipped variants in ``urdf/`` are written by this module from :data:`VARIANTS`;
a test checks that the files and ``urdf/README.md`` match it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path

from uavarm._io import write_text_atomic
from uavarm.errors import ModelError

_ARM_JOINT_NAMES = ("shoulder", "elbow", "wrist")


@dataclass(frozen=True)
class VariantParameters:
    """Parameters of one aerial-manipulator URDF variant. SI units throughout.

    The defaults are those of the default variant ``quadrotor_2link`` (DESIGN.md).
    """

    name: str = "quadrotor_2link"
    description: str = "default: 2-link arm on top"
    body_mass: float = 1.5  # [kg] UAV body with rotors and battery
    body_inertia: tuple[float, float, float] = (0.015, 0.02, 0.03)  # [kg m^2] ixx, iyy (pitch), izz
    rotor_arm: float = 0.2  # [m] distance from body centre to each rotor pair along body x
    max_thrust_per_side: float = 15.0  # [N] thrust limit of each rotor pair (minimum is 0)
    pitch_limit: float = 0.6  # [rad] |pitch| allowed in flight
    mount_offset: float = 0.1  # [m] shoulder position along body z (negative: below the body)
    arm_up: bool = True  # the arm points along +z at q = 0 (False: hangs along -z)
    axis_sign: int = 1  # arm joint axes along +y (1) or -y (-1)
    link_lengths: tuple[float, ...] = (0.5, 0.4)  # [m] joint to joint, last joint to EE
    link_masses: tuple[float, ...] = (0.3, 0.2)  # [kg] before mass_scale
    joint_lower: tuple[float, ...] = (-1.4, -2.6)  # [rad]
    joint_upper: tuple[float, ...] = (1.4, 2.6)  # [rad]
    effort_limits: tuple[float, ...] = (6.0, 3.0)  # [N m]
    velocity_limits: tuple[float, ...] = (5.0, 5.0)  # [rad/s]
    mass_scale: float = 1.0  # multiplies every arm link's mass and inertia
    rod_radius: float = 0.01  # [m] only for the long-axis inertia of the rods
    base_joints: bool = True  # explicit world -> base_x -> base_z -> base_pitch chain

    def __post_init__(self) -> None:
        n = len(self.link_lengths)
        if n < 1:
            raise ModelError("variant parameters: link_lengths must name at least one link")
        for key in ("link_masses", "joint_lower", "joint_upper", "effort_limits",
                    "velocity_limits"):
            if len(getattr(self, key)) != n:
                raise ModelError(
                    f"variant parameters: {key} has {len(getattr(self, key))} entries, "
                    f"link_lengths has {n}")
        positive = {
            "body_mass": (self.body_mass,), "body_inertia": self.body_inertia,
            "rotor_arm": (self.rotor_arm,), "max_thrust_per_side": (self.max_thrust_per_side,),
            "pitch_limit": (self.pitch_limit,), "link_lengths": self.link_lengths,
            "link_masses": self.link_masses, "effort_limits": self.effort_limits,
            "velocity_limits": self.velocity_limits, "mass_scale": (self.mass_scale,),
            "rod_radius": (self.rod_radius,),
        }
        for key, values in positive.items():
            for v in values:
                if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                    raise ModelError(f"variant parameters: {key} must be positive and finite, "
                                     f"got {v!r}")
        for i, (lo, hi) in enumerate(zip(self.joint_lower, self.joint_upper, strict=True)):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ModelError(f"variant parameters: joint {i + 1} limits must satisfy "
                                 f"lower < upper, got [{lo}, {hi}]")
        if self.axis_sign not in (1, -1):
            raise ModelError(f"variant parameters: axis_sign must be 1 or -1, got {self.axis_sign}")
        if not math.isfinite(self.mount_offset):
            raise ModelError(f"variant parameters: mount_offset must be finite, "
                             f"got {self.mount_offset}")

    def with_links(self, n: int) -> VariantParameters:
        """The same variant with ``n`` arm joints: per-joint tuples cut to ``n`` entries, or
        extended by repeating their last entry (what ``uavarm urdf --link-lengths`` with another
        number of links starts from)."""
        if n < 1:
            raise ModelError(f"variant parameters: an arm needs at least one link, got {n}")

        def fit(v: tuple[float, ...]) -> tuple[float, ...]:
            return v[:n] + (v[-1],) * max(0, n - len(v))

        keys = ("link_lengths", "link_masses", "joint_lower", "joint_upper", "effort_limits",
                "velocity_limits")
        return replace(self, **{k: fit(getattr(self, k)) for k in keys})

    @property
    def scaled_link_masses(self) -> tuple[float, ...]:
        """Arm link masses after ``mass_scale`` [kg]."""
        return tuple(m * self.mass_scale for m in self.link_masses)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the arm joints, from the shoulder outwards."""
        n = len(self.link_lengths)
        names = _ARM_JOINT_NAMES[:n]
        return names + tuple(f"joint{i + 1}" for i in range(len(names), n))


def _num(v: float) -> str:
    return f"{v:.12g}"


def _inertial(mass: float, inertia: tuple[float, float, float], com_z: float = 0.0) -> str:
    ixx, iyy, izz = inertia
    return (f'    <inertial>\n      <origin xyz="0 0 {_num(com_z)}" rpy="0 0 0"/>\n'
            f'      <mass value="{_num(mass)}"/>\n'
            f'      <inertia ixx="{_num(ixx)}" ixy="0" ixz="0" iyy="{_num(iyy)}" iyz="0" '
            f'izz="{_num(izz)}"/>\n    </inertial>\n')


def _joint(name: str, kind: str, parent: str, child: str, xyz: str = "0 0 0",
           axis: str | None = None, limit: tuple[float, float, float, float] | None = None) -> str:
    out = (f'  <joint name="{name}" type="{kind}">\n'
           f'    <origin xyz="{xyz}" rpy="0 0 0"/>\n'
           f'    <parent link="{parent}"/>\n    <child link="{child}"/>\n')
    if axis is not None:
        out += f'    <axis xyz="{axis}"/>\n'
    if limit is not None:
        lo, hi, effort, vel = limit
        out += (f'    <limit lower="{_num(lo)}" upper="{_num(hi)}" effort="{_num(effort)}" '
                f'velocity="{_num(vel)}"/>\n')
    return out + "  </joint>\n"


def to_urdf(p: VariantParameters) -> str:
    """Return the URDF text of a variant.

    The arm's joints are named ``shoulder``, ``elbow`` (then ``wrist``, ``joint4``, ...), its links
    ``link1``, ``link2``, ..., and a fixed frame ``ee`` sits at the tip. With ``base_joints`` the
    file holds the planar base chain ``world -> base_x -> base_z -> base_pitch -> body``; without
    it, ``body`` is the root link, as in published aerial-manipulator URDFs.
    """
    d = 1.0 if p.arm_up else -1.0  # direction of the arm along body z at q = 0
    axis = f"0 {p.axis_sign} 0"
    masses = p.scaled_link_masses
    parts = [f'<?xml version="1.0"?>\n<robot name="{p.name}">\n',
             f"  <!-- {p.description}. Written by uavarm.urdf_gen; SI units. -->\n",
             f'  <uav rotor_arm="{_num(p.rotor_arm)}" '
             f'max_thrust_per_side="{_num(p.max_thrust_per_side)}" '
             f'pitch_limit="{_num(p.pitch_limit)}"/>\n']
    if p.base_joints:
        parts += ['  <link name="world"/>\n  <link name="base_x_link"/>\n'
                  '  <link name="base_z_link"/>\n']
        parts.append(_joint("base_x", "prismatic", "world", "base_x_link", axis="1 0 0",
                            limit=(-100.0, 100.0, 1000.0, 20.0)))
        parts.append(_joint("base_z", "prismatic", "base_x_link", "base_z_link", axis="0 0 1",
                            limit=(-100.0, 100.0, 1000.0, 20.0)))
        parts.append(_joint("base_pitch", "revolute", "base_z_link", "body", axis="0 1 0",
                            limit=(-math.pi, math.pi, 1000.0, 20.0)))
    parts.append('  <link name="body">\n' + _inertial(p.body_mass, p.body_inertia) + "  </link>\n")
    parent, offset = "body", p.mount_offset
    for i, (name, length, mass) in enumerate(
            zip(p.joint_names, p.link_lengths, masses, strict=True)):
        link = f"link{i + 1}"
        transverse = mass * length**2 / 12.0
        axial = mass * p.rod_radius**2 / 2.0
        parts.append(f'  <link name="{link}">\n'
                     + _inertial(mass, (transverse, transverse, axial), d * length / 2.0)
                     + "  </link>\n")
        parts.append(_joint(name, "revolute", parent, link, xyz=f"0 0 {_num(offset)}", axis=axis,
                            limit=(p.joint_lower[i], p.joint_upper[i], p.effort_limits[i],
                                   p.velocity_limits[i])))
        parent, offset = link, d * length
    parts.append('  <link name="ee"/>\n')
    parts.append(_joint("ee_joint", "fixed", parent, "ee", xyz=f"0 0 {_num(offset)}"))
    parts.append("</robot>\n")
    return "".join(parts)


def write_variant(p: VariantParameters, path: str | os.PathLike[str]) -> Path:
    """Write the URDF of ``p`` to ``path`` atomically and return the path."""
    return write_text_atomic(path, to_urdf(p))


DEFAULT = VariantParameters()

VARIANTS: dict[str, VariantParameters] = {
    "quadrotor_2link": DEFAULT,
    "quadrotor_2link_heavy": replace(
        DEFAULT, name="quadrotor_2link_heavy",
        description="heavy arm: link masses doubled, for the instability study", mass_scale=2.0),
    "quadrotor_2link_long": replace(
        DEFAULT, name="quadrotor_2link_long", description="longer reach: 0.7 m + 0.6 m links",
        link_lengths=(0.7, 0.6), link_masses=(0.4, 0.3)),
    "quadrotor_2link_below": replace(
        DEFAULT, name="quadrotor_2link_below",
        description="arm hanging below the body, axes along -y, body as root link (no base "
                    "joints), as in published aerial-manipulator URDFs",
        mount_offset=-0.1, arm_up=False, axis_sign=-1, base_joints=False),
    "quadrotor_3link": replace(
        DEFAULT, name="quadrotor_3link",
        description="3-link arm on top: the default's reach (0.9 m) and arm mass (0.5 kg) over "
                    "three links",
        link_lengths=(0.4, 0.3, 0.2), link_masses=(0.25, 0.15, 0.1),
        joint_lower=(-1.4, -2.6, -2.6), joint_upper=(1.4, 2.6, 2.6),
        effort_limits=(6.0, 3.0, 1.5), velocity_limits=(5.0, 5.0, 5.0)),
}
"""The variants shipped in ``urdf/``, by name."""


def variants_table() -> str:
    """The Markdown table of :data:`VARIANTS` that ``urdf/README.md`` holds."""
    head = ("| variant | arm | links l [m] | link masses [kg] | mount [m] | joint limits [rad] "
            "| effort limits [N m] | body mass [kg] | thrust per side [N] | pitch limit [rad] "
            "| base joints |\n|" + "---|" * 11 + "\n")
    rows = []
    for name, p in VARIANTS.items():
        limits = ", ".join(f"±{_num(hi)}" if lo == -hi else f"[{_num(lo)}, {_num(hi)}]"
                           for lo, hi in zip(p.joint_lower, p.joint_upper, strict=True))
        rows.append(
            f"| `{name}` | {'up' if p.arm_up else 'down'}, axes {'+' if p.axis_sign > 0 else '-'}y "
            f"| {', '.join(_num(v) for v in p.link_lengths)} "
            f"| {', '.join(_num(v) for v in p.scaled_link_masses)} | {_num(p.mount_offset)} "
            f"| {limits} | {', '.join(_num(v) for v in p.effort_limits)} | {_num(p.body_mass)} "
            f"| 0–{_num(p.max_thrust_per_side)} | ±{_num(p.pitch_limit)} "
            f"| {'yes' if p.base_joints else 'no (root link `body`)'} |\n")
    return head + "".join(rows)
