"""The online RLHF loop that users would otherwise pick: the loop's rounds with a reward model + PPO as the learner.

:class:`IterativeRLHF` runs the same rounds as :class:`~sb3_cpl.loop.IterativeCPL` (collect, ask, label with the
same queries and teachers, evaluate, save; the same run folder, ``history.json``, ``policy.zip`` and resume),
only step 4 differs::

    round 0   PPORLHF on the labelled segments: reward model r_psi fit on the labels (``steps`` gradient steps),
              pi_ref = BC on the labelled segments (``bc_steps``), then PPO on
              bound(r_psi(s, a)) - beta_kl * (log pi(a|s) - log pi_ref(a|s))  for ``ppo_steps`` transitions
    round k   the last round's model (policy, value function, optimizer, reward model, pi_ref), its reward model
              refit on all labels so far (``steps`` more gradient steps, from its weights), PPO continues on
              the refit reward for ``ppo_steps`` more transitions (pi_ref stays round 0's BC policy)

The next round's segments are rollouts of PPO's policy (its mean action plus the loop's Gaussian
exploration noise, as the CPL loop rolls out its policy), cut and scored by the same teacher. Each history
entry adds ``online_transitions`` (PPO's environment transitions so far; the rollouts that make segments are
counted separately, as ``new_segments`` x ``segment_length``, in both loops) and ``reward_accuracy`` (the refit
reward model's accuracy on the labels so far).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from stable_baselines3.common.env_util import make_vec_env

from sb3_cpl.data.dataset import PreferenceDataset
from sb3_cpl.loop.loop import IterativeCPL, LoopConfig, _is_metaworld, _is_toy, _seed
from sb3_cpl.rlhf import PPORLHF


#: PPO-RLHF settings of the loop (on top of the learner's own defaults): the toy's small network, and the
#: Meta-World settings of benchmark.md section 1 (4 envs x 512 steps per rollout, minibatch 64, 10 epochs, 256x256)
#: (no held-out labels: every label trains the reward model, as every label trains CPL)
def _rlhf_kwargs(n_steps: int, net_arch: list[int]) -> dict[str, Any]:
    """The loop's PPO-RLHF settings at one size: rollouts of ``n_steps`` per env, ``net_arch`` for both networks.

    :param n_steps: PPO's steps per env and rollout
    :param net_arch: the policy's and the reward model's hidden layers
    """
    sizes = {"policy_kwargs": {"net_arch": list(net_arch)}, "reward_kwargs": {"net_arch": list(net_arch)}}
    return {"n_steps": n_steps, "batch_size": 64, "n_epochs": 10, **sizes, "reward_val_fraction": 0.0}


TOY_RLHF_KWARGS: dict[str, Any] = _rlhf_kwargs(256, [64, 64])
DEFAULT_RLHF_KWARGS: dict[str, Any] = _rlhf_kwargs(512, [256, 256])


@dataclasses.dataclass
class RLHFLoopConfig(LoopConfig):
    """:class:`LoopConfig` with the online learner's parameters (``steps`` = reward-model gradient steps per round).

    :param ppo_steps: PPO's online environment transitions per round (PPO collects whole rollouts, so it is rounded
        up to a multiple of ``n_steps * n_envs``; the history's ``online_transitions`` counts what was collected)
    :param beta_kl: KL coefficient of the penalty to the BC reference policy
    :param bc_steps: behaviour-cloning steps of the reference policy in round 0 (None: ``steps``)
    :param n_envs: PPO's parallel environments (in one process)
    :param rlhf_kwargs: more :class:`~sb3_cpl.rlhf.PPORLHF` arguments on top of the loop's defaults
        (:data:`TOY_RLHF_KWARGS` / :data:`DEFAULT_RLHF_KWARGS`): ``n_steps``, ``batch_size``, ``n_epochs``,
        ``learning_rate``, ``policy_kwargs``, ``reward_kwargs``, ``reward_bound``, ...
    """

    ppo_steps: int = 20_000
    beta_kl: float = 2.0
    bc_steps: int | None = None
    n_envs: int = 4
    rlhf_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)

    def validate(self) -> None:
        super().validate()
        if self.ppo_steps < 1:
            raise ValueError(f"ppo_steps must be >= 1, got {self.ppo_steps}")
        if self.beta_kl < 0:
            raise ValueError(f"beta_kl must be >= 0, got {self.beta_kl}")
        if self.bc_steps is not None and self.bc_steps < 0:
            raise ValueError(f"bc_steps must be >= 0, got {self.bc_steps}")
        if self.n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {self.n_envs}")
        for key in ("env", "pref_data", "seed", "device", "beta_kl", "bc_steps", "reward_steps", "reward_model"):
            if key in self.rlhf_kwargs:
                raise ValueError(f"rlhf_kwargs: {key!r} is set by the loop (use the loop's parameter of that name)")
        if self.warm_start:
            raise ValueError("warm_start is a CPL-loop option; the RLHF loop always continues PPO and its reward model")

    def resolved_rlhf_kwargs(self) -> dict[str, Any]:
        """The PPORLHF arguments: the loop's defaults for the env, updated by ``rlhf_kwargs``."""
        base = TOY_RLHF_KWARGS if _is_toy(self.env_id) else DEFAULT_RLHF_KWARGS
        kw = json.loads(json.dumps(base))
        kw.update(self.rlhf_kwargs)
        return kw

    def reward_batch_size(self) -> int:
        """Pairs per reward-model batch asked for (each round uses at most its number of labels)."""
        return int(self.resolved_rlhf_kwargs().get("reward_kwargs", {}).get("batch_size", 64))


