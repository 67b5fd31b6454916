"""Small segment files with simulator states, for trying the labeling page and for its tests and benchmark."""

from __future__ import annotations

import os
from typing import Any

import numpy as np


def metaworld_segments(
    env_id: str = "drawer-open-v3",
    n_segments: int = 8,
    segment_length: int = 16,
    seed: int = 0,
    out: str | os.PathLike | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> Any:
    """Segments of smoothed random Meta-World behaviour, one per episode, with the simulator state before each
    segment's first step (dataset key ``sim_state``) and a ``score`` (the segment's return) so the file is a valid
    :class:`~sb3_cpl.data.dataset.PreferenceDataset` without pairs.

    :param env_id: a Meta-World task id
    :param n_segments: number of segments (one episode each)
    :param segment_length: steps per segment
    :param seed: seed of the episodes and actions
    :param out: write the dataset here (atomically) when given
    :param env_kwargs: keyword arguments of the env (recorded in the metadata)
    :return: the dataset
    """
    import gymnasium as gym

    import sb3_cpl  # noqa: F401  (registers the Meta-World ids)
    from sb3_cpl.data.dataset import PreferenceDataset

    kwargs = dict(env_kwargs or {})
    env = gym.make(env_id, **kwargs)
    rng = np.random.default_rng(seed)
    obs_l, act_l, rew_l, sim_l, start_l, next_l = [], [], [], [], [], []
    low, high = env.action_space.low, env.action_space.high  # type: ignore[attr-defined]
    for i in range(n_segments):
        obs, _ = env.reset(seed=seed * 1000 + i)
        start = int(rng.integers(0, 8))
        action = np.zeros_like(low)
        for _ in range(start):  # a few steps in, so segments start at different steps
            action = np.clip(0.8 * action + 0.4 * rng.normal(size=low.shape), low, high)
            obs, *_ = env.step(action)
        sim_l.append(env.unwrapped.get_sim_state())  # type: ignore[attr-defined]
        o_seg, a_seg, r_seg = [], [], []
        for _ in range(segment_length):
            action = np.clip(0.8 * action + 0.4 * rng.normal(size=low.shape), low, high).astype(np.float32)
            o_seg.append(obs)
            a_seg.append(action)
            obs, r, *_ = env.step(action)
            r_seg.append(r)
        obs_l.append(o_seg)
        act_l.append(a_seg)
        rew_l.append(r_seg)
        next_l.append(obs)
        start_l.append(start)
    env.close()
    reward = np.asarray(rew_l, dtype=np.float32)
    data = PreferenceDataset(
        obs=np.asarray(obs_l, dtype=np.float32),
        action=np.asarray(act_l, dtype=np.float32),
        reward=reward,
        score=reward.sum(axis=1),
        next_obs=np.asarray(next_l, dtype=np.float32),
        sim_state=np.asarray(sim_l, dtype=np.float64),
        metadata={
            "env_id": env_id,
            "env_kwargs": kwargs,
            "generator": "sb3_cpl.label.demo.metaworld_segments",
            "teacher": "return",
            "segment_length": segment_length,
            "seed": seed,
            "segments": {"episode": list(range(n_segments)), "start": start_l},
        },
        source=None if out is None else str(out),
    )
    if out is not None:
        data.save(out)
    return data
