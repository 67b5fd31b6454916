"""The toy preference datasets: behaviour on :class:`~sb3_cpl.envs.point.PointGoalEnv`, labelled by its return.

The behaviour data mixes an expert (heading for the goal) with distractors (heading for a random decoy point), so
behaviour cloning on all of it averages the two and stalls short of the goal, while preferences (segments that
make more progress towards the goal win) single out the expert's actions. ``toy`` and ``toy-image`` in
:func:`sb3_cpl.data.named.resolve`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_cpl.data.dataset import PreferenceDataset
from sb3_cpl.data.spaces import space_from_spec, spaces_to_metadata
from sb3_cpl.distributions import clipped_gaussian_log_prob_np
from sb3_cpl.envs.point import PointGoalEnv
from sb3_cpl.envs.point_image import TOY_IMAGE_SIZE, render_point_obs


def make_point_dataset(
    n_episodes: int = 300,
    episode_length: int = 40,
    segment_length: int = 20,
    n_pairs: int = 2000,
    expert_fraction: float = 0.3,
    action_noise: float = 0.3,
    seed: int = 0,
) -> PreferenceDataset:
    """Behaviour data on :class:`~sb3_cpl.envs.point.PointGoalEnv` with return-teacher preferences (a toy stand-in for [data]).

    Each episode follows the expert with probability ``expert_fraction`` and otherwise heads for a
    random decoy point; Gaussian noise is added to every action. Episodes are cut into segments of
    ``segment_length``; each segment's score is its return (progress made towards the goal), and
    ``n_pairs`` random pairs get hard labels from the scores. With ``action_noise > 0`` every step's
    ``behaviour_log_prob`` is the clipped-Gaussian log-likelihood of its action around the episode's heading
    (:func:`~sb3_cpl.distributions.clipped_gaussian_log_prob_np`, actions clipped to [-1, 1]).

    :param n_episodes: behaviour episodes
    :param episode_length: steps per episode (episodes do not stop at the goal)
    :param segment_length: steps per segment (must divide ``episode_length``)
    :param n_pairs: labelled pairs
    :param expert_fraction: probability that an episode is driven by the expert
    :param action_noise: std of the Gaussian noise on actions
    :param seed: seed of everything
    """
    if episode_length % segment_length:
        raise ValueError(f"segment_length={segment_length} must divide episode_length={episode_length}")
    rng = np.random.default_rng(seed)
    env = PointGoalEnv()
    obs_all = np.zeros((n_episodes, episode_length, 4), dtype=np.float32)
    act_all = np.zeros((n_episodes, episode_length, 2), dtype=np.float32)
    rew_all = np.zeros((n_episodes, episode_length), dtype=np.float32)
    next_all = np.zeros((n_episodes, episode_length, 4), dtype=np.float32)
    mean_all = np.zeros((n_episodes, episode_length, 2), dtype=np.float64)
    successes = 0
    for ep in range(n_episodes):
        obs, _ = env.reset(seed=int(rng.integers(2**31)))
        target = obs[2:] if rng.random() < expert_fraction else rng.uniform(-1.0, 1.0, size=2)
        reached = False
        for t in range(episode_length):
            direction = target - obs[:2]
            direction = direction / max(float(np.linalg.norm(direction)), 0.1)
            action = np.clip(direction + action_noise * rng.standard_normal(2), -1.0, 1.0).astype(np.float32)
            mean_all[ep, t] = direction
            next_obs, reward, success, _, _ = env.step(action)
            reached = reached or success
            obs_all[ep, t], act_all[ep, t], rew_all[ep, t], next_all[ep, t] = obs, action, reward, next_obs
            obs = next_obs
        successes += reached
    k = episode_length // segment_length
    seg_obs = obs_all.reshape(n_episodes * k, segment_length, 4)
    seg_act = act_all.reshape(n_episodes * k, segment_length, 2)
    seg_rew = rew_all.reshape(n_episodes * k, segment_length)
    seg_next = next_all[:, segment_length - 1 :: segment_length].reshape(n_episodes * k, 4)
    blp = None
    if action_noise > 0:
        blp = clipped_gaussian_log_prob_np(act_all, mean_all, action_noise, -1.0, 1.0)
        blp = blp.reshape(n_episodes * k, segment_length).astype(np.float32)
    score = seg_rew.sum(axis=1)
    n = seg_obs.shape[0]
    pairs = np.stack([rng.integers(n, size=n_pairs), rng.integers(n, size=n_pairs)], axis=1)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    label = 0.5 * (np.sign(score[pairs[:, 1]] - score[pairs[:, 0]]) + 1.0)
    metadata = {
        **spaces_to_metadata(env.observation_space, env.action_space),
        "env_id": "PointGoal-v0",
        "teacher": "return",
        "segment_length": segment_length,
        "behaviour": {"expert_fraction": expert_fraction, "action_noise": action_noise, "episode_length": episode_length},
        "behaviour_success_rate": successes / n_episodes,
        "seed": seed,
        "generator": "sb3_cpl.data.toy.make_point_dataset",
        "segments": {
            "episode": np.repeat(np.arange(n_episodes), k).tolist(),
            "start": np.tile(np.arange(k) * segment_length, n_episodes).tolist(),
        },
    }
    return PreferenceDataset(
        seg_obs,
        seg_act,
        pairs=pairs,
        label=label,
        score=score,
        reward=seg_rew,
        next_obs=seg_next,
        metadata=metadata,
        behaviour_log_prob=blp,
    )


def make_point_image_dataset(size: int = TOY_IMAGE_SIZE, n_episodes: int = 600, **kwargs: Any) -> PreferenceDataset:
    """The toy preference dataset with pictures as observations and the 4-number states in ``state``.

    :param size: side of the pictures in pixels
    :param n_episodes: behaviour episodes (twice the state task's default: a CNN needs more frames than an MLP)
    :param kwargs: more arguments of :func:`make_point_dataset` (``n_pairs``, ``seed``, ...)
    """
    data = make_point_dataset(n_episodes=n_episodes, **kwargs)
    assert data.next_obs is not None
    metadata = {**data.metadata, "env_id": "PointGoalImage-v0", "obs_type": "pixels", "image": {"size": int(size)}}
    metadata["generator"] = "sb3_cpl.data.toy.make_point_image_dataset"
    pixels = spaces.Box(0, 255, (3, size, size), np.uint8)
    metadata.update(spaces_to_metadata(pixels, space_from_spec(data.metadata["space_specs"]["action"])))
    metadata["spaces"]["state_observation"] = data.metadata["spaces"]["observation"]
    return PreferenceDataset(
        render_point_obs(data.obs, size),
        data.action,
        pairs=data.pairs,
        label=data.label,
        score=data.score,
        reward=data.reward,
        next_obs=render_point_obs(data.next_obs, size),
        state=data.obs,
        behaviour_log_prob=data.behaviour_log_prob,
        metadata=metadata,
    )
