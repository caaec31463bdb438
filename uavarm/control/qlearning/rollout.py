"""Rollouts of a policy: on the grid (the MDP itself) and through the Pinocchio dynamics.

:func:`rollout_q` / :func:`rollout_policy` follow the greedy policy of a Q-table (or a DP policy)
from the start state and keep the torque of every chosen action: that torque sequence is the
controller's output. :func:`simulate_torques` runs it through the arm's forward dynamics (ABA
equivalent, base prescribed by the base trajectory) at a fine step with semi-implicit Euler:

* ``open_loop``: the step torques held over each control period (zero-order hold), starting at the
  first action's joint velocity. The MDP's motion model has velocity jumps at the step
  boundaries that its torques do not contain, so this replay drifts; it is reported as measured.
* ``tracked``: the same feedforward plus computed-torque feedback toward the grid motion (the bin
  angles joined by straight lines in time), ``tau = tau_k + M_aa (wn^2 e + 2 wn de)``, clipped to
  the effort limits. This is feedback on the planned grid motion, named as such in every result.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planners.trajectory import BaseTrajectory
from uavarm.control.qlearning.mdp import ArmMdp
from uavarm.metrics import TrackingMetrics, discounted_return, step_reward, tracking_metrics
from uavarm.model import N_BASE, AerialManipulator

DEPART_M = 0.1  # [m] EE error at which a dynamic rollout counts as having left the target
LOST_RAD = 1.0  # [rad] beyond a joint limit by this much, integration stops (angles frozen)


@dataclass(frozen=True, eq=False)
class GridRollout:
    """A rollout on the grid (n = N samples when complete, fewer after a dead end).

    Attributes
    ----------
    t : ndarray (n,)            sample times [s]
    states : ndarray (n,)       flat grid states
    q : ndarray (n, n_arm)      arm angles [rad]
    actions : ndarray (n-1,)    action indices
    tau : ndarray (n-1, n_arm)  torques of the chosen actions [N m], the controller's output
    ee : ndarray (n, 2)         EE world positions [m]
    target : ndarray (n, 2)     target positions [m]
    rewards : ndarray (n-1,)    rewards of the steps
    discounted_return : float   ``sum_k discount^k r_k``
    complete : bool             False when a dead end stopped the rollout
    metrics : TrackingMetrics   over the whole target (:func:`path_figures`)
    """

    t: NDArray[np.float64]
    states: NDArray[np.int64]
    q: NDArray[np.float64]
    actions: NDArray[np.int64]
    tau: NDArray[np.float64]
    ee: NDArray[np.float64]
    target: NDArray[np.float64]
    rewards: NDArray[np.float64]
    discounted_return: float
    complete: bool
    metrics: TrackingMetrics


def path_figures(mdp: ArmMdp, states: NDArray[np.integer],
                 discount: float) -> tuple[NDArray[np.float64], float, TrackingMetrics]:
    """Step rewards, discounted return and tracking figures of a grid path (states from k = 0).

    The figures are over the whole target: a path stopped by a dead end after n < N samples
    counts the other samples as missed (distance = reach, reward 0), so a short path cannot
    look better than a complete one.
    """
    st = np.asarray(states, dtype=np.int64)
    n = st.size
    idx = np.arange(n)
    rewards = mdp.reward[idx[1:], st[1:]]
    metrics = tracking_metrics(mdp.ee[idx, st], mdp.target[:n], mdp.reach,
                               rewards=rewards if n > 1 else np.zeros(0),
                               samples=mdp.n_samples)
    return rewards, discounted_return(rewards, discount), metrics


def _rollout(mdp: ArmMdp, choose, discount: float) -> GridRollout:
    K = mdp.n_steps
    states, actions = [mdp.start], []
    s = mdp.start
    for k in range(K):
        a = int(choose(k, s))
        if a < 0 or not mdp.mask[k, s, a]:
            break
        actions.append(a)
        s = s + int(mdp.offsets[a])
        states.append(s)
    st = np.array(states, dtype=np.int64)
    ac = np.array(actions, dtype=np.int64)
    n = st.size
    idx = np.arange(n)
    rewards, ret, metrics = path_figures(mdp, st, discount)
    tau = mdp.torque(idx[:-1], st[:-1], ac) if n > 1 else np.zeros((0, mdp.n_arm))
    return GridRollout(t=mdp.t[:n].copy(), states=st, q=mdp.angles[st], actions=ac, tau=tau,
                       ee=mdp.ee[idx, st], target=mdp.target[:n].copy(), rewards=rewards,
                       discounted_return=ret, complete=n == K + 1, metrics=metrics)


def rollout_q(mdp: ArmMdp, q: NDArray[np.float64], discount: float) -> GridRollout:
    """The greedy rollout of a Q-table (K, S, A): the best allowed action, lowest index among
    ties."""
    def choose(k: int, s: int) -> int:
        allowed = mdp.mask[k, s]
        if not allowed.any():
            return -1
        return int(np.argmax(np.where(allowed, q[k, s], -np.inf)))

    return _rollout(mdp, choose, discount)


def rollout_policy(mdp: ArmMdp, policy: NDArray[np.integer], discount: float) -> GridRollout:
    """The rollout of a policy table (K, S) of action indices (-1: stop)."""
    return _rollout(mdp, lambda k, s: int(policy[k, s]), discount)


@dataclass(frozen=True, eq=False)
class DynamicRollout:
    """A torque sequence run through the arm dynamics with the base prescribed.

    Attributes
    ----------
    mode : str                  "open_loop" or "tracked" (computed-torque feedback)
    feedback_hz : float         natural frequency of the feedback [Hz] (0 for open loop)
    t : ndarray (n,)            control sample times [s]
    q, qd : ndarray (n, n_arm)  arm angles [rad] and rates [rad/s] at the samples
    ee, target : ndarray (n, 2) EE and target [m]
    t_fine : ndarray (m,)       integration times [s]
    tau_fine : ndarray (m, n_arm)  applied torques [N m] over [t_fine[i], t_fine[i] + h)
    metrics : TrackingMetrics   of ee against target
    grid_deviation_rad : float  largest |q - grid motion| at the samples [rad]
    joint_limit_excess_rad : float  largest excursion beyond a joint limit [rad] (0: none)
    saturated_fraction : float  share of integration steps with a torque at its limit
    departs_at_s : float        first sample time with an EE error above 0.1 m (nan: never)
    lost_at_s : float           when the arm left its joint range by more than 1 rad (nan:
                                never); the integration stops there and the angles stay frozen
    """

    mode: str
    feedback_hz: float
    t: NDArray[np.float64]
    q: NDArray[np.float64]
    qd: NDArray[np.float64]
    ee: NDArray[np.float64]
    target: NDArray[np.float64]
    t_fine: NDArray[np.float64]
    tau_fine: NDArray[np.float64]
    metrics: TrackingMetrics
    grid_deviation_rad: float
    joint_limit_excess_rad: float
    saturated_fraction: float
    departs_at_s: float
    lost_at_s: float

    def summary(self) -> dict:
        """Plain-data figures (JSON-ready)."""
        return {"mode": self.mode, "feedback_hz": self.feedback_hz, **self.metrics.as_dict(),
                "grid_deviation_rad": self.grid_deviation_rad,
                "joint_limit_excess_rad": self.joint_limit_excess_rad,
                "saturated_fraction": self.saturated_fraction,
                "departs_at_s": None if np.isnan(self.departs_at_s) else self.departs_at_s,
                "lost_at_s": None if np.isnan(self.lost_at_s) else self.lost_at_s,
                "max_abs_tau_Nm": np.abs(self.tau_fine).max(axis=0).tolist()
                if self.tau_fine.size else [0.0] * self.q.shape[1]}


def simulate_torques(robot: AerialManipulator, base: BaseTrajectory, mdp: ArmMdp,
                     grid: GridRollout, *, substeps: int = 20,
                     feedback_hz: float = 0.0) -> DynamicRollout:
    """Run a grid rollout's torques through ``robot.arm_forward_dynamics``.

    Parameters
    ----------
    robot, base, mdp
        The robot, the prescribed base trajectory (evaluated at every integration step) and
        the MDP the rollout came from.
    grid
        The grid rollout whose torques are applied.
    substeps
        Semi-implicit Euler steps per control period.
    feedback_hz
        0: open-loop replay. > 0: computed-torque feedback toward the grid motion with natural
        frequency ``feedback_hz`` and damping ratio 1, torques clipped to the effort limits.
    """
    if substeps < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps}")
    n = grid.t.size
    K = n - 1
    na = mdp.n_arm
    omega = (np.diff(grid.q, axis=0) / np.diff(grid.t)[:, None]) if K else np.zeros((0, na))
    frac = np.arange(substeps) / substeps
    t_fine = (grid.t[:-1, None] + np.diff(grid.t)[:, None] * frac[None, :]).ravel()
    b = base.at(t_fine)
    bq = np.column_stack((b.x, b.z, b.pitch))
    bv = np.column_stack((b.xd, b.zd, b.pitchd))
    ba = np.column_stack((b.xdd, b.zdd, b.pitchdd))
    wn = 2.0 * np.pi * feedback_hz
    kp, kd = wn * wn, 2.0 * wn
    lim = robot.arm_effort_limit
    qa = grid.q[0].copy()
    va = omega[0].copy() if K else np.zeros(na)
    qs, vs = [qa.copy()], [va.copy()]
    taus = np.empty((t_fine.size, na))
    sat = 0
    lost, lost_at = False, np.nan
    qfull = np.zeros(robot.nq)
    vfull = np.zeros(robot.nv)
    i = 0
    for k in range(K):
        h = (grid.t[k + 1] - grid.t[k]) / substeps
        for j in range(substeps):
            qfull[:N_BASE] = bq[i]
            qfull[N_BASE:] = qa
            vfull[:N_BASE] = bv[i]
            vfull[N_BASE:] = va
            tau = grid.tau[k]
            if feedback_hz > 0.0:
                e = grid.q[k] + omega[k] * (j * h) - qa
                de = omega[k] - va
                m_aa = robot.mass_matrix(qfull)[N_BASE:, N_BASE:]
                tau = np.clip(tau + m_aa @ (kp * e + kd * de), -lim, lim)
                sat += bool(np.any(np.abs(tau) >= lim * (1 - 1e-9)))
            taus[i] = tau
            if not lost:
                acc = robot.arm_forward_dynamics(qfull, vfull, ba[i], tau)
                va = va + h * acc
                qa = qa + h * va
                over = np.maximum(qa - robot.arm_upper, robot.arm_lower - qa).max()
                if not np.all(np.isfinite(qa)) or over > LOST_RAD:
                    lost = True  # freeze: the arm has left its joint range (it would tumble)
                    qa, va = qs[-1].copy(), np.zeros(na)
                    lost_at = float(grid.t[k])
            i += 1
        qs.append(qa.copy())
        vs.append(va.copy())
    q = np.array(qs)
    qd = np.array(vs)
    bk = base.at(grid.t)
    poses = np.column_stack((bk.x, bk.z, bk.pitch))
    ee_body = robot.ee_in_body_batch(q)
    ee = np.array([robot.body_to_world(poses[k], ee_body[k]) for k in range(n)])
    d = np.hypot(*(ee - grid.target).T)
    rewards = step_reward(d[1:] if n > 1 else d, mdp.spec.reward_shape, mdp.spec.reward_scale)
    metrics = tracking_metrics(ee, grid.target, mdp.reach, rewards=rewards)
    excess = np.maximum(q - robot.arm_upper, robot.arm_lower - q).max()
    return DynamicRollout(
        mode="tracked" if feedback_hz > 0 else "open_loop", feedback_hz=float(feedback_hz),
        t=grid.t.copy(), q=q, qd=qd, ee=ee, target=grid.target.copy(), t_fine=t_fine,
        tau_fine=taus, metrics=metrics,
        grid_deviation_rad=float(np.abs(q - grid.q).max()),
        joint_limit_excess_rad=float(max(0.0, excess)),
        saturated_fraction=sat / max(1, t_fine.size),
        departs_at_s=float(grid.t[np.argmax(d > DEPART_M)]) if np.any(d > DEPART_M) else np.nan,
        lost_at_s=lost_at)
