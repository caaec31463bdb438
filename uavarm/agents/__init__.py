"""Trained agents, one folder per robot (``quadrotor_2link/dqn.zip`` and its description), and
the code that trains them (:mod:`uavarm.agents.training`)."""
