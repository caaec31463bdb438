"""Q-learner: tables against Pinocchio, masking, DP against brute force, determinism, resume,
the paper's and our figures on the default scenario, and bad input."""

from __future__ import annotations

import os
import signal
from dataclasses import replace

import numpy as np
import pytest
from conftest import brute_force_return

from planners.trajectory import BaseTrajectory, VehicleLimits
from uavarm import targets
from uavarm.control.qlearning import (
    LearningCurve,
    LearnSettings,
    MdpSpec,
    TrainingInterrupted,
    build_mdp,
    check_resumable,
    paper_learning,
    rollout_policy,
    rollout_q,
    solve_dp,
    train,
    train_tracking,
)
from uavarm.control.qlearning.files import load_checkpoint, save_checkpoint
from uavarm.errors import CheckpointError, LearningError, UnreachableError
from uavarm.model import AerialManipulator
from uavarm.scenario import load_scenario
from uavarm.urdf_gen import VARIANTS, to_urdf

# the default target's ridge, the base flying 0.2 m behind and 0.75 m below it (not planned:
# the learner must not care where the base trajectory comes from)
RIDGE = np.array([[0.0, 2.4], [1.2, 2.7], [2.4, 2.4]])
OFFSET = np.array([0.2, 0.75])


def base_under(points, times, robot) -> BaseTrajectory:
    veh = VehicleLimits(mass=robot.total_mass, max_thrust=robot.thrust.max_total_thrust,
                        pitch_limit=robot.thrust.pitch_limit, max_speed=2.0)
    return BaseTrajectory.from_waypoints(np.asarray(times, float),
                                         np.asarray(points, float) - OFFSET, veh, check=False)


@pytest.fixture(scope="module")
def small(default_robot):
    """A 2 s stretch of the ridge at 15 bins: 40 steps, 225 states per step."""
    tgt = targets.line((0.0, 2.4), (0.4, 2.5), 2.0, 0.05)
    base = base_under(tgt.p[[0, 20, 40]], [0.0, 1.0, 2.0], default_robot)
    return default_robot, tgt, base, build_mdp(default_robot, tgt, base, MdpSpec(bins=15))


@pytest.fixture(scope="module")
def default_task(default_robot):
    sc = load_scenario()
    tgt = sc.build_target()
    base = base_under(RIDGE, [0.0, 5.0, 10.0], default_robot)
    return sc, default_robot, tgt, base, build_mdp(default_robot, tgt, base,
                                                   MdpSpec.from_spec(sc.learning))


# ---------------------------------------------------------------------- tables
def test_torque_table_is_pinocchio_inverse_dynamics(small):
    robot, _, _, mdp = small
    rng = np.random.default_rng(1)
    k = rng.integers(0, mdp.n_steps, 50)
    s = rng.integers(0, mdp.n_states, 50)
    a = rng.integers(0, mdp.n_actions, 50)
    tau = mdp.torque(k, s, a)
    for i in range(50):
        q = robot.configuration(mdp.base[k[i]], mdp.angles[s[i]])
        v = np.concatenate((mdp.base_rate[k[i]], mdp.omega[k[i], a[i]]))
        acc = np.concatenate((mdp.base_acc[k[i]], [0.0, 0.0]))
        np.testing.assert_allclose(tau[i], robot.arm_inverse_dynamics(q, v, acc), atol=1e-10)
    assert np.abs(mdp.base_acc).max() > 0.05 and np.abs(mdp.base_rate[:, 2]).max() > 1e-3


def test_ee_table_is_forward_kinematics(small):
    robot, _, _, mdp = small
    for k, s in [(0, 0), (7, 100), (40, 224)]:
        q = robot.configuration(mdp.base[k], mdp.angles[s])
        np.testing.assert_allclose(mdp.ee[k, s], robot.ee_position(q), atol=1e-12)


