"""Importers and exporters between :class:`PreferenceDataset` and the formats other preference code uses.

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

from __future__ import annotations

import io
import json
import os
import pickle
import re
import warnings
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from sb3_cpl.data.dataset import DatasetError, PreferenceDataset, atomic_write, read_npz

Arrays = Mapping[str, Any]
TrajectorySource = str | os.PathLike | Mapping[str, Any]

_SCORE_KEYS = ("rl_sum", "score", "reward")  # auto-detected per-segment score keys, in this order
_PT_LABEL_KEYS = ("human_label", "labels", "label")


def _err(source: str | None, field: str | None, msg: str) -> DatasetError:
    where = f"{source}: " if source else ""
    what = f"field '{field}': " if field else ""
    return DatasetError(f"{where}{what}{msg}")


def _import_h5py(path: str | os.PathLike) -> Any:
    try:
        import h5py  # lazily: h5py is an optional dependency
    except ImportError as e:
        raise ImportError(
            f"{path}: reading HDF5 trajectories needs h5py, which is not installed (pip install h5py); "
            "or convert the file to an .npz with the same keys"
        ) from e
    return h5py


def _read_hdf5(path: str | os.PathLike, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The top-level datasets ``keys`` (those present) of a D4RL-style HDF5 file; needs h5py.

    A Minari ``main_data.hdf5`` (``episode_<i>`` groups, no top-level ``observations``) is read as a Minari dataset.
    """
    h5py = _import_h5py(path)
    out: dict[str, np.ndarray] = {}
    with h5py.File(path, "r") as f:
        if "observations" not in f and any(_MINARI_EPISODE.fullmatch(k) for k in f):
            minari = True
        else:
            minari = False
            for key in keys:
                if key in f:
                    out[key] = np.asarray(f[key][()])
    if minari:
        return _read_minari_file(Path(path))
    return out


# ----------------------------------------------------------------------------------------------- Minari
MINARI_PREFIX = "minari:"
_MINARI_EPISODE = re.compile(r"episode_(\d+)")
_MINARI_MAIN = "main_data.hdf5"
_MINARI_PER_STEP = (("rewards", "rewards"), ("terminations", "terminals"), ("truncations", "timeouts"))


def minari_root() -> Path:
    """Minari's local dataset root: ``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets``."""
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env).expanduser() if env else Path("~/.minari/datasets").expanduser()


def _minari_versions(parent: Path, stem: str) -> list[tuple[int, Path]]:
    if not parent.is_dir():
        return []
    found = []
    for child in parent.iterdir():
        m = re.fullmatch(re.escape(stem) + r"-v(\d+)", child.name)
        if m and child.is_dir():
            found.append((int(m.group(1)), child))
    return sorted(found)


def find_minari_dataset(dataset: str | os.PathLike, root: str | os.PathLike | None = None) -> Path:
    """The ``data`` folder of a local Minari dataset, found by id or by path (no minari package needed).

    :param dataset: a dataset id (``door-human-v2``, ``D4RL/door/human-v2``; optionally prefixed ``minari:``;
        without ``-v<N>`` the highest local version), or the path of a dataset folder, of its ``data``
        folder or of its ``main_data.hdf5``
    :param root: the datasets root (default: :func:`minari_root`)
    :raises FileNotFoundError: no such dataset (the message says where it looked)
    """
    text = str(dataset)
    by_id = text.startswith(MINARI_PREFIX)
    if by_id:
        text = text[len(MINARI_PREFIX) :]
    path = Path(text).expanduser()
    if not by_id and path.exists():
        if path.is_file():
            return path.parent
        return path / "data" if (path / "data").is_dir() else path
    base = Path(root).expanduser() if root is not None else minari_root()
    looked = base / text / "data" / _MINARI_MAIN
    candidate = base / text
    if not candidate.is_dir() and not re.search(r"-v\d+$", text):
        versions = _minari_versions(candidate.parent, candidate.name)
        if versions:
            candidate = versions[-1][1]
    if candidate.is_dir():
        return candidate / "data"
    local = (
        sorted(str(p.parent.parent.relative_to(base)) for p in base.glob(f"**/data/{_MINARI_MAIN}")) if base.is_dir() else []
    )
    hint = f"local datasets there: {', '.join(local[:10])}" if local else "no local Minari dataset there"
    raise FileNotFoundError(
        f"minari:{text}: no local Minari dataset with this id: looked for {looked} (root: {base}, from "
        f"{'root=' if root is not None else '$MINARI_DATASETS_PATH or ~/.minari/datasets'}; {hint}). "
        "Download it with minari, set MINARI_DATASETS_PATH, or pass the dataset folder's path"
    )


