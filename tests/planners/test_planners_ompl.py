"""Space-time planning with OMPL: validity of the plan, determinism, errors."""

import re
from dataclasses import dataclass

import numpy as np
import pytest
from sliding_box import SlidingBox

from planners.errors import InvalidParameterError, NoPathError, SmoothingError, StartError
from planners.obstacles import BoxObstacle, CircleObstacle
from planners.ompl_planner import (
    ALGORITHMS,
    PlannerSettings,
    default_vehicle,
    evaluate_motion,
    evaluate_path,
    plan,
)
from planners.trajectory import check_limits
from planners.ttc import min_ttc

REGION = SlidingBox()
START = (1.0, 2.0)
OBSTACLES = (
    BoxObstacle((3.5, 2.0), (0.6, 1.0)),  # static, in the way of the sliding region
    CircleObstacle((6.0, 3.0), 0.3, (-0.45, -0.2)),  # crossing the region diagonally
)
SETTINGS = PlannerSettings(iterations=400, uav_radius=0.3, vmax=1.0, ttc_min=1.0, seed=3)


@pytest.fixture(scope="module")
def result():
    return plan(REGION, START, OBSTACLES, SETTINGS)


def _dense(res, n=4000):
    t = np.linspace(res.t[0], res.t[-1], n)
    return t, np.column_stack([np.interp(t, res.t, res.x), np.interp(t, res.t, res.z)])


def test_plan_is_an_exact_solution_from_start_to_end_time(result):
    assert result.status == "Exact solution"
    assert result.t[0] == REGION.t0 and result.t[-1] == pytest.approx(REGION.t1)
    assert (result.x[0], result.z[0]) == START
    # the whole budget, or less when the best cost settled (checked every 50 iterations)
    assert result.iterations == SETTINGS.iterations or result.iterations % 50 == 49
    assert result.iterations <= SETTINGS.iterations
    assert result.cost >= result.length > 0.0


def test_plan_is_time_monotonic_and_within_vmax(result):
    dt = np.diff(result.t)
    assert np.all(dt > 0.0)
    speed = np.hypot(np.diff(result.x), np.diff(result.z)) / dt
    assert speed.max() <= SETTINGS.vmax * (1 + 1e-9)


def test_plan_stays_inside_the_region_when_rechecked_densely(result):
    t, xz = _dense(result)
    assert all(REGION.contains(a, b, c) for a, (b, c) in zip(t, xz, strict=True))


def test_plan_is_clear_of_obstacles_when_rechecked_densely(result):
    t, xz = _dense(result)
    for obs in OBSTACLES:
        assert obs.signed_distance(t, xz).min() > SETTINGS.uav_radius
    assert result.min_clearance > 0.0


def test_plan_keeps_ttc_above_threshold(result):
    t, xz = _dense(result)
    # velocity of the segment each dense sample lies on (not a finite difference across corners)
    k = np.clip(np.searchsorted(result.t, t, side="right") - 1, 0, result.t.size - 2)
    vel = np.column_stack([np.diff(result.x), np.diff(result.z)]) / np.diff(result.t)[:, None]
    tau = min_ttc(xz, vel[k], SETTINGS.uav_radius, OBSTACLES, t)
    assert tau.min() >= SETTINGS.ttc_min
    assert result.min_ttc >= SETTINGS.ttc_min


def test_plan_comes_with_a_flyable_trajectory(result):
    """Smoothed by QP: starts at rest at the start, stays near the plan, inside the region and
    clear of obstacles, within the vehicle limits and above ttc_min."""
    traj = result.trajectory
    assert traj.t0 == REGION.t0 and traj.t1 == pytest.approx(REGION.t1)
    np.testing.assert_allclose([traj.x[0], traj.z[0]], START, atol=1e-9)
    np.testing.assert_allclose([traj.xd[0], traj.zd[0]], [0.0, 0.0], atol=1e-9)
    check_limits(traj, default_vehicle(SETTINGS))  # raises if a limit is exceeded
    lin = np.column_stack([np.interp(traj.t, result.t, result.x),
                           np.interp(traj.t, result.t, result.z)])
    assert np.max(np.abs(traj.xz - lin)) <= 0.4 + 0.01  # the trust box, spline bulge aside
    assert all(REGION.margin(a, b, c) > 0 for a, b, c in zip(traj.t, traj.x, traj.z, strict=True))
    clear = min(o.signed_distance(traj.t, traj.xz).min() for o in OBSTACLES)
    assert clear > SETTINGS.uav_radius
    vel = np.column_stack([traj.xd, traj.zd])
    assert np.min(min_ttc(traj.xz, vel, SETTINGS.uav_radius, OBSTACLES, traj.t)) >= SETTINGS.ttc_min
    assert result.trajectory_limit_error == ""


