"""CasADi twin of the aerial manipulator's planar dynamics, generated from the Pinocchio model.

The PyPI Pinocchio has no CasADi bindings, so the symbolic model is built here from the numbers
Pinocchio loaded from the URDF: each arm joint's placement in its parent joint's frame (offset
in x-z and a fixed rotation about y), its axis sign, and each moving body's mass, centre of mass
and inertia about y. From them the positions and angles of every body are composed symbolically;
a planar recursive Newton-Euler pass (RNEA) gives the generalised forces of any motion; the mass
matrix is its exact derivative with respect to the accelerations (RNEA is linear in them), the
bias forces its value at zero acceleration, and the arm's forward dynamics a small linear solve.
No equation is typed in from a paper; a test proves every function equal to Pinocchio's CRBA,
non-linear effects, ABA and kinematics to 1e-9 on random states of every shipped URDF and of
generated arms of 1, 4 and 5 joints (``tests/test_symbolic.py``: one test case per robot).

Rotation convention (as in :mod:`uavarm.model`): a rotation by theta about +y maps (x, z) to
(x cos theta + z sin theta, -x sin theta + z cos theta).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from uavarm.errors import ModelError
from uavarm.model import GRAVITY, N_BASE

if TYPE_CHECKING:
    from uavarm.model import AerialManipulator


_PER_BODY = 8  # numbers per body in PlanarArmModel.parameters


@dataclass(frozen=True)
class PlanarBody:
    """A moving body of the planar chain, in its joint's frame (x, z) [m]."""

    offset: tuple[float, float]  # [m] joint origin in the parent joint's frame
    angle: float  # [rad] fixed rotation about y of the joint placement
    axis_sign: float  # +1 or -1: the joint turns about +y or -y (0 for the base)
    mass: float  # [kg]
    com: tuple[float, float]  # [m] centre of mass in the joint frame
    inertia_yy: float  # [kg m^2] about y through the centre of mass


