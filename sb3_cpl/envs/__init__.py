"""Environments and their experts: the toy task (:mod:`~sb3_cpl.envs.point`, :mod:`~sb3_cpl.envs.point_image`) and
Meta-World (:mod:`sb3_cpl.envs.metaworld`: every Meta-World fact of the package, :mod:`sb3_cpl.envs.image`: pixels).

No dataset code lives here; the toy datasets are built by :mod:`sb3_cpl.data.toy` (still reachable as
``sb3_cpl.envs.make_point_dataset`` / ``make_point_image_dataset``, resolved on first access).
"""

from typing import Any

from sb3_cpl.envs.point import PointGoalEnv
from sb3_cpl.envs.point_image import PointGoalImageEnv
from sb3_cpl.envs.registry import UnknownEnvIdError, check_env_id, register_envs

_TOY_DATASETS = ("make_point_dataset", "make_point_image_dataset")


def __getattr__(name: str) -> Any:
    """``sb3_cpl.envs.make_point_dataset`` and ``make_point_image_dataset``: aliases of :mod:`sb3_cpl.data.toy`."""
    if name in _TOY_DATASETS:
        from sb3_cpl.data import toy

        return getattr(toy, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "PointGoalEnv",
    "PointGoalImageEnv",
    "UnknownEnvIdError",
    "check_env_id",
    "make_point_dataset",
    "make_point_image_dataset",
    "register_envs",
]
