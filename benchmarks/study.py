"""One study on both backends in one run: the 32-variant family ``arms`` (4 arm lengths x 4 arm
mass scales x 2 mounts) on the local process pool and on a Ray instance started here, with the
same number of workers, and Ray's overhead per cell.

Each cell plans its variant with OMPL (``replan``: no cached plan helps either backend), trains
the table and flies the table, the MPC and the baseline on the prescribed and the free base with
the quick settings (1500 episodes, 3 s runs), as ``uavarm compare --family arms --quick
--replan``. Figures:

* ``local`` / ``ray``: wall time [s] of the whole study (Ray's includes starting and stopping
  its instance) and cells per second, per round; ``--rounds 2`` (the default) runs local then
  Ray, then Ray then local, so that a change of the machine's load during the run shows as a
  difference between the rounds; ``ray_vs_local_throughput``: the ratio of their throughputs
  per round and their geometric mean (goal: >= 0.9 here);
* ``ray_overhead``: Ray's start-up and shut-down [s], and its cost per cell [ms]: a study of
  ``--noop`` cells that return at once, on a running instance, divided by their number;
* ``cell``: what one cell costs on one core [s] (local wall x workers / cells), the pickled size
  of what is shipped to a worker and the JSON size of what comes back [bytes];
* ``same_results``: whether both backends gave the same rows (wall times aside).

    uv run python benchmarks/study.py [--family arms] [--workers 2] [--noop 200] [--limit N]

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import pickle
import statistics
import sys
import time

from uavarm.experiments import CompareCell, comparison_study
from uavarm.scenario import load_scenario
from uavarm.studies import Cell, Study, run_study
from uavarm.studies.family import find_family, load_family

TIMINGS = ("step_ms", "setup_s")


def noop(k: int) -> dict:
    return {"k": k}


def _strip(results: dict) -> dict:
    return {key: [{k: v for k, v in r.items() if k not in TIMINGS} for r in res["rows"]]
            for key, res in results.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--family", default="arms", help="family spec or embedded name (arms)")
    ap.add_argument("--workers", type=int, default=2, help="processes, and Ray CPUs (2)")
    ap.add_argument("--noop", type=int, default=200, help="cells of the overhead study (200)")
    ap.add_argument("--limit", type=int, default=0, help="only the first N variants (0: all)")
    ap.add_argument("--rounds", type=int, default=2,
                    help="rounds, the backends' order alternating (2: local, ray; ray, local)")
    args = ap.parse_args()

    spec = load_family(find_family(args.family))
    members = spec.members()[: args.limit or None]
    sc = load_scenario(spec.scenario)
    cells = [CompareCell(sc, m.name, sc.seed, 1500, 3.0, None, True, False,
                         urdf_text=m.urdf_text, conditions=spec.conditions) for m in members]
    study = comparison_study(cells, kind="family")
    out: dict = {"family": spec.name, "variants": len(members), "workers": args.workers,
                 "conditions": list(spec.conditions)}

    runs: dict = {}
    out["local"], out["ray"], ratios = [], [], []
    for r in range(args.rounds):
        for backend in ("local", "ray") if r % 2 == 0 else ("ray", "local"):
            began = time.perf_counter()
            res = run_study(study, backend=backend, workers=args.workers, progress=True,
                            say=lambda line: print(line, file=sys.stderr))
            wall = time.perf_counter() - began
            runs.setdefault(backend, res)
            if _strip(res.results) != _strip(runs[backend].results):
                out["same_across_rounds"] = False
            out[backend].append({"round": r + 1, "seconds": wall,
                                 "cells_per_s": len(res.results) / wall,
                                 "failed": len(res.failures)})
        ratios.append(out["ray"][-1]["cells_per_s"] / out["local"][-1]["cells_per_s"])
    out["ray_vs_local_throughput"] = {
        "per_round": ratios, "geometric_mean": float(statistics.geometric_mean(ratios))}
    out["same_results"] = _strip(runs["local"].results) == _strip(runs["ray"].results)
    out.setdefault("same_across_rounds", True)

    import ray

    from uavarm.studies.runner import quiet_uv_hook

    quiet_uv_hook()
    began = time.perf_counter()
    ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False,
             logging_level="ERROR")
    start = time.perf_counter() - began
    probe = Study("noop", {"n": args.noop},
                  tuple(Cell(f"n{k}", noop, (k,), {"k": k}) for k in range(args.noop)))
    run_study(probe, backend="ray", workers=args.workers)  # workers up and warm
    began = time.perf_counter()
    run_study(probe, backend="ray", workers=args.workers)
    per_cell = (time.perf_counter() - began) / args.noop
    began = time.perf_counter()
    ray.shutdown()
    stop = time.perf_counter() - began
    began = time.perf_counter()
    run_study(probe, backend="local", workers=1)
    local_noop = (time.perf_counter() - began) / args.noop
    out["ray_overhead"] = {"start_s": start, "shutdown_s": stop, "per_cell_ms": 1e3 * per_cell,
                           "in_process_per_cell_ms": 1e3 * local_noop}
    shipped = [len(pickle.dumps(c.args)) for c in study.cells]
    back = [len(json.dumps(r)) for r in runs["local"].results.values()]
    local_s = statistics.median(x["seconds"] for x in out["local"])
    out["cell"] = {"core_seconds": local_s * args.workers / len(cells),
                   "shipped_bytes_median": statistics.median(shipped),
                   "result_bytes_median": statistics.median(back) if back else None}
    out["rows_failed"] = sorted(k for k, r in runs["local"].results.items() if r["error"])
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
