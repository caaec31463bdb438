"""Planning on 50 seeded random solvable scenarios: OMPL planners side by side and a naive baseline.

Each draw picks a 2-joint arm (link lengths l1 in [0.45, 0.65] m, l2 in [0.3, 0.5] m, link masses
0.55 kg/m, body mass 1.5 to 1.8 kg, mount 0.1 to 0.12 m; one draw in three the default arm), an
overhead EE target (a polyline, or an arc over a span of 0.5 to 1.0 m radius), one or two static
obstacles under the target (discs, or boxes standing on the ground) and one disc that crosses the
UAV's way near the base's height. For every planner the success rate (a plan that passes the
dense re-check and smooths into a flyable trajectory), the median and 90th-percentile planning
time (wall, including the planning process's start-up, and OMPL's solve alone), the smallest TTC
and the failures by class (no path found, smoothing failed, ...) are reported; the naive
baseline flies the base at a fixed offset below the target and succeeds when that path keeps
clear of the obstacles with TTC >= ttc_min.

Only solvable scenarios are benchmarked. A draw is rejected when its start (the region's deepest
point at t0) is within ``uav_radius`` + 5 cm of an obstacle, or when
:func:`planners.solvability.certify`, which does not use OMPL, does not find a witness path
(a grid search in space-time whose path passes the planner's own dense re-check). A rejected
draw is either *blocked* -- a proof that no plan exists: the start is invalid, no velocity gives
it TTC >= ttc_min, at some time the obstacles cover the whole feasible region ("region
closed"), or no position the UAV can reach at its speed limit is free ("unreachable") -- or
*undecided* (no proof either way), or its arm cannot reach the target at all. Draws go on until
``--scenarios`` are accepted; the counts of rejected draws by reason are printed.
``--reference-iterations N`` adds an RRT* run with N iterations as a large-budget reference;
``--easy`` gives the earlier draws (default arm, polyline target, two static discs).

    uv run python benchmarks/plan.py [--scenarios 50] [--planners RRTstar RRTConnect ...]
        [--backend local|ray] [--address HOST:PORT] [--out DIR [--resume]]

Prints one JSON object. The plans are a study (:mod:`uavarm.studies`), one cell per planner and
scenario: ``--workers`` processes at a time, or Ray tasks with ``--backend ray``; with ``--out``
each finished plan is kept there and ``--resume`` goes on after an interruption. The drawn arms'
URDFs lie in a temporary folder of this machine, so ``--address`` needs a cluster whose nodes
share it (one machine, or a shared file system). Planning times are wall times of the cell,
so compare them within one backend.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np
from numpy.typing import NDArray

from planners.ompl_planner import PlannerSettings, evaluate_path
from planners.solvability import certify
from uavarm.errors import UavarmError
from uavarm.planning import plan_scenario
from uavarm.scenario import build_region, parse_scenario
from uavarm.studies import Cell, Study, run_study
from uavarm.studies.inputs import file_digest, scenario_digest
from uavarm.urdf_gen import VariantParameters, write_variant

TEMPLATE = """
name = "random-{k}"
seed = {seed}
robot = "{robot}"
[target]
{target}
duration = 10.0
dt = 0.05
{obstacles}
[region]
z_min = 0.5
erosion = 0.1
"""

CIRCLE = """
[[obstacles]]
shape = "circle"
center = [{x:.3f}, {z:.3f}]
radius = {r:.3f}
velocity = [{vx:.3f}, {vz:.3f}]
"""

BOX = """
[[obstacles]]
shape = "box"
center = [{x:.3f}, {z:.3f}]
size = [{w:.3f}, {h:.3f}]
"""

NAIVE_OFFSET = np.array([0.0, -0.6])  # [m] base below the target: the arm reaches straight up
START_CLEARANCE = 0.05  # [m] the start keeps this much more than uav_radius from obstacles
LINK_DENSITY = 0.55  # [kg/m] mass per metre of a drawn arm's links


def random_arm(k: int, rng: np.random.Generator, folder: Path) -> str:
    """A drawn 2-joint variant written to ``folder`` (its path), or the default arm's name."""
    if rng.uniform() < 1.0 / 3.0:
        return "quadrotor_2link"
    lengths = (round(float(rng.uniform(0.45, 0.65)), 3), round(float(rng.uniform(0.3, 0.5)), 3))
    params = VariantParameters(
        name=f"random_arm_{k}", description="drawn by benchmarks/plan.py",
        link_lengths=lengths, link_masses=tuple(round(LINK_DENSITY * v, 3) for v in lengths),
        body_mass=round(float(rng.uniform(1.5, 1.8)), 3),
        mount_offset=round(float(rng.uniform(0.1, 0.12)), 3))
    return str(write_variant(params, folder / f"random_arm_{k}.urdf"))


