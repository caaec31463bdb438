"""The EE-tracking task as a Gymnasium environment, on the project's closed loop.

One ``step`` is one arm-control period (the target's sample period, 0.05 s by default). Inside
it the :class:`~uavarm.sim.Plant` runs the full-body Pinocchio simulation at its physics rate:
the base prescribed, or free under the scenario's thrust controller, with the condition's wind,
sensor noise and pose filter. It is the plant that :func:`uavarm.sim.simulate` steps, so an
episode here and a run of ``uavarm track`` are the same dynamics.

Spaces, from :mod:`uavarm.control.policy` (its docstring has the observation's table, units and
bounds):

* observation: ``Box`` of ``4 n + 8 + 2 P`` float32 entries (arm of ``n`` joints, preview
  ``P``), finite bounds, clipped; NaN entries of a diverged state read 0;
* action ``"discrete"``: ``Discrete(3^n)``, the paper's joint motions of ``joint_step`` rad per
  period; ``"box"``: joint torques [N m] in the URDF effort limits, clipped (NaN is refused).

Reward: the project's step reward of the EE-target distance after the step
(:func:`uavarm.metrics.step_reward`, the scenario's ``[learning] reward_shape`` and
``reward_scale``; the tabular learner's definition), at most 10; 0 on the step that ends in an
event. So an episode's mean reward is the run's ``avg_reward`` when it completes.

``terminated``: an event of the simulation stopped the run (target out of reach, joint or pitch
limit, a state that is not finite; ``info["events"]`` says which). ``truncated``: the target's
end was reached.

Seeding: ``reset(seed=...)`` seeds ``self.np_random``; the plant's wind gusts and sensor noise
are drawn from a seed taken from it, so the same seed gives the same episode.
"""

from __future__ import annotations

import math
import os
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from planners.trajectory import BaseTrajectory
from uavarm.control.policy import (
    ACTION_KINDS,
    JOINT_STEP,
    PREVIEW,
    JointMotion,
    TrackingObservation,
    box_torque,
)
from uavarm.disturbance import CONDITION_NAMES, Disturbance, condition_setup, scale_arm_mass
from uavarm.errors import SimulationError, UavarmError
from uavarm.loop import base_controller, sim_settings
from uavarm.metrics import step_reward
from uavarm.scenario import Scenario, load_scenario, scenario_for_robot, with_robot
from uavarm.sim import Plant, check_base_trajectory

#: The conditions an episode can run under: those of ``uavarm compare``.
CONDITIONS = CONDITION_NAMES
_TRAIL = 40  # [samples] EE and target trail drawn by render()


def _scenario_of(scenario: Scenario | str | os.PathLike | None, urdf, lock) -> Scenario:
    if isinstance(scenario, Scenario):
        sc = scenario
    elif scenario is None and urdf is not None and os.path.sep not in str(urdf) \
            and not str(urdf).endswith(".urdf"):
        sc = scenario_for_robot(str(urdf))  # a shipped variant flies its own task
        urdf = None
    else:
        sc = load_scenario(scenario)
    return with_robot(sc, urdf, lock)


