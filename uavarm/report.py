"""``uavarm report``: the whole method on one scenario, written as a docs report.

Stages, each timed and shown on the terminal: **plan** (feasible region, OMPL plan, flyable
trajectory), **train** (the Q-learner with our settings and with the paper's, beside the DP
optimum), **table1** (the paper's Table I over a few seeds; all of them with ``full``),
**compare** (RL, DP optimum, MPC and the computed-torque baseline on the same base motion),
**instability** (nominal vs heavy arm, reactive vs compensated base control, true vs estimated
pose). The report is ``index.md`` with PNG figures, ``metrics.json`` and the CSV data behind
every figure, written into a temporary folder that replaces the destination only when done.
A stage that fails is named at the top of the report and makes :func:`write_report` report
failure; the stages that do not need it still run.
"""

from __future__ import annotations

import contextlib
import csv
import io
import os
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uavarm.artifacts import check_output_dir, dumps, plan_figures, staged_dir
from uavarm.errors import UavarmError
from uavarm.scenario import Scenario

#: How the report names each initial Q of the learner.
INITIAL_Q_NAMES = {"zero": "zero", "lookahead": "model-based warm start (look-ahead)"}

PAPER = {"episodes": 15000, "learning_rate": 0.1, "discount": 0.9, "rmse_m": 0.08,
         "accuracy_pct": 92.0, "avg_reward": 7.93}


@dataclass(frozen=True)
class ReportOptions:
    """What the report runs. ``quick`` shortens everything (tests of the report's form)."""

    full: bool = False  # the complete Table I (5 seeds per cell) instead of 2
    quick: bool = False  # 1500 episodes, 3 s of closed loop, 1 seed: the form, not the figures
    # processes for Table I; 1: this process, which has the libraries and the compiled loop
    # loaded already (on the shared 2-core machine, 14-35 s for the default Table I against
    # 50-58 s with 2 spawned processes, each loading them and building its own MDPs)
    workers: int = 1
    videos: bool = True  # the three videos (about a quarter of the report's time)
    # processes of the report's own: the first two videos drawn in a second (spawned) process
    # while the third is drawn here, and the family's cells on two; False (a library call)
    # starts none, so that a script calling write_report needs no __main__ guard
    processes: bool = False

    @property
    def sweep_seeds(self) -> int:
        return 1 if self.quick else (5 if self.full else 2)

    @property
    def episodes(self) -> int | None:
        return 1500 if self.quick else None

    @property
    def duration(self) -> float | None:
        return 3.0 if self.quick else None


#: The keys of the figures of merit that are timings of this run on this machine: they go to
#: ``timings.json`` (not tracked by git), never into ``index.md``, ``metrics.json`` or a CSV,
#: so that writing the report again changes the tracked files only when a result changes.
TIMING_KEYS = frozenset({
    "seconds", "stage_seconds", "planning_seconds", "solve_seconds", "train_seconds",
    "train_seconds_mean", "updates_per_second", "episodes_per_second", "build_seconds",
    "compile_seconds", "dp_seconds", "eval_seconds", "setup_s", "step_ms", "wall_s",
    "real_time_factor", "qp_solve_mean_s", "qp_solve_max_s", "qp_wall_mean_s",
    "step_median_ms", "step_p95_ms", "solver_median_ms", "render_seconds"})


def split_timings(value: Any) -> tuple[Any, Any]:
    """``(value without its timings, the timings alone)``: every key of :data:`TIMING_KEYS`,
    at any depth of dicts and lists, moves to the second, which keeps the same nesting (None
    where there is none)."""
    if isinstance(value, dict):
        kept, timed = {}, {}
        for k, v in value.items():
            if k in TIMING_KEYS:
                timed[k] = v
                continue
            kept[k], t = split_timings(v)
            if t is not None:
                timed[k] = t
        return kept, (timed or None)
    if isinstance(value, list | tuple):
        pairs = [split_timings(v) for v in value]
        timed = [t for _, t in pairs]
        return [k for k, _ in pairs], (timed if any(t is not None for t in timed) else None)
    return value, None


@dataclass
class ReportResult:
    """Where the report went, how long it took and which stages failed."""

    out: Path
    seconds: float = 0.0
    stage_seconds: dict[str, float] = field(default_factory=dict)
    failed: dict[str, str] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return not self.failed


class _Writer:
    """Collects sections, figures and data files in the staging folder."""

    def __init__(self, folder: Path, scenario: Scenario) -> None:
        self.folder, self.scenario = folder, scenario
        self.sections: list[str] = []
        self.spec = _spec(scenario)

    def figure(self, fig, name: str, caption: str, command: str) -> None:
        from uavarm import plots

        plots.save(fig, self.folder / f"{name}.png")
        self.sections.append(f"![{name}]({name}.png)\n\n"
                             f"*Figure: {caption} Data: [{name}.csv]({name}.csv). Made again "
                             f"by `{command}`.*\n")

    def video(self, info, caption: str, sources: list[str], command: str) -> None:
        """An HTML5 ``<video>`` with its poster frame, the CSVs it was drawn from named."""
        name, poster = info.path.name, info.poster.name if info.poster else None
        links = ", ".join(f"[{s}]({s})" for s in sources)
        self.sections.append(
            f'<video controls preload="metadata" muted playsinline width="{info.width}" '
            f'style="max-width: 100%; height: auto"'
            + (f' poster="{poster}"' if poster else "")
            + f'>\n  <source src="{name}" type="video/mp4">\n  Your browser does not play '
            f'MP4 (H.264) video: download <a href="{name}">{name}</a>.\n</video>\n\n'
            f"*Video ({info.width}×{info.height} px, {info.fps:g} frames per second, "
            f"{info.duration_s:.1f} s): {caption} Drawn from the recorded states in {links} "
            f"(nothing simulated again). Made again by `{command}`.*\n")

    def csv(self, name: str, header: list[str], rows) -> None:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(header)
        for r in rows:
            w.writerow([f"{v:.9g}" if isinstance(v, float | np.floating) else v for v in r])
        (self.folder / f"{name}.csv").write_text(buf.getvalue(), encoding="utf-8")

    def text(self, md: str) -> None:
        self.sections.append(md)


