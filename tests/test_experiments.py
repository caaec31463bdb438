"""The instability study on a small case: cells, figure data, goal figures, table."""

from __future__ import annotations

import numpy as np
import pytest

from planners.trajectory import BaseTrajectory, VehicleLimits
from uavarm.experiments import format_instability_table, instability_experiment
from uavarm.robots import load_robot
from uavarm.scenario import parse_scenario

SCENARIO = """name = "small"
[target]
kind = "line"
points = [[{x0}, {z0}], [{x1}, {z1}]]
duration = 1.0
dt = 0.05
[learning]
episodes = 300
"""


def test_instability_study_cells_and_goals():
    robot = load_robot()
    ee = robot.ee_in_body(np.array([0.35, -0.9]))  # the arm's tip over the base's path
    (x0, z0), (x1, z1) = ee + (0.0, 1.5), ee + (0.3, 1.6)
    sc = parse_scenario(SCENARIO.format(x0=x0, z0=z0, x1=x1, z1=z1))
    base = BaseTrajectory.from_waypoints([0.0, 1.0], [[0.0, 1.5], [0.3, 1.6]],
                                         VehicleLimits(3.0, 30.0, 0.6, 2.0), check=False)
    res = instability_experiment(sc, base, controllers=("baseline", "rl"), episodes=300)
    assert len(res.cases) == 16
    rows = res.rows()
    assert {(r["arm"], r["base_control"], r["pose"]) for r in rows} == {
        (a, b, p) for a in ("nominal", "heavy") for b in ("reactive", "compensated")
        for p in ("true", "estimated")}
    heavy = res.case("baseline", "heavy", "compensated", "true").sim
    nominal = res.case("baseline", "nominal", "compensated", "true").sim
    assert heavy.disturbance.arm_mass_scale == 2.0 and nominal.disturbance.arm_mass_scale == 1.0
    s = res.case("rl", "heavy", "reactive", "estimated").series()
    assert s["t"].shape == s["pitch"].shape == s["x_plan"].shape
    assert np.all(np.isfinite(s["z"]))
    goals = {(g["controller"], g["pose"]): g for g in res.goals()}
    assert set(goals) == {(c, p) for c in ("baseline", "rl") for p in ("true", "estimated")}
    g = goals[("baseline", "true")]
    reactive = res.case("baseline", "heavy", "reactive", "true").sim
    assert not reactive.completed and heavy.completed  # so the ratio is over the common span
    span = reactive.t[-1]
    assert g["common_span_s"] == pytest.approx(span)
    assert g["deviation_ratio"] == pytest.approx(
        reactive.max_base_deviation_m / heavy.base_deviation[heavy.t <= span + 1e-9].max())
    table = format_instability_table(res)
    assert table.count("\n| ") == 16 and "deviation ratio" in table


@pytest.mark.parametrize("value", ["-1", "0", "nan", "abc"])
def test_a_bad_heavy_scale_exits_2_before_any_work(value, capsys):
    from uavarm.cli import main

    assert main(["instability", "--heavy-scale", value, "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--heavy-scale" in err and "planning" not in err
