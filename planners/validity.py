"""The rules a space-time plan of the UAV base must satisfy, as pure functions (no OMPL).

A **state** (x, z, t) is valid when the region contains it and every obstacle is farther than
``uav_radius``; a **motion** between two states when it goes forward in time within ``vmax`` and
its time to collision stays at least ``ttc_min``; a **path** when each of its motions is
(:func:`evaluate_path`, the dense re-check). :mod:`planners.ompl_planner` searches with these
rules as OMPL's validity checker, motion validator and cost; :mod:`planners.solvability` proves
with them that a problem has no solution. The problem's types (:class:`Region`,
:class:`PlannerSettings`) are defined here too, below both.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from planners.errors import InvalidParameterError
from planners.obstacles import BoxObstacle, CircleObstacle
from planners.trajectory import VehicleLimits
from planners.ttc import ttc

__all__ = [
    "ALGORITHMS",
    "MotionEvaluation",
    "Obstacle",
    "PathReport",
    "PlannerSettings",
    "Region",
    "anchored",
    "anchored_motion",
    "course_change_times",
    "default_vehicle",
    "evaluate_motion",
    "evaluate_path",
    "max_obstacle_speed",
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


def course_change_times(obstacles: Sequence[Obstacle]) -> NDArray[np.float64]:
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
    speed = max_obstacle_speed(obstacles)
    changes = course_change_times(obstacles)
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


def max_obstacle_speed(obstacles: Sequence[Obstacle]) -> float:
    speeds = [math.hypot(*obs.v0) for obs in obstacles]
    speeds += [math.hypot(*seg[1]) for obs in obstacles for seg in obs.segments]
    return max(speeds, default=0.0)


def default_vehicle(settings: PlannerSettings) -> VehicleLimits:
    """Vehicle limits used when :func:`plan` gets none: 2 kg, 30 N, 0.6 rad, 2 * vmax."""
    return VehicleLimits(mass=2.0, max_thrust=30.0, pitch_limit=0.6, max_speed=2.0 * settings.vmax)


# --- the OMPL adapter -----------------------------------------------------------------------------
