"""The feasible region: where the UAV base may be so that the arm reaches its EE target.

For a 2-joint arm the set of EE positions relative to the body centre (the *workspace* W, in the
body frame) is the image of the joint-limit box under the forward kinematics. On each half of
the box split at a straight elbow (q_elbow = 0) the map is one-to-one, so W is the union of two
simple polygons traced by the images of the two half-boxes' borders (:class:`ArmWorkspace`).

With the body level (pitch 0: the hover attitude the plan flies near), the base at (x, z) reaches
the target p(t) when ``p(t) - (x, z)`` lies in W. So the region at time t is the target point
minus W, further limited to heights ``z >= z_min`` (:class:`FeasibleRegion`). Its signed margin
(positive inside, metres) comes from a signed-distance grid of W built once per arm.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import shapely
import shapely.affinity
import shapely.ops
from numpy.typing import ArrayLike, NDArray

from uavarm.errors import FeasibilityError, ModelError
from uavarm.targets import Target

if TYPE_CHECKING:  # the region travels to planning processes, which need no Pinocchio
    from uavarm.model import AerialManipulator


def _box_border(lo: NDArray, hi: NDArray, n: int) -> NDArray[np.float64]:
    """Closed walk (4n, 2) around the joint box [lo, hi], counter-clockwise in (q1, q2)."""
    s = np.linspace(0.0, 1.0, n, endpoint=False)
    (a1, a2), (b1, b2) = lo, hi
    return np.concatenate([
        np.stack((a1 + (b1 - a1) * s, np.full(n, a2)), axis=1),
        np.stack((np.full(n, b1), a2 + (b2 - a2) * s), axis=1),
        np.stack((b1 + (a1 - b1) * s, np.full(n, b2)), axis=1),
        np.stack((np.full(n, a1), b2 + (a2 - b2) * s), axis=1),
    ])


def _moment_limited(robot: AerialManipulator, r1: tuple[float, float], r2: tuple[float, float],
                    max_moment: float, n: int) -> list:
    """Polygons (body frame) of the EE over the configurations in the box r1 x r2 whose hover
    pitch moment stays within ``max_moment`` [N m] (the box must not contain a straight or
    folded elbow in its interior, so the kinematics is one-to-one on it)."""
    import contourpy

    pad1, pad2 = 0.02 * (r1[1] - r1[0]), 0.02 * (r2[1] - r2[0])
    q1 = np.linspace(r1[0] - pad1, r1[1] + pad1, n)
    q2 = np.linspace(r2[0] - pad2, r2[1] + pad2, n)
    Q1, Q2 = np.meshgrid(q1, q2, indexing="xy")
    moment = robot.hover_pitch_moment(np.stack([Q1, Q2], axis=-1))
    # margin of each constraint, scaled to radians so the contour is well conditioned
    scale = max(max_moment, 1e-9)
    margin = np.minimum.reduce([(max_moment - np.abs(moment)) / scale,
                                Q1 - r1[0], r1[1] - Q1, Q2 - r2[0], r2[1] - Q2])
    gen = contourpy.contour_generator(q1, q2, margin, fill_type=contourpy.FillType.OuterOffset)
    polys = []
    points, offsets = gen.filled(0.0, np.inf)
    for pts, offs in zip(points, offsets, strict=True):
        rings = [robot.ee_in_body_batch(pts[i:j]) for i, j in zip(offs[:-1], offs[1:],
                                                                   strict=True)]
        poly = shapely.make_valid(shapely.Polygon(rings[0], rings[1:]))
        if not poly.is_empty and poly.area > 0:
            polys.append(poly)
    return polys


def _sampled_workspace(robot: AerialManipulator, max_moment: float | None, samples: float,
                       cell: float) -> shapely.Geometry:
    """W of an arm of 1 or 3+ joints (body frame): the image of a joint grid of about
    ``samples`` configurations (those within ``max_moment`` [N m] of hover pitch moment, if
    given), rasterised on cells of ``cell`` [m], closed over the sampling's gaps and traced as
    the zero contour (contourpy). Accurate to about ``cell``."""
    import contourpy
    from scipy import ndimage

    lo, hi = robot.arm_lower, robot.arm_upper
    per = max(3, int(round(samples ** (1.0 / robot.n_arm))))
    axes = [np.linspace(a, b, per) for a, b in zip(lo, hi, strict=True)]
    # the first joint's values a block at a time, so memory stays near one block
    inner = np.stack(np.meshgrid(*axes[1:], indexing="ij"), axis=-1).reshape(-1, robot.n_arm - 1) \
        if robot.n_arm > 1 else np.zeros((1, 0))
    r = robot.reach + abs(robot.mount).max() + 2 * cell
    n_cells = int(math.ceil(2 * r / cell)) + 1
    hit = np.zeros((n_cells, n_cells), dtype=bool)
    block = max(1, 20_000 // len(inner))  # first-joint values per block: ~20,000 configurations
    for s in range(0, per, block):
        q1 = axes[0][s:s + block]
        q = np.column_stack((np.repeat(q1, len(inner)), np.tile(inner, (len(q1), 1))))
        if max_moment is not None:
            q = q[np.abs(robot.hover_pitch_moment(q)) <= max_moment]
        if not len(q):
            continue
        ij = np.floor((robot.ee_in_body_batch(q) + r) / cell).astype(int)
        hit[ij[:, 0], ij[:, 1]] = True
    if not hit.any():
        return shapely.Polygon()
    # neighbouring joint samples land up to (step x lever) apart: close gaps of that size
    gap = float(np.max((hi - lo) / (per - 1)) * robot.reach)
    k = max(1, int(math.ceil(gap / cell)))
    hit = ndimage.binary_closing(np.pad(hit, k), ndimage.generate_binary_structure(2, 1), k)[
        k:-k, k:-k]
    g = -r + cell * (np.arange(n_cells) + 0.5)
    # the grid keeps two empty cells round the reach, so every contour closes inside it
    gen = contourpy.contour_generator(g, g, hit.T.astype(float),
                                      fill_type=contourpy.FillType.OuterOffset)
    polys = []
    points, offsets = gen.filled(0.5, 2.0)
    for pts, offs in zip(points, offsets, strict=True):
        rings = [pts[i:j] for i, j in zip(offs[:-1], offs[1:], strict=True)]
        poly = shapely.make_valid(shapely.Polygon(rings[0], rings[1:]))
        if not poly.is_empty and poly.area > 0:
            polys.append(poly)
    return shapely.union_all(polys)


@dataclass(frozen=True, eq=False)
class ArmWorkspace:
    """EE positions reachable inside the joint limits, relative to the body centre (body frame).

    Attributes
    ----------
    polygon : shapely geometry
        W as a polygon (body frame, metres).
    grid_origin : ndarray (2,)
        Body-frame (x, z) [m] of the signed-distance grid's first cell.
    grid_step : float
        Grid spacing [m]; the signed distance is accurate to about this.
    sdf : ndarray (nx, nz)
        Signed distance to W's border [m], positive inside.
    """

    polygon: shapely.Geometry
    grid_origin: NDArray[np.float64]
    grid_step: float
    sdf: NDArray[np.float64]

    @classmethod
    def from_robot(cls, robot: AerialManipulator, border_points: int = 400,
                   grid_step: float = 0.0025, elbow: str = "any",
                   max_hover_moment: float | None = None,
                   joint_grid: int = 481, samples: float = 2e6,
                   raster: float = 0.005) -> ArmWorkspace:
        """Trace W from the robot's forward kinematics (its Pinocchio-derived arm geometry).

        ``elbow`` keeps one IK branch: ``"positive"`` (elbow angle >= 0), ``"negative"`` (<= 0)
        or ``"any"`` (both). A region traced with one branch lets the arm follow the target
        without passing through a straight elbow, the workspace's outer border.

        ``max_hover_moment`` [N m] keeps only the arm configurations whose weight the rotors
        can balance with that much pitch moment (:meth:`~uavarm.model.AerialManipulator.
        hover_pitch_moment`): the configurations are then a region of the joint box, traced as
        the zero contour of its margin on a ``joint_grid`` x ``joint_grid`` grid (contourpy)
        and mapped through the kinematics.

        An arm of 1 or 3 and more joints has no elbow branch to keep (``elbow`` is then
        ignored: its IK picks, along the trajectory, the configuration nearest the previous
        one); its W is the image of a grid of about ``samples`` joint configurations,
        rasterised on cells of ``raster`` [m] (:func:`_sampled_workspace`).

        Raises
        ------
        ModelError
            When its joint ranges span 2 pi or more, or nothing is left of W.
        """

        lo, hi = robot.arm_lower, robot.arm_upper
        if elbow not in ("any", "positive", "negative"):
            raise ModelError(f"elbow must be any, positive or negative, got {elbow!r}")
        if robot.n_arm != 2:
            polygon = _sampled_workspace(robot, max_hover_moment, samples, raster)
            if polygon.is_empty:
                raise ModelError(f"{robot.source}: no configuration keeps the arm's hover "
                                 f"moment within {max_hover_moment:.3g} N m")
            return cls._with_sdf(polygon, grid_step)
        if np.any(hi - lo >= 2 * math.pi):
            raise ModelError(f"{robot.source}: joint ranges of 2 pi or more are not supported by "
                             f"the feasible region")
        # split the elbow range where the arm is straight or folded: the map is one-to-one between
        cuts = [lo[1]] + [k * math.pi for k in range(-2, 3) if lo[1] < k * math.pi < hi[1]]
        cuts.append(hi[1])
        parts = []
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            if (elbow == "positive" and b <= 0.0) or (elbow == "negative" and a >= 0.0):
                continue
            if max_hover_moment is None:
                border = _box_border(np.array([lo[0], a]), np.array([hi[0], b]), border_points)
                parts.append(shapely.make_valid(shapely.Polygon(robot.ee_in_body_batch(border))))
            else:
                parts += _moment_limited(robot, (lo[0], hi[0]), (a, b), max_hover_moment,
                                         joint_grid)
        if not parts:
            if max_hover_moment is not None:
                raise ModelError(f"{robot.source}: no {elbow}-elbow configuration keeps the "
                                 f"arm's hover moment within {max_hover_moment:.3g} N m")
            raise ModelError(f"{robot.source}: the elbow's limits leave no {elbow} branch")
        return cls._with_sdf(shapely.union_all(parts), grid_step)

    @classmethod
    def _with_sdf(cls, polygon: shapely.Geometry, grid_step: float) -> ArmWorkspace:
        """W with its signed-distance grid of spacing ``grid_step`` [m]."""
        from scipy import ndimage

        xmin, zmin, xmax, zmax = polygon.bounds
        pad = 0.25
        origin = np.array([xmin - pad, zmin - pad])
        nx = int(math.ceil((xmax - xmin + 2 * pad) / grid_step)) + 1
        nz = int(math.ceil((zmax - zmin + 2 * pad) / grid_step)) + 1
        gx = origin[0] + grid_step * np.arange(nx)
        gz = origin[1] + grid_step * np.arange(nz)
        X, Z = np.meshgrid(gx, gz, indexing="ij")
        inside = shapely.contains_xy(polygon, X, Z)
        d_in = ndimage.distance_transform_edt(inside) * grid_step
        d_out = ndimage.distance_transform_edt(~inside) * grid_step
        sdf = np.where(inside, d_in - 0.5 * grid_step, -(d_out - 0.5 * grid_step))
        sdf.setflags(write=False)
        return cls(polygon, origin, float(grid_step), sdf)

    def signed_distance(self, d: ArrayLike) -> NDArray[np.float64]:
        """Signed distance [m] of body-frame points d (..., 2) to W's border, positive inside.

        Bilinear in the grid; points beyond the grid get the nearest edge value minus their
        distance to the grid (still a lower bound of how far out they are).
        """
        d = np.asarray(d, dtype=float)
        u = (d[..., 0] - self.grid_origin[0]) / self.grid_step
        w = (d[..., 1] - self.grid_origin[1]) / self.grid_step
        nx, nz = self.sdf.shape
        uc, wc = np.clip(u, 0, nx - 1.000001), np.clip(w, 0, nz - 1.000001)
        i, j = uc.astype(int), wc.astype(int)
        fu, fw = uc - i, wc - j
        s = self.sdf
        val = ((1 - fu) * (1 - fw) * s[i, j] + fu * (1 - fw) * s[i + 1, j]
               + (1 - fu) * fw * s[i, j + 1] + fu * fw * s[i + 1, j + 1])
        beyond = np.hypot(u - uc, w - wc) * self.grid_step
        return val - beyond

    def signed_distance_one(self, dx: float, dz: float) -> float:
        """Scalar :meth:`signed_distance` without numpy overhead (the planner's hot path)."""
        u = (dx - self.grid_origin[0]) / self.grid_step
        w = (dz - self.grid_origin[1]) / self.grid_step
        nx, nz = self.sdf.shape
        uc = min(max(u, 0.0), nx - 1.000001)
        wc = min(max(w, 0.0), nz - 1.000001)
        i, j = int(uc), int(wc)
        fu, fw = uc - i, wc - j
        s = self.sdf
        val = ((1 - fu) * (1 - fw) * s[i, j] + fu * (1 - fw) * s[i + 1, j]
               + (1 - fu) * fw * s[i, j + 1] + fu * fw * s[i + 1, j + 1])
        return float(val) - math.hypot(u - uc, w - wc) * self.grid_step


@dataclass(frozen=True, eq=False)
class FeasibleRegion:
    """Base positions (x, z) from which the arm reaches the EE target, at every time.

    Satisfies the :class:`planners.ompl_planner.Region` protocol (``bounds``, ``time_span``,
    ``contains``, ``margin``) and is picklable, so the planner can use it in a child process.

    Attributes
    ----------
    target : Target
        The EE target trajectory (world frame).
    workspace : ArmWorkspace
        The arm's reachable set relative to the body centre.
    z_min : float
        Lowest base height allowed [m] (ground clearance).
    erosion : float
        Safety margin [m] subtracted from the workspace's signed distance: the base keeps at
        least this far inside the reach limits.

    Raises
    ------
    FeasibilityError
        When some target sample cannot be reached from any base position above ``z_min``; the
        message names the sample, its time and position, and why.
    """

    target: Target
    workspace: ArmWorkspace
    z_min: float = 0.0
    erosion: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.erosion) and self.erosion >= 0.0):
            raise FeasibilityError(f"feasible region: erosion must be >= 0 m, got {self.erosion}")
        if not math.isfinite(self.z_min):
            raise FeasibilityError(f"feasible region: z_min must be finite, got {self.z_min}")
        object.__setattr__(self, "_t", self.target.t.tolist())
        object.__setattr__(self, "_px", self.target.p[:, 0].tolist())
        object.__setattr__(self, "_pz", self.target.p[:, 1].tolist())
        # highest base height from which each sample is reachable: target z minus the lowest W
        # point that is at least `erosion` inside
        ws = self.workspace
        inner = ws.polygon.buffer(-self.erosion) if self.erosion > 0 else ws.polygon
        if inner.is_empty:
            raise FeasibilityError(f"feasible region: erosion {self.erosion} m leaves nothing of "
                                   f"the arm's workspace (after its elbow branch and hover-"
                                   f"moment limits, area {ws.polygon.area:.4f} m^2)")
        # the grid-read margin may reach a few grid steps past the eroded polygon: pad its box
        pad = 2.0 * ws.grid_step
        ix0, iz0, ix1, iz1 = inner.bounds
        object.__setattr__(self, "_inner_bounds", (ix0 - pad, iz0 - pad, ix1 + pad, iz1 + pad))
        w_zmin = inner.bounds[1]
        top = self.target.p[:, 1] - w_zmin
        bad = np.flatnonzero(top < self.z_min)
        if bad.size:
            k = int(bad[0])
            raise FeasibilityError(
                f"target sample {k} at t = {self.target.t[k]:.3f} s, (x, z) = "
                f"({self.target.p[k, 0]:.3f}, {self.target.p[k, 1]:.3f}) m, cannot be reached: "
                f"the base would have to be at z <= {top[k]:.3f} m, below z_min = "
                f"{self.z_min} m ({bad.size} samples in all)")

    @classmethod
    def from_robot(cls, robot: AerialManipulator, target: Target, z_min: float = 0.0,
                   erosion: float = 0.0, elbow: str = "any",
                   moment_fraction: float | None = None) -> FeasibleRegion:
        """Region for ``robot``'s arm (see :meth:`ArmWorkspace.from_robot`) and ``target``.

        ``moment_fraction`` keeps the arm's hover pitch moment within that share of the rotors'
        budget (:meth:`~uavarm.model.AerialManipulator.hover_moment_budget`), leaving the rest
        for the dynamics; None: no moment limit.
        """
        limit = None if moment_fraction is None else moment_fraction * \
            robot.hover_moment_budget()
        ws = ArmWorkspace.from_robot(robot, elbow=elbow, max_hover_moment=limit)
        return cls(target, ws, z_min, erosion)

    # ------------------------------------------------------------------ the Region protocol
    @property
    def time_span(self) -> tuple[float, float]:
        """(t0, t1) [s] of the target."""
        return float(self.target.t[0]), float(self.target.t[-1])

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, zmin, zmax) [m] of a box holding the region at every time."""
        wx0, wz0, wx1, wz1 = self._inner_bounds
        p = self.target.p
        return (float(p[:, 0].min() - wx1), float(p[:, 0].max() - wx0),
                float(max(p[:, 1].min() - wz1, self.z_min)), float(p[:, 1].max() - wz0))

    def _target_at(self, t: float) -> tuple[float, float]:
        ts = self._t
        if t <= ts[0]:
            return self._px[0], self._pz[0]
        if t >= ts[-1]:
            return self._px[-1], self._pz[-1]
        k = bisect.bisect_right(ts, t) - 1
        f = (t - ts[k]) / (ts[k + 1] - ts[k])
        return (self._px[k] + f * (self._px[k + 1] - self._px[k]),
                self._pz[k] + f * (self._pz[k + 1] - self._pz[k]))

    def anchor(self, t: ArrayLike):
        """The region's moving frame: the target position at time(s) ``t`` [s] — a float pair
        for a scalar t, else an array (..., 2) [m]. The region is a fixed shape in this frame."""
        if np.ndim(t) == 0:
            return self._target_at(float(t))
        return self.target.position_at(t)

    @property
    def offset_bounds(self) -> tuple[float, float, float, float]:
        """(umin, umax, wmin, wmax) [m]: a box holding ``(x, z) - anchor(t)`` at every time
        (the bounds of the workspace shrunk by ``erosion``, so no planner sample is wasted on the
        eroded rim)."""
        wx0, wz0, wx1, wz1 = self._inner_bounds
        return (-wx1, -wx0, -wz1, -wz0)

    def margin(self, t: float, x: float, z: float) -> float:
        """Signed margin [m] of base position (x, z) at time t [s]: positive inside."""
        px, pz = self._target_at(float(t))
        m = self.workspace.signed_distance_one(px - x, pz - z) - self.erosion
        return min(m, z - self.z_min)

    def contains(self, t: float, x: float, z: float) -> bool:
        """Whether the arm reaches the target at time t [s] from base position (x, z) [m]."""
        return self.margin(t, x, z) > 0.0

    # ------------------------------------------------------------------ vectorised and plotting
    def margins(self, t: ArrayLike, xz: ArrayLike) -> NDArray[np.float64]:
        """Vectorised :meth:`margin` for times (...,) and base positions (..., 2)."""
        xz = np.asarray(xz, dtype=float)
        d = self.target.position_at(t) - xz
        return np.minimum(self.workspace.signed_distance(d) - self.erosion,
                          xz[..., 1] - self.z_min)

    def polygon(self, t: float) -> shapely.Geometry:
        """The region at time t as a shapely geometry (world frame, metres)."""
        px, pz = self._target_at(float(t))
        ws = self.workspace.polygon
        inner = ws.buffer(-self.erosion) if self.erosion > 0 else ws
        region = shapely.affinity.scale(inner, -1.0, -1.0, origin=(0.0, 0.0))
        region = shapely.affinity.translate(region, px, pz)
        x0, _, x1, z1 = region.bounds
        ground = shapely.box(x0 - 1.0, self.z_min, x1 + 1.0, z1 + 1.0)
        return region.intersection(ground)

    def outline(self, t: float) -> list[NDArray[np.float64]]:
        """Closed border rings (each (M, 2), world frame) of the region at time t, for plots."""
        geom = self.polygon(t)
        polys = list(geom.geoms) if hasattr(geom, "geoms") else [geom]
        rings = []
        for poly in polys:
            if poly.is_empty or poly.geom_type != "Polygon":
                continue
            rings.append(np.asarray(poly.exterior.coords))
            rings += [np.asarray(r.coords) for r in poly.interiors]
        return rings

    def sample(self, t: float, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
        """``n`` base positions (n, 2) [m] drawn uniformly from the region at time t."""
        geom = self.polygon(t)
        x0, z0, x1, z1 = geom.bounds
        out = np.empty((0, 2))
        shapely.prepare(geom)
        while len(out) < n:
            cand = rng.uniform((x0, z0), (x1, z1), size=(max(64, 2 * n), 2))
            keep = shapely.contains_xy(geom, cand[:, 0], cand[:, 1])
            out = np.vstack((out, cand[keep]))
        return out[:n]

    def best_position(self, t: float) -> NDArray[np.float64]:
        """The base position (2,) [m] deepest inside the region at time t (largest margin)."""
        geom = self.polygon(t)
        p = shapely.ops.polylabel(geom if geom.geom_type == "Polygon" else
                              max(geom.geoms, key=lambda g: g.area), tolerance=1e-3)
        return np.array([p.x, p.y])
