"""The robot at one instant, drawn to scale in the world frame: the one drawing layer.

:func:`draw_scene` draws a :class:`Snapshot` (the vehicle's configuration, its rotor thrusts,
the EE target, trails, obstacles, the feasible region's slice and a clock) onto a given
matplotlib ``Axes`` and returns the artists it added. :class:`SceneRenderer` keeps one figure on
a matplotlib Agg canvas and turns snapshots into RGB arrays; :func:`render_rgb` is its one-shot
wrapper. Animations (``uavarm animate``), the report's videos and an environment's
``render()`` all draw with these functions, from recorded states only.

Pure drawing: no file I/O, no simulation, no pyplot and no global backend switch. Link and joint
positions come from the planar geometry the robot model reads from its URDF through Pinocchio,
so any planar arm is drawn, whatever its number of joints.

World frame: x forward [m], z up [m]; pitch rotates the body about +y (a positive pitch tilts
the thrust toward +x). The front rotor pair is at body +x, the rear one at body -x.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, FancyArrow, PathPatch, Polygon, Rectangle
from matplotlib.path import Path
from matplotlib.text import Text
from numpy.typing import NDArray

from uavarm.model import AerialManipulator

__all__ = ["COLORS", "SceneArtists", "SceneRenderer", "Snapshot", "arm_points", "draw_scene",
           "fit_view", "render_rgb"]

THRUST_SCALE = 0.02  # [m/N] arrow length per newton of rotor thrust (15 N -> 0.3 m)
BODY_HALF_HEIGHT = 0.04  # [m] half the drawn body's height
ROTOR_HALF_SPAN = 0.07  # [m] half the drawn rotor disc's width (seen edge-on)
ROTOR_RISE = 0.03  # [m] rotor disc above the rotor arm
VIEW_PAD = 0.5  # [m] room around the arm's reach in the default view

#: The colours of the scene's parts (the tests look for the EE's exact colour).
COLORS = {
    "body": "#1f3b73", "rotor": "#4a4a4a", "thrust": "#d62728", "link": "#ff7f0e",
    "joint": "#222222", "ee": "#9400d3", "target": "#2ca02c", "ee_trail": "#b57edc",
    "target_trail": "#98df8a", "obstacle": "#7f7f7f", "region": "#2ca02c",
}


@dataclass(frozen=True)
class Snapshot:
    """One instant of a run, world frame, SI units.

    Attributes
    ----------
    t
        [s] time shown by the clock.
    q
        (robot.nq,) full configuration: base x [m], z [m], pitch [rad], arm angles [rad].
    thrusts
        (2,) [N] front and rear rotor-pair thrusts, or None (no arrows).
    target
        (2,) [m] EE target (x, z), or None.
    ee_trail, target_trail
        (k, 2) [m] recent EE and target positions, oldest first, or None.
    obstacles
        Obstacles (:class:`planners.obstacles.CircleObstacle` or ``BoxObstacle``), drawn where
        they are at ``t``.
    region
        (m, 2) [m] the feasible region's slice at ``t`` as a polygon (or a sequence of such
        rings), or None.
    """

    t: float
    q: NDArray
    thrusts: NDArray | None = None
    target: NDArray | None = None
    ee_trail: NDArray | None = None
    target_trail: NDArray | None = None
    obstacles: tuple = ()
    region: NDArray | None = None


def arm_points(robot: AerialManipulator, q: NDArray) -> NDArray[np.float64]:
    """(n_arm + 1, 2) [m] world (x, z) of each arm joint, then the EE, for configuration ``q``.

    From the planar geometry the model reads from Pinocchio at load (shoulder point, link
    vectors, axis signs), as :meth:`AerialManipulator.ee_in_body_batch` does; no ``pin.Data``
    is shared or kept (a test holds the EE to Pinocchio's frame placement).
    """
    q = np.asarray(q, dtype=float)
    phi = np.cumsum(q[3:] * robot.arm_axis_signs)
    pts = [np.asarray(robot.mount, dtype=float)]
    for k in range(robot.n_arm):
        c, s = math.cos(phi[k]), math.sin(phi[k])
        lx, lz = robot.link_vectors[k]
        pts.append(pts[-1] + (c * lx + s * lz, -s * lx + c * lz))
    return robot.body_to_world(q[:3], np.array(pts))


def fit_view(center: Sequence[float], half_width: float, aspect: float
             ) -> tuple[float, float, float, float]:
    """A view ``(x_min, x_max, z_min, z_max)`` [m] around ``center`` whose width over height is
    ``aspect`` and that holds a square of half side ``half_width``."""
    hw, hh = (half_width * aspect, half_width) if aspect >= 1 else \
        (half_width, half_width / aspect)
    return (center[0] - hw, center[0] + hw, center[1] - hh, center[1] + hh)


def _match_aspect(view: Sequence[float], aspect: float) -> tuple[float, float, float, float]:
    """Grow ``view`` along one axis so that its width over height is ``aspect`` (to scale)."""
    x0, x1, z0, z1 = (float(v) for v in view)
    w, h = x1 - x0, z1 - z0
    if w / h < aspect:
        d = (aspect * h - w) / 2
        x0, x1 = x0 - d, x1 + d
    else:
        d = (w / aspect - h) / 2
        z0, z1 = z0 - d, z1 + d
    return (x0, x1, z0, z1)


def _check_view(view) -> tuple[float, float, float, float]:
    v = tuple(float(a) for a in view)
    if len(v) != 4 or not all(map(math.isfinite, v)) or not (v[0] < v[1] and v[2] < v[3]):
        raise ValueError(f"view must be (x_min, x_max, z_min, z_max) with min < max, got {view!r}")
    return v


def _rings(region) -> list[NDArray]:
    if region is None:
        return []
    if isinstance(region, np.ndarray) and region.ndim == 2:
        return [region]
    return [np.asarray(r, dtype=float) for r in region]


def _outline_path(rings) -> Path:
    """One compound path of the region's rings (holes included), or an empty one."""
    rings = [r for r in _rings(rings) if len(r) >= 3]
    if not rings:
        return Path(np.zeros((1, 2)))
    # closed=True takes the last vertex for the closing code: repeat the first one there
    return Path.make_compound_path(*(Path(np.vstack((r, r[:1])), closed=True)
                                     for r in (np.asarray(r, dtype=float) for r in rings)))


class SceneArtists:
    """The artists of one scene on ``ax``, made once and moved to each :class:`Snapshot` by
    :meth:`update` (an animation or a renderer makes no new artist per frame).

    They are added without autoscaling: the view sets the limits (the autoscale walk over a
    region's many vertices would cost more than the drawing). Parameters as for
    :func:`draw_scene`.
    """

    def __init__(self, ax: Axes, robot: AerialManipulator, *,
                 thrust_scale: float = THRUST_SCALE, clock: bool = True) -> None:
        self.ax, self.robot, self.thrust_scale = ax, robot, float(thrust_scale)
        add = ax.add_artist
        C = COLORS

        def line(**kw) -> Line2D:
            return add(Line2D([], [], **kw))

        self.region = add(PathPatch(Path(np.zeros((1, 2))), fc=C["region"], ec=C["region"],
                                    alpha=0.12, lw=0.8, zorder=1))
        self.obstacles: list = []
        self._obstacle_kinds: tuple = ()
        self.target_trail = line(color=C["target_trail"], lw=1.5, zorder=3)
        self.ee_trail = line(color=C["ee_trail"], lw=1.5, zorder=3)
        self.body = add(Polygon(np.zeros((4, 2)), closed=True, fc=C["body"], ec="none",
                                zorder=4))
        self.rotor_arms = line(color=C["rotor"], lw=2.5, zorder=4, solid_capstyle="butt")
        self.discs = [line(color=C["rotor"], lw=3.0, zorder=4, solid_capstyle="round")
                      for _ in range(2)]
        self.masts = [line(color=C["rotor"], lw=1.5, zorder=4) for _ in range(2)]
        self.arrows = [add(FancyArrow(0.0, 0.0, 0.0, 1e-3, width=0.02, head_width=0.06,
                                      head_length=1e-3, length_includes_head=True,
                                      fc=C["thrust"], ec="none", zorder=5))
                       for _ in range(2)]
        self.links = line(color=C["link"], lw=3.5, zorder=6, solid_capstyle="round")
        self.mount = line(color=C["body"], lw=2.5, zorder=5)
        self.joints = line(ls="none", marker="o", ms=5, mfc="white", mec=C["joint"], mew=1.5,
                           zorder=7)
        self.target = line(ls="none", marker="x", ms=9, mew=2.0, color=C["target"], zorder=8)
        self.ee = line(ls="none", marker="o", ms=7, mfc=C["ee"], mec="none", zorder=9)
        self.clock = add(Text(0.02, 0.97, "", transform=ax.transAxes, ha="left", va="top",
                              fontsize=10, family="monospace", zorder=10)) if clock else None
        self.title = add(Text(0.98, 0.97, "", transform=ax.transAxes, ha="right", va="top",
                              fontsize=10, zorder=10))

    def _set_obstacles(self, obstacles: tuple, t: float) -> None:
        kinds = tuple(hasattr(o, "radius") for o in obstacles)
        if kinds != self._obstacle_kinds:  # new obstacles: new patches
            for p in self.obstacles:
                p.remove()
            self.obstacles = [
                self.ax.add_artist(Circle((0, 0), 1.0, fc=COLORS["obstacle"], ec="none",
                                          alpha=0.8, zorder=2) if circle else
                                   Rectangle((0, 0), 1.0, 1.0, fc=COLORS["obstacle"],
                                             ec="none", alpha=0.8, zorder=2))
                for circle in kinds]
            self._obstacle_kinds = kinds
        for obs, patch in zip(obstacles, self.obstacles, strict=True):
            c = obs.position(t)
            if hasattr(obs, "radius"):
                patch.set_center(c)
                patch.set_radius(obs.radius)
            else:
                w, h = obs.size
                patch.set_xy((c[0] - w / 2, c[1] - h / 2))
                patch.set_width(w)
                patch.set_height(h)

    def update(self, snap: Snapshot, *, view: tuple[float, float, float, float] | None = None,
               title: str | None = None) -> list:
        """Move every artist to ``snap`` and set the view; returns the artists.

        Raises
        ------
        ValueError
            For a configuration of the wrong length or a malformed view.
        """
        robot, ax = self.robot, self.ax
        q = np.asarray(snap.q, dtype=float)
        if q.shape != (robot.nq,):
            raise ValueError(f"snapshot q must have shape ({robot.nq},), got {q.shape}")
        if view is None:
            view = fit_view(q[:2], robot.reach + VIEW_PAD, 1.0)
        x0, x1, z0, z1 = _check_view(view)
        ax.set_xlim(x0, x1)
        ax.set_ylim(z0, z1)
        ax.set_aspect("equal", adjustable="box")

        self.region.set_path(_outline_path(snap.region))
        self._set_obstacles(tuple(snap.obstacles), float(snap.t))
        for art, tr in ((self.target_trail, snap.target_trail), (self.ee_trail, snap.ee_trail)):
            tr = np.zeros((0, 2)) if tr is None or len(tr) < 2 else np.asarray(tr, dtype=float)
            art.set_data(tr[:, 0], tr[:, 1])

        # body, rotor arms and rotors (body frame -> world)
        base = q[:3]
        r_arm = robot.thrust.rotor_arm
        hb = BODY_HALF_HEIGHT
        self.body.set_xy(robot.body_to_world(base, [[-r_arm / 2, -hb], [r_arm / 2, -hb],
                                                    [r_arm / 2, hb], [-r_arm / 2, hb]]))
        arms = robot.body_to_world(base, [[-r_arm, 0.0], [r_arm, 0.0]])
        self.rotor_arms.set_data(arms[:, 0], arms[:, 1])
        up = robot.body_to_world((0.0, 0.0, base[2]), [0.0, 1.0])  # body z in the world
        thrusts = None if snap.thrusts is None else np.asarray(snap.thrusts, dtype=float)
        for k, sx in enumerate((r_arm, -r_arm)):  # front (body +x), rear
            disc = robot.body_to_world(base, [[sx - ROTOR_HALF_SPAN, ROTOR_RISE],
                                              [sx + ROTOR_HALF_SPAN, ROTOR_RISE]])
            self.discs[k].set_data(disc[:, 0], disc[:, 1])
            mast = robot.body_to_world(base, [[sx, 0.0], [sx, ROTOR_RISE]])
            self.masts[k].set_data(mast[:, 0], mast[:, 1])
            length = 0.0 if thrusts is None else max(0.0, float(thrusts[k])) * self.thrust_scale
            arrow = self.arrows[k]
            arrow.set_visible(length > 1e-6)
            if length > 1e-6:
                p = robot.body_to_world(base, [sx, ROTOR_RISE])
                arrow.set_data(x=p[0], y=p[1], dx=up[0] * length, dy=up[1] * length,
                               head_length=min(0.05, 0.5 * length))

        # arm: body centre -> shoulder -> joints -> EE, from the model's geometry
        pts = arm_points(robot, q)
        self.links.set_data(pts[:, 0], pts[:, 1])
        self.mount.set_data([base[0], pts[0, 0]], [base[1], pts[0, 1]])
        self.joints.set_data(pts[:-1, 0], pts[:-1, 1])
        if snap.target is not None:
            tg = np.asarray(snap.target, dtype=float)
            self.target.set_data([tg[0]], [tg[1]])
        else:
            self.target.set_data([], [])
        self.ee.set_data([pts[-1, 0]], [pts[-1, 1]])
        if self.clock is not None:
            self.clock.set_text(f"t = {float(snap.t):5.2f} s")
        self.title.set_text(title or "")
        return self.artists

    @property
    def artists(self) -> list:
        """Every artist of the scene."""
        out = [self.region, *self.obstacles, self.target_trail, self.ee_trail, self.body,
               self.rotor_arms, *self.discs, *self.masts, *self.arrows, self.links, self.mount,
               self.joints, self.target, self.ee, self.title]
        return out + ([self.clock] if self.clock is not None else [])

    def remove(self) -> None:
        """Take every artist off the axes."""
        for a in self.artists:
            a.remove()


def draw_scene(ax: Axes, robot: AerialManipulator, snap: Snapshot, *,
               view: tuple[float, float, float, float] | None = None,
               thrust_scale: float = THRUST_SCALE, clock: bool = True,
               title: str | None = None) -> list:
    """Draw ``snap`` onto ``ax`` to scale (equal aspect) and return the artists added.

    For many frames on the same axes keep a :class:`SceneArtists` and move it with its
    ``update`` method (what this function does once).

    Parameters
    ----------
    ax
        The axes to draw on; its limits are set to ``view``.
    robot
        The robot the configuration belongs to.
    snap
        What to draw.
    view
        ``(x_min, x_max, z_min, z_max)`` [m]; default: a square around the body that holds the
        arm's reach plus :data:`VIEW_PAD`.
    thrust_scale
        [m/N] arrow length per newton.
    clock
        Write ``t = ... s`` in the top-left corner.
    title
        Optional label in the top-right corner (a controller's name, say).

    Raises
    ------
    ValueError
        For a configuration of the wrong length or a malformed view.
    """
    scene = SceneArtists(ax, robot, thrust_scale=thrust_scale, clock=clock)
    try:
        return scene.update(snap, view=view, title=title)
    except ValueError:
        scene.remove()
        raise


class SceneRenderer:
    """Snapshots -> RGB arrays on one reused matplotlib Agg figure.

    The axes fill the canvas, without ticks; the view is grown along one axis to the canvas's
    aspect ratio, so that a metre is as many pixels across as up (:attr:`view` is the one used,
    :meth:`to_pixel` maps world points to pixel coordinates).

    Parameters
    ----------
    robot
        The robot drawn.
    width, height
        [px] image size.
    view
        ``(x_min, x_max, z_min, z_max)`` [m] kept for every frame; default: each frame's own
        square around the body (see :func:`draw_scene`).
    """

    def __init__(self, robot: AerialManipulator, width: int = 480, height: int = 360,
                 view: tuple[float, float, float, float] | None = None, **draw_kw) -> None:
        for name, v in (("width", width), ("height", height)):
            if isinstance(v, bool) or not isinstance(v, int) or not 16 <= v <= 4096:
                raise ValueError(f"{name} must be an integer in [16, 4096] px, got {v!r}")
        self.robot = robot
        self.width, self.height = width, height
        self._aspect = width / height
        self._fixed = None if view is None else _match_aspect(_check_view(view), self._aspect)
        self.view = self._fixed
        dpi = 100
        self.figure = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.figure)
        self.ax = self.figure.add_axes((0.0, 0.0, 1.0, 1.0))
        self.ax.set_axis_off()
        self.ax.set_facecolor("white")
        self.scene = SceneArtists(self.ax, robot, **draw_kw)

    def rgb(self, snap: Snapshot) -> NDArray[np.uint8]:
        """The snapshot as an image (height, width, 3) uint8."""
        view = self._fixed
        if view is None:
            view = fit_view(np.asarray(snap.q, dtype=float)[:2], self.robot.reach + VIEW_PAD,
                            self._aspect)
        self.view = view
        self.scene.update(snap, view=view)
        self.ax.set_position((0.0, 0.0, 1.0, 1.0))
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()

    def to_pixel(self, xz: Sequence[float]) -> tuple[float, float]:
        """(column, row) [px] of world point ``xz`` in the last image (row 0 at the top)."""
        x0, x1, z0, z1 = self.view
        return ((xz[0] - x0) / (x1 - x0) * self.width, (z1 - xz[1]) / (z1 - z0) * self.height)


def render_rgb(robot: AerialManipulator, snap: Snapshot, *, width: int = 480, height: int = 360,
               view: tuple[float, float, float, float] | None = None) -> NDArray[np.uint8]:
    """The snapshot as an RGB image (height, width, 3) uint8 on a matplotlib Agg canvas.

    Deterministic: the same snapshot gives the same array. For many frames keep a
    :class:`SceneRenderer` (one figure reused) rather than calling this in a loop.
    """
    return SceneRenderer(robot, width, height, view).rgb(snap)
