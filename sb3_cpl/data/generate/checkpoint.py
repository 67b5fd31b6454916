"""Finished episodes of a long :func:`~sb3_cpl.data.generate.collect.collect` kept on disk, so a stopped run resumes.

``collect(..., out="data.npz")`` writes each episode's result to ``data.npz.partial/episode_<index>.npz`` as it
finishes. Run again with the same configuration, it loads those and runs only the missing episodes; the dataset is
the same, array for array, as an uninterrupted run's, since episode ``i`` depends on ``(seed, i)`` alone
(:mod:`~sb3_cpl.data.generate.workers`). The folder holds the configuration's key and the versions of the code that
makes the episodes (``key.txt``): episodes of another configuration or another version are never mixed in (the
folder is cleared, with a warning). Once the dataset is written, the folder is
removed. Files are ``.npz`` without pickle: arrays as they are, the episode's scalars and behaviour parameters as
JSON in the entry ``__json__``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from sb3_cpl.data.dataset import atomic_write

_JSON = "__json__"
_NAME = re.compile(r"^episode_(\d+)\.npz$")


def _plain(value: Any) -> Any:
    """numpy scalars as Python numbers, for JSON."""
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot store {type(value).__name__} in an episode checkpoint")


def partial_folder(out: str | os.PathLike) -> Path:
    """Where the finished episodes of a run writing ``out`` are kept: ``<out>.partial/``."""
    out = Path(out)
    return out.with_name(out.name + ".partial")


class EpisodeCheckpoint:
    """The finished episodes of one ``collect`` configuration, next to its output file.

    :param out: the dataset file the run writes; the episodes go to ``<out>.partial/``
    :param key: what the episodes depend on: the configuration's key
        (:meth:`~sb3_cpl.data.generate.config.CollectConfig.key`) and the versions of the code that runs them
    """

    def __init__(self, out: str | os.PathLike, key: str) -> None:
        self.folder = partial_folder(out)
        self.key = key

    def load(self) -> dict[int, dict[str, Any]]:
        """The episodes finished by earlier runs of this configuration, by index (none: an empty dict).

        A folder of another configuration is cleared (with a warning); an unreadable episode file (a crash while
        it was renamed into place cannot leave one, but a disk can) is dropped and run again.
        """
        if not self.folder.is_dir():
            return {}
        key_file = self.folder / "key.txt"
        have = key_file.read_text().strip() if key_file.exists() else None
        if have != self.key:
            warnings.warn(
                f"{self.folder}: episodes of another configuration or code version (kept: {have}, this run: "
                f"{self.key}); cleared",
                UserWarning,
                stacklevel=3,
            )
            shutil.rmtree(self.folder)
            return {}
        done: dict[int, dict[str, Any]] = {}
        for path in sorted(self.folder.iterdir()):
            match = _NAME.match(path.name)
            if match is None:
                continue
            try:
                done[int(match.group(1))] = self._read(path)
            except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:  # empty or cut short
                warnings.warn(f"{path}: unreadable ({err}); the episode runs again", UserWarning, stacklevel=3)
                path.unlink()
        return done

    def save(self, result: dict[str, Any]) -> None:
        """Write one finished episode (atomically: a stop mid-write leaves no half file)."""
        if not self.folder.is_dir():
            self.folder.mkdir(parents=True)
            atomic_write(self.folder / "key.txt", lambda tmp: Path(tmp).write_text(self.key + "\n"))
        arrays: dict[str, Any] = {k: v for k, v in result.items() if isinstance(v, np.ndarray)}
        rest = {k: v for k, v in result.items() if not isinstance(v, np.ndarray)}
        arrays[_JSON] = np.array(json.dumps(rest, default=_plain, sort_keys=True))
        path = self.folder / f"episode_{int(result['index']):06d}.npz"
        atomic_write(path, lambda tmp: np.savez(tmp, **arrays), suffix=".npz")

    def remove(self) -> None:
        """Delete the folder (the dataset is written)."""
        shutil.rmtree(self.folder, ignore_errors=True)

    @staticmethod
    def _read(path: Path) -> dict[str, Any]:
        with np.load(path, allow_pickle=False) as f:
            result: dict[str, Any] = json.loads(str(f[_JSON]))
            result.update({k: f[k] for k in f.files if k != _JSON})
        return result
