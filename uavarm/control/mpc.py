"""Nonlinear MPC of the arm with CasADi: the optimal-control baseline beside the Q-learner.

State ``x = [q_arm, v_arm, tau_prev]`` (3n): the arm's angles [rad] and rates [rad/s], and the
torque [N m] held over the previous period (for the torque-rate cost; without that cost the
state is ``[q_arm, v_arm]``). The base's motion over the horizon (positions, rates and
accelerations of x, z, pitch, sampled at the knots and the half steps) is a parameter, so the
arm's dynamics in the moving base frame are exact: they are the CasADi twin of the Pinocchio
model (:mod:`uavarm.control.symbolic`). Two transcriptions:

* ``forward`` (default): the input is the torque, held over the period as the plant holds it,
  and one classical Runge-Kutta step (``integrator="rk4"``, the default) of the forward
  dynamics gives the next state. ``"midpoint"`` (explicit midpoint, half the cost) tracks as
  well on a calm base but not on a ringing one: over the default scenario's 10 s, 4.2 mm
  RMSE against RK4's 1.4 mm with gusts, 19 mm against 12 mm with the noisy estimate. A
  semi-implicit Euler step was worse still (the heavy arm failed).
* ``inverse``: the input is the arm acceleration, held over the period (exact double-integrator
  update), and the torque is the RNEA of the motion at the knot. It is cheaper to solve, but
  the plant holds the torque, not the acceleration, so it tracks about 1 mm worse.

Cost: the squared EE-target distance at every knot, the torque effort, the torque change from
one knot to the next (the first knot against the torque being applied), a small velocity term
and a terminal EE term; constraints: the URDF's joint and effort limits. The arm may have any
number of joints; with three or more it is redundant for the EE's two coordinates, and the
motions that leave the EE in place (self-motion) cost only torque. Under the small velocity
weight of a 2-joint arm such an arm then drifts along its self-motion toward where gravity
costs least (a joint limit, in our runs), and the solver, on a cost almost flat along it,
needs two to three times the iterations; the larger velocity weight ``w_v_redundant`` damps
the self-motion and keeps both (measured figures: docs/concepts/mpc.md).

**The base over the horizon.** With the base prescribed the plan is the base motion. With the
base free (the thrusts move it and the arm's reaction disturbs it) the base the controller is
told at ``t`` (true or estimated, ``base_now`` of :meth:`ArmMpc.step`) differs from its plan,
and the horizon's base is the plan plus that deviation propagated by the base controller's
closed loop: the flight controller (:class:`uavarm.control.thrust.BaseController`) steers the
deviation ``e`` of each base coordinate (x, z: the position loop; pitch: the attitude loop) by a
PD law ``e'' = -w^2 e - 2 zeta w e'``, so with the told deviation and its rate as the initial
conditions, ``e(s) = exp(-w s) (e0 + (e0' + w e0) s)`` (zeta = 1) with its exact rate and
acceleration, at every sample time ``s`` after ``t``. The natural frequencies are settings
(``base_position_hz``, ``base_pitch_hz``; :func:`uavarm.experiments.build_arm_controller` takes
the scenario's). This matters: the arm's reaction pitches the base within one control period
(a shoulder torque of 1 N m on the body's small pitch inertia), so a horizon that ignores the
deviation, or holds it constant, or extrapolates it without its decay, or differentiates it
over a period instead of using the told rate, lets the MPC predict the EE wrongly and fight
the base: in our runs (before the torque-rate cost below) each of these saturated the torques
and lost the target or the pitch within a second, while the decaying deviation completed the
free-base conditions with the true pose; with the cost, the plan alone still loses the target
within 2 s (a test checks it), and the decaying deviation completes every condition of
:data:`uavarm.experiments.COMPARE_CONDITIONS`. The torque-rate cost keeps the torque from
jumping between knots; it was essential with a pose filter whose process model left out the
arm's reaction (each torque step then showed up as a pitch-rate error in the estimate, which
an MPC free to jump its torque answered with a larger opposite step). With the full-body
process model of :mod:`uavarm.estimation` a weight of 1 is enough.

**The SQP (the default solver).** The problem is declared stage by stage (x0, u0, x1, u1, ...),
so its linearisation is a QP with the stage structure of optimal control, which HPIPM (CasADi's
``hpipm`` conic, an interior point method on the Riccati recursion) solves. With
``solver="sqp"`` a converged step is a Gauss-Newton SQP with full steps: it linearises the
constraints and the cost's residuals at the shifted last plan (the QP's Hessian is
``2 J^T W J``), solves that QP, and repeats from the new point. It stops when its iterate's
error estimate is below ``tol``: the last step's largest entry ``d_k`` (rad, rad/s, N m) when it
is below ``tol`` itself, else ``r / (1 - r) d_k`` with ``r = d_k / d_(k-1)``, the bound on the
distance to the limit of a linearly converging iteration (the Gauss-Newton SQP converges
linearly, at about ``r = 1e-4`` here). On the benchmark's default case it stops after 2 QPs
(sometimes 3), and its plans are IPOPT's at tol 1e-12 to 5e-10 N m (Fatrop's at tol 1e-8:
2e-11 N m). CasADi's own ``sqpmethod`` was tried in its place: with qrqp it took 6 ms a step
(2 iterations) where Fatrop took 1.4 ms, and with HPIPM it stopped on every step with
``Search_Direction_Becomes_Too_Small``. Where it does not converge within ``sqp_max_iter``
iterations (where the limits bind, the full steps can cycle between active sets) or a QP fails,
IPOPT takes the step (the resolve below). CasADi's HPIPM interface returns no multipliers of the
dynamics, so the SQP's convergence test is on the step, not on the KKT residual.

**Fatrop and IPOPT.** ``solver="fatrop"`` solves the same problem with Fatrop (a
structure-exploiting interior point method for optimal control); ``solver="ipopt"`` gives
IPOPT on it. The cost is a sum of weighted squares, so by default
(``hessian="gauss-newton"``) the solver is given the Gauss-Newton Hessian ``2 J^T W J`` of the
cost's residuals in place of the Hessian of the Lagrangian: it leaves out the second
derivatives of the EE residuals and of the RK4 dynamics, which made up more than half of
Fatrop's time, is positive semi-definite and keeps the stage blocks, so Fatrop's structure
detection is unchanged. It changes the steps, not the solution: the solver still stops at
``tol``. Over 10 s of the comparison conditions the median stays at 4 iterations (means
4.07-4.19 against 4.06-4.14, at most 6 against 5) and every condition's RMSE agrees with the
exact Hessian's to the 7 digits printed (to 1e-15 m in the benchmark); a test compares the
two solutions. ``hessian="exact"`` gives the exact Hessian back. Each
step warm-starts from the last solution shifted to the current knot; the shift, the
constraint bounds (x0), the solve and the plan's extraction are one CasADi function (one per
shift), so the arrays cross between Python and CasADi once per step (a crossing costs about
15 us plus 50 ns per number) and the solution stays a CasADi matrix between steps.

**Where the limits bind.** Fatrop (CasADi 3.8.2) fails on many steps where the limits bind
(the benchmark's swings: 23-28 of 60 steps, status unknown after ``max_iter`` or an early stop
in its restoration phase), where IPOPT on the same problem converges on every step; and from a
warm start that is far from feasible (the plan of a step that failed, shifted) it was seen not
to return at all. Neither its barrier start (``mu_init``), its bound push, scaling the cost,
the exact Hessian, nor a dynamically feasible warm start changed the count. The SQP does not
converge on some of those steps either (the heavy arm's swing: 3 of 56 within 30 iterations).
So with ``resolve`` (the default) a step where the first solver (the SQP, Fatrop) fails is
solved again by IPOPT with the exact Hessian, on the same problem and from the same warm start
(compiled and cached beside the first solver's library at the first failure;
``stats.resolved``), and its plan warm-starts the next step; the back-off below applies to
the SQP as to Fatrop. After a step that found no solution at all, the
next step is IPOPT's alone. With the resolve Fatrop stops after ``resolve_after`` (40)
iterations: on those swings its solves that converged took at most 31, its failures at
least 36. Its failures come in runs (while the limits bind), so after a failure Fatrop backs
off: the next 1, 2, 4, ... steps, up to ``resolve_backoff`` (8), go to IPOPT alone, the
back-off doubling at each further failure and ending at a success. The converged solves
are local: from the shifted plan they can stay in a local minimum that a cold start leaves
(on the heavy arm's swing the solve from every variable 0 found a lower cost in 10 of 60
steps). ``cold_start="binding"`` solves a
step whose plan holds a bound active from that cold guess too and keeps the plan of lower
cost; it is off by default: on the swing to the shoulder limit it led the arm into states
whose problem has no feasible point (53 of 60 steps fell back).

**Real-time iteration.** With ``mode="rti"`` a step does not iterate: it linearises the
problem once at the last plan shifted to the current knot (the constraints and the cost's
residuals, so the QP's Hessian is the Gauss-Newton one) and applies the solution of that one
QP (``qp_solver``: ``hpipm``, the default, the fastest measured and stable on every case of
the benchmark; CasADi's active-set ``qrqp``; ``osqp``, slower but stable on the swing to the
shoulder limit, where qrqp was not; or ``auto``: qrqp while the last plan holds no bound
active, OSQP once it does). The
next step starts from this plan, so over the steps the iterations of a converged solve are
spread over the control periods. Where the joint limits bind, the linearised QP can have no
feasible point though the problem has one, and qrqp can hit its iteration limit or return
NaN on it: the step then solves the same QP with OSQP (``stats.qp_retries``), and if that
fails too, without the plan's joint limits (the torque limits stay; ``stats.relaxed``; with
``hpipm`` that QP goes to qrqp: HPIPM bounds the rows left free by 1e8, and on the benchmark's
infeasible start both it and OSQP failed on that QP where qrqp solved it). With
``rescue`` the same QP step rescues a converged step whose solvers fail (Fatrop, and IPOPT in
the resolve below): it is applied before the fallback and counted in ``stats.rescued``. It
is off by default: on the swing to the shoulder limit Fatrop once did not return from the
warm start a rescued step had left.

**One compiled solver per arm size.** By default (``library="per-arm-size"``) the robot's
numbers (each body's offset, angle, axis sign, mass, centre of mass and inertia, the EE
offset and gravity: :meth:`PlanarArmModel.parameters`) are a parameter of the NLP, so one
problem, and one compiled library, serves every robot with that many arm joints (the heavy
arm and the long arm load the default's); the numbers that are exactly zero are held at zero,
and their pattern is part of the library's key. ``library="per-variant"`` makes them
constants again (one library per robot, a slightly faster step; docs/concepts/mpc.md).
When a C compiler is found (``codegen="auto"``, unless the environment variable
``UAVARM_MPC_CODEGEN`` is ``off``; the test suite sets it), the NLP's functions (objective,
constraints, their derivatives and the Hessian; each stage function generated once), or in
``rti`` mode the QP's data, are generated as C, compiled once with ``-O2`` and cached on
disk under the hash of the source and of the robot's part of the key, in the ``mpc`` folder
of ``settings.cache`` (else ``$UAVARM_CACHE`` or ``~/.cache/uavarm``, read when the MPC is
built), so a second process loads the shared library at once. After each compile the
folder keeps the ``cache_keep`` most recently used libraries (a load counts as a use) and
deletes the others. Without a compiler, or if compiling fails, the same problem is solved on
CasADi's expanded SX virtual machine (slower per step).

**Active bounds.** Each step counts the bounds its plan holds active (a torque within
``ACTIVE_TORQUE`` of its limit at knots 0 to N - 1, a joint within ``ACTIVE_JOINT`` of its
limit at knots 1 to N) in ``stats.active_torque`` and ``stats.active_joint``.
:func:`reference_opti_ipopt` is the straightforward formulation (Opti + IPOPT, MX, no
expansion, cold start) that ``benchmarks/mpc.py`` measures against; the measured step times
are in docs/concepts/mpc.md.

**Failures.** A solver failure (infeasible, iteration limit, an exception inside the solver)
never raises: when the resolve (and the rescue, if on) find no solution either, the step
applies the torque of the last feasible plan at the current knot (the
gravity torque when there is none), and logs one line with the time and the solver's status in
``stats.events`` and on the ``uavarm.mpc`` logger. Bad settings or inputs (wrong shape, not
finite) raise :class:`MpcError` with a one-line message.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import re
import shutil
import stat
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from planners.trajectory import BaseTrajectory
from uavarm import portable
from uavarm._io import cache_root, codegen_turned_off
from uavarm.control.symbolic import PlanarArmModel, SymbolicDynamics
from uavarm.control.thrust import BaseGains
from uavarm.errors import UavarmError
from uavarm.model import N_BASE, AerialManipulator
from uavarm.scenario import SCHEMA
from uavarm.targets import Target

log = logging.getLogger("uavarm.mpc")
_D = SCHEMA["mpc"]  # the [mpc] keys' defaults, stated once
log.addHandler(logging.NullHandler())  # an application that configures logging sees the lines

SOLVERS = ("sqp", "fatrop", "ipopt")
FORMULATIONS = ("forward", "inverse")
INTEGRATORS = ("rk4", "midpoint")
BASE_PREDICTIONS = ("deviation", "plan")
CODEGEN = ("auto", "on", "off")
HESSIANS = ("gauss-newton", "exact")
MODES = ("converged", "rti")
# the QP of the RTI and of the SQP (CasADi conic plugins; HPIPM detects the stage structure of
# our stage-wise declaration by itself, Fatrop's conic refused it, CasADi 3.8.2)
QP_SOLVERS = ("hpipm", "auto", "qrqp", "osqp")
LIBRARIES = ("per-arm-size", "per-variant")
COLD_STARTS = ("binding", "never")
ACTIVE_TORQUE = 1e-3  # [N m] a torque this close to its limit counts as an active bound
ACTIVE_JOINT = 1e-3  # [rad] a joint angle this close to its limit counts as an active bound
_CFLAGS = ("-O2", "-fPIC", "-shared")


class MpcError(UavarmError):
    """Bad MPC settings or inputs (horizon < 1, non-positive period, a state of the wrong
    size or not finite)."""


@dataclass(frozen=True)
class MpcSettings:
    """Settings of :class:`ArmMpc` (module docstring).

    Raises
    ------
    MpcError
        For a horizon < 1, a period <= 0, a negative weight or frequency, or an unknown
        solver, formulation, integrator, base prediction, codegen mode or Hessian.
    """

    horizon: int = _D["horizon"].default  # knots ([mpc] horizon)
    dt: float = 0.05  # [s] control period
    w_ee: float = 1.0e4  # [1/m^2] EE-target distance squared, every knot
    w_terminal: float = 1.0e4  # [1/m^2] at the last knot
    w_tau: float = 1.0e-2  # [1/(N m)^2] torque effort
    # [1/(N m)^2] torque change between knots (knot 0 against the torque being applied);
    # 0 drops it and the tau_prev state
    w_dtau: float = 1.0
    w_v: float = 1.0e-3  # [s^2/rad^2] joint velocities
    # [s^2/rad^2] joint velocities of an arm of three or more joints, in place of w_v: such an
    # arm is redundant for the planar EE target, and this weight damps the self-motion the EE
    # cost leaves free (module docstring)
    w_v_redundant: float = 0.1
    # sqp: Gauss-Newton SQP, full steps, each step's QP solved by qp_solver, to tol on the
    # step | fatrop | ipopt (module docstring)
    solver: str = _D["solver"].default  # ([mpc] solver)
    formulation: str = "forward"  # forward: torques in | inverse: accelerations in (RNEA)
    integrator: str = "rk4"  # rk4 | midpoint (forward formulation)
    max_iter: int = 100
    # SQP iterations of a converged step before the resolve takes it over (on the heavy arm's
    # swing, 3 of 56 SQP steps did not converge in 30, 6 of 36 in 20 or in 10)
    sqp_max_iter: int = 30
    tol: float = 1e-8
    base_prediction: str = "deviation"  # deviation: plan + told deviation, decaying | plan
    # [Hz] the base controller's position and attitude loops (x, z and pitch deviation decay)
    base_position_hz: float = BaseGains.position_hz
    base_pitch_hz: float = BaseGains.attitude_hz
    # auto: C, compiled and cached, when a compiler exists and $UAVARM_MPC_CODEGEN is not
    # "off" | on: the same, whatever the environment says | off: CasADi's SX virtual machine
    codegen: str = "auto"
    # gauss-newton: the cost's residual Jacobians only (no second derivatives of the residuals
    # or the dynamics) | exact: the Hessian of the Lagrangian
    hessian: str = "gauss-newton"
    # converged: each step iterates to tol | rti: the real-time iteration, one Gauss-Newton
    # SQP step per control step (a QP of the problem linearised at the shifted last plan,
    # solved by qp_solver), from the plan the last step left
    mode: str = _D["mode"].default  # ([mpc] mode)
    # the QP solver of the RTI and of the SQP: hpipm (interior point on the stage structure,
    # the Riccati recursion) | auto (qrqp while the last plan holds no bound active, else
    # osqp) | qrqp (CasADi's active-set QP on sparse QR) | osqp (ADMM)
    qp_solver: str = "hpipm"
    # per-arm-size: the arm's numbers (masses, inertias, offsets, gravity) are parameters of
    # the NLP, so one compiled library serves every robot with that many joints |
    # per-variant: they are constants of the NLP, one library per robot
    library: str = _D["library"].default  # ([mpc] library)
    # directory of the compiled libraries; None: $UAVARM_CACHE or ~/.cache/uavarm, read when
    # the MPC is built (a study passes its own)
    cache: str | None = None
    cache_keep: int = 8  # libraries kept in the cache, the most recently used
    # a converged step whose solver fails (Fatrop, where the limits bind) takes the RTI's QP
    # step from the shifted plan before it falls back to the last plan. Off by default: on the
    # benchmark's swing to the shoulder limit, Fatrop (CasADi 3.8.2) did not return from a
    # warm start such a step had left
    rescue: bool = False
    # a converged step where the first solver (the SQP, Fatrop) fails is solved again by IPOPT
    # (exact Hessian) on the same problem from the same warm start before the rescue and the
    # fallback (module docstring)
    resolve: bool = True
    # with the resolve, Fatrop stops after this many iterations and IPOPT takes the step over
    # (on the benchmark's binding swings Fatrop's solves that converged took at most 31, its
    # failures at least 36)
    resolve_after: int = 40
    # with the resolve, after a step where the first solver failed the next 1, 2, 4, ... (up
    # to this many) steps go to IPOPT alone, doubling while it keeps failing (its failures
    # come in runs where the limits bind); 0: the first solver tries every step
    resolve_backoff: int = 8
    # binding: a converged step whose plan holds a bound active is solved again from the cold
    # guess (every variable 0 but the initial state) and the plan of lower cost applied
    # (module docstring) | never
    cold_start: str = "never"

    def __post_init__(self) -> None:
        if not (isinstance(self.horizon, int) and self.horizon >= 1):
            raise MpcError(f"mpc: horizon must be an integer >= 1, got {self.horizon!r}")
        if not (isinstance(self.dt, int | float) and math.isfinite(self.dt) and self.dt > 0.0):
            raise MpcError(f"mpc: dt must be > 0 s, got {self.dt!r}")
        for name in ("w_ee", "w_terminal", "w_tau", "w_dtau", "w_v", "w_v_redundant",
                     "base_position_hz", "base_pitch_hz"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0.0):
                raise MpcError(f"mpc: {name} must be >= 0, got {v!r}")
        for name in ("max_iter", "resolve_after", "sqp_max_iter"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise MpcError(f"mpc: {name} must be an integer >= 1, got {v!r}")
        if not (isinstance(self.resolve_backoff, int) and self.resolve_backoff >= 0):
            raise MpcError(f"mpc: resolve_backoff must be an integer >= 0, got "
                           f"{self.resolve_backoff!r}")
        if not (isinstance(self.tol, int | float) and math.isfinite(self.tol) and self.tol > 0):
            raise MpcError(f"mpc: tol must be > 0, got {self.tol!r}")
        if not (isinstance(self.cache_keep, int) and self.cache_keep >= 1):
            raise MpcError(f"mpc: cache_keep must be an integer >= 1, got {self.cache_keep!r}")
        if self.cache is not None and not (isinstance(self.cache, str) and self.cache):
            raise MpcError(f"mpc: cache must be a directory name, got {self.cache!r}")
        for name, choices in (("solver", SOLVERS), ("formulation", FORMULATIONS),
                              ("integrator", INTEGRATORS),
                              ("base_prediction", BASE_PREDICTIONS), ("codegen", CODEGEN),
                              ("hessian", HESSIANS), ("mode", MODES), ("qp_solver", QP_SOLVERS),
                              ("library", LIBRARIES), ("cold_start", COLD_STARTS)):
            if getattr(self, name) not in choices:
                raise MpcError(f"mpc: {name} must be one of {', '.join(choices)}, "
                               f"got {getattr(self, name)!r}")
        if self.solver == "sqp" and self.mode == "converged":
            # the SQP's QP is the Gauss-Newton one, and it knows no cost of its own plan
            if self.hessian != "gauss-newton":
                raise MpcError(f"mpc: solver sqp takes the Gauss-Newton Hessian only, got "
                               f"hessian {self.hessian!r} (use solver fatrop or ipopt)")
            if self.cold_start != "never":
                raise MpcError(f"mpc: cold_start {self.cold_start!r} needs solver fatrop or "
                               f"ipopt, got solver sqp")


@dataclass
class MpcStats:
    """Per-step figures, appended by :meth:`ArmMpc.step`."""

    wall_s: list[float] = field(default_factory=list)  # [s] whole step (Python included)
    # [s] this process's CPU time over the whole step: on a shared machine, where wall_s also
    # counts the time other processes held the CPU, the steadier figure
    cpu_s: list[float] = field(default_factory=list)
    # [s] inside the NLP solver (Fatrop's own total; IPOPT: the time in the NLP's functions)
    solver_s: list[float] = field(default_factory=list)
    # the iterations of the solve whose plan is applied (a resolved step: IPOPT's), or of the
    # first solver when none succeeded
    iterations: list[int] = field(default_factory=list)
    # bounds the step's plan holds active: torques within ACTIVE_TORQUE of their limit (knots
    # 0 to N - 1), joint angles within ACTIVE_JOINT of theirs (knots 1 to N)
    active_torque: list[int] = field(default_factory=list)
    active_joint: list[int] = field(default_factory=list)
    # [s] times an RTI step solved its QP without the plan's joint limits (the QP with them
    # had no feasible point)
    relaxed: list[float] = field(default_factory=list)
    # [s] times the RTI's QP failed with qrqp and OSQP solved it
    qp_retries: list[float] = field(default_factory=list)
    # [s] times IPOPT solved a converged step (resolve): after the first solver (the SQP,
    # Fatrop) failed on it, or alone while that one backs off (resolve_backoff)
    resolved: list[float] = field(default_factory=list)
    # [s] times the solve from the cold guess found the plan of lower cost (cold_start)
    cold: list[float] = field(default_factory=list)
    # [s] times a converged step's solver failed and the RTI's QP step was applied (rescue)
    rescued: list[float] = field(default_factory=list)
    status: list[str] = field(default_factory=list)
    fallbacks: list[float] = field(default_factory=list)  # [s] times a fallback was used
    events: list[str] = field(default_factory=list)  # one line per fallback


def _integrator(sym: SymbolicDynamics, n: int, dt: float, method: str) -> ca.Function:
    """One step of the arm with the torque held and the base prescribed at the start, middle
    and end: ``F(x (2n), tau (n), b (27)) -> x_next``; of a parametric twin,
    ``F(x, tau, b, theta)``."""
    x = ca.SX.sym("x", 2 * n)
    u = ca.SX.sym("u", n)
    b = ca.SX.sym("b", 3 * 3 * N_BASE)  # base (q, v, a) at start, mid, end
    th = [ca.SX.sym("theta", sym.arm_forward.size1_in(4))] if sym.parametric else []

    def f(xx, bb):
        q = ca.vertcat(bb[0:3], xx[:n])
        v = ca.vertcat(bb[3:6], xx[n:])
        return ca.vertcat(xx[n:], sym.arm_forward(q, v, bb[6:9], u, *th))

    b0, b1, b2 = b[0:9], b[9:18], b[18:27]
    k1 = f(x, b0)
    k2 = f(x + dt / 2 * k1, b1)
    if method == "midpoint":
        x_next = x + dt * k2
    else:
        k3 = f(x + dt / 2 * k2, b1)
        k4 = f(x + dt * k3, b2)
        x_next = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("arm_step", [x, u, b, *th], [x_next])


def _transcribe(opti: ca.Opti, X: list, U: list, robot: AerialManipulator,
                sym: SymbolicDynamics, s: MpcSettings):
    """Parameters, dynamics, limits and cost of the MPC problem on the given stage variables.

    Returns the parameters (x0, base samples, targets), the torque expression per stage and
    the cost's terms as (weight, residual) pairs: the cost is the sum of weight * |residual|^2.
    With a parametric twin (``sym.parametric``) the model's numbers are a fourth parameter,
    declared after the targets.
    """
    n, N = robot.n_arm, s.horizon
    rate = s.w_dtau > 0
    x0 = opti.parameter(3 * n if rate else 2 * n)
    B = opti.parameter(9, 2 * N + 1)  # base (q, v, a) at the knots and half steps
    P = opti.parameter(2, N + 1)  # EE targets at the knots
    th = [opti.parameter(sym.ee.size1_in(1))] if sym.parametric else []
    lo, hi = robot.arm_lower, robot.arm_upper
    eff = robot.arm_effort_limit
    F = _integrator(sym, n, s.dt, s.integrator) if s.formulation == "forward" else None
    w_v = s.w_v if n <= 2 else s.w_v_redundant
    terms = []  # (weight, residual)
    torques = []
    for k in range(N):
        q, v = X[k][:n], X[k][n:2 * n]
        if F is None:  # U[k]: arm accelerations, held over the period; torque by RNEA
            tau = sym.inverse(ca.vertcat(B[0:3, 2 * k], q), ca.vertcat(B[3:6, 2 * k], v),
                              ca.vertcat(B[6:9, 2 * k], U[k]), *th)[N_BASE:]
            x_next = ca.vertcat(q + s.dt * v + 0.5 * s.dt**2 * U[k], v + s.dt * U[k])
        else:  # U[k]: torques, held over the period
            b = ca.vertcat(B[:, 2 * k], B[:, 2 * k + 1], B[:, 2 * k + 2])
            x_next = F(X[k][:2 * n], U[k], b, *th)
            tau = U[k]
        if rate:
            x_next = ca.vertcat(x_next, tau)
            terms.append((s.w_dtau, tau - X[k][2 * n:]))
        opti.subject_to(X[k + 1] == x_next)  # the gap constraint first (Fatrop)
        torques.append(tau)
        if k == 0:
            opti.subject_to(X[0] == x0)
        opti.subject_to(opti.bounded(-eff, tau, eff))
        if k > 0:
            opti.subject_to(opti.bounded(lo, q, hi))
        ee = sym.ee(ca.vertcat(B[0:3, 2 * k], q), *th)
        terms += [(s.w_ee, ee - P[:, k]), (s.w_tau, tau), (w_v, v)]
    opti.subject_to(opti.bounded(lo, X[N][:n], hi))
    ee_N = sym.ee(ca.vertcat(B[0:3, 2 * N], X[N][:n]), *th)
    terms.append((s.w_terminal, ee_N - P[:, N]))
    opti.minimize(sum(w * ca.sumsqr(r) for w, r in terms))
    return x0, B, P, torques, terms


def _gauss_newton_hessian(x: ca.MX, p: ca.MX, f: ca.MX, g: ca.MX, terms: list,
                          solver: str) -> ca.Function:
    """``nlp_hess_l`` of the NLP with the Gauss-Newton Hessian ``2 lam_f J^T W J``: J the
    Jacobian of the cost's residuals (``terms``: (weight, residual) pairs), W their weights; the
    second derivatives of the residuals and of the constraints are left out. Named and shaped
    as the one nlpsol makes for ``solver`` (Fatrop: the Lagrangian's gradient too, and the full
    symmetric Hessian; IPOPT: the upper triangle), so an oracle or a library that offers it is
    used in its place."""
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", g.shape[0])
    r = ca.vertcat(*[math.sqrt(w) * e for w, e in terms if w > 0])
    J = ca.jacobian(r, x)
    H = 2 * lam_f * ca.mtimes(J.T, J)
    names = ["x", "p", "lam_f", "lam_g"]
    if solver == "ipopt":
        return ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [ca.triu(H)], names,
                           ["triu_hess_gamma_x_x"])
    return ca.Function("nlp_hess_l", [x, p, lam_f, lam_g],
                       [ca.gradient(lam_f * f + ca.dot(lam_g, g), x), H], names,
                       ["grad_gamma_x", "hess_gamma_x_x"])


def _rti_qp_data(x: ca.MX, p: ca.MX, g: ca.MX, terms: list) -> ca.Function:
    """The Gauss-Newton QP of the NLP at ``x``: ``rti_qp(x, p) -> (H, grad, g, A)`` with
    ``H = 2 J^T W J`` and ``grad = 2 J^T W r`` (the cost's gradient) from the residuals ``r``
    of ``terms`` and their Jacobian ``J``, and the constraints ``g`` with their Jacobian
    ``A``. The step ``dx`` then solves ``min 1/2 dx^T H dx + grad^T dx`` subject to
    ``lbg - g <= A dx <= ubg - g``."""
    r = ca.vertcat(*[math.sqrt(w) * e for w, e in terms if w > 0])
    J = ca.jacobian(r, x)
    return ca.Function("rti_qp", [x, p], [2 * ca.mtimes(J.T, J), 2 * ca.mtimes(J.T, r), g,
                                           ca.jacobian(g, x)],
                       ["x", "p"], ["H", "grad", "g", "A"])


def _rti_qp_solver(plugin: str, rti: ca.Function) -> ca.Function:
    """The conic (QP) solver of the RTI step and of the SQP's iterations, on the sparsity of
    ``rti``'s H and A."""
    structure = {"h": rti.sparsity_out(0), "a": rti.sparsity_out(3)}
    if plugin == "hpipm":
        opts = {"print_time": False, "error_on_fail": False,
                "hpipm": {"mode": "speed_abs"}}
    elif plugin == "osqp":
        opts = {"print_time": False, "error_on_fail": False,
                "osqp": {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9,
                         "max_iter": 20000, "polish": True}}
    else:
        opts = {"print_time": False, "print_iter": False, "print_header": False,
                "print_info": False, "error_on_fail": False}
    return ca.conic("arm_rti_qp", plugin, structure, opts)


class _Oracle(ca.Callback):
    """The NLP ``nlp(x, p) -> (f, g)`` handed to nlpsol: the functions nlpsol asks it for (its
    derivatives) come from ``nlp`` (an SX function), except those in ``own``, by name."""

    def __init__(self, nlp: ca.Function, own: tuple[ca.Function, ...]) -> None:
        ca.Callback.__init__(self)
        self._nlp, self._own = nlp, {f.name(): f for f in own}
        self.construct("nlp", {})

    def get_n_in(self) -> int:
        return self._nlp.n_in()

    def get_n_out(self) -> int:
        return self._nlp.n_out()

    def get_name_in(self, i):
        return self._nlp.name_in(i)

    def get_name_out(self, i):
        return self._nlp.name_out(i)

    def get_sparsity_in(self, i):
        return self._nlp.sparsity_in(i)

    def get_sparsity_out(self, i):
        return self._nlp.sparsity_out(i)

    def eval(self, arg):
        return self._nlp.call(arg)

    def get_factory(self, name, s_in, s_out, aux, opts):
        if name in self._own:
            return self._own[name]
        return self._nlp.factory(name, s_in, s_out, aux, opts)


def cache_dir(settings: MpcSettings | None = None) -> Path:
    """Where compiled MPC solvers are kept: ``settings.cache``, else ``$UAVARM_CACHE`` or
    ``~/.cache/uavarm`` (libraries in its ``mpc`` folder)."""
    if settings is not None and settings.cache is not None:
        return Path(settings.cache)
    return cache_root()


def c_compiler() -> str | None:
    """The C compiler codegen uses (``$CC``, else ``gcc`` or ``cc`` on the PATH), or None."""
    for name in (os.environ.get("CC"), "gcc", "cc"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _robot_tag(robot: AerialManipulator, library: str = "per-variant") -> tuple[str, bytes]:
    """What the compiled solver's cache key says of the robot: a readable part for the file
    name and the bytes that enter the hash. Per variant: the robot's name, made file-safe,
    and its number of arm joints; the name and the planar parameters the twin is built from
    enter the hash, so that two variants never share a library. Per arm size: the number of
    joints only (the robot's numbers are parameters of the NLP)."""
    if library == "per-arm-size":
        return f"{robot.n_arm}j", f"per-arm-size {robot.n_arm}".encode()
    name = re.sub(r"[^A-Za-z0-9_-]+", "_", robot.name)[:40] or "robot"
    planar = PlanarArmModel.from_robot(robot)
    return f"{name}_{robot.n_arm}j", f"{robot.name}\n{planar!r}".encode()


def prune_cache(folder: Path, keep: int) -> list[Path]:
    """Delete all but the ``keep`` most recently used libraries (``*.so``, by modification
    time: a load touches its library) in ``folder``; returns the deleted paths. A library
    another process has loaded stays usable by it (the file is unlinked, not overwritten)."""
    libs = sorted(folder.glob("arm_mpc_*.so"), key=lambda p: (p.stat().st_mtime_ns, p.name),
                  reverse=True)
    gone = []
    for lib in libs[keep:]:
        try:
            lib.unlink()
            gone.append(lib)
        except OSError:  # removed meanwhile by another process
            pass
        _digest_file(lib).unlink(missing_ok=True)
    return gone


def _zero_pattern(theta: NDArray[np.float64]) -> tuple[bool, ...]:
    """Which of the robot's numbers (:meth:`PlanarArmModel.parameters`) the NLP holds at 0:
    those exactly 0 (offsets along x of an arm that points up, the body's own offset), so
    that the expressions leave out the terms they cancel; the pattern enters the library's
    cache key."""
    return tuple(bool(v == 0.0) for v in theta)


def _nlp_functions(solver: ca.Function, own: tuple[ca.Function, ...] = ()
                   ) -> list[ca.Function]:
    """The functions an nlpsol loads from a library: its oracle ("nlp") and each of its
    functions, ours (``own``, by name) in place of the solver's."""
    out = [solver.oracle()]
    mine = {f.name(): f for f in own}
    for name in solver.get_function():
        out.append(mine.pop(name, None) or solver.get_function(name))
    return out + list(mine.values())


def _compile(functions: list[ca.Function], robot: tuple[str, bytes], folder: Path,
             keep: int) -> tuple[Path | None, str]:
    """C of ``functions``, compiled to a shared library cached in ``folder`` under the hash of
    the source, the compiler flags, CasADi's version and the robot (``robot``:
    :func:`_robot_tag`); after a compile the folder keeps the ``keep`` most recently used
    libraries (:func:`prune_cache`).

    A library is loaded from the cache only when the folder is this user's alone (no other
    user can write it) and the library's bytes match the SHA-256 recorded beside it when it
    was built (``NAME.so.sha256``); otherwise it is built again. In a folder that others can
    write, the library is built in a private temporary folder and not cached.

    Returns (path of the library or None, a one-line note of what happened).
    """
    cc = c_compiler()
    if cc is None:
        return None, "no C compiler found: the SX virtual machine solves the MPC"
    unsafe = _not_private(folder)
    if unsafe:  # whoever can write the folder would choose the code this process runs
        folder = Path(tempfile.mkdtemp(prefix="uavarm-mpc-"))
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("arm_mpc_nlp.c", {})
        for f in functions:
            cg.add(f)
        src = Path(cg.generate(tmp + os.sep))
        text = src.read_bytes()
        tag, identity = robot
        key = hashlib.sha256(text + " ".join(_CFLAGS).encode() + ca.__version__.encode()
                             + identity)
        lib = folder / f"arm_mpc_{tag}_{key.hexdigest()[:24]}.so"
        if lib.exists() and _digest_matches(lib):
            try:
                os.utime(lib)  # recently used: the pruning keeps it
            except OSError:
                pass
            return lib, f"loaded {lib}"
        out = Path(tmp) / "arm_mpc_nlp.so"
        began = time.perf_counter()
        try:
            subprocess.run([cc, *_CFLAGS, str(src), "-o", str(out), "-lm"], check=True,
                           capture_output=True, timeout=600)
        except (OSError, subprocess.SubprocessError) as exc:
            return None, f"compiling the MPC failed ({type(exc).__name__}): the SX virtual " \
                         f"machine solves it"
        try:
            lib.parent.mkdir(parents=True, exist_ok=True)
            part = lib.with_suffix(f".{os.getpid()}.part")
            shutil.copyfile(out, part)
            digest = hashlib.sha256(part.read_bytes()).hexdigest()
            sidecar = _digest_file(lib)
            sidecar_part = sidecar.with_name(sidecar.name + f".{os.getpid()}.part")
            sidecar_part.write_text(digest + "\n", encoding="ascii")
            os.replace(part, lib)  # atomic: a concurrent process sees all of it or nothing
            os.replace(sidecar_part, sidecar)
        except OSError as exc:
            return None, f"cannot write the MPC cache {lib.parent} ({exc}): the SX virtual " \
                         f"machine solves it"
        if unsafe:
            return lib, (f"compiled {lib} in {time.perf_counter() - began:.1f} s, not cached: "
                         f"the cache folder {unsafe}")
        prune_cache(folder, keep)
        return lib, f"compiled {lib} in {time.perf_counter() - began:.1f} s"


def _digest_file(lib: Path) -> Path:
    return lib.with_name(lib.name + ".sha256")


def _digest_matches(lib: Path) -> bool:
    """Whether ``lib``'s bytes are those whose SHA-256 was recorded when it was built."""
    try:
        want = _digest_file(lib).read_text(encoding="ascii").strip()
        return hashlib.sha256(lib.read_bytes()).hexdigest() == want
    except (OSError, UnicodeDecodeError):
        return False


def _not_private(folder: Path) -> str:
    """Why ``folder`` (created for this user alone if missing) is not this user's alone, or
    "" when it is: it exists, belongs to this user, and neither its group nor others may
    write it."""
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = folder.stat()
    except OSError as exc:
        return f"{folder} cannot be made ({exc.strerror or exc})"
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return f"{folder} belongs to another user"
    if st.st_mode & 0o022:
        return f"{folder} can be written by others (mode {st.st_mode & 0o777:o})"
    for parent in folder.resolve().parents:  # one who may rename it could put another there
        try:
            mode = parent.stat().st_mode
        except OSError:
            continue
        if mode & 0o022 and not mode & stat.S_ISVTX:
            return f"{folder} lies in {parent}, which others can write (mode {mode & 0o777:o})"
    return ""


def _joint_rows(lbg: NDArray, ubg: NDArray, N: int, nx: int, n: int,
                robot: AerialManipulator) -> list[int]:
    """The rows of the constraints that hold the joint limits, in the order
    :func:`_transcribe` declares them: per knot k the gap (nx), at k = 0 the initial state
    (nx), the torque limits (n), at k > 0 the joint limits (n); then the last knot's joint
    limits. None are returned when the rows there are not the joint limits (then nothing is
    left out)."""
    rows, i = [], 0
    for k in range(N):
        i += 2 * nx if k == 0 else nx
        i += n
        if k > 0:
            rows += range(i, i + n)
            i += n
    rows += range(i, i + n)
    if i + n != lbg.size or not (np.array_equal(lbg[rows], np.tile(robot.arm_lower, N))
                                 and np.array_equal(ubg[rows], np.tile(robot.arm_upper, N))):
        return []
    return rows


def _check_vector(name: str, value, size: int) -> NDArray[np.float64]:
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (size,):
        if not np.isfinite(value).all():  # the common case, checked at less cost
            raise MpcError(f"mpc: {name} is not finite: {value.tolist()}")
        return value
    try:
        a = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise MpcError(f"mpc: {name} must be a vector of {size} numbers, got {value!r}") \
            from None
    if a.size != size:
        raise MpcError(f"mpc: {name} must have {size} entries, got {a.size}")
    if not np.isfinite(a).all():
        raise MpcError(f"mpc: {name} is not finite: {a.tolist()}")
    return a


class ArmMpc:
    """Nonlinear MPC of the arm on the base's planned (and told) motion (module docstring).

    Parameters
    ----------
    robot
        The aerial manipulator (its Pinocchio model gives the symbolic dynamics and the limits).
    target
        The EE target; it is interpolated at the knots (held after its end).
    base
        The base trajectory the arm rides on (planned, a CSV, a flight log or an estimate).
    settings
        :class:`MpcSettings`.

    Attributes
    ----------
    compiled : bool
        Whether the solver runs on compiled C (``codegen``).
    codegen_note : str
        One line on how the solver was built (compiled, loaded from the cache, or why not).
    setup_s : float
        [s] building the solver, compilation included.
    """

    def __init__(self, robot: AerialManipulator, target: Target, base: BaseTrajectory,
                 settings: MpcSettings | None = None) -> None:
        began = time.perf_counter()
        self.settings = s = settings or MpcSettings()
        self.robot, self.target, self.base = robot, target, base
        n = self.n = robot.n_arm
        param = s.library == "per-arm-size"
        planar = PlanarArmModel.from_robot(robot)
        # the robot's numbers, a parameter of the NLP per arm size (none per variant)
        self._theta = planar.parameters() if param else np.zeros(0)
        self._zeros = _zero_pattern(self._theta) if param else ()
        sym = SymbolicDynamics.from_model(n_arm=n, zeros=self._zeros or None) if param else \
            SymbolicDynamics.from_model(planar)
        N = s.horizon
        opti = ca.Opti()
        X, U = [], []
        nx = self._nx = 3 * n if s.w_dtau > 0 else 2 * n
        for k in range(N + 1):  # stage-wise declaration: x0, u0, x1, u1, ... (for Fatrop)
            X.append(opti.variable(nx))
            if k < N:
                U.append(opti.variable(n))
        x0, B, P, torques, terms = _transcribe(opti, X, U, robot, sym, s)
        self._N, self._nz = N, (N + 1) * nx + N * n
        # the NLP as Opti built it: variables in declaration order, parameters x0, B, P
        nlp = {"x": opti.x, "p": opti.p, "f": opti.f, "g": opti.g}
        # the constraint bounds are affine in the parameters (only x0 enters them)
        bounds = ca.Function("bounds", [opti.p], [opti.lbg, opti.ubg, ca.jacobian(opti.lbg, opti.p),
                                                  ca.jacobian(opti.ubg, opti.p)])
        lbg0, ubg0, jl, ju = (np.asarray(a) for a in bounds(np.zeros(opti.p.shape[0])))
        self._lbg0, self._ubg0 = lbg0.ravel(), ubg0.ravel()
        self._jl, self._ju = (np.nonzero(j) for j in (jl, ju))  # unit entries: g index, p index
        if not (np.all(jl[self._jl] == 1.0) and np.all(ju[self._ju] == 1.0)):
            raise AssertionError("mpc: the constraint bounds are not the parameters themselves")
        equality = [bool(e) for e in self._lbg0 == self._ubg0]
        self._plan = None if s.formulation == "forward" else \
            ca.Function("plan", [opti.x, opti.p], [ca.horzcat(*torques)]).expand()
        if s.solver == "fatrop":
            opts = {"structure_detection": "auto", "equality": equality, "print_time": False,
                    "fatrop.print_level": 0,
                    "fatrop.max_iter": min(s.max_iter, s.resolve_after) if s.resolve else
                    s.max_iter,
                    "fatrop.tol": s.tol,
                    # warm-started from the shifted plan, near the optimum: a small initial
                    # barrier parameter saves an iteration (5 -> 4 on the default scenario)
                    "fatrop.mu_init": 1e-4}
        else:
            opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                    "ipopt.max_iter": s.max_iter, "ipopt.tol": s.tol,
                    "ipopt.warm_start_init_point": "yes"}
        # the QP data, of the RTI and of the SQP (which needs no nlpsol of its own)
        qp_only = s.mode == "rti" or s.solver == "sqp"
        own: tuple[ca.Function, ...] = ()  # functions of ours in place of nlpsol's
        if s.hessian == "gauss-newton" and not qp_only:
            own = (_gauss_newton_hessian(opti.x, opti.p, opti.f, opti.g, terms, s.solver),)
        rti = _rti_qp_data(opti.x, opti.p, opti.g, terms) if qp_only else None
        # what the converged mode's rescue builds the QP from, when it is first needed
        self._qp_parts = (opti.x, opti.p, opti.g, terms)
        self._nlp = nlp  # what the resolve builds IPOPT on, at the first Fatrop failure
        self._resolver: ca.Function | None = None
        self._qps: dict[str, ca.Function] = {}  # the RTI's QP solvers, by plugin
        self.compiled, self.codegen_note = False, "codegen off"
        self._library_key: tuple[str, bytes] | None = None
        solver = self._rti = None
        if s.codegen == "auto" and codegen_turned_off():
            self.codegen_note = "codegen off ($UAVARM_MPC_CODEGEN)"
        elif s.codegen in ("auto", "on"):
            functions = [rti] if rti is not None else \
                _nlp_functions(ca.nlpsol("arm_mpc", s.solver, nlp, opts), own)
            tag, identity = _robot_tag(robot, s.library)
            if param:
                identity += bytes(self._zeros)
            self._library_key = (tag, identity)
            lib, self.codegen_note = _compile(functions, (tag, identity),
                                              cache_dir(s) / "mpc", s.cache_keep)
            if lib is not None:
                try:
                    if rti is not None:
                        self._rti = ca.external(rti.name(), str(lib))
                    else:
                        solver = ca.nlpsol("arm_mpc", s.solver, str(lib), opts)
                    self.compiled = True
                except RuntimeError as exc:
                    self.codegen_note = f"loading {lib} failed ({str(exc).splitlines()[-1]})"
        if rti is not None:
            if self._rti is None:
                self._rti = rti.expand()
        elif solver is None and own:  # SX, with our functions: an oracle that hands them out
            self._oracle = _Oracle(ca.Function("nlp", [opti.x, opti.p], [opti.f, opti.g],
                                               ["x", "p"], ["f", "g"]).expand(),
                                   tuple(f.expand() for f in own))
            solver = ca.nlpsol("arm_mpc", s.solver, self._oracle, opts)
        elif solver is None:
            solver = ca.nlpsol("arm_mpc", s.solver, nlp, dict(opts, expand=True))
        self._solver = solver
        self._ng = self._lbg0.size
        self._joint_rows = _joint_rows(self._lbg0, self._ubg0, N, nx, n, robot)
        self._no_lam = ca.DM.zeros(self._ng)
        self._cold = ca.DM.zeros(self._nz)  # the cold guess: every variable 0 (x0 set)
        # the last step found no solution: its warm start is stale, and Fatrop was seen not to
        # return from such a one (the resolve's IPOPT alone solves the next step)
        self._stale = self._binding = False
        self._skip = self._backoff = 0  # steps left for IPOPT alone; the current back-off
        self._solved_by: str | None = None  # the kind of solve whose plan was applied
        # the wrapped solve of each warm-start shift, kind of solve and input form (_solve)
        self._solves: dict[tuple[int, str, bool], ca.Function] = {}
        self._lam_g: ca.DM | None = None
        self._tau_last: NDArray | None = None
        # the last feasible solution (DM, in the solver's order), its torques (DM, n x N), time
        self._plan_z: ca.DM | None = None
        self._plan_tau: ca.DM | None = None
        self._plan_t0 = 0.0
        self.stats = MpcStats()
        for m in (0, 1):  # the shifts of a first and a regular step, built with the set-up
            self._solve(m, "qp" if qp_only else "nlp")
        self.setup_s = time.perf_counter() - began

    def reset(self) -> None:
        """Forget the last plan and the applied torque (a new run)."""
        self._plan_z = self._plan_tau = self._lam_g = self._tau_last = None
        self._stale = self._binding = False
        self._skip = self._backoff = 0  # steps left for IPOPT alone; the current back-off
        self._solved_by: str | None = None  # the kind of solve whose plan was applied
        self.stats = MpcStats()

    # ------------------------------------------------------------------ parameters
    def _tables(self) -> None:
        """Base and target sampled once on the half-step grid from the target's start."""
        s = self.settings
        t0 = float(self.target.t[0])
        n = int(math.ceil((self.target.t[-1] - t0) / s.dt)) + s.horizon + 1
        tt = t0 + 0.5 * s.dt * np.arange(2 * n + 1)
        b = self.base.at(tt)
        self._grid_t0 = t0
        self._base_table = np.vstack([b.x, b.z, b.pitch, b.xd, b.zd, b.pitchd, b.xdd, b.zdd,
                                      b.pitchdd])
        self._target_table = self.target.position_at(tt[::2]).T
        # the deviation of the base over the horizon is linear in the told one (e0, de0): its
        # response to each unit deviation, column by column (predicted_base)
        w = 2.0 * math.pi * np.array([s.base_position_hz, s.base_position_hz, s.base_pitch_hz])
        tt = 0.5 * s.dt * np.arange(2 * s.horizon + 1)
        ex = portable.exp(-np.outer(w, tt))  # the same bits on every CPU
        cols = []
        for e0, de0 in zip(np.vstack([np.eye(3), np.zeros((3, 3))]),
                           np.vstack([np.zeros((3, 3)), np.eye(3)]), strict=True):
            c = de0 + w * e0  # e(s) = exp(-w s) (e0 + c s)
            cols.append(np.vstack([ex * (e0[:, None] + c[:, None] * tt),
                                   ex * (de0[:, None] - (w * c)[:, None] * tt),
                                   ex * ((w * w * c)[:, None] * tt - (w * (c + de0))[:, None])]))
        self._deviation = np.stack(cols, axis=2)  # (9, 2N + 1, 6)
        # the same, as CasADi matrices, converted once: the wrapped solve holds them and reads a
        # step's samples by its knot (a conversion from numpy costs about 0.1 us per number,
        # 50 us for a step's base samples)
        self._base_dm = ca.DM(self._base_table.ravel(order="F"))
        self._target_dm = ca.DM(self._target_table.ravel(order="F"))

    def _grid_index(self, t: float) -> int | None:
        if not hasattr(self, "_base_table"):
            self._tables()
        k = (t - self._grid_t0) / self.settings.dt
        j = round(k)
        if abs(k - j) < 1e-9 and 0 <= j and 2 * (j + self.settings.horizon) < \
                self._base_table.shape[1]:
            return j
        return None

    def _base_samples(self, t: float) -> NDArray[np.float64]:
        """The planned base (9, 2N + 1): pose, rates, accelerations at t + k dt / 2."""
        s = self.settings
        j = self._grid_index(t)
        if j is not None:
            return self._base_table[:, 2 * j:2 * (j + s.horizon) + 1]
        tt = t + 0.5 * s.dt * np.arange(2 * s.horizon + 1)
        b = self.base.at(tt)
        return np.vstack([b.x, b.z, b.pitch, b.xd, b.zd, b.pitchd, b.xdd, b.zdd, b.pitchdd])

    def predicted_base(self, t: float, base_now: NDArray[np.float64] | None = None
                       ) -> NDArray[np.float64]:
        """The base motion over the horizon from t [s] (9, 2N + 1): x, z, pitch, their rates
        and accelerations at the knots and half steps; the plan plus the deviation of
        ``base_now`` (x, z, pitch, xd, zd, pitchd) from it, decaying as the base's PD loops
        steer it (module docstring)."""
        s = self.settings
        B = self._base_samples(t)
        if base_now is None or s.base_prediction == "plan":
            return B
        return B + self._deviation @ (base_now[:6] - B[0:6, 0])

    def _step_inputs(self, t: float, base_now: NDArray[np.float64] | None
                     ) -> tuple[tuple, tuple, NDArray[np.float64], NDArray[np.float64]]:
        """What a step at t hands the wrapped solve besides the state: ``(knot, given, e,
        pose)``. When t is on the tables' grid, ``knot = (j,)`` (the solve reads the planned
        base samples and the targets from the tables it holds) and ``given = ()``; else
        ``knot = ()`` and ``given`` = (the base samples (9 (2N + 1), column by column), the
        targets (2 (N + 1))). ``e`` is the told deviation (6; zeros without ``base_now`` or
        with ``base_prediction="plan"``), whose response the solve adds
        (:meth:`predicted_base`); ``pose`` the predicted pose at t (x, z, pitch)."""
        s = self.settings
        j = self._grid_index(t)
        if j is not None:
            knot, given = (float(j),), ()
            b0 = self._base_table[:6, 2 * j]
        else:
            B = self._base_samples(t)
            knot = ()
            given = (ca.DM(B.ravel(order="F")), ca.DM(self._targets(t).ravel(order="F")))
            b0 = B[:6, 0]
        if base_now is None or s.base_prediction == "plan":
            e = np.zeros(2 * N_BASE)
        else:
            e = base_now[:6] - b0
        return knot, given, e, b0[:3] + self._deviation[:3, 0, :] @ e

    def _targets(self, t: float) -> NDArray[np.float64]:
        j = self._grid_index(t)
        if j is not None:
            return self._target_table[:, j:j + self.settings.horizon + 1]
        tt = t + self.settings.dt * np.arange(self.settings.horizon + 1)
        return self.target.position_at(tt).T

    def _hold(self, q_arm: NDArray, pose: NDArray) -> NDArray[np.float64]:
        """Gravity torque (n,) [N m] of the arm at ``q_arm`` on the base ``pose``."""
        q = self.robot.configuration(tuple(pose), q_arm)
        return self.robot.gravity_forces(q)[N_BASE:]

    def _warm_start(self, t: float, x0: NDArray) -> tuple[int, ca.DM]:
        """The warm start of the step at t: (m, z) with z the last feasible solution, to be
        shifted by m knots (the last knot repeated, see :meth:`_solve`); without one (or past
        it), m = 0 and z the state held and the applied torque (forward) or zero acceleration.
        """
        if self._plan_z is not None:
            m = int(round((t - self._plan_t0) / self.settings.dt))
            if 0 <= m <= self._N:
                return m, self._plan_z
        u0 = self._tau_last if self.settings.formulation == "forward" else np.zeros(self.n)
        return 0, ca.DM(np.tile(np.concatenate([x0, u0]), self._N + 1)[:self._nz])

    def _ensure_qp(self) -> None:
        """The RTI's QP data (SX virtual machine) and QP solver, for the converged mode's
        rescue (built at the first solver failure)."""
        if self._rti is None:
            self._rti = _rti_qp_data(*self._qp_parts).expand()

    def _ipopt(self) -> ca.Function:
        """IPOPT on the same NLP with its exact Hessian, the resolve of a step where the first
        solver (the SQP, Fatrop) failed (built at the first failure; compiled and cached
        beside the first solver's library, when that is compiled)."""
        if self._resolver is not None:
            return self._resolver
        s = self.settings
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                "ipopt.max_iter": s.max_iter, "ipopt.tol": s.tol,
                "ipopt.warm_start_init_point": "yes"}
        solver = None
        if self.compiled and self._library_key is not None:
            tag, identity = self._library_key
            lib, note = _compile(_nlp_functions(ca.nlpsol("arm_mpc_ipopt", "ipopt", self._nlp,
                                                          opts)),
                                 (tag, identity + b"\nresolve: ipopt, exact Hessian"),
                                 cache_dir(s) / "mpc", s.cache_keep)
            log.info("mpc: the resolve's IPOPT: %s", note)
            if lib is not None:
                try:
                    solver = ca.nlpsol("arm_mpc_ipopt", "ipopt", str(lib), opts)
                except RuntimeError:
                    solver = None
        if solver is None:
            solver = ca.nlpsol("arm_mpc_ipopt", "ipopt", self._nlp, dict(opts, expand=True))
        self._resolver = solver
        return solver

    def _qp(self, plugin: str) -> ca.Function:
        """The QP solver ``plugin`` on the sparsity of the RTI's QP (built once)."""
        if plugin not in self._qps:
            self._qps[plugin] = _rti_qp_solver(plugin, self._rti)
        return self._qps[plugin]

    def _solve(self, m: int, kind: str = "nlp", tabled: bool = True) -> ca.Function:
        """The solve of one step as one CasADi function (built once per shift m, kind and
        input form), so that the arrays cross between Python and CasADi once: tabled, ``(a,
        z, lam_g) -> (z*, lam_g*, plan, head)``, else ``(a, B, P, z, lam_g) -> ...``. ``a``
        is x0, the torque being applied (n), the told deviation e (6) and, tabled, the knot j
        of the tables' grid, from which the solve reads the planned base samples and the
        targets (it holds the run's tables); else ``B`` and ``P`` are those samples (see
        :meth:`_step_inputs`). The solve adds e's response to the base (:meth:`predicted_base`).
        ``z`` is the solution to warm-start from, shifted by m knots (the last state and input
        repeated; the input of the stage shifted in is the applied torque, forward, or zero)
        with its first state set to x0; ``lam_g`` the constraint multipliers (IPOPT warm
        start). Out: the solution, its multipliers, the torque plan (n, N) and ``[tau at knot
        0; sum of the plan; active torque bounds; active joint bounds; the NLP's cost (0 for
        a QP); the QP step's largest entry (0 for an NLP)]`` (the sum is not finite when an
        entry is not; the counts as :class:`MpcStats` says). A ``qp`` kind is one QP from the
        shifted plan (the RTI's step, the SQP's iteration; module docstring)."""
        fn = self._solves.get((m, kind, tabled))
        if fn is not None:
            return fn
        if kind.startswith("qp"):
            self._ensure_qp()
        relaxed = kind == "qp-relaxed"
        N, nx, n, nz = self._N, self._nx, self.n, self._nz
        stage = nx + n
        if not hasattr(self, "_base_table"):
            self._tables()
        nb, nt = 9 * (2 * N + 1), 2 * (N + 1)
        # x0, the torque being applied, e and, tabled, the knot j of the tables' grid
        a = ca.MX.sym("a", nx + n + 2 * N_BASE + (1 if tabled else 0))
        z = ca.MX.sym("z", nz)
        lam = ca.MX.sym("lam_g", self._ng)
        x0, e = a[:nx], a[nx + n:nx + n + 2 * N_BASE]
        if tabled:  # the planned base samples and the targets read from the run's tables
            j = a[-1]
            bp = ca.MX(self._base_dm)[18 * j + ca.DM(np.arange(nb))]
            tg = ca.MX(self._target_dm)[2 * j + ca.DM(np.arange(nt))]
            inputs, names = [a], ["a"]
        else:  # given: the planned base samples, column by column, and the targets
            bp, tg = ca.MX.sym("B", nb), ca.MX.sym("P", nt)
            inputs, names = [a, bp, tg], ["a", "B", "P"]
        # the horizon's base: the plan plus the told deviation's response (predicted_base)
        dev = ca.DM(self._deviation.transpose(1, 0, 2).reshape(nb, 2 * N_BASE))
        p = ca.vertcat(x0, bp + ca.mtimes(dev, e), tg, ca.DM(self._theta))
        u0 = a[nx:nx + n] if self.settings.formulation == "forward" else ca.MX.zeros(n)
        if m == 0:
            z0 = ca.vertcat(x0, z[nx:])
        else:
            last = ca.vertcat(z[nz - nx:], z[nz - nx - n:nz - nx])
            z0 = ca.vertcat(x0, z[m * stage + nx:], u0, *([last] * (m - 1)), z[nz - nx:])
        lbg0, ubg0 = self._lbg0.copy(), self._ubg0.copy()
        if relaxed:  # the plan's joint limits left out
            lbg0[self._joint_rows], ubg0[self._joint_rows] = -np.inf, np.inf
        lbg, ubg = ca.MX(ca.DM(lbg0)), ca.MX(ca.DM(ubg0))
        lbg[self._jl[0].tolist()] = p[self._jl[1].tolist()]
        ubg[self._ju[0].tolist()] = p[self._ju[1].tolist()]
        if kind.startswith("qp"):  # one Gauss-Newton SQP step from the shifted plan
            H, grad, g, A = self._rti(z0, p)
            # qp, qp-relaxed: the settings' QP solver; qp-osqp: OSQP, the retry where qrqp
            # hits its iteration limit or returns NaN
            plugin = "osqp" if kind == "qp-osqp" else self.settings.qp_solver
            if plugin == "auto":  # qrqp; OSQP is the kind qp-osqp
                plugin = "qrqp"
            if plugin == "hpipm" and relaxed:
                # HPIPM bounds the rows left free by a finite number (CasADi's "inf", 1e8);
                # its interior point, and OSQP, failed on a QP that qrqp solved
                plugin = "qrqp"
            sol = self._qp(plugin)(h=H, g=grad, a=A, lba=lbg - g, uba=ubg - g)
            zs, lam_out = z0 + sol["x"], sol["lam_a"]
        elif kind == "nlp-ipopt":  # the resolve of a failed Fatrop step
            sol = self._ipopt()(x0=z0, p=p, lbg=lbg, ubg=ubg, lam_g0=lam)
            zs, lam_out = sol["x"], sol["lam_g"]
        else:
            sol = self._solver(x0=z0, p=p, lbg=lbg, ubg=ubg,
                               lam_g0=lam if self.settings.solver == "ipopt" else 0)
            zs, lam_out = sol["x"], sol["lam_g"]
        if self._plan is None:  # forward: the torques are the inputs
            plan = ca.horzcat(*[zs[k * stage + nx:(k + 1) * stage] for k in range(N)])
        else:
            plan = self._plan(zs, p)
        eff = ca.DM(self.robot.arm_effort_limit)
        lo, hi = ca.DM(self.robot.arm_lower), ca.DM(self.robot.arm_upper)
        q = ca.horzcat(*[zs[k * stage:k * stage + n] for k in range(1, N + 1)])
        active_tau = ca.sum1(ca.sum2(ca.fabs(plan) >= ca.repmat(eff, 1, N) - ACTIVE_TORQUE))
        active_q = ca.sum1(ca.sum2((q <= ca.repmat(lo, 1, N) + ACTIVE_JOINT)
                                   + (q >= ca.repmat(hi, 1, N) - ACTIVE_JOINT)))
        head = ca.vertcat(plan[:, 0], ca.sum1(ca.sum2(plan)), active_tau, active_q,
                          sol["f"] if kind.startswith("nlp") else 0,
                          ca.norm_inf(sol["x"]) if kind.startswith("qp") else 0)
        fn = ca.Function(f"arm_mpc_step_{m}", [*inputs, z, lam], [zs, lam_out, plan, head],
                         [*names, "z", "lam_g0"], ["x", "lam_g", "plan", "head"])
        self._solves[(m, kind, tabled)] = fn
        return fn

    # ------------------------------------------------------------------ stepping
    def step(self, t: float, q_arm: NDArray[np.float64], v_arm: NDArray[np.float64],
             base_now: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """Torques (n,) [N m] to apply from time t [s] for one period, given the arm state.

        ``q_arm`` [rad] and ``v_arm`` [rad/s] are the measured joint angles and rates;
        ``base_now`` (x, z [m], pitch [rad], xd, zd [m/s], pitchd [rad/s]) is the base state
        the controller is told (the truth, or an estimate), see :meth:`predicted_base`;
        without it the plan is the base motion.

        When the solver fails (an infeasible or unreachable horizon), the step applies the
        torque of the last feasible plan at this knot and logs one line (``stats.events``,
        the ``uavarm.mpc`` logger); with no plan left it holds the gravity torques.

        Raises
        ------
        MpcError
            For inputs of the wrong size or not finite.
        """
        began, began_cpu = time.perf_counter(), time.process_time()
        s, n = self.settings, self.n
        q_arm = _check_vector("q_arm", q_arm, n)
        v_arm = _check_vector("v_arm", v_arm, n)
        if base_now is not None:
            base_now = _check_vector("base state", base_now, 2 * N_BASE)
        if not math.isfinite(t):
            raise MpcError(f"mpc: time must be finite, got {t!r}")
        knot, given, e, pose = self._step_inputs(t, base_now)
        if self._tau_last is None:  # the first step: as if the arm had been holding still
            self._tau_last = self._hold(q_arm, pose)
        x0 = np.concatenate([q_arm, v_arm, self._tau_last])[:self._nx]
        # the wrapped solve's inputs before the warm start (_solve): tabled (a,), else (a, B, P)
        w = (np.concatenate([x0, self._tau_last, e, knot]), *given)
        m, z0 = self._warm_start(t, x0)
        lam = self._lam_g if self._lam_g is not None else self._no_lam
        # the RTI's QP, linearised at a guess, may have no feasible point when the joint
        # limits bind: then the same QP without the joint limits of the plan (the torque
        # limits stay), counted in stats.relaxed; a converged step whose solver fails takes
        # the RTI's step (rescue, counted in stats.rescued) before it falls back
        # auto: OSQP where the last plan held a bound active (qrqp was not stable there)
        osqp = s.qp_solver == "osqp" or (s.qp_solver == "auto" and self._binding)
        qps = ("qp-osqp", "qp-relaxed") if osqp else ("qp", "qp-osqp", "qp-relaxed")
        first = "sqp" if s.solver == "sqp" else "nlp"
        if s.mode == "rti":
            kinds = qps
        else:
            kinds = (first, "nlp-ipopt") if s.resolve and s.solver != "ipopt" else (first,)
            # no solution at the last step, or the first solver (SQP, Fatrop) backing off
            # after a failure: IPOPT alone
            if kinds[1:] and (self._stale or self._skip > 0):
                kinds = kinds[1:]
                self._skip = max(self._skip - 1, 0)
            if s.rescue:
                kinds += qps
        ok, status, iters, stats, out = self._attempt(t, kinds, m, w, z0, lam, qps)
        if kinds[:2] == (first, "nlp-ipopt"):  # the first solver tried: back off on failure
            failed = self._solved_by != first
            self._backoff = min(2 * self._backoff or 1, s.resolve_backoff) if failed else 0
            self._skip = self._backoff
        if ok and s.mode == "converged" and s.cold_start == "binding" and \
                (out[3][n + 1] > 0 or out[3][n + 2] > 0):
            # a bound binds: the solve from the cold guess too, the plan of lower cost kept
            cold = self._attempt(t, kinds, 0, w, self._cold, self._no_lam, qps)
            if cold[0] and cold[4][3][n + 3] < out[3][n + 3]:
                ok, status, iters, stats, out = cold
                self.stats.cold.append(t)
        z, lam_g, plan, head = out
        self._stale = not ok
        self._binding = not ok or head[n + 1] > 0 or head[n + 2] > 0
        active = (0, 0)
        if ok:
            active = (int(head[n + 1]), int(head[n + 2]))
            if math.isfinite(head[n]):
                self._plan_z, self._plan_tau, self._plan_t0 = z, plan, t
                self._lam_g = lam_g
                tau = np.array(head[:n])
            else:
                ok, status = False, f"{status} with a non-finite plan"
        if not ok:
            tau = self._fallback(t, q_arm, pose, status, iters)
        eff = self.robot.arm_effort_limit
        tau = np.minimum(np.maximum(tau, -eff), eff)
        self._tau_last = tau
        self.stats.wall_s.append(time.perf_counter() - began)
        self.stats.cpu_s.append(time.process_time() - began_cpu)
        if "fatrop" in stats:
            inner = stats["fatrop"].get("time_total")
        elif self._solved_by is None or self._solved_by.startswith("nlp"):
            inner = sum(v for k, v in stats.items() if k.startswith("t_wall_")) or None
        else:  # the QP solvers' stats hold no time of their own
            inner = None
        self.stats.solver_s.append(float(inner) if inner is not None else float("nan"))
        self.stats.iterations.append(iters)
        self.stats.active_torque.append(active[0])
        self.stats.active_joint.append(active[1])
        self.stats.status.append(status)
        return tau.copy()

    def _attempt(self, t: float, kinds: tuple[str, ...], m: int, w: tuple, z0: ca.DM,
                 lam: ca.DM, qps: tuple[str, ...]) -> tuple[bool, str, int, dict, tuple]:
        """The solves of ``kinds`` in turn from the guess ``z0`` (shifted by m), up to the
        first that succeeds: (success, status, iterations, the solver's stats, (z, lam_g,
        plan, head as a list)); on failure the first solver's status and iterations. ``qps``:
        the QP solves an SQP iteration tries in turn."""
        n, first, out = self.n, None, None
        for kind in kinds:
            try:
                if kind == "sqp":
                    z, lam_g, plan, head, stats = self._sqp(m, w, z0, lam, qps)
                else:
                    solve = self._solve(m, kind, len(w) == 1)
                    z, lam_g, plan, head = solve.call([*w, z0, lam])
                    head = head.nonzeros()
                    stats = solve.stats()
                if kind.startswith("qp"):  # one SQP iteration: the QP's own success
                    stats["iter_count"] = 1  # (a fresh dict at every call)
                ok = bool(stats.get("success", False))
                status = str(stats.get("return_status", ""))
                if not isinstance(stats.get("return_status"), str):  # Fatrop's flag: a number
                    status = f"{stats.get('unified_return_status', '')} (flag {status})"
                if ok and not math.isfinite(head[n]):
                    ok, status = False, f"{status} with a non-finite plan"
            except RuntimeError as exc:  # an exception inside the solver or a callback
                stats, ok = {}, False
                status = f"exception: {str(exc).strip().splitlines()[-1]}"
            if first is None:
                first = (status, int(stats.get("iter_count", -1)))
            if ok:
                out = (z, lam_g, plan, head)
                self._solved_by = kind
                if kind == "qp-relaxed":
                    self.stats.relaxed.append(t)
                if kind == "qp-osqp" and kind != kinds[0]:
                    self.stats.qp_retries.append(t)
                if kind == "nlp-ipopt":
                    self.stats.resolved.append(t)
                if self.settings.mode == "converged" and kind.startswith("qp"):
                    self.stats.rescued.append(t)
                return True, status, int(stats.get("iter_count", -1)), stats, out
        self._solved_by = None
        return False, first[0], first[1], stats, (None, None, None, None)

    def _sqp(self, m: int, w: tuple, z0: ca.DM, lam: ca.DM, qps: tuple[str, ...]
             ) -> tuple[ca.DM, ca.DM, ca.DM, list[float], dict]:
        """The converged step of ``solver="sqp"``: Gauss-Newton SQP iterations with full steps
        (the RTI's QP, from the guess ``z0`` shifted by m, then from each iterate), until the
        iterate's error estimate is below ``tol``: the last step's largest entry ``d_k`` when
        it is below ``tol`` itself, else ``r / (1 - r) d_k`` with ``r = d_k / d_(k-1)`` the
        observed contraction (the a-posteriori bound of a linearly converging iteration; the
        Gauss-Newton SQP converges linearly). Each iteration tries the QP solves of
        ``qps`` in turn, but never the relaxed one (a step without the joint limits is no SQP
        step). Returns the last iterate's (z, lam_g, plan, head, stats), the stats saying
        whether it converged (``success``) and in how many iterations."""
        s, n = self.settings, self.n
        z, lam_g, plan, head = z0, lam, None, []
        status, solved, last = "", False, 0.0
        kinds = [k for k in qps if k != "qp-relaxed"]
        for it in range(1, s.sqp_max_iter + 1):
            for kind in kinds:
                solve = self._solve(m if it == 1 else 0, kind, len(w) == 1)
                out = solve.call([*w, z, lam_g])
                head = out[3].nonzeros()
                st = solve.stats()
                solved = bool(st.get("success", False)) and math.isfinite(head[n])
                if solved:
                    break
                status = f"the QP of iteration {it} failed ({st.get('return_status', '')})"
            if not solved:
                return out[0], out[1], out[2], head, \
                    {"success": False, "return_status": status, "iter_count": it}
            z, lam_g, plan = out[0], out[1], out[2]
            step = head[n + 4]
            r = step / last if last > 0.0 else 1.0  # no contraction seen at the first step
            if step <= s.tol or (r < 1.0 and r / (1.0 - r) * step <= s.tol):
                return z, lam_g, plan, head, {"success": True, "iter_count": it,
                                              "return_status": "converged"}
            last = step
        return z, lam_g, plan, head, {
            "success": False, "iter_count": s.sqp_max_iter,
            "return_status": f"not converged after {s.sqp_max_iter} iterations "
                             f"(last step {head[n + 4]:.2g})"}

    def _fallback(self, t: float, q_arm: NDArray, pose: NDArray, status: str,
                  iters: int) -> NDArray[np.float64]:
        """The last feasible plan's torque at the knot of t, else the gravity torque."""
        self.stats.fallbacks.append(t)
        m = None
        if self._plan_tau is not None:
            m = int(round((t - self._plan_t0) / self.settings.dt))
        if m is not None and 0 <= m < self._N:
            tau, what = np.asarray(self._plan_tau)[:, m], f"knot {m} of the plan from " \
                                                     f"t = {self._plan_t0:.3f} s"
        else:
            tau, what = self._hold(q_arm, pose), "the gravity torque (no feasible plan left)"
        solver = f"{self.settings.qp_solver} (rti)" if self.settings.mode == "rti" else \
            self.settings.solver
        line = (f"mpc: t = {t:.3f} s: solver {solver} failed with status "
                f"{status!r} after {iters} iterations; applied {what}")
        self.stats.events.append(line)
        log.warning(line)
        return tau


class MpcArm:
    """The MPC as an arm controller of the closed loop (:class:`uavarm.control.arm.
    ArmController`): ``step(t, q_arm, v_arm, base)`` with ``base`` the told base state
    (x, z, pitch, and rates).

    The arm starts on the IK of the first target sample from the planned base
    (:attr:`initial_arm`): a 2-joint arm on ``branch`` (``"positive"``, ``"negative"`` or
    ``"any"``: the elbow branch the feasible region kept), an arm of any other number of joints
    on the solution nearest ``q_ref`` (n_arm,) [rad] (default: the IK's, the straight arm);
    ``branch`` is then not used.

    Raises
    ------
    MpcError
        For an unknown branch, or a ``q_ref`` of the wrong size or not finite.
    UnreachableError
        When the first target sample is out of the arm's reach from the planned base.
    """

    name = "mpc"

    def __init__(self, robot: AerialManipulator, target: Target, base: BaseTrajectory,
                 settings: MpcSettings | None = None, branch: str = "positive",
                 q_ref: NDArray[np.float64] | None = None) -> None:
        if branch not in ("positive", "negative", "any"):
            raise MpcError(f"mpc: branch must be positive, negative or any, got {branch!r}")
        if q_ref is not None:
            q_ref = _check_vector("q_ref", q_ref, robot.n_arm)
        self.mpc = ArmMpc(robot, target, base, settings)
        b = base.at(float(target.t[0]))
        pose = (b.x, b.z, b.pitch)
        if robot.n_arm == 2:
            self.initial_arm = robot.ik(target.p[0], base=pose,
                                        branch=None if branch == "any" else branch, q_ref=q_ref)
        else:
            self.initial_arm = robot.ik(target.p[0], base=pose, q_ref=q_ref)

    def reset(self) -> None:
        self.mpc.reset()

    def step(self, t: float, q_arm: NDArray[np.float64], v_arm: NDArray[np.float64],
             base: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.mpc.step(t, q_arm, v_arm, base)


def reference_opti_ipopt(robot: AerialManipulator, target: Target, base: BaseTrajectory,
                         settings: MpcSettings | None = None):
    """The straightforward formulation, for benchmarks: the same problem (cost, dynamics,
    limits) on matrix variables of one Opti, IPOPT on MX without expansion, solved from a cold
    start with ``opti.solve()`` each step.

    Returns a function ``step(t, q_arm, v_arm, base_now=None) -> tau`` with the meaning of
    :meth:`ArmMpc.step` (it keeps the torque it returned for the torque-rate cost; a new run
    needs a new function). Its attribute ``active`` lists, per step, the active torque and
    joint bounds of the solution, counted as :class:`MpcStats` counts them.
    """
    s = settings or MpcSettings()
    n, N = robot.n_arm, s.horizon
    sym = SymbolicDynamics.from_robot(robot)
    opti = ca.Opti()
    nx = 3 * n if s.w_dtau > 0 else 2 * n
    Xm = opti.variable(nx, N + 1)
    Um = opti.variable(n, N)
    x0, B, P, torques, terms = _transcribe(opti, [Xm[:, k] for k in range(N + 1)],
                                    [Um[:, k] for k in range(N)], robot, sym, s)
    opti.solver("ipopt", {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                          "ipopt.tol": s.tol})
    plan_tau = ca.horzcat(*torques)
    plan_q = Xm[:n, 1:]
    eff = robot.arm_effort_limit[:, None]
    lo, hi = robot.arm_lower[:, None], robot.arm_upper[:, None]
    active: list[tuple[int, int]] = []
    sampler = ArmMpc.__new__(ArmMpc)  # reuse ArmMpc's sampling of the base and the target
    sampler.settings, sampler.base, sampler.target, sampler.robot = s, base, target, robot
    last: list[NDArray] = []

    def step(t: float, q_arm: NDArray, v_arm: NDArray,
             base_now: NDArray | None = None) -> NDArray[np.float64]:
        Bv = sampler.predicted_base(t, None if base_now is None else np.asarray(base_now))
        if not last:
            last.append(sampler._hold(np.asarray(q_arm), Bv[0:3, 0]))
        opti.set_value(x0, np.concatenate([q_arm, v_arm, last[-1]])[:nx])
        opti.set_value(B, Bv)
        opti.set_value(P, sampler._targets(t))
        sol = opti.solve()
        tau = np.clip(np.asarray(sol.value(torques[0])).ravel(), -robot.arm_effort_limit,
                      robot.arm_effort_limit)
        last.append(tau)
        T = np.asarray(sol.value(plan_tau)).reshape(n, N, order="F")
        Q = np.asarray(sol.value(plan_q)).reshape(n, N, order="F")
        active.append((int(np.sum(np.abs(T) >= eff - ACTIVE_TORQUE)),
                       int(np.sum((Q <= lo + ACTIVE_JOINT) | (Q >= hi - ACTIVE_JOINT)))))
        return tau

    step.active = active
    return step
