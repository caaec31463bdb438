"""Epsilon-greedy tabular Q-learning on the tabulated MDP, compiled, resumable bit for bit.

Every episode starts in the MDP's start state at k = 0 and runs the K decisions (or until a dead
end). The update is the paper's, ``Q += alpha (r + gamma max Q' - Q)``. The paper gives 15,000
episodes, learning rate 0.1 and discount 0.9; the rest is ours to choose:

=====================  =========================  ============================================
setting                paper mode                 ours (the ``[learning]`` defaults), and why
=====================  =========================  ============================================
learning rate          0.1, constant              1.0, constant. Transitions and rewards are
                                                  deterministic, so the target
                                                  ``r + gamma max Q'`` carries no noise to
                                                  average: each update takes it whole. From
                                                  Q = 0 with rewards >= 0 every entry is then
                                                  a lower bound of the optimum's that only
                                                  rises (``harmonic``, ``max(rate, 1/n)``, is
                                                  for noisy targets).
update order           forward (at each step)     backward: each episode is replayed from its
                                                  end, so one episode carries the rewards back
                                                  along its whole path.
exploration            epsilon 0.1, constant      epsilon 1.0 -> 0.01, exponential decay: a
                                                  zero start knows nothing, so the first
                                                  episodes explore at random.
initial Q              zero                       zero
=====================  =========================  ============================================

On the default scenario this comes within 1 % of the DP return, and stays there, after a median
of about 1,500 episodes (every seed tried within 15,000); the paper's learner, from the same
start, does not (Table I, :mod:`.sweep`). The rate 1 and the exploration were chosen for a
deterministic MDP, not tuned to the paper's figures.

The paper states no initial Q, so both modes start from zero. ``initial_q = "lookahead"`` is a
model-based warm start of ours, not part of the paper's algorithm: each Q(k, s, a) starts at the
reward of its arrival state held for the rest of the episode (:func:`initial_q`). On the
default scenario that start's greedy policy is already the DP optimum's, so a run from it shows
little learning; it is there for tasks where a zero start is too slow, and a scenario must ask
for it. The paper does not give its exploration rate; 0.1 is our reading of "epsilon-greedy".

Randomness: one ``numpy.random.Generator`` (PCG64) seeded by ``seed`` draws one uniform per
step of every episode; its state is saved in checkpoints.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uavarm.control.qlearning import _kernels
from uavarm.control.qlearning.mdp import ArmMdp, check_budget, policy_dtype
from uavarm.errors import LearningError
from uavarm.scenario import SCHEMA, LearningSpec

_D = SCHEMA["learning"]  # one source of the defaults

EPSILON_SCHEDULES = ("constant", "linear", "exponential")
RATE_SCHEDULES = ("constant", "harmonic")
UPDATE_ORDERS = ("forward", "backward")
INITIAL_Q = ("zero", "lookahead")
CHUNK_EPISODES = 500  # episodes per compiled call (Ctrl-C and checkpoints act between calls)


@dataclass(frozen=True)
class LearnSettings:
    """How the Q-learner learns (the ``[learning]`` keys of the same names).

    Raises
    ------
    LearningError
        Episodes <= 0, a learning rate outside (0, 1], a discount outside [0, 1], an
        exploration rate outside [0, 1], an exponential schedule from or to 0, or an unknown
        schedule or order.
    """

    episodes: int = _D["episodes"].default  # [-]
    learning_rate: float = _D["learning_rate"].default  # [-] in (0, 1]
    discount: float = _D["discount"].default  # [-] in [0, 1]
    epsilon_start: float = _D["epsilon_start"].default  # [-] rate of the first episode
    epsilon_end: float = _D["epsilon_end"].default  # [-] rate of the last episode
    epsilon_schedule: str = _D["epsilon_schedule"].default  # constant | linear | exponential
    learning_rate_schedule: str = _D["learning_rate_schedule"].default  # constant | harmonic
    update_order: str = _D["update_order"].default  # forward | backward
    initial_q: str = _D["initial_q"].default  # zero | lookahead
    eval_every: int | None = _D["eval_every"].default  # [episodes] None: about 100 points a run

    def __post_init__(self) -> None:
        e = self.episodes
        if isinstance(e, bool) or not isinstance(e, int) or e <= 0:
            raise LearningError(f"episodes must be an integer > 0, got {e!r}")
        if not _num(self.learning_rate) or not 0.0 < self.learning_rate <= 1.0:
            raise LearningError(f"learning rate must be in (0, 1], got {self.learning_rate!r}")
        if not _num(self.discount) or not 0.0 <= self.discount <= 1.0:
            raise LearningError(f"discount must be in [0, 1], got {self.discount!r}")
        for key in ("epsilon_start", "epsilon_end"):
            v = getattr(self, key)
            if not _num(v) or not 0.0 <= v <= 1.0:
                raise LearningError(f"{key} must be in [0, 1], got {v!r}")
        if self.epsilon_schedule not in EPSILON_SCHEDULES:
            raise LearningError(f"epsilon_schedule {self.epsilon_schedule!r} is not one of "
                                f"{', '.join(EPSILON_SCHEDULES)}")
        if self.epsilon_schedule == "exponential" and min(self.epsilon_start,
                                                          self.epsilon_end) <= 0.0:
            raise LearningError("an exponential epsilon schedule needs epsilon_start and "
                                "epsilon_end > 0")
        if self.learning_rate_schedule not in RATE_SCHEDULES:
            raise LearningError(f"learning_rate_schedule {self.learning_rate_schedule!r} is not "
                                f"one of {', '.join(RATE_SCHEDULES)}")
        if self.initial_q not in INITIAL_Q:
            raise LearningError(f"initial_q {self.initial_q!r} is not one of "
                                f"{', '.join(INITIAL_Q)}")
        if self.update_order not in UPDATE_ORDERS:
            raise LearningError(f"update_order {self.update_order!r} is not one of "
                                f"{', '.join(UPDATE_ORDERS)}")
        v = self.eval_every
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v <= 0):
            raise LearningError(f"eval_every must be an integer > 0 (episodes), got {v!r}")

    @property
    def eval_interval(self) -> int:
        """Episodes between two evaluations of the greedy policy: ``eval_every``, else
        ``ceil(episodes / 100)`` (about 100 points a run)."""
        return self.eval_every if self.eval_every is not None else -(-self.episodes // 100)

    @classmethod
    def from_spec(cls, spec: LearningSpec, **overrides: Any) -> LearnSettings:
        """The settings of a scenario's ``[learning]`` section, with ``overrides``."""
        kw = {f: getattr(spec, f) for f in cls.__dataclass_fields__}
        kw.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**kw)

    def epsilon(self, episodes: NDArray[np.int64]) -> NDArray[np.float64]:
        """Exploration rate of the given (0-based) episode indices."""
        e = np.asarray(episodes, dtype=float)
        frac = e / max(1, self.episodes - 1)
        a, b = self.epsilon_start, self.epsilon_end
        if self.epsilon_schedule == "constant":
            return np.full(e.shape, a)
        if self.epsilon_schedule == "linear":
            return a + (b - a) * frac
        return a * (b / a) ** frac

    def as_dict(self) -> dict[str, Any]:
        """Plain-data copy (JSON-ready)."""
        return asdict(self)


