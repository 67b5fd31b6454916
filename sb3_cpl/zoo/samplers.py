"""Optuna samplers of the package's hyperparameters, in rl-zoo3's ``HYPERPARAMS_SAMPLER`` signature.

The training phases (``bc_steps`` of CPL and PPO-RLHF, ``reward_steps`` of P-IQL and PPO-RLHF) are sampled as
fractions of the run's budget (``-n``): ``bc_fraction`` / ``reward_fraction`` are the trial's parameters and the
step counts follow from them, so ``-n 600`` and ``-n 100000`` explore the same shares of the run. The budget is
read from ``trial.user_attrs["n_timesteps"]`` (set by :class:`sb3_cpl.zoo.experiment.ExperimentManager` before
sampling) or ``additional_args["n_timesteps"]``. For PPO-RLHF ``-n`` counts online transitions and both phases
run before them (gradient steps on the dataset), sized by the same fractions of ``-n``.

Every sampler takes rl-zoo3's arguments ``(trial, n_actions, n_envs, additional_args)``: the optuna trial, the size
of the action space and the number of envs (unused: the offline algorithms do not act, and PPO-RLHF's rollout is
``n_steps * n_envs``), and rl-zoo3's extra arguments (``n_timesteps`` when given); it returns the constructor's
keyword arguments.
"""

from __future__ import annotations

from typing import Any


def budget(trial: Any, additional_args: dict) -> int:
    """The trial's training budget (``-n``) that the phase fractions refer to.

    :param trial: the optuna trial
    :param additional_args: rl-zoo3's extra arguments of the sampler
    :raises ValueError: when neither the trial nor the arguments carry it
    """
    n = additional_args.get("n_timesteps", getattr(trial, "user_attrs", {}).get("n_timesteps"))
    if n is None or int(n) < 1:
        raise ValueError(
            "the sampler needs the run's budget: trial.user_attrs['n_timesteps'] or additional_args['n_timesteps'] "
            f"(a positive number of steps), found {n!r}"
        )
    return int(n)


def phase_steps(trial: Any, name: str, n_timesteps: int, low: float, high: float, at_least: int = 0) -> int:
    """Sample ``<name>_fraction`` in [low, high] and return it as a number of steps of ``n_timesteps``.

    :param trial: the optuna trial
    :param name: the phase (``bc`` or ``reward``): the parameter is ``<name>_fraction``
    :param n_timesteps: the budget
    :param low: smallest fraction
    :param high: largest fraction
    :param at_least: smallest number of steps (1 for a phase that must run)
    """
    return fraction_steps(trial.suggest_float(f"{name}_fraction", low, high), n_timesteps, at_least)


def fraction_steps(fraction: float, n_timesteps: int, at_least: int = 0) -> int:
    """A phase's share of the budget as its number of steps (how a trial's ``<name>_fraction`` becomes ``<name>_steps``).

    :param fraction: the share of the budget
    :param n_timesteps: the budget
    :param at_least: smallest number of steps
    """
    return max(at_least, int(round(fraction * n_timesteps)))


def _iql_params(trial: Any) -> dict[str, Any]:
    """IQL's learning rate, expectile and advantage temperature (P-IQL, PT, IPL)."""
    return {
        "learning_rate": trial.suggest_float("learning_rate", 3e-5, 3e-3, log=True),
        "expectile": trial.suggest_float("expectile", 0.5, 0.95),
        "beta": trial.suggest_float("beta", 0.1, 10.0, log=True),
    }


def sample_cpl_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """CPL: alpha, lambda (contrastive bias), learning rate, BC share of the budget (0-50%), batch size, EMA decay."""
    n = budget(trial, additional_args)
    return {
        "alpha": trial.suggest_float("alpha", 0.01, 1.0, log=True),
        "contrastive_bias": trial.suggest_float("contrastive_bias", 0.25, 1.0),
        "learning_rate": trial.suggest_float("learning_rate", 3e-5, 3e-3, log=True),
        "bc_steps": phase_steps(trial, "bc", n, 0.0, 0.5),
        "batch_size": trial.suggest_categorical("batch_size", [16, 32, 64, 96]),
        "ema_decay": trial.suggest_categorical("ema_decay", [0.0, 0.99, 0.999]),
    }


