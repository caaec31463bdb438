"""Recorded runs as videos: ``uavarm animate``.

:func:`load_run` reads a run that ``uavarm track --out``, ``instability --out``, ``compare
--out`` or ``uavarm report`` wrote (a CSV of every base-rate sample and its JSON beside it);
:func:`animate` draws it, or several side by side on one time base, with
:func:`uavarm.drawing.draw_scene` and encodes the frames with FFmpeg (the binary that the
``imageio-ffmpeg`` wheel ships) through matplotlib's ``FFMpegWriter``: H.264 in MP4 (``.mp4``)
or VP9 in WebM (``.webm``).

Frames come from the recorded states only (the nearest logged sample at or before each frame's
time); nothing is simulated again. The obstacles and the feasible region's slice are rebuilt
from the run's scenario (they are functions of time, not of the run). A run that stopped early
holds its last state, marked STOPPED, while the others play on.

The video is written to a temporary file beside the destination, then renamed: a failed or
interrupted encoding leaves no partial video.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uavarm._io import input_problem, remove_stale_temporaries, temporary_prefix, unsafe_name
from uavarm.errors import AnimationError, UavarmError
from uavarm.limits import MAX_INPUT_BYTES

#: Columns a run's CSV must have to be drawn (any arm: ``q1_rad``.. by the robot's joints).
NEEDED = ("t_s", "x_m", "z_m", "pitch_rad", "thrust_front_N", "thrust_rear_N", "ee_x_m",
          "ee_z_m", "target_x_m", "target_z_m")
FORMATS = {".mp4": ("libx264", "mp4", ["-pix_fmt", "yuv420p", "-preset", "veryfast",
                                       "-crf", "28"]),
           ".webm": ("libvpx-vp9", "webm", ["-pix_fmt", "yuv420p", "-b:v", "0", "-crf", "40",
                                            "-deadline", "realtime", "-cpu-used", "8"])}
TRAIL_S = 2.0  # [s] length of the EE and target trails


@dataclass(frozen=True, eq=False)
class RecordedRun:
    """A run read back from its files: base-rate samples (n of them) and its JSON."""

    path: Path  # the CSV
    t: NDArray[np.float64]  # (n,) [s]
    q: NDArray[np.float64]  # (n, nq) base x [m], z [m], pitch [rad], arm angles [rad]
    thrusts: NDArray[np.float64]  # (n, 2) [N] front, rear
    ee: NDArray[np.float64]  # (n, 2) [m]
    target: NDArray[np.float64]  # (n, 2) [m]
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def completed(self) -> bool:
        return bool(self.meta.get("completed", False))

    @property
    def label(self) -> str:
        m, f = self.meta, self.meta.get("figures", {})
        if "case" in m:
            return m["case"].replace("_", " ")
        # "controller" is the report's name of the run's controller; a track run's meta holds
        # the MPC's solver figures under that key (a dict), which is no label
        named = m.get("controller")
        parts = [named if isinstance(named, str) and named else
                 m.get("arm_controller") or f.get("arm_controller", "?")]
        if m.get("condition"):
            parts.append(m["condition"])
        elif f.get("arm_mass_scale", 1.0) != 1.0:
            parts.append(f"arm x{f['arm_mass_scale']:g}")
        return ", ".join(str(p) for p in parts)

    @property
    def stop(self) -> tuple[float, str] | None:
        ev = self.meta.get("figures", {}).get("events") or []
        return (float(ev[0]["t"]), str(ev[0]["kind"])) if ev else None


def _csv_of(path: Path) -> Path:
    """The run's CSV: ``path`` itself, or ``run.csv`` in a folder."""
    if path.is_dir():
        if (path / "run.csv").is_file():
            return path / "run.csv"
        runs = sorted(p.name for p in path.glob("*.csv")
                      if p.with_suffix(".json").is_file() and not p.stem.endswith("_events"))
        if runs:
            raise AnimationError(f"{path}: holds {len(runs)} runs; name one of them (e.g. "
                                 f"{path / runs[0]})")
        raise AnimationError(f"{path}: no run.csv (write one with uavarm track --out DIR)")
    return path


