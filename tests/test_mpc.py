"""The CasADi MPC: settings and inputs, the base prediction, tracking on a prescribed and a free
base in every comparison condition, limits, fallback on solver failure, compiled = uncompiled,
and ``uavarm track --controller mpc``."""

from __future__ import annotations

import json
import os
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from planners.trajectory import BaseTrajectory, VehicleLimits
from uavarm import targets
from uavarm.cli import main
from uavarm.control.mpc import ArmMpc, MpcArm, MpcError, MpcSettings, c_compiler, prune_cache
from uavarm.experiments import COMPARE_CONDITIONS, compare_controllers
from uavarm.metrics import rmse
from uavarm.model import AerialManipulator
from uavarm.robots import load_robot
from uavarm.scenario import load_scenario
from uavarm.sim import SimSettings, simulate
from uavarm.urdf_gen import VariantParameters, to_urdf

TARGET = targets.polyline([[0.0, 2.4], [1.2, 2.7], [2.4, 2.4]], 10.0, 0.05)
OFF = MpcSettings(codegen="off")


def _base(target: targets.Target, offset=(0.0, -0.6)) -> BaseTrajectory:
    tw = np.linspace(target.t[0], target.t[-1], 6)
    return BaseTrajectory.from_waypoints(tw, target.position_at(tw) + offset,
                                         VehicleLimits(2.0, 30.0, 0.6, 2.0), check=False,
                                         v_start=target.v[0], v_end=target.v[-1])


@pytest.mark.parametrize("kw, pattern", [
    (dict(horizon=0), "horizon"), (dict(dt=0.0), "dt"), (dict(w_ee=-1.0), "w_ee"),
    (dict(w_dtau=float("nan")), "w_dtau"), (dict(solver="x"), "solver"),
    (dict(integrator="euler"), "integrator"), (dict(base_prediction="shift"), "base_prediction"),
    (dict(codegen="yes"), "codegen"), (dict(max_iter=0), "max_iter"),
    (dict(base_pitch_hz=-2.0), "base_pitch_hz"), (dict(hessian="bfgs"), "hessian"),
    (dict(mode="sqp"), "mode"), (dict(sqp_max_iter=0), "sqp_max_iter"),
    (dict(solver="blocksqp"), "solver"), (dict(hessian="exact"), "Gauss-Newton"),
    (dict(cold_start="binding"), "cold_start"), (dict(resolve_after=0), "resolve_after"),
    (dict(resolve_backoff=-1), "resolve_backoff"),
    (dict(cold_start="always"), "cold_start"), (dict(qp_solver="daqp"), "qp_solver"),
    (dict(library="shared"), "library"), (dict(cache_keep=0), "cache_keep"),
    (dict(cache=""), "cache")])
def test_bad_settings(kw, pattern):
    with pytest.raises(MpcError, match=pattern):
        MpcSettings(**kw)


def test_bad_inputs_raise_one_line_mpc_errors(default_robot):
    mpc = ArmMpc(default_robot, TARGET, _base(TARGET), MpcSettings(horizon=3, codegen="off"))
    q, v = np.array([0.2, 1.0]), np.zeros(2)
    for args, pattern in (((0.0, np.zeros(3), v), "q_arm must have 2"),
                          ((0.0, q, [np.nan, 0.0]), "v_arm is not finite"),
                          ((0.0, q, v, np.zeros(5)), "base state must have 6"),
                          ((0.0, "ab", v), "q_arm must be a vector"),
                          ((float("inf"), q, v), "time must be finite")):
        with pytest.raises(MpcError, match=pattern) as exc:
            mpc.step(*args)
        assert "\n" not in str(exc.value)
    with pytest.raises(MpcError, match="branch"):
        MpcArm(default_robot, TARGET, _base(TARGET), OFF, branch="up")


def test_predicted_base_is_the_plan_plus_a_deviation_the_base_loops_steer_to_zero(default_robot):
    s = MpcSettings(horizon=10, codegen="off", base_position_hz=1.0, base_pitch_hz=2.0)
    mpc = ArmMpc(default_robot, TARGET, _base(TARGET), s)
    t = 1.0
    plan = mpc.predicted_base(t)
    np.testing.assert_array_equal(plan, mpc.predicted_base(t, np.concatenate(
        [plan[0:3, 0], plan[3:6, 0]])))  # no deviation: the plan
    told = np.concatenate([plan[0:3, 0] + (0.05, -0.02, 0.1), plan[3:6, 0] + (0.1, 0.0, -0.8)])
    B = mpc.predicted_base(t, told)
    np.testing.assert_allclose(B[0:3, 0], told[:3], atol=1e-12)
    np.testing.assert_allclose(B[3:6, 0], told[3:], atol=1e-12)
    e = B - plan  # the deviation: position, rate, acceleration of a critically damped PD loop
    w = 2 * np.pi * np.array([1.0, 1.0, 2.0])[:, None]
    np.testing.assert_allclose(e[6:9], -w**2 * e[0:3] - 2 * w * e[3:6], atol=1e-9)
    h = 0.5 * s.dt
    np.testing.assert_allclose(np.gradient(e[0:3], h, axis=1)[:, 1:-1], e[3:6, 1:-1], atol=0.02)
    assert np.all(np.abs(e[:, -1]) < 0.2 * np.abs(e[:, :1]).max())  # decayed over 0.5 s
    blind = ArmMpc(default_robot, TARGET, _base(TARGET),
                   MpcSettings(horizon=10, codegen="off", base_prediction="plan"))
    np.testing.assert_array_equal(blind.predicted_base(t, told), plan)