def sample_sft_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """SFT: learning rate, batch size, which segments it clones (the preferred ones or all), the share of the budget
    spent on BC of all segments first (0-50%, the paper code's pretraining), EMA decay: the same knobs as CPL's sampler
    where SFT has them."""
    n = budget(trial, additional_args)
    return {
        "learning_rate": trial.suggest_float("learning_rate", 3e-5, 3e-3, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [16, 32, 64, 96]),
        "bc_data": trial.suggest_categorical("bc_data", ["preferred", "all"]),
        "bc_steps": phase_steps(trial, "bc", n, 0.0, 0.5),
        "ema_decay": trial.suggest_categorical("ema_decay", [0.0, 0.99, 0.999]),
    }


def sample_piql_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """P-IQL: reward-model share of the budget (5-50%), learning rate, expectile, inverse temperature, batch size."""
    return {
        "reward_steps": phase_steps(trial, "reward", budget(trial, additional_args), 0.05, 0.5, at_least=1),
        **_iql_params(trial),
        "batch_size": trial.suggest_categorical("batch_size", [16, 32, 64, 96]),
    }


def sample_pt_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """PT: reward-model share of the budget (5-50%), its size and learning rate, IQL's learning rate, expectile,
    inverse temperature, batch size."""
    embed_dim = trial.suggest_categorical("embed_dim", [32, 64, 128])
    return {
        **sample_piql_params(trial, n_actions, n_envs, additional_args),
        "reward_kwargs": {
            "embed_dim": embed_dim,
            "attn_dim": embed_dim,
            "n_layers": trial.suggest_int("n_layers", 1, 3),
            "learning_rate": trial.suggest_float("reward_learning_rate", 1e-4, 3e-3, log=True),
        },
    }


def sample_ppo_rlhf_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """PPO-RLHF: KL weight, reward-model and BC steps (each 0-20% of ``-n``; at least one reward step),
    PPO's learning rate, rollout length, entropy bonus."""
    n = budget(trial, additional_args)
    return {
        "beta_kl": trial.suggest_float("beta_kl", 0.01, 5.0, log=True),
        "reward_steps": phase_steps(trial, "reward", n, 0.01, 0.2, at_least=1),
        "bc_steps": phase_steps(trial, "bc", n, 0.0, 0.2),
        "learning_rate": trial.suggest_float("learning_rate", 3e-5, 3e-3, log=True),
        "n_steps": trial.suggest_categorical("n_steps", [256, 512, 1024, 2048]),
        "ent_coef": trial.suggest_float("ent_coef", 1e-8, 0.01, log=True),
    }


def sample_ppl_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """PPL: alpha, the KL weight beta, lambda, the KL discount, learning rate, BC share of the budget (0-50%), batch."""
    n = budget(trial, additional_args)
    return {
        "alpha": trial.suggest_float("alpha", 0.005, 0.5, log=True),
        "kl_coef": trial.suggest_float("kl_coef", 0.1, 3.0, log=True),
        "contrastive_bias": trial.suggest_float("contrastive_bias", 0.5, 1.0),
        "gamma": trial.suggest_categorical("gamma", [0.9, 0.95, 0.99]),
        "learning_rate": trial.suggest_float("learning_rate", 3e-5, 3e-3, log=True),
        "bc_steps": phase_steps(trial, "bc", n, 0.0, 0.5),
        "batch_size": trial.suggest_categorical("batch_size", [16, 32, 64, 96]),
    }


def sample_ipl_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """IPL: the chi^2 weight c, learning rate, expectile, advantage temperature, batch size."""
    return {
        "chi2_coef": trial.suggest_float("chi2_coef", 0.1, 10.0, log=True),
        **_iql_params(trial),
        "batch_size": trial.suggest_categorical("batch_size", [8, 16, 32, 64]),
    }


SAMPLERS = {
    "cpl": sample_cpl_params,
    "ppl": sample_ppl_params,
    "ipl": sample_ipl_params,
    "sft": sample_sft_params,
    "piql": sample_piql_params,
    "pt": sample_pt_params,
    "ppo_rlhf": sample_ppo_rlhf_params,
}