def _space_order(key: str) -> tuple[int, int, str]:
    """Tuple spaces (``_index_<i>``) in index order, Dict spaces in sorted key order."""
    m = re.fullmatch(r"_index_(\d+)", key)
    return (0, int(m.group(1)), "") if m else (1, 0, key)


def _minari_leaves(node: Any, name: str, where: str) -> list[tuple[str, np.ndarray]]:
    """(name, array) of every array under an HDF5 dataset or group (nested Dict/Tuple spaces), in a fixed order."""
    if hasattr(node, "keys"):  # an h5py group
        if not len(node.keys()):
            raise _err(where, name, "an empty group (expected an array, or groups of arrays for Dict/Tuple spaces)")
        out: list[tuple[str, np.ndarray]] = []
        for key in sorted(node.keys(), key=_space_order):
            out.extend(_minari_leaves(node[key], f"{name}/{key}", where))
        return out
    arr = np.asarray(node[()])
    if arr.ndim == 0 or arr.dtype.kind not in "fiub":
        raise _err(where, name, f"expected a numeric array with one row per step, found shape {arr.shape} dtype {arr.dtype}")
    return [(name, arr)]


def _minari_space(node: Any, name: str, where: str) -> tuple[np.ndarray, list[str]]:
    """The per-step array of observations/actions (a Dict/Tuple space flattened and concatenated, float32), and
    the names of its parts below ``name`` (``[""]`` for a plain array)."""
    leaves = _minari_leaves(node, name, where)
    if len(leaves) == 1 and not hasattr(node, "keys"):
        return leaves[0][1], [""]
    n = leaves[0][1].shape[0]
    if any(arr.shape[0] != n for _, arr in leaves):
        shapes = ", ".join(f"{k} {arr.shape}" for k, arr in leaves)
        raise _err(where, name, f"the parts of a Dict/Tuple space have different numbers of rows: {shapes}")
    flat = np.concatenate([arr.reshape(n, -1).astype(np.float32) for _, arr in leaves], axis=1)
    return flat, [k[len(name) :] for k, _ in leaves]


