"""The study runner (uavarm.studies): the same numbers on the local pool and on Ray, nothing lost
when a worker dies or the study is interrupted, and one line for every bad input.

The Ray tests run against a real Ray instance on loopback (2 CPUs), started once for the module;
the cells are real ones: runs of Table I (``uavarm sweep``) and a variant family of ``compare``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from planners.trajectory import BaseTrajectory
from uavarm.cli import main
from uavarm.control.qlearning.sweep import run_sweep
from uavarm.scenario import load_scenario
from uavarm.studies import Cell, Study, StudyError, run_study
from uavarm.studies.family import FamilyError, load_family

ROOT = Path(__file__).resolve().parents[1]
PLAN = ROOT / "tests" / "data" / "default_plan.csv"


def _as_json(value):
    """``value`` as a JSON output of the CLI or a study directory has it (9 significant
    digits)."""
    from uavarm.artifacts import dumps

    return json.loads(dumps({"v": value}))["v"]


def _rows(result) -> list[dict]:
    """Table I's rows without their wall times (the only figures a backend may change)."""
    rows = [dict(r) for r in result.as_dict()["rows"]]
    for r in rows:
        r.pop("train_seconds_mean")
    return rows


#: The small Table I every test here runs: our mode, 1 seed, 1500 episodes (8 cells, 3 MDPs).
SWEEP = {"seeds": 1, "episodes": 1500, "modes": ("ours",)}
SWEEP_ARGS = ["--mode", "ours", "--seeds", "1", "--episodes", "1500"]
CELLS = 8


def _sweep(**kw):
    sc, base = load_scenario(), BaseTrajectory.from_csv(PLAN)
    return run_sweep(sc, base, **{**SWEEP, "workers": 2, **kw})


@pytest.fixture(scope="module")
def local_table() -> list[dict]:
    """Table I of SWEEP on the local pool (2 processes): the reference of the module."""
    return _rows(_sweep())


def half(x: float) -> dict:
    return {"half": x / 2}


def refuse_three(x: float) -> dict:
    if x == 3:
        raise ValueError(f"three is refused, got {x}")
    return {"x": x}


def _probe(fn, n: int = 5, kind: str = "probe") -> Study:
    return Study(kind, {"n": n}, tuple(Cell(f"c{i}", fn, (float(i),), {"x": i})
                                       for i in range(n)))


@pytest.fixture(scope="module")
def ray_cluster():
    """A Ray instance on loopback for the module: its GCS address."""
    ray = pytest.importorskip("ray", reason="the extra ray (uv sync --extra ray)")
    from uavarm.studies.runner import quiet_uv_hook

    quiet_uv_hook()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    try:
        yield ray.get_runtime_context().gcs_address
    finally:
        ray.shutdown()


# ------------------------------------------------------------------- the runner itself
def test_a_failed_cell_is_reported_with_its_inputs_and_the_study_goes_on(tmp_path):
    said = []
    res = run_study(_probe(refuse_three), workers=1, out=tmp_path / "s", say=said.append)
    assert sorted(res.results) == ["c0", "c1", "c2", "c4"] and not res.complete
    assert len(said) == 1 and '"x":3' in said[0] and "three is refused" in said[0]
    failures = json.loads((tmp_path / "s" / "failures.json").read_text())
    assert failures == [{"key": "c3", "inputs": {"x": 3},
                         "error": "ValueError: three is refused, got 3.0"}]


def test_resume_runs_only_the_missing_cells_and_gives_the_same_results(tmp_path):
    out = tmp_path / "s"
    first = run_study(_probe(half), workers=1, out=out)
    (out / "cells" / "c2.json").unlink()
    again = run_study(_probe(half), workers=1, out=out, resume=True)
    assert again.resumed == 4 and again.results == first.results
    assert list(again.results) == [f"c{i}" for i in range(5)]  # the study's order


def test_a_directory_of_another_study_is_refused_and_left_as_it_is(tmp_path):
    out = tmp_path / "s"
    run_study(_probe(half), workers=1, out=out)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(StudyError, match="another study"):
        run_study(_probe(half, n=4), workers=1, out=out, resume=True)
    with pytest.raises(StudyError, match="--resume"):
        run_study(_probe(half), workers=1, out=out)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("mine")
    with pytest.raises(StudyError, match="not a uavarm study"):
        run_study(_probe(half), workers=1, out=tmp_path / "mine")
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_a_cell_file_of_another_study_is_not_taken(tmp_path):
    """A cell file whose digest is not the study's (copied in by hand) is run again."""
    out = tmp_path / "s"
    run_study(_probe(half), workers=1, out=out)
    cell = out / "cells" / "c1.json"
    data = json.loads(cell.read_text())
    cell.write_text(json.dumps({**data, "digest": "0" * 64, "result": {"half": 99.0}}))
    res = run_study(_probe(half), workers=1, out=out, resume=True)
    assert res.resumed == 4 and res.results["c1"] == {"half": 0.5}


