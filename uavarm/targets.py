"""End-effector target trajectories in the world frame: line, arc, polyline and CSV.

A :class:`Target` holds samples at the arm's control period: times ``t`` (N,) [s], positions
``p`` (N, 2) and velocities ``v`` (N, 2) as (x, z) in metres and metres per second. Line, arc and
polyline targets are traversed at constant speed along their length over ``duration``.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uavarm._io import input_problem
from uavarm.errors import TargetError
from uavarm.limits import MAX_INPUT_BYTES, MAX_TARGET_SAMPLES

KINDS = ("line", "arc", "polyline", "csv")


@dataclass(frozen=True, eq=False)
class Target:
    """A sampled EE target trajectory.

    Attributes
    ----------
    t : ndarray (N,)
        Sample times [s], strictly increasing, N >= 2.
    p : ndarray (N, 2)
        Target positions (x, z) [m] in the world.
    v : ndarray (N, 2)
        Target velocities [m/s].
    kind : str
        How it was made (line, arc, polyline, csv).

    Raises
    ------
    TargetError
        On NaN or infinite values, times that do not increase, fewer than two samples or
        mismatched shapes.
    """

    t: NDArray[np.float64]
    p: NDArray[np.float64]
    v: NDArray[np.float64]
    kind: str = "polyline"

    def __post_init__(self) -> None:
        t = np.array(self.t, dtype=float)
        p = np.array(self.p, dtype=float)
        v = np.array(self.v, dtype=float)
        if t.ndim != 1 or t.size < 2:
            raise TargetError(f"target: needs at least two samples, got {t.size}")
        if p.shape != (t.size, 2) or v.shape != (t.size, 2):
            raise TargetError(f"target: p and v must be ({t.size}, 2), got {p.shape} and "
                              f"{v.shape}")
        for name, arr in (("t", t), ("p", p), ("v", v)):
            if not np.all(np.isfinite(arr)):
                k = int(np.argwhere(~np.isfinite(arr))[0][0])
                raise TargetError(f"target: {name} is not finite at sample {k}")
        if np.any(np.diff(t) <= 0.0):
            k = int(np.argmax(np.diff(t) <= 0.0)) + 1
            raise TargetError(f"target: time does not increase at sample {k} "
                              f"(t = {t[k - 1]} then {t[k]} s)")
        for name, arr in (("t", t), ("p", p), ("v", v)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t.size)

    @property
    def dt(self) -> float:
        """Mean sample period [s] (the control period for generated targets)."""
        return float((self.t[-1] - self.t[0]) / (self.n - 1))

    @property
    def duration(self) -> float:
        """t[-1] - t[0] [s]."""
        return float(self.t[-1] - self.t[0])

    @property
    def length(self) -> float:
        """Length of the sampled path [m]."""
        return float(np.linalg.norm(np.diff(self.p, axis=0), axis=1).sum())

    def position_at(self, t: ArrayLike) -> NDArray[np.float64]:
        """Target position (..., 2) [m] at times ``t`` [s], linear between samples.

        Times outside [t[0], t[-1]] take the first or last sample.
        """
        tq = np.asarray(t, dtype=float)
        return np.stack((np.interp(tq, self.t, self.p[:, 0]), np.interp(tq, self.t, self.p[:, 1])),
                        axis=-1)


def _times(duration: float, dt: float) -> NDArray[np.float64]:
    if not (math.isfinite(duration) and duration > 0.0):
        raise TargetError(f"target: duration must be > 0 s, got {duration}")
    if not (math.isfinite(dt) and 0.0 < dt <= duration):
        raise TargetError(f"target: dt must be in (0, duration = {duration}] s, got {dt}")
    n = int(round(duration / dt))
    if n + 1 > MAX_TARGET_SAMPLES:
        raise TargetError(f"target: duration {duration:g} s / dt {dt:g} s gives {n + 1} samples; "
                          f"at most {MAX_TARGET_SAMPLES}")
    if abs(n * dt - duration) > 1e-9 * max(1.0, duration):
        raise TargetError(f"target: duration {duration} s is not a whole number of dt = {dt} s")
    return np.arange(n + 1) * dt


def _points(points: ArrayLike, what: str, min_points: int = 2) -> NDArray[np.float64]:
    try:
        pts = np.array(points, dtype=float)
    except (TypeError, ValueError):
        raise TargetError(f"target: {what} must be a list of [x, z] pairs") from None
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise TargetError(f"target: {what} must be a list of [x, z] pairs, got shape "
                          f"{pts.shape}")
    if len(pts) < min_points:
        raise TargetError(f"target: {what} needs at least {min_points} points, got {len(pts)}")
    if not np.all(np.isfinite(pts)):
        raise TargetError(f"target: {what} holds a value that is not finite")
    return pts


def polyline(points: ArrayLike, duration: float, dt: float) -> Target:
    """Constant-speed traversal of a polyline through ``points`` [(x, z), ...] in ``duration``."""
    pts = _points(points, "points")
    seg = np.diff(pts, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    if np.any(seg_len <= 0.0):
        k = int(np.argmax(seg_len <= 0.0))
        raise TargetError(f"target: points {k} and {k + 1} coincide")
    t = _times(duration, dt)
    total = seg_len.sum()
    speed = total / duration
    s = np.minimum(t * speed, total)
    knots = np.concatenate(([0.0], np.cumsum(seg_len)))
    p = np.stack((np.interp(s, knots, pts[:, 0]), np.interp(s, knots, pts[:, 1])), axis=1)
    # velocity of the segment each sample is on (the outgoing one at a corner, the last at the end)
    k = np.clip(np.searchsorted(knots, s, side="right") - 1, 0, len(seg) - 1)
    v = seg[k] / seg_len[k, None] * speed
    return Target(t, p, v, "polyline")


def line(start: ArrayLike, end: ArrayLike, duration: float, dt: float) -> Target:
    """Constant-speed straight line from ``start`` to ``end`` (x, z) [m]."""
    tgt = polyline([start, end], duration, dt)
    return Target(tgt.t, tgt.p, tgt.v, "line")


def arc(center: ArrayLike, radius: float, start_deg: float, end_deg: float, duration: float,
        dt: float) -> Target:
    """Constant-speed circular arc.

    Angles are in degrees from +x toward +z; ``end_deg < start_deg`` runs clockwise. The point at
    angle a is ``center + radius (cos a, sin a)``.
    """
    c = _points([center], "center", 1)[0]
    if not (math.isfinite(radius) and radius > 0.0):
        raise TargetError(f"target: radius must be > 0 m, got {radius}")
    if not (math.isfinite(start_deg) and math.isfinite(end_deg)) or start_deg == end_deg:
        raise TargetError(f"target: start_deg and end_deg must differ, got {start_deg}, {end_deg}")
    t = _times(duration, dt)
    a0, a1 = math.radians(start_deg), math.radians(end_deg)
    rate = (a1 - a0) / duration  # [rad/s]
    a = a0 + rate * t
    p = c + radius * np.stack((np.cos(a), np.sin(a)), axis=1)
    v = radius * rate * np.stack((-np.sin(a), np.cos(a)), axis=1)
    return Target(t, p, v, "arc")


def from_csv(path: str | os.PathLike[str], dt: float | None = None) -> Target:
    """Read a target from a CSV file with a header ``t,x,z`` (seconds, metres).

    With ``dt`` the samples are resampled (linearly) onto a grid of period ``dt`` starting at the
    first time; velocities are central differences.

    Raises
    ------
    TargetError
        A missing file, missing columns, a value that is not a number (names the row), NaN, time
        not increasing, fewer than two rows.
    """
    p = Path(path)
    if why := input_problem(p, MAX_INPUT_BYTES):
        raise TargetError(f"{p}: {why}")
    try:
        with p.open(newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            header = [h.strip() for h in (reader.fieldnames or [])]
            missing = [c for c in ("t", "x", "z") if c not in header]
            if missing:
                raise TargetError(f"{p}: missing column(s) {', '.join(missing)}; the header must "
                                  f"name t, x, z")
            rows = []
            for i, row in enumerate(reader, start=2):
                row = {k.strip(): v for k, v in row.items() if k is not None}
                try:
                    rows.append([float(row["t"]), float(row["x"]), float(row["z"])])
                except (TypeError, ValueError):
                    raise TargetError(f"{p}: row {i} holds a value that is not a number: "
                                      f"{row}") from None
    except FileNotFoundError:
        raise TargetError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise TargetError(f"{p}: cannot be read ({exc})") from None
    data = np.array(rows, dtype=float).reshape(-1, 3)
    if len(data) < 2:
        raise TargetError(f"{p}: needs at least two rows, got {len(data)}")
    if not np.all(np.isfinite(data)):
        i = int(np.argwhere(~np.isfinite(data))[0][0]) + 2
        raise TargetError(f"{p}: row {i} holds NaN or an infinite value")
    t, pts = data[:, 0], data[:, 1:]
    if np.any(np.diff(t) <= 0.0):
        i = int(np.argmax(np.diff(t) <= 0.0)) + 3
        raise TargetError(f"{p}: time does not increase at row {i}")
    if dt is not None:
        n = int(math.floor((t[-1] - t[0]) / dt + 1e-9))
        if n < 1:
            raise TargetError(f"{p}: spans {t[-1] - t[0]} s, less than one dt = {dt} s")
        if n + 1 > MAX_TARGET_SAMPLES:
            raise TargetError(f"{p}: spans {t[-1] - t[0]:g} s, {n + 1} samples of dt = {dt:g} "
                              f"s; at most {MAX_TARGET_SAMPLES}")
        grid = t[0] + np.arange(n + 1) * dt
        pts = np.stack((np.interp(grid, t, pts[:, 0]), np.interp(grid, t, pts[:, 1])), axis=1)
        t = grid
    v = np.gradient(pts, t, axis=0)
    return Target(t, pts, v, "csv")
