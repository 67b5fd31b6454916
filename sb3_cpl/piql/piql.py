"""P-IQL: a reward model learned from preferences and Implicit Q-Learning on the segments it relabels.

The baseline of the CPL paper (Hejna et al., ICLR 2024), after Kostrikov et al.'s IQL, trained as the paper's
code trains it: the reward model and IQL are updated together from the first step (``reward_schedule="joint"``);
the reward model stops after its share of the run (``reward_fraction``, paper: 10%, 50k of 500k steps)::

    reward model (the first reward_fraction of the steps): r_psi fit with Bradley-Terry on sum_t r_psi per segment
    IQL (every step):  transitions (s_t, a_t, r_psi(s_t, a_t), s_{t+1}) of the segments, r_psi without gradients
        V:     L_V  = E[ |tau - 1(u < 0)| u^2 ],  u = min_i Q_target_i(s, a) - V(s)   (expectile tau = 0.7)
        Q:     L_Q  = sum_i E[ (Q_i(s, a) - r - gamma V(s'))^2 ]                      (twin Q, polyak target)
        actor: L_pi = -E[ min(exp(A / beta), w_max) log pi(a | s) ],  A = min_i Q_target_i - V(s)

The actor's ``V(s)`` is the one from before V's step of the same iteration (Kostrikov et al.'s code recomputes it
after the step: one step of lag); kept so that every P-IQL and PT run of benchmark.md is the same algorithm.
"""

from __future__ import annotations

import math
import os
import warnings
from typing import Any, ClassVar, Literal

import numpy as np
import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.utils import polyak_update, update_learning_rate
from typing_extensions import Unpack

from sb3_cpl.common.offline import OfflineOptions, OfflinePreferenceAlgorithm, rng_state_tensor
from sb3_cpl.common.policies import PreferencePolicy
from sb3_cpl.common.utils import scale_action
from sb3_cpl.data.dataset import PreferenceDataset
from sb3_cpl.data.named import PrefData
from sb3_cpl.piql.policies import (
    IQL_CRITIC_STATE_DICTS,
    CnnPolicy,
    MlpPolicy,
    MultiInputPolicy,
    TwinQNetwork,
    ValueNetwork,
    check_iql_options,
    iql_critics,
)
from sb3_cpl.reward.model import REWARD_KWARGS, PreferenceRewardModel, reward_model_options

ActorSchedule = Literal["cosine", "constant"]
RewardSchedule = Literal["joint", "sequential"]
REWARD_SCHEDULES = ("joint", "sequential")
ACTOR_SCHEDULES = ("cosine", "constant")
RewardNormalization = Literal["none", "standardize", "length"]
REWARD_NORMALIZATIONS = ("none", "standardize", "length")
__all__ = ["PIQL", "REWARD_KWARGS", "expectile_loss"]


def expectile_loss(diff: th.Tensor, expectile: float) -> th.Tensor:
    """IQL's asymmetric squared loss ``E[|tau - 1(u < 0)| u^2]`` of ``u = target - prediction``."""
    weight = th.abs(expectile - (diff < 0).float())
    return (weight * diff.square()).mean()


