"""Alias of :mod:`sb3_cpl.data.generate.segments` (the module moved there); kept so old imports work."""

from sb3_cpl.data.generate.segments import (
    sample_starts,
    segments_per_episode,
)

__all__ = ["sample_starts", "segments_per_episode"]
