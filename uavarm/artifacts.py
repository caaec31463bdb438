"""Writing a stage's files: into a temporary folder beside the destination, then moved into
place, so a folder is either complete or absent (never half-written)."""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from uavarm._io import (
    process_token,
    remove_stale_temporaries,
    temporary_prefix,
    unsafe_name,
    write_text_atomic,
)
from uavarm.errors import UavarmError

#: Home of the exported missions when none is given: PX4's SITL default home (Zurich).
DEFAULT_HOME = (47.397742, 8.545594, 488.0)  # [deg, deg, m AMSL]


class OutputError(UavarmError):
    """An output folder cannot be written (it is a file, or not writable)."""


def output_path(root: str | os.PathLike[str], *names: str) -> Path:
    """``root / name / ...`` for names that may become output folders (a scenario's name, a
    stage's), checked to stay inside ``root`` once resolved (symbolic links followed).

    Raises
    ------
    OutputError
        When a name is not a safe name (:func:`uavarm._io.unsafe_name`) or the path resolves
        outside ``root``.
    """
    root = Path(root)
    for name in names:
        if why := unsafe_name(name):
            raise OutputError(f"output folder name {why}")
    out = root.joinpath(*names)
    inside(out, root)
    return out


def inside(path: str | os.PathLike[str], root: str | os.PathLike[str]) -> Path:
    """``path``, once checked to resolve inside ``root`` (symbolic links followed).

    Raises
    ------
    OutputError
        When it resolves elsewhere (a ``..`` or a link that leads out).
    """
    real, top = Path(path).resolve(), Path(root).resolve()
    if real != top and top not in real.parents:
        raise OutputError(f"{path}: resolves to {real}, outside {top}; uavarm writes only "
                          f"inside the output folder")
    return Path(path)


#: The manifest of an output folder: the files uavarm wrote there (JSON). A later write
#: replaces those files and no others: a folder with any file the manifest does not list is
#: refused whole, and nothing in it changes.
MARKER = ".uavarm-output"


