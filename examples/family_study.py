"""A family study: generated variants of the default robot (arm masses x 0.5 and x 2) compared
with the Q-learner, the MPC and the baseline on the default task, as ``uavarm compare
--family`` does, with one table row per variant and controller.

    uv run python examples/family_study.py           # the whole task
    uv run python examples/family_study.py --quick   # 1500 episodes, 3 s runs
"""

import argparse
import tempfile
from pathlib import Path

from uavarm.experiments import CompareCell, run_compare_cells
from uavarm.scenario import load_scenario
from uavarm.studies.family import family_table, format_family, load_family

parser = argparse.ArgumentParser(description="Compare arm-mass variants of the default robot.")
parser.add_argument("--quick", action="store_true", help="1500 episodes and 3 s runs")
args = parser.parse_args()

with tempfile.TemporaryDirectory() as tmp:
    spec_file = Path(tmp) / "masses.toml"  # a family of your own: the grid of its parameters
    spec_file.write_text('conditions = ["free"]\n[grid]\nmass_scale = [0.5, 2.0]\n')
    spec = load_family(spec_file)
scenario = load_scenario("default")
members = spec.members()
cells = [CompareCell(scenario, m.name, scenario.seed, 1500 if args.quick else None,
                     3.0 if args.quick else None, urdf_text=m.urdf_text,
                     conditions=spec.conditions) for m in members]
results = run_compare_cells(cells, kind="family")  # in this process; workers=2 for two
print(format_family(spec, family_table(spec, members, results)))