def test_the_solve_reads_the_tables_as_the_predicted_base_and_targets_say(default_robot):
    """On the tables' grid the solve reads a step's base samples and targets by its knot and
    adds the told deviation's response itself; off the grid the planned samples and the
    targets are handed over. Both give the same step (to 1e-9)."""
    mpc = ArmMpc(default_robot, TARGET, _base(TARGET), MpcSettings(horizon=6, codegen="off"))
    t, j = 0.75, 15
    plan = mpc.predicted_base(t)
    told = np.concatenate([plan[0:3, 0] + (0.05, -0.02, 0.1), plan[3:6, 0] + (0.1, 0.0, -0.8)])
    knot, given, e, pose = mpc._step_inputs(t, told)
    assert knot == (float(j),) and given == ()
    np.testing.assert_allclose(pose, told[:3], atol=1e-12)
    q0 = default_robot.ik(TARGET.p[0], base=tuple(pose), branch="positive")
    tau = mpc._hold(q0, pose)
    a = np.concatenate([q0, np.zeros(2), tau, tau, e])
    z = ca.DM(np.tile(np.concatenate([q0, np.zeros(2), tau, tau]), 7)[:mpc._nz])
    lam = ca.DM.zeros(mpc._ng)
    tabled = mpc._solve(0, "qp", True).call([np.append(a, float(j)), z, lam])
    given = mpc._solve(0, "qp", False).call(
        [a, ca.DM(plan.ravel(order="F")), ca.DM(mpc._targets(t).ravel(order="F")), z, lam])
    for x, y in zip(tabled, given, strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=1e-9)
    # off the grid, step() hands the samples over
    knot, given, _, _ = mpc._step_inputs(t + 0.01, told)
    assert knot == () and len(given) == 2


@pytest.mark.parametrize("formulation", ["forward", "inverse"])
def test_tracks_within_3mm_on_a_prescribed_base_and_keeps_limits(default_robot, formulation):
    base = _base(TARGET)
    arm = MpcArm(default_robot, TARGET, base, MpcSettings(formulation=formulation,
                                                          codegen="off"))
    res = simulate(default_robot, base, TARGET, arm, SimSettings(base_mode="prescribed"),
                   duration=3.0)
    assert res.completed and not res.events
    ok = np.isfinite(res.arm_ee[:, 0])
    assert rmse(res.arm_ee[ok], res.arm_target[ok]) <= (0.001 if formulation == "forward"
                                                        else 0.003)
    assert np.all(np.abs(res.tau_arm) <= default_robot.arm_effort_limit + 1e-9)
    q_arm = res.q[:, 3:]
    assert np.all(q_arm >= default_robot.arm_lower - 1e-6)
    assert np.all(q_arm <= default_robot.arm_upper + 1e-6)
    assert not arm.mpc.stats.fallbacks


def _swing(robot, seconds: float, deg: float = 90.0):
    """A target swung on a 0.8 m circle about the shoulder of a hovering base, from above it
    to ``deg`` aside and back in ``seconds`` (benchmarks/mpc.py's binding cases)."""
    hover = np.array([1.2, 1.8])
    shoulder = hover + (0.0, 0.1)
    pts = [shoulder + 0.8 * np.array([np.sin(a), np.cos(a)])
           for a in np.radians([0.0, -deg, 0.0])]
    target = targets.polyline(pts, seconds, 0.05)
    tw = np.linspace(0.0, seconds, 6)
    base = BaseTrajectory.from_waypoints(tw, np.tile(hover, (6, 1)),
                                         VehicleLimits(2.0, 30.0, 0.6, 2.0), check=False)
    return target, base


def _track(robot, target, base, settings, seconds):
    arm = MpcArm(robot, target, base, settings)
    res = simulate(robot, base, target, arm, SimSettings(base_mode="prescribed",
                                                         joint_tolerance=np.inf,
                                                         reach_tolerance=np.inf),
                   duration=seconds)
    ok = np.isfinite(res.arm_ee[:, 0])
    return rmse(res.arm_ee[ok], res.arm_target[ok]), arm.mpc.stats, res


@pytest.mark.parametrize("qp_solver", ["hpipm", "qrqp", "osqp"])
def test_rti_tracks_within_10_percent_of_the_converged_mode(default_robot, qp_solver):
    base = _base(TARGET)
    conv, _, _ = _track(default_robot, TARGET, base, OFF, 2.0)
    rti, st, res = _track(default_robot, TARGET, base,
                          replace(OFF, mode="rti", qp_solver=qp_solver), 2.0)
    assert rti <= 1.1 * conv
    assert set(st.iterations) == {1} and not st.fallbacks
    assert np.all(np.abs(res.tau_arm) <= default_robot.arm_effort_limit + 1e-9)


