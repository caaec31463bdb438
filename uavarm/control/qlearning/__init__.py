"""Model-based tabular Q-learning of the arm's joint torques, with its exact DP optimum.

The EE follows its target while the base flies a prescribed trajectory (from the planner, a CSV
or a flight log: the learner only sees a :class:`~planners.trajectory.BaseTrajectory`).

* :mod:`.mdp`: the MDP (state, actions, torques by Pinocchio's RNEA, masking, reward), tabulated
  once from the model; the exact optimum by backward induction (:func:`solve_dp`).
* :mod:`.learn`: epsilon-greedy Q-learning, compiled with numba; deterministic by seed, resumable
  bit for bit (:func:`train`).
* :mod:`.rollout`: greedy rollouts on the grid, and the torque sequence through the dynamics.
* :mod:`.run`: one training stage end to end (:func:`train_tracking`), what ``uavarm train`` runs.
* :mod:`.files`: checkpoints and output files. :mod:`.sweep`: the paper's Table I.
"""

from uavarm.control.qlearning.learn import (
    LearningCurve,
    LearnSettings,
    TrainingInterrupted,
    TrainResult,
    TrainState,
    check_resumable,
    greedy_policy,
    initial_q,
    initial_state,
    paper_learning,
    train,
)
from uavarm.control.qlearning.mdp import (
    ArmMdp,
    DpSolution,
    MdpSpec,
    build_mdp,
    solve_dp,
    torque_coefficients,
)
from uavarm.control.qlearning.rollout import (
    DynamicRollout,
    GridRollout,
    path_figures,
    rollout_policy,
    rollout_q,
    simulate_torques,
)
from uavarm.control.qlearning.run import TrainingReport, evaluate, train_tracking

__all__ = [
    "ArmMdp", "DpSolution", "DynamicRollout", "GridRollout", "LearnSettings", "LearningCurve",
    "MdpSpec",
    "TrainResult", "TrainState", "TrainingInterrupted", "TrainingReport", "build_mdp",
    "check_resumable", "evaluate", "greedy_policy", "initial_q", "initial_state",
    "paper_learning", "path_figures", "rollout_policy", "rollout_q", "simulate_torques", "solve_dp",
    "torque_coefficients", "train", "train_tracking",
]
