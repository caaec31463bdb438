"""The paper's Table I in both learners' modes: learning rate, discount and discretisation, over
several seeds per cell, with the learning curves and the DP optimum of every cell.

A *cell* changes one factor of a mode's baseline (:func:`table_one_cells`):

* learning rate 0.1, 0.01, 0.001 (the paper's baseline is 0.1; our baseline is the scenario's
  ``learning_rate``, so in our mode 0.1 is a cell of its own);
* discount 0.5 and 0.2 (baseline 0.9);
* samples +25 % and -25 %: the paper's "samples" is the discretisation, here the angle bins per
  joint (``[learning] bins``; 51 -> 64 and 38 on the default scenario). It is the only factor
  that changes the MDP itself: the grid step, hence the best tracking the grid allows.

Each cell runs ``seeds`` seeds (``scenario.seed + i``) in parallel processes. A row gives, over
the seeds, mean and standard deviation of the greedy policy's RMSE, accuracy and average reward
after the run; the median episodes from which the greedy return stays within 5 % and 1 % of the
DP optimum's (:meth:`~uavarm.control.qlearning.learn.LearningCurve.episodes_within`); the DP
optimum of the cell's MDP and discount; the paper's values of the cell; and a note that says
what the cell changes and, where it changes nothing, why (from the MDP and its optimum).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from planners.trajectory import BaseTrajectory
from uavarm.control.qlearning.learn import (
    CurveBand,
    LearningCurve,
    LearnSettings,
    paper_learning,
)
from uavarm.control.qlearning.mdp import check_budget, table_sizes
from uavarm.errors import LearningError
from uavarm.scenario import Scenario

MODES = ("paper", "ours")

#: The paper's Table I at 15,000 episodes: (RMSE [m], average reward, max 10) of each cell.
PAPER_TABLE: dict[str, tuple[float, float]] = {
    "baseline": (0.08, 7.93),
    "learning rate 0.1": (0.08, 7.93),
    "learning rate 0.01": (0.093, 5.54),
    "learning rate 0.001": (0.11, -1.89),
    "discount 0.5": (0.085, 3.63),
    "discount 0.2": (0.089, 1.92),
    "samples +25 %": (0.098, 5.77),
    "samples -25 %": (0.16, -2.67),
}
PAPER_BASELINE = {"rmse_m": 0.08, "avg_reward": 7.93}  # the paper's figures at 0.1 / 0.9

#: What each kind of cell changes, as the report says it.
CHANGES = {"baseline": "nothing (the mode's own settings)",
           "learning_rate": "the learning rate (the MDP and its optimum stay the baseline's)",
           "discount": "the discount (the MDP stays; its optimum may change)",
           "bins": "the discretisation: angle bins per joint, the paper's samples (the MDP)"}


@dataclass(frozen=True)
class SweepCell:
    """One cell of Table I: the factor it changes and its value (None: the mode's own)."""

    name: str
    changes: str  # a key of CHANGES
    learning_rate: float | None = None  # [-]
    discount: float | None = None  # [-]
    bins_factor: float = 1.0  # [-] multiplies the scenario's bins


def table_one_cells(mode: str = "paper") -> tuple[SweepCell, ...]:
    """The baseline and the one-factor changes of the paper's Table I; our mode has learning
    rate 0.1 as a cell, since our baseline has its own rate."""
    cells = [SweepCell("baseline", "baseline")]
    if mode == "ours":
        cells.append(SweepCell("learning rate 0.1", "learning_rate", learning_rate=0.1))
    cells += [SweepCell("learning rate 0.01", "learning_rate", learning_rate=0.01),
              SweepCell("learning rate 0.001", "learning_rate", learning_rate=0.001),
              SweepCell("discount 0.5", "discount", discount=0.5),
              SweepCell("discount 0.2", "discount", discount=0.2),
              SweepCell("samples +25 %", "bins", bins_factor=1.25),
              SweepCell("samples -25 %", "bins", bins_factor=0.75)]
    return tuple(cells)


def cell_bins(scenario: Scenario, cell: SweepCell) -> int:
    """Angle bins per joint of a cell."""
    return max(2, int(round(scenario.learning.bins * cell.bins_factor)))


@dataclass(frozen=True)
class SweepRow:
    """One cell in one mode, over its seeds (the greedy policy after the run).

    ``episodes_to_5pct`` / ``episodes_to_1pct``: the median over the seeds of the episode from
    which the greedy return stays within 5 % / 1 % of the DP optimum's, a seed that never gets
    there counting as infinite; None when more than half the seeds do not get there within the
    run (the per-seed figures are in ``*_seeds``, None for those).
    """

    cell: str
    mode: str  # "paper" or "ours"
    changes: str  # what the cell changes (CHANGES)
    initial_q: str  # "zero" or "lookahead"
    learning_rate: float
    learning_rate_schedule: str
    discount: float
    bins: int
    seeds: int
    episodes: int
    eval_every: int  # [episodes] between the greedy evaluations
    rmse_m_mean: float
    rmse_m_sd: float
    accuracy_pct_mean: float
    accuracy_pct_sd: float
    avg_reward_mean: float
    avg_reward_sd: float
    return_gap_pct_mean: float  # [%] below the DP optimum's return
    return_gap_pct_sd: float
    episodes_to_5pct: int | None
    episodes_to_1pct: int | None
    episodes_to_5pct_seeds: tuple[int | None, ...]
    episodes_to_1pct_seeds: tuple[int | None, ...]
    dp_return: float
    dp_rmse_m: float
    dp_avg_reward: float
    dp_path_as_baseline: bool | None  # the cell's optimal path is the baseline's (same bins)
    paper_rmse_m: float | None
    paper_avg_reward: float | None
    train_seconds_mean: float
    note: str = ""

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("episodes_to_5pct_seeds", "episodes_to_1pct_seeds"):
            d[k] = list(d[k])
        return d


@dataclass(frozen=True, eq=False)
class SweepResult:
    """The rows of Table I and every run's learning curve, keyed by (mode, cell)."""

    rows: tuple[SweepRow, ...]
    curves: dict[tuple[str, str], tuple[LearningCurve, ...]] = field(default_factory=dict)

    def row(self, mode: str, cell: str) -> SweepRow:
        """The row of ``cell`` in ``mode`` (KeyError when there is none)."""
        for r in self.rows:
            if r.mode == mode and r.cell == cell:
                return r
        raise KeyError((mode, cell))

    def band(self, mode: str, cell: str = "baseline", label: str | None = None) -> CurveBand:
        """The learning curves of a cell's seeds, stacked for the learning figure."""
        r = self.row(mode, cell)
        return CurveBand.stack(label or f"{mode}: {cell}", r.initial_q,
                               list(self.curves[(mode, cell)]), r.dp_return, r.dp_avg_reward,
                               r.dp_rmse_m)

    def as_dict(self) -> dict[str, Any]:
        """The JSON of ``uavarm sweep --json``: ``{"rows": [...]}``."""
        return {"rows": [r.as_dict() for r in self.rows]}


#: Per process, a cache and nothing more: the MDP of one (scenario, base, bins), its DP optima
#: by discount. A cell gives the same result with it or without it.
_CACHE: dict[Any, Any] = {}


def _mdp_and_dp(scenario: Scenario, base: BaseTrajectory, bins: int, discount: float):
    from uavarm.control.qlearning.mdp import MdpSpec, build_mdp, solve_dp
    from uavarm.control.qlearning.rollout import rollout_policy
    from uavarm.studies.inputs import scenario_digest, trajectory_digest

    key = (scenario_digest(scenario), trajectory_digest(base), bins)
    if _CACHE.get("key") != key:
        _CACHE.clear()
        robot = scenario.load_robot()
        _CACHE.update(key=key, robot=robot, dp={},
                      mdp=build_mdp(robot, scenario.build_target(), base,
                                    MdpSpec.from_spec(scenario.learning, bins=bins)))
    mdp = _CACHE["mdp"]
    if discount not in _CACHE["dp"]:
        dp = solve_dp(mdp, discount)
        _CACHE["dp"][discount] = (dp, rollout_policy(mdp, dp.policy, discount))
    return mdp, *_CACHE["dp"][discount]


@dataclass(frozen=True)
class TableOneRun:
    """One run of Table I: a cell of a mode, with one seed (a cell of the sweep's study)."""

    scenario: Scenario
    base: BaseTrajectory
    mode: str  # "paper" or "ours"
    cell: str  # the SweepCell's name
    bins: int  # angle bins per joint
    seed: int
    settings: dict[str, Any]  # LearnSettings keyword arguments

    def inputs(self) -> dict[str, Any]:
        from uavarm.studies.inputs import scenario_digest, trajectory_digest

        return {"mode": self.mode, "cell": self.cell, "bins": self.bins, "seed": self.seed,
                "settings": self.settings, "scenario": self.scenario.name,
                "scenario_sha256": scenario_digest(self.scenario),
                "base_sha256": trajectory_digest(self.base)}


def table_one_run(run: TableOneRun) -> dict[str, Any]:
    """Learn the run's cell with its seed; the greedy policy's figures, the DP optimum's and the
    learning curve (JSON-ready)."""
    from uavarm.control.qlearning.learn import train
    from uavarm.control.qlearning.rollout import rollout_q

    scenario, base, mode, cell, bins, seed = (run.scenario, run.base, run.mode, run.cell,
                                              run.bins, run.seed)
    settings = LearnSettings(**run.settings)
    mdp, dp, dp_roll = _mdp_and_dp(scenario, base, bins, settings.discount)
    result = train(mdp, settings, seed)
    greedy = rollout_q(mdp, result.q, settings.discount)
    curve = result.state.curve
    best = dp.start_return
    return {"mode": mode, "cell": cell, "seed": seed, "rmse_m": greedy.metrics.rmse_m,
            "accuracy_pct": greedy.metrics.accuracy_pct,
            "avg_reward": greedy.metrics.avg_reward,
            "gap_pct": 100.0 * (best - greedy.discounted_return) / best if best else 0.0,
            "to5": curve.episodes_within(5.0, best), "to1": curve.episodes_within(1.0, best),
            "dp_return": best, "dp_rmse_m": dp_roll.metrics.rmse_m,
            "dp_avg_reward": dp_roll.metrics.avg_reward, "dp_states": dp_roll.states.tolist(),
            "curve": curve.as_dict(), "train_seconds": result.train_seconds}


def _median_episodes(values: list[int | None]) -> int | None:
    """Median with None as infinite; None when the median is infinite."""
    x = np.array([math.inf if v is None else v for v in values], dtype=float)
    m = float(np.median(x))
    return None if math.isinf(m) else int(round(m))


def mode_settings(scenario: Scenario, mode: str, episodes: int | None = None,
                  initial_q: str | None = None,
                  eval_every: int | None = None) -> dict[str, Any]:
    """A mode's baseline as ``LearnSettings`` keyword arguments: the paper's learner
    (:func:`paper_learning`) or the scenario's ``[learning]`` settings, with overrides."""
    if mode not in MODES:
        raise LearningError(f"mode must be 'paper' or 'ours', got {mode!r}")
    kw = (paper_learning(scenario.learning.episodes) if mode == "paper"
          else LearnSettings.from_spec(scenario.learning).as_dict())
    if mode == "paper":
        kw["eval_every"] = scenario.learning.eval_every
    for key, v in (("episodes", episodes), ("initial_q", initial_q),
                   ("eval_every", eval_every)):
        if v is not None:
            kw[key] = v
    LearnSettings(**kw)  # validate before spawning anything
    return kw


def run_sweep(scenario: Scenario, base: BaseTrajectory, *, seeds: int = 5, workers: int = 1,
              episodes: int | None = None, modes: tuple[str, ...] = MODES,
              initial_q: str | None = None, eval_every: int | None = None,
              progress: bool = False, backend: str = "local", address: str | None = None,
              out: str | os.PathLike[str] | None = None, resume: bool = False,
              say: Callable[[str], Any] = lambda line: None) -> SweepResult:
    """Run Table I on ``scenario`` with the base trajectory ``base``, in each of ``modes``.

    Parameters
    ----------
    seeds
        Seeds per cell (>= 1; the issue asks for >= 5).
    workers
        Parallel processes (spawned); 1 runs in this process.
    backend, address, out, resume, say
        The study's backend and directory (:func:`uavarm.studies.run_study`): one cell per run
        (a cell of a mode with one seed), each kept in ``out`` as it completes.
    episodes
        Episodes per run (default: the scenario's).
    modes
        ``"paper"``: the paper's learner (:func:`paper_learning`) with the cell's changes;
        ``"ours"``: the scenario's ``[learning]`` settings with the cell's changes.
    initial_q, eval_every
        Override the initial Q and the evaluation interval of every mode.

    Raises
    ------
    LearningError
        For seeds or workers that are not integers >= 1, an unknown mode, bad overrides, or a
        cell whose tables do not fit the ``[learning]`` memory budget (checked for every cell
        before any run starts; the budget bounds one run, and ``workers`` runs go at once).
    uavarm.studies.StudyError, uavarm.studies.StudyInterrupted
        As :func:`uavarm.studies.run_study`.
    uavarm.studies.StudyIncomplete
        When a run failed (the others are kept in ``out``).
    """
    for what, v in (("seeds", seeds), ("workers", workers)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise LearningError(f"{what} must be an integer >= 1, got {v!r}")
    if not modes or any(m not in MODES for m in modes):
        raise LearningError(f"modes must be among 'paper', 'ours', got {modes!r}")
    n_arm = scenario.load_robot().n_arm
    n_samples = scenario.build_target().t.size
    jobs, plan = [], []
    for mode in modes:
        base_kw = mode_settings(scenario, mode, episodes, initial_q, eval_every)
        for cell in table_one_cells(mode):
            bins = cell_bins(scenario, cell)
            check_budget(table_sizes(n_arm, bins, n_samples),
                         scenario.learning.memory_budget_gib, f"Table I cell '{cell.name}'")
            kw = dict(base_kw)
            if cell.learning_rate is not None:
                kw["learning_rate"] = cell.learning_rate
            if cell.discount is not None:
                kw["discount"] = cell.discount
            if cell.changes != "baseline" and kw == base_kw and bins == scenario.learning.bins:
                continue  # the mode's baseline already has this value
            plan.append((mode, cell, bins, kw))
            for i in range(seeds):
                jobs.append(TableOneRun(scenario, base, mode, cell.name, bins,
                                        scenario.seed + i, kw))
    # the baseline's MDP first, then one bins count at a time: a worker keeps one MDP (and its
    # DP optima) and builds another only when the bins change
    jobs.sort(key=lambda j: (j.bins != scenario.learning.bins, j.bins))
    results = _run(jobs, workers, progress, backend=backend, address=address, out=out,
                   resume=resume, say=say)
    return _aggregate(scenario, plan, results)


def sweep_study(jobs: list[TableOneRun]):
    """The :class:`uavarm.studies.Study` of Table I's runs: keys ``MODE_CELL_bBINS_sSEED``."""
    from uavarm._io import safe_stem
    from uavarm.studies import Cell, Study

    return Study("sweep", {"runs": len(jobs)}, tuple(
        Cell(safe_stem(f"{j.mode}_{j.cell}_b{j.bins}_s{j.seed}".replace(" ", "")),
             table_one_run, (j,), j.inputs()) for j in jobs))


def _run(jobs: list[TableOneRun], workers: int, progress: bool, **study: Any
         ) -> list[dict[str, Any]]:
    from uavarm.studies import StudyIncomplete, run_study

    try:
        done = run_study(sweep_study(jobs), workers=workers, progress=progress, **study)
    finally:
        _CACHE.clear()  # the tables of the last MDP, in this process
    if not done.complete:
        raise StudyIncomplete(done)
    return list(done.results.values())


def _sd(a: np.ndarray) -> float:
    return float(a.std(ddof=1)) if a.size > 1 else 0.0


def _aggregate(scenario: Scenario, plan: list, results: list[dict]) -> SweepResult:
    rows, curves, dp_paths = [], {}, {}
    for mode, cell, bins, kw in plan:
        rs = sorted((r for r in results if r["mode"] == mode and r["cell"] == cell.name),
                    key=lambda r: r["seed"])
        if bins == scenario.learning.bins:
            dp_paths[(mode, cell.name)] = rs[0]["dp_states"]
        arr = {k: np.array([r[k] for r in rs], dtype=float)
               for k in ("rmse_m", "accuracy_pct", "avg_reward", "gap_pct", "train_seconds")}
        paper = PAPER_TABLE.get(cell.name, (None, None))
        settings = LearnSettings(**kw)
        same = None
        if bins == scenario.learning.bins and (mode, "baseline") in dp_paths:
            same = rs[0]["dp_states"] == dp_paths[(mode, "baseline")]
        rows.append(SweepRow(
            cell=cell.name, mode=mode, changes=CHANGES[cell.changes],
            initial_q=settings.initial_q, learning_rate=settings.learning_rate,
            learning_rate_schedule=settings.learning_rate_schedule,
            discount=settings.discount, bins=bins, seeds=len(rs), episodes=settings.episodes,
            eval_every=settings.eval_interval,
            rmse_m_mean=float(arr["rmse_m"].mean()), rmse_m_sd=_sd(arr["rmse_m"]),
            accuracy_pct_mean=float(arr["accuracy_pct"].mean()),
            accuracy_pct_sd=_sd(arr["accuracy_pct"]),
            avg_reward_mean=float(arr["avg_reward"].mean()), avg_reward_sd=_sd(arr["avg_reward"]),
            return_gap_pct_mean=float(arr["gap_pct"].mean()),
            return_gap_pct_sd=_sd(arr["gap_pct"]),
            episodes_to_5pct=_median_episodes([r["to5"] for r in rs]),
            episodes_to_1pct=_median_episodes([r["to1"] for r in rs]),
            episodes_to_5pct_seeds=tuple(r["to5"] for r in rs),
            episodes_to_1pct_seeds=tuple(r["to1"] for r in rs),
            dp_return=rs[0]["dp_return"], dp_rmse_m=rs[0]["dp_rmse_m"],
            dp_avg_reward=rs[0]["dp_avg_reward"], dp_path_as_baseline=same,
            paper_rmse_m=paper[0], paper_avg_reward=paper[1],
            train_seconds_mean=float(arr["train_seconds"].mean())))
        curves[(mode, cell.name)] = tuple(LearningCurve.from_dict(r["curve"]) for r in rs)
    base_rows = {r.mode: r for r in rows if r.cell == "baseline"}
    rows = [_with_note(r, base_rows.get(r.mode)) for r in rows]
    return SweepResult(tuple(rows), curves)


def _episodes_text(v: int | None, episodes: int) -> str:
    return f"{v}" if v is not None else f"not within {episodes:,}"


def _with_note(r: SweepRow, b: SweepRow | None) -> SweepRow:
    """The row with a note: what the cell changes against the mode's baseline, and, where the
    learner's figures do not move, why."""
    from dataclasses import replace

    if b is None or r is b:
        return r
    flat = (abs(r.rmse_m_mean - b.rmse_m_mean) <= 1e-9
            and abs(r.avg_reward_mean - b.avg_reward_mean) <= 1e-9)
    t1 = (f"to 1 %: {_episodes_text(r.episodes_to_1pct, r.episodes)} against the baseline's "
          f"{_episodes_text(b.episodes_to_1pct, b.episodes)} episodes")
    if r.bins != b.bins:
        note = (f"another MDP: {r.bins} bins per joint against {b.bins}; its optimum tracks "
                f"to {1e3 * r.dp_rmse_m:.1f} mm RMSE against {1e3 * b.dp_rmse_m:.1f} mm")
    elif r.discount != b.discount:
        if r.dp_path_as_baseline:
            note = (f"the DP-optimal path at discount {r.discount:g} is the very path of "
                    f"{b.discount:g} (same RMSE {1e3 * r.dp_rmse_m:.1f} mm and reward "
                    f"{r.dp_avg_reward:.2f}): on this MDP how far the optimum looks ahead "
                    f"changes none of its decisions, so the cell changes only the values the "
                    f"learner must learn, not the path it should find. The return discounted "
                    f"at {r.discount:g} weighs the first steps almost alone "
                    f"({r.discount:g}^10 = {r.discount ** 10:.1e}), so its gap says little of "
                    f"the rest of the path; the RMSE does")
        else:
            note = (f"the DP-optimal path at discount {r.discount:g} differs from that of "
                    f"{b.discount:g}: RMSE {1e3 * r.dp_rmse_m:.1f} against "
                    f"{1e3 * b.dp_rmse_m:.1f} mm")
    else:
        note = "the same MDP and optimum as the baseline; only the learning differs"
    if flat and r.rmse_m_sd <= 1e-9 and b.rmse_m_sd <= 1e-9:
        note += (f". Every seed's greedy path scores as the baseline's: the learner reaches the "
                 f"same path either way, and the cell changes only how fast ({t1})")
    else:
        note += f" ({t1})"
    return replace(r, note=note)


def format_table(result: SweepResult) -> str:
    """Plain-text Table I: mean ± sd beside the DP optimum and the paper, then the notes."""
    def opt(v: float | None, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    head = (f"{'mode':<6}{'cell':<21}{'bins':>5}  {'RMSE [m]':>17}  {'paper':>6}  "
            f"{'avg reward':>13}  {'paper':>6}  {'gap %':>6}  {'to 5 %':>7}  {'to 1 %':>7}  "
            f"{'DP RMSE':>8}  {'DP rew':>6}")
    lines = [head, "-" * len(head)]
    for r in result.rows:
        def ep(v: int | None) -> str:
            return str(v) if v is not None else "never"

        lines.append(f"{r.mode:<6}{r.cell:<21}{r.bins:>5}  {r.rmse_m_mean:>8.4f} ± "
                     f"{r.rmse_m_sd:<6.4f}  {opt(r.paper_rmse_m, '.3f'):>6}  "
                     f"{r.avg_reward_mean:>5.2f} ± {r.avg_reward_sd:<5.2f}  "
                     f"{opt(r.paper_avg_reward, '.2f'):>6}  {r.return_gap_pct_mean:>6.2f}  "
                     f"{ep(r.episodes_to_5pct):>7}  {ep(r.episodes_to_1pct):>7}  "
                     f"{r.dp_rmse_m:>8.4f}  {r.dp_avg_reward:>6.2f}")
    first = result.rows[0] if result.rows else None
    if first is not None:
        lines.append(f"\n{first.seeds} seed(s) per cell, {first.episodes} episodes; initial Q "
                     + ", ".join(sorted({f'{r.mode}: {r.initial_q}' for r in result.rows}))
                     + "; 'never': not within 5 % / 1 % of the DP return for most seeds by the "
                       "end of the run.")
    for r in result.rows:
        if r.note:
            lines.append(f"{r.mode} / {r.cell}: {r.note}.")
    return "\n".join(lines)
