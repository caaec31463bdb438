"""The paper's experiments on the closed loop: one tracking run, and the instability study.

* :func:`track_scenario`: a scenario's closed loop (what ``uavarm track`` runs) with any base
  trajectory: the planner's, a CSV or a PX4 log (:func:`load_base_trajectory`).
* :func:`instability_experiment`: nominal vs heavy arm x reactive vs compensated base control
  x true vs estimated pose, for the RL arm controller (and any other arm controller named), with
  a table (:func:`format_instability_table`) and the data of the paper's "effects of the
  manipulator motion" figure (base trajectory and pitch over time, per case).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planners.errors import InvalidParameterError, TrajectoryFileError
from planners.trajectory import BaseTrajectory
from uavarm._io import input_problem
from uavarm.disturbance import CONDITIONS as COMPARE_CONDITIONS
from uavarm.disturbance import (  # noqa: F401 (condition_setup re-exported for callers)
    HEAVY_SCALE,
    Disturbance,
    condition_setup,
    scale_arm_mass,
)
from uavarm.errors import SimulationError, UnreachableError
from uavarm.limits import MAX_INPUT_BYTES
from uavarm.loop import (  # noqa: F401 (re-exported for the callers of this module)
    base_controller,
    base_start,
    build_arm_controller,
    run_closed_loop,
    sim_settings,
)
from uavarm.model import AerialManipulator
from uavarm.scenario import Scenario
from uavarm.sim import SimResult, SimSettings, check_base_trajectory, simulate
from uavarm.targets import Target

_LOG_MARGIN = 0.5  # [s] a log window is read this much longer than the target (10 Hz samples)


def load_base_trajectory(path: str | os.PathLike, scenario: Scenario, robot: AerialManipulator,
                         target: Target, *, log_start: float = 0.0,
                         heading_deg: float | None = None) -> BaseTrajectory:
    """A base trajectory from a file: CSV (``t, x, z, pitch[, rates]``, used as is) or a PX4
    ``.ulg`` (the window ``[log_start, log_start + target duration]`` of the log, put at the
    scenario's base start and the target's first time; see :mod:`planners.flightlog`).

    Raises
    ------
    SimulationError
        For an unreadable or malformed file (the message names the file, row or column).
    """
    p = Path(path)
    if why := input_problem(p, MAX_INPUT_BYTES):
        raise SimulationError(f"--base-trajectory: {p}: {why}")
    try:
        if p.suffix.lower() == ".ulg":
            from planners.flightlog import read_ulog

            origin = base_start(scenario, robot, target)
            return read_ulog(p, start=log_start, duration=target.duration + _LOG_MARGIN,
                             t0=float(target.t[0]), origin=(float(origin[0]), float(origin[1])),
                             heading_deg=heading_deg)
        return BaseTrajectory.from_csv(p)
    except (TrajectoryFileError, InvalidParameterError) as exc:
        raise SimulationError(f"--base-trajectory: {exc}") from None


@dataclass(frozen=True, eq=False)
class TrackResult:
    """One closed-loop run of a scenario."""

    sim: SimResult
    training: dict[str, Any] | None  # the RL training's figures (None for other controllers)
    base_source: str  # "plan", or the file the base trajectory came from
    controller: dict[str, Any] | None = None  # the MPC's solver figures (None for others)

    def figures(self) -> dict[str, Any]:
        """JSON-ready figures (``uavarm track --json``)."""
        out = self.sim.figures()
        out["base_source"] = self.base_source
        if self.training is not None:
            out["training"] = self.training
        if self.controller is not None:
            out["controller"] = self.controller
        return out


def mpc_figures(arm) -> dict[str, Any] | None:
    """Solver figures of an :class:`~uavarm.control.mpc.MpcArm` after a run (None for another
    controller): step and solver time per step [ms], iterations, fallbacks and their lines,
    the steps IPOPT resolved after the SQP (or Fatrop) failed, and how the solver was built."""
    mpc = getattr(arm, "mpc", None)
    if mpc is None or not mpc.stats.wall_s:
        return None
    st = mpc.stats
    wall = np.asarray(st.wall_s[1:] or st.wall_s)
    solver = np.asarray(st.solver_s[1:] or st.solver_s)
    return {"step_median_ms": 1e3 * float(np.median(wall)),
            "step_p95_ms": 1e3 * float(np.percentile(wall, 95)),
            "solver_median_ms": 1e3 * float(np.nanmedian(solver)) if np.any(
                np.isfinite(solver)) else None,
            "iterations_median": float(np.median(st.iterations)), "fallbacks": len(st.fallbacks),
            "resolved": len(st.resolved),
            "fallback_events": list(st.events), "compiled": mpc.compiled,
            "codegen": mpc.codegen_note, "setup_s": mpc.setup_s}


def track_scenario(scenario: Scenario, base: BaseTrajectory, *, controller: str = "rl",
                   base_source: str = "plan", seed: int | None = None,
                   episodes: int | None = None, robot: AerialManipulator | None = None,
                   disturbance: Disturbance | None = None,
                   settings: SimSettings | None = None, base_control: str | None = None,
                   arm_controller=None, agents: str | os.PathLike | None = None
                   ) -> TrackResult:
    """Run a scenario's closed loop on ``base`` with the named arm controller.

    The robot is the scenario's with ``[disturbance] arm_mass_scale`` applied; the RL controller
    is trained on that robot and ``base``. ``disturbance``, ``settings`` and ``base_control``
    override the scenario's sections; ``arm_controller`` a ready controller.

    Raises
    ------
    SimulationError, UnreachableError
        A base trajectory that does not cover the target or leaves the arm's reach of it.
    """
    seed = scenario.seed if seed is None else seed
    d = disturbance if disturbance is not None else Disturbance.from_spec(scenario.disturbance)
    robot = robot if robot is not None else scenario.load_robot()
    robot = scale_arm_mass(robot, d.arm_mass_scale)
    target = scenario.build_target()
    check_base_trajectory(robot, target, base, base_source)
    training = None
    if arm_controller is None:
        arm_controller, training = build_arm_controller(controller, robot, target, base,
                                                        scenario, seed, episodes=episodes,
                                                        agents=agents)
    sim = run_closed_loop(scenario, base, arm_controller, seed=seed, disturbance=d,
                          settings=settings, base_control=base_control, robot=robot,
                          base_source=base_source)
    return TrackResult(sim=sim, training=training, base_source=base_source,
                       controller=mpc_figures(arm_controller))


# ---------------------------------------------------------------------- instability study
@dataclass(frozen=True, eq=False)
class InstabilityCase:
    """One cell of the instability study, with its figure data."""

    controller: str
    arm: str  # "nominal" or "heavy"
    base_control: str  # "reactive" or "compensated"
    pose: str  # "true" or "estimated"
    sim: SimResult

    @property
    def name(self) -> str:
        """The case as a file name: ``controller_arm_basecontrol_pose``."""
        return f"{self.controller}_{self.arm}_{self.base_control}_{self.pose}"

    def row(self) -> dict[str, Any]:
        m = self.sim.metrics
        return {"controller": self.controller, "arm": self.arm,
                "base_control": self.base_control, "pose": self.pose,
                "completed": self.sim.completed, "simulated_s": self.sim.simulated_seconds,
                "max_base_deviation_m": self.sim.max_base_deviation_m,
                "max_pitch_rad": self.sim.max_pitch_rad, "rmse_m": m.rmse_m,
                "ade_m": m.ade_m, "accuracy_pct": m.accuracy_pct,
                "estimation_rmse_m": self.sim.estimation_rmse_m,
                "events": [e.as_dict() for e in self.sim.events]}

    def series(self) -> dict[str, NDArray]:
        """The figure's data: time, true and planned base (x, z) and pitch."""
        s = self.sim
        return {"t": s.t, "x": s.base[:, 0], "z": s.base[:, 1], "pitch": s.base[:, 2],
                "x_plan": s.base_plan[:, 0], "z_plan": s.base_plan[:, 1],
                "pitch_plan": s.base_plan[:, 2]}


