"""The filterpy pose filter: its error shrinks with the sensor noise; EKF and UKF agree; on the
2- and the 3-joint variant."""

from __future__ import annotations

import numpy as np
import pytest

from planners.trajectory import BaseTrajectory, VehicleLimits
from uavarm.control.arm import ComputedTorqueArm
from uavarm.disturbance import Disturbance
from uavarm.errors import SimulationError
from uavarm.estimation import EstimatorSettings
from uavarm.robots import load_robot
from uavarm.sim import SimSettings, simulate
from uavarm.targets import Target


def _case(variant, q_arm):
    """A variant on a 2 s climb, its EE target fixed in the body at the arm angles ``q_arm``."""
    robot = load_robot(variant)
    base = BaseTrajectory.from_waypoints([0.0, 2.0], [[0.0, 1.5], [0.4, 1.6]],
                                         VehicleLimits(3, 30, 0.6, 2), check=False)
    t = np.arange(41) * 0.05
    b = base.at(t)
    p = np.array([robot.body_to_world((b.x[k], b.z[k], b.pitch[k]),
                                      robot.ee_in_body(np.asarray(q_arm)))
                  for k in range(t.size)])
    return robot, base, Target(t, p, np.gradient(p, t, axis=0))


@pytest.fixture(scope="module")
def setup():
    return _case("quadrotor_2link", [0.3, -0.9])


@pytest.fixture(scope="module")
def setup3():
    """The 3-joint variant, its EE where the 2-joint case's is (the same reach)."""
    return _case("quadrotor_3link", [0.35, -0.6, -0.5])


def _run(setup, sigma, kind="ekf", seed=0, use_estimate=False):
    """The same true flight (controllers on the truth) seen through sensors of noise sigma."""
    robot, base, target = setup
    d = Disturbance(position_noise=sigma, attitude_noise=sigma / 4, use_estimate=use_estimate,
                    estimator=kind)
    return simulate(robot, base, target, ComputedTorqueArm(robot, target, base), SimSettings(),
                    d, seed=seed)


@pytest.mark.parametrize("case", ["setup", "setup3"])
@pytest.mark.parametrize("kind", ["ekf", "ukf"])
def test_estimation_error_shrinks_with_lower_noise(request, case, kind):
    setup = request.getfixturevalue(case)
    errs = [np.mean([_run(setup, s, kind, seed).estimation_rmse_m for seed in (0, 1)])
            for s in (0.05, 0.005)]
    assert errs[1] < 0.5 * errs[0], errs
    assert errs[1] < 0.01


def test_ekf_and_ukf_agree(setup):
    a, b = _run(setup, 0.02, "ekf"), _run(setup, 0.02, "ukf")
    assert a.completed and b.completed
    assert np.abs(a.base_estimate[:, :2] - b.base_estimate[:, :2]).max() < 0.01


@pytest.mark.parametrize("case", ["setup", "setup3"])
def test_controllers_on_the_estimate_close_the_loop(request, case):
    setup = request.getfixturevalue(case)
    truth, est = _run(setup, 0.005), _run(setup, 0.005, use_estimate=True)
    assert est.completed
    assert est.max_base_deviation_m < 0.05  # the noise now drives the base a little
    assert not np.array_equal(truth.q, est.q)


def test_bad_estimator_settings():
    with pytest.raises(SimulationError, match="kind"):
        EstimatorSettings(kind="particle")
    with pytest.raises(SimulationError, match=">= 0"):
        EstimatorSettings(accel_noise=-1.0)


@pytest.mark.parametrize("case", ["setup", "setup3"])
def test_full_body_process_model_predicts_the_arms_reaction(request, case):
    """One base period ahead from the true state, the full-body model (Pinocchio's ABA with the
    arm's measured state) predicts the pitch rate far better than the rigid quadrotor."""
    from uavarm.estimation import FullBodyAccel, process_model

    setup = request.getfixturevalue(case)
    robot, _, _ = setup
    sim = _run(setup, 0.0)
    dt = 1.0 / SimSettings().base_rate
    full = FullBodyAccel(robot)
    inertia = float(robot.mass_matrix(sim.q[0])[2, 2])
    err_full, err_rigid = [], []
    for j in range(0, sim.t.size - 1, 5):
        x = np.concatenate((sim.q[j, :3], sim.v[j, :3]))
        assert sim.q[j, 3:].shape == (robot.n_arm,)
        full.set_arm(sim.q[j, 3:], sim.v[j, 3:], sim.tau_arm[j])
        for model, errs in ((full, err_full), (None, err_rigid)):
            nxt = process_model(x, dt, sim.thrusts[j], robot.total_mass, inertia,
                                robot.thrust.rotor_arm, model)
            errs.append(nxt[5] - sim.v[j + 1, 2])
    rms_full, rms_rigid = np.sqrt(np.mean(np.square(err_full))), np.sqrt(np.mean(np.square(
        err_rigid)))
    assert rms_full < 0.1 * rms_rigid, (rms_full, rms_rigid)


def test_the_gyroscope_sharpens_the_pitch_rate_estimate(setup):
    robot, base, target = setup
    errs = []
    for gyro in (10.0, 0.01):  # a useless gyroscope, then a good one
        d = Disturbance(position_noise=0.01, attitude_noise=0.005, gyro_noise=gyro)
        sim = simulate(robot, base, target, ComputedTorqueArm(robot, target, base),
                       SimSettings(), d, seed=0)
        errs.append(np.sqrt(np.mean(np.square(sim.base_estimate[:, 5] - sim.v[:, 2]))))
    assert errs[1] < 0.3 * errs[0], errs


def test_bad_gyro_noise():
    with pytest.raises(SimulationError, match="gyro_noise"):
        Disturbance(gyro_noise=-0.1)
    with pytest.raises(SimulationError, match="gyro_noise"):
        EstimatorSettings(gyro_noise=float("nan"))
