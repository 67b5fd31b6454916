"""``behaviour_log_prob`` for datasets that ``collect`` wrote before it stored the key (``generator_version`` 2).

The rollouts of ``collect`` did not change with version 3, only what is stored: episode ``i`` of a dataset is
seeded from ``(seed, i)`` alone (:mod:`~sb3_cpl.data.generate.workers`), and a behaviour's per-episode parameters
(the perturbed expert's offsets, the mixture's component) are the first draws of that episode's behaviour
generator. So the behaviour of every episode can be rebuilt from the metadata and its log-likelihood of each stored
action recomputed (:meth:`~sb3_cpl.data.generate.behaviour.BehaviourPolicy.log_prob`) without simulating anything:
:func:`behaviour_log_prob_from_metadata`. The one difference to the values written during collection: the behaviour
then saw the env's float64 observations, here the stored float32 ones (identical unless the scripted expert switches
its phase within float32 rounding of a threshold). :func:`upgrade_cached` moves a cached version-2 file to the
version-3 cache key, so a named dataset is not generated again.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from sb3_cpl.data.dataset import DatasetError, PreferenceDataset
from sb3_cpl.data.generate.behaviour import PolicyBehaviour, RandomBehaviour, make_behaviour
from sb3_cpl.data.generate.config import GENERATOR_VERSION, CollectConfig
from sb3_cpl.data.spaces import spaces_from_metadata


def behaviour_log_prob_from_metadata(data: PreferenceDataset) -> np.ndarray:
    """The (N, L) float32 log-likelihood of every stored action under the behaviour that took it, rebuilt from the
    metadata of a dataset written by ``collect`` with a named behaviour (``perturbed-expert``,
    ``perturbed-expert-mix``, ``expert`` with action noise, ``random``).

    :param data: the dataset
    :raises DatasetError: when the metadata does not say how to rebuild the behaviour, or its likelihood is unknown
    """
    md = data.metadata
    where = data.source or "dataset"
    if md.get("generator") != "sb3_cpl.data.collect" or "config" not in md or "segments" not in md:
        raise DatasetError(f"{where}: field 'metadata': not written by sb3_cpl.data.collect; use behaviour_logp.estimate")
    fields = {f.name for f in dataclasses.fields(CollectConfig)}
    cfg = CollectConfig(**{k: v for k, v in md["config"].items() if k in fields})
    if cfg.behaviour not in ("perturbed-expert", "perturbed-expert-mix", "expert", "random"):
        raise DatasetError(f"{where}: behaviour {cfg.behaviour!r} cannot be rebuilt from the metadata")
    beh = make_behaviour(cfg.behaviour, cfg.env_id, cfg.behaviour_params)
    if isinstance(beh, (RandomBehaviour, PolicyBehaviour)):  # collect bound it to the env's action space
        try:
            beh.bind(spaces_from_metadata(md, where)[1])
        except ValueError as e:
            raise DatasetError(
                f"{where}: the env's action space is not recorded, needed to rebuild {cfg.behaviour!r}: {e}"
            ) from e
    episode = np.asarray(md["segments"]["episode"], dtype=np.int64)
    obs = data.state if data.state is not None else data.obs
    n, length = int(data.action.shape[0]), int(data.action.shape[1])
    out = np.zeros((n, length), dtype=np.float32)
    for ep in np.unique(episode):
        rows = np.flatnonzero(episode == ep)
        for i in rows:  # the same generator for every segment of the episode: reset again, same parameters
            beh.reset(np.random.default_rng(np.random.SeedSequence([cfg.seed, 0, int(ep)]).spawn(3)[1]))
            for t in range(length):
                lp = beh.log_prob(np.asarray(obs[i, t], dtype=np.float64), data.action[i, t])
                if lp is None:
                    raise DatasetError(f"{where}: behaviour {cfg.behaviour!r} has no known likelihood (no action noise)")
                out[i, t] = lp
    if data.mask is not None:
        out[~data.mask] = 0.0
    return out


def upgrade(data: PreferenceDataset) -> PreferenceDataset:
    """The dataset with ``behaviour_log_prob`` rebuilt from its metadata and the metadata of the current generator
    version (``generator_version``, ``config_hash``; ``upgraded_from_version`` records the old one).

    :param data: a dataset written by ``collect``
    """
    md = dict(data.metadata)
    fields = {f.name for f in dataclasses.fields(CollectConfig)}
    cfg = CollectConfig(**{k: v for k, v in md["config"].items() if k in fields})
    blp = behaviour_log_prob_from_metadata(data)
    md.update(
        upgraded_from_version=md.get("generator_version"),
        generator_version=GENERATOR_VERSION,
        config_hash=cfg.key(),
        behaviour_log_prob={"source": "rebuilt from the metadata (sb3_cpl.data.generate.upgrade)"},
    )
    return data.replace(behaviour_log_prob=blp, metadata=md)


def upgrade_cached(name: str, cache: str | Path | None = None) -> Path | None:
    """Give the cached version-2 file of a named dataset (``drawer-open-dense``, ...) its ``behaviour_log_prob`` and
    write it under the current cache key, so :func:`~sb3_cpl.data.generate.cache.get_or_create` finds it.

    :param name: a key of :data:`~sb3_cpl.data.generate.cache.NAMED_DATASETS`
    :param cache: the cache folder (default: :func:`~sb3_cpl.data.generate.cache.cache_dir`)
    :return: the path written, or None when the current file exists already or no older file of the name matches
    """
    from sb3_cpl.data.generate.cache import cache_dir, cached_path, config_for

    target = cached_path(name)
    if cache is not None:
        target = Path(cache) / "datasets" / target.name
    if target.exists():
        return None
    want = config_for(name).to_dict()
    folder = Path(cache) / "datasets" if cache is not None else cache_dir() / "datasets"
    for old in sorted(folder.glob(f"{name}-*.npz")):
        if old == target:
            continue
        data = PreferenceDataset.load(old)
        if data.metadata.get("config") == want and data.metadata.get("generator_version", 0) < GENERATOR_VERSION:
            return upgrade(data).save(target)
    return None