def hover_moment_check(robot: AerialManipulator, target: Target,
                       base: BaseTrajectory) -> dict[str, float]:
    """Can the rotors hold the arm's weight along ``base``? At every target sample, the pitch
    moment [N m] the arm's weight puts on the body with the arm on the target (IK from the
    planned pose), against the largest moment the two rotor pairs give while carrying the
    vehicle's weight (:meth:`AerialManipulator.hover_moment_budget`). Where the first exceeds
    the second no base controller can keep the vehicle level and on its plan there (the arm's
    dynamic moments come on top); off the plan, the arm's configuration and its moment change.

    Returns
    -------
    dict
        ``hover_moment_max_Nm``, ``hover_moment_median_Nm``, ``moment_budget_Nm`` and
        ``over_budget_pct`` (share of the samples [%]); samples the arm cannot reach are left
        out (``unreachable_samples``).
    """
    b = base.at(target.t)
    q = []
    for k in range(target.n):
        try:
            q.append(robot.ik(target.p[k], base=np.array((b.x[k], b.z[k], b.pitch[k]))))
        except UnreachableError:
            continue
    budget = robot.hover_moment_budget()
    if not q:
        return {"hover_moment_max_Nm": math.nan, "hover_moment_median_Nm": math.nan,
                "moment_budget_Nm": budget, "over_budget_pct": math.nan,
                "unreachable_samples": target.n}
    m = np.abs(robot.hover_pitch_moment(np.array(q)))
    return {"hover_moment_max_Nm": float(m.max()), "hover_moment_median_Nm": float(
        np.median(m)), "moment_budget_Nm": budget,
        "over_budget_pct": 100.0 * float(np.mean(m > budget)),
        "unreachable_samples": target.n - len(q)}


