"""Certificates of (in)feasibility for benchmark problems: proofs, witnesses, determinism."""


import numpy as np
import pytest
from sliding_box import SlidingBox

from planners.errors import NoPathError
from planners.obstacles import BoxObstacle, CircleObstacle
from planners.ompl_planner import PlannerSettings, evaluate_path, plan
from planners.solvability import certify, find_blocking, find_witness

START = (0.5, 2.0)
SETTINGS = PlannerSettings(iterations=200, uav_radius=0.3, vmax=1.0, ttc_min=1.0, seed=1)
# a disc of radius 2 m sweeping the whole 3 m x 3 m box at 2 m/s: at t = 4.25 s its centre is
# at (1.5, 2.0), and every point of the box is within 2.12 m < 2.0 + uav_radius of it
SWEEPER = CircleObstacle((10.0, 2.0), 2.0, (-2.0, 0.0))


def test_a_slice_covered_by_an_obstacle_is_proven_closed_and_the_planner_fails_too():
    reason, detail = find_blocking(SlidingBox(vx=0.0), START, (SWEEPER,), SETTINGS)
    assert reason == "region closed"
    t_closed = float(detail.rsplit("t = ", 1)[1].split()[0])
    assert 3.5 < t_closed <= 4.25
    cert = certify(SlidingBox(vx=0.0), START, (SWEEPER,), SETTINGS)
    assert cert.verdict == "blocked" and cert.solvable is False and cert.t.size == 0
    with pytest.raises(NoPathError, match=r"^no path found: no point of the region is clear of "
                                          r"the obstacles at t = \d\.\d\d s \(region closed; "
                                          r"RRTstar found no exact solution in"):
        plan(SlidingBox(vx=0.0), START, (SWEEPER,), SETTINGS)


def test_a_region_faster_than_the_uav_is_proven_unreachable():
    runaway = SlidingBox(vx=2.0, t1=4.0)  # twice vmax: the box leaves the UAV behind
    assert find_blocking(runaway, START, (), SETTINGS)[0] == "unreachable"
    # the same box at half the UAV's speed can be followed
    assert find_blocking(SlidingBox(vx=0.5, t1=4.0), START, (), SETTINGS) == ("", "")


@pytest.mark.parametrize(
    ("start", "obstacles", "reason"),
    [((-0.2, 2.0), (), "start outside region"),
     (START, (CircleObstacle((0.6, 2.0), 0.2),), "start in collision"),
     # closing at 10 m/s from 0.9 m: no velocity of at most 1 m/s gets out of the way in time
     (START, (CircleObstacle((2.0, 2.0), 0.3, (-10.0, 0.0)),), "start ttc")],
)  # fmt: skip
def test_invalid_starts_are_proven_blocked(start, obstacles, reason):
    assert find_blocking(SlidingBox(vx=0.0), start, obstacles, SETTINGS)[0] == reason


def test_a_gap_narrower_than_the_grid_is_not_taken_for_a_closed_region():
    # two walls across the whole box leave the UAV's centre a free band 8 mm high at
    # z = zc, midway between two rows of the 25 mm grid
    zc, half = 2.0125, 0.3 + 0.004
    walls = (BoxObstacle((1.5, 1.0), (3.2, 2.0 * (zc - half - 1.0))),
             BoxObstacle((1.5, 3.0), (3.2, 2.0 * (3.0 - zc - half))))
    start = (0.5, zc)
    assert find_blocking(SlidingBox(vx=0.0), start, walls, SETTINGS) == ("", "")
    # walls 1 cm closer leave nothing: the start is then in collision
    closer = (BoxObstacle((1.5, 1.01), (3.2, 2.0 * (zc - half - 1.0))),
              BoxObstacle((1.5, 2.99), (3.2, 2.0 * (3.0 - zc - half))))
    assert find_blocking(SlidingBox(vx=0.0), start, closer, SETTINGS)[0] == "start in collision"


