"""The plan stage on scenarios: validity of the flown trajectory, determinism, files, bad input."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from planners.export import GeoReference, read_qgc_plan, read_waypoints
from planners.ompl_planner import evaluate_path
from planners.trajectory import BaseTrajectory, check_limits
from planners.ttc import min_ttc
from uavarm.artifacts import DEFAULT_HOME
from uavarm.cli import main
from uavarm.planning import plan_scenario
from uavarm.scenario import load_scenario


@pytest.fixture(scope="module")
def default_plan():
    return plan_scenario(load_scenario())


def test_plan_stays_in_region_clear_and_above_ttc(default_plan):
    sp = default_plan
    settings = sp.scenario.planner_settings()
    res, traj = sp.result, sp.trajectory
    # the planner's waypoint path, re-checked motion by motion
    report = evaluate_path(res.t, res.xz, sp.region, sp.obstacles, settings)
    assert report.valid and report.min_ttc >= settings.ttc_min
    # the flyable trajectory, checked densely
    fine_t = np.linspace(traj.t0, traj.t1, 4001)
    s = traj.at(fine_t)
    xz = np.column_stack([s.x, s.z])
    assert np.all(sp.region.margins(fine_t, xz) > 0.0)
    for obs in sp.obstacles:
        assert np.all(obs.signed_distance(fine_t, xz) > settings.uav_radius)
    vel = np.column_stack([s.xd, s.zd])
    assert np.min(min_ttc(xz, vel, settings.uav_radius, sp.obstacles, fine_t)) >= settings.ttc_min
    check_limits(traj, sp.vehicle)
    # from every point of the trajectory the arm reaches the target with the positive elbow
    # (the region's meaning; one branch throughout, so the arm never straightens its elbow)
    robot = sp.scenario.load_robot()
    assert sp.scenario.region.elbow == "positive"
    for k in range(0, traj.t.size, 10):
        p = sp.target.position_at(traj.t[k])
        assert any(q[1] >= 0.0 for q in robot.ik_solutions(p - traj.xz[k]))


def test_same_seed_same_plan_other_seed_other_plan(default_plan):
    again = plan_scenario(load_scenario())
    np.testing.assert_array_equal(again.result.t, default_plan.result.t)
    np.testing.assert_array_equal(again.result.xz, default_plan.result.xz)
    np.testing.assert_array_equal(again.trajectory.x, default_plan.trajectory.x)
    other = plan_scenario(load_scenario(), seed=5)
    assert (other.result.xz.shape != default_plan.result.xz.shape
            or not np.array_equal(other.result.xz, default_plan.result.xz))


def test_the_stored_default_plan_is_the_current_one(default_plan, stored_plan):
    """tests/data/default_plan.csv (the base of the MPC and arm tests) is what the default
    scenario plans now: rewrite it with ``BaseTrajectory.to_csv`` when the planner changes."""
    for c in ("t", "x", "z", "pitch", "xd", "zd", "pitchd", "xdd", "zdd"):
        np.testing.assert_allclose(getattr(stored_plan, c), getattr(default_plan.trajectory, c),
                                   rtol=0, atol=1e-9, err_msg=c)


@pytest.mark.smoke
def test_cli_plan_writes_files_that_read_back(tmp_path, capsys):
    out = tmp_path / "plan"
    assert main(["plan", "--out", str(out), "--json", "--quiet"]) == 0
    figures = json.loads(capsys.readouterr().out)
    for key in ("success", "planning_seconds", "min_ttc_s", "min_clearance_m",
                "min_region_margin_m", "duration_s", "max_pitch_rad"):
        assert key in figures
    assert figures["success"] is True and figures["duration_s"] == pytest.approx(10.0)
    assert figures["min_clearance_m"] > 0 and figures["min_region_margin_m"] > 0
    traj = BaseTrajectory.from_csv(out / "trajectory.csv")
    assert traj.t.size > 100
    geo = GeoReference(*DEFAULT_HOME, 0.0)
    for mission in (read_qgc_plan(out / "mission.plan"), read_waypoints(out / "mission.waypoints")):
        x, _, z = geo.to_local(mission.latitude_deg, mission.longitude_deg,
                               mission.altitude_m + DEFAULT_HOME[2])
        # every exported waypoint lies on the trajectory
        d = np.hypot(x[:, None] - traj.x[None, :], z[:, None] - traj.z[None, :]).min(axis=1)
        assert d.max() < 1e-3
    assert (out / "plan.png").stat().st_size > 10_000
    assert json.loads((out / "plan.json").read_text())["min_ttc_s"] == figures["min_ttc_s"]


SCENARIO = """
[target]
kind = "line"
points = [[0.0, 2.4], [2.0, 2.4]]
duration = 6.0
dt = 0.1
"""


LOW = SCENARIO.replace("[0.0, 2.4], [2.0, 2.4]", "[0.0, 0.2], [2.0, 0.2]")


@pytest.mark.parametrize("text, pattern", [
    (SCENARIO + "[[obstacles]]\nshape = 'circle'\ncenter = [0.0, 1.8]\nradius = 0.6\n",
     "collides with an obstacle"),
    (SCENARIO + "[region]\nstart = [5.0, 1.8]\n", "outside the region"),
    (SCENARIO + "[planner]\niterations = 1\nmax_iterations = 1\nattempts = 1\n",
     "no exact solution"),
    (SCENARIO + "[planner]\ntime_limit = 0.0\n", r"time_limit = 0.0 must be > 0"),
    (SCENARIO + "[planner]\nalgorithm = 'STRRTstar'\n", "is not allowed; choose one of"),
    (LOW, r"target sample 0 .* cannot be reached"),
])
def test_bad_plans_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, text, pattern):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    out = tmp_path / "out"
    assert main(["plan", str(f), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("uavarm: error:"), err
    assert re.search(pattern, err), err
    assert not out.exists()


def test_out_that_is_a_file(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["plan", "--out", str(f), "--quiet"]) == 2
    assert "is a file" in capsys.readouterr().err
    assert f.read_text() == "x"
