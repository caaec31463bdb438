"""Dynamics of every shipped variant against identities and closed-form oracles."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest
from conftest import random_state

from uavarm.model import GRAVITY, AerialManipulator


def _acrobot_params(path):
    """Closed-form two-link parameters read from the URDF's own XML (not through Pinocchio)."""
    root = ET.parse(path).getroot()
    links = {el.get("name"): el for el in root.findall("link")}
    joints = {el.get("name"): el for el in root.findall("joint")}

    def inertial(name):
        el = links[name].find("inertial")
        com_z = float(el.find("origin").get("xyz").split()[2])
        return (float(el.find("mass").get("value")), abs(com_z),
                float(el.find("inertia").get("iyy")))

    m1, lc1, i1 = inertial("link1")
    m2, lc2, i2 = inertial("link2")
    elbow_z = float(joints["elbow"].find("origin").get("xyz").split()[2])
    s1 = np.sign(float(joints["shoulder"].find("axis").get("xyz").split()[1]))
    s2 = np.sign(float(joints["elbow"].find("axis").get("xyz").split()[1]))
    return dict(m1=m1, m2=m2, lc1=lc1, lc2=lc2, i1=i1, i2=i2, l1=abs(elbow_z),
                d=np.sign(elbow_z), s1=s1, s2=s2)


def _acrobot_M_and_g(p, pitch, q1, q2):
    """Arm block of M and the arm's gravity torques of a planar two-link arm on a pitched base."""
    m1, m2, lc1, lc2, i1, i2, l1 = (p[k] for k in ("m1", "m2", "lc1", "lc2", "i1", "i2", "l1"))
    c2 = np.cos(q2)
    M11 = i1 + i2 + m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2)
    M12 = p["s1"] * p["s2"] * (i2 + m2 * (lc2**2 + l1 * lc2 * c2))
    M22 = i2 + m2 * lc2**2
    a1 = pitch + p["s1"] * q1
    a2 = a1 + p["s2"] * q2
    g1 = -GRAVITY * p["d"] * p["s1"] * (m1 * lc1 * np.sin(a1) + m2 * (l1 * np.sin(a1)
                                                                    + lc2 * np.sin(a2)))
    g2 = -GRAVITY * p["d"] * p["s2"] * m2 * lc2 * np.sin(a2)
    return np.array([[M11, M12], [M12, M22]]), np.array([g1, g2])


def test_arm_mass_matrix_and_gravity_match_acrobot_closed_form(robot2):
    p = _acrobot_params(robot2.source)
    rng = np.random.default_rng(10)
    for _ in range(50):
        q, _, _ = random_state(robot2, rng)
        M_cf, g_cf = _acrobot_M_and_g(p, q[2], q[3], q[4])
        np.testing.assert_allclose(robot2.mass_matrix(q)[3:, 3:], M_cf, rtol=0, atol=1e-9)
        np.testing.assert_allclose(robot2.gravity_forces(q)[3:], g_cf, rtol=0, atol=1e-9)


def test_aba_after_rnea_and_mass_matrix_identities(robot):
    rng = np.random.default_rng(11)
    for _ in range(30):
        q, v, a = random_state(robot, rng)
        tau = robot.inverse_dynamics(q, v, a)
        np.testing.assert_allclose(robot.forward_dynamics(q, v, tau), a, atol=1e-9)
        M = robot.mass_matrix(q)
        np.testing.assert_allclose(M, M.T, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(M) > 0)
        np.testing.assert_allclose(M @ a + robot.bias_forces(q, v), tau, atol=1e-9)
        np.testing.assert_allclose(robot.bias_forces(q, 0 * v), robot.gravity_forces(q),
                                   atol=1e-12)
        # the base column of g is the total weight, straight down
        np.testing.assert_allclose(robot.gravity_forces(q)[:2], [0, robot.total_mass * GRAVITY],
                                   atol=1e-9)


def test_arm_dynamics_with_prescribed_base(robot):
    """arm_forward_dynamics inverts arm_inverse_dynamics for any base motion."""
    rng = np.random.default_rng(12)
    for _ in range(30):
        q, v, a = random_state(robot, rng)
        tau_arm = rng.normal(size=robot.n_arm)
        qdd_arm = robot.arm_forward_dynamics(q, v, a[:3], tau_arm)
        full = np.concatenate((a[:3], qdd_arm))
        np.testing.assert_allclose(robot.arm_inverse_dynamics(q, v, full), tau_arm, atol=1e-9)
        # with the base held still the same torques give the fixed-base arm's ABA
        q_fixed_v = v.copy()
        q_fixed_v[:3] = 0.0
        qdd_fixed = robot.arm_forward_dynamics(q, q_fixed_v, np.zeros(3), tau_arm)
        M = robot.mass_matrix(q)[3:, 3:]
        h = robot.bias_forces(q, q_fixed_v)[3:]
        np.testing.assert_allclose(M @ qdd_fixed + h, tau_arm, atol=1e-9)


