"""Labels of a store -> a :class:`~sb3_cpl.data.dataset.PreferenceDataset` (``sb3-cpl label export``).

``right`` (the pair's second segment preferred) -> label 1.0, ``left`` -> 0.0, ``equal`` -> 0.5; skips are dropped.
With several labels per query (``--overlap k``) the metadata reports the agreement and ``combine`` makes one label
of them: ``mean`` (a soft label: the fraction of labelers who preferred the second segment, ties counting half; one
``left`` and one ``right`` give 0.5, as an ``equal`` does), ``majority`` (the most frequent label; a query with a tie
for it is dropped) or ``unanimous`` (a query whose labelers disagree is dropped).
The data file's teacher ``score`` is dropped: the preferences of the export are the people's.
:func:`write_raw_labels` writes every label as it was given (labeler, choice, time, response time) as a CSV table.

Ratings (the second kind of feedback, ``sb3-cpl label serve --feedback rating``: one clip, a score 1-5) become the
same dataset of preferences (:func:`ratings_to_dataset`, ``export --feedback rating``) by :data:`RATING_RULE`: a
segment's score is the mean of its ratings (skips dropped); every two rated segments ``i < j`` whose scores differ
(by at least ``min_gap``) give the pair ``(i, j)`` with label 1.0 when ``j`` scored higher, 0.0 when ``i`` did;
equal scores (ties) give no pair. E.g. scores ``{0: 4, 1: 2, 2: 4, 3: 5}`` give ``(0, 1) -> 0, (0, 3) -> 1,
(1, 2) -> 1, (1, 3) -> 1, (2, 3) -> 1`` and skip the tie ``(0, 2)``. Ratings help where a clip can be judged on its
own (a task with a clear notion of progress: how far the drawer opened) and many segments must be labelled quickly:
N ratings give up to N(N-1)/2 pairs; comparisons stay the better signal where quality is only visible side by side,
and labelers' scales differ (a mean over several labelers, ``--overlap``, evens that out).
"""

from __future__ import annotations

import contextlib
import csv
import os
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa

from sb3_cpl.data.dataset import LABEL_METADATA_KEYS, DatasetError, PreferenceDataset
from sb3_cpl.label.store import SCORES, LabelStore, choice_label, sqlite_file, store_url

COMBINE = ("mean", "majority", "unanimous")
FEEDBACK = ("comparison", "rating")  # the kinds of feedback a store holds
RAW_COLUMNS = (
    "label_id", "query_id", "batch", "data_path", "first", "second", "labeler", "choice", "label", "created_utc",
    "created", "response_ms",
)  # fmt: skip


def combine_labels(values: list[float], combine: str = "mean") -> float | None:
    """One label from a query's labels (0, 0.5 or 1).

    :param values: the query's labels, one per labeler (at least one)
    :param combine: ``mean``, ``majority`` (the most frequent; None on a tie for it) or ``unanimous`` (None when they
        differ)
    :return: the label, or None when the query is dropped
    :raises ValueError: an unknown ``combine``
    """
    if combine == "mean":
        return float(np.mean(values))
    counts = Counter(values).most_common()
    if combine == "majority":
        return None if len(counts) > 1 and counts[1][1] == counts[0][1] else float(counts[0][0])
    if combine == "unanimous":
        return float(counts[0][0]) if len(counts) == 1 else None
    raise ValueError(f"combine must be one of {', '.join(COMBINE)}, got {combine!r}")


def agreement(values_per_query: list[list[float]]) -> dict[str, Any]:
    """Agreement between labelers over the queries with two or more (non-skip) labels.

    :param values_per_query: each query's labels (0, 0.5 or 1)
    :return: ``{"queries": n, "unanimous": fraction of those queries whose labels are all equal, "pairwise": fraction
        of labeler pairs on the same query who gave the same label}`` (None fractions when n = 0)
    """
    multi = [v for v in values_per_query if len(v) >= 2]
    if not multi:
        return {"queries": 0, "unanimous": None, "pairwise": None}
    unanimous = float(np.mean([len(set(v)) == 1 for v in multi]))
    same = total = 0
    for v in multi:
        for i in range(len(v)):
            for j in range(i + 1, len(v)):
                same += v[i] == v[j]
                total += 1
    return {"queries": len(multi), "unanimous": unanimous, "pairwise": same / total}


