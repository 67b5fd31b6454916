"""Ratings 1-5, the second kind of feedback: the store (SQLite, PostgreSQL, an older store without the tables), the
ratings -> preferences rule by hand, the export, the JSON API and the page in Debian's Chromium."""

from __future__ import annotations

import os
import sqlite3

import httpx
import numpy as np
import pytest

from sb3_cpl.data.dataset import PreferenceDataset
from sb3_cpl.data.toy import make_point_dataset
from sb3_cpl.label.export import NoLabelsError, labels_to_dataset, ratings_to_dataset, ratings_to_pairs
from sb3_cpl.label.server import serve_in_thread
from sb3_cpl.label.store import LabelConflict, LabelStore, store_url
from tests.test_label_page import segments  # noqa: F401  (the fixture: Meta-World drawer-open segments, videos)
from tests.test_label_store import postgres_url  # noqa: F401  (the fixture: a throwaway PostgreSQL server)


def _exercise_ratings(store: LabelStore, data: str) -> None:
    """The same behaviour on every backend."""
    ids = store.add_rating_items(data, [3, 0, 5], batch="r1")
    assert len(set(ids)) == 3 and ids == sorted(ids)
    assert store.add_rating_items(data, [1], batch="r1", if_new=True) == []  # the file has items in r1 already
    assert [i["segment"] for i in store.rating_items("r1")] == [3, 0, 5]
    a = store.next_rating_item("ada", batch="r1")
    b = store.next_rating_item("bob", batch="r1")
    assert (a["item_id"], a["segment"], b["item_id"]) == (ids[0], 3, ids[1])  # ada's lease keeps bob off item 0
    with pytest.raises(LabelConflict, match="leased"):
        store.add_rating(ids[0], 4, "bob")
    for bad in (0, 6, 2.5, True, "3"):
        with pytest.raises(ValueError, match="score must be a whole number 1-5"):
            store.add_rating(ids[0], bad, "ada")
    with pytest.raises(KeyError, match="no rating item"):
        store.add_rating(10_000, 3, "ada")
    store.add_rating(ids[0], 4, "ada", response_ms=700.0)
    with pytest.raises(LabelConflict, match="already has 1 rating"):
        store.add_rating(ids[0], 2, "cy")  # overlap 1
    store.add_rating(ids[1], None, "bob")  # a skip
    assert store.rating_progress(batch="r1", labeler="ada") == {
        "labelled": 1,
        "skipped": 1,
        "total": 3,
        "remaining": 1,
        "labels": 2,
        "mine": 1,
    }
    assert store.next_rating_item("ada", batch="r1")["item_id"] == ids[2]
    store.add_rating(ids[2], 1, "ada")
    assert store.next_rating_item("ada", batch="r1") is None
    undone = store.undo_last_rating("ada")
    assert (undone["item_id"], undone["score"], undone["segment"]) == (ids[2], 1, 5)
    assert store.next_rating_item("bob", batch="r1") is None  # leased back to ada
    assert store.next_rating_item("ada", batch="r1")["item_id"] == ids[2]
    store.add_rating(ids[2], 5, "ada")
    rows = store.ratings(batch="r1")
    assert [(r["item_id"], r["segment"], r["score"], r["labeler"]) for r in rows] == [
        (ids[0], 3, 4, "ada"),
        (ids[1], 0, None, "bob"),
        (ids[2], 5, 5, "ada"),
    ]
    assert rows[0]["response_ms"] == 700.0 and rows[0]["data_path"] == os.path.abspath(data)
    assert store.ratings(batch="other") == [] and store.labels() == []  # beside the comparisons, not among them
    assert store.data_paths(ratings=True) == [os.path.abspath(data)] and store.data_paths() == []

    held = store.next_rating_item("bob", batch="r1")  # nothing left for bob in r1 (ada rated the rest)
    assert held is None and store.rating_leases() == []
    counts = {(r["labeler"], r["batch"]): (r["ratings"], r["skips"]) for r in store.rater_counts()}
    assert counts == {("ada", "r1"): (2, 0), ("bob", "r1"): (0, 1)}

    store.set_setting("overlap", "2")  # two ratings per segment from different labelers
    (two,) = store.add_rating_items(data, [7], batch="r2")
    store.next_rating_item("ada", batch="r2")
    store.add_rating(two, 2, "ada")
    with pytest.raises(LabelConflict, match="already rated"):
        store.add_rating(two, 3, "ada")
    assert store.next_rating_item("ada", batch="r2") is None and store.next_rating_item("cy", batch="r2")["item_id"] == two
    store.add_rating(two, 3, "cy")
    assert store.rating_progress(batch="r2")["labelled"] == 1
    (three,) = store.add_rating_items(data, [6], batch="r3")
    assert store.next_rating_item("dan", batch="r3")["item_id"] == three
    leases = store.rating_leases()
    assert [(x["item_id"], x["segment"], x["labeler"]) for x in leases] == [(three, 6, "dan")]
    assert store.rating_leases(batch="r1") == [] and store.leases() == []  # not among the pairs' leases
    assert store.peek_rating_items("eve", 5, batch="r3") == []  # dan holds it
    assert store.release_rating_lease(three) == "dan" and store.release_rating_lease(three) is None
    assert [i["item_id"] for i in store.peek_rating_items("eve", 5, batch="r3")] == [three]  # servable again
    with pytest.raises(KeyError, match="no rating item"):
        store.release_rating_lease(10_000)


