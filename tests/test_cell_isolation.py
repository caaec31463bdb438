"""No process-global state reaches a study cell's result: the same cell run twice in one
process, before and after another cell in both orders, gives the same result to the bit (its
timings apart); and a robot "scaled" by 1 is a robot of its own."""

from __future__ import annotations

import numpy as np
import pytest

from uavarm.disturbance import scale_arm_mass
from uavarm.experiments import CompareCell, compare_cell
from uavarm.report import split_timings
from uavarm.robots import find_urdf
from uavarm.scenario import load_scenario


@pytest.fixture(scope="module")
def cells(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("UAVARM_CACHE", str(tmp_path_factory.mktemp("cache")))  # plans made here
        sc = load_scenario()
        yield {name: CompareCell(sc, str(find_urdf(name)), sc.seed, episodes=200,
                                 duration=0.6, conditions=("free",))
               for name in ("quadrotor_2link", "quadrotor_2link_heavy")}


def _result(cell) -> dict:
    out = compare_cell(cell)
    result = out.result if hasattr(out, "result") else out
    return split_timings(result)[0]


def test_a_cell_repeats_to_the_bit_before_and_after_another_in_both_orders(cells):
    a, b = cells["quadrotor_2link"], cells["quadrotor_2link_heavy"]
    first_a, first_b = _result(a), _result(b)  # a, b
    again_b, again_a = _result(b), _result(a)  # b, a
    assert first_a == again_a and first_b == again_b
    assert first_a["rows"] and first_a["rows"] != first_b["rows"]  # two different cells
    assert {r["controller"] for r in first_a["rows"]} >= {"rl", "mpc", "baseline"}


def test_scaling_by_one_gives_a_robot_of_its_own(default_robot):
    copy = scale_arm_mass(default_robot, 1.0)
    assert copy is not default_robot and copy.data is not default_robot.data
    assert copy.model is not default_robot.model
    q = np.linspace(-0.3, 0.4, default_robot.nq)
    np.testing.assert_array_equal(copy.ee_position(q), default_robot.ee_position(q))
