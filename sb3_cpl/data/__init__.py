"""Preference data: the dataset format and its tools."""

from sb3_cpl.data.dataset import DatasetError, PreferenceDataset

__all__ = ["DatasetError", "PreferenceDataset"]
