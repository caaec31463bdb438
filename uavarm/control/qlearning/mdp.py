"""The arm-tracking MDP, tabulated once from the model, and its exact optimum by backward DP.

State, action and reward for an arm of ``n`` joints (1 to 5; ``K = N - 1`` control steps
between the ``N`` target samples):

=======  ==========================================  ==========================================
symbol   meaning                                     unit / range
=======  ==========================================  ==========================================
k        time index of the target sample             0 .. N-1 (decisions at 0 .. K-1)
i_j      bin of joint j: ``q_j = lower_j + i_j w_j``  0 .. bins-1, ``w = (upper-lower)/(bins-1)``
s        flat state ``sum_j i_j bins^(n-1-j)``        0 .. bins^n - 1 (2 joints: ``i bins + j``)
a        (d_1, .., d_n) in {-m, 0, +m}^n             3^n actions, m = action_step; "hold" (all
                                                     zeros) is :attr:`ArmMdp.hold`, 4 for two
r        reward on arriving in s' at k+1              ``step_reward(|ee(k+1, s') - p(k+1)|)``
=======  ==========================================  ==========================================

Design choices (the *why* is in each docstring):

* Transitions are deterministic on the grid: action a moves the state by (d_1, .., d_n) bins, so
  the arm moves at the constant joint velocity ``omega = (d_1 w_1, .., d_n w_n) / dt_k`` during
  step k.
* The torque of action a in state s at step k is Pinocchio's inverse dynamics (RNEA) of that
  motion at its start: the arm at the bin angles with velocity ``omega`` and zero joint
  acceleration, the base at its pose, velocity and acceleration of ``t_k`` (the base is
  prescribed, the paper's assumption). It holds gravity, the base's inertial load and the
  Coriolis/centrifugal terms. The velocity jumps between steps are not in the state (the state
  has no velocity, as the issue asks), so they are not in the torque either; the dynamic rollout
  (:mod:`.rollout`) measures what that leaves out.
* An action is masked when its torque exceeds the URDF effort limit of a joint, its velocity the
  URDF velocity limit, or its next bin leaves the joint range.
* A state with every action masked is a dead end: the episode stops there and collects nothing
  more (rewards are >= 0, so a dead end is never better than going on).
* The tables grow as ``bins^n x K x 3^n``. Their size is computed from the arm, the bins and
  the target's length before anything is allocated (:func:`table_sizes`); a run that does not
  fit the ``[learning]`` memory budget is refused with the size it needs and the largest bins
  that would fit (:func:`check_budget`).

Tables for every grid state come vectorised: EE positions from ``ee_in_body_batch`` and
``body_to_world``; torques from RNEA calls per arm configuration that give the exact
coefficients of the arm torque as a function of the base's specific force and pitch
acceleration (linear) and of the pitch and joint rates (quadratic); see
:func:`torque_coefficients`. A test checks the tables against ``arm_inverse_dynamics``.

Inverse kinematics only checks that every target sample is reachable and picks the start. For
two joints both elbow branches are known (``ik_solutions``) and the start is put on a branch
that reaches every sample; for other arms the model's IK gives the solution nearest a
reference, chained from sample to sample (each sample's nearest the one before).
"""

from __future__ import annotations

import hashlib
import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planners.trajectory import BaseTrajectory
from uavarm.errors import LearningError, UnreachableError
from uavarm.metrics import REWARD_SHAPES, step_reward
from uavarm.model import GRAVITY, N_BASE, AerialManipulator
from uavarm.scenario import SCHEMA, LearningSpec
from uavarm.targets import Target

_D = SCHEMA["learning"]  # one source of the defaults
_SPAN_TOL = 1e-6  # [s] the base trajectory may end this much before the target
MAX_JOINTS = 5  # [-] the largest arm the tables are built for
GIB = 1 << 30  # [bytes] per GiB
_TAU_SCRATCH = 64 << 20  # [bytes] cap on the torque temporaries of a block of time steps


def hold_action(n_arm: int) -> int:
    """Index of the action that moves no joint, (0, .., 0): ``(3^n - 1) / 2`` (4 for two)."""
    return (3 ** n_arm - 1) // 2