def test_masking_respects_effort_velocity_and_joint_limits(default_robot, small):
    _, tgt, base, _ = small
    weak = AerialManipulator.from_xml(to_urdf(replace(
        VARIANTS["quadrotor_2link"], effort_limits=(1.6, 0.3), velocity_limits=(5.0, 3.0))))
    mdp = build_mdp(weak, tgt, base, MdpSpec(bins=27))
    K, S, A = mdp.mask.shape
    k, s, a = np.meshgrid(np.arange(K), np.arange(S), np.arange(A), indexing="ij")
    tau = mdp.torque(k, s, a)
    i, j = divmod(s, 27)
    ni, nj = i + mdp.steps[a, 0], j + mdp.steps[a, 1]
    on_grid = (ni >= 0) & (ni < 27) & (nj >= 0) & (nj < 27)
    strong = np.all(np.abs(tau) <= weak.arm_effort_limit, axis=-1)
    slow = np.all(np.abs(mdp.omega[k, a]) <= weak.arm_velocity_limit, axis=-1)
    np.testing.assert_array_equal(mdp.mask, on_grid & strong & slow)
    # each limit alone masks some action (27 bins: the elbow's one-bin step is 4 rad/s)
    assert (~strong & on_grid & slow).any() and (strong & ~on_grid & slow).any()
    assert (strong & on_grid & ~slow).any()
    # every step of a rollout of the optimum respects both limits
    roll = rollout_policy(mdp, solve_dp(mdp, 0.9).policy, 0.9)
    assert np.all(np.abs(roll.tau) <= weak.arm_effort_limit)
    assert np.all(roll.q >= weak.arm_lower - 1e-12) and np.all(roll.q <= weak.arm_upper + 1e-12)


# ---------------------------------------------------------------------- optimum
def test_dp_equals_brute_force(default_robot, small):
    _, _, base, _ = small
    short = targets.line((0.0, 2.4), (0.4, 2.5), 1.5, 0.5)  # 3 steps of 0.5 s
    mdp = build_mdp(default_robot, short, base, MdpSpec(bins=4, action_step=1))
    assert mdp.mask.sum() > 3 * 16 * 3  # more than "hold" is allowed
    gamma = 0.8
    best = brute_force_return(mdp, gamma, 3)
    dp = solve_dp(mdp, gamma)
    assert dp.start_return == pytest.approx(best, rel=1e-12)
    assert rollout_policy(mdp, dp.policy, gamma).discounted_return == pytest.approx(best)


def test_dp_return_bounds_every_learner(small):
    _, _, _, mdp = small
    dp = solve_dp(mdp, 0.9)
    for kw in ({}, paper_learning(300), dict(initial_q="zero", episodes=300)):
        st = LearnSettings(**{**dict(episodes=300), **kw})
        res = train(mdp, st, 3)
        assert rollout_q(mdp, res.q, 0.9).discounted_return <= dp.start_return + 1e-9


# ---------------------------------------------------------------------- learning
def test_same_seed_same_q_table(small):
    _, _, _, mdp = small
    st = LearnSettings(episodes=400, initial_q="zero")
    a, b, c = train(mdp, st, 7), train(mdp, st, 7), train(mdp, st, 8)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.state.visits, b.state.visits)
    assert not np.array_equal(a.q, c.q)
    assert a.updates == 400 * mdp.n_steps and a.state.episode == 400


