"""Relabel a large unlabeled dataset from a few (human) labels with a segment-level preference classifier.

The recipe of the CPL paper's D4RL experiment: fit a Bradley-Terry classifier over *whole segments*
on the labelled pairs, ``P(second wins) = sigmoid(r(f_2) - r(f_1))`` with ``f`` a segment feature
(the sum, or mean, over the segment's steps of ``concat(obs, action)``, optionally with the
``obs x action`` products or every degree-2 product), ``r`` linear (``kind="logistic"``) or a small MLP (``kind="mlp"``); then
sample many segment pairs from the unlabeled data and label them with it.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from torch import nn

from sb3_cpl.data.dataset import (
    LABEL_METADATA_KEYS,
    MAX_ARRAY_BYTES_ENV,
    SEGMENT_FIELDS,
    DatasetError,
    PreferenceDataset,
    max_array_bytes,
    npz_fields,
    read_npz,
)
from sb3_cpl.data.formats.hdf5 import MINARI_PREFIX
from sb3_cpl.data.formats.trajectories import cut_windows, load_trajectories, valid_window_starts, window_provenance
from sb3_cpl.data.named import resolve

KINDS = ("logistic", "mlp")
REDUCTIONS = ("sum", "mean")
INTERACTIONS = (False, True, "quadratic")


def segment_features(
    obs: np.ndarray,
    action: np.ndarray,
    mask: np.ndarray | None = None,
    reduce: str = "sum",
    interactions: bool | str = False,
) -> np.ndarray:
    """Per-segment features: ``reduce`` over real steps of ``concat(obs, action[, products])``.

    :param obs: (N, L, \\*obs_shape)
    :param action: (N, L, \\*act_shape), or (N, L) integer actions (used as one number)
    :param mask: optional (N, L), True where a step is real
    :param reduce: ``sum`` or ``mean`` over the segment
    :param interactions: False: none; True: the products of every observation and action coordinate;
        ``"quadratic"``: every degree-2 product of ``concat(obs, action)`` (obs x obs, obs x action,
        action x action, squares included)
    :return: (N, D) float32
    """
    if reduce not in REDUCTIONS:
        raise ValueError(f"reduce must be one of {REDUCTIONS}, got {reduce!r}")
    if interactions not in INTERACTIONS:
        raise ValueError(f"interactions must be one of {INTERACTIONS}, got {interactions!r}")
    n, seg_len = obs.shape[:2]
    o = np.asarray(obs, dtype=np.float32).reshape(n, seg_len, -1)
    a = np.asarray(action, dtype=np.float32).reshape(n, seg_len, -1)
    parts = [o, a]
    if interactions == "quadratic":
        z = np.concatenate([o, a], axis=2)
        iu, ju = np.triu_indices(z.shape[2])
        parts.append(z[:, :, iu] * z[:, :, ju])
    elif interactions:
        parts.append((o[:, :, :, None] * a[:, :, None, :]).reshape(n, seg_len, -1))
    step = np.concatenate(parts, axis=2)
    m = np.ones((n, seg_len), dtype=np.float32) if mask is None else np.asarray(mask, dtype=np.float32)
    feat = (step * m[:, :, None]).sum(axis=1)
    if reduce == "mean":
        feat /= np.maximum(m.sum(axis=1, keepdims=True), 1.0)
    return feat.astype(np.float32)


@dataclass
class SegmentClassifier:
    """A fitted segment-level Bradley-Terry classifier (see :func:`fit_segment_classifier`).

    :param kind: ``logistic`` or ``mlp``
    :param reduce: ``sum`` or ``mean`` (segment feature)
    :param interactions: the products in the features (see :func:`segment_features`)
    :param net: the scorer ``r`` over standardised features
    :param feature_mean: mean of the training features
    :param feature_std: std of the training features
    :param held_out_accuracy: accuracy on the held-out labelled pairs (ties excluded); None without hold-out
    :param info: fit details (seed, sizes, losses) for metadata
    """

    kind: str
    reduce: str
    interactions: bool | str
    net: nn.Module
    feature_mean: np.ndarray
    feature_std: np.ndarray
    held_out_accuracy: float | None = None
    info: dict[str, Any] = field(default_factory=dict)

    def features(self, obs: np.ndarray, action: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Standardised segment features, (N, D)."""
        f = segment_features(obs, action, mask, self.reduce, self.interactions)
        if f.shape[1] != self.feature_mean.shape[0]:
            raise DatasetError(
                f"segments give {f.shape[1]} features but the classifier was fit on {self.feature_mean.shape[0]} "
                "(different observation/action shapes?)"
            )
        return (f - self.feature_mean) / self.feature_std

    @th.no_grad()
    def segment_scores(self, obs: np.ndarray, action: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """The classifier's score ``r(f)`` per segment, (N,); P(b beats a) = sigmoid(r_b - r_a)."""
        self.net.eval()
        out = []
        feat = self.features(obs, action, mask)
        for i in range(0, feat.shape[0], 65536):
            out.append(self.net(th.as_tensor(feat[i : i + 65536])).squeeze(-1).numpy())
        return np.concatenate(out).astype(np.float64)

    def predict_proba(self, data: PreferenceDataset) -> np.ndarray:
        """P(segment ``pairs[:, 1]`` wins) for each pair of ``data``, (M,)."""
        if data.pairs is None:
            raise DatasetError(f"{data.source or 'dataset'}: field 'pairs': no pairs to predict")
        r = self.segment_scores(data.obs, data.action, data.mask)
        return 1.0 / (1.0 + np.exp(-(r[data.pairs[:, 1]] - r[data.pairs[:, 0]])))

    def accuracy(self, data: PreferenceDataset) -> float:
        """Fraction of the non-tied pairs of ``data`` whose winner the classifier predicts."""
        assert data.label is not None
        p = self.predict_proba(data)
        keep = data.label != 0.5
        if not keep.any():
            return float("nan")
        return float(np.mean((p[keep] > 0.5) == (data.label[keep] > 0.5)))


def _make_net(kind: str, dim: int, hidden: int) -> nn.Module:
    if kind == "logistic":
        return nn.Linear(dim, 1, bias=False)  # a bias cancels in r(f2) - r(f1)
    return nn.Sequential(nn.Linear(dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1))


def _fit(
    kind: str,
    f1: np.ndarray,
    f2: np.ndarray,
    label: np.ndarray,
    steps: int,
    lr: float,
    weight_decay: float,
    hidden: int,
    seed: int,
) -> tuple[nn.Module, float]:
    with th.random.fork_rng(devices=[]):  # seeded initialisation without touching the global generator
        th.manual_seed(seed)
        net = _make_net(kind, f1.shape[1], hidden)
    opt = th.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    x1, x2, y = th.as_tensor(f1), th.as_tensor(f2), th.as_tensor(label, dtype=th.float32)
    loss = th.zeros(())
    net.train()
    for _ in range(steps):  # full batch: the human labels are few
        logits = (net(x2) - net(x1)).squeeze(-1)
        loss = nn.functional.binary_cross_entropy_with_logits(logits, y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    net.eval()
    return net, float(loss.item())


def _held_out_pairs(
    data: PreferenceDataset, val_fraction: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, int]:
    """(held-out pair indices, training pair indices, held-out segments): the pairs touching held-out segments."""
    assert data.pairs is not None
    pairs = data.pairs
    target = int(round(val_fraction * pairs.shape[0]))
    if target == 0:
        if val_fraction > 0:
            raise DatasetError(f"{data.num_pairs} pairs are too few to hold out val_fraction={val_fraction}")
        return np.zeros(0, np.int64), np.arange(pairs.shape[0]), 0
    episodes = data.episodes()
    groups = episodes if episodes is not None else np.arange(len(data))
    _, group_of = np.unique(groups, return_inverse=True)
    members = np.split(np.argsort(group_of, kind="stable"), np.cumsum(np.bincount(group_of))[:-1])
    held = np.zeros(len(data), dtype=bool)
    touched = np.zeros(pairs.shape[0], dtype=bool)
    for g in rng.permutation(len(members)):
        held[members[g]] = True
        touched = held[pairs].any(axis=1)
        if touched.sum() >= target:
            break
    val_idx, train_idx = np.flatnonzero(touched), np.flatnonzero(~touched)
    if train_idx.size < 1:
        raise DatasetError(
            f"{data.num_pairs} pairs: holding out val_fraction={val_fraction} of them by segment leaves none to train "
            "on (every pair touches a held-out segment); lower val_fraction or pass 0"
        )
    return val_idx, train_idx, int(held.sum())


def fit_segment_classifier(
    data: PreferenceDataset | str | os.PathLike,
    kind: str = "logistic",
    val_fraction: float = 0.2,
    seed: int = 0,
    reduce: str = "sum",
    interactions: bool | str = True,
    steps: int = 500,
    lr: float | None = None,
    weight_decay: float = 1e-3,
    hidden: int = 64,
    refit: bool = True,
) -> SegmentClassifier:
    """Fit a segment-level Bradley-Terry classifier on labelled pairs and measure it on held-out pairs.

    Held out are the pairs that touch a set of held-out *segments* (whole episodes when the data records them), grown
    at random until they hold ``val_fraction`` of the pairs; training uses only pairs of the other segments. So every
    held-out pair has a segment the fit never saw, as the segments :func:`relabel` labels are new (a split of the
    pairs alone let a segment sit on both sides, which overstated the accuracy: 0.98 against 0.76 on new segments in
    one measurement). The held-out accuracy (ties excluded) is reported in ``held_out_accuracy``. With ``refit``
    the returned classifier is then fit again on all pairs (the held-out number is the estimate for it).

    :param data: the labelled dataset (or its path)
    :param kind: ``logistic`` (linear score) or ``mlp`` (two hidden layers of ``hidden`` units)
    :param val_fraction: fraction of pairs held out, in [0, 1) (0: no held-out accuracy)
    :param seed: seed of the split and of the initialisation
    :param reduce: segment feature: ``sum`` or ``mean`` of the per-step features
    :param interactions: add ``obs x action`` products to the per-step features (True; lets a linear score
        express terms like ``action . (goal - position)``), or every degree-2 product (``"quadratic"``),
        or none (False); see :func:`segment_features`
    :param steps: full-batch Adam steps
    :param lr: learning rate (default 0.05 for logistic, 0.01 for mlp)
    :param weight_decay: L2 penalty (Adam weight decay)
    :param hidden: MLP width
    :param refit: refit on all pairs after measuring the held-out accuracy
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must lie in [0, 1), got {val_fraction}")
    data = resolve(data)
    if data.pairs is None or data.label is None or data.num_pairs < 2:
        raise DatasetError(f"{data.source or 'dataset'}: field 'pairs': the classifier needs at least 2 labelled pairs")
    lr = (0.05 if kind == "logistic" else 0.01) if lr is None else lr
    raw = segment_features(data.obs, data.action, data.mask, reduce, interactions)
    mean, std = raw.mean(axis=0), raw.std(axis=0) + 1e-6
    feat = (raw - mean) / std
    pairs, label = data.pairs, data.label
    val_idx, train_idx, n_segments_held_out = _held_out_pairs(data, val_fraction, np.random.default_rng(seed))
    n_val = val_idx.size

    def fit_on(idx: np.ndarray) -> tuple[nn.Module, float]:
        return _fit(kind, feat[pairs[idx, 0]], feat[pairs[idx, 1]], label[idx], steps, lr, weight_decay, hidden, seed)

    net, train_loss = fit_on(train_idx)
    clf = SegmentClassifier(kind, reduce, interactions, net, mean, std)
    held_out: float | None = None
    if n_val:
        val = PreferenceDataset(data.obs, data.action, pairs=pairs[val_idx], label=label[val_idx], mask=data.mask)
        held_out = clf.accuracy(val)
        train = PreferenceDataset(data.obs, data.action, pairs=pairs[train_idx], label=label[train_idx], mask=data.mask)
        train_acc = clf.accuracy(train)
    else:
        train_acc = clf.accuracy(data)
    if refit and n_val:
        clf.net, train_loss = fit_on(np.arange(pairs.shape[0]))
    clf.held_out_accuracy = held_out
    clf.info = {
        "kind": kind,
        "reduce": reduce,
        "interactions": interactions,
        "seed": seed,
        "val_fraction": val_fraction,
        "n_labels": int(pairs.shape[0]),
        "n_held_out": int(n_val),
        "held_out_segments": int(n_segments_held_out),
        "held_out_accuracy": held_out,
        "train_accuracy": train_acc,
        "train_loss": train_loss,
        "refit_on_all": bool(refit and n_val),
        "steps": steps,
        "lr": lr,
        "weight_decay": weight_decay,
    }
    return clf


def load_unlabeled(
    source: PreferenceDataset | str | os.PathLike | Mapping[str, Any],
) -> PreferenceDataset | dict[str, np.ndarray]:
    """The unlabeled data as a :class:`PreferenceDataset` of segments or flat trajectory arrays.

    An ``.npz`` with ``obs``/``action`` is a segment dataset (read without validation of preferences:
    it may hold neither pairs nor scores); one with ``observations``/``actions``, an ``.hdf5`` (D4RL
    layout or Minari's ``main_data.hdf5``), ``minari:<dataset_id>`` or a Minari dataset folder is flat.
    """
    if isinstance(source, PreferenceDataset):
        return source
    if isinstance(source, Mapping):
        if "observations" in source:
            return load_trajectories(source)[0]
        return _segments_from_arrays({k: np.asarray(v) for k, v in source.items()}, "unlabeled")
    name = str(source)
    if Path(name).suffix.lower() in (".hdf5", ".h5") or name.startswith(MINARI_PREFIX) or os.path.isdir(name):
        return load_trajectories(name)[0]
    if not os.path.isfile(name):
        raise FileNotFoundError(
            f"{name}: no such unlabeled data file or folder (a local Minari dataset is given as minari:<dataset_id>)"
        )
    keys = set(npz_fields(name, "unlabeled data"))
    if "observations" in keys:
        return load_trajectories(name)[0]
    if "obs" in keys and ({"pairs", "score"} & keys):
        return PreferenceDataset.load(name)
    if "obs" in keys:
        arrays = read_npz(name, "unlabeled segments")
        return _segments_from_arrays({k: v for k, v in arrays.items() if k != "metadata"}, name)
    raise DatasetError(
        f"{name}: field 'observations': expected flat trajectories (observations, actions[, terminals, timeouts]) "
        f"or segments (obs, action); found keys {', '.join(sorted(keys))}"
    )


#: metadata of the source that describes its labels, not its segments (replaced by the relabelling's)
_SOURCE_LABEL_KEYS = (*LABEL_METADATA_KEYS, "relabel", "format_version")


def _segments_from_arrays(arrays: dict[str, np.ndarray], source: str) -> PreferenceDataset:
    for key in ("obs", "action"):
        if key not in arrays:
            raise DatasetError(f"{source}: field '{key}': required for segments (found: {', '.join(sorted(arrays))})")
        if np.ndim(arrays[key]) < 2:
            raise DatasetError(f"{source}: field '{key}': expected shape (N, L, ...), found {np.shape(arrays[key])}")
    n = arrays["obs"].shape[0]
    # every per-segment field the file has (behaviour_log_prob for PPL, states for clips), not the file's pairs or scores
    kept: dict[str, Any] = {k: arrays[k] for k in SEGMENT_FIELDS if k in arrays and k not in ("obs", "action")}
    # no preferences yet: a dummy score (dropped again by relabel) satisfies the dataset's validation
    return PreferenceDataset(arrays["obs"], arrays["action"], score=np.zeros(n, np.float32), source=source, **kept)


def relabel(
    classifier: SegmentClassifier,
    unlabeled: PreferenceDataset | str | os.PathLike | Mapping[str, Any],
    n_pairs: int,
    segment_length: int | None = None,
    hard: bool = True,
    seed: int = 0,
    n_segments: int | None = None,
    metadata: Mapping[str, Any] | None = None,
) -> PreferenceDataset:
    """Sample segment pairs from unlabeled data and label them with a fitted classifier.

    Segments come from a :class:`PreferenceDataset` (its segments, as they are) or from flat
    trajectories (``observations``, ``actions`` and optional ``terminals``/``timeouts``/``episode_starts``
    marking episodes): windows of ``segment_length`` steps inside one episode, drawn without
    replacement. Pairs are drawn among the segments (never a segment with itself).

    :param classifier: from :func:`fit_segment_classifier`
    :param unlabeled: segments or flat trajectories (object, mapping, or ``.npz``/``.hdf5`` path)
    :param n_pairs: pairs to label
    :param segment_length: window length for flat trajectories (required there); for segments, must
        be None or equal to their length
    :param hard: hard labels (1/0, exactly equal scores 0.5) or soft ``P(second wins)``
    :param seed: seed of the sampling
    :param n_segments: segments to cut/use (default: ``min(available, 2 * n_pairs)``)
    :param metadata: extra metadata (e.g. ``env_id``) for the result
    """
    if isinstance(n_pairs, bool) or not isinstance(n_pairs, (int, np.integer)) or n_pairs < 1:
        raise ValueError(f"n_pairs must be an integer >= 1, got {n_pairs!r}")
    need, limit = 40 * int(n_pairs), max_array_bytes()  # the pair indices, their draws and the labels
    if need > limit:
        raise ValueError(
            f"n_pairs={n_pairs:,} needs about {need:,} bytes for the pairs and labels alone, above the limit of "
            f"{limit:,} bytes (${MAX_ARRAY_BYTES_ENV})"
        )
    rng = np.random.default_rng(seed)
    src = load_unlabeled(unlabeled)
    kw: dict[str, Any] = {}
    if isinstance(src, PreferenceDataset):
        if segment_length is not None and segment_length != src.segment_length:
            raise DatasetError(
                f"{src.source or 'unlabeled'}: field 'obs': segments have length {src.segment_length}, "
                f"but segment_length={segment_length} was asked"
            )
        n_avail = len(src)
        n_seg = min(n_avail, 2 * n_pairs) if n_segments is None else min(n_segments, n_avail)
        idx = np.sort(rng.choice(n_avail, size=n_seg, replace=False))
        # subset() keeps every per-segment field and the per-segment metadata (episode, start) in step
        segments = src.replace(pairs=None, label=None, score=np.zeros(n_avail, np.float32)).subset(idx)
        kw = {k: getattr(segments, k) for k in SEGMENT_FIELDS if getattr(segments, k) is not None}
        inherited = {k: v for k, v in segments.metadata.items() if k not in _SOURCE_LABEL_KEYS}
        seg_len = src.segment_length
        origin = "segments"
    else:
        if segment_length is None:
            raise ValueError("segment_length is required to cut windows from flat trajectories")
        starts = valid_window_starts(src, segment_length)
        if starts.size < 2:
            raise DatasetError(
                f"unlabeled: field 'observations': fewer than 2 windows of {segment_length} steps fit inside episodes"
            )
        n_seg = min(starts.size, 2 * n_pairs) if n_segments is None else min(n_segments, starts.size)
        chosen = np.sort(rng.choice(starts, size=n_seg, replace=False))
        kw = cut_windows(src, chosen, segment_length)
        inherited = {"segments": window_provenance(src, chosen)}  # split() keeps an episode's windows on one side
        seg_len = segment_length
        origin = "trajectories"
    if n_seg < 2:
        raise DatasetError("unlabeled: field 'obs': at least 2 segments are needed to make pairs")
    first = rng.integers(n_seg, size=n_pairs)
    second = (first + rng.integers(1, n_seg, size=n_pairs)) % n_seg  # never the same segment
    pairs = np.stack([first, second], axis=1).astype(np.int64)
    r = classifier.segment_scores(kw["obs"], kw["action"], kw.get("mask"))
    diff = r[pairs[:, 1]] - r[pairs[:, 0]]
    if hard:
        label = 0.5 * (np.sign(diff) + 1.0)
    else:
        label = 1.0 / (1.0 + np.exp(-diff))
    meta = {**inherited, **(metadata or {})}
    meta["relabel"] = {
        "classifier": classifier.info,
        "held_out_accuracy": classifier.held_out_accuracy,
        "hard": hard,
        "seed": seed,
        "n_pairs": int(n_pairs),
        "n_segments": int(n_seg),
        "segment_length": int(seg_len),
        "from": origin,
    }
    meta.setdefault("teacher", f"relabel-{classifier.kind}")
    meta.setdefault("segment_length", int(seg_len))
    return PreferenceDataset(pairs=pairs, label=label.astype(np.float32), metadata=meta, **kw)


#: the keyword arguments ``relabel_pool`` takes (``CPL(relabel={...})`` passes them on, checked by name)
RELABEL_POOL_KEYS = ("n_pairs", "min_confidence", "kind", "val_fraction", "seed", "interactions", "steps")


def relabel_pool(
    data: PreferenceDataset,
    n_pairs: int | None = None,
    min_confidence: float = 0.6,
    kind: str = "logistic",
    val_fraction: float = 0.2,
    seed: int = 0,
    interactions: bool | str = True,
    steps: int = 500,
) -> tuple[PreferenceDataset, dict[str, Any]]:
    """A few labelled pairs plus the whole pool of segments -> many labelled pairs (the CPL paper's recipe for few
    human labels): fit a segment classifier on the dataset's labelled pairs (:func:`fit_segment_classifier`), draw
    ``n_pairs`` random pairs among *all* its segments (labelled or not: the pool), label each by the classifier and
    keep those it is sure of, ``max(p, 1 - p) >= min_confidence`` with ``p = P(second wins)``. The result holds the
    person's pairs first, then the kept relabelled ones (hard labels), on the same segments.

    :param data: segments (the pool) with a few labelled ``pairs``
    :param n_pairs: relabelled pairs to draw (default: one per segment, at least 10 per labelled pair)
    :param min_confidence: in [0.5, 1): the classifier's confidence a relabelled pair needs to be kept (0.5: all)
    :param kind: the classifier, ``logistic`` or ``mlp``
    :param val_fraction: labelled pairs held out (by segment) to measure the classifier's agreement with the person
    :param seed: seed of the classifier and of the pairs drawn
    :param interactions: the classifier's feature products (see :func:`segment_features`)
    :param steps: the classifier's full-batch Adam steps
    :return: the dataset and a summary (``held_out_accuracy``, ``n_labelled``, ``n_drawn``, ``n_kept``, ...)
    """
    if data.pairs is None or data.label is None or data.num_pairs < 2:
        raise DatasetError(f"{data.source or 'dataset'}: field 'pairs': relabeling needs at least 2 labelled pairs")
    if not (isinstance(min_confidence, (int, float)) and 0.5 <= min_confidence < 1.0):
        raise ValueError(f"min_confidence must lie in [0.5, 1), got {min_confidence!r}")
    n = len(data)
    if n_pairs is None:
        n_pairs = max(n, 10 * data.num_pairs)
    if isinstance(n_pairs, bool) or not isinstance(n_pairs, (int, np.integer)) or n_pairs < 1:
        raise ValueError(f"n_pairs must be an integer >= 1, got {n_pairs!r}")
    clf = fit_segment_classifier(data, kind=kind, val_fraction=val_fraction, seed=seed, interactions=interactions, steps=steps)
    rng = np.random.default_rng(seed)
    first = rng.integers(n, size=int(n_pairs))
    second = (first + rng.integers(1, n, size=int(n_pairs))) % n  # never a segment with itself
    r = clf.segment_scores(data.obs, data.action, data.mask)
    p = 1.0 / (1.0 + np.exp(-(r[second] - r[first])))
    keep = np.maximum(p, 1.0 - p) >= min_confidence
    new_pairs = np.stack([first[keep], second[keep]], axis=1).astype(np.int64)
    new_label = (p[keep] > 0.5).astype(np.float32)
    summary = {
        "held_out_accuracy": clf.held_out_accuracy,
        "n_labelled": int(data.num_pairs),
        "n_drawn": int(n_pairs),
        "n_kept": int(keep.sum()),
        "min_confidence": float(min_confidence),
        "classifier": clf.info,
    }
    metadata = {**data.metadata, "relabel_pool": summary}
    out = data.replace(
        pairs=np.concatenate([data.pairs, new_pairs]),
        label=np.concatenate([np.asarray(data.label, np.float32), new_label]),
        metadata=metadata,
    )
    return out, summary
