"""The arm MPC against a straightforward CasADi Opti + IPOPT formulation of the same problem:
cases where the limits bind, the real-time iteration beside the converged mode, the cost of one
compiled solver per arm size, and the 2-joint default variant beside the 3-joint one, in one run.

All run the same closed loop, simulated on the full Pinocchio model at 1 kHz (``uavarm.sim``),
for ``--seconds``. The reference solves the same problem (same settings, same robot) from a
cold start with IPOPT on MX, in the same run.

``cases``: each case runs the converged mode as the issue measured it (Fatrop alone, one
library per robot: "today"), the converged mode (the default: the Gauss-Newton SQP on HPIPM,
IPOPT resolving the steps where it does not converge), the SQP alone (``resolve=False``: the
local solution its own iterations reach), Fatrop with the resolve, the real-time iteration
(``mode="rti"``: HPIPM, the default; ``auto``: qrqp, OSQP where a bound binds) and the
reference; ``rti_goal`` says per case whether each RTI run's RMSE is within 10 % of the
converged mode's, and gives its ratio to the SQP alone's:

* ``default``: the default variant under the default scenario's ridge, on a prescribed base;
* ``heavy arm x2``: the arm's masses and inertias doubled, on a fast swing of the target from
  above the shoulder to 90 degrees either side (a quarter of the swing every second), over a
  hovering base: the torque limits bind;
* ``swing to the shoulder limit``: the nominal arm on that swing, which the shoulder cannot
  follow within its 1.4 rad limit: the joint limit binds;
* ``free base, pose filter``: a slower swing (60 degrees, 8 s) on the free base, the arm
  controller told the pose filter's estimate (noisy position and attitude measurements); the
  faster swing pitches the base past its limit.

Per run: the share of steps whose plan holds a bound active (any, torque, joint: a torque within
1e-3 N m of its limit, a joint within 1 mrad of its limit, anywhere in the plan), per-step wall
time (median, p95; Python included), the process's CPU time per step, iterations (the SQP's and
the RTI's: one QP each), fallbacks, resolves (SQP or Fatrop steps IPOPT solved), the tracking
RMSE, the RMSE of the EE path against the reference's EE path, and the ratios of the median step
to the reference's and to today's converged step, both measured in this run. Each run is a
child process whose standard output goes to standard error, so the script's standard output is
its JSON alone.

``interleaved``: the step-time ratios of the variants that differ only in speed, measured on
the same inputs of the default case one step after the other (each variant keeps its own warm
start), so that a change of the machine's load touches them alike: each against today's
converged step, and the per-arm-size libraries against the per-variant ones (the cost of one
compiled solver for every variant).

``robots``: the earlier runs (forward and inverse formulation, compiled and on the SX virtual
machine, free base) on the 2- and the 3-joint variant, and the ratios of their figures; their
sequential step times move with the machine's load, so each robot's ``interleaved`` gives the
prescribed-base runs' step times again, replayed one step after the other.

    uv run python benchmarks/mpc.py [--seconds 3] [--robots quadrotor_2link quadrotor_3link]
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import time

import numpy as np

from planners.trajectory import BaseTrajectory, VehicleLimits
from uavarm import targets
from uavarm.control.mpc import MpcArm, MpcSettings, reference_opti_ipopt
from uavarm.disturbance import Disturbance, scale_arm_mass
from uavarm.metrics import rmse
from uavarm.robots import load_robot
from uavarm.scenario import load_scenario
from uavarm.sim import SimSettings, simulate

LIMITS = VehicleLimits(2.0, 30.0, 0.6, 2.0)
HOVER = (1.2, 1.8)  # [m] the base of the swing cases


class _Reference:
    name = "reference"

    def __init__(self, robot, target, base, settings):
        self.step_fn = reference_opti_ipopt(robot, target, base, settings)
        self.wall = []

    def reset(self):
        pass

    def step(self, t, q_arm, v_arm, base):
        began = time.perf_counter()
        tau = self.step_fn(t, q_arm, v_arm, base)
        self.wall.append(time.perf_counter() - began)
        return tau


class _Recorder:
    """An arm controller that records the inputs of every step (for the interleaved replay)."""

    def __init__(self, inner):
        self.inner, self.name, self.inputs = inner, inner.name, []
        self.initial_arm = inner.initial_arm

    def reset(self):
        self.inner.reset()

    def step(self, t, q_arm, v_arm, base):
        self.inputs.append((t, np.array(q_arm), np.array(v_arm), np.array(base)))
        return self.inner.step(t, q_arm, v_arm, base)


RUNS = (  # name, settings, base mode
    ("ours forward (sqp, compiled)", MpcSettings(), "prescribed"),
    ("ours forward (sqp, SX VM)", MpcSettings(codegen="off"), "prescribed"),
    ("ours inverse (sqp, compiled)", MpcSettings(formulation="inverse"), "prescribed"),
    ("ours inverse (sqp, SX VM)", MpcSettings(codegen="off", formulation="inverse"),
     "prescribed"),
    ("ours forward (sqp, compiled), free base", MpcSettings(), "free"),
    ("reference Opti+IPOPT forward", MpcSettings(), "prescribed"),
)
REFERENCE = RUNS[-1][0]

# the converged mode as the issue measured it: Fatrop, one library per robot
TODAY = "converged, Fatrop, per-variant library"
TODAY_SETTINGS = MpcSettings(solver="fatrop", library="per-variant", resolve=False)
MODES = (  # name, settings (None: the reference)
    (TODAY, TODAY_SETTINGS),
    ("converged", MpcSettings()),  # the Gauss-Newton SQP on HPIPM, IPOPT's resolve
    # the SQP without the resolve: the local solution its own iterations reach
    ("converged, SQP alone", MpcSettings(resolve=False)),
    ("converged, Fatrop", MpcSettings(solver="fatrop")),  # with IPOPT's resolve
    ("rti", MpcSettings(mode="rti")),  # HPIPM
    ("rti, auto", MpcSettings(mode="rti", qp_solver="auto")),  # qrqp, OSQP where bounds bind
    ("reference Opti+IPOPT", None),
)
INTERLEAVED = (  # the variants of the interleaved step times (the first: the denominator)
    (TODAY, TODAY_SETTINGS),
    ("converged", MpcSettings()),
    ("converged, per-variant library", MpcSettings(library="per-variant")),
    ("converged, Fatrop", MpcSettings(solver="fatrop")),
    ("rti", MpcSettings(mode="rti")),
    ("rti, per-variant library", MpcSettings(mode="rti", library="per-variant")),
    ("rti, auto", MpcSettings(mode="rti", qp_solver="auto")),
    ("rti, qrqp", MpcSettings(mode="rti", qp_solver="qrqp")),
)
RTI_GOAL = 1.1  # the RTI's RMSE within 10 % of the converged mode's
CASES = (  # name, arm mass factor, target (ridge | swing: (deg, s)), base mode, pose filter
    ("default", 1.0, "ridge", "prescribed", False),
    ("heavy arm x2", 2.0, (90.0, 4.0), "prescribed", False),
    ("swing to the shoulder limit", 1.0, (90.0, 4.0), "prescribed", False),
    # the 90-degree swing in 4 s (or 8 s) pitches the free base past its 0.6 rad limit
    ("free base, pose filter", 1.0, (60.0, 8.0), "free", True),
)
FILTER = Disturbance(position_noise=0.01, attitude_noise=0.005, use_estimate=True)


def ridge_task():
    """The default scenario's target and a base 0.6 m below it."""
    target = load_scenario().build_target()
    tw = np.linspace(target.t[0], target.t[-1], 6)
    base = BaseTrajectory.from_waypoints(tw, target.position_at(tw) + (0.0, -0.6), LIMITS,
                                         check=False, v_start=target.v[0], v_end=target.v[-1])
    return target, base