@pytest.mark.parametrize("order", ["forward", "backward"])
def test_resume_equals_uninterrupted(small, tmp_path, order):
    _, _, _, mdp = small
    st = LearnSettings(episodes=1100, update_order=order, initial_q="zero")
    full = train(mdp, st, 5)
    part = train(mdp, st, 5, stop_after=333)
    assert part.state.episode == 333
    save_checkpoint(tmp_path / "c.npz", part.state)
    rest = train(mdp, st, 5, resume=load_checkpoint(tmp_path / "c.npz"))
    assert np.array_equal(rest.q, full.q) and np.array_equal(rest.state.visits, full.state.visits)
    assert np.array_equal(rest.state.episode_reward, full.state.episode_reward)
    assert rest.state.rng_state == full.state.rng_state
    for f in LearningCurve.FIELDS:  # the learning curve too, split or not
        np.testing.assert_array_equal(getattr(rest.state.curve, f),
                                      getattr(full.state.curve, f))
    # checkpointing every 250 episodes (other chunk boundaries) changes nothing either
    written = []
    every = train(mdp, st, 5, checkpoint_every=250, on_checkpoint=written.append)
    assert np.array_equal(every.q, full.q)
    assert [w.episode for w in written] == [250, 500, 750, 1000, 1100]


def test_ctrl_c_writes_a_checkpoint_that_resumes_exactly(small, tmp_path):
    _, _, _, mdp = small
    st = LearnSettings(episodes=900)
    full = train(mdp, st, 2)
    path = tmp_path / "c.npz"

    sent = []

    def write_then_interrupt(state):
        save_checkpoint(path, state)
        if not sent:  # Ctrl-C once, right after the first periodic checkpoint
            sent.append(state.episode)
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(TrainingInterrupted) as info:
        train(mdp, st, 2, checkpoint_every=300, on_checkpoint=write_then_interrupt)
    assert info.value.result.state.episode in (300, 600)
    saved = load_checkpoint(path)
    assert saved.episode == info.value.result.state.episode
    assert np.array_equal(train(mdp, st, 2, resume=saved).q, full.q)


def test_paper_mode_starts_from_zero_and_differs_from_the_warm_start(default_task):
    """The paper's learner as written (Q = 0, forward, constant rate and epsilon) on the default
    scenario's target; the model-based warm start is ours and gives another run."""
    sc, robot, tgt, base, mdp = default_task
    assert mdp.branch_summary()["single_branch"]  # trackable on one IK branch
    paper = LearnSettings(**paper_learning())
    assert (paper.initial_q, paper.update_order, paper.learning_rate_schedule,
            paper.epsilon_schedule) == ("zero", "forward", "constant", "constant")
    assert LearnSettings.from_spec(sc.learning).initial_q == "zero"  # ours too, by default
    zero = train_tracking(robot, tgt, base, mdp.spec, paper, 0, mdp=mdp, dynamics=False)
    warm = train_tracking(robot, tgt, base, mdp.spec, replace(paper, initial_q="lookahead"), 0,
                          mdp=mdp, dynamics=False)
    assert not np.array_equal(zero.train.q, warm.train.q)
    assert zero.figures()["initial_q"] == "zero" and warm.figures()["initial_q"] == "lookahead"
    for rep in (zero, warm):
        assert rep.greedy.discounted_return <= rep.dp.start_return + 1e-9
    # the warm start's greedy policy is the optimum's from the start; the zero start's is not
    # there after 15,000 episodes of the paper's learner
    assert warm.return_gap_pct < 0.01 and warm.greedy.metrics.rmse_m <= 0.08
    assert zero.return_gap_pct > 5.0


def test_our_learner_from_zero_comes_within_1_percent_of_the_optimum(default_task):
    """Our default learner, from Q = 0, within 1 % of the DP return by 15,000 episodes for every
    seed, and staying there; the paper's learner does not get there."""
    sc, robot, tgt, base, mdp = default_task
    settings = LearnSettings.from_spec(sc.learning)
    assert settings.initial_q == "zero" and settings.episodes == 15000
    for seed in range(3):
        rep = train_tracking(robot, tgt, base, mdp.spec, settings, seed, mdp=mdp,
                             dynamics=False)
        n1 = rep.episodes_within(1.0)
        assert n1 is not None and n1 <= 15000, seed
        assert rep.return_gap_pct <= 1.0 and rep.greedy.metrics.rmse_m <= 0.016, seed
        assert rep.greedy.discounted_return <= rep.dp.start_return + 1e-9


