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
from sb3_cpl.loop.loop import NothingToTrainError  # noqa: E402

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
    # its per-segment metadata follows those segments (it held the whole pool's lists: episodes() refused the file)
    assert len(shown.metadata["segments"]["start"]) == len(shown) and shown.episodes() is not None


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


def _answer_when_asked(store, plan: dict[str, list[str]], n_queries: int, stop: threading.Event) -> None:
    """Labelers answering the store's queries in id order: ``plan[labeler][i]`` is the answer to the i-th query."""
    while not stop.is_set() and len(store.queries()) < n_queries:
        time.sleep(0.01)
    ids = [q["query_id"] for q in store.queries()]
    for name, answers in plan.items():
        for qid, choice in zip(ids, answers):
            store.add_label(qid, choice, name)


def _label_in_thread(teacher, store, plan, pool, pairs, round_dir):
    stop = threading.Event()
    worker = threading.Thread(target=_answer_when_asked, args=(store, plan, len(pairs), stop), daemon=True)
    worker.start()
    try:
        return teacher.label(pool, np.asarray(pairs), np.random.default_rng(0), 0, round_dir)
    finally:
        stop.set()
        worker.join(10)


POOL = PreferenceDataset(np.zeros((3, 2, 4), np.float32), np.zeros((3, 2, 2), np.float32), score=np.zeros(3))


def test_several_answers_to_one_query_are_averaged(tmp_path):
    store = store_mod.LabelStore(tmp_path / "l.db", overlap=2)
    teacher = HumanTeacher(store, poll_interval=0.01, timeout=30, print_fn=lambda *_: None)
    plan = {"a": ["right", "skip"], "b": ["equal", "skip"]}  # query 1 answered twice, query 2 skipped by both
    pairs, label = _label_in_thread(teacher, store, plan, POOL, [[0, 1], [2, 0]], tmp_path)
    assert pairs.tolist() == [[0, 1]] and label.tolist() == [0.75]
    store.close()


def test_human_round_waits_for_its_own_queries_only(tmp_path):
    store = store_mod.LabelStore(tmp_path / "l.db")
    np.savez(tmp_path / "elsewhere.npz", x=np.arange(2))  # a query needs its data file
    store.add_queries(tmp_path / "elsewhere.npz", [[0, 1]], batch="round-0")  # e.g. an earlier run on this store
    teacher = HumanTeacher(store, poll_interval=0.01, timeout=30, print_fn=lambda *_: None)
    stop = threading.Event()

    def answer_mine() -> None:  # leaves the other query alone
        while not stop.is_set():
            mine = [q for q in store.queries() if q["data_path"].endswith("human_segments.npz") and not q["n_labels"]]
            for q in mine:
                store.add_label(q["query_id"], "left", "a")
            time.sleep(0.01)

    worker = threading.Thread(target=answer_mine, daemon=True)
    worker.start()
    try:
        pairs, label = teacher.label(POOL, np.array([[0, 1], [1, 2]]), np.random.default_rng(0), 0, tmp_path)
    finally:
        stop.set()
        worker.join(10)
    assert pairs.tolist() == [[0, 1], [1, 2]] and label.tolist() == [0.0, 0.0]
    store.close()


def test_human_queries_added_before_a_crash_are_not_added_twice(tmp_path):
    store = store_mod.LabelStore(tmp_path / "l.db")
    teacher = HumanTeacher(store, print_fn=lambda *_: None)
    info = teacher._queries(POOL, np.array([[0, 1], [2, 0]]), 0, tmp_path)
    record = tmp_path / "human_queries.json"
    crashed = {**info, "query_ids": None}  # the process died after add_queries, before the ids were recorded
    record.write_text(json.dumps(crashed))
    again = teacher._queries(POOL, np.array([[0, 1], [2, 0]]), 0, tmp_path)
    assert again["query_ids"] == info["query_ids"] and len(store.queries()) == 2
    assert json.loads(record.read_text())["query_ids"] == info["query_ids"]
    store.close()


def test_a_resumed_human_round_refuses_another_store(tmp_path):
    first = store_mod.LabelStore(tmp_path / "first.db")
    HumanTeacher(first, print_fn=lambda *_: None)._queries(POOL, np.array([[0, 1]]), 0, tmp_path)
    other = store_mod.LabelStore(tmp_path / "other.db")  # empty: the round's queries are not there
    with pytest.raises(ValueError, match=r"other\.db has no queries \[1\] of batch 'round-0'"):
        HumanTeacher(other, print_fn=lambda *_: None, timeout=1).label(
            POOL, np.array([[0, 1]]), np.random.default_rng(0), 0, tmp_path
        )
    first.close()
    other.close()


