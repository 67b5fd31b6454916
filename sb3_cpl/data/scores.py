"""Segment scores fitted from preference labels alone, and the best-ranked fraction of segments (filtered BC).

The Bradley-Terry model gives each segment ``i`` a score ``s_i`` with ``P(j preferred over i) = sigmoid(s_j - s_i)``.
:func:`bradley_terry_scores` fits the scores to labelled pairs by maximum likelihood with a small Gaussian prior
(``l2``), which keeps them finite when a segment wins every comparison it is in:

    minimise  - sum_k [ y_k log sigmoid(s_j - s_i) + (1 - y_k) log sigmoid(s_i - s_j) ]  +  l2 / 2 * sum_i s_i^2

over the pairs ``k = (i, j)`` with label ``y_k`` (1: the second segment ``j`` wins, 0.5: a tie). The loss is convex;
Newton's method with conjugate-gradient steps (the Hessian is a weighted graph Laplacian plus ``l2``) solves it
without forming a matrix, so it scales to any number of pairs. A segment in no pair keeps the prior's score 0.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))  # stable for large |x|


def bradley_terry_scores(
    pairs: np.ndarray,
    label: np.ndarray,
    n_segments: int,
    l2: float = 1e-2,
    tol: float = 1e-9,
    max_iter: int = 100,
) -> np.ndarray:
    """Maximum-likelihood Bradley-Terry scores of ``n_segments`` segments from labelled pairs.

    With ``l2 = 0`` the scores of each connected group of segments are defined up to a constant; the fit returns
    the solution of zero mean within each group (and diverges when a group's labels are perfectly separable: use
    ``l2 > 0`` there).

    :param pairs: (M, 2) segment indices
    :param label: (M,) probability that ``pairs[:, 1]`` is preferred (0, 1, soft values, 0.5 for ties)
    :param n_segments: number of segments N (indices lie in [0, N))
    :param l2: weight of the Gaussian prior ``l2 / 2 * ||s||^2`` (>= 0)
    :param tol: stop when the gradient's largest entry is below this
    :param max_iter: Newton iterations at most
    :return: (N,) float64 scores
    """
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    y = np.asarray(label, dtype=np.float64).reshape(-1)
    if pairs.shape[0] != y.shape[0]:
        raise ValueError(f"pairs has {pairs.shape[0]} rows but label has {y.shape[0]} entries")
    if not math.isfinite(l2) or l2 < 0:
        raise ValueError(f"l2 must be a finite number >= 0, got {l2}")
    if pairs.size and (pairs.min() < 0 or pairs.max() >= n_segments):
        raise ValueError(f"pairs index segments outside [0, {n_segments})")
    if not np.all(np.isfinite(y)) or np.any((y < 0) | (y > 1)):
        raise ValueError("label must hold probabilities in [0, 1]")
    first, second = pairs[:, 0], pairs[:, 1]
    s = np.zeros(n_segments)

    def gradient(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = _sigmoid(s[second] - s[first])  # P(second wins) under the model
        r = p - y  # d loss / d (s_second - s_first)
        g = np.bincount(second, r, n_segments) - np.bincount(first, r, n_segments) + l2 * s
        return g, p * (1.0 - p)

    def hessian_times(v: np.ndarray, w: np.ndarray) -> np.ndarray:
        d = w * (v[second] - v[first])
        return np.bincount(second, d, n_segments) - np.bincount(first, d, n_segments) + l2 * v

    for _ in range(max_iter):
        g, w = gradient(s)
        if np.abs(g).max(initial=0.0) < tol:
            break
        # Newton direction by conjugate gradients on H x = -g (H is positive semi-definite; g is orthogonal to
        # its null space, the constants of each connected group, so the iterates stay orthogonal to it too)
        x, r = np.zeros(n_segments), -g
        d, rr = r.copy(), float(r @ r)
        g_norm = math.sqrt(rr)
        forcing = min(0.5, math.sqrt(g_norm)) * g_norm  # inexact Newton: superlinear near the optimum
        for _ in range(max(n_segments, 10)):
            hd = hessian_times(d, w)
            curvature = float(d @ hd)
            if curvature <= 1e-300:
                break
            step = rr / curvature
            x += step * d
            r -= step * hd
            rr_new = float(r @ r)
            if math.sqrt(rr_new) <= forcing:
                break
            d = r + (rr_new / rr) * d
            rr = rr_new
        s = s + x
    return s


def segment_scores(data: Any, l2: float = 1e-2) -> np.ndarray:
    """A score per segment of a :class:`~sb3_cpl.data.dataset.PreferenceDataset` from what its labels say: the
    Bradley-Terry fit of its labelled pairs (:func:`bradley_terry_scores`) when it has pairs, else its per-segment
    ``score`` (rank-mode data, where only the order the scores imply is used).

    :param data: the dataset
    :param l2: the Bradley-Terry fit's prior weight
    :return: (N,) float64
    """
    if data.pairs is not None and data.num_pairs > 0:
        return bradley_terry_scores(data.pairs, data.label, len(data), l2=l2)
    if data.score is not None:
        return np.asarray(data.score, dtype=np.float64)
    raise ValueError(f"{data.source or 'dataset'}: no labelled pairs and no 'score': nothing ranks its segments")


def top_segments(scores: np.ndarray, fraction: float, candidates: np.ndarray | None = None) -> np.ndarray:
    """The indices of the best-scored ``fraction`` of the segments: ``max(1, round(fraction * N))`` of them, highest
    score first, ties broken by the lower index. With ``candidates``, only those segments are ranked, and the
    fraction is of them (the segments a score says something about, e.g. those in a labelled pair).

    :param scores: (N,) scores
    :param fraction: in (0, 1]
    :param candidates: indices of the segments to rank (None: all)
    :return: (n,) int64 indices
    """
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    if not (isinstance(fraction, (int, float)) and 0.0 < fraction <= 1.0):
        raise ValueError(f"top_fraction must lie in (0, 1], got {fraction!r}")
    if scores.size == 0:
        raise ValueError("no segments to rank")
    if not np.all(np.isfinite(scores)):
        raise ValueError("segment scores must be finite")
    pool = np.arange(scores.size) if candidates is None else np.unique(np.asarray(candidates, dtype=np.int64))
    if pool.size == 0 or pool[0] < 0 or pool[-1] >= scores.size:
        raise ValueError(f"candidates must be a non-empty set of segment indices in [0, {scores.size - 1}]")
    n = max(1, int(round(fraction * pool.size)))
    order = pool[np.lexsort((pool, -scores[pool]))]  # by score descending, then by index
    return order[:n].astype(np.int64)


def ranked_segments(data: Any) -> np.ndarray | None:
    """The segments :func:`segment_scores` ranks: those in a labelled pair when the scores come from pairs (a
    segment in no pair keeps the prior's 0, which says nothing of it), None (all) for rank-mode data.

    :param data: the dataset
    """
    if data.pairs is not None and data.num_pairs > 0:
        return np.unique(np.asarray(data.pairs).ravel())
    return None
