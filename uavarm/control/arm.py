"""Arm controllers for the closed loop: one interface, a model-based baseline and the Q-policy.

The interface (:class:`ArmController`) has one stepping verb, called by
:func:`uavarm.sim.simulate` at the arm's control rate; the torque it returns is held until the
next call (zero-order hold) and clipped to the URDF effort limits by the simulation::

    tau_arm = controller.step(t, q_arm, v_arm, base)

=========  ==========  =======  ===========================================================
argument   shape       unit     meaning
=========  ==========  =======  ===========================================================
t          scalar      s        time of the control step
q_arm      (n_arm,)    rad      measured joint angles (encoders)
v_arm      (n_arm,)    rad/s    measured joint rates
base       (6,)        SI       the base state the controller is told: the truth, or the
                                filter's estimate (x, z, pitch, xd, zd, pitchd)
tau_arm    (n_arm,)    N m      joint torques to apply until the next step
=========  ==========  =======  ===========================================================

``reset()`` puts a controller back to its initial state. A controller may have an attribute
``initial_arm`` (n_arm,) [rad], the arm angles it wants to start from; without it the simulation
starts the arm at the IK of the first target sample from the planned start (nearest zero, the
Q-learner's start). A controller must not keep references
to the arrays it is given (the simulation reuses them). The CasADi MPC plugs in here by
implementing the same two methods.

Both controllers here turn a joint reference into torques the same way: the reference moves on a
straight line from ``q_now`` (now) to ``q_next`` (one control period later); the joint
acceleration is a discrete pole-placement law for the double integrator under the zero-order
hold, ``a = -k1 (q - q_now) - k2 (v - (q_next - q_now) / T)`` with both closed-loop poles at
``pole`` (``k1 = (1 - p)^2 / T^2``, ``k2 = (1 - p)(3 + p) / (2T)``; ``pole = 0`` is dead-beat),
the references are kept ``JOINT_MARGIN`` inside the joint limits, and the torque is Pinocchio's
inverse dynamics (RNEA) of that acceleration for the state as
measured: the arm angles and rates, the base pose and rates the controller is told and the
planned base acceleration.

**Torque rate.** The torque then changes by at most ``torque_rate`` [N m/s] per joint from one
control step to the next (the first step against the gravity torque of the arm held still, as
the MPC starts). Every shoulder torque reacts on the body, and the rotors have only so much
pitch moment left while they carry the vehicle (:func:`uavarm.experiments.hover_moment_check`):
with the heavy arm, about 1.09 N m against the 1.08 N m its weight needs. A torque step of 2 to
3 N m, which the ramp asks for when the target starts moving under an arm at rest, saturates a
rotor; the allocator then trades collective thrust for moment and the vehicle sinks (10 cm in
0.6 s in our runs). At 20 N m/s (1 N m per 50 ms period) the sink is 4 cm and the nominal
arm's tracking is unchanged; ``torque_rate = inf`` (scenario: 0) leaves the torque free.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray
from scipy.signal import savgol_coeffs

from planners.trajectory import BaseTrajectory
from uavarm.control.plan_table import PlanTable
from uavarm.errors import SimulationError, UnreachableError
from uavarm.model import N_BASE, AerialManipulator
from uavarm.targets import Target

TORQUE_SOURCES = ("inverse_dynamics", "table")
JOINT_MARGIN = 0.02  # [rad] joint references stay this far inside the URDF limits
ARM_POLE = 0.6  # default closed-loop pole of the joint tracking ([simulation] arm_pole)
TORQUE_RATE = 20.0  # [N m/s] default largest torque change per second (module docstring)
SMOOTHING = 4  # [control periods] default half-width of the Q-policy's path smoothing


@runtime_checkable
class ArmController(Protocol):
    """What :func:`uavarm.sim.simulate` needs from an arm controller (module docstring)."""

    name: str

    def reset(self) -> None: ...

    def step(self, t: float, q_arm: NDArray[np.float64], v_arm: NDArray[np.float64],
             base: NDArray[np.float64]) -> NDArray[np.float64]: ...


def ramp_gains(period: float, pole: float) -> tuple[float, float]:
    """(k1 [1/s^2], k2 [1/s]) placing both discrete poles of the ZOH double integrator at
    ``pole`` in [0, 1)."""
    if not (0.0 <= pole < 1.0):
        raise SimulationError(f"pole must be in [0, 1), got {pole!r}")
    return (1.0 - pole) ** 2 / period ** 2, (1.0 - pole) * (3.0 + pole) / (2.0 * period)


class _RampTracker:
    """Shared machinery: torque toward a joint ramp by RNEA, its rate limited, with its own
    ``pin.Data``."""

    def __init__(self, robot: AerialManipulator, plan: PlanTable, period: float,
                 pole: float, torque_rate: float = TORQUE_RATE) -> None:
        if not (torque_rate > 0.0):  # NaN fails too
            raise SimulationError(f"torque rate must be > 0 N m/s, got {torque_rate!r}")
        self.robot = robot
        self.plan = plan
        self.period = float(period)
        self.k1, self.k2 = ramp_gains(self.period, pole)
        self.torque_rate = float(torque_rate)  # [N m/s] (inf: no limit)
        self._effort = robot.arm_effort_limit
        self._tau: NDArray | None = None  # the torque of the last step
        self._t = 0.0  # [s] the time of the last step
        self._data = robot.model.createData()
        self._q = np.zeros(robot.nq)
        self._v = np.zeros(robot.nv)
        self._a = np.zeros(robot.nv)
        self._lo = robot.arm_lower + JOINT_MARGIN
        self._hi = robot.arm_upper - JOINT_MARGIN

    def torque(self, t: float, q_arm: NDArray, v_arm: NDArray, base: NDArray,
               q_now: NDArray, q_next: NDArray) -> NDArray[np.float64]:
        q, v, a = self._q, self._v, self._a
        q[:N_BASE] = base[:3]
        q[N_BASE:] = q_arm
        v[:N_BASE] = base[3:6]
        v[N_BASE:] = v_arm
        a[:N_BASE] = self.plan.acc[self.plan.index(t)]
        q_now = np.clip(q_now, self._lo, self._hi)
        q_next = np.clip(q_next, self._lo, self._hi)
        w_ref = (q_next - q_now) / self.period
        a[N_BASE:] = -self.k1 * (q_arm - q_now) - self.k2 * (v_arm - w_ref)
        tau = np.clip(pin.rnea(self.robot.model, self._data, q, v, a)[N_BASE:], -self._effort,
                      self._effort)
        if math.isfinite(self.torque_rate):
            if self._tau is None:  # as if the arm had been holding still for a period
                self._tau = self.robot.gravity_forces(q)[N_BASE:].copy()
                self._t = t - self.period
            # the change allowed since the last step, whatever the rate the steps come at
            dtau = self.torque_rate * max(t - self._t, 0.0)
            tau = self._tau + np.clip(tau - self._tau, -dtau, dtau)
        self._tau, self._t = tau, t
        return tau.copy()

    def reset(self) -> None:
        self._tau = None

    def toward_points(self, t: float, q_arm: NDArray, v_arm: NDArray, base: NDArray,
                      p_now: NDArray, p_next: NDArray, step: NDArray) -> NDArray[np.float64]:
        """The torque of the ramp between the arm angles that put the EE at ``p_now`` from the
        told ``base`` now and at ``p_next`` one period later (the told pose extrapolated by
        its rates); where that IK fails, the measured angles and then ``step`` [rad] beyond
        the first."""
        pose = base[:3]
        q_now = self.ik(p_now, pose, q_arm)
        if q_now is None:
            q_now = q_arm
        q_next = self.ik(p_next, pose + self.period * base[3:6], q_now)
        if q_next is None:
            q_next = q_now + step
        return self.torque(t, q_arm, v_arm, base, q_now, q_next)

    def ik(self, p: NDArray, pose: NDArray, q_ref: NDArray) -> NDArray | None:
        try:
            return self.robot.ik(p, base=pose, q_ref=q_ref)
        except UnreachableError:
            return None


class ComputedTorqueArm:
    """Baseline: computed torque toward the IK of the target, from the base the controller is
    told.

    At step ``t`` the joint ramp runs from ``IK(target(t), base)`` to
    ``IK(target(t + T), base + T * base_rate)`` (the base pose extrapolated one period). The
    elbow branch is chosen once, as the one that reaches the most target samples from the
    planned base (no flips in flight); where that branch cannot reach the target the reference
    is the branch's nearest reachable planned solution (:attr:`reference`), and the arm starts
    at ``reference[0]`` (:attr:`initial_arm`).

    Parameters
    ----------
    robot
        The aerial manipulator: 2 joints on an elbow branch (analytic IK), any other number
        on the IK nearest the planned path (:meth:`_plan_branch`).
    target
        The EE target; its sample period is the control period ``T``.
    base
        The planned base trajectory (its acceleration is the feed-forward).
    pole
        Closed-loop pole of the joint tracking, in [0, 1) (module docstring).
    torque_rate
        [N m/s] largest torque change per second (module docstring); ``inf``: none.
    """

    name = "baseline"

    def __init__(self, robot: AerialManipulator, target: Target, base: BaseTrajectory,
                 pole: float = ARM_POLE, torque_rate: float = TORQUE_RATE) -> None:
        self.target = target
        self._t0 = float(target.t[0])
        self._T = target.dt
        plan = PlanTable.sample(base, target.t[0], target.t[-1], 1.0 / self._T)
        self._ramp = _RampTracker(robot, plan, self._T, pole, torque_rate)
        self.branch, self.reference = self._plan_branch(robot, target, plan)
        self.initial_arm = self.reference[0].copy()

    @staticmethod
    def _plan_branch(robot: AerialManipulator, target: Target,
                     plan: PlanTable) -> tuple[str, NDArray[np.float64]]:
        """The elbow branch that reaches the most target samples from the planned base, and its
        joint path (N, n_arm); samples it cannot reach take the nearest sample's solution. An
        arm of other than two joints has no branches: its path is the IK nearest the previous
        sample's solution (branch ``"nearest"``), so it moves continuously."""
        best = None
        for branch in ("negative", "positive") if robot.n_arm == 2 else ("nearest",):
            path = np.full((target.n, robot.n_arm), np.nan)
            ref = None
            for k in range(target.n):
                pose = plan.pose[min(k, plan.n - 1)]
                try:
                    if branch == "nearest":
                        path[k] = ref = robot.ik(target.p[k], base=pose, q_ref=ref)
                    else:
                        path[k] = robot.ik(target.p[k], base=pose, branch=branch)
                except UnreachableError:
                    pass
            ok = np.flatnonzero(np.isfinite(path[:, 0]))
            if best is None or ok.size > best[2].size:
                best = (branch, path, ok)
        branch, path, ok = best
        if ok.size == 0:
            raise UnreachableError("the target is unreachable from the planned base at every "
                                   "sample")
        for k in np.flatnonzero(~np.isfinite(path[:, 0])):
            path[k] = path[ok[np.argmin(np.abs(ok - k))]]
        path.setflags(write=False)
        return branch, path

    def reset(self) -> None:
        self._ramp.reset()

    def _ik(self, k: int, pose: NDArray, q_ref: NDArray) -> NDArray:
        try:
            if self.branch == "nearest":  # near the planned path: no drift along self-motion
                return self._ramp.robot.ik(self.target.p[k], base=pose, q_ref=self.reference[k])
            return self._ramp.robot.ik(self.target.p[k], base=pose, branch=self.branch)
        except UnreachableError:
            return self.reference[k]

    def step(self, t: float, q_arm: NDArray[np.float64], v_arm: NDArray[np.float64],
             base: NDArray[np.float64]) -> NDArray[np.float64]:
        n = self.target.n
        k = min(max(int(round((t - self._t0) / self._T)), 0), n - 1)
        T = self._T
        pose = base[:3]
        q_now = self._ik(k, pose, q_arm)
        q_next = self._ik(min(k + 1, n - 1), pose + T * base[3:6], q_now)
        return self._ramp.torque(t, q_arm, v_arm, base, q_now, q_next)


