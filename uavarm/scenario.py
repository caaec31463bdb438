"""Scenario files: one TOML file describes a task; this module validates it into typed objects.

Every key has a type, a default and a check; an unknown key, a wrong type or a value out of range
raises :class:`~uavarm.errors.ScenarioError` naming the file, the section, the key and what is
allowed. The embedded scenarios live in ``uavarm/scenarios/`` (:func:`embedded_scenarios`). The
reference of every key is :data:`SCHEMA` (docs/scenario.md is written from it).
"""

from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from uavarm import limits as L
from uavarm._io import input_problem, read_toml, safe_stem, unsafe_name
from uavarm.errors import ScenarioError, UavarmError

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
DEFAULT_SCENARIO = "default"

_NUM = (int, float)


@dataclass(frozen=True)
class Key:
    """One scenario key: its type, default, unit and help (``check`` returns an error or "")."""

    kind: str  # "str", "int", "float", "bool", "point", "points", "segments"
    default: Any
    help: str
    unit: str = ""
    choices: tuple[str, ...] = ()
    minimum: float | None = None  # inclusive
    above: float | None = None  # exclusive
    maximum: float | None = None  # inclusive; of a point, segments or points: each |component|


SCHEMA: dict[str, dict[str, Key]] = {
    "": {
        "name": Key("str", None, "scenario name (default: the file name)"),
        "description": Key("str", "", "one line shown by `uavarm scenarios`"),
        "robot": Key("str", "quadrotor_2link",
                     "a shipped URDF variant by name, or a path relative to this file"),
        "seed": Key("int", 0, "seed of every random choice (OMPL included)", minimum=0,
                    maximum=L.MAX_SEED),
        "lock": Key("lock", None, "arm joints held fixed, { joint_name = angle, ... } "
                    "(Pinocchio's reduced model): a 5-joint arm with its wrist locked is a "
                    "planar 3-joint arm", "rad"),
    },
    "uav": {
        "rotor_arm": Key("float", None, "body centre to each rotor pair (default: the URDF's "
                         "`<uav>` element, else 0.2)", "m", above=0.0, maximum=L.MAX_COORDINATE),
        "max_thrust_per_side": Key("float", None, "thrust limit of each rotor pair (default: "
                                   "the URDF's, else 15)", "N", above=0.0, maximum=1e9),
        "pitch_limit": Key("float", None, "allowed |pitch| (default: the URDF's, else 0.6)",
                           "rad", above=0.0, maximum=1.5),
        "allow_no_hover": Key("bool", False, "load a vehicle whose rotors cannot hold its "
                              "weight at hover (refused otherwise; `--allow-no-hover` on the "
                              "command line)"),
    },
    "target": {
        "kind": Key("str", "polyline", "shape of the EE target",
                    choices=("line", "arc", "polyline", "csv")),
        "points": Key("points", None, "line: [start, end]; polyline: the vertices", "m",
                      maximum=L.MAX_COORDINATE),
        "duration": Key("float", 10.0, "time to traverse the target", "s", above=0.0,
                        maximum=L.MAX_DURATION),
        "dt": Key("float", 0.05, "control period of the arm, the target's sample period", "s",
                  above=0.0, maximum=L.MAX_DURATION),
        "center": Key("point", None, "arc: centre (x, z)", "m", maximum=L.MAX_COORDINATE),
        "radius": Key("float", None, "arc: radius", "m", above=0.0, maximum=L.MAX_COORDINATE),
        "start_deg": Key("float", None, "arc: start angle from +x toward +z", "deg",
                         minimum=-3600.0, maximum=3600.0),
        "end_deg": Key("float", None, "arc: end angle (below start_deg: clockwise)", "deg",
                       minimum=-3600.0, maximum=3600.0),
        "file": Key("str", None, "csv: file with columns t, x, z, relative to this file"),
    },
    "obstacles": {
        "shape": Key("str", "circle", "obstacle shape", choices=("circle", "box")),
        "center": Key("point", None, "centre (x, z) at t = 0", "m", maximum=L.MAX_COORDINATE),
        "radius": Key("float", None, "circle: radius", "m", above=0.0,
                      maximum=L.MAX_COORDINATE),
        "size": Key("point", None, "box: [width along x, height along z]", "m",
                    maximum=L.MAX_COORDINATE),
        "velocity": Key("point", [0.0, 0.0], "constant velocity (vx, vz) until a segment", "m/s",
                        maximum=L.MAX_OBSTACLE_SPEED),
        "segments": Key("segments", [], "course changes: [[t_start, vx, vz], ...] (t_start "
                        "within the duration limit)", "s, m/s", maximum=L.MAX_OBSTACLE_SPEED),
    },
    "region": {
        "z_min": Key("float", 0.5, "lowest base height (ground clearance)", "m",
                     minimum=-L.MAX_COORDINATE, maximum=L.MAX_COORDINATE),
        "erosion": Key("float", 0.1, "the base keeps this far inside the arm's reach", "m",
                       minimum=0.0, maximum=L.MAX_COORDINATE),
        "moment_fraction": Key("float", 0.6, "share of the rotors' pitch-moment budget at hover "
                               "that the arm's weight may take (the rest is for the dynamics); "
                               "0: no limit", minimum=0.0, maximum=1.0),
        "elbow": Key("str", "positive", "IK branch the region keeps (elbow angle >= 0, <= 0, or "
                     "both): one branch spares the arm a pass through a straight elbow",
                     choices=("positive", "negative", "any")),
        "start": Key("point", None, "base (x, z) at t0; default: deepest point of the region",
                     "m", maximum=L.MAX_COORDINATE),
    },
    "planner": {
        "algorithm": Key("str", "RRTstar", "an OMPL geometric planner",
                         choices=("RRTstar", "RRTConnect", "RRT", "BITstar", "AORRTC")),
        "iterations": Key("int", 1000, "planner iterations (a fixed count keeps plans "
                          "repeatable)", minimum=1, maximum=L.MAX_PLANNER_ITERATIONS),
        "max_iterations": Key("int", 4000, "without an exact solution after `iterations`, the "
                              "planner goes on, a budget at a time, up to this many",
                              minimum=1, maximum=L.MAX_PLANNER_ITERATIONS),
        "attempts": Key("int", 3, "fresh search trees tried in turn while none gives a plan "
                        "that passes the dense re-check and smooths into a flyable trajectory "
                        "(each up to max_iterations)", minimum=1, maximum=100),
        "time_limit": Key("float", 30.0, "safety limit on the planning time", "s", above=0.0,
                          maximum=L.MAX_PLANNER_TIME),
        "ttc_min": Key("float", 1.5, "a motion with a smaller time to collision is invalid", "s",
                       minimum=0.0, maximum=L.MAX_TTC),
        "ttc_weight": Key("float", 1.0, "weight of the TTC risk integral in the cost", "m",
                          minimum=0.0, maximum=L.MAX_WEIGHT),
        "ttc_ref": Key("float", 5.0, "times to collision above this carry no risk", "s",
                       above=0.0, maximum=L.MAX_TTC),
        "uav_radius": Key("float", 0.45, "radius of the UAV disc (body and rotors)", "m",
                          above=0.0, maximum=L.MAX_COORDINATE),
        "vmax": Key("float", 1.0, "speed limit of the base", "m/s", above=0.0,
                    maximum=L.MAX_SPEED),
    },
    "learning": {
        "episodes": Key("int", 15000, "Q-learning episodes", minimum=1, maximum=L.MAX_EPISODES),
        "learning_rate": Key("float", 1.0, "Q-learning step size, in (0, 1] (the paper: 0.1)",
                             above=0.0, maximum=1.0),
        "discount": Key("float", 0.9, "discount factor, in [0, 1]", minimum=0.0, maximum=1.0),
        "bins": Key("int", 51, "angle bins per arm joint, spread evenly over its limits",
                    minimum=2, maximum=L.MAX_BINS),
        "action_step": Key("int", 1, "bins a joint moves in one control period (actions "
                           "-step, 0, +step per joint)", minimum=1, maximum=L.MAX_BINS),
        "reward_shape": Key("str", "exponential", "per-step reward of the EE-target distance d: "
                            "10 exp(-d/s), 10 exp(-d^2/2s^2) or 10 max(0, 1 - d/s)",
                            choices=("exponential", "gaussian", "linear")),
        "reward_scale": Key("float", 0.1, "the scale s of the reward shape", "m", above=0.0,
                            maximum=L.MAX_COORDINATE),
        "epsilon_start": Key("float", 1.0, "exploration rate of the first episode, in [0, 1]",
                             minimum=0.0, maximum=1.0),
        "epsilon_end": Key("float", 0.01, "exploration rate of the last episode, in [0, 1]",
                           minimum=0.0, maximum=1.0),
        "epsilon_schedule": Key("str", "exponential", "how the exploration rate goes from start "
                                "to end over the episodes",
                                choices=("constant", "linear", "exponential")),
        "learning_rate_schedule": Key("str", "constant", "constant: the learning rate; "
                                      "harmonic: max(learning rate, 1 / visits of (s, a))",
                                      choices=("constant", "harmonic")),
        "update_order": Key("str", "backward", "forward: update at each step (the paper); "
                            "backward: replay each episode from its end",
                            choices=("forward", "backward")),
        "initial_q": Key("str", "zero", "Q before learning: zero (the paper's start), or "
                         "lookahead, a model-based warm start of ours (the arrival reward held "
                         "for the remaining steps)", choices=("zero", "lookahead")),
        "eval_every": Key("int", None, "episodes between two evaluations of the greedy policy "
                          "without exploration (the learning curve); default: episodes / 100, "
                          "rounded up", "episodes", minimum=1, maximum=L.MAX_EPISODES),
        "rollout_substeps": Key("int", 20, "integration steps per control period when the "
                                "torques are run through the dynamics", minimum=1,
                                maximum=L.MAX_SUBSTEPS),
        "tracking_frequency": Key("float", 5.0, "natural frequency of the computed-torque "
                                  "feedback of the tracked dynamic rollout (0: none)", "Hz",
                                  minimum=0.0, maximum=L.MAX_LOOP_FREQUENCY),
        "memory_budget_gib": Key("float", 2.0, "largest memory the Q-learner's tables may take "
                                 "together (MDP, Q-table, DP optimum; they grow as bins^n x "
                                 "steps x 3^n); a run that needs more is refused with the bins "
                                 "that would fit", "GiB", above=0.0, maximum=L.MAX_MEMORY_GIB),
    },
    "mpc": {
        "horizon": Key("int", 20, "MPC horizon in control periods", minimum=1,
                       maximum=L.MAX_MPC_HORIZON),
        "mode": Key("str", "converged", "converged: each control step iterates to the "
                    "tolerance | rti: the real-time iteration, one Gauss-Newton SQP step "
                    "(one QP) per control step from the plan the last step left",
                    choices=("converged", "rti")),
        "solver": Key("str", "sqp", "the converged mode's solver: sqp, a Gauss-Newton SQP "
                      "whose QPs HPIPM solves on the stage structure, IPOPT taking the steps "
                      "where it does not converge | fatrop, the same with Fatrop first | "
                      "ipopt alone", choices=("sqp", "fatrop", "ipopt")),
        "library": Key("str", "per-arm-size", "compiled solver: per-arm-size, one library "
                       "for every robot with that many arm joints (the arm's numbers are "
                       "parameters of the problem) | per-variant, one per robot (its numbers "
                       "constants; a faster step)", choices=("per-arm-size", "per-variant")),
    },
    "disturbance": {
        "arm_mass_scale": Key("float", 1.0, "multiplies the arm links' masses", minimum=1e-3,
                              maximum=1000.0),
        "wind_force": Key("point", [0.0, 0.0], "constant wind force on the body (x, z)", "N"),
        "gust_amplitude": Key("float", 0.0, "peak force of one gust (a 1 - cos pulse)", "N",
                              minimum=0.0, maximum=L.MAX_FORCE),
        "gust_duration": Key("float", 1.0, "length of one gust", "s", above=0.0,
                             maximum=L.MAX_DURATION),
        "gust_rate": Key("float", 0.0, "mean gusts per second (Poisson; 0: none)", "1/s",
                         minimum=0.0, maximum=L.MAX_RATE),
        "position_noise": Key("float", 0.01, "standard deviation of a position measurement",
                              "m", minimum=0.0, maximum=L.MAX_COORDINATE),
        "attitude_noise": Key("float", 0.005, "standard deviation of a pitch measurement",
                              "rad", minimum=0.0, maximum=L.MAX_ANGLE_NOISE),
        "gyro_noise": Key("float", 0.01, "standard deviation of a pitch-rate (gyroscope) "
                          "measurement, taken with each pitch measurement", "rad/s",
                          minimum=0.0, maximum=L.MAX_RATE_NOISE),
        "position_rate": Key("float", 50.0, "position measurements per second; must divide "
                             "attitude_rate", "Hz", above=0.0, maximum=L.MAX_RATE),
        "attitude_rate": Key("float", 100.0, "pitch measurements per second, the pose "
                             "filter's rate; must divide [simulation] base_rate", "Hz",
                             above=0.0, maximum=L.MAX_RATE),
        "initial_offset": Key("point", [0.0, 0.0], "true start position minus the planned one",
                              "m", maximum=L.MAX_COORDINATE),
        "initial_pitch_offset": Key("float", 0.0, "true start pitch minus the planned one",
                                    "rad", minimum=-10.0, maximum=10.0),
        "use_estimate": Key("bool", False, "controllers read the pose filter's estimate "
                            "instead of the true base state"),
        "estimator": Key("str", "ekf", "pose filter (filterpy)", choices=("ekf", "ukf")),
    },
    "simulation": {
        "physics_rate": Key("float", 1000.0, "integration rate of the full-body dynamics", "Hz",
                            above=0.0, maximum=L.MAX_RATE),
        "base_rate": Key("float", 200.0, "base controller and thrust allocation rate; must "
                         "divide physics_rate", "Hz", above=0.0, maximum=L.MAX_RATE),
        "base_mode": Key("str", "free", "free: thrusts move the base; prescribed: the base "
                         "follows its trajectory exactly", choices=("free", "prescribed")),
        "base_control": Key("str", "compensated", "reactive: feedback only; compensated: plus "
                            "the arm's reaction as feed-forward",
                            choices=("reactive", "compensated")),
        "integrator": Key("str", "semi_implicit_euler", "integration scheme",
                          choices=("semi_implicit_euler", "rk4")),
        "position_hz": Key("float", 1.0, "natural frequency of the base position loop", "Hz",
                           above=0.0, maximum=L.MAX_LOOP_FREQUENCY),
        "attitude_hz": Key("float", 5.0, "natural frequency of the base attitude loop", "Hz",
                           above=0.0, maximum=L.MAX_LOOP_FREQUENCY),
        "arm_pole": Key("float", 0.6, "closed-loop pole of the arm's joint tracking per control "
                        "period, in [0, 1) (0: dead-beat)", minimum=0.0, maximum=0.99),
        "arm_torque_rate": Key("float", 20.0, "largest change per second of the torque the "
                               "baseline and RL arm controllers command, per joint (0: no "
                               "limit)", "N m/s", minimum=0.0, maximum=L.MAX_TORQUE_RATE),
        "rl_smoothing": Key("int", 4, "half-width of the window smoothing the Q-policy's EE "
                            "path before the arm tracks it (0: the grid points themselves)",
                            "control periods", minimum=0, maximum=1000),
    },
}
_ARRAY_SECTIONS = ("obstacles",)


