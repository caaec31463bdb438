"""The Gymnasium environment: Gymnasium's checker, the same dynamics as the closed loop (a torque
replay equals simulate's run; a policy acts the same in the env and as a controller), seeding,
vectorisation, an oracle policy's accuracy, bad input."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env

import uavarm.envs  # noqa: F401  (registers the environment)
from planners.trajectory import BaseTrajectory
from uavarm.control.arm import ComputedTorqueArm
from uavarm.control.policy import PolicyArm, joint_motion_steps
from uavarm.control.qlearning import MdpSpec, build_mdp
from uavarm.envs import ENV_ID, ArmTrackingEnv
from uavarm.errors import SimulationError, UavarmError
from uavarm.sim import simulate

PLAN = str(Path(__file__).parent / "data" / "default_plan.csv")


@pytest.fixture(scope="module")
def env():
    return ArmTrackingEnv(base=PLAN, condition="free, gusts")


def _plant_seed(seed: int) -> int:
    rng, _ = seeding.np_random(seed)
    return int(rng.integers(0, 2 ** 31 - 1))


# the torque actions are in N m within the URDF's effort limits, as the issue asks, not the
# [-1, 1] box the checker recommends for agents
@pytest.mark.smoke
@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")
def test_gymnasium_checker_passes_for_both_action_spaces():
    for action in ("discrete", "box"):
        e = gym.make(ENV_ID, base=PLAN, action=action, render_mode="rgb_array", width=160,
                     height=120)
        check_env(e.unwrapped)
        e.reset(seed=0)
        frame = e.render()
        assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
        assert np.ptp(frame) > 0  # something is drawn
        for _ in range(10):
            if any(e.step(e.action_space.sample())[2:4]):
                break
        assert not np.array_equal(e.render(), frame)  # the vehicle has moved
        e.close()


def test_spaces_and_the_observation_table(env):
    n = env.robot.n_arm
    assert env.action_space == gym.spaces.Discrete(3 ** n)
    assert env.observation_space.shape == (4 * n + 8 + 2 * env.preview,)
    assert len(env.observe.names()) == env.observation_space.shape[0]
    assert np.all(np.isfinite(env.observation_space.low))
    assert np.all(np.isfinite(env.observation_space.high))
    # the actions are the tabular learner's, in its order
    mdp = build_mdp(env.robot, env.target, env.base, MdpSpec(bins=11))
    np.testing.assert_array_equal(joint_motion_steps(n), mdp.steps // mdp.spec.action_step)


def test_a_torque_replay_is_simulate_s_run():
    """Box actions replaying the baseline's torques give simulate's run bit for bit: the env
    steps the same plant (condition with gusts: the wind of the seed drawn by reset)."""
    e = ArmTrackingEnv(base=PLAN, condition="free, gusts", action="box")
    obs, _ = e.reset(seed=11)
    arm = ComputedTorqueArm(e.robot, e.target, e.base)
    arm.reset()
    # the env's arm starts at the IK of the first sample; the baseline at its reference[0]
    ref = simulate(e.robot, e.base, e.target, _StartAt(arm), e.plant.settings,
                   e.disturbance, base_control=e.plant._bctl, seed=_plant_seed(11))
    arm.reset()
    e.reset(seed=11)
    done = False
    while not done:
        t, q_arm, v_arm, told = e.plant.arm_input()
        _, _, term, trunc, _ = e.step(arm.step(t, q_arm, v_arm, told))  # float64: exact
        done = term or trunc
    got = e.plant.result("baseline")
    assert ref.completed and got.completed
    np.testing.assert_array_equal(got.q, ref.q)
    np.testing.assert_array_equal(got.wind, ref.wind)


class _StartAt:
    """A controller started where the env starts the arm (no initial_arm: the IK)."""

    def __init__(self, inner):
        self.inner, self.name = inner, inner.name

    def reset(self):
        self.inner.reset()

    def step(self, *a):
        return self.inner.step(*a)


def test_a_policy_acts_the_same_in_the_env_and_as_a_controller(env):
    """A fixed deterministic policy of the observation: its episode in the env and its run as
    PolicyArm in simulate are the same run (same seed of the gusts)."""
    w = np.random.default_rng(0).standard_normal((env.action_space.n,
                                                  env.observation_space.shape[0]))

    def policy(obs):
        return int(np.argmax(w @ (obs / env.observe.high)))

    obs, _ = env.reset(seed=4)
    rewards, done = [], False
    while not done:
        obs, r, term, trunc, _ = env.step(policy(obs))
        rewards.append(r)
        done = term or trunc
    ep = env.plant.result("dqn")
    ctl = PolicyArm(env.robot, env.target, env.base, policy, step=env.joint_step,
                    preview=env.preview, pole=env.scenario.simulation.arm_pole,
                    torque_rate=env.scenario.simulation.arm_torque_rate)
    run = simulate(env.robot, env.base, env.target, ctl, env.plant.settings, env.disturbance,
                   base_control=env.plant._bctl, seed=_plant_seed(4))
    np.testing.assert_array_equal(run.q, ep.q)
    assert run.events == ep.events
    if ep.completed:  # the mean reward of the episode is the run's average reward
        assert np.mean(rewards) == pytest.approx(run.metrics.avg_reward, rel=1e-9)


def test_same_seed_same_episode_and_the_seed_matters():
    def episode(seed, condition="free, noisy estimate"):
        e = ArmTrackingEnv(base=PLAN, condition=condition)
        obs, _ = e.reset(seed=seed)
        e.action_space.seed(seed)
        out = [obs]
        for _ in range(30):
            obs, r, term, trunc, _ = e.step(e.action_space.sample())
            out.append(np.append(obs, r))
            if term or trunc:
                break
        return np.concatenate(out)

    a, b, c = episode(3), episode(3), episode(5)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


def test_an_oracle_of_the_joint_motions_tracks_the_target_on_the_free_base(env):
    """The greedy joint motion toward the IK of the next target sample from the planned base
    (what a perfect learner of this action space does) tracks within 1 % of the reach: the
    action space and its torque law can reach the issue's goal."""
    e = ArmTrackingEnv(base=PLAN, condition="free")
    steps = joint_motion_steps(e.robot.n_arm)
    e.reset(seed=0)
    dists, done = [], False
    while not done:
        k = min(e.plant.k + 1, e.target.n - 1)
        b = e.base.at(np.array([e.target.t[k]]))
        q = e.robot.ik(e.target.p[k], base=(b.x[0], b.z[0], b.pitch[0]), q_ref=e.motion.q_ref)
        diff = q - e.motion.q_ref
        d = np.where(np.abs(diff) > e.joint_step / 2, np.sign(diff), 0)
        _, r, term, trunc, info = e.step(int(np.flatnonzero((steps == d).all(1))[0]))
        dists.append(info["ee_error_m"])
        done = term or trunc
    assert not term
    accuracy = 100 * (1 - np.mean(dists) / e.robot.reach)
    assert accuracy > 99.0, accuracy


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_vectorised_envs_run_and_agree(mode):
    envs = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode=mode, base=PLAN,
                        condition="free, gusts")
    try:
        obs, _ = envs.reset(seed=[1, 2])
        assert obs.shape == (2,) + envs.single_observation_space.shape
        acts = np.array([4, 5])
        for _ in range(5):
            obs, r, term, trunc, _ = envs.step(acts)
        single = ArmTrackingEnv(base=PLAN, condition="free, gusts")
        o, _ = single.reset(seed=2)
        for _ in range(5):
            o, *_ = single.step(5)
        np.testing.assert_array_equal(obs[1], o)
    finally:
        envs.close()


