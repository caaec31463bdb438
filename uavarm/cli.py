"""The ``uavarm`` command line: parses, loads, calls one function, prints.

Errors of the user's making (a bad file, field or value) print one line on stderr and exit with
code 2; no traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from planners.errors import (
    InvalidParameterError,
    PlanningError,
    TrajectoryFileError,
    TrajectoryLimitError,
)
from uavarm import limits
from uavarm.control import ARM_CONTROLLERS, TRACK_CONTROLLERS
from uavarm.errors import UavarmError
from uavarm.studies.runner import StudyInterrupted

EXIT_USAGE = 2

#: The exit code of a run that stopped before the end of its task (its figures say where).
EXIT_INCOMPLETE = 3

#: What the CLI reports as one line and exit code 2: uavarm's errors and those of ``planners``
#: (which knows nothing of uavarm), so that no error of the project reaches a user as a traceback.
USER_ERRORS = (UavarmError, InvalidParameterError, TrajectoryLimitError, TrajectoryFileError,
               PlanningError)


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr (exit code 2), like the others."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _print_summary(s: dict[str, Any]) -> None:
    t, m = s["thrust"], s["mass_kg"]
    print(f"{s['name']}  ({s['source']})")
    print(f"  nq = {s['nq']}, nv = {s['nv']}; base: {s['base']['joints']}, "
          f"body link '{s['base']['body_link']}'")
    print(f"  EE frame '{s['ee_frame']}'; mount (x, z) = {s['mount_offset_m']} m in the body frame")
    if s["locked_joints"]:
        print("  locked: " + ", ".join(f"{j['name']} at {j['angle_rad']:g} rad"
                                       for j in s["locked_joints"]))
    if s["axis_projection_rad"] > 0.0:
        print(f"  arm axes turned onto ±y by up to {s['axis_projection_rad']:.3g} rad "
              f"(rounded angles in the file)")
    print("  arm joints:")
    for j in s["arm_joints"]:
        print(f"    {j['name']:<10} [{j['lower_rad']:+.3f}, {j['upper_rad']:+.3f}] rad  "
              f"effort {j['effort_Nm']:g} N m  velocity {j['velocity_rad_s']:g} rad/s  "
              f"axis {j['axis']}  link mass {j['link_mass_kg']:g} kg")
    lengths = ", ".join(f"{v:.4g}" for v in s["link_lengths_m"])
    r0, r1 = s["reach_annulus_m"]
    print(f"  link lengths {lengths} m; reach {s['reach_m']:.4g} m; "
          f"annulus [{r0:.4f}, {r1:.4f}] m from the shoulder")
    print(f"  mass: total {m['total']:.4g} kg (body {m['body']:.4g}, arm {m['arm']:.4g})")
    print(f"  thrust: 0-{t['max_thrust_per_side_N']:g} N per side, "
          f"rotor arm {t['rotor_arm_m']:g} m, pitch limit ±{t['pitch_limit_rad']:g} rad; "
          f"hover needs "
          f"{100 * t['hover_thrust_fraction']:.0f} % of full thrust")


def _lock_pair(text: str) -> tuple[str, float]:
    """``NAME=ANGLE`` [rad] of ``--lock``."""
    name, sep, angle = text.partition("=")
    try:
        value = float(angle)
    except ValueError:
        value = None
    if not sep or not name or value is None:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=ANGLE, a joint name and an "
                                         f"angle in radians (e.g. wrist_roll=0)")
    return name, value


def _robot_arguments(p: argparse.ArgumentParser, urdf: bool = True) -> None:
    """``--urdf`` and ``--lock``: the robot of a verb, over the scenario's ``robot``/``lock``."""
    if urdf:
        p.add_argument("--urdf", metavar="FILE",
                       help="robot: a URDF file or a shipped variant's name, in place of the "
                            "scenario's robot")
    p.add_argument("--lock", action="append", type=_lock_pair, default=None,
                   metavar="NAME=ANGLE",
                   help="hold arm joint NAME fixed at ANGLE [rad] (repeatable), over the "
                        "scenario's lock table; e.g. a 5-joint arm's wrist roll and yaw")
    p.add_argument("--allow-no-hover", action="store_true",
                   help="load a vehicle whose rotors cannot hold its weight at hover "
                        "(refused otherwise)")


def _scenario(args: argparse.Namespace):
    """The scenario named by ``args.scenario``, with ``--urdf`` and ``--lock`` applied."""
    from uavarm.scenario import load_scenario, with_robot

    scenario = with_robot(load_scenario(args.scenario), getattr(args, "urdf", None),
                          dict(getattr(args, "lock", None) or ()))
    if getattr(args, "allow_no_hover", False):
        scenario = replace(scenario, uav=replace(scenario.uav, allow_no_hover=True))
    return scenario


def cmd_info(args: argparse.Namespace) -> int:
    from uavarm.robots import load_robot

    robot = load_robot(args.urdf, ee_frame=args.ee_frame, lock=dict(args.lock or ()),
                       allow_no_hover=args.allow_no_hover)
    summary = robot.summary()
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        _print_summary(summary)
    return 0


_VARIANT_FLAGS = {  # CLI flag -> VariantParameters field (tuples take several values)
    "name": str, "body_mass": float, "rotor_arm": float, "max_thrust_per_side": float,
    "pitch_limit": float, "mount_offset": float, "link_lengths": float, "link_masses": float,
    "joint_lower": float, "joint_upper": float, "effort_limits": float, "velocity_limits": float,
    "mass_scale": float,
}