def _spec(scenario: Scenario) -> str:
    """How a command names this scenario: an embedded one by name, else by its file."""
    return scenario.name if scenario.embedded else scenario.source


def _table(header: list[str], rows: list[list[Any]]) -> str:
    def cell(v: Any) -> str:
        if isinstance(v, float | np.floating):
            if np.isnan(v):
                return "—"
            return ("∞" if v > 0 else "-∞") if np.isinf(v) else f"{v:.4g}"
        return "—" if v is None else str(v)

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------- stages
def _stage_plan(w: _Writer, ctx: dict, opts: ReportOptions) -> None:
    from uavarm import plots
    from uavarm.planning import plan_scenario

    sc = w.scenario
    began = time.perf_counter()
    sp = plan_scenario(sc)
    ctx["plan"] = sp
    fig = plan_figures(sp, time.perf_counter() - began)
    ctx["metrics"]["plan"] = fig
    t = sp.target
    w.text("## 1. Target, feasible region and the TTC-based plan\n")
    w.figure(plots.target_figure(t), "target",
             f"The EE target ({t.kind}, {t.length:.2f} m in {t.duration:g} s, sampled every "
             f"{t.dt:g} s): its path, coloured by time, and x(t), z(t).", f"uavarm plan {w.spec}")
    w.csv("target", ["t_s", "x_m", "z_m", "vx_mps", "vz_mps"],
          np.column_stack([t.t, t.p, t.v]))
    w.figure(plots.plan_figure(sp), "plan",
             f"Feasible region (where the base reaches the target with the "
             f"{sc.region.elbow} elbow, {sc.region.erosion:g} m inside the reach, the arm's "
             f"weight taking at most {100 * sc.region.moment_fraction:g} % of the rotors' pitch "
             f"moment), obstacles "
             f"(moving ones at five times), the {fig['algorithm']} space-time plan and its "
             f"flyable trajectory. Middle: the time to collision (TTC) along the flyable "
             f"trajectory, the one TTC the table, metrics.json and plan.csv give: at each "
             f"sample, the time until the UAV disc (radius {sc.planner.uav_radius:g} m) at its "
             f"position and velocity meets an obstacle moving at its own velocity, the "
             f"smallest over the obstacles; its minimum is marked, and it must stay above "
             f"ttc_min. Bottom: how far inside the feasible region the base stays.",
             f"uavarm plan {w.spec}")
    tr = sp.trajectory
    w.csv("plan", ["t_s", "x_m", "z_m", "pitch_rad", "xd_mps", "zd_mps", "ttc_s",
                   "region_margin_m"],
          np.column_stack([tr.t, tr.x, tr.z, tr.pitch, tr.xd, tr.zd, sp.ttc(),
                           sp.region.margins(tr.t, tr.xz)]))
    ttc = (f"{fig['min_ttc_s']:.4g} at t = {fig['min_ttc_at_s']:.2f} s"
           if np.isfinite(fig["min_ttc_s"]) else "none: no obstacle closes in")
    w.text(_table(["figure", "value"], [
        ["min TTC along the flyable trajectory [s]", ttc],
        ["min clearance [m]", fig["min_clearance_m"]],
        ["min region margin [m]", fig["min_region_margin_m"]],
        ["max pitch [rad]", fig["max_pitch_rad"]], ["max thrust [N]", fig["max_thrust_N"]]]))


