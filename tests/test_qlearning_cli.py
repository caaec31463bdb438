"""uavarm train / sweep: outputs, JSON keys, resume through files, and bad input (exit 2, one
line, no checkpoint touched)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from planners.trajectory import BaseTrajectory, VehicleLimits
from uavarm.artifacts import write_manifest
from uavarm.cli import main

SCENARIO = """
name = "tiny"
[target]
kind = "line"
points = [[0.0, 2.4], [0.4, 2.5]]
duration = 1.0
dt = 0.05
[learning]
episodes = 300
bins = 15
rollout_substeps = 5
"""
KEYS = ("episodes", "train_seconds", "updates_per_second", "rmse_m", "ade_m", "accuracy_pct",
        "avg_reward", "dp_rmse_m", "dp_avg_reward", "initial_q", "gap_to_dp_pct",
        "episodes_to_1pct")


@pytest.fixture()
def task(tmp_path, default_robot):
    sc = tmp_path / "tiny.toml"
    sc.write_text(SCENARIO)
    veh = VehicleLimits(mass=default_robot.total_mass, max_thrust=30.0, pitch_limit=0.6,
                        max_speed=2.0)
    base = BaseTrajectory.from_waypoints([0.0, 1.0], [[-0.2, 1.65], [0.2, 1.75]], veh,
                                         check=False)
    csv = tmp_path / "base.csv"
    base.to_csv(csv)
    return str(sc), str(csv), tmp_path


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.smoke
def test_train_writes_outputs_and_json(task, capsys):
    sc, csv, tmp = task
    code, out, _ = run(capsys, "train", sc, "--base", csv, "--out", str(tmp / "o"), "--json",
                       "--seed", "3")
    assert code == 0
    fig = json.loads(out)
    assert all(k in fig for k in KEYS) and fig["episodes"] == 300
    assert fig["return_gap_pct"] >= -1e-9 and fig["dp_return"] >= fig["return"] - 1e-9
    assert set(fig["dynamics"]) == {"open_loop", "tracked"}
    assert fig["initial_q"] == "zero" and fig["gap_to_dp_pct"] == fig["return_gap_pct"]
    n1 = fig["episodes_to_1pct"]
    assert n1 is None or (isinstance(n1, int) and 0 <= n1 <= 300)
    curve = fig["learning_curve"]
    assert fig["eval_every"] == 3 and curve["episode"] == list(range(0, 301, 3))
    assert curve["greedy_return"][-1] == pytest.approx(fig["return"])
    # a run that cannot get within 1 % says null
    code, out, _ = run(capsys, "train", sc, "--base", csv, "--out", str(tmp / "p"), "--json",
                       "--paper", "--episodes", "2", "--eval-every", "1")
    short = json.loads(out)
    assert code == 0 and short["episodes_to_1pct"] is None and short["gap_to_dp_pct"] > 1.0
    assert short["learning_curve"]["episode"] == [0, 1, 2]
    rows = (tmp / "o" / "rollout.csv").read_text().splitlines()
    assert rows[0] == "t,q_shoulder,q_elbow,tau_shoulder,tau_elbow,ee_x,ee_z,target_x,target_z"
    assert len(rows) == 1 + 21
    with np.load(tmp / "o" / "qtable.npz") as z:
        assert z["q"].shape == (20, 225, 9)
    assert json.loads((tmp / "o" / "figures.json").read_text())["rmse_m"] == fig["rmse_m"]


def test_resume_through_files_equals_one_run(task, capsys):
    sc, csv, tmp = task
    common = ("train", sc, "--base", csv, "--json", "--episodes", "300")
    assert run(capsys, *common, "--out", str(tmp / "full"))[0] == 0
    ck = tmp / "part" / "checkpoint.npz"
    # a first run stopped after 100 episodes: its checkpoint, resumed to 300
    from uavarm.control.qlearning import LearnSettings, MdpSpec, build_mdp, train
    from uavarm.control.qlearning.files import save_checkpoint
    from uavarm.scenario import load_scenario

    scenario = load_scenario(sc)
    mdp = build_mdp(scenario.load_robot(), scenario.build_target(),
                    BaseTrajectory.from_csv(csv), MdpSpec.from_spec(scenario.learning))
    part = train(mdp, LearnSettings.from_spec(scenario.learning), 0, stop_after=100)
    ck.parent.mkdir()
    save_checkpoint(ck, part.state)
    write_manifest(ck.parent)  # the folder of that first run
    assert run(capsys, *common, "--out", str(tmp / "part"), "--resume")[0] == 0
    with np.load(tmp / "full" / "qtable.npz") as a, np.load(tmp / "part" / "qtable.npz") as b:
        assert np.array_equal(a["q"], b["q"])


@pytest.mark.parametrize("flags, pattern", [
    (("--episodes", "0"), r"--episodes: must be an integer in \[1, "),
    (("--learning-rate", "1.5"), r"learning rate must be in \(0, 1\]"),
    (("--learning-rate", "0"), r"learning rate must be in \(0, 1\]"),
    (("--discount", "1.2"), r"discount must be in \[0, 1\]"),
    (("--bins", "1"), "bins must be an integer >= 2"),
    (("--resume",), "no such checkpoint"),
    (("--eval-every", "0"), r"--eval-every: must be an integer in \[1, "),
    (("--eval-every", "-4"), r"--eval-every: must be an integer in \[1, "),
    (("--eval-every", "2.5"), r"--eval-every: '2.5' is not an integer"),
    (("--initial-q", "warm"), r"--initial-q: invalid choice: 'warm'"),
])
def test_bad_input_exits_2_with_one_line(task, capsys, flags, pattern):
    import re

    sc, csv, tmp = task
    code, out, err = run(capsys, "train", sc, "--base", csv, "--out", str(tmp / "o"), *flags)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and re.search(pattern, err), err
    assert not (tmp / "o" / "checkpoint.npz").exists()


def test_corrupt_or_mismatched_checkpoint_is_not_overwritten(task, capsys):
    sc, csv, tmp = task
    out_dir = tmp / "o"
    out_dir.mkdir()
    ck = out_dir / "checkpoint.npz"
    ck.write_bytes(b"not a zip file")
    write_manifest(out_dir)  # as if a training of ours had left it
    code, _, err = run(capsys, "train", sc, "--base", csv, "--out", str(out_dir), "--resume",
                       "--checkpoint-every", "50")
    assert code == 2 and "corrupt or not a checkpoint" in err
    assert ck.read_bytes() == b"not a zip file"
    # a valid checkpoint of another seed
    from uavarm.control.qlearning import LearnSettings, MdpSpec, build_mdp, train
    from uavarm.control.qlearning.files import save_checkpoint
    from uavarm.scenario import load_scenario

    scenario = load_scenario(sc)
    mdp = build_mdp(scenario.load_robot(), scenario.build_target(),
                    BaseTrajectory.from_csv(csv), MdpSpec.from_spec(scenario.learning))
    save_checkpoint(ck, train(mdp, LearnSettings.from_spec(scenario.learning), 9,
                              stop_after=50).state)
    before = ck.read_bytes()
    for flags, pattern in ((("--seed", "1"), "written with seed 9, this run has 1"),
                           (("--seed", "9", "--bins", "13"), "written for another MDP"),
                           (("--seed", "9", "--learning-rate", "0.3"),
                            "written with learning_rate = 1.0")):
        code, _, err = run(capsys, "train", sc, "--base", csv, "--out", str(out_dir),
                           "--resume", "--checkpoint-every", "50", *flags)
        assert code == 2 and pattern in err, err
        assert ck.read_bytes() == before
    # without --resume an existing checkpoint is refused too
    code, _, err = run(capsys, "train", sc, "--base", csv, "--out", str(out_dir))
    assert code == 2 and "pass --resume" in err and ck.read_bytes() == before


def test_unreachable_target_exits_2(task, capsys, tmp_path):
    _, csv, _ = task
    far = tmp_path / "far.toml"
    far.write_text(SCENARIO.replace("[[0.0, 2.4], [0.4, 2.5]]", "[[0.0, 2.4], [0.4, 3.9]]"))
    code, _, err = run(capsys, "train", str(far), "--base", csv, "--out", str(tmp_path / "o"))
    assert code == 2 and "step " in err and "from the shoulder" in err


CONTRACT = ("cell", "mode", "learning_rate", "discount", "bins", "seeds", "rmse_m_mean",
            "rmse_m_sd", "avg_reward_mean", "avg_reward_sd", "episodes_to_5pct",
            "episodes_to_1pct", "dp_rmse_m", "dp_avg_reward", "paper_rmse_m",
            "paper_avg_reward")


def test_sweep_rows(task, capsys):
    sc, csv, _ = task
    code, out, _ = run(capsys, "sweep", sc, "--base", csv, "--seeds", "2", "--workers", "1",
                       "--episodes", "100", "--json")
    assert code == 0
    rows = json.loads(out)["rows"]
    assert all(k in r for r in rows for k in CONTRACT)
    cells = {m: [r["cell"] for r in rows if r["mode"] == m] for m in ("paper", "ours")}
    assert cells["paper"] == ["baseline", "learning rate 0.01", "learning rate 0.001",
                              "discount 0.5", "discount 0.2", "samples +25 %", "samples -25 %"]
    ours_rate = next(r["learning_rate"] for r in rows if r["mode"] == "ours")
    assert ("learning rate 0.1" in cells["ours"]) == (ours_rate != 0.1)  # else the baseline
    assert set(cells["ours"]) - {"learning rate 0.1"} == set(cells["paper"])
    assert [r["bins"] for r in rows if r["mode"] == "paper"][-2:] == [19, 11]
    assert all(r["seeds"] == 2 and r["initial_q"] == "zero" for r in rows)
    paper = {r["cell"]: r for r in rows if r["mode"] == "paper"}
    assert (paper["baseline"]["paper_rmse_m"], paper["baseline"]["paper_avg_reward"]) == \
        (0.08, 7.93)
    assert (paper["samples -25 %"]["paper_rmse_m"],
            paper["samples -25 %"]["paper_avg_reward"]) == (0.16, -2.67)
    assert paper["baseline"]["learning_rate"] == 0.1
    for r in rows:
        assert r["return_gap_pct_mean"] >= -1e-9 and r["rmse_m_mean"] >= r["dp_rmse_m"] - 1e-9
        for key in ("episodes_to_5pct", "episodes_to_1pct"):
            assert r[key] is None or 0 <= r[key] <= 100
        if r["cell"].startswith("discount"):
            assert isinstance(r["dp_path_as_baseline"], bool) and r["note"]
    # the same seeds give the same table
    code, again, _ = run(capsys, "sweep", sc, "--base", csv, "--seeds", "2", "--workers", "1",
                         "--episodes", "100", "--json", "--mode", "paper")
    mine = [r for r in json.loads(again)["rows"]]
    assert [(r["rmse_m_mean"], r["episodes_to_1pct"]) for r in mine] == \
        [(r["rmse_m_mean"], r["episodes_to_1pct"]) for r in rows if r["mode"] == "paper"]


@pytest.mark.parametrize("flags, pattern", [
    (("--seeds", "0"), r"--seeds: must be an integer in \[1, "),
    (("--seeds", "two"), r"--seeds: 'two' is not an integer"),
    (("--seeds", "2.5"), r"--seeds: '2.5' is not an integer"),
    (("--eval-every", "0"), r"--eval-every: must be an integer in \[1, "),
    (("--eval-every", "1e3"), r"--eval-every: '1e3' is not an integer"),
    (("--initial-q", "optimistic"), r"--initial-q: invalid choice: 'optimistic'"),
    (("--mode", "both-ways"), r"--mode: invalid choice: 'both-ways'"),
])
def test_sweep_bad_input_exits_2_with_one_line(task, capsys, flags, pattern):
    import re

    sc, csv, _ = task
    code, out, err = run(capsys, "sweep", sc, "--base", csv, "--workers", "1", *flags)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and re.search(pattern, err), err


def test_eval_every_in_a_scenario_is_checked(task, capsys, tmp_path):
    _, csv, _ = task
    for value, pattern in (("0", "eval_every = 0"), ("2.5", "eval_every must be an integer")):
        bad = tmp_path / "bad.toml"
        bad.write_text(SCENARIO + f"eval_every = {value}\n")
        code, _, err = run(capsys, "train", str(bad), "--base", csv, "--out", str(tmp_path / "o"))
        assert code == 2 and err.count("\n") == 1 and pattern in err, err


def test_bins_beyond_the_memory_budget_exit_2_with_one_line(task, capsys):
    from uavarm.control.qlearning.mdp import GIB, largest_bins, table_sizes

    sc, csv, tmp = task
    code, out, err = run(capsys, "train", sc, "--base", csv, "--out", str(tmp / "o"),
                         "--bins", "100000")
    assert code == 2 and out == "" and err.count("\n") == 1
    fit = largest_bins(2, 21, 2 * GIB)  # the tiny target's 21 samples, the default budget
    need = table_sizes(2, 100000, 21).total_bytes / GIB  # about 3.3e4 GiB
    assert f"needs {need:.3g} GiB of tables, more than the memory budget of 2 GiB" in err, err
    assert f"at most {fit} bins per joint fit" in err
    assert not (tmp / "o").exists()


def test_the_budget_is_a_scenario_key(task, capsys, tmp_path):
    _, csv, _ = task
    small = tmp_path / "small.toml"
    small.write_text(SCENARIO + "memory_budget_gib = 0.0004\n")
    code, _, err = run(capsys, "train", str(small), "--base", csv, "--out", str(tmp_path / "o"))
    assert code == 2 and err.count("\n") == 1
    assert "more than the memory budget of 0.0004 GiB" in err and "at most 10 bins" in err, err
    # the sweep checks every cell before it runs any
    code, _, err = run(capsys, "sweep", str(small), "--base", csv, "--workers", "1")
    assert code == 2 and err.count("\n") == 1 and "Table I cell 'baseline'" in err, err
    bad = tmp_path / "bad.toml"
    bad.write_text(SCENARIO + "memory_budget_gib = 0\n")
    code, _, err = run(capsys, "train", str(bad), "--base", csv, "--out", str(tmp_path / "o"))
    assert code == 2 and "memory_budget_gib" in err


def test_train_a_3_joint_arm(task, capsys, tmp_path):
    from uavarm.control.qlearning.mdp import table_sizes

    _, csv, _ = task
    three = tmp_path / "three.toml"
    three.write_text('robot = "quadrotor_3link"\n' + SCENARIO.replace("bins = 15", "bins = 9"))
    code, out, _ = run(capsys, "train", str(three), "--base", csv, "--out", str(tmp_path / "o"),
                       "--json")
    assert code == 0
    fig = json.loads(out)
    assert fig["mdp"]["states_per_step"] == 729 and fig["mdp"]["actions"] == 27
    assert fig["mdp"]["table_bytes"] == table_sizes(3, 9, 21).total_bytes
    assert fig["dp_return"] >= fig["return"] - 1e-9 and len(fig["max_abs_tau_Nm"]) == 3
    rows = (tmp_path / "o" / "rollout.csv").read_text().splitlines()
    assert rows[0] == ("t,q_shoulder,q_elbow,q_wrist,tau_shoulder,tau_elbow,tau_wrist,ee_x,"
                       "ee_z,target_x,target_z")
    with np.load(tmp_path / "o" / "qtable.npz") as z:
        assert z["q"].shape == (20, 729, 27)