def test_witness_passes_the_planners_dense_recheck_and_repeats():
    region = SlidingBox(vx=0.2)
    obstacles = (BoxObstacle((1.6, 2.0), (0.6, 1.0)),
                 CircleObstacle((6.0, 3.0), 0.3, (-0.45, -0.2)))
    cert = certify(region, START, obstacles, SETTINGS)
    assert cert.verdict == "witness" and cert.solvable is True
    assert cert.t[0] == 0.0 and cert.t[-1] == pytest.approx(region.t1)
    assert tuple(cert.xz[0]) == START and np.all(np.diff(cert.t) > 0.0)
    report = evaluate_path(cert.t, cert.xz, region, obstacles, SETTINGS)
    assert report.valid and report.min_ttc >= SETTINGS.ttc_min
    again = find_witness(region, START, obstacles, SETTINGS, 0.5, 0.1)
    np.testing.assert_array_equal(again[1], cert.xz)


def test_a_region_without_vectorised_margins_is_asked_point_by_point():
    from planners.solvability import _margins

    class PointByPoint:  # the region protocol's least: margin(t, x, z) only
        def __init__(self, box):
            self.margin = box.margin

    box = SlidingBox(vx=0.3)
    xz = np.random.default_rng(0).uniform((0.0, 0.0), (4.0, 4.0), (50, 2))
    t = np.linspace(0.0, 10.0, 50)
    scalar = _margins(PointByPoint(box), t, xz)
    np.testing.assert_allclose(_margins(box, t, xz), scalar, rtol=0, atol=1e-12)
    assert scalar[0] == box.margin(0.0, *xz[0]) and np.any(scalar < 0) and np.any(scalar > 0)


def test_without_any_valid_grid_motion_there_is_no_witness_and_the_verdict_is_undecided():
    # a box 12 cm wide sliding at 0.9 m/s: followable at vmax = 1 m/s, but at t = 0.5 s the
    # 20 cm world grid has no point inside it
    region = SlidingBox(width=0.12, vx=0.9, t1=2.0, zmin=1.5, zmax=2.5)
    start = (0.06, 2.0)
    assert find_blocking(region, start, (), SETTINGS) == ("", "")
    cert = certify(region, start, (), SETTINGS, witness_steps=((0.5, 0.2),))
    assert cert.verdict == "undecided" and cert.solvable is None


def test_the_narrowest_instant_of_a_disc_in_a_box_leaves_the_area_outside_it():
    """A static disc of 0.7 m (1.0 m with the UAV's 0.3 m) in the middle of the 3 m x 3 m box:
    the free share is 1 - pi / 9 at every time, to the grid's accuracy."""
    from planners.solvability import narrowest_instant

    disc = (CircleObstacle((1.5, 2.0), 0.7),)
    t, share = narrowest_instant(SlidingBox(vx=0.0), disc, SETTINGS)
    assert share == pytest.approx(1.0 - np.pi / 9.0, abs=0.01)
    assert narrowest_instant(SlidingBox(vx=0.0), (), SETTINGS) == (0.0, 1.0)


def test_a_failed_search_without_a_proof_names_the_narrowest_instant(monkeypatch):
    import planners.ompl_planner as op
    import planners.solvability as so

    monkeypatch.setattr(so, "find_blocking", lambda *a, **k: ("", ""))
    monkeypatch.setattr(so, "narrowest_instant", lambda *a, **k: (6.0, 0.002))
    exc = op._why_no_path("no path found: RRTstar found no exact solution in 3 tree(s) (x)",
                          SlidingBox(), START, (), SETTINGS)
    assert isinstance(exc, NoPathError) and exc.proof == "region nearly closed"
    assert str(exc) == ("no path found: at t = 6.00 s the obstacles leave 0.2 % of the region "
                        "free (RRTstar found no exact solution in 3 tree(s) (x))")
    monkeypatch.setattr(so, "narrowest_instant", lambda *a, **k: (6.0, 0.5))
    assert op._why_no_path("no path found: y", SlidingBox(), START, (), SETTINGS).proof == ""