def _num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def paper_learning(episodes: int = 15000) -> dict[str, Any]:
    """The paper's learning settings as ``LearnSettings`` keyword arguments.

    The algorithm as the paper writes it: 15,000 episodes, learning rate 0.1, discount 0.9,
    constant learning rate, forward updates (at each step), Q starting at zero (the paper states
    no other start); epsilon 0.1 constant (the paper does not state it).
    """
    return dict(episodes=episodes, learning_rate=0.1, discount=0.9, epsilon_start=0.1,
                epsilon_end=0.1, epsilon_schedule="constant", learning_rate_schedule="constant",
                update_order="forward", initial_q="zero")


# ---------------------------------------------------------------------- learning curve
@dataclass(frozen=True, eq=False)
class LearningCurve:
    """The greedy policy of the Q-table, evaluated without exploration during a run.

    Points at episode 0 (before learning), after every ``eval_interval`` episodes and after the
    last one. Each point follows the greedy policy from the start state on the grid
    (:func:`~uavarm.control.qlearning.rollout.path_figures`: the figures over the whole target).

    Attributes
    ----------
    episode : ndarray (n,) int64
        Episodes done at each point.
    greedy_return : ndarray (n,)
        Discounted return of the greedy path, the quantity the DP maximises.
    greedy_avg_reward : ndarray (n,)
        Its mean step reward (max 10).
    greedy_rmse_m : ndarray (n,)
        Its EE-target RMSE [m].
    behaviour_reward : ndarray (n,)
        Mean step reward of the training episodes since the previous point (exploration
        included; nan at episode 0).
    """

    episode: NDArray[np.int64]
    greedy_return: NDArray[np.float64]
    greedy_avg_reward: NDArray[np.float64]
    greedy_rmse_m: NDArray[np.float64]
    behaviour_reward: NDArray[np.float64]

    FIELDS = ("episode", "greedy_return", "greedy_avg_reward", "greedy_rmse_m",
              "behaviour_reward")

    @classmethod
    def empty(cls) -> LearningCurve:
        return cls(np.zeros(0, np.int64), *(np.zeros(0) for _ in range(4)))

    def appended(self, episode: int, ret: float, avg: float, rmse: float,
                 behaviour: float) -> LearningCurve:
        """This curve with one more point."""
        vals = (episode, ret, avg, rmse, behaviour)
        return LearningCurve(*(np.append(getattr(self, f), v).astype(getattr(self, f).dtype)
                               for f, v in zip(self.FIELDS, vals, strict=True)))

    def __len__(self) -> int:
        return int(self.episode.size)

    def gap_pct(self, dp_return: float) -> NDArray[np.float64]:
        """Return gap of each point to the DP optimum's, ``100 (V* - G) / V*`` [%]."""
        if dp_return == 0.0:
            return np.zeros(self.greedy_return.shape)
        return 100.0 * (dp_return - self.greedy_return) / dp_return

    def episodes_within(self, pct: float, dp_return: float) -> int | None:
        """The first evaluated episode from which the greedy return stays within ``pct`` % of
        the DP optimum's at every later point (None when the last point is not within)."""
        ok = self.gap_pct(dp_return) <= pct + 1e-9
        if not ok.size or not ok[-1]:
            return None
        bad = np.flatnonzero(~ok)
        return int(self.episode[bad[-1] + 1] if bad.size else self.episode[0])

    def as_dict(self) -> dict[str, list]:
        """Plain-data copy (JSON-ready)."""
        return {f: getattr(self, f).tolist() for f in self.FIELDS}

    @classmethod
    def from_dict(cls, data: dict[str, list]) -> LearningCurve:
        """The curve of :meth:`as_dict`'s data."""
        return cls(np.asarray(data["episode"], dtype=np.int64),
                   *(np.asarray(data[f], dtype=float) for f in cls.FIELDS[1:]))


