"""The online RLHF baseline of the CPL rebuttal: PPO on a learned preference reward with a KL penalty.

One ``learn()`` call runs the whole recipe::

    1. reward model  r_psi(s, a)  fit on the preferences (Bradley-Terry on summed segment rewards)
    2. BC            pi_ref       fit on the dataset's segments; the PPO policy starts as a copy of it
    3. PPO           on  bound(r_psi(s, a)) - beta_kl * (log pi(a|s) - log pi_ref(a|s))   (online)

The learned reward is paid by :class:`~sb3_cpl.rlhf.wrappers.LearnedRewardVecEnv` (it sees the action the env
executes); the KL penalty is taken in the rollout buffer (:mod:`sb3_cpl.rlhf.buffers`) on the action PPO sampled,
before SB3 clips it to the action space: only that log-ratio estimates ``KL(pi || pi_ref)``.

Steps 1 and 2 run once (at the first ``learn()``); ``total_timesteps`` counts *environment transitions*
of step 3, as in SB3's PPO. The transitions used are reported as ``online_transitions`` (and the logger's
``rlhf/online_transitions``) next to the dataset's state-action count (``rlhf/dataset_state_actions``).
"""

from __future__ import annotations

import copy
import os
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import DictRolloutBuffer, RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.vec_env import VecEnv, unwrap_vec_normalize

from sb3_cpl.common.checks import check_integer
from sb3_cpl.common.offline import Precision, check_training_options, resolve_precision
from sb3_cpl.common.step import BC_DATA, BCData, PreferenceSampler, bc_backward, resolve_mode
from sb3_cpl.data.dataset import PreferenceDataset
from sb3_cpl.data.named import PrefData, resolve
from sb3_cpl.io.safe_load import ModelFileMixin
from sb3_cpl.reward.model import REWARD_KWARGS, PreferenceRewardModel, reward_model_options
from sb3_cpl.rlhf.buffers import KLPenaltyMixin, kl_penalty_buffer_class
from sb3_cpl.rlhf.policies import CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_cpl.rlhf.wrappers import REWARD_BOUNDS, LearnedRewardVecEnv, RewardBound

SelfPPORLHF = TypeVar("SelfPPORLHF", bound="PPORLHF")
REWARD_MODEL_KWARGS = REWARD_KWARGS  # the name this module gave the shared set before it was shared


class _RLHFCallback(BaseCallback):
    """Counts the online transitions and records the wrapper's reward statistics at each rollout's end."""

    def __init__(self, algo: PPORLHF) -> None:
        super().__init__()
        self.algo = algo

    def _on_step(self) -> bool:
        self.algo.online_transitions += self.algo.n_envs
        return True

    def _on_rollout_end(self) -> None:
        algo = self.algo
        self.logger.record("rlhf/online_transitions", algo.online_transitions)
        self.logger.record("rlhf/dataset_state_actions", algo.dataset_state_actions)
        self.logger.record("rlhf/beta_kl", algo.beta_kl)
        if isinstance(algo.env, LearnedRewardVecEnv):
            stats = algo.env.pop_statistics()  # its reward is the learned one: the KL penalty is the buffer's
            kl = algo.rollout_buffer.pop_statistics() if isinstance(algo.rollout_buffer, KLPenaltyMixin) else {}
            if "log_ratio" in kl and "reward" in stats:
                stats["log_ratio"] = kl["log_ratio"]
                stats["reward"] -= algo.beta_kl * kl["log_ratio"]
            for key, value in stats.items():
                self.logger.record(f"rlhf/{key}_mean", value)
        for key, value in algo.pretrain_metrics.items():
            self.logger.record(f"rlhf/{key.replace('/', '_')}", value)


