"""The paper's Table I: learning rate, discount and discretisation, several seeds per cell.

Each cell changes one factor of the baseline (learning rate 0.1, discount 0.9, the scenario's
bins): learning rate 0.01 and 0.001, discount 0.5 and 0.2, bins +25 % and -25 %. Every cell runs
``seeds`` seeds (``scenario.seed + i``) in parallel processes and reports mean and standard
deviation of the greedy rollout's RMSE and average reward, beside the DP optimum of the cell's
MDP and the paper's values where we have them (the paper's baseline: RMSE 0.08 m, reward 7.93;
the other cells' values are not reproduced here and show as ``None``).
"""

from __future__ import annotations

import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from planners.trajectory import BaseTrajectory
from uavarm.control.qlearning.learn import LearnSettings, paper_learning
from uavarm.control.qlearning.mdp import check_budget, table_sizes
from uavarm.errors import LearningError
from uavarm.scenario import Scenario

PAPER_BASELINE = {"rmse_m": 0.08, "avg_reward": 7.93}  # the paper's figures at 0.1 / 0.9


@dataclass(frozen=True)
class SweepCell:
    """One row of Table I."""

    name: str
    learning_rate: float  # [-]
    discount: float  # [-]
    bins_factor: float  # [-] multiplies the scenario's bins


def table_one_cells() -> tuple[SweepCell, ...]:
    """The baseline and the six one-factor changes of the paper's Table I."""
    return (SweepCell("baseline", 0.1, 0.9, 1.0),
            SweepCell("learning rate 0.01", 0.01, 0.9, 1.0),
            SweepCell("learning rate 0.001", 0.001, 0.9, 1.0),
            SweepCell("discount 0.5", 0.1, 0.5, 1.0),
            SweepCell("discount 0.2", 0.1, 0.2, 1.0),
            SweepCell("bins +25 %", 0.1, 0.9, 1.25),
            SweepCell("bins -25 %", 0.1, 0.9, 0.75))


@dataclass(frozen=True)
class SweepRow:
    """Mean and standard deviation over the seeds of one cell (the learner's greedy rollout)."""

    cell: str
    learning_rate: float
    discount: float
    bins: int
    seeds: int
    rmse_mean_m: float
    rmse_sd_m: float
    reward_mean: float
    reward_sd: float
    return_gap_pct_mean: float  # [%] below the DP optimum's return
    dp_rmse_m: float
    dp_avg_reward: float
    train_seconds_mean: float
    paper_rmse_m: float | None
    paper_avg_reward: float | None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


_CACHE: dict[tuple, Any] = {}  # per process: the MDP of a bins count (seeds share it)


def _job(payload: tuple) -> dict[str, Any]:
    from uavarm.control.qlearning.learn import train
    from uavarm.control.qlearning.mdp import MdpSpec, build_mdp
    from uavarm.control.qlearning.run import evaluate

    scenario, base, cell, bins, seed, learn_kw = payload
    key = (scenario.source, bins)
    if key not in _CACHE:
        _CACHE.clear()
        robot = scenario.load_robot()
        mdp = build_mdp(robot, scenario.build_target(), base,
                        MdpSpec.from_spec(scenario.learning, bins=bins))
        _CACHE[key] = (robot, mdp)
    robot, mdp = _CACHE[key]
    settings = LearnSettings(**learn_kw)
    result = train(mdp, settings, seed)
    rep = evaluate(robot, base, mdp, result, dynamics=False)
    return {"cell": cell.name, "seed": seed, "rmse_m": rep.greedy.metrics.rmse_m,
            "avg_reward": rep.greedy.metrics.avg_reward, "gap_pct": rep.return_gap_pct,
            "dp_rmse_m": rep.dp_rollout.metrics.rmse_m,
            "dp_avg_reward": rep.dp_rollout.metrics.avg_reward,
            "train_seconds": result.train_seconds}


