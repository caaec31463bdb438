"""A planning failure is one line: what failed, and what to change in the scenario."""

from __future__ import annotations

import re

import pytest

from planners.errors import SmoothingError
from uavarm.errors import FeasibilityError
from uavarm.planning import PlanFailure, plan_scenario
from uavarm.scenario import parse_scenario

LINE = """
[target]
kind = "line"
points = [[0.0, 2.4], [2.0, 2.4]]
duration = 6.0
dt = 0.1
"""
QUICK = "[planner]\niterations = 300\nmax_iterations = 300\nattempts = 1\n"


def _failure(text: str, error: type[Exception] = PlanFailure) -> str:
    with pytest.raises(error) as info:
        plan_scenario(parse_scenario(text, "t.toml"))
    message = str(info.value)
    assert "\n" not in message and message.startswith("t.toml: "), message
    return message.removeprefix("t.toml: ")


def test_an_eroded_away_workspace_is_an_empty_region_with_the_erosion_that_would_do():
    """The heavy arm within 60 % of its 1.1 N m moment budget keeps a workspace no thicker than
    2 x 0.098 m: the default erosion of 0.1 m leaves nothing."""
    message = _failure('robot = "quadrotor_2link_heavy"\n' + LINE, FeasibilityError)
    assert re.fullmatch(
        r"empty region at every t: erosion 0\.1 m leaves nothing of the arm's workspace .*; "
        r"lower \[region\] erosion \(an erosion below 0\.09\d m leaves some\) or raise "
        r"moment_fraction \(0\.6\), or give the arm less weight", message), message


def test_a_target_out_of_reach_above_z_min_is_an_empty_region_at_its_time():
    low = LINE.replace("[0.0, 2.4], [2.0, 2.4]", "[0.0, 0.2], [2.0, 0.2]")
    message = _failure(low, FeasibilityError)
    assert re.fullmatch(r"empty region at t = 0\.000 s: target sample 0 .* cannot be reached: "
                        r".*; lower \[region\] z_min or move the \[target\] higher",
                        message), message


def test_a_start_outside_the_region_is_an_invalid_start():
    message = _failure(LINE + "[region]\nstart = [5.0, 1.8]\n")
    assert re.fullmatch(r"invalid start: \(5\.000, 1\.800\) m at t0 = 0\.0 s is outside the "
                        r"region \(margin -\d\.\d{3} m\); set \[region\] start inside the region "
                        r"and clear of the obstacles, or leave it out \(the region's deepest "
                        r"point\)", message), message


def test_an_obstacle_that_sweeps_the_region_is_named_with_its_time():
    """A disc of radius 2 m crossing the whole task at 2 m/s: no path, with the proof."""
    sweeper = ("[[obstacles]]\nshape = 'circle'\ncenter = [9.0, 1.8]\nradius = 2.0\n"
               "velocity = [-2.0, 0.0]\n")
    message = _failure(LINE + sweeper + QUICK)
    assert re.fullmatch(
        r"no path found: no point of the region is clear of the obstacles at t = (\d\.\d\d) s "
        r"\(region closed; RRTstar found no exact solution in 1 tree\(s\) \(300 iterations, "
        r"\d+\.\d s, seed 0\)\); move or shrink the obstacle that crosses there, or change the "
        r"\[target\] \(its path or its duration\) so the region passes at another time",
        message), message
    closed = float(re.search(r"t = (\d\.\d\d) s", message).group(1))
    assert 2.0 < closed < 4.5  # the disc covers the region around x = 1, z = 1.8 from about 3 s


def test_a_search_too_short_says_to_search_longer():
    message = _failure(LINE + "[planner]\niterations = 1\nmax_iterations = 1\nattempts = 1\n")
    assert re.fullmatch(r"no path found: RRTstar found no exact solution in 1 tree\(s\) "
                        r"\(1 iterations, \d+\.\d s, seed 0\); raise \[planner\] max_iterations "
                        r"or attempts, or widen the region \(\[region\] erosion lower, "
                        r"moment_fraction higher\)", message), message


@pytest.mark.parametrize(("kind", "remedy"), [
    ("thrust", r"slow the task down \(a longer \[target\] duration\), or widen the region"),
    ("region", r"widen the region: lower \[region\] erosion or raise moment_fraction"),
    ("ttc", r"give the path more room: move the obstacles or lower \[planner\] ttc_min"),
])
def test_a_path_that_cannot_be_smoothed_says_which_limit_and_what_to_change(monkeypatch, kind,
                                                                            remedy):
    import planners.ompl_planner as op

    def fails(*args):
        raise SmoothingError(f"smoothing infeasible: made up {kind} (after 6 QP attempts)", kind)

    monkeypatch.setattr(op, "_smooth", fails)
    message = _failure(LINE + QUICK.replace("300", "1000"))
    assert re.fullmatch(rf"smoothing infeasible: made up {kind} \(1 searched path\(s\) tried, "
                        rf"RRTstar, seed 0\); {remedy}.*", message), message


def test_a_one_joint_arm_is_refused_by_the_planner_with_its_reason(tmp_path, capsys):
    """Its workspace is a circle: the planner says so and what to do instead (exit 2)."""
    from uavarm.cli import main

    urdf = tmp_path / "one.urdf"
    assert main(["urdf", str(urdf), "--link-lengths", "0.5", "--link-masses", "0.3"]) == 0
    capsys.readouterr()
    assert main(["plan", "--urdf", str(urdf), "--quiet", "--out", str(tmp_path / "p")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "a 1-joint arm reaches only the circle of radius 0.500 m" in err[0]
    assert "--base-trajectory" in err[0]
