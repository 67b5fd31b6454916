"""Datasets by name: ``toy``, ``toy-image``, a cached Meta-World dataset (``drawer-open-dense``), or ``<env-id>:<preset>``."""

from __future__ import annotations

import difflib
import importlib.util
from typing import Any

from sb3_cpl.data.dataset import DatasetError, PreferenceDataset


def known_names() -> list[str]:
    """The dataset names :func:`load_named` knows without parameters."""
    names = ["toy", "toy-image"]
    if importlib.util.find_spec("metaworld") is not None:
        from sb3_cpl.data.cache import NAMED_DATASETS

        names += sorted(NAMED_DATASETS)
    return names


def load_named(spec: str, progress: bool = True) -> PreferenceDataset:
    """The dataset a name stands for, generated and cached on first use.

    - ``toy`` or ``toy:<seed>``: the built-in PointGoal data (:func:`sb3_cpl.envs.make_point_dataset`);
    - ``toy-image`` or ``toy-image:<seed>``: the same data seen through 16x16 pictures, for ``PointGoalImage-v0``
      (:func:`sb3_cpl.envs.make_point_image_dataset`);
    - a name of :data:`sb3_cpl.data.cache.NAMED_DATASETS` (e.g. ``drawer-open-dense``);
    - ``<env-id>:<preset>`` or ``<env-id>:<preset>:<teacher>`` (e.g. ``drawer-open-v3:dense:regret``).

    :param spec: the name
    :param progress: show a progress bar while generating
    :raises DatasetError: for an unknown name, with the closest known names
    """
    if spec == "toy-image" or spec.startswith("toy-image:"):
        from sb3_cpl.envs.point_image import make_point_image_dataset

        return make_point_image_dataset(seed=int(spec.split(":", 1)[1]) if ":" in spec else 0)
    if spec == "toy" or spec.startswith("toy:"):
        from sb3_cpl.envs.point import make_point_dataset

        return make_point_dataset(seed=int(spec.split(":", 1)[1]) if ":" in spec else 0)
    names = known_names()
    if spec in names or ":" in spec:
        if importlib.util.find_spec("metaworld") is None:
            raise DatasetError(f"dataset {spec!r} is generated from Meta-World: pip install 'sb3_cpl[metaworld]'")
        from sb3_cpl.data.cache import get_or_create

        if spec in names:
            return get_or_create(spec, progress=progress)
        env_id, preset, *rest = spec.split(":")
        params: dict[str, Any] = {"env_id": env_id, "preset": preset}
        if rest:
            params["teacher"] = rest[0]
        return get_or_create(progress=progress, **params)
    close = difflib.get_close_matches(spec, names, n=3)
    hint = f"; did you mean {', '.join(map(repr, close))}?" if close else ""
    raise DatasetError(f"{spec!r} is neither an existing .npz file nor a known dataset name{hint}")