def run_sweep(scenario: Scenario, base: BaseTrajectory, *, seeds: int = 5, workers: int = 2,
              episodes: int | None = None, mode: str = "paper",
              initial_q: str | None = None, progress: bool = False) -> tuple[SweepRow, ...]:
    """Run Table I on ``scenario`` with the base trajectory ``base``.

    Parameters
    ----------
    seeds
        Seeds per cell (>= 1; the issue asks for >= 5).
    workers
        Parallel processes (spawned); 1 runs in this process.
    episodes
        Episodes per run (default: the scenario's).
    mode
        ``"paper"``: the paper's learner (:func:`paper_learning`) with the cell's changes;
        ``"ours"``: the scenario's ``[learning]`` settings with the cell's changes.
    initial_q
        Overrides the initial Q of either mode (``"zero"`` or ``"lookahead"``).

    Raises
    ------
    LearningError
        For seeds or workers < 1, an unknown mode, or a cell whose tables do not fit the
        ``[learning]`` memory budget (checked for every cell before any run starts; the budget
        bounds one run, and ``workers`` runs go at once).
    """
    if seeds < 1 or workers < 1:
        raise LearningError(f"seeds and workers must be >= 1, got {seeds} and {workers}")
    if mode not in ("paper", "ours"):
        raise LearningError(f"mode must be 'paper' or 'ours', got {mode!r}")
    base_kw = (paper_learning(scenario.learning.episodes) if mode == "paper"
               else LearnSettings.from_spec(scenario.learning).as_dict())
    if episodes is not None:
        base_kw["episodes"] = episodes
    if initial_q is not None:
        base_kw["initial_q"] = initial_q
    LearnSettings(**base_kw)  # validate before spawning anything
    cells = table_one_cells()
    n_arm = scenario.load_robot().n_arm
    n_samples = scenario.build_target().t.size
    jobs = []
    for cell in cells:
        bins = max(2, int(round(scenario.learning.bins * cell.bins_factor)))
        check_budget(table_sizes(n_arm, bins, n_samples), scenario.learning.memory_budget_gib,
                     f"Table I cell '{cell.name}'")
        kw = dict(base_kw, learning_rate=cell.learning_rate, discount=cell.discount)
        for i in range(seeds):
            jobs.append((scenario, base, cell, bins, scenario.seed + i, kw))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), unit="run", file=sys.stderr, desc="Table I", leave=False)
    results = []
    try:
        if workers == 1:
            for job in jobs:
                results.append(_job(job))
                if bar is not None:
                    bar.update(1)
        else:
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
                for res in pool.map(_job, jobs, chunksize=seeds):
                    results.append(res)
                    if bar is not None:
                        bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    def sd(a: np.ndarray) -> float:
        return float(a.std(ddof=1)) if a.size > 1 else 0.0

    rows = []
    for cell in cells:
        rs = [r for r in results if r["cell"] == cell.name]
        rm = np.array([r["rmse_m"] for r in rs])
        rw = np.array([r["avg_reward"] for r in rs])
        paper = PAPER_BASELINE if cell.name == "baseline" else {}
        rows.append(SweepRow(
            cell=cell.name, learning_rate=cell.learning_rate, discount=cell.discount,
            bins=max(2, int(round(scenario.learning.bins * cell.bins_factor))), seeds=len(rs),
            rmse_mean_m=float(rm.mean()), rmse_sd_m=sd(rm), reward_mean=float(rw.mean()),
            reward_sd=sd(rw), return_gap_pct_mean=float(np.mean([r["gap_pct"] for r in rs])),
            dp_rmse_m=rs[0]["dp_rmse_m"], dp_avg_reward=rs[0]["dp_avg_reward"],
            train_seconds_mean=float(np.mean([r["train_seconds"] for r in rs])),
            paper_rmse_m=paper.get("rmse_m"), paper_avg_reward=paper.get("avg_reward")))
    return tuple(rows)


def format_table(rows: tuple[SweepRow, ...]) -> str:
    """Plain-text Table I: mean ± sd beside the DP optimum and the paper."""
    def opt(v: float | None, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    head = (f"{'cell':<22}{'bins':>5}  {'RMSE [m]':>17}  {'avg reward':>13}  {'gap %':>6}  "
            f"{'DP RMSE':>8}  {'DP rew':>6}  {'paper RMSE':>10}  {'paper rew':>9}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r.cell:<22}{r.bins:>5}  {r.rmse_mean_m:>8.4f} ± {r.rmse_sd_m:<6.4f}  "
                     f"{r.reward_mean:>5.2f} ± {r.reward_sd:<5.2f}  "
                     f"{r.return_gap_pct_mean:>6.2f}  {r.dp_rmse_m:>8.4f}  "
                     f"{r.dp_avg_reward:>6.2f}  {opt(r.paper_rmse_m, '.2f'):>10}  "
                     f"{opt(r.paper_avg_reward, '.2f'):>9}")
    return "\n".join(lines)
