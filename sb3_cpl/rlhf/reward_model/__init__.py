"""Alias of :mod:`sb3_cpl.common.reward_model` (the reward model moved to ``common/``, shared by P-IQL and PPO-RLHF).

A package rather than a ``reward_model.py`` file so that git sees the module's move as a rename.
"""

from sb3_cpl.common.reward_model import (
    ACTIVATIONS,
    FILE_FORMAT_VERSION,
    REWARD_KWARGS,
    PreferenceRewardModel,
    RewardEnsemble,
    space_from_json,
    space_to_json,
)

__all__ = [
    "ACTIVATIONS",
    "FILE_FORMAT_VERSION",
    "REWARD_KWARGS",
    "PreferenceRewardModel",
    "RewardEnsemble",
    "space_from_json",
    "space_to_json",
]
