"""Fly a published aerial manipulator with the MPC: example-robot-data's Borinot (a quadrotor
with a 2-joint arm below it), planned and flown on the task of ``borinot.toml``.

    uv run python examples/fly_published_urdf.py            # the whole 10 s task
    uv run python examples/fly_published_urdf.py --quick    # its first 2 s
"""

import argparse
from pathlib import Path

from uavarm.loop import build_arm_controller, run_closed_loop
from uavarm.planning import plan_scenario
from uavarm.scenario import load_scenario

parser = argparse.ArgumentParser(description="Fly Borinot with the MPC.")
parser.add_argument("--quick", action="store_true", help="fly the first 2 s of the task")
args = parser.parse_args()

scenario = load_scenario(Path(__file__).with_name("borinot.toml"))
robot = scenario.load_robot()  # the URDF, with the [uav] thrust the file lacks
print(f"{robot.name}: {robot.n_arm} arm joints, {robot.total_mass:.2f} kg")

plan = plan_scenario(scenario, robot)  # feasible region, then OMPL in space and time
print(f"plan: {plan.result.length:.2f} m, smallest time to collision {plan.ttc().min():.2f} s")

target = scenario.build_target()
mpc, _ = build_arm_controller("mpc", robot, target, plan.trajectory, scenario, scenario.seed)
sim = run_closed_loop(scenario, plan.trajectory, mpc, seed=scenario.seed, robot=robot,
                      duration=2.0 if args.quick else None)
f = sim.figures()
print(f"MPC on the free base: EE RMSE {1000 * f['rmse_m']:.2f} mm, accuracy "
      f"{f['accuracy_pct']:.2f} %, {'completed' if f['completed'] else 'stopped early'}")
