"""Preference data, in layers that import only downwards (each below imports nothing above it):

- :mod:`~sb3_cpl.data.dataset`: the format (schema, validation, ``.npz`` I/O); imports no generation, names or envs;
- :mod:`~sb3_cpl.data.generate` (``collect``: Meta-World datasets) and :mod:`~sb3_cpl.data.formats` (one module per
  foreign format), :mod:`~sb3_cpl.data.toy` (the toy datasets);
- :mod:`~sb3_cpl.data.named`: ``resolve(pref_data, env)``, the one place a name becomes a dataset;
- :mod:`~sb3_cpl.data.relabel`: a few labels to many;
- :mod:`~sb3_cpl.data.scores`: segment scores fitted to the labels (Bradley-Terry), the best-ranked fraction.

``sb3_cpl.data.collect`` is the function :func:`sb3_cpl.data.generate.collect.collect`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from sb3_cpl.data.dataset import DatasetError, PreferenceDataset

if TYPE_CHECKING:
    from sb3_cpl.data.generate.collect import collect


def __getattr__(name: str) -> Any:
    if name == "collect":  # imported when first used: it imports torch, which reading a dataset does not need
        from sb3_cpl.data.generate.collect import collect

        globals()["collect"] = collect
        return collect
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["DatasetError", "PreferenceDataset", "collect"]
