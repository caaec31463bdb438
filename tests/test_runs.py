"""Runs you can keep: the plan cache, a run's files, and the video made from them."""

from __future__ import annotations

import json
import re
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from uavarm import plan_cache
from uavarm.animate import animate, ffmpeg_exe, load_run, snapshot_at
from uavarm.artifacts import run_columns, run_meta, write_run
from uavarm.cli import main
from uavarm.errors import AnimationError
from uavarm.experiments import track_scenario
from uavarm.scenario import load_scenario

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(None)


@pytest.fixture(scope="module")
def short_run(scenario, stored_plan, tmp_path_factory):
    """A 1.5 s baseline run on the stored plan, written as ``track --out`` writes it."""
    res = track_scenario(scenario, stored_plan, controller="baseline")
    sim = res.sim
    short = replace(sim, t=sim.t[:301], base=sim.base[:301], base_estimate=sim.base_estimate[:301],
                    base_plan=sim.base_plan[:301], q=sim.q[:301], v=sim.v[:301],
                    tau_arm=sim.tau_arm[:301], thrusts=sim.thrusts[:301], wind=sim.wind[:301],
                    ee=sim.ee[:301], target=sim.target[:301])
    out = tmp_path_factory.mktemp("run") / "run"
    write_run(out, {"run": (short, run_meta(scenario, short, controller="baseline"))})
    return short, out


def test_plan_key_follows_what_the_plan_depends_on(scenario, default_robot):
    k = plan_cache.plan_key(scenario, default_robot)
    assert k == plan_cache.plan_key(scenario, default_robot)
    assert k == plan_cache.plan_key(scenario, default_robot, seed=scenario.seed)  # the default
    assert k != plan_cache.plan_key(scenario, default_robot, seed=scenario.seed + 1)
    assert k != plan_cache.plan_key(scenario, default_robot, algorithm="RRTConnect")
    moved = replace(scenario.obstacles[0], center=(9.0, 9.0))
    assert k != plan_cache.plan_key(replace(scenario, obstacles=(moved,)), default_robot)
    # what the plan does not read leaves the key alone
    assert k == plan_cache.plan_key(replace(scenario, description="other"), default_robot)
    heavy = load_scenario(None)
    heavy = replace(heavy, robot="quadrotor_2link_heavy")
    assert k != plan_cache.plan_key(heavy, heavy.load_robot())


def test_a_cached_plan_is_reused_until_replan(scenario, default_robot, stored_plan, tmp_path,
                                              monkeypatch):
    calls = []

    class Fake:
        trajectory = stored_plan

    def fake_plan(*a, **k):
        calls.append(1)
        return Fake()

    monkeypatch.setattr("uavarm.planning.plan_scenario", fake_plan)
    a, hit_a = plan_cache.planned_trajectory(scenario, default_robot, folder=tmp_path)
    b, hit_b = plan_cache.planned_trajectory(scenario, default_robot, folder=tmp_path)
    c, hit_c = plan_cache.planned_trajectory(scenario, default_robot, folder=tmp_path,
                                             replan=True)
    assert (hit_a, hit_b, hit_c) == (False, True, False) and len(calls) == 2
    for f in ("t", "x", "z", "pitch", "xd", "zdd"):  # bit for bit through the CSV
        assert np.array_equal(getattr(b, f), getattr(stored_plan, f))
    # an unreadable entry is planned again
    next(tmp_path.glob("*.csv")).write_text("garbage\n")
    _, hit = plan_cache.planned_trajectory(scenario, default_robot, folder=tmp_path)
    assert not hit and len(calls) == 3


