"""A VecEnv wrapper that pays a learned preference reward with a KL penalty, keeping the true reward in ``info``."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from sb3_cpl.reward.model import PreferenceRewardModel

RewardBound = Literal["tanh", "clip", "none"]
REWARD_BOUNDS = ("tanh", "clip", "none")


def bound_reward(x: np.ndarray, kind: str, bound: float) -> np.ndarray:
    """``bound * tanh(x / bound)``, ``clip(x, -bound, bound)`` or ``x`` (``kind`` = ``tanh``, ``clip``, ``none``)."""
    if kind == "tanh":
        return bound * np.tanh(x / bound)
    if kind == "clip":
        return np.clip(x, -bound, bound)
    if kind == "none":
        return x
    raise ValueError(f"reward_bound must be one of {REWARD_BOUNDS}, got {kind!r}")


@th.no_grad()
def policy_log_prob(policy: Any, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """``log pi(a|s)`` under an SB3 actor-critic policy (anything with ``obs_to_tensor`` and ``get_distribution``),
    actions in the env's scale (as PPO sends them to ``env.step``)."""
    obs_t, _ = policy.obs_to_tensor(obs)
    act_t = th.as_tensor(np.asarray(actions), device=policy.device)
    return policy.get_distribution(obs_t).log_prob(act_t).cpu().numpy()


class LearnedRewardVecEnv(VecEnvWrapper):
    """Replace the environment's reward with a learned one, bounded, minus a KL penalty to a reference policy.

    For each step from ``s`` with action ``a``::

        r_hat  = reward_model.predict(s, a)
        r_b    = bound((r_hat - reward_loc) / reward_scale) + reward_offset   (tanh or clip, as the CPL authors had to)
        reward = r_b - beta_kl * (log pi(a|s) - log pi_ref(a|s))             (RLHF's per-step KL penalty)

    ``pi`` is read at step time from ``policy`` (a reference to the learning policy: during a PPO rollout the
    policy is fixed, so this is the behaviour policy's log-probability of the executed action). The wrapper sees
    only the action the env receives: where an algorithm clips its sampled actions to the box (SB3's PPO does),
    that log-ratio is no KL estimate. :class:`~sb3_cpl.rlhf.PPORLHF` therefore sets ``beta_kl=0`` here and takes
    the penalty in its rollout buffer on the sampled action (:mod:`sb3_cpl.rlhf.buffers`); the penalty here is
    exact for policies whose actions lie in the box (squashed ones). The
    environment's own reward goes to ``info["true_reward"]`` (and ``r_b`` to ``info["learned_reward"]``,
    the log-ratio to ``info["log_ratio"]``); every other ``info`` entry passes through, so a ``Monitor``
    *inside* this wrapper keeps reporting the true episode return and ``is_success``.

    Put it outermost (or at least outside no wrapper that changes observations): it computes the
    rewards and log-probabilities from the observations it sees.

    :param venv: the vectorized environment (its envs wrapped in ``Monitor`` for true-return logging)
    :param reward_model: the learned reward
    :param policy: the learning policy (SB3 actor-critic); needed when ``beta_kl > 0``; can be set later
    :param ref_policy: the frozen reference policy (BC on the dataset); needed when ``beta_kl > 0``
    :param beta_kl: KL coefficient (the CPL rebuttal: 1, 2 or 5; 2 was best)
    :param reward_bound: ``tanh``, ``clip`` or ``none``
    :param bound: the bound of ``reward_bound`` (rewards lie in [-bound, bound])
    :param reward_loc: subtracted from the learned reward before bounding (e.g. its mean on the dataset)
    :param reward_scale: divides the learned reward before bounding (e.g. its std on the dataset)
    :param reward_offset: added to the bounded reward. A preference reward is only defined up to a constant
        (it cancels between segments of equal length), and where success *terminates* the episode that
        constant decides whether ending is worth it: a negative offset is a per-step cost. 0 suits tasks
        that end by time limit only (Meta-World).
    """

    def __init__(
        self,
        venv: VecEnv,
        reward_model: PreferenceRewardModel,
        policy: Any = None,
        ref_policy: Any = None,
        beta_kl: float = 0.0,
        reward_bound: RewardBound = "tanh",
        bound: float = 1.0,
        reward_loc: float = 0.0,
        reward_scale: float = 1.0,
        reward_offset: float = 0.0,
    ) -> None:
        if reward_bound not in REWARD_BOUNDS:
            raise ValueError(f"reward_bound must be one of {REWARD_BOUNDS}, got {reward_bound!r}")
        if not bound > 0:
            raise ValueError(f"bound must be > 0, got {bound}")
        if not reward_scale > 0:
            raise ValueError(f"reward_scale must be > 0, got {reward_scale}")
        if beta_kl < 0:
            raise ValueError(f"beta_kl must be >= 0, got {beta_kl}")
        super().__init__(venv)
        self.reward_model = reward_model
        self.policy = policy
        self.ref_policy = ref_policy
        self.beta_kl = float(beta_kl)
        self.reward_bound = reward_bound
        self.bound = float(bound)
        self.reward_loc = float(reward_loc)
        self.reward_scale = float(reward_scale)
        self.reward_offset = float(reward_offset)
        self._obs: Any = None
        self._actions: np.ndarray | None = None
        self._sums: dict[str, float] = {}
        self._count = 0

    def reset(self) -> VecEnvObs:
        obs = self.venv.reset()
        self._obs = obs
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)
        self.venv.step_async(actions)

    def rewards(self, obs: np.ndarray, actions: np.ndarray) -> dict[str, np.ndarray]:
        """The wrapper's reward of a batch of (s, a), and its parts: ``learned_reward``, ``log_ratio``, ``reward``."""
        normalized = (self.reward_model.predict(obs, actions) - self.reward_loc) / self.reward_scale
        learned = bound_reward(normalized, self.reward_bound, self.bound) + self.reward_offset
        log_ratio = np.zeros_like(learned)
        if self.beta_kl > 0:
            if self.policy is None or self.ref_policy is None:
                raise ValueError("beta_kl > 0 needs both policy and ref_policy to compute log pi - log pi_ref")
            log_ratio = policy_log_prob(self.policy, obs, actions) - policy_log_prob(self.ref_policy, obs, actions)
        reward = learned - self.beta_kl * log_ratio
        return {"learned_reward": learned, "log_ratio": log_ratio, "reward": reward.astype(np.float32)}

    def step_wait(self) -> VecEnvStepReturn:
        if self._obs is None or self._actions is None:
            raise RuntimeError(
                "LearnedRewardVecEnv: step before reset (the wrapper needs the observation the action was taken in)"
            )
        obs, true_reward, dones, infos = self.venv.step_wait()
        parts = self.rewards(self._obs, self._actions)
        for i, info in enumerate(infos):
            info["true_reward"] = float(true_reward[i])
            info["learned_reward"] = float(parts["learned_reward"][i])
            info["log_ratio"] = float(parts["log_ratio"][i])
        for key, value in (("true_reward", true_reward), *parts.items()):
            self._sums[key] = self._sums.get(key, 0.0) + float(np.sum(value))
        self._count += len(infos)
        self._obs = obs  # after a done, the VecEnv already returns the next episode's first observation
        return obs, parts["reward"], dones, infos

    def pop_statistics(self) -> dict[str, float]:
        """Mean ``true_reward``, ``learned_reward``, ``log_ratio`` and ``reward`` per step since the last call."""
        out = {key: value / self._count for key, value in self._sums.items()} if self._count else {}
        self._sums, self._count = {}, 0
        return out
