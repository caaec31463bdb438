"""Feasible region: membership agrees with IK, margins, sampling, infeasible targets."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import shapely

from uavarm import targets
from uavarm.errors import FeasibilityError, UnreachableError
from uavarm.feasible import ArmWorkspace, FeasibleRegion
from uavarm.model import AerialManipulator
from uavarm.urdf_gen import VariantParameters, to_urdf

TARGET = targets.polyline([[0.0, 2.4], [1.2, 2.7], [2.4, 2.4]], 10.0, 0.05)


def _region(robot, **kw):
    return FeasibleRegion.from_robot(robot, TARGET, **kw)


def test_membership_agrees_with_ik_on_random_points(robot):
    """Every shipped variant (arm above or below): region contains b iff IK reaches p(t) - b."""
    reg = _region(robot, z_min=-10.0)
    # 2 joints: W's border traced exactly; 3+: a joint grid rasterised on 5 mm cells
    band = 3 * reg.workspace.grid_step if robot.n_arm == 2 else 0.015
    rng = np.random.default_rng(20)
    x0, x1, z0, z1 = reg.bounds
    checked = 0
    # the iterative IK of 3+ joints costs ~25 ms where it fails: fewer points there
    points = 3000 if robot.n_arm == 2 else 800
    for _ in range(points):
        t = rng.uniform(0.0, 10.0)
        b = rng.uniform([x0, z0], [x1, z1])
        m = reg.margin(t, *b)
        if abs(m) < band:
            continue  # the signed-distance grid is accurate to about one cell
        try:
            robot.ik(TARGET.position_at(t) - b)
            reachable = True
        except UnreachableError:
            reachable = False
        assert (m > 0) == reachable, (t, b, m)
        checked += 1
    assert checked > 0.83 * points


def test_margin_is_a_signed_distance(default_robot):
    reg = _region(default_robot, z_min=-10.0)
    rng = np.random.default_rng(21)
    w = reg.workspace.polygon
    for _ in range(200):
        d = rng.uniform([-1.2, -0.5], [1.2, 1.3])
        exact = w.boundary.distance(shapely.Point(*d))
        sign = 1 if w.contains(shapely.Point(*d)) else -1
        got = reg.workspace.signed_distance_one(*d)
        if sign > 0 or exact < 0.2:  # inside the grid: accurate to about a cell
            assert got == pytest.approx(sign * exact, abs=0.004)
        else:  # beyond the grid: still outside, and at least as far out as we say
            assert got <= -exact + 0.004 and got < 0
    # vectorised and scalar forms agree
    t = rng.uniform(0, 10, 50)
    xz = rng.uniform([-1, 1.3], [3, 3], (50, 2))
    scalar = [reg.margin(a, *b) for a, b in zip(t, xz, strict=True)]
    np.testing.assert_allclose(reg.margins(t, xz), scalar, atol=1e-12)


def test_z_min_and_erosion(default_robot):
    reg = _region(default_robot, z_min=1.8, erosion=0.05)
    assert reg.margin(0.0, 0.0, 1.7) == pytest.approx(-0.1)
    assert not reg.contains(0.0, 0.0, 1.7)
    loose = _region(default_robot, z_min=-10.0)
    b = (0.2, 1.9)
    assert reg.margin(3.0, *b) == pytest.approx(min(loose.margin(3.0, *b) - 0.05, 0.1))


def test_sampling_outline_and_best_position(default_robot):
    reg = _region(default_robot, z_min=0.5, erosion=0.03)
    rng = np.random.default_rng(22)
    pts = reg.sample(4.0, 200, rng)
    assert pts.shape == (200, 2)
    assert np.all(reg.margins(np.full(200, 4.0), pts) > -0.004)
    # same seed, same samples
    np.testing.assert_array_equal(pts, reg.sample(4.0, 200, np.random.default_rng(22)))
    best = reg.best_position(0.0)
    assert reg.margin(0.0, *best) > 0.25
    rings = reg.outline(0.0)
    assert rings and all(r.shape[1] == 2 for r in rings)
    # the region moves with the target: it is the t = 0 region translated
    shift = TARGET.position_at(5.0) - TARGET.position_at(0.0)
    assert reg.margin(5.0, *(best + shift)) == pytest.approx(reg.margin(0.0, *best), abs=1e-9)


def test_region_is_picklable(default_robot):
    reg = _region(default_robot)
    again = pickle.loads(pickle.dumps(reg))
    assert again.margin(2.0, 0.5, 1.9) == reg.margin(2.0, 0.5, 1.9)


def test_unreachable_sample_is_named(default_robot):
    low = targets.line([0.0, 2.4], [2.0, 0.2], 4.0, 0.5)
    with pytest.raises(FeasibilityError, match=r"target sample \d+ at t = .* below z_min"):
        FeasibleRegion.from_robot(default_robot, low, z_min=0.5)


@pytest.mark.parametrize("n", [1, 3, 4])
def test_sampled_workspace_holds_every_configuration_and_nothing_beyond_reach(n):
    """Arms of 1, 3 and 4 joints: every EE position of random configurations (within the hover
    moment limit) is inside W up to the raster's accuracy; nothing beyond the reach is."""
    p = VariantParameters(link_lengths=(0.4, 0.3, 0.2, 0.1)[:n],
                          link_masses=(0.2, 0.15, 0.1, 0.05)[:n],
                          joint_lower=(-1, -1, -1, -1)[:n], joint_upper=(1, 1, 1, 1)[:n],
                          effort_limits=(6, 3, 2, 1)[:n], velocity_limits=(5, 5, 5, 5)[:n])
    r = AerialManipulator.from_xml(to_urdf(p))
    limit = 0.5 * r.hover_moment_budget()
    ws = ArmWorkspace.from_robot(r, max_hover_moment=limit)
    rng = np.random.default_rng(22)
    q = rng.uniform(r.arm_lower, r.arm_upper, size=(4000, n))
    held = np.abs(r.hover_pitch_moment(q)) <= limit
    q = q[held]
    assert len(q) > 500
    assert ws.signed_distance(r.ee_in_body_batch(q)).min() > -0.01  # [m] about two cells
    ang = rng.uniform(0, 2 * np.pi, 500)
    beyond = r.mount + (r.reach + 0.02) * np.column_stack((np.cos(ang), np.sin(ang)))
    assert ws.signed_distance(beyond).max() < 0.0
    # where the moment limit removes configurations, W without it is larger
    if not held.all():
        assert ArmWorkspace.from_robot(r).polygon.area > ws.polygon.area


