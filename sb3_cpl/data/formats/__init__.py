"""Importers and exporters between :class:`PreferenceDataset` and the formats other preference code uses, one module
per format: :mod:`~.hdf5` (D4RL HDF5, Minari), :mod:`~.trajectories` (flat trajectories, windows),
:mod:`~.cpl_npz` (the official CPL code), :mod:`~.preference_transformer`, :mod:`~.imitation`.

Every importer validates its input and raises :class:`DatasetError` naming the file, the field, what
was expected and what was found. Everything written here is a plain ``.npz`` (no pickle); the one
pickled input format (imitation's saved ``PreferenceDataset``) is read only behind ``trust_pickle=True``.
Trajectories (for Preference Transformer labels and for relabeling) are D4RL-style flat arrays (``.hdf5``,
``.npz``) or a local Minari dataset, read without the minari package (:func:`load_minari`).

Label conventions (ours: ``label`` = P(second segment ``pairs[:, 1]`` wins), 1 = second, 0.5 = tie):

* official CPL code (``label``): the same convention, copied as is;
* Preference Transformer / Uni-RLHF (``human_label``/``labels``): 0 = first (``start_indices``) wins,
  1 = second (``start_indices_2``) wins, 0.5 or -1 = tie (PT's own files mark "equally preferable" as
  -1 and turn it into the two-column label [0.5, 0.5]); a two-column label is [P(first), P(second)];
* imitation (``preferences``): P(*first* fragment preferred), so it is flipped (``1 - p``).
"""

from sb3_cpl.data.formats._common import Arrays, TrajectorySource
from sb3_cpl.data.formats.cpl_npz import from_cpl_npz, to_cpl_npz
from sb3_cpl.data.formats.hdf5 import MINARI_PREFIX, find_minari_dataset, load_minari, minari_root
from sb3_cpl.data.formats.imitation import from_imitation_pairs, to_imitation_arrays
from sb3_cpl.data.formats.preference_transformer import from_preference_transformer
from sb3_cpl.data.formats.trajectories import cut_windows, episode_ends, load_trajectories, valid_window_starts

__all__ = [
    "Arrays",
    "TrajectorySource",
    "MINARI_PREFIX",
    "cut_windows",
    "episode_ends",
    "find_minari_dataset",
    "from_cpl_npz",
    "from_imitation_pairs",
    "from_preference_transformer",
    "load_minari",
    "load_trajectories",
    "minari_root",
    "to_cpl_npz",
    "to_imitation_arrays",
    "valid_window_starts",
]