def random_target(rng: np.random.Generator) -> tuple[str, NDArray]:
    """The [target] keys of an overhead polyline or arc, and its vertices (or 3 arc points)."""
    if rng.uniform() < 0.5:
        x0, z0 = rng.uniform(-0.3, 0.3), rng.uniform(2.1, 2.8)
        pts = [[x0, z0]]
        for _ in range(2):
            pts.append([pts[-1][0] + rng.uniform(0.8, 1.4),
                        pts[-1][1] + rng.uniform(-0.35, 0.35)])
        pts = np.round(pts, 3)
        return f'kind = "polyline"\npoints = {json.dumps(pts.tolist())}', pts
    r = rng.uniform(0.5, 1.0)
    a0, a1 = rng.uniform(140.0, 170.0), rng.uniform(10.0, 40.0)
    if rng.uniform() < 0.5:  # either way round
        a0, a1 = a1, a0
    c = np.array([rng.uniform(0.6, 1.4), rng.uniform(2.4, 2.9) - r])
    ang = np.radians([a0, 0.5 * (a0 + a1), a1])
    pts = np.round(c + r * np.column_stack([np.cos(ang), np.sin(ang)]), 3)
    return (f'kind = "arc"\ncenter = [{c[0]:.3f}, {c[1]:.3f}]\nradius = {r:.3f}\n'
            f"start_deg = {a0:.2f}\nend_deg = {a1:.2f}"), pts


def random_scenario(k: int, rng: np.random.Generator, folder: Path, easy: bool = False):
    """One random draw: the scenario ``random-k`` (seed k) and its feasible region.

    Raises UavarmError when the drawn arm cannot reach the drawn target.
    """
    if easy:
        robot = "quadrotor_2link"
        x0, z0 = rng.uniform(-0.3, 0.3), rng.uniform(2.1, 2.8)
        pts = [[x0, z0]]
        for _ in range(2):
            pts.append([pts[-1][0] + rng.uniform(0.8, 1.4),
                        pts[-1][1] + rng.uniform(-0.35, 0.35)])
        target = f'kind = "polyline"\npoints = {json.dumps(np.round(pts, 3).tolist())}'
    else:
        robot = random_arm(k, rng, folder)
        target, pts = random_target(rng)
    bare = parse_scenario(TEMPLATE.format(k=k, seed=k, robot=robot, target=target,
                                          obstacles=""), f"random-{k}")
    region = build_region(bare)
    obstacles = []
    for _ in range(2 if easy else int(rng.integers(1, 3))):  # static, somewhere under the target
        i = rng.integers(0, 3)
        if easy or rng.uniform() < 0.5:
            obstacles.append(CIRCLE.format(x=pts[i][0] + rng.uniform(-0.3, 0.8),
                                           z=pts[i][1] - rng.uniform(1.0, 1.6),
                                           r=rng.uniform(0.15, 0.3), vx=0.0, vz=0.0))
        else:  # a pole or a wall standing on the ground
            h = rng.uniform(0.6, 1.3)
            obstacles.append(BOX.format(x=pts[i][0] + rng.uniform(-0.3, 0.8), z=0.5 * h,
                                        w=rng.uniform(0.15, 0.4), h=h))
    if easy:  # a bird crossing from the far end, low in the UAV's band: the UAV climbs over it
        zc = rng.uniform(pts[0][1] - 1.3, pts[0][1] - 0.9)
    else:  # a bird crossing near the base's height halfway through
        zc = region.best_position(0.5 * sum(region.time_span))[1] + rng.uniform(-0.9, 0.6)
    obstacles.append(CIRCLE.format(x=max(p[0] for p in pts) + rng.uniform(1.0, 2.0), z=zc,
                                   r=rng.uniform(0.15, 0.25), vx=-rng.uniform(0.3, 0.5),
                                   vz=rng.uniform(-0.05, 0.05)))
    text = TEMPLATE.format(k=k, seed=k, robot=robot, target=target, obstacles="".join(obstacles))
    sc = parse_scenario(text, f"random-{k}")
    return sc, region