def _stage_train(w: _Writer, ctx: dict, opts: ReportOptions) -> None:
    from uavarm import plots
    from uavarm.control.qlearning import LearnSettings, MdpSpec, paper_learning, train_tracking

    sc, sp = w.scenario, ctx["plan"]
    robot = sc.load_robot()
    spec = MdpSpec.from_spec(sc.learning)
    ours = LearnSettings.from_spec(sc.learning, episodes=opts.episodes)
    paper = LearnSettings.from_spec(sc.learning, **paper_learning(opts.episodes or 15000))
    rep = train_tracking(robot, sp.target, sp.trajectory, spec, ours, sc.seed)
    rep_paper = train_tracking(robot, sp.target, sp.trajectory, spec, paper, sc.seed,
                               mdp=rep.mdp, dynamics=False)
    ctx["training"] = rep
    f, fp = rep.figures(), rep_paper.figures()
    ctx["metrics"]["train"] = {"ours": f, "paper_settings": fp}
    w.text("## 2. Q-learning tracking and its exact optimum\n")
    w.figure(plots.tracking_figure(rep, robot), "tracking",
             f"Q-learning tracking on the planned base ({f['episodes']} episodes, our "
             f"settings). Top: target and EE paths of the learner (circles) and of the DP "
             f"optimum of the same MDP (crosses, dashed), which lie on top of each other, and "
             f"beside them the EE's distance to the target over time, where they can be told "
             f"apart. Bottom: the joint angles and the joint torques the learner chose, with "
             f"their limits dotted.",
             f"uavarm train {w.spec}")
    g = rep.greedy
    n = robot.n_arm
    w.csv("tracking", ["t_s", *(f"q{k + 1}_rad" for k in range(n)),
                       *(f"tau{k + 1}_Nm" for k in range(n)), "ee_x_m", "ee_z_m",
                       "target_x_m", "target_z_m"],
          np.column_stack([g.t, g.q, np.vstack([g.tau, np.full((1, n), np.nan)]), g.ee,
                           g.target]))
    rows = []
    for name, x in (("ours", f), ("paper's settings", fp)):
        rows.append([name, INITIAL_Q_NAMES[x["initial_q"]], x["episodes"], x["rmse_m"],
                     x["accuracy_pct"], x["avg_reward"], x["gap_to_dp_pct"],
                     _episodes_cell(x["episodes_to_1pct"], x["episodes"])])
    rows.append(["DP optimum", "—", "—", f["dp_rmse_m"], f["dp_accuracy_pct"],
                 f["dp_avg_reward"], 0.0, "—"])
    rows.append(["paper", "not stated", PAPER["episodes"], PAPER["rmse_m"],
                 PAPER["accuracy_pct"], PAPER["avg_reward"], None, None])
    w.text(f"Seed {sc.seed}; the greedy policy after the run (learning curves over several "
           f"seeds in section 3). Training times are in `timings.json` (see the note at the "
           f"top).\n\n"
           + _table(["run", "initial Q", "episodes", "RMSE [m]", "accuracy [%]", "avg reward",
                     "gap to DP [%]", "within 1 % from episode"], rows))


def _curve_csv(w: _Writer, name: str, bands) -> None:
    """The data of a learning figure, one row per learner, seed and evaluation point."""
    rows = []
    for b in bands:
        for i in range(b.seeds):
            for j, e in enumerate(b.episode):
                rows.append([b.label, b.initial_q, i, int(e), float(b.gap_pct[i, j]),
                             float(b.greedy_avg_reward[i, j]), float(b.greedy_rmse_m[i, j]),
                             float(b.behaviour_reward[i, j])])
    w.csv(name, ["learner", "initial_q", "seed_index", "episode", "greedy_gap_to_dp_pct",
                 "greedy_avg_reward", "greedy_rmse_m", "exploring_avg_reward"], rows)


def _episodes_cell(v: int | None, episodes: int) -> str:
    return str(v) if v is not None else f"not within {episodes:,}"


def _pm(mean: float, sd: float, fmt: str) -> str:
    return f"{format(mean, fmt)} ± {format(sd, fmt)}"