@dataclass(frozen=True)
class PlanarArmModel:
    """The planar parameters of an :class:`~uavarm.model.AerialManipulator` (body first)."""

    body: PlanarBody  # offset/angle: the body frame at q = 0 relative to the base coordinates
    links: tuple[PlanarBody, ...]
    ee_offset: tuple[float, float]  # [m] EE frame origin in the last arm joint's frame
    gravity: float = GRAVITY  # [m/s^2] along -z

    @classmethod
    def from_robot(cls, robot: AerialManipulator) -> PlanarArmModel:
        """Read the planar parameters from the robot's Pinocchio model.

        Raises
        ------
        ModelError
            When a joint placement rotates about an axis other than y, or the arm is not a
            serial chain hanging from the body.
        """
        m = robot.model

        def planar(M: pin.SE3, what: str) -> tuple[tuple[float, float], float]:
            R = M.rotation
            if abs(R[1, 1] - 1.0) > 1e-12 or np.max(np.abs(R[1, [0, 2]])) > 1e-12:
                raise ModelError(f"{robot.source}: {what} rotates out of the x-z plane")
            return (float(M.translation[0]), float(M.translation[2])), math.atan2(R[0, 2], R[0, 0])

        def body(jid: int, sign: float, placement: pin.SE3, what: str) -> PlanarBody:
            offset, angle = planar(placement, what)
            inertia = m.inertias[jid]
            lever = inertia.lever
            return PlanarBody(offset, angle, sign, float(inertia.mass),
                              (float(lever[0]), float(lever[2])), float(inertia.inertia[1, 1]))

        data = m.createData()
        pin.forwardKinematics(m, data, pin.neutral(m))
        pin.updateFramePlacements(m, data)
        base = body(robot.base_joint_id, 0.0, data.oMi[robot.base_joint_id], "the base")
        chain = [robot.base_joint_id, *robot.arm_joint_ids]
        for parent, jid in zip(chain[:-1], chain[1:], strict=True):
            if m.parents[jid] != parent:
                raise ModelError(f"{robot.source}: arm joint '{m.names[jid]}' does not follow "
                                 f"'{m.names[parent]}' in a serial chain")
        frame = m.frames[robot.ee_frame_id]
        try:
            links = [body(jid, float(sign), m.jointPlacements[jid],
                          f"the placement of joint '{m.names[jid]}'")
                     for jid, sign in zip(robot.arm_joint_ids, robot.arm_axis_signs,
                                          strict=True)]
            ee_offset, _ = planar(frame.placement, f"EE frame '{frame.name}'")
        except ModelError:
            # joint frames turned out of the plane (published URDFs: an axis along local z
            # turned onto world y): every arm axis is along world ±y, so each body is described
            # in a frame at its joint's origin that is world-aligned at q = 0 and turns with it
            links, ee_offset = cls._world_aligned(robot, data)
        return cls(base, tuple(links), ee_offset, float(-m.gravity.linear[2]))

    def parameters(self) -> NDArray[np.float64]:
        """The model's numbers as one vector, the layout :meth:`symbolic` reads: per body
        (the body first, then each link) offset x, z [m], angle [rad], axis sign, mass [kg],
        centre of mass x, z [m], inertia about y [kg m^2]; then the EE offset x, z [m] and
        gravity [m/s^2]."""
        out: list[float] = []
        for b in (self.body, *self.links):
            out += [*b.offset, b.angle, b.axis_sign, b.mass, *b.com, b.inertia_yy]
        return np.array([*out, *self.ee_offset, self.gravity], dtype=float)

    @staticmethod
    def parameter_count(n_arm: int) -> int:
        """Length of :meth:`parameters` for an arm of ``n_arm`` joints."""
        return _PER_BODY * (n_arm + 1) + 3

    @classmethod
    def symbolic(cls, theta: ca.SX, zeros: tuple[bool, ...] | None = None) -> PlanarArmModel:
        """A model whose numbers are the entries of the symbol ``theta`` (the layout of
        :meth:`parameters`), so that one set of CasADi functions serves every arm of that
        number of joints (:meth:`SymbolicDynamics.from_model` with ``theta``). The entries
        flagged in ``zeros`` are the constant 0 instead (their ``theta`` entries are unused):
        the expressions then leave out the terms they cancel."""
        count = theta.shape[0]
        n = (count - 3) // _PER_BODY - 1
        if n < 1 or cls.parameter_count(n) != count:
            raise ModelError(f"a symbolic planar model needs {_PER_BODY} (n + 1) + 3 entries, "
                             f"got {count}")
        if zeros is not None and len(zeros) != count:
            raise ModelError(f"the zero pattern needs {count} flags, got {len(zeros)}")
        theta = ca.vertcat(*[0.0 if zeros is not None and zeros[i] else theta[i]
                             for i in range(count)])
        bodies = []
        for i in range(n + 1):
            e = [theta[_PER_BODY * i + j] for j in range(_PER_BODY)]
            bodies.append(PlanarBody((e[0], e[1]), e[2], e[3], e[4], (e[5], e[6]), e[7]))
        k = _PER_BODY * (n + 1)
        return cls(bodies[0], tuple(bodies[1:]), (theta[k], theta[k + 1]), theta[k + 2])

    @staticmethod
    def _world_aligned(robot: AerialManipulator, data: pin.Data
                       ) -> tuple[list[PlanarBody], tuple[float, float]]:
        """Arm bodies and EE offset in joint frames that are world-aligned at q = 0 (exact when
        every arm axis lies along world ±y, which the model ensures at load)."""
        m = robot.model
        base_M = data.oMi[robot.base_joint_id]
        links, prev = [], base_M.translation
        for jid, sign in zip(robot.arm_joint_ids, robot.arm_axis_signs, strict=True):
            M = data.oMi[jid]
            R = M.rotation
            inertia = m.inertias[jid]
            lever = R @ inertia.lever
            offset = base_M.rotation.T @ (M.translation - prev) if not links else \
                M.translation - prev
            links.append(PlanarBody((float(offset[0]), float(offset[2])), 0.0, float(sign),
                                    float(inertia.mass), (float(lever[0]), float(lever[2])),
                                    float((R @ inertia.inertia @ R.T)[1, 1])))
            prev = M.translation
        ee = data.oMf[robot.ee_frame_id].translation - prev
        return links, (float(ee[0]), float(ee[2]))


