"""Closed-loop simulation: identities (prescribed base = arm-only dynamics, momentum with no
thrust and no gravity), the compensator against the reactive base, events, determinism, bad
input."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from scipy.integrate import solve_ivp

from planners.trajectory import BaseTrajectory, VehicleLimits
from uavarm.control.arm import ComputedTorqueArm, ramp_gains
from uavarm.disturbance import Disturbance, scale_arm_mass
from uavarm.errors import SimulationError, UnreachableError
from uavarm.model import AerialManipulator
from uavarm.robots import load_robot
from uavarm.sim import Plant, SimSettings, check_base_trajectory, simulate
from uavarm.targets import Target
from uavarm.urdf_gen import VariantParameters, to_urdf

LIMITS = VehicleLimits(3.0, 30.0, 0.6, 2.0)


class Replay:
    """Open-loop torques: tau(k) held over arm step k."""

    name = "replay"

    def __init__(self, taus, q0):
        self.taus = np.asarray(taus, dtype=float)
        self.initial_arm = np.asarray(q0, dtype=float)
        self.k = 0

    def reset(self):
        self.k = 0

    def step(self, t, q_arm, v_arm, base):
        tau = self.taus[min(self.k, len(self.taus) - 1)]
        self.k += 1
        return tau


def _cruise(duration=1.0, dx=0.3):
    return BaseTrajectory.from_waypoints([0.0, duration], [[0.0, 1.5], [dx, 1.6]], LIMITS,
                                         check=False, dt=0.01)


def _target_following(robot, base, q_arm, duration, dt=0.05):
    t = np.arange(int(round(duration / dt)) + 1) * dt
    b = base.at(t)
    p = np.array([robot.body_to_world((b.x[k], b.z[k], b.pitch[k]),
                                      robot.ee_in_body(np.asarray(q_arm))) for k in range(t.size)])
    return Target(t, p, np.gradient(p, t, axis=0))


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def test_prescribed_mode_is_the_arm_only_dynamics(robot):
    base = _cruise()
    q0 = np.array([0.3, 0.6])
    target = _target_following(robot, base, q0, 1.0)
    hold = robot.inverse_dynamics(robot.configuration((0, 1.5, 0), q0), np.zeros(5),
                                  np.zeros(5))[3:]
    taus = hold + np.column_stack((0.3 * np.sin(np.arange(20)), 0.1 * np.cos(np.arange(20))))
    r = simulate(robot, base, target, Replay(taus, q0),
                 SimSettings(base_mode="prescribed", integrator="rk4", reach_tolerance=np.inf,
                             joint_tolerance=np.inf), base_control=None)
    assert r.completed

    def f(t, y):  # the same model, integrated by scipy at tight tolerance
        k = min(int(np.floor(t / 0.05 + 1e-9)), 19)
        b = base.at(t)
        q = robot.configuration((b.x, b.z, b.pitch), y[:2])
        v = np.concatenate(([b.xd, b.zd, b.pitchd], y[2:]))
        a = robot.arm_forward_dynamics(q, v, np.array([b.xdd, b.zdd, b.pitchdd]), taus[k])
        return np.concatenate((y[2:], a))

    y = np.concatenate((q0, np.zeros(2)))
    for k in range(20):
        y = solve_ivp(f, (0.05 * k, 0.05 * (k + 1)), y, method="DOP853", rtol=1e-11,
                      atol=1e-12).y[:, -1]
    np.testing.assert_allclose(r.q[-1, 3:], y[:2], atol=2e-6)
    np.testing.assert_allclose(r.v[-1, 3:], y[2:], atol=2e-5)
    np.testing.assert_allclose(r.base[-1, :3], [base.x[-1], base.z[-1], base.pitch[-1]],
                               atol=1e-9)


def test_free_mode_conserves_momentum_without_thrust_and_gravity():
    robot = load_robot()
    robot.model.gravity.linear = np.zeros(3)  # this test's own copy of the model
    base = BaseTrajectory.from_waypoints([0.0, 1.0], [[0.0, 1.5], [0.2, 1.5]], LIMITS,
                                         check=False, v_start=(0.2, 0.0), v_end=(0.2, 0.0))
    q0 = np.array([0.2, 0.5])
    target = _target_following(robot, base, q0, 1.0)
    taus = np.column_stack((0.3 * np.sin(np.arange(20)), -0.1 * np.cos(np.arange(20))))
    r = simulate(robot, base, target, Replay(taus, q0),
                 SimSettings(integrator="rk4", joint_tolerance=np.inf,
                             reach_tolerance=np.inf), base_control=None, duration=0.5)
    assert r.completed
    data = robot.model.createData()
    h = np.array([pin.computeCentroidalMomentum(robot.model, data, q, v).vector
                  for q, v in zip(r.q, r.v, strict=True)])
    moved = np.ptp(r.q[:, 3:], axis=0)
    assert moved.max() > 0.05  # the arm really moved, and its reaction moved the body
    assert np.ptp(r.base[:, 2]) > 1e-3
    for i in (0, 2, 4):  # linear x, z and angular y
        assert np.ptp(h[:, i]) < 1e-6, (i, np.ptp(h[:, i]))


def test_compensated_base_holds_the_plan_better_than_reactive(robot):
    base = _cruise(3.0, 0.6)
    q_arm = np.array([0.35, -0.9])
    target = _target_following(robot, base, q_arm, 3.0)
    dev = {}
    for mode in ("reactive", "compensated"):
        arm = ComputedTorqueArm(robot, target, base)
        r = simulate(robot, base, target, arm, SimSettings(), Disturbance(), base_control=mode)
        dev[mode] = (r.completed, r.max_base_deviation_m, r.events)
    assert dev["compensated"][0], dev
    assert dev["compensated"][1] * 3.0 < dev["reactive"][1], dev


def test_same_seed_same_run_and_noise_changes_with_the_seed(robot):
    base = _cruise()
    target = _target_following(robot, base, (0.2, -0.7), 1.0)
    d = Disturbance(position_noise=0.02, attitude_noise=0.01, use_estimate=True,
                    gust_amplitude=1.0, gust_rate=2.0, gust_duration=0.3)
    runs = [simulate(robot, base, target, ComputedTorqueArm(robot, target, base),
                     SimSettings(), d, seed=s) for s in (3, 3, 4)]
    np.testing.assert_array_equal(runs[0].q, runs[1].q)
    np.testing.assert_array_equal(runs[0].wind, runs[1].wind)
    assert not np.array_equal(runs[0].base_estimate, runs[2].base_estimate)
    assert np.abs(runs[0].wind).max() > 0.4


def test_an_event_stops_the_run_and_leaves_no_garbage(robot):
    base = _cruise()
    target = _target_following(robot, base, (0.2, -0.7), 1.0)
    taus = np.tile([6.0, 3.0], (20, 1))  # full torque: the shoulder runs into its limit
    r = simulate(robot, base, target, Replay(taus, [0.2, -0.7]),
                 SimSettings(base_mode="prescribed"), base_control="compensated")
    assert not r.completed and r.events[0].kind == "joint_limit"
    assert r.simulated_seconds < 1.0
    for arr in (r.q, r.v, r.base, r.base_estimate, r.thrusts, r.tau_arm, r.ee, r.arm_ee):
        assert np.all(np.isfinite(arr))
    assert r.figures()["events"][0]["kind"] == "joint_limit"


def test_two_plants_stepped_in_turn_match_their_runs_alone(robot):
    """Each plant has its own pin.Data and state: stepping two of them in turn, with different
    seeds and base modes, gives each the run it has alone."""
    base = _cruise()
    target = _target_following(robot, base, (0.2, -0.7), 1.0)
    d = Disturbance(position_noise=0.02, attitude_noise=0.01, use_estimate=True,
                    gust_amplitude=1.0, gust_rate=2.0, gust_duration=0.3)
    setups = [(SimSettings(), 3), (SimSettings(base_mode="prescribed"), 4)]
    alone = [simulate(robot, base, target, ComputedTorqueArm(robot, target, base), st, d, seed=s)
             for st, s in setups]
    plants = [Plant(robot, base, target, st, d) for st, _ in setups]
    arms = [ComputedTorqueArm(robot, target, base) for _ in setups]
    for p, a, (_, s) in zip(plants, arms, setups, strict=True):
        a.reset()
        p.reset(s, a.initial_arm)
    while not all(p.done for p in plants):
        for p, a in zip(plants, arms, strict=True):
            if not p.done:
                p.step(a.step(*p.arm_input()))
    for p, r in zip(plants, alone, strict=True):
        got = p.result("baseline")
        for key in ("q", "v", "base_estimate", "thrusts", "tau_arm", "arm_ee"):
            np.testing.assert_array_equal(getattr(got, key), getattr(r, key), err_msg=key)
    # a reset with the same seed replays the run; a finished run refuses another step
    p = plants[0]
    with pytest.raises(SimulationError, match="reset"):
        p.step(np.zeros(robot.n_arm))
    a = arms[0]
    a.reset()
    p.reset(3, a.initial_arm)
    assert p.k == 0 and p.t == pytest.approx(target.t[0])
    while not p.done:
        p.step(a.step(*p.arm_input()))
    np.testing.assert_array_equal(p.result().q, alone[0].q)
    assert p.k == p.arm_steps == target.n - 1


def test_bad_settings_and_inputs(robot):
    with pytest.raises(SimulationError, match="does not divide"):
        SimSettings(physics_rate=1000.0, base_rate=300.0)
    with pytest.raises(SimulationError, match="base_mode"):
        SimSettings(base_mode="floating")
    with pytest.raises(SimulationError, match="position_noise"):
        Disturbance(position_noise=-0.1)
    with pytest.raises(SimulationError, match="estimator"):
        Disturbance(estimator="particle")
    base = _cruise()
    target = _target_following(robot, base, (0.2, -0.7), 1.0)
    with pytest.raises(SimulationError, match="attitude_rate"):
        simulate(robot, base, target, ComputedTorqueArm(robot, target, base), SimSettings(),
                 Disturbance(attitude_rate=300.0))
    short = _cruise(0.5)
    with pytest.raises(SimulationError, match="cover"):
        check_base_trajectory(robot, target, short)
    far = BaseTrajectory.from_waypoints([0.0, 1.0], [[0.0, 1.5], [2.0, 1.5]], LIMITS,
                                        check=False)
    with pytest.raises(UnreachableError, match="t = .* s"):
        check_base_trajectory(robot, target, far)


def test_heavy_arm_scaling_doubles_the_arm_mass(robot):
    heavy = scale_arm_mass(robot, 2.0)
    assert heavy.arm_mass == pytest.approx(2.0 * robot.arm_mass)
    assert heavy.body_mass == pytest.approx(robot.body_mass)
    ref = load_robot("quadrotor_2link_heavy")
    q = robot.configuration((0.0, 1.0, 0.1), (0.3, -0.5))
    np.testing.assert_allclose(heavy.mass_matrix(q), ref.mass_matrix(q), atol=1e-12)


def test_compensated_base_beats_reactive_with_the_heavy_arm(robot):
    heavy = scale_arm_mass(robot, 2.0)
    base = _cruise(3.0, 0.6)
    target = _target_following(heavy, base, np.array([0.35, -0.9]), 3.0)
    runs = {m: simulate(heavy, base, target, ComputedTorqueArm(heavy, target, base),
                        SimSettings(), base_control=m) for m in ("reactive", "compensated")}
    assert runs["compensated"].completed  # the reactive one may leave the arm's reach
    assert (runs["compensated"].max_base_deviation_m * 3.0
            < runs["reactive"].max_base_deviation_m)


# ------------------------------------------------------------------ arms of 1 to 5 joints
LIGHT = dict(link_lengths=(0.3, 0.2), link_masses=(0.2, 0.1))  # [m], [kg]: the last repeated


def _arm(n, **kw):
    """The shipped 3-joint variant, else a light arm of ``n`` joints (:data:`LIGHT`, the
    default variant's other parameters, and ``kw``): its shoulder holds it within its effort
    limit."""
    if n == 3 and not kw:
        return load_robot("quadrotor_3link")
    return AerialManipulator.from_xml(to_urdf(VariantParameters(**LIGHT, **kw).with_links(n)))


def _wiggle(robot, q_arm, k=20, accel=1.0):
    """Open-loop torque wiggles (k, n_arm) [N m], each joint on its own phase and scaled by the
    inertia it shows at ``q_arm`` (the inverse of its entry of the inverse arm mass matrix),
    about ``accel`` [rad/s^2] of each."""
    M = robot.mass_matrix(robot.configuration((0.0, 1.5, 0.0), q_arm))[3:, 3:]
    n = robot.n_arm
    return accel / np.diag(np.linalg.inv(M)) * np.sin(np.arange(k)[:, None]
                                                      + 1.3 * np.arange(n)[None, :])


class SoftHold:
    """Computed torque (RNEA, the base's planned acceleration) of a soft PD toward ``q0`` plus
    a wiggle: a torque law of the state at the step alone, which an ODE integration can
    repeat, and one that keeps every joint of any arm moving gently."""

    name = "soft-hold"

    def __init__(self, robot, base, q0, wiggle=10.0):
        self.robot, self.base, self.q0 = robot, base, np.asarray(q0, dtype=float)
        self.initial_arm = self.q0
        self.wiggle = wiggle  # [rad/s^2]

    def reset(self):
        pass

    def torque(self, k, q, v):
        """Torque (n_arm,) [N m] of arm step ``k`` at the full state (q, v)."""
        b = self.base.at(0.05 * k)
        k1, k2 = ramp_gains(0.05, 0.3)  # stiff enough for the upright outer links
        a_arm = (-k1 * (q[3:] - self.q0) - k2 * v[3:]
                 + self.wiggle * np.sin(k + 1.3 * np.arange(self.robot.n_arm)))
        return self.robot.inverse_dynamics(q, v, np.concatenate(([b.xdd, b.zdd, b.pitchdd],
                                                                 a_arm)))[3:]

    def step(self, t, q_arm, v_arm, base):
        return self.torque(int(round(t / 0.05)), np.concatenate((base[:3], q_arm)),
                           np.concatenate((base[3:], v_arm)))


@pytest.mark.parametrize("n", [1, 3, 5])
def test_prescribed_mode_is_the_arm_only_dynamics_for_any_arm(n):
    """As for two joints: the simulated arm on a prescribed base equals scipy's tight
    integration of the arm-only dynamics under the same torque law."""
    robot = _arm(n)
    base = _cruise()
    q0 = 0.4 * np.cos(np.arange(n))
    target = _target_following(robot, base, q0, 1.0)
    ctl = SoftHold(robot, base, q0)
    r = simulate(robot, base, target, ctl,
                 SimSettings(base_mode="prescribed", integrator="rk4", reach_tolerance=np.inf,
                             joint_tolerance=np.inf), base_control=None)
    assert r.completed and r.q.shape[1] == 3 + n and r.tau_arm.shape[1] == n

    def full(t, y):
        b = base.at(t)
        return (robot.configuration((b.x, b.z, b.pitch), y[:n]),
                np.concatenate(([b.xd, b.zd, b.pitchd], y[n:])), b)

    def f(t, y, tau):
        q, v, b = full(t, y)
        a = robot.arm_forward_dynamics(q, v, np.array([b.xdd, b.zdd, b.pitchdd]), tau)
        return np.concatenate((y[n:], a))

    y = np.concatenate((q0, np.zeros(n)))
    for k in range(20):
        tau = ctl.torque(k, *full(0.05 * k, y)[:2])
        y = solve_ivp(f, (0.05 * k, 0.05 * (k + 1)), y, method="DOP853", rtol=1e-11,
                      atol=1e-12, args=(tau,)).y[:, -1]
    assert np.ptp(r.q[:, 3:], axis=0).min() > 0.03  # every joint moved
    np.testing.assert_allclose(r.q[-1, 3:], y[:n], atol=2e-6)
    np.testing.assert_allclose(r.v[-1, 3:], y[n:], atol=2e-5)


@pytest.mark.parametrize("n", [1, 3, 5])
def test_free_mode_conserves_momentum_for_any_arm(n):
    robot = _arm(n, pitch_limit=1.5)  # the light body pitches far: no pitch event
    robot.model.gravity.linear = np.zeros(3)  # this test's own copy of the model
    base = BaseTrajectory.from_waypoints([0.0, 1.0], [[0.0, 1.5], [0.2, 1.5]], LIMITS,
                                         check=False, v_start=(0.2, 0.0), v_end=(0.2, 0.0))
    q0 = 0.4 * np.cos(np.arange(n))
    target = _target_following(robot, base, q0, 1.0)
    r = simulate(robot, base, target, Replay(_wiggle(robot, q0), q0),
                 SimSettings(integrator="rk4", joint_tolerance=np.inf,
                             reach_tolerance=np.inf), base_control=None, duration=0.5)
    assert r.completed, r.events
    data = robot.model.createData()
    h = np.array([pin.computeCentroidalMomentum(robot.model, data, q, v).vector
                  for q, v in zip(r.q, r.v, strict=True)])
    assert np.ptp(r.q[:, 3:], axis=0).min() > 0.01 and np.ptp(r.base[:, 2]) > 1e-3
    for i in (0, 2, 4):  # linear x, z and angular y
        assert np.ptp(h[:, i]) < 1e-6, (i, np.ptp(h[:, i]))


# measured on 3 s of the cruise (mm): prescribed 1.65, free 1.67, free with the reactive base 1.66
@pytest.mark.parametrize("mode, base_control", [("prescribed", "compensated"),
                                                ("free", "compensated"),
                                                ("free", "reactive")])
def test_three_joint_baseline_tracks_on_a_cruise(mode, base_control):
    robot = _arm(3)
    base = _cruise(3.0, 0.6)
    target = _target_following(robot, base, robot.ik((0.35, 0.6)), 3.0)
    target = Target(target.t, target.p + 0.05 * np.sin(target.t)[:, None],
                    target.v + 0.05 * np.cos(target.t)[:, None])  # the EE moves in the body
    arm = ComputedTorqueArm(robot, target, base)
    assert arm.branch == "nearest" and arm.reference.shape == (target.n, 3)
    r = simulate(robot, base, target, arm, SimSettings(base_mode=mode), base_control=base_control)
    assert r.completed, r.events
    assert r.metrics.rmse_m <= 3e-3
    assert np.all(np.abs(r.tau_arm) <= robot.arm_effort_limit + 1e-12)
    assert r.max_base_deviation_m < 0.05


# measured on 3 s (mm), free base: 1 joint 0.48, 5 joints 13.4 (the light arm, the IK nearest
# its planned path at every step); the bounds leave about 2x
@pytest.mark.parametrize("n, q0, bound", [(1, [0.3], 1e-3),
                                          (5, [0.5, -1.2, 1.2, -1.2, 1.0], 0.03)])
def test_baseline_tracks_a_cruise_with_one_or_five_joints(n, q0, bound):
    robot = _arm(n)
    base = _cruise(3.0, 0.6)
    target = _target_following(robot, base, np.array(q0), 3.0)
    if n > 1:  # the EE moves in the body (a 1-joint arm reaches only its circle)
        target = Target(target.t, target.p + 0.05 * np.sin(target.t)[:, None],
                        target.v + 0.05 * np.cos(target.t)[:, None])
    arm = ComputedTorqueArm(robot, target, base)
    r = simulate(robot, base, target, arm, SimSettings())
    assert r.completed, r.events
    assert r.metrics.rmse_m <= bound and r.max_base_deviation_m < 0.01
    assert r.tau_arm.shape[1] == n and np.all(np.abs(r.tau_arm) <= robot.arm_effort_limit + 1e-12)
