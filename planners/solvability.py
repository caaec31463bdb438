"""Is a planning problem solvable? Proofs of infeasibility and witness paths, without OMPL.

A problem (a region, a start, obstacles and :class:`~planners.ompl_planner.PlannerSettings`)
has a solution when some waypoint path from the start at ``t0`` to any point at ``t1`` passes
:func:`~planners.ompl_planner.evaluate_path`, the dense re-check every plan of
:func:`~planners.ompl_planner.plan` must pass. :func:`certify` decides this for a benchmark,
independently of the sampling planner under test:

1. **blocked** (a proof, no solution exists):

   * ``"start outside region"`` / ``"start in collision"``: the start state is invalid;
   * ``"start ttc"``: no velocity of at most ``vmax`` (sampled on a polar grid) gives the start
     a TTC of at least ``ttc_min``, which the first motion must have at its first sub-step;
   * ``"region closed"``: at some time no point of the region is clear of the obstacles
     (checked on a grid with the 1-Lipschitz bound of signed distances, so a free set thinner
     than the grid is not missed);
   * ``"unreachable"``: the set of positions the UAV can be at, over-approximated by growing
     the possibly-free grid cells by ``vmax * dt`` each time step, becomes empty (an obstacle
     faster than the UAV, or a region that moves away).

2. **witness** (a proof, a solution exists): a deterministic layered search over a grid in
   space-time (straight world-frame motions between grid points a fixed time step apart, each
   checked with the same sub-steps as :func:`~planners.ompl_planner.evaluate_motion`) reaches
   ``t1``, and the path it found passes :func:`~planners.ompl_planner.evaluate_path`.

3. **undecided**: neither (the grid search is not complete: a solution may need finer moves).

Both grids are coarse on purpose (a benchmark certifies dozens of problems); the proofs do
not depend on their resolution, only the chance of a decision does.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from planners.ttc import min_ttc
from planners.validity import (
    Obstacle,
    PlannerSettings,
    Region,
    anchored,
    course_change_times,
    evaluate_motion,
    evaluate_path,
    max_obstacle_speed,
    state_clearance,
)

__all__ = ["Certificate", "certify", "find_blocking", "find_witness", "narrowest_instant"]

#: Verdicts of :class:`Certificate`.
VERDICTS = ("blocked", "witness", "undecided")


@dataclass(frozen=True, eq=False)
class Certificate:
    """Outcome of :func:`certify`."""

    verdict: str  # "blocked", "witness" or "undecided"
    reason: str  # blocked: which proof ("region closed", ...); witness: ""; else why not
    detail: str = ""  # human-readable, e.g. the time at which the region closes
    t: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))  # [s] witness times
    xz: NDArray[np.float64] = field(default_factory=lambda: np.empty((0, 2)))  # [m] witness

    @property
    def solvable(self) -> bool | None:
        """True with a witness, False when blocked, None when undecided."""
        return {"witness": True, "blocked": False}.get(self.verdict)


# --- proofs of infeasibility ----------------------------------------------------------------------


def _margins(region: Region, t: float | NDArray, xz: NDArray) -> NDArray[np.float64]:
    """Region margins [m] of the points ``xz`` (M, 2) at time ``t`` [s], one time or (M,)."""
    ts = np.broadcast_to(np.asarray(t, dtype=float), (xz.shape[0],))
    fn = getattr(region, "margins", None)
    if callable(fn):
        return np.asarray(fn(ts, xz), dtype=float)
    return np.array([region.margin(float(a), float(x), float(z))
                     for a, (x, z) in zip(ts, xz, strict=True)])


def find_blocking(
    region: Region,
    start: Sequence[float],
    obstacles: Sequence[Obstacle],
    settings: PlannerSettings,
    step: float = 0.1,
    cell: float = 0.025,
    tolerance: float = 0.005,
) -> tuple[str, str]:
    """A proof that no solution exists: ``(reason, detail)``, or ``("", "")`` if none found.

    Parameters
    ----------
    step
        Time step [s] of the slice and reachability checks.
    cell
        Grid spacing [m] of the world-frame grid over ``region.bounds``.
    tolerance
        [m] allowance for signed distances that are not exactly 1-Lipschitz (a region's margin
        read from a grid); a cell counts as possibly free unless both its region margin and its
        obstacle clearance rule it out by more than half its diagonal plus this.
    """
    t0, t1 = (float(v) for v in region.time_span)
    p0 = np.asarray(start, dtype=float).reshape(2)
    r = settings.uav_radius
    if float(region.margin(t0, *p0)) <= 0.0:
        return "start outside region", f"start ({p0[0]:.3f}, {p0[1]:.3f}) m at t0 = {t0} s"
    clear0 = float(state_clearance(t0, p0, obstacles, r)[0])
    if clear0 <= 0.0:
        return "start in collision", f"clearance {clear0:.3f} m at t0 = {t0} s"
    if obstacles and settings.ttc_min > 0.0:
        ang = np.linspace(0.0, 2.0 * math.pi, 720, endpoint=False)
        speeds = settings.vmax * np.linspace(0.0, 1.0, 11)
        v = (speeds[:, None, None] * np.stack([np.cos(ang), np.sin(ang)], -1)[None]).reshape(-1, 2)
        tau = min_ttc(np.broadcast_to(p0, v.shape), v, r, obstacles, np.full(len(v), t0))
        if float(np.max(tau)) < settings.ttc_min:
            return "start ttc", (f"best TTC {float(np.max(tau)):.2f} s < ttc_min "
                                 f"{settings.ttc_min} s over {len(v)} sampled velocities")
    xmin, xmax, zmin, zmax = (float(v) for v in region.bounds)
    gx = np.arange(xmin, xmax + cell, cell)
    gz = np.arange(zmin, zmax + cell, cell)
    gxx, gzz = np.meshgrid(gx, gz, indexing="ij")
    pts = np.column_stack([gxx.ravel(), gzz.ravel()])
    slack = cell * math.sqrt(0.5) + tolerance
    n = max(1, math.ceil((t1 - t0) / step))
    times = np.linspace(t0, t1, n + 1)
    dt = (t1 - t0) / n
    grow = (settings.vmax * dt + cell * math.sqrt(2.0)) / cell
    k = int(math.floor(grow))
    ii, jj = np.mgrid[-k:k + 1, -k:k + 1]
    disc = ii * ii + jj * jj <= grow * grow
    from scipy import ndimage

    reach = None
    for t in times:
        free = (_margins(region, float(t), pts) > -slack) & (
            state_clearance(float(t), pts, obstacles, r) > -slack
        )
        free = free.reshape(gxx.shape)
        if not free.any():
            return "region closed", (f"no point of the region is clear of the obstacles at "
                                     f"t = {t:.2f} s")
        if reach is None:
            reach = np.zeros_like(free)
            i0 = np.clip(np.round((p0 - (xmin, zmin)) / cell).astype(int), 0,
                         np.array(free.shape) - 1)
            reach[i0[0], i0[1]] = True
            reach = ndimage.binary_dilation(reach, np.ones((3, 3), bool))
        else:
            reach = ndimage.binary_dilation(reach, disc)
        reach &= free
        if not reach.any():
            return "unreachable", (f"no position reachable at {settings.vmax} m/s from the start "
                                   f"is free at t = {t:.2f} s")
    return "", ""


def narrowest_instant(
    region: Region,
    obstacles: Sequence[Obstacle],
    settings: PlannerSettings,
    step: float = 0.1,
    cell: float = 0.025,
) -> tuple[float, float]:
    """The time [s] at which the obstacles leave the smallest share of the region free, and
    that share (0 to 1; 1 without obstacles), on a ``cell`` [m] grid every ``step`` [s].

    Not a proof (a share of 0 on the grid may still hide a sliver): it says where a search
    that found nothing had the least room."""
    t0, t1 = (float(v) for v in region.time_span)
    if not obstacles:
        return t0, 1.0
    xmin, xmax, zmin, zmax = (float(v) for v in region.bounds)
    gx, gz = np.meshgrid(np.arange(xmin, xmax + cell, cell), np.arange(zmin, zmax + cell, cell),
                         indexing="ij")
    pts = np.column_stack([gx.ravel(), gz.ravel()])
    worst = (t0, 1.0)
    for t in np.linspace(t0, t1, max(1, math.ceil((t1 - t0) / step)) + 1):
        inside = _margins(region, float(t), pts) > 0.0
        if not inside.any():
            continue
        free = inside & (state_clearance(float(t), pts, obstacles, settings.uav_radius) > 0.0)
        share = float(free.sum()) / float(inside.sum())
        if share < worst[1]:
            worst = (float(t), share)
    return worst


# --- witness paths --------------------------------------------------------------------------------


def _motions_valid(
    p1: NDArray, t1: float, p2: NDArray, t2: float, region, obstacles, settings, speed
) -> NDArray[np.bool_]:
    """Validity of the straight motions p1[i] -> p2[i] from t1 to t2 (vectorised
    :func:`evaluate_motion` with the same sub-steps; no course change inside (t1, t2))."""
    dt = t2 - t1
    d = p2 - p1
    length = np.hypot(d[:, 0], d[:, 1])
    ok = length <= settings.vmax * dt * (1.0 + 1e-9) + 1e-12
    nsub = np.maximum(1, np.ceil((length + speed * dt) / settings.resolution)).astype(int)
    for n in np.unique(nsub[ok]):
        idx = np.flatnonzero(ok & (nsub == n))
        s = np.linspace(0.0, 1.0, n + 1)
        ts = np.broadcast_to(t1 + s * dt, (idx.size, n + 1)).ravel()
        pts = (p1[idx, None, :] + s[None, :, None] * d[idx, None, :]).reshape(-1, 2)
        vel = np.repeat(d[idx] / dt, n + 1, axis=0)
        clear = state_clearance(ts, pts, obstacles, settings.uav_radius).reshape(idx.size, -1)
        good = np.all(clear > 0.0, axis=1)
        tau = min_ttc(pts, vel, settings.uav_radius, obstacles, ts).reshape(idx.size, -1)
        good &= np.all(tau >= settings.ttc_min, axis=1)
        good &= np.all(_margins(region, ts, pts).reshape(idx.size, -1) > 0.0, axis=1)
        ok[idx] = good
    return ok


def find_witness(
    region: Region,
    start: Sequence[float],
    obstacles: Sequence[Obstacle],
    settings: PlannerSettings,
    step: float = 0.5,
    cell: float = 0.1,
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """A valid path found by a layered grid search, or None.

    Layer k holds grid points at time ``t0 + k * step`` (an offset grid of spacing ``cell`` [m]
    around the region's moving anchor when it has one, else a world grid over its bounds) that
    are reachable from the start by valid straight motions; a point's parent is the first
    reached point (in grid order) with a valid motion to it. Deterministic, no randomness.

    Returns
    -------
    (t, xz)
        Waypoint times (M,) [s] and positions (M, 2) [m] that pass :func:`evaluate_path`.
    """
    t0, t1 = (float(v) for v in region.time_span)
    n = max(1, math.ceil((t1 - t0) / step))
    times = np.linspace(t0, t1, n + 1)
    dt = (t1 - t0) / n
    moving = anchored(region)
    box = region.offset_bounds if moving else region.bounds
    umin, umax, wmin, wmax = (float(v) for v in box)
    gu, gw = np.meshgrid(np.arange(umin, umax + cell, cell), np.arange(wmin, wmax + cell, cell),
                         indexing="ij")
    grid = np.column_stack([gu.ravel(), gw.ravel()])
    speed = max_obstacle_speed(obstacles)
    changes = course_change_times(obstacles)
    reach = [(np.asarray(start, dtype=float).reshape(1, 2), np.array([-1]))]
    for k in range(n):
        ta, tb = float(times[k]), float(times[k + 1])
        cand = grid + (np.asarray(region.anchor(tb), dtype=float) if moving else 0.0)
        cand = cand[(_margins(region, tb, cand) > 0.0)
                    & (state_clearance(tb, cand, obstacles, settings.uav_radius) > 0.0)]
        here = reach[-1][0]
        if cand.size == 0:
            return None
        reach_d = np.hypot(cand[:, None, 0] - here[None, :, 0], cand[:, None, 1] - here[None, :, 1])
        ia, ib = np.nonzero(reach_d.T <= settings.vmax * dt)  # ia: from, ib: to
        if ia.size == 0:
            return None
        if changes.size and np.any((changes > ta) & (changes < tb)):
            ok = np.array([evaluate_motion(here[a], ta, cand[b], tb, region, obstacles, settings,
                                           speed, changes).valid
                           for a, b in zip(ia, ib, strict=True)])
        else:
            ok = _motions_valid(here[ia], ta, cand[ib], tb, region, obstacles, settings, speed)
        ia, ib = ia[ok], ib[ok]
        if ib.size == 0:
            return None
        to, first = np.unique(ib, return_index=True)  # the first parent of each reached point
        reach.append((cand[to], ia[first]))
    # back from any point reached at t1
    pts, j = [], 0
    for k in range(n, -1, -1):
        pts.append(reach[k][0][j])
        j = int(reach[k][1][j])
    xz = np.array(pts[::-1])
    if not evaluate_path(times, xz, region, obstacles, settings).valid:
        return None
    return times.copy(), xz


def certify(
    region: Region,
    start: Sequence[float],
    obstacles: Sequence[Obstacle],
    settings: PlannerSettings,
    witness_steps: Sequence[tuple[float, float]] = ((0.5, 0.1), (0.25, 0.05)),
) -> Certificate:
    """Decide whether the problem has a solution (see the module's docstring).

    ``witness_steps`` lists the (time step [s], cell [m]) pairs of the witness searches, tried
    in order until one finds a path.
    """
    reason, detail = find_blocking(region, start, obstacles, settings)
    if reason:
        return Certificate("blocked", reason, detail)
    for step, cell in witness_steps:
        found = find_witness(region, start, obstacles, settings, step, cell)
        if found is not None:
            return Certificate("witness", "", f"grid search, {step} s and {cell} m", *found)
    return Certificate("undecided", "no witness",
                       "not blocked, but no grid search found a path: "
                       + ", ".join(f"{s} s x {c} m" for s, c in witness_steps))