class NoLabelsError(DatasetError):
    """No label (other than skips) refers to the data file yet."""


def _load_checked(store: LabelStore, data: PreferenceDataset | str | os.PathLike) -> tuple[str, PreferenceDataset]:
    """The path and the dataset of a segments file, checked against the arrays digest the store keeps for it."""
    if isinstance(data, PreferenceDataset):
        if data.source is None:
            raise ValueError("the dataset has no source path, so its labels cannot be looked up in the store")
        path, dataset = data.source, data
        store.check_data(path)
    else:
        from sb3_cpl.io.provenance import arrays_digest

        # the digest is taken before and after the load, so that the segments exported are the ones it vouches for
        path = os.fspath(data)
        try:
            before: str | None = arrays_digest(data)
        except (OSError, ValueError):  # missing or not an .npz: the load names the problem
            before = None
        dataset = PreferenceDataset.load(data)
        after = arrays_digest(data)
        if after != before:
            raise DatasetError(f"{path} changed while it was read (arrays digest {before}, then {after}): export again")
        store.check_data(path, digest=before)
    return path, dataset


def labels_to_dataset(
    store: LabelStore, data: PreferenceDataset | str | os.PathLike, batch: str | None = None, combine: str = "mean"
) -> PreferenceDataset:
    """The store's labels on one data file as a dataset (every segment kept, one pair per labelled query).

    :param store: the label store
    :param data: the segments file the queries refer to (or the loaded dataset, whose ``source`` names the file)
    :param batch: only labels of this batch (None: all)
    :param combine: how several labels of one query become one: ``mean``, ``majority`` or ``unanimous`` (see the
        module docstring)
    :raises NoLabelsError: when no label (other than skips) refers to the file, or ``combine`` dropped every query
        (a :class:`DatasetError`)
    """
    if combine not in COMBINE:
        raise ValueError(f"combine must be one of {', '.join(COMBINE)}, got {combine!r}")
    path, dataset = _load_checked(store, data)
    rows = store.labels(batch=batch, data_path=path)
    by_query: dict[int, list[float]] = defaultdict(list)
    pair_of: dict[int, tuple[int, int]] = {}
    counts: Counter[str] = Counter()
    for r in rows:
        counts[r["choice"]] += 1
        answer = choice_label(r["choice"])
        if answer is None:
            continue
        by_query[r["query_id"]].append(answer)
        pair_of[r["query_id"]] = (r["first"], r["second"])
    if not by_query:
        where = store.url if batch is None else f"{store.url} (batch {batch!r})"
        known = ", ".join(store.data_paths()) or "none"
        raise NoLabelsError(f"{where}: no labels (other than skips) on {path}: nothing to export (data files: {known})")
    combined = {q: combine_labels(by_query[q], combine) for q in sorted(by_query)}
    qids = [q for q, value in combined.items() if value is not None]
    dropped = len(combined) - len(qids)
    if not qids:
        raise NoLabelsError(
            f"{path}: combine={combine!r} dropped every one of the {dropped} labelled queries (their labelers "
            "disagree): nothing to export; --combine mean keeps them"
        )
    pairs = np.array([pair_of[q] for q in qids], dtype=np.int64)
    if pairs.max() >= len(dataset):
        raise DatasetError(f"{path}: the store's pairs index segment {int(pairs.max())} but the file has {len(dataset)}")
    label = np.array([combined[q] for q in qids], dtype=np.float32)
    metadata = {k: v for k, v in dataset.metadata.items() if k not in LABEL_METADATA_KEYS and k != "format_version"}
    metadata["teacher"] = "human"
    metadata["labels"] = {
        "convention": "label = P(segment pairs[:, 1] preferred); 1 = second (right) wins, 0.5 = equal",
        "source": "sb3_cpl.label",
        "store": sa.engine.make_url(store.url).render_as_string(hide_password=True),
        "data": str(Path(path).resolve()),
        "batch": batch,
        "labelers": sorted({r["labeler"] for r in rows}),
        "overlap": store.overlap,
        "max_labels_per_query": max(len(v) for v in by_query.values()),
        "counts": {"queries": len(qids), **{c: counts.get(c, 0) for c in ("left", "right", "equal", "skip")}},
        "combine": combine,
        "dropped_queries": dropped,  # by combine: their labelers disagree
        # whenever a query has several labels (the overlap setting may have changed since they were given); over
        # every labelled query, the dropped ones too
        "agreement": agreement(list(by_query.values())) if any(len(v) > 1 for v in by_query.values()) else None,
        "median_response_ms": _median([r["response_ms"] for r in rows if r["response_ms"] is not None]),
    }
    return dataset.replace(pairs=pairs, label=label, score=None, metadata=metadata, source=None)


