"""Success rate of a policy, episode by episode with fixed seeds (the benchmarks' evaluation)."""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import EvalCallback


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


class FixedSeedResets(gym.Wrapper):
    """Resets with a fixed seed sequence: after :meth:`restart`, the ``k``-th reset (k = 0, 1, ...) without an
    explicit seed uses ``base_seed + k``. With :class:`SeededEvalCallback` every evaluation restarts the sequence,
    so episode ``i`` of every evaluation starts from the same state (the same evaluation episodes for every
    checkpoint, method and seed of a benchmark).

    :param env: the environment
    :param base_seed: seed of the first episode after each restart
    """

    def __init__(self, env: gym.Env, base_seed: int = 0) -> None:
        super().__init__(env)
        self.base_seed = int(base_seed)
        self.resets = 0

    def restart(self) -> None:
        """The next reset uses ``base_seed`` again."""
        self.resets = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        if seed is None:
            seed = self.base_seed + self.resets
        self.resets += 1
        return self.env.reset(seed=seed, options=options)


class SeededEvalCallback(EvalCallback):
    """SB3's ``EvalCallback`` whose evaluations all run the same episodes: the evaluation env is wrapped in
    :class:`FixedSeedResets` and the seed sequence restarts before each evaluation, so episode ``i`` of every
    evaluation is reset with ``seed + i``. It also adds up the seconds spent evaluating (``eval_seconds``).

    :param eval_env: a gymnasium env (wrapped here; already a VecEnv is refused: its resets cannot be seeded per episode)
    :param seed: seed of each evaluation's first episode
    :param kwargs: the keyword arguments of ``EvalCallback``
    """

    def __init__(self, eval_env: gym.Env, seed: int = 0, **kwargs: Any) -> None:
        if not isinstance(eval_env, gym.Env):
            raise TypeError(f"SeededEvalCallback needs a gymnasium env (it seeds each episode), got {type(eval_env).__name__}")
        self.seeded_env = FixedSeedResets(eval_env, seed)
        super().__init__(self.seeded_env, **kwargs)
        self.eval_seconds = 0.0

    def _on_step(self) -> bool:
        start = time.time()
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            self.seeded_env.restart()
        result = super()._on_step()
        self.eval_seconds += time.time() - start
        return result
