"""Gymnasium environments of uavarm, registered on import::

    import gymnasium as gym
    import uavarm.envs  # registers "uavarm/ArmTracking-v0"

    env = gym.make("uavarm/ArmTracking-v0", base="plan.csv", condition="free")

:class:`ArmTrackingEnv` documents the keyword arguments, the spaces, the reward and the
episode's end.
"""

from __future__ import annotations

import gymnasium as gym

from uavarm.envs.arm_tracking import CONDITIONS, ArmTrackingEnv

ENV_ID = "uavarm/ArmTracking-v0"

if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="uavarm.envs.arm_tracking:ArmTrackingEnv",
                 disable_env_checker=False)

__all__ = ["CONDITIONS", "ENV_ID", "ArmTrackingEnv"]