def swing_task(robot, deg: float = 90.0, seconds: float = 4.0):
    """A target swung on a 0.8 m circle about the shoulder, from above it to ``deg`` either
    side and back (up, one side, up, the other side, up in ``seconds``), over a hovering
    base."""
    shoulder = np.array(HOVER) + (0.0, robot.model.jointPlacements[
        robot.arm_joint_ids[0]].translation[2])

    def at(deg):
        a = math.radians(deg)
        return shoulder + 0.8 * np.array([math.sin(a), math.cos(a)])

    target = targets.polyline([at(0), at(-deg), at(0), at(deg), at(0)], seconds, 0.05)
    tw = np.linspace(0.0, seconds, 6)
    base = BaseTrajectory.from_waypoints(tw, np.tile(HOVER, (6, 1)), LIMITS, check=False)
    return target, base


def _start(arm, robot, target, base):
    """The start of MpcArm (2 joints: the positive elbow; others: the IK nearest the straight
    arm), for the reference too."""
    b = base.at(float(target.t[0]))
    pose = (b.x, b.z, b.pitch)
    arm.initial_arm = robot.ik(target.p[0], base=pose, branch="positive") \
        if robot.n_arm == 2 else robot.ik(target.p[0], base=pose)


def _shares(counts) -> dict:
    a = np.asarray(counts, dtype=int).reshape(-1, 2)
    return {"active_share": float(np.mean(a.sum(axis=1) > 0)),
            "active_torque_share": float(np.mean(a[:, 0] > 0)),
            "active_joint_share": float(np.mean(a[:, 1] > 0))}