def _median(values: list[float]) -> float | None:
    return float(np.median(values)) if values else None


def write_raw_labels(
    store: LabelStore, out: str | os.PathLike, batch: str | None = None, data_path: str | os.PathLike | None = None
) -> int:
    """Write every label as it was given, skips included, one row each (oldest first), as a CSV table (atomically).

    Columns: :data:`RAW_COLUMNS` (``label``: 0, 0.5 or 1 as exported, empty for a skip; ``created_utc``: ISO 8601;
    ``created``: unix seconds; ``response_ms``: empty when the page sent none).

    :param store: the label store
    :param out: the ``.csv`` file
    :param batch: only labels of this batch (None: all)
    :param data_path: only labels of queries on this data file (None: all)
    :return: the number of rows
    """
    rows = store.labels(batch=batch, data_path=data_path)
    table = []
    for r in rows:
        label = choice_label(r["choice"])
        table.append(
            {
                **{k: r[k] for k in ("label_id", "query_id", "batch", "data_path", "first", "second")},
                **{"labeler": r["labeler"], "choice": r["choice"], "label": "" if label is None else label},
                **_when(r),
            }
        )
    _write_csv(out, RAW_COLUMNS, table)
    return len(rows)


#: how ratings become preferences (recorded in the export's metadata)
RATING_RULE = (
    "a segment's score is the mean of its 1-5 ratings (skips dropped); every two rated segments i < j whose scores "
    "differ by at least min_gap give the pair (i, j), label 1.0 when j scored higher, 0.0 when i did; equal scores "
    "(ties) give no pair"
)


def ratings_to_pairs(
    scores: dict[int, float], min_gap: float = 0.0, max_pairs: int | None = None, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, int]:
    """Preferences from per-segment scores by :data:`RATING_RULE`.

    :param scores: segment index -> its score (the mean of its ratings)
    :param min_gap: only pairs whose scores differ by at least this (0: any difference; ties are always skipped)
    :param max_pairs: keep this many of the pairs, drawn at random (None: all)
    :param seed: seed of that draw
    :return: ``(pairs (M, 2) with pairs[:, 0] < pairs[:, 1], label (M,) 1.0 when the second scored higher, ties)``,
        ``ties`` the number of pairs skipped for equal scores
    :raises ValueError: a negative or non-finite ``min_gap``, ``max_pairs < 1``
    """
    if not (np.isfinite(min_gap) and min_gap >= 0):
        raise ValueError(f"min_gap must be a finite number >= 0, got {min_gap!r}")
    if max_pairs is not None and int(max_pairs) < 1:
        raise ValueError(f"max_pairs must be >= 1 (or None for all), got {max_pairs!r}")
    index = np.array(sorted(scores), dtype=np.int64)
    value = np.array([scores[int(k)] for k in index], dtype=np.float64)
    i, j = np.triu_indices(len(index), k=1)
    diff = value[j] - value[i]
    tie = diff == 0
    keep = ~tie & (np.abs(diff) >= min_gap)
    pairs = np.stack([index[i[keep]], index[j[keep]]], axis=1).astype(np.int64)
    label = (diff[keep] > 0).astype(np.float32)
    if max_pairs is not None and len(pairs) > int(max_pairs):
        pick = np.sort(np.random.default_rng(seed).choice(len(pairs), size=int(max_pairs), replace=False))
        pairs, label = pairs[pick], label[pick]
    return pairs.reshape(-1, 2), label, int(tie.sum())


