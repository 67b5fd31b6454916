"""imitation's preference data: plain arrays, or its pickled ``PreferenceDataset`` behind ``trust_pickle=True``."""

from __future__ import annotations

import io
import os
import pickle
import warnings
import zipfile
from collections.abc import Mapping
from typing import Any

import numpy as np

from sb3_cpl.data.dataset import DatasetError, PreferenceDataset, read_npz
from sb3_cpl.data.formats._common import format_error


class _Opaque:
    """Stand-in for an imitation class while unpickling without the imitation package."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._args = args
        self.__dict__.update(kwargs)

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 2:  # (dict, slots)
            state = {**(state[0] or {}), **(state[1] or {})}
        if isinstance(state, dict):
            self.__dict__.update(state)


class _ImitationUnpickler(pickle.Unpickler):
    """Maps imitation's classes to :class:`_Opaque`, so its files load without the package installed."""

    def find_class(self, module: str, name: str) -> Any:
        if module == "imitation" or module.startswith("imitation."):
            return type(name, (_Opaque,), {})
        return super().find_class(module, name)


def _fragment_arrays(frags: Any, source: str, which: str) -> dict[str, np.ndarray]:
    """Stack imitation fragments (``obs`` (L+1, ...), ``acts`` (L, ...), ``rews`` (L,)) into arrays."""
    try:
        obs = np.stack([np.asarray(f.obs) for f in frags])
        acts = np.stack([np.asarray(f.acts) for f in frags])
    except AttributeError as e:
        raise format_error(source, which, f"expected trajectory fragments with 'obs' and 'acts', found {e}") from e
    except ValueError as e:
        raise format_error(source, which, f"fragments of different lengths cannot be stacked ({e})") from e
    out = {"obs": obs, "act": acts}
    if all(getattr(f, "rews", None) is not None for f in frags):
        out["rews"] = np.stack([np.asarray(f.rews) for f in frags])
    return out


def from_imitation_pairs(source: str | os.PathLike | Mapping[str, Any], trust_pickle: bool = False) -> PreferenceDataset:
    """Import imitation's preference data without depending on the imitation package.

    *Plain arrays* (an ``.npz`` or a dict, as written by :func:`to_imitation_arrays`): ``obs_1``, ``obs_2``
    (M, L+1, \\*obs_shape) as imitation's fragments store them (the last observation becomes
    ``next_obs``) or (M, L, \\*obs_shape); ``act_1``, ``act_2`` (M, L, \\*act_shape); ``preferences`` (M,)
    = P(the *first* fragment is preferred), imitation's convention, flipped here to ``label = 1 - p``;
    optional ``rews_1``, ``rews_2`` (M, L).

    *Pickle*: the file written by imitation's ``PreferenceDataset.save`` (``fragments1``,
    ``fragments2``, ``preferences``). Unpickling can run arbitrary code, so it is refused unless
    ``trust_pickle=True``; with it a warning is issued. imitation's classes are replaced by plain stand-ins,
    so the package need not be installed.

    :param source: path (``.npz`` for plain arrays, anything else is taken as imitation's pickle) or a mapping
    :param trust_pickle: allow unpickling a file you trust
    :raises DatasetError: a key is missing or malformed, or a pickle was given without ``trust_pickle``
    """
    if isinstance(source, Mapping):
        return _from_imitation_arrays({k: np.asarray(v) for k, v in source.items()}, "imitation arrays")
    name = str(source)
    if not os.path.isfile(name):
        raise FileNotFoundError(f"{name}: no such imitation preference file")
    if zipfile.is_zipfile(name):
        return _from_imitation_arrays(read_npz(name, "imitation arrays"), name)
    if not trust_pickle:
        raise DatasetError(
            f"{name}: this is not an .npz file; taken as imitation's pickled PreferenceDataset, it is refused: "
            "unpickling a file can run arbitrary code. Pass trust_pickle=True only for a file you trust "
            "(or export it with plain arrays: obs_1, act_1, obs_2, act_2, preferences)"
        )
    warnings.warn(f"{name}: unpickling imitation's PreferenceDataset (trust_pickle=True); only do this for trusted files")
    with open(name, "rb") as f:
        raw = f.read()
    try:
        obj = _ImitationUnpickler(io.BytesIO(raw)).load()
    except Exception as e:
        raise DatasetError(f"{name}: cannot unpickle as imitation's PreferenceDataset ({type(e).__name__}: {e})") from e
    for key in ("fragments1", "fragments2", "preferences"):
        if not hasattr(obj, key):
            raise format_error(
                name, key, f"missing from the unpickled {type(obj).__name__} (expected imitation's PreferenceDataset)"
            )
    f1 = _fragment_arrays(list(obj.fragments1), name, "fragments1")
    f2 = _fragment_arrays(list(obj.fragments2), name, "fragments2")
    arrays = {"obs_1": f1["obs"], "act_1": f1["act"], "obs_2": f2["obs"], "act_2": f2["act"]}
    arrays["preferences"] = np.asarray(obj.preferences)
    if "rews" in f1 and "rews" in f2:
        arrays["rews_1"], arrays["rews_2"] = f1["rews"], f2["rews"]
    return _from_imitation_arrays(arrays, name)