@dataclass(frozen=True, eq=False)
class InstabilityResult:
    """All cells, and per arm the :func:`hover_moment_check` of the plan; :meth:`goals`
    checks the issue's goal figures on it."""

    cases: tuple[InstabilityCase, ...]
    moments: dict[str, dict[str, float]] = field(default_factory=dict)
    heavy_scale: float = HEAVY_SCALE

    def rows(self) -> list[dict[str, Any]]:
        return [c.row() for c in self.cases]

    def case(self, controller: str, arm: str, base_control: str, pose: str) -> InstabilityCase:
        for c in self.cases:
            if (c.controller, c.arm, c.base_control, c.pose) == (controller, arm, base_control,
                                                                 pose):
                return c
        raise KeyError((controller, arm, base_control, pose))

    def goals(self) -> list[dict[str, Any]]:
        """Per controller and pose source: the heavy arm's reactive / compensated deviation
        ratio (goal >= 3) and the accuracy drop from the nominal arm (goal <= 2 points), both
        with the compensated base.

        The ratio compares the largest deviations over the time both runs cover: a run stopped
        by an event (the target out of reach, the pitch limit) has flown less, and its
        deviation up to the stop is set against the other's over the same span."""
        out = []
        keys = sorted({(c.controller, c.pose) for c in self.cases})
        for ctl, pose in keys:
            hr = self.case(ctl, "heavy", "reactive", pose).sim
            hc = self.case(ctl, "heavy", "compensated", pose).sim
            nc = self.case(ctl, "nominal", "compensated", pose).sim
            span = min(hr.t[-1], hc.t[-1])
            dev_r = float(hr.base_deviation[hr.t <= span + 1e-9].max())
            dev_c = float(hc.base_deviation[hc.t <= span + 1e-9].max())
            ratio = dev_r / max(dev_c, 1e-12)
            drop = nc.metrics.accuracy_pct - hc.metrics.accuracy_pct
            out.append({"controller": ctl, "pose": pose, "deviation_ratio": ratio,
                        "common_span_s": float(span - hr.t[0]),
                        "deviation_goal_met": bool(ratio >= 3.0 and hc.completed),
                        "accuracy_drop_points": drop,
                        "accuracy_goal_met": bool(drop <= 2.0 and hc.completed and nc.completed),
                        "heavy_compensated_completed": hc.completed,
                        "heavy_reactive_completed": hr.completed})
        return out