def test_run_files_round_trip(short_run, default_robot):
    sim, out = short_run
    run = load_run(out)
    assert run.path == out / "run.csv"
    header = (out / "run.csv").read_text().splitlines()[0].split(",")
    assert header == run_columns(default_robot.n_arm)
    np.testing.assert_allclose(run.q, sim.q, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(run.thrusts, sim.thrusts, rtol=1e-8)
    meta = json.loads((out / "run.json").read_text())
    assert meta["completed"] is True and meta["figures"]["events"] == []
    assert (out / "run_events.csv").read_text() == "t_s,kind,detail\n"


def test_frames_are_the_recorded_states(short_run):
    """The frame at t draws the last recorded sample at or before t."""
    from uavarm.animate import scene_of

    sim, out = short_run
    run = load_run(out)
    scene = scene_of(run)
    snap = snapshot_at(run, scene, 0.5 + 1e-4)
    k = int(np.searchsorted(run.t, 0.5 + 1e-4, side="right")) - 1
    assert snap.t == 0.5 + 1e-4 and np.array_equal(snap.q, run.q[k])
    assert np.array_equal(snap.thrusts, run.thrusts[k])
    assert snap.ee_trail[-1].tolist() == run.ee[k].tolist()
    # after the run's end the vehicle holds its last state while the clock goes on
    late = snapshot_at(run, scene, 9.0)
    assert late.t == 9.0 and np.array_equal(late.q, run.q[-1])


def test_video_is_h264_of_the_runs_length(short_run, tmp_path):
    _, out = short_run
    video = tmp_path / "v.mp4"
    info = animate([out], video, fps=10, width=160, height=120)
    assert info.frames == 16 and video.stat().st_size == info.bytes > 0
    assert info.poster.is_file()
    probe = subprocess.run([ffmpeg_exe(), "-hide_banner", "-i", str(video)],
                           capture_output=True, text=True).stderr
    assert "Video: h264" in probe and "160x120" in probe
    h, m, s = re.search(r"Duration: (\d+):(\d+):([\d.]+)", probe).groups()
    assert abs(float(s) - 1.6) < 0.15
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.mp4", "v.png"]


def test_a_failed_encoding_leaves_no_video(short_run, tmp_path):
    _, out = short_run

    def boom(k, n):
        if k == 3:
            raise RuntimeError("stop here")

    with pytest.raises(AnimationError, match="encoding failed"):
        animate([out], tmp_path / "v.mp4", fps=10, width=160, height=120, poster=False,
                progress=boom)
    assert list(tmp_path.iterdir()) == []


def test_bad_runs_are_one_line_and_exit_2(short_run, tmp_path, capsys):
    _, out = short_run
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,x_m\n0,1\n")
    assert main(["animate", str(bad)]) == 2
    assert "missing column(s) z_m" in capsys.readouterr().err
    assert main(["animate", str(tmp_path / "none")]) == 2
    assert "no such file or folder" in capsys.readouterr().err
    assert main(["animate", str(out), "--out", str(tmp_path / "x.gif")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and ".mp4" in err
    assert main(["animate", str(out), "--out", str(tmp_path / "no" / "x.mp4")]) == 2
    assert "cannot write" in capsys.readouterr().err


def test_a_missing_encoder_is_one_line_and_no_file(short_run, tmp_path, capsys, monkeypatch):
    import imageio_ffmpeg

    def gone():
        raise RuntimeError("No ffmpeg exe could be found")

    _, out = short_run
    monkeypatch.setattr(imageio_ffmpeg, "get_ffmpeg_exe", gone)
    assert main(["animate", str(out), "--out", str(tmp_path / "v.mp4")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no video encoder" in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.smoke
def test_track_out_writes_the_run(tmp_path, capsys):
    out = tmp_path / "trk"
    code = main(["track", "--controller", "baseline", "--base-trajectory",
                 str(DATA / "default_plan.csv"), "--out", str(out), "--quiet", "--json"])
    assert code == 0
    printed = json.loads(capsys.readouterr().out)
    meta = json.loads((out / "run.json").read_text())
    assert meta["figures"]["rmse_m"] == printed["rmse_m"]
    run = load_run(out)
    assert run.t[-1] == pytest.approx(printed["simulated_s"] + run.t[0])
    # a folder uavarm did not write is refused before any work
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    assert main(["track", "--controller", "baseline", "--base-trajectory",
                 str(DATA / "default_plan.csv"), "--out", str(mine), "--quiet"]) == 2
    assert (mine / "notes.txt").read_text() == "keep"


def test_an_mpc_runs_video_label_names_the_controller_not_its_solver_figures(tmp_path,
                                                                             capsys):
    """A track run's JSON holds the MPC's solver figures under "controller" (a dict); the
    video's label is the controller's name."""
    from uavarm.cli import main

    out = tmp_path / "mpc"
    assert main(["track", "--controller", "mpc", "--base-trajectory",
                 str(Path(__file__).parent / "data" / "default_plan.csv"), "--out", str(out),
                 "--quiet"]) == 0
    capsys.readouterr()
    run = load_run(out / "run.csv")
    assert isinstance(run.meta.get("controller"), dict)  # the solver's figures
    assert run.label == "mpc"
