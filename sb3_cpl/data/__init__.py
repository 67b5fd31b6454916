"""Preference data: the dataset format and its tools (``collect`` generates Meta-World datasets)."""

from sb3_cpl.data.dataset import DatasetError, PreferenceDataset

# the function shadows the submodule of the same name on purpose: `sb3_cpl.data.collect(...)`;
# `from sb3_cpl.data.collect import CollectConfig` still reaches the module
from sb3_cpl.data.collect import collect  # noqa: E402  isort: skip

__all__ = ["DatasetError", "PreferenceDataset", "collect"]