def _read_minari_file(path: Path) -> dict[str, np.ndarray]:
    """Flat D4RL-layout arrays from a Minari ``main_data.hdf5`` (see :func:`load_minari`)."""
    h5py = _import_h5py(path)
    where = str(path)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in _TRAJ_KEYS}
    obs_parts: list[str] | None = None
    with h5py.File(path, "r") as f:
        episodes = sorted(((int(m.group(1)), k) for k in f if (m := _MINARI_EPISODE.fullmatch(k))), key=lambda e: e[0])
        if not episodes:
            found = ", ".join(sorted(f.keys())[:10]) or "nothing"
            raise _err(where, "episode_0", f"no Minari episode groups episode_<i> in the file (found: {found})")
        for _, key in episodes:
            ep = f[key]
            if not hasattr(ep, "keys"):
                raise _err(where, key, "expected an HDF5 group holding the episode's arrays, found a dataset")
            for req in ("observations", "actions"):
                if req not in ep:
                    raise _err(where, f"{key}/{req}", f"required array is missing (found: {', '.join(sorted(ep.keys()))})")
            act, _ = _minari_space(ep["actions"], f"{key}/actions", where)
            obs, names = _minari_space(ep["observations"], f"{key}/observations", where)
            t = act.shape[0]
            if obs.shape[0] != t + 1:
                raise _err(
                    where,
                    f"{key}/observations",
                    f"expected {t + 1} rows (Minari stores the T + 1 observations of an episode of T = {t} actions), "
                    f"found {obs.shape[0]}",
                )
            if obs_parts is None:
                obs_parts = names
            elif names != obs_parts:
                raise _err(where, f"{key}/observations", f"the observation parts {names} differ from episode 0's {obs_parts}")
            if t == 0:
                continue
            n_before = len(parts["observations"])
            for src, dst in _MINARI_PER_STEP:
                if src in ep:
                    arr = np.asarray(ep[src][()])
                    if arr.shape[:1] != (t,) or arr.size != t:
                        raise _err(where, f"{key}/{src}", f"expected shape ({t},) (one per action), found {arr.shape}")
                    if len(parts[dst]) != n_before:
                        raise _err(where, f"{key}/{src}", "present here but missing in an earlier episode")
                    parts[dst].append(arr.reshape(t))
                elif parts[dst]:
                    raise _err(where, f"{key}/{src}", "present in earlier episodes but missing here")
            parts["observations"].append(obs[:-1])
            parts["next_observations"].append(obs[1:])
            parts["actions"].append(act)
            start = np.zeros(t, dtype=bool)
            start[0] = True
            parts["episode_starts"].append(start)
    if not parts["observations"]:
        raise _err(where, "episode_0/actions", "every episode is empty (0 steps)")
    out = {}
    for k, v in parts.items():
        if not v:
            continue
        try:
            out[k] = np.concatenate(v)
        except ValueError as e:
            raise _err(where, k, f"episodes have different per-step shapes ({e})") from e
    return out


def load_minari(dataset: str | os.PathLike, root: str | os.PathLike | None = None) -> dict[str, np.ndarray]:
    """Flat trajectory arrays (D4RL layout) from a local Minari dataset, without the minari package (needs h5py).

    Minari keeps a dataset in ``<root>/<dataset_id>/data/``: ``metadata.json`` (``data_format`` must be
    ``hdf5``) and ``main_data.hdf5`` with one group ``episode_<i>`` per episode holding ``observations``
    (T+1, \\*obs_shape), ``actions`` (T, \\*act_shape), ``rewards``, ``terminations``, ``truncations`` (T,)
    (and ``infos``, ignored). A Dict or Tuple space is a group of arrays (``_index_<i>`` for tuples);
    it is flattened per step and concatenated (Tuple parts in order, Dict keys sorted, nested alike).

    Episodes are concatenated in id order into ``observations`` (the first T observations),
    ``next_observations`` (the last T), ``actions``, ``rewards``, ``terminals`` (terminations),
    ``timeouts`` (truncations) and ``episode_starts``: flat index ``s`` of episode ``k`` is step
    ``s - (T_0 + ... + T_{k-1})`` of it, the indexing Preference Transformer labels use.

    :param dataset: a dataset id (``door-human-v2``, ``D4RL/door/human-v2``, optionally ``minari:``-prefixed;
        without ``-v<N>`` the highest local version) looked up under ``root``, or the path of a dataset
        folder, its ``data`` folder or its ``main_data.hdf5``
    :param root: the datasets root (default: ``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets``)
    :raises FileNotFoundError: no such dataset (the message says where it looked)
    :raises DatasetError: the folder is not in Minari's HDF5 layout (the message names the file and field)
    """
    data_dir = find_minari_dataset(dataset, root)
    meta_path = data_dir / "metadata.json"
    main = data_dir / _MINARI_MAIN
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise _err(str(meta_path), None, f"not valid JSON ({e})") from e
        fmt = meta.get("data_format", "hdf5") if isinstance(meta, dict) else None
        if fmt != "hdf5":
            raise _err(
                str(meta_path),
                "data_format",
                f"only Minari's 'hdf5' format is read here, found {fmt!r} (recreate the dataset with "
                "data_format='hdf5', or export its episodes to an .npz of flat arrays)",
            )
    if not main.is_file():
        found = ", ".join(sorted(p.name for p in data_dir.iterdir())[:10]) if data_dir.is_dir() else "no such folder"
        raise _err(
            str(data_dir),
            _MINARI_MAIN,
            f"not a Minari dataset in the HDF5 layout: expected {main} (and metadata.json) (found: {found or 'nothing'})",
        )
    return _read_minari_file(main)


