"""Exceptions raised by the :mod:`planners` package.

Every exception a user can provoke with bad input derives from :class:`ValueError`; failures of
the planner on valid input derive from :class:`RuntimeError`.
"""

from __future__ import annotations

__all__ = [
    "InvalidParameterError",
    "NoPathError",
    "PlanningError",
    "SmoothingError",
    "StartError",
    "TrajectoryFileError",
    "TrajectoryLimitError",
]


class InvalidParameterError(ValueError):
    """A parameter (a dataclass field or a function argument) has an invalid value."""


class TrajectoryLimitError(ValueError):
    """A trajectory violates a vehicle limit (pitch, thrust or speed).

    Parameters
    ----------
    message
        Human-readable description.
    limit
        Which limit: ``"pitch"``, ``"thrust"`` or ``"speed"``.
    time
        Time of the worst violation [s].
    value
        Value reached at that time (rad, N or m/s).
    allowed
        The limit itself, in the same unit.
    """

    def __init__(self, message: str, limit: str, time: float, value: float, allowed: float):
        super().__init__(message)
        self.limit = limit
        self.time = time
        self.value = value
        self.allowed = allowed

    def __reduce__(self):  # keep the extra fields when pickled across processes
        return (type(self), (self.args[0], self.limit, self.time, self.value, self.allowed))


class TrajectoryFileError(ValueError):
    """A trajectory file cannot be read; the message names the file, the row and the column."""


class PlanningError(RuntimeError):
    """The planner found no valid plan; the message says in one line what failed.

    The subclasses tell the classes of failure apart: :class:`StartError`,
    :class:`NoPathError` and :class:`SmoothingError`.
    """


class StartError(PlanningError):
    """The start state is invalid: outside the region, or in collision at ``t0``."""


class NoPathError(PlanningError):
    """The search found no path from the start to ``t1`` that passes the dense re-check.

    Parameters
    ----------
    message
        One line.
    proof
        ``""``, or the proof that no path exists at all (a reason of
        :func:`planners.solvability.find_blocking`: ``"region closed"``, ``"unreachable"``,
        ``"start ttc"``, ...), or ``"region nearly closed"`` when no proof was found but at
        some instant the obstacles leave almost none of the region free.
    """

    def __init__(self, message: str, proof: str = ""):
        super().__init__(message)
        self.proof = proof

    def __reduce__(self):  # keep the proof when pickled across processes
        return (type(self), (self.args[0], self.proof))


class SmoothingError(PlanningError):
    """Searched paths were found, but none could be smoothed into a flyable trajectory.

    Parameters
    ----------
    message
        One line.
    kind
        What failed last: a vehicle limit (``"pitch"``, ``"thrust"``, ``"speed"``, or
        ``"limits"`` when the spline between the knots broke one), the corridor (``"region"``,
        ``"obstacle"``, ``"trust box"``) or ``"ttc"``; ``""`` if unknown.
    """

    def __init__(self, message: str, kind: str = ""):
        super().__init__(message)
        self.kind = kind

    def __reduce__(self):
        return (type(self), (self.args[0], self.kind))
