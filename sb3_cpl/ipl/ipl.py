"""Inverse Preference Learning (Hejna & Sadigh, NeurIPS 2023, arXiv 2305.15363) with IQL, as an SB3 algorithm.

Reward-free Q-learning from preferences: for a fixed policy the inverse soft-Bellman operator maps Q one-to-one to a
reward, ``r_Q(s, a) = Q(s, a) - gamma * V(s')``, so Q is fit directly to the preferences through the reward it
implies (:func:`sb3_cpl.common.losses.ipl_loss`), with a chi^2 regularizer on that reward and no TD target. IQL
supplies V and the policy. Per gradient step, in the authors' order (``research/algs/ipl_iql.py``)::

    V:     L_V  = E[ |tau - 1(u < 0)| u^2 ],  u = min_k Q_target_k(s, a) - V(s)              (expectile tau)
    Q:     L_Q  = mean_k BCE(sum_t r_k(sigma2) - sum_t r_k(sigma1), y) + c * E[r_k^2],  r_k = Q_k(s, a) - gamma V(s')
    actor: L_pi = -E[ min(exp(A / beta), w_max) log pi(a | s) ],  A = min_k Q_target_k(s, a) - V(s)
    polyak update of the target critics (tau_polyak)

The transitions are those inside the sampled segments: step ``t`` has ``s' = s_{t+1}`` of the same segment, so the
last step of each (crop of a) segment is not used (the format's ``next_obs`` is not read; the preference logits sum
the implied rewards of the first L-1 steps of both segments alike). All transitions bootstrap (no terminal flags).
Only feedback data is used (the authors' Meta-World configuration has no unlabeled replay data either).

Two differences from the authors' code, both kept so that every IPL run of benchmark.md is the same algorithm:
the actor's advantage ``A`` uses ``V(s)`` from *before* V's step of the same iteration (the authors recompute V
after it: one step of V's lag), and ``V(s')`` in the implied reward is not clamped to ``+-1 / (c (1 - gamma))``
(their ``target_clipping``).
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.utils import polyak_update, update_learning_rate
from typing_extensions import Unpack

from sb3_cpl.common.checks import check_number
from sb3_cpl.common.losses import ipl_loss, preference_accuracy
from sb3_cpl.common.offline import OfflineOptions, OfflinePreferenceAlgorithm
from sb3_cpl.common.policies import PreferencePolicy
from sb3_cpl.common.step import PreferenceBatch
from sb3_cpl.data.dataset import PreferenceDataset
from sb3_cpl.data.named import PrefData
from sb3_cpl.ipl.policies import CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_cpl.piql.policies import IQL_CRITIC_STATE_DICTS, TwinQNetwork, ValueNetwork, check_iql_options, iql_critics


def _masked_expectile(diff: th.Tensor, mask: th.Tensor, expectile: float) -> th.Tensor:
    """IQL's ``E[|tau - 1(u < 0)| u^2]`` over the real steps (``mask``)."""
    weight = th.abs(expectile - (diff < 0).float())
    return (weight * diff.square() * mask).sum() / mask.sum().clamp_min(1.0)


