"""The one name resolver: every ``pref_data`` the package accepts, mapped to a :class:`PreferenceDataset`.

``resolve`` is what the algorithms, the rl-zoo3 glue and the relabeling tools call; nothing else turns a name into a
dataset (:meth:`PreferenceDataset.from_path_or_dataset` reads paths only, so loading a file never starts a simulation).
"""

from __future__ import annotations

import difflib
import importlib.util
import os
from typing import Any

from sb3_cpl.data.dataset import DatasetError, PreferenceDataset

AUTO = "auto"
#: what ``pref_data`` of the algorithms accepts (besides None, only when loading): what :func:`resolve` takes
PrefData = PreferenceDataset | str | os.PathLike


def known_names() -> list[str]:
    """The dataset names :func:`resolve` knows without parameters (``auto`` besides, which needs an env)."""
    names = ["toy", "toy-image"]
    if importlib.util.find_spec("metaworld") is not None:
        from sb3_cpl.data.generate.cache import NAMED_DATASETS

        names += sorted(NAMED_DATASETS)
    return names


def env_id_of(env: Any) -> str:
    """The gymnasium id of an env given as an id, a gymnasium env or a VecEnv (for ``auto``).

    :param env: an env id string, a ``gymnasium.Env`` (``env.spec``) or an SB3 ``VecEnv`` (the first env's spec)
    :raises ValueError: when the env was not created from a gymnasium id
    """
    if isinstance(env, str):
        return env
    spec = None
    if env is not None:
        get_attr = getattr(env, "get_attr", None)  # a VecEnv
        spec = get_attr("spec", [0])[0] if callable(get_attr) else getattr(env, "spec", None)
    if spec is None:
        raise ValueError("pref_data='auto' needs an env created from a gymnasium id (it picks '<env id>:dense')")
    return str(spec.id)


def _toy_seed(spec: str) -> int:
    """The seed of ``toy:<seed>`` / ``toy-image:<seed>`` (0 without one)."""
    if ":" not in spec:
        return 0
    name, text = spec.split(":", 1)
    try:
        return int(text)
    except ValueError:
        raise DatasetError(f"pref_data={spec!r}: the seed of {name}:<seed> must be an integer, found {text!r}") from None


def resolve(pref_data: PrefData, env: Any = None, progress: bool = True) -> PreferenceDataset:
    """The dataset ``pref_data`` stands for, generated and cached on first use where it is a Meta-World name: the one
    place the ``pref_data`` argument of every algorithm is checked and turned into a dataset (each constructor calls it
    once; ``set_preference_data`` once per call).

    - a :class:`PreferenceDataset`: itself; a path (an existing file, or any name ending in ``.npz``): loaded;
    - ``auto``: the env's dense dataset, ``<env id>:dense`` (needs ``env``);
    - ``toy`` or ``toy:<seed>``: the built-in PointGoal data (:func:`sb3_cpl.data.toy.make_point_dataset`);
    - ``toy-image`` or ``toy-image:<seed>``: the same data seen through 16x16 pictures, for ``PointGoalImage-v0``
      (:func:`sb3_cpl.data.toy.make_point_image_dataset`);
    - a name of :data:`sb3_cpl.data.generate.cache.NAMED_DATASETS` (``drawer-open-dense``, ``drawer-open-sparse``, ...);
    - ``<env-id>:<preset>`` or ``<env-id>:<preset>:<teacher>`` (e.g. ``drawer-open-v3:dense:regret``).

    :param pref_data: the dataset, its path or its name
    :param env: an env id, gymnasium env or VecEnv; used for ``auto`` only
    :param progress: show a progress bar while generating
    :raises DatasetError: for an unknown name, with the closest known names
    :raises TypeError: for anything else than a dataset, a path or a name (before anything is loaded or generated)
    :raises ValueError: ``auto`` without an env made from a gymnasium id
    """
    if isinstance(pref_data, PreferenceDataset):
        return pref_data
    if not isinstance(pref_data, (str, os.PathLike)):
        raise TypeError(
            "pref_data must be a PreferenceDataset, the path of its .npz file, a dataset name or 'auto', "
            f"got {type(pref_data).__name__}"
        )
    if os.path.exists(pref_data) or str(pref_data).endswith(".npz"):
        return PreferenceDataset.load(pref_data)
    spec = str(pref_data)
    if spec == AUTO:
        spec = f"{env_id_of(env)}:dense"
    if spec == "toy-image" or spec.startswith("toy-image:"):
        from sb3_cpl.data.toy import make_point_image_dataset

        return make_point_image_dataset(seed=_toy_seed(spec))
    if spec == "toy" or spec.startswith("toy:"):
        from sb3_cpl.data.toy import make_point_dataset

        return make_point_dataset(seed=_toy_seed(spec))
    names = known_names()
    if spec in names or ":" in spec:
        if importlib.util.find_spec("metaworld") is None:
            raise DatasetError(f"dataset {spec!r} is generated from Meta-World: pip install 'sb3_cpl[metaworld]'")
        from sb3_cpl.data.generate.cache import get_or_create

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


def load_named(spec: str, progress: bool = True) -> PreferenceDataset:
    """The dataset a name stands for (:func:`resolve` of a name, kept for older code).

    :param spec: the name
    :param progress: show a progress bar while generating
    """
    return resolve(spec, progress=progress)
