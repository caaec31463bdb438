"""Matplotlib figures, made from result objects only (no computation of their own).

Each function returns a ``matplotlib.figure.Figure``; :func:`save` writes one atomically as PNG.
The Agg backend is used, so no display is needed.
"""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from uavarm._io import atomic_open  # noqa: E402

DPI = 110
#: The figures' text sizes [pt]. A figure is at most :data:`MAX_WIDTH_IN` wide, so that shown
#: at the report page's width (about 730 px in MkDocs Material at a 1400 px window) its
#: smallest text stays >= 8 pt.
STYLE = {"font.size": 10.0, "axes.titlesize": 10.0, "axes.labelsize": 10.0,
         "xtick.labelsize": 9.0, "ytick.labelsize": 9.0, "legend.fontsize": 9.0}
MAX_WIDTH_IN = 8.5  # [in]
SMALL = 9.0  # [pt] the smallest text of a figure (legends, ticks)


def _styled(func):
    """Draw ``func``'s figure with :data:`STYLE` (without changing the process's defaults)."""
    import functools

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with plt.rc_context(STYLE):
            return func(*args, **kwargs)
    return wrapper


def save(fig: Figure, path: str | os.PathLike[str]) -> Path:
    """Write ``fig`` as PNG to ``path`` (temp file, then rename) and close it."""
    try:
        with atomic_open(path, "wb") as fh:
            fig.savefig(fh, format="png", dpi=DPI, bbox_inches="tight")
    finally:
        plt.close(fig)
    return Path(path)


def _obstacle_patch(obs, t: float, **kw):
    c = obs.position(t)
    if hasattr(obs, "radius"):
        return Circle(c, obs.radius, **kw)
    w, h = obs.size
    return Rectangle((c[0] - w / 2, c[1] - h / 2), w, h, **kw)


TTC_CAP = 20.0  # [s] the plan figure draws longer times to collision at this value


@_styled
def plan_figure(sp) -> Figure:
    """The plan of a :class:`~uavarm.planning.ScenarioPlan`: the EE target, the feasible region
    (at the start, middle and end), the obstacles (moving ones at several times), the planned
    waypoints and the flyable trajectory; below, the time to collision along it
    (:meth:`~uavarm.planning.ScenarioPlan.ttc`, its minimum marked) and its region margin."""
    res, traj, region, target = sp.result, sp.trajectory, sp.region, sp.target
    fig, (ax, axt, axm) = plt.subplots(3, 1, figsize=(MAX_WIDTH_IN, 10.0),
                                       height_ratios=(3, 1.1, 1.1))
    t0, t1 = region.time_span
    for k, tt in enumerate(np.linspace(t0, t1, 3)):
        for ring in region.outline(float(tt)):
            ax.fill(ring[:, 0], ring[:, 1], color="tab:green", alpha=0.07, lw=0)
            ax.plot(ring[:, 0], ring[:, 1], color="tab:green", lw=0.8, alpha=0.6,
                    label="feasible region (t0, mid, t1)" if k == 0 else None)
            break
    ax.plot(target.p[:, 0], target.p[:, 1], color="tab:red", lw=2.0, label="EE target")
    times = np.linspace(t0, t1, 5)
    for j, obs in enumerate(sp.obstacles):
        moving = np.any(np.abs(obs.velocity(times)) > 0)
        for k, tt in enumerate(times if moving else times[:1]):
            alpha = 0.25 + 0.5 * k / max(1, len(times) - 1) if moving else 0.6
            ax.add_patch(_obstacle_patch(obs, float(tt), color="0.35", alpha=alpha, lw=0,
                                         label="obstacles" if j == 0 and k == 0 else None))
            if moving:
                c = obs.position(float(tt))
                ax.annotate(f"{tt:.1f} s", c, ha="center", va="center", fontsize=SMALL,
                            color="white")
        if moving:
            path = obs.position(np.linspace(t0, t1, 50))
            ax.plot(path[:, 0], path[:, 1], ":", color="0.35", lw=1)
    ax.plot(res.x, res.z, "o--", color="tab:blue", ms=4, lw=1, alpha=0.7,
            label=f"{res.algorithm} waypoints")
    ax.plot(traj.x, traj.z, color="tab:blue", lw=2, label="flyable base trajectory")
    r = sp.scenario.planner.uav_radius
    ax.add_patch(Circle(sp.start, r, fill=False, ec="tab:blue", ls="--", lw=1,
                        label=f"UAV disc (r = {r} m) at start"))
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=2, frameon=False)
    ttc = sp.ttc()
    ttc_min = sp.scenario.planner.ttc_min
    axt.plot(traj.t, np.minimum(ttc, TTC_CAP), color="tab:purple",
             label=f"time to collision (drawn at {TTC_CAP:g} s when longer or none)")
    axt.axhline(ttc_min, color="tab:purple", ls=":", lw=1, label=f"ttc_min ({ttc_min:g} s)")
    k = int(np.argmin(ttc))
    if np.isfinite(ttc[k]):
        axt.plot(traj.t[k], ttc[k], "o", color="tab:purple", ms=6,
                 label=f"min {ttc[k]:.2f} s at t = {traj.t[k]:.2f} s")
    axt.set_ylabel("TTC [s]")
    axt.set_ylim(0.0, TTC_CAP * 1.05)
    axm.plot(traj.t, region.margins(traj.t, traj.xz), color="tab:green",
             label="distance inside the feasible region")
    axm.axhline(0.0, color="k", lw=0.8)
    axm.set_ylabel("region margin [m]")
    axm.set_xlabel("t [s]")
    for a in (axt, axm):
        a.grid(alpha=0.3)
        a.legend(loc="upper right")
        a.set_xlim(traj.t[0], traj.t[-1])
    fig.tight_layout()
    return fig


