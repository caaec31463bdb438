"""The scenarios of examples/: the published aerial manipulators fly them end to end (plan,
closed loop with the computed-torque baseline and the MPC, the comparison's rows)."""

from __future__ import annotations

from pathlib import Path

import pytest

from uavarm.experiments import compare_controllers
from uavarm.planning import plan_scenario
from uavarm.scenario import load_scenario

EXAMPLES = sorted((Path(__file__).resolve().parents[1] / "examples").glob("*.toml"))


@pytest.fixture(scope="module", params=EXAMPLES, ids=[p.stem for p in EXAMPLES])
def planned(request):
    sc = load_scenario(request.param)
    return sc, plan_scenario(sc)


def test_examples_are_there():
    assert {p.stem for p in EXAMPLES} >= {"borinot", "hextilt"}


def test_published_model_plans_and_tracks(planned):
    """The plan keeps the seam within the arm's reach (region margin >= 0) and both model-based
    controllers track it on the free base within 5 mm RMSE (measured: under 1 mm)."""
    sc, sp = planned
    robot = sc.load_robot()
    assert robot.nq == (6 if sc.name == "hextilt" else 5)
    tr = sp.trajectory
    assert sp.region.margins(tr.t, tr.xz).min() >= -1e-3
    rows = compare_controllers(sc, tr, controllers=("baseline", "mpc"),
                               conditions=(("free", "free", 1.0, {}),), duration=3.0)
    assert {r["controller"] for r in rows} == {"baseline", "mpc"}
    for r in rows:
        assert r["completed"], r["events"]
        assert r["rmse_m"] < 5e-3, (r["controller"], r["rmse_m"])


# ------------------------------------------------------------------ the scripts a user copies
ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted((ROOT / "examples").glob("*.py"))


def test_the_scripts_are_there():
    assert {p.stem for p in SCRIPTS} >= {"fly_published_urdf", "plan_and_export", "own_agent",
                                         "family_study"}


@pytest.mark.parametrize("script", SCRIPTS, ids=[p.stem for p in SCRIPTS])
def test_an_example_script_runs_from_an_empty_directory(script, tmp_path):
    import os
    import subprocess
    import sys

    env = {**os.environ, "UAVARM_CACHE": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, str(script), "--quick"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    text = out.stdout
    if script.stem == "fly_published_urdf":
        assert "completed" in text and "accuracy" in text
    elif script.stem == "plan_and_export":
        assert (tmp_path / "runs" / "mission" / "mission.plan").is_file()
        assert (tmp_path / "runs" / "mission" / "mission.waypoints").is_file()
    elif script.stem == "own_agent":
        assert "best gains" in text
    elif script.stem == "family_study":
        assert "mpc" in text and "baseline" in text


def _snippets() -> list[tuple[str, str]]:
    """Every ```python block of the docs and the README, with where it stands."""
    import re

    out = []
    for page in sorted([ROOT / "README.md", *(ROOT / "docs").rglob("*.md")]):
        if "reports" in page.parts:
            continue
        text = page.read_text(encoding="utf-8")
        for k, m in enumerate(re.finditer(r"```python\n(.*?)```", text, re.S)):
            out.append((f"{page.relative_to(ROOT)}#{k + 1}", m.group(1)))
    return out


SNIPPETS = _snippets()


def test_the_docs_have_snippets():
    assert any(name.startswith("docs/concepts/deep-rl.md") for name, _ in SNIPPETS)


@pytest.mark.parametrize("name, code", SNIPPETS, ids=[n for n, _ in SNIPPETS])
def test_a_docs_snippet_runs(name, code, tmp_path):
    """Each snippet runs as written, in a folder that holds the files it names (plan.csv: a
    planned base trajectory of the default scenario)."""
    import os
    import shutil
    import subprocess
    import sys

    shutil.copy(ROOT / "tests" / "data" / "default_plan.csv", tmp_path / "plan.csv")
    env = {**os.environ, "UAVARM_CACHE": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, f"{name}: {out.stderr[-2000:]}"
