"""The env spaces a dataset was recorded in, kept in its metadata so that a model can be built from the data alone.

``metadata["spaces"]`` holds what people read: ``{"observation": "Box(-1.0, 1.0, (4,), float32)", "action": ...}``
(gymnasium's ``str`` of the spaces). ``metadata["space_specs"]`` holds the same spaces machine-readably
(:func:`space_to_spec`); :meth:`PreferenceDataset.save` adds it where it is missing and the strings parse.
:func:`spaces_from_metadata` reads the specs, else parses the strings (Box and Discrete).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

SPACE_KEYS = ("observation", "action")


def space_to_spec(space: spaces.Space) -> dict[str, Any]:
    """A JSON-serialisable description of a Box or Discrete space (bounds as one number where all are equal).

    :param space: the space
    :raises ValueError: for other spaces
    """
    if isinstance(space, spaces.Box):

        def bound(x: np.ndarray) -> Any:
            flat = x.astype(np.float64).ravel()
            if flat.size and np.all(flat == flat[0]):
                return _number(flat[0])
            return [_number(v) for v in flat]

        return {"type": "Box", "low": bound(space.low), "high": bound(space.high), "shape": list(space.shape),
                "dtype": str(space.dtype)}  # fmt: skip
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    raise ValueError(f"only Box and Discrete spaces can be stored in a dataset's metadata, got {space}")


def _number(v: float) -> float | str:
    return str(v) if not np.isfinite(v) else float(v)  # JSON has no inf: "inf", "-inf"


def space_from_spec(spec: Mapping[str, Any]) -> spaces.Space:
    """The space :func:`space_to_spec` described.

    :param spec: the description
    :raises ValueError: naming what is wrong with it
    """
    kind = spec.get("type")
    if kind == "Discrete":
        return spaces.Discrete(int(spec["n"]), start=int(spec.get("start", 0)))
    if kind == "Box":
        shape = tuple(int(s) for s in spec["shape"])
        dtype = np.dtype(spec["dtype"])

        def bound(b: Any) -> np.ndarray:
            arr = np.asarray(float(b) if isinstance(b, str) else b, dtype=np.float64)
            if arr.size == 1:
                return np.full(shape, arr.item())
            return arr.reshape(shape) if arr.size == int(np.prod(shape)) else arr

        low, high = bound(spec["low"]), bound(spec["high"])
        if low.shape != shape or high.shape != shape:
            raise ValueError(f"space spec {dict(spec)}: bounds do not have the shape {shape}")
        return spaces.Box(low.astype(dtype), high.astype(dtype), shape, dtype)
    raise ValueError(f"space spec {dict(spec)}: unknown type {kind!r} (expected Box or Discrete)")


_DISCRETE = re.compile(r"^Discrete\((\d+)(?:,\s*start=(-?\d+))?\)$")
_BOX_TAIL = re.compile(r",\s*\(([\d,\s]*)\),\s*(\w+)\)$")


def parse_space(text: str) -> spaces.Space:
    """Parse gymnasium's ``str`` of a Box or Discrete space, e.g. ``Box(-1.0, 1.0, (4,), float32)``,
    ``Box([-1. -2.], [1. 2.], (2,), float32)`` or ``Discrete(3, start=1)``.

    :param text: the string
    :raises ValueError: when it is neither (or numpy shortened the bounds with ``...``)
    """
    text = " ".join(text.split())
    m = _DISCRETE.match(text)
    if m:
        return spaces.Discrete(int(m.group(1)), start=int(m.group(2) or 0))
    tail = _BOX_TAIL.search(text)
    if not text.startswith("Box(") or tail is None:
        raise ValueError(f"cannot parse the space {text!r}: expected 'Box(low, high, shape, dtype)' or 'Discrete(n)'")
    if "..." in text:
        raise ValueError(f"cannot parse the space {text!r}: its bounds were shortened with '...'")
    shape = tuple(int(s) for s in tail.group(1).replace(",", " ").split())
    bounds = text[len("Box(") : tail.start()]
    parts = re.findall(r"\[[^\]]*\]|[^,\s\[\]]+", bounds)
    if len(parts) != 2:
        raise ValueError(f"cannot parse the space {text!r}: expected two bounds, found {parts}")

    def bound(part: str) -> Any:
        if part.startswith("["):
            return [_parse_number(x) for x in part.strip("[]").split()]
        return _parse_number(part)

    return space_from_spec({"type": "Box", "low": bound(parts[0]), "high": bound(parts[1]), "shape": list(shape),
                            "dtype": tail.group(2)})  # fmt: skip


def _parse_number(x: str) -> float:
    return {"True": 1.0, "False": 0.0}[x] if x in ("True", "False") else float(x)


def spaces_to_metadata(observation_space: spaces.Space, action_space: spaces.Space) -> dict[str, Any]:
    """The ``spaces`` and ``space_specs`` metadata entries of a dataset recorded in these spaces."""
    pair = {"observation": observation_space, "action": action_space}
    return {
        "spaces": {k: str(v) for k, v in pair.items()},
        "space_specs": {k: space_to_spec(v) for k, v in pair.items()},
    }


def specs_from_strings(metadata: Mapping[str, Any]) -> dict[str, Any] | None:
    """``space_specs`` parsed from ``metadata["spaces"]`` (None where they are missing or do not parse)."""
    desc = metadata.get("spaces")
    if not isinstance(desc, Mapping) or not all(isinstance(desc.get(k), str) for k in SPACE_KEYS):
        return None
    try:
        return {k: space_to_spec(parse_space(desc[k])) for k in SPACE_KEYS}
    except (ValueError, TypeError):
        return None


def spaces_from_metadata(metadata: Mapping[str, Any], source: str = "the dataset") -> tuple[spaces.Space, spaces.Space]:
    """(observation space, action space) of a dataset, from ``metadata["space_specs"]`` or ``metadata["spaces"]``.

    :param metadata: the dataset's metadata
    :param source: the dataset's name in messages (its file)
    :raises ValueError: when the metadata holds neither, naming the fields and the way out (pass an env)
    """
    specs = metadata.get("space_specs")
    if isinstance(specs, Mapping) and all(k in specs for k in SPACE_KEYS):
        try:
            return space_from_spec(specs["observation"]), space_from_spec(specs["action"])
        except (ValueError, TypeError, KeyError) as e:
            raise ValueError(f"{source}: field 'metadata': 'space_specs' is malformed ({e})") from e
    desc = metadata.get("spaces")
    if isinstance(desc, Mapping) and all(isinstance(desc.get(k), str) for k in SPACE_KEYS):
        try:
            return parse_space(desc["observation"]), parse_space(desc["action"])
        except ValueError as e:
            raise ValueError(f"{source}: field 'metadata': {e}; pass an env for the spaces") from e
    raise ValueError(
        f"{source}: field 'metadata' has no 'space_specs' nor 'spaces' with 'observation' and 'action': the "
        "spaces cannot come from the data; pass an env (or env id), or save the data with "
        "metadata.update(sb3_cpl.data.spaces.spaces_to_metadata(obs_space, action_space))"
    )