def test_a_query_the_page_set_aside_does_not_hold_the_round(tmp_path):
    from types import SimpleNamespace

    store = store_mod.LabelStore(tmp_path / "l.db")
    said: list[str] = []
    teacher = HumanTeacher(store, poll_interval=0.01, timeout=30, print_fn=said.append)
    info = teacher._queries(POOL, np.array([[0, 1], [2, 0]]), 0, tmp_path)
    bad, good = info["query_ids"]
    store.add_label(good, "right", "a")
    teacher._server = SimpleNamespace(label_app=SimpleNamespace(unservable={bad: "KeyError: ..."}), stop=lambda: None)
    pairs, label = teacher.label(POOL, np.array([[0, 1], [2, 0]]), np.random.default_rng(0), 0, tmp_path)
    assert pairs.tolist() == [[2, 0]] and label.tolist() == [1.0]
    assert any(f"queries [{bad}] cannot be shown" in line for line in said)
    store.close()


def test_skipped_pairs_are_not_asked_again_and_an_all_skipped_round_can_be_redone(tmp_path, monkeypatch):
    import sb3_cpl.loop.loop as loop_mod

    db = tmp_path / "labels.db"
    kw = dict(teacher="human", store=str(db), poll_interval=0.02, timeout=60, workers=1, verbose=0, print_fn=lambda *_: None)
    stop = threading.Event()

    def skip_all() -> None:
        store = store_mod.LabelStore(db)
        while not stop.is_set():
            q = store.next_query("s")
            if q is None:
                time.sleep(0.01)
                continue
            store.add_label(q["query_id"], "skip", "s")
        store.close()

    worker = threading.Thread(target=skip_all, daemon=True)
    worker.start()
    try:
        with pytest.raises(NothingToTrainError, match="round 0: every query was skipped"):
            IterativeCPL(ENV, tmp_path / "run", candidates="pool", **kw, **TINY).run(1)
    finally:
        stop.set()
        worker.join(10)
    assert not (tmp_path / "run" / "round-000" / "labels.npz").exists()  # nothing final was written
    with store_mod.LabelStore(db) as store:  # the labeler undoes four skips and answers those pairs
        for _ in range(4):
            store.undo_last("s")
        redo = [q for q in store.queries() if q["n_labels"] == 0]
        for q in redo:
            store.add_label(q["query_id"], "left", "s")
    asked_in_round_1: list[np.ndarray] = []
    real = loop_mod.select_queries

    def spy(*args, **kwargs):
        asked_in_round_1.append(np.asarray(kwargs["asked"]))
        return real(*args, **kwargs)

    monkeypatch.setattr(loop_mod, "select_queries", spy)
    stop.clear()
    worker = threading.Thread(target=_store_labeler, args=(str(db), stop), daemon=True)
    worker.start()
    try:
        IterativeCPL(ENV, tmp_path / "run", candidates="pool", **kw, **TINY).run(2)
    finally:
        stop.set()
        worker.join(10)
    with np.load(tmp_path / "run" / "round-000" / "labels.npz") as f:
        assert len(f["label"]) == 4 and (f["label"] == 0.0).all()
    round0 = json.loads((tmp_path / "run" / "round-000" / "queries.json").read_text())["pairs"]
    assert len(asked_in_round_1) == 1 and asked_in_round_1[0].tolist() == round0  # the 6 skipped pairs included
    round1 = json.loads((tmp_path / "run" / "round-001" / "queries.json").read_text())["pairs"]
    assert not {tuple(sorted(p)) for p in round1} & {tuple(sorted(p)) for p in round0}


def test_loop_parameters_are_checked_before_anything_runs(tmp_path):
    for bad, match in (
        ({"mistake_rate": 1.5}, r"mistake_rate must lie in \[0, 1\], got 1.5"),
        ({"gamma": -3.0}, r"gamma must lie in \(0, 1\], got -3.0"),
        ({"tie_tolerance": -1.0}, "tie_tolerance must be a finite number >= 0, got -1.0"),
        ({"temperature": float("nan")}, "temperature must be a finite number >= 0, got nan"),
        ({"temperature": float("inf")}, "temperature must be a finite number >= 0, got inf"),
        ({"ensemble_steps": 0}, "ensemble_steps must be >= 1, got 0"),
    ):
        with pytest.raises(ValueError, match=match):
            IterativeCPL(ENV, tmp_path / "run", teacher="return", workers=1, verbose=0, **bad, **TINY)
        assert not (tmp_path / "run" / "config.json").exists()


def _http_labeler(url: str, stop: threading.Event) -> None:
    """A labeler posting to the label server's JSON API."""
    while not stop.is_set():
        with urllib.request.urlopen(f"{url}/api/next", timeout=60) as r:
            if r.status == 204:
                time.sleep(0.02)
                continue
            q = json.loads(r.read())
        body = json.dumps({"query_id": q["query_id"], "choice": _answer(int(q["query_id"]))}).encode()
        req = urllib.request.Request(f"{url}/api/label", data=body, headers={"Content-Type": "application/json"})
        urllib.request.urlopen(req, timeout=60).close()


