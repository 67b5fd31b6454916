"""Optuna samplers of the package's hyperparameters, in rl-zoo3's ``HYPERPARAMS_SAMPLER`` signature."""

from __future__ import annotations

from typing import Any


def sample_cpl_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """CPL: alpha, lambda (contrastive bias), learning rate, BC pretraining steps, batch size.

    :param trial: the optuna trial
    :param n_actions: size of the action space (unused)
    :param n_envs: number of envs (unused: training is offline)
    :param additional_args: rl-zoo3's extra arguments (unused)
    """
    return {
        "alpha": trial.suggest_float("alpha", 0.01, 1.0, log=True),
        "contrastive_bias": trial.suggest_float("contrastive_bias", 0.25, 1.0),
        "learning_rate": trial.suggest_float("learning_rate", 3e-5, 3e-3, log=True),
        "bc_steps": trial.suggest_categorical("bc_steps", [0, 500, 2000, 5000]),
        "batch_size": trial.suggest_categorical("batch_size", [16, 32, 64, 96]),
    }


def sample_sft_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """SFT: learning rate and batch size.

    :param trial: the optuna trial
    :param n_actions: size of the action space (unused)
    :param n_envs: number of envs (unused)
    :param additional_args: rl-zoo3's extra arguments (unused)
    """
    return {
        "learning_rate": trial.suggest_float("learning_rate", 3e-5, 3e-3, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [16, 32, 64, 96]),
    }


SAMPLERS = {"cpl": sample_cpl_params, "sft": sample_sft_params}