def load_run(path: str | os.PathLike[str]) -> RecordedRun:
    """Read a run: a folder with ``run.csv``, or a run's CSV (its JSON beside it, same stem).

    Raises
    ------
    AnimationError
        For a path that does not exist, a file that is not a run's CSV (a missing column is
        named), a value that is not a number, or a JSON that is missing or malformed.
    """
    p = Path(path)
    if not p.exists():
        raise AnimationError(f"{p}: no such file or folder")
    csv = _csv_of(p)
    if why := input_problem(csv, MAX_INPUT_BYTES):
        raise AnimationError(f"{csv}: {why}")
    try:
        with open(csv, encoding="utf-8") as fh:
            header = fh.readline().strip().split(",")
            missing = [c for c in NEEDED if c not in header]
            if missing:
                raise AnimationError(f"{csv}: not a run's CSV: missing column(s) "
                                     f"{', '.join(missing)}")
            arm = sorted((c for c in header if c.startswith("q") and c.endswith("_rad")
                          and c[1:-4].isdigit()), key=lambda c: int(c[1:-4]))
            if not arm:
                raise AnimationError(f"{csv}: not a run's CSV: no arm angle columns q1_rad ...")
            data = np.loadtxt(fh, delimiter=",", ndmin=2)
    except AnimationError:
        raise
    except UnicodeDecodeError:
        raise AnimationError(f"{csv}: not a text CSV") from None
    except ValueError as exc:
        raise AnimationError(f"{csv}: a value is not a number ({exc})") from None
    if data.shape[0] < 1 or data.shape[1] != len(header):
        raise AnimationError(f"{csv}: {data.shape[0]} rows of {data.shape[1]} values under a "
                             f"header of {len(header)} columns")
    col = {c: data[:, k] for k, c in enumerate(header)}
    if not np.all(np.diff(col["t_s"]) > 0):
        raise AnimationError(f"{csv}: t_s must increase strictly")
    q = np.column_stack([col["x_m"], col["z_m"], col["pitch_rad"]] + [col[c] for c in arm])
    if not np.all(np.isfinite(q)):
        raise AnimationError(f"{csv}: the states are not all finite")
    side = csv.with_suffix(".json")
    try:
        meta = json.loads(side.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise AnimationError(f"{side}: missing (a run's JSON, written beside its CSV)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise AnimationError(f"{side}: cannot be read ({exc})") from None
    if not isinstance(meta, dict):
        raise AnimationError(f"{side}: not a run's JSON (an object)")
    return RecordedRun(csv, col["t_s"], q,
                       np.column_stack([col["thrust_front_N"], col["thrust_rear_N"]]),
                       np.column_stack([col["ee_x_m"], col["ee_z_m"]]),
                       np.column_stack([col["target_x_m"], col["target_z_m"]]), meta)


@dataclass(frozen=True, eq=False)
class Scene:
    """What a run's frames need besides its states: the robot (its geometry), the obstacles
    and the feasible region (None: not drawn)."""

    robot: Any
    obstacles: tuple
    region: Any  # FeasibleRegion or None


def scene_of(run: RecordedRun) -> Scene:
    """Robot, obstacles and region of the run's scenario (as the run recorded it).

    Raises
    ------
    AnimationError
        When the scenario or the robot cannot be loaded, or the robot has another number of
        arm joints than the run.
    """
    from uavarm.scenario import build_region, load_scenario

    m = run.meta
    try:
        sc = load_scenario(m.get("scenario_source") or m.get("scenario"))
        changes: dict[str, Any] = {}
        if m.get("robot"):
            changes["robot"] = m["robot"]
            changes["base_dir"] = Path(m.get("base_dir") or sc.base_dir)
        if m.get("lock") is not None:
            changes["lock"] = tuple((str(a), float(b)) for a, b in m["lock"])
        sc = replace(sc, **changes)
        robot = sc.load_robot()
    except UavarmError as exc:
        raise AnimationError(f"{run.path.with_suffix('.json')}: its scenario or robot cannot be "
                             f"loaded: {exc}") from None
    if robot.nq != run.q.shape[1]:
        raise AnimationError(f"{run.path}: {run.q.shape[1] - 3} arm angle columns but the robot "
                             f"{robot.name} has {robot.n_arm} arm joints")
    try:
        region = build_region(sc, robot, sc.build_target())
    except UavarmError:
        region = None  # an empty region: drawn without it
    return Scene(robot, tuple(sc.build_obstacles()), region)


@dataclass(frozen=True)
class VideoInfo:
    """What :func:`animate` wrote."""

    path: Path
    poster: Path | None
    frames: int
    fps: float  # [1/s]
    width: int  # [px]
    height: int  # [px]
    duration_s: float  # [s] video length
    bytes: int

    def as_dict(self) -> dict[str, Any]:
        return {"path": str(self.path), "poster": str(self.poster) if self.poster else None,
                "frames": self.frames, "fps": self.fps, "width": self.width,
                "height": self.height, "duration_s": self.duration_s, "bytes": self.bytes}


def ffmpeg_exe() -> str:
    """The FFmpeg binary of the ``imageio-ffmpeg`` wheel.

    Raises
    ------
    AnimationError
        When the package or its binary is missing.
    """
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError) as exc:
        raise AnimationError(f"no video encoder: imageio-ffmpeg's ffmpeg is missing ({exc}); "
                             f"install uavarm with its dependencies (uv sync)") from None


def check_video_path(out: str | os.PathLike[str]) -> Path:
    """``out`` checked as a video destination: a safe file name ending in ``.mp4`` or ``.webm``
    in a folder that exists and can be written.

    Raises
    ------
    AnimationError
        Otherwise (the message names the path and what is wrong).
    """
    out = Path(out)
    if out.suffix.lower() not in FORMATS:
        raise AnimationError(f"{out}: a video must end in .mp4 (H.264) or .webm (VP9)")
    if why := unsafe_name(out.name):
        raise AnimationError(f"{out}: the file name {why}")
    if out.is_dir() or out.is_symlink():
        raise AnimationError(f"{out}: is a folder or a link, not a video file")
    parent = out.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise AnimationError(f"{out}: cannot write in {parent} (no such folder, or not "
                             f"writable)")
    return out


def _view(runs: Sequence[RecordedRun], robot, aspect: float) -> tuple[float, float, float, float]:
    """One view [m] for every frame of every run: the body's path and the targets with the
    arm's reach around, grown to the panels' aspect ratio."""
    from uavarm.drawing import _match_aspect

    pts = np.vstack([np.vstack((r.q[:, :2], r.target)) for r in runs])
    pad = 0.35 + 0.25 * robot.reach
    lo, hi = pts.min(axis=0) - pad, pts.max(axis=0) + pad
    lo[1] = min(lo[1], float(np.min([r.q[:, 1].min() for r in runs])) - robot.reach)
    return _match_aspect((lo[0], hi[0], lo[1], hi[1]), aspect)


def frame_times(runs: Sequence[RecordedRun], fps: float, speed: float = 1.0) -> NDArray:
    """[s] the run time of each frame: one time base from the earliest start to the latest
    end, ``speed`` run seconds per video second."""
    t0 = min(float(r.t[0]) for r in runs)
    t1 = max(float(r.t[-1]) for r in runs)
    n = int(math.floor((t1 - t0) * fps / speed + 1e-9)) + 1
    return t0 + np.arange(n) * speed / fps


def _index(run: RecordedRun, t: float) -> int:
    """The last sample at or before ``t`` (the first before the run starts)."""
    return max(0, int(np.searchsorted(run.t, t + 1e-9, side="right")) - 1)


def snapshot_at(run: RecordedRun, scene: Scene, t: float, trail_s: float = TRAIL_S):
    """The :class:`~uavarm.drawing.Snapshot` of ``run`` at time ``t`` [s]: the last recorded
    state at or before ``t`` (after a stop, the last one: the vehicle holds it), with the
    obstacles, the region's slice and the clock at ``t`` itself (the world goes on)."""
    from uavarm.drawing import Snapshot

    k = _index(run, t)
    k0 = _index(run, run.t[k] - trail_s)
    tk = max(float(t), float(run.t[0]))
    region = None
    if scene.region is not None:
        t_lo, t_hi = scene.region.time_span
        region = scene.region.outline(min(max(tk, t_lo), t_hi))
    return Snapshot(t=tk, q=run.q[k], thrusts=run.thrusts[k], target=run.target[k],
                    ee_trail=run.ee[k0:k + 1], target_trail=run.target[k0:k + 1],
                    obstacles=scene.obstacles, region=region)


def animate(paths: Sequence[str | os.PathLike[str]] | Sequence[RecordedRun],
            out: str | os.PathLike[str], *, fps: float = 10.0, width: int = 480,
            height: int = 360, speed: float = 1.0, poster: bool = True,
            titles: Sequence[str] | None = None, scene: Scene | None = None,
            progress: Callable[[int, int], Any] | None = None) -> VideoInfo:
    """Render runs side by side (one panel each, ``width`` x ``height`` px per panel) into
    the video ``out`` (``.mp4``: H.264, ``.webm``: VP9) at ``fps`` frames per second.

    ``poster`` also writes ``out`` with ``.png``: the frame at the middle of the video (the
    ``<video>`` element's poster). ``titles`` label the panels (default: each run's
    controller and condition). ``scene`` is drawn behind every run (default: rebuilt from
    each run's JSON, once per scenario). ``progress(k, n)`` is called after each frame.

    Raises
    ------
    AnimationError
        For a run that cannot be read, an output that cannot be written, runs of different
        robots, no encoder or an encoder that fails (no file is left behind).
    """
    from matplotlib import rc_context
    from matplotlib.animation import FFMpegWriter
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    from uavarm.drawing import SceneArtists

    if not paths:
        raise AnimationError("no run to animate")
    if not (math.isfinite(fps) and 1 <= fps <= 60):
        raise AnimationError(f"fps must be in [1, 60], got {fps}")
    if not (math.isfinite(speed) and 0.05 <= speed <= 20):
        raise AnimationError(f"speed must be in [0.05, 20], got {speed}")
    for name, v in (("width", width), ("height", height)):
        if not (isinstance(v, int) and 64 <= v <= 1920 and v % 2 == 0):
            raise AnimationError(f"{name} must be an even number of pixels in [64, 1920], "
                                 f"got {v}")
    out = check_video_path(out)
    exe = ffmpeg_exe()
    runs = [p if isinstance(p, RecordedRun) else load_run(p) for p in paths]
    if scene is not None:
        scenes = [scene] * len(runs)
    else:
        built: dict[str, Scene] = {}
        for r in runs:
            key = json.dumps([r.meta.get(k) for k in ("scenario_source", "scenario", "robot",
                                                      "base_dir", "lock")])
            if key not in built:
                built[key] = scene_of(r)
        scenes = [built[json.dumps([r.meta.get(k) for k in ("scenario_source", "scenario",
                                                             "robot", "base_dir", "lock")])]
                  for r in runs]
    names = {s.robot.nq for s in scenes}
    if len(names) > 1:
        raise AnimationError("the runs side by side must be of robots with the same joints")
    robot = scenes[0].robot
    n = len(runs)
    view = _view(runs, robot, width / height)
    labels = list(titles) if titles is not None else [r.label for r in runs]
    times = frame_times(runs, fps, speed)

    dpi = 100
    fig = Figure(figsize=(n * width / dpi, height / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    axes = [fig.add_axes((k / n, 0.0, 1.0 / n, 1.0)) for k in range(n)]
    for ax in axes:
        ax.set_axis_off()
    for k in range(1, n):  # a light line parts the panels
        fig.add_artist(Line2D([k / n, k / n], [0.0, 1.0], color="0.75", lw=1.0))
    codec, fmt, extra = FORMATS[out.suffix.lower()]
    remove_stale_temporaries(out)
    fd, tmp_name = tempfile.mkstemp(prefix=temporary_prefix(out), suffix=out.suffix,
                                    dir=out.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # as an ordinary file (mkstemp's are private)
    poster_path = out.with_suffix(".png") if poster else None
    mid = len(times) // 2
    try:
        with rc_context({"animation.ffmpeg_path": exe}):
            writer = FFMpegWriter(fps=fps, codec=codec, extra_args=extra + ["-f", fmt])
            panels = [SceneArtists(ax, robot) for ax in axes]
            with writer.saving(fig, str(tmp), dpi):
                for k, t in enumerate(times):
                    for panel, run, scene, label in zip(panels, runs, scenes, labels,
                                                        strict=True):
                        snap = snapshot_at(run, scene, float(t))
                        stop = run.stop
                        tag = label
                        if stop is not None and t >= stop[0] - 1e-9:
                            tag = f"{label}\nSTOPPED at {stop[0]:.2f} s: {stop[1]}"
                        panel.update(snap, view=view, title=tag)
                    writer.grab_frame()
                    if poster_path is not None and k == mid:
                        from uavarm._io import atomic_open

                        with atomic_open(poster_path, "wb") as fh:
                            fig.savefig(fh, format="png", dpi=dpi)
                    if progress is not None:
                        progress(k + 1, len(times))
        size = tmp.stat().st_size
        if size == 0:
            raise AnimationError(f"{out}: the encoder wrote nothing")
        os.replace(tmp, out)
    except (OSError, RuntimeError, ValueError) as exc:
        if isinstance(exc, AnimationError):
            raise
        raise AnimationError(f"{out}: encoding failed ({type(exc).__name__}: "
                             f"{str(exc).splitlines()[0] if str(exc) else ''})") from None
    finally:
        tmp.unlink(missing_ok=True)
    return VideoInfo(out, poster_path, len(times), float(fps), n * width, height,
                     len(times) / fps, size)
