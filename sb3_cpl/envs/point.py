"""A small 2-D point-reaching task: the toy task of the package (its dataset: :mod:`sb3_cpl.data.toy`).

The point starts at a random position and must reach a random goal (both observed).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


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