_TRAJ_KEYS = ("observations", "actions", "rewards", "terminals", "timeouts", "next_observations", "episode_starts")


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
        arrays = {k: np.asarray(v) for k, v in source.items() if k in _TRAJ_KEYS}
        name = "trajectories"
    else:
        name = str(source)
        if name.startswith(MINARI_PREFIX) or os.path.isdir(name):
            return load_trajectories(load_minari(name))[0], name
        if not os.path.isfile(name):
            raise FileNotFoundError(f"{name}: no such trajectory file")
        if Path(name).suffix.lower() in (".hdf5", ".h5"):
            arrays = _read_hdf5(name, _TRAJ_KEYS)
        else:
            arrays = {k: v for k, v in read_npz(name, "trajectory").items() if k in _TRAJ_KEYS}
    for key in ("observations", "actions"):
        if key not in arrays:
            found = ", ".join(sorted(arrays)) or "none of the known keys"
            raise _err(name, key, f"required trajectory array is missing (found: {found})")
    obs, act = arrays["observations"], arrays["actions"]
    if obs.ndim < 1 or obs.shape[0] == 0:
        raise _err(name, "observations", f"expected shape (T, *obs_shape) with T > 0, found {obs.shape}")
    n = obs.shape[0]
    for key, arr in arrays.items():
        if arr.ndim == 0 or arr.shape[0] != n:
            raise _err(name, key, f"expected {n} rows (one per step, like 'observations'), found shape {arr.shape}")
        if key in ("rewards", "terminals", "timeouts", "episode_starts") and arr.ndim != 1:
            arr = arr.reshape(n, -1)
            if arr.shape[1] != 1:
                raise _err(name, key, f"expected shape ({n},), found {arrays[key].shape}")
            arrays[key] = arr[:, 0]
    for key in ("observations", "actions", "rewards", "next_observations"):
        val = arrays.get(key)
        if val is not None and np.issubdtype(val.dtype, np.floating) and not np.isfinite(val).all():
            raise _err(name, key, f"contains {int((~np.isfinite(val)).sum())} NaN or inf values")
    if act.dtype.kind not in "fiu":
        raise _err(name, "actions", f"expected a numeric array, found dtype {act.dtype}")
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


def cut_windows(arrays: Arrays, starts: np.ndarray, segment_length: int) -> dict[str, np.ndarray]:
    """Segment arrays (``obs``, ``action``, ``reward``, ``next_obs`` where available) of the given windows."""
    idx = np.asarray(starts, dtype=np.int64)[:, None] + np.arange(segment_length)[None, :]
    out = {"obs": np.asarray(arrays["observations"])[idx], "action": np.asarray(arrays["actions"])[idx]}
    if "rewards" in arrays:
        out["reward"] = np.asarray(arrays["rewards"])[idx]
    if "next_observations" in arrays:
        out["next_obs"] = np.asarray(arrays["next_observations"])[idx[:, -1]]
    return out


