"""Success rate of a policy, episode by episode with fixed seeds (the benchmarks' evaluation)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym


def evaluate_success(model: Any, env_id: str, n_episodes: int = 25, seed: int = 0, **env_kwargs: Any) -> float:
    """Fraction of episodes that end with ``info["is_success"]`` (Meta-World: solved at any step) under the
    model's deterministic policy.

    :param model: anything with SB3's ``predict``
    :param env_id: gymnasium id
    :param n_episodes: evaluation episodes
    :param seed: seed of the first episode (episode ``i`` is reset with ``seed + i``)
    :param env_kwargs: keyword arguments of ``gym.make``
    """
    env = gym.make(env_id, disable_env_checker=True, **env_kwargs)
    successes = 0
    for i in range(n_episodes):
        obs, _ = env.reset(seed=seed + i)
        done, info = False, dict[str, Any]()
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        successes += bool(info.get("is_success", False))
    env.close()
    return successes / n_episodes
