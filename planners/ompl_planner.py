"""Space-time planning of the UAV base path with OMPL, with time to collision as test and cost.

The UAV (a disc of radius ``uav_radius``) must stay inside a *region* (for an aerial manipulator:
where the arm reaches its target) at every time from ``t0`` to ``t1``, clear of static and moving
obstacles. The planner searches the space-time (x, z, t) with OMPL's ``SpaceTimeStateSpace``:

* **state** (x, z, t) is valid when the region contains it and every obstacle, at time t, is
  farther than ``uav_radius`` (signed distance);
* **motion** between two states is valid when it goes forward in time, its constant speed is at
  most ``vmax``, every sub-step is a valid state, and the time to collision (TTC, with the
  motion's own velocity and each obstacle's velocity at that time) is at least ``ttc_min`` at
  every sub-step (and at every instant an obstacle changes course). As the TTC is exact for
  constant velocities, a TTC of at least ``ttc_min`` at a sub-step rules out any contact until
  the next sub-step if the sub-steps are shorter than ``ttc_min``;
* **goal**: any valid (x, z) at ``t = t1``;
* **cost**: path length plus ``ttc_weight`` times the TTC risk integral
  ``integral of max(0, 1/TTC(t) - 1/ttc_ref) dt`` (trapezoid rule on the sub-steps), where TTC(t)
  is the smallest TTC over the obstacles. The risk is dimensionless (seconds per second), so
  ``ttc_weight`` is in metres: a second spent at TTC = ``ttc_ref / 2`` costs as much as
  ``ttc_weight / ttc_ref`` metres of path.

OMPL stays in this module, behind small adapter classes that turn OMPL states into floats and call
the pure functions :func:`state_clearance` and :func:`evaluate_motion`. :func:`plan` returns a
:class:`PlanResult` of numpy arrays.

Determinism: every new OMPL generator (a planner's, a sampler's) draws its seed from one
process-wide seed generator, which ``RNG.setSeed`` re-seeds. Each plan re-seeds it with its own
seed before it builds any OMPL object, under a lock, and the planner stops after a fixed number of
iterations; so the same settings and seed give the same plan, however many plans this process
made before, with any algorithm or seed (a test checks this against a fresh process). Plans run in
the caller's process by default, with OMPL's own termination condition (iterations, and a CPU
time limit as a safety net) as their limit: a top-level script, ``python -c``, standard input and
a notebook can all plan. ``isolate=True`` (opt-in) runs each plan in a fresh ``spawn`` process
instead, for callers that want OMPL's memory and crashes kept out of their own process; the region
and the obstacles must then be picklable (module-level classes).

Robustness: a search tree can miss a narrow passage in time (an obstacle that leaves a sliver of
the region free for a second). When a tree has no exact solution after ``max_iterations``, or its
path fails the dense re-check or cannot be smoothed into a flyable trajectory, a fresh tree is
grown (``attempts`` in all); OMPL's generator goes on with its stream, so this stays
deterministic. RRT* stops optimising early once its best cost has gained less than 0.5 % over
``settle`` iterations (read every 50 iterations, so also deterministic).
"""

from __future__ import annotations

import itertools
import math
import multiprocessing
import os
import re
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from planners.errors import (
    InvalidParameterError,
    NoPathError,
    PlanningError,
    SmoothingError,
    StartError,
)
from planners.obstacles import BoxObstacle, CircleObstacle
from planners.smoothing import smooth_path
from planners.trajectory import BaseTrajectory, VehicleLimits
from planners.ttc import ttc

__all__ = [
    "ALGORITHMS",
    "MotionEvaluation",
    "PlanResult",
    "PlannerSettings",
    "Region",
    "evaluate_motion",
    "evaluate_path",
    "PathReport",
    "plan",
    "state_clearance",
]

#: Geometric planners that work with the Python objective, goal and motion validator used here.
#: Left out on purpose: PRM and PRMstar deadlock with a Python objective or goal (their second
#: thread needs the GIL); the KPIECE family needs a projection this space lacks; FMT and BFMT
#: found no solution here within 30 s; InformedRRTstar and SORRTstar warn that this space-time
#: space is not metric, so their pruning may discard useful states.
ALGORITHMS: tuple[str, ...] = ("RRTstar", "RRTConnect", "RRT", "BITstar", "AORRTC")

Obstacle = CircleObstacle | BoxObstacle


@runtime_checkable
class Region(Protocol):
    """Where the UAV must stay: a time-varying set in the x-z plane.

    Any object with these members will do (duck typing); to plan in a child process it must be
    picklable.
    """

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, zmin, zmax) [m], a box that contains the region at every time."""
        ...

    @property
    def time_span(self) -> tuple[float, float]:
        """(t0, t1) [s], the times over which the UAV must stay inside."""
        ...

    def contains(self, t: float, x: float, z: float) -> bool:
        """Whether (x, z) [m] is inside the region at time t [s]."""
        ...

    def margin(self, t: float, x: float, z: float) -> float:
        """Signed distance [m] to the region's border at time t, positive inside."""
        ...