# the RTI's RMSE over IPOPT's on the heavy arm's first 1.5 s (measured: qrqp 1.0, HPIPM 1.44; over
# the benchmark's 3 s both are 1.27 times the converged mode's: the local minimum each QP
# solver's steps lead to, not the single iteration, see docs/concepts/mpc.md)
HEAVY_RTI_BOUND = {"qrqp": 1.1, "hpipm": 1.6}


@pytest.mark.parametrize("qp_solver", ["hpipm", "qrqp"])
def test_rti_on_limits_that_bind_tracks_as_the_converged_solve(qp_solver):
    """The heavy arm on a fast swing: the torque limits bind in most steps, and one QP per
    step tracks near a solve to convergence (IPOPT; ``HEAVY_RTI_BOUND``). Near the
    shoulder's limit the QP with the joint limits has no feasible point in some steps; they
    solve it without."""
    robot = load_robot("quadrotor_2link_heavy")
    target, base = _swing(robot, 2.0)
    conv, cst, _ = _track(robot, target, base, replace(OFF, solver="ipopt"), 1.5)
    rti, st, res = _track(robot, target, base, replace(OFF, mode="rti", qp_solver=qp_solver),
                          1.5)
    assert 0 < len(st.relaxed) <= 6
    assert not cst.fallbacks and not st.fallbacks
    assert np.mean(np.array(st.active_torque) > 0) >= 0.3  # the limits bind
    assert np.mean(np.array(cst.active_torque) > 0) >= 0.3
    assert rti <= HEAVY_RTI_BOUND[qp_solver] * conv, (rti, conv)
    assert np.all(np.abs(res.tau_arm) <= robot.arm_effort_limit + 1e-9)


def test_rti_is_stable_where_the_joint_limit_binds():
    """The nominal arm on the fast swing, which the shoulder cannot follow past its limit:
    the RTI with qrqp throughout loses the QP (iteration limit, NaN) and falls back on many
    steps; HPIPM (the default) and the automatic choice (OSQP once the plan holds a bound)
    let no step fall back."""
    robot = load_robot("quadrotor_2link")
    target, base = _swing(robot, 2.0)
    conv, _, _ = _track(robot, target, base, OFF, 1.5)
    qrqp, qst, _ = _track(robot, target, base, replace(OFF, mode="rti", qp_solver="qrqp"), 1.5)
    assert len(qst.fallbacks) >= 5
    for qp_solver in ("hpipm", "auto"):
        rti, st, res = _track(robot, target, base, replace(OFF, mode="rti", qp_solver=qp_solver),
                              1.5)
        assert not st.fallbacks, qp_solver
        assert np.mean(np.array(st.active_joint) > 0) >= 0.3  # the joint limit binds
        # measured (auto): 0.130 m against the converged mode's 0.092 m and qrqp's 0.37 m
        assert rti <= 1.5 * conv and rti <= 0.5 * qrqp, (qp_solver, rti, conv, qrqp)
        assert np.all(np.abs(res.tau_arm) <= robot.arm_effort_limit + 1e-9)


@pytest.mark.parametrize("solver", ["sqp", "fatrop"])
def test_converged_mode_solves_every_step_where_the_limits_bind(solver):
    """The heavy arm's fast swing: the first solver (the SQP, Fatrop) fails on steps of it
    (Fatrop without the resolve falls back to the last plan and the tracking is lost); the
    resolve's IPOPT solves those, so no step falls back and the tracking is that of IPOPT on
    every step."""
    robot = load_robot("quadrotor_2link_heavy")
    target, base = _swing(robot, 2.0)
    ipopt, _, _ = _track(robot, target, base, replace(OFF, solver="ipopt"), 1.5)
    conv, st, res = _track(robot, target, base, replace(OFF, solver=solver), 1.5)
    if solver == "fatrop":
        bare, bst, _ = _track(robot, target, base, replace(OFF, solver=solver, resolve=False),
                              1.5)
        assert bst.fallbacks and not bst.resolved  # Fatrop alone fails where the limits bind
        assert conv < bare, (conv, bare)
    assert st.resolved and not st.fallbacks
    assert set(st.status) <= {"SOLVER_RET_SUCCESS (flag 0)", "Solve_Succeeded", "converged"}
    assert np.mean(np.array(st.active_torque) > 0) >= 0.3  # the limits bind
    assert conv <= 1.1 * ipopt, (conv, ipopt)
    assert np.all(np.abs(res.tau_arm) <= robot.arm_effort_limit + 1e-9)


# measured on 2 s of the default plan (mm): prescribed 1.5, free 1.5, heavy arm 1.5, gusts 2.3,
# noisy estimate 12.1; the bounds leave about 2x
RMSE_BOUND_M = {"prescribed": 0.003, "free": 0.003, "free, heavy arm": 0.003,
                "free, gusts": 0.005, "free, noisy estimate": 0.025}


