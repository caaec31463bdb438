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
from matplotlib.patches import Circle, FancyArrow, Polygon, Rectangle
from numpy.typing import NDArray

from uavarm.model import AerialManipulator

__all__ = ["COLORS", "SceneRenderer", "Snapshot", "arm_points", "draw_scene", "fit_view",
           "render_rgb"]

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


def _patch(ax: Axes, patch):
    """Add ``patch`` in data coordinates without autoscaling (the view sets the limits; the
    autoscale walk over a region's many vertices would cost more than the drawing)."""
    return ax.add_artist(patch)


def _line(ax: Axes, x, y, **kw) -> Line2D:
    """A line in data coordinates, added without autoscaling (see :func:`_patch`)."""
    return ax.add_artist(Line2D(x, y, **kw))


def draw_scene(ax: Axes, robot: AerialManipulator, snap: Snapshot, *,
               view: tuple[float, float, float, float] | None = None,
               thrust_scale: float = THRUST_SCALE, clock: bool = True,
               title: str | None = None) -> list:
    """Draw ``snap`` onto ``ax`` to scale (equal aspect) and return the artists added.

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
    q = np.asarray(snap.q, dtype=float)
    if q.shape != (robot.nq,):
        raise ValueError(f"snapshot q must have shape ({robot.nq},), got {q.shape}")
    if view is None:
        view = fit_view(q[:2], robot.reach + VIEW_PAD, 1.0)
    x0, x1, z0, z1 = _check_view(view)
    ax.set_xlim(x0, x1)
    ax.set_ylim(z0, z1)
    ax.set_aspect("equal", adjustable="box")
    out: list = []
    add = out.append

    for ring in _rings(snap.region):
        if len(ring) >= 3:
            add(_patch(ax, Polygon(ring, closed=True, fc=COLORS["region"], ec=COLORS["region"],
                                     alpha=0.12, lw=0.8, zorder=1)))
    for obs in snap.obstacles:
        c = obs.position(float(snap.t))
        if hasattr(obs, "radius"):
            patch = Circle(c, obs.radius, fc=COLORS["obstacle"], ec="none", alpha=0.8, zorder=2)
        else:
            w, h = obs.size
            patch = Rectangle((c[0] - w / 2, c[1] - h / 2), w, h, fc=COLORS["obstacle"],
                              ec="none", alpha=0.8, zorder=2)
        add(_patch(ax, patch))
    for key in ("target_trail", "ee_trail"):
        tr = getattr(snap, key)
        if tr is not None and len(tr) > 1:
            tr = np.asarray(tr, dtype=float)
            add(_line(ax, tr[:, 0], tr[:, 1], color=COLORS[key], lw=1.5, zorder=3))

    # body, rotor arms and rotors (body frame -> world)
    base = q[:3]
    r_arm = robot.thrust.rotor_arm
    hb = BODY_HALF_HEIGHT
    body = robot.body_to_world(base, [[-r_arm / 2, -hb], [r_arm / 2, -hb], [r_arm / 2, hb],
                                      [-r_arm / 2, hb]])
    add(_patch(ax, Polygon(body, closed=True, fc=COLORS["body"], ec="none", zorder=4)))
    arms = robot.body_to_world(base, [[-r_arm, 0.0], [r_arm, 0.0]])
    add(_line(ax, arms[:, 0], arms[:, 1], color=COLORS["rotor"], lw=2.5, zorder=4,
              solid_capstyle="butt"))
    up = robot.body_to_world((0.0, 0.0, base[2]), [0.0, 1.0])  # body z in the world
    for k, sx in enumerate((r_arm, -r_arm)):  # front (body +x), rear
        disc = robot.body_to_world(base, [[sx - ROTOR_HALF_SPAN, ROTOR_RISE],
                                          [sx + ROTOR_HALF_SPAN, ROTOR_RISE]])
        add(_line(ax, disc[:, 0], disc[:, 1], color=COLORS["rotor"], lw=3.0, zorder=4,
                  solid_capstyle="round"))
        mast = robot.body_to_world(base, [[sx, 0.0], [sx, ROTOR_RISE]])
        add(_line(ax, mast[:, 0], mast[:, 1], color=COLORS["rotor"], lw=1.5, zorder=4))
        if snap.thrusts is not None:
            f = float(np.asarray(snap.thrusts, dtype=float)[k])
            length = max(0.0, f) * thrust_scale
            if length > 1e-6:
                p = robot.body_to_world(base, [sx, ROTOR_RISE])
                add(_patch(ax, FancyArrow(p[0], p[1], up[0] * length, up[1] * length,
                                            width=0.02, head_width=0.06,
                                            head_length=min(0.05, 0.5 * length),
                                            length_includes_head=True, fc=COLORS["thrust"],
                                            ec="none", zorder=5)))

    # arm: body centre -> shoulder -> joints -> EE, from the model's kinematics
    pts = arm_points(robot, q)
    chain = np.vstack((base[:2], pts))
    add(_line(ax, chain[1:, 0], chain[1:, 1], color=COLORS["link"], lw=3.5, zorder=6,
              solid_capstyle="round"))
    add(_line(ax, chain[:2, 0], chain[:2, 1], color=COLORS["body"], lw=2.5, zorder=5))
    add(_line(ax, pts[:-1, 0], pts[:-1, 1], ls="none", marker="o", ms=5, mfc="white",
              mec=COLORS["joint"], mew=1.5, zorder=7))
    if snap.target is not None:
        tg = np.asarray(snap.target, dtype=float)
        add(_line(ax, [tg[0]], [tg[1]], ls="none", marker="x", ms=9, mew=2.0,
                  color=COLORS["target"], zorder=8))
    add(_line(ax, [pts[-1, 0]], [pts[-1, 1]], ls="none", marker="o", ms=7, mfc=COLORS["ee"],
              mec="none", zorder=9))
    if clock:
        add(ax.text(0.02, 0.97, f"t = {float(snap.t):5.2f} s", transform=ax.transAxes,
                    ha="left", va="top", fontsize=10, family="monospace", zorder=10))
    if title:
        add(ax.text(0.98, 0.97, title, transform=ax.transAxes, ha="right", va="top",
                    fontsize=10, zorder=10))
    return out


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
        self._artists: list = []
        self._draw_kw = draw_kw

    def rgb(self, snap: Snapshot) -> NDArray[np.uint8]:
        """The snapshot as an image (height, width, 3) uint8."""
        for a in self._artists:
            a.remove()
        view = self._fixed
        if view is None:
            view = fit_view(np.asarray(snap.q, dtype=float)[:2], self.robot.reach + VIEW_PAD,
                            self._aspect)
        self.view = view
        self._artists = draw_scene(self.ax, self.robot, snap, view=view, **self._draw_kw)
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
