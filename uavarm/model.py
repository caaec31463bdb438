"""URDF -> Pinocchio: the aerial manipulator as one multibody model.

:class:`AerialManipulator` holds the Pinocchio model of a planar quadrotor (base x, z, pitch) with a
serial arm of revolute joints about ±y, one ``pin.Data`` for its algorithms, and the UAV's thrust
parameters. Every kinematic and dynamic quantity comes from Pinocchio, for any URDF variant.

Configuration (``nq == nv == 3 + n_arm``):

=====  ===========  ======  =====================================================
index  name         unit    meaning
=====  ===========  ======  =====================================================
0      x            m       body centre, world x (forward)
1      z            m       body centre, world z (up)
2      pitch        rad     body rotation about +y (thrust tilts toward +x)
3..    arm joints   rad     shoulder, elbow, ...: as the URDF defines them
=====  ===========  ======  =====================================================

Planar positions are ``(x, z)`` pairs. A rotation by ``theta`` about +y maps ``(x, z)`` to
``(x cos theta + z sin theta, -x sin theta + z cos theta)``.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from uavarm._io import input_problem
from uavarm.errors import ModelError, UnreachableError
from uavarm.limits import MAX_INPUT_BYTES, PITCH_LIMIT_BELOW
from uavarm.urdf_tree import UrdfTree, parse_urdf

GRAVITY = 9.81  # [m/s^2] magnitude, along -z
N_BASE = 3  # base coordinates x, z, pitch
AXIS_TOLERANCE = 1e-3  # [rad] an arm axis this close to ±y (after the frames' rotations) is ±y
_BASE_AXIS_TOL = 1e-9
_LWA = pin.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class ThrustParameters:
    """The UAV's actuation: two rotor pairs at ±``rotor_arm`` along body x.

    Defaults are those of DESIGN.md; a URDF may set them with
    ``<uav rotor_arm=".." max_thrust_per_side=".." pitch_limit=".."/>``.
    """

    rotor_arm: float = 0.2  # [m] body centre to each rotor pair
    max_thrust_per_side: float = 15.0  # [N] upper bound of each pair's thrust (lower bound 0)
    pitch_limit: float = 0.6  # [rad] allowed |pitch|

    def __post_init__(self) -> None:
        for key in ("rotor_arm", "max_thrust_per_side", "pitch_limit"):
            v = getattr(self, key)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ModelError(f"thrust parameters: {key} must be positive and finite, got {v!r}")
        if self.pitch_limit >= PITCH_LIMIT_BELOW:
            raise ModelError(f"thrust parameters: pitch_limit must be below pi/2 rad, got "
                             f"{self.pitch_limit!r}")

    @property
    def max_total_thrust(self) -> float:
        """Sum of both pairs' maximum thrust [N]."""
        return 2.0 * self.max_thrust_per_side


@dataclass(frozen=True)
class ArmJoint:
    """One arm joint as read from the URDF."""

    name: str
    lower: float  # [rad]
    upper: float  # [rad]
    effort: float  # [N m]
    velocity: float  # [rad/s]
    axis_sign: int  # +1: axis along +y in the world at q = 0, -1: along -y
    link_mass: float  # [kg] mass moved by this joint's own body (fixed children merged)


def _rot(theta: NDArray | float, v: NDArray) -> NDArray:
    """Rotate planar vectors ``v`` (..., 2) by ``theta`` about +y."""
    if v.shape == (2,) and np.ndim(theta) == 0:  # one point: scalar arithmetic (faster)
        c, s = math.cos(theta), math.sin(theta)
        x, z = v.tolist()
        return np.array((c * x + s * z, -s * x + c * z))
    c, s = np.cos(theta), np.sin(theta)
    return np.stack((c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]), axis=-1)


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


@contextlib.contextmanager
def _captured_stderr():
    """Capture what C++ code writes to file descriptor 2 (urdfdom's error details)."""
    buf: list[str] = []
    try:
        fd = os.dup(2)
    except OSError:  # no usable stderr: nothing to capture
        yield buf
        return
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield buf
        finally:
            os.dup2(fd, 2)
            os.close(fd)
            tmp.seek(0)
            buf.append(tmp.read().decode("utf-8", "replace"))


