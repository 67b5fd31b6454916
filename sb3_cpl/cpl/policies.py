"""Policies of CPL (the shared preference actor of :mod:`sb3_cpl.common.policies`)."""

from sb3_cpl.common.policies import CnnPreferencePolicy, MultiInputPreferencePolicy, PreferencePolicy

CPLPolicy = PreferencePolicy
MlpPolicy = PreferencePolicy
CnnPolicy = CnnPreferencePolicy
MultiInputPolicy = MultiInputPreferencePolicy

__all__ = ["CPLPolicy", "MlpPolicy", "CnnPolicy", "MultiInputPolicy"]