@dataclass(frozen=True, eq=False)
class CurveBand:
    """The learning curves of one learner over several seeds, on common evaluation points,
    beside the DP optimum of its MDP (what the learning figure draws).

    Arrays are (seeds, n) over the points ``episode`` (n,); ``gap_pct`` is each greedy
    return's gap to ``dp_return`` [%].
    """

    label: str
    initial_q: str
    episode: NDArray[np.int64]
    gap_pct: NDArray[np.float64]
    greedy_avg_reward: NDArray[np.float64]
    greedy_rmse_m: NDArray[np.float64]
    behaviour_reward: NDArray[np.float64]
    dp_return: float
    dp_avg_reward: float
    dp_rmse_m: float  # [m]

    @classmethod
    def stack(cls, label: str, initial_q: str, curves: list[LearningCurve], dp_return: float,
              dp_avg_reward: float, dp_rmse_m: float) -> CurveBand:
        """Stack the curves of runs with the same settings (the same evaluation points).

        Raises
        ------
        LearningError
            For no curves, or curves on different evaluation points.
        """
        if not curves or any(not np.array_equal(c.episode, curves[0].episode) for c in curves):
            raise LearningError("the curves to stack must be on the same evaluation points")
        return cls(label, initial_q, curves[0].episode.copy(),
                   np.array([c.gap_pct(dp_return) for c in curves]),
                   np.array([c.greedy_avg_reward for c in curves]),
                   np.array([c.greedy_rmse_m for c in curves]),
                   np.array([c.behaviour_reward for c in curves]),
                   float(dp_return), float(dp_avg_reward), float(dp_rmse_m))

    @property
    def seeds(self) -> int:
        return int(self.gap_pct.shape[0])


