"""Training of the deep Q-network agents shipped here (``uavarm train --agent dqn``): Stable-
Baselines3's DQN on the Gymnasium environment :mod:`uavarm.envs`, with greedy evaluations in the
closed loop, checkpoints and resume, and the seed study.

The agent itself (its settings, its observation scaling, loading a saved one and flying it as
an arm controller) is :mod:`uavarm.control.dqn`, below the closed loop; this module sits above
the environment and the assembly layer (:mod:`uavarm.loop`) that it trains and evaluates on.
The libraries are the optional extra ``deep`` (:func:`uavarm.control.dqn.require_deep`).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uavarm._io import cache_root, record_written, written_here
from uavarm.artifacts import record_outputs
from uavarm.control.dqn import (
    _OBS_CLIP,
    AGENT_FILE,
    CKPT_BUFFER,
    CKPT_FILE,
    CKPT_META,
    META_FILE,
    DqnSettings,
    feature_scale,
    policy_controller,
    require_deep,
    scaled,
)
from uavarm.disturbance import condition_setup
from uavarm.envs.arm_tracking import ArmTrackingEnv
from uavarm.errors import UavarmError
from uavarm.loop import run_closed_loop, sim_settings


def _wrap(env):
    import gymnasium as gym

    scale = feature_scale(env.observe)
    box = gym.spaces.Box(-_OBS_CLIP, _OBS_CLIP, env.observation_space.shape, np.float32)
    return gym.wrappers.TransformObservation(env, lambda o: scaled(o, scale), box)


def _env_maker(scenario, plan_csv: str, condition: str, s: DqnSettings):
    def make():
        return _wrap(ArmTrackingEnv(scenario, base=plan_csv, condition=condition,
                                    joint_step=s.joint_step, preview=s.preview))
    return make


def _atomic(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def _save_model(model, path: Path) -> None:
    # Stable-Baselines3 appends ".zip" to a name without it
    tmp = path.with_name(path.stem + ".tmp.zip")
    model.save(tmp)
    os.replace(tmp, path)


def _write_json(path: Path, data: dict[str, Any]) -> None:
    _atomic(path, lambda p: p.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n"))


@dataclass(frozen=True)
class DqnRun:
    """A trained agent and its figures (:meth:`figures`: the keys of ``train --json``)."""

    model: Any
    settings: DqnSettings
    seed: int
    env_steps: int
    updates: int
    episodes: int
    train_seconds: float
    curve: dict[str, list]
    evaluation: dict[str, dict[str, Any]]  # condition -> closed-loop figures
    out: Path
    eval_seconds: float = 0.0  # [s] of the greedy evaluations during this run

    def figures(self) -> dict[str, Any]:
        ev = self.evaluation.get("free") or next(iter(self.evaluation.values()), None)
        if ev is None:  # not evaluated
            ev = {"completed": None, "max_abs_tau_Nm": None,
                  "metrics": dict.fromkeys(("rmse_m", "ade_m", "max_error_m", "accuracy_pct",
                                            "avg_reward"))}
        m = ev["metrics"]
        return {
            "agent": "dqn", "episodes": self.episodes, "seed": self.seed,
            "settings": self.settings.as_dict(), "train_seconds": self.train_seconds,
            "compile_seconds": 0.0, "updates": self.updates,
            "updates_per_second": self.updates / self.train_seconds
            if self.train_seconds > 0 else None,
            "episodes_per_second": self.episodes / self.train_seconds
            if self.train_seconds > 0 else None,
            "env_steps": self.env_steps, "cores": os.cpu_count(),
            "rmse_m": m["rmse_m"], "ade_m": m["ade_m"], "max_error_m": m["max_error_m"],
            "accuracy_pct": m["accuracy_pct"], "avg_reward": m["avg_reward"],
            "return": None, "complete": ev["completed"],
            "max_abs_tau_Nm": ev["max_abs_tau_Nm"],
            "dp_return": None, "dp_rmse_m": None, "dp_ade_m": None, "dp_accuracy_pct": None,
            "dp_avg_reward": None, "return_gap_pct": None, "gap_to_dp_pct": None,
            "initial_q": None, "episodes_to_5pct": None, "episodes_to_1pct": None,
            "eval_every": self.settings.eval_every,
            "eval_seconds": self.eval_seconds,
            "learning_curve": self.curve,
            "closed_loop": self.evaluation,
        }


class TrainingInterrupted(UavarmError):
    """Ctrl-C during training: the checkpoint holds the steps done (``--resume``)."""

    def __init__(self, steps: int, path: Path) -> None:
        super().__init__(f"interrupted after {steps} env steps; checkpoint written to {path}; "
                         f"continue with --resume")
        self.steps, self.path = steps, path


def train_dqn(scenario, base, out: Path, settings: DqnSettings | None = None, seed: int = 0, *,
              resume: bool = False, progress: bool = False, eval_seeds: tuple[int, ...] = (
                  10_001,), stop_at: int | None = None) -> DqnRun:
    """Train the DQN on ``scenario`` flying ``base`` (a BaseTrajectory), writing into ``out``
    (module docstring), then fly the greedy policy in the closed loop (prescribed and free
    base) on ``eval_seeds``. ``stop_at`` [env steps] stops as Ctrl-C does, after a checkpoint
    (a time-boxed run, to ``resume`` later).

    Raises
    ------
    UavarmError
        The extra is missing, a checkpoint that does not match (robot, settings), a resume with
        no checkpoint.
    TrainingInterrupted
        On Ctrl-C, after the checkpoint is written.
    """
    require_deep()
    import torch
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv

    s = settings if settings is not None else DqnSettings()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plan_csv = out / "plan.csv"
    _atomic(plan_csv, lambda p: base.to_csv(p))
    record_outputs(out, [plan_csv])
    torch.set_num_threads(1)  # two threads on two busy cores ran a gradient step 7x slower
    makers = [_env_maker(scenario, str(plan_csv), s.conditions[i % len(s.conditions)], s)
              for i in range(s.n_envs)]
    venv = DummyVecEnv(makers)
    venv.seed(seed)
    probe = venv.envs[0].unwrapped
    meta = {"robot": scenario.robot, "n_arm": probe.robot.n_arm,
            "observation_size": int(probe.observation_space.shape[0]),
            "actions": int(probe.action_space.n), "scenario": scenario.name,
            "settings": s.as_dict(), "seed": seed}
    ck, ck_buf, ck_meta = out / CKPT_FILE, out / CKPT_BUFFER, out / CKPT_META
    done_steps, spent = 0, 0.0
    curve: dict[str, list] = {"env_steps": [], "accuracy_pct": [], "avg_reward": []}
    if resume:
        if not (ck.exists() and ck_meta.exists()):
            raise UavarmError(f"{ck}: no checkpoint to resume")
        state = json.loads(ck_meta.read_text())
        for key in ("robot", "n_arm", "observation_size", "settings", "seed"):
            if state["meta"].get(key) != meta[key]:
                raise UavarmError(f"{ck}: the checkpoint's {key} ({state['meta'].get(key)!r}) "
                                  f"does not match this run's ({meta[key]!r}); use --force to "
                                  f"start over")
        # the checkpoint and its replay buffer are pickles: loading one runs what it holds, so
        # only the bytes this user's uavarm recorded writing at this very path are loaded
        untrusted = [p for p in (ck, ck_buf) if p.exists() and not written_here(p)]
        if untrusted:
            raise UavarmError(f"{untrusted[0]}: not a checkpoint that uavarm wrote here for "
                              f"this user (no matching record in {cache_root() / 'written'}); "
                              f"resuming would unpickle it, so it is refused; use --force to "
                              f"start over")
        model = DQN.load(ck, env=venv, device="cpu")
        if ck_buf.exists():
            model.load_replay_buffer(ck_buf)
        done_steps, spent, curve = state["env_steps"], state["train_seconds"], state["curve"]
    else:
        model = DQN("MlpPolicy", venv, learning_rate=s.learning_rate, buffer_size=s.buffer_size,
                    learning_starts=s.learning_starts, batch_size=s.batch_size, gamma=s.gamma,
                    train_freq=s.train_freq, gradient_steps=s.gradient_steps,
                    target_update_interval=s.target_update_interval,
                    exploration_fraction=s.exploration_fraction,
                    exploration_final_eps=s.exploration_final_eps,
                    policy_kwargs={"net_arch": list(s.net_arch)}, seed=seed, device="cpu",
                    verbose=0, **s.extra)
    scale = feature_scale(probe.observe)
    evaluator = _Evaluator(scenario, base, s, scale)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=s.timesteps, initial=done_steps, unit="step", desc="dqn",
                   dynamic_ncols=True)

    began = time.perf_counter()

    def checkpoint(steps: int) -> None:
        _save_model(model, ck)
        _atomic(ck_buf, lambda p: model.save_replay_buffer(p))
        _write_json(ck_meta, {"meta": meta, "env_steps": steps, "curve": curve,
                              "train_seconds": spent + time.perf_counter() - began})
        record_outputs(out, [ck, ck_buf, ck_meta])
        for p in (ck, ck_buf):
            record_written(p)

    class _Hook(BaseCallback):
        def _on_step(self) -> bool:
            steps = self.model.num_timesteps
            if bar is not None and steps % 500 < s.n_envs:
                bar.n = min(steps, s.timesteps)
                bar.refresh()
            if s.eval_every and steps % s.eval_every < s.n_envs:
                t_eval = time.perf_counter()
                fig = evaluator.run(model, "prescribed", 0)
                evaluator.seconds += time.perf_counter() - t_eval
                curve["env_steps"].append(int(steps))
                curve["accuracy_pct"].append(fig["metrics"]["accuracy_pct"])
                curve["avg_reward"].append(fig["metrics"]["avg_reward"])
                if bar is not None:
                    bar.set_postfix(acc=f"{fig['metrics']['accuracy_pct']:.1f}%")
            if steps % s.checkpoint_every < s.n_envs:
                checkpoint(int(steps))
            if stop_at is not None and steps >= stop_at:
                raise KeyboardInterrupt
            return True

    remaining = s.timesteps - done_steps
    try:
        if remaining > 0:
            model.learn(total_timesteps=remaining, callback=_Hook(),
                        reset_num_timesteps=not resume, progress_bar=False)
    except KeyboardInterrupt:
        checkpoint(int(model.num_timesteps))
        raise TrainingInterrupted(int(model.num_timesteps), ck) from None
    finally:
        if bar is not None:
            bar.close()
    train_seconds = spent + time.perf_counter() - began
    episodes = int(model._episode_num)
    evaluation = {cond: evaluator.run(model, cond, sd) for cond in ("prescribed", "free")
                  for sd in eval_seeds}
    meta.update(env_steps=int(model.num_timesteps), train_seconds=train_seconds,
                updates=int(model._n_updates), episodes=episodes, cores=os.cpu_count(),
                torch_threads=torch.get_num_threads(), curve=curve,
                evaluation={c: e["metrics"] for c, e in evaluation.items()})
    _save_model(model, out / AGENT_FILE)
    _write_json(out / META_FILE, meta)
    for p in (ck, ck_buf, ck_meta):
        p.unlink(missing_ok=True)
    record_outputs(out, [out / AGENT_FILE, out / META_FILE])
    venv.close()
    return DqnRun(model=model, settings=s, seed=seed, env_steps=int(model.num_timesteps),
                  updates=int(model._n_updates), episodes=episodes, train_seconds=train_seconds,
                  curve=curve, evaluation=evaluation, out=out, eval_seconds=evaluator.seconds)


class _Evaluator:
    """Flies the greedy policy in the closed loop (simulate with PolicyArm)."""

    def __init__(self, scenario, base, s: DqnSettings, scale) -> None:
        self.scenario, self.base, self.s, self.scale = scenario, base, s, scale
        self.seconds = 0.0  # [s] spent in the greedy evaluations during training

    def run(self, model, condition: str, seed: int) -> dict[str, Any]:
        arm = policy_controller(model, self.scenario, self.base, self.s, self.scale)
        mode, d = condition_setup(self.scenario, condition)
        sim = run_closed_loop(self.scenario, self.base, arm, seed=seed, disturbance=d,
                              settings=sim_settings(self.scenario, base_mode=mode))
        f = sim.figures()
        return {"condition": condition, "seed": seed, "completed": f["completed"],
                "metrics": sim.metrics.as_dict(),
                "max_abs_tau_Nm": f["max_abs_tau_Nm"], "events": f["events"]}


@dataclass(frozen=True)
class DqnSeed:
    """One cell of a DQN seed study: train the agent with one seed and fly it."""

    scenario: Any  # Scenario
    base: Any  # BaseTrajectory
    settings: DqnSettings
    seed: int
    eval_seeds: tuple[int, ...] = (10_001,)

    def inputs(self) -> dict[str, Any]:
        from uavarm.studies.inputs import scenario_digest, trajectory_digest

        return {"seed": self.seed, "settings": self.settings.as_dict(),
                "eval_seeds": list(self.eval_seeds), "scenario": self.scenario.name,
                "scenario_sha256": scenario_digest(self.scenario),
                "base_sha256": trajectory_digest(self.base)}


def dqn_seed_cell(cell: DqnSeed):
    """Train and evaluate one seed in a folder of its own: a
    :class:`uavarm.studies.CellOutput` with ``train --json``'s figures and the agent's files
    (``agents/seedN/dqn.zip``, ``dqn.json``, ``plan.csv``)."""
    import tempfile

    from uavarm.studies.runner import CellOutput

    with tempfile.TemporaryDirectory(prefix="uavarm-dqn-") as tmp:
        run = train_dqn(cell.scenario, cell.base, Path(tmp), cell.settings, cell.seed,
                        eval_seeds=cell.eval_seeds)
        files = {f"agents/seed{cell.seed}/{name}": (Path(tmp) / name).read_bytes()
                 for name in (AGENT_FILE, META_FILE, "plan.csv")}
    return CellOutput(run.figures(), files)


def dqn_seed_study(cells: list[DqnSeed]):
    """The :class:`uavarm.studies.Study` of DQN seeds: keys ``seedN``."""
    from uavarm.studies import Cell, Study

    return Study("dqn-seeds", {"seeds": len(cells)},
                 tuple(Cell(f"seed{c.seed}", dqn_seed_cell, (c,), c.inputs()) for c in cells))