def test_same_seed_gives_identical_waypoints_twice_in_one_process(result):
    again = plan(REGION, START, OBSTACLES, SETTINGS)
    np.testing.assert_array_equal(again.t, result.t)
    np.testing.assert_array_equal(again.x, result.x)
    np.testing.assert_array_equal(again.z, result.z)
    assert again.cost == result.cost and again.seeded and result.seeded


def test_a_plan_in_a_used_process_equals_a_fresh_process_plan(result):
    """Plans run in the caller's process: after plans of other seeds and another algorithm in
    this process, the same settings give the very plan that a fresh spawned process gives."""
    plan(REGION, START, OBSTACLES, PlannerSettings(**{**SETTINGS.__dict__, "seed": 11}))
    plan(REGION, START, OBSTACLES, PlannerSettings(**{**SETTINGS.__dict__,
                                                      "algorithm": "BITstar", "seed": 5}))
    here = plan(REGION, START, OBSTACLES, SETTINGS)
    fresh = plan(REGION, START, OBSTACLES, PlannerSettings(**{**SETTINGS.__dict__,
                                                              "isolate": True}))
    for got in (here, result):
        np.testing.assert_array_equal(got.t, fresh.t)
        np.testing.assert_array_equal(got.x, fresh.x)
        np.testing.assert_array_equal(got.z, fresh.z)
        assert got.cost == fresh.cost and got.iterations == fresh.iterations


def test_another_seed_gives_another_plan(result):
    other = plan(REGION, START, OBSTACLES, PlannerSettings(**{**SETTINGS.__dict__, "seed": 11}))
    assert other.x.shape != result.x.shape or not np.array_equal(other.x, result.x)


@pytest.mark.parametrize("algorithm", [a for a in ALGORITHMS if a != "RRTstar"])
def test_other_planners_give_valid_plans(algorithm):
    settings = PlannerSettings(**{**SETTINGS.__dict__, "algorithm": algorithm, "iterations": 1500})
    res = plan(REGION, START, OBSTACLES, settings)
    t, xz = _dense(res)
    assert np.all(np.diff(res.t) > 0.0)
    assert all(REGION.contains(a, b, c) for a, (b, c) in zip(t, xz, strict=True))
    assert min(o.signed_distance(t, xz).min() for o in OBSTACLES) > SETTINGS.uav_radius
    assert res.min_ttc >= SETTINGS.ttc_min


def test_unknown_planner_lists_the_allowed_ones():
    with pytest.raises(InvalidParameterError, match="RRTstar, RRTConnect") as info:
        PlannerSettings(algorithm="PRMstar")
    assert "PRMstar" in str(info.value)


@pytest.mark.parametrize(
    "kwargs",
    [{"iterations": 0}, {"iterations": None, "time_limit": None}, {"vmax": -1.0},
     {"ttc_min": float("nan")}, {"seed": -1}, {"goal_samples": 0}, {"attempts": 0},
     {"settle": 0}],
)  # fmt: skip
def test_bad_settings_raise(kwargs):
    with pytest.raises(InvalidParameterError):
        PlannerSettings(**kwargs)


def test_impossible_region_raises_no_path_error_with_its_proof():
    """The region runs away at 2 m/s, twice the UAV's vmax: three fresh trees of 200
    iterations find nothing, and the one-line message says why no path exists at all."""
    runaway = SlidingBox(vx=2.0, t1=4.0)
    with pytest.raises(NoPathError) as info:
        plan(runaway, START, (), PlannerSettings(iterations=200, uav_radius=0.3, vmax=1.0))
    message = str(info.value)
    assert re.fullmatch(
        r"no path found: no position reachable at 1\.0 m/s from the start is free at "
        r"t = \d\.\d\d s \(unreachable; RRTstar found no exact solution in 3 tree\(s\) "
        r"\(600 iterations, \d+\.\d s, seed 0\)\)", message), message