def bench_run(robot, target, base, settings: MpcSettings, mode: str, reference: bool,
              seconds: float, disturbance: Disturbance | None = None,
              sim: SimSettings | None = None, ready=None) -> tuple[dict, np.ndarray]:
    """One closed loop of ``seconds``: its figures (JSON-ready) and the EE path. ``ready()``
    is called once the controller is built (compiled), before the loop."""
    began = time.perf_counter()
    arm = _Reference(robot, target, base, settings) if reference else \
        MpcArm(robot, target, base, settings)
    setup = time.perf_counter() - began
    if ready is not None:
        ready()
    _start(arm, robot, target, base)
    sim = sim or SimSettings(base_mode=mode)
    res = simulate(robot, base, target, arm, sim, disturbance, duration=seconds)
    ok = np.isfinite(res.arm_ee[:, 0])
    row = {"base_mode": mode, "setup_s": setup,
           "rmse_m": rmse(res.arm_ee[ok], res.arm_target[ok]), "completed": res.completed,
           **({"stopped": f"{res.events[0].kind} at {res.events[0].t:.2f} s: "
                          f"{res.events[0].detail}"} if res.events else {})}
    if reference:
        wall = np.array(arm.wall[1:])
        row.update(_shares(arm.step_fn.active))
    else:
        row["compiled"] = arm.mpc.compiled
        row["codegen"] = arm.mpc.codegen_note
        st = arm.mpc.stats
        wall = np.array(st.wall_s[1:])
        row.update(_shares(list(zip(st.active_torque, st.active_joint, strict=True))))
        row["cpu_median_ms"] = float(np.median(st.cpu_s[1:]) * 1e3)
        row["solver_median_ms"] = float(np.median(st.solver_s[1:]) * 1e3)
        row["iterations_median"] = float(np.median(st.iterations[1:]))
        row["iterations_max"] = int(np.max(st.iterations[1:]))
        row["fallbacks"] = len(st.fallbacks)
        row["rescued"] = len(st.rescued)
        row["resolved"] = len(st.resolved)
        row["relaxed"] = len(st.relaxed)
        row["qp_retries"] = len(st.qp_retries)
    row["step_median_ms"] = float(np.median(wall) * 1e3)
    row["step_p95_ms"] = float(np.percentile(wall, 95) * 1e3)
    return row, res.arm_ee


RUN_TIMEOUT_S = 120.0  # a run that has not returned by then is reported as hung
SETUP_TIMEOUT_S = 1200.0  # building the controller (a first compile) may take this long


def _guarded(fn, *args):
    """``fn(*args, ready=...)`` in a forked process: its result, or None when the run has not
    returned within RUN_TIMEOUT_S of the controller being built (Fatrop, CasADi 3.8.2, was
    seen not to return from some solves of the swing cases). The child's standard output
    goes to its standard error, so that what solvers print there (OSQP prints its errors)
    leaves this script's JSON alone."""
    ctx = multiprocessing.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)

    def child():
        os.dup2(2, 1)
        send.send(fn(*args, ready=lambda: send.send("ready")))

    proc = ctx.Process(target=child)
    proc.start()
    out = None
    try:
        if recv.poll(SETUP_TIMEOUT_S) and recv.recv() == "ready" and recv.poll(RUN_TIMEOUT_S):
            out = recv.recv()
    except EOFError:  # the process ended without a result
        out = None
    if proc.is_alive():
        proc.kill()
    proc.join()
    return out