def test_ratings_round_trip_sqlite(tmp_path, point_file):
    with LabelStore(tmp_path / "labels.db") as store:
        _exercise_ratings(store, point_file)
    with LabelStore(tmp_path / "labels.db") as again:  # all of it on disk
        assert [r["score"] for r in again.ratings()] == [4, None, 5, 2, 3]


def test_ratings_round_trip_postgresql(postgres_url, point_file):  # noqa: F811
    import sqlalchemy as sa

    engine = sa.create_engine(store_url(postgres_url))
    with engine.begin() as conn:
        conn.exec_driver_sql("DROP TABLE IF EXISTS ratings, rating_items, labels, queries, settings, data_files CASCADE")
    engine.dispose()
    with LabelStore(postgres_url) as store:
        assert store.dialect == "postgresql"
        _exercise_ratings(store, point_file)
    with LabelStore(postgres_url) as again:
        assert [r["score"] for r in again.ratings()] == [4, None, 5, 2, 3]


def test_a_store_made_before_ratings_gets_their_tables_and_keeps_its_labels(tmp_path, point_file):
    db = tmp_path / "old.db"
    with LabelStore(db) as store:
        (qid,) = store.add_queries(point_file, [[0, 1]])
        store.add_label(qid, "right", "ada")
    with sqlite3.connect(db) as conn:  # the store as the previous version made it: no rating tables
        conn.execute("DROP TABLE ratings")
        conn.execute("DROP TABLE rating_items")
    with sqlite3.connect(db) as conn:
        tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    assert "ratings" not in tables and "labels" in tables
    with LabelStore(db) as store:
        assert [(r["query_id"], r["choice"]) for r in store.labels()] == [(qid, "right")]
        (item,) = store.add_rating_items(point_file, [2])
        store.add_rating(item, 3, "ada")
        assert [r["score"] for r in store.ratings()] == [3]
        assert [(r["query_id"], r["choice"]) for r in store.labels()] == [(qid, "right")]