@dataclass(frozen=True)
class TargetSpec:
    """The ``[target]`` section (see :data:`SCHEMA`)."""

    kind: str
    duration: float  # [s]
    dt: float  # [s]
    points: tuple[tuple[float, float], ...] | None = None  # [m]
    center: tuple[float, float] | None = None  # [m]
    radius: float | None = None  # [m]
    start_deg: float | None = None  # [deg]
    end_deg: float | None = None  # [deg]
    file: Path | None = None


@dataclass(frozen=True)
class ObstacleSpec:
    """One ``[[obstacles]]`` entry."""

    shape: str
    center: tuple[float, float]  # [m] at t = 0
    radius: float | None  # [m] circle
    size: tuple[float, float] | None  # [m] box
    velocity: tuple[float, float]  # [m/s]
    segments: tuple[tuple[float, tuple[float, float]], ...]  # ((t_start [s], (vx, vz)), ...)


@dataclass(frozen=True)
class RegionSpec:
    """The ``[region]`` section."""

    z_min: float  # [m]
    erosion: float  # [m]
    moment_fraction: float  # [-] 0: no limit
    elbow: str  # positive | negative | any
    start: tuple[float, float] | None  # [m]


@dataclass(frozen=True)
class PlannerSpec:
    """The ``[planner]`` section."""

    algorithm: str
    iterations: int
    max_iterations: int
    attempts: int
    time_limit: float  # [s]
    ttc_min: float  # [s]
    ttc_weight: float  # [m]
    ttc_ref: float  # [s]
    uav_radius: float  # [m]
    vmax: float  # [m/s]