def run_cases(seconds: float) -> dict:
    """Every case in every mode (module docstring)."""
    nominal = load_robot("quadrotor_2link")
    out = {}
    for case, factor, kind, mode, pose_filter in CASES:
        robot = scale_arm_mass(nominal, factor)
        target, base = ridge_task() if kind == "ridge" else swing_task(robot, *kind)
        # the swing leaves the arm's limited reach: the run goes on past the reach and
        # joint-limit events (the plant may cross a limit between knots; see the report)
        sim = SimSettings(base_mode=mode, reach_tolerance=math.inf, joint_tolerance=math.inf)
        runs, paths = {}, {}
        for name, settings in MODES:
            got = _guarded(bench_run, robot, target, base, settings or MpcSettings(), mode,
                           settings is None, seconds, FILTER if pose_filter else None, sim)
            if got is None:
                runs[name] = {"hung": f"no result within {RUN_TIMEOUT_S:g} s"}
                continue
            runs[name], paths[name] = got
        ref_name = MODES[-1][0]
        for name, row in runs.items():
            if name not in paths:
                continue
            if ref_name in paths:
                m = min(len(paths[name]), len(paths[ref_name]))
                a, b = paths[name][:m], paths[ref_name][:m]
                ok = np.isfinite(a[:, 0]) & np.isfinite(b[:, 0])
                row["rmse_vs_reference_m"] = rmse(a[ok], b[ok])
                row["step_vs_reference"] = (row["step_median_ms"]
                                            / runs[ref_name]["step_median_ms"])
            if TODAY in paths:
                row["step_vs_today_converged"] = (row["step_median_ms"]
                                                  / runs[TODAY]["step_median_ms"])
            if "rmse_m" in runs["converged"]:
                row["rmse_vs_converged"] = row["rmse_m"] / runs["converged"]["rmse_m"]
        conv = runs["converged"].get("rmse_m")
        alone = runs["converged, SQP alone"].get("rmse_m")
        goal = {name: (f"within {RTI_GOAL - 1:.0%} of the converged mode's RMSE"
                       if runs[name]["rmse_m"] <= RTI_GOAL * conv else
                       f"NOT within {RTI_GOAL - 1:.0%}: {runs[name]['rmse_m'] / conv:.2f}x "
                       f"the converged mode's RMSE")
                + (f"; {runs[name]['rmse_m'] / alone:.2f}x the SQP alone's"
                   if alone else "")
                for name in runs if name.startswith("rti") and "rmse_m" in runs[name]
                and conv is not None}
        out[case] = {"arm_mass_factor": factor, "rti_goal": goal,
                     "target": kind if kind == "ridge" else f"swing {kind[0]:g} deg, {kind[1]:g} s",
                     "base_mode": mode,
                     "pose_filter": pose_filter, "runs": runs}
    return out


def interleaved(seconds: float) -> dict:
    """Step times of today's converged mode, the per-arm-size library and the RTI on the same
    inputs (those of today's closed loop on the default case), one step after the other."""
    robot = load_robot("quadrotor_2link")
    target, base = ridge_task()
    variants = dict(INTERLEAVED)
    rec = _Recorder(MpcArm(robot, target, base, variants[TODAY]))
    simulate(robot, base, target, rec, SimSettings(base_mode="prescribed"), duration=seconds)
    arms = {name: MpcArm(robot, target, base, s) for name, s in variants.items()}
    names = list(arms)
    for k, (t, q, v, b) in enumerate(rec.inputs):
        for name in names[k % len(names):] + names[:k % len(names)]:  # rotate the order
            arms[name].step(t, q, v, b)
    wall = {name: np.array(a.mpc.stats.wall_s[1:]) for name, a in arms.items()}
    cpu = {name: np.array(a.mpc.stats.cpu_s[1:]) for name, a in arms.items()}
    out = {"steps": len(rec.inputs), "medians_ms": {n: float(np.median(w) * 1e3)
                                                     for n, w in wall.items()}}

    def ratio(a, b):
        return {"median_of_step_ratios_wall": float(np.median(wall[a] / wall[b])),
                "ratio_of_medians_wall": float(np.median(wall[a]) / np.median(wall[b])),
                "ratio_of_medians_cpu": float(np.median(cpu[a]) / np.median(cpu[b]))}

    for name in names[1:]:
        out[f"{name} / today's converged"] = ratio(name, TODAY)
    for mode in ("converged", "rti"):  # the cost of one compiled solver per arm size
        out[f"{mode}: per-arm-size / per-variant library"] = ratio(
            mode, f"{mode}, per-variant library")
    return out