def _stage_table1(w: _Writer, ctx: dict, opts: ReportOptions) -> None:
    from uavarm import plots
    from uavarm.control.qlearning.sweep import run_sweep

    sc, sp = w.scenario, ctx["plan"]
    res = run_sweep(sc, sp.trajectory, seeds=opts.sweep_seeds, workers=opts.workers,
                    episodes=opts.episodes)
    rows = res.rows
    ctx["metrics"]["table1"] = [r.as_dict() for r in rows]
    seeds = opts.sweep_seeds
    w.text(f"## 3. Learning curves and Table I\n\nEvery run starts from Q = 0 unless its row "
           f"says otherwise; {seeds} seeds per cell ({sc.seed} to {sc.seed + seeds - 1}; "
           f"`uavarm report --full` or `uavarm sweep {w.spec} --seeds 5` for 5). *Paper*: the "
           f"paper's algorithm as written (constant learning rate 0.1, forward updates, "
           f"ε = 0.1 constant); *ours*: the scenario's `[learning]` settings.\n")
    bands = [res.band(m, "baseline", label) for m, label in
             (("paper", "paper's algorithm"), ("ours", "ours"))]
    b0 = rows[0]
    w.figure(plots.learning_figure(bands, PAPER["avg_reward"], PAPER["rmse_m"]), "learning",
             f"Learning curves of the greedy policy, evaluated without exploration every "
             f"{b0.eval_every} episodes, for the paper's algorithm and ours on the default "
             f"settings (Table I's baseline rows): its return's gap to the DP optimum, its mean "
             f"step reward beside that of the exploring training episodes (dashed), and its "
             f"RMSE. Lines: median over {seeds} seeds; bands: their range; the DP optimum and "
             f"the paper's 7.93 and 0.08 m as lines. Smoothing: none on the greedy curves "
             f"(each point is one evaluation); each point of an exploring curve is the mean "
             f"step reward of the {b0.eval_every} training episodes since the previous point.",
             f"uavarm sweep {w.spec} --json")
    _curve_csv(w, "learning", bands)
    w.text(f"Table I: the greedy policy after {b0.episodes:,} episodes, mean ± sd over the "
           f"seeds, beside the paper's value of the same cell; the episodes from which the "
           f"greedy return stays within 5 % and 1 % of the DP optimum's (median over the seeds, "
           f"evaluated every {b0.eval_every} episodes); the DP optimum of the cell's MDP and "
           f"discount. *Samples* is the paper's discretisation: the angle bins per joint "
           f"(`[learning] bins`, {sc.learning.bins} here). Data: [table1.csv](table1.csv).\n")
    for mode, title in (("paper", "The paper's algorithm"), ("ours", "Ours")):
        mine = [r for r in rows if r.mode == mode]
        if not mine:
            continue
        table = [[r.cell, INITIAL_Q_NAMES[r.initial_q], r.learning_rate, r.discount, r.bins,
                  _pm(r.rmse_m_mean, r.rmse_m_sd, ".4f"), r.paper_rmse_m,
                  _pm(r.accuracy_pct_mean, r.accuracy_pct_sd, ".2f"),
                  _pm(r.avg_reward_mean, r.avg_reward_sd, ".2f"), r.paper_avg_reward,
                  _episodes_cell(r.episodes_to_5pct, r.episodes),
                  _episodes_cell(r.episodes_to_1pct, r.episodes), r.dp_rmse_m, r.dp_avg_reward]
                 for r in mine]
        rate = mine[0].learning_rate_schedule
        w.text(f"**{title}** (learning rate schedule: {rate}):\n\n" + _table(
            ["cell", "initial Q", "learning rate", "discount", "bins", "RMSE [m]",
             "paper RMSE [m]", "accuracy [%]", "avg reward", "paper reward", "within 5 % from",
             "within 1 % from", "DP RMSE [m]", "DP reward"], table))
        w.text("What each cell changes:\n\n" + "\n".join(
            f"- *{r.cell}*: {r.changes}." + (f" {r.note[0].upper()}{r.note[1:]}."
                                             if r.note else "") for r in mine) + "\n")
    w.figure(plots.table1_figure(rows), "table1",
             f"Table I at a glance: each cell's greedy RMSE (log scale) and mean step reward "
             f"after {b0.episodes:,} episodes, mean ± sd over {seeds} seeds, for the paper's "
             f"algorithm (squares) and ours (circles), beside the DP optimum of the cell's MDP "
             f"(bars) and the paper's value (stars). Where a marker sits on its bar the learner "
             f"found the optimum.", f"uavarm sweep {w.spec} --json")
    cols = [k for k in rows[0].as_dict() if k not in TIMING_KEYS]
    w.csv("table1", cols, [[r.as_dict()[k] for k in cols] for r in rows])


def _stage_compare(w: _Writer, ctx: dict, opts: ReportOptions) -> None:
    from uavarm.experiments import COMPARE_CONDITIONS, compare_controllers

    sc, sp = w.scenario, ctx["plan"]
    conditions = tuple(c for c in COMPARE_CONDITIONS if c[0] in ("prescribed", "free",
                                                                   "free, gusts"))
    sims: dict = {}
    rows = compare_controllers(sc, sp.trajectory, conditions=conditions,
                               episodes=opts.episodes, duration=opts.duration, keep=sims)
    ctx["metrics"]["compare"] = rows
    ctx["compare_sims"] = sims
    _start_videos(w, ctx, opts)
    w.text(f"## 4. RL vs MPC on the same arm and base motion\n\nClosed loop on the full-body "
           f"Pinocchio model at 1 kHz, arm control at the target's period; *prescribed*: the "
           f"base follows the plan exactly (the paper's assumption), *free*: the thrusts move "
           f"the base and the arm's reaction acts on it, *gusts*: wind gusts on the body. The "
           f"DP optimum is the grid rollout of the Q-learner's MDP. All URDF variants and more "
           f"conditions: `uavarm compare {w.spec}`, which also flies the deep Q-network shipped "
           f"for each variant beside these (the optional extra `deep`: `uv sync --extra deep`; "
           f"see Concepts, Deep RL). Data: [compare.csv](compare.csv).\n")
    header, table = _compare_rows_table(rows)
    w.text(_table(header, table))
    w.csv("compare", header, table)
    from uavarm import plots

    free = {name: sims[(name, "free")] for name in ("rl", "mpc", "baseline")
            if (name, "free") in sims}
    if free:
        robot = sc.load_robot()
        w.figure(plots.effort_figure(free, robot), "effort",
                 "The inputs of the closed loop on the free base (the default run): each arm "
                 "joint's torque for the three arm controllers, and the front and rear rotor "
                 "pairs' thrusts that the OSQP allocation gave under each, against their "
                 "limits (dotted: the URDF's effort limits, and 0 to "
                 f"{robot.thrust.max_thrust_per_side:g} N per rotor pair). A curve flat on a "
                 "dotted line is a saturated input.",
                 f"uavarm track {w.spec} --controller CONTROLLER --out DIR")
        n = robot.n_arm
        t = max((s.t for s in free.values()), key=len)
        cols, names = [t], ["t_s"]
        for name, sim in free.items():
            for j in range(n):
                cols.append(sim.tau_arm[:, j])
                names.append(f"{name}_tau{j + 1}_Nm")
            cols += [sim.thrusts[:, 0], sim.thrusts[:, 1]]
            names += [f"{name}_thrust_front_N", f"{name}_thrust_rear_N"]
        m = len(t)
        w.csv("effort", names, np.column_stack(
            [np.concatenate([c, np.full(m - len(c), np.nan)]) for c in cols]))