@dataclass(frozen=True)
class LearningSpec:
    """The ``[learning]`` section (defaults: :data:`SCHEMA`, our settings; see
    :func:`uavarm.control.qlearning.paper_learning` for the paper's)."""

    episodes: int
    learning_rate: float
    discount: float
    bins: int = SCHEMA["learning"]["bins"].default
    action_step: int = SCHEMA["learning"]["action_step"].default
    reward_shape: str = SCHEMA["learning"]["reward_shape"].default
    reward_scale: float = SCHEMA["learning"]["reward_scale"].default  # [m]
    epsilon_start: float = SCHEMA["learning"]["epsilon_start"].default
    epsilon_end: float = SCHEMA["learning"]["epsilon_end"].default
    epsilon_schedule: str = SCHEMA["learning"]["epsilon_schedule"].default
    learning_rate_schedule: str = SCHEMA["learning"]["learning_rate_schedule"].default
    update_order: str = SCHEMA["learning"]["update_order"].default
    initial_q: str = SCHEMA["learning"]["initial_q"].default
    eval_every: int | None = SCHEMA["learning"]["eval_every"].default  # [episodes]
    rollout_substeps: int = SCHEMA["learning"]["rollout_substeps"].default
    tracking_frequency: float = SCHEMA["learning"]["tracking_frequency"].default  # [Hz]
    memory_budget_gib: float = SCHEMA["learning"]["memory_budget_gib"].default  # [GiB]


