"""Environments: the built-in toy task and Meta-World (see :mod:`sb3_cpl.envs.metaworld`)."""

import importlib.util

import gymnasium as gym

from sb3_cpl.envs.point import PointGoalEnv, make_point_dataset
from sb3_cpl.envs.point_image import PointGoalImageEnv, make_point_image_dataset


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


__all__ = ["PointGoalEnv", "PointGoalImageEnv", "make_point_dataset", "make_point_image_dataset", "register_envs"]