class AerialManipulator:
    """A planar quadrotor with a serial arm, built from a URDF into Pinocchio.

    Build one with :meth:`from_urdf` (a file) or :meth:`from_xml` (a string). Two URDF forms are
    accepted:

    * an explicit planar base chain from a root link ``world``: a prismatic joint along x, one
      along z and a revolute joint about y (``base_x``, ``base_z``, ``base_pitch``), whose child
      is the UAV body;
    * a URDF whose root link is the UAV body, with no base joints (published aerial-manipulator
      URDFs); the planar base is then added as a composite root joint ``base``.

    The arm is the chain of revolute joints (axes along ±y) from the body to the end-effector
    frame: ``ee`` if the URDF has it, else ``ee_frame``, else the last link of the arm chain.

    Attributes
    ----------
    model : pin.Model
        What the robot is. ``data`` is the one scratch ``pin.Data`` used by every method.
    arm_joints : tuple[ArmJoint, ...]
        The arm joints, from the body outwards.
    thrust : ThrustParameters
        Rotor arm, thrust bound per side and pitch limit.

    Raises
    ------
    ModelError
        For a file that is not there, malformed XML, a missing or extra base joint, an arm joint
        that is neither revolute about ±y (within :data:`AXIS_TOLERANCE`) nor locked, a bad
        lock, a negative mass, an inertia that is not positive semi-definite, a joint that moves
        no mass, or an EE frame that does not exist. The message names the file and the problem.
    """

    def __init__(self, tree: UrdfTree, xml: str, ee_frame: str | None = None,
                 thrust: ThrustParameters | None = None,
                 lock: Mapping[str, float] | None = None) -> None:
        src = tree.source
        self.source = src
        self.name = tree.name
        lock = dict(lock or {})
        body, base_names = self._find_base(tree)
        self._check_lock(tree, lock, base_names)
        self.locked = tuple(sorted(lock.items()))  # (joint name, angle [rad]) held fixed
        self.body_link = body
        self.explicit_base = bool(base_names)
        ee_link, arm = self._find_arm(tree, body, ee_frame, set(lock))
        self.ee_frame = ee_link

        with _captured_stderr() as err:
            try:
                if self.explicit_base:
                    model = pin.buildModelFromXML(xml)
                else:
                    root = pin.JointModelComposite(3)
                    root.addJoint(pin.JointModelPX())
                    root.addJoint(pin.JointModelPZ())
                    root.addJoint(pin.JointModelRY())
                    model = pin.buildModelFromXML(xml, root, "base")
            except (ValueError, RuntimeError) as exc:
                detail = None
                exc_text = str(exc)
                model = None
        if model is None:
            lines = [ln.strip() for ln in (err[0] if err else "").splitlines() if ln.strip()]
            lines = [ln for ln in lines if not ln.startswith("at line")]
            detail = lines[0].removeprefix("Error:").strip() if lines else exc_text
            raise ModelError(f"{src}: Pinocchio cannot load it: {detail}")
        if lock:
            try:
                model = self._reduce(model, lock)
            except (ValueError, RuntimeError) as exc:  # Pinocchio's, e.g. a frame name twice
                detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                clash = sorted(set(tree.links) & set(tree.joints))
                hint = f" (the name {clash[0]!r} is both a link and a joint)" if clash else ""
                raise ModelError(f"{src}: Pinocchio cannot lock {', '.join(sorted(lock))}: "
                                 f"{detail}{hint}") from None
        model.gravity.linear = np.array([0.0, 0.0, -GRAVITY])
        self.model = model
        self.data = model.createData()
        self.nq, self.nv = model.nq, model.nv
        if self.nq != self.nv:
            raise ModelError(f"{src}: nq = {self.nq} but nv = {self.nv}; use revolute joints "
                             f"with limits instead of continuous ones")

        self.base_joint_id = model.getJointId(base_names[-1] if base_names else "base")
        self.arm_joint_ids = tuple(model.getJointId(j.name) for j in arm)
        self.n_arm = len(arm)
        idx = [model.joints[j].idx_q for j in self.arm_joint_ids]
        if idx != list(range(N_BASE, N_BASE + self.n_arm)) or self.nq != N_BASE + self.n_arm:
            raise ModelError(f"{src}: the model has {self.nq} coordinates, expected 3 base + "
                             f"{self.n_arm} arm joints in chain order")
        if not model.existFrame(ee_link, pin.FrameType.BODY):
            raise ModelError(f"{src}: EE frame '{ee_link}' does not exist in the model")
        # the link's BODY frame: a joint of the same name would make the name ambiguous
        self.ee_frame_id = model.getFrameId(ee_link, pin.FrameType.BODY)

        # base and arm axes, checked in the world at the neutral configuration
        q0 = pin.neutral(model)
        pin.computeJointJacobians(model, self.data, q0)
        pin.updateFramePlacements(model, self.data)
        jb = pin.getJointJacobian(model, self.data, self.base_joint_id, _LWA)
        expected = np.zeros((6, 3))
        expected[0, 0] = expected[2, 1] = expected[4, 2] = 1.0
        cols = jb[:, :3].copy()
        cols[3:, :2] = 0.0  # only the angular part of the pitch column matters
        cols[:3, 2] = 0.0
        if not np.allclose(cols, expected, atol=_BASE_AXIS_TOL):
            raise ModelError(f"{src}: the base joints must be prismatic along world x, prismatic "
                             f"along world z and revolute about world y, in that order")
        signs, self.axis_projection = self._planarise(arm)  # [rad] the largest deviation
        self.arm_axis_signs = np.array(signs, dtype=float)

        self.arm_joints = tuple(
            ArmJoint(j.name, float(j.lower), float(j.upper), float(j.effort), float(j.velocity),
                     s, float(model.inertias[jid].mass))
            for j, s, jid in zip(arm, signs, self.arm_joint_ids, strict=True))
        for aj in self.arm_joints:
            if not aj.lower < aj.upper:
                raise ModelError(f"{src}: arm joint '{aj.name}' has limits [{aj.lower}, "
                                 f"{aj.upper}]; lower must be below upper")
            if aj.effort <= 0.0:
                raise ModelError(f"{src}: arm joint '{aj.name}' has effort limit {aj.effort}; "
                                 f"it must be > 0 N m")
        # a joint that moves no mass makes the mass matrix singular (massless frames beyond the
        # last mass, a gripper or an EE, are fine: they are folded into the link they hang on)
        for k, aj in enumerate(self.arm_joints):
            if not sum(j.link_mass for j in self.arm_joints[k:]) > 0.0:
                raise ModelError(f"{src}: arm joint '{aj.name}' moves no mass; give its link "
                                 f"an <inertial>")
        if not model.inertias[self.base_joint_id].mass > 0.0:
            raise ModelError(f"{src}: the body '{body}' has no mass; give it an <inertial>")
        self.arm_lower = np.array([j.lower for j in self.arm_joints])  # [rad]
        self.arm_upper = np.array([j.upper for j in self.arm_joints])  # [rad]
        self.arm_effort_limit = np.array([j.effort for j in self.arm_joints])  # [N m]
        self.arm_velocity_limit = np.array([j.velocity for j in self.arm_joints])  # [rad/s]

        # planar arm geometry at q_arm = 0, in the body frame: shoulder point and link vectors
        body_M = self.data.oMi[self.base_joint_id]
        pts = [body_M.actInv(self.data.oMi[jid].translation) for jid in self.arm_joint_ids]
        pts.append(body_M.actInv(self.data.oMf[self.ee_frame_id].translation))
        pts_xz = np.array([[p[0], p[2]] for p in pts])
        self.mount = pts_xz[0].copy()  # [m] shoulder in the body frame (x, z)
        self.link_vectors = np.diff(pts_xz, axis=0)  # [m] (n_arm, 2) joint to next joint / EE
        self.link_lengths = np.linalg.norm(self.link_vectors, axis=1)  # [m]
        for a in (self.mount, self.link_vectors, self.link_lengths, self.arm_axis_signs,
                  self.arm_lower, self.arm_upper):
            a.setflags(write=False)  # the geometry is fixed at load (the IK caches it below)
        # [rad] the joint limits as Python floats, (lower, upper) per joint, for the IK
        self._limits = tuple(zip(self.arm_lower.tolist(), self.arm_upper.tolist(), strict=True))
        self._ik_consts = None
        self._annulus: tuple[float, float] | None = None  # reach_annulus, computed once
        if self.n_arm == 2:  # the analytic IK's constants as Python floats
            a, b = (complex(*v) for v in self.link_vectors.tolist())
            self._ik_consts = (
                a, b, abs(a), abs(b), math.atan2(b.imag, b.real) - math.atan2(a.imag, a.real),
                *self.mount.tolist(), *(float(v) for v in self.arm_axis_signs))
        # planar centres of mass at q_arm = 0 relative to each arm joint, body axes [m]
        self.link_coms = np.array([
            (lambda c: [c[0], c[2]])(body_M.actInv(self.data.oMi[jid].act(
                model.inertias[jid].lever)) - body_M.actInv(self.data.oMi[jid].translation))
            for jid in self.arm_joint_ids])
        self.link_masses = np.array([model.inertias[jid].mass for jid in self.arm_joint_ids])
        self.body_com_x = float(model.inertias[self.base_joint_id].lever[0])  # [m]
        for aj, length in zip(arm, self.link_lengths, strict=True):
            if length < 1e-9:
                raise ModelError(f"{src}: the arm link after joint '{aj.name}' has zero length "
                                 f"in the x-z plane (is EE frame '{ee_link}' on that joint?)")

        uav = tree.uav
        if thrust is None:
            d = ThrustParameters()
            thrust = ThrustParameters(
                uav.rotor_arm if uav.rotor_arm is not None else d.rotor_arm,
                uav.max_thrust_per_side if uav.max_thrust_per_side is not None
                else d.max_thrust_per_side,
                uav.pitch_limit if uav.pitch_limit is not None else d.pitch_limit)
        self.thrust = thrust
        self.total_mass = float(pin.computeTotalMass(model))  # [kg]
        self.body_mass = float(model.inertias[self.base_joint_id].mass)  # [kg] with fixed parts
        # summed, not total - body: the difference cancels when the masses differ by 1e16
        self.arm_mass = float(sum(model.inertias[j].mass  # [kg]
                                  for j in range(self.base_joint_id + 1, model.njoints)))
        self._qbuf = pin.neutral(model)  # scratch configuration with the base at the origin
        self._abuf = np.zeros(self.nv)  # scratch acceleration for arm_forward_dynamics

    def _planarise(self, arm: list) -> tuple[list[int], float]:
        """Check every arm axis against ±y in the world (at the neutral configuration) and turn
        the ones within :data:`AXIS_TOLERANCE` exactly onto ±y.

        The turn is the smallest rotation that takes the axis onto ±y, applied to the joint's
        placement in its parent (so the frames below turn with it, about the joint's origin).
        Returns the axis signs and the largest angle turned away [rad].
        """
        model, data, src = self.model, self.data, self.source
        signs, largest = [], 0.0
        for k, (jid, j) in enumerate(zip(self.arm_joint_ids, arm, strict=True)):
            pin.computeJointJacobians(model, data, pin.neutral(model))
            w = pin.getJointJacobian(model, data, jid, _LWA)[3:, N_BASE + k].copy()
            sign = 1.0 if w[1] >= 0.0 else -1.0
            dev = math.atan2(math.hypot(w[0], w[2]), abs(w[1]))  # [rad] angle to ±y
            if dev > AXIS_TOLERANCE:
                raise ModelError(
                    f"{src}: arm joint '{j.name}' rotates about {np.round(w, 4).tolist()} in "
                    f"the world, {dev:.3g} rad off ±y; a planar arm needs axes along ±y: lock "
                    f"it with `lock = {{ {j.name} = 0.0 }}` in the scenario or "
                    f"`--lock {j.name}=0`")
            if dev > 0.0:
                y = np.array([0.0, sign, 0.0])
                fix = pin.exp3(np.cross(w, y) / np.linalg.norm(np.cross(w, y)) * dev)
                parent = data.oMi[model.parents[jid]].rotation
                placement = model.jointPlacements[jid]
                placement.rotation = parent.T @ fix @ parent @ placement.rotation
                model.jointPlacements[jid] = placement
                largest = max(largest, dev)
            signs.append(int(sign))
        pin.computeJointJacobians(model, data, pin.neutral(model))
        pin.updateFramePlacements(model, data)
        return signs, largest

    @staticmethod
    def _check_lock(tree: UrdfTree, lock: dict[str, float], base_names: list[str]) -> None:
        """Refuse a lock that names no movable joint, a base joint, or a bad angle."""
        src = tree.source
        movable = [n for n, jj in tree.joints.items() if jj.kind != "fixed" and n not in base_names]
        for name, angle in lock.items():
            j = tree.joints.get(name)
            if j is None or j.kind == "fixed":
                raise ModelError(f"{src}: lock names joint '{name}', which is not a movable "
                                 f"joint of the arm; movable joints: {', '.join(movable)}")
            if name in base_names:
                raise ModelError(f"{src}: lock names base joint '{name}'; only arm joints can "
                                 f"be locked")
            if j.kind not in ("revolute", "continuous"):
                raise ModelError(f"{src}: lock names {j.kind} joint '{name}'; uavarm locks "
                                 f"revolute and continuous joints")
            if isinstance(angle, bool) or not isinstance(angle, int | float) \
                    or not math.isfinite(angle):
                raise ModelError(f"{src}: lock {name} = {angle!r}: the angle must be a finite "
                                 f"number of radians")
            if j.kind == "revolute" and not j.lower - 1e-12 <= angle <= j.upper + 1e-12:
                raise ModelError(f"{src}: lock {name} = {angle:g} rad is outside the joint's "
                                 f"limits [{j.lower:g}, {j.upper:g}] rad")

    @staticmethod
    def _reduce(model: pin.Model, lock: dict[str, float]) -> pin.Model:
        """Pinocchio's ``buildReducedModel``: the locked joints fixed at their angles [rad]."""
        q = pin.neutral(model)
        ids = []
        for name, angle in lock.items():
            jid = model.getJointId(name)
            jm = model.joints[jid]
            if jm.nq == 2:  # continuous: (cos, sin)
                q[jm.idx_q:jm.idx_q + 2] = (math.cos(angle), math.sin(angle))
            else:
                q[jm.idx_q] = angle
            ids.append(jid)
        return pin.buildReducedModel(model, sorted(ids), q)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_urdf(cls, path: str | os.PathLike[str], ee_frame: str | None = None,
                  thrust: ThrustParameters | None = None,
                  lock: Mapping[str, float] | None = None) -> AerialManipulator:
        """Load a URDF file. See the class docstring for what is accepted and raised."""
        p = Path(path)
        if (why := input_problem(p, MAX_INPUT_BYTES)) and p.exists() and not p.is_dir():
            raise ModelError(f"{p}: {why}")
        try:
            text = p.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ModelError(f"{p}: no such file") from None
        except IsADirectoryError:
            raise ModelError(f"{p}: is a folder, not a URDF file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ModelError(f"{p}: cannot be read ({exc})") from None
        return cls(parse_urdf(text, str(p)), text, ee_frame, thrust, lock)

    @classmethod
    def from_xml(cls, xml: str, ee_frame: str | None = None,
                 thrust: ThrustParameters | None = None,
                 source: str = "<string>",
                 lock: Mapping[str, float] | None = None) -> AerialManipulator:
        """Build from URDF text; ``source`` names it in messages."""
        return cls(parse_urdf(xml, source), xml, ee_frame, thrust, lock)

    @staticmethod
    def _find_base(tree: UrdfTree) -> tuple[str, list[str]]:
        """Return the body link and the names of the explicit base joints (empty if none)."""
        src = tree.source
        if tree.root != "world":
            for j in tree.joints.values():
                if j.kind in ("prismatic", "planar", "floating"):
                    raise ModelError(
                        f"{src}: extra base joint '{j.name}' ({j.kind}): with root link "
                        f"'{tree.root}' as the body, uavarm adds the planar base (x, z, pitch) "
                        f"itself; a URDF with its own base starts from a link named 'world'")
            return tree.root, []
        movable, link = [], "world"
        while True:
            children = tree.child_joints(link)
            if not children:
                break
            if len(children) > 1:
                raise ModelError(f"{src}: the base chain branches at link '{link}' "
                                 f"({', '.join(c.name for c in children)})")
            j = children[0]
            link = j.child
            if j.kind == "fixed":
                continue
            movable.append(j)
            if j.kind in ("revolute", "continuous"):
                break
        kinds = [j.kind for j in movable]
        found = ", ".join(f"{j.kind} '{j.name}'" for j in movable) or "none"
        if kinds != ["prismatic", "prismatic", "revolute"]:
            if kinds and kinds[-1] == "continuous":
                raise ModelError(f"{src}: base pitch joint '{movable[-1].name}' is continuous; "
                                 f"make it revolute with wide limits (continuous gives nq != nv)")
            n_prism = kinds.count("prismatic")
            problem = ("missing base joint" if len(movable) < 3 or "revolute" not in kinds
                       else "extra base joint") if n_prism <= 2 else "extra base joint"
            raise ModelError(f"{src}: {problem}: from 'world' the base must be prismatic x "
                             f"(base_x), prismatic z (base_z), revolute pitch (base_pitch); "
                             f"found {found}")
        return link, [j.name for j in movable]

    @staticmethod
    def _find_arm(tree: UrdfTree, body: str, ee_frame: str | None,
                  locked: set[str] = frozenset()) -> tuple[str, list]:
        src = tree.source
        if ee_frame is not None and ee_frame not in tree.links:
            names = [n for n in tree.links if n not in ("world",)]
            raise ModelError(f"{src}: EE frame '{ee_frame}' does not exist; links are "
                             f"{', '.join(names)}")
        below = tree.descendants(body)
        if ee_frame is None and "ee" in below:
            ee_frame = "ee"
        if ee_frame is None:
            best, best_n = None, 0
            for link in below:
                if tree.child_joints(link):
                    continue  # not a leaf
                path = tree.path_from_root(link)
                n = sum(j.kind != "fixed" and j.name not in locked for j in path)
                if n > best_n:
                    best, best_n = link, n
            if best is None:
                raise ModelError(f"{src}: no arm: no movable joint below the body '{body}'")
            ee_frame = best
        if ee_frame not in below:
            raise ModelError(f"{src}: EE frame '{ee_frame}' is not below the body '{body}'")
        path = tree.path_from_root(ee_frame)
        start = next(i for i, j in enumerate(path) if j.parent == body)
        arm = []
        for j in path[start:]:
            if j.kind == "fixed" or j.name in locked:
                continue
            if j.kind != "revolute":
                raise ModelError(f"{src}: arm joint '{j.name}' is {j.kind}; arm joints must be "
                                 f"revolute (with limits) about ±y")
            arm.append(j)
        if not arm:
            raise ModelError(f"{src}: no arm joint between the body '{body}' and EE frame "
                             f"'{ee_frame}'")
        arm_names = {j.name for j in arm}
        base_names = {j.name for j in tree.path_from_root(body)}
        for j in tree.joints.values():
            if j.kind != "fixed" and j.name not in arm_names | base_names | locked:
                raise ModelError(f"{src}: joint '{j.name}' ({j.kind}) is neither a base joint "
                                 f"nor on the arm chain to '{ee_frame}' (the arm branches); "
                                 f"uavarm models one arm: lock it with "
                                 f"`lock = {{ {j.name} = 0.0 }}` or `--lock {j.name}=0`")
        return ee_frame, arm

    # ------------------------------------------------------------------ configurations
    def configuration(self, base: ArrayLike = (0.0, 0.0, 0.0),
                      q_arm: ArrayLike | None = None) -> NDArray[np.float64]:
        """Full configuration from a base pose (x [m], z [m], pitch [rad]) and arm angles [rad]."""
        q = np.zeros(self.nq)
        q[:N_BASE] = base
        if q_arm is not None:
            q[N_BASE:] = q_arm
        return q

    def within_limits(self, q_arm: ArrayLike, tol: float = 1e-12) -> bool:
        """True when every arm angle lies inside its URDF limits (± ``tol`` rad)."""
        q = np.asarray(q_arm, dtype=float)
        return bool(np.all(q >= self.arm_lower - tol) and np.all(q <= self.arm_upper + tol))

    # ------------------------------------------------------------------ kinematics (hot paths)
    def ee_position(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """EE position (x, z) [m] in the world for a full configuration ``q`` (nq,)."""
        pin.forwardKinematics(self.model, self.data, q)
        t = pin.updateFramePlacement(self.model, self.data, self.ee_frame_id).translation
        return t[0:3:2]

    def ee_jacobian(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """Jacobian (2, nv) of the EE's world (x, z) velocity [m/s] with respect to ``v``."""
        return pin.computeFrameJacobian(self.model, self.data, q, self.ee_frame_id, _LWA)[0:3:2]

    def ee_in_body(self, q_arm: NDArray[np.float64]) -> NDArray[np.float64]:
        """EE position (x, z) [m] in the body frame (origin at the body centre, body axes)."""
        qb = self._qbuf
        qb[N_BASE:] = q_arm
        pin.forwardKinematics(self.model, self.data, qb)
        return pin.updateFramePlacement(self.model, self.data,
                                        self.ee_frame_id).translation[0:3:2]

    def arm_jacobian_in_body(self, q_arm: NDArray[np.float64]) -> NDArray[np.float64]:
        """Jacobian (2, n_arm) of the EE's body-frame (x, z) with respect to the arm angles."""
        qb = self._qbuf
        qb[N_BASE:] = q_arm
        return pin.computeFrameJacobian(self.model, self.data, qb, self.ee_frame_id,
                                        _LWA)[0:3:2, N_BASE:]

    def ee_in_body_batch(self, q_arm: ArrayLike) -> NDArray[np.float64]:
        """Vectorised :meth:`ee_in_body` for arm angles (..., n_arm) -> (..., 2) [m].

        Uses the planar geometry read from the Pinocchio model at load time (shoulder point and
        link vectors); a test checks it against :meth:`ee_in_body`.
        """
        q = np.asarray(q_arm, dtype=float)
        phi = np.cumsum(q * self.arm_axis_signs, axis=-1)
        p = np.broadcast_to(self.mount, q.shape[:-1] + (2,)).copy()
        for k in range(self.n_arm):
            p += _rot(phi[..., k], self.link_vectors[k])
        return p

    def hover_pitch_moment(self, q_arm: ArrayLike) -> NDArray[np.float64]:
        """Moment about the pitch axis [N m] the rotors must supply to hold the vehicle level
        (pitch 0) and still with the arm at ``q_arm`` (..., n_arm): the pitch entry of the
        generalised gravity, vectorised (a test checks it against Pinocchio)."""
        q = np.asarray(q_arm, dtype=float)
        phi = np.cumsum(q * self.arm_axis_signs, axis=-1)
        joint = np.broadcast_to(self.mount, q.shape[:-1] + (2,)).copy()
        mx = np.full(q.shape[:-1], self.body_mass * self.body_com_x)
        for k in range(self.n_arm):
            com = joint + _rot(phi[..., k], self.link_coms[k])
            mx = mx + self.link_masses[k] * com[..., 0]
            joint = joint + _rot(phi[..., k], self.link_vectors[k])
        return -GRAVITY * mx

    def hover_moment_budget(self) -> float:
        """Largest pitch moment [N m] the two rotor pairs give while carrying the vehicle's
        weight: ``rotor_arm * min(m g, 2 T_max - m g)``."""
        w = self.total_mass * GRAVITY
        return self.thrust.rotor_arm * max(0.0, min(w, 2 * self.thrust.max_thrust_per_side - w))

    @staticmethod
    def body_to_world(base: ArrayLike, p_body: ArrayLike) -> NDArray[np.float64]:
        """Map body-frame points (..., 2) to the world for base pose (x, z, pitch)."""
        b = np.asarray(base, dtype=float)
        return b[:2] + _rot(b[2], np.asarray(p_body, dtype=float))

    @staticmethod
    def world_to_body(base: ArrayLike, p_world: ArrayLike) -> NDArray[np.float64]:
        """Map world points (..., 2) into the body frame of base pose (x, z, pitch)."""
        b = np.asarray(base, dtype=float)
        return _rot(-b[2], np.asarray(p_world, dtype=float) - b[:2])

    # ------------------------------------------------------------------ reach and IK
    def reach_annulus(self) -> tuple[float, float]:
        """Distances (r_min, r_max) [m] from the shoulder that the EE can reach.

        Exact for two joints (the elbow limits decide r_min); for more joints r_max is the sum of
        the link lengths and r_min the smallest distance over a dense grid of the joint ranges.
        """
        if self._annulus is None:
            self._annulus = self._reach_annulus()
        return self._annulus

    def _reach_annulus(self) -> tuple[float, float]:
        if self.n_arm == 1:
            r = float(self.link_lengths[0])
            return r, r
        if self.n_arm == 2:
            a, b = self.link_vectors
            base = math.atan2(b[1], b[0]) - math.atan2(a[1], a[0])
            lo, hi = self.arm_lower[1], self.arm_upper[1]
            s = self.arm_axis_signs[1]
            # gamma = angle between link 1 and link 2 directions (complex-plane convention)
            g = np.array([base - s * lo, base - s * hi])
            gmin, gmax = g.min(), g.max()
            cands = list(g)
            for target in (0.0, math.pi):
                k0 = math.ceil((gmin - target) / (2 * math.pi))
                k1 = math.floor((gmax - target) / (2 * math.pi))
                cands += [target + 2 * math.pi * k for k in range(k0, k1 + 1)]
            la, lb = self.link_lengths
            r = np.sqrt(np.maximum(la**2 + lb**2 + 2 * la * lb * np.cos(np.array(cands)), 0.0))
            return float(r.min()), float(r.max())
        per_joint = max(5, int(round(2e5 ** (1.0 / (self.n_arm - 1)))))  # about 2e5 samples
        grids = np.meshgrid(*[np.linspace(lo, hi, per_joint) for lo, hi in
                              zip(self.arm_lower[1:], self.arm_upper[1:], strict=True)],
                            indexing="ij")
        q = np.stack([np.zeros_like(grids[0]), *grids], axis=-1).reshape(-1, self.n_arm)
        r = np.linalg.norm(self.ee_in_body_batch(q) - self.mount, axis=-1)
        return float(r.min()), float(self.link_lengths.sum())

    @property
    def reach(self) -> float:
        """The arm's full length, the sum of its link lengths [m] (DESIGN.md's accuracy scale)."""
        return float(self.link_lengths.sum())

    def ik_solutions(self, target: ArrayLike, base: ArrayLike | None = None) -> list[NDArray]:
        """Every analytic 2-link IK solution inside the joint limits (0, 1 or 2 of them).

        Parameters
        ----------
        target
            EE target (x, z) [m]: in the world when ``base`` (x, z, pitch) is given, else in the
            body frame.

        Raises
        ------
        ModelError
            When the arm does not have exactly two joints (:meth:`ik` serves every arm).
        """
        if self.n_arm != 2:
            raise ModelError(f"{self.source}: analytic IK needs a 2-joint arm, this one has "
                             f"{self.n_arm}; use ik")
        return self._ik2(self._target_in_body(target, base))[0]

    def ik(self, target: ArrayLike, base: ArrayLike | None = None, branch: str | None = None,
           q_ref: ArrayLike | None = None) -> NDArray[np.float64]:
        """Inverse kinematics of the arm, for any number of joints.

        Two joints: the analytic solution (of ``branch``, else the one nearest ``q_ref``).
        One or three and more joints: the redundancy is resolved by **the configuration
        nearest ``q_ref``** (Euclidean in joint space) among those that put the EE on the target
        inside the joint limits: Newton steps on the EE error with the rest of each step pulling
        toward ``q_ref`` in the Jacobian's null space (a local minimum of the joint-space
        distance; :meth:`_ik_nearest`). Along a trajectory,
        pass the previous sample's solution as ``q_ref``: the solution then moves continuously
        and never flips branch between samples.

        Parameters
        ----------
        target
            EE target (x, z) [m], in the world if ``base`` (x [m], z [m], pitch [rad]) is given,
            else in the body frame.
        branch
            Two joints only: ``"positive"`` or ``"negative"``, the sign of the elbow angle;
            ``None`` picks the solution nearest ``q_ref``.
        q_ref
            (n_arm,) [rad] the reference posture (default: zeros, the straight arm, clipped into
            the limits).

        Returns
        -------
        ndarray (n_arm,)
            Joint angles [rad], inside the joint limits.

        Raises
        ------
        UnreachableError
            When the target is outside the reach, or no solution (of the branch asked for)
            respects the joint limits; the message says which.
        """
        if branch not in (None, "positive", "negative"):
            raise ValueError(f"branch must be 'positive', 'negative' or None, got {branch!r}")
        p = self._target_in_body(target, base)
        if q_ref is not None:
            ref = np.asarray(q_ref, dtype=float)
            if ref.shape != (self.n_arm,) or not all(math.isfinite(v) for v in ref.tolist()):
                raise ValueError(f"q_ref must be {self.n_arm} finite joint angles [rad], "
                                 f"got {q_ref!r}")
        if self.n_arm != 2:
            if branch is not None:
                raise ValueError(f"branch is for 2-joint arms; this one has {self.n_arm} joints")
            return self._ik_nearest(p, None if q_ref is None else ref)
        sols, why = self._ik2(p)
        if branch is not None:
            sign = 1.0 if branch == "positive" else -1.0
            sols = [s for s in sols if sign * s[1] >= 0.0]
            if not sols:
                why = why or f"the {branch}-elbow solution violates the joint limits"
        if not sols:
            raise UnreachableError(f"target {np.round(p, 4).tolist()} m (body frame) is "
                                   f"unreachable: {why}")
        if len(sols) == 1:
            return sols[0]
        r0, r1 = (0.0, 0.0) if q_ref is None else ref.tolist()
        return min(sols, key=lambda s: (s[0] - r0) ** 2 + (s[1] - r1) ** 2)

    def _planar_fk(self, q: NDArray) -> tuple[NDArray, NDArray]:
        """Body-frame EE (2,) [m] and its Jacobian (2, n_arm) from the planar geometry read
        from the model at load (a test holds both to Pinocchio's)."""
        phi = np.cumsum(q * self.arm_axis_signs)
        c, s = np.cos(phi), np.sin(phi)
        lx, lz = self.link_vectors[:, 0], self.link_vectors[:, 1]
        seg = np.stack((c * lx + s * lz, -s * lx + c * lz), axis=1)  # (n, 2) rotated links
        tail = np.cumsum(seg[::-1], axis=0)[::-1]  # joint k to the EE
        # d/dphi of a rotation about +y of (x, z) is (z, -x); phi_k moves links k..n
        jac = np.stack((tail[:, 1], -tail[:, 0])) * self.arm_axis_signs
        return self.mount + tail[0], jac

    def _ik_iterate(self, p: NDArray, q: NDArray, ref: NDArray | None, iters: int) -> NDArray:
        """Up to ``iters`` clipped Newton steps on the EE error; with ``ref``, each step also
        moves toward ``ref`` in the null space of the Jacobian of the joints not held at a
        limit. Stops when a step changes no angle by more than 1e-12 rad."""
        lo, hi = self.arm_lower, self.arm_upper
        eye_n = np.eye(self.n_arm)
        for _ in range(iters):
            ee, jac = self._planar_fk(q)
            e = p - ee
            g = jac.T @ e  # joints pushed against a limit are held there this step
            free = ~(((q <= lo + 1e-12) & (g < 0)) | ((q >= hi - 1e-12) & (g > 0)))
            J = jac * free
            JJt = J @ J.T
            det = JJt[0, 0] * JJt[1, 1] - JJt[0, 1] ** 2
            Jp = J.T @ np.linalg.inv(JJt + (0.0 if det > 1e-10 else 1e-4) * np.eye(2))
            step = Jp @ e
            if ref is not None:
                step += (eye_n - Jp @ J) @ ((ref - q) * free)
            q_new = np.clip(q + step, lo, hi)
            if float(np.max(np.abs(q_new - q))) < 1e-12:
                return q_new
            q = q_new
        return q

    def _ik_nearest(self, p: NDArray, q_ref: NDArray | None, *, tol: float = 1e-10,
                    max_iter: int = 100) -> NDArray[np.float64]:
        """The arm angles nearest ``q_ref`` that put the EE at body-frame ``p`` (see :meth:`ik`).

        Each iteration takes the minimum-norm step that removes the EE error (damped near
        singular postures) plus the projection of ``q_ref - q`` onto the Jacobian's null space,
        then clips to the joint limits; a joint held at a limit leaves the step to the others.
        Starts from ``q_ref`` (continuity), then from the middle of the joint ranges and from
        the points a quarter and three quarters of the way from the lower to the upper limits.
        """
        lo, hi = self.arm_lower, self.arm_upper
        n = self.n_arm
        ref = np.clip(np.zeros(n) if q_ref is None else q_ref, lo, hi)
        starts = [ref, 0.5 * (lo + hi), 0.75 * lo + 0.25 * hi, 0.25 * lo + 0.75 * hi]
        best_err = math.inf
        for q in starts:
            q = self._ik_iterate(p, q.copy(), ref, max_iter)  # toward the target and q_ref
            q = self._ik_iterate(p, q, None, 20)  # Newton steps only: polish the EE error
            err = float(np.hypot(*(p - self._planar_fk(q)[0])))
            if err < tol:
                return q
            best_err = min(best_err, err)
        r_min, r_max = self.reach_annulus()
        d = float(np.hypot(*(p - self.mount)))
        if not r_min - 1e-9 <= d <= r_max + 1e-9:
            why = (f"it is {d:.4f} m from the shoulder, outside the arm's "
                   f"[{r_min:.4f}, {r_max:.4f}] m")
        else:
            why = (f"inside the joint limits [{self.arm_lower.round(3).tolist()}, "
                   f"{self.arm_upper.round(3).tolist()}] rad the EE gets no nearer than "
                   f"{best_err:.3g} m")
        raise UnreachableError(f"target {np.round(p, 4).tolist()} m (body frame) is unreachable: "
                               f"{why}")

    def _target_in_body(self, target: ArrayLike, base: ArrayLike | None) -> NDArray:
        p = np.asarray(target, dtype=float)
        if p.shape != (2,) or not (math.isfinite(p[0]) and math.isfinite(p[1])):
            raise ValueError(f"target must be a finite (x, z) pair, got {target!r}")
        return p if base is None else self.world_to_body(base, p)

    def _ik2(self, p_body: NDArray) -> tuple[list[NDArray], str]:
        """Both elbow branches; returns (solutions inside the limits, why none if empty)."""
        if self.n_arm != 2:
            raise ModelError(f"{self.source}: analytic IK needs a 2-joint arm, this one has "
                             f"{self.n_arm}; use ik")
        a, b, la, lb, psi0, mx, mz, s1, s2 = self._ik_consts
        px, pz = p_body.tolist()
        d = complex(px - mx, pz - mz)
        r = abs(d)
        c = (r * r - la * la - lb * lb) / (2 * la * lb)
        if c > 1.0 + 1e-12 or c < -1.0 - 1e-12:
            return [], (f"it is {r:.4f} m from the shoulder, outside the arm's "
                        f"[{abs(la - lb):.4f}, {la + lb:.4f}] m")
        gamma = math.acos(min(1.0, max(-1.0, c)))
        out: list[NDArray] = []
        phid = math.atan2(d.imag, d.real)
        for g in (gamma, -gamma) if gamma > 0.0 else (gamma,):
            # planar rotation by theta about +y multiplies x + iz by exp(-i theta)
            psi = psi0 - g
            w = a + b * complex(math.cos(-psi), math.sin(-psi))
            phi1 = math.atan2(w.imag, w.real) - phid
            q = self._into_limits([s1 * _wrap(phi1), s2 * _wrap(psi)])
            if q is not None:
                out.append(q)
        why = "" if out else "every elbow branch violates the joint limits " + \
            f"[{self.arm_lower.round(3).tolist()}, {self.arm_upper.round(3).tolist()}] rad"
        return out, why

    def _into_limits(self, q: list[float]) -> NDArray | None:
        """Shift angles [rad] by multiples of 2*pi into the limits if possible."""
        out = []
        for qi, (lo, hi) in zip(q, self._limits, strict=True):
            for k in (0, 1, -1, 2, -2):
                v = qi + 2 * math.pi * k
                if lo - 1e-12 <= v <= hi + 1e-12:
                    out.append(min(max(v, lo), hi))
                    break
            else:
                return None
        return np.array(out)

    def ik_numeric(self, target: ArrayLike, base: ArrayLike | None = None,
                   q0: ArrayLike | None = None, *, tol: float = 1e-10, damping: float = 1e-3,
                   max_iter: int = 200, restarts: int = 8,
                   rng: np.random.Generator | None = None) -> NDArray[np.float64]:
        """Numeric IK for any number of arm joints: damped least squares on Pinocchio's Jacobian,
        with random restarts. It finds *a* solution, not the one nearest a reference: the
        controllers use :meth:`ik`; this one is an independent cross-check (its tests hold the
        analytic IK to it).

        Iterates ``dq = J^T (J J^T + damping^2 I)^-1 e`` on the EE's body-frame (x, z) error,
        clamping to the joint limits. Starts from ``q0`` (default: mid-range), then from
        ``restarts`` random configurations drawn from ``rng`` (default: seed 0).

        Returns
        -------
        ndarray (n_arm,)
            Arm angles [rad] inside the limits with EE error below ``tol`` [m].

        Raises
        ------
        UnreachableError
            When no start converges to within ``tol``; the message gives the best error.
        """
        p = self._target_in_body(target, base)
        rng = np.random.default_rng(0) if rng is None else rng
        lo, hi = self.arm_lower, self.arm_upper
        starts = [np.clip(np.zeros(self.n_arm) if q0 is None else np.asarray(q0, float), lo, hi)]
        starts += [rng.uniform(lo, hi) for _ in range(restarts)]
        best_err, eye = np.inf, np.eye(2)
        for q in starts:
            q = q.copy()
            for _ in range(max_iter):
                e = p - self.ee_in_body(q)
                err = float(np.hypot(e[0], e[1]))
                if err < tol:
                    return q
                J = self.arm_jacobian_in_body(q)
                q = np.clip(q + J.T @ np.linalg.solve(J @ J.T + damping**2 * eye, e), lo, hi)
            best_err = min(best_err, err)
        raise UnreachableError(f"target {np.round(p, 4).tolist()} m (body frame) is unreachable "
                               f"inside the joint limits: best EE error {best_err:.3g} m after "
                               f"{restarts + 1} starts")

    # ------------------------------------------------------------------ dynamics (hot paths)
    def mass_matrix(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """Joint-space mass matrix M(q) (nv, nv) [kg, kg m, kg m^2] of the full body."""
        return pin.crba(self.model, self.data, q)

    def bias_forces(self, q: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
        """Coriolis, centrifugal and gravity forces C(q, v) v + g(q) (nv,) [N, N m]."""
        return pin.nonLinearEffects(self.model, self.data, q, v)

    def gravity_forces(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """Generalised gravity g(q) (nv,) [N, N m]."""
        return pin.computeGeneralizedGravity(self.model, self.data, q)

    def forward_dynamics(self, q: NDArray[np.float64], v: NDArray[np.float64],
                         tau: NDArray[np.float64]) -> NDArray[np.float64]:
        """Accelerations (nv,) of the full body under generalised forces ``tau`` (ABA)."""
        return pin.aba(self.model, self.data, q, v, tau)

    def inverse_dynamics(self, q: NDArray[np.float64], v: NDArray[np.float64],
                         a: NDArray[np.float64]) -> NDArray[np.float64]:
        """Generalised forces (nv,) that produce accelerations ``a`` (RNEA)."""
        return pin.rnea(self.model, self.data, q, v, a)

    def arm_inverse_dynamics(self, q: NDArray[np.float64], v: NDArray[np.float64],
                             a: NDArray[np.float64]) -> NDArray[np.float64]:
        """Arm torques (n_arm,) [N m] for the full motion (q, v, a), the base prescribed."""
        return pin.rnea(self.model, self.data, q, v, a)[N_BASE:]

    def arm_forward_dynamics(self, q: NDArray[np.float64], v: NDArray[np.float64],
                             base_acc: NDArray[np.float64],
                             tau_arm: NDArray[np.float64]) -> NDArray[np.float64]:
        """Arm accelerations (n_arm,) [rad/s^2] with the base motion prescribed.

        Solves ``M_aa qdd_a = tau_arm - (M_ab base_acc + h_a(q, v))``: the arm's equations in the
        frame of a base that moves with (q[:3], v[:3], base_acc) whatever the arm does.
        """
        a = self._abuf
        a[:N_BASE] = base_acc  # the arm entries stay 0
        rhs = tau_arm - pin.rnea(self.model, self.data, q, v, a)[N_BASE:]
        M = pin.crba(self.model, self.data, q)
        if self.n_arm == 2:  # Cramer's rule: a 2 x 2 solve without LAPACK's call overhead
            m00, m01, _, m11 = M[3:, 3:].ravel().tolist()
            r0, r1 = rhs.tolist()
            det = m00 * m11 - m01 * m01
            if not det > 0.0:  # masses so small that M_aa is singular in floating point
                raise ModelError(f"{self.source}: the arm's mass matrix is singular (det "
                                 f"{det:.3g}): its link masses or inertias are too small")
            return np.array(((m11 * r0 - m01 * r1) / det, (m00 * r1 - m01 * r0) / det))
        try:
            return np.linalg.solve(M[N_BASE:, N_BASE:], rhs)
        except np.linalg.LinAlgError:
            raise ModelError(f"{self.source}: the arm's mass matrix is singular: its link "
                             f"masses or inertias are too small") from None

    def body_wrench(self, q: NDArray[np.float64], v: NDArray[np.float64],
                    a: NDArray[np.float64]) -> NDArray[np.float64]:
        """Wrench the arm exerts on the UAV body during the motion (q, v, a).

        Returns
        -------
        ndarray (3,)
            (F_x [N], F_z [N], M_y [N m]) in world axes, the moment about the body centre: the
            arm's weight (static moment) plus its inertial reaction (dynamic moment), exact.
        """
        d = self.data
        pin.rnea(self.model, d, q, v, a)  # fills d.f: joint forces in the joints' local frames
        j = self.arm_joint_ids[0]
        # force of the body on the arm, moved into the body frame (about the body centre)
        fx, _, fz, _, my, _ = d.liMi[j].act(d.f[j]).vector.tolist()
        th = float(q[2])
        c, s = math.cos(th), math.sin(th)
        # rotate by the pitch into world axes and take the reaction (the arm on the body)
        return np.array((-(c * fx + s * fz), s * fx - c * fz, -my))

    # ------------------------------------------------------------------ mass properties
    def center_of_mass(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """Centre of mass (x, z) [m] of the whole vehicle in the world."""
        return pin.centerOfMass(self.model, self.data, q)[0:3:2]

    # ------------------------------------------------------------------ summary
    def summary(self) -> dict[str, Any]:
        """Plain-data description (JSON-ready) of the model: what ``uavarm info`` prints."""
        r_min, r_max = self.reach_annulus()
        t = self.thrust
        return {
            "name": self.name,
            "source": self.source,
            "nq": self.nq,
            "nv": self.nv,
            "base": {
                "joints": "explicit chain from 'world'" if self.explicit_base
                else "composite root joint 'base' added by uavarm",
                "body_link": self.body_link,
                "coordinates": ["x [m]", "z [m]", "pitch [rad]"],
            },
            "arm_joints": [
                {"name": j.name, "lower_rad": j.lower, "upper_rad": j.upper,
                 "effort_Nm": j.effort, "velocity_rad_s": j.velocity,
                 "axis": "+y" if j.axis_sign > 0 else "-y", "link_mass_kg": j.link_mass}
                for j in self.arm_joints
            ],
            "locked_joints": [{"name": n, "angle_rad": a} for n, a in self.locked],
            "axis_projection_rad": self.axis_projection,
            "ee_frame": self.ee_frame,
            "mount_offset_m": self.mount.tolist(),
            "link_lengths_m": self.link_lengths.tolist(),
            "reach_m": self.reach,
            "reach_annulus_m": [r_min, r_max],
            "mass_kg": {"total": self.total_mass, "body": self.body_mass, "arm": self.arm_mass},
            "thrust": {"rotor_arm_m": t.rotor_arm, "max_thrust_per_side_N": t.max_thrust_per_side,
                       "pitch_limit_rad": t.pitch_limit,
                       "hover_thrust_fraction": self.total_mass * GRAVITY / t.max_total_thrust},
        }

    def __repr__(self) -> str:
        return (f"AerialManipulator({self.name!r}, arm={[j.name for j in self.arm_joints]}, "
                f"ee={self.ee_frame!r}, mass={self.total_mass:.3f} kg)")
