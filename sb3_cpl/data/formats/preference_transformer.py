"""Preference Transformer / Uni-RLHF human labels over flat trajectories (0 = first wins, 1 = second, -1/0.5 tie)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from sb3_cpl.data.dataset import PreferenceDataset, read_npz
from sb3_cpl.data.formats._common import TrajectorySource, format_error
from sb3_cpl.data.formats.hdf5 import MINARI_PREFIX
from sb3_cpl.data.formats.trajectories import cut_windows, load_trajectories, valid_window_starts, window_provenance

_PT_LABEL_KEYS = ("human_label", "labels", "label")


def _pt_labels(raw: np.ndarray, m: int, source: str, key: str) -> np.ndarray:
    """PT / Uni-RLHF labels to P(second wins): scalars 0/1/0.5/-1 or two columns [P(first), P(second)]."""
    if raw.dtype.kind not in "fiub":
        raise format_error(source, key, f"expected numeric labels, found dtype {raw.dtype}")
    lab = raw.astype(np.float64)
    if lab.ndim == 2 and lab.shape == (m, 1):
        lab = lab[:, 0]
    if lab.ndim == 2:
        if lab.shape != (m, 2):
            raise format_error(source, key, f"expected shape ({m},) or ({m}, 2) (one-hot [first, second]), found {raw.shape}")
        if not np.isfinite(lab).all():
            bad = int(np.flatnonzero(~np.isfinite(lab).all(axis=1))[0])
            raise format_error(source, key, f"row {bad} of the two-column labels is not finite: {raw[bad].tolist()}")
        if (lab < 0).any():
            raise format_error(source, key, f"two-column labels must be >= 0, found minimum {lab.min()}")
        total = lab.sum(axis=1)
        if (total <= 0).any():
            bad = int(np.flatnonzero(total <= 0)[0])
            raise format_error(
                source, key, f"row {bad} of the two-column labels sums to 0 (expected e.g. [1, 0], [0, 1], [0.5, 0.5])"
            )
        return (lab[:, 1] / total).astype(np.float32)
    if lab.shape != (m,):
        raise format_error(source, key, f"expected shape ({m},) (one label per start index), found {raw.shape}")
    lab = np.where(lab == -1, 0.5, lab)  # PT marks ties "equally preferable" as -1
    if not np.isfinite(lab).all() or lab.min() < 0 or lab.max() > 1:
        raise format_error(
            source,
            key,
            f"expected labels 0 (first wins), 1 (second wins), 0.5 or -1 (tie), found range [{raw.min()}, {raw.max()}]",
        )
    return lab.astype(np.float32)


def from_preference_transformer(
    labels: str | os.PathLike | Mapping[str, Any],
    trajectories: TrajectorySource,
    query_len: int | None = None,
    label_key: str | None = None,
    check_episodes: bool = True,
) -> PreferenceDataset:
    """Import Preference Transformer / Uni-RLHF human labels together with the trajectories they index.

    The labels (an ``.npz`` or a dict) hold ``start_indices`` and ``start_indices_2`` (M,) integer starts
    of the first and second segment in the flat trajectory arrays, a label ``human_label`` (or ``labels``,
    ``label``; pick one with ``label_key``) of shape (M,) with 0 = the first segment wins, 1 = the second
    wins, 0.5 or -1 = tie (PT's tie marker), or of shape (M, 2) [P(first), P(second)] (one-hot, as PT
    feeds its cross-entropy loss), and optionally ``query_len`` (the stored segment length). PT's own
    label files are pickles of these arrays: load them yourself where you trust them and pass the dict.

    The trajectories are D4RL-style flat arrays (see :func:`load_trajectories`): an HDF5 file (h5py),
    an ``.npz`` file or a dict with ``observations``, ``actions`` and optionally ``rewards``,
    ``terminals``/``timeouts``. Segment ``k`` covers steps ``[s, s + query_len)``; equal start indices
    share one segment.

    :param labels: path of the ``.npz`` label file, or a mapping of its arrays
    :param trajectories: the indexed dataset (path or mapping)
    :param query_len: segment length; default: the labels' ``query_len`` key (one of them is required)
    :param label_key: which key holds the labels (default: the first of human_label, labels, label)
    :param check_episodes: raise when a segment crosses an episode boundary (terminals/timeouts)
    :raises DatasetError: a key is missing or malformed, or an index lies outside the trajectories
    """
    if isinstance(labels, Mapping):
        lab_arrays = {k: np.asarray(v) for k, v in labels.items()}
        lsource = "labels"
    else:
        lab_arrays, lsource = read_npz(labels, "Preference Transformer label"), str(labels)
    for key in ("start_indices", "start_indices_2"):
        if key not in lab_arrays:
            raise format_error(lsource, key, f"required key is missing (found: {', '.join(sorted(lab_arrays))})")
    if label_key is None:
        label_key = next((k for k in _PT_LABEL_KEYS if k in lab_arrays), None)
        if label_key is None:
            raise format_error(lsource, "human_label", f"no label key found (expected one of {', '.join(_PT_LABEL_KEYS)})")
    elif label_key not in lab_arrays:
        raise format_error(
            lsource, label_key, f"label_key '{label_key}' is not in the labels ({', '.join(sorted(lab_arrays))})"
        )
    s1, s2 = lab_arrays["start_indices"], lab_arrays["start_indices_2"]
    for key, arr in (("start_indices", s1), ("start_indices_2", s2)):
        if arr.ndim != 1 or arr.dtype.kind not in "iu":
            raise format_error(lsource, key, f"expected a 1-D integer array, found shape {arr.shape} dtype {arr.dtype}")
        if arr.dtype.kind == "u" and arr.size and int(arr.max()) > np.iinfo(np.int64).max:  # would wrap to < 0
            raise format_error(lsource, key, f"entry {int(arr.argmax())} = {int(arr.max())} is not a step index")
    m = s1.shape[0]
    if s2.shape != (m,):
        raise format_error(lsource, "start_indices_2", f"expected shape ({m},) like start_indices, found {s2.shape}")
    if m == 0:
        raise format_error(lsource, "start_indices", "no labelled pair (M = 0)")
    label = _pt_labels(lab_arrays[label_key], m, lsource, label_key)
    if query_len is None:
        if "query_len" not in lab_arrays:
            raise format_error(lsource, "query_len", "the segment length is not stored; pass query_len=")
        stored = np.asarray(lab_arrays["query_len"]).reshape(-1)
        if stored.size == 0 or stored.dtype.kind not in "iuf":
            raise format_error(lsource, "query_len", f"expected one integer, found {stored.tolist()} ({stored.dtype})")
        query_len = stored[0].item()
    if (
        isinstance(query_len, bool)
        or not isinstance(query_len, (int, float, np.integer, np.floating))
        or query_len != int(query_len)
    ):
        raise format_error(lsource, "query_len", f"expected a whole number of steps, found {query_len!r}")
    query_len = int(query_len)
    if query_len <= 0:
        raise format_error(lsource, "query_len", f"expected a positive segment length, found {query_len}")
    traj, tsource = load_trajectories(trajectories)
    t = traj["observations"].shape[0]
    all_starts = np.concatenate([s1, s2]).astype(np.int64)
    for key, arr in (("start_indices", s1), ("start_indices_2", s2)):
        bad = np.flatnonzero((arr < 0) | (arr.astype(np.int64) + query_len > t))
        if bad.size:
            raise format_error(
                lsource,
                key,
                f"entry {int(bad[0])} = {int(arr[bad[0]])}: a segment of length {query_len} must start in "
                f"[0, {t - query_len}] ({tsource} has {t} steps)",
            )
    same = np.flatnonzero(s1 == s2)
    if same.size:
        raise format_error(
            lsource,
            "start_indices_2",
            f"{same.size} pairs compare a segment with itself (first: entry {int(same[0])}, both start at "
            f"{int(s1[same[0]])}); a preference needs two different segments",
        )
    uniq, inverse = np.unique(all_starts, return_inverse=True)
    if check_episodes:
        allowed = valid_window_starts(traj, query_len)
        for key, arr in (("start_indices", s1), ("start_indices_2", s2)):
            crossing = np.flatnonzero(~np.isin(arr, allowed))
            if crossing.size:
                raise format_error(
                    lsource,
                    key,
                    f"{crossing.size} segments of length {query_len} cross an episode boundary of {tsource} "
                    f"(terminals/timeouts), first at entry {int(crossing[0])} (start {int(arr[crossing[0]])}); pass "
                    "check_episodes=False to keep them",
                )
    seg = cut_windows(traj, uniq, query_len)
    pairs = np.stack([inverse[:m], inverse[m:]], axis=1).astype(np.int64)
    metadata = {
        "imported_from": "preference_transformer",
        "segment_length": int(query_len),
        "label_key": label_key,
        # per segment, where subset() and split() keep them in step (split keeps an episode's windows together)
        "segments": window_provenance(traj, uniq),
        "labels_file": os.path.basename(lsource),
        "trajectories_file": tsource if tsource.startswith(MINARI_PREFIX) else os.path.basename(tsource),
    }
    return PreferenceDataset(
        seg["obs"],
        seg["action"],
        pairs=pairs,
        label=label,
        reward=seg.get("reward"),
        next_obs=seg.get("next_obs"),
        metadata=metadata,
        source=lsource,
    )
