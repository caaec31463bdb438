"""A deep Q-network for the arm: Stable-Baselines3's DQN trained on :mod:`uavarm.envs`.

The agent sees the environment's observation (:mod:`uavarm.control.policy`) divided by fixed
feature scales (:func:`feature_scale`, a documented affine map, no running statistics) and picks
one of the ``3^n`` joint motions each control period. Training runs ``n_envs`` environments in
turn (Stable-Baselines3's ``DummyVecEnv``), each on one of ``conditions`` with gusts and noise
from its own seeds; the trained policy is then flown in the closed loop as the arm controller
``dqn`` (:class:`~uavarm.control.policy.PolicyArm`) on evaluation seeds the training never saw.

Stable-Baselines3's DQN is the classic algorithm (Mnih et al. 2015: replay buffer, target
network, Huber loss); the library offers no double-DQN setting, so none is used here.

The libraries are the optional extra ``deep``; :func:`require_deep` says how to get them.

Files of a run directory (written atomically):

==================  ==============================================================
file                content
==================  ==============================================================
dqn.zip             the agent (Stable-Baselines3's format)
dqn.json            settings, robot, spaces and the training budget (env steps, wall time)
checkpoint.zip      the agent at the last checkpoint, with ``checkpoint_buffer.pkl``
                    (replay buffer) and ``checkpoint.json`` (steps done): ``--resume``
plan.csv            the base trajectory trained on
==================  ==============================================================
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uavarm.errors import LearningError, UavarmError

DEEP_HINT = ('the deep-RL agent needs the optional extra "deep": run `uv sync --extra deep` '
             '(or `pip install "uavarm[deep]"`)')
AGENT_FILE, META_FILE = "dqn.zip", "dqn.json"
CKPT_FILE, CKPT_BUFFER, CKPT_META = "checkpoint.zip", "checkpoint_buffer.pkl", "checkpoint.json"
_OBS_CLIP = 10.0  # [-] scaled observations are clipped to +- this


def require_deep() -> None:
    """Raise a one-line :class:`UavarmError` with the install command when the extra ``deep``
    (Stable-Baselines3, PyTorch) is missing."""
    try:
        import stable_baselines3  # noqa: F401
        import torch  # noqa: F401
    except ImportError:
        raise UavarmError(DEEP_HINT) from None


@dataclass(frozen=True)
class DqnSettings:
    """Hyperparameters of the DQN and its environments (Stable-Baselines3's names).

    Raises
    ------
    LearningError
        For a value out of its range (the message names it).
    """

    timesteps: int = 50_000  # [env steps] in all
    learning_rate: float = 5e-4  # [-] Adam's step size
    buffer_size: int = 100_000  # [transitions]
    learning_starts: int = 2_000  # [env steps] before the first update
    batch_size: int = 128  # [transitions]
    gamma: float = 0.9  # [-] discount (the paper's)
    train_freq: int = 4  # [env steps] between updates
    gradient_steps: int = 1  # [-] per update
    target_update_interval: int = 2_000  # [env steps]
    exploration_fraction: float = 0.3  # [-] of the steps over which epsilon falls
    exploration_final_eps: float = 0.02  # [-]
    net_arch: tuple[int, ...] = (128, 128)  # [units] hidden layers
    n_envs: int = 2  # [-] environments stepped in turn
    conditions: tuple[str, ...] = ("free, gusts", "free, noisy estimate")
    joint_step: float = 0.02  # [rad] joint motion per action and period
    preview: int = 4  # [samples] target preview
    eval_every: int = 5_000  # [env steps] between greedy evaluations (0: none)
    checkpoint_every: int = 10_000  # [env steps]
    extra: dict[str, Any] = field(default_factory=dict)  # other DQN keyword arguments

    def __post_init__(self) -> None:
        ints = {"timesteps": 1, "buffer_size": 1, "learning_starts": 0, "batch_size": 1,
                "train_freq": 1, "gradient_steps": 1, "target_update_interval": 1,
                "n_envs": 1, "preview": 0, "eval_every": 0, "checkpoint_every": 1}
        for key, low in ints.items():
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise LearningError(f"dqn: {key} must be an integer >= {low}, got {v!r}")
        for key, lo, hi in (("learning_rate", 0.0, 1.0), ("gamma", 0.0, 1.0),
                            ("exploration_fraction", 0.0, 1.0),
                            ("exploration_final_eps", 0.0, 1.0), ("joint_step", 0.0, 0.5)):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int | float) or not lo < v <= hi:
                raise LearningError(f"dqn: {key} must be in ({lo:g}, {hi:g}], got {v!r}")
        if not self.net_arch or any(isinstance(u, bool) or not isinstance(u, int) or u < 1
                                    for u in self.net_arch):
            raise LearningError(f"dqn: net_arch must be positive layer sizes, got "
                                f"{self.net_arch!r}")
        from uavarm.envs.arm_tracking import CONDITIONS

        bad = [c for c in self.conditions if c not in CONDITIONS]
        if not self.conditions or bad:
            raise LearningError(f"dqn: conditions {bad or '(none)'} are not among "
                                f"{', '.join(CONDITIONS)}")

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["net_arch"], d["conditions"] = list(self.net_arch), list(self.conditions)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DqnSettings:
        kw = dict(d)
        kw["net_arch"] = tuple(kw.get("net_arch", cls.net_arch))
        kw["conditions"] = tuple(kw.get("conditions", cls.conditions))
        return cls(**kw)


def feature_scale(observe) -> NDArray[np.float32]:
    """Per-entry divisors of a :class:`~uavarm.control.policy.TrackingObservation` for the
    network's input: 1 rad for angles, 2 rad/s for joint rates, the effort limit for torques,
    0.1 m and 1 m/s for the base's position error and velocity, 0.2 rad and 1 rad/s for pitch
    and its rate, 0.05 m for the EE error and 0.05 (i + 1) m for the i-th preview sample."""
    n, p = observe.n_arm, observe.preview
    eff = np.asarray(observe.robot.arm_effort_limit, dtype=float)
    parts = [np.ones(n), np.full(n, 2.0), np.ones(n), eff, np.full(2, 0.1), np.ones(2),
             [0.2, 1.0], np.full(2, 0.05)]
    parts += [np.full(2, 0.05 * (i + 1)) for i in range(1, p + 1)]
    return np.concatenate(parts).astype(np.float32)


def scaled(obs: NDArray, scale: NDArray) -> NDArray[np.float32]:
    """``obs / scale`` clipped to +-10 (the network's input)."""
    return np.clip(np.asarray(obs, dtype=np.float32) / scale, -_OBS_CLIP, _OBS_CLIP)


def _wrap(env):
    import gymnasium as gym

    scale = feature_scale(env.observe)
    box = gym.spaces.Box(-_OBS_CLIP, _OBS_CLIP, env.observation_space.shape, np.float32)
    return gym.wrappers.TransformObservation(env, lambda o: scaled(o, scale), box)


def _env_maker(scenario, plan_csv: str, condition: str, s: DqnSettings):
    def make():
        from uavarm.envs.arm_tracking import ArmTrackingEnv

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
        from uavarm.experiments import track_scenario

        arm = policy_controller(model, self.scenario, self.base, self.s, self.scale)
        res = _track(self.scenario, self.base, arm, condition, seed, track_scenario)
        f = res.sim.figures()
        return {"condition": condition, "seed": seed, "completed": f["completed"],
                "metrics": res.sim.metrics.as_dict(),
                "max_abs_tau_Nm": f["max_abs_tau_Nm"], "events": f["events"]}


def _track(scenario, base, arm, condition, seed, track_scenario):
    from uavarm.experiments import condition_setup, sim_settings

    mode, d = condition_setup(scenario, condition)
    return track_scenario(scenario, base, seed=seed, disturbance=d,
                          settings=sim_settings(scenario, base_mode=mode), arm_controller=arm)


def policy_controller(model, scenario, base, s: DqnSettings, scale=None, robot=None,
                      name: str = "dqn"):
    """The agent as a closed-loop arm controller on ``scenario``'s robot (or ``robot``)."""
    from uavarm.control.policy import PolicyArm

    robot = robot if robot is not None else scenario.load_robot()
    target = scenario.build_target()
    sim = scenario.simulation
    arm = PolicyArm(robot, target, base, lambda o: 0, step=s.joint_step, preview=s.preview,
                    pole=sim.arm_pole, torque_rate=sim.arm_torque_rate or math.inf, name=name)
    sc = scale if scale is not None else feature_scale(arm.observe)

    def act(obs):
        a, _ = model.predict(scaled(obs, sc), deterministic=True)
        return int(a)

    arm.policy = act
    return arm


#: Agents shipped with the package, one directory per URDF variant (``uavarm/agents/<name>/``).
SHIPPED_AGENTS = Path(__file__).resolve().parent.parent / "agents"


def find_agent(robot: str, agents: str | os.PathLike | None = None) -> Path | None:
    """The agent directory for robot ``robot`` (a variant's name or a URDF path): ``agents``
    itself when it holds ``dqn.zip``, else ``agents/<stem>/``, else the shipped one; ``None``
    when there is none."""
    stem = Path(str(robot)).stem
    places = []
    if agents is not None:
        places += [Path(agents), Path(agents) / stem]
    places.append(SHIPPED_AGENTS / stem)
    for d in places:
        if (d / AGENT_FILE).is_file() and (d / META_FILE).is_file():
            return d
    return None


def deep_available() -> bool:
    """True when the extra ``deep`` is installed."""
    try:
        require_deep()
    except UavarmError:
        return False
    return True


def load_agent(path: str | os.PathLike, scenario, base, robot=None, name: str = "dqn"):
    """A saved agent (``dqn.zip`` or its run directory) as an arm controller, with its
    training figures.

    Raises
    ------
    UavarmError
        A missing extra, a missing or unreadable file, or an agent trained for another
        observation space (another arm) than ``scenario``'s robot.
    """
    require_deep()
    from stable_baselines3 import DQN

    p = Path(path)
    if p.is_dir():
        p = p / AGENT_FILE
    meta_path = p.with_name(META_FILE)
    if not p.is_file() or not meta_path.is_file():
        raise UavarmError(f"{p}: no saved agent here (needs {AGENT_FILE} and {META_FILE})")
    try:
        meta = json.loads(meta_path.read_text())
        s = DqnSettings.from_dict(meta["settings"])
    except (ValueError, KeyError, TypeError) as exc:
        raise UavarmError(f"{meta_path}: not an agent's description ({exc})") from None
    arm = policy_controller(None, scenario, base, s, robot=robot, name=name)
    size = arm.observe.size
    if meta.get("observation_size") != size:
        raise UavarmError(f"{p}: the agent observes {meta.get('observation_size')} entries "
                          f"({meta.get('n_arm')} joints) but this robot gives {size} "
                          f"({arm.robot.n_arm} joints); train one for it with "
                          f"`uavarm train --agent dqn`")
    try:
        model = DQN.load(p, device="cpu")
    except Exception as exc:  # the library raises many kinds for a bad zip
        raise UavarmError(f"{p}: cannot be loaded ({type(exc).__name__}: {exc})") from None
    if model.observation_space.shape != (size,):
        raise UavarmError(f"{p}: the agent's observation space {model.observation_space.shape} "
                          f"does not match the robot's ({size},)")
    return policy_controller(model, scenario, base, s, robot=robot, name=name), meta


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