class ArmTrackingEnv(gym.Env):
    """Track the EE target with the arm while the UAV flies its planned base trajectory
    (module docstring).

    Parameters
    ----------
    scenario
        A :class:`~uavarm.scenario.Scenario`, a TOML path or an embedded scenario's name
        (default: the default scenario; with ``urdf`` a shipped variant's name and no scenario,
        the variant's own task, as ``uavarm compare`` flies it).
    urdf
        Another robot: a shipped variant's name or a URDF file.
    lock
        {joint: angle [rad]} held fixed (Pinocchio's reduced model).
    base
        The planned base trajectory: a :class:`~planners.trajectory.BaseTrajectory` or a CSV
        file (``uavarm plan`` writes one); default: plan the scenario now (OMPL, seconds).
    condition
        One of :data:`CONDITIONS` (``uavarm compare``'s): base mode, arm mass and disturbance.
    disturbance
        A :class:`~uavarm.disturbance.Disturbance` instead of the condition's.
    action
        ``"discrete"`` (joint motions) or ``"box"`` (torques).
    joint_step
        [rad] joint motion of a discrete action per period.
    preview
        Target samples ahead in the observation.
    render_mode
        ``None`` or ``"rgb_array"``; ``width`` and ``height`` [px] of the frames.

    Raises
    ------
    uavarm.errors.UavarmError
        A scenario, URDF or base trajectory that does not load or does not fit, an unknown
        condition or action kind (one line naming it).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, scenario: Scenario | str | os.PathLike | None = None, *,
                 urdf: str | os.PathLike | None = None, lock: dict[str, float] | None = None,
                 base: BaseTrajectory | str | os.PathLike | None = None,
                 condition: str = "free", disturbance: Disturbance | None = None,
                 action: str = "discrete", joint_step: float = JOINT_STEP,
                 preview: int = PREVIEW, render_mode: str | None = None, width: int = 480,
                 height: int = 360) -> None:
        super().__init__()
        if condition not in CONDITIONS:
            raise SimulationError(f"condition {condition!r} is not one of "
                                  f"{', '.join(CONDITIONS)}")
        if action not in ACTION_KINDS:
            raise SimulationError(f"action {action!r} is not one of {', '.join(ACTION_KINDS)}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise SimulationError(f"render_mode {render_mode!r} is not None or 'rgb_array'")
        sc = _scenario_of(scenario, urdf, lock)
        mode, d = condition_setup(sc, condition)
        if disturbance is not None:
            d = disturbance
        robot = scale_arm_mass(sc.load_robot(), d.arm_mass_scale)
        target = sc.build_target()
        if base is None:
            from uavarm.planning import plan_scenario

            traj = plan_scenario(sc, robot).trajectory
            source = "the scenario's plan"
        elif isinstance(base, BaseTrajectory):
            traj, source = base, "base trajectory"
        else:
            from planners.errors import TrajectoryFileError

            try:
                traj = BaseTrajectory.from_csv(base)
            except (TrajectoryFileError, ValueError, OSError) as exc:
                raise UavarmError(f"base: {exc}") from None
            source = str(base)
        check_base_trajectory(robot, target, traj, source)
        self.scenario, self.robot, self.target, self.base = sc, robot, target, traj
        self.condition, self.disturbance, self.action_kind = condition, d, action
        settings = sim_settings(sc, base_mode=mode)
        spec = sc.simulation
        bctl = base_controller(sc, robot, traj, target, settings)
        self.plant = Plant(robot, traj, target, settings, d, base_control=bctl)
        self.observe = TrackingObservation(robot, target, traj, preview)
        rate = spec.arm_torque_rate or math.inf
        self.motion = JointMotion(robot, target, traj, joint_step,
                                  spec.arm_pole, rate)
        self.joint_step, self.preview = float(joint_step), int(preview)
        self._effort = robot.arm_effort_limit
        self.observation_space = spaces.Box(self.observe.low, self.observe.high,
                                            dtype=np.float32)
        if action == "discrete":
            self.action_space: spaces.Space = spaces.Discrete(self.motion.n_actions)
        else:
            eff = self._effort.astype(np.float32)
            self.action_space = spaces.Box(-eff, eff, dtype=np.float32)
        learn = sc.learning
        self._reward = (learn.reward_shape, learn.reward_scale)
        self.render_mode = render_mode
        self._size = (int(width), int(height))
        self._renderer = None
        self._tau = np.zeros(robot.n_arm)
        self._started = False

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        plant_seed = int(self.np_random.integers(0, 2 ** 31 - 1))
        self.plant.reset(plant_seed)
        self.motion.reset()
        self._tau = np.zeros(self.robot.n_arm)
        self._started = True
        self._ee_trail: list[NDArray] = [self.plant.ee]
        self._tg_trail: list[NDArray] = [self.plant.target_now]
        return self._observation(), self._info(0.0)

    def step(self, action) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        if not self._started or self.plant.done:
            raise gym.error.ResetNeeded("call reset() before step() (the episode has ended)")
        plant = self.plant
        t, q_arm, v_arm, told = plant.arm_input()
        if self.action_kind == "discrete":
            tau = self.motion.torque(action, t, q_arm, v_arm, told)
        else:
            tau = box_torque(action, self._effort)
        self._tau = np.clip(tau, -self._effort, self._effort)
        events = plant.step(self._tau)
        terminated = bool(events)
        if terminated:
            reward, dist = 0.0, math.nan
        else:
            dist = float(np.hypot(*(plant.ee - plant.target_now)))
            reward = float(step_reward(dist, *self._reward))
            self._ee_trail.append(plant.ee)
            self._tg_trail.append(plant.target_now)
            del self._ee_trail[:-_TRAIL], self._tg_trail[:-_TRAIL]
        truncated = plant.done and not terminated
        return self._observation(), reward, terminated, truncated, self._info(dist)

    def render(self) -> NDArray[np.uint8] | None:
        """A frame (height, width, 3) of the vehicle, thrusts, arm, EE, target and their trails
        now, drawn by :mod:`uavarm.drawing` (the report's animations use the same code)."""
        if self.render_mode is None:
            gym.logger.warn("render() without render_mode: pass render_mode='rgb_array'")
            return None
        from uavarm.drawing import SceneRenderer, Snapshot

        if self._renderer is None:
            w, h = self._size
            self._renderer = SceneRenderer(self.robot, width=w, height=h)
        plant = self.plant
        snap = Snapshot(t=plant.t, q=np.nan_to_num(plant.q), thrusts=plant.thrusts,
                        target=self._tg_trail[-1] if self._started else None,
                        ee_trail=np.array(self._ee_trail) if self._started else None,
                        target_trail=np.array(self._tg_trail) if self._started else None)
        return self._renderer.rgb(snap)

    def close(self) -> None:
        self._renderer = None

    # ------------------------------------------------------------------ helpers
    def _observation(self) -> NDArray[np.float32]:
        plant = self.plant
        t, q_arm, v_arm, told = plant.arm_input()
        q_ref = self.motion.reference(q_arm) if self.action_kind == "discrete" else q_arm
        obs = self.observe(t, q_arm, v_arm, told, q_ref, self._tau)
        return np.nan_to_num(obs, nan=0.0)

    def _info(self, dist: float) -> dict[str, Any]:
        p = self.plant
        return {"t": p.t, "k": p.k, "ee_error_m": dist,
                "events": [e.as_dict() for e in p.events]}