def test_a_crossing_wall_that_closes_the_region_is_named_with_its_time():
    """A wall sweeping through the whole box from t = 6.1 s: no path, and the message says when."""
    wall = BoxObstacle((-6.0, 2.0), (4.0, 6.0), (1.5, 0.0))
    with pytest.raises(NoPathError, match=r"^no path found: no point of the region is clear of "
                                          r"the obstacles at t = \d\.\d\d s \(region closed; "):
        plan(REGION, START, (wall,), PlannerSettings(**{**SETTINGS.__dict__, "attempts": 1}))


def test_start_inside_an_obstacle_raises_start_error():
    with pytest.raises(StartError, match=r"^invalid start: \(1\.000, 2\.000\) m at t0 = 0\.0 s "
                                         r"collides with an obstacle"):
        plan(REGION, START, (CircleObstacle(START, 0.2),), SETTINGS)


def test_start_outside_the_region_raises_start_error():
    with pytest.raises(StartError, match=r"^invalid start: .* is outside the region \(margin "
                                         r"-0\.500 m\)$"):
        plan(REGION, (1.0, 4.0), (), SETTINGS)


def _motion(p1, t1, p2, t2, obstacles, **kw):
    settings = PlannerSettings(**{**SETTINGS.__dict__, **kw})
    return evaluate_motion(np.array(p1), t1, np.array(p2), t2, REGION, obstacles, settings)


def test_motion_heading_at_an_obstacle_fails_on_ttc_before_contact():
    wall = (CircleObstacle((3.5, 2.0), 0.5),)
    # 1 m/s toward the disc: TTC = 3 - 0.8 - t from 2.2 s down to 1.2 s; clearance stays > 1 m
    ev = _motion((0.5, 2.0), 0.0, (1.5, 2.0), 1.0, wall, ttc_min=1.5)
    assert not ev.valid and ev.reason == "ttc" and ev.min_ttc == pytest.approx(1.2)
    ev = _motion((0.5, 2.0), 0.0, (1.5, 2.0), 1.0, wall, ttc_min=1.0, ttc_ref=5.0)
    assert ev.valid and ev.min_clearance == pytest.approx(1.2)
    # risk = integral_0^1 (1 / (2.2 - t) - 1/5) dt
    assert ev.risk == pytest.approx(np.log(2.2 / 1.2) - 0.2, rel=1e-3)
    assert ev.length == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("p2", "t2", "reason"),
    [((1.5, 2.0), -1.0, "backward in time"), ((3.0, 2.0), 1.0, "too fast"),
     ((0.5, 3.9), 10.0, "outside region"), ((1.5, 2.0), 1.0, "collision")],
)  # fmt: skip
def test_motion_rejections(p2, t2, reason):
    obstacles = (BoxObstacle((1.0, 2.0), (0.2, 0.2), (0.0, 0.0)),) if reason == "collision" else ()
    ev = _motion((0.5, 2.0), 0.0, p2, t2, obstacles, vmax=1.0)
    assert not ev.valid and ev.reason == reason


def test_motion_check_catches_a_course_change_between_substeps():
    # the disc jumps course at t = 0.5 and heads for the UAV; without the extra check instant the
    # TTC at the sub-steps alone would be judged with the old velocity
    turn = CircleObstacle((4.0, 2.0), 0.3, (0.0, 1.0), segments=[(0.5, (-2.0, 0.0))])
    ev = _motion((1.0, 2.0), 0.0, (1.0, 2.0 + 1e-3), 1.0, (turn,), ttc_min=1.0, resolution=10.0)
    assert not ev.valid and ev.reason == "ttc"


@dataclass(frozen=True)
class AnchoredBox(SlidingBox):
    """The same sliding box, offering its moving frame: anchor = its lower-left corner."""

    def anchor(self, t):
        t = np.asarray(t, dtype=float)
        a = np.stack([self.x0 + self.vx * t, np.zeros_like(t)], axis=-1)
        return (float(a[0]), float(a[1])) if a.ndim == 1 else a

    @property
    def offset_bounds(self):
        return (0.0, self.width, self.zmin, self.zmax)


