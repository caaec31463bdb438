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