@dataclass(frozen=True)
class MpcSpec:
    """The ``[mpc]`` section (defaults: :data:`SCHEMA`)."""

    horizon: int = SCHEMA["mpc"]["horizon"].default
    mode: str = SCHEMA["mpc"]["mode"].default
    solver: str = SCHEMA["mpc"]["solver"].default
    library: str = SCHEMA["mpc"]["library"].default


@dataclass(frozen=True)
class DisturbanceSpec:
    """The ``[disturbance]`` section (defaults: :data:`SCHEMA`)."""

    arm_mass_scale: float
    wind_force: tuple[float, float] = (0.0, 0.0)  # [N]
    gust_amplitude: float = 0.0  # [N]
    gust_duration: float = 1.0  # [s]
    gust_rate: float = 0.0  # [1/s]
    position_noise: float = SCHEMA["disturbance"]["position_noise"].default  # [m]
    attitude_noise: float = SCHEMA["disturbance"]["attitude_noise"].default  # [rad]
    gyro_noise: float = SCHEMA["disturbance"]["gyro_noise"].default  # [rad/s]
    position_rate: float = SCHEMA["disturbance"]["position_rate"].default  # [Hz]
    attitude_rate: float = SCHEMA["disturbance"]["attitude_rate"].default  # [Hz]
    initial_offset: tuple[float, float] = (0.0, 0.0)  # [m]
    initial_pitch_offset: float = 0.0  # [rad]
    use_estimate: bool = False
    estimator: str = "ekf"


@dataclass(frozen=True)
class SimulationSpec:
    """The ``[simulation]`` section (defaults: :data:`SCHEMA`)."""

    physics_rate: float = 1000.0  # [Hz]
    base_rate: float = 200.0  # [Hz]
    base_mode: str = "free"
    base_control: str = "compensated"
    integrator: str = "semi_implicit_euler"
    position_hz: float = 1.0  # [Hz]
    attitude_hz: float = 5.0  # [Hz]
    arm_pole: float = 0.6  # [-]
    arm_torque_rate: float = 20.0  # [N m/s]; 0: no limit
    rl_smoothing: int = 4  # [control periods]


