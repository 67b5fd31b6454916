from sb3_cpl.piql.piql import PIQL
from sb3_cpl.piql.policies import CnnPolicy, MlpPolicy, MultiInputPolicy

__all__ = ["PIQL", "CnnPolicy", "MlpPolicy", "MultiInputPolicy"]
