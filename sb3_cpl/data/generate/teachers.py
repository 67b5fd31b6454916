"""Synthetic teachers: segment scores (``return``, ``regret``) and noisy preference labels.

- ``return``: the discounted sum of the segment's rewards, ``sum_t gamma^t r_t``.
- ``regret``: the sum of the segment's optimal advantages (the preference model CPL is derived from),
  ``sum_t gamma^t r_t + gamma^L V*(s_L) - V*(s_0)``, where ``s_0`` is the state at the start of the
  segment, ``s_L`` the state after its last action, and ``V*`` is estimated by rolling out an expert
  from the restored simulator state (:func:`expert_value`). The environments are deterministic, so
  one rollout per state suffices. Alternatively ``V*(s) = min_i Q_i(s, pi(s))`` from a trained SB3
  actor-critic (SAC, TD3, DDPG: :func:`critic_value`), which needs no simulator state.

Labels follow the dataset's convention: ``label = P(segment pairs[:, 1] is preferred)``, so 1 means
the *second* segment wins and 0.5 is a tie.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

TEACHERS = ("return", "regret")


def check_label_noise(temperature: float, mistake_rate: float, tie_tolerance: float) -> None:
    """Raise a ValueError naming the first bad label-noise option (the dataset generator's and the loop's).

    :param temperature: Bradley-Terry temperature, a finite number >= 0
    :param mistake_rate: probability of flipping a label, in [0, 1]
    :param tie_tolerance: score differences labelled 0.5, a finite number >= 0
    """
    for name, value in (("temperature", temperature), ("tie_tolerance", tie_tolerance)):
        if not (float(value) >= 0 and math.isfinite(float(value))):  # NaN fails every comparison
            raise ValueError(f"{name} must be a finite number >= 0, got {value}")
    if not 0.0 <= mistake_rate <= 1.0:
        raise ValueError(f"mistake_rate must lie in [0, 1], got {mistake_rate}")


def check_teacher(teacher: str) -> str:
    """Return ``teacher`` when known, else raise a ValueError naming the known teachers.

    :param teacher: ``return`` or ``regret``
    """
    if teacher not in TEACHERS:
        import difflib

        close = difflib.get_close_matches(teacher, TEACHERS, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ValueError(f"unknown teacher {teacher!r}{hint} (choose one of {', '.join(TEACHERS)})")
    return teacher


def discounted_sum(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """``sum_t gamma^t r_t`` over the last axis.

    :param rewards: (..., L) rewards
    :param gamma: discount in [0, 1]
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    discounts = gamma ** np.arange(rewards.shape[-1], dtype=np.float64)
    return rewards @ discounts


def return_scores(rewards: np.ndarray, gamma: float = 1.0) -> np.ndarray:
    """The ``return`` teacher's score of each segment: its discounted sum of rewards.

    :param rewards: (N, L) segment rewards
    :param gamma: discount
    """
    return discounted_sum(rewards, gamma)