class QPolicyArm:
    """The Q-learner's greedy policy as a closed-loop arm controller.

    At each control step k (the MDP's time index of ``t``):

    1. **State mapping.** The EE's world position now, from the base the controller is told and
       the measured joint angles, is expressed as the arm angles that put the EE there from the
       MDP's planned base pose at k (IK, the solution nearest the measured angles); their bins
       give the grid state ``s``. So a base that has drifted off its plan is seen as the EE state
       it produces, which is what the reward scores. When that IK fails the measured angles are
       binned directly.
    2. **Action.** ``a = policy[k, s]`` (greedy over the allowed actions; "hold", the action
       that moves no joint, at a dead end);
       the next grid state is ``s' = s + offset(a)``.
    3. **Torque.** ``torque="inverse_dynamics"`` (default): the policy's EE path around k is
       smoothed, and the torque is the RNEA of the ramp toward it for the measured state (module
       docstring). The path: the EE points (in the world) of the grid states visited at the last
       ``smoothing`` steps, of ``s`` at k, and of the ``smoothing`` states the greedy policy
       leads to from there (the MDP's transitions are deterministic, so rolling the policy
       forward is exact; the path is held past the last step, and before the first step it is
       ``s``'s point, the arm starting at rest). A Savitzky-Golay filter (the least-squares
       quadratic through these ``2 smoothing + 1`` points, ``scipy.signal.savgol_coeffs``)
       evaluates it at k and k+1; the two points are mapped back to arm angles from the base the
       controller is told (extrapolated by one period for k+1), and the ramp runs between them.
       With ``smoothing = 0`` the ramp runs between the grid points of ``s`` and ``s'``, and
       ``smoothing = 1`` does the same (a quadratic through three points passes through them).
       A step visited more than once (the controller called faster than the MDP's period)
       counts with its last visit; one not visited takes the point before it.
       ``torque="table"``: the MDP's tabulated torque of (k, s, a), computed for the planned base
       and zero joint acceleration, applied as is (neither smoothed nor rate-limited).

    Why smooth: the grid moves a joint by whole bins (0.056 rad at the shoulder with the default
    51 bins), often one step and not the next, so a ramp between grid points changes its velocity
    reference by a bin per period and its torque by 1 to 3 N m: more pitch moment than the
    rotors have left with the heavy arm on board (module docstring). The smoothed path keeps
    where the policy takes the EE and spreads each bin over the periods around it; with the
    defaults (``smoothing = 4`` and the torque-rate limit) on the default scenario (compensated
    base, true pose) the heavy-arm run completes with 4 cm of base deviation, where the run with
    neither loses the target at 0.65 s, and the nominal arm tracks closer (RMSE 12.5 mm against
    23 mm).

    The default is the recomputed torque: the tabulated one ignores the joint velocity jumps
    between steps and the actual base state, so held over 50 ms it drifts (the Q-learner's own
    open-loop rollout measures that drift); the recomputed one keeps the policy's decisions and
    closes the loop on the measured state.

    Arms of 1 to 5 joints: the model's IK is analytic for two joints and, for other arms, the
    solution nearest the reference it is given (the measured angles); for other than two joints
    the controller asks to start from the MDP's start angles (:attr:`initial_arm`).

    Parameters
    ----------
    robot
        The robot the MDP was built for.
    mdp, policy
        An :class:`~uavarm.control.qlearning.ArmMdp` and a policy table (K, S) of action indices,
        e.g. :func:`~uavarm.control.qlearning.greedy_policy` of a trained Q-table.
    base
        The planned base trajectory (feed-forward acceleration).
    pole
        Joint tracking pole, in [0, 1).
    torque
        ``"inverse_dynamics"`` or ``"table"``.
    smoothing
        Half-width [control periods] of the path's smoothing window, >= 0.
    torque_rate
        [N m/s] largest torque change per second (module docstring); ``inf``: none. Not
        applied with ``torque="table"``.
    """

    name = "rl"

    def __init__(self, robot: AerialManipulator, mdp, policy: NDArray[np.integer],
                 base: BaseTrajectory, pole: float = ARM_POLE,
                 torque: str = "inverse_dynamics", smoothing: int = SMOOTHING,
                 torque_rate: float = TORQUE_RATE) -> None:
        if torque not in TORQUE_SOURCES:
            raise SimulationError(f"torque source {torque!r} is not one of "
                                  f"{', '.join(TORQUE_SOURCES)}")
        if policy.shape != (mdp.n_steps, mdp.n_states):
            raise SimulationError(f"policy shape {policy.shape} does not match the MDP "
                                  f"({mdp.n_steps}, {mdp.n_states})")
        if isinstance(smoothing, bool) or not (isinstance(smoothing, int | np.integer)
                                                and smoothing >= 0):
            raise SimulationError(f"smoothing must be an integer >= 0 periods, got "
                                  f"{smoothing!r}")
        self.robot = robot
        self.mdp = mdp
        self.policy = np.asarray(policy)
        self.torque_source = torque
        self.smoothing = h = int(smoothing)
        self._t0 = float(mdp.t[0])
        self._T = float(mdp.dt.mean())
        plan = PlanTable.sample(base, mdp.t[0], mdp.t[-1], 1.0 / self._T)
        self._ramp = _RampTracker(robot, plan, self._T, pole, torque_rate)
        self._lower = robot.arm_lower
        self._width = (robot.arm_upper - robot.arm_lower) / (mdp.spec.bins - 1)
        self._bins = mdp.spec.bins
        self._lower_l, self._width_l = self._lower.tolist(), self._width.tolist()
        self._hold = mdp.hold
        self._two = robot.n_arm == 2  # the two-joint binning
        if not self._two:
            self._strides = mdp.strides.tolist()
            self.initial_arm = np.array(mdp.start_angles)  # [rad] (class docstring)
        # rows: the smoothed path at k and at k + 1 from the window's 2h + 1 points
        self._filter = np.stack([savgol_coeffs(2 * h + 1, 2, pos=h + j, use="dot")
                                 for j in (0, 1)]) if h > 0 else None
        self._past: dict[int, NDArray] = {}  # step -> EE point of the grid state visited
        self._window = np.empty((2 * h + 1 if h > 0 else 2, 2))
        self.states: list[int] = []  # grid state of every step (for inspection)
        self.actions: list[int] = []

    def reset(self) -> None:
        self.states.clear()
        self.actions.clear()
        self._past.clear()
        self._ramp.reset()

    def grid_state(self, k: int, q_arm: NDArray[np.float64],
                   base: NDArray[np.float64]) -> int:
        """The grid state of step ``k`` for measured angles ``q_arm`` and the told ``base``."""
        r = self.robot
        p_now = r.body_to_world(base[:3], r.ee_in_body(q_arm))
        q_plan = self._ramp.ik(p_now, self.mdp.base[k], q_arm)
        if q_plan is None:
            q_plan = q_arm
        top = self._bins - 1  # round() halves to even, as np.rint does
        if self._two:
            (q0, q1), (lo0, lo1), (w0, w1) = q_plan.tolist(), self._lower_l, self._width_l
            return min(max(round((q0 - lo0) / w0), 0), top) * self._bins + \
                min(max(round((q1 - lo1) / w1), 0), top)
        return sum(min(max(round((q - lo) / w), 0), top) * st for q, lo, w, st in
                   zip(q_plan.tolist(), self._lower_l, self._width_l, self._strides,
                       strict=True))

    def _action(self, k: int, s: int) -> int:
        """The greedy action of (k, s); "hold" where it is missing or masked."""
        a = int(self.policy[k, s])
        return a if a >= 0 and self.mdp.mask[k, s, a] else self._hold

    def smoothed_path(self, k: int, s: int) -> NDArray[np.float64]:
        """The policy's EE path from grid state ``s`` at step ``k``, smoothed, at k and k+1
        (2, 2) [m] (class docstring; :attr:`smoothing` 0: the grid points themselves)."""
        mdp, h, K = self.mdp, self.smoothing, self.mdp.n_steps
        w = self._window  # rows: the points of steps k - h, ..., k - 1, then k, ..., k + h
        here = mdp.ee[k, s]
        prev = here  # before the first step: s's point (the arm at rest)
        for i, j in enumerate(range(k - h, k)):
            prev = self._past.get(j, prev)  # a step not visited: the point before it
            w[i] = prev
        w[h] = here
        for i, j in enumerate(range(k, k + max(h, 1)), start=h + 1):
            if j < K:
                s = s + int(mdp.offsets[self._action(j, s)])
                w[i] = mdp.ee[j + 1, s]
            else:
                w[i] = w[i - 1]
        if self._filter is None:
            return w[:2].copy()
        return self._filter @ w

    def step(self, t: float, q_arm: NDArray[np.float64], v_arm: NDArray[np.float64],
             base: NDArray[np.float64]) -> NDArray[np.float64]:
        mdp = self.mdp
        K = mdp.n_steps
        k = int(round((t - self._t0) / self._T))
        if k >= K:  # past the last decision: hold the last grid point
            k = K - 1
        k = max(k, 0)
        s = self.grid_state(k, q_arm, base)
        a = self._action(k, s)
        self.states.append(s)
        self.actions.append(a)
        if self.torque_source == "table":
            return np.asarray(mdp.torque(k, s, a), dtype=float)
        p_now, p_next = self.smoothed_path(k, s)
        self._past[k] = mdp.ee[k, s]  # the last visit of step k counts
        step = mdp.angles[s + int(mdp.offsets[a])] - mdp.angles[s]
        return self._ramp.toward_points(t, q_arm, v_arm, base, p_now, p_next, step)


