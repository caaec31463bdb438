"""Shared fixtures: the shipped URDF variants, loaded once per test session; and the record of
the tests skipped for want of an optional extra.

A test that needs an extra skips with a reason that names it (``uv sync --extra NAME``). With
``UAVARM_EXTRA_SKIPS=FILE`` a run writes the node ids of those skips to FILE, one a line (what
``.ci/run`` runs again once the extras are installed); with ``UAVARM_REQUIRE_EXTRAS=1`` any such
skip fails the run, so that the run with the extras cannot skip them silently."""

from __future__ import annotations

import os
import re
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


# ------------------------------------------------------------ skips for want of an extra
_EXTRA = re.compile(r"--extra (\w+)")
_EXTRA_SKIPS: dict[str, str] = {}


def _note_extra_skip(report) -> None:
    if not report.skipped or not isinstance(report.longrepr, tuple):
        return
    match = _EXTRA.search(str(report.longrepr[2]))
    if match:
        _EXTRA_SKIPS.setdefault(report.nodeid, match.group(1))


def pytest_collectreport(report) -> None:
    _note_extra_skip(report)  # a module skipped whole (importorskip at its top)


def pytest_runtest_logreport(report) -> None:
    _note_extra_skip(report)


def pytest_sessionfinish(session, exitstatus) -> None:
    out = os.environ.get("UAVARM_EXTRA_SKIPS")
    if out:
        Path(out).write_text("".join(f"{n}\n" for n in _EXTRA_SKIPS), encoding="utf-8")
    if _EXTRA_SKIPS:
        extras = sorted(set(_EXTRA_SKIPS.values()))
        print(f"\n{len(_EXTRA_SKIPS)} test(s) or module(s) skipped for want of the extra(s) "
              f"{', '.join(extras)}: uv sync --extra {' --extra '.join(extras)}")
        if os.environ.get("UAVARM_REQUIRE_EXTRAS") == "1":
            print("UAVARM_REQUIRE_EXTRAS=1: these skips fail the run")
            session.exitstatus = 1