def _vec(pair):
    """A planar vector from two numbers or two symbols."""
    return ca.vertcat(*pair)


def _rot(theta, v):
    c, s = ca.cos(theta), ca.sin(theta)
    return ca.vertcat(c * v[0] + s * v[1], -s * v[0] + c * v[1])


def _perp(r):
    """omega x r for omega along +y, per unit omega: (x, z) -> (z, -x)."""
    return ca.vertcat(r[1], -r[0])


def _moment(r, f):
    """y-component of r x f for planar vectors (x, z)."""
    return r[1] * f[0] - r[0] * f[1]


def _rnea(pm: PlanarArmModel, q, v, a, gravity: float):
    """Planar recursive Newton-Euler: generalised forces (3 + n) for the motion (q, v, a)."""
    n = len(pm.links)
    b = pm.body
    p = ca.vertcat(q[0], q[1]) + _vec(b.offset)
    ang, w, al = q[2] + b.angle, v[2], a[2]
    acc = ca.vertcat(a[0], a[1])
    frames = [(p, ang, w, al, acc, b)]
    for i, link in enumerate(pm.links):
        r = _rot(ang, _vec(link.offset))
        p = p + r
        acc = acc + al * _perp(r) - w * w * r
        ang = ang + link.angle + link.axis_sign * q[N_BASE + i]
        w = w + link.axis_sign * v[N_BASE + i]
        al = al + link.axis_sign * a[N_BASE + i]
        frames.append((p, ang, w, al, acc, link))
    g = ca.vertcat(0.0, gravity)
    force, moment, p_child = ca.DM.zeros(2), 0, None
    tau = [None] * (N_BASE + n)
    for i in range(n, -1, -1):
        p, ang, w, al, acc, body = frames[i]
        rc = _rot(ang, _vec(body.com))
        f_body = body.mass * (acc + al * _perp(rc) - w * w * rc + g)
        moment = body.inertia_yy * al + _moment(rc, f_body) + moment
        if p_child is not None:
            moment = moment + _moment(p_child - p, force)
        force = force + f_body
        if i > 0:
            tau[N_BASE + i - 1] = body.axis_sign * moment
        p_child = p
    tau[0], tau[1], tau[2] = force[0], force[1], moment
    return ca.vertcat(*tau)


