"""Success rate of a policy, episode by episode with fixed seeds (the benchmarks' evaluation)."""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import time
from collections.abc import Iterator
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common import callbacks as sb3_callbacks
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy


def evaluate_success(
    model: Any, env_id: str, n_episodes: int = 25, seed: int = 0, n_envs: int = 1, **env_kwargs: Any
) -> float:
    """Fraction of episodes that end with ``info["is_success"]`` (Meta-World: solved at any step) under the
    model's deterministic policy.

    With ``n_envs > 1`` that many environments run side by side and the policy acts on a batch of
    observations (one forward pass per step for all of them). Episode ``i`` is always reset with
    ``seed + i``, so the episodes do not depend on ``n_envs``; the actions may, in their last bits (a CPU matmul
    of several rows rounds differently from one of a single row), and with them an episode's outcome in rare
    cases. :class:`SeededEvalCallback` with ``n_workers`` runs episodes in parallel with the sequential results.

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


#: the callback whose evaluation forked workers run (each worker has its own copy of its model and env)
_FORK_EVAL: SeededEvalCallback | None = None


def _init_eval_worker(threads: int) -> None:
    import signal

    import torch as th

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it stops the pool
    th.set_num_threads(threads)  # the parent's: the same matmul kernels, the same actions


def _seeded_episodes(block: tuple[int, int]) -> tuple[list[float], list[int], list[Any]]:
    """Episodes ``start`` to ``stop - 1`` of the inherited callback's evaluation, run as its sequential evaluation
    runs them (SB3's ``evaluate_policy`` on the same env wrappers, one observation per ``predict``, episode ``i``
    reset with ``seed + i``): their returns, their lengths and the success flags that the callback's success
    logger read."""
    cb = _FORK_EVAL
    assert cb is not None, "evaluation worker not initialised"
    start, stop = block
    cb.seeded_env.base_seed = cb.seed + start
    cb.seeded_env.restart()
    cb._is_success_buffer = []
    rewards, lengths = evaluate_policy(
        cb.model,
        cb.eval_env,
        n_eval_episodes=stop - start,
        deterministic=cb.deterministic,
        return_episode_rewards=True,
        warn=cb.warn,
        callback=cb._log_success_callback,
    )
    assert isinstance(rewards, list) and isinstance(lengths, list)
    return rewards, lengths, list(cb._is_success_buffer)


class SeededEvalCallback(EvalCallback):
    """SB3's ``EvalCallback`` whose evaluations all run the same episodes: the evaluation env is wrapped in
    :class:`FixedSeedResets` and the seed sequence restarts before each evaluation, so episode ``i`` of every
    evaluation is reset with ``seed + i``. It also adds up the seconds spent evaluating (``eval_seconds``).

    With ``n_workers > 1`` the episodes of an evaluation run in that many processes forked at each evaluation
    (each with its own copy of the model and the env, and a block of consecutive episodes), episode ``i`` reset
    with ``seed + i`` and acted on one observation at a time as in the sequential evaluation: the returns,
    lengths and successes are the sequential ones, bit for bit, in episode order (a batched forward pass of
    several observations would not give the 1-row pass's actions exactly: CPU matmuls of different row counts
    round differently). This saves wall time where cores are free, not core time (each worker's start adds
    some). The model must be on the CPU (a forked process cannot use the parent's CUDA context); a ``Monitor``
    that writes a file gets its episodes' lines from the workers, not in episode order.

    :param eval_env: a gymnasium env (wrapped here; already a VecEnv is refused: its resets cannot be seeded per episode)
    :param seed: seed of each evaluation's first episode
    :param n_workers: processes that run an evaluation's episodes (1: in this process, one after another; more
        needs the ``fork`` start method, i.e. Linux or macOS)
    :param kwargs: the keyword arguments of ``EvalCallback``
    """

    def __init__(self, eval_env: gym.Env, seed: int = 0, n_workers: int = 1, **kwargs: Any) -> None:
        if not isinstance(eval_env, gym.Env):
            raise TypeError(f"SeededEvalCallback needs a gymnasium env (it seeds each episode), got {type(eval_env).__name__}")
        if isinstance(n_workers, bool) or not isinstance(n_workers, int) or n_workers < 1:
            raise ValueError(f"n_workers must be an integer >= 1, got {n_workers!r}")
        if n_workers > 1 and "fork" not in mp.get_all_start_methods():
            raise ValueError(f"n_workers={n_workers} needs the fork start method, which this platform lacks: use 1")
        if n_workers > 1 and kwargs.get("render"):
            raise ValueError("render=True needs n_workers=1 (the workers cannot render to this process's window)")
        self.seeded_env = FixedSeedResets(eval_env, seed)
        super().__init__(self.seeded_env, **kwargs)
        self.seed = int(seed)
        self.n_workers = n_workers
        self.eval_seconds = 0.0

    def _on_step(self) -> bool:
        start = time.time()
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            self.seeded_env.restart()
        with self._parallel_evaluation() if self.n_workers > 1 else contextlib.nullcontext():
            result = super()._on_step()
        self.eval_seconds += time.time() - start
        return result

    @contextlib.contextmanager
    def _parallel_evaluation(self) -> Iterator[None]:
        """Within the block, ``EvalCallback`` evaluates with :meth:`_evaluate_in_workers` (all its bookkeeping,
        logs and saved curves unchanged)."""
        sequential = sb3_callbacks.evaluate_policy
        sb3_callbacks.evaluate_policy = self._evaluate_in_workers  # type: ignore[assignment]
        try:
            yield
        finally:
            sb3_callbacks.evaluate_policy = sequential

    def _evaluate_in_workers(
        self, model: Any, env: Any, n_eval_episodes: int = 10, **kwargs: Any
    ) -> tuple[list[float], list[int]]:
        """``evaluate_policy``'s answer for :class:`EvalCallback` (``return_episode_rewards=True``), its episodes
        run in ``n_workers`` forked processes; the success flags go to the callback's buffer in episode order."""
        global _FORK_EVAL
        import torch as th

        if model is not self.model or env is not self.eval_env or not kwargs.get("return_episode_rewards"):
            raise RuntimeError("SeededEvalCallback's parallel evaluation serves its own EvalCallback call only")
        device = th.device(getattr(model, "device", "cpu"))
        if device.type != "cpu":  # a forked child cannot use the parent's CUDA context
            raise ValueError(f"n_workers={self.n_workers} evaluates a model on the CPU only, this one is on {device}")
        _FORK_EVAL = self
        try:
            workers = min(self.n_workers, n_eval_episodes)
            # one block of consecutive episodes per worker (their lengths vary little: Meta-World's are fixed), so
            # that each worker starts once and resets as the sequential evaluation does
            bounds = [round(k * n_eval_episodes / workers) for k in range(workers + 1)]
            with mp.get_context("fork").Pool(workers, _init_eval_worker, (th.get_num_threads(),)) as pool:
                blocks = pool.map(_seeded_episodes, list(zip(bounds[:-1], bounds[1:])), chunksize=1)
        finally:
            _FORK_EVAL = None
        for _, _, successes in blocks:
            self._is_success_buffer.extend(successes)
        return [r for rewards, _, _ in blocks for r in rewards], [n for _, lengths, _ in blocks for n in lengths]
