"""Policies of PPL: the shared preference actor of :mod:`sb3_cpl.common.policies` (PPL's default form picks its
``clipped_gaussian`` distribution)."""

from sb3_cpl.common.policies import CnnPreferencePolicy, MultiInputPreferencePolicy, PreferencePolicy

PPLPolicy = PreferencePolicy
MlpPolicy = PreferencePolicy
CnnPolicy = CnnPreferencePolicy
MultiInputPolicy = MultiInputPreferencePolicy

__all__ = ["PPLPolicy", "MlpPolicy", "CnnPolicy", "MultiInputPolicy"]
