"""Cost of drawing a run: one frame of the drawing layer, and one video.

Prints JSON. ``render_rgb_ms``: a :class:`~uavarm.drawing.SceneRenderer` turning snapshots of
a recorded run into 480x360 RGB arrays (what an environment's ``render()`` pays per step);
``one_shot_ms``: :func:`~uavarm.drawing.render_rgb`, which makes a figure per call (the
reference: what reusing the renderer saves); ``video_s``: a 10 s run as an 8 fps MP4, and the
same side by side three times (the report's videos). Each figure is the best of ``--repeat``
runs (the VM's speed varies between runs). The run is the default scenario's baseline
controller on its stored plan (tests/data/default_plan.csv), simulated once here.

    uv run python benchmarks/drawing.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from planners.trajectory import BaseTrajectory
from uavarm.animate import Scene, animate, load_run, snapshot_at
from uavarm.artifacts import run_meta, write_run
from uavarm.drawing import SceneRenderer, render_rgb
from uavarm.experiments import track_scenario
from uavarm.scenario import build_region, load_scenario

PLAN = Path(__file__).resolve().parent.parent / "tests" / "data" / "default_plan.csv"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    sc = load_scenario(None)
    robot = sc.load_robot()
    res = track_scenario(sc, BaseTrajectory.from_csv(PLAN), controller="baseline")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        write_run(out, {"run": (res.sim, run_meta(sc, res.sim))})
        run = load_run(out)
        scene = Scene(robot, tuple(sc.build_obstacles()), build_region(sc, robot))
        snaps = [snapshot_at(run, scene, t) for t in np.arange(0.0, 10.0, 0.125)]
        view = (-1.2, 3.2, 0.0, 3.3)
        best: dict[str, float] = {}
        for _ in range(args.repeat):
            ren = SceneRenderer(robot, 480, 360, view=view)
            ren.rgb(snaps[0])
            began = time.perf_counter()
            for s in snaps:
                ren.rgb(s)
            per = 1e3 * (time.perf_counter() - began) / len(snaps)
            best["render_rgb_ms"] = min(best.get("render_rgb_ms", np.inf), per)
            began = time.perf_counter()
            for s in snaps[:20]:
                render_rgb(robot, s, view=view)
            per = 1e3 * (time.perf_counter() - began) / 20
            best["one_shot_ms"] = min(best.get("one_shot_ms", np.inf), per)
            for key, runs, size in (("video_1_panel_s", [run], (480, 360)),
                                    ("video_3_panels_s", [run] * 3, (320, 240))):
                began = time.perf_counter()
                animate(runs, Path(tmp) / f"{key}.mp4", fps=8.0, width=size[0],
                        height=size[1], scene=scene, poster=False)
                best[key] = min(best.get(key, np.inf), time.perf_counter() - began)
    best["frames"] = len(snaps)
    best["speedup_of_reuse"] = best["one_shot_ms"] / best["render_rgb_ms"]
    print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in best.items()},
                     indent=2))


if __name__ == "__main__":
    main()
