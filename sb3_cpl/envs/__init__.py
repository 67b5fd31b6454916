"""Environments and their experts: the toy task (:mod:`~sb3_cpl.envs.point`, :mod:`~sb3_cpl.envs.point_image`) and
Meta-World (:mod:`sb3_cpl.envs.metaworld`: every Meta-World fact of the package, :mod:`sb3_cpl.envs.image`: pixels).

No dataset code lives here (the layer below :mod:`sb3_cpl.data`); the toy datasets are built by
:mod:`sb3_cpl.data.toy`.
"""

from sb3_cpl.envs.point import PointGoalEnv
from sb3_cpl.envs.point_image import PointGoalImageEnv
from sb3_cpl.envs.registry import UnknownEnvIdError, check_env_id, register_envs

__all__ = [
    "PointGoalEnv",
    "PointGoalImageEnv",
    "UnknownEnvIdError",
    "check_env_id",
    "register_envs",
]