class IterativeRLHF(IterativeCPL):
    """The online RLHF loop: the rounds of :class:`IterativeCPL` with a reward model + PPO (with a KL penalty to a
    BC reference, :class:`~sb3_cpl.rlhf.PPORLHF`) as the learner (see the module docstring).

    ::

        loop = IterativeRLHF("PointGoal-v0", "runs/rlhf", teacher="return", queries=50, ppo_steps=20_000)
        loop.run(4)               # 200 labels, 80k online transitions
        model = loop.policy       # the latest PPORLHF model

    Takes the arguments of :class:`IterativeCPL` and the fields of :class:`RLHFLoopConfig` (``ppo_steps``,
    ``beta_kl``, ``bc_steps``, ``n_envs``, ``rlhf_kwargs``); ``steps`` is the reward model's gradient steps per
    round and ``warm_start`` does not apply.
    """

    config_class = RLHFLoopConfig
    config: RLHFLoopConfig

    def _load_policy(self, path: Path) -> PPORLHF:
        return PPORLHF.load(path, device="cpu")

    def _round_extras(self, model: Any) -> dict[str, Any]:
        extras: dict[str, Any] = {"online_transitions": int(model.online_transitions)}
        accuracy = model.pretrain_metrics.get("reward_accuracy", model.pretrain_metrics.get("train/reward_accuracy"))
        if accuracy is not None:
            extras["reward_accuracy"] = float(accuracy)
        return extras

    def _make_env(self, k: int) -> Any:
        cfg = self.config
        env_kwargs = dict(cfg.env_kwargs)
        if cfg.episode_length is not None:  # PPO's episodes as long as the rollouts' and the evaluation's
            env_kwargs["episode_length" if _is_metaworld(cfg.env_id) else "max_episode_steps"] = cfg.episode_length
        return make_vec_env(cfg.env_id, n_envs=cfg.n_envs, seed=_seed(cfg.seed, k, 5), env_kwargs=env_kwargs)

    def _train(self, k: int, data: PreferenceDataset) -> PPORLHF:
        cfg = self.config
        env = self._make_env(k)
        batch_size = min(cfg.reward_batch_size(), data.num_pairs)  # few labels in the first rounds
        if k == 0:
            kw = cfg.resolved_rlhf_kwargs()
            kw["reward_kwargs"] = {**kw.get("reward_kwargs", {}), "batch_size": batch_size}
            model = PPORLHF(
                "MlpPolicy",
                env,
                data,
                beta_kl=cfg.beta_kl,
                reward_steps=cfg.steps,
                bc_steps=cfg.steps if cfg.bc_steps is None else cfg.bc_steps,
                seed=_seed(cfg.seed, k, 4),
                device="cpu",
                **kw,
            )
            model.learn(cfg.ppo_steps, log_interval=None, progress_bar=self.progress)  # type: ignore[arg-type]
        else:
            model = PPORLHF.load(self.round_dir(k - 1) / "policy.zip", env=env, device="cpu")
            model.set_random_seed(_seed(cfg.seed, k, 4))
            model.set_preference_data(data)
            model.reward_steps = cfg.steps
            model.reward_model.batch_size = batch_size
            model.fit_reward_model()  # on all labels so far, from the last round's weights
            model.learn(cfg.ppo_steps, log_interval=None, reset_num_timesteps=False, progress_bar=self.progress)  # type: ignore[arg-type]
        env.close()
        return model
