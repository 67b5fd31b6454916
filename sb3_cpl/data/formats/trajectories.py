"""Flat trajectories (D4RL layout, from HDF5, ``.npz``, Minari or a dict) and the segment windows cut from them."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from sb3_cpl.data.dataset import read_npz
from sb3_cpl.data.formats._common import TRAJ_KEYS, Arrays, TrajectorySource, format_error
from sb3_cpl.data.formats.hdf5 import MINARI_PREFIX, _read_hdf5, load_minari


def load_trajectories(source: TrajectorySource) -> tuple[dict[str, np.ndarray], str]:
    """Flat trajectory arrays (D4RL layout) from an HDF5 file, an ``.npz`` file, a Minari dataset or a dict of arrays.

    Keys: ``observations`` (T, \\*obs_shape) and ``actions`` (T, \\*act_shape) required; ``rewards`` (T,),
    ``terminals`` (T,), ``timeouts`` (T,) (True at the last step of an episode), ``episode_starts`` (T,)
    (True at the first step) and ``next_observations`` (T, \\*obs_shape) optional.

    :param source: ``.hdf5``/``.h5`` path (needs h5py; a Minari ``main_data.hdf5`` is recognised), ``.npz``
        path, ``minari:<dataset_id>`` or the folder of a local Minari dataset (see :func:`load_minari`),
        or a mapping of arrays
    :return: (validated arrays, a name for error messages)
    """
    if isinstance(source, Mapping):
        arrays = {k: np.asarray(v) for k, v in source.items() if k in TRAJ_KEYS}
        name = "trajectories"
    else:
        name = str(source)
        if name.startswith(MINARI_PREFIX) or os.path.isdir(name):
            return load_trajectories(load_minari(name))[0], name
        if not os.path.isfile(name):
            raise FileNotFoundError(f"{name}: no such trajectory file")
        if Path(name).suffix.lower() in (".hdf5", ".h5"):
            arrays = _read_hdf5(name, TRAJ_KEYS)
        else:
            arrays = {k: v for k, v in read_npz(name, "trajectory").items() if k in TRAJ_KEYS}
    for key in ("observations", "actions"):
        if key not in arrays:
            found = ", ".join(sorted(arrays)) or "none of the known keys"
            raise format_error(name, key, f"required trajectory array is missing (found: {found})")
    obs, act = arrays["observations"], arrays["actions"]
    if obs.ndim < 1 or obs.shape[0] == 0:
        raise format_error(name, "observations", f"expected shape (T, *obs_shape) with T > 0, found {obs.shape}")
    n = obs.shape[0]
    for key, arr in arrays.items():
        if arr.ndim == 0 or arr.shape[0] != n:
            raise format_error(name, key, f"expected {n} rows (one per step, like 'observations'), found shape {arr.shape}")
        if key in ("rewards", "terminals", "timeouts", "episode_starts") and arr.ndim != 1:
            arr = arr.reshape(n, -1)
            if arr.shape[1] != 1:
                raise format_error(name, key, f"expected shape ({n},), found {arrays[key].shape}")
            arrays[key] = arr[:, 0]
    for key in ("observations", "actions", "rewards", "next_observations"):
        val = arrays.get(key)
        if val is not None and np.issubdtype(val.dtype, np.floating) and not np.isfinite(val).all():
            raise format_error(name, key, f"contains {int((~np.isfinite(val)).sum())} NaN or inf values")
    if act.dtype.kind not in "fiu":
        raise format_error(name, "actions", f"expected a numeric array, found dtype {act.dtype}")
    return arrays, name


def episode_ends(arrays: Arrays) -> np.ndarray:
    """Boolean (T,) array, True at the last step of each episode (terminals, timeouts, episode_starts, end)."""
    n = int(np.asarray(arrays["observations"]).shape[0])
    end = np.zeros(n, dtype=bool)
    for key in ("terminals", "timeouts"):
        if key in arrays:
            end |= np.asarray(arrays[key]).astype(bool)
    if "episode_starts" in arrays:
        starts = np.asarray(arrays["episode_starts"]).astype(bool)
        end[:-1] |= starts[1:]
    end[-1] = True
    return end


def valid_window_starts(arrays: Arrays, segment_length: int) -> np.ndarray:
    """All start indices ``s`` whose window ``[s, s + L)`` lies inside one episode (the last step may end it)."""
    end = episode_ends(arrays)
    n = end.size
    if segment_length > n:
        return np.zeros(0, dtype=np.int64)
    # a window is valid when no episode ends among its first L - 1 steps
    c = np.concatenate([[0], np.cumsum(end)])
    starts = np.arange(n - segment_length + 1)
    crossings = c[starts + segment_length - 1] - c[starts]
    return starts[crossings == 0].astype(np.int64)


def episode_of_steps(arrays: Arrays) -> np.ndarray:
    """Integer (T,) array: the episode (0, 1, ...) of each step, from :func:`episode_ends`."""
    end = episode_ends(arrays)
    return np.concatenate([[0], np.cumsum(end[:-1])]).astype(np.int64)


def window_provenance(arrays: Arrays, starts: np.ndarray) -> dict[str, list[int]]:
    """``metadata["segments"]`` of windows cut at ``starts``: their episode and start step, one entry per window
    (so that :meth:`PreferenceDataset.split` keeps overlapping windows of one episode on one side)."""
    idx = np.asarray(starts, dtype=np.int64)
    return {"episode": episode_of_steps(arrays)[idx].tolist(), "start": idx.tolist()}


def cut_windows(arrays: Arrays, starts: np.ndarray, segment_length: int) -> dict[str, np.ndarray]:
    """Segment arrays (``obs``, ``action``, ``reward``, ``next_obs`` where available) of the given windows."""
    idx = np.asarray(starts, dtype=np.int64)[:, None] + np.arange(segment_length)[None, :]
    out = {"obs": np.asarray(arrays["observations"])[idx], "action": np.asarray(arrays["actions"])[idx]}
    if "rewards" in arrays:
        out["reward"] = np.asarray(arrays["rewards"])[idx]
    if "next_observations" in arrays:
        out["next_obs"] = np.asarray(arrays["next_observations"])[idx[:, -1]]
    return out