def _compare_rows_table(rows: list[dict]) -> tuple[list[str], list[list[Any]]]:
    """The comparison's table: header and one row per (controller, condition)."""
    header = ["controller", "condition", "completed", "RMSE [m]", "ADE [m]", "accuracy [%]",
              "max abs(τ) [N m]", "effort mean Στ² [N² m²]"]
    table = []
    for r in rows:
        done = "yes" if r["completed"] else (f"no: {r['events'][0]['kind']} at "
                                             f"{r['events'][0]['t']:.2f} s")
        table.append([r["controller"], r["condition"], done, r["rmse_m"], r["ade_m"],
                      r["accuracy_pct"], r["max_abs_tau_Nm"], r["effort_Nm2"]])
    return header, table


THREE_JOINT = "quadrotor_3link"  # the shipped 3-joint variant the report compares too


def _stage_three_joint(w: _Writer, ctx: dict, opts: ReportOptions) -> None:
    from uavarm.experiments import COMPARE_CONDITIONS, compare_controllers
    from uavarm.planning import plan_scenario
    from uavarm.scenario import scenario_for_robot

    sc = scenario_for_robot(THREE_JOINT)
    sp = plan_scenario(sc)
    conditions = tuple(c for c in COMPARE_CONDITIONS if c[0] == "free")  # the closed loop
    rows = compare_controllers(sc, sp.trajectory, conditions=conditions,
                               episodes=opts.episodes, duration=opts.duration)
    ctx["metrics"]["compare_three_joint"] = {"scenario": sc.name, "robot": sc.robot,
                                             "rows": rows}
    w.text(f"### The 3-joint arm on its own plan\n\nThe shipped `{THREE_JOINT}` (links 0.4, "
           f"0.3 and 0.2 m: the default's reach and arm mass over three joints) on the embedded "
           f"task `{sc.name}`, planned for its own arm; its Q-learner has {sc.learning.bins} "
           f"bins per joint ({sc.learning.bins ** 3:,} states per step; "
           f"{w.scenario.learning.bins ** w.scenario.load_robot().n_arm:,} above), the MPC "
           f"and the baseline work on the full "
           f"joint space, and its IK takes the posture nearest the previous one. "
           f"On the free base here; `uavarm compare` runs every shipped variant on its task "
           f"under every condition. Data: "
           f"[compare_three_joint.csv](compare_three_joint.csv).\n")
    header, table = _compare_rows_table(rows)
    w.text(_table(header, table))
    w.csv("compare_three_joint", header, table)
    from uavarm import plots

    groups = {w.scenario.load_robot().name: ctx["metrics"]["compare"],
              f"{THREE_JOINT}": rows}
    w.figure(plots.comparison_figure(groups), "comparison",
             "RL vs MPC vs baseline at one glance, over the arm variants and conditions this "
             "report runs (the default arm under the prescribed base, the free base and "
             "gusts; the 3-joint arm on the free base): the EE RMSE of each run (log scale; "
             "hatched: the run stopped early and its missed samples count) and the share of "
             "the target it flew. Every shipped variant under every condition: "
             "`uavarm compare`.", f"uavarm compare {w.spec}")
    flat = [[g, r["controller"], r["condition"], r["completed"], r["rmse_m"],
             r.get("flown_fraction")] for g, rs in groups.items() for r in rs]
    w.csv("comparison", ["variant", "controller", "condition", "completed", "rmse_m",
                         "flown_fraction"], flat)