@dataclass(frozen=True)
class UavSpec:
    """The ``[uav]`` keys: thrust parameters over the URDF's (None: the URDF's or the default)."""

    rotor_arm: float | None = None  # [m]
    max_thrust_per_side: float | None = None  # [N]
    pitch_limit: float | None = None  # [rad]
    allow_no_hover: bool = False  # load a vehicle that cannot hover


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. ``source`` is the file (or the embedded name) it came from."""

    name: str
    description: str
    robot: str
    seed: int
    target: TargetSpec
    obstacles: tuple[ObstacleSpec, ...]
    region: RegionSpec
    planner: PlannerSpec
    learning: LearningSpec
    mpc: MpcSpec
    disturbance: DisturbanceSpec
    simulation: SimulationSpec = field(default_factory=SimulationSpec)
    source: str = ""
    base_dir: Path = field(default_factory=Path.cwd)
    lock: tuple[tuple[str, float], ...] = ()  # (arm joint, angle [rad]) held fixed
    uav: UavSpec = field(default_factory=lambda: UavSpec())
    robot_given: bool = False  # whether the file names its robot (else the default one)

    @property
    def embedded(self) -> bool:
        """Whether this is the embedded scenario of its name, as shipped (its file is where the
        package put it, so its name alone finds it again)."""
        path = embedded_scenarios().get(self.name)
        return path is not None and str(path) == self.source

    # ------------------------------------------------------------------ builders
    def load_robot(self):
        """The :class:`~uavarm.model.AerialManipulator` named by ``robot``, its ``lock``ed
        joints fixed and the ``[uav]`` keys given over the URDF's thrust parameters."""
        from uavarm.robots import load_robot

        given = {k: v for k, v in vars(self.uav).items()
                 if v is not None and k != "allow_no_hover"}
        robot = load_robot(self.robot, relative_to=self.base_dir, lock=dict(self.lock),
                           allow_no_hover=self.uav.allow_no_hover or bool(given))
        if not given:
            return robot
        from dataclasses import replace as _replace

        return load_robot(self.robot, relative_to=self.base_dir, lock=dict(self.lock),
                          thrust=_replace(robot.thrust, **given),
                          allow_no_hover=self.uav.allow_no_hover)

    def build_target(self):
        """The :class:`~uavarm.targets.Target` of the ``[target]`` section."""
        from uavarm import targets

        t = self.target
        try:
            if t.kind == "polyline":
                return targets.polyline(t.points, t.duration, t.dt)
            if t.kind == "line":
                return targets.line(t.points[0], t.points[1], t.duration, t.dt)
            if t.kind == "arc":
                return targets.arc(t.center, t.radius, t.start_deg, t.end_deg, t.duration, t.dt)
            built = targets.from_csv(t.file, t.dt)
        except UavarmError as exc:
            raise ScenarioError(f"{self.source}: [target] {exc}") from None
        _check_task_size(self.source, f"[target] file {t.file}", built.duration, built.n,
                         built.length, self)
        return built

    def build_obstacles(self) -> tuple:
        """The obstacles as ``planners.obstacles`` objects."""
        from planners.errors import InvalidParameterError
        from planners.obstacles import BoxObstacle, CircleObstacle

        out = []
        for k, o in enumerate(self.obstacles):
            try:
                if o.shape == "circle":
                    out.append(CircleObstacle(o.center, o.radius, o.velocity, o.segments))
                else:
                    out.append(BoxObstacle(o.center, o.size, o.velocity, o.segments))
            except InvalidParameterError as exc:
                raise ScenarioError(f"{self.source}: [[obstacles]] #{k + 1}: {exc}") from None
        return tuple(out)

    def planner_settings(self, **overrides: Any):
        """``planners.ompl_planner.PlannerSettings`` from ``[planner]`` and the seed."""
        from planners.errors import InvalidParameterError
        from planners.ompl_planner import PlannerSettings

        p = self.planner
        kw = dict(algorithm=p.algorithm, iterations=p.iterations,
                  max_iterations=max(p.max_iterations, p.iterations), attempts=p.attempts,
                  time_limit=p.time_limit,
                  ttc_min=p.ttc_min, ttc_weight=p.ttc_weight, ttc_ref=p.ttc_ref,
                  uav_radius=p.uav_radius, vmax=p.vmax, seed=self.seed)
        kw.update(overrides)
        try:
            return PlannerSettings(**kw)
        except InvalidParameterError as exc:
            raise ScenarioError(f"{self.source}: [planner] {exc}") from None


# ---------------------------------------------------------------------- validation
def _type_name(v: Any) -> str:
    return type(v).__name__