def test_ratings_become_pairs_by_the_documented_rule():
    # scores {0: 4, 1: 2, 2: 4, 3: 5}, by hand: (0,1) 2 < 4 -> 0; (0,2) a tie, skipped; (0,3) 5 > 4 -> 1;
    # (1,2) 4 > 2 -> 1; (1,3) 5 > 2 -> 1; (2,3) 5 > 4 -> 1
    pairs, label, ties = ratings_to_pairs({3: 5.0, 1: 2.0, 0: 4.0, 2: 4.0})
    assert pairs.tolist() == [[0, 1], [0, 3], [1, 2], [1, 3], [2, 3]]
    assert label.tolist() == [0.0, 1.0, 1.0, 1.0, 1.0] and ties == 1
    pairs, label, _ = ratings_to_pairs({0: 4.0, 1: 2.0, 2: 4.0, 3: 5.0}, min_gap=2)  # differences 2 and 3 only
    assert pairs.tolist() == [[0, 1], [1, 2], [1, 3]] and label.tolist() == [0.0, 1.0, 1.0]
    pairs, label, _ = ratings_to_pairs({0: 4.0, 1: 2.0, 2: 4.0, 3: 5.0}, max_pairs=2, seed=0)
    assert len(pairs) == 2 and all(p in [[0, 1], [0, 3], [1, 2], [1, 3], [2, 3]] for p in pairs.tolist())
    assert ratings_to_pairs({0: 3.0, 1: 3.0})[0].shape == (0, 2)
    with pytest.raises(ValueError, match="min_gap must be a finite number >= 0"):
        ratings_to_pairs({0: 1.0}, min_gap=-1)


def test_ratings_export_to_the_comparisons_dataset_format(tmp_path, point_file, capsys):
    from sb3_cpl.cli import main

    db = tmp_path / "labels.db"
    store = LabelStore(db, overlap=2)
    items = dict(zip([0, 1, 2, 3, 4], store.add_rating_items(point_file, [0, 1, 2, 3, 4])))
    given = {0: [("ada", 5), ("bob", 3)], 1: [("ada", 2)], 2: [("bob", 4)], 3: [("ada", 5)], 4: [("ada", None)]}
    for segment, votes in given.items():
        for who, score in votes:
            store.add_rating(items[segment], score, who, response_ms=300.0)
    # the means: 0 -> 4, 1 -> 2, 2 -> 4, 3 -> 5 (4: skipped only): the hand case above
    data = ratings_to_dataset(store, point_file)
    assert data.pairs.tolist() == [[0, 1], [0, 3], [1, 2], [1, 3], [2, 3]]
    assert data.label.tolist() == [0.0, 1.0, 1.0, 1.0, 1.0]
    meta = data.metadata["labels"]
    assert meta["feedback"] == "rating" and meta["labelers"] == ["ada", "bob"] and "ties" in meta["rule"]
    assert meta["counts"] == {
        "ratings": 5,
        "skips": 1,
        "segments": 4,
        "pairs": 5,
        "ties": 1,
        "scores": {"1": 0, "2": 1, "3": 1, "4": 1, "5": 2},
    }
    (qid,) = store.add_queries(point_file, [[0, 1]])
    store.add_label(qid, "left", "ada")
    compared = labels_to_dataset(store, point_file)
    store.close()

    out, raw = tmp_path / "rated.npz", tmp_path / "ratings.csv"
    args = ["label", "export", "--store", str(db), "--data", point_file, "--out", str(out), "--feedback", "rating"]
    assert main([*args, "--raw", str(raw)]) == 0, capsys.readouterr().err
    back = PreferenceDataset.load(out)
    np.testing.assert_array_equal(back.pairs, data.pairs)
    np.testing.assert_array_equal(back.label, data.label)
    # the format of the comparisons' export: the same segments, arrays and dtypes; only the pairs and labels differ
    np.testing.assert_array_equal(back.obs, compared.obs)
    assert (back.pairs.dtype, back.label.dtype) == (compared.pairs.dtype, compared.label.dtype)
    assert back.score is None and compared.score is None and back.metadata["teacher"] == "human"
    lines = raw.read_text().splitlines()
    assert lines[0].startswith("rating_id,item_id,batch,data_path,segment,labeler,score") and len(lines) == 7  # 6 ratings
    assert lines[-1].split(",")[6] == ""  # the skip
    assert main([*args, "--out", str(tmp_path / "gap.npz"), "--min-gap", "2"]) == 0
    assert PreferenceDataset.load(tmp_path / "gap.npz").pairs.tolist() == [[0, 1], [1, 2], [1, 3]]
    assert main([*args, "--out", str(tmp_path / "none.npz"), "--min-gap", "9"]) == 2
    assert "give no pair" in capsys.readouterr().err
    assert main([*args, "--out", str(tmp_path / "two.npz"), "--max-pairs", "2"]) == 0
    two = PreferenceDataset.load(tmp_path / "two.npz")
    assert len(two.pairs) == 2 and set(map(tuple, two.pairs.tolist())) <= set(map(tuple, data.pairs.tolist()))
    compare = ["label", "export", "--store", str(db), "--data", point_file, "--out", str(tmp_path / "c.npz")]
    assert main([*compare, "--min-gap", "1"]) == 2
    assert "--min-gap and --max-pairs apply with --feedback rating only" in capsys.readouterr().err
    with LabelStore(tmp_path / "empty.db") as empty, pytest.raises(NoLabelsError, match="no ratings"):
        ratings_to_dataset(empty, point_file)