def test_completes_every_comparison_condition_within_limits_on_the_default_plan(monkeypatch,
                                                                               stored_plan):
    monkeypatch.setenv("UAVARM_MPC_CODEGEN", "off")
    sc = load_scenario()
    rows = compare_controllers(sc, stored_plan,
                               controllers=("mpc", "baseline"), duration=2.0)
    robot = sc.load_robot()
    mpc = {r["condition"]: r for r in rows if r["controller"] == "mpc"}
    base = {r["condition"]: r for r in rows if r["controller"] == "baseline"}
    assert set(mpc) == {c[0] for c in COMPARE_CONDITIONS}
    for cond, r in mpc.items():
        assert r["completed"], (cond, r["events"])
        assert r["rmse_m"] <= RMSE_BOUND_M[cond], cond
        assert r["max_abs_tau_Nm"] <= robot.arm_effort_limit.max() * 0.5, cond
    for cond in ("prescribed", "free", "free, gusts"):  # the baseline completes these too
        assert base[cond]["completed"] and mpc[cond]["rmse_m"] < base[cond]["rmse_m"]


def test_free_base_needs_the_told_deviation_in_the_horizon(default_robot, stored_plan):
    """Without the deviation (the plan as the horizon's base) the free base loses the target."""
    base = stored_plan
    target = load_scenario().build_target()
    runs = {}
    for prediction in ("deviation", "plan"):
        arm = MpcArm(default_robot, target, base, MpcSettings(base_prediction=prediction,
                                                              codegen="off"))
        runs[prediction] = simulate(default_robot, base, target, arm,
                                    SimSettings(base_mode="free"), duration=2.0)
    good, blind = runs["deviation"], runs["plan"]
    assert good.completed and good.metrics.rmse_m < 0.003
    assert np.all(np.abs(good.tau_arm) <= default_robot.arm_effort_limit + 1e-9)
    assert not blind.completed or blind.metrics.rmse_m > 10 * good.metrics.rmse_m


def test_infeasible_start_falls_back_without_raising(default_robot, caplog):
    """An arm at its shoulder limit spinning outward at 20 rad/s cannot stop within the effort
    limits before the next knot: the solver fails, the step logs one line and holds gravity
    (without the rescue; with it, see the next test)."""
    base = _base(TARGET)
    mpc = ArmMpc(default_robot, TARGET, base, MpcSettings(max_iter=30, codegen="off",
                                                          rescue=False))
    b = base.at(0.0)
    q_arm, v_arm = np.array([1.39, 0.0]), np.array([20.0, 0.0])
    tau = mpc.step(0.0, q_arm, v_arm)
    assert mpc.stats.fallbacks == [0.0]
    q = default_robot.configuration((b.x, b.z, b.pitch), q_arm)
    np.testing.assert_allclose(tau, np.clip(default_robot.gravity_forces(q)[3:],
                                            -default_robot.arm_effort_limit,
                                            default_robot.arm_effort_limit))
    (line,) = mpc.stats.events
    assert "\n" not in line and "t = 0.000 s" in line and "status" in line
    assert "gravity torque" in line and line in caplog.text
    # a feasible step afterwards plans again
    q0 = default_robot.ik(TARGET.p[0], base=(b.x, b.z, b.pitch), branch="positive")
    mpc.step(0.0, q0, np.zeros(2))
    assert mpc.stats.fallbacks == [0.0] and mpc.stats.status[-1] != mpc.stats.status[0]


def test_the_scenarios_mpc_mode_and_library_reach_the_controller(default_robot):
    from uavarm.experiments import build_arm_controller
    from uavarm.scenario import parse_scenario

    sc = parse_scenario(SHORT + '[mpc]\nhorizon = 4\nmode = "rti"\nlibrary = "per-variant"\n'
                        'solver = "fatrop"\n', "s.toml")
    base = _base(sc.build_target())
    arm, _ = build_arm_controller("mpc", default_robot, sc.build_target(), base, sc, 0)
    s = arm.mpc.settings
    assert (s.mode, s.library, s.horizon, s.solver) == ("rti", "per-variant", 4, "fatrop")
    arm.mpc.step(0.0, arm.initial_arm, np.zeros(2))
    assert arm.mpc.stats.iterations == [1] and arm.mpc._theta.size == 0


def test_a_failed_converged_step_is_rescued_by_the_qp_step(default_robot):
    """The same infeasible start with the rescue: qrqp finds no solution of the QP with the
    joint limits; a retry (OSQP on it, or the QP without the joint limits) does, it brakes
    the shoulder, and the step counts as rescued, not as a fallback."""
    base = _base(TARGET)
    mpc = ArmMpc(default_robot, TARGET, base, MpcSettings(max_iter=30, codegen="off",
                                                          rescue=True))
    tau = mpc.step(0.0, np.array([1.39, 0.0]), np.array([20.0, 0.0]))
    assert mpc.stats.fallbacks == [] and mpc.stats.events == []
    assert mpc.stats.rescued == [0.0]
    assert mpc.stats.qp_retries + mpc.stats.relaxed == [0.0]
    assert tau[0] < -1.0  # against the outward spin


