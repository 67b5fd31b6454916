"""Success rate of a policy, episode by episode with fixed seeds (the benchmarks' evaluation)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


def evaluate_success(
    model: Any, env_id: str, n_episodes: int = 25, seed: int = 0, n_envs: int = 1, **env_kwargs: Any
) -> float:
    """Fraction of episodes that end with ``info["is_success"]`` (Meta-World: solved at any step) under the
    model's deterministic policy.

    With ``n_envs > 1`` that many environments run side by side and the policy acts on a batch of
    observations (one forward pass per step for all of them). Episode ``i`` is always reset with
    ``seed + i``, so the result does not depend on ``n_envs``.

    :param model: anything with SB3's ``predict`` (batched observations when ``n_envs > 1``)
    :param env_id: gymnasium id
    :param n_episodes: evaluation episodes
    :param seed: seed of the first episode (episode ``i`` is reset with ``seed + i``)
    :param n_envs: environments stepped together
    :param env_kwargs: keyword arguments of ``gym.make``
    """
    if n_episodes < 1 or n_envs < 1:
        raise ValueError(f"n_episodes and n_envs must be >= 1, got {n_episodes} and {n_envs}")
    envs = [gym.make(env_id, disable_env_checker=True, **env_kwargs) for _ in range(min(n_envs, n_episodes))]
    next_episode, successes = 0, 0
    obs: list[Any] = [None] * len(envs)
    active = [False] * len(envs)

    def start(k: int) -> None:
        nonlocal next_episode
        obs[k], _ = envs[k].reset(seed=seed + next_episode)
        active[k] = True
        next_episode += 1

    for k in range(len(envs)):
        start(k)
    while any(active):
        live = [k for k in range(len(envs)) if active[k]]
        if n_envs == 1:
            actions = [model.predict(obs[live[0]], deterministic=True)[0]]
        else:
            batch, _ = model.predict(np.stack([obs[k] for k in live]), deterministic=True)
            actions = list(batch)
        for k, action in zip(live, actions):
            obs[k], _, terminated, truncated, info = envs[k].step(action)
            if terminated or truncated:
                successes += bool(info.get("is_success", False))
                active[k] = False
                if next_episode < n_episodes:
                    start(k)
    for env in envs:
        env.close()
    return successes / n_episodes


def parameter_count(model: Any) -> int:
    """Trained parameters of every network an SB3 model saves (actor, critics, reward model), without target
    copies and counting shared tensors once: the size figure of the benchmarks' cost tables.

    :param model: an SB3 algorithm
    """
    import torch as th

    seen: set[int] = set()
    total = 0
    for name in model._get_torch_save_params()[0]:
        if "target" in name:
            continue
        obj = model
        for part in name.split("."):
            obj = getattr(obj, part)
        if isinstance(obj, th.nn.Module):
            for p in obj.parameters():
                if id(p) not in seen:
                    seen.add(id(p))
                    total += p.numel()
    return total
