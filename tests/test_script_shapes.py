"""Library calls start no process behind the caller's back: the Gymnasium environment, a plan,
a training and closed-loop runs (the table, the MPC, the baseline) work from a top-level script
(no ``__main__`` guard), from ``python -c``, from standard input and in an IPython shell (what a
notebook kernel runs).

A planning process spawned behind the caller would import the caller's main module again and
die on such scripts; so each shape runs as a subprocess and must print the same figures."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.smoke

ROOT = Path(__file__).resolve().parents[1]

# the way Gymnasium's own documentation writes a first script: top level, no guard
SCRIPT = """\
import json
import multiprocessing
import gymnasium as gym
import uavarm.envs
from uavarm.experiments import track_scenario
from uavarm.planning import plan_scenario
from uavarm.scenario import load_scenario

env = gym.make("uavarm/ArmTracking-v0")
obs, info = env.reset(seed=0)
env.action_space.seed(0)
obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
scenario = load_scenario("default")
sp = plan_scenario(scenario)
rl = track_scenario(scenario, sp.trajectory, controller="rl", episodes=200)
mpc = track_scenario(scenario, sp.trajectory, controller="mpc")
baseline = track_scenario(scenario, sp.trajectory, controller="baseline")
print("FIGURES " + json.dumps({
    "obs": [round(float(v), 9) for v in obs], "plan_cost": round(float(sp.result.cost), 9),
    "rl_rmse_m": round(float(rl.sim.figures()["rmse_m"]), 9),
    "mpc_rmse_m": round(float(mpc.sim.figures()["rmse_m"]), 9),
    "baseline_rmse_m": round(float(baseline.sim.figures()["rmse_m"]), 9),
    "children": len(multiprocessing.active_children())}))
"""


def _env(tmp_path: Path) -> dict[str, str]:
    return {**os.environ, "UAVARM_CACHE": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT)}


def _figures(out: subprocess.CompletedProcess) -> dict:
    assert out.returncode == 0, out.stderr[-2000:]
    lines = [s for s in out.stdout.splitlines() if s.startswith("FIGURES ")]
    assert lines, out.stdout[-2000:]
    return json.loads(lines[-1].removeprefix("FIGURES "))


@pytest.fixture(scope="module")
def as_file(tmp_path_factory) -> dict:
    tmp = tmp_path_factory.mktemp("shape")
    path = tmp / "first_script.py"
    path.write_text(SCRIPT)
    out = subprocess.run([sys.executable, str(path)], capture_output=True, text=True,
                         cwd=tmp, env=_env(tmp), timeout=600)
    return _figures(out)


def test_a_top_level_script_makes_the_env_plans_trains_and_tracks(as_file):
    assert as_file["children"] == 0  # and no process was left running either
    assert as_file["plan_cost"] > 0 and as_file["mpc_rmse_m"] < 0.01
    assert len(as_file["obs"]) > 0


def test_python_dash_c_gives_the_same_figures(as_file, tmp_path):
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                         cwd=tmp_path, env=_env(tmp_path), timeout=600)
    assert _figures(out) == as_file


def test_standard_input_gives_the_same_figures(as_file, tmp_path):
    out = subprocess.run([sys.executable, "-"], input=SCRIPT, capture_output=True, text=True,
                         cwd=tmp_path, env=_env(tmp_path), timeout=600)
    assert _figures(out) == as_file


def test_an_ipython_shell_gives_the_same_figures(as_file, tmp_path):
    pytest.importorskip("IPython", reason="IPython comes with the extra view: "
                                          "uv sync --extra view")
    cell = ("from IPython.core.interactiveshell import InteractiveShell\n"
            "import sys\n"
            f"r = InteractiveShell.instance().run_cell({SCRIPT!r})\n"
            "sys.exit(0 if r.success else 1)\n")
    out = subprocess.run([sys.executable, "-c", cell], capture_output=True, text=True,
                         cwd=tmp_path, env=_env(tmp_path), timeout=600)
    assert _figures(out) == as_file
