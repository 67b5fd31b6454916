"""Environments: the built-in toy task (and Meta-World, see :mod:`sb3_cpl.envs.metaworld`)."""

import gymnasium as gym

from sb3_cpl.envs.point import PointGoalEnv, make_point_dataset


def register_envs() -> None:
    """Register the package's gymnasium ids (idempotent)."""
    if "PointGoal-v0" not in gym.registry:
        gym.register("PointGoal-v0", entry_point="sb3_cpl.envs.point:PointGoalEnv", max_episode_steps=40)


__all__ = ["PointGoalEnv", "make_point_dataset", "register_envs"]
