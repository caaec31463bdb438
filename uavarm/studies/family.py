"""A family of URDF variants as a study: a grid over the parameters of ``uavarm urdf``, every
variant compared on one task (``uavarm compare --family SPEC.toml``).

The spec is a TOML file::

    name = "arms"                     # the family's name: a safe name (its variants' prefix)
    from = "quadrotor_2link"          # the shipped variant the grid starts from
    scenario = "default"              # the task: an embedded scenario or a file (optional)
    conditions = ["prescribed", "free"]  # compare's conditions (default: these two)

    [grid]                            # one list per parameter; the family is their product
    length_scale = [0.8, 0.9, 1.0, 1.1]   # [-] multiplies every link length
    mass_scale = [0.5, 1.0, 1.5, 2.0]     # [-] the arm's masses and inertias
    mount = ["above", "below"]            # the arm on top, or hanging below the body

Grid keys: ``length_scale``, ``mount`` and the scalar parameters of
:class:`uavarm.urdf_gen.VariantParameters` (``mass_scale``, ``body_mass`` [kg],
``mount_offset`` [m], ``rotor_arm`` [m], ``max_thrust_per_side`` [N], ``pitch_limit`` [rad]).
"below" hangs the arm under the body (``arm_up`` false, the mount offset negated), as
``uavarm urdf --below`` does. Every variant is built, and its URDF loaded and checked, before
any cell runs.
"""

from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from uavarm._io import input_problem, read_toml, unsafe_name
from uavarm.disturbance import CONDITIONS
from uavarm.errors import ScenarioError
from uavarm.limits import MAX_INPUT_BYTES, MAX_TOML_DEPTH

#: Scalar fields of VariantParameters a grid may vary, with their units.
SCALAR_KEYS = {"mass_scale": "-", "body_mass": "kg", "mount_offset": "m", "rotor_arm": "m",
               "max_thrust_per_side": "N", "pitch_limit": "rad"}
GRID_KEYS = ("length_scale", "mount", *SCALAR_KEYS)
TOP_KEYS = ("name", "from", "scenario", "conditions", "grid", "description")
MOUNTS = ("above", "below")
DEFAULT_CONDITIONS = ("prescribed", "free")


class FamilyError(ScenarioError):
    """A family spec that cannot be used: one line naming the file and the key."""


@dataclass(frozen=True)
class Member:
    """One variant of a family: its name, its grid point (key -> value) and its URDF text."""

    name: str
    point: dict[str, Any]
    urdf_text: str


@dataclass(frozen=True)
class FamilySpec:
    """A validated family spec (module docstring)."""

    name: str
    base: str  # the shipped variant the grid starts from
    scenario: str | None  # the task (None: the compare's scenario)
    conditions: tuple[str, ...]
    grid: tuple[tuple[str, tuple[Any, ...]], ...]  # (key, values) in the file's order
    source: str = ""
    base_dir: Path = Path(".")

    @property
    def size(self) -> int:
        return math.prod(len(v) for _, v in self.grid)

    def members(self) -> list[Member]:
        """Every variant of the grid, built and checked (the URDF loads, the rotors hold it at
        hover), in the grid's order (the last key varies fastest).

        Raises
        ------
        FamilyError
            Naming the grid point whose parameters are refused.
        """
        from uavarm.errors import UavarmError
        from uavarm.model import AerialManipulator
        from uavarm.robots import check_hover
        from uavarm.urdf_gen import VARIANTS, to_urdf

        start = VARIANTS[self.base]
        keys = [k for k, _ in self.grid]
        out = []
        for values in itertools.product(*(v for _, v in self.grid)):
            point = dict(zip(keys, values, strict=True))
            changes: dict[str, Any] = {k: float(v) for k, v in point.items() if k in SCALAR_KEYS}
            if "length_scale" in point:
                changes["link_lengths"] = tuple(point["length_scale"] * x
                                                for x in start.link_lengths)
            if point.get("mount") == "below":
                changes.update(arm_up=False, mount_offset=-abs(start.mount_offset))
            elif point.get("mount") == "above":
                changes.update(arm_up=True, mount_offset=abs(start.mount_offset))
            name = member_name(self.name, point)
            where = f"{self.source}: grid point {_point_text(point)}"
            try:
                p = replace(start, name=name, description=f"family {self.name}: "
                                                           f"{_point_text(point)}", **changes)
                text = to_urdf(p)
                check_hover(AerialManipulator.from_xml(text, source=name))
            except (UavarmError, ValueError) as exc:
                raise FamilyError(f"{where}: {exc}") from None
            out.append(Member(name, point, text))
        return out


