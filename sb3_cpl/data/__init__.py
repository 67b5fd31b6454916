"""Preference data, in layers that import only downwards (each below imports nothing above it):

- :mod:`~sb3_cpl.data.dataset`: the format (schema, validation, ``.npz`` I/O); imports no generation, names or envs;
- :mod:`~sb3_cpl.data.generate` (``collect``: Meta-World datasets) and :mod:`~sb3_cpl.data.formats` (one module per
  foreign format), :mod:`~sb3_cpl.data.toy` (the toy datasets);
- :mod:`~sb3_cpl.data.named`: ``resolve(pref_data, env)``, the one place a name becomes a dataset;
- :mod:`~sb3_cpl.data.relabel`: a few labels to many.

``sb3_cpl.data.collect``, ``.behaviour``, ``.teachers``, ``.segments`` and ``.cache`` are aliases of the modules
that moved to :mod:`sb3_cpl.data.generate`.
"""

from sb3_cpl.data.dataset import DatasetError, PreferenceDataset

# the function shadows the submodule of the same name on purpose: `sb3_cpl.data.collect(...)`;
# `from sb3_cpl.data.collect import CollectConfig` still reaches the module
from sb3_cpl.data.collect import collect  # noqa: E402  isort: skip

__all__ = ["DatasetError", "PreferenceDataset", "collect"]
