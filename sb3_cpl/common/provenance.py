"""Where a benchmark run ran and on what data: the CPU's name and a dataset file's content digest.

Result files record both, so a table resumed on another machine (or on a regenerated dataset) says which runs
came from where instead of mixing them silently.
"""

from __future__ import annotations

import hashlib
import os
import platform
import subprocess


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
