"""Base control of the planar quadrotor: trajectory tracking and OSQP thrust allocation.

:class:`BaseController` turns the reference of a base trajectory and the (true or estimated)
base state into a desired body wrench, and :class:`ThrustAllocator` turns that wrench into the two
rotor thrusts by a small QP solved with OSQP.

Base state vectors (6,) used throughout the closed loop:

=====  ======  ======  =============================================
index  name    unit    meaning
=====  ======  ======  =============================================
0, 1   x, z    m       body centre in the world
2      pitch   rad     rotation about +y (thrust tilts toward +x)
3, 4   xd, zd  m/s     velocity of the body centre
5      pitchd  rad/s   pitch rate
=====  ======  ======  =============================================

Thrusts ``f = (f_front, f_rear)`` [N] act along body +z at body x = +rotor_arm and -rotor_arm;
in world axes they give the wrench ``(Fx, Fz, My) = B(pitch) f`` with

    B(pitch) = [[sin, sin], [cos, cos], [-r, r]].

Two controllers, the same position/attitude PD loops:

* ``reactive`` (the paper's basic thrust model): the vehicle is a rigid body of the total mass
  and of the pitch inertia at the arm's zero configuration; the arm's reaction is left to the
  feedback.
* ``compensated``: the body alone (its own mass and inertia) plus the wrench the arm exerts on it
  (weight and inertial reaction), computed by the model from the arm state, the arm's torque
  command and the base's desired acceleration, as feed-forward. It is the base part of the
  full-body inverse dynamics (RNEA) with the arm's acceleration from its forward dynamics under
  that torque, so the arm's reaction to the base's own acceleration is included exactly (using
  the arm reaction of the previous step instead would act as a one-step delay on an attitude
  loop whose inertia is mostly the arm's, and destabilise it).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import osqp
import pinocchio as pin
import scipy.sparse as sp
from numpy.typing import NDArray

from uavarm.control.plan_table import PlanTable
from uavarm.errors import SimulationError
from uavarm.model import GRAVITY, N_BASE, AerialManipulator

BASE_MODES = ("reactive", "compensated")


def rotor_wrench(f_front: float, f_rear: float, pitch: float,
                 rotor_arm: float) -> tuple[float, float, float]:
    """World wrench (Fx [N], Fz [N], My [N m]) of the two rotor thrusts [N] at ``pitch``
    [rad], the moment about the body centre: ``B(pitch) f`` of the module docstring. These are
    also the generalised forces of the planar base (x, z, pitch)."""
    tot = f_front + f_rear
    return math.sin(pitch) * tot, math.cos(pitch) * tot, rotor_arm * (f_rear - f_front)


@dataclass(frozen=True)
class AllocatorWeights:
    """Weights of the allocation QP ``min |W^(1/2) (B f - w)|^2 + effort |f|^2``.

    The moment weight is higher than the force weight so that attitude wins when the thrust
    bounds bind (an upright vehicle can recover position; a tumbling one cannot).
    """

    force: float = 1.0  # [1/N^2]
    moment: float = 100.0  # [1/(N m)^2]
    effort: float = 1e-4  # [1/N^2]

    def __post_init__(self) -> None:
        for key in ("force", "moment", "effort"):
            v = getattr(self, key)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise SimulationError(f"allocator weight {key} must be > 0, got {v!r}")


class ThrustAllocator:
    """Two bounded rotor thrusts for a desired world wrench, by a QP solved with OSQP.

    The QP in ``f = (f_front, f_rear)`` [N]::

        min  w_f |(Fx, Fz) - (sin, cos) (f1 + f2)|^2 + w_m (M - r (f2 - f1))^2 + w_e |f|^2
        s.t. 0 <= f_i <= max_thrust

    With equal weights on Fx and Fz the Hessian does not depend on the pitch, so the solver is set
    up once and only the linear term is updated each step (warm started from the last solution).

    Parameters
    ----------
    rotor_arm
        Body centre to each rotor pair [m].
    max_thrust
        Upper bound of each pair's thrust [N].
    weights
        QP weights.

    Attributes
    ----------
    solve_times : list[float]
        OSQP's own solve time of every step [s] (``info.solve_time``).
    wall_times : list[float]
        Update plus solve as seen from Python, per step [s].
    iterations : list[int]
    failures : int
        Steps where OSQP did not report "solved"; the clipped unconstrained optimum was used.
    """

    def __init__(self, rotor_arm: float, max_thrust: float,
                 weights: AllocatorWeights | None = None) -> None:
        w = weights if weights is not None else AllocatorWeights()
        self.r = float(rotor_arm)
        self.f_max = float(max_thrust)
        self.weights = w
        r = self.r
        H = (w.force * np.array([[1.0, 1.0], [1.0, 1.0]])
             + w.moment * r * r * np.array([[1.0, -1.0], [-1.0, 1.0]]) + w.effort * np.eye(2))
        self._H = H
        self._Hinv = np.linalg.inv(H)
        self.reset()

    def reset(self) -> None:
        """Back to a freshly set-up solver (no warm start, rho as at setup) and empty timing
        lists, so that a run after a reset repeats the first one bit for bit."""
        self._solver = osqp.OSQP()
        self._solver.setup(sp.triu(sp.csc_matrix(2.0 * self._H), format="csc"), np.zeros(2),
                           sp.csc_matrix(np.eye(2)), np.zeros(2), np.full(2, self.f_max),
                           verbose=False, eps_abs=1e-7, eps_rel=1e-7, polishing=False,
                           warm_starting=True, max_iter=4000)
        self._ok = osqp.SolverStatus.OSQP_SOLVED
        # osqp 1.x wraps its compiled solver (``OSQP._solver``) in a Python layer that builds a
        # namespace of every info field at each solve, about half of the per-step cost here;
        # the compiled object's own update/solve are used when present (the same solver, the
        # same results: a test compares both paths)
        core = getattr(self._solver, "_solver", None)
        self._core = core if all(hasattr(core, m) for m in ("update_data_vec", "solve", "info",
                                                               "solution")) else None
        self.solve_times: list[float] = []
        self.wall_times: list[float] = []
        self.iterations: list[int] = []
        self.failures = 0

    def wrench(self, f: NDArray[np.float64], pitch: float) -> NDArray[np.float64]:
        """World wrench (Fx [N], Fz [N], My [N m]) of thrusts ``f`` at ``pitch`` [rad]."""
        return np.array(rotor_wrench(float(f[0]), float(f[1]), pitch, self.r))

    def step(self, wrench: NDArray[np.float64], pitch: float) -> NDArray[np.float64]:
        """Thrusts (2,) [N] whose wrench is nearest ``wrench`` (Fx, Fz, My) at ``pitch``."""
        w = self.weights
        s, c = math.sin(pitch), math.cos(pitch)
        along = w.force * (s * float(wrench[0]) + c * float(wrench[1]))
        mom = w.moment * self.r * float(wrench[2])
        lin = np.array((-2.0 * (along - mom), -2.0 * (along + mom)))
        began = time.perf_counter()
        core = self._core
        if core is not None:  # the extension's solver: the same update and solve, less wrapping
            core.update_data_vec(q=lin, l=None, u=None)
            core.solve()
            info, x = core.info, core.solution.x
        else:
            self._solver.update(q=lin)
            res = self._solver.solve(raise_error=False)
            info, x = res.info, res.x
        self.wall_times.append(time.perf_counter() - began)
        self.solve_times.append(info.solve_time)
        self.iterations.append(info.iter)
        if info.status_val != self._ok:
            self.failures += 1
            return np.clip(-0.5 * self._Hinv @ lin, 0.0, self.f_max)
        f0, f1 = x.tolist() if isinstance(x, np.ndarray) else (float(x[0]), float(x[1]))
        hi = self.f_max
        return np.array((min(max(f0, 0.0), hi), min(max(f1, 0.0), hi)))

    def timing(self) -> dict[str, float]:
        """Per-step solve time figures [s] and iterations (JSON-ready)."""
        st = np.asarray(self.solve_times) if self.solve_times else np.zeros(1)
        wt = np.asarray(self.wall_times) if self.wall_times else np.zeros(1)
        it = np.asarray(self.iterations) if self.iterations else np.zeros(1)
        return {"qp_steps": len(self.solve_times), "qp_solve_mean_s": float(st.mean()),
                "qp_solve_max_s": float(st.max()), "qp_wall_mean_s": float(wt.mean()),
                "qp_iterations_mean": float(it.mean()), "qp_failures": self.failures}


@dataclass(frozen=True)
class BaseGains:
    """Natural frequencies of the base's PD loops (damping ratio ``damping``).

    The attitude loop must be several times faster than the position loop (it turns the desired
    force into a tilt) and well below the base controller's rate. With critically damped loops
    at 1 and 2 Hz the cascade's phase margin is about zero (the position loop's crossover, near
    1.4 Hz, meets the attitude loop's lag) and the compensated vehicle, whose pitch follows its
    loop exactly, keeps oscillating at 1.4 Hz; at 1 and 5 Hz it settles. The reactive vehicle,
    whose model misses the arm's reaction, saturates its rotors more at 5 Hz than at 2 Hz.
    """

    position_hz: float = 1.0  # [Hz]
    attitude_hz: float = 5.0  # [Hz]
    damping: float = 1.0  # [-]
    tilt_fraction: float = 0.9  # [-] the desired pitch stays within this share of the limit

    def __post_init__(self) -> None:
        for key in ("position_hz", "attitude_hz", "damping", "tilt_fraction"):
            v = getattr(self, key)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise SimulationError(f"base gain {key} must be > 0, got {v!r}")
        if self.tilt_fraction > 1.0:
            raise SimulationError(f"tilt_fraction must be <= 1, got {self.tilt_fraction!r}")


class BaseController:
    """Trajectory tracking of the base: desired wrench by PD loops, thrusts by the allocator.

    Parameters
    ----------
    robot
        The model (masses, inertias, arm reaction for ``compensated``).
    plan
        The base reference, sampled at this controller's rate.
    mode
        ``"reactive"`` or ``"compensated"`` (module docstring).
    gains, allocator
        Defaults: :class:`BaseGains`, a :class:`ThrustAllocator` of the robot's rotors.

    Raises
    ------
    SimulationError
        For an unknown mode.
    """

    def __init__(self, robot: AerialManipulator, plan: PlanTable, mode: str = "compensated",
                 gains: BaseGains | None = None,
                 allocator: ThrustAllocator | None = None) -> None:
        if mode not in BASE_MODES:
            raise SimulationError(f"base controller mode {mode!r} is not one of "
                                  f"{', '.join(BASE_MODES)}")
        self.robot = robot
        self.plan = plan
        self.mode = mode
        self.gains = g = gains if gains is not None else BaseGains()
        self.allocator = allocator if allocator is not None else ThrustAllocator(
            robot.thrust.rotor_arm, robot.thrust.max_thrust_per_side)
        wp, wa = 2 * math.pi * g.position_hz, 2 * math.pi * g.attitude_hz
        self._kp, self._kd = wp * wp, 2 * g.damping * wp
        self._kpa, self._kda = wa * wa, 2 * g.damping * wa
        self._tilt = g.tilt_fraction * robot.thrust.pitch_limit
        body = robot.model.inertias[robot.base_joint_id]
        if mode == "compensated":
            self.mass = float(body.mass)  # [kg] the body alone
            c = body.lever
            self.inertia = float(body.inertia[1, 1] + body.mass * (c[0] ** 2 + c[2] ** 2))
        else:
            self.mass = robot.total_mass  # [kg] rigid vehicle
            self.inertia = float(robot.mass_matrix(robot.configuration())[2, 2])  # [kg m^2]
        self._data = robot.model.createData()
        self._q = np.zeros(robot.nq)
        self._v = np.zeros(robot.nv)
        self._a = np.zeros(robot.nv)
        # rows (x, z, pitch, rates, accelerations) of the plan as Python floats
        self._rows = np.hstack((plan.pose, plan.vel, plan.acc)).tolist()
        self._pitch_acc = 0.0  # [rad/s^2] last desired pitch acceleration
        self.last_wrench = np.zeros(3)  # [N, N, N m] desired wrench of the last step
        self.last_arm_wrench = np.zeros(3)  # [N, N, N m] arm reaction used (compensated)

    def reset(self) -> None:
        """Forget the last step (and reset the allocator's solver)."""
        self._pitch_acc = 0.0
        self.allocator.reset()

    def step(self, t: float, base: NDArray[np.float64], q_arm: NDArray[np.float64],
             v_arm: NDArray[np.float64], tau_arm: NDArray[np.float64]) -> NDArray[np.float64]:
        """Rotor thrusts (2,) [N] at time ``t`` [s] for the base state ``base`` (6,).

        ``q_arm``, ``v_arm`` and ``tau_arm`` (the arm's measured angles [rad], rates [rad/s] and
        the torque command [N m] being applied) enter only in ``compensated`` mode.
        """
        row = self._rows[self.plan.index(t)]
        # the reference row and the state as Python floats (numpy scalars cost more here)
        x, z, _, xr, zr, pr, xa, za, pa_ref = row
        b = base.tolist() if isinstance(base, np.ndarray) else [float(c) for c in base]
        ax = xa + self._kp * (x - b[0]) + self._kd * (xr - b[3])
        az = za + self._kp * (z - b[1]) + self._kd * (zr - b[4])
        w = self.last_wrench
        if self.mode == "compensated":
            w[:] = self._full_body_wrench(base, q_arm, v_arm, tau_arm, ax, az, row)
        else:
            m = self.mass
            fx, fz = m * ax, m * (az + GRAVITY)
            pitch_des = min(self._tilt, max(-self._tilt, math.atan2(fx, fz)))
            pa = pa_ref + self._kpa * (pitch_des - b[2]) + self._kda * (pr - b[5])
            w[0], w[1], w[2] = fx, fz, self.inertia * pa
        return self.allocator.step(w, b[2])

    def _full_body_wrench(self, base, q_arm, v_arm, tau_arm, ax: float, az: float,
                          row: list[float]) -> NDArray[np.float64]:
        """Base wrench the full body needs for base acceleration (ax, az, pa), with ``row`` the
        plan's reference row at this instant (pose, rates, accelerations): the body's own
        inertia and weight plus the arm's reaction (the base rows of RNEA).

        The arm's acceleration is predicted: its forward dynamics under ``tau_arm`` (held until
        the arm's next step) with the base accelerating as desired. (Feeding forward a measured
        arm acceleration instead, the finite difference of the joint rates, made the attitude
        loop unstable in our runs: it acts as a one-period delay on the arm's reaction.) The
        desired pitch comes from the force the translation needs, the wrench at pa = 0 (so the
        arm's reaction to the pitch acceleration itself does not feed back into the pitch
        setpoint, which would be a positive feedback loop); the attitude loop gives pa, and the
        wrench moves exactly to it along ``dw/dpa`` (inverse dynamics is affine in the
        acceleration): ``M_b2 - M_ba M_aa^-1 M_a2``, the pitch column of the Schur complement of
        the mass matrix (the arm under a held torque).
        """
        r = self.robot
        q, v, a = self._q, self._v, self._a
        q[:N_BASE] = base[:3]
        q[N_BASE:] = q_arm
        v[:N_BASE] = base[3:6]
        v[N_BASE:] = v_arm
        a[0], a[1], a[2] = ax, az, 0.0
        a[N_BASE:] = 0.0
        # one RNEA and one CRBA: with the arm's acceleration zero, then moved to the arm's
        # forward-dynamics acceleration under tau_arm (RNEA is affine in the acceleration)
        h0 = pin.rnea(r.model, self._data, q, v, a)
        M = pin.crba(r.model, self._data, q)
        w0, col = (_arm_terms_2 if r.n_arm == 2 else _arm_terms)(M, h0, tau_arm)
        pitch_des = min(self._tilt, max(-self._tilt, math.atan2(w0[0], w0[1])))
        pa = (row[8] + self._kpa * (pitch_des - float(base[2]))
              + self._kda * (row[5] - float(base[5])))
        w = np.array((w0[0] + col[0] * pa, w0[1] + col[1] * pa, w0[2] + col[2] * pa))
        self._pitch_acc = pa
        body = self.mass * ax, self.mass * (az + GRAVITY), self.inertia * pa
        self.last_arm_wrench = np.array((body[0] - w[0], body[1] - w[1], body[2] - w[2]))
        return w


def _arm_terms(M: NDArray[np.float64], h0: NDArray[np.float64], tau_arm: NDArray[np.float64]
               ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The base wrench (Fx [N], Fz [N], My [N m]) at zero pitch acceleration and its
    derivative with respect to the pitch acceleration, for an arm of any number of joints.

    ``M`` is the mass matrix (nv, nv) (only its upper triangle is read, as CRBA fills it),
    ``h0`` the RNEA (nv,) of the state with the base's desired translation acceleration and
    the arm's acceleration zero, ``tau_arm`` the arm's torque (n_arm,) [N m]. The arm then
    accelerates by ``M_aa^-1 (tau_arm - h0_a)``, which adds ``M_ba`` times it to the base
    rows; a pitch acceleration ``pa`` moves the arm by ``-M_aa^-1 M_a2 pa`` under the held
    torque, so the wrench changes by ``(M_b2 - M_ba M_aa^-1 M_a2) pa``.
    """
    M = np.triu(M) + np.triu(M, 1).T
    Maa = M[N_BASE:, N_BASE:]
    Mba = M[:N_BASE, N_BASE:]
    acc = np.linalg.solve(Maa, np.asarray(tau_arm, dtype=float) - h0[N_BASE:])
    x = np.linalg.solve(Maa, M[N_BASE:, 2])
    w0 = h0[:N_BASE] + Mba @ acc
    col = M[:N_BASE, 2] - Mba @ x
    return (float(w0[0]), float(w0[1]), float(w0[2])), (float(col[0]), float(col[1]),
                                                        float(col[2]))


def _arm_terms_2(M: NDArray[np.float64], h0: NDArray[np.float64], tau_arm: NDArray[np.float64]
                 ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """:func:`_arm_terms` of a 2-joint arm on Python floats: the 2 x 2 solves by Cramer's
    rule, without array temporaries (a test holds it equal to the general path)."""
    (m00, m01, m02, m03, m04), (_, m11, m12, m13, m14), (_, _, m22, m23, m24), \
        (_, _, _, m33, m34), (_, _, _, _, m44) = M.tolist()  # upper triangle (CRBA)
    h = h0.tolist()
    r0, r1 = float(tau_arm[0]) - h[3], float(tau_arm[1]) - h[4]
    det = m33 * m44 - m34 * m34
    a0, a1 = (m44 * r0 - m34 * r1) / det, (m33 * r1 - m34 * r0) / det
    x0, x1 = (m44 * m23 - m34 * m24) / det, (m33 * m24 - m34 * m23) / det
    w0 = (h[0] + m03 * a0 + m04 * a1, h[1] + m13 * a0 + m14 * a1,
          h[2] + m23 * a0 + m24 * a1)
    col = (m02 - m03 * x0 - m04 * x1, m12 - m13 * x0 - m14 * x1,
           m22 - m23 * x0 - m24 * x1)
    return w0, col