@dataclass(frozen=True)
class PlannerSettings:
    """Settings of :func:`plan`.

    Raises
    ------
    InvalidParameterError
        For an unknown algorithm (the message lists the allowed ones), a non-positive budget,
        or a value out of range.
    """

    algorithm: str = "RRTstar"  # one of ALGORITHMS
    iterations: int | None = 1500  # planner iterations; None: time-limited only
    max_iterations: int | None = None  # without an exact solution, go on up to this many
    time_limit: float | None = 30.0  # [s] safety net on the search's CPU time; None: none
    ttc_min: float = 1.5  # [s] motions with a smaller TTC are invalid
    ttc_weight: float = 1.0  # [m] weight of the TTC risk integral in the cost
    ttc_ref: float = 5.0  # [s] TTCs above this carry no risk
    uav_radius: float = 0.45  # [m] body and rotors
    vmax: float = 1.0  # [m/s] speed limit of every motion
    seed: int = 0  # seeds OMPL's random generator (>= 0)
    resolution: float = 0.05  # [m] sub-step length for motion checks (relative motion)
    goal_samples: int = 20  # goal states drawn at t1 (kept small for BITstar)
    range: float | None = None  # longest tree extension (space-time distance); None: OMPL's
    goal_bias: float | None = None  # chance of sampling the goal (RRT family); None: OMPL's
    attempts: int = 3  # fresh trees tried in turn while none gives a valid solution
    settle: int | None = 150  # stop optimising once the best cost gained < 0.5 % in this many
    #                           iterations (iteration counts: deterministic); None: never
    simplify: bool = True  # shortcut the solution (deterministic, validity-preserving)
    isolate: bool = False  # True: plan in a fresh spawned process (same plans; opt-in isolation)

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise InvalidParameterError(
                f"PlannerSettings.algorithm {self.algorithm!r} is not supported; "
                f"choose one of {', '.join(ALGORITHMS)}"
            )
        if self.iterations is None and self.time_limit is None:
            raise InvalidParameterError("PlannerSettings needs iterations or time_limit (or both)")
        if self.iterations is not None and (
            not isinstance(self.iterations, int) or self.iterations < 1
        ):
            raise InvalidParameterError(
                f"PlannerSettings.iterations must be an int >= 1, got {self.iterations!r}"
            )
        if self.time_limit is not None and not (self.time_limit > 0.0):
            raise InvalidParameterError(
                f"PlannerSettings.time_limit must be > 0 s, got {self.time_limit!r}"
            )
        positive = ("ttc_ref", "uav_radius", "vmax", "resolution")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise InvalidParameterError(f"PlannerSettings.{name} must be > 0, got {value!r}")
        for name in ("ttc_min", "ttc_weight"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0.0):
                raise InvalidParameterError(f"PlannerSettings.{name} must be >= 0, got {value!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise InvalidParameterError(
                f"PlannerSettings.seed must be an int >= 0, got {self.seed!r}"
            )
        if self.max_iterations is not None and not (
            isinstance(self.max_iterations, int)
            and self.iterations is not None
            and self.max_iterations >= self.iterations
        ):
            raise InvalidParameterError(
                f"PlannerSettings.max_iterations must be an int >= iterations, "
                f"got {self.max_iterations!r}"
            )
        if self.range is not None and not (math.isfinite(self.range) and self.range > 0.0):
            raise InvalidParameterError(f"PlannerSettings.range must be > 0, got {self.range!r}")
        if self.goal_bias is not None and not 0.0 <= self.goal_bias <= 1.0:
            raise InvalidParameterError(
                f"PlannerSettings.goal_bias must be in [0, 1], got {self.goal_bias!r}"
            )
        if self.settle is not None and not (isinstance(self.settle, int) and self.settle >= 1):
            raise InvalidParameterError(
                f"PlannerSettings.settle must be an int >= 1 or None, got {self.settle!r}"
            )
        if not isinstance(self.attempts, int) or self.attempts < 1:
            raise InvalidParameterError(
                f"PlannerSettings.attempts must be an int >= 1, got {self.attempts!r}"
            )
        if not isinstance(self.goal_samples, int) or not 1 <= self.goal_samples <= 1000:
            raise InvalidParameterError(
                f"PlannerSettings.goal_samples must be an int in [1, 1000], "
                f"got {self.goal_samples!r}"
            )


@dataclass(frozen=True, eq=False)
class PlanResult:
    """A planned base path and its figures of merit."""

    t: NDArray[np.float64]  # [s] waypoint times (M,), from t0 to t1
    x: NDArray[np.float64]  # [m] waypoint x (M,)
    z: NDArray[np.float64]  # [m] waypoint z (M,)
    status: str  # OMPL's planner status, e.g. "Exact solution"
    cost: float  # [m] path length + ttc_weight * risk integral
    length: float  # [m] path length
    min_ttc: float  # [s] smallest TTC along the waypoint path (motion velocities)
    min_clearance: float  # [m] smallest obstacle distance minus uav_radius along the path
    min_margin: float  # [m] smallest region margin along the path
    solve_time: float  # [s] wall time of the OMPL solve call
    iterations: int  # planner iterations run
    algorithm: str  # planner used
    seed: int  # seed given to OMPL
    seeded: bool  # whether OMPL's seed generator was re-seeded with `seed` (always True)
    trajectory: BaseTrajectory  # smooth trajectory through the waypoints
    trajectory_min_clearance: float  # [m] same as min_clearance, on the smooth trajectory
    trajectory_min_margin: float  # [m] same as min_margin, on the smooth trajectory
    trajectory_limit_error: str  # "" if the trajectory is within the vehicle limits, else why not

    @property
    def xz(self) -> NDArray[np.float64]:
        """Waypoint positions (M, 2) [m]."""
        return np.column_stack([self.x, self.z])


# --- pure functions -------------------------------------------------------------------------------


