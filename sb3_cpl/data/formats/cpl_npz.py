"""The official CPL code's ``.npz`` files (Hejna et al.): the paired and the segment-stacked layouts."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from sb3_cpl.data.dataset import DatasetError, PreferenceDataset, atomic_write, read_npz
from sb3_cpl.data.formats._common import format_error

_SCORE_KEYS = ("rl_sum", "score", "reward")  # auto-detected per-segment score keys, in this order


def from_cpl_npz(path: str | os.PathLike, score_key: str | None = None) -> PreferenceDataset:
    """Import a file of the official CPL code (Hejna et al.), in either of its two layouts.

    *Paired*: ``obs_1``, ``obs_2`` (M, L, \\*obs_shape), ``action_1``, ``action_2`` (M, L, \\*act_shape),
    ``label`` (M,) or (M, 1) with 1 = the second segment (``obs_2``) preferred, the convention of the
    CPL code and of this package, so labels are copied unchanged; optional ``reward_1``/``reward_2``
    (M, L) and ``mask_1``/``mask_2`` (M, L). Segment ``i`` of ``obs_1`` becomes segment ``i``, segment
    ``i`` of ``obs_2`` segment ``M + i``, and pair ``i`` is ``(i, M + i)``.

    *Segment-stacked*: ``obs`` (N, L, \\*obs_shape), ``action`` (N, L, \\*act_shape) and a per-segment
    score ``score_key`` (auto-detected among ``rl_sum``, ``score``, ``reward`` when None), of shape (N,)
    or (N, L) (summed over the segment); ``reward`` (N, L) is also kept as the analysis reward. Optional
    ``pairs``/``label`` are kept. The result is a score dataset (CPL's ``rank``/``score`` modes).

    :param path: the ``.npz`` file
    :param score_key: segment-stacked layout: the key of the per-segment score
    :raises DatasetError: a key is missing or malformed (the message names it)
    """
    source = str(path)
    arrays = read_npz(path, "CPL")
    paired = ("obs_1", "obs_2", "action_1", "action_2", "label")
    if any(k in arrays for k in paired[:4]):  # a 'label' alone belongs to the segment-stacked layout's pairs
        for key in paired:
            if key not in arrays:
                raise format_error(source, key, f"the paired CPL layout needs {', '.join(paired)}; this key is missing")
        m = arrays["obs_1"].shape[0] if arrays["obs_1"].ndim else 0
        for key in paired[:4]:
            arr = arrays[key]
            if arr.ndim < 2 or arr.shape[0] != m:
                raise format_error(source, key, f"expected shape (M, L, ...) with M = {m} (as obs_1), found {arr.shape}")
        for a, b in (("obs_1", "obs_2"), ("action_1", "action_2")):
            if arrays[a].shape != arrays[b].shape:
                raise format_error(source, b, f"expected the shape of '{a}' {arrays[a].shape}, found {arrays[b].shape}")
        label = arrays["label"]
        if label.ndim == 2 and label.shape[1] == 1:
            label = label[:, 0]
        if label.shape != (m,):
            raise format_error(source, "label", f"expected shape ({m},) (one label per pair), found {arrays['label'].shape}")
        if label.dtype.kind not in "fiub":
            raise format_error(source, "label", f"expected numeric labels in [0, 1], found dtype {label.dtype}")
        kw: dict[str, Any] = {}
        for name, key in (("reward", "reward"), ("mask", "mask")):
            if f"{key}_1" in arrays or f"{key}_2" in arrays:
                if f"{key}_1" not in arrays or f"{key}_2" not in arrays:
                    missing = f"{key}_1" if f"{key}_1" not in arrays else f"{key}_2"
                    raise format_error(source, missing, f"'{key}_1' and '{key}_2' must be given together; this one is missing")
                for k in (f"{key}_1", f"{key}_2"):
                    if arrays[k].shape != arrays["obs_1"].shape[:2]:
                        raise format_error(source, k, f"expected shape {arrays['obs_1'].shape[:2]}, found {arrays[k].shape}")
                kw[name] = np.concatenate([arrays[f"{key}_1"], arrays[f"{key}_2"]])
        pairs = np.stack([np.arange(m), m + np.arange(m)], axis=1).astype(np.int64)
        return PreferenceDataset(
            np.concatenate([arrays["obs_1"], arrays["obs_2"]]),
            np.concatenate([arrays["action_1"], arrays["action_2"]]),
            pairs=pairs,
            label=label.astype(np.float32),
            metadata={"imported_from": "cpl_npz", "layout": "paired", "file": os.path.basename(source)},
            source=source,
            **kw,
        )
    for key in ("obs", "action"):
        if key not in arrays:
            raise format_error(
                source,
                key,
                "missing: expected the paired CPL layout (obs_1, obs_2, action_1, action_2, label) or the "
                f"segment-stacked one (obs, action, a score such as rl_sum); found keys {', '.join(sorted(arrays))}",
            )
    n = arrays["obs"].shape[0] if arrays["obs"].ndim else 0
    if score_key is None:
        score_key = next((k for k in _SCORE_KEYS if k in arrays), None)
        if score_key is None and "pairs" not in arrays:
            raise format_error(
                source, "score", f"no per-segment score found: pass score_key= (keys: {', '.join(sorted(arrays))})"
            )
    elif score_key not in arrays:
        raise format_error(
            source, score_key, f"score_key '{score_key}' is not in the file (keys: {', '.join(sorted(arrays))})"
        )
    score = None
    if score_key is not None:
        raw = arrays[score_key]
        if raw.dtype.kind not in "fiub":
            raise format_error(source, score_key, f"expected a numeric score, found dtype {raw.dtype}")
        if raw.dtype.kind == "f" and not np.isfinite(raw).all():
            raise format_error(source, score_key, f"contains {int((~np.isfinite(raw)).sum())} NaN or inf values")
        if raw.ndim == 1 and raw.shape == (n,):
            score = raw.astype(np.float32)
        elif raw.ndim == 2 and raw.shape[0] == n:
            score = raw.sum(axis=1).astype(np.float32)
        else:
            raise format_error(
                source, score_key, f"expected a per-segment score of shape ({n},) or ({n}, L), found {raw.shape}"
            )
    reward = arrays.get("reward")
    if reward is not None and reward.shape != arrays["obs"].shape[:2]:
        reward = None  # a per-segment 'reward' is the score, not a per-step reward
    return PreferenceDataset(
        arrays["obs"],
        arrays["action"],
        pairs=arrays.get("pairs"),
        label=arrays.get("label"),
        score=score,
        reward=reward,
        mask=arrays.get("mask"),
        metadata={"imported_from": "cpl_npz", "layout": "segments", "score_key": score_key, "file": os.path.basename(source)},
        source=source,
    )


def to_cpl_npz(data: PreferenceDataset, path: str | os.PathLike) -> Path:
    """Write the paired layout of the official CPL code (see :func:`from_cpl_npz`), atomically, without pickle.

    Keys ``obs_1``, ``obs_2``, ``action_1``, ``action_2``, ``label`` (1 = second preferred, unchanged), plus
    ``reward_1``/``reward_2`` and ``mask_1``/``mask_2`` when the dataset has rewards or a mask.

    :param data: a dataset with pairs
    :param path: the ``.npz`` file to write
    :return: the path written
    """
    if data.pairs is None or data.label is None:
        raise DatasetError(f"{data.source or 'dataset'}: field 'pairs': the CPL paired layout needs labelled pairs")
    a, b = data.pairs[:, 0], data.pairs[:, 1]
    out = {"obs_1": data.obs[a], "obs_2": data.obs[b], "action_1": data.action[a], "action_2": data.action[b]}
    out["label"] = data.label
    for key in ("reward", "mask"):
        arr = getattr(data, key)
        if arr is not None:
            out[f"{key}_1"], out[f"{key}_2"] = arr[a], arr[b]
    return _savez(path, out)


def _savez(path: str | os.PathLike, arrays: Mapping[str, np.ndarray]) -> Path:
    def _write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)  # type: ignore[arg-type]

    return atomic_write(path, _write)
