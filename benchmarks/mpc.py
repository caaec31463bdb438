"""The arm MPC against a straightforward CasADi Opti + IPOPT formulation of the same problem,
on the 2-joint default variant and the 3-joint variant in one run.

All run the same closed loop: the arm on a prescribed base flying under the default scenario's
ridge target, simulated on the full Pinocchio model at 1 kHz (``uavarm.sim``), for
``--seconds`` of the target. Ours runs compiled (C code generation, when a compiler exists) and
on CasADi's SX virtual machine (``codegen="off"``), in the forward and the inverse formulation,
and once more compiled on the free base (the thrusts move it; the MPC predicts it from the told
state). The reference solves the same problem (same settings, same robot) from a cold start
with IPOPT on MX. Printed as JSON, per robot: per-step wall time (median and p95, Python
included), the process's CPU time per step (steadier than the wall time when other processes
share the machine), time inside the solver, iterations, the tracking RMSE, and the speed-up
over that robot's reference measured in this run; then the ratios of the 3-joint figures to
the 2-joint ones (this machine's speed varies between runs: compare within one run).

    uv run python benchmarks/mpc.py [--seconds 3] [--robots quadrotor_2link quadrotor_3link]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from planners.trajectory import BaseTrajectory, VehicleLimits
from uavarm.control.mpc import MpcArm, MpcSettings, reference_opti_ipopt
from uavarm.metrics import rmse
from uavarm.robots import load_robot
from uavarm.scenario import load_scenario
from uavarm.sim import SimSettings, simulate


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


RUNS = (  # name, settings, base mode
    ("ours forward (fatrop, compiled)", MpcSettings(), "prescribed"),
    ("ours forward (fatrop, SX VM)", MpcSettings(codegen="off"), "prescribed"),
    ("ours inverse (fatrop, compiled)", MpcSettings(formulation="inverse"), "prescribed"),
    ("ours inverse (fatrop, SX VM)", MpcSettings(codegen="off", formulation="inverse"),
     "prescribed"),
    ("ours forward (fatrop, compiled), free base", MpcSettings(), "free"),
    ("reference Opti+IPOPT forward", MpcSettings(), "prescribed"),
)
REFERENCE = RUNS[-1][0]


def bench_run(robot, target, base, settings: MpcSettings, mode: str, reference: bool,
              seconds: float) -> dict:
    """One closed loop of ``seconds``: its figures (JSON-ready)."""
    began = time.perf_counter()
    arm = _Reference(robot, target, base, settings) if reference else \
        MpcArm(robot, target, base, settings)
    setup = time.perf_counter() - began
    # the start of MpcArm (2 joints: the positive elbow; others: the IK nearest the straight
    # arm), for the reference too
    b = base.at(0.0)
    pose = (b.x, b.z, b.pitch)
    arm.initial_arm = robot.ik(target.p[0], base=pose, branch="positive") \
        if robot.n_arm == 2 else robot.ik(target.p[0], base=pose)
    res = simulate(robot, base, target, arm, SimSettings(base_mode=mode), duration=seconds)
    ok = np.isfinite(res.arm_ee[:, 0])
    row = {"base_mode": mode, "setup_s": setup,
           "rmse_m": rmse(res.arm_ee[ok], res.arm_target[ok]), "completed": res.completed}
    if reference:
        wall = np.array(arm.wall[1:])
    else:
        row["compiled"] = arm.mpc.compiled
        row["codegen"] = arm.mpc.codegen_note
        st = arm.mpc.stats
        wall = np.array(st.wall_s[1:])
        row["cpu_median_ms"] = float(np.median(st.cpu_s[1:]) * 1e3)
        row["solver_median_ms"] = float(np.median(st.solver_s[1:]) * 1e3)
        row["iterations_median"] = float(np.median(st.iterations[1:]))
        row["iterations_max"] = int(np.max(st.iterations[1:]))
        row["fallbacks"] = len(st.fallbacks)
    row["step_median_ms"] = float(np.median(wall) * 1e3)
    row["step_p95_ms"] = float(np.percentile(wall, 95) * 1e3)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--robots", nargs="+", default=["quadrotor_2link", "quadrotor_3link"],
                    help="variants (names or URDF paths); the ratios compare the first two")
    args = ap.parse_args()
    sc = load_scenario()
    target = sc.build_target()
    tw = np.linspace(target.t[0], target.t[-1], 6)
    base = BaseTrajectory.from_waypoints(tw, target.position_at(tw) + (0.0, -0.6),
                                         VehicleLimits(2.0, 30.0, 0.6, 2.0), check=False,
                                         v_start=target.v[0], v_end=target.v[-1])
    d = MpcSettings()
    out = {"seconds": args.seconds, "horizon": d.horizon, "dt_s": d.dt,
           "integrator": d.integrator, "tol": d.tol, "w_dtau": d.w_dtau, "w_v": d.w_v,
           "w_v_redundant": d.w_v_redundant, "robots": {}}
    robots = {spec: load_robot(spec) for spec in args.robots}
    for spec, robot in robots.items():
        out["robots"][spec] = {"n_arm": robot.n_arm, "runs": {}}
    # each run on every robot in turn, so that a change of the machine's load between runs
    # touches the robots alike
    for name, settings, mode in RUNS:
        for spec, robot in robots.items():
            out["robots"][spec]["runs"][name] = bench_run(
                robot, target, base, settings, mode, name == REFERENCE, args.seconds)
    for spec in robots:  # the speed-up over the robot's own reference
        runs = out["robots"][spec]["runs"]
        ref = runs[REFERENCE]["step_median_ms"]
        for row in runs.values():
            row["speedup_vs_reference"] = ref / row["step_median_ms"]
    if len(args.robots) >= 2:  # the second robot's figures over the first's, same run
        a, b = (out["robots"][r]["runs"] for r in args.robots[:2])
        out["ratios"] = {
            "robots": f"{args.robots[1]} / {args.robots[0]}",
            **{name: {"step_median": b[name]["step_median_ms"] / a[name]["step_median_ms"],
                      **({"cpu_median": b[name]["cpu_median_ms"] / a[name]["cpu_median_ms"]}
                         if "cpu_median_ms" in a[name] else {}),
                      "rmse": b[name]["rmse_m"] / a[name]["rmse_m"]}
               for name in a}}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