def _point_text(point: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                     for k, v in point.items())


def member_name(family: str, point: dict[str, Any]) -> str:
    """The variant name of a grid point, e.g. ``arms_length_scale0.8_mass_scale1.5_below``."""
    from uavarm._io import safe_stem

    parts = [family] + [str(v) if k == "mount" else f"{k}{v:g}" for k, v in point.items()]
    return safe_stem("_".join(parts))


def embedded_families() -> dict[str, Path]:
    """The family specs shipped in ``uavarm/families/``, by name."""
    return {p.stem: p for p in sorted((Path(__file__).resolve().parents[1] / "families")
                                      .glob("*.toml"))}


def find_family(spec: str | os.PathLike[str]) -> Path:
    """A family spec: a file, or the name of an embedded one (a name without a path separator
    or suffix that is not a file here)."""
    p = Path(spec)
    if not p.exists() and p.suffix == "" and p.name == str(spec) and \
            str(spec) in embedded_families():
        return embedded_families()[str(spec)]
    return p


def load_family(path: str | os.PathLike[str]) -> FamilySpec:
    """Read and check a family spec.

    Raises
    ------
    FamilyError
        One line naming the file and the key: an unreadable file, TOML that does not parse, an
        unknown key, an empty or non-list range, a value of the wrong kind, an unknown variant
        or condition.
    """
    from uavarm.urdf_gen import VARIANTS

    path = Path(path)
    if why := input_problem(path, MAX_INPUT_BYTES):
        raise FamilyError(f"{path}: {why}")
    try:
        raw = read_toml(path.read_text(encoding="utf-8"), MAX_TOML_DEPTH)
    except (ValueError, UnicodeDecodeError) as exc:
        raise FamilyError(f"{path}: not a TOML file: {exc}") from None
    for key in raw:
        if key not in TOP_KEYS:
            raise FamilyError(f"{path}: unknown key {key!r} (keys: {', '.join(TOP_KEYS)})")
    name = raw.get("name", path.stem)
    if not isinstance(name, str) or unsafe_name(name):
        raise FamilyError(f"{path}: name {unsafe_name(name) or 'must be a string'}")
    base = raw.get("from", "quadrotor_2link")
    if base not in VARIANTS:
        raise FamilyError(f"{path}: from = {base!r} is not a shipped variant "
                          f"({', '.join(VARIANTS)})")
    scenario = raw.get("scenario")
    if scenario is not None and not isinstance(scenario, str):
        raise FamilyError(f"{path}: scenario must be a scenario's name or file, got {scenario!r}")
    names = [c[0] for c in CONDITIONS]
    conditions = raw.get("conditions", list(DEFAULT_CONDITIONS))
    if not isinstance(conditions, list) or not conditions or \
            any(c not in names for c in conditions):
        raise FamilyError(f"{path}: conditions must be a non-empty list of {', '.join(names)}; "
                          f"got {conditions!r}")
    grid = raw.get("grid")
    if not isinstance(grid, dict) or not grid:
        raise FamilyError(f"{path}: [grid] must give at least one parameter "
                          f"({', '.join(GRID_KEYS)})")
    axes = []
    for key, values in grid.items():
        if key not in GRID_KEYS:
            raise FamilyError(f"{path}: unknown grid key {key!r} (keys: {', '.join(GRID_KEYS)})")
        if not isinstance(values, list) or not values:
            raise FamilyError(f"{path}: grid.{key} must be a non-empty list, got {values!r}")
        if len(set(map(repr, values))) != len(values):
            raise FamilyError(f"{path}: grid.{key} repeats a value: {values!r}")
        for v in values:
            if key == "mount":
                ok = v in MOUNTS
            else:
                ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            if not ok:
                want = "'above' or 'below'" if key == "mount" else "finite numbers"
                raise FamilyError(f"{path}: grid.{key} must hold {want}, got {v!r}")
        axes.append((key, tuple(float(v) if key != "mount" else v for v in values)))
    if "mount" in grid and "mount_offset" in grid:
        raise FamilyError(f"{path}: grid.mount and grid.mount_offset both set the mount; give "
                          f"one")
    return FamilySpec(name, base, scenario, tuple(conditions), tuple(axes), str(path),
                      path.parent)