class PIQL(OfflinePreferenceAlgorithm):
    """Preference IQL: Bradley-Terry reward model and IQL on the dataset's transitions relabelled with it.

    One ``learn()`` timestep is one gradient step. With the default ``reward_schedule="joint"`` (the paper's code)
    every step is an IQL step, and the first ``reward_fraction`` of the run's steps (or ``reward_steps`` when given)
    also make one reward-model step on a batch of comparisons (``batch_size`` pairs); IQL reads the rewards of the
    reward model as it is at that step. ``reward_schedule="sequential"`` trains the reward model alone first and
    IQL only in the remaining steps, on rewards of the frozen model (the classic two-phase recipe).

    Each IQL step uses, by default (``iql_batch_size=None``), every transition of as many random segments as a
    reward-model batch holds (``2 * batch_size`` in ``comparison``/``rank`` mode, ``batch_size`` in ``score``
    mode): as the paper's code, which runs IQL on all the transitions of the pair batch (96 pairs of 64 steps:
    about 12k transitions). An integer ``iql_batch_size`` samples that many random transitions instead.
    Within a segment ``s_{t+1}`` is the next observation; after the last
    step it is the dataset's ``next_obs`` (without one, each segment's last step is dropped). The format has
    no terminal flags, so every transition bootstraps (right for Meta-World's time limits).

    The actor is the same :class:`~sb3_cpl.common.policies.PreferencePolicy` as CPL's (for the default
    deterministic policy ``log pi(a|s) = -||mu(s) - a||^2``), so CPL and P-IQL differ only in the objective.
    ``val_fraction`` holds out segments from the *reward model* only (``val/reward_accuracy``); IQL uses
    every segment, since their rewards come from the model.

    :param policy: ``MlpPolicy``, ``CnnPolicy``, ``MultiInputPolicy`` or a policy class
    :param env: environment (or gymnasium id) for spaces and evaluation
    :param pref_data: the :class:`PreferenceDataset`, the path of its ``.npz`` file, a dataset name or ``auto``
        (see :func:`~sb3_cpl.data.named.resolve`); None only when loading
    :param iql_batch_size: transitions per IQL batch; None (default): all the transitions of ``2 * batch_size``
        random segments (``batch_size`` in ``score`` mode), the paper code's IQL batch
    :param reward_fraction: share of the run's steps (of ``learn``'s ``total_timesteps``, counted from the first
        step of the model) that also train the reward model (paper: 0.1); used when ``reward_steps`` is None
    :param reward_steps: a fixed number of reward-model steps instead of ``reward_fraction`` (paper: 50k of 500k)
    :param reward_schedule: ``joint`` (P-IQL's default, the paper code: reward model and IQL updated together from
        the first step) or ``sequential`` (the reward model alone first, then IQL on the frozen model's rewards);
        None: the class's ``default_reward_schedule``
    :param reward_model: an already fitted :class:`PreferenceRewardModel` (or its file) to start from (its
        weights and optimizer state); its architecture replaces ``reward_kwargs`` and ``reward_steps`` may then be 0
    :param reward_kwargs: reward-model options, the same for P-IQL and PPO-RLHF (see
        :func:`~sb3_cpl.reward.model.reward_model_options`): ``net_arch`` (default: the actor's),
        ``n_ensemble`` (1), ``activation_fn`` (``relu``), ``learning_rate`` (3e-4), ``weight_decay`` (0);
        ``batch_size``, ``mode`` and ``segment_length`` are P-IQL's own (given here too, they must agree)
    :param reward_normalization: None: the class's ``default_reward_normalization`` (P-IQL ``none``); ``none``
        (paper), ``standardize`` (zero mean, unit std over the transitions) or
        ``length`` (each reward divided by its segment's number of real steps, or by ``segment_length`` when the
        reward model trained on shorter crops: for a reward model whose segment score is a weighted *mean* of its
        rewards, as PT's, the rewards then sum over a scored window to about its score, the units of P-IQL's summed
        rewards)
    :param gamma: discount (paper: 0.99)
    :param tau: polyak coefficient of the target critics (paper code: 0.005)
    :param expectile: expectile of the value regression (paper: 0.7)
    :param beta: temperature of the advantage weights ``exp(A / beta)`` (paper: 0.3333, i.e. IQL's inverse
        temperature 3)
    :param max_weight: clip of the advantage weights (paper: 100)
    :param actor_schedule: ``cosine`` (paper: the actor's learning rate decays to 0 over the IQL steps) or ``constant``
    :param critic_net_arch: hidden layers of each Q-function and of V (default: the actor's ``net_arch``)
    :param n_critics: number of Q-functions; the target is their minimum (paper: 2)
    :param kwargs: the options of every offline algorithm (:class:`~sb3_cpl.common.offline.OfflineOptions`); here
        ``learning_rate`` (of actor, critics and value net) defaults to the paper's 3e-4, ``precision`` to ``fp32``
        (``bf16``/``auto`` autocast the IQL step's actor, Q-functions and V; the reward model trains in fp32) and
        ``chunk_size`` (transitions per piece of the actor's batch) to None; ``batch_size`` (paper: 96), ``mode``,
        ``segment_length`` and ``val_fraction`` are the reward model's batches, crops and held-out segments
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    #: the reward model's class (PT: the Preference Transformer's); ``reward_kwargs`` are its options
    reward_model_class: ClassVar[type[PreferenceRewardModel]] = PreferenceRewardModel
    #: the algorithm's name in its warnings and messages (PT, which inherits them, says "PT")
    _display_name: ClassVar[str] = "P-IQL"
    #: the defaults of ``reward_schedule`` and ``reward_normalization`` (a subclass with another recipe, PT, sets its own)
    default_reward_schedule: ClassVar[RewardSchedule] = "joint"
    default_reward_normalization: ClassVar[RewardNormalization] = "none"
    policy: PreferencePolicy
    critic: TwinQNetwork
    critic_target: TwinQNetwork
    value_net: ValueNetwork
    reward_model: PreferenceRewardModel

    default_options: ClassVar[OfflineOptions] = OfflineOptions(learning_rate=3e-4, precision="fp32", chunk_size=None)

    def __init__(
        self,
        policy: str | type[PreferencePolicy],
        env: GymEnv | str | None,
        pref_data: PrefData | None = None,
        *,
        iql_batch_size: int | None = None,
        reward_fraction: float = 0.1,
        reward_steps: int | None = None,
        reward_schedule: RewardSchedule | None = None,
        reward_model: PreferenceRewardModel | str | os.PathLike | None = None,
        reward_kwargs: dict[str, Any] | None = None,
        reward_normalization: RewardNormalization | None = None,
        gamma: float = 0.99,
        tau: float = 0.005,
        expectile: float = 0.7,
        beta: float = 0.3333,
        max_weight: float = 100.0,
        actor_schedule: ActorSchedule = "cosine",
        critic_net_arch: list[int] | None = None,
        n_critics: int = 2,
        **kwargs: Unpack[OfflineOptions],
    ) -> None:
        options = self.resolve_options(kwargs)  # an unknown keyword first, as Python's TypeError
        reward_schedule = self.default_reward_schedule if reward_schedule is None else reward_schedule
        reward_normalization = self.default_reward_normalization if reward_normalization is None else reward_normalization
        if iql_batch_size is not None and iql_batch_size < 1:
            raise ValueError(f"iql_batch_size must be >= 1 or None (the batch's transitions), got {iql_batch_size}")
        if reward_steps is not None and reward_steps < 0:
            raise ValueError(f"reward_steps must be >= 0 or None (use reward_fraction), got {reward_steps}")
        if not 0.0 <= reward_fraction <= 1.0:
            raise ValueError(f"reward_fraction must lie in [0, 1], got {reward_fraction}")
        no_reward = reward_steps == 0 or (reward_steps is None and reward_fraction == 0)
        if no_reward and reward_model is None and options["_init_setup_model"]:
            raise ValueError(
                "reward_steps must be >= 1 (or reward_fraction > 0) unless a fitted reward_model is given: "
                "IQL needs a learned reward"
            )
        if reward_schedule not in REWARD_SCHEDULES:
            raise ValueError(f"reward_schedule must be one of {REWARD_SCHEDULES}, got {reward_schedule!r}")
        check_iql_options(gamma, tau, expectile, beta, max_weight, n_critics)
        if actor_schedule not in ACTOR_SCHEDULES:
            raise ValueError(f"actor_schedule must be one of {ACTOR_SCHEDULES}, got {actor_schedule!r}")
        if reward_normalization not in REWARD_NORMALIZATIONS:
            raise ValueError(f"reward_normalization must be one of {REWARD_NORMALIZATIONS}, got {reward_normalization!r}")
        batching = dict(batch_size=options["batch_size"], mode=options["mode"], segment_length=options["segment_length"])
        self.reward_kwargs, self._init_reward_model = reward_model_options(
            reward_kwargs, reward_model, batching, model_class=self.reward_model_class
        )
        self.iql_batch_size = iql_batch_size
        self.reward_fraction = reward_fraction
        self.reward_steps = reward_steps
        self.reward_schedule = reward_schedule
        self.reward_normalization = reward_normalization
        self.gamma = gamma
        self.tau = tau
        self.expectile = expectile
        self.beta = beta
        self.max_weight = max_weight
        self.actor_schedule = actor_schedule
        self.critic_net_arch = None if critic_net_arch is None else list(critic_net_arch)  # None: the actor's
        self.n_critics = n_critics
        self._reward_updates = 0  # reward-model steps done (the reward model trains while < _reward_target)
        self._reward_target: int | None = reward_steps  # set by learn() from reward_fraction when reward_steps is None
        self._iql_start_timestep = 0  # num_timesteps when phase 2 started
        self.reward_stats = (0.0, 1.0)  # mean, std of the relabelled rewards (for reward_normalization)
        self._transitions: dict[str, th.Tensor] | None = None
        self._transition_generator: th.Generator | None = None
        self._transition_state: Any = None  # a saved run's transition stream, set when it is rebuilt
        super().__init__(policy, env, pref_data, **options)

    # ------------------------------------------------------------------ setup
    def _setup_networks(self) -> None:
        # one width for every network unless told otherwise (the paper: critics and reward model like the actor)
        if self.critic_net_arch is None:
            self.critic_net_arch = list(self.policy.net_arch)
        for key, value in self._reward_model_defaults().items():
            self.reward_kwargs.setdefault(key, value)
        self.critic, self.critic_target, self.value_net = iql_critics(
            self.policy, self.lr_schedule, self.critic_net_arch, self.n_critics, self.device
        )
        self.reward_model = self.reward_model_class(
            self.observation_space, self.action_space, device=self.device, seed=self.seed, **self.reward_kwargs
        )
        if self._init_reward_model is not None:
            self.reward_model.restore_from(self._init_reward_model)
            self._init_reward_model = None

    def _reward_model_defaults(self) -> dict[str, Any]:
        """Reward-model options that follow the actor unless ``reward_kwargs`` sets them (the paper: its widths)."""
        return {"net_arch": list(self.policy.net_arch)}

    def _attach_preference_data(self, data: PreferenceDataset) -> None:
        super()._attach_preference_data(data)
        self._transitions = None  # relabelled again from the new data when IQL needs them

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "_transitions",
            "_transition_generator",
            "_transition_state",
            "_init_reward_model",
        ]

    # the IQL transition batches' generator is a random stream of the run too: saved and restored with the others
    def _capture_rng_states(self) -> None:
        super()._capture_rng_states()
        gen = self._transition_generator
        if self._rng_states is not None:
            self._rng_states["transitions"] = None if gen is None else gen.get_state().tolist()

    def _restore_rng_states(self) -> None:
        states = self._restorable_rng_states()
        if states is not None and states.get("transitions") is not None:
            self._transition_state = states["transitions"]
            self._transition_generator = None
        super()._restore_rng_states()

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        state_dicts += IQL_CRITIC_STATE_DICTS
        state_dicts += ["reward_model.net", "reward_model.optimizer"]
        return state_dicts, variables

    @property
    def reward_done(self) -> bool:
        """Whether the reward model has had all its steps (False before ``learn`` sets the share of a run)."""
        return self._reward_target is not None and self._reward_updates >= self._reward_target

    def reward_target(self, total_timesteps: int) -> int:
        """Reward-model steps of a run that ends at step ``total_timesteps``: ``reward_steps``, or
        ``ceil(reward_fraction * total_timesteps)``."""
        if self.reward_steps is not None:
            return self.reward_steps
        return math.ceil(self.reward_fraction * total_timesteps)

    def _check_phases(self, total_timesteps: int) -> None:
        """Set the reward model's share of the run; warn when the reward phase leaves no room for what it is for."""
        self._reward_target = self.reward_target(total_timesteps)
        if not self.reward_done and self._transitions is not None:
            self._transitions.pop("reward", None)  # a longer run: the reward model trains again, rewards change
        left = max(self._reward_target - self._reward_updates, 0)
        steps = total_timesteps - self.num_timesteps
        if left == 0 or steps <= 0:
            return
        what = (
            f"reward_steps={self.reward_steps}" if self.reward_steps is not None else f"reward_fraction={self.reward_fraction}"
        )
        if self.reward_schedule == "sequential" and left >= steps:
            warnings.warn(
                f"{self._display_name}: the reward phase ({what}: {left} reward-model steps to go) fills all {steps} "
                f"steps of this learn() (total_timesteps={total_timesteps}): IQL never starts and the policy stays untrained. "
                "Learn for more steps, lower reward_steps, or use reward_schedule='joint'",
                stacklevel=3,
            )
        elif self.reward_schedule == "joint" and left > steps:
            warnings.warn(
                f"{self._display_name}: {what} asks for {left} more reward-model steps but this learn() has only "
                f"{steps} steps (total_timesteps={total_timesteps}): the reward model trains in every step and stops "
                "short of it",
                stacklevel=3,
            )

    # ------------------------------------------------------------------ the transitions
    @th.no_grad()
    def _build_transitions(self) -> dict[str, th.Tensor]:
        """Index the (s_t, a_t, s_{t+1}) of every segment and relabel them with the (frozen) reward model."""
        data = self.pref_data
        assert data is not None
        n, length = data.obs.shape[:2]
        mask = data.mask if data.mask is not None else np.ones((n, length), dtype=bool)
        lengths = mask.sum(axis=1)
        # obs_ext[i, t + 1] is s_{t+1}; after the last real step it is next_obs (when the data has it)
        obs_ext = np.concatenate([data.obs, data.obs[:, -1:]], axis=1)
        t = np.arange(length)[None, :]
        valid = mask & (t < lengths[:, None] - 1)
        if data.next_obs is not None:
            obs_ext[np.arange(n), lengths] = data.next_obs
            valid = mask.copy()
        seg_idx, t_idx = np.nonzero(valid)
        if seg_idx.size == 0:
            raise ValueError("the dataset holds no transition: segments of one step need 'next_obs'")
        dev = self.device
        tr = {
            "obs": th.as_tensor(obs_ext, device=dev),
            "action": th.as_tensor(scale_action(self.action_space, data.action), device=dev),
            "valid": th.as_tensor(valid, device=dev),
            "mask": th.as_tensor(mask, device=dev),
            "seg": th.as_tensor(seg_idx, device=dev),
            "t": th.as_tensor(t_idx, device=dev),
        }
        if self._transition_generator is None:
            self._transition_generator = th.Generator(device=dev)
            self._transition_generator.manual_seed(int(np.random.SeedSequence([self.seed or 0, 1]).generate_state(1)[0]))
            if self._transition_state is not None:  # a resumed run goes on with the saved stream
                self._transition_generator.set_state(rng_state_tensor(self._transition_state, "transitions"))
                self._transition_state = None
        if self.verbose >= 1:
            dropped = "" if data.next_obs is not None else " (no next_obs: each segment's last step dropped)"
            print(f"{self._display_name}: {seg_idx.size} transitions indexed{dropped}")
        return tr

    @th.no_grad()
    def _relabel_all(self, tr: dict[str, th.Tensor]) -> None:
        """Rewards of every transition under the (now frozen) reward model, cached as ``tr["reward"]`` (N, L)."""
        n, length = tr["valid"].shape
        reward = th.zeros((n, length), device=self.device)
        chunk = 16384
        self.reward_model.net.eval()
        for i in range(0, tr["seg"].shape[0], chunk):
            s, k = tr["seg"][i : i + chunk], tr["t"][i : i + chunk]
            reward[s, k] = self.reward_model.step_rewards(tr["obs"], tr["action"], tr["mask"], s, k).float()
        flat = reward[tr["seg"], tr["t"]]
        mean, std = float(flat.mean()), float(flat.std()) if flat.numel() > 1 else 1.0
        self.reward_stats = (mean, std)
        if self.reward_normalization == "standardize":
            reward = (reward - mean) / max(std, 1e-8)
        elif self.reward_normalization == "length":
            reward = reward / self._score_window(tr["mask"].sum(dim=1, keepdim=True))
        tr["reward"] = reward
        if self.verbose >= 1:
            print(f"{self._display_name}: {flat.numel()} transitions relabelled, reward mean {mean:.4g} std {std:.4g}")

    def _score_window(self, lengths: th.Tensor) -> th.Tensor:
        """Steps of the window a segment's score covered when the reward model was fit (``length`` normalization):
        its real steps, or the crop length when the model trained on shorter crops (``segment_length``)."""
        window = lengths.clamp_min(1)
        crop = self.reward_model.segment_length
        return window.clamp_max(crop) if crop is not None else window

    def relabelled_transitions(self) -> dict[str, th.Tensor]:
        """The transition index and, once the reward model is done, every transition's reward (``reward``, (N, L))."""
        if self._transitions is None:
            self._transitions = self._build_transitions()
        if self.reward_done and "reward" not in self._transitions:
            self._relabel_all(self._transitions)
        return self._transitions

    def _iql_segments(self) -> int:
        """Segments per IQL batch when ``iql_batch_size`` is None: as many as a reward-model batch holds."""
        assert self.sampler is not None
        return self.batch_size if self.sampler.mode == "score" else 2 * self.batch_size

    def _iql_batch(self) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """(obs, action, reward, next_obs) of one IQL batch; the rewards of the reward model as it is now."""
        tr = self.relabelled_transitions()
        if self.iql_batch_size is None:
            n_seg = min(self._iql_segments(), tr["valid"].shape[0])
            rows = th.randint(tr["valid"].shape[0], (n_seg,), generator=self._transition_generator, device=self.device)
            local, t = th.nonzero(tr["valid"][rows], as_tuple=True)
            seg = rows[local]
        else:
            idx = th.randint(
                tr["seg"].shape[0], (self.iql_batch_size,), generator=self._transition_generator, device=self.device
            )
            seg, t = tr["seg"][idx], tr["t"][idx]
        obs, next_obs, action = tr["obs"][seg, t], tr["obs"][seg, t + 1], tr["action"][seg, t]
        if "reward" in tr:
            reward = tr["reward"][seg, t]
        else:  # the reward model is still training: its current rewards, without gradients
            with th.no_grad():
                self.reward_model.net.eval()
                reward = self.reward_model.step_rewards(tr["obs"], tr["action"], tr["mask"], seg, t).float()
                if self.reward_normalization == "standardize" and reward.numel() > 1:
                    reward = (reward - reward.mean()) / reward.std().clamp_min(1e-8)
                elif self.reward_normalization == "length":
                    reward = reward / self._score_window(tr["mask"][seg].sum(dim=1))
        return obs, action, reward, next_obs

    # ------------------------------------------------------------------ training
    def _actor_learning_rate(self) -> float:
        lr = self.lr_schedule(self._current_progress_remaining)
        if self.actor_schedule == "cosine":
            start = self._iql_start_timestep  # absolute, as SB3's schedules: a resumed learn() goes on, not over
            frac = (self.num_timesteps - start) / max(self._total_timesteps - start, 1)
            lr *= 0.5 * (1.0 + math.cos(math.pi * min(max(frac, 0.0), 1.0)))
        return lr

    def _reward_step(self) -> None:
        assert self.sampler is not None
        # a non-finite loss raises before the reward model's step: the weights stay as they were
        metrics = self.reward_model.train_step(self.sampler.sample(), owner=(type(self).__name__, self.num_timesteps + 1))
        self._reward_updates += 1
        for key, value in metrics.items():
            self.logger.record_mean(f"train/{key}", value)

    def _iql_step(self) -> None:
        obs, action, reward, next_obs = self._iql_batch()

        lr = self.lr_schedule(self._current_progress_remaining)
        actor_lr = self._actor_learning_rate()
        update_learning_rate(self.critic.optimizer, lr)
        update_learning_rate(self.value_net.optimizer, lr)
        update_learning_rate(self.policy.optimizer, actor_lr)

        metrics = self.device_metrics
        # precision bf16: the networks' forward passes under autocast, every loss and target in fp32
        # V: expectile regression of V(s) towards min_i Q_target_i(s, a)
        with th.no_grad(), self._autocast():
            q_target = self.critic_target(obs, action).min(dim=0).values
        with self._autocast():
            v = self.value_net(obs)
        q_target, v = q_target.float(), v.float()
        adv = q_target - v
        v_loss = expectile_loss(adv, self.expectile)
        self.value_net.optimizer.zero_grad(set_to_none=True)
        v_loss.backward()
        metrics.update(self.value_net.optimizer, {"v_loss": v_loss})  # a NaN/inf loss: no update (on the device)

        # Q: TD regression towards r + gamma * V(s') (no terminals in the data)
        with th.no_grad(), self._autocast():
            next_v = self.value_net(next_obs)
        td_target = reward + self.gamma * next_v.float()
        with self._autocast():
            q = self.critic(obs, action)
        q = q.float()
        q_loss = (q - td_target[None]).square().mean(dim=1).sum()
        self.critic.optimizer.zero_grad(set_to_none=True)
        q_loss.backward()
        metrics.update(self.critic.optimizer, {"q_loss": q_loss})  # a NaN/inf loss: no update (on the device)

        # actor: advantage-weighted regression, weights exp(A / beta) clipped at max_weight
        weight = th.exp(adv.detach() / self.beta).clamp(max=self.max_weight)
        self.policy.optimizer.zero_grad(set_to_none=True)
        actor_loss = self._actor_backward(obs, action, weight)
        metrics.update(self.policy.optimizer, {"actor_loss": actor_loss})  # a NaN/inf loss: no update (on the device)

        polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)

        metrics.record(
            {
                "train/v_loss": v_loss,
                "train/q_loss": q_loss,
                "train/actor_loss": actor_loss,
                "train/q_mean": q_target.mean(),
                "train/v_mean": v.mean(),
                "train/adv_mean": adv.mean(),
                "train/weight_mean": weight.mean(),
                "train/weight_clipped": (weight >= self.max_weight).float().mean(),
                "train/reward_mean": reward.mean(),
                "train/iql_batch": float(reward.shape[0]),
            }
        )
        self.logger.record("train/learning_rate", lr)
        self.logger.record("train/actor_learning_rate", actor_lr)

    def _actor_backward(self, obs: th.Tensor, action: th.Tensor, weight: th.Tensor) -> th.Tensor:
        """Backpropagate ``L_pi = -E[w log pi(a|s)]`` piece by piece (``chunk_size`` transitions, forward passes
        under bf16 autocast with ``precision`` bf16); return its detached value."""
        n = weight.shape[0]
        c = self.chunk_size or n
        value = th.zeros((), device=weight.device)
        for start in range(0, n, c):
            piece = slice(start, start + c)
            with self._autocast():
                log_prob = self.policy.log_prob(obs[piece], action[piece])
            loss = -(weight[piece] * log_prob.float()).mean() * (log_prob.shape[0] / n)
            loss.backward()
            value = value + loss.detach()
        return value

    def train_step(self) -> None:
        if self._reward_target is None:  # train_step called outside learn(): the share of a run of this length
            self._reward_target = self.reward_target(max(self._total_timesteps, self.num_timesteps + 1))
        phase = "iql"
        if not self.reward_done:
            self._reward_step()
            phase = "reward+iql" if self.reward_schedule == "joint" else "reward"
            if self.reward_done:
                if self.reward_schedule == "sequential":
                    self._iql_start_timestep = self.num_timesteps + 1
                if self._transitions is not None:
                    self._transitions.pop("reward", None)  # relabel with the final reward model
        if phase != "reward":
            self._iql_step()
        self.logger.record("train/phase", phase, exclude="tensorboard")

    def validation_metrics(self) -> dict[str, float]:
        assert self.val_sampler is not None
        return {f"val/{key}": value for key, value in self.reward_model.accuracy(self.val_sampler).items()}