# ---------------------------------------------------------------------- state and result
@dataclass(frozen=True, eq=False)
class TrainState:
    """Everything a run needs to continue bit for bit: what a checkpoint holds.

    Attributes
    ----------
    q : ndarray (K, S, A)
        Q-table.
    visits : ndarray (K, S, A) uint16
        Visit counts of (k, s, a), saturating at 65535 (the harmonic rate's n); counted only
        with the harmonic schedule.
    episode : int
        Episodes done.
    episode_reward : ndarray (episode,)
        Mean step reward of each episode's behaviour (exploration included).
    rng_state : dict
        ``Generator.bit_generator.state`` after the episodes done.
    settings : LearnSettings
    seed : int
    fingerprint : str
        The MDP's fingerprint.
    curve : LearningCurve
        The greedy policy's figures at the evaluation points so far.
    """

    q: NDArray[np.float64]
    visits: NDArray[np.uint16]
    episode: int
    episode_reward: NDArray[np.float64]
    rng_state: dict
    settings: LearnSettings
    seed: int
    fingerprint: str
    curve: LearningCurve = field(default_factory=LearningCurve.empty)

    def meta(self) -> dict[str, Any]:
        """The JSON-ready non-array part."""
        return {"episode": self.episode, "seed": self.seed, "fingerprint": self.fingerprint,
                "settings": self.settings.as_dict(), "rng_state": self.rng_state}


@dataclass(frozen=True, eq=False)
class TrainResult:
    """A finished (or interrupted) training run.

    ``train_seconds`` is the time of the compiled episode loop and the random draws, without
    numba's compile time (``compile_seconds``, spent once per process), without checkpoint
    writing (``checkpoint_seconds``) and without the greedy evaluations of the learning curve
    (``eval_seconds``).
    """

    state: TrainState
    updates: int  # [-] Q updates in this process (resumed episodes excluded)
    train_seconds: float  # [s]
    compile_seconds: float  # [s]
    checkpoint_seconds: float  # [s]
    episodes_run: int  # [-] episodes run in this process
    interrupted: bool = False
    eval_seconds: float = 0.0  # [s] the greedy evaluations of the learning curve

    @property
    def q(self) -> NDArray[np.float64]:
        return self.state.q

    @property
    def updates_per_second(self) -> float:
        return self.updates / self.train_seconds if self.train_seconds > 0 else float("nan")


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`train`: the state at the last finished chunk is in ``result``
    (and was given to ``on_checkpoint``)."""

    def __init__(self, result: TrainResult, checkpoint: Any = None) -> None:
        super().__init__(f"interrupted after episode {result.state.episode}")
        self.result = result
        self.checkpoint = checkpoint


def initial_state(mdp: ArmMdp, settings: LearnSettings, seed: int) -> TrainState:
    """Q = 0, no visits, episode 0, the generator of ``seed``."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise LearningError(f"seed must be an integer >= 0, got {seed!r}")
    shape = (mdp.n_steps, mdp.n_states, mdp.n_actions)
    rng = np.random.Generator(np.random.PCG64(int(seed)))
    return TrainState(q=initial_q(mdp, settings), visits=np.zeros(shape, np.uint16), episode=0,
                      episode_reward=np.zeros(0), rng_state=rng.bit_generator.state,
                      settings=settings, seed=int(seed), fingerprint=mdp.fingerprint)


def initial_q(mdp: ArmMdp, settings: LearnSettings) -> NDArray[np.float64]:
    """The Q-table before learning (K, S, A).

    ``zero``: all 0 (the paper's start). ``lookahead``: a model-based warm start, the one-step
    look-ahead of the model: the reward of the arrival state as if it were collected for the
    rest of the episode,
    ``r(k+1, s') (1 - gamma^(K-k)) / (1 - gamma)`` (``r (K - k)`` for gamma = 1). Masked
    actions hold -inf in both (they are never taken nor updated).
    """
    K, S, A = mdp.n_steps, mdp.n_states, mdp.n_actions
    if settings.initial_q == "zero":
        return np.where(mdp.mask, 0.0, -np.inf)
    g = settings.discount
    left = np.arange(K, 0, -1, dtype=float)
    horizon = left if g == 1.0 else (1.0 - g ** left) / (1.0 - g)
    nxt = np.clip(np.arange(S)[:, None] + mdp.offsets[None, :], 0, S - 1)
    q = np.empty((K, S, A))
    for k in range(K):  # a step at a time: no temporary of the table's size
        q[k] = mdp.reward[k + 1][nxt] * horizon[k]
        q[k][~mdp.mask[k]] = -np.inf
    return q