def test_a_solver_exception_applies_the_last_feasible_plan(default_robot):
    base = _base(TARGET)
    mpc = ArmMpc(default_robot, TARGET, base, MpcSettings(horizon=5, codegen="off"))
    b = base.at(0.0)
    q0 = default_robot.ik(TARGET.p[0], base=(b.x, b.z, b.pitch), branch="positive")
    mpc.step(0.0, q0, np.zeros(2))
    planned = np.asarray(mpc._plan_tau)

    class Broken:
        def call(self, args):
            raise RuntimeError("Error in Function::call for 'arm_mpc'\nsomething broke")

    mpc._solve = lambda m, kind="nlp", tabled=True: Broken()  # the rescue's QP too
    for k in (1, 2):
        tau = mpc.step(k * 0.05, q0, np.zeros(2))
        np.testing.assert_allclose(tau, planned[:, k])
    assert mpc.stats.fallbacks == [0.05, 0.1]
    assert all("something broke" in e and "knot" in e for e in mpc.stats.events)


@pytest.mark.parametrize("kw", [dict(solver="fatrop"), dict(solver="fatrop", formulation="inverse"),
                                dict(solver="ipopt")])
def test_gauss_newton_hessian_reaches_the_exact_hessians_solution(default_robot, kw):
    """The Gauss-Newton Hessian changes the steps, not the optimum: the same torques (the solver
    stops at tol 1e-8) in at most one more iteration here (horizon 8; two more were seen at
    horizon 3 with the midpoint step)."""
    base = _base(TARGET)
    b = base.at(0.0)
    q0 = default_robot.ik(TARGET.p[0], base=(b.x, b.z, b.pitch), branch="positive")
    runs = {}
    for hessian in ("gauss-newton", "exact"):
        mpc = ArmMpc(default_robot, TARGET, base, replace(OFF, horizon=8, hessian=hessian, **kw))
        tau = [mpc.step(k * 0.05, q0 + (0.02 * k, -0.01 * k), (0.1, 0.2)) for k in range(3)]
        runs[hessian] = np.array(tau), np.array(mpc.stats.iterations), mpc._plan_z
        assert not mpc.stats.fallbacks
    (tau_gn, it_gn, z_gn), (tau_ex, it_ex, z_ex) = runs["gauss-newton"], runs["exact"]
    np.testing.assert_allclose(tau_gn, tau_ex, atol=1e-6)
    np.testing.assert_allclose(np.asarray(z_gn).ravel(), np.asarray(z_ex).ravel(), atol=1e-6)
    assert np.all(it_gn <= it_ex + 1)


@pytest.mark.parametrize("formulation", ["forward", "inverse"])
def test_sqp_stops_at_the_solution_ipopt_reaches(default_robot, formulation):
    """The converged mode's SQP (the default solver) stops on its error estimate at tol 1e-8:
    its solution is IPOPT's at tol 1e-12 (measured: 5e-10 N m at most on the benchmark's
    default case, in two or three iterations from the shifted plan; here the state jumps
    between steps and 3 to 7 were seen)."""
    base = _base(TARGET)
    b = base.at(0.0)
    q0 = default_robot.ik(TARGET.p[0], base=(b.x, b.z, b.pitch), branch="positive")
    plans, tau = {}, {}
    for solver, tol in (("sqp", 1e-8), ("ipopt", 1e-12)):
        mpc = ArmMpc(default_robot, TARGET, base,
                     replace(OFF, horizon=8, solver=solver, tol=tol, formulation=formulation))
        tau[solver] = [mpc.step(k * 0.05, q0 + (0.02 * k, -0.01 * k), (0.1, 0.2))
                       for k in range(4)]
        assert not mpc.stats.fallbacks and not mpc.stats.resolved
        plans[solver] = np.asarray(mpc._plan_z).ravel()
        if solver == "sqp":
            assert set(mpc.stats.status) == {"converged"}
            assert max(mpc.stats.iterations) <= 10, mpc.stats.iterations
    np.testing.assert_allclose(tau["sqp"], tau["ipopt"], atol=1e-8)
    np.testing.assert_allclose(plans["sqp"], plans["ipopt"], atol=1e-7)


def test_sqp_that_does_not_converge_is_resolved_by_ipopt(default_robot):
    """An SQP allowed one iteration cannot show convergence from the cold start: IPOPT takes
    the step, which counts as resolved, and the next 1 step goes to IPOPT alone."""
    base = _base(TARGET)
    b = base.at(0.0)
    q0 = default_robot.ik(TARGET.p[0], base=(b.x, b.z, b.pitch), branch="positive")
    mpc = ArmMpc(default_robot, TARGET, base, replace(OFF, horizon=8, sqp_max_iter=1))
    mpc.step(0.0, q0 + 0.05, np.zeros(2))
    assert mpc.stats.resolved == [0.0] and not mpc.stats.fallbacks
    assert mpc.stats.status == ["Solve_Succeeded"] and mpc._skip == 1


