"""The package's gymnasium ids: registration and the one check of an env id (unknown ids suggest close ones)."""

from __future__ import annotations

import difflib
import importlib.util

import gymnasium as gym


class UnknownEnvIdError(gym.error.UnregisteredEnv, ValueError):
    """An environment id that gymnasium does not know; the message lists the closest registered ids.

    A ``gymnasium.error.UnregisteredEnv`` (what ``gym.make`` raises) and a ``ValueError`` (what rl-zoo3 raises).
    """


def register_envs() -> None:
    """Register the package's gymnasium ids (idempotent).

    ``PointGoal-v0`` and its pixel version ``PointGoalImage-v0`` always; the Meta-World ids (``<task>-v3``,
    the ``<task>-v2`` aliases and the image ids ``<task>-image-v3`` / ``<task>-image-v2``) only when
    metaworld is installed (the ``metaworld`` extra). Registration uses string entry points and
    imports neither metaworld nor MuJoCo.
    """
    if "PointGoal-v0" not in gym.registry:
        gym.register("PointGoal-v0", entry_point="sb3_cpl.envs.point:PointGoalEnv", max_episode_steps=40)
    if "PointGoalImage-v0" not in gym.registry:
        gym.register("PointGoalImage-v0", entry_point="sb3_cpl.envs.point_image:PointGoalImageEnv", max_episode_steps=40)
    if importlib.util.find_spec("metaworld") is not None:
        from sb3_cpl.envs.image import register_image_envs
        from sb3_cpl.envs.metaworld import register_metaworld_envs

        register_metaworld_envs()
        register_image_envs()


def close_env_ids(env_id: str, n: int = 5) -> list[str]:
    """The registered gymnasium ids closest to ``env_id`` (case-insensitive), best first.

    :param env_id: the id that was not found
    :param n: at most this many
    """
    by_lower: dict[str, str] = {}
    for i in gym.registry:
        by_lower.setdefault(i.lower(), i)
    close = difflib.get_close_matches(env_id.lower(), list(by_lower), n=n, cutoff=0.6)
    return [by_lower[c] for c in close]


def check_env_id(env_id: str) -> str:
    """Return ``env_id`` when gymnasium knows it, else raise :class:`UnknownEnvIdError` suggesting close ids.

    The package's own ids (``PointGoal-v0``, the Meta-World ``<task>-v3`` / ``-v2``) are registered first.

    :param env_id: a gymnasium id
    :raises UnknownEnvIdError: naming the id and the closest registered ones
    """
    register_envs()
    if env_id in gym.registry:
        return env_id
    close = close_env_ids(env_id)
    hint = f"; did you mean {', '.join(repr(c) for c in close)}?" if close else " (no registered id is close)"
    raise UnknownEnvIdError(
        f"unknown environment id {env_id!r}{hint} "
        '(all ids: python -c "import sb3_cpl, gymnasium; gymnasium.pprint_registry()")'
    )