def family_table(spec: FamilySpec, members: list[Member], results: list[dict[str, Any]]
                 ) -> list[dict[str, Any]]:
    """One row per variant, condition and controller: the grid point, accuracy [%], RMSE [m]
    and the largest base deviation from the plan [m] (means over the seeds), and whether the
    variant flew its own plan (``own_plan``; else the task robot's); a variant that failed has
    one row with its error."""
    import numpy as np

    by_variant = {r["variant"]: r for r in results}
    rows = []
    for m in members:
        res = by_variant.get(m.name)
        if res is None or res["error"]:
            rows.append({"variant": m.name, **m.point, "condition": None, "controller": None,
                         "accuracy_pct": None, "rmse_m": None, "max_base_deviation_m": None,
                         "error": None if res is None else res["error"]})
            continue
        groups: dict[tuple[str, str], list[dict]] = {}
        for r in res["rows"]:
            if r["condition"] in spec.conditions:
                groups.setdefault((r["condition"], r["controller"]), []).append(r)

        def mean(rs, key):
            vals = [r[key] for r in rs if r[key] is not None]
            return float(np.mean(vals)) if vals else None

        for (cond, ctl), rs in groups.items():
            rows.append({"variant": m.name, **m.point, "condition": cond, "controller": ctl,
                         "accuracy_pct": mean(rs, "accuracy_pct"), "rmse_m": mean(rs, "rmse_m"),
                         "max_base_deviation_m": mean(rs, "max_base_deviation_m"),
                         "completed": all(r["completed"] for r in rs),
                         "own_plan": res["base"] == "its own plan", "error": None})
    return rows


def format_family(spec: FamilySpec, rows: list[dict[str, Any]]) -> str:
    """The family's table as text: one line per variant and controller, accuracy per
    condition and the base deviation on the free base."""
    keys = [k for k, _ in spec.grid]
    controllers = sorted({r["controller"] for r in rows if r["controller"]},
                         key=lambda c: ("rl", "mpc", "baseline", "dqn").index(c)
                         if c in ("rl", "mpc", "baseline", "dqn") else 9)
    head = "".join(f"{k:>14}" for k in keys) + f"  {'controller':<10}" + "".join(
        f"{'acc[%] ' + c:>22}" for c in spec.conditions) + f"{'base dev[m] free':>18}"
    lines = [f"family {spec.name}: {spec.size} variants from {spec.base} "
             f"({', '.join(f'{k} x{len(v)}' for k, v in spec.grid)})", head, "-" * len(head)]
    seen = []
    for r in rows:
        point = tuple(r[k] for k in keys)
        if point not in seen:
            seen.append(point)
    for point in seen:
        mine = [r for r in rows if tuple(r[k] for k in keys) == point]
        cells = "".join(f"{v:>14g}" if isinstance(v, float) else f"{v:>14}" for v in point)
        if mine[0]["error"]:
            lines.append(f"{cells}  {mine[0]['error']}")
            continue
        if not mine[0].get("own_plan", True):
            lines.append(f"{cells}  flies the task robot's plan (its own could not be planned)")
        for ctl in controllers:
            by_cond = {r["condition"]: r for r in mine if r["controller"] == ctl}
            accs = "".join(
                f"{by_cond[c]['accuracy_pct']:>22.2f}" if c in by_cond and
                by_cond[c]["accuracy_pct"] is not None else f"{'-':>22}"
                for c in spec.conditions)
            free = by_cond.get("free", {}).get("max_base_deviation_m")
            dev = f"{free:>18.3f}" if free is not None else f"{'-':>18}"
            lines.append(f"{cells}  {ctl:<10}{accs}{dev}")
    return "\n".join(lines)