def _check(src: str, section: str, key: str, spec: Key, value: Any) -> Any:
    where = f"{src}: [{section}] {key}" if section else f"{src}: {key}"
    kind = spec.kind

    def number(v: Any, what: str = "a number") -> float:
        if isinstance(v, bool) or not isinstance(v, _NUM):
            raise ScenarioError(f"{where} must be {what}, got {v!r} ({_type_name(v)})")
        if not math.isfinite(v):
            raise ScenarioError(f"{where} must be finite, got {v!r}")
        return float(v)

    def bounded(v: float, shown: Any) -> float:
        if spec.maximum is not None and abs(v) > spec.maximum:
            raise ScenarioError(f"{where} = {shown!r}: each component must be within "
                                f"+-{spec.maximum:g}{' ' + spec.unit if spec.unit else ''}")
        return v

    def point(v: Any) -> tuple[float, float]:
        if not isinstance(v, list) or len(v) != 2:
            raise ScenarioError(f"{where} must be a pair [x, z] of numbers, got {v!r}")
        return tuple(bounded(number(c, "a pair [x, z] of numbers"), v)  # type: ignore[return-value]
                     for c in v)

    if kind == "lock":
        if not isinstance(value, dict):
            raise ScenarioError(f"{where} must be a table {{ joint_name = angle_rad }}, got "
                                f"{value!r}")
        return tuple(sorted((str(k), number(v, "an angle in radians"))
                            for k, v in value.items()))
    if kind == "bool":
        if not isinstance(value, bool):
            raise ScenarioError(f"{where} must be true or false, got {value!r} "
                                f"({_type_name(value)})")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise ScenarioError(f"{where} must be a string, got {value!r} ({_type_name(value)})")
        if spec.choices and value not in spec.choices:
            raise ScenarioError(f"{where} = {value!r} is not allowed; choose one of "
                                f"{', '.join(spec.choices)}")
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{where} must be an integer, got {value!r} "
                                f"({_type_name(value)})")
        out: Any = value
    elif kind == "float":
        out = number(value)
    elif kind == "point":
        return point(value)
    elif kind == "points":
        if not isinstance(value, list):
            raise ScenarioError(f"{where} must be a list of [x, z] pairs, got {value!r}")
        if len(value) > L.MAX_TARGET_SAMPLES:
            raise ScenarioError(f"{where} holds {len(value)} points; at most "
                                f"{L.MAX_TARGET_SAMPLES} (the target samples limit)")
        return tuple(point(p) for p in value)
    elif kind == "segments":
        if not isinstance(value, list):
            raise ScenarioError(f"{where} must be a list of [t_start, vx, vz], got {value!r}")
        if len(value) > L.MAX_TARGET_SAMPLES:
            raise ScenarioError(f"{where} holds {len(value)} segments; at most "
                                f"{L.MAX_TARGET_SAMPLES}")
        segs = []
        for s in value:
            if not isinstance(s, list) or len(s) != 3:
                raise ScenarioError(f"{where} entries must be [t_start, vx, vz], got {s!r}")
            t0, vx, vz = (number(v, "a list of [t_start, vx, vz] numbers") for v in s)
            if abs(t0) > L.MAX_DURATION:
                raise ScenarioError(f"{where} entry {s!r}: t_start must be within "
                                    f"+-{L.MAX_DURATION:g} s")
            segs.append((t0, (bounded(vx, s), bounded(vz, s))))
        return tuple(segs)
    else:  # pragma: no cover - the schema has no other kinds
        raise AssertionError(kind)
    if spec.minimum is not None and out < spec.minimum:
        raise ScenarioError(f"{where} = {value!r} must be >= {spec.minimum:g}")
    if spec.above is not None and out <= spec.above:
        raise ScenarioError(f"{where} = {value!r} must be > {spec.above:g}")
    if spec.maximum is not None and out > spec.maximum:
        raise ScenarioError(f"{where} = {value!r} must be <= {spec.maximum:g}")
    return out


def _section(src: str, name: str, table: Any) -> dict[str, Any]:
    schema = SCHEMA[name]
    label = f"[{name}]" if name else "the top level"
    if not isinstance(table, dict):
        raise ScenarioError(f"{src}: {label} must be a table, got {table!r}")
    unknown = sorted(set(table) - set(schema))
    if unknown:
        raise ScenarioError(f"{src}: {label} has unknown key {unknown[0]!r}; allowed: "
                            f"{', '.join(schema)}")
    out = {}
    for key, spec in schema.items():
        if key in table:
            out[key] = _check(src, name, key, spec, table[key])
        else:
            out[key] = spec.default
    return out


def _require(src: str, section: str, values: dict[str, Any], *keys: str) -> None:
    for key in keys:
        if values.get(key) is None:
            raise ScenarioError(f"{src}: [{section}] needs {key} here")


def _simulation(src: str, table: Any) -> SimulationSpec:
    """The ``[simulation]`` section, with the base rate checked against the physics rate."""
    values = _section(src, "simulation", table)
    ratio = values["physics_rate"] / values["base_rate"]
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
        raise ScenarioError(f"{src}: [simulation] base_rate = {values['base_rate']:g} Hz does "
                            f"not divide physics_rate = {values['physics_rate']:g} Hz")
    return SimulationSpec(**values)


def _check_rates(src: str, dist: dict[str, Any], sim: SimulationSpec, dt: float) -> None:
    def divides(big: float, small: float) -> bool:
        r = big / small
        return round(r) >= 1 and abs(r - round(r)) <= 1e-9 * max(1.0, r)

    if not divides(sim.base_rate, dist["attitude_rate"]):
        raise ScenarioError(f"{src}: [disturbance] attitude_rate = {dist['attitude_rate']:g} Hz "
                            f"does not divide [simulation] base_rate = {sim.base_rate:g} Hz")
    if not divides(dist["attitude_rate"], dist["position_rate"]):
        raise ScenarioError(f"{src}: [disturbance] position_rate = {dist['position_rate']:g} Hz "
                            f"does not divide attitude_rate = {dist['attitude_rate']:g} Hz")
    if not divides(sim.physics_rate, 1.0 / dt):
        raise ScenarioError(f"{src}: [target] dt = {dt:g} s (the arm's control period) is not "
                            f"a whole number of physics steps at {sim.physics_rate:g} Hz")