def state_clearance(
    t: float | NDArray, xz: NDArray, obstacles: Sequence[Obstacle], uav_radius: float
) -> NDArray[np.float64]:
    """Smallest obstacle signed distance minus ``uav_radius`` [m] at points ``xz`` (N, 2).

    ``t`` is a scalar or one time per point. ``np.inf`` without obstacles.
    """
    xz = np.atleast_2d(np.asarray(xz, dtype=float))
    out = np.full(xz.shape[0], np.inf)
    for obs in obstacles:
        out = np.minimum(out, obs.signed_distance(t, xz))
    return out - uav_radius


@dataclass(frozen=True)
class MotionEvaluation:
    """Outcome of :func:`evaluate_motion`."""

    valid: bool  # all checks passed
    reason: str  # "" if valid, else which check failed first
    length: float  # [m]
    risk: float  # [-] integral of max(0, 1/TTC - 1/ttc_ref) dt
    min_ttc: float  # [s] over the sub-steps (inf if not computed)
    min_clearance: float  # [m] over the sub-steps (inf if not computed)


def _course_changes(obstacles: Sequence[Obstacle]) -> NDArray[np.float64]:
    return np.unique([s[0] for obs in obstacles for s in obs.segments])


def evaluate_motion(
    p1: NDArray,
    t1: float,
    p2: NDArray,
    t2: float,
    region: Region,
    obstacles: Sequence[Obstacle],
    settings: PlannerSettings,
    obstacle_speed: float = 0.0,
    course_changes: NDArray | None = None,
    exact_ttc: bool = True,
) -> MotionEvaluation:
    """Check the straight motion from (``p1``, ``t1``) to (``p2``, ``t2``) and price its risk.

    Parameters
    ----------
    p1, p2
        Positions (2,) [m].
    t1, t2
        Times [s].
    region, obstacles, settings
        As for :func:`plan`.
    obstacle_speed
        Upper bound of the obstacles' speeds [m/s]; sets the sub-step count so that the relative
        displacement per sub-step is at most ``settings.resolution``.
    course_changes
        Times [s] at which an obstacle changes velocity (added as extra sub-steps).
    exact_ttc
        False: skip the TTC of obstacles too far to matter (the same validity and risk; the
        search uses this), so ``min_ttc`` may read ``inf``.

    Returns
    -------
    MotionEvaluation
        ``valid`` and the first failed check: ``"backward in time"``, ``"too fast"``,
        ``"collision"``, ``"ttc"`` or ``"outside region"``.
    """
    dt = t2 - t1
    d = np.asarray(p2, dtype=float) - np.asarray(p1, dtype=float)
    length = float(math.hypot(d[0], d[1]))
    if not dt > 1e-9:
        return MotionEvaluation(False, "backward in time", length, math.inf, math.inf, math.inf)
    if length > settings.vmax * dt * (1.0 + 1e-9) + 1e-12:
        return MotionEvaluation(False, "too fast", length, math.inf, math.inf, math.inf)
    n = max(1, math.ceil((length + obstacle_speed * dt) / settings.resolution))
    s = np.linspace(0.0, 1.0, n + 1)
    if course_changes is not None and course_changes.size:
        inside = course_changes[(course_changes > t1) & (course_changes < t2)]
        if inside.size:
            s = np.union1d(s, (inside - t1) / dt)
    ts = t1 + s * dt
    pts = np.asarray(p1, dtype=float) + np.outer(s, d)
    vel = np.broadcast_to(d / dt, pts.shape)
    return _check_samples(ts, pts, vel, length, region, obstacles, settings, exact_ttc)


def _check_samples(ts, pts, vel, length, region, obstacles, settings,
                   exact_ttc: bool = True) -> MotionEvaluation:
    """Clearance, TTC and region checks of a motion given by its sub-steps (times, positions
    and velocities), and its TTC risk integral.

    With ``exact_ttc`` False (the search's hot path) an obstacle is left out of the TTC when
    its gap exceeds, at every sub-step, what the relative speed closes in
    max(ttc_ref, ttc_min): its TTC is then longer than both, so it changes neither the
    validity nor the risk, only the reported ``min_ttc``, which may then read ``inf``."""
    r = settings.uav_radius
    gaps = [obs.signed_distance(ts, pts) - r for obs in obstacles]
    clear = np.min(gaps, axis=0) if gaps else np.full(ts.shape, np.inf)
    min_clear = float(np.min(clear))
    if min_clear <= 0.0:
        return MotionEvaluation(False, "collision", length, math.inf, math.inf, min_clear)
    horizon = max(settings.ttc_ref, settings.ttc_min)
    tau = np.full(ts.shape, np.inf)
    for obs, gap in zip(obstacles, gaps, strict=True):
        if not exact_ttc:
            rel = vel - obs.velocity(ts)
            if np.all(gap > np.hypot(rel[:, 0], rel[:, 1]) * horizon):
                continue
        tau = np.minimum(tau, ttc(pts, vel, r, obs, ts))
    worst = float(np.min(tau))
    if worst < settings.ttc_min:
        return MotionEvaluation(False, "ttc", length, math.inf, worst, min_clear)
    if not _all_inside(region, ts, pts):
        return MotionEvaluation(False, "outside region", length, math.inf, worst, min_clear)
    with np.errstate(divide="ignore"):
        rate = np.maximum(0.0, 1.0 / tau - 1.0 / settings.ttc_ref)
    risk = float(np.sum(0.5 * (rate[1:] + rate[:-1]) * np.diff(ts)))
    return MotionEvaluation(True, "", length, risk, worst, min_clear)