@dataclass(frozen=True)
class MdpSpec:
    """How the MDP is discretised and rewarded (the ``[learning]`` keys of the same names).

    Raises
    ------
    LearningError
        For fewer than two bins, an action step below one bin or not below ``bins``, an unknown
        reward shape, a non-positive reward scale or a non-positive memory budget.
    """

    bins: int = _D["bins"].default  # [-] angle bins per arm joint over its limits
    action_step: int = _D["action_step"].default  # [bins] joint motion per control period
    reward_shape: str = _D["reward_shape"].default  # see uavarm.metrics.step_reward
    reward_scale: float = _D["reward_scale"].default  # [m] scale of the reward shape
    memory_budget_gib: float = _D["memory_budget_gib"].default  # [GiB] for all the tables

    def __post_init__(self) -> None:
        if isinstance(self.bins, bool) or not isinstance(self.bins, int) or self.bins < 2:
            raise LearningError(f"bins must be an integer >= 2, got {self.bins!r}")
        if (isinstance(self.action_step, bool) or not isinstance(self.action_step, int)
                or not 1 <= self.action_step < self.bins):
            raise LearningError(f"action_step must be an integer in [1, bins - 1 = "
                                f"{self.bins - 1}], got {self.action_step!r}")
        if self.reward_shape not in REWARD_SHAPES:
            raise LearningError(f"reward_shape {self.reward_shape!r} is not one of "
                                f"{', '.join(REWARD_SHAPES)}")
        if not (isinstance(self.reward_scale, int | float) and math.isfinite(self.reward_scale)
                and self.reward_scale > 0):
            raise LearningError(f"reward_scale must be > 0 m, got {self.reward_scale!r}")
        b = self.memory_budget_gib
        if isinstance(b, bool) or not (isinstance(b, int | float) and math.isfinite(b)
                                       and b > 0):
            raise LearningError(f"memory_budget_gib must be > 0 GiB, got {b!r}")

    @property
    def memory_budget_bytes(self) -> int:
        """The memory budget [bytes]."""
        return int(self.memory_budget_gib * GIB)

    @classmethod
    def from_spec(cls, spec: LearningSpec, **overrides: Any) -> MdpSpec:
        """The discretisation of a scenario's ``[learning]`` section, with ``overrides``."""
        kw = {f: getattr(spec, f) for f in cls.__dataclass_fields__}
        kw.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**kw)


# ---------------------------------------------------------------------- sizes
def n_products(n_arm: int) -> int:
    """Quadratic monomials of the rates (pitchd, omega_1 .. omega_n): ``(n+1)(n+2)/2``."""
    return (n_arm + 1) * (n_arm + 2) // 2