def _from_imitation_arrays(arrays: dict[str, np.ndarray], source: str) -> PreferenceDataset:
    for key in ("obs_1", "act_1", "obs_2", "act_2", "preferences"):
        if key not in arrays:
            raise format_error(source, key, f"required key is missing (found: {', '.join(sorted(arrays))})")
    m = arrays["act_1"].shape[0] if arrays["act_1"].ndim >= 2 else -1
    if m < 0:
        raise format_error(source, "act_1", f"expected shape (M, L, *act_shape), found {arrays['act_1'].shape}")
    if m == 0:
        raise format_error(source, "act_1", f"no pair to import (M = 0, shape {arrays['act_1'].shape})")
    seg_len = arrays["act_1"].shape[1]
    obs_parts, next_parts = [], []
    for i in (1, 2):
        obs, act = arrays[f"obs_{i}"], arrays[f"act_{i}"]
        if act.shape != arrays["act_1"].shape:
            raise format_error(source, f"act_{i}", f"expected shape {arrays['act_1'].shape} (as act_1), found {act.shape}")
        if obs.ndim < 2 or obs.shape[0] != m or obs.shape[1] not in (seg_len, seg_len + 1):
            raise format_error(
                source,
                f"obs_{i}",
                f"expected shape ({m}, {seg_len + 1} or {seg_len}, *obs_shape) to match act_{i}, found {obs.shape}",
            )
        obs_parts.append(obs[:, :seg_len])
        next_parts.append(obs[:, seg_len] if obs.shape[1] == seg_len + 1 else None)
    if obs_parts[0].shape != obs_parts[1].shape:
        raise format_error(
            source, "obs_2", f"expected the per-segment shape of obs_1 {obs_parts[0].shape}, found {obs_parts[1].shape}"
        )
    pref = arrays["preferences"]
    if pref.shape != (m,) or pref.dtype.kind not in "fiub":
        raise format_error(
            source, "preferences", f"expected a numeric array of shape ({m},), found shape {pref.shape} dtype {pref.dtype}"
        )
    pref = pref.astype(np.float64)  # 1 - p below is exact in float64 (our export writes float64)
    if not np.isfinite(pref).all() or pref.min() < 0 or pref.max() > 1:
        raise format_error(
            source, "preferences", f"expected P(first preferred) in [0, 1], found range [{pref.min()}, {pref.max()}]"
        )
    reward = None
    if "rews_1" in arrays and "rews_2" in arrays:
        for i in (1, 2):
            if arrays[f"rews_{i}"].shape != (m, seg_len):
                raise format_error(source, f"rews_{i}", f"expected shape ({m}, {seg_len}), found {arrays[f'rews_{i}'].shape}")
        reward = np.concatenate([arrays["rews_1"], arrays["rews_2"]])
    next_obs = None
    if next_parts[0] is not None and next_parts[1] is not None:
        next_obs = np.concatenate([next_parts[0], next_parts[1]])
    pairs = np.stack([np.arange(m), m + np.arange(m)], axis=1).astype(np.int64)
    return PreferenceDataset(
        np.concatenate(obs_parts),
        np.concatenate([arrays["act_1"], arrays["act_2"]]),
        pairs=pairs,
        # imitation: P(first preferred); ours: P(second preferred); 1 - p in float64, exact for our float64 export
        label=(1.0 - np.asarray(pref, dtype=np.float64)).astype(np.float32),
        reward=reward,
        next_obs=next_obs,
        metadata={"imported_from": "imitation", "file": os.path.basename(source)},
        source=source,
    )


def to_imitation_arrays(data: PreferenceDataset) -> dict[str, np.ndarray]:
    """The plain-array form of imitation's preference data (see :func:`from_imitation_pairs`).

    ``obs_i`` is (M, L+1, \\*obs_shape) like imitation's fragments when the dataset has ``next_obs``, else
    (M, L, \\*obs_shape); ``preferences = 1 - label`` (imitation's P(first preferred), float64 so that the import
    gives the labels back exactly); ``rews_i`` when the
    dataset has rewards. Save it with ``np.savez`` (no pickle).

    :param data: a dataset with pairs
    :return: the arrays, keyed ``obs_1``, ``act_1``, ``obs_2``, ``act_2``, ``preferences`` [, ``rews_1``, ``rews_2``]
    """
    if data.pairs is None or data.label is None:
        raise DatasetError(f"{data.source or 'dataset'}: field 'pairs': imitation's format needs labelled pairs")
    if data.mask is not None and not data.mask.all():
        raise DatasetError(
            f"{data.source or 'dataset'}: field 'mask': imitation's fragments have no padding, and "
            f"{int((~data.mask.all(axis=1)).sum())} segments here are padded (export segments of full length)"
        )
    obs = data.obs
    if data.next_obs is not None:
        obs = np.concatenate([data.obs, data.next_obs[:, None]], axis=1)
    out: dict[str, np.ndarray] = {}
    for i, col in ((1, 0), (2, 1)):
        idx = data.pairs[:, col]
        out[f"obs_{i}"], out[f"act_{i}"] = obs[idx], data.action[idx]
        if data.reward is not None:
            out[f"rews_{i}"] = data.reward[idx]
    # float64: 1 - label is exact there (in float32 it rounds for labels below 0.5, and the import would differ)
    out["preferences"] = 1.0 - data.label.astype(np.float64)
    return out
