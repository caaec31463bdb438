"""The CasADi twin equals Pinocchio to 1e-9, one test case per robot.

:class:`TwinOracle` holds the checks; each robot is a subclass of one line that says how to
build it: every shipped URDF by name, and arms of 1, 4 and 5 joints written by
:mod:`uavarm.urdf_gen`. A shipped variant without its subclass fails
:func:`test_every_shipped_variant_has_a_twin_case`.
"""
# ruff: noqa: E701  (one line per robot below)

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import random_state

from uavarm.control.symbolic import PlanarArmModel, SymbolicDynamics, evaluate
from uavarm.model import N_BASE, AerialManipulator
from uavarm.robots import find_urdf, variant_names
from uavarm.urdf_gen import VariantParameters, to_urdf

ATOL = 1e-9  # [SI] forces, accelerations, mass-matrix entries
EE_ATOL = 1e-12  # [m]
N_STATES = 25


class TwinOracle:
    """The checks of one robot; a subclass says which robot (:meth:`make_robot`) and nothing
    else. ``n_arm`` is the number of arm joints the robot must have (a guard against a case
    that builds the wrong arm)."""

    n_arm: int

    @classmethod
    def make_robot(cls) -> AerialManipulator:
        raise NotImplementedError

    @pytest.fixture(scope="class")
    @classmethod
    def twin(cls):
        robot = cls.make_robot()
        assert robot.n_arm == cls.n_arm
        sym = SymbolicDynamics.from_robot(robot)
        rng = np.random.default_rng(30 + robot.n_arm)  # explicit: the same states every run
        states = []
        for _ in range(N_STATES):
            q, v, a = random_state(robot, rng)
            states.append((q, v, a, rng.normal(size=robot.nv) * 3.0))
        return robot, sym, states

    def test_arm_is_the_twins(self, twin):
        robot, sym, _ = twin
        assert sym.n_arm == robot.n_arm
        assert len(PlanarArmModel.from_robot(robot).links) == robot.n_arm

    def test_mass_matrix(self, twin):
        robot, sym, states = twin
        for q, _, _, _ in states:
            np.testing.assert_allclose(evaluate(sym.mass_matrix, q), robot.mass_matrix(q),
                                       atol=ATOL)

    def test_bias_and_gravity_forces(self, twin):
        robot, sym, states = twin
        for q, v, _, _ in states:
            np.testing.assert_allclose(evaluate(sym.bias, q, v), robot.bias_forces(q, v),
                                       atol=ATOL)
            np.testing.assert_allclose(evaluate(sym.gravity, q), robot.gravity_forces(q),
                                       atol=ATOL)

    def test_forward_and_inverse_dynamics(self, twin):
        robot, sym, states = twin
        for q, v, a, tau in states:
            np.testing.assert_allclose(evaluate(sym.forward, q, v, tau),
                                       robot.forward_dynamics(q, v, tau), atol=ATOL)
            np.testing.assert_allclose(evaluate(sym.inverse, q, v, a),
                                       robot.inverse_dynamics(q, v, a), atol=ATOL)

    def test_arm_forward_dynamics_on_a_prescribed_base(self, twin):
        robot, sym, states = twin
        for q, v, a, tau in states:
            np.testing.assert_allclose(
                evaluate(sym.arm_forward, q, v, a[:N_BASE], tau[N_BASE:]),
                robot.arm_forward_dynamics(q, v, a[:N_BASE], tau[N_BASE:]), atol=ATOL)

    def test_ee_position(self, twin):
        robot, sym, states = twin
        for q, _, _, _ in states:
            np.testing.assert_allclose(evaluate(sym.ee, q), robot.ee_position(q), atol=EE_ATOL)

    def test_the_parametric_twin_with_the_robots_numbers(self, twin):
        """One twin per arm size, the robot's numbers an input: Pinocchio's dynamics and EE,
        with every number a parameter and with the exact zeros held at 0."""
        robot, _, states = twin
        theta = PlanarArmModel.from_robot(robot).parameters()
        assert theta.size == PlanarArmModel.parameter_count(robot.n_arm)
        for zeros in (None, tuple(bool(v == 0.0) for v in theta)):
            sym = SymbolicDynamics.from_model(n_arm=robot.n_arm, zeros=zeros)
            assert sym.parametric
            for q, v, a, tau in states[:3]:
                np.testing.assert_allclose(evaluate(sym.forward, q, v, tau, theta),
                                           robot.forward_dynamics(q, v, tau), atol=ATOL)
                np.testing.assert_allclose(
                    evaluate(sym.arm_forward, q, v, a[:N_BASE], tau[N_BASE:], theta),
                    robot.arm_forward_dynamics(q, v, a[:N_BASE], tau[N_BASE:]), atol=ATOL)
                np.testing.assert_allclose(evaluate(sym.ee, q, theta), robot.ee_position(q),
                                           atol=EE_ATOL)