def parse_scenario(text: str, source: str = "<string>", base_dir: str | os.PathLike | None = None,
                   default_name: str = "scenario") -> Scenario:
    """Validate TOML text into a :class:`Scenario`.

    Raises
    ------
    ScenarioError
        Bad TOML, an unknown section or key, a wrong type, a value out of range, a missing key a
        target kind needs; the message names the file, the key and what is allowed.
    """
    try:
        raw = read_toml(text, L.MAX_TOML_DEPTH)
    except ValueError as exc:
        raise ScenarioError(f"{source}: not valid TOML ({exc})") from None
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    sections = set(SCHEMA) - {""}
    top = {k: v for k, v in raw.items() if k not in sections}
    unknown_tables = sorted(k for k, v in top.items() if isinstance(v, dict | list)
                            and k not in SCHEMA[""] and (isinstance(v, dict) or
                                                         (v and isinstance(v[0], dict))))
    if unknown_tables:
        raise ScenarioError(f"{source}: unknown section [{unknown_tables[0]}]; sections are "
                            f"{', '.join(sorted(sections))}")
    head = _section(source, "", top)
    if head["name"] is not None and (why := unsafe_name(head["name"])):
        raise ScenarioError(f"{source}: name {why}")

    tv = _section(source, "target", raw.get("target", {}))
    kind = tv["kind"]
    if kind in ("line", "polyline"):
        _require(source, "target", tv, "points")
        need = 2
        if kind == "line" and len(tv["points"]) != 2:
            raise ScenarioError(f"{source}: [target] points of a line must be exactly two "
                                f"[x, z] pairs, got {len(tv['points'])}")
        if len(tv["points"]) < need:
            raise ScenarioError(f"{source}: [target] points needs at least two [x, z] pairs")
    elif kind == "arc":
        _require(source, "target", tv, "center", "radius", "start_deg", "end_deg")
    else:
        _require(source, "target", tv, "file")
        tv["file"] = base / tv["file"]
    target = TargetSpec(**tv)

    obstacles = []
    raw_obs = raw.get("obstacles", [])
    if not isinstance(raw_obs, list):
        raise ScenarioError(f"{source}: obstacles must be an array of tables [[obstacles]]")
    for k, entry in enumerate(raw_obs):
        ov = _section(f"{source}: obstacle #{k + 1}", "obstacles", entry)
        where = f"{source}: [[obstacles]] #{k + 1}"
        if ov["center"] is None:
            raise ScenarioError(f"{where} needs center")
        if ov["shape"] == "circle" and ov["radius"] is None:
            raise ScenarioError(f"{where} is a circle and needs radius")
        if ov["shape"] == "box":
            if ov["size"] is None or min(ov["size"]) <= 0:
                raise ScenarioError(f"{where} is a box and needs size = [w, h] with w, h > 0")
        idle = "radius" if ov["shape"] == "box" else "size"
        if ov[idle] is not None:
            raise ScenarioError(f"{where} is a {ov['shape']}: {idle} does not apply to it")
        obstacles.append(ObstacleSpec(**ov))

    planner = PlannerSpec(**_section(source, "planner", raw.get("planner", {})))
    if planner.max_iterations < planner.iterations:
        raise ScenarioError(f"{source}: [planner] max_iterations = {planner.max_iterations} is "
                            f"below iterations = {planner.iterations}")
    scenario = Scenario(
        name=head["name"] if head["name"] is not None else safe_stem(default_name),
        description=head["description"],
        robot=head["robot"],
        robot_given="robot" in raw,
        lock=head["lock"] or (),
        uav=UavSpec(**_section(source, "uav", raw.get("uav", {}))),
        seed=head["seed"],
        target=target,
        obstacles=tuple(obstacles),
        region=RegionSpec(**_section(source, "region", raw.get("region", {}))),
        planner=planner,
        learning=LearningSpec(**_section(source, "learning", raw.get("learning", {}))),
        mpc=MpcSpec(**_section(source, "mpc", raw.get("mpc", {}))),
        disturbance=DisturbanceSpec(**_section(source, "disturbance",
                                                raw.get("disturbance", {}))),
        simulation=_simulation(source, raw.get("simulation", {})),
        source=source,
        base_dir=base,
    )
    _check_rates(source, vars(scenario.disturbance), scenario.simulation, target.dt)
    if kind != "csv":  # a csv target's sizes are known when it is read (build_target)
        _check_task_size(source, "[target]", target.duration, _samples(target),
                         _path_length(target), scenario)
    return scenario


def _samples(t: TargetSpec) -> int:
    """Samples of an analytic target: duration / dt + 1 (the grid of :mod:`uavarm.targets`)."""
    return int(round(t.duration / t.dt)) + 1


def _path_length(t: TargetSpec) -> float:
    """[m] length of an analytic target's path."""
    if t.kind == "arc":
        return t.radius * math.radians(abs(t.end_deg - t.start_deg))
    return sum(math.dist(a, b) for a, b in itertools.pairwise(t.points))


def _check_task_size(src: str, what: str, duration: float, samples: int, length: float,
                     sc: Scenario) -> None:
    """Refuse a task whose target samples, physics steps or planner sub-steps exceed their
    limits (:mod:`uavarm.limits`), before anything is sized by them.

    Raises
    ------
    ScenarioError
        Naming the key, the size it gives and the limit.
    """
    if samples > L.MAX_TARGET_SAMPLES:
        raise ScenarioError(f"{src}: {what} gives {samples} samples (duration {duration:g} s / "
                            f"dt); at most {L.MAX_TARGET_SAMPLES}")
    if duration > L.MAX_DURATION:
        raise ScenarioError(f"{src}: {what} lasts {duration:g} s; at most {L.MAX_DURATION:g} s")
    steps = duration * sc.simulation.physics_rate
    if steps > L.MAX_PHYSICS_STEPS:
        raise ScenarioError(f"{src}: [simulation] physics_rate = {sc.simulation.physics_rate:g} "
                            f"Hz over the target's {duration:g} s gives {steps:.4g} physics "
                            f"steps; at most {L.MAX_PHYSICS_STEPS}")
    v_obs = max((abs(c) for o in sc.obstacles for c in (*o.velocity,
                 *(v for _, sv in o.segments for v in sv))), default=0.0)
    sub = ((v_obs * math.sqrt(2.0) + 2.0 * sc.planner.vmax) * duration + length) \
        / L.PLANNER_RESOLUTION
    if sub > L.MAX_PLANNER_SUBSTEPS:
        raise ScenarioError(f"{src}: obstacle speeds up to {v_obs:g} m/s, [planner] vmax = "
                            f"{sc.planner.vmax:g} m/s and a {length:.4g} m target over "
                            f"{duration:g} s give {sub:.4g} planner sub-steps per motion; at "
                            f"most {L.MAX_PLANNER_SUBSTEPS}")


