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

from sb3_cpl.data.dataset import atomic_write, check_inflated_size

#: the most a model zip's non-tensor member (``data``'s JSON, ``system_info.txt``, ...) may inflate to
MAX_MODEL_TEXT_BYTES = 64 * 2**20
#: deflate never inflates one compressed byte to more than about 1032 bytes
_MAX_DEFLATE_RATIO = 1100


def existing_zip(path: str | os.PathLike) -> pathlib.Path:
    """The model file ``path``, or ``path + ".zip"`` when only that exists.

    :param path: the file, with or without its ``.zip`` suffix
    :raises FileNotFoundError: when neither exists
    :raises ValueError: when the file is not a zip archive (truncated, or another format)
    """
    p = pathlib.Path(path)
    if not p.is_file() and p.with_name(p.name + ".zip").is_file():
        p = p.with_name(p.name + ".zip")
    if p.is_dir():
        raise IsADirectoryError(f"{path}: is a directory, not a model file (.zip)")
    if not p.is_file():
        raise FileNotFoundError(f"{path}: no such model file")
    if not zipfile.is_zipfile(p):
        raise ValueError(f"{p}: not an SB3 model (not a zip archive; truncated or another format?)")
    return p


def check_model_archive(source: Any, archive: zipfile.ZipFile, error: type[Exception] = ValueError) -> None:
    """Refuse a model zip before anything is inflated: duplicate members, sizes its directory declares that the file
    cannot hold, a non-tensor member above :data:`MAX_MODEL_TEXT_BYTES`, or members above the memory budget in all.

    :param source: the file's name, for the message
    :param archive: the open zip
    :param error: the exception class raised
    """
    seen: set[str] = set()
    for info in archive.infolist():
        if info.filename in seen:
            raise error(f"{source}: member '{info.filename}' appears twice: refused (which copy is meant is ambiguous)")
        seen.add(info.filename)
        if info.compress_type == zipfile.ZIP_STORED and info.file_size != info.compress_size:
            raise error(
                f"{source}: member '{info.filename}' is stored uncompressed in {info.compress_size:,} bytes but declares "
                f"{info.file_size:,}: the file is damaged or forged"
            )
        if info.file_size > _MAX_DEFLATE_RATIO * info.compress_size + 1024:
            raise error(
                f"{source}: member '{info.filename}' declares {info.file_size:,} bytes from {info.compress_size:,} "
                "compressed, more than compression can give: the file is damaged or forged"
            )
        if os.path.splitext(info.filename)[1] != ".pth" and info.file_size > MAX_MODEL_TEXT_BYTES:
            raise error(
                f"{source}: member '{info.filename}' inflates to {info.file_size:,} bytes, above the {MAX_MODEL_TEXT_BYTES:,} "
                "bytes a model's parameters and notes take: refused before inflating it"
            )
    check_inflated_size(source, archive, error)


def saved_algorithm(path: pathlib.Path) -> str | None:
    """The ``algorithm_name`` recorded in an SB3 zip's ``data`` member (None when absent).

    :param path: an existing zip (see :func:`existing_zip`)
    :raises ValueError: when the zip has no readable ``data`` member
    """
    name = _read_data(path).get("algorithm_name")
    return name if isinstance(name, str) else None


def _read_data(path: pathlib.Path) -> dict[str, Any]:
    try:
        with zipfile.ZipFile(path) as archive:
            check_model_archive(path, archive)
            data = json.loads(archive.read("data"))
    except RecursionError as e:
        raise ValueError(f"{path}: member 'data' is nested too deeply to be a model's parameters") from e
    except (KeyError, json.JSONDecodeError, UnicodeDecodeError, zipfile.BadZipFile) as e:
        raise ValueError(f"{path}: not an SB3 model file ({e})") from e
    return data if isinstance(data, dict) else {}


def saved_by_mismatch(data: dict[str, Any], algorithm: str, legacy_key: str | None = None) -> str | None:
    """None when the ``data`` of a model file was saved by ``algorithm``, else who saved it (for the message).

    :param data: the file's ``data`` member as JSON
    :param algorithm: the class name expected in ``data["algorithm_name"]``
    :param legacy_key: a ``data`` key only this algorithm saves, accepted in place of the name (files written
        before the algorithm recorded its name, e.g. ``beta_kl`` for PPO-RLHF)
    """
    saved = data.get("algorithm_name")
    if saved == algorithm or (saved is None and legacy_key is not None and legacy_key in data):
        return None
    return str(saved) if isinstance(saved, str) else "another algorithm (not sb3_cpl)"


def check_saved_by(path: str | os.PathLike, algorithm: str, legacy_key: str | None = None) -> pathlib.Path:
    """The existing model file ``path`` (see :func:`existing_zip`), after checking that ``algorithm`` saved it.

    :param path: the file, with or without its ``.zip`` suffix
    :param algorithm: the class name expected in the file's ``algorithm_name``
    :param legacy_key: see :func:`saved_by_mismatch`
    :raises ValueError: naming the algorithm that saved it otherwise
    """
    zip_path = existing_zip(path)
    other = saved_by_mismatch(_read_data(zip_path), algorithm, legacy_key)
    if other is not None:
        raise ValueError(f"{zip_path}: saved by {other}, not by {algorithm}")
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


__all__ = [
    "MAX_MODEL_TEXT_BYTES",
    "atomic_save",
    "check_model_archive",
    "check_saved_by",
    "existing_zip",
    "saved_algorithm",
    "saved_by_mismatch",
]
