"""Digests of what a study's cells read: a scenario, a file, a trajectory. They enter a study's
digest (:meth:`uavarm.studies.runner.Study.digest`), so that a study directory is never resumed
with other inputs."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path

import numpy as np


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("uavarm")
    except metadata.PackageNotFoundError:
        return "?"


def file_digest(path: str | os.PathLike[str]) -> str:
    """The hex SHA-256 of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def text_digest(text: str) -> str:
    """The hex SHA-256 of a text (UTF-8)."""
    return hashlib.sha256(text.encode()).hexdigest()


def scenario_digest(scenario) -> str:
    """The hex SHA-256 of a scenario: every section and key, the robot's URDF bytes (not its
    path), the target's samples (so a CSV target's contents count) and the uavarm version that
    reads it. Where the scenario file lies does not count: the same task moved, or with its
    URDF in another folder, has the same digest."""
    from uavarm.errors import UavarmError
    from uavarm.robots import find_urdf

    fields = dataclasses.asdict(scenario)
    for key in ("source", "base_dir"):
        fields.pop(key, None)
    try:
        fields["robot"] = file_digest(find_urdf(scenario.robot, relative_to=scenario.base_dir))
    except (UavarmError, OSError):
        pass  # not a file: its name stands for it
    fields["uavarm"] = _version()
    h = hashlib.sha256(json.dumps(fields, sort_keys=True, default=str).encode())
    target = scenario.build_target()
    h.update(np.ascontiguousarray(target.t).tobytes())
    h.update(np.ascontiguousarray(target.p).tobytes())
    return h.hexdigest()


def trajectory_digest(trajectory) -> str:
    """The hex SHA-256 of a base trajectory's times and samples."""
    h = hashlib.sha256()
    for f in dataclasses.fields(trajectory):
        value = getattr(trajectory, f.name)
        if isinstance(value, np.ndarray):
            h.update(f.name.encode())
            h.update(np.ascontiguousarray(value, dtype=float).tobytes())
    return h.hexdigest()
