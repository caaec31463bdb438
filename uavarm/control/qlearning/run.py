"""One training stage end to end: tables, learning, the DP optimum, rollouts, figures.

:func:`train_tracking` is what ``uavarm train`` calls; the result, :class:`TrainingReport`, holds
every piece and :meth:`TrainingReport.figures` the JSON figures.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from planners.trajectory import BaseTrajectory
from uavarm.control.qlearning.learn import LearnSettings, TrainResult, TrainState, train
from uavarm.control.qlearning.mdp import ArmMdp, DpSolution, MdpSpec, build_mdp, solve_dp
from uavarm.control.qlearning.rollout import (
    DynamicRollout,
    GridRollout,
    rollout_policy,
    rollout_q,
    simulate_torques,
)
from uavarm.model import AerialManipulator
from uavarm.targets import Target


@dataclass(frozen=True, eq=False)
class TrainingReport:
    """Everything one training run made.

    ``greedy`` is the learner's greedy rollout on the grid (its ``tau`` is the controller's
    output); ``dp``/``dp_rollout`` the exact optimum of the same MDP; ``dynamics`` the greedy
    torques run through the dynamics, open loop and tracked.
    """

    mdp: ArmMdp
    train: TrainResult
    greedy: GridRollout
    dp: DpSolution
    dp_rollout: GridRollout
    dynamics: tuple[DynamicRollout, ...]
    build_seconds: float  # [s] tabulating the MDP
    dp_seconds: float  # [s] backward induction

    @property
    def return_gap_pct(self) -> float:
        """How far the learner's discounted return is below the optimum's [%]."""
        best = self.dp.start_return
        return 100.0 * (best - self.greedy.discounted_return) / best if best else 0.0

    def episodes_within(self, pct: float) -> int | None:
        """First evaluated episode from which the greedy return stays within ``pct`` % of the
        DP optimum's (None: not within by the end of the run)."""
        return self.train.state.curve.episodes_within(pct, self.dp.start_return)

    def figures(self) -> dict[str, Any]:
        """JSON-ready figures (the keys of ``uavarm train --json``)."""
        tr, g, d, m = self.train, self.greedy, self.dp_rollout, self.mdp
        st = tr.state
        return {
            "episodes": st.episode,
            "seed": st.seed,
            "settings": st.settings.as_dict(),
            "train_seconds": tr.train_seconds,
            "compile_seconds": tr.compile_seconds,
            "updates": tr.updates,
            "updates_per_second": tr.updates_per_second,
            "episodes_per_second": (tr.episodes_run / tr.train_seconds
                                    if tr.train_seconds > 0 else float("nan")),
            "rmse_m": g.metrics.rmse_m,
            "ade_m": g.metrics.ade_m,
            "max_error_m": g.metrics.max_error_m,
            "accuracy_pct": g.metrics.accuracy_pct,
            "avg_reward": g.metrics.avg_reward,
            "return": g.discounted_return,
            "complete": g.complete,
            "max_abs_tau_Nm": (np.abs(g.tau).max(axis=0).tolist() if g.tau.size
                               else [0] * m.n_arm),
            "dp_return": self.dp.start_return,
            "dp_rmse_m": d.metrics.rmse_m,
            "dp_ade_m": d.metrics.ade_m,
            "dp_accuracy_pct": d.metrics.accuracy_pct,
            "dp_avg_reward": d.metrics.avg_reward,
            "return_gap_pct": self.return_gap_pct,
            "gap_to_dp_pct": self.return_gap_pct,
            "initial_q": st.settings.initial_q,
            "episodes_to_5pct": self.episodes_within(5.0),
            "episodes_to_1pct": self.episodes_within(1.0),
            "eval_every": st.settings.eval_interval,
            "eval_seconds": tr.eval_seconds,
            "learning_curve": {**st.curve.as_dict(),
                               "gap_pct": st.curve.gap_pct(self.dp.start_return).tolist()},
            "dynamics": {r.mode: r.summary() for r in self.dynamics},
            "mdp": {"bins": m.spec.bins, "action_step": m.spec.action_step,
                    "reward_shape": m.spec.reward_shape, "reward_scale_m": m.spec.reward_scale,
                    "steps": m.n_steps, "states_per_step": m.n_states,
                    "actions": m.n_actions, "q_entries": m.n_steps * m.n_states * m.n_actions,
                    "table_bytes": m.sizes.total_bytes,
                    "memory_budget_gib": m.spec.memory_budget_gib,
                    "allowed_fraction": float(m.mask.mean()),
                    "dead_ends": int(m.dead_ends().sum()),
                    "immobile_joints": list(m.immobile_joints()),
                    "start_angles_rad": m.angles[m.start].tolist(),
                    "ik_branches": m.branch_summary(),
                    "build_seconds": self.build_seconds, "dp_seconds": self.dp_seconds},
        }


def train_tracking(robot: AerialManipulator, target: Target, base: BaseTrajectory,
                   mdp_spec: MdpSpec, settings: LearnSettings, seed: int, *,
                   mdp: ArmMdp | None = None, resume: TrainState | None = None,
                   checkpoint_every: int | None = None,
                   on_checkpoint: Callable[[TrainState], Any] | None = None,
                   progress: bool = False, substeps: int = 20, feedback_hz: float = 5.0,
                   dynamics: bool = True) -> TrainingReport:
    """Tabulate the MDP (unless ``mdp`` is given), learn, solve the DP, roll out.

    See :func:`~uavarm.control.qlearning.mdp.build_mdp` and
    :func:`~uavarm.control.qlearning.learn.train` for the arguments and what they raise.
    ``dynamics=False`` skips the rollouts through the dynamics (the sweep does).
    """
    t0 = time.perf_counter()
    if mdp is None:
        mdp = build_mdp(robot, target, base, mdp_spec)
    t_build = time.perf_counter() - t0
    result = train(mdp, settings, seed, resume=resume, checkpoint_every=checkpoint_every,
                   on_checkpoint=on_checkpoint, progress=progress)
    return evaluate(robot, base, mdp, result, t_build, substeps=substeps,
                    feedback_hz=feedback_hz, dynamics=dynamics)


def evaluate(robot: AerialManipulator, base: BaseTrajectory, mdp: ArmMdp, result: TrainResult,
             build_seconds: float = 0.0, *, substeps: int = 20, feedback_hz: float = 5.0,
             dynamics: bool = True) -> TrainingReport:
    """Greedy rollout, DP optimum and dynamic rollouts of a training result."""
    gamma = result.state.settings.discount
    greedy = rollout_q(mdp, result.q, gamma)
    t0 = time.perf_counter()
    dp = solve_dp(mdp, gamma)
    t_dp = time.perf_counter() - t0
    dp_roll = rollout_policy(mdp, dp.policy, gamma)
    dyn: tuple[DynamicRollout, ...] = ()
    if dynamics and greedy.t.size > 1:
        modes = [0.0] + ([feedback_hz] if feedback_hz > 0 else [])
        dyn = tuple(simulate_torques(robot, base, mdp, greedy, substeps=substeps,
                                     feedback_hz=f) for f in modes)
    return TrainingReport(mdp=mdp, train=result, greedy=greedy, dp=dp, dp_rollout=dp_roll,
                          dynamics=dyn, build_seconds=build_seconds, dp_seconds=t_dp)