@pytest.mark.skipif(c_compiler() is None, reason="no C compiler")
def test_compiled_solver_equals_the_uncompiled_and_is_cached(default_robot, tmp_path):
    base = _base(TARGET)
    b = base.at(0.0)
    q0 = default_robot.ik(TARGET.p[0], base=(b.x, b.z, b.pitch), branch="positive")
    # a short compile, in a cache passed explicitly
    small = MpcSettings(horizon=3, integrator="midpoint", cache=str(tmp_path))
    out, iterations = {}, {}
    for mode in ("on", "off"):
        mpc = ArmMpc(default_robot, TARGET, base, replace(small, codegen=mode))
        assert mpc.compiled == (mode == "on"), mpc.codegen_note
        out[mode] = [mpc.step(k * 0.05, q0 + 0.01 * k, np.zeros(2)) for k in range(3)]
        iterations[mode] = mpc.stats.iterations
    np.testing.assert_allclose(out["on"], out["off"], atol=1e-7)
    # the same iterations: the library carries the Gauss-Newton Hessian, not the exact one
    assert iterations["on"] == iterations["off"]
    # one library per arm size: the heavy variant loads it and solves as its own per-variant
    # problem does uncompiled
    heavy = load_robot("quadrotor_2link_heavy")
    again = ArmMpc(heavy, TARGET, base, replace(small, codegen="on"))
    assert again.compiled and again.codegen_note.startswith("loaded"), again.codegen_note
    own = ArmMpc(heavy, TARGET, base, replace(small, codegen="off", library="per-variant"))
    np.testing.assert_allclose([again.step(k * 0.05, q0 + 0.01 * k, np.zeros(2))
                                for k in range(3)],
                               [own.step(k * 0.05, q0 + 0.01 * k, np.zeros(2))
                                for k in range(3)], atol=1e-7)
    assert len(list((tmp_path / "mpc").glob("*.so"))) == 1
    # another arm size compiles its own library, and it solves as uncompiled
    robot3 = load_robot("quadrotor_3link")
    q3 = robot3.ik(TARGET.p[0], base=(b.x, b.z, b.pitch))
    out3 = {}
    for mode in ("on", "off"):
        mpc = ArmMpc(robot3, TARGET, base, replace(small, codegen=mode))
        assert mpc.compiled == (mode == "on"), mpc.codegen_note
        assert mode == "off" or mpc.codegen_note.startswith("compiled")
        out3[mode] = [mpc.step(k * 0.05, q3 + 0.01 * k, np.zeros(3)) for k in range(3)]
    np.testing.assert_allclose(out3["on"], out3["off"], atol=1e-7)
    names = sorted(p.name for p in (tmp_path / "mpc").glob("*.so"))
    assert len(names) == 2
    assert names[0].startswith("arm_mpc_2j_") and names[1].startswith("arm_mpc_3j_")
    # per variant: a library named after the robot; the cache keeps the 2 most recently used
    ArmMpc(default_robot, TARGET, base, replace(small, codegen="on"))  # used: kept
    pv = ArmMpc(default_robot, TARGET, base, replace(small, codegen="on", library="per-variant",
                                                     cache_keep=2))
    assert pv.compiled, pv.codegen_note
    names = sorted(p.name for p in (tmp_path / "mpc").glob("*.so"))
    assert len(names) == 2
    assert names[0].startswith("arm_mpc_2j_")
    assert names[1].startswith("arm_mpc_quadrotor_2link_2j_")


@pytest.mark.skipif(c_compiler() is None, reason="no C compiler")
def test_a_tampered_or_shared_cache_is_never_loaded_from(default_robot, tmp_path):
    """A library whose bytes are not those recorded when it was built is built again (and
    the rebuilt one solves as the uncompiled problem); a cache folder that others can write is
    not loaded from, nor written to."""
    import os

    base = _base(TARGET)
    b = base.at(0.0)
    q0 = default_robot.ik(TARGET.p[0], base=(b.x, b.z, b.pitch), branch="positive")
    small = MpcSettings(horizon=3, integrator="midpoint", cache=str(tmp_path / "c"))
    first = ArmMpc(default_robot, TARGET, base, replace(small, codegen="on"))
    assert first.codegen_note.startswith("compiled"), first.codegen_note
    (lib,) = (tmp_path / "c" / "mpc").glob("*.so")
    assert (lib.parent / (lib.name + ".sha256")).is_file()
    with open(lib, "r+b") as fh:  # someone else's code in its place
        fh.seek(200)
        fh.write(b"\x00tampered")
    again = ArmMpc(default_robot, TARGET, base, replace(small, codegen="on"))
    assert again.codegen_note.startswith("compiled"), again.codegen_note  # built anew
    plain = ArmMpc(default_robot, TARGET, base, replace(small, codegen="off"))
    np.testing.assert_allclose(again.step(0.0, q0, np.zeros(2)),
                               plain.step(0.0, q0, np.zeros(2)), atol=1e-7)
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)
    mpc = ArmMpc(default_robot, TARGET, base, replace(small, codegen="on", cache=str(shared)))
    assert mpc.compiled and "not cached" in mpc.codegen_note, mpc.codegen_note
    assert not list(shared.rglob("*.so"))