def instability_experiment(scenario: Scenario, base: BaseTrajectory, *,
                           controllers: tuple[str, ...] = ("rl",),
                           heavy_scale: float = HEAVY_SCALE, episodes: int | None = None,
                           seed: int | None = None, duration: float | None = None
                           ) -> InstabilityResult:
    """Nominal vs heavy arm x reactive vs compensated x true vs estimated pose.

    The heavy arm is the scenario's robot with its arm masses scaled by ``heavy_scale`` (2: the
    ``quadrotor_2link_heavy`` variant). Each arm controller is built once per arm (the RL
    controller trained on that arm and ``base``) and reused across the four base/pose cells.
    ``duration`` shortens the runs (tests).
    """
    seed = scenario.seed if seed is None else seed
    target = scenario.build_target()
    nominal = scale_arm_mass(scenario.load_robot(), scenario.disturbance.arm_mass_scale)
    arms = {"nominal": nominal, "heavy": scale_arm_mass(scenario.load_robot(),
                                                       heavy_scale *
                                                       scenario.disturbance.arm_mass_scale)}
    base_d = Disturbance.from_spec(scenario.disturbance)
    settings = sim_settings(scenario)
    cases = []
    moments = {name: hover_moment_check(robot, target, base) for name, robot in arms.items()}
    for ctl_name in controllers:
        for arm_name, robot in arms.items():
            check_base_trajectory(robot, target, base)
            ctl, _ = build_arm_controller(ctl_name, robot, target, base, scenario, seed,
                                          episodes=episodes)
            for mode in ("reactive", "compensated"):
                for pose in ("true", "estimated"):
                    d = replace(base_d, use_estimate=pose == "estimated",
                                arm_mass_scale=base_d.arm_mass_scale *
                                (heavy_scale if arm_name == "heavy" else 1.0))
                    sim = simulate(robot, base, target, ctl, settings, d,
                                   base_control=base_controller(scenario, robot, base, target,
                                                                settings, mode),
                                   seed=seed, duration=duration)
                    cases.append(InstabilityCase(ctl_name, arm_name, mode, pose, sim))
    return InstabilityResult(tuple(cases), moments, float(heavy_scale))


def format_instability_table(result: InstabilityResult) -> str:
    """The study as a Markdown table, then the goal figures."""
    head = ("| controller | arm | base control | pose | completed | max base dev. [m] | "
            "max pitch [rad] | RMSE [m] | accuracy [%] | est. RMSE [m] |")
    lines = [head, "|" + "---|" * 10]
    for r in result.rows():
        done = "yes" if r["completed"] else (f"no: {r['events'][0]['kind']} at "
                                             f"{r['events'][0]['t']:.2f} s")
        lines.append(f"| {r['controller']} | {r['arm']} | {r['base_control']} | {r['pose']} | "
                     f"{done} | {r['max_base_deviation_m']:.4f} | {r['max_pitch_rad']:.4f} | "
                     f"{r['rmse_m']:.4f} | {r['accuracy_pct']:.2f} | "
                     f"{r['estimation_rmse_m']:.4f} |")
    lines.append("")
    for arm, m in result.moments.items():
        scale = f" (arm masses x{result.heavy_scale:g})" if arm == "heavy" else ""
        lines.append(f"{arm} arm{scale}: its weight needs up to {m['hover_moment_max_Nm']:.2f} "
                     f"N m of pitch moment along the plan (median "
                     f"{m['hover_moment_median_Nm']:.2f}); the rotors give at most "
                     f"{m['moment_budget_Nm']:.2f} N m while carrying the vehicle; over budget "
                     f"at {m['over_budget_pct']:.0f} % of the target samples"
                     + (": the vehicle cannot stay on its plan there" if m["over_budget_pct"] > 0
                        else ""))
    for g in result.goals():
        lines.append(f"{g['controller']}, {g['pose']} pose: heavy arm reactive/compensated "
                     f"deviation ratio {g['deviation_ratio']:.2f} over the first "
                     f"{g['common_span_s']:.2f} s (goal >= 3: "
                     f"{'met' if g['deviation_goal_met'] else 'not met'}); accuracy drop from "
                     f"nominal {g['accuracy_drop_points']:.2f} points (goal <= 2: "
                     f"{'met' if g['accuracy_goal_met'] else 'not met'})")
    return "\n".join(lines)


