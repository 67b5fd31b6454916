"""The labeling server: JSON API, errors, token, concurrent labelers, SIGKILL safety, clips, export, disagreement."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from sb3_cpl.data.dataset import PreferenceDataset
from sb3_cpl.data.toy import make_point_dataset
from sb3_cpl.label.export import export_labels
from sb3_cpl.label.render import ClipRenderer, render_clip
from sb3_cpl.label.server import random_pairs, serve_in_thread
from sb3_cpl.label.store import LabelStore


@pytest.fixture(scope="module")
def metaworld_file(tmp_path_factory) -> str:
    """A tiny Meta-World segments file with simulator states (clips are replayed videos)."""
    from sb3_cpl.label.demo import metaworld_segments

    path = tmp_path_factory.mktemp("mw") / "segments.npz"
    data = metaworld_segments("drawer-open-v3", n_segments=4, segment_length=6, seed=0, out=path)
    data.sim_state = None
    data.save(path.with_name("nostate.npz"))
    return str(path)


def _label_all(url: str, name: str, choice: str, acked: list, headers=None) -> None:
    with httpx.Client(base_url=url, timeout=60, headers=headers) as client:
        while True:
            r = client.get("/api/next", params={"labeler": name})
            if r.status_code == 204:
                return
            assert r.status_code == 200, r.text
            qid = r.json()["query_id"]
            r = client.post("/api/label", params={"labeler": name}, json={"query_id": qid, "choice": choice})
            assert r.status_code == 200, r.text
            acked.append((qid, name, choice))


def test_api(tmp_path, point_file, renderer):
    store = LabelStore(tmp_path / "labels.db")
    with serve_in_thread(store, data=[point_file], n_pairs=3, renderer=renderer) as h:
        assert h.url.startswith("http://127.0.0.1:")
        c = httpx.Client(base_url=h.url, timeout=60)
        assert 'data-side="left"' in c.get("/").text and 'data-side="right"' in c.get("/").text
        assert c.get("/static/app.js").status_code == 200
        assert c.get("/static/common.js").status_code == 200  # the code app.js and rate.js share
        r = c.get("/api/next", params={"labeler": "ann"})
        assert r.status_code == 200 and r.cookies.get("sb3cpl_labeler") == "ann"
        body = r.json()
        q = store.get_query(body["query_id"])
        assert (body["left"]["segment"], body["right"]["segment"]) == (q["first"], q["second"])
        assert body["left"]["env_id"] == "PointGoal-v0" and body["left"]["length"] == 5
        assert body["progress"] == {
            "labelled": 0,
            "skipped": 0,
            "total": 3,
            "remaining": 3,
            "labels": 0,
            "mine": 0,
            "target": 3,
            "overlap": 1,
            "unservable": 0,
        }
        clip = c.get(body["left"]["clip"])
        assert clip.status_code == 200 and clip.headers["content-type"] == "image/png"
        assert clip.content[:8] == b"\x89PNG\r\n\x1a\n"  # no simulator state: a plot of the observations

        def post(payload, **kw):
            return c.post("/api/label", params={"labeler": "ann"}, **kw, json=payload)

        bad = c.post("/api/label", content=b"{not json", headers={"content-type": "application/json"})
        assert bad.status_code == 400 and "not valid JSON" in bad.json()["detail"]
        assert c.post("/api/label", json=[1, 2]).status_code == 400
        r = post({"query_id": 999, "choice": "left"})
        assert r.status_code == 404 and "999" in r.json()["detail"]
        r = post({"query_id": body["query_id"], "choice": "up"})
        assert r.status_code == 422 and "choice" in r.json()["detail"]
        assert post({"query_id": "1", "choice": "left"}).status_code == 422
        assert post({"query_id": body["query_id"], "choice": "left", "response_ms": "fast"}).status_code == 422
        r = c.post("/api/label", params={"labeler": "bob"}, json={"query_id": body["query_id"], "choice": "left"})
        assert r.status_code == 409 and "leased" in r.json()["detail"]  # ann holds the lease

        r = post({"query_id": body["query_id"], "choice": "right", "response_ms": 1234.5})
        assert r.status_code == 200 and r.json()["progress"]["labelled"] == 1
        assert post({"query_id": body["query_id"], "choice": "left"}).status_code == 409  # never twice
        undo = c.post("/api/undo", params={"labeler": "ann"}, json={})
        assert undo.status_code == 200 and undo.json()["undone"]["query_id"] == body["query_id"]
        assert c.get("/api/next", params={"labeler": "ann"}).json()["query_id"] == body["query_id"]  # served again
        r = post({"query_id": body["query_id"], "choice": "equal", "next": True})  # the next pair in the same answer
        assert r.status_code == 200 and r.json()["next"]["query_id"] not in (None, body["query_id"])
        assert r.json()["progress"]["labelled"] == 1 and r.json()["next"]["upcoming"] == [
            f"/clips/{body['left']['clip'].split('/')[2]}/{s}" for q in store.queries()[2:] for s in (q["first"], q["second"])
        ]
        assert c.post("/api/undo", params={"labeler": "nobody"}, json={}).status_code == 404
        _label_all(h.url, "ann", "skip", [])
        assert c.get("/api/next", params={"labeler": "ann"}).status_code == 204
        assert c.get("/api/progress").json()["remaining"] == 0
        c.close()
    rows = store.labels()
    assert [(r["choice"], r["labeler"]) for r in rows] == [("equal", "ann"), ("skip", "ann"), ("skip", "ann")]
    assert rows[0]["query_id"] == body["query_id"] and rows[0]["response_ms"] is None
    store.close()


def test_the_pair_after_the_one_shown(tmp_path, point_file, renderer):
    """The page leases the pair after the one on screen (``exclude``), and a label's ``shown`` restarts the lease of
    the pair it shows from then on; a labeler who leaves holds both leases until they run out."""
    store = LabelStore(tmp_path / "labels.db", lease_s=60.0)
    ids = store.add_queries(point_file, [[0, 1], [2, 3], [4, 5]])
    with serve_in_thread(store, renderer=renderer) as h:
        c = httpx.Client(base_url=h.url, timeout=60, params={"labeler": "ann"})
        first = c.get("/api/next").json()["query_id"]
        second = c.get("/api/next", params={"labeler": "ann", "exclude": str(first)}).json()["query_id"]
        assert (first, second) == (ids[0], ids[1])
        assert {q["query_id"]: q["labeler"] for q in store.leases()} == {ids[0]: "ann", ids[1]: "ann"}
        assert c.get("/api/next").json()["query_id"] == ids[1]  # a reloaded page: the newest lease it holds
        assert c.get("/api/next", params={"labeler": "ann", "exclude": f"{ids[0]},{ids[1]}"}).json()["query_id"] == ids[2]
        for bad in ("1,x", ",", "-1"):
            r = c.get("/api/next", params={"labeler": "ann", "exclude": bad})
            assert r.status_code == 422 and "exclude" in r.json()["detail"]
        before = {q["query_id"]: q["expires"] for q in store.leases()}
        time.sleep(0.05)
        r = c.post(
            "/api/label", json={"query_id": ids[0], "choice": "left", "shown": ids[1], "next": True, "exclude": [ids[1]]}
        )
        assert r.status_code == 200 and r.json()["next"]["query_id"] == ids[2]
        after = {q["query_id"]: q["expires"] for q in store.leases()}
        assert set(after) == {ids[1], ids[2]} and after[ids[1]] > before[ids[1]]  # restarted when shown
        for body in ({"exclude": "x"}, {"exclude": [True]}, {"exclude": list(range(40))}, {"shown": "2"}):
            r = c.post("/api/label", json={"query_id": ids[1], "choice": "left", **body})
            assert r.status_code == 422, body
        # another labeler's lease is not restarted by ann's label
        bob = httpx.Client(base_url=h.url, timeout=60, params={"labeler": "bob"})
        store.release("ann", ids[2])
        assert bob.get("/api/next").json()["query_id"] == ids[2]
        held = {q["query_id"]: q["expires"] for q in store.leases()}[ids[2]]
        assert c.post("/api/label", json={"query_id": ids[1], "choice": "right", "shown": ids[2]}).status_code == 200
        assert {q["query_id"]: q["expires"] for q in store.leases()} == {ids[2]: held}
        c.close()
        bob.close()
    assert [(r["query_id"], r["choice"]) for r in store.labels()] == [(ids[0], "left"), (ids[1], "right")]
    store.close()


def test_token(tmp_path, point_file, renderer):
    with pytest.raises(ValueError, match="token"):
        serve_in_thread(tmp_path / "l.db", host="0.0.0.0", renderer=renderer)
    with serve_in_thread(tmp_path / "l.db", token="s3cret", data=[point_file], renderer=renderer) as h:
        for path in ("/", "/api/next", "/api/progress", "/static/app.js"):
            r = httpx.get(h.url + path)
            assert r.status_code == 401 and "token" in r.json()["detail"], path
        assert httpx.get(h.url + "/api/progress", headers={"Authorization": "Bearer wrong"}).status_code == 401
        assert httpx.get(h.url + "/api/progress", headers={"Authorization": "Bearer s3cret"}).status_code == 200
        assert httpx.post(h.url + "/api/label", json={"query_id": 1, "choice": "left"}).status_code == 401
        with httpx.Client(base_url=h.url) as browser:  # ?token= once, then the cookie
            assert browser.get("/?token=s3cret").status_code == 200
            assert browser.cookies.get("sb3cpl_token") == "s3cret"
            assert browser.get("/api/progress").status_code == 200
        assert LabelStore(tmp_path / "l.db").labels() == []


def test_two_labelers_concurrently(tmp_path, point_file, renderer):
    store = LabelStore(tmp_path / "labels.db")
    ids = store.add_queries(point_file, random_pairs(12, 30, seed=1))
    with serve_in_thread(store, renderer=renderer) as h:
        acked: list = []
        threads = [threading.Thread(target=_label_all, args=(h.url, n, c, acked)) for n, c in (("a", "left"), ("b", "right"))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=120)
    rows = store.labels()
    assert sorted(r["query_id"] for r in rows) == ids  # every query exactly once: nothing lost, nothing doubled
    assert sorted((r["query_id"], r["labeler"], r["choice"]) for r in rows) == sorted(acked)
    assert {r["labeler"] for r in rows} == {"a", "b"}  # both did some of the work
    store.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start_server(db: Path, data: str, port: int) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "sb3_cpl.cli", "label", "serve", "--store", str(db), "--data", data, "--port", str(port)]
    proc = subprocess.Popen(
        cmd, env=os.environ.copy(), start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )
    deadline = time.time() + 90
    while time.time() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/progress", timeout=2).status_code == 200:
                return proc
        except httpx.HTTPError:
            time.sleep(0.2)
        assert proc.poll() is None, proc.stdout.read().decode() if proc.stdout else ""
    os.killpg(proc.pid, signal.SIGKILL)
    raise AssertionError("the server did not start")


def test_sigkill_keeps_acknowledged_labels(tmp_path, point_file):
    db, port = tmp_path / "labels.db", _free_port()
    proc = _start_server(db, point_file, port)
    url, acked = f"http://127.0.0.1:{port}", []
    try:
        with httpx.Client(base_url=url, timeout=60) as c:
            for i in range(5):
                qid = c.get("/api/next", params={"labeler": "k"}).json()["query_id"]
                r = c.post(
                    "/api/label", params={"labeler": "k"}, json={"query_id": qid, "choice": "left" if i % 2 else "right"}
                )
                assert r.status_code == 200
                acked.append((qid, r.json()["choice"]))
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the server and its render worker, no chance to flush anything
        proc.wait(timeout=30)
    proc = _start_server(db, point_file, port)  # the restart neither loses nor re-adds anything
    try:
        p = httpx.get(url + "/api/progress").json()
        assert p["labelled"] == 5 and p["total"] == len(PreferenceDataset.load(point_file))  # N random pairs, added once
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    store = LabelStore(db)
    assert [(r["query_id"], r["choice"]) for r in store.labels()] == acked
    store.close()


def test_metaworld_clip_replays_the_segment(tmp_path, metaworld_file, renderer):
    import imageio.v3 as iio

    clip = renderer.get(metaworld_file, 1)  # in the worker process, which sets MUJOCO_GL before importing MuJoCo
    assert clip.media_type == "video/mp4" and renderer.notes[clip.path.stem] == "replay"
    path = str(clip.path)
    frames = iio.imread(path, plugin="pyav") if _has_pyav() else np.stack(list(_ffmpeg_frames(path)))
    assert frames.shape == (4, 64, 64, 3)  # the state before the first step, then after steps 2, 4 and 6 (frame_step 2)
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 0.5  # the arm moved
    # without a simulator state the clip is a plot of the observations
    path, how = render_clip(metaworld_file.replace("segments", "nostate"), 0, str(tmp_path / "plot"))
    assert path.endswith(".png") and how.startswith("plot")


def _has_pyav() -> bool:
    try:
        import av  # noqa: F401
    except ImportError:
        return False
    return True


def _ffmpeg_frames(path: str):
    import imageio.v2 as iio

    reader = iio.get_reader(path, format="FFMPEG")  # type: ignore[arg-type]
    yield from reader
    reader.close()


def test_export_round_trip(tmp_path, point_file):
    data = PreferenceDataset.load(point_file)
    store = LabelStore(tmp_path / "labels.db", overlap=2)
    ids = store.add_queries(point_file, [[0, 1], [2, 3], [4, 5], [1, 2]])
    votes = {ids[0]: [("a", "right"), ("b", "right")], ids[1]: [("a", "left"), ("b", "equal")], ids[2]: [("a", "equal")]}
    votes[ids[3]] = [("a", "skip"), ("b", "skip")]
    for qid, given in votes.items():
        for labeler, choice in given:
            store.add_label(qid, choice, labeler, response_ms=500.0)
    out = tmp_path / "prefs.npz"
    from sb3_cpl.cli import main

    assert main(["label", "export", "--store", str(tmp_path / "labels.db"), "--data", point_file, "--out", str(out)]) == 0
    back = PreferenceDataset.load(out)
    np.testing.assert_array_equal(back.pairs, [[0, 1], [2, 3], [4, 5]])  # the skipped query is dropped
    np.testing.assert_array_equal(back.label, np.array([1.0, 0.25, 0.5], dtype=np.float32))  # means of 1,1 / 0,.5 / .5
    assert back.score is None  # the teacher's scores are not the people's preferences
    np.testing.assert_array_equal(back.obs, data.obs)
    np.testing.assert_array_equal(back.action, data.action)
    np.testing.assert_array_equal(back.reward, data.reward)
    meta = back.metadata["labels"]
    assert back.metadata["teacher"] == "human" and meta["labelers"] == ["a", "b"] and meta["overlap"] == 2
    assert meta["counts"] == {"queries": 3, "left": 1, "right": 2, "equal": 2, "skip": 2}
    assert meta["agreement"] == {"queries": 2, "unanimous": 0.5, "pairwise": 0.5}
    assert main(["label", "export", "--store", str(tmp_path / "labels.db"), "--data", point_file, "--out", str(out)]) == 2
    export_labels(tmp_path / "labels.db", point_file, out, force=True)  # --force overwrites
    empty = LabelStore(tmp_path / "empty.db")
    with pytest.raises(ValueError, match="nothing to export"):
        export_labels(empty, point_file, tmp_path / "none.npz")
    assert not (tmp_path / "none.npz").exists()
    store.close()


def test_disagreement_orders_queries(tmp_path, point_file):
    from sb3_cpl.label.active import DisagreementRefitter

    data = PreferenceDataset.load(point_file)
    store = LabelStore(tmp_path / "labels.db")
    pairs = random_pairs(len(data), 14, seed=0)
    ids = store.add_queries(point_file, pairs)
    for qid, (a, b) in zip(ids[:8], pairs[:8]):  # labels of the return teacher: the higher score wins
        store.add_label(qid, "right" if data.score[b] > data.score[a] else "left", "t")
    refitter = DisagreementRefitter(store, refit_every=1, min_labels=4)
    assert refitter.refit() == 6  # the open queries got a priority
    prio = {q["query_id"]: q["priority"] for q in store.queries() if q["n_labels"] == 0}
    assert all(np.isfinite(p) and 0 <= p <= 0.5 for p in prio.values()) and len(set(prio.values())) > 1
    assert store.next_query("u")["query_id"] == max(prio, key=prio.get)  # the most disputed pair first
    store.close()


def test_other_pages_cannot_label_or_undo(tmp_path, point_file, renderer):
    # the default server: loopback, no token. A page on another site may send "simple" requests (text/plain, no
    # preflight) and, after a DNS rebinding, requests under its own host name.
    store = LabelStore(tmp_path / "labels.db")
    with serve_in_thread(store, data=[point_file], n_pairs=3, renderer=renderer) as h:
        c = httpx.Client(base_url=h.url, timeout=60)
        qid = c.get("/api/next", params={"labeler": "alice"}).json()["query_id"]
        assert c.post("/api/label", params={"labeler": "alice"}, json={"query_id": qid, "choice": "left"}).status_code == 200
        body = json.dumps({"query_id": qid, "choice": "right"}).encode()
        r = c.post("/api/undo", params={"labeler": "alice"}, content=body, headers={"content-type": "text/plain"})
        assert r.status_code == 415 and "application/json" in r.json()["detail"]
        assert c.post("/api/undo", params={"labeler": "alice"}).status_code == 415  # no body, no type: a form's POST
        evil = {"content-type": "application/json", "origin": "http://evil.example"}
        r = c.post("/api/undo", params={"labeler": "alice"}, content=b"{}", headers=evil)
        assert r.status_code == 403 and "evil.example" in r.json()["detail"]
        r = c.post("/api/undo", params={"labeler": "alice"}, json={}, headers={"sec-fetch-site": "cross-site"})
        assert r.status_code == 403
        r = c.get("/api/progress", headers={"host": "attacker.example"})  # rebinding: the page reads the answers
        assert r.status_code == 421 and "attacker.example" in r.json()["detail"]
        proxied = {"origin": h.url.replace("http://", "https://"), "sec-fetch-site": "same-origin"}  # behind TLS
        assert c.post("/api/undo", params={"labeler": "nobody"}, json={}, headers=proxied).status_code == 404  # not 403
        own = {"origin": h.url, "sec-fetch-site": "same-origin"}  # the page itself, as a browser sends it
        assert c.get("/api/progress", headers={"host": "localhost"}).status_code == 200
        assert c.post("/api/undo", params={"labeler": "alice"}, json={}, headers=own).status_code == 200
        c.close()
    assert store.labels() == []  # only the page's own undo took effect
    store.close()


def test_bodies_are_counted_as_they_arrive_and_negative_values_are_refused(tmp_path, point_file, renderer):
    from sb3_cpl.label.server import MAX_BODY_BYTES, LabelApp

    with pytest.raises(ValueError, match="ahead must be a whole number >= 0, got -1"):
        LabelApp(tmp_path / "a.db", data=[point_file], ahead=-1, renderer=renderer)
    store = LabelStore(tmp_path / "labels.db")
    with serve_in_thread(store, data=[point_file], n_pairs=3, renderer=renderer) as h:
        c = httpx.Client(base_url=h.url, timeout=60)

        def chunks():  # a chunked body declares no length
            for _ in range(64):
                yield b" " * MAX_BODY_BYTES

        r = c.post("/api/label", content=chunks(), headers={"content-type": "application/json"})
        assert "content-length" not in r.request.headers and r.status_code == 413, r.text
        qid = c.get("/api/next", params={"labeler": "a"}).json()["query_id"]
        r = c.post("/api/label", params={"labeler": "a"}, json={"query_id": qid, "choice": "left", "response_ms": -5})
        assert r.status_code == 422 and ">= 0" in r.json()["detail"]
        c.close()
    assert store.labels() == []
    store.close()


def test_a_new_batch_asks_new_pairs_and_a_bad_port_changes_nothing(tmp_path, point_file, renderer):
    from sb3_cpl.cli import main
    from sb3_cpl.label.server import LabelApp

    store = LabelStore(tmp_path / "l.db")
    for batch in ("round-1", "round-2"):
        LabelApp(store, data=[point_file], batch=batch, n_pairs=5, renderer=renderer).close()
    asked = {b: {tuple(sorted((q["first"], q["second"]))) for q in store.queries(b)} for b in ("round-1", "round-2")}
    assert len(asked["round-1"]) == len(asked["round-2"]) == 5 and not asked["round-1"] & asked["round-2"]
    n = len(PreferenceDataset.load(point_file))
    every = {tuple(sorted(p)) for p in random_pairs(n, 10**6, seed=0, exclude=asked["round-1"]).tolist()}
    assert len(every) == n * (n - 1) // 2 - 5 and not every & asked["round-1"]
    with pytest.raises(ValueError, match="asked already"):
        random_pairs(3, 1, exclude=[(0, 1), (2, 1), (0, 2)])
    store.close()
    argv = ["label", "serve", "--store", str(tmp_path / "p.db"), "--data", point_file, "--port", "70000"]
    assert main(argv) == 2
    assert not (tmp_path / "p.db").exists() or LabelStore(tmp_path / "p.db").queries() == []


def test_a_file_regenerated_under_its_queries_is_set_aside_when_it_is_not_given(tmp_path, renderer, caplog):
    # served from the store alone (no data=): the file is loaded when its first query is served
    path = tmp_path / "segments.npz"
    _small_segments(path, seed=0)
    store = LabelStore(tmp_path / "labels.db")
    store.add_queries(path, [[0, 1], [2, 3]])
    _small_segments(path, seed=1)
    with serve_in_thread(store, renderer=renderer) as h, caplog.at_level("WARNING", "sb3_cpl.label"):
        c = httpx.Client(base_url=h.url, timeout=60)
        assert c.get("/api/next", params={"labeler": "a"}).status_code == 204  # nothing servable
        assert c.get("/api/progress").json()["unservable"] == 2
        c.close()
    assert "changed since its queries were added" in caplog.text and store.labels() == []
    store.close()


def test_pairs_random_and_from_file(tmp_path, point_file, renderer):
    from sb3_cpl.label.server import LabelApp

    every = random_pairs(5, 10, seed=0)
    assert sorted(map(tuple, np.sort(every, axis=1).tolist())) == [(i, j) for i in range(5) for j in range(i + 1, 5)]
    many = np.sort(random_pairs(1000, 300, seed=1), axis=1)
    assert len({tuple(p) for p in many.tolist()}) == 300 and (many[:, 0] != many[:, 1]).all()
    assert 0.3 < np.mean(random_pairs(1000, 300, seed=1)[:, 0] > random_pairs(1000, 300, seed=1)[:, 1]) < 0.7  # sides
    fixed = np.array([[3, 1], [0, 2]])
    np.save(tmp_path / "pairs.npy", fixed)
    app = LabelApp(tmp_path / "l.db", data=[point_file], pairs_from=tmp_path / "pairs.npy", renderer=renderer)
    assert [(q["first"], q["second"]) for q in app.store.queries()] == [(3, 1), (0, 2)]
    app.close()
    again = LabelApp(tmp_path / "l.db", data=[point_file], renderer=renderer)  # the file has queries: none added
    assert len(again.store.queries()) == 2
    again.close()
    np.savez(tmp_path / "bad.npz", pairs=np.array([[0, 99]]))
    with pytest.raises(ValueError, match="outside"):
        LabelApp(tmp_path / "m.db", data=[point_file], pairs_from=tmp_path / "bad.npz", renderer=renderer)


def test_any_labeler_name_and_malformed_bodies(tmp_path, point_file, renderer):
    store = LabelStore(tmp_path / "labels.db")
    with serve_in_thread(store, data=[point_file], n_pairs=3, renderer=renderer) as h:
        c = httpx.Client(base_url=h.url, timeout=60)
        name = '李 Ølaf "x"; y=1'  # outside Latin-1, with a quote and cookie separators
        r = c.get("/api/next", params={"labeler": name})
        assert r.status_code == 200, r.text
        qid = r.json()["query_id"]
        r = c.post("/api/label", params={"labeler": name}, json={"query_id": qid, "choice": "left"})
        assert r.status_code == 200 and r.json()["labeler"] == name
        assert c.get("/api/progress").json()["mine"] == 1  # no ?labeler=: the name comes back from the cookie
        assert c.post("/api/undo", json={}).json()["undone"]["labeler"] == name

        def post(payload):
            return c.post("/api/label", params={"labeler": "ann"}, json=payload)

        qid = c.get("/api/next", params={"labeler": "ann"}).json()["query_id"]
        r = post({"query_id": 2**70, "choice": "left"})
        assert r.status_code == 404 and str(2**70) in r.json()["detail"]
        r = post({"query_id": qid, "choice": "left", "response_ms": 10**400})
        assert r.status_code == 422 and "response_ms" in r.json()["detail"]
        r = c.post("/api/label", content=b"[" * 100_000 + b"]" * 100_000, headers={"content-type": "application/json"})
        assert r.status_code == 413 and "at most 65536" in r.json()["detail"]
        r = c.post("/api/label", content=b"[" * 30_000 + b"]" * 30_000, headers={"content-type": "application/json"})
        assert r.status_code == 400 and "RecursionError" in r.json()["detail"]
        r = c.post("/api/label", json={"query_id": qid, "choice": "left", "labeler": {"x": 1}})
        assert r.status_code == 422 and "'labeler' must be a string" in r.json()["detail"]
        assert post({"query_id": qid, "choice": "right"}).status_code == 200
        c.close()
    assert [(r["labeler"], r["choice"]) for r in store.labels()] == [("ann", "right")]
    store.close()
    with pytest.raises(ValueError, match="pairs must be >= 1, got 0"):
        random_pairs(5, 0)


def test_a_query_that_cannot_be_shown_is_set_aside(tmp_path, point_file, renderer, caplog):
    store = LabelStore(tmp_path / "labels.db", overlap=2)
    n = len(PreferenceDataset.load(point_file))
    (bad,) = store.add_queries(point_file, [[0, n + 5]], priority=[9.0])  # e.g. the file was regenerated shorter
    (good,) = store.add_queries(point_file, [[0, 1]])
    with serve_in_thread(store, data=[point_file], renderer=renderer) as h, caplog.at_level("WARNING", "sb3_cpl.label"):
        c = httpx.Client(base_url=h.url, timeout=60)
        for name in ("ann", "bob"):  # every labeler gets the good pair, none is stuck on the bad one
            r = c.get("/api/next", params={"labeler": name})
            assert r.status_code == 200 and r.json()["query_id"] == good, r.text
            assert r.json()["progress"]["unservable"] == 1
            c.post("/api/label", params={"labeler": name}, json={"query_id": good, "choice": "skip"})
        assert c.get("/api/next", params={"labeler": "ann"}).status_code == 204
        why = f"KeyError: 'query {bad}: segment {n + 5} outside [0, {n - 1}] of {point_file}'"
        assert h.label_app.unservable == {bad: why}
        c.close()
    assert f"query {bad} set aside" in caplog.text
    assert store.next_query("carol")["query_id"] == bad  # its lease was released: another server may serve it
    store.close()


def test_renderer_replaces_a_dead_worker(tmp_path, point_file):
    r = ClipRenderer(tmp_path / "clips", size=32, fps=5)
    try:
        assert r.get(point_file, 0).kind
        for proc in list(r._pool._processes.values()):  # the worker dies (killed, out of memory)
            proc.kill()
            proc.join(30)
        time.sleep(0.5)
        clip = r.get(point_file, 1)  # a new worker renders it
        assert Path(clip.path).exists() and r.restarts == 1
        assert r.get(point_file, 2).kind and r.restarts == 1
    finally:
        r.close()


def _small_segments(path: Path, seed: int) -> None:
    """A tiny PointGoal segments file (the same size for every seed: a regenerated file differs only in content)."""
    make_point_dataset(n_episodes=6, episode_length=10, segment_length=5, n_pairs=4, seed=seed).save(path)


def _one_label_on(tmp_path: Path) -> tuple[Path, LabelStore]:
    """A segments file and a store holding one labelled query on it."""
    path = tmp_path / "segments.npz"
    _small_segments(path, seed=0)
    store = LabelStore(tmp_path / "labels.db")
    (qid,) = store.add_queries(path, [[0, 1]])
    store.add_label(qid, "right", "a")
    return path, store


def test_a_data_file_regenerated_under_its_labels_is_refused(tmp_path, capsys):
    from sb3_cpl.cli import main

    path, store = _one_label_on(tmp_path)
    store.check_data(path)  # unchanged: fine
    _small_segments(path, seed=1)
    with pytest.raises(ValueError, match="changed since its queries were added"):
        store.check_data(path)
    with pytest.raises(ValueError, match="changed since its queries were added"):
        store.add_queries(path, [[2, 3]])
    assert len(store.queries()) == 1
    with pytest.raises(ValueError, match="changed since its queries were added"):
        serve_in_thread(store, data=[path])
    with pytest.raises(ValueError, match="its segments are not the ones labelled"):
        export_labels(store, path, tmp_path / "prefs.npz")
    assert not (tmp_path / "prefs.npz").exists()
    store.close()
    args = ["label", "export", "--store", str(tmp_path / "labels.db"), "--data", str(path), "--out", str(tmp_path / "p")]
    assert main(args) == 2 and "changed since its queries were added" in capsys.readouterr().err


def test_export_refuses_a_data_file_replaced_while_it_is_read(tmp_path, monkeypatch):
    # the file is regenerated between the load and the store's check: the labels would be exported onto segments
    # other than the ones labelled, under a digest that was checked on the other file
    path, store = _one_label_on(tmp_path)
    load = PreferenceDataset.load.__func__

    def load_then_replace(cls, *args, **kwargs):
        dataset = load(cls, *args, **kwargs)
        _small_segments(path, seed=1)
        return dataset

    monkeypatch.setattr(PreferenceDataset, "load", classmethod(load_then_replace))
    with pytest.raises(ValueError, match="changed while it was read"):
        export_labels(store, path, tmp_path / "prefs.npz")
    assert not (tmp_path / "prefs.npz").exists()
    store.close()


def test_export_refuses_a_missing_store_a_swapped_argument_and_its_own_data_file(tmp_path, point_file, capsys):
    from sb3_cpl.cli import main

    def export(store, data, out, *extra):
        return main(["label", "export", "--store", str(store), "--data", str(data), "--out", str(out), *extra])

    assert export(tmp_path / "typo.db", point_file, tmp_path / "p.npz") == 2
    assert "no label store" in capsys.readouterr().err and not (tmp_path / "typo.db").exists()  # none was created
    before = Path(point_file).read_bytes()
    assert export(point_file, tmp_path / "labels.db", tmp_path / "p.npz") == 2  # --store and --data swapped
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not an SQLite database" in err
    assert Path(point_file).read_bytes() == before  # the segments file is untouched
    store = LabelStore(tmp_path / "labels.db")
    (qid,) = store.add_queries(point_file, [[0, 1]])
    store.add_label(qid, "left", "a")
    store.close()
    assert export(tmp_path / "labels.db", point_file, point_file, "--force") == 2
    assert "is the segments file the queries refer to" in capsys.readouterr().err
    assert Path(point_file).read_bytes() == before


def test_agreement_is_reported_whatever_the_overlap_setting_is_now(tmp_path, point_file):
    store = LabelStore(tmp_path / "labels.db", overlap=2)
    (qid,) = store.add_queries(point_file, [[0, 1]])
    store.add_label(qid, "right", "a")
    store.add_label(qid, "left", "b")
    store.close()
    store = LabelStore(tmp_path / "labels.db", overlap=1)  # a later `label serve --overlap 1`
    meta = export_labels(store, point_file, tmp_path / "p.npz").metadata["labels"]
    assert meta["overlap"] == 1 and meta["max_labels_per_query"] == 2
    assert meta["agreement"] == {"queries": 1, "unanimous": 0.0, "pairwise": 0.0}
    store.close()


def test_the_refitter_survives_errors_and_its_first_fit_waits_for_real_labels(tmp_path, point_file, monkeypatch):
    from sb3_cpl.label import active
    from sb3_cpl.label.active import DisagreementRefitter

    data = PreferenceDataset.load(point_file)
    store = LabelStore(tmp_path / "labels.db")
    pairs = random_pairs(len(data), 14, seed=0)
    ids = store.add_queries(point_file, pairs)
    gone = tmp_path / "gone.npz"
    make_point_dataset(n_episodes=6, episode_length=10, segment_length=5, n_pairs=4, seed=2).save(gone)
    (g,) = store.add_queries(gone, [[0, 1]])
    store.add_label(store.add_queries(gone, [[1, 2]])[0], "left", "t")
    gone.unlink()  # one data file moved away: the other is still refitted
    for qid in ids[:3]:
        store.add_label(qid, "left", "t")
    store.add_label(ids[3], "skip", "t")
    refitter = DisagreementRefitter(store, refit_every=20, min_labels=4)
    assert refitter.refit() == 0 and refitter.fits == 0  # 3 real labels on the file: nothing fitted, nothing counted
    assert str(gone) in refitter.file_errors and "FileNotFoundError" in refitter.file_errors[str(gone)]
    store.add_label(ids[4], "right", "t")
    calls = {"progress": 0}
    real_progress = store.progress

    def flaky(*args, **kwargs):  # a database locked once
        calls["progress"] += 1
        if calls["progress"] == 1:
            raise RuntimeError("database is locked")
        return real_progress(*args, **kwargs)

    monkeypatch.setattr(store, "progress", flaky)
    monkeypatch.setattr(active, "disagreement", lambda data, pairs, seed: np.full(len(pairs), np.nan))
    refitter.start()
    try:
        deadline = time.time() + 60
        while refitter.fits == 0 and time.time() < deadline:
            refitter.notify()
            time.sleep(0.05)
        assert refitter.fits == 1 and refitter._thread.is_alive()  # the 4th real label started the first fit
    finally:
        refitter.stop()
    prio = [q["priority"] for q in store.queries() if q["n_labels"] == 0 and q["query_id"] != g]
    assert prio == [0.0] * len(prio)  # a NaN disagreement is stored as 0, never as NULL
    store.close()


def test_the_refitter_records_a_file_whose_pairs_do_not_fit_it(tmp_path):
    from sb3_cpl.label.active import DisagreementRefitter

    small = tmp_path / "small.npz"
    make_point_dataset(n_episodes=6, episode_length=10, segment_length=5, n_pairs=4, seed=3).save(small)
    store = LabelStore(tmp_path / "labels.db")
    (qid,) = store.add_queries(small, [[0, 999]])  # e.g. queries from a longer file that stood at this path
    store.add_queries(small, [[0, 1]])
    store.add_label(qid, "left", "t")
    refitter = DisagreementRefitter(store, min_labels=1)
    assert refitter.refit() == 0 and "index segment 999" in refitter.file_errors[str(small)]
    store.close()


def test_one_file_with_an_open_pair_past_its_end_does_not_stop_the_others(tmp_path, monkeypatch):
    # the open pair [0, 999] of a.npz raised an IndexError out of refit(): b.npz got no priorities, and no error
    # was recorded for a.npz
    import sb3_cpl.label.active as active

    def fake(data, pairs, **kw):  # a score per segment, looked up as the real fit's members are
        return np.arange(len(data), dtype=float)[pairs[:, 1]] + 1.0

    monkeypatch.setattr(active, "disagreement", fake)
    store = LabelStore(tmp_path / "labels.db")
    paths = {}
    for name, seed in (("a", 0), ("b", 1)):
        paths[name] = tmp_path / f"{name}.npz"
        make_point_dataset(n_episodes=6, episode_length=10, segment_length=5, n_pairs=4, seed=seed).save(paths[name])
        ids = store.add_queries(paths[name], [[0, 1], [2, 3], [4, 5]])
        for qid in ids[:2]:
            store.add_label(qid, "left", "t")
    (bad,) = store.add_queries(paths["a"], [[0, 999]])
    refitter = active.DisagreementRefitter(store, min_labels=1)
    assert refitter.refit() == 2 and refitter.file_errors == {} and refitter.fits == 1
    priority = {q["query_id"]: q["priority"] for q in store.queries()}
    open_b = [q for q in store.queries() if q["data_path"] == str(paths["b"].resolve()) and q["n_labels"] == 0]
    assert [priority[q["query_id"]] for q in open_b] == [6.0]  # scored: second segment 5, plus 1
    assert priority[bad] == 0.0  # not scored
    store.close()


def test_accepted_connections_send_without_delay(tmp_path, point_file, renderer):
    """Every accepted connection has TCP_NODELAY (asyncio sets it only on a socket made with IPPROTO_TCP; without
    it, Nagle's algorithm and the client's delayed ACK add about 40 ms to each keep-alive request)."""
    with serve_in_thread(tmp_path / "l.db", data=[point_file], n_pairs=2, renderer=renderer) as h:
        c = httpx.Client(base_url=h.url, timeout=60)  # keep-alive: the connection stays open
        assert c.get("/api/progress").status_code == 200
        connections = list(h.server.server_state.connections)
        assert len(connections) == 1
        sock = connections[0].transport.get_extra_info("socket")
        assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) != 0
        c.close()


def test_other_pages_cannot_lease_pairs(tmp_path, point_file, renderer):
    """``GET /api/next`` leases a pair: another site's no-cors fetches (a browser marks them ``Sec-Fetch-Site:
    cross-site``, with an ``Origin`` or not) get 403 and lease nothing, so they cannot lock the labelers out."""
    store = LabelStore(tmp_path / "labels.db")
    with serve_in_thread(store, data=[point_file], n_pairs=2, renderer=renderer) as h:
        c = httpx.Client(base_url=h.url, timeout=60)
        for headers in (
            {"sec-fetch-site": "cross-site", "sec-fetch-mode": "no-cors"},
            {"sec-fetch-site": "same-site"},
            {"origin": "http://evil.example"},
        ):
            for _ in range(3):
                r = c.get("/api/next", params={"labeler": "alice"}, headers=headers)
                assert r.status_code == 403 and "lease" in r.json()["detail"], headers
        first = c.get("/api/next", params={"labeler": "alice"}, headers={"sec-fetch-site": "same-origin"})
        second = c.get("/api/next", params={"labeler": "bob"}, headers={"sec-fetch-site": "none"})  # typed in the bar
        assert first.status_code == 200 and second.status_code == 200
        assert first.json()["query_id"] != second.json()["query_id"]  # both pairs were free
        c.close()
    store.close()


def _descendants(pid: int) -> set[int]:
    """The processes under ``pid`` (Linux ``/proc``)."""
    found, todo = set(), [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            with open(task / "children") as f:
                kids = {int(c) for c in f.read().split()}
            todo += sorted(kids - found)
            found |= kids
    return found


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has exited already
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="reads the process tree from Linux's /proc")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_the_render_worker_ends_with_the_server(tmp_path, point_file, sig):
    """The server process alone gets the signal (not its process group): its render worker (hundreds of MB with
    MuJoCo loaded) does not outlive it, also when the server had no chance to stop it (SIGKILL)."""
    port = _free_port()
    proc = _start_server(tmp_path / "labels.db", point_file, port)
    try:
        workers = _descendants(proc.pid)
        assert workers, "the server started no render worker"
        os.kill(proc.pid, sig)
        assert proc.wait(timeout=60) in (-sig, 128 + sig)
        deadline = time.time() + 60
        while any(_running(p) for p in workers) and time.time() < deadline:
            time.sleep(0.1)
        assert not [p for p in workers if _running(p)], "a render worker outlived the server"
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)


def test_the_serve_command_reads_its_token_from_a_file_or_the_environment(tmp_path, monkeypatch, capsys):
    from sb3_cpl.cli import _label_token, main

    (tmp_path / "token").write_text("from-file\nignored\n")
    monkeypatch.setenv("SB3_CPL_LABEL_TOKEN", "from-env")
    assert _label_token(None, None) == "from-env"
    assert _label_token(None, str(tmp_path / "token")) == "from-file"
    assert _label_token("given", None) == "given"
    monkeypatch.delenv("SB3_CPL_LABEL_TOKEN")
    assert _label_token(None, None) is None
    db = tmp_path / "l.db"
    assert main(["label", "serve", "--store", str(db), "--token", "a", "--token-file", str(tmp_path / "token")]) == 2
    assert "--token or --token-file, not both" in capsys.readouterr().err
    assert main(["label", "serve", "--store", str(db), "--token-file", str(tmp_path / "nope")]) == 2
    assert f"cannot read the token file {tmp_path / 'nope'}" in capsys.readouterr().err
    assert main(["label", "serve", "--store", str(db), "--host", "0.0.0.0", "--port", "0"]) == 2
    assert "give a token (--token-file FILE or $SB3_CPL_LABEL_TOKEN" in capsys.readouterr().err
    assert not db.exists()  # refused before the store is made


def test_export_combines_overlapping_labels_as_asked_and_writes_the_raw_labels(tmp_path, point_file, capsys):
    """``--combine``: mean (one left + one right reads as 0.5, like an equal), majority (a tie drops the query) or
    unanimous (a disagreement drops it); ``--raw`` writes each person's labels as given."""
    import csv

    from sb3_cpl.cli import main

    db = tmp_path / "labels.db"
    store = LabelStore(db, overlap=3)
    ids = store.add_queries(point_file, [[0, 1], [2, 3], [4, 5], [1, 2], [3, 4]])
    votes = {
        ids[0]: [("a", "left"), ("b", "left"), ("c", "right")],
        ids[1]: [("a", "left"), ("b", "right")],  # a tie
        ids[2]: [("a", "right"), ("b", "right"), ("c", "right")],
        ids[3]: [("c", "equal")],
        ids[4]: [("a", "skip")],
    }
    for qid, given in votes.items():
        for labeler, choice in given:
            store.add_label(qid, choice, labeler, response_ms=250.0 if labeler == "a" else None)
    store.close()
    expected = {
        "mean": ([[0, 1], [2, 3], [4, 5], [1, 2]], [1 / 3, 0.5, 1.0, 0.5], 0),
        "majority": ([[0, 1], [4, 5], [1, 2]], [0.0, 1.0, 0.5], 1),
        "unanimous": ([[4, 5], [1, 2]], [1.0, 0.5], 2),
    }
    for combine, (pairs, label, dropped) in expected.items():
        out = tmp_path / f"{combine}.npz"
        args = ["label", "export", "--store", str(db), "--data", point_file, "--out", str(out), "--combine", combine]
        assert main(args) == 0, capsys.readouterr().err
        back = PreferenceDataset.load(out)
        np.testing.assert_array_equal(back.pairs, pairs)
        np.testing.assert_allclose(back.label, label, rtol=1e-6)
        meta = back.metadata["labels"]
        assert (meta["combine"], meta["dropped_queries"]) == (combine, dropped)
        assert meta["agreement"]["queries"] == 3  # over every query with several labels, the dropped ones too
    assert "dropped by --combine unanimous: 2 queries" in capsys.readouterr().out

    raw = tmp_path / "labels.csv"
    args = ["label", "export", "--store", str(db), "--data", point_file, "--out", str(tmp_path / "p.npz"), "--raw", str(raw)]
    assert main(args) == 0
    with open(raw, newline="") as f:
        rows = list(csv.DictReader(f))
    given = [(qid, labeler, choice) for qid, v in votes.items() for labeler, choice in v]
    assert [(int(r["query_id"]), r["labeler"], r["choice"]) for r in rows] == given  # oldest first, skips too
    assert [r["label"] for r in rows if r["labeler"] == "c"] == ["1.0", "1.0", "0.5"]
    assert rows[-1]["label"] == "" and rows[-1]["choice"] == "skip"
    assert {r["response_ms"] for r in rows if r["labeler"] == "a"} == {"250.0"}
    assert {r["response_ms"] for r in rows if r["labeler"] != "a"} == {""}
    assert all(r["created_utc"].endswith("Z") and float(r["created"]) > 0 for r in rows)
    assert (rows[0]["first"], rows[0]["second"], rows[0]["data_path"]) == ("0", "1", str(Path(point_file).resolve()))
    assert main(args) == 2 and "exists; pass --force" in capsys.readouterr().err  # --raw is not overwritten either
    bad = ["label", "export", "--store", str(db), "--data", point_file, "--out", str(tmp_path / "q.npz")]
    assert main([*bad, "--raw", str(tmp_path / "labels.xlsx")]) == 2
    assert "name it *.csv, not labels.xlsx" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*bad, "--combine", "median"])
    assert "invalid choice: 'median'" in capsys.readouterr().err