def check_resumable(state: TrainState, mdp: ArmMdp, settings: LearnSettings, seed: int,
                    source: str = "checkpoint") -> None:
    """Raise :class:`~uavarm.errors.CheckpointError` unless ``state`` continues this run."""
    from uavarm.errors import CheckpointError

    if state.fingerprint != mdp.fingerprint or state.q.shape != (
            mdp.n_steps, mdp.n_states, mdp.n_actions):
        raise CheckpointError(f"{source}: written for another MDP (Q-table {state.q.shape}, "
                              f"fingerprint {state.fingerprint[:12]}; this run has "
                              f"{(mdp.n_steps, mdp.n_states, mdp.n_actions)}, "
                              f"{mdp.fingerprint[:12]}): the scenario, robot, base trajectory "
                              f"or discretisation differ")
    if state.seed != seed:
        raise CheckpointError(f"{source}: written with seed {state.seed}, this run has {seed}")
    mine, theirs = settings.as_dict(), state.settings.as_dict()
    for key in mine:
        if mine[key] != theirs[key]:
            raise CheckpointError(f"{source}: written with {key} = {theirs[key]!r}, this run "
                                  f"has {mine[key]!r}")
    if state.episode > settings.episodes:
        raise CheckpointError(f"{source}: holds {state.episode} episodes, more than the "
                              f"{settings.episodes} of this run")


@dataclass
class _SigintFlag:
    hit: bool = False
    previous: Any = field(default=None)


