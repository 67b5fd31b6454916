"""Model-file helpers shared by ``load``, ``load_safe`` and ``save`` (after SB3's ``common/save_util.py``).

Here and nowhere else: finding a model's ``.zip`` (the suffix may be left out), reading the name of the
algorithm that saved it, refusing a file saved by another algorithm, and saving atomically (a temporary zip
renamed into place, so a crash never leaves a half-written file where a good one was).
"""

from __future__ import annotations

import io
import json
import os
import pathlib
import zipfile
from collections.abc import Callable
from typing import Any

from sb3_cpl.data.dataset import atomic_write


def existing_zip(path: str | os.PathLike) -> pathlib.Path:
    """The model file ``path``, or ``path + ".zip"`` when only that exists.

    :param path: the file, with or without its ``.zip`` suffix
    :raises FileNotFoundError: when neither exists
    :raises ValueError: when the file is not a zip archive (truncated, or another format)
    """
    p = pathlib.Path(path)
    if not p.is_file() and p.with_name(p.name + ".zip").is_file():
        p = p.with_name(p.name + ".zip")
    if not p.is_file():
        raise FileNotFoundError(f"{path}: no such model file")
    if not zipfile.is_zipfile(p):
        raise ValueError(f"{p}: not an SB3 model (not a zip archive; truncated or another format?)")
    return p


def saved_algorithm(path: pathlib.Path) -> str | None:
    """The ``algorithm_name`` recorded in an SB3 zip's ``data`` member (None when absent).

    :param path: an existing zip (see :func:`existing_zip`)
    :raises ValueError: when the zip has no readable ``data`` member
    """
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except (KeyError, json.JSONDecodeError, zipfile.BadZipFile) as e:
        raise ValueError(f"{path}: not an SB3 model file ({e})") from e
    name = data.get("algorithm_name") if isinstance(data, dict) else None
    return name if isinstance(name, str) else None


def check_saved_by(path: str | os.PathLike, algorithm: str) -> pathlib.Path:
    """The existing model file ``path`` (see :func:`existing_zip`), after checking that ``algorithm`` saved it.

    :param path: the file, with or without its ``.zip`` suffix
    :param algorithm: the class name expected in the file's ``algorithm_name``
    :raises ValueError: naming the algorithm that saved it otherwise
    """
    zip_path = existing_zip(path)
    saved = saved_algorithm(zip_path)
    if saved != algorithm:
        raise ValueError(f"{zip_path}: saved by {saved or 'another algorithm (not sb3_cpl)'}, not by {algorithm}")
    return zip_path


def atomic_save(path: str | pathlib.Path | io.BufferedIOBase, save_fn: Callable[[Any], None], suffix: str = ".zip") -> None:
    """Call ``save_fn(destination)`` so that ``path`` is replaced only once the file is complete.

    :param path: destination (``suffix`` is appended when it has none), or a file object (written directly)
    :param save_fn: writes the whole file to the path or file object it is given (e.g. SB3's ``BaseAlgorithm.save``)
    :param suffix: the suffix of the destination and of the temporary file
    """
    if isinstance(path, io.BufferedIOBase):
        save_fn(path)
        return
    final = pathlib.Path(path)
    if final.suffix == "":
        final = final.with_suffix(suffix)
    atomic_write(final, save_fn, suffix=suffix)


__all__ = ["atomic_save", "check_saved_by", "existing_zip", "saved_algorithm"]
