"""Small pieces the four algorithms share: the data argument, action scaling and a NaN-skipping mean."""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_cpl.data.dataset import PreferenceDataset
from sb3_cpl.data.named import AUTO, env_id_of

#: what ``pref_data`` of CPL, SFT, P-IQL and PPO-RLHF accepts (besides None, only when loading)
PrefData = PreferenceDataset | str | os.PathLike


def check_pref_data(pref_data: PrefData | None, env: Any) -> None:
    """The ``pref_data`` argument of the four algorithms, checked the same way for all of them (before any
    dataset is loaded or generated).

    A :class:`PreferenceDataset`, a path to its ``.npz`` file, a dataset name (``toy``, ``drawer-open-dense``,
    ``<env id>:<preset>``) or ``auto``: the env's dense dataset, ``<env id>:dense`` (generated and cached on
    first use). None only when loading a saved model (attach data later with ``set_preference_data``).

    :param pref_data: the argument
    :param env: the algorithm's env (id, gym env or VecEnv), for ``auto``
    :raises TypeError: for another type
    :raises ValueError: ``auto`` without an env made from a gymnasium id
    """
    if pref_data is None or isinstance(pref_data, (PreferenceDataset, os.PathLike)):
        return
    if not isinstance(pref_data, str):
        raise TypeError(
            "pref_data must be a PreferenceDataset, the path of its .npz file, a dataset name or 'auto', "
            f"got {type(pref_data).__name__}"
        )
    if pref_data == AUTO:
        env_id_of(env)  # raises without an env made from a gymnasium id


def scale_action(action_space: spaces.Space | None, action: np.ndarray) -> np.ndarray:
    """Box actions from the env's bounds to the [-1, 1] scale of squashed SB3 policies (float32), as SB3's
    ``BasePolicy.scale_action`` does for a policy; other spaces (and no space) unchanged.

    :param action_space: the env's action space
    :param action: actions in the env's scale, any leading shape
    """
    if not isinstance(action_space, spaces.Box):
        return action
    low, high = action_space.low.astype(np.float32), action_space.high.astype(np.float32)
    return 2.0 * (np.asarray(action, dtype=np.float32) - low) / (high - low) - 1.0


def nanmean(values: Iterable[float], weights: Iterable[float] | None = None) -> float:
    """The (weighted) mean of the values that are not NaN; NaN when there are none (no numpy warning).

    :param values: numbers (e.g. per-batch accuracies, NaN for a batch of ties only)
    :param weights: one weight per value (e.g. each batch's number of pairs); None: equal weights
    """
    vals = [float(v) for v in values]
    ws = [1.0] * len(vals) if weights is None else [float(w) for w in weights]
    kept = [(v, w) for v, w in zip(vals, ws, strict=True) if not math.isnan(v) and w > 0]
    return sum(v * w for v, w in kept) / sum(w for _, w in kept) if kept else float("nan")


__all__ = ["PrefData", "check_pref_data", "env_id_of", "nanmean", "scale_action"]