def solvable_scenarios(n: int, rng: np.random.Generator, folder: Path, easy: bool = False,
                       max_draws: int = 10_000):
    """Draw until ``n`` scenarios have a witness path (see the module's docstring).

    Returns the list of (scenario, region) and a count of the rejected draws by reason.
    """
    accepted, rejected = [], Counter()
    for _ in range(max_draws):
        if len(accepted) == n:
            break
        try:
            sc, region = random_scenario(len(accepted), rng, folder, easy)
        except UavarmError:
            rejected["the arm does not reach the target"] += 1
            continue
        start = region.best_position(region.time_span[0])
        obstacles = sc.build_obstacles()
        settings = sc.planner_settings()
        clear = min(float(o.signed_distance(0.0, start)) for o in obstacles)
        if clear <= settings.uav_radius + START_CLEARANCE:
            rejected["start within 5 cm of an obstacle"] += 1
            continue
        cert = certify(region, start, obstacles, settings)
        if cert.verdict == "witness":
            accepted.append((sc, region))
        else:
            rejected[f"{cert.verdict}: {cert.reason}"] += 1
    else:
        raise RuntimeError(f"only {len(accepted)} solvable scenarios in {max_draws} draws")
    return accepted, dict(sorted(rejected.items()))


def naive(sc, region) -> tuple[bool, float]:
    """Base at a fixed offset below the target: valid? and its smallest TTC."""
    target = sc.build_target()
    base = target.p + NAIVE_OFFSET
    settings = sc.planner_settings()
    rep = evaluate_path(target.t, base, region, sc.build_obstacles(),
                        PlannerSettings(**{**settings.__dict__, "vmax": 10.0}))
    return rep.valid, rep.min_ttc


def run_one(sc, algorithm: str, iterations: int | None = None) -> dict:
    began = time.perf_counter()
    if iterations is not None:
        sc = replace(sc, planner=replace(sc.planner, iterations=iterations))
    try:
        sp = plan_scenario(sc, algorithm=algorithm)
    except UavarmError as exc:
        return {"ok": False, "name": sc.name, "wall_s": time.perf_counter() - began,
                "why": str(exc)[-240:]}
    except Exception as exc:  # noqa: BLE001 (a planner that crashes fails this scenario)
        return {"ok": False, "name": sc.name, "wall_s": time.perf_counter() - began,
                "why": f"crashed: {type(exc).__name__}: {str(exc)[-120:]}"}
    return {"ok": True, "name": sc.name, "wall_s": time.perf_counter() - began,
            "solve_s": sp.result.solve_time,
            "min_ttc_s": sp.result.min_ttc, "length_m": sp.result.length}


#: Failure classes, each with the phrases of the planning errors that belong to it.
FAILURE_CLASSES = (
    ("empty region", ("empty region", "leaves nothing", "cannot be reached")),
    ("invalid start", ("start",)),
    ("no path found", ("no path found", "no exact solution")),
    ("smoothing failed", ("smoothing", "flyable", "OSQP")),
)


def failure_class(why: str) -> str:
    """The class of a planning failure, from its message."""
    for label, phrases in FAILURE_CLASSES:
        if any(p in why for p in phrases):
            return label
    return "other"


