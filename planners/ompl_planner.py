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

import numpy as np
from numpy.typing import NDArray

from planners.errors import (
    InvalidParameterError,
    NoPathError,
    PlanningError,
    SmoothingError,
    StartError,
)
from planners.smoothing import smooth_path
from planners.trajectory import BaseTrajectory, VehicleLimits
from planners.validity import (  # noqa: F401 (the problem's types and rules, re-exported)
    ALGORITHMS,
    MotionEvaluation,
    Obstacle,
    PathReport,
    PlannerSettings,
    Region,
    anchored,
    anchored_motion,
    course_change_times,
    default_vehicle,
    evaluate_motion,
    evaluate_path,
    max_obstacle_speed,
    state_clearance,
)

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

@dataclass(frozen=True, eq=False)
class SearchResult:
    """What one search (:func:`_plan_here`) hands back, before smoothing: plain arrays and
    numbers, so that it crosses a process boundary with ``isolate``."""

    t: NDArray[np.float64]  # [s] waypoint times (M,)
    xz: NDArray[np.float64]  # [m] waypoints (M, 2)
    status: str  # OMPL's planner status
    iterations: int  # planner iterations run, over the trees grown
    solve_time: float  # [s] wall time of the OMPL search
    seeded: bool  # whether OMPL's seed generator was re-seeded with the seed
    report: PathReport  # the dense re-check of the waypoint path
    attempt: int  # the tree it came from (0-based)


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
            skip = search.attempt + 1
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


def _search(args: tuple) -> SearchResult:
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
) -> SearchResult:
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
    return SearchResult(raw_t, raw_xz, status, iterations, solve_time, seeded, report, attempt)


def _finish(search: SearchResult, region, obstacles, settings, vehicle) -> PlanResult:
    """Smooth the searched path and assemble the result (SmoothingError if it cannot be
    smoothed into a flyable trajectory)."""
    report = search.report
    traj, traj_clear, traj_margin, traj_problem = _smooth(
        search.t, search.xz, region, obstacles, settings, vehicle
    )
    return PlanResult(
        t=search.t,
        x=search.xz[:, 0].copy(),
        z=search.xz[:, 1].copy(),
        status=search.status,
        cost=report.cost,
        length=report.length,
        min_ttc=report.min_ttc,
        min_clearance=report.min_clearance,
        min_margin=report.min_margin,
        solve_time=search.solve_time,
        iterations=search.iterations,
        algorithm=settings.algorithm,
        seed=settings.seed,
        seeded=search.seeded,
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
    speed = max_obstacle_speed(obstacles)
    changes = course_change_times(obstacles)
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
