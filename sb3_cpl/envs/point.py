"""A small 2-D point-reaching task with a built-in preference dataset: the toy task of the package.

The point starts at a random position and must reach a random goal (both observed). The behaviour
data mixes an expert (heading for the goal) with distractors (heading for a random decoy point), so
behaviour cloning on all of it averages the two and stalls short of the goal, while preferences
(segments that make more progress towards the goal win) single out the expert's actions.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_cpl.data.dataset import PreferenceDataset


class PointGoalEnv(gym.Env):
    """Move a point in [-1, 1]^2 to a goal: ``obs = (x, y, goal_x, goal_y)``, ``action`` = velocity in [-1, 1]^2.

    Each step moves the point by ``step_size * action``. The reward is the progress towards the goal
    (``d_t - d_{t+1}``), success is ``d < goal_radius`` and ends the episode. ``info`` carries
    ``is_success`` (read by SB3's ``EvalCallback``) and ``success`` (Meta-World's key).

    :param step_size: distance moved by a unit action
    :param goal_radius: success radius
    :param render_mode: ``rgb_array`` or None
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, step_size: float = 0.1, goal_radius: float = 0.1, render_mode: str | None = None) -> None:
        self.render_mode = render_mode
        self.step_size = step_size
        self.goal_radius = goal_radius
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._pos = np.zeros(2)
        self._goal = np.zeros(2)

    def _obs(self) -> np.ndarray:
        return np.concatenate([self._pos, self._goal]).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._pos = self.np_random.uniform(-1.0, 1.0, size=2)
        self._goal = self.np_random.uniform(-0.8, 0.8, size=2)
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        before = float(np.linalg.norm(self._goal - self._pos))
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self._pos = np.clip(self._pos + self.step_size * a, -1.0, 1.0)
        after = float(np.linalg.norm(self._goal - self._pos))
        success = after < self.goal_radius
        return self._obs(), before - after, success, False, {"is_success": success, "success": float(success)}

    def render(self) -> np.ndarray:
        """A 64x64 RGB picture: the goal in green, the point in red."""
        img = np.full((64, 64, 3), 255, dtype=np.uint8)
        for pos, color in ((self._goal, (0, 160, 0)), (self._pos, (220, 0, 0))):
            col, row = ((np.asarray(pos) * np.array([1.0, -1.0]) + 1.0) * 31.5).astype(int)
            img[max(row - 2, 0) : row + 3, max(col - 2, 0) : col + 3] = color
        return img


def make_point_dataset(
    n_episodes: int = 300,
    episode_length: int = 40,
    segment_length: int = 20,
    n_pairs: int = 2000,
    expert_fraction: float = 0.3,
    action_noise: float = 0.3,
    seed: int = 0,
) -> PreferenceDataset:
    """Behaviour data on :class:`PointGoalEnv` with return-teacher preferences (a toy stand-in for [data]).

    Each episode follows the expert with probability ``expert_fraction`` and otherwise heads for a
    random decoy point; Gaussian noise is added to every action. Episodes are cut into segments of
    ``segment_length``; each segment's score is its return (progress made towards the goal), and
    ``n_pairs`` random pairs get hard labels from the scores.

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
    successes = 0
    for ep in range(n_episodes):
        obs, _ = env.reset(seed=int(rng.integers(2**31)))
        target = obs[2:] if rng.random() < expert_fraction else rng.uniform(-1.0, 1.0, size=2)
        reached = False
        for t in range(episode_length):
            direction = target - obs[:2]
            direction = direction / max(float(np.linalg.norm(direction)), 0.1)
            action = np.clip(direction + action_noise * rng.standard_normal(2), -1.0, 1.0).astype(np.float32)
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
    score = seg_rew.sum(axis=1)
    n = seg_obs.shape[0]
    pairs = np.stack([rng.integers(n, size=n_pairs), rng.integers(n, size=n_pairs)], axis=1)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    label = 0.5 * (np.sign(score[pairs[:, 1]] - score[pairs[:, 0]]) + 1.0)
    metadata = {
        "env_id": "PointGoal-v0",
        "teacher": "return",
        "segment_length": segment_length,
        "behaviour": {"expert_fraction": expert_fraction, "action_noise": action_noise, "episode_length": episode_length},
        "behaviour_success_rate": successes / n_episodes,
        "seed": seed,
        "generator": "sb3_cpl.envs.point.make_point_dataset",
    }
    return PreferenceDataset(
        seg_obs, seg_act, pairs=pairs, label=label, score=score, reward=seg_rew, next_obs=seg_next, metadata=metadata
    )