def summary(rows: list[dict]) -> dict:
    """Figures of one planner over the scenarios (times over its successful plans)."""
    ok = [r for r in rows if r["ok"]]
    wall = np.array([r["wall_s"] for r in ok]) if ok else np.array([np.nan])
    solve = np.array([r["solve_s"] for r in ok]) if ok else np.array([np.nan])
    return {
        "success_rate": len(ok) / len(rows),
        "median_planning_s": float(np.median(wall)),
        "p90_planning_s": float(np.percentile(wall, 90)),
        "median_solve_s": float(np.median(solve)),
        "min_ttc_s": float(min(r["min_ttc_s"] for r in ok)) if ok else None,
        "median_length_m": float(np.median([r["length_m"] for r in ok])) if ok else None,
        "failure_classes": dict(Counter(failure_class(r["why"]) for r in rows if not r["ok"])),
        "failures": [f"{r['name']}: {r['why']}" for r in rows if not r["ok"]],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=50)
    ap.add_argument("--planners", nargs="+", default=["RRTstar", "RRTConnect", "BITstar",
                                                      "AORRTC"])
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--reference-iterations", type=int, default=0,
                    help="also run RRT* with this many iterations (0: no reference run)")
    ap.add_argument("--easy", action="store_true",
                    help="the earlier draws: default arm, polyline target, two static discs")
    ap.add_argument("--backend", choices=("local", "ray"), default="local")
    ap.add_argument("--address", help="with --backend ray: a Ray cluster's HOST:PORT")
    ap.add_argument("--out", help="the study's directory (each finished plan kept there)")
    ap.add_argument("--resume", action="store_true", help="go on with the study in --out")
    args = ap.parse_args()
    with TemporaryDirectory(prefix="uavarm-bench-") as folder:  # the drawn arms' URDFs
        print(json.dumps(run(args, Path(folder)), indent=2, default=str))


def run(args: argparse.Namespace, folder: Path) -> dict:
    """Draw the scenarios, plan them with every planner and gather the figures."""
    rng = np.random.default_rng(args.seed)
    scenarios, rejected = solvable_scenarios(args.scenarios, rng, folder, args.easy)
    arms = Counter("default" if sc.robot == "quadrotor_2link" else "drawn" for sc, _ in scenarios)
    kinds = Counter(sc.target.kind for sc, _ in scenarios)
    out = {"scenarios": args.scenarios, "seed": args.seed, "easy": args.easy,
           "arms": dict(arms), "targets": dict(kinds),
           "drawn": args.scenarios + sum(rejected.values()), "rejected": rejected,
           "results": {}}
    base = [naive(sc, region) for sc, region in scenarios]
    finite = [t for ok, t in base if ok]
    out["results"]["naive offset below target"] = {
        "success_rate": sum(ok for ok, _ in base) / len(base),
        "min_ttc_s": min(finite) if finite else None,
    }
    runs = [(a, None) for a in args.planners]
    if args.reference_iterations:
        runs.append(("RRTstar", args.reference_iterations))
    cells = []
    for algorithm, iterations in runs:
        for k, (sc, _) in enumerate(scenarios):
            inputs = {"planner": algorithm, "iterations": iterations, "scenario": k,
                      "scenario_sha256": scenario_digest(sc),
                      "urdf_sha256": file_digest(Path(sc.robot)) if Path(sc.robot).is_file()
                      else sc.robot}
            cells.append(Cell(f"{algorithm}_{iterations or 0}_{k:03d}", run_one,
                              (sc, algorithm, iterations), inputs))
    study = Study("plan-benchmark", {"seed": args.seed, "easy": args.easy}, tuple(cells))
    done = run_study(study, backend=args.backend, workers=args.workers, address=args.address,
                     out=args.out, resume=args.resume, progress=True,
                     say=lambda line: print(line, file=sys.stderr))
    if not done.complete:
        raise SystemExit(f"{len(done.failures)} plans failed to run: "
                         f"{done.failures[0].line()}")
    for algorithm, iterations in runs:
        rows = [done.results[f"{algorithm}_{iterations or 0}_{k:03d}"]
                for k in range(len(scenarios))]
        label = algorithm if iterations is None else f"{algorithm} ({iterations} iterations)"
        out["results"][label] = summary(rows)
    out["study"] = {"backend": args.backend, "seconds": done.seconds, "resumed": done.resumed}
    return out


if __name__ == "__main__":
    main()