def train_rl_controller(robot: AerialManipulator, target: Target, base: BaseTrajectory,
                        learning, seed: int, *, episodes: int | None = None,
                        pole: float = ARM_POLE, torque: str = "inverse_dynamics",
                        smoothing: int = SMOOTHING, torque_rate: float = TORQUE_RATE):
    """Train the Q-learner on ``base`` (the plan) and wrap its greedy policy
    (:class:`QPolicyArm`, which takes ``pole``, ``torque``, ``smoothing`` and ``torque_rate``).

    Parameters
    ----------
    learning
        A scenario's ``[learning]`` section (``LearningSpec``).
    seed
        Exploration seed.
    episodes
        Overrides the section's episode count.

    Returns
    -------
    (QPolicyArm, TrainingReport)
    """
    from uavarm.control.qlearning import (
        LearnSettings,
        MdpSpec,
        greedy_policy,
        train_tracking,
    )

    settings = LearnSettings.from_spec(learning, episodes=episodes)
    report = train_tracking(robot, target, base, MdpSpec.from_spec(learning), settings,
                            int(seed), dynamics=False)
    policy = greedy_policy(report.mdp, report.train.q)
    return QPolicyArm(robot, report.mdp, policy, base, pole=pole, torque=torque,
                      smoothing=smoothing, torque_rate=torque_rate), report