def test_accounts_file_labels_under_the_account(tmp_path, point_file, renderer, capsys):
    """``label users add NAME`` prints that person's link; its token names them (a URL's or body's name is ignored),
    and once the store has accounts every request needs a token."""
    from sb3_cpl.cli import main
    from sb3_cpl.label.server import check_bind

    db = tmp_path / "labels.db"
    assert main(["label", "users", "add", "ada", "--store", str(db), "--url", "http://labels.example:8000/"]) == 0
    link = capsys.readouterr().out.splitlines()[0]
    assert link.startswith("ada: http://labels.example:8000/?token=")
    ada = link.split("?token=", 1)[1]
    assert main(["label", "users", "add", "ada", "--store", str(db)]) == 2
    assert "an account 'ada' exists already" in capsys.readouterr().err
    assert main(["label", "users", "add", "bob", "--store", str(db)]) == 0
    bob = capsys.readouterr().out.splitlines()[0].split("?token=", 1)[1]
    store = LabelStore(db)
    with serve_in_thread(store, data=[point_file], n_pairs=3, renderer=renderer) as h:
        assert httpx.get(h.url + "/api/progress").status_code == 401  # no token, though the server has none itself
        assert httpx.get(h.url + "/api/next", params={"token": "guess"}).status_code == 401
        with httpx.Client(base_url=h.url, timeout=60) as browser:
            assert browser.get("/", params={"token": ada, "labeler": "mallory"}).status_code == 200  # the link
            r = browser.get("/api/next", params={"labeler": "mallory"})  # the cookie from now on
            assert r.status_code == 200 and r.json()["labeler"] == "ada"
            r = browser.post("/api/label", json={"query_id": r.json()["query_id"], "choice": "left", "labeler": "eve"})
            assert r.status_code == 200 and r.json()["labeler"] == "ada"
        auth = {"Authorization": f"Bearer {bob}", "X-Labeler": "ada"}
        r = httpx.get(h.url + "/api/next", headers=auth, timeout=60)
        assert r.status_code == 200 and r.json()["labeler"] == "bob"
        assert httpx.post(h.url + "/api/label", headers=auth, json={"query_id": r.json()["query_id"], "choice": "right"})
        assert main(["label", "users", "remove", "bob", "--store", str(db)]) == 0
        assert httpx.get(h.url + "/api/progress", headers=auth).status_code == 401  # its link stops working
    assert [(r["labeler"], r["choice"]) for r in store.labels()] == [("ada", "left"), ("bob", "right")]
    store.close()
    capsys.readouterr()
    assert main(["label", "users", "list", "--store", str(db)]) == 0
    assert capsys.readouterr().out.splitlines() == ["ada\t1 labels"]
    assert main(["label", "users", "remove", "carol", "--store", str(db)]) == 2
    assert "no account 'carol' (accounts: ada)" in capsys.readouterr().err
    assert main(["label", "users", "list", "--store", str(tmp_path / "typo.db")]) == 2
    assert main(["label", "users", "add", "eve", "--store", str(tmp_path / "typo.db"), "--url", "labels:8000"]) == 2
    assert "--url must start with http:// or https://, got 'labels:8000'" in capsys.readouterr().err
    assert not (tmp_path / "typo.db").exists()
    check_bind("0.0.0.0", None, accounts=True)  # accounts are tokens: another machine may reach the page
    with pytest.raises(ValueError, match="sb3-cpl label users add NAME"):
        check_bind("0.0.0.0", None)