# ---------------------------------------------------------------------------------------------- CPL npz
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
    if any(k in arrays for k in paired):
        for key in paired:
            if key not in arrays:
                raise _err(source, key, f"the paired CPL layout needs {', '.join(paired)}; this key is missing")
        m = arrays["obs_1"].shape[0] if arrays["obs_1"].ndim else 0
        for key in paired[:4]:
            arr = arrays[key]
            if arr.ndim < 2 or arr.shape[0] != m:
                raise _err(source, key, f"expected shape (M, L, ...) with M = {m} (as obs_1), found {arr.shape}")
        for a, b in (("obs_1", "obs_2"), ("action_1", "action_2")):
            if arrays[a].shape != arrays[b].shape:
                raise _err(source, b, f"expected the shape of '{a}' {arrays[a].shape}, found {arrays[b].shape}")
        label = arrays["label"]
        if label.ndim == 2 and label.shape[1] == 1:
            label = label[:, 0]
        if label.shape != (m,):
            raise _err(source, "label", f"expected shape ({m},) (one label per pair), found {arrays['label'].shape}")
        if label.dtype.kind not in "fiub":
            raise _err(source, "label", f"expected numeric labels in [0, 1], found dtype {label.dtype}")
        kw: dict[str, Any] = {}
        for name, key in (("reward", "reward"), ("mask", "mask")):
            if f"{key}_1" in arrays or f"{key}_2" in arrays:
                if f"{key}_1" not in arrays or f"{key}_2" not in arrays:
                    missing = f"{key}_1" if f"{key}_1" not in arrays else f"{key}_2"
                    raise _err(source, missing, f"'{key}_1' and '{key}_2' must be given together; this one is missing")
                for k in (f"{key}_1", f"{key}_2"):
                    if arrays[k].shape != arrays["obs_1"].shape[:2]:
                        raise _err(source, k, f"expected shape {arrays['obs_1'].shape[:2]}, found {arrays[k].shape}")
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
            raise _err(
                source,
                key,
                "missing: expected the paired CPL layout (obs_1, obs_2, action_1, action_2, label) or the "
                f"segment-stacked one (obs, action, a score such as rl_sum); found keys {', '.join(sorted(arrays))}",
            )
    n = arrays["obs"].shape[0] if arrays["obs"].ndim else 0
    if score_key is None:
        score_key = next((k for k in _SCORE_KEYS if k in arrays), None)
        if score_key is None and "pairs" not in arrays:
            raise _err(source, "score", f"no per-segment score found: pass score_key= (keys: {', '.join(sorted(arrays))})")
    elif score_key not in arrays:
        raise _err(source, score_key, f"score_key '{score_key}' is not in the file (keys: {', '.join(sorted(arrays))})")
    score = None
    if score_key is not None:
        raw = arrays[score_key]
        if raw.dtype.kind not in "fiub":
            raise _err(source, score_key, f"expected a numeric score, found dtype {raw.dtype}")
        if raw.ndim == 1 and raw.shape == (n,):
            score = raw.astype(np.float32)
        elif raw.ndim == 2 and raw.shape[0] == n:
            score = raw.sum(axis=1).astype(np.float32)
        else:
            raise _err(source, score_key, f"expected a per-segment score of shape ({n},) or ({n}, L), found {raw.shape}")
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


