"""Preference data, in layers that import only downwards (each below imports nothing above it):

- :mod:`~sb3_cpl.data.dataset`: the format (schema, validation, ``.npz`` I/O); imports no generation, names or envs;
- :mod:`~sb3_cpl.data.generate` (``collect``: Meta-World datasets) and :mod:`~sb3_cpl.data.formats` (one module per
  foreign format), :mod:`~sb3_cpl.data.toy` (the toy datasets);
- :mod:`~sb3_cpl.data.named`: ``resolve(pref_data, env)``, the one place a name becomes a dataset;
- :mod:`~sb3_cpl.data.relabel`: a few labels to many;
- :mod:`~sb3_cpl.data.scores`: segment scores fitted to the labels (Bradley-Terry), the best-ranked fraction.

``sb3_cpl.data.collect`` is the function :func:`sb3_cpl.data.generate.collect.collect`.
"""

from sb3_cpl.data.dataset import DatasetError, PreferenceDataset
from sb3_cpl.data.generate.collect import collect

__all__ = ["DatasetError", "PreferenceDataset", "collect"]