# ---------------------------------------------------------------------- RL vs MPC
COMPARE_CONTROLLERS = ("rl", "mpc", "baseline")


class _TimedArm:
    """An arm controller whose steps are timed (compute per step)."""

    def __init__(self, inner) -> None:
        self.inner, self.name, self.seconds = inner, inner.name, []
        if hasattr(inner, "initial_arm"):
            self.initial_arm = inner.initial_arm

    def reset(self) -> None:
        self.inner.reset()
        self.seconds = []

    def step(self, t, q_arm, v_arm, base):
        import time

        began = time.perf_counter()
        tau = self.inner.step(t, q_arm, v_arm, base)
        self.seconds.append(time.perf_counter() - began)
        return tau


def compare_controllers(scenario: Scenario, base: BaseTrajectory, *,
                        controllers: tuple[str, ...] = COMPARE_CONTROLLERS,
                        conditions: tuple = COMPARE_CONDITIONS, seed: int | None = None,
                        episodes: int | None = None, duration: float | None = None,
                        agents: str | os.PathLike | None = None,
                        keep: dict[tuple[str, str], SimResult] | None = None
                        ) -> list[dict[str, Any]]:
    """RL (the Q-learner), the CasADi MPC, the computed-torque baseline and the DP optimum of
    the Q-learner's MDP on the same arm and base motion, under each condition.

    Each controller is built once per arm (the RL controller trained on it); every row gives
    RMSE, ADE, accuracy, max torque, control effort (mean sum of squared torques), compute
    time per step and set-up or training time, and whether the run completed. A ``dqn``
    controller is the agent trained once on the nominal arm (its ``setup_s`` is its training
    time, ``train_env_steps`` its budget); the heavy arm flies that same agent. ``keep``, when
    given, receives every run's :class:`SimResult` by (controller, condition).
    """
    import time

    seed = scenario.seed if seed is None else seed
    target = scenario.build_target()
    rows: list[dict[str, Any]] = []
    built: dict[tuple[str, float], tuple[Any, float, dict | None]] = {}
    settings = sim_settings(scenario)
    base_d = Disturbance.from_spec(scenario.disturbance)
    for cond, mode, factor, changes in conditions:
        scale = base_d.arm_mass_scale * factor
        robot = scale_arm_mass(scenario.load_robot(), scale)
        for name in controllers:
            key = (name, scale)
            if key not in built:
                began = time.perf_counter()
                ctl, training = build_arm_controller(name, robot, target, base, scenario, seed,
                                                     episodes=episodes, agents=agents,
                                                     fit_bins=True)
                setup = time.perf_counter() - began
                if name == "dqn":  # the agent's own training time, not its loading
                    setup = training["train_seconds"]
                built[key] = (ctl, setup, training)
            ctl, setup, training = built[key]
            timed = _TimedArm(ctl)
            d = replace(base_d, arm_mass_scale=scale, **changes)
            sim = simulate(robot, base, target, timed, replace(settings, base_mode=mode), d,
                           base_control=base_controller(scenario, robot, base, target,
                                                        settings),
                           seed=seed, duration=duration)
            if keep is not None:
                keep[(name, cond)] = sim
            m = sim.metrics
            rows.append({
                "controller": name, "condition": cond, "completed": sim.completed,
                "events": [e.as_dict() for e in sim.events], "rmse_m": m.rmse_m,
                "ade_m": m.ade_m, "accuracy_pct": m.accuracy_pct,
                "flown_fraction": m.flown_fraction,
                "max_abs_tau_Nm": float(np.abs(sim.tau_arm).max()),
                "effort_Nm2": float(np.mean(np.sum(sim.tau_arm ** 2, axis=1))),
                "step_ms": 1e3 * float(np.median(timed.seconds)) if timed.seconds else None,
                "setup_s": setup, "max_base_deviation_m": sim.max_base_deviation_m,
                "max_pitch_rad": sim.max_pitch_rad,
                "train_env_steps": training.get("env_steps") if name == "dqn" else None,
                "note": training.get("note") if training else None})
            if name == "rl" and training is not None and cond == conditions[0][0]:
                rows.append({"controller": "dp optimum (grid)", "condition": "grid",
                             "completed": True, "events": [], "rmse_m": training["dp_rmse_m"],
                             "ade_m": None, "accuracy_pct": None, "max_abs_tau_Nm": None,
                             "effort_Nm2": None, "step_ms": None, "setup_s": None,
                             "max_base_deviation_m": None, "max_pitch_rad": None})
    return rows


