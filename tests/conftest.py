"""Shared fixtures: the shipped URDF variants, loaded once per test session."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from planners.trajectory import BaseTrajectory
from uavarm.model import AerialManipulator
from uavarm.robots import find_urdf, variant_names

VARIANTS = variant_names()
TWO_JOINT_VARIANTS = [v for v in VARIANTS
                      if AerialManipulator.from_urdf(find_urdf(v)).n_arm == 2]


@pytest.fixture(scope="session", params=VARIANTS)
def robot(request) -> AerialManipulator:
    """Every shipped variant in turn."""
    return AerialManipulator.from_urdf(find_urdf(request.param))


@pytest.fixture(scope="session", params=TWO_JOINT_VARIANTS)
def robot2(request) -> AerialManipulator:
    """Every shipped variant with a 2-joint arm in turn (closed forms, analytic IK)."""
    return AerialManipulator.from_urdf(find_urdf(request.param))


@pytest.fixture(scope="session")
def default_robot() -> AerialManipulator:
    return AerialManipulator.from_urdf(find_urdf("quadrotor_2link"))


@pytest.fixture(scope="session")
def stored_plan() -> BaseTrajectory:
    """The default scenario's plan as stored in tests/data/default_plan.csv (a test in
    test_planning.py holds it equal to what the planner gives now)."""
    return BaseTrajectory.from_csv(Path(__file__).parent / "data" / "default_plan.csv")


def brute_force_return(mdp, gamma: float, steps: int) -> float:
    """The best discounted return over every action sequence of ``steps`` steps from the MDP's
    start (a masked action ends that sequence): the oracle the DP optimum must equal."""
    import itertools

    best = -np.inf
    for seq in itertools.product(range(mdp.mask.shape[2]), repeat=steps):
        s, ret = mdp.start, 0.0
        for k, a in enumerate(seq):
            if not mdp.mask[k, s, a]:
                break
            s += mdp.offsets[a]
            ret += gamma ** k * mdp.reward[k + 1, s]
        else:
            best = max(best, ret)
    return best


def random_state(robot: AerialManipulator, rng: np.random.Generator):
    """A random (q, v, a) inside the joint and pitch limits."""
    q = np.concatenate((rng.uniform([-2, 0.5, -robot.thrust.pitch_limit],
                                    [2, 3.0, robot.thrust.pitch_limit]),
                        rng.uniform(robot.arm_lower, robot.arm_upper)))
    v = rng.normal(size=robot.nv)
    a = rng.normal(size=robot.nv)
    return q, v, a


# The MPC compiles its solver to C when a compiler exists (about 10 s per problem, cached on
# disk); the suite runs it on CasADi's virtual machine instead, and one test in test_mpc.py
# checks the compiled solver against it.
os.environ.setdefault("UAVARM_MPC_CODEGEN", "off")