def cmd_urdf(args: argparse.Namespace) -> int:
    from uavarm._io import write_text_atomic
    from uavarm.model import AerialManipulator
    from uavarm.urdf_gen import VARIANTS, to_urdf

    if args.base not in VARIANTS:
        raise UavarmError(f"--from {args.base!r}: not a shipped variant "
                          f"({', '.join(VARIANTS)})")
    params = VARIANTS[args.base]
    if args.link_lengths is not None:  # other per-joint values follow the number of links
        params = params.with_links(len(args.link_lengths))
    changes: dict[str, Any] = {}
    for key in _VARIANT_FLAGS:
        val = getattr(args, key)
        if val is not None:
            changes[key] = tuple(val) if isinstance(val, list) else val
    if args.below:
        changes.update(arm_up=False, mount_offset=changes.get("mount_offset",
                                                             -abs(params.mount_offset)))
    if args.axis_minus_y:
        changes["axis_sign"] = -1
    if args.no_base_joints:
        changes["base_joints"] = False
    out = Path(args.out)
    if "name" not in changes:
        changes["name"] = out.stem
        changes["description"] = f"custom variant from {args.base}"
    params = replace(params, **changes)
    if out.exists() and not args.force:
        raise UavarmError(f"{out}: exists; pass --force to overwrite it")
    if not out.parent.is_dir():
        raise UavarmError(f"{out.parent}: no such folder")
    text = to_urdf(params)
    robot = AerialManipulator.from_xml(text, source=str(out))  # the written file must load
    if not args.allow_no_hover:
        from uavarm.robots import check_hover

        check_hover(robot)
    try:
        write_text_atomic(out, text)
    except OSError as exc:
        raise UavarmError(f"{out}: cannot write ({exc.strerror})") from None
    print(f"wrote {out}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from uavarm.report import ReportOptions, write_report

    if args.full and args.quick:
        raise UavarmError("--full and --quick contradict each other: pass one")
    scenario = _scenario(args)
    scenario.load_robot()  # a robot that does not load is bad input (exit 2), before any stage
    from uavarm.artifacts import output_path

    out = Path(args.out) if args.out else output_path(Path("docs") / "reports", scenario.name)
    # the command is its own process: two of the videos are drawn in a second one
    result = write_report(scenario, out, ReportOptions(full=args.full, quick=args.quick,
                                                       videos=not args.no_videos,
                                                       processes=True),
                          say=lambda line: _say(args, line))
    if args.json:
        from uavarm.artifacts import dumps

        print(dumps(result.metrics))
    else:
        print(f"wrote {out}/index.md in {result.seconds:.1f} s")
    if not result.complete:
        for stage, why in result.failed.items():
            print(f"uavarm: error: stage {stage} failed: {why}", file=sys.stderr)
        return 1
    return 0


def cmd_scenarios(args: argparse.Namespace) -> int:
    from uavarm.scenario import embedded_scenarios, load_scenario

    rows = []
    for name, path in embedded_scenarios().items():
        sc = load_scenario(path)
        rows.append({"name": name, "description": sc.description, "robot": sc.robot,
                     "target": sc.target.kind, "obstacles": len(sc.obstacles),
                     "file": str(path)})
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            print(f"{r['name']:<16} {r['description']}  (robot {r['robot']}, "
                  f"{r['target']} target, {r['obstacles']} obstacles)")
    return 0


def _say(args: argparse.Namespace, text: str) -> None:
    """Progress on stderr (kept off stdout, which --json owns)."""
    if not getattr(args, "quiet", False):
        print(text, file=sys.stderr, flush=True)


def cmd_plan(args: argparse.Namespace) -> int:
    import time

    from uavarm.artifacts import (
        DEFAULT_HOME,
        check_output_dir,
        dumps,
        output_path,
        plan_figures,
        write_plan,
    )
    from uavarm.planning import plan_scenario

    scenario = _scenario(args)
    out = check_output_dir(args.out if args.out else
                           output_path("runs", scenario.name, "plan"))
    _say(args, f"planning {scenario.name} ...")
    began = time.perf_counter()
    robot = scenario.load_robot()
    sp = plan_scenario(scenario, robot, seed=args.seed, algorithm=args.planner)
    figures = plan_figures(sp, time.perf_counter() - began)
    from uavarm import plan_cache

    key = plan_cache.plan_key(scenario, robot, seed=args.seed, algorithm=args.planner)
    plan_cache.store(key, sp.trajectory)  # what track, train and compare reuse
    home = tuple(args.home) if args.home else DEFAULT_HOME
    write_plan(sp, out, figures, home=home, heading_deg=args.heading)
    if args.json:
        print(dumps(figures))
    else:
        f = figures
        print(f"{f['algorithm']} plan of {f['scenario']} (seed {f['seed']}): "
              f"{f['waypoints']} waypoints, {f['length_m']:.2f} m in {f['duration_s']:.1f} s, "
              f"planned in {f['planning_seconds']:.2f} s")
        ttc = (f"{f['min_ttc_s']:.2f} s at t = {f['min_ttc_at_s']:.2f} s"
               if math.isfinite(f["min_ttc_s"]) else "none (no obstacle closes in)")
        print(f"  min TTC {ttc}, min clearance {f['min_clearance_m']:.3f} m, "
              f"min region margin {f['min_region_margin_m']:.3f} m, max pitch "
              f"{f['max_pitch_rad']:.3f} rad, max thrust {f['max_thrust_N']:.1f} N")
        print(f"  wrote {out}/ (trajectory.csv, base_plan.csv, mission.plan, "
              f"mission.waypoints, plan.png, plan.json)")
    return 0


def _learning_inputs(args: argparse.Namespace):
    """Scenario, robot, target, base trajectory (``--base`` CSV, else the scenario's plan)."""
    scenario = _scenario(args)
    robot = scenario.load_robot()
    target = scenario.build_target()
    if args.base:
        from planners.errors import TrajectoryFileError
        from planners.trajectory import BaseTrajectory

        try:
            base = BaseTrajectory.from_csv(args.base)
        except (TrajectoryFileError, ValueError) as exc:
            raise UavarmError(f"--base: {exc}") from None
    else:
        from uavarm.plan_cache import planned_trajectory

        base, _hit = planned_trajectory(scenario, robot, replan=args.replan,
                                        say=lambda line: _say(args, line))
    return scenario, robot, target, base


def _learn_settings(args: argparse.Namespace, spec):
    from uavarm.control.qlearning import LearnSettings, paper_learning

    kw = paper_learning(spec.episodes) if args.paper else {}
    kw.update(episodes=args.episodes, learning_rate=args.learning_rate, discount=args.discount,
              initial_q=args.initial_q, eval_every=args.eval_every)
    return LearnSettings.from_spec(spec, **kw)


def cmd_train(args: argparse.Namespace) -> int:
    if args.agent == "dqn":
        return cmd_train_dqn(args)
    if args.timesteps is not None:
        raise UavarmError("--timesteps applies to --agent dqn (the table learns in --episodes)")
    if args.seeds is not None or args.backend != "local" or args.address is not None:
        raise UavarmError("--seeds, --backend and --address apply to --agent dqn (for the "
                          "table's seeds, uavarm sweep)")
    from uavarm.artifacts import check_output_dir, dumps, output_path, record_outputs
    from uavarm.control.qlearning import (
        MdpSpec,
        TrainingInterrupted,
        build_mdp,
        check_resumable,
        evaluate,
        train,
    )
    from uavarm.control.qlearning.files import load_checkpoint, save_checkpoint, write_outputs
    from uavarm.errors import LearningError

    if args.checkpoint_every is not None and args.checkpoint_every <= 0:
        raise LearningError(f"--checkpoint-every must be > 0, got {args.checkpoint_every}")
    named = _scenario(args)  # where the run goes, and whether one is there, before planning
    out = check_output_dir(args.out if args.out else output_path("runs", named.name, "train"))
    ckpt = Path(args.checkpoint) if args.checkpoint else out / "checkpoint.npz"
    resume = load_checkpoint(ckpt) if args.resume else None
    if resume is None and ckpt.exists() and not args.force:
        raise UavarmError(f"{ckpt}: a checkpoint exists; pass --resume to continue it or "
                          f"--force to start over")
    scenario, robot, target, base = _learning_inputs(args)
    spec = scenario.learning
    settings = _learn_settings(args, spec)
    seed = scenario.seed if args.seed is None else args.seed
    import time

    began = time.perf_counter()
    mdp = build_mdp(robot, target, base, MdpSpec.from_spec(spec, bins=args.bins))
    t_build = time.perf_counter() - began
    if resume is not None:
        check_resumable(resume, mdp, settings, seed, str(ckpt))  # before anything is written
    out.mkdir(parents=True, exist_ok=True)
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    progress = sys.stderr.isatty() and not args.json
    try:
        result = train(mdp, settings, seed, resume=resume, checkpoint_every=args.checkpoint_every,
                       on_checkpoint=lambda st: _checkpointed(out, save_checkpoint(ckpt, st)),
                       progress=progress)
    except TrainingInterrupted as exc:
        print(f"uavarm: interrupted after episode {exc.result.state.episode}; checkpoint "
              f"written to {ckpt}; continue with --resume", file=sys.stderr)
        return 130
    report = evaluate(robot, base, mdp, result, t_build, substeps=spec.rollout_substeps,
                      feedback_hz=spec.tracking_frequency)
    paths = write_outputs(out, report)
    record_outputs(out, paths.values())
    f = report.figures()
    if args.json:
        print(dumps(f))
    else:
        mode = "paper's settings" if args.paper else "scenario settings"
        print(f"Q-learning on {scenario.name} ({mode}, seed {seed}): {f['episodes']} episodes, "
              f"{f['updates']} updates in {f['train_seconds']:.3f} s "
              f"({f['updates_per_second'] / 1e6:.1f} M updates/s; compile "
              f"{f['compile_seconds']:.2f} s)")
        print(f"  learner: RMSE {f['rmse_m']:.4f} m, ADE {f['ade_m']:.4f} m, accuracy "
              f"{f['accuracy_pct']:.2f} %, avg reward {f['avg_reward']:.3f}, return "
              f"{f['return']:.3f}")
        print(f"  DP optimum: RMSE {f['dp_rmse_m']:.4f} m, avg reward {f['dp_avg_reward']:.3f}, "
              f"return {f['dp_return']:.3f}; learner gap {f['return_gap_pct']:.2f} %")
        within = {p: f[f"episodes_to_{p}pct"] for p in (5, 1)}
        print(f"  initial Q {f['initial_q']}; greedy policy within 5 % / 1 % of the DP return "
              f"from episode "
              + " / ".join(str(v) if v is not None else f"- (not within {f['episodes']})"
                           for v in within.values())
              + f" (evaluated every {f['eval_every']} episodes)")
        for mode_name, d in f["dynamics"].items():
            print(f"  dynamics ({mode_name}): RMSE {d['rmse_m']:.4f} m, avg reward "
                  f"{d['avg_reward']:.3f}, max |tau| "
                  f"{', '.join(f'{v:.2f}' for v in d['max_abs_tau_Nm'])} N m")
        br = f["mdp"]["ik_branches"]
        if not br["single_branch"]:
            print(f"  note: no single IK branch reaches the whole target from this base "
                  f"trajectory (negative elbow valid over {br['negative_elbow_valid_s']} s, "
                  f"positive over {br['positive_elbow_valid_s']} s); the arm must switch "
                  f"branches, which bounds every policy's RMSE (see the DP figures)")
        print(f"  wrote {paths['qtable']}, {paths['rollout']}, {paths['figures']}")
    return 0


def _checkpointed(out: Path, ckpt: Path) -> None:
    """A checkpoint written: listed in the output folder's manifest when it lies there."""
    from uavarm.artifacts import record_outputs

    if ckpt.resolve().parent == out.resolve():
        record_outputs(out, [ckpt])


def cmd_train_dqn(args: argparse.Namespace) -> int:
    """``train --agent dqn``: Stable-Baselines3's DQN on the Gymnasium environment."""
    from uavarm.agents.training import TrainingInterrupted
    from uavarm.artifacts import check_output_dir, dumps, output_path
    from uavarm.control.dqn import CKPT_FILE, require_deep

    require_deep()  # before planning: one line with the install command
    tabular = [f for f in ("episodes", "learning_rate", "bins", "initial_q", "eval_every",
                           "checkpoint", "checkpoint_every") if getattr(args, f) is not None]
    if tabular or args.paper:
        names = ", ".join("--" + f.replace("_", "-") for f in tabular + (["paper"] if args.paper
                                                                        else []))
        raise UavarmError(f"{names}: tabular options; --agent dqn takes --timesteps, "
                          f"--discount, --seed, --base, --out, --resume")
    named = _scenario(args)
    if args.seeds is not None:
        return _train_dqn_seeds(args, named)
    if args.backend != "local" or args.address is not None:
        raise UavarmError("--backend and --address apply to a study: give --seeds K")
    out = check_output_dir(args.out if args.out else output_path("runs", named.name, "dqn"))
    if (out / CKPT_FILE).exists() and not (args.resume or args.force):
        raise UavarmError(f"{out / CKPT_FILE}: a checkpoint exists; pass --resume to continue "
                          f"it or --force to start over")
    settings = _dqn_settings(args)
    scenario, robot, target, base = _learning_inputs(args)
    seed = scenario.seed if args.seed is None else args.seed
    from uavarm.agents.training import train_dqn

    progress = sys.stderr.isatty() and not args.json and not args.quiet
    try:
        run = train_dqn(scenario, base, out, settings, seed, resume=args.resume,
                        progress=progress)
    except TrainingInterrupted as exc:
        print(f"uavarm: {exc}", file=sys.stderr)
        return 130
    f = run.figures()
    if args.json:
        print(dumps(f))
    else:
        print(f"DQN on {scenario.name} (seed {seed}): {f['env_steps']} env steps, "
              f"{f['episodes']} episodes, {f['updates']} updates in {f['train_seconds']:.1f} s "
              f"on {f['cores']} cores")
        for cond, ev in f["closed_loop"].items():
            m = ev["metrics"]
            print(f"  closed loop, {cond} base (evaluation seed {ev['seed']}): RMSE "
                  f"{m['rmse_m']:.4f} m, ADE {m['ade_m']:.4f} m, accuracy "
                  f"{m['accuracy_pct']:.2f} %, avg reward {m['avg_reward']:.3f}"
                  + ("" if ev["completed"] else f"; STOPPED: {ev['events'][0]['kind']}"))
        print(f"  wrote {out / 'dqn.zip'}, {out / 'dqn.json'}")
    return 0


def _dqn_settings(args: argparse.Namespace):
    """The DQN's settings with --timesteps and --discount over the defaults."""
    from uavarm.control.dqn import DqnSettings

    kw = {}
    if args.timesteps is not None:
        kw["timesteps"] = args.timesteps
    if args.discount is not None:
        kw["gamma"] = args.discount
    return DqnSettings(**kw)


def _train_dqn_seeds(args: argparse.Namespace, named) -> int:
    """``train --agent dqn --seeds K``: one agent per seed, as a study."""
    import numpy as np

    from uavarm._io import write_text_atomic
    from uavarm.agents.training import DqnSeed, dqn_seed_study
    from uavarm.artifacts import dumps
    from uavarm.studies import StudyIncomplete, check_backend, run_study

    check_backend(args.backend, args.address)
    out = Path(args.out) if args.out else Path("runs") / named.name / "dqn_seeds"
    settings = _dqn_settings(args)
    scenario, _robot, _target, base = _learning_inputs(args)
    first = scenario.seed if args.seed is None else args.seed
    cells = [DqnSeed(scenario, base, settings, first + k) for k in range(args.seeds)]
    done = run_study(dqn_seed_study(cells), backend=args.backend, workers=args.workers,
                     address=args.address, out=out, resume=args.resume,
                     progress=sys.stderr.isatty() and not args.json and not args.quiet,
                     say=lambda line: _say(args, line))
    rows = []
    for f in done.results.values():
        for cond, ev in f["closed_loop"].items():
            rows.append({"seed": f["seed"], "condition": cond, "completed": ev["completed"],
                         **{k: ev["metrics"][k] for k in ("rmse_m", "accuracy_pct",
                                                          "avg_reward")},
                         "train_seconds": f["train_seconds"], "env_steps": f["env_steps"]})
    summary: dict[str, Any] = {"scenario": scenario.name, "seeds": args.seeds,
                               "settings": settings.as_dict(), "rows": rows}
    for cond in sorted({r["condition"] for r in rows}):
        acc = np.array([r["accuracy_pct"] for r in rows if r["condition"] == cond])
        rmse = np.array([r["rmse_m"] for r in rows if r["condition"] == cond])
        summary[cond] = {"accuracy_pct_mean": float(acc.mean()),
                         "accuracy_pct_sd": float(acc.std(ddof=1)) if acc.size > 1 else 0.0,
                         "rmse_m_mean": float(rmse.mean())}
    write_text_atomic(out / "seeds.json", dumps(summary) + "\n")
    if args.json:
        print(dumps(summary))
    else:
        print(f"DQN on {scenario.name}: {len(done.results)} of {args.seeds} seeds, "
              f"{settings.timesteps} env steps each")
        for r in rows:
            print(f"  seed {r['seed']:>4}  {r['condition']:<10} accuracy "
                  f"{r['accuracy_pct']:6.2f} %  RMSE {r['rmse_m']:.4f} m"
                  + ("" if r["completed"] else "  STOPPED"))
        for cond in sorted({r["condition"] for r in rows}):
            c = summary[cond]
            print(f"  {cond}: accuracy {c['accuracy_pct_mean']:.2f} +- "
                  f"{c['accuracy_pct_sd']:.2f} % over the seeds")
        _say(args, f"wrote {out}/ (agents/seedN/dqn.zip, seeds.json, cells/)")
    if not done.complete:
        print(f"uavarm: error: {StudyIncomplete(done)}", file=sys.stderr)
        return 1
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from uavarm.artifacts import dumps
    from uavarm.control.qlearning.sweep import MODES, format_table, run_sweep

    mode = "ours" if args.ours else args.mode
    study = _study_options(args)
    scenario, _robot, _target, base = _learning_inputs(args)
    try:
        result = run_sweep(scenario, base, seeds=args.seeds, workers=args.workers,
                           episodes=args.episodes, modes=MODES if mode == "both" else (mode,),
                           initial_q=args.initial_q, eval_every=args.eval_every,
                           say=lambda line: _say(args, line), **study)
    except USER_ERRORS:
        raise
    except Exception as exc:  # a cell that could not run: the study is incomplete
        print(f"uavarm: error: Table I incomplete, a cell failed: {type(exc).__name__}: "
              f"{_one_line(exc)}", file=sys.stderr)
        return 1
    if study["out"] is not None:
        from uavarm._io import write_text_atomic

        write_text_atomic(study["out"] / "table.json", dumps(result.as_dict()) + "\n")
    if args.json:
        print(dumps(result.as_dict()))
    else:
        print(format_table(result))
    return 0


def _track_inputs(args: argparse.Namespace):
    """Scenario (with CLI overrides), robot, base trajectory and where it came from."""
    from uavarm.experiments import load_base_trajectory

    scenario = _scenario(args)
    dist = scenario.disturbance
    changes = {}
    if args.arm_mass_scale is not None:
        changes["arm_mass_scale"] = args.arm_mass_scale
    if args.estimate is not None:
        changes["use_estimate"] = args.estimate
    if changes:
        scenario = replace(scenario, disturbance=replace(dist, **changes))
    sim = scenario.simulation
    sim_changes = {k: v for k, v in (("base_mode", args.base_mode),
                                     ("base_control", args.base_control)) if v is not None}
    if sim_changes:
        scenario = replace(scenario, simulation=replace(sim, **sim_changes))
    if args.bins is not None:
        scenario = replace(scenario, learning=replace(scenario.learning, bins=args.bins))
    log = args.base_trajectory is not None and Path(args.base_trajectory).suffix.lower() == ".ulg"
    for flag, value in (("--log-start", args.log_start), ("--log-heading", args.log_heading)):
        if value is not None and not log:
            raise UavarmError(f"{flag} applies to a PX4 log (--base-trajectory FILE.ulg) only")
    if args.log_start is not None and args.log_start < 0:
        raise UavarmError(f"--log-start must be >= 0 s, got {args.log_start}")
    robot = scenario.load_robot()
    if args.base_trajectory:
        target = scenario.build_target()
        base = load_base_trajectory(args.base_trajectory, scenario, robot, target,
                                    log_start=args.log_start or 0.0,
                                    heading_deg=args.log_heading)
        source = str(args.base_trajectory)
    else:
        from uavarm.plan_cache import planned_trajectory

        base, _hit = planned_trajectory(scenario, robot, replan=args.replan,
                                        say=lambda line: _say(args, line))
        source = "plan"
    return scenario, robot, base, source


def cmd_track(args: argparse.Namespace) -> int:
    from uavarm.artifacts import dumps
    from uavarm.disturbance import Disturbance
    from uavarm.experiments import track_scenario

    idle = [f for f, v in (("--episodes", args.episodes), ("--bins", args.bins))
            if v is not None]
    if idle and args.controller != "rl":
        raise UavarmError(f"{' and '.join(idle)} apply to --controller rl (the table), not "
                          f"{args.controller}")
    out = _run_out(args)
    scenario, robot, base, source = _track_inputs(args)
    _say(args, f"closed loop of {scenario.name} with the {args.controller} arm controller ...")
    if args.controller == "dqn":
        from uavarm.control.dqn import require_deep

        require_deep()
    elif args.agent:
        raise UavarmError("--agent applies to --controller dqn")
    res = track_scenario(scenario, base, controller=args.controller, base_source=source,
                         seed=args.seed, episodes=args.episodes, robot=robot,
                         disturbance=Disturbance.from_spec(scenario.disturbance),
                         agents=args.agent)
    f = res.figures()
    if out is not None:
        from uavarm.artifacts import run_meta, write_run

        write_run(out, {"run": (res.sim, run_meta(scenario, res.sim, **f))})
        _say(args, f"wrote {out}/ (run.csv, run_events.csv, run.json)")
    if args.json:
        print(dumps(f))
    else:
        if f["events"]:  # the stop first: the figures below are over the whole target
            e = f["events"][0]
            print(f"STOPPED at t = {e['t']:.3f} s of {f['target_s']:.2f} s: {e['kind']}: "
                  f"{e['detail']}; {100 * (1 - f['flown_fraction']):.1f} % of the target not "
                  f"flown counts as missed")
        print(f"{f['arm_controller']} arm, {f['base_controller']} base ({f['base_mode']}, "
              f"{'estimated' if f['use_estimate'] else 'true'} pose, arm mass x"
              f"{f['arm_mass_scale']:g}) on {source}: {f['simulated_s']:.2f} s simulated in "
              f"{f['wall_s']:.2f} s ({f['real_time_factor']:.0f}x real time)")
        print(f"  EE: RMSE {f['rmse_m']:.4f} m, ADE {f['ade_m']:.4f} m, accuracy "
              f"{f['accuracy_pct']:.2f} %")
        print(f"  base: max deviation {f['max_base_deviation_m']:.4f} m, max |pitch| "
              f"{f['max_pitch_rad']:.4f} rad; estimation RMSE {f['estimation_rmse_m']:.4f} m; "
              f"QP {1e6 * f['qp_solve_mean_s']:.1f} us per step")
        c = f.get("controller")
        if c is not None:
            print(f"  mpc: {c['step_median_ms']:.2f} ms per step (median; p95 "
                  f"{c['step_p95_ms']:.2f} ms), {c['iterations_median']:.0f} iterations, "
                  f"{c['fallbacks']} fallbacks, {c['resolved']} steps resolved by IPOPT; "
                  f"{c['codegen']}")
            for line in c["fallback_events"][:3]:
                print(f"  {line}")
            if len(c["fallback_events"]) > 3:
                print(f"  ... {len(c['fallback_events']) - 3} more fallbacks")
        for e in f["events"][1:]:
            print(f"  also at t = {e['t']:.3f} s: {e['kind']}: {e['detail']}")
    return 0 if f["completed"] else EXIT_INCOMPLETE


def cmd_instability(args: argparse.Namespace) -> int:
    from uavarm.artifacts import dumps
    from uavarm.experiments import format_instability_table, instability_experiment

    out = _run_out(args)
    scenario, _robot, base, _source = _track_inputs(args)
    _say(args, f"running the instability study (nominal and x{args.heavy_scale:g} arm, 2 base "
               f"controls, 2 pose sources) ...")
    res = instability_experiment(scenario, base, controllers=tuple(args.controllers),
                                 episodes=args.episodes, seed=args.seed,
                                 heavy_scale=args.heavy_scale)
    summary = {"rows": res.rows(), "goals": res.goals(), "hover_moment": res.moments,
               "heavy_scale": res.heavy_scale}
    if out is not None:
        from uavarm.artifacts import run_meta, write_run

        write_run(out, {c.name: (c.sim, run_meta(scenario, c.sim, case=c.name))
                        for c in res.cases}, summary)
        _say(args, f"wrote {out}/ ({len(res.cases)} runs: NAME.csv, NAME_events.csv, "
                   f"NAME.json; summary.json)")
    if args.json:
        print(dumps(summary))
    else:
        print(format_instability_table(res))
    return 0


def _run_out(args: argparse.Namespace) -> Path | None:
    """``--out`` of a run, checked before any work (None: no files)."""
    from uavarm.artifacts import check_output_dir

    if not args.out:
        return None
    return check_output_dir(args.out)


def _study_arguments(p: argparse.ArgumentParser, what: str) -> None:
    """--backend, --address, --out and --resume of a study verb."""
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local: --workers processes on this machine (default); ray: one Ray "
                        "task per cell (the extra ray), on --address or a Ray instance "
                        "started here on --workers CPUs")
    p.add_argument("--address", metavar="HOST:PORT",
                   help="with --backend ray: join the Ray cluster whose head node was started "
                        "with 'ray start --head' (HOST:PORT of its GCS, e.g. 10.0.0.5:6379, or "
                        "auto); an address that does not answer within 5 s is refused")
    p.add_argument("--out", metavar="DIR",
                   help=f"the study's directory: each finished cell is written there as it "
                        f"completes (cells/KEY.json), {what}; a directory of another study is "
                        f"refused")
    p.add_argument("--resume", action="store_true",
                   help="go on with the study in --out: its finished cells are read, not run "
                        "again")


