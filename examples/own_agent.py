"""Train and evaluate an agent of your own on the Gymnasium environment: a joint-space PD law
on the torque actions (``action="box"``) whose two gains are found by random search on the
episode return, then flown on a seed the search never saw.

    uv run python examples/own_agent.py              # 12 candidates
    uv run python examples/own_agent.py --quick      # 3 candidates on 1 s episodes
"""

import argparse

import gymnasium as gym
import numpy as np

import uavarm.envs  # noqa: F401 (registers "uavarm/ArmTracking-v0")

parser = argparse.ArgumentParser(description="Random search for a PD agent's gains.")
parser.add_argument("--quick", action="store_true", help="3 candidates, 1 s episodes")
args = parser.parse_args()
candidates, steps = (3, 20) if args.quick else (12, None)

env = gym.make("uavarm/ArmTracking-v0", action="box", condition="free, gusts")
n = env.unwrapped.robot.n_arm  # observation: angles, rates, reference angles, ... (docs)
low, high = env.action_space.low, env.action_space.high


def act(obs: np.ndarray, kp: float, kd: float) -> np.ndarray:
    q, qd, ref = obs[:n], obs[n:2 * n], obs[2 * n:3 * n]
    return np.clip(kp * (ref - q) - kd * qd, low, high).astype(env.action_space.dtype)


def episode(kp: float, kd: float, seed: int) -> tuple[float, dict]:
    obs, info = env.reset(seed=seed)
    total, k = 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(act(obs, kp, kd))
        total, k = total + float(reward), k + 1
        if terminated or truncated or (steps is not None and k >= steps):
            return total / k, info


rng = np.random.default_rng(0)
best = None
for c in range(candidates):
    kp, kd = float(rng.uniform(5.0, 60.0)), float(rng.uniform(0.5, 6.0))
    ret, _ = episode(kp, kd, seed=c)
    print(f"candidate {c}: kp {kp:5.1f} N m/rad, kd {kd:4.2f} N m s/rad -> mean reward {ret:.2f}")
    if best is None or ret > best[0]:
        best = (ret, kp, kd)
_, kp, kd = best
ret, info = episode(kp, kd, seed=10_001)  # a seed the search never saw
print(f"best gains kp {kp:.1f}, kd {kd:.2f}: mean reward {ret:.2f} of 10 on an unseen seed")
