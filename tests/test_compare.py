"""RL vs MPC vs baseline on one base motion: the optimal controller tracks best."""

from __future__ import annotations

import numpy as np

from planners.trajectory import BaseTrajectory, VehicleLimits
from uavarm.experiments import COMPARE_CONDITIONS, compare_controllers, format_comparison
from uavarm.scenario import load_scenario


def test_mpc_beats_rl_on_a_prescribed_base_and_rows_are_complete():
    sc = load_scenario()
    target = sc.build_target()
    tw = np.linspace(target.t[0], target.t[-1], 6)
    base = BaseTrajectory.from_waypoints(tw, target.position_at(tw) + (0.0, -0.6),
                                         VehicleLimits(2.0, 30.0, 0.6, 2.0), check=False,
                                         v_start=target.v[0], v_end=target.v[-1])
    rows = compare_controllers(sc, base, conditions=COMPARE_CONDITIONS[:1], episodes=1500,
                               duration=2.0)
    by = {r["controller"]: r for r in rows}
    assert set(by) == {"rl", "mpc", "baseline", "dp optimum (grid)"}
    for name in ("rl", "mpc", "baseline"):
        r = by[name]
        assert r["completed"] and r["step_ms"] > 0 and r["setup_s"] >= 0
        assert r["max_abs_tau_Nm"] <= 6.0 + 1e-9
    assert by["mpc"]["rmse_m"] < by["baseline"]["rmse_m"] < by["rl"]["rmse_m"]
    assert by["mpc"]["rmse_m"] <= 0.002
    table = format_comparison([{"variant": "quadrotor_2link", "rows": rows, "error": None}])
    assert table.count("\n") == 5 and "dp optimum (grid)" in table


def test_a_variant_that_cannot_plan_flies_the_scenarios_plan(monkeypatch):
    """The heavy variant's feasible region is empty on the default task (its weight exceeds the
    rotors' moment budget): the comparison flies it on the default robot's plan and says so."""
    from pathlib import Path

    import uavarm.experiments as ex

    flown = []
    monkeypatch.setattr(ex, "compare_controllers",
                        lambda sc, base, **kw: flown.append((sc.robot, base)) or [])
    sc = load_scenario()
    urdf = Path(__file__).resolve().parents[1] / "urdf" / "quadrotor_2link_heavy.urdf"
    res = ex.compare_cell(ex.CompareCell(sc, str(urdf), sc.seed, 10, 1.0)).result
    assert res["error"] is None and res["base"].startswith("the quadrotor_2link plan")
    assert "region" in res["base"] and len(flown) == 1
    assert "flies the quadrotor_2link plan" in format_comparison([res])


def test_compare_refuses_a_urdf_that_does_not_load_before_any_cell(tmp_path, capsys):
    """A robot given with --urdf that does not load is bad input: one line, exit 2, as in
    every other verb (a variant that fails during the study is a row of its own, exit 1)."""
    from uavarm.cli import main

    bad = tmp_path / "broken.urdf"
    bad.write_text("<robot name='x'><link name='body'/></robot>")
    assert main(["compare", "--urdf", str(bad), "--workers", "1", "--quiet"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1 and "broken.urdf" in err


def test_each_shipped_variant_has_its_task():
    """The task of a variant in `uavarm compare`: the embedded scenario made for it, else the
    default scenario with the variant as its robot."""
    from uavarm.scenario import embedded_scenarios, scenario_for_robot

    own = {load_scenario(p).robot: load_scenario(p).name for p in embedded_scenarios().values()}
    for name in ("quadrotor_2link", "quadrotor_3link", "quadrotor_2link_heavy"):
        sc = scenario_for_robot(name)
        assert sc.robot == name
        assert sc.name == own.get(name, "default")


def test_the_finest_bins_that_fit_are_the_ones_the_budget_error_names():
    """compare's fallback for a table that does not fit: the bins the refusal suggests, and
    one more bin does not fit."""
    from uavarm.control.qlearning.mdp import GIB, bins_that_fit, table_sizes

    best = bins_that_fit(3, 201, 2.0)
    assert best == 31  # the message of a 3-joint arm at 51 bins says "at most 31 bins"
    for part in ("total_bytes", "learner_run_bytes", "dp_run_bytes"):
        assert getattr(table_sizes(3, best, 201), part) <= 2 * GIB
    assert any(getattr(table_sizes(3, best + 1, 201), part) > 2 * GIB
               for part in ("total_bytes", "learner_run_bytes", "dp_run_bytes"))
    assert bins_that_fit(2, 201, 2.0) > 51  # two joints: the default fits


def test_compare_flies_the_robot_a_scenario_names_and_a_short_task_quick(tmp_path, capsys):
    """A scenario that names its robot is compared on that robot alone (not every shipped
    variant), and --quick on a task shorter than its 3 s runs the whole task."""
    import json

    from uavarm.cli import main

    sc = tmp_path / "short.toml"
    sc.write_text('name = "short"\nrobot = "quadrotor_2link"\n[target]\nkind = "line"\n'
                  'points = [[0.0, 2.4], [0.4, 2.5]]\nduration = 2.0\ndt = 0.05\n')
    assert main(["compare", str(sc), "--quick", "--workers", "1", "--quiet", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    rows = out["results"] if isinstance(out, dict) else out
    assert {r["variant"] for r in rows} == {"quadrotor_2link"}
    assert all(not r["error"] for r in rows)