def test_static_body_wrench_is_the_arm_weight_and_its_moment(robot):
    rng = np.random.default_rng(13)
    zero = np.zeros(robot.nv)
    for _ in range(20):
        q, _, _ = random_state(robot, rng)
        w = robot.body_wrench(q, zero, zero)
        # arm centre of mass in the world from Pinocchio's per-link inertias
        m, d = robot.model, robot.data
        pin.forwardKinematics(m, d, q)
        mc = sum(m.inertias[j].mass * d.oMi[j].act(m.inertias[j].lever)
                 for j in robot.arm_joint_ids)
        c_arm = mc / robot.arm_mass
        body = d.oMi[robot.base_joint_id].translation
        np.testing.assert_allclose(w[:2], [0.0, -robot.arm_mass * GRAVITY], atol=1e-9)
        # M_y = z F_x - x F_z about the body centre
        lever = c_arm - body
        np.testing.assert_allclose(w[2], lever[0] * robot.arm_mass * GRAVITY, atol=1e-9)


def _arm_momentum(robot: AerialManipulator, q, v):
    """Linear and angular momentum of the arm links about the world origin (world axes)."""
    m, d = robot.model, robot.data
    pin.forwardKinematics(m, d, q, v)
    h = pin.Force.Zero()
    for j in robot.arm_joint_ids:
        h += d.oMi[j].act(m.inertias[j] * d.v[j])
    return h.linear.copy(), h.angular.copy()


def test_dynamic_body_wrench_matches_momentum_rate(robot):
    """Newton-Euler on the arm: wrench of body on arm = d(momentum)/dt - gravity."""
    rng = np.random.default_rng(14)
    q0, v0, a0 = random_state(robot, rng)
    jerk = rng.normal(size=robot.nv)

    def state(t):
        q = q0 + v0 * t + 0.5 * a0 * t**2 + jerk * t**3 / 6
        v = v0 + a0 * t + 0.5 * jerk * t**2
        a = a0 + jerk * t
        return q, v, a

    h = 1e-5
    for t in (0.0, 0.1, 0.3):
        q, v, a = state(t)
        w = robot.body_wrench(q, v, a)
        (p1, l1), (p0, l0) = _arm_momentum(robot, *state(t + h)[:2]), _arm_momentum(
            robot, *state(t - h)[:2])
        dp, dl = (p1 - p0) / (2 * h), (l1 - l0) / (2 * h)
        m, d = robot.model, robot.data
        pin.forwardKinematics(m, d, q)
        mc = sum(m.inertias[j].mass * d.oMi[j].act(m.inertias[j].lever)
                 for j in robot.arm_joint_ids)
        g = np.array([0.0, 0.0, -GRAVITY])
        f_on_arm = dp - robot.arm_mass * g
        n_on_arm_origin = dl - np.cross(mc, g)
        body = d.oMi[robot.base_joint_id].translation
        n_on_arm_body = n_on_arm_origin - np.cross(body, f_on_arm)
        expected = -np.array([f_on_arm[0], f_on_arm[2], n_on_arm_body[1]])
        np.testing.assert_allclose(w, expected, atol=1e-5)


def test_body_newton_euler_balance(robot):
    """Base joint forces + the arm's wrench accelerate the body as a lone rigid body."""
    rng = np.random.default_rng(15)
    for _ in range(20):
        q, v, a = random_state(robot, rng)
        tau_base = robot.inverse_dynamics(q, v, a)[:3]
        w = robot.body_wrench(q, v, a)
        iyy = robot.model.inertias[robot.base_joint_id].inertia[1, 1]
        mb = robot.body_mass
        np.testing.assert_allclose(tau_base + w, [mb * a[0], mb * (a[1] + GRAVITY), iyy * a[2]],
                                   atol=1e-9)


def test_mass_properties(robot2):
    p = _acrobot_params(robot2.source)
    assert robot2.arm_mass == pytest.approx(p["m1"] + p["m2"], abs=1e-12)
    assert robot2.total_mass == pytest.approx(robot2.body_mass + p["m1"] + p["m2"], abs=1e-12)
    q = robot2.configuration((0.5, 2.0, 0.0), (0.0, 0.0))
    c = robot2.center_of_mass(q)
    # arm straight along its mount direction: COM on the body's vertical line
    assert c[0] == pytest.approx(0.5, abs=1e-12)
    zs = robot2.mount[1] + p["d"] * np.array([p["lc1"], p["l1"] + p["lc2"]])
    expected_z = 2.0 + (p["m1"] * zs[0] + p["m2"] * zs[1]) / robot2.total_mass
    assert c[1] == pytest.approx(expected_z, abs=1e-12)


def test_hover_pitch_moment_is_the_pitch_gravity_torque(robot):
    rng = np.random.default_rng(16)
    qs = rng.uniform(robot.arm_lower, robot.arm_upper, size=(40, robot.n_arm))
    got = robot.hover_pitch_moment(qs)
    for q_arm, m in zip(qs, got, strict=True):
        q = robot.configuration((0.7, 1.9, 0.0), q_arm)
        assert m == pytest.approx(robot.gravity_forces(q)[2], abs=1e-12)
    weight = robot.total_mass * GRAVITY
    assert robot.hover_moment_budget() == pytest.approx(
        robot.thrust.rotor_arm * min(weight, 2 * robot.thrust.max_thrust_per_side - weight))