def _all_inside(region, ts: NDArray, pts: NDArray) -> bool:
    """Whether every (t, x, z) sample is inside the region; uses the region's vectorised
    ``margins(t, xz)`` when it has one."""
    margins = getattr(region, "margins", None)
    if callable(margins):
        return bool(np.all(np.asarray(margins(ts, pts)) > 0.0))
    return all(
        region.contains(float(tk), float(xk), float(zk))
        for tk, (xk, zk) in zip(ts, pts, strict=True)
    )


def anchored(region) -> bool:
    """Whether ``region`` offers a moving frame: ``anchor(t)`` (vectorised, (..., 2) [m]) and
    ``offset_bounds`` (umin, umax, wmin, wmax) [m] of ``(x, z) - anchor(t)`` over all times."""
    return callable(getattr(region, "anchor", None)) and hasattr(region, "offset_bounds")


def anchored_motion(
    o1: NDArray,
    t1: float,
    o2: NDArray,
    t2: float,
    region: Region,
    obstacles: Sequence[Obstacle],
    settings: PlannerSettings,
    obstacle_speed: float = 0.0,
    course_changes: NDArray | None = None,
    exact_ttc: bool = True,
) -> MotionEvaluation:
    """Check a motion that is straight in the region's moving frame.

    The UAV moves from offset ``o1`` at ``t1`` to ``o2`` at ``t2`` relative to
    ``region.anchor(t)``: in the world it follows the anchor plus a linearly changing offset.
    Sub-steps are at most ``settings.resolution`` of relative displacement apart; velocities
    are their finite differences, and the speed limit applies to each.
    """
    dt = t2 - t1
    o1 = np.asarray(o1, dtype=float)
    d = np.asarray(o2, dtype=float) - o1
    if not dt > 1e-9:
        return MotionEvaluation(False, "backward in time", 0.0, math.inf, math.inf, math.inf)
    a = np.asarray(region.anchor(np.array([t1, t2])), dtype=float)
    span = float(np.hypot(*d)) + float(np.hypot(*(a[1] - a[0]))) + obstacle_speed * dt
    n = max(2, math.ceil(span / settings.resolution))
    s = np.linspace(0.0, 1.0, n + 1)
    if course_changes is not None and course_changes.size:
        inside = course_changes[(course_changes > t1) & (course_changes < t2)]
        if inside.size:
            s = np.union1d(s, (inside - t1) / dt)
    ts = t1 + s * dt
    pts = np.asarray(region.anchor(ts), dtype=float) + o1 + np.outer(s, d)
    steps = np.diff(pts, axis=0)
    length = float(np.sum(np.hypot(steps[:, 0], steps[:, 1])))
    seg_v = steps / np.diff(ts)[:, None]
    if float(np.max(np.hypot(seg_v[:, 0], seg_v[:, 1]))) > settings.vmax * (1.0 + 1e-9):
        return MotionEvaluation(False, "too fast", length, math.inf, math.inf, math.inf)
    vel = np.vstack([seg_v, seg_v[-1:]])  # each sub-step's outgoing velocity
    return _check_samples(ts, pts, vel, length, region, obstacles, settings, exact_ttc)


@dataclass(frozen=True)
class PathReport:
    """Dense re-check of a waypoint path (see :func:`evaluate_path`)."""

    valid: bool  # every motion valid
    reason: str  # first failure, "" if valid
    cost: float  # [m] length + ttc_weight * risk
    length: float  # [m]
    min_ttc: float  # [s]
    min_clearance: float  # [m]
    min_margin: float  # [m] smallest region margin at the checked points


def evaluate_path(
    t: NDArray,
    xz: NDArray,
    region: Region,
    obstacles: Sequence[Obstacle],
    settings: PlannerSettings,
) -> PathReport:
    """Re-check a waypoint path motion by motion with :func:`evaluate_motion` (pure numpy)."""
    t = np.asarray(t, dtype=float)
    xz = np.asarray(xz, dtype=float)
    speed = _max_obstacle_speed(obstacles)
    changes = _course_changes(obstacles)
    length = risk = 0.0
    worst_ttc = worst_clear = math.inf
    reason = ""
    for k in range(t.size - 1):
        ev = evaluate_motion(
            xz[k], t[k], xz[k + 1], t[k + 1], region, obstacles, settings, speed, changes
        )
        worst_ttc = min(worst_ttc, ev.min_ttc)
        worst_clear = min(worst_clear, ev.min_clearance)
        length += ev.length
        risk += ev.risk
        if not ev.valid and not reason:
            reason = f"motion {k} ({t[k]:.3f} s to {t[k + 1]:.3f} s): {ev.reason}"
    dense_t, dense_xz = _densify(t, xz, settings.resolution)
    margin = min(
        region.margin(float(a), float(b), float(c))
        for a, (b, c) in zip(dense_t, dense_xz, strict=True)
    )
    return PathReport(
        valid=not reason,
        reason=reason,
        cost=length + settings.ttc_weight * risk,
        length=length,
        min_ttc=worst_ttc,
        min_clearance=worst_clear,
        min_margin=float(margin),
    )


