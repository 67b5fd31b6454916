"""Networks of P-IQL: the shared preference actor, twin Q critics and a state-value network."""

from __future__ import annotations

import copy
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_cpl.common.checks import MIN_BETA, check_integer, check_number
from sb3_cpl.common.policies import CnnPreferencePolicy, MultiInputPreferencePolicy, PreferencePolicy

PIQLPolicy = PreferencePolicy
MlpPolicy = PreferencePolicy
CnnPolicy = CnnPreferencePolicy
MultiInputPolicy = MultiInputPreferencePolicy


class _CriticBase(BaseModel):
    """Own features extractor + MLP heads with the actor's settings (spaces, activation, features extractor, image
    normalisation, optimizer); the optimizer is built here, as in :class:`PreferencePolicy`.

    :param actor: the policy whose spaces and settings the network takes
    :param lr_schedule: learning-rate schedule (sets the optimizer's initial learning rate)
    :param net_arch: hidden layer sizes (None: the actor's)
    """

    def __init__(self, actor: PreferencePolicy, lr_schedule: Schedule, net_arch: list[int] | None = None) -> None:
        super().__init__(
            actor.observation_space,
            actor.action_space,
            features_extractor_class=actor.features_extractor_class,
            features_extractor_kwargs=actor.features_extractor_kwargs,
            normalize_images=actor.normalize_images,
            optimizer_class=actor.optimizer_class,
            optimizer_kwargs=actor.optimizer_kwargs,
        )
        self.net_arch = list(actor.net_arch if net_arch is None else net_arch)
        self.activation_fn = actor.activation_fn
        self.features_extractor = self.make_features_extractor()
        self.features_dim = self.features_extractor.features_dim
        self._lr_schedule = lr_schedule

    def _make_optimizer(self) -> None:
        self.optimizer = self.optimizer_class(self.parameters(), lr=self._lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch, activation_fn=self.activation_fn, features_extractor_class=self.features_extractor_class
        )
        return data


class TwinQNetwork(_CriticBase):
    """``n_critics`` Q-functions. Box actions: ``Q_i(s, a)`` from features ++ action (actions in [-1, 1]);
    Discrete actions: one output per action, the taken one gathered.

    :param n_critics: number of Q-functions (paper: 2, the minimum is the target)
    (other parameters as :class:`_CriticBase`)
    """

    def __init__(self, *args: Any, n_critics: int = 2, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if n_critics < 1:
            raise ValueError(f"n_critics must be >= 1, got {n_critics}")
        self.n_critics = n_critics
        self.discrete = isinstance(self.action_space, spaces.Discrete)
        if self.discrete:
            in_dim, out_dim = self.features_dim, int(self.action_space.n)  # type: ignore[attr-defined]
        else:
            in_dim, out_dim = self.features_dim + get_action_dim(self.action_space), 1
        self.q_networks = nn.ModuleList(
            nn.Sequential(*create_mlp(in_dim, out_dim, self.net_arch, self.activation_fn)) for _ in range(n_critics)
        )
        self._make_optimizer()

    def forward(self, obs: PyTorchObs, actions: th.Tensor) -> th.Tensor:
        """(n_critics, B) Q-values of the taken actions."""
        assert self.features_extractor is not None
        features = self.extract_features(obs, self.features_extractor)
        if self.discrete:
            idx = actions.reshape(-1, 1).long()
            return th.stack([q(features).gather(1, idx).squeeze(1) for q in self.q_networks])
        x = th.cat([features, actions.reshape(features.shape[0], -1).float()], dim=1)
        return th.stack([q(x).squeeze(1) for q in self.q_networks])

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(n_critics=self.n_critics)
        return data


class ValueNetwork(_CriticBase):
    """State value ``V(s)``: features extractor + MLP (parameters as :class:`_CriticBase`)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.v_network = nn.Sequential(*create_mlp(self.features_dim, 1, self.net_arch, self.activation_fn))
        self._make_optimizer()

    def forward(self, obs: PyTorchObs) -> th.Tensor:
        """(B,) state values."""
        assert self.features_extractor is not None
        return self.v_network(self.extract_features(obs, self.features_extractor)).squeeze(1)


def check_iql_options(gamma: float, tau: float, expectile: float, beta: float, max_weight: float, n_critics: int) -> None:
    """The IQL hyperparameters of P-IQL, PT and IPL, checked in one place.

    :param gamma: discount, in [0, 1]
    :param tau: polyak coefficient of the target critics, in (0, 1]
    :param expectile: expectile of the value regression, in (0, 1)
    :param beta: temperature of the advantage weights ``exp(A / beta)``, at least :data:`MIN_BETA` (below it the
        weights are only ``max_weight`` or 0)
    :param max_weight: clip of the advantage weights, > 0
    :param n_critics: number of Q-functions, an integer >= 1
    :raises ValueError: naming the argument, the range and the value
    """
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must lie in [0, 1], got {gamma}")
    if not 0.0 < tau <= 1.0:
        raise ValueError(f"tau (polyak coefficient) must lie in (0, 1], got {tau}")
    if not 0.0 < expectile < 1.0:
        raise ValueError(f"expectile must lie in (0, 1), got {expectile}")
    check_number("beta (advantage temperature)", beta, MIN_BETA)
    check_number("max_weight", max_weight, 0.0, low_open=True)
    check_integer("n_critics", n_critics, 1)


#: What :func:`iql_critics` builds, as the algorithms' ``_get_torch_save_params`` name it
IQL_CRITIC_STATE_DICTS = ["critic", "critic.optimizer", "critic_target", "value_net", "value_net.optimizer"]


def iql_critics(
    policy: PreferencePolicy, lr_schedule: Schedule, net_arch: list[int], n_critics: int, device: th.device | str
) -> tuple[TwinQNetwork, TwinQNetwork, ValueNetwork]:
    """IQL's critics (P-IQL, PT, IPL): ``n_critics`` Q-functions, their frozen target copy and ``V(s)``, with the
    actor's activation, features extractor and optimizer settings and the hidden sizes ``net_arch``.

    :param policy: the actor whose spaces and layer settings the critics take
    :param lr_schedule: learning-rate schedule (the optimizers' initial learning rate)
    :param net_arch: hidden layer sizes of every critic
    :param n_critics: number of Q-functions
    :param device: where the networks live
    :return: ``(critic, critic_target, value_net)``
    """
    critic = TwinQNetwork(policy, lr_schedule, net_arch, n_critics=n_critics).to(device)
    critic_target = copy.deepcopy(critic)
    critic_target.set_training_mode(False)
    critic_target.requires_grad_(False)
    return critic, critic_target, ValueNetwork(policy, lr_schedule, net_arch).to(device)


__all__ = [
    "IQL_CRITIC_STATE_DICTS",
    "PIQLPolicy",
    "MlpPolicy",
    "CnnPolicy",
    "MultiInputPolicy",
    "TwinQNetwork",
    "ValueNetwork",
    "iql_critics",
]