@dataclass(frozen=True)
class CompareCell:
    """One cell of a comparison: a URDF variant on a scenario, with one seed.

    ``urdf`` is the variant's file; with ``urdf_text`` (a generated variant) it is only the
    variant's name, and the cell writes the text to a file of its own. ``conditions`` names
    some of :data:`COMPARE_CONDITIONS` (None: all); ``keep_runs`` returns every run's files
    (``runs/VARIANT_sSEED_CONTROLLER_CONDITION.csv``, ``_events.csv``, ``.json``)."""

    scenario: Scenario
    urdf: str
    seed: int
    episodes: int | None = None
    duration: float | None = None  # [s] of each run (None: the target's)
    agents: str | None = None
    replan: bool = False
    keep_runs: bool = False
    urdf_text: str | None = None
    conditions: tuple[str, ...] | None = None

    @property
    def variant(self) -> str:
        return self.urdf if self.urdf_text is not None else Path(self.urdf).stem

    def inputs(self) -> dict[str, Any]:
        """What fixes the cell's result, as JSON (the study's digest)."""
        from uavarm.studies.inputs import file_digest, scenario_digest, text_digest

        urdf = text_digest(self.urdf_text) if self.urdf_text is not None else \
            file_digest(self.urdf)
        agent = None
        if self.agents is not None or self.urdf_text is None:
            from uavarm.control.dqn import find_agent

            found = find_agent(self.variant, self.agents)
            agent = file_digest(Path(found) / "dqn.zip") if found is not None and \
                (Path(found) / "dqn.zip").is_file() else None
        return {"variant": self.variant, "seed": self.seed, "scenario": self.scenario.name,
                "scenario_sha256": scenario_digest(self.scenario), "urdf_sha256": urdf,
                "agent_sha256": agent, "episodes": self.episodes, "duration_s": self.duration,
                "replan": self.replan, "keep_runs": self.keep_runs,
                "conditions": list(self.conditions) if self.conditions else None}


