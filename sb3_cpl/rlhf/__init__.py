"""The reward-model baselines: a preference reward model and PPO on it with a KL penalty (online RLHF)."""

from sb3_cpl.reward.model import PreferenceRewardModel
from sb3_cpl.rlhf.policies import CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_cpl.rlhf.ppo_rlhf import PPORLHF
from sb3_cpl.rlhf.wrappers import LearnedRewardVecEnv

__all__ = ["PPORLHF", "LearnedRewardVecEnv", "PreferenceRewardModel", "CnnPolicy", "MlpPolicy", "MultiInputPolicy"]
