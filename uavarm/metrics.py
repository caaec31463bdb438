"""Tracking metrics and the per-step reward: pure functions of arrays.

DESIGN.md defines the figures of merit that every arm controller (Q-learning, MPC) reports:

- ADE: mean Euclidean distance between EE and target over the samples [m];
- RMSE: root mean square of that distance [m];
- accuracy: ``100 (1 - ADE / reach)`` [%], with reach the arm's full length ``l1 + l2``, clamped
  to [0, 100] %;
- average reward: the mean per-step reward, at most :data:`REWARD_MAX` per step.

A run stopped before the end of its target (an event: a joint limit, a divergence) is scored over
the whole target: each sample it did not fly counts as missed, at the distance ``reach`` and with
reward 0 (:func:`tracking_metrics` with ``samples``). Its accuracy is then at most the share of
the target that was flown.

The per-step reward is a function of the EE-target distance ``d`` [m] with a scale ``s`` [m]:

============  ==================================  =========================================
shape         reward                              meaning of the scale
============  ==================================  =========================================
exponential   ``10 exp(-d / s)``                  the reward falls by a factor e every s
gaussian      ``10 exp(-d^2 / (2 s^2))``          standard deviation of the bell
linear        ``10 max(0, 1 - d / s)``            distance at which the reward reaches 0
============  ==================================  =========================================
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uavarm import portable

REWARD_MAX = 10.0  # [-] the largest per-step reward (the paper's "of at most 10")
REWARD_SHAPES = ("exponential", "gaussian", "linear")


def distances(ee: ArrayLike, target: ArrayLike) -> NDArray[np.float64]:
    """Euclidean EE-target distances (N,) [m] of positions ``ee`` and ``target`` (N, 2) [m].

    Raises
    ------
    ValueError
        When the shapes differ or are not (N, 2) with N >= 1.
    """
    a = np.asarray(ee, dtype=float)
    b = np.asarray(target, dtype=float)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 2 or a.shape[0] < 1:
        raise ValueError(f"ee and target must both be (N, 2) with N >= 1, got {a.shape} and "
                         f"{b.shape}")
    return np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])


def ade(ee: ArrayLike, target: ArrayLike) -> float:
    """Average displacement error: the mean EE-target distance [m]."""
    return float(distances(ee, target).mean())


def rmse(ee: ArrayLike, target: ArrayLike) -> float:
    """Root mean square of the EE-target distance [m]."""
    d = distances(ee, target)
    return float(np.sqrt(np.mean(d * d)))


def accuracy(ee: ArrayLike, target: ArrayLike, reach: float) -> float:
    """The paper's accuracy ``100 (1 - ADE / reach)`` [%], clamped to [0, 100] % (an EE farther
    than ``reach`` [m], the arm's length, on average has tracked nothing).

    Raises
    ------
    ValueError
        When ``reach`` is not positive and finite.
    """
    if not (np.isfinite(reach) and reach > 0.0):
        raise ValueError(f"reach must be > 0 m, got {reach!r}")
    return _accuracy_of(ade(ee, target), reach)


def _accuracy_of(ade_m: float, reach: float) -> float:
    return float(min(100.0, max(0.0, 100.0 * (1.0 - ade_m / reach))))


def step_reward(distance: ArrayLike, shape: str = "exponential",
                scale: float = 0.1) -> NDArray[np.float64]:
    """Per-step reward in [0, 10] of EE-target distances [m] (table in the module docstring).

    Vectorised over ``distance`` of any shape; 10 at zero distance and decreasing in it.

    Raises
    ------
    ValueError
        For an unknown shape, a scale that is not positive, or a negative distance.
    """
    if shape not in REWARD_SHAPES:
        raise ValueError(f"reward shape {shape!r} is not one of {', '.join(REWARD_SHAPES)}")
    if not (np.isfinite(scale) and scale > 0.0):
        raise ValueError(f"reward scale must be > 0 m, got {scale!r}")
    d = np.asarray(distance, dtype=float)
    if np.any(d < 0.0):
        raise ValueError("distances must be >= 0 m")
    if shape == "exponential":
        return REWARD_MAX * portable.exp(-d / scale)
    if shape == "gaussian":
        return REWARD_MAX * portable.exp(-0.5 * (d / scale) ** 2)
    return REWARD_MAX * np.maximum(0.0, 1.0 - d / scale)


def average_reward(rewards: ArrayLike) -> float:
    """Mean per-step reward of a rollout (the paper's "average reward")."""
    r = np.asarray(rewards, dtype=float)
    if r.size == 0:
        raise ValueError("average_reward needs at least one reward")
    return float(r.mean())


def discounted_return(rewards: ArrayLike, discount: float) -> float:
    """``sum_k discount^k r_k`` of per-step rewards ``r_0, r_1, ...``."""
    r = np.asarray(rewards, dtype=float)
    return float(np.sum(r * discount ** np.arange(r.size)))


@dataclass(frozen=True)
class TrackingMetrics:
    """The figures of merit of one EE trajectory against its target."""

    ade_m: float  # [m] mean EE-target distance
    rmse_m: float  # [m] RMS EE-target distance
    max_error_m: float  # [m] largest EE-target distance
    accuracy_pct: float  # [%] 100 (1 - ADE / reach)
    avg_reward: float  # [-] mean per-step reward (<= 10)
    flown_fraction: float = 1.0  # [-] share of the target's samples that were flown

    def as_dict(self) -> dict[str, float]:
        """Plain-data copy (JSON-ready)."""
        return {"ade_m": self.ade_m, "rmse_m": self.rmse_m, "max_error_m": self.max_error_m,
                "accuracy_pct": self.accuracy_pct, "avg_reward": self.avg_reward}


def tracking_metrics(ee: ArrayLike, target: ArrayLike, reach: float, *,
                     rewards: ArrayLike | None = None, shape: str = "exponential",
                     scale: float = 0.1, samples: int | None = None) -> TrackingMetrics:
    """All figures of merit of an EE trajectory ``ee`` (N, 2) [m] against ``target`` (N, 2).

    The average reward is the mean of ``rewards`` when given (e.g. the per-step rewards of an
    MDP rollout, which exclude the start sample), else the mean :func:`step_reward` of the
    samples 1..N-1 (every sample after the start) with ``shape`` and ``scale``.

    ``samples`` is the target's whole length when the run stopped after N of them: the other
    ``samples - N`` count as missed, each at the distance ``reach`` [m] with reward 0, so that
    every figure is over the whole target and the accuracy is at most ``100 N / samples`` %.

    Raises
    ------
    ValueError
        For shapes that differ, a reach that is not positive, or ``samples`` below N.
    """
    d = distances(ee, target)
    if not (np.isfinite(reach) and reach > 0.0):
        raise ValueError(f"reach must be > 0 m, got {reach!r}")
    if rewards is None:
        rewards = step_reward(d[1:] if d.size > 1 else d, shape, scale)
    rewards = np.asarray(rewards, dtype=float)
    total = d.size if samples is None else int(samples)
    if total < d.size:
        raise ValueError(f"samples = {total} is below the {d.size} samples flown")
    missed = total - d.size
    if missed:
        d = np.concatenate((d, np.full(missed, float(reach))))
        rewards = np.concatenate((rewards, np.zeros(missed)))
    ade_m = float(d.mean())
    flown = (total - missed) / total
    return TrackingMetrics(ade_m=ade_m, rmse_m=float(np.sqrt(np.mean(d * d))),
                           max_error_m=float(d.max()),
                           accuracy_pct=min(_accuracy_of(ade_m, reach), 100.0 * flown),
                           avg_reward=average_reward(rewards),
                           flown_fraction=flown)
