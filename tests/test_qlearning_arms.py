"""Q-learner on arms of 1 to 5 joints: torque tables against Pinocchio, the DP against brute
force, the learner against the DP, the bit sets of many actions, the memory budget (its
refusal, and the sizes against what a run allocates), and the RL controller in the loop."""

from __future__ import annotations

import re
import tracemalloc
from dataclasses import replace

import numpy as np
import pytest
from conftest import brute_force_return

from planners.trajectory import BaseTrajectory, VehicleLimits
from uavarm.control.arm import QPolicyArm
from uavarm.control.qlearning import (
    LearnSettings,
    MdpSpec,
    build_mdp,
    greedy_policy,
    rollout_policy,
    rollout_q,
    solve_dp,
    train,
)
from uavarm.control.qlearning.mdp import GIB, largest_bins, table_sizes
from uavarm.errors import LearningError
from uavarm.model import AerialManipulator
from uavarm.robots import find_urdf
from uavarm.sim import SimSettings, simulate
from uavarm.targets import Target
from uavarm.urdf_gen import DEFAULT, to_urdf


def arm_of(n: int) -> AerialManipulator:
    """The shipped 3-joint variant, or a generated arm of ``n`` joints (0.25 m, 0.15 kg links,
    limits +-1.4 rad at the shoulder and +-2.6 rad beyond)."""
    if n == 3:
        return AerialManipulator.from_urdf(find_urdf("quadrotor_3link"))
    return AerialManipulator.from_xml(to_urdf(replace(
        DEFAULT, name=f"arm{n}", link_lengths=(0.25,) * n, link_masses=(0.15,) * n,
        joint_lower=(-1.4,) + (-2.6,) * (n - 1), joint_upper=(1.4,) + (2.6,) * (n - 1),
        effort_limits=(6.0,) * n, velocity_limits=(5.0,) * n)), source=f"arm{n}")


def task(robot: AerialManipulator, steps: int, dt: float, amplitude: float = 0.2):
    """A base flying a curve (so its rates and accelerations load the arm) and a target the
    arm reaches exactly at every sample: the EE of a smooth joint path inside the limits."""
    veh = VehicleLimits(mass=robot.total_mass, max_thrust=robot.thrust.max_total_thrust,
                        pitch_limit=robot.thrust.pitch_limit, max_speed=2.0)
    span = steps * dt
    base = BaseTrajectory.from_waypoints(np.array([0.0, span / 2, span]),
                                         np.array([[0.0, 1.5], [0.15, 1.6], [0.3, 1.5]]), veh,
                                         check=False)
    t = np.arange(steps + 1) * dt
    n = robot.n_arm
    q = (0.3 * np.ones(n) * (-1.0) ** np.arange(n)
         + amplitude * np.sin(np.pi * t[:, None] / span + np.arange(n)))
    b = base.at(t)
    pose = np.column_stack((b.x, b.z, b.pitch))
    ee = robot.ee_in_body_batch(q)
    p = np.array([robot.body_to_world(pose[k], ee[k]) for k in range(t.size)])
    return base, Target(t, p, np.gradient(p, t, axis=0), "csv")