def _stage_instability(w: _Writer, ctx: dict, opts: ReportOptions) -> None:
    from uavarm import plots
    from uavarm.control import ARM_CONTROLLERS
    from uavarm.experiments import instability_experiment

    sc, sp = w.scenario, ctx["plan"]
    res = instability_experiment(sc, sp.trajectory, controllers=ARM_CONTROLLERS,
                                 episodes=opts.episodes, duration=opts.duration)
    ctx["instability"] = res
    ctx["metrics"]["instability"] = {"rows": res.rows(), "goals": res.goals(),
                                     "hover_moment": res.moments,
                                     "heavy_scale": res.heavy_scale}
    w.text("## 5. Effects of the manipulator motion: heavy arm, compensation, estimation\n")
    true_cases = [c for c in res.cases if c.pose == "true"]
    w.figure(plots.instability_figure(true_cases), "instability",
             "The base's deviation from its plan and its pitch, nominal vs heavy arm (link "
             "masses doubled), reactive vs compensated base control, true pose; one column per "
             "arm controller (the Q-learner, the MPC, the computed-torque baseline).",
             f"uavarm instability {w.spec} --controllers "
             + " ".join(ARM_CONTROLLERS))
    cols, names = [], []
    for c in true_cases:
        dev = np.hypot(*(c.sim.base[:, :2] - c.sim.base_plan[:, :2]).T)
        key = f"{c.controller}_{c.arm}_{c.base_control}"
        names += [f"{key}_dev_m", f"{key}_pitch_rad"]
        cols += [dev, c.sim.base[:, 2]]
    n = max(len(x) for x in cols)
    t = max((c.sim.t for c in true_cases), key=len)
    pad = [np.concatenate([x, np.full(n - len(x), np.nan)]) for x in cols]
    w.csv("instability", ["t_s"] + names, np.column_stack([t] + pad))
    rows = [[r["controller"], r["arm"], r["base_control"], r["pose"],
             "yes" if r["completed"] else f"no: {r['events'][0]['kind']} at "
             f"{r['events'][0]['t']:.2f} s", r["max_base_deviation_m"], r["max_pitch_rad"],
             r["rmse_m"], r["accuracy_pct"], r["estimation_rmse_m"]] for r in res.rows()]
    w.text(_table(["controller", "arm", "base control", "pose", "completed", "max base dev. [m]",
                   "max pitch [rad]", "RMSE [m]", "accuracy [%]", "estimation RMSE [m]"], rows))
    goals = [[g.get("controller"), g.get("pose"), g.get("deviation_ratio"),
              g.get("common_span_s"), g.get("accuracy_drop_points"),
              "yes" if g.get("deviation_goal_met") and g.get("accuracy_goal_met") else "no"]
             for g in res.goals()]
    w.text("Goals (heavy arm): reactive/compensated deviation ratio ≥ 3, over the time both "
           "runs cover (a run stopped by an event has flown less), and accuracy within 2 "
           "points of the nominal arm.\n\n" + _table(
               ["controller", "pose", "deviation ratio", "over the first [s]",
                "accuracy drop [points]", "goals met"], goals))
    moments = [[arm, m["hover_moment_max_Nm"], m["hover_moment_median_Nm"],
                m["moment_budget_Nm"], m["over_budget_pct"]] for arm, m in res.moments.items()]
    w.text("What the rotors can hold: the pitch moment the arm's weight puts on the body with "
           "the EE on the target along the plan, against the largest moment the rotors give "
           "while carrying the vehicle. Where it is over the budget the vehicle cannot stay on "
           "its plan, whatever its base control (`uavarm instability --heavy-scale X` studies "
           "other arm masses).\n\n" + _table(
               ["arm", "arm weight moment, max [N m]", "median [N m]",
                "rotor budget [N m]", "samples over budget [%]"], moments))
    est = res.case("mpc", "nominal", "compensated", "estimated").sim
    w.figure(plots.estimation_figure(est), "estimation",
             "The filterpy estimate of the base pose against the truth (nominal arm, MPC, "
             "compensated base control, controllers reading the estimate): left, both (they "
             "overlap); right, the estimate's error with its RMS.",
             f"uavarm track {w.spec} --controller mpc --estimate")
    w.csv("estimation", ["t_s", "x_m", "z_m", "pitch_rad", "x_est_m", "z_est_m",
                         "pitch_est_rad"],
          np.column_stack([est.t, est.base[:, :3], est.base_estimate[:, :3]]))


#: The report's videos: width x height of each panel [px], frames per second. At 8 frames per
#: second the three cost about 11 s of CPU (the drawing; ffmpeg about 1 s more), which the
#: report's second process mostly takes off its critical path.
VIDEO_PANEL = {1: (480, 360), 2: (400, 300), 3: (320, 240)}
VIDEO_FPS = 8.0
#: The runs the videos are drawn from: file stem -> (controller, condition / heavy-arm case).
VIDEO_RUNS = ("run_rl_free", "run_mpc_free", "run_baseline_free", "run_rl_heavy_reactive",
              "run_rl_heavy_compensated")


def _video_specs(heavy_scale: float) -> list[tuple[str, list[str], list[str] | None, str, str]]:
    """(video, runs, panel titles, caption, command) of the report's three videos."""
    return [
        ("video_rl", ["run_rl_free"], None,
         "the planned flight with the Q-learner's arm on the free base.",
         "uavarm animate run_rl_free.csv"),
        ("video_compare", ["run_rl_free", "run_mpc_free", "run_baseline_free"], None,
         "RL, MPC and the computed-torque baseline side by side on one time base (free base).",
         "uavarm animate run_rl_free.csv --compare run_mpc_free.csv run_baseline_free.csv"),
        ("video_heavy", ["run_rl_heavy_reactive", "run_rl_heavy_compensated"],
         ["heavy arm, reactive", "heavy arm, compensated"],
         f"the heavy arm (link masses x{heavy_scale:g}) with the Q-learner: reactive base "
         f"control against the OSQP compensation, on one time base; a run stopped by an event "
         f"holds its last state, marked STOPPED, while the clock and the obstacles go on.",
         "uavarm animate run_rl_heavy_reactive.csv --compare run_rl_heavy_compensated.csv"),
    ]


def _render_videos(folder: str, jobs: list[tuple[str, list[str], list[str] | None]]
                   ) -> dict[str, tuple[Any, float]]:
    """Render ``jobs`` (video, run stems, titles) from the run files in ``folder``: what the
    report's second process runs (one scene, rebuilt from the runs' JSON, for all)."""
    from uavarm.animate import animate, load_run, scene_of

    out: dict[str, tuple[Any, float]] = {}
    scene = None
    for name, stems, titles in jobs:
        began = time.perf_counter()
        runs = [load_run(Path(folder) / f"{s}.csv") for s in stems]
        scene = scene if scene is not None else scene_of(runs[0])
        width, height = VIDEO_PANEL[len(stems)]
        info = animate(runs, Path(folder) / f"{name}.mp4", fps=VIDEO_FPS, width=width,
                       height=height, titles=titles, scene=scene)
        out[name] = (info, time.perf_counter() - began)
    return out


