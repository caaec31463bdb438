"""uavarm report: bad input exits 2 and writes nothing; a failed stage is named, the rest kept."""

from __future__ import annotations

import json

from uavarm.artifacts import write_manifest
from uavarm.cli import main

FAILING_PLAN = """
name = "noplan"
[target]
kind = "line"
points = [[0.0, 2.4], [2.0, 2.4]]
duration = 6.0
dt = 0.1
[planner]
iterations = 1
max_iterations = 1
attempts = 1
"""


def test_out_that_is_a_file_exits_2(tmp_path, capsys):
    f = tmp_path / "report"
    f.write_text("keep")
    assert main(["report", "--out", str(f), "--quick", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "is a file" in err
    assert f.read_text() == "keep"


def test_invalid_scenario_exits_2_before_any_work(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(FAILING_PLAN.replace("iterations = 1\nmax_iterations = 1", "time_limit = -1"))
    out = tmp_path / "out"
    assert main(["report", str(bad), "--out", str(out), "--quiet"]) == 2
    assert "time_limit = -1 must be > 0" in capsys.readouterr().err
    assert not out.exists()


def test_failed_stage_is_named_and_the_report_still_lands(tmp_path, capsys):
    scen = tmp_path / "noplan.toml"
    scen.write_text(FAILING_PLAN)
    out = tmp_path / "out"
    old = out / "index.md"
    out.mkdir()
    old.write_text("an older report")
    (out / "metrics.json").write_text("{}")
    write_manifest(out)  # what shows the folder is uavarm's
    assert main(["report", str(scen), "--out", str(out), "--quick", "--quiet", "--json"]) == 1
    captured = capsys.readouterr()
    metrics = json.loads(captured.out)
    assert set(metrics["failed"]) == {"plan", "train", "table1", "compare",
                                      "compare_three_joint", "instability", "videos"}
    assert "no exact solution" in metrics["failed"]["plan"]
    assert metrics["failed"]["train"] == "skipped: needs plan"
    assert "stage plan failed" in captured.err
    text = (out / "index.md").read_text()
    assert "**Incomplete: these stages failed**" in text and "an older report" not in text
    assert (out / "failed_plan.txt").exists() and (out / "metrics.json").exists()