def _densify(t: NDArray, xz: NDArray, step: float) -> tuple[NDArray, NDArray]:
    """Linear interpolation of a waypoint path with points at most ``step`` [m] apart."""
    out_t, out_p = [t[:1]], [xz[:1]]
    for k in range(t.size - 1):
        n = max(1, math.ceil(float(np.linalg.norm(xz[k + 1] - xz[k])) / step))
        s = np.linspace(0.0, 1.0, n + 1)[1:]
        out_t.append(t[k] + s * (t[k + 1] - t[k]))
        out_p.append(xz[k] + np.outer(s, xz[k + 1] - xz[k]))
    return np.concatenate(out_t), np.concatenate(out_p)


def _max_obstacle_speed(obstacles: Sequence[Obstacle]) -> float:
    speeds = [math.hypot(*obs.v0) for obs in obstacles]
    speeds += [math.hypot(*seg[1]) for obs in obstacles for seg in obs.segments]
    return max(speeds, default=0.0)


def _trajectory_check(
    traj: BaseTrajectory, region: Region, obstacles: Sequence[Obstacle], settings: PlannerSettings
) -> tuple[float, float]:
    clear = float(np.min(state_clearance(traj.t, traj.xz, obstacles, settings.uav_radius)))
    margin = min(
        region.margin(float(a), float(b), float(c))
        for a, b, c in zip(traj.t, traj.x, traj.z, strict=True)
    )
    return clear, float(margin)


def default_vehicle(settings: PlannerSettings) -> VehicleLimits:
    """Vehicle limits used when :func:`plan` gets none: 2 kg, 30 N, 0.6 rad, 2 * vmax."""
    return VehicleLimits(mass=2.0, max_thrust=30.0, pitch_limit=0.6, max_speed=2.0 * settings.vmax)


# --- the OMPL adapter -----------------------------------------------------------------------------


def plan(
    region: Region,
    start: Sequence[float],
    obstacles: Sequence[Obstacle] = (),
    settings: PlannerSettings | None = None,
    vehicle: VehicleLimits | None = None,
) -> PlanResult:
    """Plan a base path from ``start`` at ``t0`` to anywhere in the region at ``t1``.

    Parameters
    ----------
    region
        A :class:`Region`; its ``time_span`` gives (t0, t1) and its ``bounds`` the search box.
    start
        (x0, z0) [m] at t0.
    obstacles
        Static and moving obstacles.
    settings
        :class:`PlannerSettings`; defaults if None.
    vehicle
        Limits for the smooth trajectory (``PlanResult.trajectory``); :func:`default_vehicle`
        if None. The trajectory is not re-timed (that would break the timing of the plan).

    Returns
    -------
    PlanResult

    Raises
    ------
    StartError
        If the start is outside the region or in collision at t0.
    NoPathError
        If no tree found an exact solution that passes the dense re-check within the budget;
        the message adds a proof that none exists when one is found (an obstacle that closes
        the region at some time, a start with no safe velocity, ...).
    SmoothingError
        If paths were found but none could be smoothed into a flyable trajectory; the message
        gives the last one's reason (which limit, at what time).
    PlanningError
        If the planning process died (the base class of the three above). Every message is
        one line.
    InvalidParameterError
        On a malformed region or start.
    """
    settings = settings or PlannerSettings()
    vehicle = vehicle or default_vehicle(settings)
    start = tuple(float(v) for v in start)
    obstacles = tuple(obstacles)
    if len(start) != 2 or not all(math.isfinite(v) for v in start):
        raise InvalidParameterError(f"start must be two finite numbers (x0, z0), got {start!r}")
    _check_region(region)
    # Smoothing runs here (its QP needs OSQP and SciPy, which planning processes need not
    # import). When it fails, the search is run again from the start in a fresh process, which
    # replays the same trees and goes on to the next attempt: the same seed, the same plan.
    skip, problems = 0, []
    while True:
        try:
            search = _search((region, start, obstacles, settings, skip))
        except NoPathError as exc:
            if problems:  # the earlier trees' paths were found, but none could be smoothed
                raise _unsmoothable(problems, settings) from None
            raise _why_no_path(str(exc), region, start, obstacles, settings) from None
        try:
            return _finish(search, region, obstacles, settings, vehicle)
        except SmoothingError as exc:
            problems.append(exc)
            skip = search[-1] + 1
            if skip >= settings.attempts:
                raise _unsmoothable(problems, settings) from None


def _unsmoothable(problems: list[SmoothingError], settings: PlannerSettings) -> SmoothingError:
    """One line for paths that were found but could not be smoothed: the last one's reason."""
    last = re.sub(r" \(after \d+ QP attempts\)$", "", str(problems[-1]))
    return SmoothingError(f"{last} ({len(problems)} searched path(s) tried, "
                          f"{settings.algorithm}, seed {settings.seed})", problems[-1].kind)


def _why_no_path(message: str, region, start, obstacles, settings: PlannerSettings
                 ) -> NoPathError:
    """The search's failure with, when one exists, a proof that no path exists at all
    (:func:`planners.solvability.find_blocking`): then more search would not help."""
    from planners.solvability import find_blocking, narrowest_instant

    head, _, tail = message.partition(": ")
    reason, detail = find_blocking(region, start, obstacles, settings)
    if reason:
        return NoPathError(f"{head}: {detail} ({reason}; {tail})", reason)
    t, share = narrowest_instant(region, obstacles, settings)
    if share < NARROW_SHARE:  # no proof, but the likely cause
        return NoPathError(f"{head}: at t = {t:.2f} s the obstacles leave {100 * share:.1f} % of "
                           f"the region free ({tail})", "region nearly closed")
    return NoPathError(message)


