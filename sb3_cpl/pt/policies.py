"""Networks of PT: the same as P-IQL's (the shared preference actor, twin Q critics, a state-value network).

PT and P-IQL differ only in the reward model (:mod:`sb3_cpl.reward.transformer`), so the policies
are P-IQL's, re-exported under PT's names.
"""

from sb3_cpl.piql.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, TwinQNetwork, ValueNetwork

PTPolicy = MlpPolicy

__all__ = ["PTPolicy", "MlpPolicy", "CnnPolicy", "MultiInputPolicy", "TwinQNetwork", "ValueNetwork"]
