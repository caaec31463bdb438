"""A flyable base trajectory from a planned waypoint path: minimum-acceleration smoothing by QP.

The planner's path is piecewise linear in space-time: its velocity jumps at every waypoint, which
no quadrotor can fly. :func:`smooth_path` finds positions P_k at knots t_k = t0 + k h that

* minimise the summed squared acceleration (second differences) and jerk (third differences,
  weighted by ``jerk_weight``) plus a small pull toward the linear path L_k,
* stay in a *corridor* around L_k: within a trust box of half-width ``trust`` and on the safe
  side of linearisations of the region margin and of every nearby obstacle's signed distance at
  (L_k, t_k), each kept ``slack`` metres from the border. An obstacle is convex, so its signed
  distance is convex and the linearisation is a lower bound: the obstacle constraints are
  conservative. The region (the arm's workspace) need not be convex, so the result is checked,
* keep the specific thrust ``(a_x, a_z + g)`` inside the polygon inscribed in the pitch cone
  ``|a_x| <= tan(pitch_max) (a_z + g)`` cut by the thrust disc ``m |a + g e_z| <= T_max``
  (:func:`thrust_polygon`; linear in P). The limits are scaled by ``limit_fraction``, the
  thrust on its part above hover: a vehicle that hovers at 80 % of its thrust keeps a use of
  the remaining 20 % (a cone clipped at ``T_max cos(pitch_max)`` would leave a heavy vehicle
  no hover at all),
* keep each speed component below ``v_max / sqrt 2``, and start at rest, unaccelerated (the
  first two knots coincide),

a convex QP solved with OSQP. The jerk term matters because the pitch rate follows the jerk and
the pitch acceleration the snap: without it the path leaves the start with a jerk that asks the
rotors for more pitch moment than they have.

Each corridor row keeps ``slack`` from its border, or half the margin the linear path has
there where that is less: the linear path itself then keeps every position row, so the corridor
is never empty and only the vehicle's limits (the linear path's corners ask for unbounded
acceleration) can make the QP infeasible. OSQP's verdict on an infeasible QP is mostly
"maximum iterations reached", which says nothing about where; the same QP without the pitch,
thrust and speed rows is then solved (:func:`_pinch`), and where its smoothest path asks most
beyond a limit names the limit, the time and the amount.

A spline of degree 7 through the knots (:meth:`BaseTrajectory.from_waypoints`) is then checked
densely against the region, the obstacles, the time to collision and the vehicle limits; if it
fails, the corridor and the limits are adapted to the failure (a wider box, less slack at a
pinch, tighter limits) and the QP solved again (a few times) before giving up with
:class:`~planners.errors.SmoothingError`, whose one-line message gives the last failure.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from planners.errors import InvalidParameterError, SmoothingError, TrajectoryLimitError
from planners.trajectory import BaseTrajectory, G, VehicleLimits, check_limits
from planners.ttc import min_ttc

if TYPE_CHECKING:
    import scipy.sparse as sp

__all__ = ["SmoothingSettings", "SmoothingReport", "smooth_path"]


@dataclass(frozen=True)
class SmoothingSettings:
    """Settings of :func:`smooth_path`.

    Raises
    ------
    InvalidParameterError
        For a non-positive knot spacing or a fraction outside (0, 1].
    """

    knot_dt: float = 0.1  # [s] spacing of the QP's knots
    trust: float = 0.4  # [m] half-width of the box around the linear path
    slack: float = 0.01  # [m] distance kept from the region border and from obstacles
    near: float = 1.5  # [m] obstacles farther than this from a knot are left out
    limit_fraction: float = 0.9  # of the pitch and thrust limits used by the QP
    deviation_weight: float = 10.0  # [1/s^4] weight of |P - L|^2 against |acceleration|^2
    jerk_weight: float = 1.0  # [s^2] weight of |jerk|^2 against |acceleration|^2
    attempts: int = 6  # QP solves, each adapted to the failure of the last
    tighten: float = 0.6  # factor on the trust box and the limit fraction after a failed check
    check_dt: float = 0.02  # [s] sampling of the final trajectory

    def __post_init__(self) -> None:
        for name in ("knot_dt", "deviation_weight", "check_dt", "trust", "near", "jerk_weight"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise InvalidParameterError(f"SmoothingSettings.{name} must be > 0, got {v!r}")
        if not (math.isfinite(self.slack) and self.slack >= 0.0):
            raise InvalidParameterError(f"SmoothingSettings.slack must be >= 0, got {self.slack!r}")
        for name in ("limit_fraction", "tighten"):
            v = getattr(self, name)
            if not (0.0 < v <= 1.0):
                raise InvalidParameterError(f"SmoothingSettings.{name} must be in (0, 1], "
                                            f"got {v!r}")
        if not (isinstance(self.attempts, int) and self.attempts >= 1):
            raise InvalidParameterError(f"SmoothingSettings.attempts must be >= 1, "
                                        f"got {self.attempts!r}")


@dataclass(frozen=True, eq=False)
class SmoothingReport:
    """The smoothed trajectory and what its dense check measured."""

    trajectory: BaseTrajectory
    min_margin: float  # [m] smallest region margin along the trajectory
    min_clearance: float  # [m] smallest obstacle clearance (signed distance - uav_radius)
    min_ttc: float  # [s] smallest time to collision with the trajectory's own velocity
    max_pitch: float  # [rad]
    max_thrust: float  # [N]
    attempts: int  # QP solves used
    qp_seconds: float  # [s] OSQP solve time, all attempts


def _second_difference(n: int, h: float) -> sp.csc_matrix:
    """(n, n) accelerations of n knots; the start reflects (zero initial velocity), the last row
    repeats the one before (the end is free)."""
    import scipy.sparse as sp  # imported here: it costs 0.3 s, and planning processes skip it

    rows, cols, vals = [], [], []
    for k in range(n):
        if k == 0:
            entries = ((0, -2.0), (1, 2.0))
        elif k == n - 1:
            entries = ((n - 3, 1.0), (n - 2, -2.0), (n - 1, 1.0))
        else:
            entries = ((k - 1, 1.0), (k, -2.0), (k + 1, 1.0))
        for c, v in entries:
            rows.append(k)
            cols.append(c)
            vals.append(v / h**2)
    return sp.csc_matrix((vals, (rows, cols)), shape=(n, n))


def _first_difference(n: int, h: float) -> sp.csc_matrix:
    import scipy.sparse as sp

    d = sp.diags([-np.ones(n - 1), np.ones(n - 1)], [0, 1], shape=(n - 1, n))
    return sp.csc_matrix(d / h)


#: What each row of the QP's constraint matrix keeps, in the order of :func:`_problem`'s blocks.
KINDS = ("start", "trust box", "region", "obstacle", "pitch", "thrust", "speed")
_START, _BOX, _REGION, _OBSTACLE, _PITCH, _THRUST, _SPEED = range(len(KINDS))
#: The pitch cone and the thrust disc are cut by this many chords (an inscribed polygon).
THRUST_CHORDS = 5


def _halfspaces(tk: NDArray, lin: NDArray, region, obstacles: Sequence, uav_radius: float,
                slack: float, near: float, eps: float = 1e-4):
    """Rows (k, n_x, n_z, bound, kind): constraints n . (P_k - L_k) >= bound, linearised at L_k;
    kind is ``_REGION`` or ``_OBSTACLE``. Each keeps ``slack`` from the border, or half the
    margin that L_k has where that is less: L itself then keeps every row, so the corridor is
    never empty (only the vehicle's limits can make the QP infeasible)."""
    rows = []
    for k, (tt, (x, z)) in enumerate(zip(tk, lin, strict=True)):
        tt, x, z = float(tt), float(x), float(z)
        m = region.margin(tt, x, z)
        gx = (region.margin(tt, x + eps, z) - region.margin(tt, x - eps, z)) / (2 * eps)
        gz = (region.margin(tt, x, z + eps) - region.margin(tt, x, z - eps)) / (2 * eps)
        rows.append((k, gx, gz, min(slack, 0.5 * max(m, 0.0)) - m, _REGION))
        for obs in obstacles:
            pts = np.array([[x, z], [x + eps, z], [x - eps, z], [x, z + eps], [x, z - eps]])
            d = obs.signed_distance(tt, pts)
            if d[0] > near:
                continue
            room = min(slack, 0.5 * max(d[0] - uav_radius, 0.0))
            rows.append((k, (d[1] - d[2]) / (2 * eps), (d[3] - d[4]) / (2 * eps),
                         uav_radius + room - d[0], _OBSTACLE))
    return rows


def thrust_polygon(vehicle: VehicleLimits, limit_fraction: float, g: float = G,
                   chords: int = THRUST_CHORDS) -> tuple[NDArray, NDArray]:
    """Linear bounds on the specific thrust f = (a_x, a_z + g) [m/s^2] of a level-flying plan.

    The vehicle can give f when its angle from +z is within the pitch limit and
    ``m |f| <= T_max``. The polygon inscribed in that sector of the disc, with ``chords``
    equal chords on its arc, is kept: ``normals @ f <= bounds``. ``limit_fraction`` scales the
    pitch limit and the thrust *above hover*, ``g + f (T_max / m - g)``, so tightening the
    limits never takes away the hover itself.

    Returns
    -------
    normals, bounds
        (chords, 2) unit normals (sin phi, cos phi) and (chords,) offsets [m/s^2].
    """
    theta = limit_fraction * vehicle.pitch_limit
    radius = g + limit_fraction * (vehicle.max_thrust / vehicle.mass - g)
    if not math.isfinite(radius):
        radius = 1e6
    phi = np.linspace(-theta, theta, chords + 1)
    mid = 0.5 * (phi[1:] + phi[:-1])
    normals = np.column_stack([np.sin(mid), np.cos(mid)])
    return normals, np.full(chords, radius * math.cos(0.5 * (phi[1] - phi[0])))


@dataclass(frozen=True, eq=False)
class _Problem:
    """The QP min 0.5 x'Px + q'x s.t. lo <= A x <= hi over x = (x_0..x_{n-1}, z_0..z_{n-1}),
    with what each constraint row keeps (``kind``, an index of :data:`KINDS`) and at which knot."""

    P: sp.csc_matrix
    q: NDArray
    A: sp.csc_matrix
    lo: NDArray
    hi: NDArray
    kind: NDArray
    knot: NDArray
    n: int


def _problem(lin: NDArray, rows: list, trust: float, h: float, vehicle: VehicleLimits,
             g: float, limit_fraction: float, weight: float, jerk_weight: float) -> _Problem:
    import scipy.sparse as sp

    n = lin.shape[0]
    D2 = _second_difference(n, h)
    D1 = _first_difference(n, h)
    D3 = D1 @ D2  # jerk: the start's acceleration row reflects, so it starts from hover
    eye = sp.identity(n, format="csc")
    P = 2.0 * sp.block_diag([D2.T @ D2 + jerk_weight * (D3.T @ D3) + weight * eye] * 2,
                            format="csc")
    q = -2.0 * weight * np.concatenate([lin[:, 0], lin[:, 1]])
    c = math.tan(limit_fraction * vehicle.pitch_limit)
    vmax = vehicle.max_speed / math.sqrt(2.0)
    lo_box = np.concatenate([lin[:, 0] - trust, lin[:, 1] - trust])
    hi_box = np.concatenate([lin[:, 0] + trust, lin[:, 1] + trust])
    box_kind = np.full(2 * n, _BOX)
    fixed = [0, n] + ([1, n + 1] if jerk_weight > 0.0 else [])  # start, and from hover
    lo_box[fixed] = hi_box[fixed] = np.tile(lin[0], len(fixed) // 2)
    box_kind[fixed] = _START
    hs = [r for r in rows if r[0] >= len(fixed) // 2]  # the fixed knots need none
    r_idx = [r[0] for r in hs]
    H = sp.csc_matrix(
        (np.concatenate([[r[1] for r in hs], [r[2] for r in hs]]),
         (np.concatenate([np.arange(len(hs))] * 2), np.concatenate([r_idx, np.add(r_idx, n)]))),
        shape=(len(hs), 2 * n))
    h_lo = np.array([r[1] * lin[r[0], 0] + r[2] * lin[r[0], 1] + r[3] for r in hs])
    normals, bounds = thrust_polygon(vehicle, limit_fraction, g)
    knots = np.arange(n)
    blocks = [  # (rows, lower, upper, kind of each row, knot of each row)
        (sp.identity(2 * n, format="csc"), lo_box, hi_box, box_kind, np.tile(knots, 2)),
        (H, h_lo, np.full(len(hs), np.inf), np.array([r[4] for r in hs], dtype=int),
         np.array(r_idx, dtype=int)),
        (sp.hstack([D2, -c * D2]), np.full(n, -np.inf), np.full(n, c * g),
         np.full(n, _PITCH), knots),
        (sp.hstack([-D2, -c * D2]), np.full(n, -np.inf), np.full(n, c * g),
         np.full(n, _PITCH), knots),
    ]
    for (sx, cz), b in zip(normals, bounds, strict=True):  # sx a_x + cz (a_z + g) <= b
        blocks.append((sp.hstack([sx * D2, cz * D2]), np.full(n, -np.inf),
                       np.full(n, b - cz * g), np.full(n, _THRUST), knots))
    blocks.append((sp.block_diag([D1, D1]), np.full(2 * (n - 1), -vmax),
                   np.full(2 * (n - 1), vmax), np.full(2 * (n - 1), _SPEED),
                   np.tile(np.arange(n - 1), 2)))
    return _Problem(P=P, q=q, A=sp.vstack([b[0] for b in blocks], format="csc"),
                    lo=np.concatenate([b[1] for b in blocks]),
                    hi=np.concatenate([b[2] for b in blocks]),
                    kind=np.concatenate([b[3] for b in blocks]).astype(int),
                    knot=np.concatenate([b[4] for b in blocks]).astype(int), n=n)


#: OSQP settings: tight tolerances (the knots must keep centimetre slacks) and no polishing (it
#: prints to stdout when no constraint is active). The cost is left unscaled: OSQP's own
#: equilibration handles its 1/h^6 entries, and dividing it down made OSQP take six times as
#: many iterations on the default scenario's path.
_OSQP = dict(verbose=False, eps_abs=1e-7, eps_rel=1e-7, polishing=False)
#: Iterations of the QP: a feasible corridor converges in a few hundred to a few thousand (600
#: on the default scenario's path, 4600 round a sharp corner); a reformulation with the
#: accelerations as variables tied by equalities (a smaller cost matrix) took 3 to 30 times as
#: many, so the positions stay the variables. At this cap OSQP's "maximum iterations reached"
#: (seldom "primal infeasible") takes about 0.3 s.
MAX_ITERATIONS = 20000


def _solve(problem: _Problem, keep: NDArray | None = None,
           warm: NDArray | None = None) -> tuple[NDArray | None, float, str]:
    """Solve the QP, with only the rows ``keep`` (a mask) if given: (x, or None when OSQP did
    not solve it; solve time [s]; OSQP's status)."""
    import osqp

    A, lo, hi = problem.A, problem.lo, problem.hi
    if keep is not None:
        A, lo, hi = A[keep], lo[keep], hi[keep]
    solver = osqp.OSQP()
    solver.setup(problem.P, problem.q, A, lo, hi, max_iter=MAX_ITERATIONS, **_OSQP)
    if warm is not None:
        solver.warm_start(x=warm)
    res = solver.solve(raise_error=False)
    ok = res.info.status_val in (osqp.SolverStatus.OSQP_SOLVED,
                                 osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
    return (np.asarray(res.x) if ok else None), float(res.info.solve_time), res.info.status


def _pinch(problem: _Problem, tk: NDArray) -> tuple[str, str, NDArray | None, float]:
    """Why the QP has no solution, from the same QP without the vehicle's limits (pitch, thrust
    and speed rows; its positions are feasible by construction: the linear path keeps them):
    where its smoothest path asks for more than the limits allow, and by how much.

    Returns (one clause, the kind of limit, that path's x or None, solve time [s]).
    """
    limits = np.isin(problem.kind, (_PITCH, _THRUST, _SPEED))
    x, seconds, status = _solve(problem, keep=~limits)
    if x is None:
        return (f"the corridor around the path has no room (OSQP: {status})", "trust box",
                None, seconds)
    ax = problem.A[limits] @ x
    excess = np.maximum(ax - problem.hi[limits], problem.lo[limits] - ax)
    i = int(np.argmax(excess))
    kind = KINDS[int(problem.kind[limits][i])]
    when = float(tk[int(problem.knot[limits][i])])
    unit = "m/s" if kind == "speed" else "m/s^2"
    return (f"the corridor asks for more {kind} than the vehicle has at t = {when:.2f} s "
            f"(by {float(excess[i]):.2g} {unit})", kind, x, seconds)


def smooth_path(
    t: NDArray,
    xz: NDArray,
    region,
    obstacles: Sequence,
    uav_radius: float,
    ttc_min: float,
    vehicle: VehicleLimits,
    settings: SmoothingSettings | None = None,
    g: float = G,
) -> SmoothingReport:
    """Turn a validated waypoint path into a flyable :class:`BaseTrajectory` (module docstring).

    Parameters
    ----------
    t, xz
        Waypoint times (M,) [s] and positions (M, 2) [m] of a valid piecewise-linear path.
    region
        Any object with ``margin(t, x, z)`` [m] (positive inside).
    obstacles
        Obstacles with ``signed_distance(t, points)``.
    uav_radius, ttc_min
        [m] and [s], as the planner used them.
    vehicle
        Mass, thrust, pitch and speed limits.

    Raises
    ------
    SmoothingError
        When no attempt gives a trajectory that stays inside the region, clear of obstacles,
        above ``ttc_min`` and within the vehicle limits; the message gives the last failure.
    """
    settings = settings or SmoothingSettings()
    t = np.asarray(t, dtype=float)
    xz = np.asarray(xz, dtype=float)
    span = t[-1] - t[0]
    n = max(3, int(math.ceil(span / settings.knot_dt)) + 1)
    h = span / (n - 1)
    tk = t[0] + h * np.arange(n)
    tk[-1] = t[-1]
    lin = np.column_stack([np.interp(tk, t, xz[:, 0]), np.interp(tk, t, xz[:, 1])])
    trust, limits, slack = settings.trust, settings.limit_fraction, settings.slack
    weight = settings.deviation_weight
    qp_time, problem, warm = 0.0, "", None
    # a vehicle that starts at rest has, at its first instant, the time to collision of the
    # start at rest: where that is below ttc_min, its first ttc_min seconds are held to it
    # (counting down as hovering would; see _check)
    rest = float(min_ttc(xz[0], np.zeros(2), uav_radius, obstacles, t[0])) if obstacles \
        else math.inf
    for attempt in range(1, settings.attempts + 1):
        rows = _halfspaces(tk, lin, region, obstacles, uav_radius, slack, settings.near)
        qp = _problem(lin, rows, trust, h, vehicle, g, limits, weight, settings.jerk_weight)
        x, seconds, _ = _solve(qp, warm=warm)
        qp_time += seconds
        if x is None:  # no room for the vehicle's limits in the corridor: where, and which?
            problem, kind, warm, seconds = _pinch(qp, tk)
            qp_time += seconds
        else:
            warm = x
            knots = np.column_stack([x[:n], x[n:]])
            report, problem, kind = _check(tk, knots, h, region, obstacles, uav_radius, ttc_min,
                                           vehicle, settings.check_dt, g, rest)
            if not problem:
                return SmoothingReport(**{**report, "attempts": attempt, "qp_seconds": qp_time})
        # adapt to what went wrong, then try again
        if kind in ("trust box", "pitch", "thrust", "speed"):  # wider box, closer to borders
            trust /= settings.tighten
            slack *= 0.5
        elif kind == "limits":  # the spline between the knots broke a limit
            limits *= settings.tighten
        elif kind in ("region", "obstacle"):  # the spline left the corridor between knots
            slack = 2.0 * slack + 0.01
            trust *= settings.tighten
        else:  # time to collision: keep closer to the plan, whose motions keep ttc_min
            weight *= 10.0
            trust *= settings.tighten
    raise SmoothingError(f"smoothing infeasible: {problem} (after {settings.attempts} QP "
                         f"attempts)", kind)


#: [-] share of the hovering start's time to collision that the first ttc_min seconds keep
HOVER_TTC_SHARE = 0.95


def _check(tk, knots, h, region, obstacles, uav_radius, ttc_min, vehicle, check_dt, g,
           rest_ttc=math.inf):
    """Spline through the knots and check it densely: (report fields, problem, kind).

    The time to collision must be at least ``ttc_min``; during the first ``ttc_min`` seconds,
    where the start at rest has less (``rest_ttc`` [s]), at least what hovering at the start
    would keep (``HOVER_TTC_SHARE`` of ``rest_ttc`` minus the time since the start; the share
    allows for the spline's millimetre overshoot as it leaves the two coinciding start knots): a
    vehicle that starts at rest cannot take the plan's first velocity at once. The clearance
    must be positive throughout."""
    v_end = (knots[-1] - knots[-2]) / h
    traj = BaseTrajectory.from_waypoints(tk, knots, vehicle, check=False, dt=check_dt,
                                         v_end=v_end, g=g)
    margins = np.array([region.margin(float(a), float(b), float(c))
                        for a, b, c in zip(traj.t, traj.x, traj.z, strict=True)])
    margin = float(margins.min())
    clear = np.full(traj.t.size, np.inf)
    for obs in obstacles:
        clear = np.minimum(clear, obs.signed_distance(traj.t, traj.xz) - uav_radius)
    if obstacles:
        vel = np.column_stack([traj.xd, traj.zd])
        ttc = min_ttc(traj.xz, vel, uav_radius, obstacles, traj.t)
        since = traj.t - traj.t[0]
        need = np.where(since < ttc_min,
                        np.minimum(ttc_min, HOVER_TTC_SHARE * (rest_ttc - since)), ttc_min)
        k_ttc = int(np.argmin(ttc - need))
        worst_ttc = float(ttc.min())
        short = ttc[k_ttc] < need[k_ttc]
    else:
        k_ttc, worst_ttc, short = 0, math.inf, False
    min_clear = float(clear.min())
    report = dict(trajectory=traj, min_margin=float(margin), min_clearance=min_clear,
                  min_ttc=worst_ttc, max_pitch=float(np.max(np.abs(traj.pitch))),
                  max_thrust=float(np.max(traj.thrust(vehicle.mass, g))))
    try:
        check_limits(traj, vehicle, g=g)
    except TrajectoryLimitError as exc:
        return report, f"the trajectory breaks the {exc.limit} limit at t = {exc.time:.2f} s", \
            "limits"
    if margin <= 0.0:
        k = int(np.argmin(margins))
        return report, (f"the trajectory leaves the region at t = {traj.t[k]:.2f} s (by "
                        f"{-100.0 * margin:.1f} cm)"), "region"
    if min_clear <= 0.0:
        k = int(np.argmin(clear))
        return report, (f"the trajectory touches an obstacle at t = {traj.t[k]:.2f} s (by "
                        f"{-100.0 * min_clear:.1f} cm)"), "obstacle"
    if short:
        return report, (f"the trajectory's time to collision is {ttc[k_ttc]:.2f} s at "
                        f"t = {traj.t[k_ttc]:.2f} s, below {need[k_ttc]:.2f} s (ttc_min "
                        f"{ttc_min} s)"), "ttc"
    return report, "", ""