def test_bad_input_is_refused_in_one_line(env):
    with pytest.raises(TypeError):
        gym.make(ENV_ID, base=PLAN, no_such_option=1)
    with pytest.raises(UavarmError, match="condition"):
        ArmTrackingEnv(base=PLAN, condition="storm")
    with pytest.raises(UavarmError, match="action"):
        ArmTrackingEnv(base=PLAN, action="joystick")
    with pytest.raises(UavarmError, match="no_such.toml"):
        ArmTrackingEnv(scenario="no_such.toml", base=PLAN)
    with pytest.raises(UavarmError, match="base"):
        ArmTrackingEnv(base=__file__)
    e = ArmTrackingEnv(base=PLAN)
    with pytest.raises(gym.error.ResetNeeded):
        e.step(4)
    e.reset(seed=0)
    with pytest.raises(SimulationError, match="outside"):
        e.step(9)
    with pytest.raises(SimulationError, match="integer"):
        e.step(1.5)
    b = ArmTrackingEnv(base=PLAN, action="box")
    b.reset(seed=0)
    with pytest.raises(SimulationError, match="finite"):
        b.step(np.array([np.nan, 0.0], dtype=np.float32))
    b.step(np.array([100.0, -100.0], dtype=np.float32))  # clipped to the effort limits
    np.testing.assert_array_equal(b._tau, [b.robot.arm_effort_limit[0],
                                           -b.robot.arm_effort_limit[1]])


def test_any_arm_the_model_takes():
    e = gym.make(ENV_ID, urdf="quadrotor_3link", condition="prescribed",
                 base=_three_link_plan())
    assert e.action_space.n == 27
    check_env(e.unwrapped)


def _three_link_plan() -> BaseTrajectory:
    from uavarm.planning import plan_scenario
    from uavarm.scenario import scenario_for_robot

    return plan_scenario(scenario_for_robot("quadrotor_3link")).trajectory