def train(mdp: ArmMdp, settings: LearnSettings, seed: int, *,
          resume: TrainState | None = None, checkpoint_every: int | None = None,
          on_checkpoint: Callable[[TrainState], Any] | None = None,
          progress: bool = False, stop_after: int | None = None) -> TrainResult:
    """Q-learning on ``mdp`` for ``settings.episodes`` episodes (continuing ``resume``).

    Parameters
    ----------
    mdp
        The tabulated MDP.
    settings
        Learning settings.
    seed
        Seed of the exploration generator; the same seed gives the same Q-table, whatever the
        chunking, checkpointing or resuming.
    resume
        A state to continue (from :func:`~uavarm.control.qlearning.files.load_checkpoint`);
        checked against the MDP, the settings and the seed.
    checkpoint_every
        Call ``on_checkpoint(state)`` after every this many episodes (and at the end).
    on_checkpoint
        Receives a :class:`TrainState` to write. Its tables are read-only views of the ones
        being learned, not copies (a copy of a large table could pass the memory budget):
        valid until the callback returns; copy them to keep them.
    progress
        Show a tqdm bar on stderr (episodes/s and the running mean step reward).
    stop_after
        Stop (as if interrupted, without raising) once this many episodes in total are done;
        tests use it to split a run.

    Raises
    ------
    LearningError, CheckpointError
        Bad settings; tables larger than the memory budget (checked before the Q-table is
        allocated); a ``resume`` state of another run.
    TrainingInterrupted
        On Ctrl-C (SIGINT in the main thread): the episodes of the chunk under way finish, the
        state goes to ``on_checkpoint``, then this is raised with the partial result.
    """
    if checkpoint_every is not None and (isinstance(checkpoint_every, bool) or
                                         not isinstance(checkpoint_every, int) or
                                         checkpoint_every <= 0):
        raise LearningError(f"checkpoint_every must be an integer > 0, got {checkpoint_every!r}")
    check_budget(mdp.sizes, mdp.spec.memory_budget_gib, "Q-learning", "learner_run_bytes")
    if resume is not None:
        check_resumable(resume, mdp, settings, seed)
        state = resume
        q, visits = resume.q.copy(), resume.visits.copy()
    else:
        state = initial_state(mdp, settings, seed)
        q, visits = state.q, state.visits
    compile_s = _kernels.warmup()
    rng = np.random.Generator(np.random.PCG64())
    rng.bit_generator.state = state.rng_state
    E, K = settings.episodes, mdp.n_steps
    done = state.episode
    history = np.zeros(E)
    history[:done] = state.episode_reward
    reward = np.ascontiguousarray(mdp.reward)
    offsets = np.ascontiguousarray(mdp.offsets)
    harmonic = settings.learning_rate_schedule == "harmonic"
    backward = settings.update_order == "backward"
    end = E if stop_after is None else min(E, max(done, stop_after))

    def snapshot() -> TrainState:  # read-only views: the tables are not copied
        q_view, v_view = q.view(), visits.view()
        q_view.setflags(write=False)
        v_view.setflags(write=False)
        return TrainState(q=q_view, visits=v_view, episode=done,
                          episode_reward=history[:done].copy(),
                          rng_state=rng.bit_generator.state, settings=settings, seed=state.seed,
                          fingerprint=mdp.fingerprint, curve=curve)

    flag = _SigintFlag()
    main = threading.current_thread() is threading.main_thread()
    if main:
        def _handler(signum, frame):  # noqa: ARG001 - signal handler signature
            flag.hit = True
        flag.previous = signal.signal(signal.SIGINT, _handler)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=E, initial=done, unit="ep", file=sys.stderr, dynamic_ncols=True,
                   desc="Q-learning", leave=False)
    updates, t_train, t_ckpt, run = 0, 0.0, 0.0, 0
    every = settings.eval_interval
    path = np.empty(K + 1, np.int64)
    curve = state.curve

    powers = settings.discount ** np.arange(K, dtype=float)
    idx = np.arange(K + 1)

    def evaluate_greedy() -> None:
        # the figures of path_figures (a test holds them equal), without its general checks:
        # this runs about 100 times a run
        nonlocal curve
        n = _kernels.greedy_path(q, offsets, mdp.start, path)
        st = path[:n]
        r = reward[idx[1:n], st[1:]]
        gap = mdp.ee[idx[:n], st] - mdp.target[:n]
        d2 = np.einsum("ij,ij->i", gap, gap)
        missed = K + 1 - n  # samples not reached after a dead end: at the reach, reward 0
        rmse = math.sqrt((d2.sum() + missed * mdp.reach ** 2) / (K + 1))
        last = int(curve.episode[-1]) if len(curve) else 0
        behaviour = float(history[last:done].mean()) if done > last else float("nan")
        curve = curve.appended(done, float(r @ powers[:n - 1]), float(r.sum()) / K, rmse,
                               behaviour)

    t0 = time.perf_counter()
    if done == 0 and not len(curve):
        evaluate_greedy()
    t_eval = time.perf_counter() - t0
    try:
        while done < end and not flag.hit:
            n = min(CHUNK_EPISODES, end - done, every - done % every)
            if checkpoint_every:
                n = min(n, checkpoint_every - done % checkpoint_every)
            t0 = time.perf_counter()
            u = rng.random((n, K))
            eps = settings.epsilon(np.arange(done, done + n))
            out = np.empty(n)
            updates += _kernels.run_episodes(q, visits, reward, offsets, mdp.start,
                                             settings.learning_rate, harmonic,
                                             settings.discount, eps, u, backward, out)
            t_train += time.perf_counter() - t0
            history[done:done + n] = out
            done += n
            run += n
            if done % every == 0 or done == E:
                t0 = time.perf_counter()
                evaluate_greedy()
                t_eval += time.perf_counter() - t0
            if bar is not None:
                bar.update(n)
                bar.set_postfix(avg_reward=f"{history[max(0, done - 500):done].mean():.3f}")
            if checkpoint_every and on_checkpoint is not None and (
                    done % checkpoint_every == 0 or done == E):
                t0 = time.perf_counter()
                on_checkpoint(snapshot())
                t_ckpt += time.perf_counter() - t0
    finally:
        if main:
            signal.signal(signal.SIGINT, flag.previous)
        if bar is not None:
            bar.close()
    result = TrainResult(state=snapshot(), updates=updates, train_seconds=t_train,
                         compile_seconds=compile_s, checkpoint_seconds=t_ckpt, episodes_run=run,
                         interrupted=flag.hit, eval_seconds=t_eval)
    if flag.hit:
        written = on_checkpoint(result.state) if on_checkpoint is not None else None
        raise TrainingInterrupted(result, written)
    return result


def greedy_policy(mdp: ArmMdp, q: NDArray[np.float64]) -> NDArray[np.int8]:
    """The greedy policy (K, S) of a Q-table over the allowed actions (lowest index among ties),
    -1 at dead ends; int8 (int16 for more than 127 actions)."""
    out = np.empty((mdp.n_steps, mdp.n_states), policy_dtype(mdp.n_actions))
    for k in range(mdp.n_steps):  # a step at a time: no temporary of the table's size
        allowed = mdp.mask[k]
        best = np.argmax(np.where(allowed, q[k], -np.inf), axis=1)
        out[k] = np.where(allowed.any(axis=1), best, -1)
    return out


def settings_json(settings: LearnSettings) -> str:
    """Canonical JSON of the settings (sorted keys)."""
    return json.dumps(settings.as_dict(), sort_keys=True)