#: [-] a failed search names the instant at which the obstacles leave less of the region free
NARROW_SHARE = 0.02


def _search(args: tuple) -> tuple:
    """:func:`_plan_here` in this process, or with ``isolate`` in a fresh spawned process."""
    settings = args[3]
    if not settings.isolate:
        with _OMPL_LOCK:  # OMPL's seed generator is one per process: one plan at a time
            return _plan_here(*args)
    pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                               initializer=exit_with_parent, initargs=(os.getpid(),))
    try:
        return pool.submit(_plan_here, *args).result()
    except BrokenProcessPool as exc:
        raise PlanningError(
            f"the planning process died ({settings.algorithm}, seed {settings.seed}): "
            f"{str(exc).rstrip('.')}; with isolate=True a plan runs in a spawned process, which "
            f"imports the main module again: plan under 'if __name__ == \"__main__\":', or "
            f"plan in this process (isolate=False, the default)"
        ) from exc
    finally:
        # wait for the process to exit (it has no work left): an executor shut down without
        # waiting can leave its process blocked on its queue when the parent exits soon after,
        # and multiprocessing then waits for that child for ever
        pool.shutdown(wait=True)


#: OMPL's seed generator is process-wide: a plan holds this lock from its seeding to its end
_OMPL_LOCK = threading.Lock()


