"""The loop's human teacher: queries into the label store, a scripted labeler answers, the round finishes."""

from __future__ import annotations

import json
import threading
import time
import urllib.request

import numpy as np
import pytest

from sb3_cpl import PreferenceDataset

store_mod = pytest.importorskip("sb3_cpl.label.store")

from sb3_cpl.loop import HumanTeacher, IterativeCPL  # noqa: E402

ENV = "PointGoal-v0"
TINY = dict(
    queries=10, steps=30, episodes=20, eval_episodes=5, cpl_kwargs={"policy_kwargs": {"net_arch": [16]}, "batch_size": 8}
)

# the scripted labeler's answer to query id q (the loop maps right -> 1, left -> 0, equal -> 0.5, skip -> dropped)
ANSWERS = ("right", "left", "equal", "skip")
EXPECTED = {"right": 1.0, "left": 0.0, "equal": 0.5}


def _answer(query_id: int) -> str:
    return ANSWERS[query_id % 4]


def _store_labeler(path, stop: threading.Event, delay: float = 0.01) -> None:
    """A labeler working through the store's own API (another connection, as a second process would)."""
    store = store_mod.LabelStore(path)
    try:
        while not stop.is_set():
            q = store.next_query("scripted")
            if q is None:
                time.sleep(delay)
                continue
            store.add_label(q["query_id"], _answer(q["query_id"]), "scripted", response_ms=5.0)
    finally:
        store.close()


def _check_round(out, k: int) -> None:
    rdir = out / f"round-{k:03d}"
    asked = json.loads((rdir / "human_queries.json").read_text())
    with np.load(rdir / "labels.npz") as f:
        pairs, label = f["pairs"], f["label"]
    kept = [(qid, p) for qid, p in zip(asked["query_ids"], asked["pairs"]) if _answer(qid) != "skip"]
    assert pairs.tolist() == [p for _, p in kept]
    np.testing.assert_array_equal(label, [EXPECTED[_answer(qid)] for qid, _ in kept])
    assert asked["batch"] == f"round-{k}"
    # the shown file holds the pairs' segments; the store's pairs index it
    shown = PreferenceDataset.load(asked["data_path"])
    assert len(shown) == len(np.unique(asked["pairs"]))


def test_human_rounds_with_a_scripted_labeler_on_the_store(tmp_path):
    db = tmp_path / "labels.db"
    stop = threading.Event()
    worker = threading.Thread(target=_store_labeler, args=(str(db), stop), daemon=True)
    worker.start()
    try:
        loop = IterativeCPL(ENV, tmp_path / "run", teacher="human", store=str(db), poll_interval=0.05, timeout=60,
                            workers=1, verbose=0, print_fn=lambda *_: None, **TINY)  # fmt: skip
        hist = loop.run(2)
    finally:
        stop.set()
        worker.join(10)
    n_kept = []
    for k in (0, 1):
        _check_round(tmp_path / "run", k)
        with np.load(tmp_path / "run" / f"round-{k:03d}" / "labels.npz") as f:
            n_kept.append(len(f["label"]))
    assert [e["labels"] for e in hist] == [n_kept[0], n_kept[0] + n_kept[1]]
    assert 0 < n_kept[0] < 10  # skips are dropped
    with store_mod.LabelStore(str(db)) as store:
        assert store.progress(batch="round-0")["total"] == 10 and store.progress(batch="round-1")["remaining"] == 0


def test_human_teacher_times_out_and_a_rerun_waits_for_the_same_queries(tmp_path):
    db = tmp_path / "labels.db"
    kw = dict(teacher="human", store=str(db), poll_interval=0.02, workers=1, verbose=0, print_fn=lambda *_: None)
    loop = IterativeCPL(ENV, tmp_path / "run", timeout=0.2, **kw, **TINY)
    with pytest.raises(TimeoutError, match="10 of 10 queries unanswered"):
        loop.run(1)
    stop = threading.Event()
    worker = threading.Thread(target=_store_labeler, args=(str(db), stop), daemon=True)
    worker.start()
    try:
        IterativeCPL(ENV, tmp_path / "run", timeout=60, **kw, **TINY).run(1)
    finally:
        stop.set()
        worker.join(10)
    with store_mod.LabelStore(str(db)) as store:
        assert store.progress(batch="round-0")["total"] == 10, "the rerun did not add the queries again"
    _check_round(tmp_path / "run", 0)


def test_several_answers_to_one_query_are_averaged(tmp_path):
    class TwoLabelers:  # the store's labels() rows for one query answered twice, another skipped
        def add_queries(self, data_path, pairs, batch):
            return [7, 8]

        def progress(self, batch):
            return {"labelled": 1, "skipped": 1, "total": 2, "remaining": 0}

        def labels(self, batch):
            return [
                {"query_id": 7, "choice": "right"},
                {"query_id": 7, "choice": "equal"},
                {"query_id": 8, "choice": "skip"},
            ]

    pool = PreferenceDataset(np.zeros((3, 2, 4), np.float32), np.zeros((3, 2, 2), np.float32), score=np.zeros(3))
    pairs, label = HumanTeacher(TwoLabelers(), print_fn=lambda *_: None).label(
        pool, np.array([[0, 1], [2, 0]]), np.random.default_rng(0), 0, tmp_path
    )
    assert pairs.tolist() == [[0, 1]] and label.tolist() == [0.75]


def _http_labeler(url: str, stop: threading.Event) -> None:
    """A labeler posting to the label server's JSON API."""
    while not stop.is_set():
        with urllib.request.urlopen(f"{url}/api/next", timeout=10) as r:
            if r.status == 204:
                time.sleep(0.02)
                continue
            q = json.loads(r.read())
        body = json.dumps({"query_id": q["query_id"], "choice": _answer(int(q["query_id"]))}).encode()
        req = urllib.request.Request(f"{url}/api/label", data=body, headers={"Content-Type": "application/json"})
        urllib.request.urlopen(req, timeout=10).close()


def test_human_round_with_a_labeler_posting_to_the_label_api(tmp_path):
    server = pytest.importorskip("sb3_cpl.label.server")
    db = tmp_path / "labels.db"
    store = store_mod.LabelStore(str(db))
    handle = server.serve_in_thread(store)
    stop = threading.Event()
    worker = threading.Thread(target=_http_labeler, args=(handle.url, stop), daemon=True)
    worker.start()
    try:
        loop = IterativeCPL(ENV, tmp_path / "run", teacher="human", store=store, poll_interval=0.05, timeout=60,
                            workers=1, verbose=0, print_fn=lambda *_: None, **TINY)  # fmt: skip
        loop.run(1)
    finally:
        stop.set()
        worker.join(10)
        handle.stop()
        store.close()
    _check_round(tmp_path / "run", 0)