def test_rating_api(tmp_path, point_file, renderer):
    store = LabelStore(tmp_path / "labels.db")
    with pytest.raises(ValueError, match="feedback must be one of comparison, rating"):
        serve_in_thread(store, feedback="stars", renderer=renderer)
    with serve_in_thread(store, data=[point_file], n_pairs=3, feedback="rating", renderer=renderer) as h:
        c = httpx.Client(base_url=h.url, timeout=60)
        assert 'data-score="5"' in c.get("/").text
        assert len(store.rating_items()) == 3 and store.queries() == []  # segments to rate, no pairs
        r = c.get("/api/rate/next", params={"labeler": "ada"})
        assert r.status_code == 200
        body = r.json()
        assert body["clip"]["segment"] == store.rating_items()[0]["segment"] and body["clip"]["kind"] == "image"
        assert body["progress"]["total"] == 3 and body["progress"]["feedback"] == "rating"
        assert c.get(body["clip"]["clip"]).status_code == 200
        item = body["item_id"]

        def post(payload, **kw):
            return c.post("/api/rate", params={"labeler": "ada"}, json=payload, **kw)

        for bad in (0, 6, 2.5, "4", True):
            r = post({"item_id": item, "score": bad})
            assert r.status_code == 422 and "'score' must be 1, 2, 3, 4 or 5" in r.json()["detail"], bad
        assert post({"item_id": "x", "score": 3}).status_code == 422
        assert post({"item_id": 99_999, "score": 3}).status_code == 404
        r = post({"item_id": item, "score": 3}, headers={"origin": "http://evil.example"})
        assert r.status_code == 403
        r = c.get("/api/rate/next", params={"labeler": "eve"}, headers={"sec-fetch-site": "cross-site"})
        assert r.status_code == 403  # it leases: another page cannot hold the clips
        assert c.post("/api/rate", params={"labeler": "bob"}, json={"item_id": item, "score": 1}).status_code == 409
        r = post({"item_id": item, "score": 4, "response_ms": 120.0, "next": True})
        assert r.status_code == 200 and r.json()["next"]["item_id"] != item and r.json()["progress"]["labelled"] == 1
        undo = c.post("/api/rate/undo", params={"labeler": "ada"}, json={})
        assert undo.status_code == 200 and undo.json()["undone"]["score"] == 4
        assert c.get("/api/rate/next", params={"labeler": "ada"}).json()["item_id"] == item  # served again
        assert post({"item_id": item, "score": 2}).status_code == 200
        assert c.get("/api/progress", params={"labeler": "ada"}).json()["mine"] == 1
        c.close()
    assert [(r["item_id"], r["score"], r["labeler"], r["response_ms"]) for r in store.ratings()] == [(item, 2, "ada", None)]
    with serve_in_thread(store, renderer=renderer) as h:  # a comparisons server does not serve ratings
        assert httpx.get(h.url + "/api/rate/next").status_code == 404
    store.close()


