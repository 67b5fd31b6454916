"""Networks of IPL: the shared preference actor and P-IQL's twin Q critics and state-value network."""

from sb3_cpl.piql.policies import (
    IQL_CRITIC_STATE_DICTS,
    CnnPolicy,
    MlpPolicy,
    MultiInputPolicy,
    TwinQNetwork,
    ValueNetwork,
    iql_critics,
)

__all__ = [
    "IQL_CRITIC_STATE_DICTS",
    "CnnPolicy",
    "MlpPolicy",
    "MultiInputPolicy",
    "TwinQNetwork",
    "ValueNetwork",
    "iql_critics",
]
