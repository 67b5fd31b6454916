"""PPO policies of the RLHF baseline: SB3's actor-critic policies with a bounded, small Gaussian std."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.distributions import DiagGaussianDistribution, Distribution
from stable_baselines3.common.policies import ActorCriticCnnPolicy, ActorCriticPolicy, MultiInputActorCriticPolicy


class _BoundedStdMixin:
    """Clamp the state-independent log-std of a diagonal Gaussian into ``log_std_bounds`` (the CPL authors
    had to bound PPO's std)."""

    log_std_bounds: tuple[float, float]
    action_net: th.nn.Module
    action_dist: Distribution
    log_std: th.nn.Parameter

    def _bounded_init(self, log_std_bounds: tuple[float, float]) -> None:
        low, high = log_std_bounds
        if not low < high:
            raise ValueError(f"log_std_bounds must be (low, high) with low < high, got {log_std_bounds}")
        self.log_std_bounds = (float(low), float(high))

    def _get_action_dist_from_latent(self, latent_pi: th.Tensor) -> Distribution:
        if isinstance(self.action_dist, DiagGaussianDistribution):
            mean_actions = self.action_net(latent_pi)
            return self.action_dist.proba_distribution(mean_actions, self.log_std.clamp(*self.log_std_bounds))
        return super()._get_action_dist_from_latent(latent_pi)  # type: ignore[misc]


class RLHFActorCriticPolicy(_BoundedStdMixin, ActorCriticPolicy):
    """SB3's ``MlpPolicy`` of PPO with ``log_std`` clamped to ``log_std_bounds`` and a small initial std.

    :param log_std_bounds: (low, high) clamp of the Gaussian's log-std
    :param log_std_init: initial log-std (-1: std 0.37 in the env's action scale)
    (other parameters: those of :class:`stable_baselines3.common.policies.ActorCriticPolicy`)
    """

    def __init__(
        self, *args: Any, log_std_bounds: tuple[float, float] = (-5.0, 0.0), log_std_init: float = -1.0, **kwargs: Any
    ):
        self._bounded_init(log_std_bounds)
        kwargs["log_std_init"] = log_std_init
        super().__init__(*args, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(log_std_bounds=self.log_std_bounds)
        return data


class RLHFActorCriticCnnPolicy(_BoundedStdMixin, ActorCriticCnnPolicy):
    """:class:`RLHFActorCriticPolicy` with SB3's ``NatureCNN`` (image observations)."""

    def __init__(
        self, *args: Any, log_std_bounds: tuple[float, float] = (-5.0, 0.0), log_std_init: float = -1.0, **kwargs: Any
    ):
        self._bounded_init(log_std_bounds)
        kwargs["log_std_init"] = log_std_init
        super().__init__(*args, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(log_std_bounds=self.log_std_bounds)
        return data


class RLHFMultiInputActorCriticPolicy(_BoundedStdMixin, MultiInputActorCriticPolicy):
    """:class:`RLHFActorCriticPolicy` with SB3's ``CombinedExtractor`` (dict observations)."""

    def __init__(
        self, *args: Any, log_std_bounds: tuple[float, float] = (-5.0, 0.0), log_std_init: float = -1.0, **kwargs: Any
    ):
        self._bounded_init(log_std_bounds)
        kwargs["log_std_init"] = log_std_init
        super().__init__(*args, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(log_std_bounds=self.log_std_bounds)
        return data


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
