"""The report's timings apart from its results."""

from __future__ import annotations

from uavarm.report import split_timings


def _merge(kept, timed):
    if timed is None:
        return kept
    if isinstance(kept, dict):
        out = dict(kept)
        for k, v in timed.items():
            out[k] = _merge(kept[k], v) if k in kept else v
        return out
    return [_merge(k, t) for k, t in zip(kept, timed, strict=True)]


def test_split_timings_moves_every_timing_and_loses_nothing():
    metrics = {"seconds": 61.2, "plan": {"planning_seconds": 4.1, "min_ttc_s": 5.2},
               "compare": [{"rmse_m": 0.01, "step_ms": 3.0, "setup_s": 1.0},
                           {"rmse_m": 0.02, "step_ms": None, "setup_s": None}],
               "train": {"ours": {"train_seconds": 0.4, "rmse_m": 0.2}}, "rows": [1, 2]}
    kept, timed = split_timings(metrics)
    assert kept == {"plan": {"min_ttc_s": 5.2}, "compare": [{"rmse_m": 0.01}, {"rmse_m": 0.02}],
                    "train": {"ours": {"rmse_m": 0.2}}, "rows": [1, 2]}
    assert timed["seconds"] == 61.2 and timed["compare"][1] == {"step_ms": None,
                                                                  "setup_s": None}
    assert _merge(kept, timed) == metrics
    assert split_timings({"rmse_m": 1.0}) == ({"rmse_m": 1.0}, None)