class PPORLHF(ModelFileMixin, PPO):
    """PPO on a reward model learned from a :class:`PreferenceDataset`, with a per-step KL penalty to a BC policy.

    The environment's reward is replaced by :class:`~sb3_cpl.rlhf.wrappers.LearnedRewardVecEnv`; the true
    reward stays in ``info["true_reward"]`` and the ``Monitor`` inside keeps ``rollout/ep_rew_mean`` and
    ``rollout/success_rate`` on the true task. The policy is SB3's actor-critic with a bounded, small
    Gaussian std (:mod:`sb3_cpl.rlhf.policies`); BC fits its mean (the std stays at ``log_std_init``,
    so BC is a squared error as for CPL's deterministic policy) and ``pi_ref`` is a frozen copy.

    :param policy: ``MlpPolicy``, ``CnnPolicy``, ``MultiInputPolicy`` (bounded-std actor-critics) or a class
    :param env: the environment (id, gym env or VecEnv) PPO interacts with
    :param pref_data: the :class:`PreferenceDataset`, the path of its ``.npz`` file, a dataset name or ``auto``
        (see :func:`~sb3_cpl.data.named.resolve`); None only when loading
    :param beta_kl: KL coefficient (CPL rebuttal: 1, 2 or 5; 2 was best)
    :param reward_steps: reward-model gradient steps (as P-IQL's: 50k)
    :param reward_model: an already fitted :class:`PreferenceRewardModel` (or its file) to start from, with its
        weights and optimizer state (it is fit ``reward_steps`` more steps: pass 0 to use it as is); its options
        replace ``reward_kwargs``
    :param reward_kwargs: reward-model options, the same for P-IQL and PPO-RLHF (see
        :func:`~sb3_cpl.reward.model.reward_model_options`): ``net_arch``, ``n_ensemble``, ``activation_fn``,
        ``learning_rate``, ``weight_decay``, and the batching of its fit: ``batch_size``, ``mode``, ``segment_length``
    :param reward_val_fraction: segments held out to report the reward model's ``val/reward_accuracy``
    :param reward_bound: ``tanh`` (default), ``clip`` or ``none``: how the learned reward is bounded
    :param reward_bound_value: the bound (learned rewards lie in [-value, value])
    :param normalize_reward: standardize the learned reward by its mean and std on the dataset before bounding
    :param reward_offset: constant added to the bounded learned reward (a negative value is a per-step cost,
        for tasks where success terminates the episode; see :class:`LearnedRewardVecEnv`)
    :param bc_steps: behaviour-cloning steps of the reference policy (0: PPO starts from its random init)
    :param bc_batch_size: segments per BC batch
    :param bc_learning_rate: Adam learning rate of BC
    :param bc_data: ``all`` (BC on every segment) or ``preferred`` (SFT: the winners)
    :param precision: ``fp32`` (default), ``bf16`` (autocast of the policy's forward pass in BC) or ``auto`` (bf16
        where the hardware computes it natively); PPO itself runs in fp32
    :param chunk_size: segments per forward/backward piece of a BC batch (the pieces' gradients add up to the
        whole batch's); None: the whole batch at once
    :param learning_rate: PPO's learning rate or schedule
    :param policy_kwargs: policy keyword arguments (``net_arch``, ``log_std_init``, ``log_std_bounds``, ...)
    :param verbose: verbosity
    :param seed: seed (reward model, BC batches, PPO)
    :param device: ``cpu``, ``cuda`` or ``auto``
    :param _init_setup_model: build the networks at construction
    :param ppo_kwargs: any other argument of SB3's :class:`~stable_baselines3.PPO` (``n_steps``, ``batch_size``,
        ``n_epochs``, ``gamma``, ``ent_coef``, ``tensorboard_log``, ...)
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    _legacy_key = "beta_kl"  # files saved before PPORLHF recorded its algorithm_name

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str | None,
        pref_data: PrefData | None = None,
        beta_kl: float = 2.0,
        reward_steps: int = 50_000,
        reward_model: PreferenceRewardModel | str | os.PathLike | None = None,
        reward_kwargs: dict[str, Any] | None = None,
        reward_val_fraction: float = 0.1,
        reward_bound: RewardBound = "tanh",
        reward_bound_value: float = 1.0,
        normalize_reward: bool = True,
        reward_offset: float = 0.0,
        bc_steps: int = 10_000,
        bc_batch_size: int = 32,
        bc_learning_rate: float = 1e-3,
        bc_data: BCData = "all",
        precision: Precision = "fp32",
        chunk_size: int | None = None,
        learning_rate: float | Any = 3e-4,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
        **ppo_kwargs: Any,
    ) -> None:
        if env is None and _init_setup_model:
            raise ValueError(
                "PPORLHF needs an env (or env id): PPO collects its transitions online; the spaces in a dataset's "
                "metadata build CPL, SFT and PIQL without one, not PPO-RLHF"
            )
        if beta_kl < 0:
            raise ValueError(f"beta_kl must be >= 0, got {beta_kl}")
        if reward_steps < 0:
            raise ValueError(f"reward_steps must be >= 0, got {reward_steps}")
        if reward_steps == 0 and reward_model is None and _init_setup_model:
            raise ValueError("reward_steps must be >= 1 unless a fitted reward_model is given: PPO needs a learned reward")
        if not 0.0 <= reward_val_fraction < 1.0:
            raise ValueError(f"reward_val_fraction must lie in [0, 1), got {reward_val_fraction}")
        if reward_bound not in REWARD_BOUNDS:
            raise ValueError(f"reward_bound must be one of {REWARD_BOUNDS}, got {reward_bound!r}")
        if not reward_bound_value > 0:
            raise ValueError(f"reward_bound_value must be > 0, got {reward_bound_value}")
        if bc_steps < 0:
            raise ValueError(f"bc_steps must be >= 0, got {bc_steps}")
        if bc_batch_size < 1:
            raise ValueError(f"bc_batch_size must be >= 1, got {bc_batch_size}")
        if not bc_learning_rate > 0:
            raise ValueError(f"bc_learning_rate must be > 0, got {bc_learning_rate}")
        if bc_data not in BC_DATA:
            raise ValueError(f"bc_data must be one of {BC_DATA}, got {bc_data!r}")
        check_training_options(precision, chunk_size)
        buffer_class = ppo_kwargs.get("rollout_buffer_class")
        if buffer_class is not None and not (isinstance(buffer_class, type) and issubclass(buffer_class, KLPenaltyMixin)):
            raise ValueError(
                f"rollout_buffer_class must derive from sb3_cpl.rlhf.buffers.KLPenaltyMixin (it takes the KL penalty on "
                f"the sampled action), got {buffer_class!r}"
            )
        self.beta_kl = beta_kl
        self.reward_steps = reward_steps
        self.reward_kwargs, self._init_reward_model = reward_model_options(reward_kwargs, reward_model)
        self.reward_val_fraction = reward_val_fraction
        self.reward_bound = reward_bound
        self.reward_bound_value = reward_bound_value
        self.normalize_reward = normalize_reward
        self.reward_offset = reward_offset
        self.bc_steps = bc_steps
        self.bc_batch_size = bc_batch_size
        self.bc_learning_rate = bc_learning_rate
        self.bc_data = bc_data
        self.precision = precision
        self.chunk_size = chunk_size
        self.algorithm_name = type(self).__name__  # saved with the model; checked by load()
        self.reward_loc, self.reward_scale = 0.0, 1.0
        self.pretrain_metrics: dict[str, float] = {}
        self._reward_fitted = False
        self._bc_fitted = False
        self.online_transitions = 0
        self.dataset_state_actions = 0
        # the one resolve of pref_data (it checks the argument before anything is loaded or generated)
        self.pref_data: PreferenceDataset | None = None if pref_data is None else resolve(pref_data, env)
        self.reward_model: PreferenceRewardModel
        self.ref_policy: BasePolicy
        super().__init__(
            policy,  # type: ignore[arg-type]
            env,  # type: ignore[arg-type]
            learning_rate=learning_rate,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
            **ppo_kwargs,
        )

    # ------------------------------------------------------------------ setup
    def _setup_model(self) -> None:
        if self.rollout_buffer_class in (None, RolloutBuffer, DictRolloutBuffer):  # SB3's own: from older files
            self.rollout_buffer_class = kl_penalty_buffer_class(self.observation_space)
        super()._setup_model()
        self.ref_policy = copy.deepcopy(self.policy)
        self.ref_policy.set_training_mode(False)
        self.ref_policy.requires_grad_(False)
        self._connect_buffer()
        self.reward_model = PreferenceRewardModel(
            self.observation_space, self.action_space, device=self.device, seed=self.seed, **self.reward_kwargs
        )
        self.reward_model.n_updates = int(getattr(self, "reward_model_updates", 0))  # from a saved file
        if self._init_reward_model is not None:
            self.reward_model.restore_from(self._init_reward_model)
            self._init_reward_model = None
        if self.pref_data is not None:  # the constructor's dataset passes resolve as it is; load(pref_data=...) a name
            self.set_preference_data(self.pref_data)
        if self.env is not None:
            self.env = self._reward_wrapped(self.env)

    def _reward_wrapped(self, venv: VecEnv) -> LearnedRewardVecEnv:
        vec_normalize = unwrap_vec_normalize(venv)
        if vec_normalize is not None and vec_normalize.norm_obs:
            raise ValueError(
                "PPORLHF cannot run on a VecNormalize env with norm_obs=True: the reward model and the reference "
                "policy are fit on the dataset's raw observations and would be fed normalized ones (use norm_obs=False, "
                "or leave out rl-zoo3's normalize)"
            )
        if not isinstance(venv, LearnedRewardVecEnv):
            venv = LearnedRewardVecEnv(venv, self.reward_model)
        venv.reward_model = self.reward_model
        venv.policy, venv.ref_policy = self.policy, self.ref_policy
        venv.beta_kl = 0.0  # the KL penalty is the rollout buffer's, on the sampled (unclipped) action
        venv.reward_bound, venv.bound = self.reward_bound, self.reward_bound_value
        venv.reward_loc, venv.reward_scale, venv.reward_offset = self.reward_loc, self.reward_scale, self.reward_offset
        return venv

    def _connect_buffer(self) -> None:
        buffer: Any = self.rollout_buffer
        buffer.ref_policy, buffer.beta_kl = self.ref_policy, float(self.beta_kl)

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """Set the environment, wrapped in :class:`LearnedRewardVecEnv` (and ``Monitor`` inside, as SB3 does)."""
        super().set_env(self._reward_wrapped(self._wrap_env(env, self.verbose)), force_reset=force_reset)

    def set_preference_data(self, pref_data: PrefData) -> None:
        """Attach the dataset the reward model and the reference policy are fit on (checked against the env's spaces).

        :param pref_data: the dataset, the path of its ``.npz`` file or a name (:func:`~sb3_cpl.data.named.resolve`)
        """
        self._attach_preference_data(resolve(pref_data, self.env))

    def _attach_preference_data(self, data: PreferenceDataset) -> None:
        """Attach a resolved dataset (:meth:`set_preference_data` resolves it, once).

        :param data: the dataset
        """
        data.check_spaces(self.observation_space, self.action_space)
        self.pref_data = data
        self.dataset_state_actions = int(data.mask.sum()) if data.mask is not None else len(data) * data.segment_length

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "pref_data", "_init_reward_model"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        # the reward model's Adam state: IterativeRLHF refits from a loaded model each round
        return [*state_dicts, "ref_policy", "reward_model.net", "reward_model.optimizer"], variables

    def _before_save(self) -> None:
        super()._before_save()
        self.reward_model_updates = int(self.reward_model.n_updates)  # its networks and Adam state are state dicts

    def set_parameters(self, load_path_or_dict: Any, exact_match: bool = True, device: th.device | str = "auto") -> None:
        """SB3's ``set_parameters``; a file saved before the reward model's Adam state was saved loads with a fresh one.

        :param load_path_or_dict: the saved parameters (or the file holding them)
        :param exact_match: every saved network must be given (SB3's check)
        :param device: where to load them
        """
        optimizer = "reward_model.optimizer"
        if isinstance(load_path_or_dict, dict) and exact_match and optimizer not in load_path_or_dict:
            wanted = set(self._get_torch_save_params()[0]) - {optimizer}
            if wanted <= set(load_path_or_dict):  # only the optimizer is missing: an older file
                super().set_parameters(load_path_or_dict, exact_match=False, device=device)
                return
        super().set_parameters(load_path_or_dict, exact_match=exact_match, device=device)

    # ------------------------------------------------------------------ the offline stages
    def fit_reward_model(self) -> dict[str, float]:
        """Stage 1: fit the reward model (``reward_steps``) and its normalization on the dataset."""
        assert self.pref_data is not None
        metrics = self.reward_model.fit(
            self.pref_data,
            self.reward_steps,
            val_fraction=self.reward_val_fraction,
            log_interval=max(self.reward_steps, 1),
            verbose=self.verbose,
        )
        if self.normalize_reward:
            self.reward_loc, self.reward_scale = self.reward_model.reward_statistics(self.pref_data)
            self.reward_scale = max(self.reward_scale, 1e-8)
        self._reward_fitted = True
        self.pretrain_metrics.update(metrics)
        # the fitted model's accuracy on the labels (the fit's logged one averages every step from its random start)
        final = self.reward_model.evaluate(self.pref_data)
        self.pretrain_metrics["reward_accuracy"] = float(final["reward_accuracy"])
        if self.env is not None:
            self.env = self._reward_wrapped(self.env)  # with the fitted normalization
        return metrics

    def fit_reference_policy(self) -> dict[str, float]:
        """Stage 2: behaviour cloning of the policy's mean on the dataset (``bc_steps``); ``pi_ref`` = a frozen copy.

        The loss is :func:`~sb3_cpl.common.losses.bc_loss` (through :func:`~sb3_cpl.common.step.bc_backward`, as
        CPL's and SFT's BC steps), on actions in the env's scale: SB3's PPO policy works in that scale.
        """
        assert self.pref_data is not None
        data = self.pref_data
        sampler = PreferenceSampler(data, 1, mode=resolve_mode("auto", data), device=self.device, seed=self.seed)
        params = [p for name, p in self.policy.named_parameters() if name != "log_std"]  # the std stays at its init
        optimizer = th.optim.Adam(params, lr=self.bc_learning_rate)
        policy: Any = self.policy

        def log_prob_fn(obs: th.Tensor, act: th.Tensor) -> th.Tensor:
            return policy.get_distribution(obs).log_prob(act)

        bf16 = resolve_precision(self.precision, self.device) == "bf16"
        self.policy.set_training_mode(True)
        losses: list[float] = []
        for _ in range(self.bc_steps):
            seg = sampler.sample_segments(self.bc_batch_size, self.bc_data)
            optimizer.zero_grad(set_to_none=True)
            loss = bc_backward(log_prob_fn, seg, self.chunk_size, bf16)
            optimizer.step()
            losses.append(loss.item())
        self.policy.set_training_mode(False)
        self.ref_policy.load_state_dict(self.policy.state_dict())
        self._bc_fitted = True
        metrics = {"bc_loss": float(np.mean(losses[-100:])) if losses else float("nan")}
        self.pretrain_metrics.update(metrics)
        return metrics

    def pretrain(self) -> dict[str, float]:
        """Run the offline stages that have not run yet (reward model, then BC); called by :meth:`learn`."""
        if self._reward_fitted and self._bc_fitted:
            return self.pretrain_metrics
        if self.pref_data is None:
            raise ValueError(
                "PPORLHF has no preference data to fit its reward model and reference policy on: pass pref_data=... "
                "or call set_preference_data() (a loaded model does not carry its dataset)"
            )
        if not self._reward_fitted:
            self.fit_reward_model()
        if not self._bc_fitted:
            self.fit_reference_policy()
        if self.verbose >= 1:
            print("PPORLHF pretraining: " + ", ".join(f"{k}={v:.4f}" for k, v in self.pretrain_metrics.items()))
        return self.pretrain_metrics

    # ------------------------------------------------------------------ online
    def learn(
        self: SelfPPORLHF,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "PPORLHF",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfPPORLHF:
        """Fit the reward model and the reference policy (first call only), then run PPO.

        :param total_timesteps: online environment transitions of PPO
        :param callback: SB3 callback(s)
        :param log_interval: log every this many PPO iterations
        :param tb_log_name: name of the tensorboard run
        :param reset_num_timesteps: start counting timesteps from 0
        :param progress_bar: show a progress bar
        """
        check_integer("total_timesteps", total_timesteps, 0)
        self.pretrain()
        self._connect_buffer()  # beta_kl may have been changed since setup
        callbacks: list[BaseCallback] = [_RLHFCallback(self)]
        if isinstance(callback, list):
            callbacks += callback
        elif callback is not None:
            callbacks.append(callback)  # type: ignore[arg-type]
        return super().learn(
            total_timesteps,
            callback=callbacks,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
