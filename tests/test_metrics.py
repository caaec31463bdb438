"""Tracking metrics and the per-step reward against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from uavarm.metrics import (
    REWARD_MAX,
    accuracy,
    ade,
    average_reward,
    discounted_return,
    rmse,
    step_reward,
    tracking_metrics,
)


def test_ade_rmse_accuracy_by_hand():
    target = np.zeros((4, 2))
    ee = np.array([[3.0, 4.0], [0.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])  # distances 5, 0, 1, 1
    assert ade(ee, target) == pytest.approx(7 / 4)
    assert rmse(ee, target) == pytest.approx(np.sqrt(27 / 4))
    assert accuracy(ee, target, reach=7.0) == pytest.approx(75.0)
    m = tracking_metrics(ee, target, 7.0, rewards=[1.0, 3.0])
    assert (m.max_error_m, m.avg_reward) == (5.0, 2.0)
    assert rmse(ee, target) >= ade(ee, target)


@pytest.mark.parametrize("shape, d, expected", [
    ("exponential", 0.1, 10 * np.exp(-1.0)),
    ("gaussian", 0.1, 10 * np.exp(-0.5)),
    ("linear", 0.05, 5.0),
    ("linear", 0.3, 0.0),
])
def test_reward_shapes(shape, d, expected):
    assert step_reward(d, shape, 0.1) == pytest.approx(expected)
    assert step_reward(0.0, shape, 0.1) == REWARD_MAX
    r = step_reward(np.linspace(0, 0.5, 50), shape, 0.1)
    assert np.all(np.diff(r) <= 0) and np.all((r >= 0) & (r <= REWARD_MAX))


def test_returns():
    assert discounted_return([1.0, 1.0, 1.0], 0.5) == pytest.approx(1.75)
    assert average_reward([2.0, 4.0]) == 3.0


@pytest.mark.parametrize("call", [
    lambda: ade(np.zeros((3, 2)), np.zeros((2, 2))),
    lambda: accuracy(np.zeros((1, 2)), np.zeros((1, 2)), 0.0),
    lambda: step_reward(0.1, "cubic", 0.1),
    lambda: step_reward(0.1, "linear", -1.0),
    lambda: step_reward(-0.1),
    lambda: average_reward([]),
])
def test_bad_input(call):
    with pytest.raises(ValueError):
        call()


def test_a_stopped_run_is_scored_over_the_whole_target():
    """Samples not flown count as missed (distance = reach, reward 0): the accuracy is clamped
    to [0, 100] % and never above the share flown."""
    from uavarm.metrics import tracking_metrics

    ee = np.zeros((2, 2))
    m = tracking_metrics(ee, ee, reach=1.0, samples=200)
    assert m.flown_fraction == pytest.approx(0.01)
    assert m.accuracy_pct == pytest.approx(1.0) and m.accuracy_pct <= 100 * m.flown_fraction
    assert m.ade_m == pytest.approx(198 / 200) and m.max_error_m == 1.0
    far = tracking_metrics(ee, ee + 100.0, reach=0.9)
    assert far.accuracy_pct == 0.0
    whole = tracking_metrics(ee, ee, reach=1.0)
    assert whole.accuracy_pct == 100.0 and whole.flown_fraction == 1.0
    with pytest.raises(ValueError, match="below"):
        tracking_metrics(ee, ee, reach=1.0, samples=1)