def test_moving_frame_plan_is_valid_in_the_world():
    """Planned as offsets from the anchor, returned as world points the dense re-check passes."""
    region = AnchoredBox()
    res = plan(region, START, OBSTACLES, SETTINGS)
    assert res.t.size > 3 and np.all(np.diff(res.t) > 0)
    rep = evaluate_path(res.t, res.xz, region, OBSTACLES, SETTINGS)
    assert rep.valid and rep.min_ttc >= SETTINGS.ttc_min
    t, xz = _dense(res)
    assert all(region.contains(a, b, c) for a, (b, c) in zip(t, xz, strict=True))
    again = plan(region, START, OBSTACLES, SETTINGS)
    np.testing.assert_array_equal(again.xz, res.xz)


def test_settled_cost_ends_the_search_early_and_the_plan_repeats():
    settings = PlannerSettings(**{**SETTINGS.__dict__, "iterations": 3000, "settle": 200})
    res = plan(REGION, START, OBSTACLES, settings)
    assert res.status == "Exact solution"
    assert res.iterations < 3000 and res.iterations % 50 == 49  # read every 50 iterations
    again = plan(REGION, START, OBSTACLES, settings)
    assert again.iterations == res.iterations
    np.testing.assert_array_equal(again.xz, res.xz)
    full = plan(REGION, START, OBSTACLES, PlannerSettings(**{**settings.__dict__, "settle": None}))
    assert full.iterations == 3000 and full.cost <= res.cost * 1.05


@dataclass(frozen=True)
class BendingBox(AnchoredBox):
    """An anchored box whose anchor turns at t = 5 s from (+0.4, 0) to (0, +0.4) m/s."""

    def anchor(self, t):
        t = np.asarray(t, dtype=float)
        a = np.stack([0.4 * np.minimum(t, 5.0), 0.4 * np.maximum(t - 5.0, 0.0)], axis=-1)
        return (float(a[0]), float(a[1])) if a.ndim == 1 else a


def test_world_points_follow_the_anchor_round_its_bend():
    from planners.ompl_planner import _ANCHOR_BEND, _anchored_to_world

    region = BendingBox()
    t, off = np.array([0.0, 4.9, 10.0]), np.array([[1.0, 2.0], [1.2, 2.1], [1.0, 2.0]])
    tt, xz = _anchored_to_world(region, t, off)
    # the straight world segments stay within 2 _ANCHOR_BEND of the planned (bent) motion
    fine = np.linspace(0.0, 10.0, 4001)
    planned = region.anchor(fine) + np.column_stack(
        [np.interp(fine, t, off[:, 0]), np.interp(fine, t, off[:, 1])])
    chord = np.column_stack([np.interp(fine, tt, xz[:, 0]), np.interp(fine, tt, xz[:, 1])])
    assert np.max(np.hypot(*(chord - planned).T)) <= 2.0 * _ANCHOR_BEND
    # extra points only near the bend: 0.25 s apart elsewhere
    assert np.all(np.diff(tt)[(tt[1:] < 4.5) | (tt[:-1] > 5.5)] > 0.1)


def test_a_path_that_cannot_be_smoothed_gives_way_to_the_next_attempt(monkeypatch):
    import planners.ompl_planner as op

    real, calls = op._smooth, []

    def first_fails(*args):
        calls.append(args[0].size)
        if len(calls) == 1:
            raise SmoothingError("smoothing infeasible: made up (after 6 QP attempts)")
        return real(*args)

    monkeypatch.setattr(op, "_smooth", first_fails)
    settings = SETTINGS  # in this process (the default), so that the patch applies
    res = plan(REGION, START, OBSTACLES, settings)
    assert len(calls) == 2 and res.status == "Exact solution"
    calls.clear()
    with pytest.raises(SmoothingError) as info:
        plan(REGION, START, OBSTACLES, PlannerSettings(**{**settings.__dict__, "attempts": 1}))
    assert str(info.value) == ("smoothing infeasible: made up (1 searched path(s) tried, "
                               "RRTstar, seed 3)")
