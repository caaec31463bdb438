"""Files of the Q-learner: checkpoints, the Q-table, the rollout CSV, the figures JSON.

Every file is written atomically (a temporary file in the destination folder, then
``os.replace``), so a reader, or a crash, sees the old file or the new one, never half of one.
A checkpoint is an ``.npz`` with the arrays ``q``, ``visits``, ``episode_reward``, the learning
curve (``curve_<field>`` for each field of
:class:`~uavarm.control.qlearning.learn.LearningCurve`) and ``meta`` (a JSON string: format,
version, episode, seed, settings, MDP fingerprint, generator state).
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from uavarm._io import atomic_open, write_text_atomic
from uavarm.artifacts import dumps
from uavarm.control.qlearning.learn import LearningCurve, LearnSettings, TrainState
from uavarm.errors import CheckpointError, LearningError

FORMAT = "uavarm-qlearning-checkpoint"
VERSION = 2  # 2: the learning curve


def write_npz_atomic(path: str | os.PathLike[str], **arrays: Any) -> Path:
    """``np.savez`` to ``path`` through a temporary file and ``os.replace``.

    Raises
    ------
    OSError
        When the folder does not exist or is not writable (the temporary file is removed).
    """
    with atomic_open(path, "wb") as fh:
        np.savez(fh, **arrays)
    return Path(path)


def save_checkpoint(path: str | os.PathLike[str], state: TrainState) -> Path:
    """Write a :class:`TrainState` atomically."""
    meta = {"format": FORMAT, "version": VERSION, **state.meta()}
    curve = {f"curve_{f}": getattr(state.curve, f) for f in LearningCurve.FIELDS}
    return write_npz_atomic(path, q=state.q, visits=state.visits,
                            episode_reward=state.episode_reward, **curve,
                            meta=np.array(json.dumps(meta, sort_keys=True)))


def load_checkpoint(path: str | os.PathLike[str]) -> TrainState:
    """Read a checkpoint written by :func:`save_checkpoint`.

    Raises
    ------
    CheckpointError
        A missing or unreadable file, one that is not a uavarm checkpoint, or whose arrays do not
        agree with its own metadata. (Whether it fits a run is
        :func:`~uavarm.control.qlearning.learn.check_resumable`'s job.)
    """
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"{p}: no such checkpoint")
    try:
        with np.load(p, allow_pickle=False) as z:
            names = set(z.files)
            missing = {"q", "visits", "episode_reward", "meta"} - names
            if missing:
                raise CheckpointError(f"{p}: not a uavarm Q-learning checkpoint (no "
                                      f"{', '.join(sorted(missing))})")
            q, visits, history = z["q"], z["visits"], z["episode_reward"]
            meta = json.loads(str(z["meta"]))
            curve = [z[f"curve_{f}"] if f"curve_{f}" in names else None
                     for f in LearningCurve.FIELDS]
    except CheckpointError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as exc:
        raise CheckpointError(f"{p}: corrupt or not a checkpoint ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{p}: not a uavarm Q-learning checkpoint")
    if meta.get("version") != VERSION:
        raise CheckpointError(f"{p}: checkpoint version {meta.get('version')!r}, this uavarm "
                              f"reads version {VERSION}")
    try:
        settings = LearnSettings(**meta["settings"])
        episode = int(meta["episode"])
        if any(c is None for c in curve) or len({c.shape for c in curve}) != 1:
            raise ValueError("no learning curve, or its arrays differ in length")
        lc = LearningCurve(np.asarray(curve[0], dtype=np.int64),
                           *(np.asarray(c, dtype=float) for c in curve[1:]))
        # asarray: the loaded arrays are already fresh, a copy would double a large table
        state = TrainState(q=np.asarray(q, dtype=float),
                           visits=np.asarray(visits, dtype=np.uint16),
                           episode=episode, episode_reward=np.array(history, dtype=float),
                           rng_state=meta["rng_state"], settings=settings,
                           seed=int(meta["seed"]), fingerprint=str(meta["fingerprint"]),
                           curve=lc)
    except (KeyError, TypeError, ValueError, LearningError) as exc:
        raise CheckpointError(f"{p}: corrupt checkpoint metadata ({exc})") from None
    if (q.ndim != 3 or visits.shape != q.shape or history.shape != (episode,)
            or visits.dtype != np.uint16):
        raise CheckpointError(f"{p}: corrupt checkpoint: arrays q {q.shape}, visits "
                              f"{visits.shape} {visits.dtype}, episode_reward {history.shape} "
                              f"for {episode} episodes")
    try:
        np.random.Generator(np.random.PCG64()).bit_generator.state = state.rng_state
    except (TypeError, ValueError, KeyError) as exc:
        raise CheckpointError(f"{p}: corrupt generator state ({exc})") from None
    return state


def save_qtable(path: str | os.PathLike[str], report) -> Path:
    """The learned Q-table with what is needed to read it: grid, actions, start, settings."""
    mdp = report.mdp
    return write_npz_atomic(
        path, q=report.train.q, joint_grid=mdp.joint_grid, steps=mdp.steps, t=mdp.t,
        start=np.array(mdp.start), mask=mdp.mask,
        meta=np.array(json.dumps({"settings": report.train.state.settings.as_dict(),
                                  "mdp": report.figures()["mdp"],
                                  "seed": report.train.state.seed,
                                  "fingerprint": mdp.fingerprint}, sort_keys=True)))


def rollout_csv(report) -> str:
    """CSV text of the greedy grid rollout: ``t``, ``q_<joint>`` of every joint, ``tau_<joint>``
    of every joint, ``ee_x, ee_z, target_x, target_z`` (s, rad, N m, m); for the default arm
    ``t, q_shoulder, q_elbow, tau_shoulder, tau_elbow, ...``. ``tau`` is the torque applied from
    that sample to the next; the last row has none (``nan``)."""
    g = report.greedy
    names = report.mdp.joint_names
    tau = np.vstack((g.tau, np.full((1, len(names)), np.nan)))
    cols = np.column_stack((g.t, g.q, tau, g.ee, g.target))
    head = ",".join(["t", *(f"q_{j}" for j in names), *(f"tau_{j}" for j in names),
                     "ee_x", "ee_z", "target_x", "target_z"])
    rows = [",".join(repr(float(v)) for v in row) for row in cols]
    return "\n".join([head, *rows]) + "\n"


def write_outputs(out_dir: str | os.PathLike[str], report) -> dict[str, Path]:
    """Write ``qtable.npz``, ``rollout.csv`` and ``figures.json`` into ``out_dir``."""
    out = Path(out_dir)
    paths = {"qtable": out / "qtable.npz", "rollout": out / "rollout.csv",
             "figures": out / "figures.json"}
    save_qtable(paths["qtable"], report)
    write_text_atomic(paths["rollout"], rollout_csv(report))
    write_text_atomic(paths["figures"], dumps(report.figures()) + "\n")
    return paths