def ratings_to_dataset(
    store: LabelStore,
    data: PreferenceDataset | str | os.PathLike,
    batch: str | None = None,
    min_gap: float = 0.0,
    max_pairs: int | None = None,
    seed: int = 0,
) -> PreferenceDataset:
    """The store's ratings of one data file's segments as a dataset of preferences (:data:`RATING_RULE`), in the
    format :func:`labels_to_dataset` writes (every segment kept; label = P(the second segment preferred)).

    :param store: the label store
    :param data: the segments file that was rated (or the loaded dataset, whose ``source`` names the file)
    :param batch: only ratings of this batch (None: all)
    :param min_gap: only pairs whose scores differ by at least this (0: any difference)
    :param max_pairs: keep this many pairs, drawn at random (None: all, up to N(N-1)/2 for N rated segments)
    :param seed: seed of that draw
    :raises NoLabelsError: no rating (other than skips) of the file, or no two rated segments with different scores
    """
    path, dataset = _load_checked(store, data)
    rows = store.ratings(batch=batch, data_path=path)
    given: dict[int, list[int]] = defaultdict(list)
    for r in rows:
        if r["score"] is not None:
            given[r["segment"]].append(r["score"])
    if not given:
        where = store.url if batch is None else f"{store.url} (batch {batch!r})"
        raise NoLabelsError(f"{where}: no ratings (other than skips) of {path}: nothing to export")
    if max(given) >= len(dataset):
        raise DatasetError(f"{path}: the store's ratings name segment {max(given)} but the file has {len(dataset)}")
    scores = {k: float(np.mean(v)) for k, v in given.items()}
    pairs, label, ties = ratings_to_pairs(scores, min_gap=min_gap, max_pairs=max_pairs, seed=seed)
    if not len(pairs):
        raise NoLabelsError(
            f"{path}: the {len(scores)} rated segments give no pair (every two have equal scores, or differ by less "
            f"than min_gap {min_gap}): nothing to export"
        )
    metadata = {k: v for k, v in dataset.metadata.items() if k not in LABEL_METADATA_KEYS and k != "format_version"}
    metadata["teacher"] = "human"
    metadata["labels"] = {
        "convention": "label = P(segment pairs[:, 1] preferred); 1 = second wins",
        "source": "sb3_cpl.label",
        "feedback": "rating",
        "rule": RATING_RULE,
        "min_gap": float(min_gap),
        "max_pairs": max_pairs,
        "store": sa.engine.make_url(store.url).render_as_string(hide_password=True),
        "data": str(Path(path).resolve()),
        "batch": batch,
        "labelers": sorted({r["labeler"] for r in rows}),
        "overlap": store.overlap,
        "counts": {
            "ratings": sum(len(v) for v in given.values()),
            "skips": sum(r["score"] is None for r in rows),
            "segments": len(scores),
            "pairs": len(pairs),
            "ties": ties,
            "scores": {str(k): sum(v.count(k) for v in given.values()) for k in SCORES},
        },
        "median_response_ms": _median([r["response_ms"] for r in rows if r["response_ms"] is not None]),
    }
    return dataset.replace(pairs=pairs, label=label, score=None, metadata=metadata, source=None)


RAW_RATING_COLUMNS = (
    "rating_id", "item_id", "batch", "data_path", "segment", "labeler", "score", "created_utc", "created", "response_ms",
)  # fmt: skip


def write_raw_ratings(
    store: LabelStore, out: str | os.PathLike, batch: str | None = None, data_path: str | os.PathLike | None = None
) -> int:
    """Write every rating as it was given, skips included (an empty ``score``), as a CSV table (atomically).

    :param store: the label store
    :param out: the ``.csv`` file
    :param batch: only ratings of this batch (None: all)
    :param data_path: only ratings of this data file's segments (None: all)
    :return: the number of rows
    """
    rows = store.ratings(batch=batch, data_path=data_path)
    table = [
        {
            **{k: r[k] for k in ("rating_id", "item_id", "batch", "data_path", "segment", "labeler")},
            "score": "" if r["score"] is None else r["score"],
            **_when(r),
        }
        for r in rows
    ]
    _write_csv(out, RAW_RATING_COLUMNS, table)
    return len(rows)