def _write_video_runs(w: _Writer, runs: dict[str, tuple[Any, dict]]) -> None:
    from uavarm.artifacts import run_meta, write_run_files

    for name, (sim, extra) in runs.items():
        write_run_files(w.folder, name, sim, split_timings(run_meta(w.scenario, sim, **extra))[0])


def _start_videos(w: _Writer, ctx: dict, opts: ReportOptions) -> None:
    """After the comparison: write its runs and, with ``processes``, start drawing the first
    two videos in a second process (the report's own runs on one core; the drawing takes the
    other)."""
    if not opts.videos:
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    sims = ctx["compare_sims"]
    _write_video_runs(w, {f"run_{n}_free": (sims[(n, "free")], {"controller": n,
                                                                "condition": "free"})
                          for n in ("rl", "mpc", "baseline")})
    if not opts.processes:
        return
    pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
    ctx["video_pool"] = pool
    jobs = [(name, stems, titles) for name, stems, titles, _, _ in _video_specs(0.0)[:2]]
    ctx["video_future"] = pool.submit(_render_videos, str(w.folder), jobs)


def _stage_videos(w: _Writer, ctx: dict, opts: ReportOptions) -> None:
    if not opts.videos:
        w.text("## 6. Videos\n\nNot made (`--no-videos`).\n")
        return
    from uavarm.animate import Scene

    sc, res = w.scenario, ctx["instability"]
    _write_video_runs(w, {f"run_rl_heavy_{b}": (res.case("rl", "heavy", b, "true").sim,
                                                 {"case": f"rl_heavy_{b}"})
                          for b in ("reactive", "compensated")})
    specs = _video_specs(res.heavy_scale)
    # the third here, while the second process draws the first two
    sp = ctx["plan"]
    scene = Scene(sc.load_robot(), tuple(sp.obstacles), sp.region)
    from uavarm.animate import animate, load_run

    name, stems, titles, _, _ = specs[2]
    began = time.perf_counter()
    width, height = VIDEO_PANEL[len(stems)]
    info = animate([load_run(w.folder / f"{s}.csv") for s in stems], w.folder / f"{name}.mp4",
                   fps=VIDEO_FPS, width=width, height=height, titles=titles, scene=scene)
    done = {name: (info, time.perf_counter() - began)}
    if "video_future" in ctx:
        done.update(ctx["video_future"].result())
    else:
        jobs = [(name, stems, titles) for name, stems, titles, _, _ in _video_specs(0.0)[:2]]
        done.update(_render_videos(str(w.folder), jobs))
    w.text("## 6. Videos\n\nEach frame is drawn to scale in the world frame from the run's "
           "recorded states: the body and rotor arms, the rotor thrusts as arrows "
           "(0.02 m per N), the arm's links and joints, the EE (violet) with its target (green "
           "cross) and the last 2 s of both as trails, the obstacles where they are at that "
           "time, the feasible region's slice at that time (green) and a clock. Each run's CSV "
           "holds every state, input, estimate and thrust at 200 Hz; its events and figures of "
           "merit are beside it (`_events.csv`, `.json`).\n")
    videos = {}
    for name, stems, _titles, caption, command in specs:
        info, seconds = done[name]
        w.video(info, caption, [f"{s}.csv" for s in stems], command)
        videos[name] = {**info.as_dict(), "path": info.path.name,
                        "poster": info.poster.name if info.poster else None,
                        "render_seconds": seconds}
    ctx["metrics"]["videos"] = videos


FAMILY = "arms"  # the embedded variant family of the --full report


def _stage_family(w: _Writer, ctx: dict, opts: ReportOptions) -> None:
    """The embedded variant family on the report's scenario (``--full`` only): a study of one
    cell per variant on 2 processes."""
    from uavarm import plots
    from uavarm.experiments import CompareCell, run_compare_cells
    from uavarm.studies.family import family_table, find_family, load_family

    spec = load_family(find_family(FAMILY))
    members = spec.members()
    sc = w.scenario
    cells = [CompareCell(sc, m.name, sc.seed, opts.episodes, opts.duration,
                         urdf_text=m.urdf_text, conditions=spec.conditions) for m in members]
    results = run_compare_cells(cells, kind="family", workers=2 if opts.processes else 1)
    rows = family_table(spec, members, results)
    ctx["metrics"]["family"] = {"family": spec.name, "grid": [[k, list(v)] for k, v in spec.grid],
                                "conditions": list(spec.conditions), "rows": rows}
    keys = [k for k, _ in spec.grid]
    failed = sorted({r["variant"] for r in rows if r["error"]})
    other = sorted({r["variant"] for r in rows if r.get("own_plan") is False})
    w.text(f"## 7. A family of arms\n\nThe embedded family `{spec.name}`: {spec.size} variants "
           f"of `{spec.base}` over {' x '.join(f'{len(v)} {k}' for k, v in spec.grid)}, each "
           f"planned for its own arm, then flown by every controller on the "
           f"{' and the '.join(spec.conditions)} base; a study of one cell per variant "
           f"(`uavarm compare --family {spec.name}`, on a Ray cluster with `--backend ray`). "
           f"{len(failed)} variants could not fly the task (no feasible region, and the task "
           f"robot's plan out of their reach); {len(other)} flew the task robot's plan, their "
           f"own could not be planned. Data: [family.csv](family.csv).\n")
    w.figure(plots.family_figure(list(spec.grid), rows, spec.conditions[0]), "family",
             f"The family over its grid: accuracy on the {spec.conditions[0]} base (top) and "
             f"the largest deviation of the base from its plan on the free base (bottom), per "
             f"controller. x: the variant could not fly the task; *: it flew the task robot's "
             f"plan.", f"uavarm compare --family {spec.name}")
    header = ["variant", *keys, "condition", "controller", "accuracy_pct", "rmse_m",
              "max_base_deviation_m", "own_plan", "error"]
    w.csv("family", header, [[r.get(k) for k in header] for r in rows])


