from sb3_cpl.sft.policies import CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_cpl.sft.sft import SFT

__all__ = ["SFT", "CnnPolicy", "MlpPolicy", "MultiInputPolicy"]
