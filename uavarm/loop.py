"""The assembly layer: a scenario, a robot, a base trajectory and a condition made into a plant's
settings and its controllers, once.

Everything that flies a closed loop builds it here: the experiments (``uavarm track``,
``instability``, ``compare``), the Gymnasium environment and the deep-RL training. So a
scenario key reaches the closed loop through one function:

* :func:`sim_settings`: the plant's :class:`~uavarm.sim.SimSettings` from ``[simulation]``;
* :func:`base_controller`: the base's tracking controller (gains from ``[simulation]``, the
  plan sampled at the base rate), reactive or compensated;
* :func:`mpc_settings` and :func:`build_arm_controller`: the arm controller by name (``rl``,
  ``mpc``, ``baseline``, ``dqn``);
* :func:`base_start`: where the base starts;
* :func:`run_closed_loop`: the run itself, from these.

The named conditions (base mode and disturbance) are :data:`uavarm.disturbance.CONDITIONS`.
"""

from __future__ import annotations

import math
import os
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planners.trajectory import BaseTrajectory
from uavarm.control import TRACK_CONTROLLERS
from uavarm.control.arm import ComputedTorqueArm, train_rl_controller
from uavarm.control.plan_table import PlanTable
from uavarm.control.thrust import BaseController, BaseGains
from uavarm.disturbance import Disturbance, scale_arm_mass
from uavarm.errors import SimulationError
from uavarm.model import AerialManipulator
from uavarm.scenario import Scenario, build_region
from uavarm.sim import SimResult, SimSettings, check_base_trajectory, simulate
from uavarm.targets import Target

__all__ = ["base_controller", "base_start", "build_arm_controller", "mpc_settings",
           "run_closed_loop", "sim_settings"]


def sim_settings(scenario: Scenario, **overrides: Any) -> SimSettings:
    """:class:`SimSettings` from ``[simulation]`` (the arm rate: the target's); ``overrides``
    that are not None replace its fields."""
    s = scenario.simulation
    kw = dict(physics_rate=s.physics_rate, base_rate=s.base_rate, base_mode=s.base_mode,
              integrator=s.integrator)
    kw.update({k: v for k, v in overrides.items() if v is not None})
    return SimSettings(**kw)


def base_start(scenario: Scenario, robot: AerialManipulator, target: Target) -> NDArray:
    """Where the scenario's base starts (x, z) [m]: ``[region] start``, else the deepest point
    of the feasible region at the target's first time (as the planner does)."""
    if scenario.region.start is not None:
        return np.array(scenario.region.start, dtype=float)
    region = build_region(scenario, robot, target)
    return np.asarray(region.best_position(float(target.t[0])), dtype=float)


def base_controller(scenario: Scenario, robot: AerialManipulator, base: BaseTrajectory,
                    target: Target, settings: SimSettings,
                    mode: str | None = None) -> BaseController:
    """The base's tracking controller on ``base`` over the target's span: the gains of
    ``[simulation]``, the plan sampled at the plant's base rate, ``mode`` (``reactive`` or
    ``compensated``; None: the scenario's ``base_control``)."""
    spec = scenario.simulation
    gains = BaseGains(position_hz=spec.position_hz, attitude_hz=spec.attitude_hz)
    tab = PlanTable.sample(base, target.t[0], target.t[-1], settings.base_rate)
    return BaseController(robot, tab, mode if mode is not None else spec.base_control, gains)


def mpc_settings(scenario: Scenario, target: Target):
    """The MPC's :class:`~uavarm.control.mpc.MpcSettings` from ``[mpc]``: the horizon, mode,
    solver and library; the target's period; the base loops' frequencies of ``[simulation]``
    for its prediction of the base."""
    from uavarm.control.mpc import MpcSettings  # CasADi: only for the MPC

    sim = scenario.simulation
    # every [mpc] key is a field of the same name (a key added to the schema and MpcSpec
    # reaches the MPC with no edit here)
    return MpcSettings(**vars(scenario.mpc), dt=float(target.dt),
                       base_position_hz=sim.position_hz, base_pitch_hz=sim.attitude_hz)


