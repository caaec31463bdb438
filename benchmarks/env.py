"""Speed of the Gymnasium environment against the raw closed loop, in one run. Prints JSON.

* ``raw``: :func:`uavarm.sim.simulate` with :class:`~uavarm.control.policy.PolicyArm` (the same
  observation and joint-motion torques as the environment) over the default scenario's 10 s,
  200 arm periods: the loop the environment must not slow down.
* ``env``: the same policy through ``gymnasium.make("uavarm/ArmTracking-v0")`` (with
  Gymnasium's wrappers), one environment; overhead = env time / raw time - 1 (goal <= 15 %).
* ``sync`` / ``async``: ``gymnasium.make_vec`` with 2 environments; throughput in env steps per
  second against one environment (goal for async on 2 cores: >= 1.6x).

Each figure is the best of ``--repeat`` runs (this machine's speed varies), every ratio taken
within the run. The base trajectory is ``tests/data/default_plan.csv``; the condition is
``free`` (compensated base, true pose), the policy a fixed function of the observation.

    uv run python benchmarks/env.py [--repeat 3] [--steps 600]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import uavarm.envs  # noqa: F401  (registers the environment)
from uavarm.control.policy import PolicyArm
from uavarm.envs import ENV_ID, ArmTrackingEnv
from uavarm.sim import simulate

PLAN = str(Path(__file__).resolve().parent.parent / "tests" / "data" / "default_plan.csv")
CONDITION = "free"


def _policy(n_actions: int, size: int):
    w = np.random.default_rng(0).standard_normal((n_actions, size)) * 1e-3
    hold = (n_actions - 1) // 2

    def act(obs):  # mostly "hold", a fixed function of the observation
        s = w @ obs
        return int(np.argmax(s)) if s.max() > 0.05 else hold
    return act


def raw_loop(env: ArmTrackingEnv, repeat: int) -> tuple[float, int]:
    best, steps = np.inf, 0
    for _ in range(repeat):
        arm = PolicyArm(env.robot, env.target, env.base,
                        _policy(env.action_space.n, env.observation_space.shape[0]),
                        step=env.joint_step, preview=env.preview,
                        pole=env.scenario.simulation.arm_pole,
                        torque_rate=env.scenario.simulation.arm_torque_rate)
        began = time.perf_counter()
        r = simulate(env.robot, env.base, env.target, arm, env.plant.settings, env.disturbance,
                     base_control=env.plant._bctl, seed=0)
        best = min(best, time.perf_counter() - began)
        steps = r.arm_t.size - 1
    return best, steps


def one_env(repeat: int) -> tuple[float, int]:
    best, steps = np.inf, 0
    for _ in range(repeat):
        env = gym.make(ENV_ID, base=PLAN, condition=CONDITION)
        act = _policy(env.action_space.n, env.observation_space.shape[0])
        began = time.perf_counter()
        obs, _ = env.reset(seed=0)
        n, done = 0, False
        while not done:
            obs, _, term, trunc, _ = env.step(act(obs))
            n += 1
            done = term or trunc
        best = min(best, time.perf_counter() - began)
        steps = n
        env.close()
    return best, steps


def vector(mode: str, steps: int, repeat: int) -> float:
    """Env steps per second of 2 environments, ``steps`` vector steps each run."""
    best = 0.0
    for _ in range(repeat):
        envs = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode=mode, base=PLAN,
                            condition=CONDITION)
        act = _policy(envs.single_action_space.n, envs.single_observation_space.shape[0])
        obs, _ = envs.reset(seed=[0, 1])
        began = time.perf_counter()
        for _ in range(steps):
            obs, *_ = envs.step(np.array([act(o) for o in obs]))  # autoreset at the end
        best = max(best, 2 * steps / (time.perf_counter() - began))
        envs.close()
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--steps", type=int, default=600, help="vector steps per vectorised run")
    args = ap.parse_args()
    probe = ArmTrackingEnv(base=PLAN, condition=CONDITION)
    raw_s, raw_steps = raw_loop(probe, args.repeat)
    env_s, env_steps = one_env(args.repeat)
    single = env_steps / env_s
    sync = vector("sync", args.steps, args.repeat)
    asyn = vector("async", args.steps, args.repeat)
    out = {
        "cores": os.cpu_count(), "condition": CONDITION, "repeat": args.repeat,
        "raw_loop": {"arm_periods": raw_steps, "seconds": raw_s,
                     "periods_per_second": raw_steps / raw_s},
        "one_env": {"steps": env_steps, "seconds": env_s, "steps_per_second": single,
                    "overhead_vs_raw_pct": 100.0 * (env_s / raw_s * raw_steps / env_steps
                                                    - 1.0)},
        "sync_2": {"steps_per_second": sync, "vs_one_env": sync / single},
        "async_2": {"steps_per_second": asyn, "vs_one_env": asyn / single},
        "goals": {"overhead_le_15pct": None, "async_ge_1.6x": asyn / single >= 1.6},
    }
    out["goals"]["overhead_le_15pct"] = out["one_env"]["overhead_vs_raw_pct"] <= 15.0
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
