"""UAV base trajectories: times and planar poses, their rates, limits, and CSV files.

A :class:`BaseTrajectory` carries its own sample times and, at each, the base pose of the planar
quadrotor (x, z, pitch), its rates and the translational accelerations. The pitch of a planar
quadrotor follows from its acceleration: with the thrust direction ``(sin(pitch), cos(pitch))``
in the world x-z plane, ``m (xdd, zdd + g) = T (sin(pitch), cos(pitch))``, so

    pitch = atan2(xdd, zdd + g),        T = m sqrt(xdd^2 + (zdd + g)^2).

Units: metres, seconds, radians, kilograms, newtons. Frame: world x forward, z up, gravity -z.
"""

from __future__ import annotations

import array
import csv
import math
import os
import tempfile
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planners.errors import InvalidParameterError, TrajectoryFileError, TrajectoryLimitError

__all__ = [
    "G",
    "BaseSample",
    "BaseTrajectory",
    "VehicleLimits",
    "check_limits",
]

G = 9.81  # [m/s^2] gravitational acceleration, along -z

_CHANNELS = ("t", "x", "z", "pitch", "xd", "zd", "pitchd", "xdd", "zdd")
_REQUIRED_COLUMNS = ("t", "x", "z", "pitch")


@dataclass(frozen=True)
class VehicleLimits:
    """Limits of the planar quadrotor that a base trajectory must respect.

    Raises
    ------
    InvalidParameterError
        If a value is not finite and positive (``max_thrust`` may be ``inf``), if the pitch limit
        is not below pi/2, or if the vehicle cannot hover (``max_thrust < mass * G``).
    """

    mass: float  # [kg] total mass carried by the rotors
    max_thrust: float  # [N] total thrust of all rotors
    pitch_limit: float  # [rad] |pitch| <= pitch_limit, in (0, pi/2)
    max_speed: float  # [m/s] |(xd, zd)| <= max_speed

    def __post_init__(self) -> None:
        for name in ("mass", "max_thrust", "pitch_limit", "max_speed"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or math.isnan(value) or value <= 0.0:
                raise InvalidParameterError(f"VehicleLimits.{name} must be > 0, got {value!r}")
            if name != "max_thrust" and not math.isfinite(value):
                raise InvalidParameterError(f"VehicleLimits.{name} must be finite, got {value!r}")
        if self.pitch_limit >= math.pi / 2:
            raise InvalidParameterError(
                f"VehicleLimits.pitch_limit must be < pi/2 rad, got {self.pitch_limit!r}"
            )
        if self.max_thrust < self.mass * G:
            raise InvalidParameterError(
                f"VehicleLimits.max_thrust = {self.max_thrust} N cannot hover "
                f"mass = {self.mass} kg (needs {self.mass * G:.3f} N)"
            )


@dataclass(frozen=True)
class BaseSample:
    """Base state at given times (fields are floats or arrays shaped like the query times)."""

    t: NDArray[np.float64] | float  # [s]
    x: NDArray[np.float64] | float  # [m]
    z: NDArray[np.float64] | float  # [m]
    pitch: NDArray[np.float64] | float  # [rad]
    xd: NDArray[np.float64] | float  # [m/s]
    zd: NDArray[np.float64] | float  # [m/s]
    pitchd: NDArray[np.float64] | float  # [rad/s]
    xdd: NDArray[np.float64] | float  # [m/s^2]
    zdd: NDArray[np.float64] | float  # [m/s^2]
    pitchdd: NDArray[np.float64] | float  # [rad/s^2]


def _hermite(tq, t, i, y, dy):
    h = t[i + 1] - t[i]
    s = (tq - t[i]) / h
    s2, s3 = s * s, s * s * s
    return (
        (2 * s3 - 3 * s2 + 1) * y[i]
        + (s3 - 2 * s2 + s) * h * dy[i]
        + (-2 * s3 + 3 * s2) * y[i + 1]
        + (s3 - s2) * h * dy[i + 1]
    )


@dataclass(frozen=True, eq=False)
class BaseTrajectory:
    """A sampled base trajectory of the planar quadrotor.

    All fields are read-only float arrays of the same shape (N,), N >= 2, finite, with ``t``
    strictly increasing.

    Raises
    ------
    InvalidParameterError
        On arrays of unequal length, non-finite values or times that do not increase.
    """

    t: NDArray[np.float64]  # [s] sample times
    x: NDArray[np.float64]  # [m] base position along x
    z: NDArray[np.float64]  # [m] base height
    pitch: NDArray[np.float64]  # [rad] rotation about +y; > 0 tilts the thrust toward +x
    xd: NDArray[np.float64]  # [m/s]
    zd: NDArray[np.float64]  # [m/s]
    pitchd: NDArray[np.float64]  # [rad/s]
    xdd: NDArray[np.float64]  # [m/s^2]
    zdd: NDArray[np.float64]  # [m/s^2]

    def __post_init__(self) -> None:
        n = None
        for f in fields(self):
            arr = np.array(getattr(self, f.name), dtype=float)
            if arr.ndim != 1:
                raise InvalidParameterError(
                    f"BaseTrajectory.{f.name} must be 1-D, got shape {arr.shape}"
                )
            if n is None:
                n = arr.size
                if n < 2:
                    raise InvalidParameterError(f"BaseTrajectory needs >= 2 samples, got {n}")
            elif arr.size != n:
                raise InvalidParameterError(
                    f"BaseTrajectory.{f.name} has {arr.size} samples, t has {n}"
                )
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                raise InvalidParameterError(
                    f"BaseTrajectory.{f.name}[{bad[0]}] is not finite ({arr[bad[0]]})"
                )
            arr.setflags(write=False)
            object.__setattr__(self, f.name, arr)
        step = np.flatnonzero(np.diff(self.t) <= 0.0)
        if step.size:
            k = step[0]
            raise InvalidParameterError(
                f"BaseTrajectory.t must increase strictly: t[{k + 1}] = {self.t[k + 1]} "
                f"after t[{k}] = {self.t[k]}"
            )

    # --- views ---------------------------------------------------------------------------------

    @property
    def t0(self) -> float:
        """Start time [s]."""
        return float(self.t[0])

    @property
    def t1(self) -> float:
        """End time [s]."""
        return float(self.t[-1])

    @property
    def duration(self) -> float:
        """t1 - t0 [s]."""
        return self.t1 - self.t0

    @property
    def xz(self) -> NDArray[np.float64]:
        """Positions (N, 2) [m]."""
        return np.column_stack([self.x, self.z])

    def speed(self) -> NDArray[np.float64]:
        """|(xd, zd)| (N,) [m/s]."""
        return np.hypot(self.xd, self.zd)

    @property
    def pitchdd(self) -> NDArray[np.float64]:
        """Pitch acceleration (N,) [rad/s^2]: the finite difference (``np.gradient``) of
        ``pitchd``. With ``xdd`` and ``zdd`` it completes the base acceleration that a
        prescribed-base arm model needs."""
        return np.gradient(self.pitchd, self.t)

    def thrust(self, mass: float, g: float = G) -> NDArray[np.float64]:
        """Total thrust (N,) [N] that the planar quadrotor of ``mass`` [kg] needs."""
        return mass * np.hypot(self.xdd, self.zdd + g)

    # --- interpolation -------------------------------------------------------------------------

    def at(self, t: ArrayLike, *, clamp: bool = True) -> BaseSample:
        """The base state at time(s) ``t`` [s] (scalar or array of any shape).

        Positions, velocities and pitch use cubic Hermite interpolation with their stored
        derivatives; ``pitchd``, ``xdd``, ``zdd`` and ``pitchdd`` are interpolated linearly.

        Parameters
        ----------
        t
            Query time(s) [s].
        clamp
            Outside ``[t0, t1]``: if True (default) return the end sample (the whole state,
            rates included, is held); if False raise.

        Raises
        ------
        InvalidParameterError
            If ``clamp`` is False and a query time lies outside ``[t0, t1]``.
        """
        tq = np.asarray(t, dtype=float)
        if not clamp and (np.any(tq < self.t[0]) or np.any(tq > self.t[-1])):
            raise InvalidParameterError(
                f"time outside the trajectory span [{self.t0}, {self.t1}] s: "
                f"{tq.min()} .. {tq.max()}"
            )
        tq = np.clip(tq, self.t[0], self.t[-1])
        i = np.clip(np.searchsorted(self.t, tq, side="right") - 1, 0, self.t.size - 2)
        out = {
            "t": tq,
            "x": _hermite(tq, self.t, i, self.x, self.xd),
            "z": _hermite(tq, self.t, i, self.z, self.zd),
            "xd": _hermite(tq, self.t, i, self.xd, self.xdd),
            "zd": _hermite(tq, self.t, i, self.zd, self.zdd),
            "pitch": _hermite(tq, self.t, i, self.pitch, self.pitchd),
        }
        for name in ("pitchd", "xdd", "zdd", "pitchdd"):
            out[name] = np.interp(tq, self.t, getattr(self, name))
        if np.ndim(t) == 0:
            out = {k: float(v) for k, v in out.items()}
        return BaseSample(**out)

    # --- construction --------------------------------------------------------------------------

    @classmethod
    def from_waypoints(
        cls,
        t: ArrayLike,
        xz: ArrayLike,
        vehicle: VehicleLimits,
        *,
        retime: bool = False,
        check: bool = True,
        dt: float = 0.02,
        v_start: ArrayLike = (0.0, 0.0),
        v_end: ArrayLike = (0.0, 0.0),
        g: float = G,
    ) -> BaseTrajectory:
        """A smooth trajectory through time-stamped waypoints.

        x(t) and z(t) are interpolating splines of degree 7 through the waypoints (with the
        given end velocities, zero by default, and zero acceleration and jerk at both ends; a
        clamped cubic for fewer than six waypoints); they are sampled every ``dt`` (and at every
        waypoint time). Pitch and its rate follow from the accelerations (module docstring); the
        pitch acceleration, which the rotors' moment must supply, is continuous.

        Parameters
        ----------
        t
            Waypoint times (M,) [s], strictly increasing, M >= 2.
        xz
            Waypoint positions (M, 2) [m].
        vehicle
            Limits checked on every sample.
        retime
            If a limit is exceeded: True stretches time uniformly (about ``t[0]``) by the
            smallest factor that satisfies all limits; False raises.
        check
            If False, skip the limit check (and re-timing) altogether; use :func:`check_limits`
            later.
        dt
            Sampling period [s].
        v_start, v_end
            Velocities (vx, vz) [m/s] at the first and last waypoint.
        g
            Gravity [m/s^2].

        Raises
        ------
        InvalidParameterError
            On malformed waypoints.
        TrajectoryLimitError
            If a limit is exceeded and ``retime`` is False (and ``check`` is True).
        """
        tw = np.asarray(t, dtype=float)
        pw = np.asarray(xz, dtype=float)
        if tw.ndim != 1 or tw.size < 2 or pw.shape != (tw.size, 2):
            raise InvalidParameterError(
                f"waypoints need t of shape (M,), M >= 2, and xz of shape (M, 2); "
                f"got {tw.shape} and {pw.shape}"
            )
        if not (np.all(np.isfinite(tw)) and np.all(np.isfinite(pw))):
            raise InvalidParameterError("waypoint times and positions must be finite")
        if np.any(np.diff(tw) <= 0.0):
            raise InvalidParameterError("waypoint times must increase strictly")
        if not (dt > 0.0 and math.isfinite(dt)):
            raise InvalidParameterError(f"dt must be finite and > 0, got {dt!r}")
        v0 = np.asarray(v_start, dtype=float)
        v1 = np.asarray(v_end, dtype=float)
        traj = cls._spline(tw, pw, v0, v1, dt, g)
        if not check:
            return traj
        try:
            check_limits(traj, vehicle, g=g)
            return traj
        except TrajectoryLimitError:
            if not retime:
                raise
        k = _stretch_factor(traj, vehicle, g)
        tw2 = tw[0] + k * (tw - tw[0])
        traj = cls._spline(tw2, pw, v0 / k, v1 / k, dt, g)
        check_limits(traj, vehicle, g=g)
        return traj

    @classmethod
    def _spline(cls, tw, pw, v0, v1, dt, g) -> BaseTrajectory:
        n = max(2, int(math.ceil((tw[-1] - tw[0]) / dt - 1e-9)) + 1)
        ts = np.union1d(np.linspace(tw[0], tw[-1], n), tw)
        ts = ts[np.concatenate([[True], np.diff(ts) > 1e-9 * max(1.0, abs(tw[-1]))])]
        ts[-1] = tw[-1]
        derivs = _septic(tw, pw, np.vstack([v0, v1]), ts)
        ch = {}
        for j, name in enumerate(("x", "z")):
            for order, suffix in enumerate(("", "d", "dd", "ddd")):
                ch[name + suffix] = derivs[order][:, j]
        a, b = ch["xdd"], ch["zdd"] + g
        pitch = np.arctan2(a, b)
        pitchd = (b * ch["xddd"] - a * ch["zddd"]) / (a * a + b * b)
        return cls(
            t=ts, x=ch["x"], z=ch["z"], pitch=pitch, xd=ch["xd"], zd=ch["zd"],
            pitchd=pitchd, xdd=ch["xdd"], zdd=ch["zdd"],
        )  # fmt: skip

    # --- files ---------------------------------------------------------------------------------

    def to_csv(self, path: str | os.PathLike) -> Path:
        """Write the trajectory as CSV (atomically: a temporary file, then ``os.replace``).

        Columns, with a header: ``t,x,z,pitch,xd,zd,pitchd,xdd,zdd`` (SI units), values written
        with full precision so that :meth:`from_csv` gives the same arrays back.
        """
        path = Path(path)
        rows = np.column_stack([getattr(self, c) for c in _CHANNELS])
        lines = [",".join(_CHANNELS)] + [",".join(repr(float(v)) for v in row) for row in rows]
        _atomic_write_text(path, "\n".join(lines) + "\n")
        return path

    @staticmethod
    def _read_columns(path: Path, reader) -> dict[str, array.array]:
        """The wanted channels of a CSV ``reader``, checked row by row (see :meth:`from_csv`)."""
        header_row = next(reader, None)
        if header_row is None:
            raise TrajectoryFileError(f"{path}: empty file, expected a header t,x,z,pitch")
        header = [h.strip() for h in header_row]
        missing = [c for c in _REQUIRED_COLUMNS if c not in header]
        if missing:
            raise TrajectoryFileError(
                f"{path}: line 1: header lacks column(s) {', '.join(missing)} "
                f"(found {', '.join(header) or 'nothing'})"
            )
        wanted = [(c, header.index(c)) for c in _CHANNELS if c in header]
        cols = {c: array.array("d") for c, _ in wanted}
        t_col = cols["t"]
        for lineno, row in enumerate(reader, start=2):
            if not row or all(not cell.strip() for cell in row):
                continue
            if len(row) != len(header):
                raise TrajectoryFileError(
                    f"{path}: line {lineno}: {len(row)} fields, the header has {len(header)}"
                )
            for c, k in wanted:
                cell = row[k].strip()
                try:
                    value = float(cell)
                except ValueError:
                    raise TrajectoryFileError(
                        f"{path}: line {lineno}, column {c!r}: {cell!r} is not a number"
                    ) from None
                if not math.isfinite(value):
                    raise TrajectoryFileError(
                        f"{path}: line {lineno}, column {c!r}: {cell!r} is not finite"
                    )
                if c == "t" and t_col and value <= t_col[-1]:
                    raise TrajectoryFileError(
                        f"{path}: line {lineno}, column 't': {value} does not increase "
                        f"(previous {t_col[-1]})"
                    )
                cols[c].append(value)
        return cols

    @classmethod
    def from_csv(cls, path: str | os.PathLike) -> BaseTrajectory:
        """Read a trajectory from CSV.

        The header must name at least the columns ``t, x, z, pitch`` (any order; other columns
        are ignored). If all of ``xd, zd, pitchd, xdd, zdd`` are present they are used,
        otherwise the rates are finite differences (``np.gradient``) of the positions.

        Raises
        ------
        TrajectoryFileError
            One line naming the file, and the line and column at fault.
        """
        path = Path(path)
        # streamed row by row into one array of doubles per column: the memory is about the
        # numbers' 8 bytes each, less than the text they come from
        try:
            with path.open(newline="") as fh:
                cols = cls._read_columns(path, csv.reader(fh))
        except (OSError, UnicodeDecodeError) as exc:
            raise TrajectoryFileError(f"{path}: cannot read: {exc}") from exc
        if len(cols["t"]) < 2:
            raise TrajectoryFileError(f"{path}: needs at least 2 data rows, got {len(cols['t'])}")
        arr = {c: np.frombuffer(v, dtype=np.float64).copy() for c, v in cols.items()}
        if len(arr) < len(_CHANNELS):
            t = arr["t"]
            arr["xd"] = np.gradient(arr["x"], t)
            arr["zd"] = np.gradient(arr["z"], t)
            arr["pitchd"] = np.gradient(arr["pitch"], t)
            arr["xdd"] = np.gradient(arr["xd"], t)
            arr["zdd"] = np.gradient(arr["zd"], t)
        return cls(**{c: arr[c] for c in _CHANNELS})


def check_limits(traj: BaseTrajectory, vehicle: VehicleLimits, *, g: float = G) -> None:
    """Check pitch, thrust and speed of ``traj`` against ``vehicle`` at every sample.

    Raises
    ------
    TrajectoryLimitError
        For the first limit (pitch, then thrust, then speed) exceeded, naming the time of the
        worst excess and its size.
    """
    thrust = traj.thrust(vehicle.mass, g)
    checks = (
        ("pitch", np.abs(traj.pitch), vehicle.pitch_limit, "rad"),
        ("thrust", thrust, vehicle.max_thrust, "N"),
        ("speed", traj.speed(), vehicle.max_speed, "m/s"),
    )
    for limit, value, allowed, unit in checks:
        k = int(np.argmax(value))
        if value[k] > allowed * (1.0 + 1e-9):
            raise TrajectoryLimitError(
                f"{limit} limit exceeded at t = {traj.t[k]:.3f} s: {value[k]:.4g} {unit} "
                f"against {allowed:.4g} {unit} (over by {value[k] - allowed:.3g} {unit}); "
                f"slow the waypoints down or allow re-timing",
                limit=limit,
                time=float(traj.t[k]),
                value=float(value[k]),
                allowed=float(allowed),
            )


def _stretch_factor(traj: BaseTrajectory, vehicle: VehicleLimits, g: float) -> float:
    """Smallest k >= 1 such that time stretched by k meets every limit at every sample.

    Stretching by k scales velocities by 1/k and accelerations by s = 1/k^2. Per sample, the
    pitch condition is linear in s and the thrust condition a convex quadratic in s, both true at
    s = 0 (hover), so each gives an exact upper bound on s.
    """
    a, c = traj.xdd, traj.zdd
    s_max = 1.0
    tan_lim = math.tan(vehicle.pitch_limit)
    # |atan2(s a, s c + g)| <= lim  <=>  s (|a| - tan_lim c) <= tan_lim g
    kp = np.abs(a) - tan_lim * c
    with np.errstate(divide="ignore"):
        s_pitch = np.where(kp > 0.0, tan_lim * g / kp, np.inf)
    s_max = min(s_max, float(np.min(s_pitch)))
    if math.isfinite(vehicle.max_thrust):
        # (s a)^2 + (s c + g)^2 <= (T/m)^2
        qa = a * a + c * c
        qb = 2.0 * c * g
        qc = g * g - (vehicle.max_thrust / vehicle.mass) ** 2  # < 0: the vehicle can hover
        with np.errstate(divide="ignore", invalid="ignore"):
            s_thr = np.where(qa > 0.0, (-qb + np.sqrt(qb * qb - 4 * qa * qc)) / (2 * qa), np.inf)
        s_max = min(s_max, float(np.min(s_thr)))
    k_acc = 1.0 / math.sqrt(s_max)
    k_speed = float(np.max(traj.speed())) / vehicle.max_speed
    return max(1.0, k_acc, k_speed) * (1.0 + 1e-6)


def _septic(
    tk: NDArray, yk: NDArray, end_slopes: NDArray, tq: NDArray
) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Interpolating spline of degree 7 (C6) through (tk (M,), yk (M, D)) with slopes
    ``end_slopes`` (2, D) and zero acceleration and jerk at both ends, evaluated at ``tq`` (Q,):
    value and first three derivatives, each (Q, D).

    A quadrotor's pitch follows its acceleration, its pitch rate the jerk and its pitch
    acceleration (the moment its rotors must give) the snap. A cubic spline's jerk jumps at every
    knot, so its pitch acceleration is a train of impulses; here the snap is continuous, and the
    ends are hover-like: the pitch and its rate are those of the unaccelerated vehicle. With
    fewer than six knots (too few for the end conditions) the clamped cubic is used.
    """
    if tk.size < 6:
        return _clamped_cubic(tk, yk, end_slopes, tq)
    from scipy.interpolate import make_interp_spline

    zero = np.zeros(yk.shape[1])
    bc = ([(1, end_slopes[0]), (2, zero), (3, zero)],
          [(1, end_slopes[1]), (2, zero), (3, zero)])
    spl = make_interp_spline(tk, yk, k=7, bc_type=bc, axis=0)
    return tuple(spl(tq, nu=nu) for nu in range(4))


def _clamped_cubic(
    tk: NDArray, yk: NDArray, end_slopes: NDArray, tq: NDArray
) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Clamped cubic spline through (tk (M,), yk (M, D)) with slopes ``end_slopes`` (2, D) at the
    ends, evaluated at ``tq`` (Q,): value and first three derivatives, each (Q, D).

    The knot slopes m solve the C2 conditions (a tridiagonal system); each piece is the cubic
    Hermite interpolant of its end values and slopes.
    """
    h = np.diff(tk)
    n = tk.size
    slopes = np.empty_like(yk)
    slopes[0], slopes[-1] = end_slopes
    if n > 2:
        a = np.zeros((n - 2, n - 2))
        rhs = 3.0 * (
            (yk[1:-1] - yk[:-2]) / h[:-1, None] ** 2 + (yk[2:] - yk[1:-1]) / h[1:, None] ** 2
        )
        idx = np.arange(n - 2)
        a[idx, idx] = 2.0 * (1.0 / h[:-1] + 1.0 / h[1:])
        a[idx[1:], idx[:-1]] = 1.0 / h[1:-1]
        a[idx[:-1], idx[1:]] = 1.0 / h[1:-1]
        rhs[0] -= slopes[0] / h[0]
        rhs[-1] -= slopes[-1] / h[-1]
        slopes[1:-1] = np.linalg.solve(a, rhs)
    i = np.clip(np.searchsorted(tk, tq, side="right") - 1, 0, n - 2)
    hi = h[i][:, None]
    s = ((tq - tk[i]) / h[i])[:, None]
    y0, y1, m0, m1 = yk[i], yk[i + 1], slopes[i], slopes[i + 1]
    val = (
        (2 * s**3 - 3 * s**2 + 1) * y0
        + (s**3 - 2 * s**2 + s) * hi * m0
        + (-2 * s**3 + 3 * s**2) * y1
        + (s**3 - s**2) * hi * m1
    )
    d1 = (
        ((6 * s**2 - 6 * s) * (y0 - y1)) / hi
        + (3 * s**2 - 4 * s + 1) * m0
        + (3 * s**2 - 2 * s) * m1
    )
    d2 = ((12 * s - 6) * (y0 - y1)) / hi**2 + ((6 * s - 4) * m0 + (6 * s - 2) * m1) / hi
    d3 = np.broadcast_to(12.0 * (y0 - y1) / hi**3 + 6.0 * (m0 + m1) / hi**2, val.shape)
    return val, d1, d2, d3


def _atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same directory."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    try:
        with os.fdopen(fd, "w", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
