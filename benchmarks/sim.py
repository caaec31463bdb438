"""Real-time factor of the closed loop: 10 s at 1 kHz physics with every controller running.

Prints JSON. The reference, measured in the same run, is the bare physics: 10k steps of
Pinocchio's ABA plus ``pinocchio.integrate`` in a Python loop (the floor any Python simulation of
this model pays); the closed loop adds the base controller and OSQP allocation (200 Hz), the EKF
(100 Hz, with the gyroscope and the full-body process model) and the arm controller (20 Hz).
Each figure is the best of ``--repeat`` runs (the VM's speed varies between runs). The base
trajectory is the default scenario's plan.

    uv run python benchmarks/sim.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import pinocchio as pin

from planners.trajectory import BaseTrajectory
from uavarm.control.arm import ComputedTorqueArm, QPolicyArm
from uavarm.disturbance import Disturbance
from uavarm.scenario import load_scenario
from uavarm.sim import SimSettings, check_base_trajectory, simulate


def bare_physics(robot, steps: int, h: float) -> float:
    model, data = robot.model, robot.model.createData()
    q = robot.configuration((0.0, 1.5, 0.0), (0.2, 0.4))
    v = np.zeros(robot.nv)
    tau = np.zeros(robot.nv)
    tau[1] = robot.total_mass * 9.81
    began = time.perf_counter()
    for _ in range(steps):
        a = pin.aba(model, data, q, v, tau)
        v = v + h * a
        q = pin.integrate(model, q, h * v)
    return time.perf_counter() - began


def planned_base(scenario, robot) -> BaseTrajectory:
    """The default scenario's planned base trajectory (OMPL in this process, about 1.5 s)."""
    from uavarm.planning import plan_scenario

    return plan_scenario(scenario, robot).trajectory


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    sc = load_scenario(None)
    robot = sc.load_robot()
    target = sc.build_target()
    base = planned_base(sc, robot)
    check_base_trajectory(robot, target, base)
    settings = SimSettings()
    steps = int(round(target.duration * settings.physics_rate))
    ref = min(bare_physics(robot, steps, 1.0 / settings.physics_rate) for _ in range(args.repeat))
    dist = Disturbance(position_noise=0.01, attitude_noise=0.005, gyro_noise=0.01,
                       use_estimate=True)
    out = {"simulated_s": target.duration, "physics_steps": steps,
           "bare_physics_s": ref, "bare_physics_rtf": target.duration / ref, "runs": {}}

    from uavarm.control.arm import train_rl_controller

    began = time.perf_counter()
    rl, _report = train_rl_controller(robot, target, base, sc.learning, 0, episodes=2000)
    out["rl_training_s"] = time.perf_counter() - began
    cases = {
        "baseline_compensated_ekf": (lambda: ComputedTorqueArm(robot, target, base),
                                     "compensated", dist),
        "baseline_reactive_ekf": (lambda: ComputedTorqueArm(robot, target, base),
                                  "reactive", dist),
        "rl_compensated_ekf": (lambda: QPolicyArm(robot, rl.mdp, rl.policy, base),
                               "compensated", dist),
        "baseline_compensated_truth": (lambda: ComputedTorqueArm(robot, target, base),
                                       "compensated", Disturbance()),
        "baseline_compensated_ukf": (lambda: ComputedTorqueArm(robot, target, base),
                                     "compensated",
                                     Disturbance(position_noise=0.01, attitude_noise=0.005,
                                                 gyro_noise=0.01, use_estimate=True,
                                                 estimator="ukf")),
    }
    for name, (make, mode, d) in cases.items():
        best = None
        for _ in range(args.repeat):
            r = simulate(robot, base, target, make(), settings, d, base_control=mode)
            if best is None or r.wall_seconds < best.wall_seconds:
                best = r
        out["runs"][name] = {
            "completed": best.completed, "wall_s": best.wall_seconds,
            "real_time_factor": best.real_time_factor,
            "slowdown_vs_bare_physics": best.wall_seconds / ref,
            "qp_solve_mean_us": 1e6 * best.qp["qp_solve_mean_s"],
            "qp_solve_max_us": 1e6 * best.qp["qp_solve_max_s"],
            "qp_wall_mean_us": 1e6 * best.qp["qp_wall_mean_s"],
            "qp_iterations_mean": best.qp["qp_iterations_mean"],
            "rmse_m": best.metrics.rmse_m, "max_base_deviation_m": best.max_base_deviation_m,
            "estimation_rmse_m": best.estimation_rmse_m}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
