"""Closed-loop simulation of the aerial manipulator on the full-body Pinocchio model.

:func:`simulate` integrates the full body (base x, z, pitch and the arm; Pinocchio's ABA) at the
physics rate, runs the base controller and the pose filter at the base rate and the arm
controller at the arm rate (zero-order hold in between), and returns a :class:`SimResult`.

Rates (defaults; base and arm rates must divide the physics rate, the attitude rate the base
rate, the position rate the attitude rate):

==================  ========  ===============================================================
clock               default   what runs
==================  ========  ===============================================================
physics             1000 Hz   forward dynamics and integration, event checks
base                 200 Hz   sensors, base controller, thrust allocation, log
attitude             100 Hz   pose filter (predict; pitch and gyro update; position at 50 Hz)
arm                   20 Hz   arm controller (the target's sample period: 0.05 s by default)
==================  ========  ===============================================================

Base modes:

* ``prescribed`` (the paper's assumption): the base follows its trajectory exactly; the arm
  moves in that moving frame (``AerialManipulator.arm_forward_dynamics``). The thrusts logged are
  the allocation of the base wrench that inverse dynamics says the motion needs.
* ``free``: the rotor thrusts (and the wind) act on the body, the arm's reaction moves it; the
  full body is integrated by ABA with generalised forces
  ``(T sin(pitch) + Fw_x, T cos(pitch) + Fw_z, r (f_rear - f_front), tau_arm)``.

Integrators: ``semi_implicit_euler`` (default: velocity first, then the configuration with
``pinocchio.integrate``) and ``rk4`` (classical Runge-Kutta, for accuracy checks).

Events stop the simulation (the result says which, when, and keeps the samples before it):
``nan`` (a state is not finite), ``pitch_limit`` (|pitch| above the URDF limit),
``joint_limit`` (an arm joint beyond its limits), ``target_out_of_reach`` (at an arm step the
target is outside the arm's reach annulus from the true shoulder).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from planners.trajectory import BaseTrajectory
from uavarm.control.arm import ArmController
from uavarm.control.plan_table import PlanTable
from uavarm.control.thrust import BaseController, ThrustAllocator, rotor_wrench
from uavarm.disturbance import Disturbance, Sensors, generators, wind_profile
from uavarm.errors import SimulationError, UnreachableError
from uavarm.estimation import EstimatorSettings, FullBodyAccel, PoseEstimator
from uavarm.metrics import TrackingMetrics, tracking_metrics
from uavarm.model import N_BASE, AerialManipulator
from uavarm.targets import Target

BASE_MODES = ("free", "prescribed")
INTEGRATORS = ("semi_implicit_euler", "rk4")
EVENT_KINDS = ("nan", "pitch_limit", "joint_limit", "target_out_of_reach")
_SPAN_TOL = 1e-6  # [s]


def _divides(big: float, small: float) -> int | None:
    r = big / small
    k = int(round(r))
    return k if k >= 1 and abs(r - k) < 1e-9 * max(1.0, r) else None


@dataclass(frozen=True)
class SimSettings:
    """Clocks, base mode and integrator of :func:`simulate` (module docstring).

    ``arm_rate`` ``None`` takes the target's sample rate (``1 / target.dt``).

    Raises
    ------
    SimulationError
        For a non-positive rate, a base or arm rate that does not divide the physics rate, an
        unknown mode or integrator.
    """

    physics_rate: float = 1000.0  # [Hz]
    base_rate: float = 200.0  # [Hz]
    arm_rate: float | None = None  # [Hz]
    base_mode: str = "free"
    integrator: str = "semi_implicit_euler"
    reach_tolerance: float = 1e-3  # [m] slack of the out-of-reach event (inf: off)
    joint_tolerance: float = 0.01  # [rad] slack of the joint-limit event (inf: off)

    def __post_init__(self) -> None:
        for key in ("physics_rate", "base_rate", "arm_rate"):
            v = getattr(self, key)
            if v is None and key == "arm_rate":
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                    or v <= 0:
                raise SimulationError(f"simulation: {key} must be > 0 Hz, got {v!r}")
        if _divides(self.physics_rate, self.base_rate) is None:
            raise SimulationError(f"simulation: base_rate {self.base_rate:g} Hz does not divide "
                                  f"physics_rate {self.physics_rate:g} Hz")
        if self.arm_rate is not None and _divides(self.physics_rate, self.arm_rate) is None:
            raise SimulationError(f"simulation: arm_rate {self.arm_rate:g} Hz does not divide "
                                  f"physics_rate {self.physics_rate:g} Hz")
        if self.base_mode not in BASE_MODES:
            raise SimulationError(f"simulation: base_mode {self.base_mode!r} is not one of "
                                  f"{', '.join(BASE_MODES)}")
        if self.integrator not in INTEGRATORS:
            raise SimulationError(f"simulation: integrator {self.integrator!r} is not one of "
                                  f"{', '.join(INTEGRATORS)}")
        for key in ("reach_tolerance", "joint_tolerance"):
            v = getattr(self, key)
            if not (isinstance(v, int | float) and v >= 0):  # inf: the event is off
                raise SimulationError(f"simulation: {key} must be >= 0, got {v!r}")


@dataclass(frozen=True)
class SimEvent:
    """Why a simulation stopped early."""

    kind: str  # one of EVENT_KINDS
    t: float  # [s]
    detail: str

    def as_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "t": self.t, "detail": self.detail}


@dataclass(frozen=True, eq=False)
class SimResult:
    """Time series of a closed-loop run and its figures of merit.

    Base-rate log (``n`` samples at ``t``; arrays of shape (n, ...)):

    ==============  ========  ===========================================================
    field           shape     meaning
    ==============  ========  ===========================================================
    t               (n,)      [s] log times
    base            (n, 6)    true base state (x, z, pitch, xd, zd, pitchd) [SI]
    base_estimate   (n, 6)    the filter's estimate
    base_plan       (n, 6)    the planned base state
    q, v            (n, nq)   full configuration [m, rad] and velocity
    tau_arm         (n, na)   [N m] arm torques being applied
    thrusts         (n, 2)    [N] (front, rear) rotor thrusts being applied
    wind            (n, 2)    [N] wind force on the body
    ee, target      (n, 2)    [m] EE and target (x, z) in the world
    ==============  ========  ===========================================================

    Arm-rate samples (the target's samples reached before a stop): ``arm_t`` (m,),
    ``arm_ee`` (m, 2), ``arm_target`` (m, 2); the tracking metrics are computed on them.
    ``events`` is empty when the run completed.
    """

    t: NDArray[np.float64]
    base: NDArray[np.float64]
    base_estimate: NDArray[np.float64]
    base_plan: NDArray[np.float64]
    q: NDArray[np.float64]
    v: NDArray[np.float64]
    tau_arm: NDArray[np.float64]
    thrusts: NDArray[np.float64]
    wind: NDArray[np.float64]
    ee: NDArray[np.float64]
    target: NDArray[np.float64]
    arm_t: NDArray[np.float64]
    arm_ee: NDArray[np.float64]
    arm_target: NDArray[np.float64]
    events: tuple[SimEvent, ...]
    settings: SimSettings
    disturbance: Disturbance
    arm_controller: str
    base_controller: str  # "reactive", "compensated" or "none"
    reach: float  # [m] the arm's length (accuracy scale)
    duration: float  # [s] the span asked for
    wall_seconds: float  # [s] time spent in the loop
    physics_steps: int
    qp: dict[str, float] = field(default_factory=dict)

    @property
    def completed(self) -> bool:
        """True when no event stopped the run."""
        return not self.events

    @property
    def simulated_seconds(self) -> float:
        """[s] simulated time actually covered."""
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.simulated_seconds / self.wall_seconds if self.wall_seconds > 0 else math.inf

    @property
    def target_samples(self) -> int:
        """Arm samples of the whole span asked for (``arm_t`` holds the ones flown)."""
        steps = int(round(self.duration * self.settings.physics_rate))
        return steps // int(round(self.settings.physics_rate / self.settings.arm_rate)) + 1

    @property
    def metrics(self) -> TrackingMetrics:
        """ADE, RMSE, accuracy (:func:`uavarm.metrics.tracking_metrics`) over the whole target:
        after a stop, the samples not flown count as missed."""
        return tracking_metrics(self.arm_ee, self.arm_target, self.reach,
                                samples=max(self.target_samples, self.arm_t.size))

    @property
    def base_deviation(self) -> NDArray[np.float64]:
        """(n,) [m] distance of the true base position from the planned one."""
        d = self.base[:, :2] - self.base_plan[:, :2]
        return np.hypot(d[:, 0], d[:, 1])

    @property
    def max_base_deviation_m(self) -> float:
        return float(self.base_deviation.max())

    @property
    def max_pitch_rad(self) -> float:
        return float(np.abs(self.base[:, 2]).max())

    @property
    def estimation_rmse_m(self) -> float:
        """[m] RMS distance between the estimated and the true base position."""
        d = self.base_estimate[:, :2] - self.base[:, :2]
        return float(np.sqrt(np.mean(d[:, 0] ** 2 + d[:, 1] ** 2)))

    @property
    def estimation_pitch_rmse_rad(self) -> float:
        return float(np.sqrt(np.mean((self.base_estimate[:, 2] - self.base[:, 2]) ** 2)))

    def figures(self) -> dict[str, Any]:
        """JSON-ready figures of merit (the keys of ``uavarm track --json``)."""
        m = self.metrics
        return {
            "arm_controller": self.arm_controller,
            "base_controller": self.base_controller,
            "base_mode": self.settings.base_mode,
            "use_estimate": self.disturbance.use_estimate,
            "arm_mass_scale": self.disturbance.arm_mass_scale,
            "completed": self.completed,
            "simulated_s": self.simulated_seconds,
            "target_s": self.duration,
            "flown_fraction": m.flown_fraction,
            "rmse_m": m.rmse_m,
            "ade_m": m.ade_m,
            "max_error_m": m.max_error_m,
            "accuracy_pct": m.accuracy_pct,
            "max_base_deviation_m": self.max_base_deviation_m,
            "max_pitch_rad": self.max_pitch_rad,
            "estimation_rmse_m": self.estimation_rmse_m,
            "estimation_pitch_rmse_rad": self.estimation_pitch_rmse_rad,
            "max_abs_tau_Nm": np.abs(self.tau_arm).max(axis=0).tolist(),
            "max_thrust_N": float(self.thrusts.max()),
            "min_thrust_N": float(self.thrusts.min()),
            "events": [e.as_dict() for e in self.events],
            "wall_s": self.wall_seconds,
            "real_time_factor": self.real_time_factor,
            "physics_steps": self.physics_steps,
            "rates_hz": {"physics": self.settings.physics_rate, "base": self.settings.base_rate,
                         "arm": self.settings.arm_rate},
            **self.qp,
        }


def check_base_trajectory(robot: AerialManipulator, target: Target, base: BaseTrajectory,
                          source: str = "base trajectory") -> None:
    """Check that ``base`` covers the target's span and keeps every target sample within the
    arm's reach (inside the joint limits).

    Raises
    ------
    SimulationError
        When the trajectory starts after or ends before the target.
    UnreachableError
        At the first target sample out of reach; the message names the time and the distance.
    """
    t = target.t
    if base.t0 > t[0] + _SPAN_TOL or base.t1 < t[-1] - _SPAN_TOL:
        raise SimulationError(f"{source}: spans [{base.t0:g}, {base.t1:g}] s but the target "
                              f"spans [{t[0]:g}, {t[-1]:g}] s; it must cover the target")
    b = base.at(t)
    pose = np.column_stack((b.x, b.z, b.pitch))
    shoulder = np.array([robot.body_to_world(p, robot.mount) for p in pose])
    r = np.hypot(*(target.p - shoulder).T)
    r_min, r_max = robot.reach_annulus()
    for k in range(t.size):
        if not r_min - 1e-9 <= r[k] <= r_max + 1e-9:
            raise UnreachableError(
                f"{source}: at t = {t[k]:.3f} s the target ({target.p[k][0]:.3f}, "
                f"{target.p[k][1]:.3f}) m is {r[k]:.3f} m from the shoulder, outside the arm's "
                f"reach [{r_min:.3f}, {r_max:.3f}] m (base at ({pose[k][0]:.3f}, "
                f"{pose[k][1]:.3f}) m)")
        try:
            robot.ik(target.p[k], base=pose[k])
        except UnreachableError as exc:
            raise UnreachableError(f"{source}: at t = {t[k]:.3f} s: {exc}") from None


class Plant:
    """The closed loop's plant, stepped one arm-control period at a time.

    Everything of the closed loop except the arm controller: the full-body Pinocchio model at the
    physics rate (or the arm alone under a prescribed base), the base controller and the thrust
    allocation at the base rate, the sensors and the pose filter, the wind, the event checks and
    the log (module docstring). :func:`simulate` is a loop over it, and the Gymnasium
    environment (:mod:`uavarm.envs`) wraps it, so both run the same dynamics::

        plant = Plant(robot, base, target, settings, disturbance)
        plant.reset(seed, q_arm0)
        while not plant.done:
            t, q_arm, v_arm, told = plant.arm_input()
            plant.step(controller.step(t, q_arm, v_arm, told))
        result = plant.result("name")

    After :meth:`reset` and after each :meth:`step` the plant waits at an arm-control instant
    (:attr:`t`, arm sample :attr:`k`) with that instant's sensing done: the filter has run, the EE
    and the target are sampled, the reach is checked. :meth:`step` holds the given torques over
    one arm period (clipped to the URDF effort limits) and returns the events that stopped the
    run, if one did. The run is :attr:`done` when an event stopped it or the span is flown.

    The plant has its own ``pin.Data``; the robot's model is shared, not changed.

    Parameters
    ----------
    robot, base, target, settings, disturbance, base_control, estimator, duration
        As for :func:`simulate`.

    Raises
    ------
    SimulationError
        For rates that do not fit the target's period, a base trajectory that does not cover
        the run, a bad duration.
    """

    def __init__(self, robot: AerialManipulator, base: BaseTrajectory, target: Target,
                 settings: SimSettings | None = None, disturbance: Disturbance | None = None, *,
                 base_control: str | BaseController | None = "compensated",
                 estimator: EstimatorSettings | None = None,
                 duration: float | None = None) -> None:
        s = settings if settings is not None else SimSettings()
        d = disturbance if disturbance is not None else Disturbance()
        t0 = float(target.t[0])
        span = target.duration if duration is None else float(duration)
        if not (math.isfinite(span) and 0 < span <= target.duration + _SPAN_TOL):
            raise SimulationError(f"duration must be in (0, {target.duration:g}] s, got "
                                  f"{duration!r}")
        if base.t0 > t0 + _SPAN_TOL or base.t1 < t0 + span - _SPAN_TOL:
            raise SimulationError(f"base trajectory spans [{base.t0:g}, {base.t1:g}] s, the run "
                                  f"[{t0:g}, {t0 + span:g}] s")
        arm_rate = s.arm_rate if s.arm_rate is not None else 1.0 / target.dt
        arm_div = _divides(s.physics_rate, arm_rate)
        if arm_div is None:
            raise SimulationError(f"simulation: the arm rate {arm_rate:g} Hz (target period "
                                  f"{target.dt:g} s) does not divide physics_rate "
                                  f"{s.physics_rate:g} Hz")
        s = SimSettings(s.physics_rate, s.base_rate, arm_rate, s.base_mode, s.integrator,
                        s.reach_tolerance, s.joint_tolerance)
        att_div = _divides(s.base_rate, d.attitude_rate)
        if att_div is None:
            raise SimulationError(f"disturbance: attitude_rate {d.attitude_rate:g} Hz does not "
                                  f"divide the base rate {s.base_rate:g} Hz")
        pos_div = _divides(d.attitude_rate, d.position_rate)
        if pos_div is None:
            raise SimulationError(f"disturbance: position_rate {d.position_rate:g} Hz does not "
                                  f"divide the attitude rate {d.attitude_rate:g} Hz")
        self.robot = robot
        self.target = target
        self.settings = s
        self.disturbance = d
        self.duration = span  # [s]
        self.t0 = t0  # [s]
        self._model = robot.model
        self._data = robot.model.createData()
        self._arm_div = arm_div
        self._base_div = _divides(s.physics_rate, s.base_rate)
        self._att_div = att_div
        self._pos_div = pos_div * att_div  # in base ticks
        self._h = 1.0 / s.physics_rate
        self._n = int(round(span * s.physics_rate))
        self._prescribed = s.base_mode == "prescribed"
        self._rk4 = s.integrator == "rk4"
        self._sub = 2 if self._rk4 else 1
        self._ptab = PlanTable.sample(base, t0, t0 + span, s.physics_rate * self._sub)
        self._btab = PlanTable.sample(base, t0, t0 + span, s.base_rate)
        if isinstance(base_control, BaseController):
            bctl: BaseController | None = base_control
        elif base_control is None:
            bctl = None
        else:
            bctl = BaseController(robot, self._btab, base_control)
        self._bctl = bctl
        self.base_controller = "none" if bctl is None else bctl.mode
        self._alloc = bctl.allocator if bctl is not None else ThrustAllocator(
            robot.thrust.rotor_arm, robot.thrust.max_thrust_per_side)
        self._estimator = estimator
        self._aligned = abs(arm_rate * target.dt - 1.0) < 1e-9
        nb = self._n // self._base_div + 1
        self._tg_base = target.position_at(t0 + np.arange(nb) / s.base_rate)
        self._reach = robot.reach_annulus()
        self._lim = robot.arm_effort_limit
        self._done = True  # until reset

    # --- what a controller is told at the current arm instant
    @property
    def done(self) -> bool:
        """True when an event stopped the run or its span is flown (call :meth:`reset`)."""
        return self._done

    @property
    def t(self) -> float:
        """[s] the current instant."""
        return self.t0 + self._i * self._h

    @property
    def k(self) -> int:
        """Index of the current arm sample (0 at the start)."""
        return self._ja - 1

    @property
    def arm_steps(self) -> int:
        """Arm-control periods of the whole span."""
        return self._n // self._arm_div

    @property
    def events(self) -> tuple[SimEvent, ...]:
        """The events that stopped the run (empty while it runs or when it completed)."""
        return tuple(self._events)

    @property
    def q(self) -> NDArray[np.float64]:
        """(nq,) the true configuration now [m, rad] (a copy)."""
        return self._q.copy()

    @property
    def v(self) -> NDArray[np.float64]:
        """(nv,) the true velocity now [m/s, rad/s] (a copy)."""
        return self._v.copy()

    @property
    def base_told(self) -> NDArray[np.float64]:
        """(6,) the base state the controllers read now: the filter's estimate or the truth
        (``disturbance.use_estimate``), a copy."""
        return np.array(self._view, dtype=float)

    @property
    def ee(self) -> NDArray[np.float64]:
        """(2,) [m] the true EE position (x, z) at the current arm sample."""
        return self._A_ee[self._ja - 1].copy()

    @property
    def target_now(self) -> NDArray[np.float64]:
        """(2,) [m] the EE target at the current arm sample."""
        return self._A_tg[self._ja - 1].copy()

    @property
    def thrusts(self) -> NDArray[np.float64]:
        """(2,) [N] the rotor thrusts being applied (front, rear)."""
        return self._thr.copy()

    def arm_input(self) -> tuple[float, NDArray, NDArray, NDArray]:
        """``(t, q_arm, v_arm, base)`` for the arm controller's step now. The arrays are the
        plant's own (a controller must not keep or change them)."""
        return self.t, self._q[N_BASE:], self._v[N_BASE:], self._view

    def reset(self, seed: int = 0, q_arm: NDArray[np.float64] | None = None) -> None:
        """Start again from the planned start (plus the disturbance's offset), the arm at
        ``q_arm`` [rad] (default: the IK of the first target sample from the planned start),
        with the wind and the sensor noise of ``seed``.

        Raises
        ------
        UnreachableError
            When the first target sample is out of reach and no ``q_arm`` is given.
        SimulationError
            For a bad seed.
        """
        robot, d = self.robot, self.disturbance
        ptab, t0, h, n = self._ptab, self.t0, self._h, self._n
        rng_wind, rng_sens = generators(seed)
        self._wind = wind_profile(d, t0 + np.arange(n + 1) * h, rng_wind)
        self._wind_l = self._wind.tolist()  # (x, z) [N] per physics step, as Python floats
        self._sensors = Sensors(d, rng_sens)
        q = np.zeros(robot.nq)
        v = np.zeros(robot.nv)
        q[:N_BASE] = ptab.pose[0]
        v[:N_BASE] = ptab.vel[0]
        if q_arm is not None:
            q[N_BASE:] = q_arm
        else:
            try:
                q[N_BASE:] = robot.ik(self.target.p[0], base=ptab.pose[0])
            except UnreachableError as exc:
                raise UnreachableError(f"base trajectory: at t = {t0:.3f} s: {exc}") from None
        q[0] += d.initial_offset[0]
        q[1] += d.initial_offset[1]
        q[2] += d.initial_pitch_offset
        est_settings = self._estimator if self._estimator is not None else EstimatorSettings(
            kind=d.estimator, position_noise=d.position_noise, attitude_noise=d.attitude_noise,
            gyro_noise=d.gyro_noise,
            initial_position_sigma=max(0.1, float(np.hypot(*d.initial_offset))),
            initial_pitch_sigma=max(0.05, abs(d.initial_pitch_offset)))
        x_plan0 = np.concatenate((ptab.pose[0], ptab.vel[0]))
        self._body_accel = FullBodyAccel(robot)
        self._filt = PoseEstimator(robot.total_mass, float(robot.mass_matrix(q)[2, 2]),
                                   robot.thrust.rotor_arm, 1.0 / d.attitude_rate, est_settings,
                                   x_plan0, accel=self._body_accel)
        if self._bctl is not None:
            self._bctl.reset()  # and its allocator
        else:
            self._alloc.reset()
        nb = n // self._base_div + 1
        na_log = n // self._arm_div + 1
        na = robot.n_arm
        self._Lb, self._Le = np.full((nb, 6), np.nan), np.full((nb, 6), np.nan)
        self._Lq, self._Lv = np.full((nb, robot.nq), np.nan), np.full((nb, robot.nv), np.nan)
        self._Lthr, self._Ltau = np.full((nb, 2), np.nan), np.full((nb, na), np.nan)
        self._Lt = np.full(nb, np.nan)
        self._A_t = np.full(na_log, np.nan)
        self._A_ee = np.full((na_log, 2), np.nan)
        self._A_tg = np.full((na_log, 2), np.nan)
        self._events: list[SimEvent] = []
        self._tau = np.zeros(robot.nv)
        self._tau_arm = np.zeros(na)
        self._thr = np.zeros(2)
        self._thr_mean = np.zeros(2)  # [N] sum, then mean, of the thrusts over the filter period
        self._true_b = np.zeros(6)
        self._est = x_plan0.copy()
        self._view = self._est if d.use_estimate else self._true_b
        self._acc = np.zeros(robot.nv)
        self._dq = np.zeros(robot.nv)
        self._q, self._v = q, v
        self._qs = q.tolist()
        self._thr_f = (0.0, 0.0)  # the thrusts as Python floats
        self._jb = self._ja = 0
        self._i = 0
        self._stop: SimEvent | None = None
        self._done = False
        self._wall = 0.0
        began = time.perf_counter()
        self._advance(sense_first=True)
        self._began = began
        self._wall = time.perf_counter() - began

    def step(self, tau_arm: NDArray[np.float64]) -> tuple[SimEvent, ...]:
        """Hold the joint torques ``tau_arm`` (n_arm,) [N m], clipped to the URDF effort limits,
        over one arm period; return the events that stopped the run (empty while it goes on).

        Raises
        ------
        SimulationError
            When the run is :attr:`done` (call :meth:`reset`).
        """
        if self._done:
            raise SimulationError("plant: the run is over (an event or the end of the span); "
                                  "call reset() first")
        self._tau_arm[:] = np.clip(tau_arm, -self._lim, self._lim)
        self._advance(sense_first=False)
        self._wall = time.perf_counter() - self._began
        return tuple(self._events)

    def _advance(self, sense_first: bool) -> None:
        """Run the physics instants from the current one to the next arm-control instant
        (sensing first when ``sense_first``), or to the end or an event."""
        robot, s, d = self.robot, self.settings, self.disturbance
        model, data = self._model, self._data
        n, h, t0 = self._n, self._h, self.t0
        base_div, arm_div, att_div, pos_div = (self._base_div, self._arm_div, self._att_div,
                                               self._pos_div)
        prescribed, rk4, sub = self._prescribed, self._rk4, self._sub
        ptab, bctl, alloc = self._ptab, self._bctl, self._alloc
        sensors, filt, body_accel = self._sensors, self._filt, self._body_accel
        target, aligned = self.target, self._aligned
        wind, wind_l = self._wind, self._wind_l
        r_arm = robot.thrust.rotor_arm
        lo, hi = robot.arm_lower.tolist(), robot.arm_upper.tolist()
        jtol = s.joint_tolerance
        pitch_limit = robot.thrust.pitch_limit
        r_min, r_max = self._reach
        na = robot.n_arm
        Lb, Le, Lq, Lv, Lthr, Ltau, Lt = (self._Lb, self._Le, self._Lq, self._Lv, self._Lthr,
                                          self._Ltau, self._Lt)
        A_t, A_ee, A_tg = self._A_t, self._A_ee, self._A_tg
        events = self._events
        tau, tau_arm, thr, thr_mean = self._tau, self._tau_arm, self._thr, self._thr_mean
        true_b, est, view, acc, dq = self._true_b, self._est, self._view, self._acc, self._dq
        q, v, qs, thr_f = self._q, self._v, self._qs, self._thr_f
        jb, ja, i, stop = self._jb, self._ja, self._i, self._stop
        done = False

        def gen_force(qq: NDArray, i: int) -> NDArray:
            tau[:N_BASE] = rotor_wrench(float(thr[0]), float(thr[1]), float(qq[2]), r_arm)
            tau[0] += wind[i, 0]
            tau[1] += wind[i, 1]
            tau[N_BASE:] = tau_arm
            return tau

        sense = sense_first
        while True:
            t = t0 + i * h
            on_base = i % base_div == 0
            j = i // base_div
            if sense:  # the instant's sensing, up to the arm controller's step
                stop = None
                if on_base:
                    true_b[:3] = q[:3]
                    true_b[3:] = v[:3]
                    if j > 0 and j % att_div == 0:  # the filter runs at the attitude rate
                        z_pos = sensors.position(q) if j % pos_div == 0 else None
                        body_accel.set_arm(q[N_BASE:], v[N_BASE:], tau_arm)
                        # predicted with the mean of the thrusts commanded over the filter period
                        thr_mean *= 1.0 / att_div
                        est = filt.step(thr_mean, z_pos, sensors.attitude(q), sensors.gyro(v))
                        thr_mean[:] = 0.0
                    view = est if d.use_estimate else true_b
                if i % arm_div == 0:
                    ka = i // arm_div
                    pin.forwardKinematics(model, data, q)
                    ee = pin.updateFramePlacement(model, data,
                                                  robot.ee_frame_id).translation[0:3:2]
                    tg = target.p[ka] if aligned and ka < target.n else target.position_at(t)
                    A_t[ka], A_ee[ka], A_tg[ka] = t, ee, tg
                    ja = ka + 1
                    shoulder = robot.body_to_world(q[:3], robot.mount)
                    rr = math.hypot(tg[0] - shoulder[0], tg[1] - shoulder[1])
                    if not (r_min - s.reach_tolerance <= rr <= r_max + s.reach_tolerance):
                        stop = SimEvent("target_out_of_reach", t,
                                        f"target ({tg[0]:.3f}, {tg[1]:.3f}) m is {rr:.3f} m from "
                                        f"the shoulder, outside [{r_min:.3f}, {r_max:.3f}] m")
                    elif i < n:
                        break  # the arm controller's turn (step() goes on from here)
            sense = True
            # the base controller runs after the arm's command of the same instant (it feeds it
            # forward in compensated mode)
            if on_base and i < n and bctl is not None and stop is None:
                if prescribed:  # thrusts the planned motion needs: inverse dynamics' base part
                    w = pin.rnea(model, data, q, v, acc)[:N_BASE]
                    w[0] -= wind[i, 0]
                    w[1] -= wind[i, 1]
                    thr[:] = alloc.step(w, float(q[2]))
                else:
                    thr[:] = bctl.step(t, view, q[N_BASE:], v[N_BASE:], tau_arm)
            if on_base:  # one row per base tick, after that tick's control
                thr_mean += thr
                thr_f = (float(thr[0]), float(thr[1]))
                Lt[j] = t
                Lb[j] = true_b
                Le[j] = est
                Lq[j] = q
                Lv[j] = v
                Lthr[j] = thr
                Ltau[j] = tau_arm
                jb = j + 1
            if stop is not None:
                events.append(stop)
                done = True
                break
            if i == n:
                done = True
                break

            # --- physics step
            if prescribed:
                k2 = i * sub
                if rk4:
                    qa, va = q[N_BASE:].copy(), v[N_BASE:].copy()

                    def fa(k: int, qa_: NDArray, va_: NDArray, q=q, v=v) -> NDArray:
                        q[:N_BASE] = ptab.pose[k]
                        v[:N_BASE] = ptab.vel[k]
                        q[N_BASE:] = qa_
                        v[N_BASE:] = va_
                        return robot.arm_forward_dynamics(q, v, ptab.acc[k], tau_arm)

                    a1 = fa(k2, qa, va)
                    a2 = fa(k2 + 1, qa + 0.5 * h * va, va + 0.5 * h * a1)
                    v2 = va + 0.5 * h * a1
                    a3 = fa(k2 + 1, qa + 0.5 * h * v2, va + 0.5 * h * a2)
                    v3 = va + 0.5 * h * a2
                    a4 = fa(k2 + 2, qa + h * v3, va + h * a3)
                    v4 = va + h * a3
                    qa = qa + h / 6.0 * (va + 2 * v2 + 2 * v3 + v4)
                    va = va + h / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
                    q[N_BASE:], v[N_BASE:] = qa, va
                    acc[N_BASE:] = a1
                else:
                    aa = robot.arm_forward_dynamics(q, v, ptab.acc[k2], tau_arm)
                    acc[N_BASE:] = aa
                    v[N_BASE:] += h * aa
                    q[N_BASE:] += h * v[N_BASE:]
                q[:N_BASE] = ptab.pose[k2 + sub]
                v[:N_BASE] = ptab.vel[k2 + sub]
                acc[:N_BASE] = ptab.acc[k2 + sub]
            elif rk4:
                k1 = pin.aba(model, data, q, v, gen_force(q, i))
                q2 = pin.integrate(model, q, 0.5 * h * v)
                v2 = v + 0.5 * h * k1
                k2v = pin.aba(model, data, q2, v2, gen_force(q2, i))
                q3 = pin.integrate(model, q, 0.5 * h * v2)
                v3 = v + 0.5 * h * k2v
                k3 = pin.aba(model, data, q3, v3, gen_force(q3, i))
                q4 = pin.integrate(model, q, h * v3)
                v4 = v + h * k3
                k4 = pin.aba(model, data, q4, v4, gen_force(q4, i))
                q = pin.integrate(model, q, h / 6.0 * (v + 2 * v2 + 2 * v3 + v4))
                v = v + h / 6.0 * (k1 + 2 * k2v + 2 * k3 + k4)
            else:  # the hot path: rotor_wrench inlined, on Python floats
                th = qs[2]
                f0, f1 = thr_f
                tot = f0 + f1
                wx, wz = wind_l[i]
                tau[0] = math.sin(th) * tot + wx
                tau[1] = math.cos(th) * tot + wz
                tau[2] = r_arm * (f1 - f0)
                tau[N_BASE:] = tau_arm
                a = pin.aba(model, data, q, v, tau)
                a *= h
                v = v + a
                np.multiply(v, h, out=dq)
                q = pin.integrate(model, q, dq)

            # --- events on the new state (a NaN fails the pitch comparison; the full finite
            # check runs at the base ticks)
            qs = q.tolist()
            tn = t + h
            if not abs(qs[2]) <= pitch_limit:
                if math.isfinite(qs[2]):
                    events.append(SimEvent("pitch_limit", tn, f"|pitch| = {abs(qs[2]):.3f} rad "
                                           f"exceeds the limit {pitch_limit:g} rad"))
                else:
                    events.append(SimEvent("nan", tn, "the state is not finite (the dynamics "
                                           "diverged)"))
                done = True
                break
            if (i + 1) % base_div == 0 and not math.isfinite(float(q @ q + v @ v)):
                events.append(SimEvent("nan", tn, "the state is not finite (the dynamics "
                                       "diverged)"))
                done = True
                break
            bad = None
            for jj in range(na):
                qj = qs[N_BASE + jj]
                if qj < lo[jj] - jtol or qj > hi[jj] + jtol:
                    bad = jj
                    break
            if bad is not None:
                aj = robot.arm_joints[bad]
                events.append(SimEvent("joint_limit", tn, f"joint '{aj.name}' at "
                                       f"{qs[N_BASE + bad]:.3f} rad is outside [{aj.lower:g}, "
                                       f"{aj.upper:g}] rad"))
                done = True
                break
            i += 1

        self._est, self._view = est, view
        self._q, self._v, self._qs, self._thr_f = q, v, qs, thr_f
        self._jb, self._ja, self._i, self._stop = jb, ja, i, stop
        self._done = done

    def result(self, arm_controller: str = "?") -> SimResult:
        """The run so far as a :class:`SimResult` (its arrays are copies, read-only)."""
        robot = self.robot
        jb, ja = self._jb, self._ja
        sl = slice(0, jb)
        qlog = self._Lq[sl].copy()
        ee_body = robot.ee_in_body_batch(qlog[:, N_BASE:])
        c, sn = np.cos(qlog[:, 2]), np.sin(qlog[:, 2])
        ee_log = qlog[:, :2] + np.column_stack((c * ee_body[:, 0] + sn * ee_body[:, 1],
                                                -sn * ee_body[:, 0] + c * ee_body[:, 1]))
        plan = np.hstack((self._btab.pose[:jb], self._btab.vel[:jb]))
        out = {"base": self._Lb[sl].copy(), "est": self._Le[sl].copy(), "plan": plan,
               "q": qlog, "v": self._Lv[sl].copy(), "tau": self._Ltau[sl].copy(),
               "thr": self._Lthr[sl].copy(), "wind": self._wind[::self._base_div][:jb].copy(),
               "ee": ee_log, "tg": self._tg_base[:jb].copy(), "t": self._Lt[sl].copy(),
               "at": self._A_t[:ja].copy(), "aee": self._A_ee[:ja].copy(),
               "atg": self._A_tg[:ja].copy()}
        for arr in out.values():
            arr.setflags(write=False)
        return SimResult(
            t=out["t"], base=out["base"], base_estimate=out["est"], base_plan=out["plan"],
            q=out["q"], v=out["v"], tau_arm=out["tau"], thrusts=out["thr"], wind=out["wind"],
            ee=out["ee"], target=out["tg"], arm_t=out["at"], arm_ee=out["aee"],
            arm_target=out["atg"], events=tuple(self._events), settings=self.settings,
            disturbance=self.disturbance, arm_controller=arm_controller,
            base_controller=self.base_controller, reach=robot.reach, duration=self.duration,
            wall_seconds=self._wall, physics_steps=self._i, qp=self._alloc.timing())


def simulate(robot: AerialManipulator, base: BaseTrajectory, target: Target,
             arm: ArmController, settings: SimSettings | None = None,
             disturbance: Disturbance | None = None, *,
             base_control: str | BaseController | None = "compensated",
             estimator: EstimatorSettings | None = None, seed: int = 0,
             duration: float | None = None) -> SimResult:
    """Run the closed loop from the target's first sample for ``duration`` (default: the
    target's span): a loop of ``arm`` over a :class:`Plant`.

    Parameters
    ----------
    robot
        The true plant (apply an arm mass scale beforehand with
        :func:`uavarm.disturbance.scale_arm_mass`; ``disturbance.arm_mass_scale`` is only
        recorded here).
    base
        The planned base trajectory (the reference of the base controller, the motion itself in
        ``prescribed`` mode). It must cover the target's span.
    target
        The EE target; the arm controller runs at its sample rate unless ``settings.arm_rate``.
    arm
        An :class:`~uavarm.control.arm.ArmController`.
    settings
        Clocks, base mode, integrator (default :class:`SimSettings`).
    disturbance
        Wind, sensor noise, initial offset and whether the controllers read the estimate
        (default: none).
    base_control
        ``"compensated"``, ``"reactive"``, a ready :class:`BaseController`, or ``None`` (no
        thrust at all: the free-fall / momentum case).
    estimator
        Filter settings (default: from ``disturbance``'s noise levels and kind).
    seed
        Seed of the wind and the sensor noise.

    Raises
    ------
    SimulationError
        For rates that do not fit the target's period, a base trajectory that does not cover
        the run, a bad duration.
    """
    plant = Plant(robot, base, target, settings, disturbance, base_control=base_control,
                  estimator=estimator, duration=duration)
    q_arm0 = getattr(arm, "initial_arm", None)
    generators(seed)  # a bad seed is refused before the controller is reset
    arm.reset()
    plant.reset(seed, q_arm0)
    step, arm_input, arm_step = plant.step, plant.arm_input, arm.step
    while not plant.done:
        step(arm_step(*arm_input()))
    return plant.result(getattr(arm, "name", "?"))
