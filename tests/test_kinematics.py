"""Kinematics and IK of every shipped variant: FK/IK round trips, analytic vs numeric IK."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import random_state

from uavarm.errors import UnreachableError
from uavarm.model import AerialManipulator
from uavarm.robots import find_urdf
from uavarm.urdf_gen import DEFAULT, VariantParameters, to_urdf


def test_batch_fk_and_frames_match_pinocchio(robot):
    rng = np.random.default_rng(1)
    qs = rng.uniform(robot.arm_lower, robot.arm_upper, size=(50, robot.n_arm))
    batch = robot.ee_in_body_batch(qs)
    for q_arm, p in zip(qs, batch, strict=True):
        np.testing.assert_allclose(robot.ee_in_body(q_arm), p, atol=1e-12)
        base = rng.uniform([-2, 0, -0.6], [2, 3, 0.6])
        q = robot.configuration(base, q_arm)
        np.testing.assert_allclose(robot.ee_position(q), robot.body_to_world(base, p), atol=1e-12)
        np.testing.assert_allclose(robot.world_to_body(base, robot.ee_position(q)), p, atol=1e-12)


def test_ee_jacobian_matches_finite_differences(robot):
    rng = np.random.default_rng(2)
    for _ in range(10):
        q, v, _ = random_state(robot, rng)
        h = 1e-7
        fd = (robot.ee_position(q + h * v) - robot.ee_position(q - h * v)) / (2 * h)
        np.testing.assert_allclose(robot.ee_jacobian(q) @ v, fd, atol=1e-7)


def test_ik_round_trip_both_branches(robot2):
    """FK(IK(p)) = p for random reachable points, world frame, every solution in the limits."""
    rng = np.random.default_rng(3)
    n_two = 0
    for _ in range(200):
        q, _, _ = random_state(robot2, rng)
        base, q_arm = q[:3], q[3:]
        target = robot2.ee_position(q)
        sols = robot2.ik_solutions(target, base=base)
        assert any(np.allclose(s, q_arm, atol=1e-9) for s in sols)
        n_two += len(sols) == 2
        for s in sols:
            assert robot2.within_limits(s)
            np.testing.assert_allclose(robot2.ee_position(robot2.configuration(base, s)), target,
                                       atol=1e-9)
        nearest = robot2.ik(target, base=base, q_ref=q_arm)
        np.testing.assert_allclose(nearest, q_arm, atol=1e-9)
    assert n_two > 20  # both elbow branches really occur


def test_ik_branches_have_elbow_signs(default_robot):
    r = default_robot
    target = r.ee_in_body(np.array([0.3, 0.8]))
    pos = r.ik(target, branch="positive")
    neg = r.ik(target, branch="negative")
    assert pos[1] > 0 > neg[1]
    for s in (pos, neg):
        np.testing.assert_allclose(r.ee_in_body(s), target, atol=1e-12)


def test_analytic_and_numeric_ik_agree(robot2):
    rng = np.random.default_rng(4)
    for _ in range(30):
        q_arm = rng.uniform(robot2.arm_lower, robot2.arm_upper)
        target = robot2.ee_in_body(q_arm)
        num = robot2.ik_numeric(target, q0=q_arm + rng.normal(scale=0.2, size=2), rng=rng)
        assert robot2.within_limits(num)
        np.testing.assert_allclose(robot2.ee_in_body(num), target, atol=1e-9)
        assert any(np.allclose(num, s, atol=1e-6) for s in robot2.ik_solutions(target))


def test_unreachable_targets_raise(default_robot):
    r = default_robot
    far = r.mount + np.array([0.0, 0.95])  # beyond l1 + l2 = 0.9 m
    with pytest.raises(UnreachableError, match="outside the arm"):
        r.ik(far)
    behind = r.mount + np.array([0.0, -0.6])  # needs the shoulder at ±pi
    with pytest.raises(UnreachableError, match="joint limits"):
        r.ik(behind)
    with pytest.raises(UnreachableError, match="joint limits"):
        r.ik_numeric(behind)
    assert r.ik_solutions(behind) == []


def test_reach_annulus_is_exact_for_two_links(robot2):
    l1, l2 = robot2.link_lengths
    r_min, r_max = robot2.reach_annulus()
    assert r_max == pytest.approx(l1 + l2, abs=1e-12)
    elbow = max(abs(robot2.arm_lower[1]), abs(robot2.arm_upper[1]))
    assert r_min == pytest.approx(math.sqrt(l1**2 + l2**2 + 2 * l1 * l2 * math.cos(elbow)),
                                  abs=1e-12)
    rng = np.random.default_rng(5)
    qs = rng.uniform(robot2.arm_lower, robot2.arm_upper, size=(5000, 2))
    d = np.linalg.norm(robot2.ee_in_body_batch(qs) - robot2.mount, axis=1)
    assert d.min() >= r_min - 1e-12 and d.max() <= r_max + 1e-12


def test_three_link_arm_numeric_ik_and_no_analytic():
    p = VariantParameters(name="three", link_lengths=(0.4, 0.3, 0.2), link_masses=(0.2, 0.15, 0.1),
                          joint_lower=(-1.4, -2.0, -2.0), joint_upper=(1.4, 2.0, 2.0),
                          effort_limits=(6, 3, 2), velocity_limits=(5, 5, 5))
    r = AerialManipulator.from_xml(to_urdf(p))
    assert [j.name for j in r.arm_joints] == ["shoulder", "elbow", "wrist"]
    assert r.nq == 6 and r.reach == pytest.approx(0.9)
    rng = np.random.default_rng(6)
    for _ in range(20):
        target = r.ee_in_body(rng.uniform(r.arm_lower, r.arm_upper))
        q = r.ik_numeric(target, rng=rng)
        assert r.within_limits(q)
        np.testing.assert_allclose(r.ee_in_body(q), target, atol=1e-9)
    with pytest.raises(ValueError, match="branch is for 2-joint arms"):
        r.ik(target, branch="positive")


def test_hanging_arm_same_model_with_and_without_base_joints():
    """The body-rooted URDF (composite root) and the explicit base chain give one model."""
    from dataclasses import replace
    hang = replace(DEFAULT, mount_offset=-0.1, arm_up=False, axis_sign=-1)
    a = AerialManipulator.from_xml(to_urdf(replace(hang, base_joints=True)))
    b = AerialManipulator.from_xml(to_urdf(replace(hang, base_joints=False)))
    assert a.explicit_base and not b.explicit_base
    np.testing.assert_allclose(b.mount, [0.0, -0.1])
    rng = np.random.default_rng(7)
    for _ in range(20):
        q, v, tau = random_state(a, rng)
        np.testing.assert_allclose(a.ee_position(q), b.ee_position(q), atol=1e-12)
        np.testing.assert_allclose(a.mass_matrix(q), b.mass_matrix(q), atol=1e-12)
        np.testing.assert_allclose(a.bias_forces(q, v), b.bias_forces(q, v), atol=1e-12)
        np.testing.assert_allclose(a.forward_dynamics(q, v, tau), b.forward_dynamics(q, v, tau),
                                   atol=1e-9)
    # the arm hangs: at q = 0 the EE is below the body
    assert b.ee_in_body(np.zeros(2))[1] == pytest.approx(-1.0)


def test_redundant_ik_is_continuous_and_nearest_the_reference():
    """Three joints: along a smooth EE path the IK seeded with the last solution moves in small
    steps (no branch flip), and each solution is a local minimum of the distance to q_ref on
    the set of configurations that reach the target."""
    r = AerialManipulator.from_urdf(find_urdf("quadrotor_3link"))
    s = np.linspace(0.0, 1.0, 201)
    path = r.mount + np.column_stack((-0.4 + 0.8 * s, 0.55 + 0.1 * np.sin(np.pi * s)))
    q = r.ik(path[0])
    for p in path[1:]:
        q_new = r.ik(p, q_ref=q)
        np.testing.assert_allclose(r.ee_in_body(q_new), p, atol=1e-9)
        assert r.within_limits(q_new)
        assert np.max(np.abs(q_new - q)) < 0.05  # [rad] per 4 mm of EE motion
        q = q_new
    # local optimality: moving along the self-motion manifold (the Jacobian's null space)
    # away from the solution does not bring it nearer q_ref
    ref = np.array([0.2, 0.9, -0.4])
    sol = r.ik(path[100], q_ref=ref)
    J = r.arm_jacobian_in_body(sol)
    null = np.linalg.svd(J)[2][-1]
    d0 = np.linalg.norm(sol - ref)
    for h in (-1e-3, 1e-3):
        moved = r.ik(path[100], q_ref=sol + h * null)  # a nearby point of the manifold
        assert np.linalg.norm(moved - ref) >= d0 - 1e-9


def test_one_joint_arm_ik():
    r = AerialManipulator.from_xml(to_urdf(DEFAULT.with_links(1)))
    assert r.reach_annulus() == (0.5, 0.5)
    q = np.array([0.7])
    np.testing.assert_allclose(r.ik(r.ee_in_body(q)), q, atol=1e-9)
    with pytest.raises(UnreachableError, match="outside the arm"):
        r.ik(r.mount + np.array([0.0, 0.3]))