def _utc(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t)) + f".{int(t % 1 * 1000):03d}Z"


def _when(row: dict[str, Any]) -> dict[str, Any]:
    """The time columns of a raw table's row: ``created_utc`` (ISO 8601), ``created`` (unix seconds) and
    ``response_ms`` (empty when the page sent none)."""
    return {
        "created_utc": _utc(row["created"]),
        "created": f"{row['created']:.3f}",
        "response_ms": "" if row["response_ms"] is None else row["response_ms"],
    }


def _write_csv(out: str | os.PathLike, columns: tuple[str, ...], rows: list[dict[str, Any]]) -> None:
    final = Path(out)
    fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.", dir=final.parent or ".")
    try:
        with os.fdopen(fd, "w", newline="", encoding="utf-8") as f:
            writer = csv.DictWriter(f, fieldnames=columns)
            writer.writeheader()
            writer.writerows(rows)
        os.replace(tmp, final)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def export_labels(
    store: LabelStore | str | os.PathLike,
    data: str | os.PathLike,
    out: str | os.PathLike,
    force: bool = False,
    batch: str | None = None,
    combine: str = "mean",
    raw: str | os.PathLike | None = None,
    feedback: str = "comparison",
    min_gap: float = 0.0,
    max_pairs: int | None = None,
) -> PreferenceDataset:
    """Write the labels of a data file as a PreferenceDataset ``.npz`` (atomically).

    :param store: the store or its path / URL
    :param data: the segments file
    :param out: the output ``.npz``
    :param force: overwrite ``out`` (and ``raw``) when it exists
    :param batch: only labels of this batch (None: all)
    :param combine: how several labels of one query become one: ``mean``, ``majority`` or ``unanimous``
    :param raw: also write each label as given (labeler, choice, time, response time) to this ``.csv`` table
    :param feedback: ``comparison`` (the pairs' labels) or ``rating`` (the segments' 1-5 scores, turned into pairs by
        :data:`RATING_RULE`; ``combine`` does not apply, ``raw`` gets the ratings)
    :param min_gap: with ``rating``: only pairs whose scores differ by at least this
    :param max_pairs: with ``rating``: keep this many of the pairs, drawn at random (None: all)
    :raises FileExistsError: when ``out`` or ``raw`` exists and ``force`` is False
    """
    if feedback not in FEEDBACK:
        raise ValueError(f"feedback must be one of {', '.join(FEEDBACK)}, got {feedback!r}")
    final = Path(out)
    if final.suffix != ".npz":
        final = final.with_name(final.name + ".npz")
    if combine not in COMBINE:
        raise ValueError(f"combine must be one of {', '.join(COMBINE)}, got {combine!r}")
    for flag, path in (("--out", final),) if raw is None else (("--out", final), ("--raw", Path(raw))):
        if path.exists() and not force:
            raise FileExistsError(f"{path} exists; pass --force to overwrite it")
        if path.resolve() == Path(data).resolve():
            raise ValueError(f"{flag} {path} is the segments file the queries refer to: write the labels to another file")
    if raw is not None:
        if Path(raw).suffix.lower() != ".csv":
            raise ValueError(f"the raw labels table is written as CSV: name it *.csv, not {Path(raw).name}")
        if Path(raw).resolve() == final.resolve():
            raise ValueError(f"the raw labels table and the dataset would both be written to {final}")
    if not isinstance(store, LabelStore):
        url = store_url(store)
        file = sqlite_file(url)
        if file is not None and not file.is_file():
            raise FileNotFoundError(f"no label store {file} (export reads an existing store)")
    own = not isinstance(store, LabelStore)
    st = LabelStore(store) if not isinstance(store, LabelStore) else store
    try:
        if feedback == "rating":
            dataset = ratings_to_dataset(st, data, batch=batch, min_gap=min_gap, max_pairs=max_pairs)
        else:
            dataset = labels_to_dataset(st, data, batch=batch, combine=combine)
        dataset.save(final)
        if raw is not None:
            (write_raw_ratings if feedback == "rating" else write_raw_labels)(st, raw, batch=batch, data_path=data)
    finally:
        if own:
            st.close()
    dataset.source = str(final)
    return dataset
