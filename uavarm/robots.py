"""Find URDF variants by name or path and load them as :class:`AerialManipulator`."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from uavarm.errors import ModelError
from uavarm.model import GRAVITY, AerialManipulator, ThrustParameters

DEFAULT_ROBOT = "quadrotor_2link"


def urdf_dir() -> Path:
    """The folder of shipped URDF variants (``urdf/`` of the source tree, or the wheel's copy)."""
    here = Path(__file__).resolve().parent
    for cand in (here.parent / "urdf", here / "_urdf"):
        if cand.is_dir():
            return cand
    raise ModelError(f"the shipped urdf/ folder is missing next to {here}")


def variant_names() -> list[str]:
    """Names of the shipped variants (file stems in :func:`urdf_dir`), sorted."""
    return sorted(p.stem for p in urdf_dir().glob("*.urdf"))


def find_urdf(spec: str | os.PathLike[str], relative_to: str | os.PathLike[str] | None = None
              ) -> Path:
    """Resolve a robot spec: a shipped variant's name, or a URDF path.

    A relative path is taken relative to ``relative_to`` (e.g. the scenario file's folder) when
    given, else to the working directory.

    Raises
    ------
    ModelError
        When the spec is neither a shipped variant nor an existing file.
    """
    s = str(spec)
    if not s.endswith(".urdf") and os.sep not in s and "/" not in s:
        p = urdf_dir() / f"{s}.urdf"
        if p.is_file():
            return p
        raise ModelError(f"robot '{s}' is not a shipped variant ({', '.join(variant_names())}) "
                         f"nor a .urdf path")
    p = Path(s)
    if not p.is_absolute() and relative_to is not None:
        p = Path(relative_to) / p
    if not p.is_file():
        raise ModelError(f"{p}: no such file")
    return p


def load_robot(spec: str | os.PathLike[str] = DEFAULT_ROBOT,
               relative_to: str | os.PathLike[str] | None = None, ee_frame: str | None = None,
               thrust: ThrustParameters | None = None,
               lock: Mapping[str, float] | None = None,
               allow_no_hover: bool = False) -> AerialManipulator:
    """Load a shipped variant by name, or a URDF by path (see :func:`find_urdf`), with the
    joints in ``lock`` (name -> angle [rad]) held fixed.

    Raises
    ------
    ModelError
        For a URDF that cannot be loaded, and for a vehicle whose rotors cannot hold its weight
        at hover (:func:`check_hover`) unless ``allow_no_hover``.
    """
    robot = AerialManipulator.from_urdf(find_urdf(spec, relative_to), ee_frame, thrust, lock)
    if not allow_no_hover:
        check_hover(robot)
    return robot


def check_hover(robot: AerialManipulator) -> None:
    """Refuse a vehicle whose rotors, at full thrust, cannot hold its weight at hover.

    Raises
    ------
    ModelError
        Naming the file, the weight [N] and the full thrust [N].
    """
    weight = robot.total_mass * GRAVITY  # [N]
    if weight > robot.thrust.max_total_thrust:
        raise ModelError(f"{robot.source}: the vehicle weighs {weight:.4g} N "
                         f"({robot.total_mass:.4g} kg) and its rotors give at most "
                         f"{robot.thrust.max_total_thrust:.4g} N: it cannot hover "
                         f"({100 * weight / robot.thrust.max_total_thrust:.0f} % of full "
                         f"thrust); pass --allow-no-hover (or [uav] allow_no_hover = true) to "
                         f"load it anyway")