def test_the_rating_page_records_scores_by_key(tmp_path, point_file, renderer):
    """Keys 1-5 rate the clip shown, s skips, u undoes; a person sees the clip and the five score buttons."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    from benchmarks.browser import wait_for
    from tests.test_label_admin import _in_view
    from tests.test_label_page import make_driver, press

    store = LabelStore(tmp_path / "labels.db")
    ids = store.add_rating_items(point_file, [4, 1, 6], batch="b")
    driver = make_driver(1280, 800)
    try:
        with serve_in_thread(store, batch="b", feedback="rating", renderer=renderer) as h:
            driver.get(h.url + "/?labeler=ada")
            wait_for(driver, "window.sb3cpl.state === 'ready'", timeout=120)
            assert driver.execute_script("return window.sb3cpl.itemId") == ids[0]
            img = driver.find_element(By.CSS_SELECTOR, "#clip-one img")
            assert img.get_attribute("src").endswith("/4") and _in_view(driver, img)
            buttons = driver.find_elements(By.CSS_SELECTOR, "#choices button[data-score]")
            assert [b.text for b in buttons[:5]] == ["1", "2", "3", "4", "5"]
            assert all(_in_view(driver, b) for b in buttons)
            assert "steps" in driver.find_element(By.ID, "steps-one").text
            shot = os.environ.get("SB3_CPL_SCREENSHOT_RATE") or str(tmp_path / "label_rate.png")
            assert driver.save_screenshot(shot)
            press(driver, "4")
            assert driver.execute_script("return window.sb3cpl.itemId") == ids[1]
            press(driver, "u")  # undone: the first clip again
            assert driver.execute_script("return window.sb3cpl.itemId") == ids[0]
            press(driver, "2")
            press(driver, "s")  # the second clip: skipped
            assert "1 / 3 rated · 1 skipped · you: 2" in driver.find_element(By.ID, "progress-text").text
            buttons = driver.find_elements(By.CSS_SELECTOR, 'button[data-score="5"]')
            buttons[0].click()  # the third clip, by the button
            wait_for(driver, "window.sb3cpl.state === 'done'")
            title = driver.find_element(By.ID, "done-title")
            assert title.text == "Nothing left to rate" and _in_view(driver, title)
            assert not driver.find_element(By.ID, "choices").is_displayed()
            ActionChains(driver).send_keys("3").perform()  # nothing left: a key only asks again
    finally:
        driver.quit()
    rows = store.ratings(batch="b")
    assert [(r["item_id"], r["segment"], r["score"], r["labeler"]) for r in rows] == [
        (ids[0], 4, 2, "ada"),
        (ids[1], 1, None, "ada"),
        (ids[2], 6, 5, "ada"),
    ]
    assert all(r["response_ms"] is not None and r["response_ms"] >= 0 for r in rows)
    store.close()


def test_the_rating_page_clip_controls_by_key(tmp_path, segments):  # noqa: F811
    """The rating page's clip (a video) has the pair page's controls: Space pauses, '.' and ',' step one frame on and
    back, ']' and '[' change the speed, the slider scrubs; none of them rates, and the speed stays for the next clip."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    from benchmarks.browser import wait_for
    from tests.test_label_admin import _in_view
    from tests.test_label_page import make_driver, press

    store = LabelStore(tmp_path / "labels.db")
    ids = store.add_rating_items(segments, [0, 1], batch="b")
    driver = make_driver(1280, 800)

    def keys(k: str) -> None:
        ActionChains(driver).send_keys(k).perform()

    def clip(expr: str):
        return driver.execute_script(f"const v = document.querySelector('#clip-one video'); return {expr}")

    try:
        with serve_in_thread(store, batch="b", feedback="rating", clip_size=64, fps=10) as h:
            driver.get(h.url + "/?labeler=ada")
            wait_for(driver, "window.sb3cpl.state === 'ready'", timeout=120)
            controls = driver.find_element(By.ID, "controls")
            assert controls.is_displayed() and _in_view(driver, controls)
            buttons = driver.find_elements(By.CSS_SELECTOR, "#choices button[data-score]")
            assert len(buttons) == 7 and all(_in_view(driver, b) for b in buttons)  # the scores stay in view too
            shot = os.environ.get("SB3_CPL_SCREENSHOT_RATE_VIDEO") or str(tmp_path / "label_rate_video.png")
            assert driver.save_screenshot(shot)
            wait_for(driver, "document.querySelector('#clip-one video').currentTime > 0")
            keys(" ")
            wait_for(driver, "document.querySelector('#clip-one video').paused")
            assert "Play" in driver.find_element(By.ID, "play-button").text
            settled = "!document.querySelector('#clip-one video').seeking"
            driver.execute_script("document.querySelector('#clip-one video').currentTime = 0.3")  # on a frame (10 fps)
            wait_for(driver, settled)
            keys(".")
            wait_for(driver, settled)
            assert clip("v.currentTime") == pytest.approx(0.4, abs=0.02)  # one frame (1/fps) on
            keys(",")
            wait_for(driver, settled)
            assert clip("v.currentTime") == pytest.approx(0.3, abs=0.02)  # and back
            keys("]")
            keys("]")
            assert clip("v.playbackRate") == 2.0 and driver.find_element(By.ID, "speed").text == "2x"
            keys("[")
            assert clip("v.playbackRate") == 1.5
            driver.execute_script(
                "const s = document.getElementById('scrub'); s.value = '500'; s.dispatchEvent(new Event('input'))"
            )
            wait_for(driver, "!document.querySelector('#clip-one video').seeking")
            # half-way, to the frame (a seek lands on a frame of the 10 fps clip)
            assert clip("v.currentTime") == pytest.approx(0.5 * clip("v.duration"), abs=0.11) and clip("v.paused")
            assert store.ratings(batch="b") == []  # the control keys rate nothing
            press(driver, "3")
            assert driver.execute_script("return window.sb3cpl.itemId") == ids[1]
            assert clip("v.playbackRate") == 1.5 and not clip("v.paused")  # the speed stays, the next clip plays
    finally:
        driver.quit()
    assert [(r["item_id"], r["score"]) for r in store.ratings(batch="b")] == [(ids[0], 3)]
    store.close()


