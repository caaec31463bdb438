"""Arm controllers: the model-based tabular Q-learner (:mod:`uavarm.control.qlearning`).

Subpackages are imported on demand so that ``import uavarm.control`` stays light (numba loads
only with the Q-learner).
"""

#: The arm controllers by name: the Q-learner, the CasADi MPC, computed torque on the IK
#: (built by :func:`uavarm.experiments.build_arm_controller`; kept here, light, for the CLI).
ARM_CONTROLLERS = ("rl", "mpc", "baseline")
#: ... and a trained deep-RL agent (``uavarm train --agent dqn``; the optional extra ``deep``).
TRACK_CONTROLLERS = (*ARM_CONTROLLERS, "dqn")
