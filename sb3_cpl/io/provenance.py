"""Where a benchmark run ran, with what code and on what data: the CPU's name, the package's git revision and a
dataset file's digests.

Result files record them, so a table resumed on another machine (or on a regenerated dataset) says which runs
came from where instead of mixing them silently. Two digests, because a dataset file's bytes include its creation
time: :func:`file_digest` tells two files apart, :func:`arrays_digest` tells whether they hold the same data.
"""

from __future__ import annotations

import hashlib
import os
import platform
import subprocess

import numpy as np


def cpu_name() -> str:
    """The CPU's model name (``lscpu``'s "Model name"; ``platform.processor()`` where lscpu is missing)."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        for line in out.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def code_revision() -> dict[str, str | bool | None]:
    """The git commit of the installed package's checkout and whether its tracked files differ from it
    (``{"commit": None, "dirty": None}`` outside a git checkout, e.g. an installed wheel). The version string alone
    does not tell runs of two code versions apart."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    try:
        head = subprocess.run(["git", "-C", root, "rev-parse", "HEAD"], capture_output=True, text=True, check=False)
        if head.returncode != 0:
            return {"commit": None, "dirty": None}
        status = subprocess.run(
            ["git", "-C", root, "status", "--porcelain", "--untracked-files=no", "--", "sb3_cpl", "benchmarks"],
            capture_output=True,
            text=True,
            check=False,
        )
    except OSError:
        return {"commit": None, "dirty": None}
    return {"commit": head.stdout.strip(), "dirty": bool(status.stdout.strip()) if status.returncode == 0 else None}


def file_digest(path: str | os.PathLike, chunk_bytes: int = 1 << 22) -> str:
    """The first 16 hex digits of the SHA-256 of a file's bytes (read in ``chunk_bytes`` pieces).

    :param path: the file
    :param chunk_bytes: bytes read at a time
    """
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(chunk_bytes):
            h.update(chunk)
    return h.hexdigest()[:16]


def arrays_digest(path: str | os.PathLike, skip: tuple[str, ...] = ("metadata",)) -> str:
    """The first 16 hex digits of a SHA-256 over an ``.npz`` file's arrays (name, dtype, shape and bytes of each, in
    name order), without its ``metadata`` entry: the same for a dataset regenerated from the same recipe, where
    :func:`file_digest` differs by the metadata's creation time and generation seconds.

    :param path: an ``.npz`` file (a :class:`~sb3_cpl.data.dataset.PreferenceDataset` file)
    :param skip: entries left out of the digest
    """
    h = hashlib.sha256()
    with np.load(path, allow_pickle=False) as arrays:
        for name in sorted(k for k in arrays.files if k not in skip):
            a = np.ascontiguousarray(arrays[name])
            h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
            h.update(a.tobytes())
    return h.hexdigest()[:16]
