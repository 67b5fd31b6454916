"""Alias of :mod:`sb3_cpl.data.generate.collect` and :mod:`sb3_cpl.data.generate.config` (the code moved there);
kept so that ``from sb3_cpl.data.collect import CollectConfig, collect`` works."""

from sb3_cpl.data.generate.collect import collect, default_workers, format_summary
from sb3_cpl.data.generate.config import GENERATOR_VERSION, PRESETS, CollectConfig

__all__ = ["GENERATOR_VERSION", "PRESETS", "CollectConfig", "collect", "default_workers", "format_summary"]