def test_the_plot_of_a_segment_has_labelled_axes_and_a_legend(tmp_path):
    """A segment without a simulator state (the toy's) is shown as a plot: its axes carry ticks and names (text
    below and left of the plot's box) and a legend right of the box shows a swatch of every line's colour."""
    from PIL import Image

    from sb3_cpl.label.render import _PALETTE, plot_segment

    data = make_point_dataset(n_episodes=6, episode_length=10, segment_length=5, n_pairs=4, seed=0)
    img = np.asarray(Image.open(plot_segment(data, 2, tmp_path / "plot")).convert("RGB")).astype(int)
    grey = np.all(img == (210, 210, 210), axis=2)  # the box's outline
    cols = np.flatnonzero(grey.sum(axis=0) > 20)
    left, right = cols.min(), cols.max()
    rows = np.flatnonzero(grey[:, right])  # the right edge (lines drawn over it hide a few of its pixels)
    top, bottom = rows.min(), rows.max()
    text = (img.max(axis=2) - img.min(axis=2) < 15) & (img.sum(axis=2) < 3 * 150)  # grey ink (and the black reward)
    assert text[bottom + 4 :, left:right].sum() > 30  # the x ticks and "step"
    assert text[top:bottom, : left - 2].sum() > 30  # the y ticks and "scaled value"
    legend = img[:, right + 2 :]
    for d in range(data.obs.shape[-1]):
        assert np.all(legend == _PALETTE[d], axis=2).sum() >= 10, f"no swatch of obs {d} in the legend"
    assert np.all(legend == (0, 0, 0), axis=2).sum() >= 20  # the reward's
    assert img.shape[1] - right > 40  # the legend's column has room for its names