def compare_cell(cell: CompareCell):
    """Plan the scenario with the cell's variant, then :func:`compare_controllers` with its
    seed: a :class:`uavarm.studies.CellOutput` whose result is ``{"variant", "scenario", "seed",
    "rows", "error", "base", "notes"}`` (and the runs' files when ``keep_runs``).

    A variant that cannot plan the task itself (its feasible region is empty, or no flyable
    plan is found) is run on the plan of the scenario's own robot when that keeps the target
    within the variant's reach: the same base motion for both, as in the instability study. The
    result says which plan was flown (``base``) and why. An error of the variant's own making
    (a URDF that does not load, no plan at all) is the result's ``error``, not a failed cell."""
    import tempfile

    from uavarm.control.dqn import DEEP_HINT, deep_available, find_agent
    from uavarm.errors import UavarmError
    from uavarm.plan_cache import planned_trajectory
    from uavarm.studies.runner import CellOutput

    variant, agents = cell.variant, cell.agents
    conditions = COMPARE_CONDITIONS if cell.conditions is None else \
        tuple(c for c in COMPARE_CONDITIONS if c[0] in cell.conditions)
    controllers, notes = COMPARE_CONTROLLERS, []
    if find_agent(variant, agents) is None:
        notes.append(f"dqn: no trained agent for {variant}" + (f" in {agents}" if agents else ""))
    elif not deep_available():
        notes.append(f"dqn: {DEEP_HINT}")
    else:
        controllers = (*COMPARE_CONTROLLERS, "dqn")
    head = {"variant": variant, "scenario": cell.scenario.name, "seed": cell.seed}
    files: dict[str, bytes] = {}
    with tempfile.TemporaryDirectory(prefix="uavarm-cell-") as tmp:
        urdf = cell.urdf
        if cell.urdf_text is not None:
            urdf = str(Path(tmp) / f"{variant}.urdf")
            Path(urdf).write_text(cell.urdf_text, encoding="utf-8")
        sc = replace(cell.scenario, robot=str(urdf))  # planned with the scenario's seed
        try:
            try:
                base, source = planned_trajectory(sc, replan=cell.replan)[0], "its own plan"
            except UavarmError as own:
                try:
                    base = planned_trajectory(cell.scenario, replan=cell.replan)[0]
                    check_base_trajectory(sc.load_robot(), sc.build_target(), base,
                                          f"the {Path(cell.scenario.robot).stem} plan")
                except (UavarmError, SimulationError):
                    raise own from None
                source = f"the {Path(cell.scenario.robot).stem} plan (its own failed: {own})"
            sims: dict[tuple[str, str], SimResult] | None = {} if cell.keep_runs else None
            rows = [{"variant": variant, "seed": cell.seed, **r}
                    for r in compare_controllers(sc, base, controllers=controllers,
                                                 conditions=conditions, seed=cell.seed,
                                                 episodes=cell.episodes,
                                                 duration=cell.duration, agents=agents,
                                                 keep=sims)]
            if sims:
                from uavarm._io import safe_stem
                from uavarm.artifacts import run_meta, write_run_files

                folder = Path(tmp) / "runs"
                folder.mkdir()
                for (ctl, cond), sim in sims.items():
                    name = safe_stem(f"{variant}_s{cell.seed}_{ctl}_{cond}")
                    write_run_files(folder, name, sim, run_meta(
                        sc, sim, variant=variant, seed=cell.seed, controller=ctl,
                        condition=cond))
                files = {f"runs/{f.name}": f.read_bytes() for f in sorted(folder.iterdir())}
            result = {**head, "rows": rows, "error": None, "base": source, "notes": notes}
        except (UavarmError, SimulationError, ValueError) as exc:
            result = {**head, "rows": [], "error": f"{type(exc).__name__}: {exc}",
                      "base": None, "notes": notes}
    return CellOutput(result, files)


def comparison_study(cells: list[CompareCell], kind: str = "compare"):
    """The :class:`uavarm.studies.Study` of ``cells``: keys ``VARIANT_sSEED``."""
    from uavarm._io import safe_stem
    from uavarm.studies import Cell, Study

    return Study(kind, {"cells": len(cells)},
                 tuple(Cell(safe_stem(f"{c.variant}_s{c.seed}"), compare_cell, (c,), c.inputs())
                       for c in cells))


