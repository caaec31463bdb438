"""The sizes uavarm checks before it allocates or loops for them, in one place.

Each limit is generous (about 100 times what the default task needs) and is checked where the
size is first known: when the scenario is read, when a target or a URDF is loaded. A request over
a limit is refused with one line that names the key, its value and the limit, instead of a
``MemoryError`` or a run that never ends. The scenario schema (:data:`uavarm.scenario.SCHEMA`)
takes its per-key maxima from here, and docs/scenario.md lists every limit (:data:`LIMITS`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

MAX_TARGET_SAMPLES = 20_000  # [-] samples of a target (default task: 201)
MAX_PHYSICS_STEPS = 1_000_000  # [-] target duration x physics rate (default task: 10 000)
MAX_DURATION = 1000.0  # [s] target duration (default task: 10 s)
MAX_MPC_HORIZON = 100  # [control periods] (default: 20); the compiled solver grows with it
MAX_COORDINATE = 1000.0  # [m] |x| and |z| of any position or size in a scenario
MAX_OBSTACLE_SPEED = 50.0  # [m/s] |vx| and |vz| of an obstacle (default task: 0.4 m/s)
MAX_SPEED = 100.0  # [m/s] the base's speed limit [planner] vmax (default: 1 m/s)
MAX_RATE = 100_000.0  # [Hz] any sample, integration or measurement rate (default physics: 1 kHz)
MAX_LOOP_FREQUENCY = 1000.0  # [Hz] natural frequency of a feedback loop (default: 1 and 5 Hz)
MAX_PLANNER_SUBSTEPS = 100_000  # [-] motion-check sub-steps of one motion over the whole task
MAX_PLANNER_GRID_CELLS = 2_000_000  # [-] cells of the planner's proof grid (default: ~15 000)
MAX_PLANNER_GRID_POINTS = 200_000_000  # [-] cells x time slices of that grid (default: ~1.5e6)
MAX_PLANNER_ITERATIONS = 10_000_000  # [-] planner iterations (default budget: 4000)
MAX_PLANNER_TIME = 3600.0  # [s] planning time limit (default: 30 s)
MAX_URDF_LINKS = 1000  # [-] links (and joints) of a URDF (the shipped variants: under 10)
MAX_INPUT_BYTES = 2**30  # [bytes] a file read as input: scenario, URDF, CSV, ULog
MAX_SEED = 2**32 - 1  # [-] OMPL's and numpy's seeds are 32-bit
MAX_EPISODES = 10_000_000  # [-] Q-learning episodes (default: 15 000)
MAX_BINS = 1001  # [-] angle bins per arm joint (default: 51)
MAX_SUBSTEPS = 10_000  # [-] integration steps per control period of a rollout (default: 20)
MAX_MEMORY_GIB = 1024.0  # [GiB] memory budget of the learner's tables (default: 2)
MAX_FORCE = 10_000.0  # [N] a disturbance force (default gusts: 2 N)
MAX_TTC = 1000.0  # [s] a time-to-collision threshold or reference (default: 1.5 and 5 s)
MAX_WEIGHT = 1e6  # [-] a cost weight (default: 1)
MAX_ANGLE_NOISE = 3.2  # [rad] standard deviation of an attitude measurement (about pi)
MAX_RATE_NOISE = 100.0  # [rad/s] standard deviation of a rate measurement
MAX_TORQUE_RATE = 1e6  # [N m/s] a torque slew-rate limit (default: 20)
MAX_TOML_DEPTH = 16  # [-] nesting of tables and arrays in a TOML input (the scenarios: 3)
MAX_NAME_CHARS = 1024  # [characters] a scenario or robot named on the command line
PITCH_LIMIT_BELOW = math.pi / 2  # [rad] a pitch limit must be below it (planners.VehicleLimits)

#: [m] cell and [s] time step of the planner's proof grid (``planners.solvability.find_blocking``
#: on a failed search), and [m] the motion checker's sub-step
#: (``planners.ompl_planner.PlannerSettings.resolution``): what the planner sizes come from.
PLANNER_GRID_CELL = 0.025
PLANNER_GRID_STEP = 0.1
PLANNER_RESOLUTION = 0.05


@dataclass(frozen=True)
class Limit:
    """One documented limit: its value, unit and what it bounds."""

    value: float
    unit: str
    help: str


#: Every limit by name, for docs/scenario.md.
LIMITS: dict[str, Limit] = {
    "target samples": Limit(MAX_TARGET_SAMPLES, "", "[target] duration / dt + 1, and the "
                            "resampled rows of a csv target"),
    "target duration": Limit(MAX_DURATION, "s", "[target] duration, and the span of a csv "
                             "target"),
    "physics steps": Limit(MAX_PHYSICS_STEPS, "", "target duration x [simulation] "
                           "physics_rate: the steps of one closed-loop run"),
    "MPC horizon": Limit(MAX_MPC_HORIZON, "control periods", "[mpc] horizon"),
    "coordinates": Limit(MAX_COORDINATE, "m", "each coordinate of a position, and each size "
                         "or radius, in the scenario"),
    "obstacle speed": Limit(MAX_OBSTACLE_SPEED, "m/s", "each component of an obstacle's "
                            "velocity and of its segments"),
    "base speed": Limit(MAX_SPEED, "m/s", "[planner] vmax"),
    "rates": Limit(MAX_RATE, "Hz", "[simulation] physics_rate and base_rate, [disturbance] "
                   "position_rate and attitude_rate"),
    "loop frequencies": Limit(MAX_LOOP_FREQUENCY, "Hz", "[simulation] position_hz and "
                              "attitude_hz"),
    "planner sub-steps": Limit(MAX_PLANNER_SUBSTEPS, "", "((largest obstacle speed x sqrt 2 "
                               "+ 2 vmax) x duration + the target's length) / 0.05 m: the "
                               "checks of one motion across the whole task"),
    "planner grid cells": Limit(MAX_PLANNER_GRID_CELLS, "", "the feasible region's bounding "
                                "box in cells of 0.025 m (the grid that proves a plan "
                                "impossible)"),
    "planner grid points": Limit(MAX_PLANNER_GRID_POINTS, "", "those cells x the target's "
                                 "duration in steps of 0.1 s"),
    "planner iterations": Limit(MAX_PLANNER_ITERATIONS, "", "[planner] iterations and "
                                "max_iterations"),
    "planning time": Limit(MAX_PLANNER_TIME, "s", "[planner] time_limit"),
    "URDF links": Limit(MAX_URDF_LINKS, "", "links and joints of a URDF, checked as it is "
                        "parsed"),
    "pitch limit": Limit(PITCH_LIMIT_BELOW, "rad", "(exclusive) the URDF's `<uav> pitch_limit`; "
                         "[uav] pitch_limit is at most 1.5"),
    "input files": Limit(MAX_INPUT_BYTES, "bytes", "size of a scenario, URDF, CSV or ULog "
                         "read (a regular file: not a folder, pipe or device)"),
    "seed": Limit(MAX_SEED, "", "seed, and --seed on the command line"),
}
