"""OSQP thrust allocation and the base controller."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import minimize

from planners.trajectory import BaseTrajectory, VehicleLimits
from uavarm.control.plan_table import PlanTable
from uavarm.control.thrust import (
    AllocatorWeights,
    BaseController,
    ThrustAllocator,
    _arm_terms,
    _arm_terms_2,
)
from uavarm.errors import SimulationError
from uavarm.model import AerialManipulator
from uavarm.robots import load_robot
from uavarm.urdf_gen import VariantParameters, to_urdf


def test_reachable_wrench_is_reproduced_and_bounds_hold():
    alloc = ThrustAllocator(0.2, 15.0)
    for pitch, f in ((0.0, (9.0, 11.0)), (0.3, (4.0, 14.0)), (-0.2, (12.0, 2.0))):
        w = alloc.wrench(np.array(f), pitch)
        np.testing.assert_allclose(alloc.step(w, pitch), f, atol=1e-3)
    out = alloc.step(np.array([0.0, 60.0, 5.0]), 0.0)  # beyond both bounds
    assert np.all(out >= 0.0) and np.all(out <= 15.0)
    assert len(alloc.solve_times) == 4 and alloc.failures == 0
    t = alloc.timing()
    assert 0 < t["qp_solve_mean_s"] < 1e-3 and t["qp_steps"] == 4


def test_saturated_allocation_is_the_qp_optimum():
    w8 = AllocatorWeights()
    alloc = ThrustAllocator(0.2, 15.0, w8)
    rng = np.random.default_rng(1)
    for _ in range(5):
        w = np.array([rng.uniform(-5, 5), rng.uniform(0, 40), rng.uniform(-4, 4)])
        pitch = rng.uniform(-0.5, 0.5)

        def cost(f, w=w, pitch=pitch):
            e = alloc.wrench(f, pitch) - w
            return w8.force * (e[0] ** 2 + e[1] ** 2) + w8.moment * e[2] ** 2 + \
                w8.effort * f @ f

        ref = minimize(cost, np.full(2, 7.5), bounds=[(0, 15)] * 2, method="L-BFGS-B",
                       options={"ftol": 1e-14, "gtol": 1e-10}).x
        got = alloc.step(w, pitch)
        assert cost(got) <= cost(ref) + 1e-4


def test_hover_needs_the_weight_and_unknown_mode_is_refused():
    robot = load_robot()
    traj = BaseTrajectory.from_waypoints([0, 1], [[0, 1], [0, 1]],
                                         VehicleLimits(2, 30, 0.6, 1), check=False)
    tab = PlanTable.sample(traj, 0.0, 1.0, 200.0)
    q_arm = np.zeros(2)
    for mode in ("reactive", "compensated"):
        c = BaseController(robot, tab, mode)
        f = c.step(0.0, np.array([0, 1, 0, 0, 0, 0.0]), q_arm, np.zeros(2), np.zeros(2))
        assert f.sum() == pytest.approx(robot.total_mass * 9.81, rel=1e-3)
    with pytest.raises(SimulationError, match="mode"):
        BaseController(robot, tab, "psychic")


def test_compiled_solver_path_gives_the_wrappers_results():
    """The allocator calls osqp's compiled solver directly; the public wrapper, on the same
    sequence of warm-started problems, gives the same thrusts, iterations and statuses."""
    fast, slow = ThrustAllocator(0.2, 15.0), ThrustAllocator(0.2, 15.0)
    assert fast._core is not None
    slow._core = None
    rng = np.random.default_rng(7)
    for _ in range(200):
        w = np.array([rng.normal(0, 4), rng.normal(20, 8), rng.normal(0, 2)])
        pitch = rng.uniform(-0.5, 0.5)
        np.testing.assert_array_equal(fast.step(w, pitch), slow.step(w, pitch))
    assert fast.iterations == slow.iterations and fast.failures == slow.failures == 0


def _robot(spec):
    """A shipped variant by name, or the default's parameters with ``spec`` arm joints."""
    if isinstance(spec, int):
        return AerialManipulator.from_xml(to_urdf(VariantParameters().with_links(spec)))
    return load_robot(spec)


