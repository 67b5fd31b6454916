"""HDF5 trajectories: D4RL-style flat files and local Minari datasets, read with h5py (no minari package needed)."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from sb3_cpl.data.dataset import MAX_ARRAY_BYTES_ENV, DatasetError, max_array_bytes
from sb3_cpl.data.formats._common import TRAJ_KEYS, format_error


def _import_h5py(path: str | os.PathLike) -> Any:
    try:
        import h5py  # lazily: h5py is an optional dependency
    except ImportError as e:
        raise ImportError(
            f"{path}: reading HDF5 trajectories needs h5py, which is not installed (pip install h5py); "
            "or convert the file to an .npz with the same keys"
        ) from e
    return h5py


#: the most a deflate-style filter inflates one stored byte to (gzip's limit is about 1032)
_MAX_FILTER_RATIO = 1100


class _Budget:
    """What the arrays read from one HDF5 file may take: :func:`max_array_bytes` in all, and no array more than
    its stored bytes can hold (the bytes themselves when unfiltered, a compression filter's limit otherwise)."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = str(path)
        self.limit = max_array_bytes()
        self.total = 0

    def read(self, node: Any, name: str) -> np.ndarray:
        """The array of an h5py dataset, after checking the size its header declares (nothing read before).

        :param node: the dataset
        :param name: its name in the file (for the message)
        :raises DatasetError: naming the file, the field, the declared shape and what the file can hold
        """
        declared = int(node.size) * int(node.dtype.itemsize)
        try:
            stored = int(node.id.get_storage_size())
        except (AttributeError, OSError, RuntimeError):
            stored = 0
        filtered = bool(getattr(node, "compression", None)) or bool(node.id.get_create_plist().get_nfilters())
        can_hold = stored * (_MAX_FILTER_RATIO if filtered else 1) + 65536
        if declared > can_hold:
            raise format_error(
                self.path,
                name,
                f"declares shape {node.shape} of {node.dtype} ({declared:,} bytes), but the file stores {stored:,} "
                f"bytes for it ({'compressed' if filtered else 'uncompressed'}): it cannot hold that; a damaged or "
                "forged header, refused before reading",
            )
        self.total += declared
        if self.total > self.limit:
            raise format_error(
                self.path,
                name,
                f"declares shape {node.shape} of {node.dtype} ({declared:,} bytes, {self.total:,} with the fields "
                f"before it), above the limit of {self.limit:,} bytes; set ${MAX_ARRAY_BYTES_ENV} to read it anyway",
            )
        try:
            return np.asarray(node[()])
        except OSError as e:  # h5py's message names no file
            raise format_error(self.path, name, f"cannot be read (a truncated or damaged file? {e})") from e


def _read_hdf5(path: str | os.PathLike, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The top-level datasets ``keys`` (those present) of a D4RL-style HDF5 file; needs h5py.

    A Minari ``main_data.hdf5`` (``episode_<i>`` groups, no top-level ``observations``) is read as a Minari dataset.
    """
    h5py = _import_h5py(path)
    out: dict[str, np.ndarray] = {}
    try:
        f = h5py.File(path, "r")
    except OSError as e:  # h5py's message names no file
        raise DatasetError(f"{path}: not a readable HDF5 file ({e})") from e
    budget = _Budget(path)
    with f:
        if "observations" not in f and any(_MINARI_EPISODE.fullmatch(k) for k in f):
            minari = True
        else:
            minari = False
            for key in keys:
                if key in f:
                    node = f[key]
                    if not isinstance(node, h5py.Dataset):
                        raise format_error(str(path), key, f"expected an array, found an HDF5 {type(node).__name__}")
                    out[key] = budget.read(node, key)  # its declared size checked before anything is read
    if minari:
        return _read_minari_file(Path(path))
    return out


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


def _minari_leaves(node: Any, name: str, where: str, budget: _Budget) -> list[tuple[str, np.ndarray]]:
    """(name, array) of every array under an HDF5 dataset or group (nested Dict/Tuple spaces), in a fixed order."""
    if hasattr(node, "keys"):  # an h5py group
        if not len(node.keys()):
            raise format_error(where, name, "an empty group (expected an array, or groups of arrays for Dict/Tuple spaces)")
        out: list[tuple[str, np.ndarray]] = []
        for key in sorted(node.keys(), key=_space_order):
            out.extend(_minari_leaves(node[key], f"{name}/{key}", where, budget))
        return out
    arr = budget.read(node, name)
    if arr.ndim == 0 or arr.dtype.kind not in "fiub":
        raise format_error(
            where, name, f"expected a numeric array with one row per step, found shape {arr.shape} dtype {arr.dtype}"
        )
    return [(name, arr)]


def _minari_space(node: Any, name: str, where: str, budget: _Budget) -> tuple[np.ndarray, list[str]]:
    """The per-step array of observations/actions (a Dict/Tuple space flattened and concatenated, float32), and
    the names of its parts below ``name`` (``[""]`` for a plain array)."""
    leaves = _minari_leaves(node, name, where, budget)
    if len(leaves) == 1 and not hasattr(node, "keys"):
        return leaves[0][1], [""]
    n = leaves[0][1].shape[0]
    if any(arr.shape[0] != n for _, arr in leaves):
        shapes = ", ".join(f"{k} {arr.shape}" for k, arr in leaves)
        raise format_error(where, name, f"the parts of a Dict/Tuple space have different numbers of rows: {shapes}")
    flat = np.concatenate([arr.reshape(n, -1).astype(np.float32) for _, arr in leaves], axis=1)
    return flat, [k[len(name) :] for k, _ in leaves]


def _read_minari_file(path: Path) -> dict[str, np.ndarray]:
    """Flat D4RL-layout arrays from a Minari ``main_data.hdf5`` (see :func:`load_minari`)."""
    h5py = _import_h5py(path)
    where = str(path)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in TRAJ_KEYS}
    obs_parts: list[str] | None = None
    budget = _Budget(path)
    try:
        f = h5py.File(path, "r")
    except OSError as e:  # h5py's message names no file
        raise DatasetError(f"{path}: not a readable HDF5 file ({e})") from e
    with f:
        episodes = sorted(((int(m.group(1)), k) for k in f if (m := _MINARI_EPISODE.fullmatch(k))), key=lambda e: e[0])
        if not episodes:
            found = ", ".join(sorted(f.keys())[:10]) or "nothing"
            raise format_error(where, "episode_0", f"no Minari episode groups episode_<i> in the file (found: {found})")
        for _, key in episodes:
            ep = f[key]
            if not hasattr(ep, "keys"):
                raise format_error(where, key, "expected an HDF5 group holding the episode's arrays, found a dataset")
            for req in ("observations", "actions"):
                if req not in ep:
                    raise format_error(
                        where, f"{key}/{req}", f"required array is missing (found: {', '.join(sorted(ep.keys()))})"
                    )
            act, _ = _minari_space(ep["actions"], f"{key}/actions", where, budget)
            obs, names = _minari_space(ep["observations"], f"{key}/observations", where, budget)
            t = act.shape[0]
            if obs.shape[0] != t + 1:
                raise format_error(
                    where,
                    f"{key}/observations",
                    f"expected {t + 1} rows (Minari stores the T + 1 observations of an episode of T = {t} actions), "
                    f"found {obs.shape[0]}",
                )
            if obs_parts is None:
                obs_parts = names
            elif names != obs_parts:
                raise format_error(
                    where, f"{key}/observations", f"the observation parts {names} differ from episode 0's {obs_parts}"
                )
            if t == 0:
                continue
            n_before = len(parts["observations"])
            for src, dst in _MINARI_PER_STEP:
                if src in ep:
                    arr = budget.read(ep[src], f"{key}/{src}")
                    if arr.shape[:1] != (t,) or arr.size != t:
                        raise format_error(where, f"{key}/{src}", f"expected shape ({t},) (one per action), found {arr.shape}")
                    if len(parts[dst]) != n_before:
                        raise format_error(where, f"{key}/{src}", "present here but missing in an earlier episode")
                    parts[dst].append(arr.reshape(t))
                elif parts[dst]:
                    raise format_error(where, f"{key}/{src}", "present in earlier episodes but missing here")
            parts["observations"].append(obs[:-1])
            parts["next_observations"].append(obs[1:])
            parts["actions"].append(act)
            start = np.zeros(t, dtype=bool)
            start[0] = True
            parts["episode_starts"].append(start)
    if not parts["observations"]:
        raise format_error(where, "episode_0/actions", "every episode is empty (0 steps)")
    out = {}
    for k, v in parts.items():
        if not v:
            continue
        try:
            out[k] = np.concatenate(v)
        except ValueError as e:
            raise format_error(where, k, f"episodes have different per-step shapes ({e})") from e
    return out


def _flatten_minari_part(value: Any) -> np.ndarray:
    """A space's per-step array from the minari package (dicts: keys sorted, tuples in order, nested alike)."""
    if isinstance(value, dict):
        parts = [_flatten_minari_part(value[k]) for k in sorted(value)]
    elif isinstance(value, tuple):
        parts = [_flatten_minari_part(v) for v in value]
    else:
        return np.asarray(value)
    n = parts[0].shape[0]
    return np.concatenate([p.reshape(n, -1).astype(np.float32) for p in parts], axis=1)


def _read_with_minari(data_dir: Path) -> dict[str, np.ndarray]:
    """Flat D4RL-layout arrays of a local Minari dataset read by the minari package (any storage: hdf5, arrow)."""
    try:
        from minari import MinariDataset
    except ImportError as e:
        raise ImportError(
            f"{data_dir}: reading this Minari dataset needs the minari package: pip install 'sb3_cpl[minari]'"
        ) from e
    where = str(data_dir)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in TRAJ_KEYS}
    for ep in MinariDataset(str(data_dir)).iterate_episodes():
        obs, act = _flatten_minari_part(ep.observations), _flatten_minari_part(ep.actions)
        t = act.shape[0]
        if obs.shape[0] != t + 1:
            raise format_error(where, f"episode_{ep.id}/observations", f"expected {t + 1} rows, found {obs.shape[0]}")
        if t == 0:
            continue
        parts["observations"].append(obs[:-1])
        parts["next_observations"].append(obs[1:])
        parts["actions"].append(act)
        parts["rewards"].append(np.asarray(ep.rewards).reshape(t))
        parts["terminals"].append(np.asarray(ep.terminations).reshape(t))
        parts["timeouts"].append(np.asarray(ep.truncations).reshape(t))
        start = np.zeros(t, dtype=bool)
        start[0] = True
        parts["episode_starts"].append(start)
    if not parts["observations"]:
        raise format_error(where, "episode_0/actions", "every episode is empty (0 steps)")
    return {k: np.concatenate(v) for k, v in parts.items() if v}


def _has_h5py() -> bool:
    try:
        import h5py  # noqa: F401
    except ImportError:
        return False
    return True


def load_minari(
    dataset: str | os.PathLike, root: str | os.PathLike | None = None, backend: str = "auto"
) -> dict[str, np.ndarray]:
    """Flat trajectory arrays (D4RL layout) from a local Minari dataset: read with h5py (no minari package
    needed), or with the minari package (``pip install 'sb3_cpl[minari]'``), which also reads its arrow storage.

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
    :param backend: ``h5py`` (this module's reader), ``minari`` (the package) or ``auto``: h5py for the HDF5
        storage where h5py is installed, else the minari package (arrow storage, or no h5py)
    :raises FileNotFoundError: no such dataset (the message says where it looked)
    :raises DatasetError: the folder is not in Minari's HDF5 layout (the message names the file and field)
    :raises ImportError: naming the extra to install when neither h5py nor minari can read it
    """
    if backend not in ("auto", "h5py", "minari"):
        raise ValueError(f"backend must be 'auto', 'h5py' or 'minari', got {backend!r}")
    data_dir = find_minari_dataset(dataset, root)
    meta_path = data_dir / "metadata.json"
    main = data_dir / _MINARI_MAIN
    fmt: Any = "hdf5"
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise format_error(str(meta_path), None, f"not valid JSON ({e})") from e
        fmt = meta.get("data_format", "hdf5") if isinstance(meta, dict) else None
    if backend == "minari" or (backend == "auto" and (fmt != "hdf5" or not _has_h5py())):
        try:
            return _read_with_minari(data_dir)
        except ImportError as e:
            if backend == "minari":
                raise
            if fmt != "hdf5":
                raise format_error(
                    str(meta_path),
                    "data_format",
                    f"without the minari package only Minari's 'hdf5' format is read, found {fmt!r} "
                    "(pip install 'sb3_cpl[minari]', or recreate the dataset with data_format='hdf5')",
                ) from e
            raise ImportError(
                f"{data_dir}: reading a Minari dataset needs h5py (pip install h5py) or the minari package "
                "(pip install 'sb3_cpl[minari]'); neither is installed"
            ) from e
        except Exception as e:  # the package's own errors: one DatasetError naming the folder
            if isinstance(e, DatasetError):
                raise
            raise format_error(
                str(meta_path), "data_format", f"{fmt!r} storage: the minari package could not read it ({e})"
            ) from e
    if not main.is_file():
        found = ", ".join(sorted(p.name for p in data_dir.iterdir())[:10]) if data_dir.is_dir() else "no such folder"
        raise format_error(
            str(data_dir),
            _MINARI_MAIN,
            f"not a Minari dataset in the HDF5 layout: expected {main} (and metadata.json) (found: {found or 'nothing'})",
        )
    return _read_minari_file(main)
