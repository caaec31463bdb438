"""The planning stage for a scenario: target -> feasible region -> OMPL plan -> base trajectory.

:func:`plan_scenario` is what ``uavarm plan`` runs; it returns a :class:`ScenarioPlan` that later
stages (training, tracking, the report) take their base trajectory from.
"""

from __future__ import annotations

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
from planners.ompl_planner import PlanResult, plan
from planners.trajectory import BaseTrajectory, VehicleLimits
from uavarm.errors import FeasibilityError, UavarmError
from uavarm.feasible import FeasibleRegion
from uavarm.model import AerialManipulator
from uavarm.scenario import Scenario, build_region
from uavarm.targets import Target


class PlanFailure(UavarmError):
    """The planner found no valid plan. The message is one line: the scenario, what failed
    (invalid start, no path found, smoothing infeasible) and what to change in the scenario."""


#: What to change in the scenario, by what made the search fail (its proof that no path exists).
_NO_PATH_REMEDY = {
    "region closed": "move or shrink the obstacle that crosses there, or change the [target] "
                     "(its path or its duration) so the region passes at another time",
    "region nearly closed": "move or shrink the obstacle that crosses there, or change the "
                            "[target] (its path or its duration) so the region passes at "
                            "another time",
    "unreachable": "lengthen the [target] duration or raise [planner] vmax: the region moves "
                   "away faster than the UAV may fly",
    "start ttc": "move the [region] start or the obstacles: every way out of the start heads "
                 "for an obstacle too soon (ttc_min)",
    "start outside region": "move the [region] start inside the region",
    "start in collision": "move the [region] start clear of the obstacles",
}
#: What to change when the searched paths could not be smoothed, by the limit that failed.
_SMOOTHING_REMEDY = {
    "region": "widen the region: lower [region] erosion or raise moment_fraction",
    "obstacle": "give the path more room: move the obstacles or lower [region] erosion",
    "ttc": "give the path more room: move the obstacles or lower [planner] ttc_min",
}
_LIMITS_REMEDY = ("slow the task down (a longer [target] duration), or widen the region "
                  "([region] erosion lower, moment_fraction higher) so the path bends less")


def _remedy(exc: PlanningError) -> str:
    """What to change in the scenario after a planning failure (one clause)."""
    if isinstance(exc, StartError):
        return ("set [region] start inside the region and clear of the obstacles, or leave it "
                "out (the region's deepest point)")
    if isinstance(exc, NoPathError):
        return _NO_PATH_REMEDY.get(exc.proof, "raise [planner] max_iterations or attempts, or "
                                              "widen the region ([region] erosion lower, "
                                              "moment_fraction higher)")
    if isinstance(exc, SmoothingError):
        return _SMOOTHING_REMEDY.get(exc.kind, _LIMITS_REMEDY)
    return "see the message"


def _empty_region(scenario: Scenario, robot: AerialManipulator, exc: UavarmError) -> str:
    """One line for a feasible region that has no room: when, why, and what to change."""
    text = str(exc).removeprefix("feasible region: ")
    r = scenario.region
    if robot.n_arm == 1:  # its workspace is a circle: no room for a base path to wander in
        return (f"empty region: a 1-joint arm reaches only the circle of radius "
                f"{robot.reach:.3f} m about its shoulder, so the base would have to follow the "
                f"target on a curve with no margin, which a sampling planner cannot plan; fly "
                f"a base trajectory you give (--base-trajectory CSV or PX4 log) or an arm of 2 "
                f"or more joints")
    if "leaves nothing" in text or "hover moment" in text:
        from uavarm.feasible import ArmWorkspace

        thick = ""
        try:
            limit = None if not r.moment_fraction else \
                r.moment_fraction * robot.hover_moment_budget()
            ws = ArmWorkspace.from_robot(robot, elbow=r.elbow, max_hover_moment=limit)
            thick = f" (an erosion below {_inscribed_radius(ws.polygon):.3f} m leaves some)"
        except UavarmError:
            pass
        return (f"empty region at every t: {text}; lower [region] erosion{thick} or raise "
                f"moment_fraction ({r.moment_fraction}), or give the arm less weight")
    return (f"empty region at t = {_first_time(text)}: {text}; lower [region] z_min or move "
            f"the [target] higher")


