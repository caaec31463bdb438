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

from planners.ttc import min_ttc  # noqa: E402
from uavarm._io import atomic_open  # noqa: E402

DPI = 110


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


def plan_figure(sp) -> Figure:
    """The plan of a :class:`~uavarm.planning.ScenarioPlan`: the EE target, the feasible region
    (at the start, middle and end), the obstacles (moving ones at several times), the planned
    waypoints and the flyable trajectory; below, the time to collision and the margins along it.
    """
    res, traj, region, target = sp.result, sp.trajectory, sp.region, sp.target
    fig, (ax, axt) = plt.subplots(2, 1, figsize=(8.5, 8.0), height_ratios=(3, 1.3))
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
                ax.annotate(f"{tt:.1f} s", c, ha="center", va="center", fontsize=7,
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
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=3, fontsize=8, frameon=False)
    vel = np.column_stack([traj.xd, traj.zd])
    if sp.obstacles:
        ttc = min_ttc(traj.xz, vel, r, sp.obstacles, traj.t)
        axt.plot(traj.t, np.minimum(ttc, 20.0), color="tab:purple",
                 label="time to collision [s] (capped at 20)")
    axt.axhline(sp.scenario.planner.ttc_min, color="tab:purple", ls=":", lw=1, label="ttc_min")
    axt.plot(traj.t, 10.0 * region.margins(traj.t, traj.xz), color="tab:green",
             label="region margin x 10 [m]")
    axt.set_xlabel("t [s]")
    axt.set_ylim(bottom=0.0)
    axt.grid(alpha=0.3)
    axt.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    return fig


def target_figure(target) -> Figure:
    """The EE target trajectory: its path in the x-z plane (colour: time) and x(t), z(t)."""
    fig, (ax, axt) = plt.subplots(1, 2, figsize=(10.0, 3.6), width_ratios=(1.6, 1))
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
    axt.set_ylabel("[m]")
    axt.grid(alpha=0.3)
    axt.legend(fontsize=8)
    fig.tight_layout()
    return fig


def tracking_figure(report, robot) -> Figure:
    """Q-learning tracking on the grid: target vs EE path (learner and DP optimum), the joint
    angles with their limits, and the joint torques the learner chose with the effort limits."""
    g, d = report.greedy, report.dp_rollout
    fig, axes = plt.subplots(1, 3, figsize=(13.0, 3.8), width_ratios=(1.5, 1, 1))
    ax = axes[0]
    ax.plot(g.target[:, 0], g.target[:, 1], color="tab:red", lw=2.5, label="target")
    ax.plot(d.ee[:, 0], d.ee[:, 1], color="0.5", lw=1, ls="--", label="DP optimum EE")
    ax.plot(g.ee[:, 0], g.ee[:, 1], color="tab:blue", lw=1.2, label="Q-learner EE")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    names = [j.name for j in robot.arm_joints]
    for i, name in enumerate(names):
        line, = axes[1].plot(g.t, g.q[:, i], label=name)
        for lim in (robot.arm_lower[i], robot.arm_upper[i]):
            axes[1].axhline(lim, color=line.get_color(), ls=":", lw=0.8)
        line, = axes[2].step(g.t[:-1], g.tau[:, i], where="post", label=name)
        eff = robot.arm_effort_limit[i]
        for lim in (-eff, eff):
            axes[2].axhline(lim, color=line.get_color(), ls=":", lw=0.8)
    axes[1].set_ylabel("joint angle [rad] (dotted: limits)")
    axes[2].set_ylabel("joint torque [N m] (dotted: effort limits)")
    for a in axes[1:]:
        a.set_xlabel("t [s]")
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    return fig


def learning_figure(bands, paper_reward: float | None = None,
                    paper_rmse_m: float | None = None) -> Figure:
    """Learning curves of the greedy policy, evaluated without exploration, for each
    :class:`~uavarm.control.qlearning.learn.CurveBand` in ``bands`` (one colour each): the gap
    of its return to the DP optimum's [%]; its mean step reward beside the exploring training
    episodes' (dashed); its RMSE [m]. Lines are the median over the seeds, bands their range;
    the DP optimum and the paper's figures are horizontal lines."""
    fig, axes = plt.subplots(1, 3, figsize=(13.0, 3.9))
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
                    label=label + ": exploring")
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
    ax_gap.set_ylabel("greedy return below the DP optimum [%]\n(0 drawn at 0.001)")
    ax_rew.set_ylabel("mean step reward (max 10)")
    ax_rmse.set_ylabel("greedy RMSE [m]")
    for ax in axes:
        ax.set_xlabel("episode")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def instability_figure(cases) -> Figure:
    """The effects of the manipulator motion: base deviation from the plan and pitch over
    time, nominal vs heavy arm, reactive vs compensated base control (true pose); one column per
    arm controller."""
    controllers = list(dict.fromkeys(c.controller for c in cases))
    fig, axes = plt.subplots(2, len(controllers), figsize=(4.2 * len(controllers) + 1.0, 6.0),
                             sharex=True, sharey="row", squeeze=False)
    styles = {"reactive": "--", "compensated": "-"}
    colours = {"nominal": "tab:blue", "heavy": "tab:red"}
    for col, name in enumerate(controllers):
        ax1, ax2 = axes[0, col], axes[1, col]
        mine = [c for c in cases if c.controller == name]
        for c in mine:
            s = c.sim
            dev = np.hypot(*(s.base[:, :2] - s.base_plan[:, :2]).T)
            label = f"{c.arm} arm, {c.base_control}"
            if not s.completed:
                label += f" (stopped: {s.events[0].kind})"
            ax1.plot(s.t, dev, styles[c.base_control], color=colours[c.arm], lw=1.2,
                     label=label)
            ax2.plot(s.t, s.base[:, 2], styles[c.base_control], color=colours[c.arm], lw=1.2)
        ax2.plot(mine[0].sim.t, mine[0].sim.base_plan[:, 2], color="k", lw=0.8, label="plan")
        ax1.set_title(f"arm controller: {name}", fontsize=10)
        ax2.set_xlabel("t [s]")
        for a in (ax1, ax2):
            a.grid(alpha=0.3)
        ax1.legend(fontsize=7)
    axes[0, 0].set_ylabel("base deviation from plan [m]")
    axes[1, 0].set_ylabel("pitch [rad]")
    axes[1, 0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def estimation_figure(sim) -> Figure:
    """The filter's base estimate against the truth: x, z and pitch over time."""
    fig, axes = plt.subplots(3, 1, figsize=(9.0, 6.0), sharex=True)
    for i, (ax, name) in enumerate(zip(axes, ("x [m]", "z [m]", "pitch [rad]"), strict=True)):
        ax.plot(sim.t, sim.base[:, i], color="k", lw=1.2, label="truth")
        ax.plot(sim.t, sim.base_estimate[:, i], color="tab:orange", lw=1, label="estimate")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig
