"""Reading back the files a loop's run folder holds."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def read_json(path: Path) -> dict[str, Any]:
    """A JSON object the loop wrote (``config.json``, a round's marker, ``queries.json``), with an error naming the
    file when it is not one (hand-edited, truncated, another program's).

    :param path: the file
    :raises ValueError: naming the file and what is wrong with it
    """
    try:
        value = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
        raise ValueError(f"{path}: not a JSON object the loop wrote ({type(e).__name__}: {e}); restore or remove it") from e
    except ValueError as e:  # e.g. an integer of more digits than Python converts
        raise ValueError(f"{path}: cannot be read ({e}); restore or remove it") from e
    if not isinstance(value, dict):
        raise ValueError(f"{path}: expected a JSON object, found {type(value).__name__}; restore or remove it")
    return value