@_styled
def target_figure(target) -> Figure:
    """The EE target trajectory: its path in the x-z plane (colour: time) and x(t), z(t)."""
    fig, (ax, axt) = plt.subplots(1, 2, figsize=(MAX_WIDTH_IN, 3.4), width_ratios=(1.6, 1))
    sc = ax.scatter(target.p[:, 0], target.p[:, 1], c=target.t, s=6, cmap="viridis")
    ax.plot(target.p[:, 0], target.p[:, 1], color="0.6", lw=0.8, zorder=0)
    fig.colorbar(sc, ax=ax, label="t [s]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.grid(alpha=0.3)
    axt.plot(target.t, target.p[:, 0], label="x")
    axt.plot(target.t, target.p[:, 1], label="z")
    axt.set_xlabel("t [s]")
    axt.set_ylabel("target position [m]")
    axt.grid(alpha=0.3)
    axt.legend()
    fig.tight_layout()
    return fig


@_styled
def tracking_figure(report, robot) -> Figure:
    """Q-learning tracking on the grid: target vs EE path (learner and DP optimum, told apart
    by markers), the EE's distance to the target over time for both (the error panel), the
    joint angles with their limits, and the joint torques the learner chose with the effort
    limits."""
    g, d = report.greedy, report.dp_rollout
    fig = plt.figure(figsize=(MAX_WIDTH_IN, 8.0))
    gs = fig.add_gridspec(2, 2, height_ratios=(1.15, 1))
    ax = fig.add_subplot(gs[0, 0])
    axe = fig.add_subplot(gs[0, 1])
    axq = fig.add_subplot(gs[1, 0])
    axtau = fig.add_subplot(gs[1, 1], sharex=axq)
    every = max(1, len(d.ee) // 12)
    ax.plot(g.target[:, 0], g.target[:, 1], color="tab:red", lw=2.5, label="target")
    ax.plot(g.ee[:, 0], g.ee[:, 1], color="tab:blue", lw=1.2, marker="o", ms=3,
            markevery=(0, every), label="Q-learner EE")
    ax.plot(d.ee[:, 0], d.ee[:, 1], color="k", lw=0.8, ls="--", marker="x", ms=5,
            markevery=(every // 2, every), label="DP optimum EE")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.legend()
    err_g = np.hypot(*(g.ee - g.target).T)
    err_d = np.hypot(*(d.ee - d.target).T) if hasattr(d, "target") else None
    axe.plot(g.t, 1e3 * err_g, color="tab:blue", lw=1.2, label="Q-learner")
    if err_d is not None:
        axe.plot(d.t, 1e3 * err_d, color="k", lw=0.8, ls="--", label="DP optimum")
    axe.set_xlabel("t [s]")
    axe.set_ylabel("EE distance to target [mm]")
    axe.legend()
    names = [j.name for j in robot.arm_joints]
    for i, name in enumerate(names):
        line, = axq.plot(g.t, g.q[:, i], label=name)
        for lim in (robot.arm_lower[i], robot.arm_upper[i]):
            axq.axhline(lim, color=line.get_color(), ls=":", lw=0.8)
        line, = axtau.step(g.t[:-1], g.tau[:, i], where="post", label=name)
        eff = robot.arm_effort_limit[i]
        for lim in (-eff, eff):
            axtau.axhline(lim, color=line.get_color(), ls=":", lw=0.8)
    axq.set_ylabel("joint angle [rad]\n(dotted: limits)")
    axtau.set_ylabel("joint torque [N m]\n(dotted: effort limits)")
    for a in (axq, axtau):
        a.set_xlabel("t [s]")
        a.legend()
    for a in (ax, axe, axq, axtau):
        a.grid(alpha=0.3)
    fig.tight_layout()
    return fig


@_styled
def learning_figure(bands, paper_reward: float | None = None,
                    paper_rmse_m: float | None = None) -> Figure:
    """Learning curves of the greedy policy, evaluated without exploration, for each
    :class:`~uavarm.control.qlearning.learn.CurveBand` in ``bands`` (one colour each): the gap
    of its return to the DP optimum's [%]; its mean step reward beside the exploring training
    episodes' (dashed; each point the mean over the episodes since the previous point, the
    only averaging); its RMSE [m]. Lines are the median over the seeds, bands their range;
    the DP optimum and the paper's figures are horizontal lines. No other smoothing."""
    fig, axes = plt.subplots(3, 1, figsize=(MAX_WIDTH_IN, 9.5), sharex=True)
    ax_gap, ax_rew, ax_rmse = axes
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, b in enumerate(bands):
        c = colours[i % len(colours)]
        x = b.episode
        label = f"{b.label} ({b.seeds} seed{'s' if b.seeds > 1 else ''})"
        for ax, y in ((ax_gap, np.maximum(b.gap_pct, 1e-3)), (ax_rew, b.greedy_avg_reward),
                      (ax_rmse, b.greedy_rmse_m)):
            ax.fill_between(x, y.min(axis=0), y.max(axis=0), color=c, alpha=0.2, lw=0)
            ax.plot(x, np.median(y, axis=0), color=c, lw=1.4,
                    label=label + ": greedy" if ax is ax_rew else label)
        beh = b.behaviour_reward
        ok = np.isfinite(beh[0])
        ax_rew.fill_between(x[ok], beh[:, ok].min(axis=0), beh[:, ok].max(axis=0), color=c,
                            alpha=0.1, lw=0)
        ax_rew.plot(x[ok], np.median(beh[:, ok], axis=0), color=c, lw=1.0, ls="--",
                    label=label + ": exploring (block mean)")
        if i == 0:
            ax_rew.axhline(b.dp_avg_reward, color="k", ls="-.", lw=1,
                           label=f"DP optimum ({b.dp_avg_reward:.2f})")
            ax_rmse.axhline(b.dp_rmse_m, color="k", ls="-.", lw=1,
                            label=f"DP optimum ({b.dp_rmse_m:.4f} m)")
    for ax, v, unit in ((ax_rew, paper_reward, ""), (ax_rmse, paper_rmse_m, " m")):
        if v is not None:
            ax.axhline(v, color="tab:red", ls=":", lw=1, label=f"paper ({v:g}{unit})")
    for pct in (1.0, 5.0):
        ax_gap.axhline(pct, color="0.4", ls=":", lw=0.8)
    ax_gap.set_yscale("log")
    ax_rmse.set_yscale("log")
    ax_gap.set_ylabel("greedy return below\nthe DP optimum [%]\n(0 drawn at 0.001)")
    ax_rew.set_ylabel("mean step reward\n(max 10)")
    ax_rmse.set_ylabel("greedy RMSE [m]")
    ax_rmse.set_xlabel("episode")
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
        ax.legend(loc="upper right", ncol=2 if ax is ax_rew else 1)
    fig.tight_layout()
    return fig


@_styled
def instability_figure(cases) -> Figure:
    """The effects of the manipulator motion: base deviation from the plan and pitch over
    time, nominal vs heavy arm, reactive vs compensated base control (true pose); one column per
    arm controller."""
    controllers = list(dict.fromkeys(c.controller for c in cases))
    fig, axes = plt.subplots(2, len(controllers), figsize=(MAX_WIDTH_IN, 6.5),
                             sharex=True, sharey="row", squeeze=False)
    styles = {"reactive": "--", "compensated": "-"}
    colours = {"nominal": "tab:blue", "heavy": "tab:red"}
    for col, name in enumerate(controllers):
        ax1, ax2 = axes[0, col], axes[1, col]
        mine = [c for c in cases if c.controller == name]
        for c in mine:
            s = c.sim
            dev = np.hypot(*(s.base[:, :2] - s.base_plan[:, :2]).T)
            label = f"{c.arm}, {c.base_control}"
            if not s.completed:
                label += f"\n(stopped: {s.events[0].kind.replace('_', ' ')})"
            ax1.plot(s.t, dev, styles[c.base_control], color=colours[c.arm], lw=1.2,
                     label=label)
            ax2.plot(s.t, s.base[:, 2], styles[c.base_control], color=colours[c.arm], lw=1.2)
        ax2.plot(mine[0].sim.t, mine[0].sim.base_plan[:, 2], color="k", lw=0.8, label="plan")
        ax1.set_title(f"arm controller: {name}")
        ax2.set_xlabel("t [s]")
        for a in (ax1, ax2):
            a.grid(alpha=0.3)
    axes[0, 0].set_ylabel("base deviation\nfrom plan [m]")
    axes[1, 0].set_ylabel("pitch [rad]")
    h, lab = axes[0, 0].get_legend_handles_labels()
    h2, lab2 = axes[1, 0].get_legend_handles_labels()
    fig.legend(h + h2[-1:], [x.split("\n")[0] for x in lab] + lab2[-1:], loc="upper center",
               ncol=5, frameon=False, bbox_to_anchor=(0.5, 1.0))
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    return fig


@_styled
def estimation_figure(sim) -> Figure:
    """The filter's base estimate against the truth (x, z and pitch over time, left) and its
    error, estimate minus truth (right; the curves on the left overlap)."""
    fig, axes = plt.subplots(3, 2, figsize=(MAX_WIDTH_IN, 6.5), sharex=True)
    units = (("x", "m", 1e3, "mm"), ("z", "m", 1e3, "mm"), ("pitch", "rad", 1e3, "mrad"))
    for i, (name, unit, scale, eunit) in enumerate(units):
        ax, axe = axes[i]
        ax.plot(sim.t, sim.base[:, i], color="k", lw=1.2, label="truth")
        ax.plot(sim.t, sim.base_estimate[:, i], color="tab:orange", lw=1, ls="--",
                label="estimate")
        ax.set_ylabel(f"{name} [{unit}]")
        err = scale * (sim.base_estimate[:, i] - sim.base[:, i])
        axe.plot(sim.t, err, color="tab:orange", lw=1)
        axe.axhline(0.0, color="k", lw=0.6)
        rms = float(np.sqrt(np.mean(err ** 2)))
        axe.set_ylabel(f"{name} error [{eunit}]")
        axe.text(0.98, 0.92, f"RMS {rms:.2f} {eunit}", transform=axe.transAxes, ha="right",
                 va="top", fontsize=SMALL)
        for a in (ax, axe):
            a.grid(alpha=0.3)
    axes[0, 0].legend()
    axes[0, 1].set_title("estimate minus truth")
    for a in axes[-1]:
        a.set_xlabel("t [s]")
    fig.tight_layout()
    return fig


@_styled
def effort_figure(sims: dict, robot) -> Figure:
    """The closed loop's inputs against their limits, one colour per arm controller: each arm
    joint's torque (dotted: the effort limits) and the two rotor pairs' thrusts (dotted: 0 and
    the thrust bound per side)."""
    n = robot.n_arm
    fig, axes = plt.subplots(n + 2, 1, figsize=(MAX_WIDTH_IN, 2.0 * (n + 2) + 0.5),
                             sharex=True)
    colours = {"rl": "tab:blue", "mpc": "tab:orange", "baseline": "tab:green"}
    for name, sim in sims.items():
        c = colours.get(name)
        label = name if sim.completed else f"{name} (stopped: {sim.events[0].kind})"
        for j in range(n):
            axes[j].plot(sim.t, sim.tau_arm[:, j], color=c, lw=1.0, label=label)
        axes[n].plot(sim.t, sim.thrusts[:, 0], color=c, lw=1.0, label=label)
        axes[n + 1].plot(sim.t, sim.thrusts[:, 1], color=c, lw=1.0, label=label)
    for j, aj in enumerate(robot.arm_joints):
        for lim in (-aj.effort, aj.effort):
            axes[j].axhline(lim, color="k", ls=":", lw=0.9)
        axes[j].set_ylabel(f"{aj.name}\ntorque [N m]")
    tmax = robot.thrust.max_thrust_per_side
    for ax, name in ((axes[n], "front"), (axes[n + 1], "rear")):
        for lim in (0.0, tmax):
            ax.axhline(lim, color="k", ls=":", lw=0.9)
        ax.set_ylabel(f"{name} rotors\nthrust [N]")
    axes[0].legend(loc="upper right", ncol=3)
    axes[-1].set_xlabel("t [s]")
    for a in axes:
        a.grid(alpha=0.3)
    fig.tight_layout()
    return fig


@_styled
def comparison_figure(groups: dict[str, list[dict]]) -> Figure:
    """RL vs MPC vs baseline at one glance: the RMSE of each controller (log scale; hollow:
    the run stopped early, its missed samples counted) per arm variant and condition, and the
    share of the target each run flew."""
    cells = [(g, r["condition"]) for g, rows in groups.items()
             for r in rows if r["controller"] in ("rl", "mpc", "baseline")]
    cells = list(dict.fromkeys(cells))
    ctls = ("rl", "mpc", "baseline")
    colours = {"rl": "tab:blue", "mpc": "tab:orange", "baseline": "tab:green"}
    fig, (ax, axf) = plt.subplots(2, 1, figsize=(MAX_WIDTH_IN, 6.5), sharex=True,
                                  height_ratios=(2, 1))
    w = 0.26
    for k, ctl in enumerate(ctls):
        xs, rmse, flown, done = [], [], [], []
        for i, (g, cond) in enumerate(cells):
            row = next((r for r in groups[g] if r["controller"] == ctl
                        and r["condition"] == cond), None)
            if row is None:
                continue
            xs.append(i + (k - 1) * w)
            rmse.append(row["rmse_m"])
            flown.append(100.0 * row.get("flown_fraction", 1.0 if row["completed"] else 0.0))
            done.append(row["completed"])
        xs, rmse, done = np.array(xs), np.array(rmse, dtype=float), np.array(done, bool)
        ax.bar(xs[done], rmse[done], w, color=colours[ctl], label=ctl)
        ax.bar(xs[~done], rmse[~done], w, facecolor="none", edgecolor=colours[ctl], hatch="//",
               label=f"{ctl}: stopped early" if (~done).any() else None)
        axf.bar(xs, flown, w, color=colours[ctl])
    ax.set_yscale("log")
    ax.set_ylabel("EE RMSE [m] (log)")
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=3, frameon=False)
    axf.set_ylabel("target flown [%]")
    axf.set_ylim(0, 105)
    axf.set_xticks(range(len(cells)))
    axf.set_xticklabels([f"{g}\n{c}" for g, c in cells], fontsize=SMALL)
    for a in (ax, axf):
        a.grid(alpha=0.3, axis="y", which="both")
    fig.tight_layout()
    return fig


@_styled
def table1_figure(rows, paper_rmse: dict | None = None) -> Figure:
    """Table I as a figure: for each cell, the greedy policy's RMSE (mean, bars: ± sd over the
    seeds) for the paper's algorithm and ours, the DP optimum of the cell's MDP and the paper's
    value of the cell."""
    cells = list(dict.fromkeys(r.cell for r in rows))
    fig, (ax, axr) = plt.subplots(2, 1, figsize=(MAX_WIDTH_IN, 7.0), sharex=True)
    styles = {"paper": ("tab:red", "s", -0.15), "ours": ("tab:blue", "o", 0.15)}
    for mode, (c, m, dx) in styles.items():
        mine = {r.cell: r for r in rows if r.mode == mode}
        if not mine:
            continue
        xs = [i + dx for i, cell in enumerate(cells) if cell in mine]
        rs = [mine[cell] for cell in cells if cell in mine]
        ax.errorbar(xs, [r.rmse_m_mean for r in rs], yerr=[r.rmse_m_sd for r in rs], fmt=m,
                    color=c, capsize=3, label=f"{'the paper' if mode == 'paper' else 'our'}"
                    f"{chr(39) + 's algorithm' if mode == 'paper' else ' learner'} (mean ± sd)")
        axr.errorbar(xs, [r.avg_reward_mean for r in rs], yerr=[r.avg_reward_sd for r in rs],
                     fmt=m, color=c, capsize=3)
    first = {}
    for r in rows:
        first.setdefault(r.cell, r)
    xs = np.arange(len(cells))
    ax.plot(xs, [first[c].dp_rmse_m for c in cells], "_", color="k", ms=18, mew=2,
            label="DP optimum")
    axr.plot(xs, [first[c].dp_avg_reward for c in cells], "_", color="k", ms=18, mew=2)
    pr = [first[c].paper_rmse_m for c in cells]
    if any(v is not None for v in pr):
        ax.plot(xs, [np.nan if v is None else v for v in pr], "*", color="0.4", ms=9,
                label="paper's value")
        axr.plot(xs, [np.nan if first[c].paper_avg_reward is None else
                      first[c].paper_avg_reward for c in cells], "*", color="0.4", ms=9)
    ax.set_yscale("log")
    ax.set_ylabel("greedy RMSE [m] (log)")
    axr.set_ylabel("mean step reward\n(max 10)")
    axr.set_xticks(xs)
    axr.set_xticklabels(cells, rotation=30, ha="right")
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=2, frameon=False)
    for a in (ax, axr):
        a.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return fig


@_styled
def family_figure(grid: list[tuple[str, tuple]], rows: list[dict],
                  condition: str = "prescribed") -> Figure:
    """A variant family over its grid: accuracy on ``condition`` (top) and the largest base
    deviation from the plan on the free base (bottom), one column per controller. Each panel is
    a heatmap with the grid's first parameter across and the product of the others down; a
    variant without a figure (it failed) is marked "x", one that flew another robot's plan
    (its own could not be planned) carries a "*".

    ``grid``: (key, values) of the family; ``rows``: :func:`uavarm.studies.family.family_table`.
    """
    import itertools

    first, firsts = grid[0]
    rest = grid[1:]
    downs = list(itertools.product(*(v for _, v in rest))) if rest else [()]
    controllers = [c for c in ("rl", "mpc", "baseline", "dqn")
                   if any(r["controller"] == c for r in rows)] or ["-"]
    metrics = [(condition, "accuracy_pct", 1.0, f"accuracy [%]\n{condition}", "viridis",
                "{:.1f}"),
               ("free", "max_base_deviation_m", 1e3, "base deviation [mm]\nfree", "magma_r",
                "{:.0f}")]
    ncol = len(controllers)
    fig, axes = plt.subplots(2, ncol, figsize=(min(MAX_WIDTH_IN, 2.5 * ncol + 1.6),
                                               1.6 + 0.7 * len(downs)),
                             squeeze=False, constrained_layout=True)
    shape = (len(downs), len(firsts))

    def label(vals):
        return ", ".join(f"{k} {v:g}" if isinstance(v, float) else str(v)
                         for (k, _), v in zip(rest, vals, strict=True))

    for i, (cond, key, scale, title, cmap_name, fmt) in enumerate(metrics):
        cells = {c: np.full(shape, np.nan) for c in controllers}
        other = np.zeros(shape, bool)
        for r in rows:
            col = firsts.index(r[first])
            row = downs.index(tuple(r[k] for k, _ in rest))
            other[row, col] |= not r.get("own_plan", True)
            if r["controller"] in cells and r["condition"] == cond and r[key] is not None:
                cells[r["controller"]][row, col] = scale * r[key]
        vals = np.concatenate([m.ravel() for m in cells.values()])
        vals = vals[np.isfinite(vals)]
        lo, hi = (float(vals.min()), float(vals.max())) if vals.size else (0.0, 1.0)
        hi = hi if hi > lo else lo + 1e-9
        cmap = plt.get_cmap(cmap_name)
        for j, ctl in enumerate(controllers):
            ax = axes[i, j]
            m = cells[ctl]
            im = ax.imshow(m, cmap=cmap, vmin=lo, vmax=hi, aspect="auto")
            for (a, b), v in np.ndenumerate(m):
                if np.isfinite(v):
                    r_, g_, b_, _ = cmap((v - lo) / (hi - lo))
                    dark = 0.299 * r_ + 0.587 * g_ + 0.114 * b_ < 0.5
                    text = fmt.format(v) + ("*" if other[a, b] else "")
                else:
                    dark, text = False, "x"
                ax.text(b, a, text, ha="center", va="center", fontsize=SMALL,
                        color="w" if dark else "k")
            ax.set_xticks(range(len(firsts)), [f"{v:g}" if isinstance(v, float) else v
                                               for v in firsts])
            ax.set_xlabel(first)
            ax.set_yticks(range(len(downs)), [label(d) for d in downs] if j == 0 else [])
            if i == 0:
                ax.set_title(ctl)
        fig.colorbar(im, ax=list(axes[i, :]), shrink=0.9, label=title)
    if other.any():
        fig.suptitle("* flew the task robot's plan (its own could not be planned)",
                     fontsize=SMALL)
    return fig