def _first_time(text: str) -> str:
    """The time named in a feasible-region message ("at t = 1.250 s"), or "?"."""
    head, sep, tail = text.partition("at t = ")
    return tail.split(",", 1)[0] if sep else "?"


def _inscribed_radius(polygon) -> float:
    """[m] radius of the largest disc inside ``polygon`` (the largest erosion it survives)."""
    import shapely.ops

    parts = list(polygon.geoms) if hasattr(polygon, "geoms") else [polygon]
    best = 0.0
    for part in parts:
        if part.geom_type != "Polygon" or part.is_empty:
            continue
        p = shapely.ops.polylabel(part, tolerance=1e-4)
        best = max(best, float(p.distance(part.exterior)))
    return best


@dataclass(frozen=True, eq=False)
class ScenarioPlan:
    """Everything the planning stage made for a scenario."""

    scenario: Scenario
    target: Target
    region: FeasibleRegion
    obstacles: tuple
    start: NDArray[np.float64]  # [m] base (x, z) at t0
    vehicle: VehicleLimits
    result: PlanResult

    @property
    def trajectory(self) -> BaseTrajectory:
        """The smooth base trajectory (times, x, z, pitch and rates)."""
        return self.result.trajectory

    def ttc(self) -> NDArray[np.float64]:
        """[s] time to collision at each sample of the flyable trajectory: the smallest over
        the obstacles of :func:`planners.ttc.min_ttc` (the UAV disc of ``uav_radius`` at its
        position and velocity, each obstacle at its position and velocity at that time);
        ``inf`` where no obstacle is closing in. The one TTC the plan's figures, table, JSON
        and CSV report."""
        from planners.ttc import min_ttc

        traj = self.trajectory
        if not self.obstacles:
            return np.full(traj.t.shape, np.inf)
        vel = np.column_stack([traj.xd, traj.zd])
        return min_ttc(traj.xz, vel, self.scenario.planner.uav_radius, self.obstacles, traj.t)


def vehicle_limits(robot: AerialManipulator, max_speed: float) -> VehicleLimits:
    """The planar quadrotor's limits from the robot: total mass, total thrust, pitch limit."""
    return VehicleLimits(mass=robot.total_mass, max_thrust=robot.thrust.max_total_thrust,
                         pitch_limit=robot.thrust.pitch_limit, max_speed=max_speed)


def plan_scenario(scenario: Scenario, robot: AerialManipulator | None = None, *,
                  seed: int | None = None, algorithm: str | None = None) -> ScenarioPlan:
    """Plan the scenario's base path.

    Raises
    ------
    ScenarioError, ModelError
        For a bad scenario or a bad robot.
    FeasibilityError
        When the feasible region is empty (at some time, or at every time): one line, starting
        "empty region", that says what to change in [region] or [target].
    PlanFailure
        When the planner finds no valid plan: one line that says what failed ("invalid start",
        "no path found", "smoothing infeasible") and what to change in the scenario.
    """
    robot = robot if robot is not None else scenario.load_robot()
    target = scenario.build_target()
    try:
        region = build_region(scenario, robot, target)
    except FeasibilityError as exc:
        raise FeasibilityError(f"{scenario.source}: {_empty_region(scenario, robot, exc)}") \
            from None
    obstacles = scenario.build_obstacles()
    overrides = {}
    if seed is not None:
        overrides["seed"] = seed
    if algorithm is not None:
        overrides["algorithm"] = algorithm
    settings = scenario.planner_settings(**overrides)
    t0 = region.time_span[0]
    if scenario.region.start is not None:
        start = np.array(scenario.region.start, dtype=float)
    else:
        start = region.best_position(t0)
    vehicle = vehicle_limits(robot, max_speed=2.0 * settings.vmax)
    try:
        result = plan(region, start, obstacles, settings, vehicle)
    except PlanningError as exc:
        raise PlanFailure(f"{scenario.source}: {exc}; {_remedy(exc)}") from None
    except InvalidParameterError as exc:
        raise PlanFailure(f"{scenario.source}: planning failed: {exc}") from None
    return ScenarioPlan(scenario, target, region, obstacles, start, vehicle, result)