class IPL(OfflinePreferenceAlgorithm):
    """Inverse Preference Learning with IQL: Q fit to preferences through its implied reward, V by expectile
    regression, the actor by advantage-weighted regression. No reward model.

    One ``learn()`` timestep is one gradient step of V, Q and the actor on one batch of comparisons
    (``batch_size`` pairs; their segments' transitions also train V and the actor).

    :param policy: ``MlpPolicy``, ``CnnPolicy``, ``MultiInputPolicy`` or a policy class (the shared actor)
    :param env: environment (or gymnasium id) for spaces and evaluation
    :param pref_data: the dataset, its path, a dataset name or ``auto``; None only when loading
    :param gamma: discount (0.99)
    :param chi2_coef: c, weight of the chi^2 regularizer on the implied reward (Meta-World: 3, D4RL: 0.5)
    :param tau: polyak coefficient of the target critics (0.005)
    :param expectile: expectile of the value regression (Meta-World: 0.75)
    :param beta: temperature of the advantage weights ``exp(A / beta)`` (1/3)
    :param max_weight: clip of the advantage weights (100)
    :param critic_net_arch: hidden layers of each Q-function and of V (default: the actor's ``net_arch``)
    :param n_critics: number of Q-functions (2)
    :param kwargs: the options of every offline algorithm (:class:`~sb3_cpl.common.offline.OfflineOptions`); here
        ``learning_rate`` (of actor, critics and V) defaults to the paper code's 3e-4, ``batch_size`` to its Meta-World
        16, ``precision`` to ``fp32`` (``bf16``/``auto`` autocast the actor, the Q-functions and V too), and
        ``chunk_size`` is unused (None); ``segment_length`` must be >= 2 (the paper code: 16 of 25-step segments)
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: PreferencePolicy
    critic: TwinQNetwork
    critic_target: TwinQNetwork
    value_net: ValueNetwork

    default_options: ClassVar[OfflineOptions] = OfflineOptions(
        learning_rate=3e-4, batch_size=16, precision="fp32", chunk_size=None
    )

    def __init__(
        self,
        policy: str | type[PreferencePolicy],
        env: GymEnv | str | None,
        pref_data: PrefData | None = None,
        *,
        gamma: float = 0.99,
        chi2_coef: float = 3.0,
        tau: float = 0.005,
        expectile: float = 0.75,
        beta: float = 1.0 / 3.0,
        max_weight: float = 100.0,
        critic_net_arch: list[int] | None = None,
        n_critics: int = 2,
        **kwargs: Unpack[OfflineOptions],
    ) -> None:
        options = self.resolve_options(kwargs)  # an unknown keyword first, as Python's TypeError
        check_iql_options(gamma, tau, expectile, beta, max_weight, n_critics)
        check_number("chi2_coef (c)", chi2_coef, 0.0)
        segment_length = options["segment_length"]
        if segment_length is not None and segment_length < 2:
            raise ValueError(f"segment_length must be >= 2 (a transition needs s'), got {segment_length}")
        self.gamma = gamma
        self.chi2_coef = chi2_coef
        self.tau = tau
        self.expectile = expectile
        self.beta = beta
        self.max_weight = max_weight
        self.critic_net_arch = None if critic_net_arch is None else list(critic_net_arch)
        self.n_critics = n_critics
        super().__init__(policy, env, pref_data, **options)

    # ------------------------------------------------------------------ setup
    def _setup_networks(self) -> None:
        if self.critic_net_arch is None:
            self.critic_net_arch = list(self.policy.net_arch)
        self.critic, self.critic_target, self.value_net = iql_critics(
            self.policy, self.lr_schedule, self.critic_net_arch, self.n_critics, self.device
        )

    def _attach_preference_data(self, data: PreferenceDataset) -> None:
        """Attach the data (see :meth:`OfflinePreferenceAlgorithm.set_preference_data`); segments need >= 2 steps.

        :param data: the dataset
        """
        super()._attach_preference_data(data)
        assert self.sampler is not None
        if self.sampler.segment_length < 2:
            raise ValueError("IPL needs segments of at least 2 steps (a transition needs the next observation)")

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        state_dicts += IQL_CRITIC_STATE_DICTS
        return state_dicts, variables

    # ------------------------------------------------------------------ the math
    @staticmethod
    def _transitions(batch: PreferenceBatch) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """(s_t, a_t, s_{t+1}) flattened over the S segments and their first L-1 steps, and the (S, L-1) mask of
        the real transitions (both steps real)."""
        s, length = batch.mask.shape
        obs, next_obs = batch.obs[:, :-1], batch.obs[:, 1:]
        action = batch.action[:, :-1]
        mask = batch.mask[:, :-1] * batch.mask[:, 1:]
        n = s * (length - 1)
        return (
            obs.reshape(n, *obs.shape[2:]),
            action.reshape(n, *action.shape[2:]),
            next_obs.reshape(n, *next_obs.shape[2:]),
            mask,
        )

    def _terms(self, batch: PreferenceBatch, update: bool = False) -> dict[str, th.Tensor]:
        """V, Q (IPL) and actor losses of a batch. With ``update``, each network takes its optimizer step as soon as
        its loss is computed, in the authors' order V -> Q -> actor (Q reads V(s') after V's step; the actor's
        advantage uses V(s) from before it, see the module docstring)."""
        obs, action, next_obs, mask = self._transitions(batch)
        flat_mask = mask.reshape(-1)
        s, t = mask.shape

        def step(net: Any, loss: th.Tensor, name: str) -> None:
            if update:
                net.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                # a NaN/inf loss: no update, decided on the device (no host sync), reported at the next log
                self.device_metrics.update(net.optimizer, {name: loss})

        # precision bf16: the networks' forward passes under autocast, every loss and target in fp32
        # V: expectile regression of V(s) towards min_k Q_target_k(s, a)
        with th.no_grad(), self._autocast():
            q_target = self.critic_target(obs, action).min(dim=0).values.float()
        with self._autocast():
            v = self.value_net(obs).float()
        adv = (q_target - v).detach()  # A = min_k Q_target_k(s, a) - V(s), for the actor
        v_loss = _masked_expectile(q_target - v, flat_mask, self.expectile)
        step(self.value_net, v_loss, "v_loss")
        # Q: preferences through the implied reward r_k = Q_k(s, a) - gamma * V(s'), plus the chi^2 regularizer
        with th.no_grad(), self._autocast():
            v_next = self.value_net(next_obs).float().view(s, t)
        with self._autocast():
            q = self.critic(obs, action).float().view(self.n_critics, s, t)
        q_loss = ipl_loss(q, v_next, mask, batch.pairs, batch.label, self.gamma, self.chi2_coef)
        step(self.critic, q_loss, "q_loss")
        # actor: advantage-weighted regression, weights exp(A / beta) clipped at max_weight
        weight = th.exp(adv / self.beta).clamp(max=self.max_weight)
        with self._autocast():
            log_prob = self.policy.log_prob(obs, action).float()
        actor_loss = -(weight * log_prob * flat_mask).sum() / flat_mask.sum().clamp_min(1.0)
        step(self.policy, actor_loss, "actor_loss")
        with th.no_grad():  # preference accuracy of the implied rewards (mean over the critics)
            ret = ((q.detach().mean(dim=0) - self.gamma * v_next) * mask).sum(dim=1)
            accuracy = preference_accuracy(ret[batch.pairs[:, 0]], ret[batch.pairs[:, 1]], batch.label)
            n_real = flat_mask.sum().clamp_min(1.0)
            return {
                "v_loss": v_loss.detach(),
                "q_loss": q_loss.detach(),
                "actor_loss": actor_loss.detach(),
                "accuracy": accuracy,
                "adv_mean": (adv * flat_mask).sum() / n_real,
                "weight_mean": (weight * flat_mask).sum() / n_real,
            }

    # ------------------------------------------------------------------ training
    def train_step(self) -> None:
        assert self.sampler is not None
        lr = self.lr_schedule(self._current_progress_remaining)
        for net in (self.value_net, self.critic, self.policy):
            update_learning_rate(net.optimizer, lr)
        terms = self._terms(self.sampler.sample(), update=True)
        polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
        self.device_metrics.record({f"train/{key}": value for key, value in terms.items()})
        self.logger.record("train/learning_rate", lr)

    def validation_metrics(self) -> dict[str, float]:
        assert self.val_sampler is not None
        batches = ((self._terms(b), b.pairs.shape[0]) for b in self.val_sampler.evaluation_batches())
        return {f"val/{key}": value for key, value in self._mean_over(batches).items()}
