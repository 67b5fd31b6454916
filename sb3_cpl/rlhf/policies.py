"""PPO policies of the RLHF baseline: SB3's actor-critic policies with a bounded, small Gaussian std."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.distributions import DiagGaussianDistribution, Distribution
from stable_baselines3.common.policies import ActorCriticCnnPolicy, ActorCriticPolicy, MultiInputActorCriticPolicy


class _BoundedStdMixin:
    """Clamp the state-independent log-std of a diagonal Gaussian into ``log_std_bounds`` (the CPL authors
    had to bound PPO's std) and start it small (``log_std_init``).

    :param log_std_bounds: (low, high) clamp of the Gaussian's log-std
    :param log_std_init: initial log-std, inside ``log_std_bounds`` (default -1, std 0.37 in the env's action scale, or
        the nearest bound when -1 lies outside them)
    """

    log_std_bounds: tuple[float, float]
    action_net: th.nn.Module
    action_dist: Distribution
    log_std: th.nn.Parameter

    def __init__(
        self,
        *args: Any,
        log_std_bounds: tuple[float, float] = (-5.0, 0.0),
        log_std_init: float | None = None,
        **kwargs: Any,
    ):
        low, high = log_std_bounds
        if not low < high:
            raise ValueError(f"log_std_bounds must be (low, high) with low < high, got {log_std_bounds}")
        if log_std_init is None:  # -1, or the nearest bound
            log_std_init = min(max(-1.0, float(low)), float(high))
        if not low <= log_std_init <= high:  # clamped from the start, it would get no gradient and never move
            raise ValueError(f"log_std_init must lie in log_std_bounds [{low}, {high}], got {log_std_init}")
        self.log_std_bounds = (float(low), float(high))
        kwargs["log_std_init"] = log_std_init
        super().__init__(*args, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()  # type: ignore[misc]
        data.update(log_std_bounds=self.log_std_bounds)
        return data

    def _get_action_dist_from_latent(self, latent_pi: th.Tensor) -> Distribution:
        if isinstance(self.action_dist, DiagGaussianDistribution):
            mean_actions = self.action_net(latent_pi)
            return self.action_dist.proba_distribution(mean_actions, self.log_std.clamp(*self.log_std_bounds))
        return super()._get_action_dist_from_latent(latent_pi)  # type: ignore[misc]


class RLHFActorCriticPolicy(_BoundedStdMixin, ActorCriticPolicy):
    """SB3's ``MlpPolicy`` of PPO with ``log_std`` clamped to ``log_std_bounds`` and a small initial std
    (parameters: those of :class:`_BoundedStdMixin` and :class:`stable_baselines3.common.policies.ActorCriticPolicy`)."""


class RLHFActorCriticCnnPolicy(_BoundedStdMixin, ActorCriticCnnPolicy):
    """:class:`RLHFActorCriticPolicy` with SB3's ``NatureCNN`` (image observations)."""


class RLHFMultiInputActorCriticPolicy(_BoundedStdMixin, MultiInputActorCriticPolicy):
    """:class:`RLHFActorCriticPolicy` with SB3's ``CombinedExtractor`` (dict observations)."""


MlpPolicy = RLHFActorCriticPolicy
CnnPolicy = RLHFActorCriticCnnPolicy
MultiInputPolicy = RLHFMultiInputActorCriticPolicy

__all__ = [
    "RLHFActorCriticPolicy",
    "RLHFActorCriticCnnPolicy",
    "RLHFMultiInputActorCriticPolicy",
    "MlpPolicy",
    "CnnPolicy",
    "MultiInputPolicy",
]