def _check_grid(src: str, bounds: tuple[float, float, float, float], duration: float) -> None:
    """Refuse a feasible region whose planner grid (:mod:`uavarm.limits`) is too large."""
    xmin, xmax, zmin, zmax = bounds
    cells = (math.floor((xmax - xmin) / L.PLANNER_GRID_CELL) + 2) * \
        (math.floor((zmax - zmin) / L.PLANNER_GRID_CELL) + 2)
    if cells > L.MAX_PLANNER_GRID_CELLS:
        raise ScenarioError(f"{src}: the feasible region spans {xmax - xmin:.4g} m x "
                            f"{zmax - zmin:.4g} m, {cells:.4g} planner grid cells of "
                            f"{L.PLANNER_GRID_CELL:g} m; at most {L.MAX_PLANNER_GRID_CELLS} "
                            f"(a smaller [target])")
    points = cells * (math.ceil(duration / L.PLANNER_GRID_STEP) + 1)
    if points > L.MAX_PLANNER_GRID_POINTS:
        raise ScenarioError(f"{src}: the feasible region's {cells:.4g} planner grid cells over "
                            f"{duration:g} s give {points:.4g} space-time grid points; at most "
                            f"{L.MAX_PLANNER_GRID_POINTS} (a shorter or smaller [target])")


def embedded_scenarios() -> dict[str, Path]:
    """Embedded scenarios by name."""
    return {p.stem: p for p in sorted(SCENARIO_DIR.glob("*.toml"))}


def scenario_for_robot(robot: str) -> Scenario:
    """The embedded scenario made for shipped variant ``robot`` (its ``robot`` key names it;
    the first by file name if several do), else the default scenario with ``robot`` in it:
    the task each variant flies in ``uavarm compare``."""
    for path in embedded_scenarios().values():
        sc = load_scenario(path)
        if sc.robot == robot:
            return sc
    return replace(load_scenario(), robot=robot)


def with_robot(scenario: Scenario, urdf: str | os.PathLike[str] | None = None,
               lock: dict[str, float] | None = None) -> Scenario:
    """``scenario`` flown by another robot and/or with more joints locked: ``urdf`` a shipped
    variant's name or a URDF file (the scenario's own locks then go: they belong to its robot),
    ``lock`` {joint: angle [rad]} merged over the locks.

    Raises
    ------
    ModelError
        For a URDF name that is neither a shipped variant nor a file.
    """
    changes: dict[str, Any] = {}
    if urdf:
        from uavarm.robots import find_urdf, urdf_dir

        path = find_urdf(str(urdf))  # a shipped variant keeps its name, a file its full path
        shipped = path.parent == urdf_dir() and path.stem == str(urdf)
        changes["robot"] = str(urdf) if shipped else str(path.resolve())
        changes["lock"] = ()
    if lock:
        merged = dict(changes.get("lock", scenario.lock)) | dict(lock)
        changes["lock"] = tuple(sorted(merged.items()))
    return replace(scenario, **changes) if changes else scenario


def load_scenario(spec: str | os.PathLike[str] | None = None) -> Scenario:
    """Load a scenario: a path to a TOML file, or the name of an embedded one (default).

    Raises
    ------
    ScenarioError
        A missing file, an unknown embedded name, or any validation error.
    """
    spec = DEFAULT_SCENARIO if spec is None else spec
    s = str(spec)
    if len(s) > L.MAX_NAME_CHARS:
        raise ScenarioError(f"scenario {s[:40]!r}... is {len(s)} characters long; a file or "
                            f"an embedded name has at most {L.MAX_NAME_CHARS}")
    embedded = embedded_scenarios()
    if s in embedded:
        path = embedded[s]
    else:
        path = Path(s)
        if not path.suffix == ".toml" and not path.exists():
            raise ScenarioError(f"scenario {s!r} is neither a file nor an embedded scenario "
                                f"({', '.join(embedded)})")
    if why := input_problem(path, L.MAX_INPUT_BYTES):
        raise ScenarioError(f"{path}: {why}")
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot be read ({exc})") from None
    return parse_scenario(text, str(path), path.parent, default_name=path.stem)


def build_region(scenario: Scenario, robot=None, target=None):
    """The :class:`~uavarm.feasible.FeasibleRegion` of a scenario (robot and target built if
    not given)."""
    from uavarm.feasible import FeasibleRegion

    robot = robot if robot is not None else scenario.load_robot()
    target = target if target is not None else scenario.build_target()
    r = scenario.region
    region = FeasibleRegion.from_robot(robot, target, r.z_min, r.erosion, r.elbow,
                                       r.moment_fraction or None)
    _check_grid(scenario.source, region.bounds, target.duration)
    return region