def test_prune_cache_keeps_the_most_recently_used(tmp_path):
    for i, name in enumerate(("a", "b", "c", "d")):
        lib = tmp_path / f"arm_mpc_{name}.so"
        lib.write_bytes(b"")
        os.utime(lib, ns=(10**9 * (i + 1), 10**9 * (i + 1)))
    os.utime(tmp_path / "arm_mpc_a.so", ns=(10**10, 10**10))  # a used last
    (tmp_path / "other.so").write_bytes(b"")  # not ours: left alone
    gone = prune_cache(tmp_path, 2)
    assert sorted(p.name for p in gone) == ["arm_mpc_b.so", "arm_mpc_c.so"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arm_mpc_a.so", "arm_mpc_d.so",
                                                          "other.so"]


@pytest.mark.parametrize("variant", ["quadrotor_2link", "quadrotor_2link_below"])
def test_the_per_arm_size_problem_equals_the_per_variant_one(variant):
    """The arm's numbers as parameters give the same plans as the same numbers as constants
    (the arm above and below the body: other signs and offsets, one problem)."""
    robot = load_robot(variant)
    base = _base(TARGET, (0.0, -0.6) if variant == "quadrotor_2link" else (0.0, 0.6))
    b = base.at(0.0)
    q0 = robot.ik(TARGET.p[0], base=(b.x, b.z, b.pitch))
    plans = {}
    for library in ("per-arm-size", "per-variant"):
        mpc = ArmMpc(robot, TARGET, base, replace(OFF, horizon=8, library=library))
        plans[library] = [mpc.step(k * 0.05, q0 + 0.01 * k, np.zeros(2)) for k in range(3)]
        assert not mpc.stats.fallbacks
    np.testing.assert_allclose(plans["per-arm-size"], plans["per-variant"], atol=1e-7)


SHORT = """name = "short"
[target]
kind = "line"
points = [[0.6, 2.5], [0.9, 2.55]]
duration = 2.0
dt = 0.05
[region]
start = [0.6, 1.9]
"""


@pytest.mark.smoke
@pytest.mark.parametrize("extra", [["--base-mode", "prescribed"], [], ["--estimate"]])
def test_track_cli_runs_the_mpc(tmp_path, capsys, monkeypatch, extra):
    monkeypatch.setenv("UAVARM_MPC_CODEGEN", "off")
    sc = tmp_path / "short.toml"
    sc.write_text(SHORT)
    target = load_scenario(sc).build_target()
    csv = _base(target).to_csv(tmp_path / "base.csv")
    assert main(["track", str(sc), "--controller", "mpc", "--base-trajectory", str(csv),
                 "--json", "--quiet", *extra]) == 0
    f = json.loads(capsys.readouterr().out)
    assert f["arm_controller"] == "mpc" and f["completed"], f["events"]
    assert f["rmse_m"] < (0.02 if extra == ["--estimate"] else 0.002)
    c = f["controller"]
    assert c["fallbacks"] == 0 and c["step_median_ms"] > 0 and not c["compiled"]
    assert main(["track", str(sc), "--controller", "mpc", "--base-trajectory", str(csv),
                 "--quiet", *extra]) == 0
    assert "mpc: " in capsys.readouterr().out


# ------------------------------------------------------------------ arms of other lengths
@pytest.fixture(scope="module")
def robot3():
    return load_robot("quadrotor_3link")


def test_three_joints_inputs_and_start(robot3):
    base = _base(TARGET)
    arm = MpcArm(robot3, TARGET, base, replace(OFF, horizon=3), q_ref=np.zeros(3))
    b = base.at(0.0)
    np.testing.assert_allclose(robot3.ee_position(robot3.configuration(
        (b.x, b.z, b.pitch), arm.initial_arm)), TARGET.p[0], atol=1e-9)
    assert robot3.within_limits(arm.initial_arm)
    with pytest.raises(MpcError, match="q_arm must have 3"):
        arm.mpc.step(0.0, np.zeros(2), np.zeros(3))
    with pytest.raises(MpcError, match="q_ref must have 3"):
        MpcArm(robot3, TARGET, base, replace(OFF, horizon=3), q_ref=np.zeros(2))
    tau = arm.mpc.step(0.0, arm.initial_arm, np.zeros(3))
    assert tau.shape == (3,) and np.asarray(arm.mpc._plan_tau).shape == (3, 3)


# measured on 2 s: RMSE 1.7 um prescribed, 2.2 um free; iterations: median 5, at most 6
@pytest.mark.parametrize("mode", ["prescribed", "free"])
def test_three_joints_track_within_limits_and_few_iterations(robot3, mode):
    base = _base(TARGET)
    arm = MpcArm(robot3, TARGET, base, OFF)
    res = simulate(robot3, base, TARGET, arm, SimSettings(base_mode=mode), duration=2.0)
    assert res.completed and not arm.mpc.stats.fallbacks
    assert res.metrics.rmse_m <= 1e-5
    assert np.all(np.abs(res.tau_arm) <= robot3.arm_effort_limit + 1e-9)
    assert np.all(res.q[:, 3:] >= robot3.arm_lower - 1e-6)
    assert np.all(res.q[:, 3:] <= robot3.arm_upper + 1e-6)
    assert np.median(arm.mpc.stats.iterations) <= 6 and max(arm.mpc.stats.iterations) <= 10