def test_greedy_curve_reaches_the_dp_optimum_and_matches_the_final_rollout(small):
    _, _, _, mdp = small
    dp = solve_dp(mdp, 0.9)
    st = LearnSettings(episodes=1010, eval_every=40, learning_rate=1.0,
                       learning_rate_schedule="constant", epsilon_start=1.0)
    res = train(mdp, st, 3)
    c = res.state.curve
    assert c.episode.tolist() == list(range(0, 1001, 40)) + [1010]  # and the last episode
    # the first point is the greedy policy of Q = 0: lowest index everywhere, not the optimum
    first = rollout_q(mdp, np.where(mdp.mask, 0.0, -np.inf), 0.9)
    assert c.greedy_return[0] == pytest.approx(first.discounted_return, rel=1e-12)
    assert c.gap_pct(dp.start_return)[0] > 10.0
    # the last point is the final greedy rollout, at the DP optimum
    last = rollout_q(mdp, res.q, 0.9)
    assert c.greedy_return[-1] == pytest.approx(last.discounted_return, rel=1e-12)
    assert c.greedy_rmse_m[-1] == pytest.approx(last.metrics.rmse_m, rel=1e-12)
    assert c.greedy_return[-1] == pytest.approx(dp.start_return, rel=1e-9)
    assert np.all(c.greedy_return <= dp.start_return + 1e-9)
    n1 = c.episodes_within(1.0, dp.start_return)
    assert n1 is not None and 0 < n1 <= 1010 and n1 % 40 == 0
    assert np.all(c.gap_pct(dp.start_return)[c.episode >= n1] <= 1.0 + 1e-9)
    assert c.episodes_within(5.0, dp.start_return) <= n1
    # exploring episodes score below the greedy policy at the end (epsilon > 0)
    assert np.isnan(c.behaviour_reward[0]) and c.behaviour_reward[-1] <= c.greedy_avg_reward[-1]
    # the same seed gives the same curve
    again = train(mdp, st, 3).state.curve
    assert all(np.array_equal(getattr(again, f), getattr(c, f), equal_nan=True)
               for f in LearningCurve.FIELDS)


def test_a_curve_that_never_gets_there_says_so(small):
    _, _, _, mdp = small
    dp = solve_dp(mdp, 0.9)
    res = train(mdp, LearnSettings(**paper_learning(50)), 0)
    c = res.state.curve
    assert len(c) == 51 and c.episodes_within(1.0, dp.start_return) is None
    last = rollout_q(mdp, res.q, 0.9)  # complete or not, the curve scores it as the rollout
    assert (c.greedy_return[-1], c.greedy_avg_reward[-1], c.greedy_rmse_m[-1]) == pytest.approx(
        (last.discounted_return, last.metrics.avg_reward, last.metrics.rmse_m), rel=1e-12)
    # a dead end after the first step: the missed samples count at the reach, reward 0
    mdp_dead = replace(mdp, mask=mdp.mask.copy())
    mdp_dead.mask[1] = False
    cut = train(mdp_dead, LearnSettings(episodes=1, epsilon_start=0.5), 0).state.curve
    short = rollout_q(mdp_dead, np.where(mdp_dead.mask, 0.0, -np.inf), 0.9)
    assert not short.complete and short.states.size == 2
    assert (cut.greedy_avg_reward[0], cut.greedy_rmse_m[0]) == pytest.approx(
        (short.metrics.avg_reward, short.metrics.rmse_m), rel=1e-12)


