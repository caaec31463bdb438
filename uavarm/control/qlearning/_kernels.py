"""Compiled (numba) episode loop of the tabular Q-learner.

The loop is the only hot code: ``episodes * K`` updates of the paper's rule
``Q(s, a) += alpha (r + gamma max_a' Q(s', a') - Q(s, a))`` on tables of shape (K, S, A).
Randomness comes in as pre-drawn uniforms ``u (E, K)`` from the caller's
``numpy.random.Generator`` (one per step, drawn whether or not it is used), so the stream of an
episode depends only on its index: chunking and resuming cannot change the result. Masked
actions hold -inf in Q and allowed ones are finite, so neither loop reads a mask: the allowed
actions of a row are its finite entries, and a row of -inf is a dead end.
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit

VISITS_MAX = 65535  # visit counters (uint16) saturate here


@njit(cache=True, nogil=True)
def _scan(Q, k, s):
    """Row Q[k, s, :]: (argmax, max, max of the other entries); -1, -inf, -inf past the
    horizon. Masked entries hold -inf and never win; the lowest index wins ties."""
    K, _, A = Q.shape
    best_a = -1
    best = -np.inf
    second = -np.inf
    if k < K:
        for a in range(A):
            v = Q[k, s, a]
            if v > best:
                second = best
                best = v
                best_a = a
            elif v > second:
                second = v
    return best_a, best, second


@njit(cache=True, nogil=True)
def _rate(visits, k, s, a, alpha, harmonic):
    lr = alpha
    if harmonic:
        n = visits[k, s, a]
        if n < VISITS_MAX:
            n += 1
            visits[k, s, a] = n
        if 1.0 / n > lr:
            lr = 1.0 / n
    return lr


@njit(cache=True, nogil=True)
def run_episodes(Q, visits, reward, offsets, start, alpha, harmonic, gamma, eps, u, backward,
                 ep_reward):
    """Run ``len(eps)`` epsilon-greedy episodes from ``start``, updating Q and visits in place.

    Parameters
    ----------
    Q : float64 (K, S, A), -inf at masked actions and finite at allowed ones (so the allowed
        actions of a row are its finite entries, and a row of -inf is a dead end); visits :
        uint16 (K, S, A), counted only with the harmonic rate.
    reward : float64 (K + 1, S), the reward of arriving in s at k.
    offsets : int64 (A,), flat-state step of each action.
    eps : float64 (E,), exploration rate of each episode; u : float64 (E, K) in [0, 1): step k
        explores when ``u < eps`` and then takes allowed action number ``int(u / eps * n)`` of
        its n allowed ones (``u / eps`` is again uniform), else the greedy one (lowest index
        among ties).
    backward : replay each episode from its end instead of updating at each step.
    ep_reward : float64 (E,), out: mean step reward of each episode's behaviour.

    Returns
    -------
    int
        The number of Q updates made.

    Notes
    -----
    Each row Q[k, s, :] on the path is scanned once: the scan of the next row gives both the
    ``max Q'`` of the update and the next greedy action, and says whether it is a dead end; an
    exploring step reads the same row again, in cache. No mask is read: once the table is
    larger than the caches, the loop is bound by fetching the rows it lands on (a row of Q and
    a reward per update), not by arithmetic. In backward order only one entry of
    that row has changed since its scan, so its new maximum follows from the scan's best and
    second best without a second scan.
    """
    K, S, A = Q.shape
    path_s = np.empty(K, np.int64)
    path_a = np.empty(K, np.int64)
    path_r = np.empty(K, np.float64)
    nb_a = np.empty(K + 1, np.int64)  # scans of the rows at k = 0 .. n_steps
    nb_v = np.empty(K + 1, np.float64)
    nb_2 = np.empty(K + 1, np.float64)
    updates = 0
    for e in range(eps.shape[0]):
        s = start
        n_steps = 0
        total = 0.0
        ee = eps[e]
        best_a, best_v, second_v = _scan(Q, 0, s)
        nb_a[0] = best_a
        nb_v[0] = best_v
        nb_2[0] = second_v
        for k in range(K):
            if best_v == -np.inf:
                break  # dead end (every action masked): the episode stops
            x = u[e, k]
            act = best_a
            if x < ee:  # the allowed actions are the finite entries of the row just scanned
                n_ok = 0
                for a in range(A):
                    if Q[k, s, a] > -np.inf:
                        n_ok += 1
                pick = int(x / ee * n_ok)
                for a in range(A):
                    if Q[k, s, a] > -np.inf:
                        if pick == 0:
                            act = a
                            break
                        pick -= 1
            s2 = s + offsets[act]
            r = reward[k + 1, s2]
            total += r
            best_a, best_v, second_v = _scan(Q, k + 1, s2)
            if backward:
                path_s[n_steps] = s
                path_a[n_steps] = act
                path_r[n_steps] = r
                nb_a[k + 1] = best_a
                nb_v[k + 1] = best_v
                nb_2[k + 1] = second_v
            else:
                nxt = best_v if best_v > -np.inf else 0.0
                lr = _rate(visits, k, s, act, alpha, harmonic)
                Q[k, s, act] += lr * (r + gamma * nxt - Q[k, s, act])
            n_steps += 1
            s = s2
        if backward:
            new_v = 0.0  # value written into row k + 1 by the previous (later) update
            for k in range(n_steps - 1, -1, -1):
                if k + 1 == n_steps:
                    m = nb_v[k + 1]  # untouched row (horizon: -inf, dead end: -inf)
                else:
                    other = nb_2[k + 1] if path_a[k + 1] == nb_a[k + 1] else nb_v[k + 1]
                    m = new_v if new_v > other else other
                nxt = m if m > -np.inf else 0.0
                s = path_s[k]
                act = path_a[k]
                lr = _rate(visits, k, s, act, alpha, harmonic)
                new_v = Q[k, s, act] + lr * (path_r[k] + gamma * nxt - Q[k, s, act])
                Q[k, s, act] = new_v
        updates += n_steps
        ep_reward[e] = total / n_steps if n_steps > 0 else 0.0
    return updates


@njit(cache=True, nogil=True)
def greedy_path(Q, offsets, start, states):
    """Follow the greedy policy of Q from ``start`` without exploration (lowest index among
    ties, as :func:`run_episodes`' greedy step) until the horizon or a dead end (a row of -inf).

    ``states`` : int64 (K + 1,), out: the states visited, from k = 0. Returns how many (K + 1
    when the path is complete). K row scans: about the cost of one episode.
    """
    K = Q.shape[0]
    s = start
    states[0] = s
    n = 1
    for k in range(K):
        a, _, _ = _scan(Q, k, s)
        if a < 0:
            break
        s = s + offsets[a]
        states[n] = s
        n += 1
    return n


_WARM = {"seconds": None}


def warmup() -> float:
    """Compile (or load from numba's cache) :func:`run_episodes` and :func:`greedy_path` on a
    tiny MDP.

    Returns the seconds the first call took (0.0 on later calls), so that compile time stays
    out of measured training times.
    """
    if _WARM["seconds"] is not None:
        return 0.0
    t0 = time.perf_counter()
    K, S, A = 2, 4, 9
    Q = np.full((K, S, A), -np.inf)
    Q[:, :, A // 2] = 0.0
    visits = np.zeros((K, S, A), np.uint16)
    reward = np.ones((K + 1, S))
    offsets = np.zeros(A, np.int64)
    reward.setflags(write=False)  # as the MDP's tables: numba types read-only arrays apart
    offsets.setflags(write=False)
    eps = np.full(1, 0.5)
    u = np.full((1, K), 0.25)
    out = np.zeros(1)
    for backward in (False, True):
        for harmonic in (False, True):
            run_episodes(Q, visits, reward, offsets, 0, 0.5, harmonic, 0.9, eps, u, backward,
                         out)
    greedy_path(Q, offsets, 0, np.empty(K + 1, np.int64))
    _WARM["seconds"] = time.perf_counter() - t0
    return _WARM["seconds"]