def written_files(folder: str | os.PathLike[str]) -> set[str] | None:
    """The files (paths relative to ``folder``, with ``/``) that the folder's manifest lists,
    or None where there is no manifest of ours (none, or not one uavarm wrote)."""
    try:
        data = json.loads((Path(folder) / MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(data, dict) or data.get("written_by") != "uavarm":
        return None
    files = data.get("files")
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        return None
    return set(files)


def _walk(folder: Path) -> Iterator[str]:
    """Every file below ``folder`` (links count as files and are not followed), relative."""
    for root, dirs, files in os.walk(folder, followlinks=False):
        rel = Path(root).relative_to(folder)
        yield from ((rel / f).as_posix() for f in files)
        yield from ((rel / d).as_posix() for d in dirs if (Path(root) / d).is_symlink())


def _contents(folder: Path) -> set[str]:
    return set(_walk(folder))


def foreign_files(folder: str | os.PathLike[str], limit: int | None = None) -> list[str]:
    """The files in ``folder`` that uavarm did not write (not in its manifest; every file but
    the manifest where there is none), in the order found; with ``limit``, the walk stops once
    that many are found (a folder the user named by mistake may be large)."""
    folder = Path(folder)
    listed = (written_files(folder) or set()) | {MARKER}
    found = []
    for name in _walk(folder):
        if name not in listed:
            found.append(name)
            if limit is not None and len(found) >= limit:
                break
    return found


def write_manifest(folder: str | os.PathLike[str], files: set[str] | None = None) -> Path:
    """Write the manifest of ``folder``: ``files`` (default: every file in it now)."""
    folder = Path(folder)
    files = (_contents(folder) if files is None else set(files)) - {MARKER}
    data = {"written_by": "uavarm", "note": "the files uavarm wrote here; a later run "
            "replaces these and refuses a folder that holds any other", "files": sorted(files)}
    return write_text_atomic(folder / MARKER, json.dumps(data, indent=1) + "\n")


def record_outputs(folder: str | os.PathLike[str], paths) -> Path:
    """Add ``paths`` (files written into ``folder``) to its manifest."""
    folder = Path(folder)
    have = written_files(folder) or set()
    new = {Path(p).resolve().relative_to(folder.resolve()).as_posix() for p in paths}
    return write_manifest(folder, have | new)


def _foreign_error(out: Path, foreign: list[str]) -> OutputError:
    more = " and more" if len(foreign) > 1 else ""
    if not (out / MARKER).exists():
        why = " (it has no manifest of uavarm's files)"
    elif written_files(out) is None:
        why = (" (its marker is an older uavarm's, which listed no files: move the folder "
               "away to write it anew)")
    else:
        why = ""
    return OutputError(f"{out}: holds files that uavarm did not write ({foreign[0]!r}{more})"
                       f"{why}; give a new or empty folder (nothing here was changed)")


def check_output_dir(out: str | os.PathLike[str]) -> Path:
    """Fail early (before any work) when ``out`` cannot become a folder of uavarm's.

    Raises
    ------
    OutputError
        When ``out`` is an existing file or a symbolic link, a folder that holds any file its
        manifest does not list (the user's own, or an older version's output), or its nearest
        existing parent is not writable.
    """
    out = Path(out)
    if out.is_symlink():
        raise OutputError(f"{out}: is a symbolic link; give the folder it points to")
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: is a file, not a folder")
    if out.is_dir() and (foreign := foreign_files(out, limit=2)):
        raise _foreign_error(out, foreign)
    parent = out.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{out}: cannot write under {parent}")
    return out


def _aside_name(out: Path) -> Path:
    """Where the old folder waits while the new one takes its place (this process's)."""
    return out.with_name(f".{out.name}.old-{os.getpid()}-{process_token()}")


def _ours_whole(folder: Path) -> bool:
    return folder.is_dir() and not folder.is_symlink() and written_files(folder) is not None \
        and not foreign_files(folder, limit=1)


def _restore_aside(out: Path) -> None:
    """A run killed between the two renames left the old folder aside: put it back (the
    newest of ours, and only a folder that its manifest covers whole)."""
    pattern = f".{out.name}.old-*"
    candidates = sorted((p for p in out.parent.glob(pattern) if _ours_whole(p)),
                        key=lambda p: p.stat().st_mtime)
    if not out.exists() and candidates:
        os.replace(candidates[-1], out)


@contextlib.contextmanager
def staged_dir(out: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary folder; on success it replaces ``out`` as a whole.

    Only a folder of uavarm's is replaced: an existing ``out`` must be empty or hold nothing
    but the files its manifest (:data:`MARKER`) lists; any other folder (the user's own files)
    is refused, and nothing in it changes. The new folder's manifest lists what it holds.

    The old folder is moved aside (``.NAME.old-PID-TOKEN``, this process's name), the new one
    put in its place, then the old one removed. A writer killed (SIGKILL) while it fills the
    temporary leaves ``out`` as it was (the next run removes the stale temporary); one killed
    in the instant between the two renames leaves the old folder aside, and the next run puts
    it back first. A folder beside ``out`` that is not of this kind is never touched.

    Raises
    ------
    OutputError
        When ``out`` is an existing file or a symbolic link (replacing it would write where it
        points), a folder with files uavarm did not write, or its parent cannot be created or
        written.
    """
    out = Path(out)
    if out.is_symlink():
        raise OutputError(f"{out}: is a symbolic link; give the folder it points to")
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: is a file, not a folder")
    if out.is_dir() and (foreign := foreign_files(out, limit=2)):
        raise _foreign_error(out, foreign)
    old = _aside_name(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        _restore_aside(out)
        remove_stale_temporaries(out)
        tmp = Path(tempfile.mkdtemp(prefix=temporary_prefix(out), dir=out.parent))
    except OSError as exc:
        raise OutputError(f"{out}: cannot write here ({exc.strerror})") from None
    try:
        yield tmp
        write_manifest(tmp)
        moved = False
        if out.exists():
            os.replace(out, old)
            moved = True
        os.replace(tmp, out)
        if moved and _ours_whole(old):
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


#: [-] significant digits of every float in a JSON or CSV output (``%.9g``): the last bits of a
#: result, which another CPU or C library may compute otherwise, do not show in a tracked file
SIGNIFICANT_DIGITS = 9


def plain(value: Any, *, nonfinite_as_null: bool = True, digits: int | None = None) -> Any:
    """JSON-ready: numpy scalars and arrays to Python, tuples to lists; inf and nan to null
    (JSON has no such numbers; every key that may hold one says in its docs what null means
    there), or kept as they are with ``nonfinite_as_null=False`` (a study's cell files, which
    Python reads back exactly); floats rounded to ``digits`` significant digits (None: exact)."""
    if isinstance(value, dict):
        return {k: plain(v, nonfinite_as_null=nonfinite_as_null, digits=digits)
                for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v, nonfinite_as_null=nonfinite_as_null, digits=digits) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist(), nonfinite_as_null=nonfinite_as_null, digits=digits)
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None if nonfinite_as_null else value
    if digits is not None and isinstance(value, float):
        return float(f"{value:.{digits}g}")
    return value


def dumps(data: dict[str, Any]) -> str:
    """JSON text of ``data`` (numpy values converted; inf and nan as null; floats to
    :data:`SIGNIFICANT_DIGITS` significant digits, as in the CSV outputs)."""
    return json.dumps(plain(data, digits=SIGNIFICANT_DIGITS), indent=2)


def plan_figures(sp, planning_seconds: float) -> dict[str, Any]:
    """The figures of merit of a :class:`~uavarm.planning.ScenarioPlan` (what ``--json`` prints).
    """
    res, traj = sp.result, sp.trajectory
    ttc = sp.ttc()
    k = int(np.argmin(ttc))
    return {
        "scenario": sp.scenario.name,
        "success": True,
        "algorithm": res.algorithm,
        "seed": res.seed,
        "status": res.status,
        "planning_seconds": planning_seconds,
        "solve_seconds": res.solve_time,
        "iterations": res.iterations,
        "waypoints": int(res.t.size),
        "cost_m": res.cost,
        "length_m": res.length,
        # along the flyable trajectory (ScenarioPlan.ttc); null: no obstacle ever closes in
        "min_ttc_s": float(ttc[k]),
        "min_ttc_at_s": float(traj.t[k]) if math.isfinite(ttc[k]) else None,
        "min_clearance_m": res.trajectory_min_clearance,
        "min_region_margin_m": res.trajectory_min_margin,
        "waypoint_path_min_clearance_m": res.min_clearance,
        "waypoint_path_min_region_margin_m": res.min_margin,
        "duration_s": traj.duration,
        "max_pitch_rad": float(np.max(np.abs(traj.pitch))),
        # the pitch acceleration the rotors' moment must give
        "max_pitch_acc_radps2": float(np.max(np.abs(traj.pitchdd))),
        "max_speed_mps": float(np.max(traj.speed())),
        "max_thrust_N": float(np.max(traj.thrust(sp.vehicle.mass))),
        "start_m": sp.start,
    }


def write_plan(sp, out: str | os.PathLike[str], figures: dict[str, Any],
               home: tuple[float, float, float] = DEFAULT_HOME, heading_deg: float = 0.0
               ) -> Path:
    """Write the plan stage's files into ``out`` (replaced as a whole).

    Files: ``trajectory.csv`` (every channel of the base trajectory), ``base_plan.csv`` (t, x, z,
    pitch, vx, vz), ``waypoints.csv`` (the planner's t, x, z), ``mission.plan``
    (QGroundControl), ``mission.waypoints`` (QGC WPL 110), ``plan.png`` and ``plan.json``.
    """
    from planners.errors import InvalidParameterError
    from planners.export import GeoReference, write_csv, write_qgc_plan, write_waypoints
    from uavarm import plots

    try:
        geo = GeoReference(*home, heading_deg)
    except InvalidParameterError as exc:
        raise OutputError(f"home/heading: {exc}") from None
    with staged_dir(out) as tmp:
        traj, res = sp.trajectory, sp.result
        traj.to_csv(tmp / "trajectory.csv")
        write_csv(traj, tmp / "base_plan.csv")
        np.savetxt(tmp / "waypoints.csv", np.column_stack([res.t, res.x, res.z]), delimiter=",",
                   header="t,x,z", comments="", fmt="%.9g")
        write_qgc_plan(traj, tmp / "mission.plan", geo)
        write_waypoints(traj, tmp / "mission.waypoints", geo)
        plots.save(plots.plan_figure(sp), tmp / "plan.png")
        (tmp / "plan.json").write_text(dumps(figures) + "\n", encoding="utf-8")
    return Path(out)


# ---------------------------------------------------------------------- recorded runs
#: The files that show a folder is a run (``uavarm track --out``).


def run_columns(n_arm: int) -> list[str]:
    """The columns of a run's CSV (SI units in the names), for an arm of ``n_arm`` joints."""
    state = ["x_m", "z_m", "pitch_rad", "xd_mps", "zd_mps", "pitchd_radps"]
    arm = range(1, n_arm + 1)
    return (["t_s"] + state + [f"est_{c}" for c in state] + [f"plan_{c}" for c in state]
            + [f"q{k}_rad" for k in arm] + [f"qd{k}_radps" for k in arm]
            + [f"tau{k}_Nm" for k in arm]
            + ["thrust_front_N", "thrust_rear_N", "wind_x_N", "wind_z_N", "ee_x_m", "ee_z_m",
               "target_x_m", "target_z_m"])


def run_table(sim) -> np.ndarray:
    """The base-rate log of a :class:`~uavarm.sim.SimResult` as the rows of :func:`run_columns`."""
    return np.column_stack([sim.t, sim.base, sim.base_estimate, sim.base_plan, sim.q[:, 3:],
                            sim.v[:, 3:], sim.tau_arm, sim.thrusts, sim.wind, sim.ee,
                            sim.target])


def run_meta(scenario, sim, **extra: Any) -> dict[str, Any]:
    """What a run's JSON says besides its figures: where its scenario and robot are (so that
    ``uavarm animate`` can draw the obstacles and the region), the controllers and the events.

    An embedded scenario is named, not located (``scenario_source`` and ``base_dir`` null): its
    name finds it in any installation, and the JSON does not depend on where the checkout or the
    package lies."""
    embedded = getattr(scenario, "embedded", False)
    return {"scenario": scenario.name,
            "scenario_source": None if embedded else scenario.source,
            "robot": scenario.robot, "base_dir": None if embedded else str(scenario.base_dir),
            "lock": [list(p) for p in scenario.lock],
            "completed": sim.completed, "figures": sim.figures(), **extra}


def write_run_files(folder: Path, stem: str, sim, meta: dict[str, Any]) -> list[Path]:
    """``stem.csv`` (every base-rate sample: state, estimate, plan, arm, torques, thrusts, wind,
    EE and target), ``stem_events.csv`` and ``stem.json`` into ``folder`` (a staging folder or
    the report's), each atomically. ``stem`` must be a safe name."""
    from uavarm._io import write_text_atomic

    if why := unsafe_name(stem):
        raise OutputError(f"run name {why}")
    n_arm = sim.tau_arm.shape[1]
    rows = run_table(sim)
    lines = [",".join(run_columns(n_arm))]
    lines += [",".join(f"{v:.9g}" for v in row) for row in rows.tolist()]
    paths = [write_text_atomic(folder / f"{stem}.csv", "\n".join(lines) + "\n")]
    ev = ["t_s,kind,detail"] + [f"{e.t:.9g},{e.kind},\"{e.detail.replace(chr(34), chr(39))}\""
                                 for e in sim.events]
    paths.append(write_text_atomic(folder / f"{stem}_events.csv", "\n".join(ev) + "\n"))
    paths.append(write_text_atomic(folder / f"{stem}.json", dumps(meta) + "\n"))
    return paths


def write_run(out: str | os.PathLike[str], runs: dict[str, tuple[Any, dict[str, Any]]],
              summary: dict[str, Any] | None = None) -> Path:
    """Write the runs ``{name: (sim, meta)}`` into ``out`` (replaced whole; a folder that no
    stage wrote is refused): one ``run`` gives ``run.csv``, ``run_events.csv``, ``run.json``;
    several give those files per name, and ``summary.json`` when ``summary`` is given."""
    with staged_dir(out) as tmp:
        for name, (sim, meta) in runs.items():
            write_run_files(tmp, name, sim, meta)
        if summary is not None:
            (tmp / "summary.json").write_text(dumps(summary) + "\n", encoding="utf-8")
    return Path(out)
