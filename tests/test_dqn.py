"""The deep Q-network (the extra deep): the shipped agents reach the goal in the closed loop on
seeds the training never saw, training is deterministic by seed and resumes, the CLI reports the
tabular learner's keys, and a missing extra, a wrong arm or a mismatched resume are refused."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from planners.trajectory import BaseTrajectory
from uavarm.agents.training import TrainingInterrupted, train_dqn
from uavarm.artifacts import record_outputs
from uavarm.cli import main
from uavarm.control.dqn import SHIPPED_AGENTS, DqnSettings, find_agent, load_agent
from uavarm.errors import UavarmError
from uavarm.experiments import sim_settings, track_scenario
from uavarm.scenario import load_scenario, scenario_for_robot

pytest.importorskip("stable_baselines3", reason="the extra deep: uv sync --extra deep")

PLAN = Path(__file__).parent / "data" / "default_plan.csv"
TINY = dict(timesteps=300, learning_starts=50, batch_size=32, buffer_size=2000,
            eval_every=0, checkpoint_every=150, net_arch=(16, 16), target_update_interval=100)


@pytest.fixture(scope="module")
def default():
    return load_scenario(None), BaseTrajectory.from_csv(PLAN)


@pytest.mark.parametrize("mode", ["prescribed", "free"])
def test_the_shipped_default_agent_meets_the_goal_in_the_closed_loop(default, mode):
    """>= 97 % accuracy (the issue's goal) on an evaluation seed not trained on."""
    sc, base = default
    where = find_agent(sc.robot)
    assert where is not None and where.parent == SHIPPED_AGENTS
    arm, meta = load_agent(where, sc, base)
    assert meta["seed"] != 20_002 and meta["env_steps"] <= 200_000
    r = track_scenario(sc, base, arm_controller=arm, seed=20_002,
                       settings=sim_settings(sc, base_mode=mode))
    assert r.sim.completed, r.sim.events
    assert r.sim.metrics.accuracy_pct >= 97.0, r.sim.metrics


def test_an_agent_for_another_arm_is_refused(default):
    sc, base = default
    three = scenario_for_robot("quadrotor_3link")
    with pytest.raises(UavarmError, match="observes 24 entries"):
        load_agent(find_agent(sc.robot), three, base)
    with pytest.raises(UavarmError, match="no saved agent"):
        load_agent(PLAN.parent, sc, base)


def test_track_with_an_agent_of_another_arm_exits_2(capsys):
    code = main(["track", "--urdf", "quadrotor_3link", "--controller", "dqn", "--agent",
                 str(SHIPPED_AGENTS / "quadrotor_2link"), "--base-trajectory", str(PLAN),
                 "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "observes 24 entries" in err and len(err.splitlines()) == 1


def _weights(model):
    return np.concatenate([p.detach().numpy().ravel() for p in model.policy.parameters()])


def test_training_is_deterministic_by_seed_and_resumes(default, tmp_path):
    sc, base = default
    s = DqnSettings(**TINY)
    a = train_dqn(sc, base, tmp_path / "a", s, seed=3, eval_seeds=())
    b = train_dqn(sc, base, tmp_path / "b", s, seed=3, eval_seeds=())
    np.testing.assert_array_equal(_weights(a.model), _weights(b.model))
    # the library collects train_freq steps of n_envs transitions at a time
    over = s.train_freq * s.n_envs
    assert 300 <= a.env_steps < 300 + over and (tmp_path / "a" / "dqn.zip").is_file()
    assert not (tmp_path / "a" / "checkpoint.zip").exists()  # gone once the run is done
    # stopped halfway (as by Ctrl-C): the checkpoint is there, a resume finishes the run
    with pytest.raises(TrainingInterrupted):
        train_dqn(sc, base, tmp_path / "c", s, seed=3, eval_seeds=(), stop_at=150)
    assert (tmp_path / "c" / "checkpoint.zip").is_file()
    state = json.loads((tmp_path / "c" / "checkpoint.json").read_text())
    assert 150 <= state["env_steps"] < 300
    other = DqnSettings(**{**TINY, "gamma": 0.5})
    with pytest.raises(UavarmError, match="settings"):
        train_dqn(sc, base, tmp_path / "c", other, seed=3, eval_seeds=(), resume=True)
    c = train_dqn(sc, base, tmp_path / "c", s, seed=3, eval_seeds=(), resume=True)
    assert 300 <= c.env_steps < 300 + over
    with pytest.raises(UavarmError, match="no checkpoint"):
        train_dqn(sc, base, tmp_path / "c", s, seed=3, eval_seeds=(), resume=True)


def test_cli_trains_and_reports_the_tabular_learner_s_keys(tmp_path, capsys):
    code = main(["train", "--bins", "11", "--episodes", "200", "--base", str(PLAN), "--out",
                 str(tmp_path / "table"), "--json", "--quiet"])
    assert code == 0
    table = json.loads(capsys.readouterr().out)
    code = main(["train", "--agent", "dqn", "--timesteps", "300", "--base", str(PLAN), "--out",
                 str(tmp_path / "dqn"), "--json", "--quiet"])
    assert code == 0
    deep = json.loads(capsys.readouterr().out)
    assert set(table) - {"dynamics", "mdp"} <= set(deep), set(table) - set(deep)
    assert 300 <= deep["env_steps"] < 310 and deep["agent"] == "dqn"
    assert (tmp_path / "dqn" / "dqn.zip").is_file()
    # a second run over the first's folder with a checkpoint left needs --resume or --force
    (tmp_path / "dqn" / "checkpoint.zip").write_bytes(b"")
    record_outputs(tmp_path / "dqn", [tmp_path / "dqn" / "checkpoint.zip"])  # left by a run
    assert main(["train", "--agent", "dqn", "--base", str(PLAN), "--out",
                 str(tmp_path / "dqn"), "--quiet"]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(["train", "--agent", "dqn", "--bins", "9", "--base", str(PLAN)]) == 2
    assert "tabular options" in capsys.readouterr().err


def test_without_the_extra_the_cli_says_how_to_install_it(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # import fails
    assert main(["train", "--agent", "dqn", "--base", str(PLAN)]) == 2
    err = capsys.readouterr().err.strip()
    assert "uv sync --extra deep" in err and len(err.splitlines()) == 1
    assert main(["track", "--controller", "dqn", "--base-trajectory", str(PLAN)]) == 2
    assert "uv sync --extra deep" in capsys.readouterr().err


def test_dqn_seeds_run_as_a_study_and_each_is_the_single_run(tmp_path, capsys):
    """`train --agent dqn --seeds 2`: one agent per seed in the study's directory; a seed's
    figures are those of `train --agent dqn --seed S` run alone, and a resume runs nothing."""
    argv = ["train", "--agent", "dqn", "--timesteps", "300", "--base", str(PLAN), "--json",
            "--quiet"]
    study = tmp_path / "seeds"
    assert main(argv + ["--seeds", "2", "--seed", "4", "--workers", "1", "--out",
                        str(study)]) == 0
    seeds = json.loads(capsys.readouterr().out)
    assert sorted({r["seed"] for r in seeds["rows"]}) == [4, 5]
    for s in (4, 5):
        assert (study / "agents" / f"seed{s}" / "dqn.zip").is_file()
    assert main(argv + ["--seed", "5", "--out", str(tmp_path / "one")]) == 0
    one = json.loads(capsys.readouterr().out)
    mine = {r["condition"]: r for r in seeds["rows"] if r["seed"] == 5}
    for cond, ev in one["closed_loop"].items():
        assert mine[cond]["accuracy_pct"] == ev["metrics"]["accuracy_pct"]
        assert mine[cond]["rmse_m"] == ev["metrics"]["rmse_m"]
    assert main(argv + ["--seeds", "2", "--seed", "4", "--workers", "1", "--out", str(study),
                        "--resume"]) == 0
    assert json.loads(capsys.readouterr().out)["rows"] == seeds["rows"]
    assert main(["train", "--seeds", "2", "--base", str(PLAN), "--quiet"]) == 2
    assert "apply to --agent dqn" in capsys.readouterr().err


# ------------------------------------------------------------------ hostile agent files
class _Payload:
    """A pickle that runs a shell command when it is unpickled."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        import os

        return os.system, (f"touch {self.marker}",)


def _crafted_agent(folder: Path, marker: Path, where: str) -> Path:
    """The shipped default agent with a payload in its zip: in SB3's ``data`` (as the schedule
    SB3 unpickles on load) or as the policy's weights file."""
    import base64
    import json as _json
    import pickle
    import shutil
    import zipfile

    folder.mkdir()
    src = SHIPPED_AGENTS / "quadrotor_2link"
    shutil.copy(src / "dqn.json", folder / "dqn.json")
    payload = pickle.dumps(_Payload(marker))
    with zipfile.ZipFile(src / "dqn.zip") as zin, \
            zipfile.ZipFile(folder / "dqn.zip", "w") as zout:
        for item in zin.infolist():
            blob = zin.read(item.filename)
            if item.filename == "data" and where == "data":
                data = _json.loads(blob)
                data["lr_schedule"] = {":type:": "<class 'function'>",
                                       ":serialized:": base64.b64encode(payload).decode()}
                blob = _json.dumps(data).encode()
            if item.filename == "policy.pth" and where == "weights":
                blob = payload
            zout.writestr(item, blob)
    return folder


def test_a_crafted_schedule_in_the_agent_runs_nothing(default, tmp_path):
    from stable_baselines3 import DQN

    sc, base = default
    marker = tmp_path / "ran"
    agent = _crafted_agent(tmp_path / "agent", marker, "data")
    DQN.load(agent / "dqn.zip", device="cpu")  # the library's own load
    assert marker.exists(), "the payload is live: the library's load ran it"
    marker.unlink()
    arm, meta = load_agent(agent, sc, base)
    assert not marker.exists()
    shipped, _ = load_agent(SHIPPED_AGENTS / "quadrotor_2link", sc, base)
    rng = np.random.default_rng(0)
    for _ in range(50):  # the same greedy actions as the untouched agent
        obs = rng.normal(size=arm.observe.size)
        assert arm.policy(obs) == shipped.policy(obs)


def test_a_crafted_weights_file_is_refused_and_runs_nothing(default, tmp_path, capsys):
    sc, base = default
    marker = tmp_path / "ran"
    agent = _crafted_agent(tmp_path / "agent", marker, "weights")
    with pytest.raises(UavarmError, match="weights cannot be loaded"):
        load_agent(agent, sc, base)
    assert not marker.exists()
    assert main(["track", "default", "--controller", "dqn", "--agent", str(agent),
                 "--base-trajectory", str(PLAN), "--quiet"]) == 2
    assert not marker.exists()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "weights cannot be loaded" in err[0]


def test_the_loaded_policy_acts_as_the_librarys_load_of_the_same_agent(default):
    """Only the weights are read, into a network built from the agent's settings: its greedy
    actions are the library's loaded model's."""
    from stable_baselines3 import DQN

    from uavarm.control.dqn import feature_scale, scaled

    sc, base = default
    arm, _ = load_agent(SHIPPED_AGENTS / "quadrotor_2link", sc, base)
    model = DQN.load(SHIPPED_AGENTS / "quadrotor_2link" / "dqn.zip", device="cpu")
    scale = feature_scale(arm.observe)
    rng = np.random.default_rng(1)
    for _ in range(200):
        obs = rng.normal(size=arm.observe.size) * scale
        a, _ = model.predict(scaled(obs, scale), deterministic=True)
        assert arm.policy(obs) == int(a)


@pytest.mark.parametrize("where", ["/nonexistent", "/etc", "empty", "scenario.toml"])
def test_an_agent_asked_for_that_is_not_there_is_an_error_not_the_shipped_one(where, tmp_path,
                                                                                capsys):
    if where == "empty":
        (tmp_path / "empty").mkdir()
    if where == "scenario.toml":
        (tmp_path / "scenario.toml").write_text('name = "x"\n')
    path = where if where.startswith("/") else str(tmp_path / where)
    assert find_agent("quadrotor_2link", path) is None
    assert main(["track", "default", "--controller", "dqn", "--agent", path,
                 "--base-trajectory", str(PLAN), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no trained dqn agent" in err[0] and path in err[0]


def test_a_checkpoint_not_written_here_by_this_user_is_never_unpickled(default, tmp_path,
                                                                       monkeypatch):
    """A resume unpickles the checkpoint and its replay buffer: only bytes whose digest this
    user's uavarm recorded at that very path are loaded. A folder copied from elsewhere, or a
    checkpoint changed after it was written, is refused in one line."""
    import shutil

    monkeypatch.setenv("UAVARM_CACHE", str(tmp_path / "cache"))
    sc, base = default
    s = DqnSettings(**TINY)
    with pytest.raises(TrainingInterrupted):
        train_dqn(sc, base, tmp_path / "c", s, seed=3, eval_seeds=(), stop_at=150)
    shutil.copytree(tmp_path / "c", tmp_path / "copied")  # as if handed over by someone
    with pytest.raises(UavarmError, match="not a checkpoint that uavarm wrote here"):
        train_dqn(sc, base, tmp_path / "copied", s, seed=3, eval_seeds=(), resume=True)
    buf = tmp_path / "c" / "checkpoint_buffer.pkl"
    buf.write_bytes(buf.read_bytes() + b"\x00")  # changed after it was written
    with pytest.raises(UavarmError, match="checkpoint_buffer.pkl: not a checkpoint"):
        train_dqn(sc, base, tmp_path / "c", s, seed=3, eval_seeds=(), resume=True)
