"""The toy task seen through pixels: :class:`~sb3_cpl.envs.point.PointGoalEnv` rendered with numpy (no OpenGL).

``PointGoalImage-v0`` observes a small channel-first RGB picture instead of the 4 numbers: the point as a
red blob, the goal as a green one (Gaussian blobs, so positions are readable below the pixel size).
:func:`sb3_cpl.data.toy.make_point_image_dataset` is the toy dataset with its observations rendered the same
way (:func:`render_point_obs`) and the states kept alongside. It is the image task of the tests: CPU-sized,
deterministic, and available where no offscreen OpenGL is.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_cpl.envs.point import PointGoalEnv

#: Default side of the toy images in pixels.
TOY_IMAGE_SIZE = 16
_BLOB_SIGMA = 1.5  # pixels: wide enough for a small CNN to read positions below the pixel size


def render_point_obs(obs: np.ndarray, size: int = TOY_IMAGE_SIZE) -> np.ndarray:
    """Pictures of PointGoal observations ``(..., 4) = (x, y, goal_x, goal_y)``: ``(..., 3, size, size)`` uint8.

    Channel 0 (red) holds the point, channel 1 (green) the goal, channel 2 is empty; ``x`` runs left to
    right and ``y`` bottom to top over ``[-1, 1]``.

    :param obs: observations, any leading shape
    :param size: side of the pictures in pixels
    """
    obs = np.asarray(obs, dtype=np.float32)
    if obs.shape[-1] != 4:
        raise ValueError(f"PointGoal observations have 4 numbers, got shape {obs.shape}")
    lead = obs.shape[:-1]
    flat = obs.reshape(-1, 2, 2)  # (n, [point, goal], [x, y])
    grid = np.arange(size, dtype=np.float32)
    col = (flat[..., 0] + 1.0) * 0.5 * (size - 1)  # (n, 2)
    row = (1.0 - flat[..., 1]) * 0.5 * (size - 1)
    gy = np.exp(-0.5 * ((grid[None, None, :] - row[..., None]) / _BLOB_SIGMA) ** 2)  # (n, 2, size)
    gx = np.exp(-0.5 * ((grid[None, None, :] - col[..., None]) / _BLOB_SIGMA) ** 2)
    blobs = gy[..., :, None] * gx[..., None, :]  # (n, 2, size, size)
    img = np.zeros((flat.shape[0], 3, size, size), dtype=np.uint8)
    img[:, :2] = np.round(255.0 * blobs).astype(np.uint8)
    return img.reshape(*lead, 3, size, size)


class PointGoalImageEnv(PointGoalEnv):
    """:class:`~sb3_cpl.envs.point.PointGoalEnv` observed as a ``(3, size, size)`` uint8 picture (:func:`render_point_obs`).

    ``info["state"]`` holds the 4-number observation.

    :param size: side of the pictures in pixels
    :param kwargs: options of :class:`~sb3_cpl.envs.point.PointGoalEnv`
    """

    def __init__(self, size: int = TOY_IMAGE_SIZE, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if size < 4:
            raise ValueError(f"size must be >= 4 pixels, got {size}")
        self.size = int(size)
        self.state_observation_space = self.observation_space
        self.observation_space = spaces.Box(0, 255, shape=(3, self.size, self.size), dtype=np.uint8)  # type: ignore[assignment]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        state, info = super().reset(seed=seed, options=options)
        return render_point_obs(state, self.size), {**info, "state": state}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        state, reward, terminated, truncated, info = super().step(action)
        return render_point_obs(state, self.size), reward, terminated, truncated, {**info, "state": state}
