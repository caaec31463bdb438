"""Plans kept by what they depend on, so that ``track``, ``train`` and ``compare`` after ``plan``
reuse the plan instead of searching again.

A plan's key is the SHA-256 of everything :func:`uavarm.planning.plan_scenario` reads: the
scenario's robot, seed, ``[target]`` (and the target's samples, so a CSV target's contents
count), ``[[obstacles]]``, ``[region]``, ``[planner]``, ``lock`` and ``[uav]``; the URDF's
bytes and the thrust parameters; the seed and planner asked for; the versions of the libraries
the search runs on (OMPL, NumPy, SciPy, Shapely, Pinocchio) and the source of the planning code
(``planners/`` and the uavarm modules the region is built from). Any change to one of them is a
new key, so a stale plan is never reused.

The cache holds one ``<key>.csv`` per plan (the base trajectory, every channel at full
precision: :meth:`BaseTrajectory.to_csv`, which writes atomically) under
``cache_root() / "plans"`` (``$UAVARM_CACHE`` or ``~/.cache/uavarm``, as the MPC's compiled
solvers). A file that cannot be read is planned again and replaced.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

from planners.errors import InvalidParameterError, TrajectoryFileError
from planners.trajectory import BaseTrajectory
from uavarm._io import cache_root
from uavarm.model import AerialManipulator
from uavarm.scenario import Scenario

_ROOT = Path(__file__).resolve().parent
#: The code a plan depends on (besides the libraries): the planners package and these modules.
_CODE = ("planning.py", "feasible.py", "scenario.py", "targets.py", "model.py", "urdf_tree.py")
_LIBRARIES = ("ompl", "numpy", "scipy", "shapely", "pin")
_code_digest: str | None = None


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "?"


def _code_hash() -> str:
    global _code_digest  # the package's source does not change while it runs
    if _code_digest is None:
        h = hashlib.sha256()
        files = sorted((_ROOT.parent / "planners").rglob("*.py")) + [_ROOT / f for f in _CODE]
        for f in files:
            h.update(f.name.encode())
            h.update(f.read_bytes())
        _code_digest = h.hexdigest()
    return _code_digest


def plan_key(scenario: Scenario, robot: AerialManipulator, *, seed: int | None = None,
             algorithm: str | None = None) -> str:
    """The hex SHA-256 that names the plan of ``scenario`` for ``robot`` (module docstring)."""
    fields = {k: dataclasses.asdict(getattr(scenario, k)) if dataclasses.is_dataclass(
        getattr(scenario, k)) else getattr(scenario, k)
        for k in ("robot", "seed", "target", "region", "planner", "uav", "lock")}
    fields["obstacles"] = [dataclasses.asdict(o) for o in scenario.obstacles]
    fields["asked"] = {"seed": scenario.seed if seed is None else seed,
                       "algorithm": scenario.planner.algorithm if algorithm is None
                       else algorithm}
    fields["thrust"] = dataclasses.asdict(robot.thrust)
    fields["versions"] = {d: _version(d) for d in _LIBRARIES}
    h = hashlib.sha256(json.dumps(fields, sort_keys=True, default=str).encode())
    src = Path(robot.source)
    h.update(src.read_bytes() if src.is_file() else robot.source.encode())
    target = scenario.build_target()
    h.update(target.t.tobytes())
    h.update(target.p.tobytes())
    h.update(_code_hash().encode())
    return h.hexdigest()


def plan_cache_dir() -> Path:
    """Where cached plans are kept: :func:`uavarm._io.cache_root` ``/ "plans"``."""
    return cache_root() / "plans"


def store(key: str, trajectory: BaseTrajectory, folder: Path | None = None) -> Path | None:
    """Keep ``trajectory`` under ``key``; a cache that cannot be written is skipped (None)."""
    folder = plan_cache_dir() if folder is None else Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        return trajectory.to_csv(folder / f"{key}.csv")
    except OSError:
        return None


def lookup(key: str, folder: Path | None = None) -> BaseTrajectory | None:
    """The plan kept under ``key``, or None (absent or unreadable)."""
    path = (plan_cache_dir() if folder is None else Path(folder)) / f"{key}.csv"
    if not path.is_file():
        return None
    try:
        return BaseTrajectory.from_csv(path)
    except (OSError, TrajectoryFileError, InvalidParameterError, ValueError):
        return None


def planned_trajectory(scenario: Scenario, robot: AerialManipulator | None = None, *,
                       seed: int | None = None, algorithm: str | None = None,
                       replan: bool = False, folder: Path | None = None,
                       say: Callable[[str], Any] = lambda s: None
                       ) -> tuple[BaseTrajectory, bool]:
    """The scenario's base trajectory: from the cache when its key is there (and not
    ``replan``), else planned (:func:`uavarm.planning.plan_scenario`) and kept.

    Returns
    -------
    (trajectory, True when it came from the cache)

    Raises
    ------
    The errors of :func:`uavarm.planning.plan_scenario`.
    """
    from uavarm.planning import plan_scenario

    robot = robot if robot is not None else scenario.load_robot()
    key = plan_key(scenario, robot, seed=seed, algorithm=algorithm)
    if not replan:
        hit = lookup(key, folder)
        if hit is not None:
            say(f"reusing the cached plan {key[:12]} of {scenario.name} (--replan plans again)")
            return hit, True
    say(f"planning the base trajectory of {scenario.name} ...")
    sp = plan_scenario(scenario, robot, seed=seed, algorithm=algorithm)
    store(key, sp.trajectory, folder)
    return sp.trajectory, False