def test_tracked_dynamics_follow_the_grid(small):
    robot, _, base, mdp = small
    from uavarm.control.qlearning import evaluate

    rep = evaluate(robot, base, mdp, train(mdp, LearnSettings(episodes=300), 0),
                   feedback_hz=5.0, substeps=10)
    runs = {d.mode: d for d in rep.dynamics}
    tracked = runs["tracked"]
    assert tracked.metrics.rmse_m <= rep.greedy.metrics.rmse_m + 0.02
    assert np.isfinite(runs["open_loop"].metrics.rmse_m)  # frozen once lost, never NaN
    assert np.all(np.abs(tracked.tau_fine) <= robot.arm_effort_limit + 1e-12)


# ---------------------------------------------------------------------- bad input
@pytest.mark.parametrize("kw, pattern", [
    (dict(episodes=0), "episodes must be an integer > 0"),
    (dict(episodes=-5), "episodes must be an integer > 0"),
    (dict(learning_rate=0.0), r"learning rate must be in \(0, 1\]"),
    (dict(learning_rate=1.5), r"learning rate must be in \(0, 1\]"),
    (dict(discount=-0.1), r"discount must be in \[0, 1\]"),
    (dict(discount=1.01), r"discount must be in \[0, 1\]"),
    (dict(epsilon_start=0.0), "exponential epsilon schedule needs"),
    (dict(update_order="sideways"), "update_order 'sideways' is not one of"),
    (dict(initial_q="warm"), "initial_q 'warm' is not one of zero, lookahead"),
    (dict(eval_every=0), r"eval_every must be an integer > 0"),
    (dict(eval_every=-3), r"eval_every must be an integer > 0"),
    (dict(eval_every=2.5), r"eval_every must be an integer > 0"),
])
def test_bad_settings(kw, pattern):
    with pytest.raises(LearningError, match=pattern):
        LearnSettings(**kw)


def test_bad_bins():
    with pytest.raises(LearningError, match="bins must be an integer >= 2"):
        MdpSpec(bins=1)
    with pytest.raises(LearningError, match="action_step"):
        MdpSpec(bins=5, action_step=5)


def test_unreachable_target_names_the_step_and_distance(default_robot, small):
    _, tgt, base, _ = small
    far = tgt.p.copy()
    far[17:] += [0.0, 0.6]  # lifts the target out of reach from step 17 on
    bad = targets.Target(tgt.t, far, tgt.v)
    with pytest.raises(UnreachableError, match=r"step 17 \(t = 0\.850 s\).* m from the "
                                               r"shoulder, outside the arm's reach") as info:
        build_mdp(default_robot, bad, base, MdpSpec(bins=15))
    assert "\n" not in str(info.value)


def test_base_must_cover_the_target(default_robot, small):
    _, tgt, _, _ = small
    short = base_under(tgt.p[[0, 20]], [0.0, 1.0], default_robot)
    with pytest.raises(LearningError, match="must cover the target"):
        build_mdp(default_robot, tgt, short, MdpSpec(bins=15))


def test_corrupt_and_mismatched_checkpoints(small, tmp_path):
    _, _, _, mdp = small
    st = LearnSettings(episodes=200)
    res = train(mdp, st, 1)
    good = tmp_path / "good.npz"
    save_checkpoint(good, res.state)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(good.read_bytes()[:300])
    with pytest.raises(CheckpointError, match="corrupt or not a checkpoint"):
        load_checkpoint(junk)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "none.npz")
    other = np.savez(tmp_path / "other.npz", q=np.zeros(3))
    del other
    with pytest.raises(CheckpointError, match="not a uavarm Q-learning checkpoint"):
        load_checkpoint(tmp_path / "other.npz")
    state = load_checkpoint(good)
    with pytest.raises(CheckpointError, match="written with seed 1, this run has 2"):
        check_resumable(state, mdp, st, 2)
    with pytest.raises(CheckpointError, match="written with learning_rate = 1.0"):
        check_resumable(state, mdp, replace(st, learning_rate=0.2), 1)
    other_mdp = build_mdp(*small[:3], MdpSpec(bins=13))
    with pytest.raises(CheckpointError, match="written for another MDP"):
        train(other_mdp, st, 1, resume=state)