@pytest.mark.parametrize("elbow", ["positive", "negative"])
def test_one_branch_region_agrees_with_that_branch(default_robot, elbow):
    reg = FeasibleRegion.from_robot(default_robot, TARGET, z_min=-10.0, elbow=elbow)
    sign = 1.0 if elbow == "positive" else -1.0
    rng = np.random.default_rng(23)
    x0, x1, z0, z1 = reg.bounds
    checked = 0
    for _ in range(2000):
        t = rng.uniform(0.0, 10.0)
        b = rng.uniform([x0, z0], [x1, z1])
        m = reg.margin(t, *b)
        if abs(m) < 3 * reg.workspace.grid_step:
            continue
        sols = default_robot.ik_solutions(TARGET.position_at(t) - b)
        assert (m > 0) == any(sign * q[1] >= 0.0 for q in sols), (t, b, m)
        checked += 1
    assert checked > 1500
    both = FeasibleRegion.from_robot(default_robot, TARGET, z_min=-10.0)
    assert reg.workspace.polygon.area < both.workspace.polygon.area


@pytest.mark.parametrize("variant", ["quadrotor_2link", "quadrotor_2link_heavy"])
def test_moment_limited_region_keeps_the_arm_within_the_rotor_budget(variant):
    from uavarm.robots import load_robot

    robot = load_robot(variant)
    limit = 0.6 * robot.hover_moment_budget()
    reg = FeasibleRegion.from_robot(robot, TARGET, z_min=-10.0, elbow="positive",
                                    moment_fraction=0.6)
    free = FeasibleRegion.from_robot(robot, TARGET, z_min=-10.0, elbow="positive")
    assert reg.workspace.polygon.area < free.workspace.polygon.area
    rng = np.random.default_rng(24)
    for t in (0.0, 5.0):
        for b in reg.sample(t, 200, rng):
            if reg.margin(t, *b) < 0.01:
                continue  # within the grid's accuracy of the border
            q = robot.ik(TARGET.position_at(t), base=(b[0], b[1], 0.0), branch="positive")
            assert abs(robot.hover_pitch_moment(q)) <= limit + 0.02 * limit


def test_offset_box_is_the_eroded_workspace_box_and_holds_the_region(default_robot):
    reg = _region(default_robot, z_min=-10.0, erosion=0.1)
    umin, umax, wmin, wmax = reg.offset_bounds
    wx0, wz0, wx1, wz1 = reg.workspace.polygon.bounds
    # about the erosion tighter on every side than the workspace's box (which it used to be)
    for tight, loose in ((umin, -wx1), (wmin, -wz1)):
        assert tight - loose == pytest.approx(0.1, abs=0.01)
    for tight, loose in ((umax, -wx0), (wmax, -wz0)):
        assert loose - tight == pytest.approx(0.1, abs=0.01)
    # and no base position of the region is outside it (a grid over the old box)
    u, w = np.meshgrid(np.linspace(-wx1, -wx0, 161), np.linspace(-wz1, -wz0, 161))
    off = np.column_stack([u.ravel(), w.ravel()])
    for t in (0.0, 5.0):
        inside = off[reg.margins(np.full(len(off), t), off + reg.anchor(t)) > 0.0]
        assert inside.size and np.all((inside >= (umin, wmin)) & (inside <= (umax, wmax)))
