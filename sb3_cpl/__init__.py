"""sb3_cpl: Contrastive Preference Learning for Stable-Baselines3.

The algorithms are imported when first used (``from sb3_cpl import CPL`` or ``sb3_cpl.CPL``): importing the package
registers the envs without importing torch, so tools that need no network (the labeling server, its render worker)
start in a fraction of the time.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from sb3_cpl.envs import register_envs
from sb3_cpl.version import __version__

if TYPE_CHECKING:
    from sb3_cpl.cpl import CPL
    from sb3_cpl.data.dataset import DatasetError, PreferenceDataset
    from sb3_cpl.ipl import IPL
    from sb3_cpl.piql import PIQL
    from sb3_cpl.ppl import PPL
    from sb3_cpl.pt import PT
    from sb3_cpl.rlhf import PPORLHF, LearnedRewardVecEnv, PreferenceRewardModel
    from sb3_cpl.sft import SFT

#: where each public name lives (imported on first access)
_LAZY = {
    "CPL": "sb3_cpl.cpl",
    "IPL": "sb3_cpl.ipl",
    "PIQL": "sb3_cpl.piql",
    "PPL": "sb3_cpl.ppl",
    "PT": "sb3_cpl.pt",
    "PPORLHF": "sb3_cpl.rlhf",
    "SFT": "sb3_cpl.sft",
    "DatasetError": "sb3_cpl.data.dataset",
    "LearnedRewardVecEnv": "sb3_cpl.rlhf",
    "PreferenceDataset": "sb3_cpl.data.dataset",
    "PreferenceRewardModel": "sb3_cpl.rlhf",
}

register_envs()


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    try:  # a subpackage (``import sb3_cpl; sb3_cpl.cpl``), as when the package imported them all
        return importlib.import_module(f"{__name__}.{name}")
    except ModuleNotFoundError as e:
        if e.name != f"{__name__}.{name}":
            raise
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "CPL",
    "IPL",
    "PIQL",
    "PPL",
    "PT",
    "PPORLHF",
    "SFT",
    "DatasetError",
    "LearnedRewardVecEnv",
    "PreferenceDataset",
    "PreferenceRewardModel",
    "__version__",
]