@dataclass(frozen=True)
class SymbolicDynamics:
    """CasADi functions of the full planar body (q = [x, z, pitch, arm...], nq = nv = 3 + n).

    * ``mass_matrix(q) -> M`` (nv, nv)
    * ``bias(q, v) -> h`` (nv,): Coriolis, centrifugal and gravity, ``M a + h = tau``
    * ``gravity(q) -> g`` (nv,)
    * ``ee(q) -> p`` (2,): EE position (x, z) in the world
    * ``arm_forward(q, v, a_base, tau_arm) -> qdd_arm`` (n,): the arm with the base prescribed
    * ``forward(q, v, tau) -> a`` (nv,): the free body
    * ``inverse(q, v, a) -> tau`` (nv,): the generalised forces of a motion (RNEA)

    Built with ``theta`` (:meth:`from_model`), every function takes the model's numbers
    (:meth:`PlanarArmModel.parameters`) as one more, last, input ``theta``.
    """

    mass_matrix: ca.Function
    bias: ca.Function
    gravity: ca.Function
    ee: ca.Function
    arm_forward: ca.Function
    forward: ca.Function
    inverse: ca.Function
    n_arm: int
    parametric: bool = False  # the functions take theta (the model's numbers) last

    @classmethod
    def from_model(cls, pm: PlanarArmModel | None = None, *, n_arm: int | None = None,
                   zeros: tuple[bool, ...] | None = None) -> SymbolicDynamics:
        """Compose the expressions (SX) from the planar parameters ``pm``; or, with ``n_arm``
        and no ``pm``, from a symbolic model of that many joints whose numbers are the extra
        input ``theta`` of every function, those flagged in ``zeros`` held at 0
        (:meth:`PlanarArmModel.symbolic`)."""
        theta = None
        if pm is None:
            if n_arm is None:
                raise ModelError("a symbolic twin needs a planar model or a number of joints")
            theta = ca.SX.sym("theta", PlanarArmModel.parameter_count(n_arm))
            pm = PlanarArmModel.symbolic(theta, zeros)
        extra = [] if theta is None else [theta]
        names = [] if theta is None else ["theta"]
        n = len(pm.links)
        nv = N_BASE + n
        q = ca.SX.sym("q", nv)
        v = ca.SX.sym("v", nv)
        # the body frame
        b = pm.body
        pos = ca.vertcat(q[0], q[1]) + _vec(b.offset)
        ang = q[2] + b.angle
        bodies = [(pos, ang, b)]
        for i, link in enumerate(pm.links):
            pos = pos + _rot(ang, _vec(link.offset))
            ang = ang + link.angle + link.axis_sign * q[N_BASE + i]
            bodies.append((pos, ang, link))
        ee = pos + _rot(ang, _vec(pm.ee_offset))
        a = ca.SX.sym("a", nv)
        zero = ca.SX.zeros(nv)
        M = ca.jacobian(_rnea(pm, q, zero, a, 0.0), a)  # RNEA is linear in a: exact
        h = _rnea(pm, q, v, zero, pm.gravity)
        g = _rnea(pm, q, zero, zero, pm.gravity)
        a_base = ca.SX.sym("a_base", N_BASE)
        tau_arm = ca.SX.sym("tau_arm", n)
        a_full = ca.vertcat(a_base, ca.SX.zeros(n))
        rhs = tau_arm - _rnea(pm, q, v, a_full, pm.gravity)[N_BASE:]
        qdd_arm = ca.solve(M[N_BASE:, N_BASE:], rhs)
        tau = ca.SX.sym("tau", nv)
        def fn(name, ins, outs, in_names, out_names):
            return ca.Function(name, [*ins, *extra], outs, [*in_names, *names], out_names)

        return cls(
            mass_matrix=fn("mass_matrix", [q], [M], ["q"], ["M"]),
            bias=fn("bias", [q, v], [h], ["q", "v"], ["h"]),
            gravity=fn("gravity", [q], [g], ["q"], ["g"]),
            ee=fn("ee", [q], [ee], ["q"], ["p"]),
            arm_forward=fn("arm_forward", [q, v, a_base, tau_arm], [qdd_arm],
                           ["q", "v", "a_base", "tau_arm"], ["qdd_arm"]),
            forward=fn("forward", [q, v, tau], [ca.solve(M, tau - h)], ["q", "v", "tau"], ["a"]),
            inverse=fn("inverse", [q, v, a], [_rnea(pm, q, v, a, pm.gravity)],
                       ["q", "v", "a"], ["tau"]),
            n_arm=n,
            parametric=theta is not None,
        )

    @classmethod
    def from_robot(cls, robot: AerialManipulator) -> SymbolicDynamics:
        """Shorthand for ``from_model(PlanarArmModel.from_robot(robot))``."""
        return cls.from_model(PlanarArmModel.from_robot(robot))


def evaluate(f: ca.Function, *args: NDArray) -> NDArray[np.float64]:
    """Call a CasADi function on numpy arrays: a numpy array back (vectors flattened)."""
    out = np.asarray(f(*args))
    return out.ravel() if 1 in out.shape else out
