"""Labeling preferences in a browser: a store of queries and labels, a small ASGI server and page, clips.

``sb3-cpl label serve --data segments.npz --store labels.db`` serves the page; ``sb3-cpl label export`` writes the
labels as a :class:`~sb3_cpl.data.dataset.PreferenceDataset`. The store is usable on its own
(:class:`sb3_cpl.label.store.LabelStore`).
"""

from sb3_cpl.label.store import CHOICES, LabelConflict, LabelStore

__all__ = ["CHOICES", "LabelConflict", "LabelStore"]