def exit_with_parent(parent: int, period: float = 1.0) -> None:
    """In a child process: end it (exit code 1) as soon as its parent ``parent`` (a pid, taken
    in the parent) is gone.

    A process-pool child blocks for ever on its task queue when its parent is killed (SIGKILL,
    or a study worker terminated on Ctrl-C): the queue's write end lives on in the child itself,
    so it never sees the end of the pipe. A daemon thread checks the parent's pid every
    ``period`` seconds. The pid comes from the parent, so a parent killed before the child
    starts is seen too."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(period)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _check_region(region: Region) -> None:
    try:
        xmin, xmax, zmin, zmax = (float(v) for v in region.bounds)
        t0, t1 = (float(v) for v in region.time_span)
    except (AttributeError, TypeError, ValueError) as exc:
        raise InvalidParameterError(
            f"region must have bounds (xmin, xmax, zmin, zmax) and time_span (t0, t1): {exc}"
        ) from exc
    if not (xmin < xmax and zmin < zmax):
        raise InvalidParameterError(f"region.bounds must be increasing, got {region.bounds!r}")
    if not t0 < t1:
        raise InvalidParameterError(f"region.time_span must have t0 < t1, got {region.time_span!r}")


def _ompl_seed(seed: int) -> int:
    # OMPL ignores a seed of 0 and keeps 32 bits: map every seed >= 0 to [1, 2^32 - 1]
    return seed % (2**32 - 1) + 1


def _plan_here(
    region: Region,
    start: tuple[float, float],
    obstacles: tuple[Obstacle, ...],
    settings: PlannerSettings,
    skip: int = 0,
) -> tuple:
    """Search in this process, OMPL re-seeded first (the caller holds ``_OMPL_LOCK``): the raw
    waypoint path, OMPL's status, iterations, solve time, whether the seed took, the
    dense re-check and the attempt it came from. A searched path that fails the re-check counts
    as a failed attempt; so do the first ``skip`` attempts (their paths could not be smoothed)."""
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_WARN)
    # re-seed the process-wide seed generator that every new OMPL generator draws from; OMPL
    # logs an error when generators already exist (they do after a first plan), but the new
    # seed takes all the same: the plans of this process repeat (tests/planners)
    ou.setLogLevel(ou.LOG_NONE)
    try:
        ou.RNG.setSeed(_ompl_seed(settings.seed))
    finally:
        ou.setLogLevel(ou.LOG_WARN)
    seeded = True
    t0, t1 = (float(v) for v in region.time_span)
    x0, z0 = start
    if not region.contains(t0, x0, z0):
        raise StartError(
            f"invalid start: ({x0:.3f}, {z0:.3f}) m at t0 = {t0} s is outside the region "
            f"(margin {region.margin(t0, x0, z0):.3f} m)"
        )
    clear0 = float(state_clearance(t0, np.array(start), obstacles, settings.uav_radius)[0])
    if clear0 <= 0.0:
        raise StartError(
            f"invalid start: ({x0:.3f}, {z0:.3f}) m at t0 = {t0} s collides with an obstacle "
            f"(clearance {clear0:.3f} m with uav_radius {settings.uav_radius} m)"
        )

    def accept(attempt: int, t: NDArray, xz: NDArray):
        if attempt < skip:
            raise NoPathError("its path could not be smoothed into a flyable trajectory")
        report = evaluate_path(t, xz, region, obstacles, settings)
        if not report.valid:
            raise NoPathError(f"the path fails the dense re-check: {report.reason}")
        return report

    raw_t, raw_xz, status, iterations, solve_time, (attempt, report) = _solve(
        region, start, obstacles, settings, accept
    )
    return raw_t, raw_xz, status, iterations, solve_time, seeded, report, attempt


def _finish(search, region, obstacles, settings, vehicle) -> PlanResult:
    """Smooth the searched path and assemble the result (SmoothingError if it cannot be
    smoothed into a flyable trajectory)."""
    raw_t, raw_xz, status, iterations, solve_time, seeded, report, _ = search
    traj, traj_clear, traj_margin, traj_problem = _smooth(
        raw_t, raw_xz, region, obstacles, settings, vehicle
    )
    return PlanResult(
        t=raw_t,
        x=raw_xz[:, 0].copy(),
        z=raw_xz[:, 1].copy(),
        status=status,
        cost=report.cost,
        length=report.length,
        min_ttc=report.min_ttc,
        min_clearance=report.min_clearance,
        min_margin=report.min_margin,
        solve_time=solve_time,
        iterations=iterations,
        algorithm=settings.algorithm,
        seed=settings.seed,
        seeded=seeded,
        trajectory=traj,
        trajectory_min_clearance=traj_clear,
        trajectory_min_margin=traj_margin,
        trajectory_limit_error=traj_problem,
    )


def _smooth(t, xz, region, obstacles, settings, vehicle):
    """The flyable trajectory through the validated waypoints (:func:`smooth_path`): returns the
    trajectory, its clearance and margin, and "" (the limits hold by construction)."""
    report = smooth_path(t, xz, region, obstacles, settings.uav_radius, settings.ttc_min, vehicle)
    return report.trajectory, report.min_clearance, report.min_margin, ""


def _solve(region, start, obstacles, settings, accept):
    """Build the OMPL problem, solve it and return plain arrays (OMPL objects die here) with
    the attempt and what ``accept(attempt, t, xz)`` made of the first solution it did not
    reject (by NoPathError)."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    t0, t1 = (float(v) for v in region.time_span)
    moving = anchored(region)  # plan offsets from the region's anchor: a static search box
    box = region.offset_bounds if moving else region.bounds
    xmin, xmax, zmin, zmax = (float(v) for v in box)
    speed = _max_obstacle_speed(obstacles)
    changes = _course_changes(obstacles)
    r = settings.uav_radius
    cache: dict[tuple[float, ...], MotionEvaluation] = {}
    check = anchored_motion if moving else evaluate_motion

    def world(u: float, w: float, t: float) -> tuple[float, float]:
        if not moving:
            return u, w
        ax, az = region.anchor(t)
        return ax + u, az + w

    def motion(s1, s2) -> MotionEvaluation:
        key = (s1[0][0], s1[0][1], s1[1].position, s2[0][0], s2[0][1], s2[1].position)
        ev = cache.get(key)
        if ev is None:
            if len(cache) > 200_000:
                cache.clear()
            ev = check(
                np.array(key[0:2]), key[2], np.array(key[3:5]), key[5],
                region, obstacles, settings, speed, changes, exact_ttc=False,
            )  # fmt: skip
            cache[key] = ev
        return ev

    def state_ok(x: float, z: float, t: float) -> bool:
        if not region.contains(t, x, z):
            return False
        for obs in obstacles:
            if float(obs.signed_distance(t, (x, z))) <= r:
                return False
        return True

    class Validity(ob.StateValidityChecker):
        def isValid(self, s) -> bool:  # noqa: N802 (OMPL's name)
            t = s[1].position
            return state_ok(*world(s[0][0], s[0][1], t), t)

    class Motions(ob.MotionValidator):
        def checkMotion(self, s1, s2) -> bool:  # noqa: N802
            return motion(s1, s2).valid

    class Cost(ob.OptimizationObjective):
        def stateCost(self, s):  # noqa: N802
            return ob.Cost(0.0)

        def motionCost(self, s1, s2):  # noqa: N802
            ev = motion(s1, s2)
            if not ev.valid:
                return ob.Cost(math.inf)
            return ob.Cost(ev.length + settings.ttc_weight * ev.risk)

    class AtEnd(ob.GoalSampleableRegion):
        """Any valid (x, z) at t = t1."""

        def __init__(self, si):
            super().__init__(si)
            self.rng = ou.RNG()
            self.setThreshold(1e-9)

        def distanceGoal(self, s) -> float:  # noqa: N802
            t = s[1].position
            x, z = world(s[0][0], s[0][1], t1)
            return abs(t - t1) + max(0.0, -region.margin(t1, x, z))

        def sampleGoal(self, s) -> None:  # noqa: N802
            s[1].position = t1
            for _ in range(200):
                x = self.rng.uniformReal(xmin, xmax)
                z = self.rng.uniformReal(zmin, zmax)
                if state_ok(*world(x, z, t1), t1):
                    break
            s[0][0], s[0][1] = x, z

        def maxSampleCount(self) -> int:  # noqa: N802
            return settings.goal_samples

        def couldSample(self) -> bool:  # noqa: N802
            return True

    space = ob.RealVectorStateSpace(2)
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0, xmin)
    bounds.setHigh(0, xmax)
    bounds.setLow(1, zmin)
    bounds.setHigh(1, zmax)
    space.setBounds(bounds)
    st = ob.SpaceTimeStateSpace(space, settings.vmax, 0.5)
    st.setTimeBounds(t0, t1)
    ss = og.SimpleSetup(st)
    si = ss.getSpaceInformation()
    ss.setStateValidityChecker(Validity(si))
    si.setMotionValidator(Motions(si))
    start_state = si.allocState()
    a0 = region.anchor(t0) if moving else (0.0, 0.0)
    start_state[0][0], start_state[0][1] = start[0] - a0[0], start[1] - a0[1]
    start_state[1].position = t0
    ss.setStartState(start_state)
    goal = AtEnd(si)
    ss.setGoal(goal)
    objective = Cost(si)
    ss.setOptimizationObjective(objective)

    def new_planner():
        planner = getattr(og, settings.algorithm)(si)
        if settings.range is not None and hasattr(planner, "setRange"):
            planner.setRange(settings.range)
        if settings.goal_bias is not None and hasattr(planner, "setGoalBias"):
            planner.setGoalBias(settings.goal_bias)
        return planner

    # the safety net counts this process's CPU time: on a loaded machine a wall-clock limit cut
    # searches short at a third of their iterations, and so made the plan depend on the load
    deadline = None if settings.time_limit is None else time.process_time() + settings.time_limit
    budget = {"n": settings.iterations}
    counter = itertools.count(1)
    current = {"planner": None, "costs": {}}

    def settled(n: int) -> bool:
        """Whether the best exact cost gained less than `_SETTLE_GAIN` in `settle` iterations."""
        best = getattr(current["planner"], "bestCost", None)
        if settings.settle is None or best is None or n % _SETTLE_EVERY:
            return False
        cost = best().value()
        costs = current["costs"]
        costs[n] = cost
        before = costs.get((n - settings.settle) // _SETTLE_EVERY * _SETTLE_EVERY, math.inf)
        return math.isfinite(cost) and math.isfinite(before) and \
            cost > (1.0 - _SETTLE_GAIN) * before

    def stop() -> bool:
        n = next(counter)
        if budget["n"] is not None and n > budget["n"]:
            return True
        if settled(n):
            return True
        return deadline is not None and time.process_time() > deadline

    def in_time() -> bool:
        return deadline is None or time.process_time() < deadline

    began = time.perf_counter()
    iterations, failures, rejected = 0, 0, False
    for attempt in range(settings.attempts):
        if attempt:  # a fresh tree; OMPL's generator goes on with its stream (deterministic)
            ss.clear()
        planner = new_planner()
        ss.setPlanner(planner)
        current["planner"], current["costs"] = planner, {}
        counter, budget["n"] = itertools.count(1), settings.iterations
        status = ss.solve(ob.PlannerTerminationCondition(stop))
        # no exact solution yet: keep growing the same tree, a budget at a time, up to the cap
        # (iteration counts, not time, so the result stays the same for the same seed)
        cap = settings.max_iterations
        while (not ss.haveExactSolutionPath() and budget["n"] is not None and cap is not None
               and budget["n"] < cap and in_time()):
            budget["n"] = min(cap, budget["n"] + max(settings.iterations, 250))
            status = ss.solve(ob.PlannerTerminationCondition(stop))
        iterations += int(planner.numIterations()) if hasattr(planner, "numIterations") \
            else next(counter) - 1
        if ss.haveExactSolutionPath():
            path = og.PathGeometric(ss.getSolutionPath())
            if settings.simplify:
                simplifier = og.PathSimplifier(si, goal, objective)
                simplifier.reduceVertices(path)
                simplifier.collapseCloseVertices(path)
            raw = np.array([(s[1].position, s[0][0], s[0][1]) for s in path.getStates()])
            t, xz = raw[:, 0].copy(), raw[:, 1:].copy()
            if moving:  # back to the world, with points along the curved motions
                t, xz = _anchored_to_world(region, t, xz)
            searched = time.perf_counter() - began  # the OMPL search, without this check
            try:
                accepted = attempt, accept(attempt, t, xz)
            except NoPathError:
                failures += 1
                rejected = True
            else:
                return t, xz, str(status), iterations, searched, accepted
        else:
            failures += 1
        if not in_time():
            break
    solve_time = time.perf_counter() - began
    found = "no path that passes the dense re-check" if rejected else "no exact solution"
    raise NoPathError(
        f"no path found: {settings.algorithm} found {found} in {failures} tree(s) "
        f"({iterations} iterations, {solve_time:.1f} s, seed {settings.seed})"
    )


_SETTLE_EVERY = 50  # [iterations] how often the best cost is read for `PlannerSettings.settle`
_SETTLE_GAIN = 0.005  # [-] a smaller relative gain over `settle` iterations ends the search

_ANCHOR_STEP = 0.25  # [s] between world points of a path planned in the moving frame
_ANCHOR_BEND = 1e-3  # [m] a world segment is halved while the anchor leaves its chord by more


def _anchored_to_world(region, t: NDArray, offsets: NDArray) -> tuple[NDArray, NDArray]:
    """World points of a path planned as offsets from the region's anchor: every
    `_ANCHOR_STEP` along each motion, and more where the anchor bends (the step is halved
    where the anchor leaves its chord by more than `_ANCHOR_BEND`, down to 1/32 of it), so the
    straight world segments that the dense re-check and the smoothing see follow the plan."""
    out_t = [t[:1]]
    for k in range(t.size - 1):
        n = max(1, math.ceil((t[k + 1] - t[k]) / _ANCHOR_STEP))
        out_t.append(np.linspace(t[k], t[k + 1], n + 1)[1:])
    tt = np.concatenate(out_t)
    for _ in range(5):
        mid = 0.5 * (tt[1:] + tt[:-1])
        a = np.asarray(region.anchor(tt), dtype=float)
        bend = np.hypot(*(np.asarray(region.anchor(mid), dtype=float)
                          - 0.5 * (a[1:] + a[:-1])).T)
        split = bend > _ANCHOR_BEND
        if not split.any():
            break
        tt = np.union1d(tt, mid[split])
    off = np.column_stack([np.interp(tt, t, offsets[:, 0]), np.interp(tt, t, offsets[:, 1])])
    return tt, np.asarray(region.anchor(tt), dtype=float) + off
