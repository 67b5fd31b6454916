from sb3_cpl.sft.sft import SFT

__all__ = ["SFT"]