def _hover_controller(robot):
    traj = BaseTrajectory.from_waypoints([0, 1], [[0, 1], [0, 1]],
                                         VehicleLimits(2, 30, 0.6, 1), check=False)
    return BaseController(robot, PlanTable.sample(traj, 0.0, 1.0, 200.0), "compensated")


@pytest.mark.parametrize("variant", ["quadrotor_2link", "quadrotor_2link_below",
                                     "quadrotor_3link", 1, 4, 5])
def test_compensated_wrench_gives_the_desired_base_acceleration(variant):
    """Applied with the arm's torque, the compensated controller's wrench makes Pinocchio's ABA
    accelerate the base exactly as desired: (ax, az) from the position loop, the pitch
    acceleration from the attitude loop; for arms of 1 to 5 joints (2: the scalar path, the
    others the general one)."""
    robot = _robot(variant)
    n = robot.n_arm
    c = _hover_controller(robot)
    data = robot.model.createData()
    rng = np.random.default_rng(3)
    for _ in range(10):
        base = np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0]) + rng.uniform(-0.2, 0.2, 6)
        qa, va = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
        tau = rng.uniform(-1, 1, n)
        ax, az = rng.uniform(-2, 2, 2)
        w = c._full_body_wrench(base, qa, va, tau, ax, az, c._rows[0])
        a = pin.aba(robot.model, data, np.concatenate((base[:3], qa)),
                    np.concatenate((base[3:], va)), np.concatenate((w, tau)))
        np.testing.assert_allclose(a[:3], (ax, az, c._pitch_acc), atol=1e-9)


@pytest.mark.parametrize("variant", ["quadrotor_2link", "quadrotor_2link_below",
                                     "quadrotor_2link_heavy"])
def test_general_arm_terms_equal_the_scalar_path_on_two_joints(variant):
    """The general (any number of joints) path of the compensated wrench gives the 2-joint
    scalar path's wrench and pitch column to rounding, on random states and torques."""
    robot = load_robot(variant)
    data = robot.model.createData()
    rng = np.random.default_rng(11)
    for _ in range(50):
        q = np.concatenate((rng.uniform([-1, 0.5, -0.5], [1, 2.0, 0.5]),
                            rng.uniform(robot.arm_lower, robot.arm_upper)))
        v = rng.normal(size=robot.nv)
        a = np.concatenate((rng.normal(size=2), np.zeros(robot.nv - 2)))
        h0 = pin.rnea(robot.model, data, q, v, a)
        M = pin.crba(robot.model, data, q)
        tau = rng.uniform(-3, 3, 2)
        w_s, col_s = _arm_terms_2(M, h0, tau)
        w_g, col_g = _arm_terms(M, h0, tau)
        np.testing.assert_allclose(w_g, w_s, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(col_g, col_s, rtol=1e-12, atol=1e-12)
    # only the upper triangle counts (CRBA's contract): a zeroed lower triangle changes nothing
    np.testing.assert_array_equal(_arm_terms(np.triu(M), h0, tau), _arm_terms(M, h0, tau))


def test_compensated_controller_of_two_joints_takes_the_scalar_path(monkeypatch):
    """The 2-joint arm keeps its scalar arithmetic (bitwise the results it had); any other
    number of joints takes the general path."""
    from uavarm.control import thrust

    calls = []
    for name in ("_arm_terms", "_arm_terms_2"):
        real = getattr(thrust, name)
        monkeypatch.setattr(thrust, name, lambda *a, real=real, name=name:
                            calls.append(name) or real(*a))
    for variant, expected in (("quadrotor_2link", "_arm_terms_2"),
                              ("quadrotor_3link", "_arm_terms")):
        robot = load_robot(variant)
        c = _hover_controller(robot)
        n = robot.n_arm
        c.step(0.0, np.array([0, 1, 0, 0, 0, 0.0]), np.zeros(n), np.zeros(n), np.zeros(n))
        assert calls[-1] == expected
