"""Policies of IPL: the shared preference actor of :mod:`sb3_cpl.common.policies`; its critics are P-IQL's twin Q
and state-value networks (:mod:`sb3_cpl.piql.policies`)."""

from sb3_cpl.common.policies import CnnPreferencePolicy, MultiInputPreferencePolicy, PreferencePolicy

IPLPolicy = PreferencePolicy
MlpPolicy = PreferencePolicy
CnnPolicy = CnnPreferencePolicy
MultiInputPolicy = MultiInputPreferencePolicy

__all__ = ["IPLPolicy", "MlpPolicy", "CnnPolicy", "MultiInputPolicy"]
