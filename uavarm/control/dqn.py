"""A deep Q-network for the arm: Stable-Baselines3's DQN, trained on :mod:`uavarm.envs` by
:mod:`uavarm.agents.training`; here its settings, its observation scaling, and a saved agent
loaded and flown as an arm controller.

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
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uavarm.control.policy import PolicyArm
from uavarm.disturbance import CONDITION_NAMES
from uavarm.errors import LearningError, UavarmError

DEEP_HINT = ('the deep-RL agent needs the optional extra "deep": run `uv sync --extra deep` '
             '(or `pip install "uavarm[deep]"`)')
AGENT_FILE, META_FILE = "dqn.zip", "dqn.json"
WEIGHTS_ENTRY = "policy.pth"  # the policy's weights inside the agent's zip (tensors only)
MAX_WEIGHTS_BYTES = 256 << 20  # [bytes] refused beyond: a policy of this kind is < 10 MB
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
        bad = [c for c in self.conditions if c not in CONDITION_NAMES]
        if not self.conditions or bad:
            raise LearningError(f"dqn: conditions {bad or '(none)'} are not among "
                                f"{', '.join(CONDITION_NAMES)}")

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


def policy_controller(model, scenario, base, s: DqnSettings, scale=None, robot=None,
                      name: str = "dqn"):
    """The agent as a closed-loop arm controller on ``scenario``'s robot (or ``robot``)."""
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
    """The agent directory for robot ``robot`` (a variant's name or a URDF path): with
    ``agents``, ``agents`` itself when it holds ``dqn.zip``, else ``agents/<stem>/``, and
    nothing else (an agent asked for is never replaced by the shipped one); without it, the
    shipped one. ``None`` when there is none."""
    stem = Path(str(robot)).stem
    if agents is not None:
        places = [Path(agents), Path(agents) / stem]
    else:
        places = [SHIPPED_AGENTS / stem]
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

    Nothing in the files runs. Stable-Baselines3's own ``DQN.load`` unpickles objects that the
    zip carries (its schedules, its spaces), so a crafted zip could run code; here the policy is
    built anew from the agent's description (``dqn.json``, plain JSON: the network's layer
    sizes) and this robot's observation and action spaces, and only its weights are read, from
    the zip's ``policy.pth`` with ``torch.load(..., weights_only=True)``, which refuses
    anything but tensors.

    Raises
    ------
    UavarmError
        A missing extra, a missing or unreadable file, weights that are not a plain tensor file
        of this network, or an agent trained for another observation space (another arm)
        than ``scenario``'s robot.
    """
    require_deep()
    import io
    import warnings
    import zipfile

    import torch
    from gymnasium import spaces
    from stable_baselines3.dqn.policies import DQNPolicy

    p = Path(path)
    if p.is_dir():
        p = p / AGENT_FILE
    meta_path = p.with_name(META_FILE)
    if not p.is_file() or not meta_path.is_file():
        raise UavarmError(f"{p}: no saved agent here (needs {AGENT_FILE} and {META_FILE})")
    try:
        meta = json.loads(meta_path.read_text())
        s = DqnSettings.from_dict(meta["settings"])
    except (ValueError, KeyError, TypeError, AttributeError, LearningError) as exc:
        raise UavarmError(f"{meta_path}: not an agent's description ({exc})") from None
    robot = robot if robot is not None else scenario.load_robot()  # once, for both below
    arm = policy_controller(None, scenario, base, s, robot=robot, name=name)
    size = arm.observe.size
    if meta.get("observation_size") != size:
        raise UavarmError(f"{p}: the agent observes {meta.get('observation_size')} entries "
                          f"({meta.get('n_arm')} joints) but this robot gives {size} "
                          f"({arm.robot.n_arm} joints); train one for it with "
                          f"`uavarm train --agent dqn`")
    policy = DQNPolicy(spaces.Box(-_OBS_CLIP, _OBS_CLIP, (size,), np.float32),
                       spaces.Discrete(arm.motion.n_actions), lambda _: 0.0,
                       net_arch=list(s.net_arch))
    try:
        with zipfile.ZipFile(p) as z:
            info = z.getinfo(WEIGHTS_ENTRY)
            if info.file_size > MAX_WEIGHTS_BYTES:
                raise UavarmError(f"{p}: its {WEIGHTS_ENTRY} has {info.file_size} bytes, more "
                                  f"than the {MAX_WEIGHTS_BYTES} a policy of this size needs")
            blob = z.read(WEIGHTS_ENTRY)
        with warnings.catch_warnings():  # torch's notes on a foreign pickle: the error says it
            warnings.simplefilter("ignore")
            state = torch.load(io.BytesIO(blob), map_location="cpu", weights_only=True)
        policy.load_state_dict(state)
    except UavarmError:
        raise
    except Exception as exc:  # a bad zip, a pickle that is not weights, another network
        text = str(exc).splitlines()[0] if str(exc) else ""
        raise UavarmError(f"{p}: its weights cannot be loaded ({type(exc).__name__}: "
                          f"{text[:200]})") from None
    policy.set_training_mode(False)
    return policy_controller(policy, scenario, base, s, robot=robot, name=name), meta