def test_human_round_with_a_labeler_posting_to_the_label_api(tmp_path):
    server = pytest.importorskip("sb3_cpl.label.server")
    db = tmp_path / "labels.db"
    store = store_mod.LabelStore(str(db))
    handle = server.serve_in_thread(store)
    stop = threading.Event()
    worker = threading.Thread(target=_http_labeler, args=(handle.url, stop), daemon=True)
    worker.start()
    try:
        loop = IterativeCPL(ENV, tmp_path / "run", teacher="human", store=store, poll_interval=0.05, timeout=240,
                            workers=1, verbose=0, print_fn=lambda *_: None, **TINY)  # fmt: skip
        loop.run(1)
    finally:
        stop.set()
        worker.join(10)
        handle.stop()
        store.close()
    _check_round(tmp_path / "run", 0)


def test_run_round_in_a_with_block_stops_the_page_it_served(tmp_path):
    pytest.importorskip("sb3_cpl.label.server")
    db = tmp_path / "labels.db"
    stop = threading.Event()
    worker = threading.Thread(target=_store_labeler, args=(str(db), stop), daemon=True)
    worker.start()
    try:
        with IterativeCPL(ENV, tmp_path / "run", teacher="human", store=str(db), serve=True, port=0, poll_interval=0.05,
                          timeout=60, workers=1, verbose=0, print_fn=lambda *_: None, **TINY) as loop:  # fmt: skip
            loop.run_round()  # a round run by hand, not through run(): the page stays up until the block ends
            url = loop.teacher._server.url
            with urllib.request.urlopen(url, timeout=10) as page:
                assert page.status == 200
        assert loop.teacher._server is None
        with pytest.raises(OSError):
            urllib.request.urlopen(url, timeout=5)
    finally:
        stop.set()
        worker.join(10)
    _check_round(tmp_path / "run", 0)


@pytest.mark.parametrize("given", ["env", "file"])
def test_iterate_serves_off_loopback_with_a_token_from_the_environment_or_a_file(tmp_path, monkeypatch, capsys, given):
    """``iterate --serve --host 0.0.0.0`` needs a token, and takes it without a command-line argument (one would show
    in the process list): from ``$SB3_CPL_LABEL_TOKEN`` or ``--token-file``. The page it serves asks for it."""
    import httpx

    from sb3_cpl.cli import main
    from sb3_cpl.label import server

    db, secret = tmp_path / "labels.db", "s3cret-t0ken"
    extra: list[str] = []
    if given == "env":
        monkeypatch.setenv("SB3_CPL_LABEL_TOKEN", secret)
    else:
        monkeypatch.delenv("SB3_CPL_LABEL_TOKEN", raising=False)
        (tmp_path / "token").write_text(secret + "\n")
        extra = ["--token-file", str(tmp_path / "token")]
    real, answers = server.serve_in_thread, []

    def serve_and_knock(*args, **kwargs):  # the page as a browser on this machine reaches it
        handle = real(*args, **kwargs)
        local = "http://127.0.0.1:" + handle.url.rsplit(":", 1)[1]
        answers.append(httpx.get(local + "/api/progress", timeout=30).status_code)
        answers.append(httpx.get(local + "/api/progress", headers={"Authorization": f"Bearer {secret}"}).status_code)
        return handle

    monkeypatch.setattr(server, "serve_in_thread", serve_and_knock)
    stop = threading.Event()
    worker = threading.Thread(target=_store_labeler, args=(str(db), stop), daemon=True)
    worker.start()
    try:
        rc = main(
            ["iterate", "--env", ENV, "--teacher", "human", "--store", str(db), "--serve", "--host", "0.0.0.0",
             "--port", "0", "--rounds", "1", "--queries", "10", "--steps", "30", "--episodes", "20",
             "--eval-episodes", "5", "--workers", "1", "--poll-interval", "0.05", "--timeout", "120",
             "--no-progress", "--out", str(tmp_path / "run"), *extra]
        )  # fmt: skip
    finally:
        stop.set()
        worker.join(10)
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert answers == [401, 200]
    assert "labeling page: http://0.0.0.0:" in out.out and secret not in out.out + out.err
    assert "token" not in (tmp_path / "run" / "config.json").read_text()


def test_iterate_refuses_a_bad_token_file_before_the_run_starts(tmp_path, monkeypatch, capsys):
    from sb3_cpl.cli import main

    monkeypatch.delenv("SB3_CPL_LABEL_TOKEN", raising=False)
    (tmp_path / "empty").write_text("\n")
    base = ["iterate", "--env", ENV, "--teacher", "human", "--store", str(tmp_path / "l.db"), "--out", str(tmp_path / "run")]
    for extra, message in (
        (["--serve", "--token-file", str(tmp_path / "missing")], f"cannot read the token file {tmp_path / 'missing'}"),
        (["--serve", "--token-file", str(tmp_path / "empty")], f"the token file {tmp_path / 'empty'} is empty"),
        (["--token-file", str(tmp_path / "empty")], "--token-file applies with --serve only"),
        (["--serve", "--host", "0.0.0.0"], "give a token (--token-file FILE or $SB3_CPL_LABEL_TOKEN"),
    ):
        assert main(base + extra) == 2
        assert message in capsys.readouterr().err
        assert not (tmp_path / "run" / "config.json").exists()