# ---------------------------------------------------------------------- tables
@pytest.mark.parametrize("n, bins", [(1, 9), (3, 5), (4, 3), (5, 3)])
def test_torque_tables_are_pinocchio_inverse_dynamics(n, bins):
    robot = arm_of(n)
    base, tgt = task(robot, 4, 0.5)
    mdp = build_mdp(robot, tgt, base, MdpSpec(bins=bins))
    assert mdp.n_states == bins ** n and mdp.n_actions == 3 ** n
    assert mdp.mask.shape == (4, bins ** n, 3 ** n)
    assert mdp._quad_coef.shape == (bins ** n, n, (n + 1) * (n + 2) // 2)
    assert np.array_equal(mdp.steps[mdp.hold], np.zeros(n))
    rng = np.random.default_rng(n)
    k = rng.integers(0, mdp.n_steps, 40)
    s = rng.integers(0, mdp.n_states, 40)
    a = rng.integers(0, mdp.n_actions, 40)
    tau = mdp.torque(k, s, a)
    for i in range(40):
        q = robot.configuration(mdp.base[k[i]], mdp.angles[s[i]])
        v = np.concatenate((mdp.base_rate[k[i]], mdp.omega[k[i], a[i]]))
        acc = np.concatenate((mdp.base_acc[k[i]], np.zeros(n)))
        np.testing.assert_allclose(tau[i], robot.arm_inverse_dynamics(q, v, acc), atol=1e-10)
    assert np.abs(mdp.base_acc).max() > 0.05 and np.abs(mdp.base_rate[:, 2]).max() > 1e-3
    # the flat state and the action offsets: one bin of joint j is bins^(n-1-j) states
    j = rng.integers(0, n)
    s0 = int(np.ravel_multi_index(tuple([1] * n), (bins,) * n))
    a1 = int(np.flatnonzero((mdp.steps == np.eye(n, dtype=int)[j]).all(axis=1))[0])
    np.testing.assert_allclose(mdp.angles[s0 + mdp.offsets[a1]] - mdp.angles[s0],
                               np.eye(n)[j] * (robot.arm_upper - robot.arm_lower) / (bins - 1))


def test_masking_of_a_3_joint_arm():
    robot = AerialManipulator.from_xml(to_urdf(replace(
        DEFAULT, name="weak3", link_lengths=(0.4, 0.3, 0.2), link_masses=(0.25, 0.15, 0.1),
        joint_lower=(-1.4, -2.6, -2.6), joint_upper=(1.4, 2.6, 2.6),
        effort_limits=(1.5, 0.5, 0.12), velocity_limits=(5.0, 5.0, 5.0))))
    base, tgt = task(robot, 4, 0.15)  # the one-bin step of joints 2 and 3 is 5.8 rad/s
    mdp = build_mdp(robot, tgt, base, MdpSpec(bins=7))
    K, S, A = mdp.mask.shape
    k, s, a = np.meshgrid(np.arange(K), np.arange(S), np.arange(A), indexing="ij")
    idx = np.stack(np.unravel_index(s, (7, 7, 7)), axis=-1) + mdp.steps[a]
    on_grid = np.all((idx >= 0) & (idx < 7), axis=-1)
    strong = np.all(np.abs(mdp.torque(k, s, a)) <= robot.arm_effort_limit, axis=-1)
    slow = np.all(np.abs(mdp.omega[k, a]) <= robot.arm_velocity_limit, axis=-1)
    np.testing.assert_array_equal(mdp.mask, on_grid & strong & slow)
    # at 7 bins and 0.15 s the elbow's and the wrist's one-bin step is 5.8 rad/s: only the
    # shoulder can move
    assert mdp.immobile_joints() == ("elbow", "wrist")
    assert not mdp.mask[:, :, np.any(mdp.steps[:, 1:] != 0, axis=1)].any()
    # each limit alone masks some action
    assert (~strong & on_grid & slow).any() and (strong & ~on_grid & slow).any()
    assert (strong & on_grid & ~slow).any()


# ---------------------------------------------------------------------- optimum and learner
def test_dp_equals_brute_force_3_joints():
    robot = arm_of(3)
    base, tgt = task(robot, 3, 0.5)
    mdp = build_mdp(robot, tgt, base, MdpSpec(bins=4))
    assert (mdp.mask.sum(axis=2) > 1).all()  # more than "hold" everywhere
    gamma = 0.8
    best = brute_force_return(mdp, gamma, 3)
    dp = solve_dp(mdp, gamma)
    assert dp.start_return == pytest.approx(best, rel=1e-12)
    assert rollout_policy(mdp, dp.policy, gamma).discounted_return == pytest.approx(best)


@pytest.mark.parametrize("n, bins, steps, dt, amplitude, start", [
    (1, 25, 20, 0.1, 0.2, "zero"), (3, 9, 12, 0.1, 0.2, "zero"),
    # 243 actions: from zero, 2000 episodes explore too few of them to find the optimum (30,000
    # do not either); the model-based warm start does, and the 5-joint tables are what is tested
    (5, 5, 6, 0.4, 0.8, "lookahead")])
def test_learner_reaches_the_dp_optimum(n, bins, steps, dt, amplitude, start):
    robot = arm_of(n)
    base, tgt = task(robot, steps, dt, amplitude)
    mdp = build_mdp(robot, tgt, base, MdpSpec(bins=bins))
    dp = solve_dp(mdp, 0.9)
    res = train(mdp, LearnSettings(episodes=2000, initial_q=start), 1)
    greedy = rollout_q(mdp, res.q, 0.9)
    assert greedy.complete
    assert greedy.discounted_return == pytest.approx(dp.start_return, rel=1e-9)
    # not a trivial optimum: it moves the joints, and holding still is worse
    hold = rollout_policy(mdp, np.full((mdp.n_steps, mdp.n_states), mdp.hold), 0.9)
    assert len(set(greedy.actions.tolist()) - {mdp.hold}) >= 2
    assert hold.discounted_return < dp.start_return - 0.5
    # 243 actions (5 joints) do not fit an int8 policy
    assert dp.policy.dtype == greedy_policy(mdp, res.q).dtype == (np.int16 if n == 5
                                                                   else np.int8)


def test_many_actions_explore_only_allowed_ones_and_resume_exactly():
    """81 actions (4 joints): three words of bits; the learner visits actions of every word,
    never a masked one, and a split run equals one run."""
    robot = arm_of(4)
    base, tgt = task(robot, 8, 0.25)
    mdp = build_mdp(robot, tgt, base, MdpSpec(bins=5))
    st = LearnSettings(episodes=600, epsilon_start=0.9, epsilon_end=0.2,
                       learning_rate=0.1, learning_rate_schedule="harmonic")  # counts visits
    full = train(mdp, st, 4)
    visits = full.state.visits
    assert not visits[~mdp.mask].any()
    seen = np.flatnonzero(visits.sum(axis=(0, 1)))
    assert seen.min() < 32 and ((seen >= 32) & (seen < 64)).any() and seen.max() >= 64
    part = train(mdp, st, 4, stop_after=250)
    rest = train(mdp, st, 4, resume=part.state)
    assert np.array_equal(rest.q, full.q) and np.array_equal(rest.state.visits, visits)
    assert greedy_policy(mdp, full.q).dtype == np.int8


# ---------------------------------------------------------------------- memory budget
def test_table_sizes_bound_what_a_run_allocates():
    robot = arm_of(3)
    base, tgt = task(robot, 20, 0.1)
    spec = MdpSpec(bins=11)
    settings = LearnSettings(episodes=50)
    train(build_mdp(robot, tgt, base, MdpSpec(bins=3)), settings, 0)  # compile outside
    tracemalloc.start()
    try:
        mdp = build_mdp(robot, tgt, base, spec)
        res = train(mdp, settings, 0)
        solve_dp(mdp, 0.9)
        greedy_policy(mdp, res.q)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    sizes = table_sizes(3, 11, tgt.t.size)
    assert sizes == mdp.sizes
    K, S, A = mdp.n_steps, 11 ** 3, 27
    assert sizes.q_entries == K * S * A == mdp.mask.size == res.q.size
    held = mdp.mask.nbytes + mdp.ee.nbytes + mdp.reward.nbytes + res.q.nbytes
    assert held <= peak <= sizes.total_bytes <= 1.3 * peak


def test_budget_refusal_gives_the_size_and_the_bins_that_fit():
    robot = arm_of(3)
    base, tgt = task(robot, 10, 0.1)
    n = tgt.t.size
    budget = 0.005  # [GiB]
    fit = largest_bins(3, n, int(budget * GIB))
    assert table_sizes(3, fit, n).total_bytes <= budget * GIB
    assert table_sizes(3, fit + 1, n).total_bytes > budget * GIB
    with pytest.raises(LearningError) as info:
        build_mdp(robot, tgt, base, MdpSpec(bins=fit + 1, memory_budget_gib=budget))
    msg = str(info.value)
    assert "\n" not in msg and f"at most {fit} bins per joint fit" in msg
    need = table_sizes(3, fit + 1, n).total_bytes / GIB
    assert re.search(rf"needs {need:.3g} GiB of tables, more than the memory budget of "
                     rf"{budget:g} GiB", msg), msg
    mdp = build_mdp(robot, tgt, base, MdpSpec(bins=fit, memory_budget_gib=budget))
    # the learner and the DP hold their own part to the MDP's budget
    tight = replace(mdp, spec=replace(mdp.spec, memory_budget_gib=mdp.sizes.mdp_bytes / GIB))
    for call in (lambda: train(tight, LearnSettings(episodes=1), 0),
                 lambda: solve_dp(tight, 0.9)):
        with pytest.raises(LearningError, match="more than the memory budget") as info:
            call()
        assert "\n" not in str(info.value)


def test_huge_bins_are_refused_before_anything_is_allocated(default_robot):
    base, tgt = task(default_robot, 200, 0.05)
    with pytest.raises(LearningError, match=r"2-joint arm: 1\.000e\+10 states x 200 steps x 9 "
                                            r"actions\) needs .* at most \d+ bins per joint fit"):
        build_mdp(default_robot, tgt, base, MdpSpec(bins=100000))
    with pytest.raises(LearningError, match="not even 2 bins per joint fit"):
        build_mdp(arm_of(5), tgt, base, MdpSpec(bins=2, memory_budget_gib=1e-4))


def test_largest_bins_within_2_gib():
    """The default target's 201 samples: 2 joints fit far more than the 51 bins used, 3 joints
    about 30, 5 joints only a handful; each the boundary of the budget."""
    two = 2 * GIB
    fit = {n: largest_bins(n, 201, two) for n in (2, 3, 4, 5)}
    assert fit[2] > 200 and 25 <= fit[3] <= 35 and fit[5] >= 3
    for n, b in fit.items():
        assert table_sizes(n, b, 201).total_bytes <= two < table_sizes(n, b + 1, 201).total_bytes


# ---------------------------------------------------------------------- in the loop
@pytest.mark.parametrize("n, bins", [(1, 41), (3, 15)])
def test_rl_controller_tracks_with_other_arms(n, bins):
    robot = arm_of(n)
    base, tgt = task(robot, 30, 0.05, amplitude=0.15)
    mdp = build_mdp(robot, tgt, base, MdpSpec(bins=bins))
    res = train(mdp, LearnSettings(episodes=1500), 0)
    grid = rollout_q(mdp, res.q, 0.9)
    arm = QPolicyArm(robot, mdp, greedy_policy(mdp, res.q), base)
    np.testing.assert_array_equal(arm.initial_arm, mdp.start_angles)
    sim = simulate(robot, base, tgt, arm, SimSettings(base_mode="prescribed"))
    assert sim.metrics.rmse_m <= grid.metrics.rmse_m + 0.02
    assert sim.metrics.rmse_m <= 0.06
    assert len(arm.states) >= mdp.n_steps and max(arm.states) < mdp.n_states
