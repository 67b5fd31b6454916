from sb3_cpl.cpl.cpl import CPL
from sb3_cpl.cpl.policies import CnnPolicy, MlpPolicy, MultiInputPolicy

__all__ = ["CPL", "CnnPolicy", "MlpPolicy", "MultiInputPolicy"]
