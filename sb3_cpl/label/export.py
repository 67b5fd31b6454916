"""Labels of a store -> a :class:`~sb3_cpl.data.dataset.PreferenceDataset` (``sb3-cpl label export``).

``right`` (the pair's second segment preferred) -> label 1.0, ``left`` -> 0.0, ``equal`` -> 0.5; skips are dropped.
With several labels per query (``--overlap k``) the exported label is their mean (a soft label: the fraction of
labelers who preferred the second segment, ties counting half) and the metadata reports the agreement.
The data file's teacher ``score`` is dropped: the preferences of the export are the people's.
"""

from __future__ import annotations

import os
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa

from sb3_cpl.data.dataset import LABEL_METADATA_KEYS, DatasetError, PreferenceDataset
from sb3_cpl.label.store import LabelStore, sqlite_file, store_url

CHOICE_LABEL = {"left": 0.0, "right": 1.0, "equal": 0.5}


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
    store: LabelStore, data: PreferenceDataset | str | os.PathLike, batch: str | None = None
) -> PreferenceDataset:
    """The store's labels on one data file as a dataset (every segment kept, one pair per labelled query).

    :param store: the label store
    :param data: the segments file the queries refer to (or the loaded dataset, whose ``source`` names the file)
    :param batch: only labels of this batch (None: all)
    :raises NoLabelsError: when no label (other than skips) refers to the file (a :class:`DatasetError`)
    """
    if isinstance(data, PreferenceDataset):
        if data.source is None:
            raise ValueError("the dataset has no source path, so its labels cannot be looked up in the store")
        path, dataset = data.source, data
        store.check_data(path)
    else:
        from sb3_cpl.common.provenance import arrays_digest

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
        if r["choice"] == "skip":
            continue
        by_query[r["query_id"]].append(CHOICE_LABEL[r["choice"]])
        pair_of[r["query_id"]] = (r["first"], r["second"])
    if not by_query:
        where = store.url if batch is None else f"{store.url} (batch {batch!r})"
        known = ", ".join(store.data_paths()) or "none"
        raise NoLabelsError(f"{where}: no labels (other than skips) on {path}: nothing to export (data files: {known})")
    qids = sorted(by_query)
    pairs = np.array([pair_of[q] for q in qids], dtype=np.int64)
    if pairs.max() >= len(dataset):
        raise DatasetError(f"{path}: the store's pairs index segment {int(pairs.max())} but the file has {len(dataset)}")
    label = np.array([np.mean(by_query[q]) for q in qids], dtype=np.float32)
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
        # whenever a query has several labels (the overlap setting may have changed since they were given)
        "agreement": agreement([by_query[q] for q in qids]) if any(len(v) > 1 for v in by_query.values()) else None,
        "median_response_ms": _median([r["response_ms"] for r in rows if r["response_ms"] is not None]),
    }
    return dataset.replace(pairs=pairs, label=label, score=None, metadata=metadata, source=None)


def _median(values: list[float]) -> float | None:
    return float(np.median(values)) if values else None


def export_labels(
    store: LabelStore | str | os.PathLike,
    data: str | os.PathLike,
    out: str | os.PathLike,
    force: bool = False,
    batch: str | None = None,
) -> PreferenceDataset:
    """Write the labels of a data file as a PreferenceDataset ``.npz`` (atomically).

    :param store: the store or its path / URL
    :param data: the segments file
    :param out: the output ``.npz``
    :param force: overwrite ``out`` when it exists
    :param batch: only labels of this batch (None: all)
    :raises FileExistsError: when ``out`` exists and ``force`` is False
    """
    final = Path(out)
    if final.suffix != ".npz":
        final = final.with_name(final.name + ".npz")
    if final.exists() and not force:
        raise FileExistsError(f"{final} exists; pass --force to overwrite it")
    if final.resolve() == Path(data).resolve():
        raise ValueError(f"--out {final} is the segments file the queries refer to: write the labels to another file")
    if not isinstance(store, LabelStore):
        url = store_url(store)
        file = sqlite_file(url)
        if file is not None and not file.is_file():
            raise FileNotFoundError(f"no label store {file} (export reads an existing store)")
    own = not isinstance(store, LabelStore)
    st = LabelStore(store) if not isinstance(store, LabelStore) else store
    try:
        dataset = labels_to_dataset(st, data, batch=batch)
    finally:
        if own:
            st.close()
    dataset.save(final)
    dataset.source = str(final)
    return dataset
