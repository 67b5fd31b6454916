"""Small pieces the algorithms share: action scaling and a NaN-skipping mean."""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
from gymnasium import spaces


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


__all__ = ["nanmean", "scale_action"]
