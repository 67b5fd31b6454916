"""Who acts in round 0 of the loop: the toy's own behaviour, and the default behaviour of each environment."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sb3_cpl.data.generate.behaviour import BehaviourPolicy


class PointToyBehaviour(BehaviourPolicy):
    """The behaviour of :func:`sb3_cpl.data.toy.make_point_dataset` as a per-episode policy for ``collect``.

    Each episode heads for the goal (the expert) with probability ``expert_fraction`` and otherwise for a
    random decoy point in [-1, 1]^2; Gaussian noise of std ``action_noise`` is added to every action. The
    direction is normalised by ``max(distance, 0.1)``, as in the toy dataset.

    :param expert_fraction: probability that an episode is driven by the expert
    :param action_noise: std of the Gaussian noise on the actions (then clipped to [-1, 1])
    """

    name = "point-toy"

    def __init__(self, expert_fraction: float = 0.3, action_noise: float = 0.3) -> None:
        if not 0.0 <= expert_fraction <= 1.0:
            raise ValueError(f"expert_fraction must lie in [0, 1], got {expert_fraction}")
        if not (math.isfinite(action_noise) and action_noise >= 0):
            raise ValueError(f"action_noise must be a finite number >= 0, got {action_noise}")
        self.expert_fraction = float(expert_fraction)
        self.action_noise = float(action_noise)
        self._rng = np.random.default_rng(0)
        self._decoy: np.ndarray | None = None

    def reset(self, rng: np.random.Generator) -> dict[str, float]:
        self._rng = rng
        expert = bool(rng.random() < self.expert_fraction)
        self._decoy = None if expert else rng.uniform(-1.0, 1.0, size=2)
        return {"expert": float(expert)}

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        target = obs[2:4] if self._decoy is None else self._decoy
        direction = target - obs[:2]
        direction = direction / max(float(np.linalg.norm(direction)), 0.1)
        action = direction + self.action_noise * self._rng.standard_normal(2)
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    def config(self) -> dict[str, Any]:
        return {"type": self.name, "expert_fraction": self.expert_fraction, "action_noise": self.action_noise}


def default_behaviour(env_id: str) -> str | BehaviourPolicy:
    """Round 0's behaviour when the user gives none: the toy's own mixture for ``PointGoal-v0``, the
    perturbed scripted expert (``collect``'s default) for Meta-World tasks.

    :param env_id: gymnasium id
    """
    if env_id.startswith("PointGoal"):
        return PointToyBehaviour()
    return "perturbed-expert"