def _study_options(args: argparse.Namespace, default_out: Path | None = None
                   ) -> dict[str, Any]:
    """run_study's keyword arguments from a study verb's options, checked before any work;
    ``default_out``: the study's directory when --out is not given (None: no directory)."""
    from uavarm.studies import check_backend

    out = Path(args.out) if args.out else default_out
    if args.resume and out is None:
        raise UavarmError("--resume needs --out DIR, the study's directory")
    check_backend(args.backend, args.address)
    return {"backend": args.backend, "address": args.address, "resume": args.resume,
            "out": out,
            "progress": sys.stderr.isatty() and not args.json and not args.quiet}


def _track_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario file or embedded name (default: default)")
    p.add_argument("--base-trajectory", metavar="FILE",
                   help="base trajectory: CSV (t,x,z,pitch[,...]) or PX4 log (.ulg) instead of "
                        "planning one")
    p.add_argument("--log-start", type=_finite_float, default=None, metavar="S",
                   help="PX4 log: window start [s] after the first position sample (the window "
                        "lasts the target's duration; its first pose goes to the scenario's "
                        "base start)")
    p.add_argument("--log-heading", type=_finite_float, default=None, metavar="DEG",
                   help="PX4 log: direction of +x [deg clockwise from north] (default: the "
                        "flight's principal horizontal axis)")
    p.add_argument("--arm-mass-scale", type=_mass_scale,
                   help="override [disturbance] arm_mass_scale")
    est = p.add_mutually_exclusive_group()
    est.add_argument("--estimate", dest="estimate", action="store_true", default=None,
                     help="controllers read the pose filter's estimate")
    est.add_argument("--truth", dest="estimate", action="store_false",
                     help="controllers read the true base state")
    p.add_argument("--base-mode", choices=("free", "prescribed"), help="override [simulation]")
    p.add_argument("--base-control", choices=("reactive", "compensated"),
                   help="override [simulation]")
    p.add_argument("--seed", type=_seed, help="seed (default: the scenario's)")
    p.add_argument("--episodes", type=_episodes, metavar="N", help="Q-learning episodes for rl")
    p.add_argument("--bins", type=_bounded_int(2, limits.MAX_BINS), metavar="B",
                   help="angle bins per joint of rl's table (override [learning] bins; a 3- or "
                        "4-joint arm needs fewer than the default 51 to fit the memory budget)")
    p.add_argument("--out", metavar="DIR",
                   help="write the run into DIR: every base-rate sample (state, estimate, plan, "
                        "arm angles and rates, torques, thrusts, wind, EE, target) as CSV, the "
                        "events as CSV, the figures of merit as JSON (an existing DIR is "
                        "replaced only if uavarm wrote it); `uavarm animate DIR` plays it")
    _replan_argument(p)
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    _robot_arguments(p)