def test_bad_backends_and_addresses_are_refused_before_any_cell():
    with pytest.raises(StudyError, match="backend must be"):
        run_study(_probe(half), backend="dask")
    with pytest.raises(StudyError, match="needs --backend ray"):
        run_study(_probe(half), address="127.0.0.1:6379")
    import importlib.util

    if importlib.util.find_spec("ray") is None:  # the default install: the extra comes first
        with pytest.raises(StudyError, match="needs the extra ray"):
            run_study(_probe(half), backend="ray", address="nowhere")
    else:
        with pytest.raises(StudyError, match="HOST:PORT"):
            run_study(_probe(half), backend="ray", address="nowhere")


def test_a_local_study_is_bitwise_the_same_with_one_or_two_workers(local_table):
    assert _rows(_sweep(workers=1)) == local_table


# ------------------------------------------------------------------- the CLI
def test_ray_without_the_extra_is_one_line(monkeypatch, capsys):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "ray" else real(name, *a))
    assert main(["sweep", "--base", str(PLAN), "--backend", "ray", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "uv sync --extra ray" in err[0]


def test_an_unreachable_address_is_one_line_within_seconds(capsys):
    pytest.importorskip("ray", reason="the extra ray (uv sync --extra ray)")
    began = time.perf_counter()
    # TEST-NET-1 (RFC 5737): routed nowhere, so the connection times out rather than refuses
    assert main(["sweep", "--base", str(PLAN), "--backend", "ray", "--address",
                 "192.0.2.1:6379", "--quiet"]) == 2
    assert time.perf_counter() - began < 15
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "192.0.2.1:6379" in err[0] and "ray start --head" in err[0]


@pytest.mark.parametrize("argv, says", [
    (["sweep", "--resume"], "--resume needs --out"),
    (["compare", "--address", "127.0.0.1:1"], "needs --backend ray"),
])
def test_study_options_that_do_not_fit_are_one_line(argv, says, capsys):
    assert main(argv + ["--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0]


def test_an_interrupted_sweep_resumes_to_the_table_of_an_uninterrupted_one(tmp_path,
                                                                            local_table):
    """SIGINT to `uavarm sweep --out DIR` mid-study: exit 130, the finished cells kept; the
    same command with --resume runs the rest and prints the uninterrupted run's table."""
    out = tmp_path / "study"
    argv = [sys.executable, "-m", "uavarm.cli", "sweep", "--base", str(PLAN), *SWEEP_ARGS,
            "--workers", "2", "--json", "--out", str(out)]
    # SIGINT as a terminal gives it, whatever this process inherited: a shell without job
    # control starts background commands with SIGINT ignored, and a child inherits that
    child = subprocess.Popen(argv, cwd=tmp_path, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.time() + 240
        while time.time() < deadline and child.poll() is None:
            if len(list((out / "cells").glob("*.json"))) >= 3:
                break
            time.sleep(0.05)
        assert child.poll() is None, child.communicate()
        child.send_signal(signal.SIGINT)
        _, err = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    kept = len(list((out / "cells").glob("*.json")))
    assert child.returncode == 130, err
    assert "--resume" in err.strip().splitlines()[-1]
    assert 3 <= kept < CELLS
    done = subprocess.run(argv + ["--resume"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    resumed = json.loads(done.stdout)["rows"]
    for r in resumed:
        r.pop("train_seconds_mean")
    assert resumed == _as_json(local_table)
    assert len(list((out / "cells").glob("*.json"))) == CELLS
    assert json.loads((out / "table.json").read_text())["rows"][0]["cell"] == "baseline"


def test_family_specs_with_unknown_keys_or_empty_ranges_are_one_line(tmp_path, capsys):
    cases = {
        'colour = "red"\n[grid]\nmass_scale = [1.0]\n': "unknown key 'colour'",
        '[grid]\nwingspan = [1.0]\n': "unknown grid key 'wingspan'",
        '[grid]\nmass_scale = []\n': "grid.mass_scale must be a non-empty list",
        '[grid]\n': "[grid] must give at least one parameter",
        '[grid]\nmount = ["sideways"]\n': "'above' or 'below'",
        '[grid]\nmass_scale = [1.0, 1.0]\n': "repeats a value",
        'conditions = ["windy"]\n[grid]\nmass_scale = [1.0]\n': "conditions must be",
        'from = "blimp"\n[grid]\nmass_scale = [1.0]\n': "not a shipped variant",
        'name = "../up"\n[grid]\nmass_scale = [1.0]\n': "name must be",
        '[grid]\nmass_scale = [-1.0]\n': "grid point mass_scale=-1",
        '[grid\n': "not a TOML file",
    }
    for k, (text, says) in enumerate(cases.items()):
        spec = tmp_path / f"f{k}.toml"
        spec.write_text(text)
        if "grid point" in says:  # refused when the variants are built, before any cell
            with pytest.raises(FamilyError, match="grid point"):
                load_family(spec).members()
        assert main(["compare", "--family", str(spec), "--quiet",
                     "--out", str(tmp_path / f"o{k}")]) == 2, text
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and says in err[0] and str(spec) in err[0], (text, err)
        assert not (tmp_path / f"o{k}").exists()


def test_a_family_is_the_product_of_its_ranges_and_names_are_safe(tmp_path):
    spec = tmp_path / "arms.toml"
    spec.write_text('[grid]\nlength_scale = [0.8, 1.0]\nmass_scale = [0.5, 1.0, 1.5]\n'
                    'mount = ["above", "below"]\n')
    members = load_family(spec).members()
    assert len(members) == 12 and len({m.name for m in members}) == 12
    below = next(m for m in members if m.point == {"length_scale": 0.8, "mass_scale": 1.5,
                                                   "mount": "below"})
    assert below.name == "arms_length_scale0.8_mass_scale1.5_below"
    from uavarm.model import AerialManipulator

    robot = AerialManipulator.from_xml(below.urdf_text, source=below.name)
    assert robot.reach == pytest.approx(0.8 * 0.9)


# ------------------------------------------------------------------- on Ray
def test_a_study_gives_the_same_numbers_on_ray_as_on_the_local_pool(ray_cluster, local_table):
    assert _rows(_sweep(backend="ray")) == local_table


def _ray_cell_pids() -> list[int]:
    """Ray worker processes running a study cell now (their title is ``ray::execute``)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes()
            except OSError:
                continue
            if cmd.startswith(b"ray::execute"):
                pids.append(int(d.name))
    return pids


def test_a_killed_ray_worker_is_retried_and_every_cell_is_kept_once(ray_cluster, tmp_path,
                                                                    local_table):
    """SIGKILL a Ray worker in the middle of a cell: Ray runs the cell again, the study
    completes with every cell in its directory once, and the numbers are the local pool's."""
    killed = []

    def killer():
        deadline = time.time() + 120
        while time.time() < deadline and not killed:
            pids = _ray_cell_pids()
            if pids:
                time.sleep(0.3)  # well inside the cell
                try:
                    os.kill(pids[0], signal.SIGKILL)
                    killed.append(pids[0])
                except ProcessLookupError:
                    pass
            time.sleep(0.05)

    thread = threading.Thread(target=killer, daemon=True)
    thread.start()
    out = tmp_path / "study"
    result = _sweep(backend="ray", out=out)
    thread.join(timeout=5)
    assert killed, "no Ray worker ran a cell"
    keys = json.loads((out / "study.json").read_text())["cells"]
    assert len(keys) == CELLS and len(set(keys)) == CELLS
    assert sorted(p.stem for p in (out / "cells").glob("*.json")) == sorted(keys)
    assert not (out / "failures.json").exists()
    assert _rows(result) == local_table


def test_the_cli_joins_a_cluster_by_address_and_prints_the_local_table(ray_cluster,
                                                                      local_table):
    argv = ["sweep", "--base", str(PLAN), *SWEEP_ARGS, "--json", "--quiet"]
    remote = subprocess.run([sys.executable, "-m", "uavarm.cli", *argv, "--backend", "ray",
                             "--address", ray_cluster], capture_output=True, text=True,
                            timeout=300, env=dict(os.environ, RAY_ENABLE_UV_RUN_RUNTIME_ENV="0"))
    assert remote.returncode == 0, remote.stderr
    rows = json.loads(remote.stdout)["rows"]
    for r in rows:
        r.pop("train_seconds_mean")
    assert rows == _as_json(local_table)


def test_a_family_member_equal_to_a_shipped_variant_gives_its_figures_on_ray(ray_cluster,
                                                                            tmp_path):
    """A family of one: the default variant's own parameters. On Ray, its compare rows equal
    those of the shipped quadrotor_2link compared on the local backend."""
    from uavarm.experiments import CompareCell, run_compare_cells

    spec = tmp_path / "one.toml"
    spec.write_text('conditions = ["prescribed"]\n[grid]\nmass_scale = [1.0]\n')
    out = tmp_path / "fam"
    assert main(["compare", "--family", str(spec), "--quick", "--backend", "ray", "--out",
                 str(out), "--quiet", "--json"]) == 0
    fam = json.loads((out / "family.json").read_text())
    sc = load_scenario()
    shipped = run_compare_cells(
        [CompareCell(sc, str(ROOT / "urdf" / "quadrotor_2link.urdf"), sc.seed, 1500, 3.0,
                     conditions=("prescribed",))], workers=1)[0]
    ours = {r["controller"]: r for r in fam["rows"]}
    for r in shipped["rows"]:
        if r["condition"] == "prescribed" and r["controller"] in ours:
            assert ours[r["controller"]]["accuracy_pct"] == _as_json(r["accuracy_pct"])
            assert ours[r["controller"]]["rmse_m"] == _as_json(r["rmse_m"])
    assert set(ours) == {"rl", "mpc", "baseline"}
    assert (out / "family.png").stat().st_size > 10_000
    assert (out / "urdf" / "one_mass_scale1.urdf").is_file()


def test_the_full_report_shows_the_family_and_the_default_one_does_not(tmp_path, monkeypatch):
    """The report's family stage (``--full`` only), on a family of two made for the test."""
    import uavarm.report as rp

    assert "family" in rp.FULL_ONLY and "family" in rp.STAGES
    spec = tmp_path / "two.toml"
    spec.write_text('conditions = ["prescribed", "free"]\n[grid]\nmass_scale = [0.5]\n')
    monkeypatch.setattr(rp, "FAMILY", str(spec))
    (tmp_path / "r").mkdir()
    w = rp._Writer(tmp_path / "r", load_scenario())
    ctx: dict = {"metrics": {}}
    rp._stage_family(w, ctx, rp.ReportOptions(quick=True))
    rows = ctx["metrics"]["family"]["rows"]
    assert {r["variant"] for r in rows} == {"two_mass_scale0.5"}
    assert {(r["condition"], r["controller"]) for r in rows} == {
        (c, k) for c in ("prescribed", "free") for k in ("rl", "mpc", "baseline")}
    assert all(r["accuracy_pct"] > 99 for r in rows if r["controller"] == "mpc")
    assert "## 7. A family of arms" in "".join(w.sections)
    assert (tmp_path / "r" / "family.png").stat().st_size > 10_000
    assert (tmp_path / "r" / "family.csv").read_text().count("\n") == len(rows) + 1


def _alive(pid: int) -> bool:
    """The process runs (a zombie, exited but not yet reaped, does not count)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    except (OSError, IndexError):
        return False


def test_a_killed_parent_leaves_no_isolated_planning_process_behind():
    """A process that holds an isolated planning process (``isolate=True``, or a local study's
    worker, both started with :func:`exit_with_parent`) is SIGKILLed: the child ends within
    seconds instead of waiting for work for ever."""
    code = ("import multiprocessing as mp, os, time\n"
            "from concurrent.futures import ProcessPoolExecutor\n"
            "from planners.ompl_planner import exit_with_parent\n"
            "if __name__ == '__main__':\n"
            "    pool = ProcessPoolExecutor(1, mp_context=mp.get_context('spawn'),\n"
            "                               initializer=exit_with_parent,\n"
            "                               initargs=(os.getpid(),))\n"
            "    pool.submit(os.getpid).result()\n"
            "    kids = [c.pid for c in mp.active_children()]\n"
            "    print(' '.join(map(str, kids)), flush=True)\n"
            "    time.sleep(120)\n")
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        kids = [int(p) for p in child.stdout.readline().split()]
        assert len(kids) >= 1 and all(_alive(k) for k in kids)
    finally:
        child.kill()
        child.wait()
    deadline = time.time() + 15
    while time.time() < deadline and any(_alive(k) for k in kids):
        time.sleep(0.2)
    assert not any(_alive(k) for k in kids), [k for k in kids if _alive(k)]
