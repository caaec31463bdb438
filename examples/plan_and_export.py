"""Plan the default task and export the base path as missions a flight stack flies: a
QGroundControl ``.plan`` and a MAVLink waypoint list, georeferenced at a home you choose.

    uv run python examples/plan_and_export.py --out runs/mission
"""

import argparse
from pathlib import Path

from planners.export import GeoReference, write_qgc_plan, write_waypoints
from uavarm.planning import plan_scenario
from uavarm.scenario import load_scenario

parser = argparse.ArgumentParser(description="Plan the default task and export its missions.")
parser.add_argument("--out", default="runs/mission", help="output folder (runs/mission)")
parser.add_argument("--quick", action="store_true", help="(the plan is quick already)")
args = parser.parse_args()

scenario = load_scenario("default")
plan = plan_scenario(scenario)
r = plan.result
print(f"{r.algorithm} (seed {r.seed}): {r.t.size} waypoints, {r.length:.2f} m in "
      f"{r.t[-1] - r.t[0]:.1f} s, smallest TTC {plan.ttc().min():.2f} s along the trajectory, "
      f"clearance {r.min_clearance:.3f} m")

out = Path(args.out)
out.mkdir(parents=True, exist_ok=True)
home = GeoReference(latitude_deg=47.397742, longitude_deg=8.545594, altitude_m=488.0,
                    heading_deg=90.0)  # +x points east
plan.trajectory.to_csv(out / "trajectory.csv")
write_qgc_plan(plan.trajectory, out / "mission.plan", home)
write_waypoints(plan.trajectory, out / "mission.waypoints", home)
print(f"wrote {out}/trajectory.csv, mission.plan and mission.waypoints")
