"""A cache of generated datasets, keyed by a hash of all their generation parameters.

``get_or_create("drawer-open-dense")`` returns the named dataset, generating it on first use
under ``$SB3_CPL_CACHE`` (default ``~/.cache/sb3_cpl``) and loading it afterwards. Any parameter of
:func:`~sb3_cpl.data.generate.collect.collect` can be given instead of (or on top of) a name; the file name
holds the hash of the complete :class:`~sb3_cpl.data.generate.config.CollectConfig` and of
:data:`~sb3_cpl.data.generate.config.GENERATOR_VERSION`, so changing any parameter gives another file.
The number of workers and the progress bar do not change the data and are not part of the key.
"""

from __future__ import annotations

import difflib
import os
from pathlib import Path
from typing import Any

from sb3_cpl.data.dataset import PreferenceDataset
from sb3_cpl.data.generate.collect import collect
from sb3_cpl.data.generate.config import CollectConfig
from sb3_cpl.envs.metaworld import PAPER_TASKS

CACHE_ENV = "SB3_CPL_CACHE"

#: Named datasets: the paper's tasks (:data:`sb3_cpl.envs.metaworld.PAPER_TASKS`) in the ``dense``, ``sparse`` and
#: ``mixed`` presets (mixed: dense collected by a good and a poor behaviour), ``hard`` (dense collected by a good
#: behaviour and one with a systematic error, [fair]) and ``hard-sparse`` (hard's behaviours at sparse's sizes),
#: regret teacher, seed 0.
NAMED_DATASETS: dict[str, dict[str, Any]] = {
    f"{task}-{preset}": {"env_id": f"{task}-v3", "preset": preset, "teacher": "regret", "seed": 0}
    for task in PAPER_TASKS
    for preset in ("dense", "sparse", "mixed", "hard", "hard-sparse")
}
#: Image datasets (64x64 RGB, :mod:`sb3_cpl.envs.image`): ``<task>-image-dense`` is the paper's 2.5K dense data
#: (rendering 2,500 segments needs a GPU, ``MUJOCO_GL=egl``); ``<task>-image-tiny`` (32 segments of 16 steps,
#: at most 544 frames) fits a CPU with ``MUJOCO_GL=osmesa``: about 2 minutes on 2 shared cores.
IMAGE_TINY: dict[str, Any] = {"n_segments": 32, "n_episodes": 8, "segment_length": 16}
NAMED_DATASETS.update(
    {
        f"{task}-image-{size}": {
            "env_id": f"{task}-image-v3",
            "preset": "dense",
            "teacher": "regret",
            "seed": 0,
            **(IMAGE_TINY if size == "tiny" else {}),
        }
        for task in PAPER_TASKS
        for size in ("dense", "tiny")
    }
)


def cache_dir() -> Path:
    """The cache folder: ``$SB3_CPL_CACHE``, or ``~/.cache/sb3_cpl``."""
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "sb3_cpl")


def resolve_params(name: str | None = None, **params: Any) -> dict[str, Any]:
    """The parameters of a named dataset with ``params`` on top.

    :param name: a key of :data:`NAMED_DATASETS`, or None
    :param params: parameters of :func:`~sb3_cpl.data.generate.collect.collect`
    :raises KeyError: for an unknown name, with the closest names
    """
    base: dict[str, Any] = {}
    if name is not None:
        if name not in NAMED_DATASETS:
            close = difflib.get_close_matches(name, NAMED_DATASETS, n=3)
            hint = f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""
            raise KeyError(f"unknown dataset name {name!r}{hint} (known: {', '.join(sorted(NAMED_DATASETS))})")
        base = dict(NAMED_DATASETS[name])
    base.update(params)
    if "env_id" not in base:
        raise ValueError("give a dataset name or env_id=...")
    return base


def config_for(name: str | None = None, **params: Any) -> CollectConfig:
    """The complete :class:`CollectConfig` a cached dataset is generated with.

    :param name: a key of :data:`NAMED_DATASETS`, or None
    :param params: parameters of :func:`~sb3_cpl.data.generate.collect.collect` (only named behaviours can be cached)
    """
    kw = resolve_params(name, **params)
    behaviour = kw.get("behaviour", "perturbed-expert")
    if not isinstance(behaviour, str) or kw.get("expert") is not None or kw.get("critic") is not None:
        raise TypeError(
            "only named behaviours and the default expert can be cached (a policy, expert or critic object has no stable key)"
        )
    env_id, preset = kw.pop("env_id"), kw.pop("preset", "dense")
    if "env_kwargs" in kw:
        kw["env_kwargs"] = dict(kw["env_kwargs"] or {})
    if "behaviour_params" in kw:
        kw["behaviour_params"] = dict(kw["behaviour_params"] or {})
    return CollectConfig.from_preset(env_id, preset, **kw)


def cached_path(name: str | None = None, **params: Any) -> Path:
    """Where the dataset of these parameters is (or will be) cached.

    :param name: a key of :data:`NAMED_DATASETS`, or None
    :param params: parameters of :func:`~sb3_cpl.data.generate.collect.collect`
    """
    cfg = config_for(name, **params)
    label = name or f"{cfg.env_id}{'-image' if cfg.image is not None else ''}-{cfg.preset}-{cfg.teacher}-s{cfg.seed}"
    return cache_dir() / "datasets" / f"{label}-{cfg.key()}.npz"


def get_or_create(
    name: str | None = None, *, workers: int | None = None, progress: bool = True, **params: Any
) -> PreferenceDataset:
    """The dataset of a name and/or parameters: loaded from the cache, or generated and cached on first use.

    :param name: a key of :data:`NAMED_DATASETS` (e.g. ``drawer-open-dense``), or None
    :param workers: worker processes when generating (does not change the data)
    :param progress: show a progress bar when generating
    :param params: parameters of :func:`~sb3_cpl.data.generate.collect.collect` (e.g. ``env_id``, ``preset``, ``seed``)
    """
    path = cached_path(name, **params)
    if path.exists():
        return PreferenceDataset.load(path)
    return collect(config_for(name, **params), workers=workers, progress=progress, out=path)
