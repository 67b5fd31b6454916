"""Which pairs of segments to ask about: ``random`` or ``disagreement`` (where an ensemble disagrees most).

Candidate pairs hold one segment of the current round (the newest behaviour) and one drawn from all
segments collected so far (new and old), so every question is about what the current policy does,
compared with anything seen before (``candidates="new"``, the default); ``candidates="pool"`` draws both
from all segments so far. ``random`` takes ``n_pairs`` candidates at random; ``disagreement``
draws ``candidate_factor`` times more candidates and keeps those with the largest disagreement of an
ensemble of :class:`~sb3_cpl.PreferenceRewardModel` members trained on the labels so far (PEBBLE's
disagreement sampling): the standard deviation over the members of ``P_i(second wins) =
sigmoid(R_i(second) - R_i(first))``, with ``R_i`` the segment's summed reward under member ``i``; or
(``ensemble="cpl"``) of CPL policies trained from different seeds, with ``R_i`` the CPL advantage
``alpha * sum_t log pi_i(a_t | s_t)`` of the segment; or (``ensemble="classifier"``) of segment classifiers
(:func:`~sb3_cpl.data.relabel.fit_segment_classifier`, the model that relabels the pool), each fit on a bootstrap
resample of the labelled pairs, with ``R_i`` its segment score: the queries go where the relabeling is least sure.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from sb3_cpl.data.dataset import PreferenceDataset

QUERY_METHODS = ("random", "disagreement")
#: the models whose disagreement picks the queries
ENSEMBLES = ("reward", "cpl", "classifier")
#: where the candidate pairs come from: one segment of the current round each (``new``), or anywhere (``pool``)
CANDIDATES = ("new", "pool")


def check_query_method(method: str) -> str:
    """Return ``method`` when known, else raise a ValueError naming the known ones.

    :param method: ``random`` or ``disagreement``
    """
    if method not in QUERY_METHODS:
        raise ValueError(f"unknown query method {method!r} (choose one of {', '.join(QUERY_METHODS)})")
    return method


def candidate_pairs(
    new: np.ndarray, n_total: int, n_pairs: int, rng: np.random.Generator, exclude: np.ndarray | None = None
) -> np.ndarray:
    """Up to ``n_pairs`` distinct pairs ``(a, b)``, ``a`` from ``new``, ``b`` from ``range(n_total)``, ``a != b``.

    The order within a pair is random (so that the new segment is not always first); pairs already in
    ``exclude`` (in either order) and repeats are left out. Each new segment is used once before any is used
    twice.

    :param new: indices of the current round's segments (into the pool of all ``n_total`` segments)
    :param n_total: number of segments in the pool
    :param n_pairs: number of pairs wanted
    :param rng: random generator
    :param exclude: (K, 2) pairs asked before
    :return: (m, 2) int64 pairs, m <= n_pairs (fewer only when the pool has no more distinct pairs)
    """
    new = np.asarray(new, dtype=np.int64)
    if new.size == 0 or n_total < 2:
        raise ValueError(f"candidate pairs need at least one new segment and 2 segments in all, got {new.size} and {n_total}")
    seen = {(int(min(a, b)), int(max(a, b))) for a, b in (exclude if exclude is not None else np.zeros((0, 2), int))}
    out: list[tuple[int, int]] = []
    max_tries = 20 * n_pairs + 100
    tries = 0
    order = rng.permutation(new)
    while len(out) < n_pairs and tries < max_tries:
        a = int(order[tries % order.size])
        if tries % order.size == order.size - 1:
            order = rng.permutation(new)
        tries += 1
        b = int(rng.integers(n_total - 1))
        b = b + 1 if b >= a else b  # uniform over the pool without a
        key = (min(a, b), max(a, b))
        if key in seen:
            continue
        seen.add(key)
        out.append((a, b) if rng.random() < 0.5 else (b, a))
    if len(out) < n_pairs and new.size * n_total <= _MAX_ENUMERATED:
        # the random draws ran out (few pairs left): list the pairs not asked yet instead of reporting none
        a_all, b_all = np.repeat(new, n_total), np.tile(np.arange(n_total, dtype=np.int64), new.size)
        differ = a_all != b_all
        lo, hi = np.minimum(a_all, b_all)[differ], np.maximum(a_all, b_all)[differ]
        asked = np.array([x * n_total + y for x, y in seen], dtype=np.int64)
        left = np.setdiff1d(np.unique(lo * n_total + hi), asked)
        for key in rng.permutation(left)[: n_pairs - len(out)]:
            x, y = divmod(int(key), n_total)
            out.append((x, y) if rng.random() < 0.5 else (y, x))
    return np.asarray(out, dtype=np.int64).reshape(-1, 2)


#: the most (new segment, pool segment) combinations :func:`candidate_pairs` lists when its random draws run out
_MAX_ENUMERATED = 20_000_000


def _pair_disagreement(scores: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """Per pair, the std over the members (rows of ``scores``, (K, N) segment scores) of
    ``P_i(second wins) = sigmoid(score_i(second) - score_i(first))``."""
    diff = scores[:, pairs[:, 1]] - scores[:, pairs[:, 0]]
    p_second = 0.5 * (1.0 + np.tanh(diff / 2.0))  # sigmoid, overflow-free
    return p_second.std(axis=0)


def ensemble_disagreement(
    reward_model: Any, data: PreferenceDataset, pairs: np.ndarray, batch_segments: int = 1024
) -> np.ndarray:
    """Per pair, the std over ensemble members of ``P_i(second wins) = sigmoid(R_i(second) - R_i(first))``.

    :param reward_model: a fitted :class:`~sb3_cpl.PreferenceRewardModel` with ``n_ensemble >= 2``
    :param data: the segments the pairs index
    :param pairs: (M, 2) indices into ``data``
    :param batch_segments: segments per forward pass
    :return: (M,) float64 disagreement in [0, 0.5]
    """
    if reward_model.n_ensemble < 2:
        raise ValueError(f"disagreement needs an ensemble of >= 2 reward models, got n_ensemble={reward_model.n_ensemble}")
    used = np.unique(pairs)
    returns = np.zeros((reward_model.n_ensemble, len(data)), dtype=np.float64)
    length = data.segment_length
    mask = np.ones((len(data), length), dtype=np.float64) if data.mask is None else data.mask.astype(np.float64)
    for start in range(0, used.size, batch_segments):
        idx = used[start : start + batch_segments]
        obs = data.obs[idx].reshape(idx.size * length, *data.obs.shape[2:])
        act = data.action[idx].reshape(idx.size * length, *data.action.shape[2:])
        r = reward_model.predict(obs, act, reduce=False).astype(np.float64).reshape(-1, idx.size, length)
        returns[:, idx] = (r * mask[idx][None]).sum(axis=2)
    return _pair_disagreement(returns, pairs)


def cpl_disagreement(models: list[Any], data: PreferenceDataset, pairs: np.ndarray, batch_segments: int = 512) -> np.ndarray:
    """Per pair, the std over CPL policies of ``sigmoid(A_i(second) - A_i(first))``, ``A_i = alpha * sum_t log pi_i``.

    :param models: two or more trained :class:`~sb3_cpl.CPL` models (same spaces)
    :param data: the segments the pairs index (with ``score``, or ``pairs``)
    :param pairs: (M, 2) indices into ``data``
    :param batch_segments: segments per forward pass
    :return: (M,) float64 disagreement in [0, 0.5]
    """
    import torch as th

    from sb3_cpl.common.step import PreferenceSampler, SegmentBatch

    if len(models) < 2:
        raise ValueError(f"disagreement needs an ensemble of >= 2 CPL models, got {len(models)}")
    used = np.unique(pairs)
    sub = data.subset(used)
    sampler = PreferenceSampler(sub, 1, mode="rank" if sub.score is not None else "comparison",
                                action_space=models[0].action_space, device="cpu")  # fmt: skip
    adv = np.zeros((len(models), len(data)), dtype=np.float64)
    with th.no_grad():
        for start in range(0, used.size, batch_segments):
            local = th.arange(start, min(start + batch_segments, used.size))
            seg = sampler.segments(local, crop=False)
            for i, model in enumerate(models):
                model.policy.set_training_mode(False)
                dev = model.device
                log_prob = model.segment_log_prob(SegmentBatch(seg.obs.to(dev), seg.action.to(dev), seg.mask.to(dev)))
                a = model.alpha * (log_prob * seg.mask.to(model.device)).sum(dim=1)
                adv[i, used[start : start + local.numel()]] = a.cpu().numpy()
    return _pair_disagreement(adv, pairs)


def classifier_ensemble(
    labelled: PreferenceDataset, size: int, seed: int = 0, classifier_kwargs: dict[str, Any] | None = None
) -> list[Any]:
    """``size`` segment classifiers, member ``i`` fit on a bootstrap resample of the labelled pairs (seed ``seed + i``).

    :param labelled: the labelled pairs so far
    :param size: members (>= 2)
    :param seed: seed of the resamples and of each member's initialisation
    :param classifier_kwargs: more :func:`~sb3_cpl.data.relabel.fit_segment_classifier` arguments (``kind``, ...)
    """
    from sb3_cpl.data.relabel import fit_segment_classifier

    if size < 2:
        raise ValueError(f"disagreement needs an ensemble of >= 2 classifiers, got {size}")
    assert labelled.pairs is not None and labelled.label is not None
    kw: dict[str, Any] = {"val_fraction": 0.0, "refit": False, **(classifier_kwargs or {})}
    members = []
    for i in range(size):
        take = np.random.default_rng(seed + i).integers(0, labelled.num_pairs, labelled.num_pairs)
        sample = labelled.replace(pairs=labelled.pairs[take], label=labelled.label[take], score=None)
        members.append(fit_segment_classifier(sample, seed=seed + i, **kw))
    return members


def classifier_disagreement(classifiers: list[Any], data: PreferenceDataset, pairs: np.ndarray) -> np.ndarray:
    """Per pair, the std over segment classifiers of ``sigmoid(r_i(second) - r_i(first))``.

    :param classifiers: two or more fitted :class:`~sb3_cpl.data.relabel.SegmentClassifier`
    :param data: the segments the pairs index
    :param pairs: (M, 2) indices into ``data``
    :return: (M,) float64 disagreement in [0, 0.5]
    """
    if len(classifiers) < 2:
        raise ValueError(f"disagreement needs an ensemble of >= 2 classifiers, got {len(classifiers)}")
    used = np.unique(pairs)
    mask = None if data.mask is None else data.mask[used]
    scores = np.zeros((len(classifiers), len(data)), dtype=np.float64)
    for i, clf in enumerate(classifiers):
        scores[i, used] = clf.segment_scores(data.obs[used], data.action[used], mask)
    return _pair_disagreement(scores, pairs)


def select_queries(
    method: str,
    pool: PreferenceDataset,
    observation_space: Any,
    action_space: Any,
    new: np.ndarray,
    n_pairs: int,
    rng: np.random.Generator,
    asked: np.ndarray | None = None,
    labelled: PreferenceDataset | None = None,
    candidate_factor: int = 10,
    ensemble_size: int = 5,
    ensemble_steps: int = 1000,
    ensemble_kwargs: dict[str, Any] | None = None,
    seed: int = 0,
    candidates: str = "new",
    ensemble: str = "reward",
    make_cpl: Any = None,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Choose ``n_pairs`` queries from the pool of all segments so far.

    ``disagreement`` falls back to ``random`` while there are no labels to train the ensemble on (round 0).

    :param method: ``random`` or ``disagreement``
    :param pool: all segments collected so far (round 0 first)
    :param observation_space: the env's observation space (the ensemble's input)
    :param action_space: the env's action space (the pool's actions are in its scale)
    :param new: indices into ``pool`` of the current round's segments
    :param n_pairs: number of queries
    :param rng: random generator of this round's selection
    :param asked: (K, 2) pairs asked in earlier rounds (not asked again)
    :param labelled: the labelled pairs so far (a dataset whose pairs index ``pool``), for the ensemble
    :param candidate_factor: ``disagreement`` scores this many candidates per query
    :param ensemble_size: members of the reward-model ensemble
    :param ensemble_steps: gradient steps of the ensemble
    :param ensemble_kwargs: more :class:`~sb3_cpl.PreferenceRewardModel` arguments (``net_arch``, ``learning_rate``),
        or with ``ensemble="classifier"`` more :func:`~sb3_cpl.data.relabel.fit_segment_classifier` arguments
    :param seed: seed of the ensemble's weights and batches
    :param candidates: ``new``: every pair holds a segment of this round; ``pool``: any two segments so far
    :param ensemble: ``reward`` (reward models), ``cpl`` (CPL policies from ``make_cpl``) or ``classifier``
        (segment classifiers on bootstrap resamples of the labels)
    :param make_cpl: ``(labelled data, seed) -> trained CPL model``, for ``ensemble="cpl"``
    :return: (pairs (n, 2) int64, info: the method used and the chosen pairs' mean disagreement)
    """
    check_query_method(method)
    use_disagreement = method == "disagreement" and labelled is not None and labelled.num_pairs > 0
    n_candidates = n_pairs * (candidate_factor if use_disagreement else 1)
    if candidates not in CANDIDATES:
        raise ValueError(f"candidates must be one of {CANDIDATES}, got {candidates!r}")
    first = new if candidates == "new" else np.arange(len(pool))
    cand = candidate_pairs(first, len(pool), n_candidates, rng, exclude=asked)
    if 0 < len(cand) < n_pairs:
        warnings.warn(
            f"only {len(cand)} new pairs of segments are left to ask, {n_pairs} were asked for (the rest were asked "
            "before): this round asks fewer",
            UserWarning,
            stacklevel=2,
        )
    if len(cand) == 0:
        raise ValueError(
            f"no pair of segments is left to ask: all pairs of the {len(first)} candidate segments with the pool's "
            f"{len(pool)} were asked before ({0 if asked is None else len(asked)} asked); collect more episodes"
        )
    if not use_disagreement:
        return cand[:n_pairs], {"method": "random" if method == "random" else "random (no labels yet)"}
    assert labelled is not None
    if ensemble not in ENSEMBLES:
        raise ValueError(f"ensemble must be one of {ENSEMBLES}, got {ensemble!r}")
    if ensemble == "cpl":
        if make_cpl is None:
            raise ValueError("ensemble='cpl' needs make_cpl, a function (labelled data, seed) -> trained CPL model")
        models = [make_cpl(labelled, seed + i) for i in range(ensemble_size)]
        score = cpl_disagreement(models, pool, cand)
        return _top(cand, score, n_pairs, "disagreement (cpl)")
    if ensemble == "classifier":
        members = classifier_ensemble(labelled, ensemble_size, seed, ensemble_kwargs)
        return _top(cand, classifier_disagreement(members, pool, cand), n_pairs, "disagreement (classifier)")
    from sb3_cpl.reward.model import PreferenceRewardModel

    kw: dict[str, Any] = {"net_arch": [64, 64], "learning_rate": 1e-3, "batch_size": 32, "device": "cpu"}
    kw.update(ensemble_kwargs or {})
    kw["batch_size"] = min(int(kw["batch_size"]), labelled.num_pairs)  # few labels in the first rounds
    model = PreferenceRewardModel(observation_space, action_space, n_ensemble=ensemble_size, seed=seed, **kw)
    model.fit(labelled, steps=ensemble_steps, val_fraction=0.0, log_interval=0)
    return _top(cand, ensemble_disagreement(model, pool, cand), n_pairs, "disagreement")


def _top(cand: np.ndarray, score: np.ndarray, n_pairs: int, method: str) -> tuple[np.ndarray, dict[str, Any]]:
    """The ``n_pairs`` candidates of largest disagreement, and a description of the choice."""
    order = np.argsort(-score, kind="stable")[:n_pairs]
    info = {
        "method": method,
        "candidates": int(len(cand)),
        "disagreement_chosen": float(score[order].mean()),
        "disagreement_candidates": float(score.mean()),
    }
    return cand[order], info