def regret_scores(rewards: np.ndarray, v_start: np.ndarray, v_end: np.ndarray, gamma: float) -> np.ndarray:
    """The ``regret`` teacher's score: ``sum_t gamma^t r_t + gamma^L V*(s_L) - V*(s_0)`` per segment.

    :param rewards: (N, L) segment rewards
    :param v_start: (N,) ``V*(s_0)``, the expert's value at the segment's first state
    :param v_end: (N,) ``V*(s_L)``, the expert's value at the state after the segment's last action
        (0 where the episode terminated there)
    :param gamma: discount
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    length = rewards.shape[-1]
    return discounted_sum(rewards, gamma) + gamma**length * np.asarray(v_end, dtype=np.float64) - np.asarray(v_start)


def expert_value(
    env: Any,
    state: np.ndarray,
    expert: Callable[[np.ndarray], np.ndarray],
    horizon: int,
    gamma: float,
    bootstrap_tail: bool = False,
) -> float:
    """Estimate ``V*(s)`` by restoring the simulator state ``s`` and rolling out the expert.

    ``V = sum_{k < H} gamma^k r_k`` over ``horizon`` steps (stopping early if the episode
    terminates; time limits are ignored since the value is that of the state, not of the episode).
    With ``bootstrap_tail`` the rest of the infinite discounted sum is approximated by assuming the
    last reward persists, ``+ gamma^H r_{H-1} / (1 - gamma)``: the scripted Meta-World experts hold
    the solved state, so their reward is nearly constant once the task is done.

    :param env: an environment whose ``unwrapped`` has ``set_sim_state(state) -> obs`` and ``step``
    :param state: a vector from the env's ``get_sim_state()``
    :param expert: ``obs -> action``
    :param horizon: rollout length H >= 1
    :param gamma: discount in [0, 1)
    :param bootstrap_tail: add the tail estimate (needs gamma < 1)
    """
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    base = env.unwrapped
    if not hasattr(base, "set_sim_state"):
        raise TypeError(
            f"{type(base).__name__} cannot restore simulator states (no set_sim_state); the regret teacher needs it"
        )
    obs = base.set_sim_state(state)
    value, discount, reward = 0.0, 1.0, 0.0
    for _ in range(horizon):
        obs, reward, terminated, _, _ = base.step(expert(obs))
        value += discount * float(reward)
        discount *= gamma
        if terminated:
            return value
    if bootstrap_tail:
        if gamma >= 1.0:
            raise ValueError("bootstrap_tail needs gamma < 1")
        value += discount * float(reward) / (1.0 - gamma)
    return value


def critic_value(model: Any, obs: np.ndarray, batch_size: int = 4096) -> np.ndarray:
    """``V(s) = min_i Q_i(s, pi(s))`` from a trained SB3 off-policy actor-critic (SAC, TD3, DDPG).

    :param model: the SB3 model (its ``policy`` must have ``critic`` and ``_predict``)
    :param obs: (n, \\*obs_shape) observations
    :param batch_size: observations per forward pass
    :return: (n,) float64 values
    """
    import torch as th

    policy = getattr(model, "policy", None)
    if policy is None or not hasattr(policy, "critic"):
        raise TypeError(f"critic values need an SB3 actor-critic such as SAC or TD3, got {type(model).__name__}")
    out = []
    with th.no_grad():
        for i in range(0, len(obs), batch_size):
            obs_t, _ = policy.obs_to_tensor(np.asarray(obs[i : i + batch_size]))
            action = policy._predict(obs_t, deterministic=True)  # in the squashed/scaled space the critic was trained on
            q = th.cat(policy.critic(obs_t, action), dim=1)
            out.append(q.min(dim=1).values.cpu().numpy().astype(np.float64))
    return np.concatenate(out) if out else np.zeros(0)


def random_pairs(n_segments: int, n_pairs: int, rng: np.random.Generator) -> np.ndarray:
    """``n_pairs`` pairs of distinct segments; each segment is used at most once when ``2 * n_pairs <= n_segments``.

    :param n_segments: number of segments N
    :param n_pairs: number of pairs M
    :param rng: random generator
    :return: (M, 2) int64 indices
    """
    if n_segments < 2:
        raise ValueError(f"pairs need at least 2 segments, got {n_segments}")
    if 2 * n_pairs <= n_segments:
        return rng.permutation(n_segments)[: 2 * n_pairs].reshape(n_pairs, 2).astype(np.int64)
    first = rng.integers(n_segments, size=n_pairs)
    second = (first + rng.integers(1, n_segments, size=n_pairs)) % n_segments  # never equal to first
    return np.stack([first, second], axis=1).astype(np.int64)


def label_pairs(
    scores: np.ndarray,
    pairs: np.ndarray,
    rng: np.random.Generator,
    temperature: float = 0.0,
    mistake_rate: float = 0.0,
    tie_tolerance: float = 0.0,
) -> np.ndarray:
    """Preference labels ``P(pairs[:, 1] wins)`` from scores, with optional noise.

    - ``temperature == 0``: hard labels, 1 when the second score is higher, 0 when lower;
    - ``temperature > 0``: Bradley-Terry sampling, the second wins with probability
      ``sigmoid((score_1 - score_0) / temperature)``;
    - ties (``|score_1 - score_0| <= tie_tolerance``) are labelled 0.5;
    - then each non-tie label is flipped with probability ``mistake_rate``.

    :param scores: (N,) teacher scores
    :param pairs: (M, 2) segment indices
    :param rng: random generator (Bradley-Terry sampling and mistakes)
    :param temperature: Bradley-Terry temperature (0: deterministic)
    :param mistake_rate: probability of flipping a label, in [0, 1]
    :param tie_tolerance: score differences up to this are ties
    :return: (M,) float32 labels in {0, 0.5, 1}
    """
    if temperature < 0:
        raise ValueError(f"temperature must be >= 0, got {temperature}")
    if not 0.0 <= mistake_rate <= 1.0:
        raise ValueError(f"mistake_rate must lie in [0, 1], got {mistake_rate}")
    scores = np.asarray(scores, dtype=np.float64)
    diff = scores[pairs[:, 1]] - scores[pairs[:, 0]]
    if temperature > 0:
        p_second = 0.5 * (1.0 + np.tanh(diff / (2.0 * temperature)))  # sigmoid(diff / T), overflow-free
        label = (rng.random(diff.shape) < p_second).astype(np.float64)
    else:
        label = (diff > 0).astype(np.float64)
    tie = np.abs(diff) <= tie_tolerance
    label[tie] = 0.5
    if mistake_rate > 0:
        flip = (rng.random(diff.shape) < mistake_rate) & ~tie
        label[flip] = 1.0 - label[flip]
    return label.astype(np.float32)


def label_agreement(scores_a: np.ndarray, scores_b: np.ndarray, pairs: np.ndarray) -> float:
    """Fraction of pairs on which two teachers' hard labels agree (a tie agrees only with a tie).

    :param scores_a: (N,) scores of the first teacher
    :param scores_b: (N,) scores of the second teacher
    :param pairs: (M, 2) segment indices
    """
    if len(pairs) == 0:
        return float("nan")
    da = np.sign(scores_a[pairs[:, 1]] - scores_a[pairs[:, 0]])
    db = np.sign(scores_b[pairs[:, 1]] - scores_b[pairs[:, 0]])
    return float(np.mean(da == db))