class Shipped(TwinOracle):
    """A variant of ``urdf/`` by name."""

    variant: str

    @classmethod
    def make_robot(cls) -> AerialManipulator:
        return AerialManipulator.from_urdf(find_urdf(cls.variant))


class Generated(TwinOracle):
    """The default variant's parameters with ``n_arm`` joints (the last joint's values
    repeated), written by :func:`uavarm.urdf_gen.to_urdf`."""

    @classmethod
    def make_robot(cls) -> AerialManipulator:
        return AerialManipulator.from_xml(to_urdf(VariantParameters().with_links(cls.n_arm)))


class Published(TwinOracle):
    """A published URDF of tests/data/example_robot_data (joint frames turned out of the
    x-z plane, axes along local z), with the joints of ``lock`` held fixed."""

    file: str
    lock: dict = {}

    @classmethod
    def make_robot(cls) -> AerialManipulator:
        data = Path(__file__).parent / "data" / "example_robot_data"
        return AerialManipulator.from_urdf(data / cls.file, lock=cls.lock)


# one line per robot
class TestQuadrotor2link(Shipped): variant, n_arm = "quadrotor_2link", 2
class TestQuadrotor2linkHeavy(Shipped): variant, n_arm = "quadrotor_2link_heavy", 2
class TestQuadrotor2linkLong(Shipped): variant, n_arm = "quadrotor_2link_long", 2
class TestQuadrotor2linkBelow(Shipped): variant, n_arm = "quadrotor_2link_below", 2
class TestQuadrotor3link(Shipped): variant, n_arm = "quadrotor_3link", 3
class TestBorinot(Published): file, n_arm = "borinot_flying_arm_2.urdf", 2
class TestHextiltWristLocked(Published):
    file, n_arm = "hextilt_flying_arm_5.urdf", 3
    lock = {"flying_arm_5__j_link_3_link_4": 0.0, "flying_arm_5__j_link_4_link_5": 0.0}
class TestGenerated1Joint(Generated): n_arm = 1
class TestGenerated4Joints(Generated): n_arm = 4
class TestGenerated5Joints(Generated): n_arm = 5


def test_every_shipped_variant_has_a_twin_case():
    covered = {c.variant for c in Shipped.__subclasses__()}
    assert covered == set(variant_names())


def test_three_links_and_rotated_placements():
    """A 3-joint arm whose elbow placement is pitched by 0.3 rad about y: still equal."""
    p = VariantParameters(link_lengths=(0.4, 0.3, 0.2), link_masses=(0.2, 0.15, 0.1),
                          joint_lower=(-1.4, -2.0, -2.0), joint_upper=(1.4, 2.0, 2.0),
                          effort_limits=(6, 3, 2), velocity_limits=(5, 5, 5))
    xml = to_urdf(p).replace('<origin xyz="0 0 0.4" rpy="0 0 0"/>\n    <parent link="link1"/>',
                             '<origin xyz="0.05 0 0.4" rpy="0 0.3 0"/>\n    <parent link="link1"/>')
    robot = AerialManipulator.from_xml(xml)
    pm = PlanarArmModel.from_robot(robot)
    assert len(pm.links) == 3 and pm.links[1].angle == pytest.approx(0.3)
    sym = SymbolicDynamics.from_model(pm)
    rng = np.random.default_rng(31)
    for _ in range(10):
        q, v, a = random_state(robot, rng)
        np.testing.assert_allclose(evaluate(sym.mass_matrix, q), robot.mass_matrix(q), atol=1e-9)
        np.testing.assert_allclose(evaluate(sym.bias, q, v), robot.bias_forces(q, v), atol=1e-9)
        np.testing.assert_allclose(evaluate(sym.ee, q), robot.ee_position(q), atol=1e-12)