#: Stages that only the --full report runs.
FULL_ONLY = frozenset({"family"})

STAGES: dict[str, tuple[Callable, tuple[str, ...]]] = {
    "plan": (_stage_plan, ()),
    "train": (_stage_train, ("plan",)),
    "table1": (_stage_table1, ("plan",)),
    "compare": (_stage_compare, ("plan",)),
    "compare_three_joint": (_stage_three_joint, ("compare",)),
    "instability": (_stage_instability, ("plan",)),
    "videos": (_stage_videos, ("compare", "instability")),  # started after compare
    "family": (_stage_family, ()),
}


def write_report(scenario: Scenario, out: str | os.PathLike[str],
                 options: ReportOptions | None = None,
                 say: Callable[[str], Any] = lambda s: None) -> ReportResult:
    """Run every stage on ``scenario`` and write the report into ``out`` (replaced whole).

    ``say`` receives one progress line per stage. Errors of the user's making (bad files or
    values) and failures of the method (no plan found, an unreachable target) end their stage;
    the report then says which stage failed and why, and ``result.complete`` is False.

    Raises
    ------
    OutputError
        When ``out`` cannot be written (checked before any work).
    """
    opts = options or ReportOptions()
    out = check_output_dir(out)
    result = ReportResult(out)
    began = time.perf_counter()
    ctx: dict[str, Any] = {"metrics": {}}
    with staged_dir(out) as tmp, _closing(ctx):
        w = _Writer(tmp, scenario)
        stages = {k: v for k, v in STAGES.items() if opts.full or k not in FULL_ONLY}
        for k, (name, (stage, needs)) in enumerate(stages.items(), start=1):
            missing = [n for n in needs if n in result.failed]
            if missing:
                result.failed[name] = f"skipped: needs {', '.join(missing)}"
                say(f"[{k}/{len(stages)}] {name}: skipped (needs {', '.join(missing)})")
                continue
            say(f"[{k}/{len(stages)}] {name} ...")
            t0 = time.perf_counter()
            try:
                stage(w, ctx, opts)
            except (UavarmError, ValueError, RuntimeError) as exc:
                result.failed[name] = f"{type(exc).__name__}: {exc}"
                w.text(f"## Stage {name}: failed\n\n`{type(exc).__name__}: {exc}`\n")
                (tmp / f"failed_{name}.txt").write_text(traceback.format_exc(),
                                                        encoding="utf-8")
            result.stage_seconds[name] = time.perf_counter() - t0
            say(f"[{k}/{len(stages)}] {name}: {'failed' if name in result.failed else 'done'} "
                f"in {result.stage_seconds[name]:.1f} s")
        result.seconds = time.perf_counter() - began
        # what was run, not how: where the videos were drawn leaves the results as they are
        options = {k: v for k, v in opts.__dict__.items() if k != "processes"}
        result.metrics = {"scenario": scenario.name, "robot": scenario.robot,
                          "seed": scenario.seed, "options": options,
                          "seconds": result.seconds, "stage_seconds": result.stage_seconds,
                          "failed": result.failed, **ctx["metrics"]}
        kept, timings = split_timings(result.metrics)
        (tmp / "metrics.json").write_text(dumps(kept) + "\n", encoding="utf-8")
        (tmp / "timings.json").write_text(dumps(timings or {}) + "\n", encoding="utf-8")
        (tmp / "index.md").write_text(_index(scenario, result, w.sections, opts),
                                      encoding="utf-8")
    return result


@contextlib.contextmanager
def _closing(ctx: dict):
    """Shut the videos' second process down however the report ends."""
    try:
        yield
    finally:
        pool = ctx.get("video_pool")
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


def _index(scenario: Scenario, result: ReportResult, sections: list[str],
           opts: ReportOptions) -> str:
    head = [f"# Report: {scenario.name}\n",
            f"{scenario.description}\n" if scenario.description else "",
            f"Robot `{scenario.robot}`, seed {scenario.seed}. Written by `uavarm report "
            f"{_spec(scenario)}{' --full' if opts.full else ''}`. Every figure's data is a CSV "
            "beside it; all figures of merit are in [metrics.json](metrics.json). The "
            "timings of the run that wrote this folder (each stage, planning, training, the "
            "controllers' compute per step) are in `timings.json` beside it, which git does "
            "not track: they change with the machine and its load, the results do not.\n"]
    if opts.quick:
        head.append("**Quick mode**: shortened runs that show the report's form, not its "
                    "figures.\n")
    if result.failed:
        head.append("**Incomplete: these stages failed** (the rest of the report stands):\n\n"
                    + "\n".join(f"- {k}: {v}" for k, v in result.failed.items()) + "\n")
    return "\n".join(head + sections)