# ------------------------------------------------------------------------------ Preference Transformer
def _pt_labels(raw: np.ndarray, m: int, source: str, key: str) -> np.ndarray:
    """PT / Uni-RLHF labels to P(second wins): scalars 0/1/0.5/-1 or two columns [P(first), P(second)]."""
    if raw.dtype.kind not in "fiub":
        raise _err(source, key, f"expected numeric labels, found dtype {raw.dtype}")
    lab = raw.astype(np.float64)
    if lab.ndim == 2 and lab.shape == (m, 1):
        lab = lab[:, 0]
    if lab.ndim == 2:
        if lab.shape != (m, 2):
            raise _err(source, key, f"expected shape ({m},) or ({m}, 2) (one-hot [first, second]), found {raw.shape}")
        if (lab < 0).any():
            raise _err(source, key, f"two-column labels must be >= 0, found minimum {lab.min()}")
        total = lab.sum(axis=1)
        if (total <= 0).any():
            bad = int(np.flatnonzero(total <= 0)[0])
            raise _err(source, key, f"row {bad} of the two-column labels sums to 0 (expected e.g. [1, 0], [0, 1], [0.5, 0.5])")
        return (lab[:, 1] / total).astype(np.float32)
    if lab.shape != (m,):
        raise _err(source, key, f"expected shape ({m},) (one label per start index), found {raw.shape}")
    lab = np.where(lab == -1, 0.5, lab)  # PT marks ties "equally preferable" as -1
    if not np.isfinite(lab).all() or lab.min() < 0 or lab.max() > 1:
        raise _err(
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
            raise _err(lsource, key, f"required key is missing (found: {', '.join(sorted(lab_arrays))})")
    if label_key is None:
        label_key = next((k for k in _PT_LABEL_KEYS if k in lab_arrays), None)
        if label_key is None:
            raise _err(lsource, "human_label", f"no label key found (expected one of {', '.join(_PT_LABEL_KEYS)})")
    elif label_key not in lab_arrays:
        raise _err(lsource, label_key, f"label_key '{label_key}' is not in the labels ({', '.join(sorted(lab_arrays))})")
    s1, s2 = lab_arrays["start_indices"], lab_arrays["start_indices_2"]
    for key, arr in (("start_indices", s1), ("start_indices_2", s2)):
        if arr.ndim != 1 or arr.dtype.kind not in "iu":
            raise _err(lsource, key, f"expected a 1-D integer array, found shape {arr.shape} dtype {arr.dtype}")
    m = s1.shape[0]
    if s2.shape != (m,):
        raise _err(lsource, "start_indices_2", f"expected shape ({m},) like start_indices, found {s2.shape}")
    if m == 0:
        raise _err(lsource, "start_indices", "no labelled pair (M = 0)")
    label = _pt_labels(lab_arrays[label_key], m, lsource, label_key)
    if query_len is None:
        if "query_len" not in lab_arrays:
            raise _err(lsource, "query_len", "the segment length is not stored; pass query_len=")
        query_len = int(np.asarray(lab_arrays["query_len"]).reshape(-1)[0])
    if query_len <= 0:
        raise _err(lsource, "query_len", f"expected a positive segment length, found {query_len}")
    traj, tsource = load_trajectories(trajectories)
    t = traj["observations"].shape[0]
    all_starts = np.concatenate([s1, s2]).astype(np.int64)
    for key, arr in (("start_indices", s1), ("start_indices_2", s2)):
        bad = np.flatnonzero((arr < 0) | (arr.astype(np.int64) + query_len > t))
        if bad.size:
            raise _err(
                lsource,
                key,
                f"entry {int(bad[0])} = {int(arr[bad[0]])}: a segment of length {query_len} must start in "
                f"[0, {t - query_len}] ({tsource} has {t} steps)",
            )
    uniq, inverse = np.unique(all_starts, return_inverse=True)
    if check_episodes:
        valid = np.isin(uniq, valid_window_starts(traj, query_len))
        if not valid.all():
            first = int(uniq[~valid][0])
            raise _err(
                lsource,
                "start_indices",
                f"{int((~valid).sum())} segments of length {query_len} cross an episode boundary of {tsource} "
                f"(terminals/timeouts), first at start {first}; pass check_episodes=False to keep them",
            )
    seg = cut_windows(traj, uniq, query_len)
    pairs = np.stack([inverse[:m], inverse[m:]], axis=1).astype(np.int64)
    metadata = {
        "imported_from": "preference_transformer",
        "segment_length": int(query_len),
        "label_key": label_key,
        "segment_starts": uniq.tolist(),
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


# --------------------------------------------------------------------------------------------- imitation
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
        raise _err(source, which, f"expected trajectory fragments with 'obs' and 'acts', found {e}") from e
    except ValueError as e:
        raise _err(source, which, f"fragments of different lengths cannot be stacked ({e})") from e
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
            raise _err(name, key, f"missing from the unpickled {type(obj).__name__} (expected imitation's PreferenceDataset)")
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
            raise _err(source, key, f"required key is missing (found: {', '.join(sorted(arrays))})")
    m = arrays["act_1"].shape[0] if arrays["act_1"].ndim >= 2 else -1
    if m < 0:
        raise _err(source, "act_1", f"expected shape (M, L, *act_shape), found {arrays['act_1'].shape}")
    seg_len = arrays["act_1"].shape[1]
    obs_parts, next_parts = [], []
    for i in (1, 2):
        obs, act = arrays[f"obs_{i}"], arrays[f"act_{i}"]
        if act.shape != arrays["act_1"].shape:
            raise _err(source, f"act_{i}", f"expected shape {arrays['act_1'].shape} (as act_1), found {act.shape}")
        if obs.ndim < 2 or obs.shape[0] != m or obs.shape[1] not in (seg_len, seg_len + 1):
            raise _err(
                source,
                f"obs_{i}",
                f"expected shape ({m}, {seg_len + 1} or {seg_len}, *obs_shape) to match act_{i}, found {obs.shape}",
            )
        obs_parts.append(obs[:, :seg_len])
        next_parts.append(obs[:, seg_len] if obs.shape[1] == seg_len + 1 else None)
    if obs_parts[0].shape != obs_parts[1].shape:
        raise _err(
            source, "obs_2", f"expected the per-segment shape of obs_1 {obs_parts[0].shape}, found {obs_parts[1].shape}"
        )
    pref = arrays["preferences"]
    if pref.shape != (m,) or pref.dtype.kind not in "fiub":
        raise _err(
            source, "preferences", f"expected a numeric array of shape ({m},), found shape {pref.shape} dtype {pref.dtype}"
        )
    pref = pref.astype(np.float32)
    if not np.isfinite(pref).all() or pref.min() < 0 or pref.max() > 1:
        raise _err(source, "preferences", f"expected P(first preferred) in [0, 1], found range [{pref.min()}, {pref.max()}]")
    reward = None
    if "rews_1" in arrays and "rews_2" in arrays:
        for i in (1, 2):
            if arrays[f"rews_{i}"].shape != (m, seg_len):
                raise _err(source, f"rews_{i}", f"expected shape ({m}, {seg_len}), found {arrays[f'rews_{i}'].shape}")
        reward = np.concatenate([arrays["rews_1"], arrays["rews_2"]])
    next_obs = None
    if next_parts[0] is not None and next_parts[1] is not None:
        next_obs = np.concatenate([next_parts[0], next_parts[1]])
    pairs = np.stack([np.arange(m), m + np.arange(m)], axis=1).astype(np.int64)
    return PreferenceDataset(
        np.concatenate(obs_parts),
        np.concatenate([arrays["act_1"], arrays["act_2"]]),
        pairs=pairs,
        label=(1.0 - pref).astype(np.float32),  # imitation: P(first preferred); ours: P(second preferred)
        reward=reward,
        next_obs=next_obs,
        metadata={"imported_from": "imitation", "file": os.path.basename(source)},
        source=source,
    )


def to_imitation_arrays(data: PreferenceDataset) -> dict[str, np.ndarray]:
    """The plain-array form of imitation's preference data (see :func:`from_imitation_pairs`).

    ``obs_i`` is (M, L+1, \\*obs_shape) like imitation's fragments when the dataset has ``next_obs``, else
    (M, L, \\*obs_shape); ``preferences = 1 - label`` (imitation's P(first preferred)); ``rews_i`` when the
    dataset has rewards. Save it with ``np.savez`` (no pickle).

    :param data: a dataset with pairs
    :return: the arrays, keyed ``obs_1``, ``act_1``, ``obs_2``, ``act_2``, ``preferences`` [, ``rews_1``, ``rews_2``]
    """
    if data.pairs is None or data.label is None:
        raise DatasetError(f"{data.source or 'dataset'}: field 'pairs': imitation's format needs labelled pairs")
    obs = data.obs
    if data.next_obs is not None:
        obs = np.concatenate([data.obs, data.next_obs[:, None]], axis=1)
    out: dict[str, np.ndarray] = {}
    for i, col in ((1, 0), (2, 1)):
        idx = data.pairs[:, col]
        out[f"obs_{i}"], out[f"act_{i}"] = obs[idx], data.action[idx]
        if data.reward is not None:
            out[f"rews_{i}"] = data.reward[idx]
    out["preferences"] = (1.0 - data.label).astype(np.float32)
    return out