def interleaved_robot(robot, target, base, seconds: float) -> dict:
    """The prescribed-base runs of ``RUNS`` on one robot, replayed on the inputs of the first
    one's closed loop one step after the other (the order rotated each step), so that the
    machine's load touches them alike: median step [ms] and the reference's over each."""
    first = RUNS[0][1]
    rec = _Recorder(MpcArm(robot, target, base, first))
    simulate(robot, base, target, rec, SimSettings(base_mode="prescribed"), duration=seconds)
    arms = {name: (_Reference(robot, target, base, settings) if name == REFERENCE else
                   MpcArm(robot, target, base, settings))
            for name, settings, mode in RUNS if mode == "prescribed"}
    names = list(arms)
    for k, (t, q, v, b) in enumerate(rec.inputs):
        for name in names[k % len(names):] + names[:k % len(names)]:
            arms[name].step(t, q, v, b)
    wall = {name: np.array(arm.wall[1:] if name == REFERENCE else arm.mpc.stats.wall_s[1:])
            for name, arm in arms.items()}
    med = {name: float(np.median(w) * 1e3) for name, w in wall.items()}
    return {"steps": len(rec.inputs), "medians_ms": med,
            "speedup_vs_reference": {name: med[REFERENCE] / m for name, m in med.items()}}


def run_robots(specs: list[str], seconds: float) -> dict:
    target, base = ridge_task()
    out: dict = {"robots": {}}
    robots = {spec: load_robot(spec) for spec in specs}
    for spec, robot in robots.items():
        out["robots"][spec] = {"n_arm": robot.n_arm, "runs": {}}
    # each run on every robot in turn, so that a change of the machine's load between runs
    # touches the robots alike
    for name, settings, mode in RUNS:
        for spec, robot in robots.items():
            out["robots"][spec]["runs"][name] = bench_run(
                robot, target, base, settings, mode, name == REFERENCE, seconds)[0]
    for spec in robots:  # the speed-up over the robot's own reference
        runs = out["robots"][spec]["runs"]
        ref = runs[REFERENCE]["step_median_ms"]
        for row in runs.values():
            row["speedup_vs_reference"] = ref / row["step_median_ms"]
    for spec, robot in robots.items():  # the step times again, interleaved
        out["robots"][spec]["interleaved"] = interleaved_robot(robot, target, base, seconds)
    if len(specs) >= 2:  # the second robot's figures over the first's, same run
        a, b = (out["robots"][r]["runs"] for r in specs[:2])
        out["ratios"] = {
            "robots": f"{specs[1]} / {specs[0]}",
            **{name: {"step_median": b[name]["step_median_ms"] / a[name]["step_median_ms"],
                      **({"cpu_median": b[name]["cpu_median_ms"] / a[name]["cpu_median_ms"]}
                         if "cpu_median_ms" in a[name] else {}),
                      "rmse": b[name]["rmse_m"] / a[name]["rmse_m"]}
               for name in a}}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--robots", nargs="*", default=["quadrotor_2link", "quadrotor_3link"],
                    help="variants (names or URDF paths) of the earlier runs; the ratios "
                         "compare the first two; none: skip them")
    args = ap.parse_args()
    d = MpcSettings()
    out = {"seconds": args.seconds, "horizon": d.horizon, "dt_s": d.dt,
           "integrator": d.integrator, "tol": d.tol, "w_dtau": d.w_dtau, "w_v": d.w_v,
           "w_v_redundant": d.w_v_redundant, "qp_solver": d.qp_solver,
           "cases": run_cases(args.seconds), "interleaved": interleaved(args.seconds)}
    if args.robots:
        out.update(run_robots(args.robots, args.seconds))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