def test_the_admin_page_shows_ratings_releases_a_held_clip_and_downloads_them(tmp_path, point_file, renderer):
    from selenium.webdriver.common.by import By

    from benchmarks.browser import wait_for
    from tests.test_label_admin import ADMIN, _in_view, _inside_its_card
    from tests.test_label_page import make_driver

    store = LabelStore(tmp_path / "labels.db")
    items = store.add_rating_items(point_file, [0, 1, 2, 3], batch="b")
    for item, who, score in ((items[0], "ada", 5), (items[1], "ada", 2), (items[2], "bob", None)):
        store.add_rating(item, score, who)
    assert store.next_rating_item("cy", batch="b")["item_id"] == items[3]
    with serve_in_thread(store, batch="b", feedback="rating", renderer=renderer, admin_token=ADMIN) as h:
        c = httpx.Client(base_url=h.url, timeout=60, headers={"Authorization": f"Bearer {ADMIN}"})
        s = c.get("/api/admin/summary").json()["ratings"]
        assert s["progress"]["labels"] == 3 and [x["item_id"] for x in s["leases"]] == [items[3]]
        assert {x["labeler"]: (x["ratings"], x["skips"]) for x in s["labelers"]} == {"ada": (2, 0), "bob": (0, 1)}
        data_id = s["data"][0]["id"]
        r = c.get("/api/admin/export/dataset", params={"data": data_id, "feedback": "rating"})
        assert r.status_code == 200 and "point_ratings.npz" in r.headers["content-disposition"]
        (tmp_path / "dl.npz").write_bytes(r.content)
        assert PreferenceDataset.load(tmp_path / "dl.npz").pairs.tolist() == [[0, 1]]  # 5 against 2: one pair
        assert PreferenceDataset.load(tmp_path / "dl.npz").label.tolist() == [0.0]
        r = c.get("/api/admin/export/raw", params={"feedback": "rating"})
        assert r.status_code == 200 and r.text.splitlines()[0].startswith("rating_id,") and len(r.text.splitlines()) == 4
        assert c.get("/api/admin/export/raw", params={"feedback": "stars"}).status_code == 422
        c.close()
        driver = make_driver(1400, 1000)
        try:
            driver.get(h.url + f"/admin?admin_token={ADMIN}")
            wait_for(driver, "window.sb3cpl.state === 'ready'", timeout=60)
            card = driver.find_element(By.ID, "ratings-card")
            assert card.is_displayed()
            driver.execute_script("arguments[0].scrollIntoView()", card)
            assert "2 / 4 segments rated" in driver.find_element(By.ID, "ratings-progress").text
            cells = [td.text for td in driver.find_elements(By.CSS_SELECTOR, "#raters tbody td")]
            assert cells[:4] == ["ada", "b", "2", "0"]
            button = driver.find_element(By.CSS_SELECTOR, f'button[data-release-item="{items[3]}"]')
            link = driver.find_element(By.CSS_SELECTOR, "#rating-downloads a.rating-dataset-link")
            for element in (button, link, driver.find_element(By.ID, "raw-ratings-link")):
                assert _in_view(driver, element) and _inside_its_card(driver, element), element.text
            button.click()
            wait_for(driver, "document.getElementById('rating-leases-empty').hidden === false")
            assert "released clip" in driver.find_element(By.ID, "status").text
            assert store.rating_leases() == []
        finally:
            driver.quit()
    store.close()