def build_arm_controller(name: str, robot: AerialManipulator, target: Target,
                         base: BaseTrajectory, scenario: Scenario, seed: int, *,
                         episodes: int | None = None, agents: str | os.PathLike | None = None,
                         fit_bins: bool = False):
    """An arm controller by name: ``rl`` (trained here on ``base``), ``mpc`` (the CasADi MPC
    of :func:`mpc_settings`, on the region's elbow branch), ``baseline``, or ``dqn`` (a trained
    agent: :func:`uavarm.control.dqn.find_agent` in ``agents``, else the one shipped for the
    scenario's robot; its training figures are the budget it was trained with). ``fit_bins``:
    where the scenario's bins per joint do not fit the memory budget (a 3-joint arm at 51
    bins), the table learns at the finest that do, and the figures' ``note`` says so
    (``uavarm compare``); otherwise that is an error.

    Returns
    -------
    (controller, training figures or None)
    """
    pole = scenario.simulation.arm_pole
    rate = scenario.simulation.arm_torque_rate or math.inf  # 0: no limit
    if name == "baseline":
        return ComputedTorqueArm(robot, target, base, pole=pole, torque_rate=rate), None
    if name == "mpc":
        from uavarm.control.mpc import MpcArm  # CasADi: only for the MPC

        return MpcArm(robot, target, base, mpc_settings(scenario, target),
                      branch=scenario.region.elbow), None
    if name == "rl":
        from uavarm.control.qlearning.mdp import bins_that_fit

        learning, note = scenario.learning, None
        fit = bins_that_fit(robot.n_arm, target.n, learning.memory_budget_gib)
        if fit_bins and 2 <= fit < learning.bins:  # the table does not fit: the finest that does
            note = (f"rl: {learning.bins} bins per joint need more than the memory budget of "
                    f"{learning.memory_budget_gib:g} GiB for a {robot.n_arm}-joint arm; the "
                    f"table learns at {fit} bins")
            learning = replace(learning, bins=fit)
        ctl, report = train_rl_controller(robot, target, base, learning, seed,
                                          episodes=episodes, pole=pole,
                                          smoothing=scenario.simulation.rl_smoothing,
                                          torque_rate=rate)
        f = report.figures()
        out = {k: f[k] for k in ("episodes", "train_seconds", "rmse_m", "accuracy_pct",
                                 "dp_rmse_m")}
        out["bins"], out["note"] = learning.bins, note
        return ctl, out
    if name == "dqn":
        from uavarm.control.dqn import find_agent, load_agent  # the extra deep, loaded lazily

        where = find_agent(scenario.robot, agents)
        if where is None:
            raise SimulationError(f"no trained dqn agent for {Path(scenario.robot).stem}"
                                  + (f" in {agents}" if agents else "")
                                  + "; train one with `uavarm train --agent dqn --out DIR` and "
                                    "pass --agent DIR")
        ctl, meta = load_agent(where, scenario, base, robot=robot)
        return ctl, {"env_steps": meta.get("env_steps"),
                     "train_seconds": meta.get("train_seconds"), "cores": meta.get("cores"),
                     "agent": str(where)}
    raise SimulationError(f"arm controller {name!r} is not one of "
                          f"{', '.join(TRACK_CONTROLLERS)}")


def run_closed_loop(scenario: Scenario, base: BaseTrajectory, arm, *, seed: int,
                    disturbance: Disturbance | None = None,
                    settings: SimSettings | None = None, base_control: str | None = None,
                    robot: AerialManipulator | None = None, base_source: str = "plan",
                    duration: float | None = None) -> SimResult:
    """Fly ``arm`` (an arm controller) on ``base`` in the scenario's closed loop.

    ``robot`` is the robot as flown (default: the scenario's with the disturbance's arm mass
    scale applied); ``disturbance``, ``settings`` and ``base_control`` override the scenario's
    ``[disturbance]``, ``[simulation]`` and its ``base_control``.

    Raises
    ------
    SimulationError, UnreachableError
        A base trajectory that does not cover the target or leaves the arm's reach of it.
    """
    d = disturbance if disturbance is not None else Disturbance.from_spec(scenario.disturbance)
    if robot is None:
        robot = scale_arm_mass(scenario.load_robot(), d.arm_mass_scale)
    target = scenario.build_target()
    check_base_trajectory(robot, target, base, base_source)
    settings = settings if settings is not None else sim_settings(scenario)
    bctl = base_controller(scenario, robot, base, target, settings, base_control)
    return simulate(robot, base, target, arm, settings, d, base_control=bctl, seed=seed,
                    duration=duration)
