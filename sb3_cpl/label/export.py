"""Labels of a store -> a :class:`~sb3_cpl.data.dataset.PreferenceDataset` (``sb3-cpl label export``).

``right`` (the pair's second segment preferred) -> label 1.0, ``left`` -> 0.0, ``equal`` -> 0.5; skips are dropped.
With several labels per query (``--overlap k``) the metadata reports the agreement and ``combine`` makes one label
of them: ``mean`` (a soft label: the fraction of labelers who preferred the second segment, ties counting half; one
``left`` and one ``right`` give 0.5, as an ``equal`` does), ``majority`` (the most frequent label; a query with a tie
for it is dropped) or ``unanimous`` (a query whose labelers disagree is dropped).
The data file's teacher ``score`` is dropped: the preferences of the export are the people's.
:func:`write_raw_labels` writes every label as it was given (labeler, choice, time, response time) as a CSV table.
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
from sb3_cpl.label.store import LabelStore, choice_label, sqlite_file, store_url

COMBINE = ("mean", "majority", "unanimous")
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
    final = Path(out)
    fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.", dir=final.parent or ".")
    try:
        with os.fdopen(fd, "w", newline="", encoding="utf-8") as f:
            writer = csv.DictWriter(f, fieldnames=RAW_COLUMNS)
            writer.writeheader()
            for r in rows:
                utc = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(r["created"])) + f".{int(r['created'] % 1 * 1000):03d}Z"
                label = choice_label(r["choice"])
                writer.writerow(
                    {
                        **{k: r[k] for k in ("label_id", "query_id", "batch", "data_path", "first", "second")},
                        **{"labeler": r["labeler"], "choice": r["choice"], "label": "" if label is None else label},
                        "created_utc": utc,
                        "created": f"{r['created']:.3f}",
                        "response_ms": "" if r["response_ms"] is None else r["response_ms"],
                    }
                )
        os.replace(tmp, final)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return len(rows)


def export_labels(
    store: LabelStore | str | os.PathLike,
    data: str | os.PathLike,
    out: str | os.PathLike,
    force: bool = False,
    batch: str | None = None,
    combine: str = "mean",
    raw: str | os.PathLike | None = None,
) -> PreferenceDataset:
    """Write the labels of a data file as a PreferenceDataset ``.npz`` (atomically).

    :param store: the store or its path / URL
    :param data: the segments file
    :param out: the output ``.npz``
    :param force: overwrite ``out`` (and ``raw``) when it exists
    :param batch: only labels of this batch (None: all)
    :param combine: how several labels of one query become one: ``mean``, ``majority`` or ``unanimous``
    :param raw: also write each label as given (labeler, choice, time, response time) to this ``.csv`` table
    :raises FileExistsError: when ``out`` or ``raw`` exists and ``force`` is False
    """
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
        dataset = labels_to_dataset(st, data, batch=batch, combine=combine)
        dataset.save(final)
        if raw is not None:
            write_raw_labels(st, raw, batch=batch, data_path=data)
    finally:
        if own:
            st.close()
    dataset.source = str(final)
    return dataset
