"""Exception types of uavarm.

Every error a user can cause (a bad file, a bad value, an unreachable target) is raised as a
subclass of :class:`UavarmError`, with a one-line message that names the file, field or value.
The CLI prints that line and exits with code 2.
"""

from __future__ import annotations


class UavarmError(Exception):
    """Base class of every error of the user's making that uavarm reports."""


class ModelError(UavarmError, ValueError):
    """A URDF cannot be turned into an :class:`~uavarm.model.AerialManipulator`.

    Raised for a missing or malformed file, a missing or extra base joint, an arm joint whose axis
    is not along ±y, a non-positive mass or inertia, or an end-effector frame that does not exist.
    """


class UnreachableError(UavarmError, ValueError):
    """No arm configuration inside the joint limits puts the end effector on the target."""


class TargetError(UavarmError, ValueError):
    """An EE target trajectory is malformed (NaN, time not increasing, too few points)."""


class FeasibilityError(UavarmError, ValueError):
    """Some target sample cannot be reached from any allowed base position."""


class ScenarioError(UavarmError, ValueError):
    """A scenario file fails validation: the message names the file, the key and what is allowed."""


class LearningError(UavarmError, ValueError):
    """Q-learning settings are out of range (episodes <= 0, a learning rate outside (0, 1], a
    discount outside [0, 1], fewer than two bins, ...) or the MDP cannot be built."""


class CheckpointError(UavarmError, ValueError):
    """A training checkpoint is missing, corrupt, or was written for another MDP or settings."""


class SimulationError(UavarmError, ValueError):
    """Closed-loop settings or inputs are unusable: a rate that does not divide the physics rate,
    a negative noise, an unknown mode or controller, a base trajectory that does not cover the
    target or leaves the arm's reach, a flight log that cannot be used."""


class AnimationError(UavarmError, ValueError):
    """A run cannot be read or rendered as a video (a missing file or column, no encoder, an
    output that cannot be written)."""
