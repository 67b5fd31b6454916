"""What the admin page shows (``GET /admin``, behind the admin token): progress per labeler, held leases,
agreement between labelers, labels per hour.

``sb3-cpl label serve --admin-token-file FILE`` (or ``$SB3_CPL_LABEL_ADMIN_TOKEN``) turns the page on; open
``/admin?admin_token=T`` once (a cookie keeps it) or send ``Authorization: Bearer T`` to ``/api/admin/...``.

Agreement (:func:`pairwise_agreement`): for every two labelers who both gave a non-skip label to the same query (an
*overlapping pair* of labels), they agree when they gave the same answer (``left``, ``right`` or ``equal``: an
``equal`` against a ``left`` is a disagreement). Reported per two labelers (overlapping queries, agreements, their
fraction) and overall (the fraction over every overlapping pair of labels on every query, as the export's
``agreement["pairwise"]``).

Labels per hour (:func:`labels_per_hour`): answers (skips included: they are a person's time too) counted by
clock hour (UTC) over the last ``hours`` hours; per labeler, the answers of the last hour and their *pace*, ``(n - 1)
/ (last - first)`` answers per hour between their first and last answer (None with fewer than two).
"""

from __future__ import annotations

import time
from collections import defaultdict
from itertools import combinations
from typing import Any

from sb3_cpl.label.store import LabelStore, choice_label


def pairwise_agreement(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Agreement between labelers on the queries several of them labelled (see the module docstring).

    :param rows: labels as :meth:`LabelStore.labels` returns them (skips are left out here)
    :return: ``{"overall": {"pairs", "agree", "fraction"}, "by_labelers": [{"labelers": [a, b], "queries",
        "agree", "fraction"}]}`` (``fraction`` None where nothing overlaps), ``by_labelers`` sorted by names
    """
    by_query: dict[int, dict[str, float]] = defaultdict(dict)
    for r in rows:
        value = choice_label(r["choice"])
        if value is not None:
            by_query[r["query_id"]][r["labeler"]] = value
    pairs: dict[tuple[str, str], list[int]] = defaultdict(lambda: [0, 0])  # (queries, agreements)
    for given in by_query.values():
        for a, b in combinations(sorted(given), 2):
            pairs[(a, b)][0] += 1
            pairs[(a, b)][1] += given[a] == given[b]
    total = sum(n for n, _ in pairs.values())
    agree = sum(k for _, k in pairs.values())
    return {
        "overall": {"pairs": total, "agree": agree, "fraction": agree / total if total else None},
        "by_labelers": [
            {"labelers": [a, b], "queries": n, "agree": k, "fraction": k / n} for (a, b), (n, k) in sorted(pairs.items())
        ],
    }


def labels_per_hour(rows: list[dict[str, Any]], now: float | None = None, hours: int = 24) -> dict[str, Any]:
    """Answers per clock hour and each labeler's recent count and pace (see the module docstring).

    :param rows: labels as :meth:`LabelStore.labels` returns them (skips included)
    :param now: unix time (default: now)
    :param hours: how many hours back the histogram goes
    :return: ``{"hours": [{"hour", "labels"}] (oldest first, ``hour`` its start in unix s, every hour of the
        window), "last_hour": n, "by_labeler": {name: {"last_hour", "pace_per_hour"}}}``
    """
    if int(hours) < 1:
        raise ValueError(f"hours must be >= 1, got {hours}")
    now = time.time() if now is None else float(now)
    top = int(now // 3600) * 3600
    start = top - 3600 * (int(hours) - 1)
    counts = dict.fromkeys(range(start, top + 1, 3600), 0)
    times: dict[str, list[float]] = defaultdict(list)
    for r in rows:
        hour = int(r["created"] // 3600) * 3600
        if hour in counts:
            counts[hour] += 1
        times[r["labeler"]].append(float(r["created"]))
    by_labeler = {}
    for name, ts in sorted(times.items()):
        span = max(ts) - min(ts)
        pace = (len(ts) - 1) / span * 3600 if len(ts) > 1 and span > 0 else None
        by_labeler[name] = {"last_hour": sum(now - 3600 < t <= now for t in ts), "pace_per_hour": pace}
    return {
        "hours": [{"hour": h, "labels": n} for h, n in counts.items()],
        "last_hour": sum(now - 3600 < float(r["created"]) <= now for r in rows),
        "by_labeler": by_labeler,
    }


def admin_summary(store: LabelStore, batch: str | None = None, now: float | None = None) -> dict[str, Any]:
    """Everything the admin page shows, as JSON.

    :param store: the label store
    :param batch: only this batch (None: all)
    :param now: unix time (default: now)
    :return: ``{"progress", "labelers": [{"labeler", "batch", "labels", "skips", "first", "last"}], "leases",
        "agreement", "rate", "data", "ratings"}`` (``progress`` as :meth:`LabelStore.progress`; ``data``: the data
        files; ``ratings``: the 1-5 ratings' ``progress``, ``labelers``, ``leases`` and ``data``; the agreement and
        the labels per hour are the comparisons')
    """
    rows = store.labels(batch=batch)
    return {
        "batch": batch,
        "now": time.time() if now is None else float(now),
        "overlap": store.overlap,
        "progress": store.progress(batch=batch, detail=True),
        "labelers": store.labeler_counts(batch=batch),
        "leases": store.leases(batch=batch),
        "agreement": pairwise_agreement(rows),
        "rate": labels_per_hour(rows, now=now),
        "data": store.data_paths(),
        "ratings": {  # the second kind of feedback (label serve --feedback rating): counts and leases only
            "progress": store.rating_progress(batch=batch),
            "labelers": store.rater_counts(batch=batch),
            "leases": store.rating_leases(batch=batch),
            "data": store.data_paths(ratings=True),
        },
    }
