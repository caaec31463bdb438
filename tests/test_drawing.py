"""The drawing layer: the picture lands where the model says, changes with the state, and is the
same for the same snapshot."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.colors import to_rgb

from planners.obstacles import CircleObstacle
from uavarm.drawing import COLORS, SceneRenderer, Snapshot, arm_points, draw_scene, render_rgb

VIEW = (-1.0, 3.0, 0.0, 3.0)  # [m]


def _pixels(img: np.ndarray, color: str, tol: float = 0.0) -> np.ndarray:
    """(k, 2) (column, row) of the pixels within ``tol`` (0-255 units) of ``color``."""
    rgb = np.round(np.array(to_rgb(color)) * 255)
    rows, cols = np.nonzero(np.abs(img.astype(float) - rgb).max(axis=-1) <= tol)
    return np.column_stack((cols, rows)).astype(float)


def _snap(robot, q, **kw) -> Snapshot:
    return Snapshot(t=1.25, q=q, **kw)


def _q(robot, base=(1.0, 1.2, 0.15)):
    rng = np.random.default_rng(3)
    return robot.configuration(base, rng.uniform(robot.arm_lower, robot.arm_upper) * 0.6)


def test_ee_marker_lands_at_the_models_ee(robot):
    """Every shipped variant (2 and 3 joints): the EE disc's centre is the pixel that
    Pinocchio's EE frame placement maps to, within 1.5 px."""
    q = _q(robot)
    ren = SceneRenderer(robot, 480, 360, view=VIEW)
    img = ren.rgb(_snap(robot, q))
    assert img.shape == (360, 480, 3) and img.dtype == np.uint8
    px = _pixels(img, COLORS["ee"])
    assert len(px) > 10
    want = np.array(ren.to_pixel(robot.ee_position(q)))
    assert np.linalg.norm(px.mean(axis=0) + 0.5 - want) < 1.5  # Agg snaps markers to pixels
    np.testing.assert_allclose(arm_points(robot, q)[-1], robot.ee_position(q), atol=1e-12)


def test_same_snapshot_same_image_and_q_changes_it(default_robot):
    r = default_robot
    q = _q(r)
    snap = _snap(r, q, thrusts=np.array([7.0, 8.0]), target=np.array([1.4, 2.5]),
                 ee_trail=np.array([[1.0, 2.0], [1.1, 2.1], [1.2, 2.2]]),
                 obstacles=(CircleObstacle((1.5, 0.8), 0.25, (0.2, 0.0)),),
                 region=np.array([[0.0, 1.0], [2.0, 1.0], [2.0, 2.0], [0.0, 2.0]]))
    a = render_rgb(r, snap, view=VIEW)
    ren = SceneRenderer(r, 480, 360, view=VIEW)
    ren.rgb(_snap(r, r.configuration((0.0, 1.0, 0.0))))  # a different frame first
    b = ren.rgb(snap)
    assert np.array_equal(a, b)
    q2 = q.copy()
    q2[3] += 0.3
    c = ren.rgb(Snapshot(**{**snap.__dict__, "q": q2}))
    assert not np.array_equal(b, c)
    # the obstacle moves with t: a later frame differs too
    d = ren.rgb(Snapshot(**{**snap.__dict__, "t": 3.0}))
    assert not np.array_equal(b, d)


def test_thrust_arrows_grow_with_the_thrust(default_robot):
    r = default_robot
    q = r.configuration((1.0, 1.2, 0.0), (0.0, 0.0))
    ren = SceneRenderer(r, 480, 360, view=VIEW)
    none = len(_pixels(ren.rgb(_snap(r, q)), COLORS["thrust"], 40))
    low = _pixels(ren.rgb(_snap(r, q, thrusts=np.array([5.0, 5.0]))), COLORS["thrust"], 40)
    high = _pixels(ren.rgb(_snap(r, q, thrusts=np.array([5.0, 15.0]))), COLORS["thrust"], 40)
    assert none == 0 and len(high) > len(low) > 0
    # the rear pair (body -x, left on the image at zero pitch) got the larger thrust: its arrow
    # reaches higher (smaller row) than the front one's
    mid = ren.to_pixel(q[:2])[0]
    rear, front = high[high[:, 0] < mid], high[high[:, 0] > mid]
    assert rear[:, 1].min() < front[:, 1].min() - 10


def test_region_and_obstacles_fill_where_they_are(default_robot):
    """The region's polygon is filled inside and only there; an obstacle is drawn where it is at
    the snapshot's time."""
    r = default_robot
    q = r.configuration((2.5, 0.3, 0.0), (0.0, 0.0))
    ring = np.array([[0.0, 1.0], [2.0, 1.0], [2.0, 2.0], [0.0, 2.0]])
    obs = CircleObstacle((-0.5, 0.5), 0.2, (1.0, 0.0))  # at x = 0.5 when t = 1
    ren = SceneRenderer(r, 480, 360, view=VIEW)
    img = ren.rgb(Snapshot(1.0, q, region=ring, obstacles=(obs,)))

    def px(x, z):
        c, row = ren.to_pixel((x, z))
        return img[int(row), int(c)]

    white = np.array([255, 255, 255])
    for inside in ((0.2, 1.8), (1.8, 1.2), (1.0, 1.5)):
        assert not np.array_equal(px(*inside), white), inside
    for outside in ((-0.5, 1.5), (1.0, 2.3), (2.3, 1.5)):
        assert np.array_equal(px(*outside), white), outside
    grey = np.round(np.array(to_rgb(COLORS["obstacle"])) * 255)
    assert np.abs(px(0.5, 0.5) - (0.8 * grey + 0.2 * 255)).max() < 3  # alpha 0.8 on white
    assert np.array_equal(px(-0.5, 0.5), white)  # where it was at t = 0


def test_draw_scene_on_given_axes_returns_its_artists(default_robot):
    from matplotlib.figure import Figure

    fig = Figure()
    ax = fig.add_subplot()
    arts = draw_scene(ax, default_robot, _snap(default_robot, _q(default_robot)), view=VIEW)
    assert arts and all(a.axes is ax for a in arts)
    assert ax.get_xlim() == (-1.0, 3.0)


def test_bad_configuration_and_view_are_refused(default_robot):
    r = default_robot
    with pytest.raises(ValueError, match="shape"):
        render_rgb(r, Snapshot(0.0, np.zeros(r.nq + 1)))
    with pytest.raises(ValueError, match="view"):
        render_rgb(r, Snapshot(0.0, np.zeros(r.nq)), view=(1.0, 0.0, 0.0, 1.0))
