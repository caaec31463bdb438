"""Arm controllers: the torque-rate limit, the Q-policy's path smoothing, and the instability
study's heavy-arm goal met by the RL controller on the default scenario."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from uavarm.control.arm import ComputedTorqueArm, QPolicyArm
from uavarm.control.qlearning import MdpSpec, build_mdp
from uavarm.disturbance import Disturbance, scale_arm_mass
from uavarm.errors import SimulationError
from uavarm.experiments import instability_experiment
from uavarm.scenario import load_scenario
from uavarm.sim import SimSettings, simulate


@pytest.fixture(scope="module")
def default_case(stored_plan):
    sc = load_scenario()
    return sc, sc.build_target(), stored_plan


def _first_torque_jump(sim, robot):
    q0 = np.concatenate([sim.base[0, :3], sim.q[0, 3:]])
    return np.abs(sim.tau_arm[0] - robot.gravity_forces(q0)[3:])


def test_the_torque_changes_by_at_most_its_rate_per_period(default_case):
    sc, target, base = default_case
    heavy = scale_arm_mass(sc.load_robot(), 2.0)
    d = Disturbance(arm_mass_scale=2.0)
    runs = {rate: simulate(heavy, base, target, ComputedTorqueArm(heavy, target, base,
                                                                  torque_rate=rate),
                           SimSettings(base_mode="free"), d, duration=1.0)
            for rate in (20.0, math.inf)}
    step = 20.0 * target.dt
    limited, free = runs[20.0], runs[math.inf]
    assert np.abs(np.diff(limited.tau_arm, axis=0)).max() <= step + 1e-12
    assert np.all(_first_torque_jump(limited, heavy) <= step + 1e-12)
    # without the limit the ramp steps the shoulder torque by more than a period's allowance
    assert np.abs(np.diff(free.tau_arm, axis=0)).max() > 2 * step
    # the limit is per second: the arm controller called twice per period changes its torque
    # by half as much per call
    fast = simulate(heavy, base, target, ComputedTorqueArm(heavy, target, base),
                    SimSettings(base_mode="free", arm_rate=2.0 / target.dt), d, duration=1.0)
    assert np.abs(np.diff(fast.tau_arm, axis=0)).max() <= step / 2 + 1e-12


def test_a_controller_run_twice_gives_the_same_torques(default_case):
    """reset() forgets the torque of the last step and the policy's path: a reused controller
    repeats a fresh one's run exactly."""
    sc, target, base = default_case
    robot = sc.load_robot()
    mdp = build_mdp(robot, target, base, MdpSpec.from_spec(sc.learning))
    policy = np.full((mdp.n_steps, mdp.n_states), 5)
    arm = QPolicyArm(robot, mdp, policy, base)
    runs = [simulate(robot, base, target, arm, SimSettings(base_mode="free"), duration=1.0)
            for _ in range(2)]
    fresh = simulate(robot, base, target, QPolicyArm(robot, mdp, policy, base),
                     SimSettings(base_mode="free"), duration=1.0)
    for r in runs:
        np.testing.assert_array_equal(r.tau_arm, fresh.tau_arm)


def test_the_smoothing_filter_passes_quadratics_and_zero_is_the_grid_ramp(default_case):
    sc, target, base = default_case
    robot = sc.load_robot()
    mdp = build_mdp(robot, target, base, MdpSpec.from_spec(sc.learning))
    policy = np.full((mdp.n_steps, mdp.n_states), 5)  # one bin of joint 2 every step, if allowed
    arm = QPolicyArm(robot, mdp, policy, base, smoothing=3)
    tau = np.arange(-3, 4, dtype=float)
    path = np.stack([0.1 + 0.2 * tau - 0.05 * tau**2, -1.0 + 0.03 * tau**2], axis=1)
    at = np.array([0.0, 1.0])
    np.testing.assert_allclose(arm._filter @ path, np.stack(
        [0.1 + 0.2 * at - 0.05 * at**2, -1.0 + 0.03 * at**2], axis=1), atol=1e-12)
    # the window: the visited points of the last 3 steps, the one of s at k and the 3 the policy
    # leads to, against a least-squares quadratic fitted here
    k, s = 10, mdp.n_states // 2 + 7
    rng = np.random.default_rng(1)
    arm._past = {j: mdp.ee[j, s] + rng.normal(0.0, 0.01, 2) for j in range(k - 3, k)}
    pts, ss = [arm._past[j] for j in range(k - 3, k)] + [mdp.ee[k, s]], s
    for j in range(k, k + 3):
        a = policy[j, ss] if mdp.mask[j, ss, policy[j, ss]] else 4
        ss += mdp.offsets[a]
        pts.append(mdp.ee[j + 1, ss])
    pts = np.array(pts)
    fit = [np.polyval(np.polyfit(tau, pts[:, c], 2), at) for c in (0, 1)]
    np.testing.assert_allclose(arm.smoothed_path(k, s), np.stack(fit, axis=1), atol=1e-12)
    raw = QPolicyArm(robot, mdp, policy, base, smoothing=0)
    a = raw._action(k, s)
    np.testing.assert_array_equal(raw.smoothed_path(k, s),
                                  np.stack([mdp.ee[k, s], mdp.ee[k + 1, s + mdp.offsets[a]]]))
    for bad in (-1, 1.5, True):
        with pytest.raises(SimulationError, match="smoothing"):
            QPolicyArm(robot, mdp, policy, base, smoothing=bad)
    with pytest.raises(SimulationError, match="torque rate"):
        QPolicyArm(robot, mdp, policy, base, torque_rate=0.0)


def test_rl_meets_the_heavy_arm_goal_on_the_default_scenario(default_case):
    """The issue's goal: with the heavy arm the compensated base deviates >= 3x less than the
    reactive one and the accuracy stays within 2 points of the nominal arm's; without the path
    smoothing and the torque-rate limit the compensated heavy run loses the target."""
    sc, _target, base = default_case
    res = instability_experiment(sc, base, controllers=("rl",))
    for g in res.goals():
        assert g["deviation_goal_met"] and g["accuracy_goal_met"], g
    for pose in ("true", "estimated"):
        assert res.case("rl", "heavy", "compensated", pose).sim.completed
    raw = replace(sc, simulation=replace(sc.simulation, rl_smoothing=0, arm_torque_rate=0.0))
    res = instability_experiment(raw, base, controllers=("rl",))
    assert not res.case("rl", "heavy", "compensated", "true").sim.completed


def test_the_arm_defaults_are_the_scenarios():
    from uavarm.control.arm import ARM_POLE, SMOOTHING, TORQUE_RATE
    from uavarm.scenario import SCHEMA, SimulationSpec

    keys = SCHEMA["simulation"]
    spec = SimulationSpec()
    for key, value in (("arm_pole", ARM_POLE), ("arm_torque_rate", TORQUE_RATE),
                       ("rl_smoothing", SMOOTHING)):
        assert keys[key].default == getattr(spec, key) == value, key