def _replan_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--replan", action="store_true",
                   help="plan the base trajectory again instead of reusing the cached plan "
                        "(kept by a hash of the scenario, URDF, seed and versions)")


def _quick_duration(tasks) -> float:
    """The runs of ``--quick``: 3 s, or the shortest task's target if that is shorter."""
    return min([3.0] + [float(sc.build_target().duration) for sc, _ in tasks])


def cmd_compare(args: argparse.Namespace) -> int:
    from uavarm.artifacts import dumps
    from uavarm.experiments import format_comparison, run_comparison
    from uavarm.robots import find_urdf, urdf_dir, variant_names
    from uavarm.scenario import load_scenario, scenario_for_robot

    if args.family is not None:
        return _compare_family(args)
    scenario = load_scenario(args.scenario)
    if args.lock:  # held on every robot compared
        scenario = replace(scenario, lock=tuple(sorted(dict(args.lock).items())))
    if args.seeds < 1 or args.workers < 1:
        raise UavarmError(f"--seeds and --workers must be >= 1, got {args.seeds}, "
                          f"{args.workers}")
    if args.urdf or args.scenario is not None:  # one task for every robot given
        if args.urdf:
            urdfs = [find_urdf(u) for u in args.urdf]
        elif scenario.robot_given:  # the scenario's own robot
            urdfs = [find_urdf(scenario.robot, relative_to=scenario.base_dir)]
        else:
            urdfs = [urdf_dir() / f"{n}.urdf" for n in variant_names()]
        tasks = [(scenario, u) for u in urdfs]
        for u in urdfs if args.urdf else ():  # a robot given that does not load: exit 2 now
            replace(scenario, robot=str(u), uav=replace(scenario.uav, allow_no_hover=True)
                    ).load_robot()
    else:  # every shipped variant on the embedded task made for it (else the default)
        tasks = [(replace(scenario_for_robot(n), lock=scenario.lock) if args.lock
                  else scenario_for_robot(n), urdf_dir() / f"{n}.urdf")
                 for n in variant_names()]
    if args.allow_no_hover:
        tasks = [(replace(sc, uav=replace(sc.uav, allow_no_hover=True)), u) for sc, u in tasks]
    study = _study_options(args)
    results = run_comparison(tasks, seeds=args.seeds, workers=args.workers,
                             episodes=1500 if args.quick else None,
                             duration=_quick_duration(tasks) if args.quick else None,
                             say=lambda line: _say(args, line), replan=args.replan,
                             agents=args.agent, **study)
    if study["out"] is not None:
        from uavarm._io import write_text_atomic

        write_text_atomic(study["out"] / "summary.json", dumps(
            {"scenario": scenario.name, "seeds": args.seeds, "results": results}) + "\n")
        _say(args, f"wrote {study['out']}/ (cells/, runs/: NAME.csv, NAME_events.csv, "
                   f"NAME.json per run; summary.json)")
    if args.json:
        print(dumps({"scenario": scenario.name, "seeds": args.seeds, "results": results}))
    else:
        print(format_comparison(results))
    failed = [r["variant"] for r in results if r["error"]]
    if failed:  # the table holds the reasons; the exit code says the study is incomplete
        print(f"uavarm: error: {len(failed)} of {len(results)} variants failed: "
              f"{', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


def _compare_family(args: argparse.Namespace) -> int:
    """``compare --family SPEC.toml``: the family's study, its table and its figure."""
    from uavarm import plots
    from uavarm._io import write_text_atomic
    from uavarm.artifacts import dumps
    from uavarm.experiments import CompareCell, run_compare_cells
    from uavarm.scenario import load_scenario
    from uavarm.studies.family import family_table, format_family, load_family

    if args.urdf:
        raise UavarmError("--family and --urdf both name the robots; give one")
    from uavarm.studies.family import find_family

    spec = load_family(find_family(args.family))
    if spec.scenario is not None and args.scenario is not None:
        raise UavarmError(f"{spec.source} names the scenario {spec.scenario!r}; give no "
                          f"scenario argument with it")
    where = spec.scenario
    if where is not None and not where.isidentifier():
        where = str((spec.base_dir / where).resolve())
    scenario = load_scenario(where if where is not None else args.scenario)
    if args.lock:
        scenario = replace(scenario, lock=tuple(sorted(dict(args.lock).items())))
    study = _study_options(args, default_out=Path("runs") / "family" / spec.name)
    members = spec.members()
    agents = None if args.agent is None else str(Path(args.agent).resolve())
    cells = [CompareCell(scenario, m.name, scenario.seed + s, 1500 if args.quick else None,
                         _quick_duration([(scenario, None)]) if args.quick else None, agents,
                         args.replan, False,
                         urdf_text=m.urdf_text, conditions=spec.conditions)
             for m in members for s in range(args.seeds)]
    _say(args, f"family {spec.name}: {len(members)} variants x {args.seeds} seed(s) on "
               f"{scenario.name}, study in {study['out']}/")
    results = run_compare_cells(cells, kind="family", workers=args.workers,
                                say=lambda line: _say(args, line), **study)
    rows = family_table(spec, members, results)
    out = study["out"]
    data = {"family": spec.name, "from": spec.base, "scenario": scenario.name,
            "seeds": args.seeds, "grid": [[k, list(v)] for k, v in spec.grid],
            "conditions": list(spec.conditions), "rows": rows}
    write_text_atomic(out / "family.json", dumps(data) + "\n")
    (out / "urdf").mkdir(exist_ok=True)
    for m in members:  # the variants themselves, to load again
        write_text_atomic(out / "urdf" / f"{m.name}.urdf", m.urdf_text)
    plots.save(plots.family_figure(list(spec.grid), rows, spec.conditions[0]),
               out / "family.png")
    if args.json:
        print(dumps(data))
    else:
        print(format_family(spec, rows))
        _say(args, f"wrote {out}/family.json, family.png, urdf/ and cells/")
    failed = [r["variant"] for r in results if r["error"]]
    if failed:
        print(f"uavarm: error: {len(failed)} of {len(members)} variants failed: "
              f"{', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


def cmd_animate(args: argparse.Namespace) -> int:
    from uavarm.animate import animate, check_video_path, load_run

    runs = [load_run(p) for p in [args.run, *(args.compare or [])]]
    if args.out:
        out = Path(args.out)
    else:  # beside the first run: DIR/animation.mp4, or NAME.mp4 beside NAME.csv
        first = runs[0].path
        stem = "animation" if first.name == "run.csv" else first.stem
        out = first.parent / f"{stem}{'_compare' if args.compare else ''}.mp4"
    check_video_path(out)
    progress = None
    if sys.stderr.isatty() and not args.quiet and not args.json:
        def progress(k: int, n: int) -> None:
            print(f"\rframe {k}/{n}", end="" if k < n else "\n", file=sys.stderr, flush=True)
    info = animate(runs, out, fps=args.fps, width=args.width, height=args.height,
                   speed=args.speed, poster=not args.no_poster, progress=progress)
    if args.json:
        from uavarm.artifacts import dumps

        print(dumps(info.as_dict()))
    else:
        print(f"wrote {info.path} ({info.frames} frames, {info.width}x{info.height} px at "
              f"{info.fps:g} fps, {info.duration_s:.1f} s, {info.bytes / 1e3:.0f} kB)"
              + (f" and its poster {info.poster}" if info.poster else ""))
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    import time

    from uavarm.robots import load_robot
    from uavarm.view import Viewer, check_port

    robot = load_robot(args.urdf, lock=dict(args.lock or ()), allow_no_hover=True)
    check_port(args.port, args.host)  # before the run is read: one line for a port in use
    run = None
    if args.run:
        from uavarm.animate import load_run

        run = load_run(args.run)
        if run.q.shape[1] != robot.nq:
            raise UavarmError(f"{args.run}: {run.q.shape[1] - 3} arm angles per state, but "
                              f"{robot.name} has {robot.n_arm} arm joints")
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints its own URL banner
        viewer = Viewer(robot, args.port, args.host)
    import signal

    # "until Ctrl-C" whatever this process inherited: a parent may have left SIGINT ignored
    # or blocked (both survive exec), and then Ctrl-C would never reach us
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    signal.signal(signal.SIGINT, signal.default_int_handler)
    print(f"uavarm view: {robot.name} at {viewer.url} (Ctrl-C to stop)", flush=True)
    end = time.monotonic() + args.seconds if args.seconds else math.inf
    try:
        if run is None:
            viewer.show(pin_neutral_pose(robot))
            while time.monotonic() < end:
                time.sleep(0.2)
        else:
            while time.monotonic() < end:
                viewer.play(run.t, run.q, fps=args.fps, stop=lambda: time.monotonic() >= end)
    except KeyboardInterrupt:
        pass
    finally:
        import threading

        # bounded: meshcat's tornado loop and ZeroMQ sockets live in threads of their own
        closer = threading.Thread(target=viewer.close, daemon=True, name="viewer-close")
        closer.start()
        closer.join(5.0)
    _EXIT_NOW["view"] = True  # the console script ends the process without waiting for them
    return 0


#: Set by a verb whose library threads may hold the interpreter's exit (``view``): the
#: console script then ends the process at once, after its output is flushed (:func:`run`).
_EXIT_NOW: dict[str, bool] = {}


def run() -> None:
    """The ``uavarm`` console script: :func:`main`, then exit with its code."""
    code = main()
    if _EXIT_NOW:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


def pin_neutral_pose(robot):
    """The configuration the viewer shows without a run: base at the origin, level, arm at 0
    (clipped into its limits)."""
    import numpy as np

    q_arm = np.clip(np.zeros(robot.n_arm), robot.arm_lower, robot.arm_upper)
    return robot.configuration((0.0, 0.0, 0.0), q_arm)


def _finite_float(text: str) -> float:
    """argparse type: a finite number."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return v


def _bounded_int(low: int, high: int, what: str = ""):
    """argparse type: an integer in [low, high]."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if not low <= v <= high:
            raise argparse.ArgumentTypeError(f"must be an integer in [{low}, {high}]{what}, "
                                             f"got {text}")
        return v
    return parse


_seed = _bounded_int(0, limits.MAX_SEED)
_episodes = _bounded_int(1, 100_000_000)
_seeds = _bounded_int(1, 1000)
_workers = _bounded_int(1, 256)


def _positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return v


def _mass_scale(text: str) -> float:
    """argparse type: an arm mass factor within [disturbance] arm_mass_scale's range."""
    from uavarm.scenario import SCHEMA

    key = SCHEMA["disturbance"]["arm_mass_scale"]
    v = _positive_float(text)
    if not key.minimum <= v <= key.maximum:
        raise argparse.ArgumentTypeError(f"must be in [{key.minimum:g}, {key.maximum:g}], "
                                         f"got {text}")
    return v


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``uavarm`` (also used to document the CLI)."""
    p = _Parser(
        prog="uavarm",
        description="Plan and control an aerial manipulator (a planar quadrotor with an arm) "
                    "from URDF to report. SI units throughout. Exit codes: 0 done; 1 a stage "
                    "or a study's cell failed (named in the output); 2 bad input (one line on "
                    "stderr, nothing written); 3 a closed-loop run stopped before the end of "
                    "its task (track: the event is the first line); 130 interrupted (the "
                    "checkpoint or study folder says how to resume).")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser(
        "report", help="run the whole method on a scenario and write the docs report",
        description="Plan, train (our settings and the paper's, beside the DP optimum), Table I "
                    "over a few seeds, RL vs MPC vs baseline in the closed loop, and the "
                    "instability study, and videos of the runs; writes index.md, PNG figures, "
                    "MP4 videos, the CSV data of every figure and run, metrics.json (results "
                    "only) and timings.json (this run's timings, not tracked by git) (default "
                    "folder docs/reports/<scenario>/ under the current directory, replaced only "
                    "when the report is done). Exits 1 when a stage failed (the report names it).")
    r.add_argument("scenario", nargs="?", default=None,
                   help="scenario file or embedded name (default: default)")
    r.add_argument("--out", help="output folder (default: docs/reports/<scenario> under the "
                                 "current directory); an existing one is replaced only if "
                                 "uavarm wrote it")
    r.add_argument("--full", action="store_true", help="the complete Table I (5 seeds per cell)")
    r.add_argument("--quick", action="store_true",
                   help="shortened runs that show the report's form (tests), not its figures")
    r.add_argument("--no-videos", action="store_true",
                   help="leave out the three videos (about a fifth of the report's time)")
    r.add_argument("--json", action="store_true", help="print metrics.json on stdout")
    r.add_argument("--quiet", action="store_true", help="no progress on stderr")
    _robot_arguments(r)
    r.set_defaults(func=cmd_report)

    sc = sub.add_parser("scenarios", help="list the embedded scenarios",
                        description="List the scenarios embedded in uavarm; any command takes "
                                    "one by name, or a path to your own TOML file.")
    sc.add_argument("--json", action="store_true", help="print the list as JSON")
    sc.set_defaults(func=cmd_scenarios)

    pl = sub.add_parser(
        "plan", help="plan the UAV base path of a scenario (OMPL, space-time, TTC)",
        description="Feasible region from the EE target and the arm's reach, then a space-time "
                    "OMPL plan around the obstacles with time-to-collision as validity and cost, "
                    "smoothed into a flyable trajectory. Writes the trajectory (CSV), the "
                    "firmware exports (QGroundControl .plan, QGC WPL 110), a figure and JSON.")
    pl.add_argument("scenario", nargs="?", default=None,
                    help="scenario file or embedded name (default: default)")
    pl.add_argument("--seed", type=_seed, help="planner seed (default: the scenario's)")
    pl.add_argument("--planner", help="OMPL planner: RRTstar, RRTConnect, RRT, BITstar, AORRTC")
    pl.add_argument("--out", help="output folder (default: runs/<scenario>/plan); an existing "
                                  "one is replaced only if uavarm wrote it")
    pl.add_argument("--home", nargs=3, type=_finite_float, default=None,
                    metavar=("LAT", "LON", "ALT"),
                    help="home of the exported mission: latitude [deg], longitude [deg], "
                         "altitude AMSL [m] (default: PX4 SITL's home)")
    pl.add_argument("--heading", type=_finite_float, default=0.0, metavar="DEG",
                    help="compass heading of the local +x axis [deg from north] (default 0)")
    pl.add_argument("--json", action="store_true", help="print the figures as JSON")
    pl.add_argument("--quiet", action="store_true", help="no progress on stderr")
    _robot_arguments(pl)
    pl.set_defaults(func=cmd_plan)

    tr = sub.add_parser(
        "train", help="learn the arm's joint torques by tabular Q-learning (with the DP optimum)",
        description="Tabulate the arm-tracking MDP from the model (Pinocchio inverse dynamics "
                    "with the base's motion), learn it by epsilon-greedy Q-learning, solve its "
                    "exact optimum by backward DP, and run the greedy torques through the "
                    "dynamics. Writes qtable.npz, rollout.csv (t, q, tau, ee, target) and "
                    "figures.json.")
    tr.add_argument("scenario", nargs="?", default=None,
                    help="scenario file or embedded name (default: default)")
    tr.add_argument("--agent", choices=("table", "dqn"), default="table",
                    help="table: tabular Q-learning (default); dqn: Stable-Baselines3's DQN on "
                         "the Gymnasium environment, closed loop (needs the extra deep: "
                         "uv sync --extra deep); writes DIR/dqn.zip and DIR/dqn.json")
    tr.add_argument("--timesteps", type=_episodes, metavar="N",
                    help="dqn: environment steps in all (default 50000)")
    tr.add_argument("--episodes", type=_episodes, metavar="N",
                    help="episodes (default: scenario's)")
    tr.add_argument("--learning-rate", type=float, metavar="A", help="in (0, 1]")
    tr.add_argument("--discount", type=float, metavar="G", help="in [0, 1]")
    tr.add_argument("--seed", type=_seed, metavar="S", help="exploration seed (default: the "
                    "scenario's)")
    tr.add_argument("--seeds", type=_seeds, metavar="K",
                    help="--agent dqn: train K agents, seeds S..S+K-1, as a study (one cell per "
                         "seed; --out is the study's directory, each agent in agents/seedN/, "
                         "--resume goes on with it) and print their closed-loop figures")
    tr.add_argument("--backend", choices=("local", "ray"), default="local",
                    help="with --seeds: local processes (--workers) or one Ray task per seed")
    tr.add_argument("--address", metavar="HOST:PORT",
                    help="with --seeds --backend ray: the Ray cluster to join")
    tr.add_argument("--workers", type=_workers, default=2, metavar="N",
                    help="with --seeds: processes, or CPUs of a Ray instance started here (2)")
    tr.add_argument("--bins", type=int, metavar="B", help="angle bins per joint (>= 2)")
    tr.add_argument("--initial-q", choices=("zero", "lookahead"),
                    help="Q before learning: zero (default, the paper's) or lookahead (a "
                         "model-based warm start)")
    tr.add_argument("--eval-every", type=_episodes, metavar="N",
                    help="evaluate the greedy policy every N episodes (default: the scenario's "
                         "eval_every, else episodes / 100)")
    tr.add_argument("--paper", action="store_true",
                    help="the paper's learner: constant learning rate 0.1, forward updates, "
                         "epsilon 0.1 (flags above still apply)")
    tr.add_argument("--base", metavar="CSV",
                    help="base trajectory CSV (t,x,z,pitch[,...]) instead of planning one")
    tr.add_argument("--out", metavar="DIR",
                    help="output folder (default: runs/<scenario>/train, or .../dqn)")
    tr.add_argument("--checkpoint", metavar="PATH",
                    help="checkpoint file (default: DIR/checkpoint.npz)")
    tr.add_argument("--checkpoint-every", type=int, metavar="N",
                    help="write a checkpoint every N episodes (Ctrl-C always writes one)")
    tr.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    tr.add_argument("--force", action="store_true", help="start over over an old checkpoint")
    _replan_argument(tr)
    tr.add_argument("--json", action="store_true", help="print the figures as JSON")
    tr.add_argument("--quiet", action="store_true", help="no progress on stderr")
    _robot_arguments(tr)
    tr.set_defaults(func=cmd_train)

    sw = sub.add_parser(
        "sweep", help="the paper's Table I in the paper's mode and ours, several seeds",
        description="Run the paper's Table I (learning rate 0.1/0.01/0.001, discount "
                    "0.9/0.5/0.2, samples +-25 %: the angle bins per joint) in the paper's "
                    "mode and in ours, with several seeds per cell in parallel processes; print "
                    "mean +- sd of the greedy policy's RMSE and average reward beside the "
                    "paper's values, the episodes to within 5 % and 1 % of the DP return, the "
                    "DP optimum of each cell, and what each cell changes.")
    sw.add_argument("scenario", nargs="?", default=None,
                    help="scenario file or embedded name (default: default)")
    sw.add_argument("--seeds", type=_seeds, default=5, metavar="K", help="seeds per cell (5)")
    sw.add_argument("--workers", type=_workers, default=2, metavar="N", help="processes (2)")
    sw.add_argument("--episodes", type=_episodes, metavar="N",
                    help="episodes (default: scenario's)")
    sw.add_argument("--mode", choices=("both", "paper", "ours"), default="both",
                    help="the paper's learner, ours (the scenario's settings), or both (default)")
    sw.add_argument("--ours", action="store_true", help="the same as --mode ours")
    sw.add_argument("--initial-q", choices=("zero", "lookahead"),
                    help="Q before learning in every mode (default: zero in both)")
    sw.add_argument("--eval-every", type=_episodes, metavar="N",
                    help="evaluate the greedy policy every N episodes (default: episodes / 100)")
    sw.add_argument("--base", metavar="CSV", help="base trajectory CSV instead of planning one")
    _study_arguments(sw, "one per run (a cell of a mode with one seed)")
    _replan_argument(sw)
    sw.add_argument("--json", action="store_true", help="print the rows as JSON")
    sw.add_argument("--quiet", action="store_true", help="no progress on stderr")
    _robot_arguments(sw)
    sw.set_defaults(func=cmd_sweep)

    tk = sub.add_parser(
        "track", help="closed loop: full-body simulation with thrust control and pose estimate",
        description="Simulate the closed loop on the full-body Pinocchio model: the arm "
                    "controller (rl: the Q-learner's greedy policy, trained here; mpc: the "
                    "CasADi MPC; baseline: computed torque on the IK) at the target's rate, "
                    "the base controller with OSQP thrust allocation, the filterpy pose "
                    "filter, the [disturbance] of the scenario. The base trajectory is "
                    "planned, or read from a CSV or a PX4 log.")
    _track_arguments(tk)
    tk.add_argument("--controller", choices=TRACK_CONTROLLERS, default="rl",
                    help="arm controller (default: rl; dqn: a trained agent, the extra deep)")
    tk.add_argument("--agent", metavar="DIR",
                    help="dqn: the agent's directory (uavarm train --agent dqn --out DIR; "
                         "default: the one shipped for the robot)")
    tk.set_defaults(func=cmd_track)

    ins = sub.add_parser(
        "instability", help="the instability study: nominal vs heavy arm, reactive vs "
                            "compensated base, true vs estimated pose",
        description="Run the arm controller(s) with the nominal and the heavy arm (masses x2, or "
                    "--heavy-scale), "
                    "reactive and compensated base control, true and estimated pose; print the "
                    "table and the goal figures.")
    _track_arguments(ins)
    ins.add_argument("--controllers", nargs="+", choices=ARM_CONTROLLERS,
                     default=list(ARM_CONTROLLERS),
                     help="arm controllers to study (default: all three)")
    ins.add_argument("--heavy-scale", type=_mass_scale, default=2.0, metavar="X",
                     help="arm mass factor of the heavy arm (default: 2, the "
                          "quadrotor_2link_heavy variant); the study prints whether the rotors "
                          "can hold each arm's weight along the plan")
    ins.set_defaults(func=cmd_instability)

    cp = sub.add_parser(
        "compare", help="RL vs MPC vs baseline vs DP optimum on every URDF variant",
        description="Plan the scenario for each URDF variant (--urdf; else the robot that "
                    "a scenario file names; else every file in urdf/, each on the embedded "
                    "task made for it, or on the scenario given), then run the Q-learner, the "
                    "CasADi MPC, the computed-torque baseline and "
                    "the DP optimum of the MDP on the same base motion: prescribed base, free "
                    "base, heavy arm, gusts and a noisy pose estimate. Prints one table (means "
                    "over the seeds): RMSE, ADE, accuracy, max torque, control effort, compute "
                    "time per step, training or set-up time. Variants run in parallel "
                    "processes.")
    cp.add_argument("scenario", nargs="?", default=None,
                    help="scenario file or embedded name (default: default)")
    cp.add_argument("--urdf", nargs="+", default=None, metavar="FILE",
                    help="URDF files or shipped variant names (default: the scenario's robot "
                         "when it names one, else all in urdf/)")
    cp.add_argument("--family", metavar="SPEC.toml",
                    help="a family of generated variants instead: a grid over the parameters "
                         "of 'uavarm urdf' (e.g. arm lengths x mass scales x mounts), a file or "
                         "an embedded family's name (arms: 4 x 4 x 2 = 32 variants); writes "
                         "one table, family.json and family.png (accuracy and base deviation "
                         "over the grid, per controller) into --out (default: "
                         "runs/family/NAME)")
    cp.add_argument("--seeds", type=_seeds, default=1, metavar="K", help="seeds per variant (1)")
    cp.add_argument("--workers", type=_workers, default=2, metavar="N",
                    help="parallel processes (2)")
    cp.add_argument("--quick", action="store_true",
                    help="1500 episodes and 3 s runs: the table's form, not its figures")
    cp.add_argument("--agent", metavar="DIR",
                    help="trained dqn agents: DIR/<variant>/dqn.zip (default: those shipped in "
                         "uavarm/agents; a variant with none, or without the extra deep, has no "
                         "dqn row and the table says why)")
    _study_arguments(cp, "every run under runs/ (VARIANT_sSEED_CONTROLLER_CONDITION.csv, "
                         "_events.csv and .json) and the rows as summary.json")
    _replan_argument(cp)
    cp.add_argument("--json", action="store_true", help="print the rows as JSON")
    cp.add_argument("--quiet", action="store_true", help="no progress on stderr")
    _robot_arguments(cp, urdf=False)
    cp.set_defaults(func=cmd_compare)

    an = sub.add_parser(
        "animate", help="render a recorded run as a video (MP4 H.264 or WebM VP9)",
        description="Draw a run that track, instability, compare (--out DIR) or report wrote, "
                    "frame by frame from its recorded states (nothing is simulated again), to "
                    "scale in the world frame: the body and rotor arms, thrust arrows scaled to "
                    "the thrusts, the arm's links and joints, the EE with its target and their "
                    "trails, the obstacles and the feasible region's slice at that time, a "
                    "clock. --compare plays several runs side by side on one time base (a run "
                    "that stopped holds its last state, marked STOPPED). Encoded by the ffmpeg "
                    "that imageio-ffmpeg ships; written to a temporary file, then renamed.")
    an.add_argument("run", help="a run folder (run.csv and run.json) or a run's CSV (its JSON "
                                "beside it)")
    an.add_argument("--compare", nargs="+", metavar="RUN",
                    help="more runs to play beside the first (e.g. mpc and baseline)")
    an.add_argument("--out", metavar="FILE",
                    help="the video: .mp4 (H.264) or .webm (VP9) (default: beside the run, "
                         "DIR/animation.mp4 or NAME.mp4)")
    an.add_argument("--fps", type=_positive_float, default=10.0,
                    help="frames per second of the video (default 10)")
    an.add_argument("--speed", type=_positive_float, default=1.0,
                    help="run seconds per video second (default 1: real time)")
    an.add_argument("--width", type=int, default=480, metavar="PX",
                    help="width of each panel [px], even (default 480)")
    an.add_argument("--height", type=int, default=360, metavar="PX",
                    help="height [px], even (default 360)")
    an.add_argument("--no-poster", action="store_true",
                    help="do not write the poster frame (FILE with .png)")
    an.add_argument("--json", action="store_true", help="print what was written as JSON")
    an.add_argument("--quiet", action="store_true", help="no progress on stderr")
    an.set_defaults(func=cmd_animate)

    vw = sub.add_parser(
        "view", help="open the robot in a browser viewer (meshcat) and play a run",
        description="Serve the robot from its URDF on http://127.0.0.1:PORT/static/ through "
                    "Pinocchio's MeshcatVisualizer (primitive shapes where the URDF has no "
                    "visual geometry) and, with RUN, play the run's recorded states in a loop. "
                    "Prints the URL and runs until Ctrl-C. Needs the optional extra view "
                    "(uv sync --extra view).")
    vw.add_argument("urdf", help="shipped variant name or path to a .urdf file")
    vw.add_argument("run", nargs="?", default=None,
                    help="a run folder or a run's CSV (track --out, report) to play")
    vw.add_argument("--port", type=int, default=7000,
                    help="port of the web page (default 7000)")
    vw.add_argument("--host", default="127.0.0.1",
                    help="address the web page listens on (default 127.0.0.1: this machine "
                         "only; ::1 for IPv6 loopback; 0.0.0.0 opens it to the network)")
    vw.add_argument("--fps", type=_positive_float, default=30.0,
                    help="frames per second of the playback (default 30)")
    vw.add_argument("--seconds", type=_positive_float, default=None,
                    help="stop after this many seconds (default: run until Ctrl-C)")
    vw.add_argument("--lock", action="append", type=_lock_pair, default=None,
                    metavar="NAME=ANGLE", help="hold arm joint NAME fixed at ANGLE [rad]")
    vw.set_defaults(func=cmd_view)

    i = sub.add_parser("info", help="summarise a URDF variant: joints, limits, masses, reach",
                       description="Load a URDF (a shipped variant's name, e.g. quadrotor_2link, "
                                   "or a path) and print its joints, limits, masses, reach, EE "
                                   "frame, nq/nv and thrust parameters.")
    i.add_argument("urdf", help="shipped variant name or path to a .urdf file")
    i.add_argument("--ee-frame", help="EE frame name when the URDF has no 'ee' link")
    i.add_argument("--json", action="store_true", help="print the summary as JSON")
    _robot_arguments(i, urdf=False)
    i.set_defaults(func=cmd_info)

    u = sub.add_parser(
        "urdf", help="write a URDF variant from parameters",
        description="Write an aerial-manipulator URDF from parameters, starting from a shipped "
                    "variant (--from) and changing what you pass. Lengths in m, masses in kg, "
                    "angles in rad, efforts in N m, thrust in N. The file is checked by loading "
                    "it before it is written.")
    u.add_argument("out", help="output .urdf path (not overwritten without --force)")
    u.add_argument("--from", dest="base", default="quadrotor_2link", metavar="VARIANT",
                   help="shipped variant to start from (default: quadrotor_2link)")
    u.add_argument("--name", help="robot name (default: the output file's stem)")
    u.add_argument("--link-lengths", nargs="+", type=float, metavar="M",
                   help="arm link lengths [m], one per joint (2 for a 2-link arm)")
    u.add_argument("--link-masses", nargs="+", type=float, metavar="KG",
                   help="arm link masses [kg], before --mass-scale")
    u.add_argument("--mount-offset", type=float, metavar="M",
                   help="shoulder position along body z [m]; negative is below the body")
    u.add_argument("--below", action="store_true",
                   help="the arm hangs below the body (points along -z at q = 0)")
    u.add_argument("--axis-minus-y", action="store_true", help="arm joint axes along -y")
    u.add_argument("--joint-lower", nargs="+", type=float, metavar="RAD",
                   help="lower joint limits [rad]")
    u.add_argument("--joint-upper", nargs="+", type=float, metavar="RAD",
                   help="upper joint limits [rad]")
    u.add_argument("--effort-limits", nargs="+", type=float, metavar="NM",
                   help="joint effort limits [N m]")
    u.add_argument("--velocity-limits", nargs="+", type=float, metavar="RAD_S",
                   help="joint velocity limits [rad/s]")
    u.add_argument("--mass-scale", type=float, help="multiplies the arm links' mass and inertia")
    u.add_argument("--body-mass", type=float, metavar="KG", help="UAV body mass [kg]")
    u.add_argument("--rotor-arm", type=float, metavar="M", help="body centre to rotors [m]")
    u.add_argument("--max-thrust-per-side", type=float, metavar="N",
                   help="thrust limit of each rotor pair [N]")
    u.add_argument("--pitch-limit", type=float, metavar="RAD", help="allowed |pitch| [rad]")
    u.add_argument("--no-base-joints", action="store_true",
                   help="write the body as root link (no world/base_x/base_z/base_pitch)")
    u.add_argument("--allow-no-hover", action="store_true",
                   help="write a vehicle whose rotors cannot hold its weight at hover")
    u.add_argument("--force", action="store_true", help="overwrite an existing file")
    u.set_defaults(func=cmd_urdf)
    return p


def _one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line (a message that spans lines is joined with "; "), a
    number of more than 20 digits shown by its size, and the whole at most 2000 characters."""
    text = "; ".join(part.strip() for part in str(exc).splitlines() if part.strip())
    text = re.sub(r"\d{21,}", lambda m: f"<a number of {len(m.group())} digits>", text)
    if len(text) > 2000:
        text = text[:1990] + " [...]"
    return text or type(exc).__name__


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``uavarm`` console script; returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a bad option (2, one line printed)
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    try:
        return args.func(args)
    except StudyInterrupted as exc:  # the finished cells are kept: not the user's error
        print(f"uavarm: {exc}", file=sys.stderr)
        return 130
    except USER_ERRORS as exc:
        print(f"uavarm: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("uavarm: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    run()
