"""Speed of the compiled Q-learning loop against a plain-Python loop of the same MDP.

Prints one JSON object. On the default scenario (the base trajectory planned, or read with
``--base``), both loops run side by side in this process on the same tables and the same random
draws: the plain-Python reference for ``--python-episodes`` episodes (checked to give the very
same Q-table as the compiled loop on those episodes), the compiled loop for the full run with
our settings and with the paper's. The reference runs windows of the run (its first episodes,
the middle, the end, each from the compiled run's state there), so both loops are also timed on
the very same episodes (``speedup_same_episodes``). Figures: Q updates per second of each, their
ratio, the
compile (or cache-load) time of the first call, kept out of every rate, the MDP build and DP
times, and the learner's and the optimum's tracking figures. ``--urdf`` puts another arm on the
scenario and ``--bins`` another discretisation; the output then also gives the bytes of the
run's tables, those of the ``--sizes`` bins, and the largest bins within the memory budget.

    uv run python benchmarks/qlearning.py [SCENARIO] [--base CSV] [--python-episodes N]
        [--urdf NAME_OR_FILE] [--bins B] [--sizes B ...] [--cache-bins B ...]
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from uavarm.control.qlearning import (
    LearnSettings,
    MdpSpec,
    _kernels,
    build_mdp,
    evaluate,
    paper_learning,
    train,
)
from uavarm.control.qlearning.mdp import GIB, largest_bins, table_sizes
from uavarm.scenario import load_scenario


def python_episodes(q, visits, mask, reward, offsets, start, alpha, harmonic, gamma, eps, u,
                    backward):  # noqa: PLR0913 - the kernel's arguments
    """The reference: the same episode loop as ``_kernels.run_episodes``, in plain Python."""
    K, _, A = q.shape
    updates = 0

    def max_next(k, s):
        if k >= K:
            return 0.0
        vals = [q[k, s, a] for a in range(A) if mask[k, s, a]]
        return max(vals) if vals else 0.0

    def update(k, s, a, r, s2):
        target = r + gamma * max_next(k + 1, s2)
        lr = alpha
        if harmonic:
            n = int(visits[k, s, a])
            if n < _kernels.VISITS_MAX:
                n += 1
                visits[k, s, a] = n
            lr = max(alpha, 1.0 / n)
        q[k, s, a] += lr * (target - q[k, s, a])

    for e in range(len(eps)):
        s, path, n_steps = start, [], 0
        for k in range(K):
            allowed = [a for a in range(A) if mask[k, s, a]]
            if not allowed:
                break
            if u[e, k] < eps[e]:
                act = allowed[int(u[e, k] / eps[e] * len(allowed))]
            else:
                act, best = -1, -math.inf
                for a in allowed:
                    if q[k, s, a] > best:
                        act, best = a, q[k, s, a]
            s2 = s + int(offsets[act])
            r = float(reward[k + 1, s2])
            if backward:
                path.append((k, s, act, r, s2))
            else:
                update(k, s, act, r, s2)
            s = s2
            n_steps += 1
        for step in reversed(path):
            update(*step)
        updates += n_steps
    return updates


def _window_inputs(mdp, settings: LearnSettings, start: int, episodes: int, seed: int):
    """The state after ``start`` episodes of the compiled run and the draws of the next
    ``episodes``: what both loops then run from."""
    from uavarm.control.qlearning import initial_state

    st = (initial_state(mdp, settings, seed) if start == 0
          else train(mdp, settings, seed, stop_after=start).state)
    rng = np.random.Generator(np.random.PCG64())
    rng.bit_generator.state = st.rng_state
    u = rng.random((episodes, mdp.n_steps))
    eps = settings.epsilon(np.arange(start, start + episodes))
    return st, u, eps


def side_by_side(mdp, settings: LearnSettings, episodes: int, seed: int, repeat: int,
                 starts: tuple[int, ...]) -> dict:
    """Both loops on the same ``episodes`` episodes, from the state of the run after each of
    ``starts`` (best of ``repeat``): their rates, their ratio, and whether they give the same
    tables. Windows through the run see its mix of exploring and greedy steps (the first
    episodes explore most with our schedule)."""
    def args_of(eps, u):
        return (mdp.reward, mdp.offsets, mdp.start, settings.learning_rate,
                settings.learning_rate_schedule == "harmonic", settings.discount, eps, u,
                settings.update_order == "backward")

    windows = []
    for start in starts:
        st, u, eps = _window_inputs(mdp, settings, start, episodes, seed)
        args = args_of(eps, u)
        t_py, t_nb = [], []
        for _ in range(repeat):
            qp, vp = st.q.copy(), st.visits.copy()
            t0 = time.perf_counter()
            n_py = python_episodes(qp, vp, mdp.mask, *args)
            t_py.append(time.perf_counter() - t0)
            qn, vn = st.q.copy(), st.visits.copy()
            t0 = time.perf_counter()
            n_nb = _kernels.run_episodes(qn, vn, *args, np.empty(episodes))
            t_nb.append(time.perf_counter() - t0)
        windows.append({
            "start_episode": start, "episodes": episodes, "updates": n_py,
            "python_updates_per_second": n_py / min(t_py),
            "compiled_updates_per_second": n_nb / min(t_nb),
            "speedup": min(t_py) / min(t_nb) * n_nb / n_py,
            "same_q_table": bool(np.array_equal(qp, qn) and np.array_equal(vp, vn)
                                 and n_py == n_nb)})
    py = [w["python_updates_per_second"] for w in windows]
    return {"windows": windows, "repeats": repeat,
            "python_updates_per_second": float(np.mean(py)),
            "speedup_same_episodes_mean": float(np.mean([w["speedup"] for w in windows])),
            "same_q_table": all(w["same_q_table"] for w in windows)}


def cache_probe(robot, target, base, spec, settings: LearnSettings, seed: int,
                bins: tuple[int, ...]) -> list[dict]:
    """Compiled updates per second of the same learner on grids of other sizes: the Q-table's
    bytes against the caches show whether memory bounds the loop (a row of Q, 8 A bytes, is
    read on every step and rarely in cache once the table is tens of MB)."""
    out = []
    for b in bins:
        mdp = build_mdp(robot, target, base, MdpSpec.from_spec(spec, bins=b))
        res = min((train(mdp, settings, seed) for _ in range(2)), key=lambda r: r.train_seconds)
        out.append({"bins": b, "q_table_bytes": int(mdp.n_steps * mdp.n_states * mdp.n_actions
                                                    * 8),
                    "updates_per_second": res.updates_per_second})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default=None)
    ap.add_argument("--base", help="base trajectory CSV (default: plan the scenario)")
    ap.add_argument("--python-episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=3,
                    help="repeats of each timing; the best counts (noise on a shared machine)")
    ap.add_argument("--urdf", help="robot in place of the scenario's (a variant or a file)")
    ap.add_argument("--bins", type=int, help="angle bins per joint (default: the scenario's)")
    ap.add_argument("--sizes", type=int, nargs="*", default=[],
                    help="also give the table bytes of these bins")
    ap.add_argument("--cache-bins", type=int, nargs="*", default=[],
                    help="also time our learner on grids of these bins (Q-table bytes against "
                         "the caches)")
    args = ap.parse_args()

    sc = load_scenario(args.scenario)
    if args.urdf:
        from uavarm.robots import load_robot

        robot = load_robot(args.urdf)
    else:
        robot = sc.load_robot()
    target = sc.build_target()
    spec = MdpSpec.from_spec(sc.learning, bins=args.bins)
    if args.base:
        from planners.trajectory import BaseTrajectory

        base = BaseTrajectory.from_csv(args.base)
    else:
        from uavarm.planning import plan_scenario

        base = plan_scenario(sc, robot).trajectory
    t0 = time.perf_counter()
    compile_s = _kernels.warmup()
    t_warm = time.perf_counter() - t0
    t0 = time.perf_counter()
    mdp = build_mdp(robot, target, base, spec)
    t_build = time.perf_counter() - t0
    budget = spec.memory_budget_bytes
    out = {"scenario": sc.name, "robot": robot.source, "n_arm": robot.n_arm, "bins": spec.bins,
           "compile_or_cache_load_seconds": compile_s or t_warm,
           "mdp_build_seconds": t_build,
           "q_entries": int(mdp.n_steps * mdp.n_states * mdp.n_actions),
           "table_bytes": mdp.sizes.as_dict(),
           "sizes": {b: table_sizes(robot.n_arm, b, target.t.size).as_dict()
                     for b in args.sizes},
           "memory_budget_gib": budget / GIB,
           "largest_bins_within_budget": largest_bins(robot.n_arm, target.t.size, budget),
           "runs": {}}
    for name, settings in (("ours", LearnSettings.from_spec(sc.learning)),
                           ("paper", LearnSettings(**paper_learning()))):
        E = settings.episodes
        starts = tuple(sorted({0, E // 2, max(0, E - args.python_episodes)}))
        ref = side_by_side(mdp, settings, args.python_episodes, args.seed, args.repeat, starts)
        runs = [train(mdp, settings, args.seed) for _ in range(args.repeat)]
        res = min(runs, key=lambda r: r.train_seconds)
        same = all(np.array_equal(r.q, runs[0].q) for r in runs)
        rep = evaluate(robot, base, mdp, res, t_build, substeps=sc.learning.rollout_substeps,
                       feedback_hz=sc.learning.tracking_frequency)
        f = rep.figures()
        out["runs"][name] = {
            "episodes": settings.episodes, "train_seconds_best": res.train_seconds,
            "train_seconds_median": float(np.median([r.train_seconds for r in runs])),
            "repeats_identical_q": same,
            "updates": res.updates, "updates_per_second": res.updates_per_second,
            "python_reference": ref,
            "speedup_vs_python": res.updates_per_second / ref["python_updates_per_second"],
            "speedup_same_episodes": ref["speedup_same_episodes_mean"],
            "rmse_m": f["rmse_m"], "avg_reward": f["avg_reward"], "return": f["return"],
            "dp_return": f["dp_return"], "dp_rmse_m": f["dp_rmse_m"],
            "dp_avg_reward": f["dp_avg_reward"], "return_gap_pct": f["return_gap_pct"],
            "dp_seconds": rep.dp_seconds,
            "dynamics": {k: {m: v[m] for m in ("rmse_m", "avg_reward", "max_abs_tau_Nm",
                                                "saturated_fraction", "departs_at_s")}
                         for k, v in f["dynamics"].items()},
        }
    if args.cache_bins:
        out["cache_probe_ours"] = cache_probe(robot, target, base, sc.learning,
                                              LearnSettings.from_spec(sc.learning), args.seed,
                                              tuple(args.cache_bins))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
