"""What a learned arm policy sees and does: one observation and two action spaces, shared by the
Gymnasium environment (:mod:`uavarm.envs`) and the closed-loop controller of a trained policy
(:class:`PolicyArm`), so that an agent acts in ``uavarm track`` and ``uavarm compare`` exactly as
it acted in training.

**Observation** (:class:`TrackingObservation`), a vector of ``4 n + 8 + 2 P`` floats for an arm of
``n`` joints and a preview of ``P`` target samples, each clipped to its bounds:

=====================  =====  ======  =========================  ==================================
entries                count  unit    bounds                     meaning
=====================  =====  ======  =========================  ==================================
q_arm                  n      rad     URDF limits +- 0.1         measured joint angles
v_arm                  n      rad/s   +- 20                      measured joint rates
q_ref                  n      rad     URDF limits                the joint reference (discrete
                                                                 actions; the angles otherwise)
tau_arm                n      N m     +- URDF effort             the torque of the last step
base_error             2      m       +- 2                       told base position minus the
                                                                 planned one (x, z)
base_velocity          2      m/s     +- 10                      told base velocity (x, z)
pitch, pitch_rate      2      rad,    +- pi/2, +- 20             told pitch and pitch rate
                              rad/s
ee_error               2      m       +- 2 reach                 target minus EE now (x, z), EE
                                                                 from the told base
preview                2 P    m       +- 2 reach                 target at the next P samples
                                                                 minus the EE now
=====================  =====  ======  =========================  ==================================

"Told" is what the controllers read: the pose filter's estimate when the disturbance says
``use_estimate``, else the truth. Times past the target's end take its last sample.

**Actions** (:class:`JointMotion`):

* ``discrete``: the paper's joint motions, ``3^n`` of them, on the tabular learner's grid
  semantics. The joint reference ``q_ref`` is the arm's angles *from the planned base pose* (an
  MDP state without the bins). Action ``a`` moves each joint's reference by ``-step, 0`` or
  ``+step`` [rad] in one control period, in the order of ``itertools.product((-1, 0, 1),
  repeat=n)`` (joint 0 the most significant, as the tabular learner's actions;
  ``(3^n - 1) / 2`` holds); the reference stays inside the joint limits less the controllers'
  margin. The torque is then the Q-policy's (:class:`~uavarm.control.arm.QPolicyArm`, without
  its path smoothing): the EE points of the reference now and after the action, from the
  planned base at k and k + 1, are mapped back to arm angles from the base the controller is
  told (IK; the told pose extrapolated by one period for k + 1), and the ramp law of the other
  arm controllers runs between them (RNEA for the measured state, rate-limited). So a base
  pitched off its plan moves the joints to keep the EE where the policy put it, which is what
  keeps the free base stable under the arm's reaction.
* ``box``: joint torques [N m] within the URDF effort limits; an action outside them is clipped
  (the Gymnasium convention for a ``Box``), NaN is refused.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from planners.trajectory import BaseTrajectory
from uavarm.control.arm import ARM_POLE, TORQUE_RATE, _RampTracker
from uavarm.control.plan_table import PlanTable
from uavarm.errors import SimulationError
from uavarm.model import N_BASE, AerialManipulator
from uavarm.targets import Target

ACTION_KINDS = ("discrete", "box")
PREVIEW = 4  # [samples] default target preview
JOINT_STEP = 0.02  # [rad] default joint motion of a discrete action per control period
_RATE_BOUND = 20.0  # [rad/s] joint and pitch rates
_POS_BOUND = 2.0  # [m] base position error
_VEL_BOUND = 10.0  # [m/s] base velocity
_ANGLE_PAD = 0.1  # [rad] the joint-angle bounds beyond the URDF limits


def joint_motion_steps(n_arm: int) -> NDArray[np.int64]:
    """(3^n, n) the joint motions of the discrete actions, in units of the step."""
    return np.array(list(itertools.product((-1, 0, 1), repeat=n_arm)),
                    dtype=np.int64).reshape(-1, n_arm)


class TrackingObservation:
    """The observation vector (module docstring) for ``robot`` tracking ``target`` along the
    planned base ``base``.

    Parameters
    ----------
    robot, target, base
        The arm, its EE target and the planned base trajectory.
    preview
        Target samples ahead, >= 0.
    """

    def __init__(self, robot: AerialManipulator, target: Target, base: BaseTrajectory,
                 preview: int = PREVIEW) -> None:
        if isinstance(preview, bool) or not isinstance(preview, int | np.integer) \
                or not 0 <= preview <= 50:
            raise SimulationError(f"preview must be an integer in [0, 50] samples, got "
                                  f"{preview!r}")
        self.robot, self.target = robot, target
        self.preview = int(preview)
        n = robot.n_arm
        self.n_arm = n
        self._plan = PlanTable.sample(base, target.t[0], target.t[-1], 1.0 / target.dt)
        reach = 2.0 * robot.reach
        lo = np.concatenate((robot.arm_lower - _ANGLE_PAD, np.full(n, -_RATE_BOUND),
                             robot.arm_lower, -robot.arm_effort_limit,
                             np.full(2, -_POS_BOUND), np.full(2, -_VEL_BOUND),
                             [-math.pi / 2, -_RATE_BOUND], np.full(2 + 2 * self.preview, -reach)))
        hi = np.concatenate((robot.arm_upper + _ANGLE_PAD, np.full(n, _RATE_BOUND),
                             robot.arm_upper, robot.arm_effort_limit,
                             np.full(2, _POS_BOUND), np.full(2, _VEL_BOUND),
                             [math.pi / 2, _RATE_BOUND], np.full(2 + 2 * self.preview, reach)))
        self.low, self.high = lo.astype(np.float32), hi.astype(np.float32)
        self.size = lo.size
        self._t0, self._dt, self._last = float(target.t[0]), float(target.dt), target.n - 1
        self._model, self._data = robot.model, robot.model.createData()  # its own Data
        self._q = np.zeros(robot.nq)

    def names(self) -> list[str]:
        """A name per entry, in order (for tables and checks)."""
        n = self.n_arm
        out = [f"q{j}" for j in range(n)] + [f"v{j}" for j in range(n)]
        out += [f"q_ref{j}" for j in range(n)] + [f"tau{j}" for j in range(n)]
        out += ["base_dx", "base_dz", "base_vx", "base_vz", "pitch", "pitch_rate", "ee_err_x",
                "ee_err_z"]
        out += [f"preview{i}_{c}" for i in range(1, self.preview + 1) for c in "xz"]
        return out

    def step_index(self, t: float) -> int:
        """The target sample of time ``t`` [s] (rounded), within the target."""
        return min(max(int(round((t - self._t0) / self._dt)), 0), self._last)

    def ee_told(self, q_arm: NDArray, base: NDArray) -> NDArray[np.float64]:
        """(2,) [m] the EE from the told base pose and the measured angles."""
        q = self._q
        q[:N_BASE], q[N_BASE:] = base[:3], q_arm
        pin.forwardKinematics(self._model, self._data, q)
        return pin.updateFramePlacement(self._model, self._data,
                                        self.robot.ee_frame_id).translation[0:3:2].copy()

    def __call__(self, t: float, q_arm: NDArray, v_arm: NDArray, base: NDArray,
                 q_ref: NDArray, tau_arm: NDArray) -> NDArray[np.float32]:
        """The observation at time ``t`` [s] (module docstring)."""
        k = self.step_index(t)
        ee = self.ee_told(q_arm, base)
        pk = min(self._plan.index(t), self._plan.pose.shape[0] - 1)
        plan = self._plan.pose[pk]
        p = self.target.p
        idx = np.minimum(np.arange(k, k + self.preview + 1), self._last)
        rel = (p[idx] - ee).ravel()
        obs = np.concatenate((q_arm, v_arm, q_ref, tau_arm, base[:2] - plan[:2], base[3:5],
                              (base[2], base[5]), rel))
        np.clip(obs, self.low, self.high, out=obs)
        return obs.astype(np.float32)


class JointMotion:
    """Discrete joint-motion actions turned into torques (module docstring), with the ramp law
    of the other arm controllers and its own ``pin.Data``.

    Parameters
    ----------
    robot, target, base
        The arm, its target (for the control period) and the planned base (feed-forward
        acceleration).
    step
        [rad] joint motion per action and control period, > 0.
    pole, torque_rate
        The ramp law's pole and torque-rate limit [N m/s] (:mod:`uavarm.control.arm`).
    """

    def __init__(self, robot: AerialManipulator, target: Target, base: BaseTrajectory,
                 step: float = JOINT_STEP, pole: float = ARM_POLE,
                 torque_rate: float = TORQUE_RATE) -> None:
        if not (isinstance(step, int | float) and math.isfinite(step) and 0.0 < step <= 0.5):
            raise SimulationError(f"joint step must be in (0, 0.5] rad, got {step!r}")
        self.step = float(step)
        self.steps = joint_motion_steps(robot.n_arm) * self.step  # (3^n, n) [rad]
        self.n_actions = self.steps.shape[0]
        self.hold = (self.n_actions - 1) // 2
        period = float(target.dt)
        plan = PlanTable.sample(base, target.t[0], target.t[-1], 1.0 / period)
        self._ramp = _RampTracker(robot, plan, period, pole, torque_rate)
        self._robot, self._plan, self._T, self._t0 = robot, plan, period, float(target.t[0])
        self._lo, self._hi = self._ramp._lo, self._ramp._hi
        self.q_ref: NDArray[np.float64] | None = None

    def reset(self, q_arm: NDArray | None = None) -> None:
        """Forget the last torque; the reference starts at ``q_arm`` [rad] (default: at the
        first step's measured angles)."""
        self._ramp.reset()
        self.q_ref = None if q_arm is None else np.clip(np.array(q_arm, dtype=float),
                                                        self._lo, self._hi)

    def reference(self, q_arm: NDArray) -> NDArray[np.float64]:
        """The joint reference now (the measured angles before the first action)."""
        if self.q_ref is None:
            self.q_ref = np.clip(np.array(q_arm, dtype=float), self._lo, self._hi)
        return self.q_ref

    def torque(self, action: int, t: float, q_arm: NDArray, v_arm: NDArray,
               base: NDArray) -> NDArray[np.float64]:
        """The torque (n,) [N m] of ``action`` at ``t`` [s] for the measured state; moves the
        reference.

        Raises
        ------
        SimulationError
            For an action that is not an integer in [0, 3^n).
        """
        a = _action_index(action, self.n_actions)
        q_plan = self.reference(q_arm).copy()
        q_plan_next = np.clip(q_plan + self.steps[a], self._lo, self._hi)
        self.q_ref = q_plan_next
        r, plan, T = self._robot, self._plan, self._T
        k = min(max(int(round((t - self._t0) / T)), 0), plan.pose.shape[0] - 1)
        k1 = min(k + 1, plan.pose.shape[0] - 1)
        p_now = r.body_to_world(plan.pose[k], r.ee_in_body(q_plan))
        p_next = r.body_to_world(plan.pose[k1], r.ee_in_body(q_plan_next))
        return self._ramp.toward_points(t, q_arm, v_arm, base, p_now, p_next,
                                        q_plan_next - q_plan)


def _action_index(action, n: int) -> int:
    a = np.asarray(action)
    if a.size != 1 or not np.issubdtype(a.dtype, np.integer):
        raise SimulationError(f"a discrete action must be one integer in [0, {n}), got "
                              f"{action!r}")
    a = int(a.reshape(()))
    if not 0 <= a < n:
        raise SimulationError(f"action {a} is outside [0, {n})")
    return a


class PolicyArm:
    """A learned policy as a closed-loop arm controller (:class:`~uavarm.control.arm.
    ArmController`): at each step it builds the observation from what it is told, asks
    ``policy(obs) -> action`` and applies the action as the environment does.

    Parameters
    ----------
    robot, target, base
        As for the environment the policy was trained in.
    policy
        ``obs (float32 vector) -> action`` (an int for ``discrete``, torques for ``box``).
    action
        ``"discrete"`` or ``"box"``.
    step, preview, pole, torque_rate
        As the environment's (module docstring).
    name
        The controller's name in results ("dqn").
    """

    def __init__(self, robot: AerialManipulator, target: Target, base: BaseTrajectory,
                 policy: Callable[[NDArray[np.float32]], object], *, action: str = "discrete",
                 step: float = JOINT_STEP, preview: int = PREVIEW, pole: float = ARM_POLE,
                 torque_rate: float = TORQUE_RATE, name: str = "dqn") -> None:
        if action not in ACTION_KINDS:
            raise SimulationError(f"action {action!r} is not one of {', '.join(ACTION_KINDS)}")
        self.name = name
        self.robot = robot
        self.policy = policy
        self.action = action
        self.observe = TrackingObservation(robot, target, base, preview)
        self.motion = JointMotion(robot, target, base, step, pole, torque_rate)
        self._effort = robot.arm_effort_limit
        self._tau = np.zeros(robot.n_arm)

    def reset(self) -> None:
        self.motion.reset()
        self._tau = np.zeros(self.robot.n_arm)

    def step(self, t: float, q_arm: NDArray[np.float64], v_arm: NDArray[np.float64],
             base: NDArray[np.float64]) -> NDArray[np.float64]:
        q_ref = self.motion.reference(q_arm) if self.action == "discrete" else q_arm
        obs = self.observe(t, q_arm, v_arm, base, q_ref, self._tau)
        a = self.policy(obs)
        if self.action == "discrete":
            tau = self.motion.torque(a, t, q_arm, v_arm, base)
        else:
            tau = box_torque(a, self._effort)
        self._tau = np.clip(tau, -self._effort, self._effort)
        return self._tau.copy()


def box_torque(action, effort: NDArray[np.float64]) -> NDArray[np.float64]:
    """A ``box`` action clipped to the effort limits (n,) [N m].

    Raises
    ------
    SimulationError
        For a wrong shape or a value that is not finite.
    """
    a = np.asarray(action, dtype=float).ravel()
    if a.shape != effort.shape:
        raise SimulationError(f"a torque action must have {effort.size} entries, got "
                              f"{a.size}")
    if not np.all(np.isfinite(a)):
        raise SimulationError(f"a torque action must be finite, got {a.tolist()}")
    return np.clip(a, -effort, effort)
