"""Cutting rollouts into segments: how many per episode, and where they start."""

from __future__ import annotations

import numpy as np


def segments_per_episode(n_segments: int, n_episodes: int) -> np.ndarray:
    """Spread ``n_segments`` over ``n_episodes`` as evenly as possible (the first episodes get the remainder).

    :param n_segments: total number of segments
    :param n_episodes: number of episodes
    :return: (n_episodes,) int64 counts summing to ``n_segments``
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    if n_segments < 1:
        raise ValueError(f"n_segments must be >= 1, got {n_segments}")
    counts = np.full(n_episodes, n_segments // n_episodes, dtype=np.int64)
    counts[: n_segments % n_episodes] += 1
    return counts


def sample_starts(episode_length: int, segment_length: int, count: int, rng: np.random.Generator) -> np.ndarray:
    """Start indices of ``count`` segments of ``segment_length`` steps in an episode of ``episode_length`` steps.

    Starts are uniform over ``[0, episode_length - segment_length]``, distinct while there are
    enough of them, and sorted.

    :param episode_length: number of steps of the episode T
    :param segment_length: number of steps of a segment L (<= T)
    :param count: number of segments
    :param rng: random generator
    :return: (count,) int64 sorted starts; empty when the episode is shorter than a segment
    """
    n_starts = episode_length - segment_length + 1
    if count == 0 or n_starts < 1:
        return np.zeros(0, dtype=np.int64)
    starts = rng.choice(n_starts, size=count, replace=count > n_starts)
    return np.sort(starts).astype(np.int64)