def test_redundant_arm_without_the_self_motion_damping_drifts(robot3):
    """With a 2-joint arm's small velocity weight the 3-joint arm drifts along its self-motion
    and the solver needs more iterations; w_v_redundant keeps the posture (measured over 1.5 s:
    a joint moved by 1.17 rad against 0.016 rad, 12.3 iterations a step against 5.0)."""
    base = _base(TARGET)
    runs = {}
    for w in (MpcSettings.w_v, MpcSettings.w_v_redundant):
        arm = MpcArm(robot3, TARGET, base, replace(OFF, w_v_redundant=w))
        res = simulate(robot3, base, TARGET, arm, SimSettings(base_mode="prescribed"),
                       duration=1.5)
        assert res.completed
        runs[w] = (np.abs(res.q[-1, 3:] - res.q[0, 3:]).max(),
                   np.mean(arm.mpc.stats.iterations))
    (drift_small, it_small), (drift, it) = runs[MpcSettings.w_v], runs[MpcSettings.w_v_redundant]
    assert drift < 0.1 * drift_small and it < 0.6 * it_small, runs


def test_the_redundant_velocity_weight_leaves_two_joints_unchanged(default_robot):
    base = _base(TARGET)
    b = base.at(0.0)
    q0 = default_robot.ik(TARGET.p[0], base=(b.x, b.z, b.pitch), branch="positive")
    out = []
    for w in (MpcSettings.w_v_redundant, 5.0):
        mpc = ArmMpc(default_robot, TARGET, base, replace(OFF, horizon=5, w_v_redundant=w))
        out.append([mpc.step(k * 0.05, q0 + 0.01 * k, np.zeros(2)) for k in range(3)])
    np.testing.assert_array_equal(out[0], out[1])


@pytest.mark.parametrize("n", [1, 4])
def test_generated_arms_of_other_lengths_plan_within_limits(n):
    """Arms of 1 and 4 joints: the MPC builds and steps (a 1-joint arm cannot follow the
    moving target; a 4-joint one does on a prescribed base)."""
    robot = AerialManipulator.from_xml(to_urdf(VariantParameters().with_links(n)))
    base = _base(TARGET)
    b = base.at(0.0)
    pose = (b.x, b.z, b.pitch)
    mpc = ArmMpc(robot, TARGET, base, replace(OFF, horizon=4))
    q0 = robot.ik(TARGET.p[0], base=pose)
    tau = [mpc.step(k * 0.05, q0, np.zeros(n)) for k in range(2)]
    assert all(t.shape == (n,) for t in tau) and not mpc.stats.fallbacks
    assert np.all(np.abs(tau) <= robot.arm_effort_limit + 1e-12)


def test_track_cli_runs_the_mpc_on_the_three_joint_variant(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("UAVARM_MPC_CODEGEN", "off")
    sc = tmp_path / "short3.toml"
    sc.write_text('robot = "quadrotor_3link"\n' + SHORT)
    target = load_scenario(sc).build_target()
    csv = _base(target).to_csv(tmp_path / "base.csv")
    assert main(["track", str(sc), "--controller", "mpc", "--base-trajectory", str(csv),
                 "--json", "--quiet"]) == 0
    f = json.loads(capsys.readouterr().out)
    assert f["completed"] and len(f["max_abs_tau_Nm"]) == 3, f["events"]
    assert f["rmse_m"] < 1e-4 and f["controller"]["fallbacks"] == 0


def test_one_joint_arm_tracks_its_circle_on_a_free_base():
    """A 1-joint arm under a target it can reach (fixed in the body, 3 s of a cruise): measured
    RMSE 17 um, 4 iterations a step."""
    robot = AerialManipulator.from_xml(to_urdf(VariantParameters(
        link_lengths=(0.3, 0.2), link_masses=(0.2, 0.1)).with_links(1)))
    tw = np.linspace(0.0, 3.0, 61)
    base = BaseTrajectory.from_waypoints([0.0, 3.0], [[0.0, 1.5], [0.6, 1.6]],
                                         VehicleLimits(3.0, 30.0, 0.6, 2.0), check=False, dt=0.01)
    b = base.at(tw)
    p = np.array([robot.body_to_world((b.x[k], b.z[k], b.pitch[k]), robot.ee_in_body([0.3]))
                  for k in range(tw.size)])
    target = targets.Target(tw, p, np.gradient(p, tw, axis=0))
    arm = MpcArm(robot, target, base, OFF)
    res = simulate(robot, base, target, arm, SimSettings())
    assert res.completed and not arm.mpc.stats.fallbacks
    assert res.metrics.rmse_m <= 1e-4 and max(arm.mpc.stats.iterations) <= 6