def merge_seeds(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One result per variant (in the order first seen): the rows of all its seeds, the first
    error, the plan flown and the notes."""
    merged: dict[str, dict[str, Any]] = {}
    for r in results:
        m = merged.setdefault(r["variant"], {"variant": r["variant"], "scenario": r["scenario"],
                                             "rows": [], "error": None, "base": r["base"],
                                             "notes": list(r["notes"])})
        m["rows"] += r["rows"]
        m["error"] = m["error"] or r["error"]
        m["base"] = m["base"] or r["base"]
    return list(merged.values())


def run_comparison(tasks: list[tuple[Scenario, Path]], *, seeds: int = 1, workers: int = 1,
                   episodes: int | None = None, duration: float | None = None,
                   say=lambda line: None, agents: str | os.PathLike | None = None,
                   replan: bool = False, out: Path | None = None, backend: str = "local",
                   address: str | None = None, resume: bool = False, progress: bool = False
                   ) -> list[dict[str, Any]]:
    """:func:`compare_controllers` on every (scenario, URDF) task and seed, each URDF planned
    with its own arm on its scenario (or its cached plan, unless ``replan``): a study of one
    cell per variant and seed (:func:`compare_cell`) on ``backend``
    (:func:`uavarm.studies.run_study`); one result per task with its rows or its error.

    With ``out``, the study's directory: each finished cell, and every run's files under
    ``runs/``; ``resume`` goes on from the cells it holds.

    A cell that failed (it raised, or its worker died more often than the retries allow) is
    its variant's ``error``, with the cell's key; the other cells' rows stay.

    Raises
    ------
    uavarm.studies.StudyError, uavarm.studies.StudyInterrupted
        As :func:`uavarm.studies.run_study`.
    """
    agents = None if agents is None else str(Path(agents).resolve())
    cells = [CompareCell(sc, str(Path(u).resolve()), sc.seed + s, episodes, duration, agents,
                         replan, out is not None)
             for sc, u in tasks for s in range(seeds)]
    return run_compare_cells(cells, workers=workers, say=say, out=out, backend=backend,
                             address=address, resume=resume, progress=progress)


def run_compare_cells(cells: list[CompareCell], *, kind: str = "compare",
                      **study: Any) -> list[dict[str, Any]]:
    """Run ``cells`` as one study (``study``: :func:`uavarm.studies.run_study`'s keywords) and
    merge them per variant (:func:`merge_seeds`); a failed cell is its variant's ``error``."""
    from uavarm.studies import run_study

    plan = comparison_study(cells, kind)
    done = run_study(plan, **study)
    failed = {f.key: f for f in done.failures}
    results = []
    for c in plan.cells:
        if c.key in done.results:
            results.append(done.results[c.key])
        elif c.key in failed:
            results.append({"variant": c.inputs["variant"], "scenario": c.inputs["scenario"],
                            "seed": c.inputs["seed"], "rows": [], "base": None, "notes": [],
                            "error": f"cell {c.key} failed: {failed[c.key].error}"})
    return merge_seeds(results)


def format_comparison(results: list[dict[str, Any]]) -> str:
    """One table: the mean over seeds per variant, condition and controller."""
    head = (f"{'variant':<24}{'condition':<22}{'controller':<19}{'done':>5} {'RMSE[m]':>9} "
            f"{'ADE[m]':>9} {'acc[%]':>7} {'max|tau|':>9} {'effort':>8} {'step[ms]':>9} "
            f"{'setup[s]':>9}")
    lines = [head, "-" * len(head)]

    def num(v, fmt):
        return format(v, fmt) if isinstance(v, int | float) and v is not None and \
            np.isfinite(v) else "-"

    for res in results:
        if res["error"]:
            lines.append(f"{res['variant']:<24}{res['error']}")
            continue
        groups: dict[tuple[str, str], list[dict]] = {}
        for r in res["rows"]:
            groups.setdefault((r["condition"], r["controller"]), []).append(r)
        if res.get("scenario") not in (None, "default"):
            lines.append(f"{res['variant']:<24}task: scenario {res['scenario']}")
        if res.get("base") and res["base"] != "its own plan":
            lines.append(f"{res['variant']:<24}flies {res['base']}")
        for note in res.get("notes", []) + sorted({r["note"] for r in res["rows"]
                                                    if r.get("note")}):
            lines.append(f"{res['variant']:<24}{note}")
        budget = next((r for r in res["rows"] if r.get("train_env_steps")), None)
        if budget is not None:
            lines.append(f"{res['variant']:<24}dqn: trained {budget['train_env_steps']} env "
                         f"steps in {budget['setup_s']:.0f} s (setup[s] of its rows; the heavy "
                         f"arm flies the nominal arm's agent)")
        for (cond, ctl), rows in groups.items():
            def mean(key, rows=rows):
                vals = [r[key] for r in rows if r[key] is not None]
                return float(np.mean(vals)) if vals else None
            done = f"{sum(r['completed'] for r in rows)}/{len(rows)}"
            lines.append(f"{res['variant']:<24}{cond:<22}{ctl:<19}{done:>5} "
                         f"{num(mean('rmse_m'), '9.5f')} {num(mean('ade_m'), '9.5f')} "
                         f"{num(mean('accuracy_pct'), '7.2f')} "
                         f"{num(mean('max_abs_tau_Nm'), '9.2f')} "
                         f"{num(mean('effort_Nm2'), '8.2f')} {num(mean('step_ms'), '9.3f')} "
                         f"{num(mean('setup_s'), '9.2f')}")
    return "\n".join(lines)
