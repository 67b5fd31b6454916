"""Policies of SFT: the shared preference actor of :mod:`sb3_cpl.common.policies` (the same networks as CPL's,
so SFT and CPL differ only in the objective)."""

from sb3_cpl.common.policies import CnnPreferencePolicy, MultiInputPreferencePolicy, PreferencePolicy

SFTPolicy = PreferencePolicy
MlpPolicy = PreferencePolicy
CnnPolicy = CnnPreferencePolicy
MultiInputPolicy = MultiInputPreferencePolicy

__all__ = ["SFTPolicy", "MlpPolicy", "CnnPolicy", "MultiInputPolicy"]