def mask_words(n_actions: int) -> tuple[int, int]:
    """(words, bytes per word) of allowed-action bit sets (counted in :func:`table_sizes`):
    one uint16 up to 16 actions (one and two joints), else uint32 words."""
    return (1, 2) if n_actions <= 16 else (-(-n_actions // 32), 4)


def _tau_block(n_states: int, n_actions: int, chunk: int) -> int:
    """Time steps per block of the torque mask: ``chunk``, fewer when their temporaries
    (9 bytes per state and action and step) would pass :data:`_TAU_SCRATCH`."""
    return max(1, min(chunk, _TAU_SCRATCH // max(1, 9 * n_states * n_actions)))


@dataclass(frozen=True)
class TableSizes:
    """Bytes a Q-learning run's tables take, from the sizes alone (nothing is allocated).

    ``mdp_bytes``: what the tabulated MDP keeps (mask K x S x A bools, EE positions, rewards,
    torque coefficients, joint rates); ``build_bytes``: the temporaries of its build (a block of
    torques, the on-grid test), gone once it is built; ``learner_bytes``: the Q-table (float64)
    and visit counts (uint16), with the per-step temporaries of the initial Q and the greedy
    policy, and room for allowed-action bit sets (the loops now read the allowed actions from
    Q and build none; still counted, so the budget errs on the safe side); ``dp_bytes``: the
    DP's value (float64) and policy tables and one backup's temporaries. A run holds the MDP
    throughout, its build temporaries first, then the learner's tables and, while they are
    kept, the DP's: its peak is :attr:`total_bytes`. Python integers: no overflow however
    large.
    """

    n_arm: int  # [-] arm joints
    bins: int  # [-] per joint
    n_samples: int  # [-] N target samples (K = N - 1 steps)
    n_states: int  # [-] S = bins^n per step
    n_actions: int  # [-] A = 3^n
    mdp_bytes: int  # [bytes]
    build_bytes: int  # [bytes]
    learner_bytes: int  # [bytes]
    dp_bytes: int  # [bytes]

    @property
    def total_bytes(self) -> int:
        """The peak of a training run, DP optimum included [bytes]."""
        return self.mdp_bytes + max(self.build_bytes, self.learner_bytes + self.dp_bytes)

    @property
    def learner_run_bytes(self) -> int:
        """The MDP and the learner's tables [bytes]."""
        return self.mdp_bytes + self.learner_bytes

    @property
    def dp_run_bytes(self) -> int:
        """The MDP and the DP's tables [bytes]."""
        return self.mdp_bytes + self.dp_bytes

    @property
    def q_entries(self) -> int:
        """K x S x A."""
        return (self.n_samples - 1) * self.n_states * self.n_actions

    def as_dict(self) -> dict[str, int]:
        """Plain-data copy (JSON-ready), with the total."""
        return {"n_arm": self.n_arm, "bins": self.bins, "n_samples": self.n_samples,
                "n_states": self.n_states, "n_actions": self.n_actions,
                "q_entries": self.q_entries, "mdp_bytes": self.mdp_bytes,
                "build_bytes": self.build_bytes, "learner_bytes": self.learner_bytes,
                "dp_bytes": self.dp_bytes, "total_bytes": self.total_bytes}


def table_sizes(n_arm: int, bins: int, n_samples: int, chunk: int = 16) -> TableSizes:
    """The bytes of every table of a run with ``n_arm`` joints, ``bins`` bins per joint and
    ``n_samples`` target samples (see :class:`TableSizes`); ``chunk`` as in
    :func:`build_mdp`."""
    n, N = int(n_arm), int(n_samples)
    K, S, A, P = N - 1, int(bins) ** n, 3 ** n, n_products(n)
    words, word_bytes = mask_words(A)
    packed = -(-K * S * A // 8)  # the mask as bits
    mdp = (8 * n * S  # angles
           + 16 * N * S + 8 * N * S  # EE positions and rewards
           + 8 * n * (3 + P) * S  # torque coefficients
           + K * S * A  # the mask
           + 8 * K * A * (n + P + 1))  # joint rates and their products
    build = (8 * n * S + 80 * S  # grid indices, body-frame EE, one step's distances
             + 3 * S * A  # on-grid test
             + (9 * _tau_block(S, A, chunk) if n == 2  # torques of a block of steps
                else 8 * 2 + 17) * S * A  # rate terms of one joint, one step's buffers
             + packed)  # the fingerprint's packing
    learner = (10 * K * S * A  # Q (float64) and visits (uint16)
               + word_bytes * words * K * S + packed  # bit sets and their packing
               + K * S + 32 * S * A)  # greedy policy (int8), per-step temporaries
    dp = 8 * (K + 1) * S + 2 * K * S + 40 * S * A
    return TableSizes(n, int(bins), N, S, A, mdp, build, learner, dp)


def largest_bins(n_arm: int, n_samples: int, budget_bytes: int,
                 part: str = "total_bytes") -> int:
    """The largest bins per joint whose tables fit ``budget_bytes`` (0 when not even 2 do).

    ``part`` is the :class:`TableSizes` attribute compared (``total_bytes`` by default).
    """
    def fits(b: int) -> bool:
        return getattr(table_sizes(n_arm, b, n_samples), part) <= budget_bytes

    if not fits(2):
        return 0
    lo, hi = 2, 4
    while fits(hi):
        lo, hi = hi, 2 * hi
    while hi - lo > 1:  # fits(lo), not fits(hi)
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if fits(mid) else (lo, mid)
    return lo


def bins_that_fit(n_arm: int, n_samples: int, budget_gib: float) -> int:
    """The largest bins per joint with which the tables, the learner's run and the DP optimum
    all fit ``budget_gib`` [GiB] (0 when not even 2 do): what :func:`check_budget` suggests."""
    budget = int(budget_gib * GIB)
    return min(largest_bins(n_arm, n_samples, budget, part)
               for part in ("total_bytes", "learner_run_bytes", "dp_run_bytes"))


def _gib(n_bytes: int) -> str:
    g = n_bytes / GIB
    return f"{g:.3g} GiB" if g < 1e5 else f"{g:.2e} GiB"


def _count(n: int) -> str:
    return str(n) if n < 10 ** 7 else f"{n:.3e}"


def check_budget(sizes: TableSizes, budget_gib: float, what: str = "Q-learning",
                 part: str = "total_bytes") -> None:
    """Refuse tables larger than the memory budget, in one line: the size they need and the
    largest bins that would fit.

    Raises
    ------
    LearningError
        When ``getattr(sizes, part)`` exceeds ``budget_gib`` [GiB].
    """
    need = getattr(sizes, part)
    budget = int(budget_gib * GIB)
    if need <= budget:
        return
    best = largest_bins(sizes.n_arm, sizes.n_samples, budget, part)
    fit = (f"at most {best} bins per joint fit" if best else
           "not even 2 bins per joint fit: shorten the target or raise the budget")
    raise LearningError(
        f"{what} with {sizes.bins} bins per joint ({sizes.n_arm}-joint arm: "
        f"{_count(sizes.n_states)} states x {sizes.n_samples - 1} steps x "
        f"{sizes.n_actions} actions) needs "
        f"{_gib(need)} of tables, more than the memory budget of {budget_gib:g} GiB "
        f"([learning] memory_budget_gib); {fit}")


@dataclass(frozen=True, eq=False)
class ArmMdp:
    """The tabulated MDP (build it with :func:`build_mdp`); ``n`` arm joints.

    Attributes
    ----------
    spec : MdpSpec
    t : ndarray (N,)
        Target sample times [s]; the control period of step k is ``t[k+1] - t[k]``.
    target : ndarray (N, 2)
        EE target (x, z) [m], world frame.
    base : ndarray (N, 3)
        Base pose (x [m], z [m], pitch [rad]) at ``t``.
    base_rate : ndarray (N, 3)
        Base velocity (xd, zd [m/s], pitchd [rad/s]).
    base_acc : ndarray (N, 3)
        Base acceleration (xdd, zdd [m/s^2], pitchdd [rad/s^2]).
    joint_grid : ndarray (n, bins)
        Bin angles [rad] of every joint, from the lower to the upper limit.
    angles : ndarray (S, n)
        Arm angles [rad] of every flat state (module docstring).
    steps : ndarray (A, n) int
        Bin steps of the actions, ``itertools.product((-m, 0, m), repeat=n)``.
    offsets : ndarray (A,) int
        Flat-state offsets ``steps @ strides``.
    omega : ndarray (K, A, n)
        Joint velocity [rad/s] of each action at each step.
    ee : ndarray (N, S, 2)
        EE world position [m] of every state at every sample.
    reward : ndarray (N, S)
        Reward of being in state s at sample k (row 0 is never collected).
    mask : ndarray (K, S, A) bool
        True where the action is allowed (torque, velocity and joint limits).
    start : int
        Start state: the IK solution of the target at t0 from the base pose at t0, binned.
    start_angles : ndarray (n,)
        That IK solution [rad] before binning.
    effort_limit, velocity_limit : ndarray (n,)
        URDF limits [N m], [rad/s].
    reach : float
        Arm length, the sum of the link lengths [m] (the accuracy scale).
    ik_branches : ndarray (N, 2) bool, or (N, 0) for an arm of other than two joints
        Whether the negative- (column 0) and positive-elbow (column 1) IK solution of each
        target sample lies inside the joint limits. When neither column is all True, the arm
        must switch branches on the way (through a stretched elbow), and no policy can track
        the whole target closely: see :meth:`branch_summary`.
    fingerprint : str
        SHA-256 of the tables; a checkpoint is only resumed on the MDP it was written for.
    joint_names : tuple of str
        The arm joints, from the body outwards.
    sizes : TableSizes
        The bytes the run's tables take (:func:`table_sizes`).
    """

    spec: MdpSpec
    t: NDArray[np.float64]
    target: NDArray[np.float64]
    base: NDArray[np.float64]
    base_rate: NDArray[np.float64]
    base_acc: NDArray[np.float64]
    joint_grid: NDArray[np.float64]
    angles: NDArray[np.float64]
    steps: NDArray[np.int64]
    offsets: NDArray[np.int64]
    omega: NDArray[np.float64]
    ee: NDArray[np.float64]
    reward: NDArray[np.float64]
    mask: NDArray[np.bool_]
    start: int
    start_angles: NDArray[np.float64]
    effort_limit: NDArray[np.float64]
    velocity_limit: NDArray[np.float64]
    reach: float
    ik_branches: NDArray[np.bool_]
    fingerprint: str
    joint_names: tuple[str, ...]
    sizes: TableSizes
    _acc_coef: NDArray[np.float64]  # (S, n, 3) torque per body-frame specific force, pitchdd
    _quad_coef: NDArray[np.float64]  # (S, n, P) torque per products of (pitchd, omega)

    @property
    def n_samples(self) -> int:
        """N, the number of target samples."""
        return int(self.t.size)

    @property
    def n_steps(self) -> int:
        """K = N - 1, the number of decisions per episode."""
        return int(self.t.size - 1)

    @property
    def n_arm(self) -> int:
        """n, the arm joints."""
        return int(self.angles.shape[1])

    @property
    def n_states(self) -> int:
        """S = bins^n grid states per time index."""
        return int(self.angles.shape[0])

    @property
    def n_actions(self) -> int:
        """A = 3^n."""
        return int(self.steps.shape[0])

    @property
    def hold(self) -> int:
        """Index of the action that moves no joint (4 for two joints)."""
        return hold_action(self.n_arm)

    @property
    def strides(self) -> NDArray[np.int64]:
        """(n,) flat-state step of one bin of each joint, ``bins^(n-1-j)``."""
        return self.spec.bins ** np.arange(self.n_arm - 1, -1, -1, dtype=np.int64)

    @property
    def dt(self) -> NDArray[np.float64]:
        """Control periods (K,) [s]."""
        return np.diff(self.t)

    def branch_summary(self) -> dict:
        """Times [s] over which each IK branch is valid, and whether one branch covers all.

        Elbow branches are those of a 2-joint arm; for another arm ``single_branch`` is True
        (the chained IK of :func:`build_mdp` reached every sample) and the times are None.
        """
        if self.ik_branches.shape[1] != 2:
            return {"single_branch": True, "negative_elbow_valid_s": None,
                    "positive_elbow_valid_s": None}
        out: dict = {"single_branch": bool(self.ik_branches.all(axis=0).any())}
        for col, name in enumerate(("negative_elbow", "positive_elbow")):
            ok = np.flatnonzero(self.ik_branches[:, col])
            out[name + "_valid_s"] = ([float(self.t[ok[0]]), float(self.t[ok[-1]])]
                                      if ok.size else None)
        return out

    def immobile_joints(self) -> tuple[str, ...]:
        """Joints that no action can move: their one-step motion (``action_step`` bins in one
        control period) passes their velocity limit at every step. Too few bins for the
        control period; the arm then tracks with the other joints only."""
        width = self.joint_grid[:, 1] - self.joint_grid[:, 0]  # [rad] one bin
        slowest = self.spec.action_step * width[None, :] / self.dt[:, None]  # (K, n) [rad/s]
        stuck = np.all(slowest > self.velocity_limit * (1 + 1e-12), axis=0)
        return tuple(name for name, x in zip(self.joint_names, stuck, strict=True) if x)

    def dead_ends(self) -> NDArray[np.bool_]:
        """(K, S) True where no action is allowed."""
        return ~self.mask.any(axis=2)

    def torque(self, k: NDArray[np.int64] | int, s: NDArray[np.int64] | int,
               a: NDArray[np.int64] | int) -> NDArray[np.float64]:
        """Arm torques (..., n) [N m] of action a in state s at step k (broadcast indices).

        Exactly ``arm_inverse_dynamics`` of the action's motion (module docstring), from the
        tabulated RNEA coefficients.
        """
        k, s, a = np.broadcast_arrays(np.asarray(k), np.asarray(s), np.asarray(a))
        u = _specific_force(self.base[k], self.base_acc[k])  # (..., 3)
        w = np.concatenate((self.base_rate[k][..., 2:3], self.omega[k, a]), axis=-1)
        return (np.einsum("...ij,...j->...i", self._acc_coef[s], u)
                + np.einsum("...ij,...j->...i", self._quad_coef[s], _products(w)))


def _specific_force(base: NDArray, base_acc: NDArray) -> NDArray:
    """(abx, abz, pitchdd): the base's acceleration plus g, in body axes, and its pitch acc."""
    th = base[..., 2]
    ax, az = base_acc[..., 0], base_acc[..., 1] + GRAVITY
    c, s = np.cos(th), np.sin(th)
    # world vector -> body axes: rotate by -pitch (uavarm.model convention)
    return np.stack((c * ax - s * az, s * ax + c * az, base_acc[..., 2]), axis=-1)


def _pairs(n_rates: int) -> list[tuple[int, int]]:
    """Index pairs of the cross products, ``itertools.combinations``' order."""
    return list(itertools.combinations(range(n_rates), 2))


def _products(w: NDArray) -> NDArray:
    """The quadratic monomials of w = (w0, .., wn): the squares, then the cross products
    ``w_i w_j`` for i < j in lexicographic order (2 joints: w0^2, w1^2, w2^2, w0 w1, w0 w2,
    w1 w2)."""
    m = w.shape[-1]
    cols = [w[..., i] * w[..., i] for i in range(m)]
    cols += [w[..., i] * w[..., j] for i, j in _pairs(m)]
    return np.stack(cols, axis=-1)


def _check_joints(robot: AerialManipulator) -> None:
    if not 1 <= robot.n_arm <= MAX_JOINTS:
        raise LearningError(f"{robot.source}: the Q-learner is for arms of 1 to {MAX_JOINTS} "
                            f"joints, this one has {robot.n_arm}")


def torque_coefficients(robot: AerialManipulator,
                        angles: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """Exact coefficients of the arm torque, from Pinocchio's RNEA, for arm angles (S, n).

    With the base prescribed, the arm torque of a motion with zero joint acceleration is

        tau = A(q) (f_x, f_z, pitchdd) + C(q) products(w),

    where (f_x, f_z) is the base's acceleration minus gravity, ``(xdd, zdd + g)``, in body axes
    (gravity acts like an upward acceleration of the base, and a rotation of the whole plane
    only rotates that vector), ``w = (pitchd, omega_1, .., omega_n)``, ``products`` the squares
    then the cross products of w (:func:`_products`), and the base's translational velocity does
    not enter (Galilean invariance). RNEA is exactly linear in accelerations and quadratic in
    velocities, so ``1 + 3 + (n+1) + n(n+1)/2`` RNEA calls per configuration at pitch 0 give A
    and C exactly: one at rest, three unit accelerations, the n + 1 unit rates and their pairs
    (ten calls for two joints).

    Returns
    -------
    (A, C) : ndarray (S, n, 3), ndarray (S, n, (n+1)(n+2)/2)
        [N m per m/s^2 or rad/s^2], [N m per (rad/s)^2].

    Raises
    ------
    LearningError
        For an arm of no joints or of more than :data:`MAX_JOINTS`.
    """
    _check_joints(robot)
    na = robot.n_arm
    n = angles.shape[0]
    A = np.empty((n, na, 3))
    C = np.empty((n, na, n_products(na)))
    q = np.zeros(robot.nq)
    zero = np.zeros(robot.nv)
    eye = np.eye(robot.nv)
    rates = range(2, N_BASE + na)  # v indices of (pitch, joint 1, .., joint n)
    pairs = _pairs(na + 1)  # over (pitch, joints): the products' order
    rnea = robot.inverse_dynamics
    for s in range(n):
        q[N_BASE:] = angles[s]
        rest = rnea(q, zero, zero)[N_BASE:]
        for c in range(3):
            A[s, :, c] = rnea(q, zero, eye[c])[N_BASE:] - rest
        sq = [rnea(q, eye[c], zero)[N_BASE:] - rest for c in rates]
        for c in range(na + 1):
            C[s, :, c] = sq[c]
        for c, (i, j) in enumerate(pairs, start=na + 1):
            C[s, :, c] = (rnea(q, eye[2 + i] + eye[2 + j], zero)[N_BASE:] - rest
                          - sq[i] - sq[j])
    # the z column is the gravity response per m/s^2: rest == A[:, :, 1] * g (a test checks it)
    return A, C


def _sample_base(base: BaseTrajectory, t: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    if base.t0 > t[0] + _SPAN_TOL or base.t1 < t[-1] - _SPAN_TOL:
        raise LearningError(f"the base trajectory spans [{base.t0:g}, {base.t1:g}] s but the "
                            f"target spans [{t[0]:g}, {t[-1]:g}] s; it must cover the target")
    b = base.at(t)
    pose = np.column_stack((b.x, b.z, b.pitch))
    rate = np.column_stack((b.xd, b.zd, b.pitchd))
    acc = np.column_stack((b.xdd, b.zdd, b.pitchdd))
    return pose, rate, acc


def _unreachable(robot: AerialManipulator, k: int, t: NDArray, target: NDArray,
                 pose: NDArray, ee: NDArray) -> UnreachableError:
    r_min, r_max = robot.reach_annulus()
    shoulder = robot.body_to_world(pose[k], robot.mount)
    r = float(np.hypot(*(target[k] - shoulder)))
    if not r_min - 1e-9 <= r <= r_max + 1e-9:
        why = (f"it is {r:.4f} m from the shoulder, outside the arm's reach "
               f"[{r_min:.4f}, {r_max:.4f}] m")
    else:
        d = float(np.min(np.hypot(*(ee[k] - target[k]).T)))
        why = (f"it is within reach ({r:.4f} m from the shoulder) but outside the joint "
               f"limits; the nearest grid configuration is {d:.4f} m away")
    return UnreachableError(
        f"step {k} (t = {t[k]:.3f} s): target ({target[k][0]:.4f}, "
        f"{target[k][1]:.4f}) m is unreachable from the base pose "
        f"({pose[k][0]:.4f} m, {pose[k][1]:.4f} m, {pose[k][2]:.4f} rad): {why}")


def _check_reachable(robot: AerialManipulator, target: NDArray, pose: NDArray, t: NDArray,
                     ee: NDArray) -> tuple[NDArray, NDArray]:
    """IK of every target sample from its base pose; returns the start's IK angles and, for a
    2-joint arm, per sample whether the negative- and the positive-elbow solutions respect the
    joint limits ((N, 0) for other arms)."""
    if robot.n_arm != 2:
        start, q = None, None
        for k in range(t.size):  # chained: each sample's solution nearest the one before
            try:
                q = robot.ik(target[k], base=pose[k], q_ref=q)
            except UnreachableError:
                raise _unreachable(robot, k, t, target, pose, ee) from None
            if k == 0:
                start = q
        return start, np.zeros((t.size, 0), dtype=bool)
    start = None
    branches = np.zeros((t.size, 2), dtype=bool)
    for k in range(t.size):
        try:
            q = robot.ik(target[k], base=pose[k])
            for sol in robot.ik_solutions(target[k], base=pose[k]):
                branches[k, int(sol[1] >= 0.0)] = True
        except UnreachableError:
            raise _unreachable(robot, k, t, target, pose, ee) from None
        if k == 0:
            start = q
            first = robot.ik_solutions(target[0], base=pose[0])
    # start on a branch that reaches every sample, if there is one (the feasible region of a
    # scenario keeps one), so the policy never has to straighten the elbow to switch
    covers = branches.all(axis=0)
    if covers.any() and not covers[int(start[1] >= 0.0)]:
        start = next(sol for sol in first if covers[int(sol[1] >= 0.0)])
    return start, branches


def _mask_torques(mask: NDArray, acc_coef: NDArray, quad_coef: NDArray, u: NDArray,
                  pitch_rate: NDArray, dt: NDArray, unit: NDArray, limit: NDArray) -> None:
    """``mask &= |tau| <= limit`` for every step, state, action and joint, in place.

    With ``omega = unit / dt_k`` (``unit``: (A, n) joint motion [rad] of each action), the
    torque of joint j is ``C00 w0^2 + A u_k + (w0 / dt_k) L[s, a] + Q[s, a] / dt_k^2``: ``w0``
    the pitch rate, ``L`` the terms of ``w0 omega_i`` and ``Q`` those of ``omega_i omega_l`` of
    a unit control period, both (S, A) and computed once. Each step is then a few elementwise
    passes over reused (S, A) buffers.
    """
    S, na, _ = acc_coef.shape
    A = unit.shape[0]
    zero = np.zeros((A, 1))
    quad_prods = _products(np.concatenate((zero, unit), axis=1))  # w0 = 0: no w0 terms
    lin_prods = np.zeros_like(quad_prods)
    lin_prods[:, na + 1:2 * na + 1] = unit  # the products (w0, omega_i) with w0 = 1
    tau = np.empty((S, A))
    tmp = np.empty((S, A))
    ok = np.empty((S, A), dtype=bool)
    for j in range(na):
        quad_j = quad_coef[:, j]  # (S, P)
        lin = quad_j @ lin_prods.T  # (S, A) [N m per rad/s x rad]
        sq = quad_j @ quad_prods.T  # (S, A) [N m per rad^2]
        for k in range(dt.size):
            w0, inv = pitch_rate[k], 1.0 / dt[k]
            np.multiply(sq, inv * inv, out=tau)
            np.multiply(lin, w0 * inv, out=tmp)
            tau += tmp
            tau += (quad_j[:, 0] * (w0 * w0) + acc_coef[:, j] @ u[k])[:, None]
            np.abs(tau, out=tau)
            np.less_equal(tau, limit[j], out=ok)
            mask[k] &= ok
        del lin, sq


def build_mdp(robot: AerialManipulator, target: Target, base: BaseTrajectory,
              spec: MdpSpec | None = None, *, chunk: int = 16) -> ArmMdp:
    """Tabulate the MDP of ``robot`` tracking ``target`` while the base flies ``base``.

    The base trajectory may come from anywhere (the planner, a CSV, a flight log); it is
    sampled at the target's times and must cover them. The size of every table of the run
    (the MDP's, the learner's and the DP's, :func:`table_sizes`) is checked against
    ``spec.memory_budget_gib`` before any is allocated.

    Parameters
    ----------
    robot
        An aerial manipulator with 1 to 5 arm joints.
    target
        EE target; its samples are the MDP's time steps.
    base
        The prescribed base motion.
    spec
        Discretisation, reward and memory budget (default :class:`MdpSpec`).
    chunk
        Time steps per vectorised block when the torque mask is built (memory only; fewer
        when a block's temporaries would pass 64 MiB).

    Raises
    ------
    LearningError
        An arm of no or more than five joints, tables larger than the memory budget (one line:
        the size needed and the largest bins that fit), a base trajectory that does not cover
        the target, or a start state with no allowed action.
    UnreachableError
        When the target is unreachable from the base at some step; the message names the step,
        its time and the distance.
    """
    spec = spec if spec is not None else MdpSpec()
    _check_joints(robot)
    t = np.asarray(target.t, dtype=float)
    p = np.asarray(target.p, dtype=float)
    na, n, nb = robot.n_arm, t.size, spec.bins
    sizes = table_sizes(na, nb, n, chunk)
    check_budget(sizes, spec.memory_budget_gib)
    pose, rate, acc = _sample_base(base, t)
    K = n - 1
    S = sizes.n_states

    grid = np.linspace(robot.arm_lower, robot.arm_upper, nb).T  # (n, bins)
    width = (robot.arm_upper - robot.arm_lower) / (nb - 1)  # [rad]
    idx = [i.ravel() for i in np.meshgrid(*[np.arange(nb)] * na, indexing="ij")]
    angles = np.column_stack([grid[j, idx[j]] for j in range(na)])  # (S, n)

    ee_body = robot.ee_in_body_batch(angles)  # (S, 2)
    ee = np.empty((n, S, 2))
    reward = np.empty((n, S))
    for k in range(n):
        ee[k] = robot.body_to_world(pose[k], ee_body)
    del ee_body
    start_angles, branches = _check_reachable(robot, p, pose, t, ee)
    for k in range(n):
        dist = np.hypot(ee[k, :, 0] - p[k, 0], ee[k, :, 1] - p[k, 1])
        reward[k] = step_reward(dist, spec.reward_shape, spec.reward_scale)

    m = spec.action_step
    steps = np.array(list(itertools.product((-m, 0, m), repeat=na)),
                     dtype=np.int64).reshape(-1, na)  # (A, n)
    strides = nb ** np.arange(na - 1, -1, -1, dtype=np.int64)
    offsets = steps @ strides
    dt = np.diff(t)
    omega = steps[None, :, :] * width[None, None, :] / dt[:, None, None]  # (K, A, n)
    A = steps.shape[0]

    # joint limits: the next bin stays on the grid; velocity limits per step and action
    on_grid = np.ones((S, A), dtype=bool)
    for j in range(na):
        nxt = idx[j][:, None] + steps[None, :, j]
        on_grid &= (nxt >= 0) & (nxt < nb)
        del nxt
    del idx
    slow = np.all(np.abs(omega) <= robot.arm_velocity_limit * (1 + 1e-12), axis=2)  # (K, A)

    acc_coef, quad_coef = torque_coefficients(robot, angles)
    u = _specific_force(pose[:K], acc[:K])  # (K, 3)
    w = np.concatenate((np.broadcast_to(rate[:K, None, 2:3], (K, A, 1)), omega), axis=2)
    prods = _products(w)  # (K, A, P)
    limit = robot.arm_effort_limit * (1 + 1e-12)
    mask = np.empty((K, S, A), dtype=bool)
    mask[:] = on_grid[None]
    mask &= slow[:, None, :]
    del on_grid
    if na == 2:  # as the 2-joint tables were always built: einsum over blocks of steps
        block = _tau_block(S, A, chunk)
        for k0 in range(0, K, block):
            k1 = min(K, k0 + block)
            for j in range(na):  # one joint at a time keeps the temporaries at (block, S, A)
                tau = np.einsum("sp,kap->ksa", quad_coef[:, j], prods[k0:k1])
                tau += np.einsum("sc,kc->ks", acc_coef[:, j], u[k0:k1])[:, :, None]
                np.abs(tau, out=tau)
                mask[k0:k1] &= tau <= limit[j]
                del tau
    else:  # the rate terms split by the pitch rate: elementwise per step, no product sums
        _mask_torques(mask, acc_coef, quad_coef, u, rate[:K, 2], dt, steps * width, limit)

    start = int(sum(np.argmin(np.abs(grid[j] - start_angles[j])) * strides[j]
                    for j in range(na)))
    if not mask[0, start].any():
        raise LearningError(f"no action is allowed in the start state (angles "
                            f"{np.round(angles[start], 4).tolist()} rad at t = {t[0]:g} s): every "
                            f"one exceeds an effort, velocity or joint limit")
    h = hashlib.sha256()
    for arr in (np.array([nb, m, start, n]), t, reward, np.packbits(mask)):
        h.update(np.ascontiguousarray(arr).data)
    h.update(spec.reward_shape.encode())
    if na != 2:  # two joints keep the fingerprint they always had
        h.update(np.array([na]).data)
    for arr in (t, p, pose, rate, acc, grid, angles, steps, offsets, omega, ee, reward, mask,
                acc_coef, quad_coef, branches):
        arr.setflags(write=False)
    return ArmMdp(spec=spec, t=t, target=p, base=pose, base_rate=rate, base_acc=acc,
                  joint_grid=grid, angles=angles, steps=steps, offsets=offsets, omega=omega,
                  ee=ee, reward=reward, mask=mask, start=start, start_angles=start_angles,
                  effort_limit=robot.arm_effort_limit.copy(),
                  velocity_limit=robot.arm_velocity_limit.copy(), reach=robot.reach,
                  ik_branches=branches, fingerprint=h.hexdigest(),
                  joint_names=tuple(j.name for j in robot.arm_joints), sizes=sizes,
                  _acc_coef=acc_coef, _quad_coef=quad_coef)


# ---------------------------------------------------------------------- exact optimum
@dataclass(frozen=True, eq=False)
class DpSolution:
    """The optimum of the MDP by backward induction over k.

    Attributes
    ----------
    value : ndarray (N, S)
        Optimal discounted return-to-go ``V_k(s)``; ``V_N-1 = 0`` and 0 at dead ends.
    policy : ndarray (K, S) int8 (int16 beyond 127 actions: five joints)
        An optimal action (the lowest index among ties), -1 at dead ends.
    discount : float
    start_return : float
        ``V_0(start)``, the best discounted return from the start state.
    """

    value: NDArray[np.float64]
    policy: NDArray[np.signedinteger]
    discount: float
    start_return: float


def policy_dtype(n_actions: int) -> type:
    """int8 up to 127 actions (1 to 4 joints), int16 beyond (5 joints: 243)."""
    return np.int8 if n_actions <= 127 else np.int16


def q_backup(mdp: ArmMdp, k: int, v_next: NDArray[np.float64],
             discount: float) -> NDArray[np.float64]:
    """One Bellman backup: ``Q_k(s, a) = r(k+1, s') + discount V_k+1(s')`` (S, A), -inf where
    masked."""
    nxt = np.clip(np.arange(mdp.n_states)[:, None] + mdp.offsets[None, :], 0, mdp.n_states - 1)
    q = mdp.reward[k + 1][nxt] + discount * v_next[nxt]
    return np.where(mdp.mask[k], q, -np.inf)


def solve_dp(mdp: ArmMdp, discount: float) -> DpSolution:
    """Exact optimum of the MDP with ``discount`` in [0, 1] by backward dynamic programming.

    Its tables (:attr:`TableSizes.dp_bytes`) are checked with the MDP's against the memory
    budget before they are allocated.

    Raises
    ------
    LearningError
        For a discount outside [0, 1], or tables larger than the memory budget.
    """
    if not (isinstance(discount, int | float) and 0.0 <= discount <= 1.0):
        raise LearningError(f"discount must be in [0, 1], got {discount!r}")
    check_budget(mdp.sizes, mdp.spec.memory_budget_gib, "the DP optimum", "dp_run_bytes")
    K, S = mdp.n_steps, mdp.n_states
    value = np.zeros((K + 1, S))
    policy = np.full((K, S), -1, dtype=policy_dtype(mdp.n_actions))
    for k in range(K - 1, -1, -1):
        q = q_backup(mdp, k, value[k + 1], discount)
        best = np.argmax(q, axis=1)
        v = q[np.arange(S), best]
        dead = ~np.isfinite(v)
        value[k] = np.where(dead, 0.0, v)
        policy[k] = np.where(dead, -1, best)
    value.setflags(write=False)
    policy.setflags(write=False)
    return DpSolution(value, policy, float(discount), float(value[0, mdp.start]))
