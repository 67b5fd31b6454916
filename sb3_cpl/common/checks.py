"""Checks that turn bad input and diverging training into clear errors: unknown env ids, non-finite losses."""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping

import gymnasium as gym
import torch as th


class UnknownEnvIdError(gym.error.UnregisteredEnv, ValueError):
    """An environment id that gymnasium does not know; the message lists the closest registered ids.

    A ``gymnasium.error.UnregisteredEnv`` (what ``gym.make`` raises) and a ``ValueError`` (what rl-zoo3 raises).
    """


class NonFiniteLossError(FloatingPointError):
    """A loss term became NaN or inf during training; the message names the algorithm, the step and the term."""


def close_env_ids(env_id: str, n: int = 5) -> list[str]:
    """The registered gymnasium ids closest to ``env_id`` (case-insensitive), best first.

    :param env_id: the id that was not found
    :param n: at most this many
    """
    ids = list(gym.registry)
    by_lower: dict[str, str] = {}
    for i in ids:
        by_lower.setdefault(i.lower(), i)
    close = difflib.get_close_matches(env_id.lower(), list(by_lower), n=n, cutoff=0.6)
    return [by_lower[c] for c in close]


def check_env_id(env_id: str) -> str:
    """Return ``env_id`` when gymnasium knows it, else raise :class:`UnknownEnvIdError` suggesting close ids.

    The package's own ids (``PointGoal-v0``, the Meta-World ``<task>-v3`` / ``-v2``) are registered first.

    :param env_id: a gymnasium id
    :raises UnknownEnvIdError: naming the id and the closest registered ones
    """
    from sb3_cpl.envs import register_envs

    register_envs()
    if env_id in gym.registry:
        return env_id
    close = close_env_ids(env_id)
    hint = f"; did you mean {', '.join(repr(c) for c in close)}?" if close else " (no registered id is close)"
    raise UnknownEnvIdError(
        f"unknown environment id {env_id!r}{hint} "
        '(all ids: python -c "import sb3_cpl, gymnasium; gymnasium.pprint_registry()")'
    )


def check_finite_loss(
    algorithm: str, step: int, terms: Mapping[str, th.Tensor | float], applied: bool = False
) -> dict[str, float]:
    """The losses of one gradient step as floats, or :class:`NonFiniteLossError` when one is NaN or inf.

    Call it before ``optimizer.step()``, so that no update is made with a non-finite loss. The losses are
    scalars read back for the logger anyway, so the check costs no extra device synchronisation.

    :param algorithm: name of the algorithm, for the message
    :param step: the gradient step (1-based) being taken
    :param terms: the loss terms by name (scalar tensors or floats)
    :param applied: the update was already made when the check runs (said in the message)
    :return: the terms as floats
    :raises NonFiniteLossError: naming the algorithm, the step and the non-finite terms
    """
    values = {k: float(v.detach()) if isinstance(v, th.Tensor) else float(v) for k, v in terms.items()}
    bad = [f"{k} = {v}" for k, v in values.items() if not math.isfinite(v)]
    if bad:
        update = "the update with it was already applied" if applied else "no update was made with it"
        raise NonFiniteLossError(
            f"{algorithm}: training stopped at gradient step {step}: {', '.join(bad)} is not finite ({update}). "
            "Usual causes: a learning rate too high, a too large alpha / too small beta, or extreme values in the data"
        )
    return values
