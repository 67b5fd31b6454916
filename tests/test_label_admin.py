"""The admin page: its store queries (SQLite and PostgreSQL), its token, its JSON, the lease release, the downloads,
and the page in Debian's Chromium (``SB3_CPL_SCREENSHOT_ADMIN=docs/label_admin.png`` refreshes the docs' picture)."""

from __future__ import annotations

import csv
import io
import os
import time

import httpx
import numpy as np
import pytest

from sb3_cpl.data.dataset import PreferenceDataset
from sb3_cpl.label.admin import admin_summary, labels_per_hour, pairwise_agreement
from sb3_cpl.label.export import labels_to_dataset
from sb3_cpl.label.server import serve_in_thread
from sb3_cpl.label.store import LabelStore, store_url
from tests.test_label_store import postgres_url  # noqa: F401  (the fixture: a throwaway PostgreSQL server)

ADMIN = "adm1n-s3cret"


def _team_labels(store: LabelStore, data: str) -> list[int]:
    """Three labelers, overlap 3, on 5 queries (hand-counted below)."""
    store.set_setting("overlap", "3")
    ids = store.add_queries(data, [[0, 1], [2, 3], [4, 5], [1, 2], [3, 4]], batch="b1")
    t0 = 1_800_000_000.0  # a fixed clock: 2027-01-15 08:00:00 UTC
    given = {
        ids[0]: [("ada", "left", 0), ("bob", "left", 60), ("cy", "right", 120)],
        ids[1]: [("ada", "right", 600), ("bob", "equal", 660)],
        ids[2]: [("ada", "equal", 1200), ("bob", "equal", 1260), ("cy", "equal", 1320)],
        ids[3]: [("ada", "skip", 4000), ("cy", "left", 4100)],
    }
    for qid, rows in given.items():
        for who, choice, dt in rows:
            store.add_label(qid, choice, who, response_ms=500.0, created=t0 + dt)
    return ids


def _check_summary(store: LabelStore, data: str) -> None:
    ids = _team_labels(store, data)
    q = store.next_query("dan", batch="b1")  # the oldest open query: ids[1] (ids[0] has its 3 labels)
    assert q is not None and q["query_id"] == ids[1]
    leases = store.leases(batch="b1")
    assert [(lease["query_id"], lease["labeler"]) for lease in leases] == [(q["query_id"], "dan")]
    assert leases[0]["expires"] > time.time() and (leases[0]["first"], leases[0]["second"]) == (q["first"], q["second"])
    assert store.leases(batch="other") == []
    counts = {(r["labeler"], r["batch"]): (r["labels"], r["skips"]) for r in store.labeler_counts()}
    assert counts == {("ada", "b1"): (3, 1), ("bob", "b1"): (3, 0), ("cy", "b1"): (3, 0)}
    ada = next(r for r in store.labeler_counts(batch="b1") if r["labeler"] == "ada")
    assert (ada["first"], ada["last"]) == (1_800_000_000.0, 1_800_004_000.0)

    now = 1_800_000_000.0 + 4200
    s = admin_summary(store, batch="b1", now=now)
    # shared labels: q0 ada-bob agree, ada-cy no, bob-cy no; q1 ada-bob no; q2 all three agree (3); q3 ada skipped
    assert s["agreement"]["overall"] == {"pairs": 7, "agree": 4, "fraction": 4 / 7}
    assert {tuple(a["labelers"]): (a["queries"], a["agree"]) for a in s["agreement"]["by_labelers"]} == {
        ("ada", "bob"): (3, 2),
        ("ada", "cy"): (2, 1),
        ("bob", "cy"): (2, 1),
    }
    # answers per hour (skips counted): 08:00-09:00 has 8, 09:00-10:00 has ada's skip and cy's left
    hours = {h["hour"]: h["labels"] for h in s["rate"]["hours"]}
    assert len(hours) == 24 and hours[1_800_000_000] == 8 and hours[1_800_003_600] == 2
    assert s["rate"]["last_hour"] == 6  # in (t0 + 600, t0 + 4200]: bob's q1, the three of q2, ada's skip, cy's left
    by = s["rate"]["by_labeler"]
    assert by["ada"]["pace_per_hour"] == pytest.approx(3 / 4000 * 3600)
    assert s["progress"]["labels"] == 10 and s["progress"]["total"] == 5
    assert [lease["query_id"] for lease in s["leases"]] == [q["query_id"]]

    assert store.release_lease(q["query_id"]) == "dan"
    assert store.leases() == [] and store.release_lease(q["query_id"]) is None
    assert store.next_query("eve", batch="b1")["query_id"] == q["query_id"]  # servable again
    with pytest.raises(KeyError, match="no query with id 99999"):
        store.release_lease(99_999)


def _rows(*given: tuple[int, str, str, float]) -> list[dict]:
    return [{"query_id": q, "labeler": who, "choice": c, "created": t} for q, who, c, t in given]


def test_agreement_and_rate_by_hand():
    rows = _rows((1, "a", "left", 0), (1, "b", "left", 1), (1, "c", "right", 2), (2, "a", "equal", 3600))
    rows += _rows((2, "b", "left", 3601), (3, "a", "skip", 3602), (3, "b", "right", 3603))
    out = pairwise_agreement(rows)
    assert out["overall"] == {"pairs": 4, "agree": 1, "fraction": 0.25}  # q1: ab yes, ac no, bc no; q2: ab no
    assert out["by_labelers"][0] == {"labelers": ["a", "b"], "queries": 2, "agree": 1, "fraction": 0.5}
    assert pairwise_agreement(_rows((1, "a", "left", 0)))["overall"]["fraction"] is None
    rate = labels_per_hour(rows, now=3605, hours=2)
    assert rate["hours"] == [{"hour": 0, "labels": 3}, {"hour": 3600, "labels": 4}]
    assert rate["last_hour"] == 4  # (5, 3605]: the four at 3600..3603
    assert rate["by_labeler"]["a"] == {"last_hour": 2, "pace_per_hour": 2 / 3602 * 3600}
    assert rate["by_labeler"]["c"] == {"last_hour": 0, "pace_per_hour": None}
    with pytest.raises(ValueError, match="hours must be >= 1"):
        labels_per_hour(rows, hours=0)


def test_admin_summary_sqlite(tmp_path, point_file):
    with LabelStore(tmp_path / "labels.db") as store:
        _check_summary(store, point_file)


def test_admin_summary_postgresql(postgres_url, point_file):  # noqa: F811
    import sqlalchemy as sa

    engine = sa.create_engine(store_url(postgres_url))
    with engine.begin() as conn:
        conn.exec_driver_sql("DROP TABLE IF EXISTS labels, queries, settings, data_files, accounts CASCADE")
    engine.dispose()
    with LabelStore(postgres_url) as store:
        assert store.dialect == "postgresql"
        _check_summary(store, point_file)


def test_admin_api_token_release_and_downloads(tmp_path, point_file, renderer):
    store = LabelStore(tmp_path / "labels.db")
    ids = _team_labels(store, point_file)
    ada = store.add_account("ada")
    store.set_priority([ids[4]], [10.0])  # served first to whoever may have it
    with serve_in_thread(tmp_path / "other.db", renderer=renderer) as off:  # no admin token: no admin page
        r = httpx.get(off.url + "/api/admin/summary", headers={"Authorization": f"Bearer {ADMIN}"})
        assert r.status_code == 404 and "--admin-token-file" in r.json()["detail"]
    with serve_in_thread(store, batch="b1", renderer=renderer, admin_token=ADMIN) as h:
        for path in ("/admin", "/api/admin/summary", "/admin/static/admin.js", "/api/admin/export/raw"):
            assert httpx.get(h.url + path).status_code == 401, path
            assert httpx.get(h.url + path, headers={"Authorization": f"Bearer {ada}"}).status_code == 401, path
            assert httpx.get(h.url + path, params={"admin_token": "wrong"}).status_code == 401, path
        assert httpx.post(h.url + "/api/admin/release", json={"query_id": ids[4]}).status_code == 401
        assert httpx.get(h.url + "/api/progress", headers={"Authorization": f"Bearer {ADMIN}"}).status_code == 401

        c = httpx.Client(base_url=h.url, timeout=60)
        r = c.get("/admin", params={"admin_token": ADMIN})  # the link, once; then the cookie
        assert r.status_code == 200 and 'id="leases"' in r.text and c.cookies.get("sb3cpl_admin") == ADMIN
        s = c.get("/api/admin/summary").json()
        assert s["agreement"]["overall"]["pairs"] == 7 and s["progress"]["total"] == 5
        assert [d["name"] for d in s["data"]] == ["point.npz"]

        leased = httpx.get(h.url + "/api/next", headers={"Authorization": f"Bearer {ada}"}, timeout=60).json()
        assert leased["labeler"] == "ada" and leased["query_id"] == ids[4]  # ada has labelled ids[0..3]
        assert [p["query_id"] for p in store.peek_queries("bob", 5, batch="b1")] == [ids[3]]  # ids[4]: ada's
        s = c.get("/api/admin/summary").json()
        assert [(lease["query_id"], lease["labeler"]) for lease in s["leases"]] == [(ids[4], "ada")]

        evil = {"origin": "http://evil.example"}
        r = c.post("/api/admin/release", json={"query_id": ids[4]}, headers=evil)
        assert r.status_code == 403 and "evil.example" in r.json()["detail"]
        r = c.post("/api/admin/release", json={"query_id": ids[4]}, headers={"sec-fetch-site": "cross-site"})
        assert r.status_code == 403
        r = c.post("/api/admin/release", content=b'{"query_id": 5}', headers={"content-type": "text/plain"})
        assert r.status_code == 415
        assert store.leases()[0]["labeler"] == "ada"  # none of those released it
        assert c.post("/api/admin/release", json={"query_id": "x"}).status_code == 422
        assert c.post("/api/admin/release", json={"query_id": 99_999}).status_code == 404
        r = c.post("/api/admin/release", json={"query_id": ids[4]}, headers={"origin": h.url})
        assert r.status_code == 200 and r.json() == {"query_id": ids[4], "released": "ada"}
        assert store.leases() == [] and [p["query_id"] for p in store.peek_queries("bob", 1, batch="b1")] == [ids[4]]

        data_id = s["data"][0]["id"]
        r = c.get("/api/admin/export/dataset", params={"data": data_id, "combine": "majority"})
        assert r.status_code == 200 and "point_labels.npz" in r.headers["content-disposition"]
        (tmp_path / "dl.npz").write_bytes(r.content)
        got = PreferenceDataset.load(tmp_path / "dl.npz")
        want = labels_to_dataset(store, point_file, batch="b1", combine="majority")
        np.testing.assert_array_equal(got.pairs, want.pairs)
        np.testing.assert_allclose(got.label, want.label)
        np.testing.assert_array_equal(got.pairs, [[0, 1], [4, 5], [1, 2]])  # q1 (a tie, right vs equal) dropped
        assert c.get("/api/admin/export/dataset", params={"data": "nope"}).status_code == 404
        assert c.get("/api/admin/export/dataset", params={"data": data_id, "combine": "median"}).status_code == 422
        r = c.get("/api/admin/export/raw")
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
        rows = list(csv.DictReader(io.StringIO(r.text)))
        assert len(rows) == 10 and rows[0]["labeler"] == "ada" and rows[0]["choice"] == "left"
        c.close()
    store.close()


def test_the_serve_command_reads_the_admin_token_from_a_file_or_the_environment(tmp_path, monkeypatch, capsys):
    from sb3_cpl.cli import _label_admin_token, main

    monkeypatch.delenv("SB3_CPL_LABEL_ADMIN_TOKEN", raising=False)
    assert _label_admin_token(None) is None
    monkeypatch.setenv("SB3_CPL_LABEL_ADMIN_TOKEN", "from-env")
    assert _label_admin_token(None) == "from-env"
    (tmp_path / "admin").write_text("from-file\n")
    assert _label_admin_token(str(tmp_path / "admin")) == "from-file"
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(ValueError, match="the admin token file .* is empty"):
        _label_admin_token(str(tmp_path / "empty"))
    db = tmp_path / "l.db"
    assert main(["label", "serve", "--store", str(db), "--admin-token-file", str(tmp_path / "nope")]) == 2
    assert f"cannot read the admin token file {tmp_path / 'nope'}" in capsys.readouterr().err
    assert not db.exists()
    # never the token itself on the command line: what follows the flag is a file's name (argparse's abbreviation)
    assert main(["label", "serve", "--store", str(db), "--admin-token", "s3cret"]) == 2
    assert "cannot read the admin token file s3cret" in capsys.readouterr().err
    assert main(["label", "serve", "--store", str(db), "--feedback", "rating", "--query", "disagreement"]) == 2
    assert "--feedback rating rates single segments" in capsys.readouterr().err
    assert not db.exists()


def _in_view(driver, element) -> bool:
    """Whether a person sees the element: displayed (computed style), its whole box inside the window."""
    top, left, bottom, right, width, height, view_h, view_w, visibility = driver.execute_script(
        "const r = arguments[0].getBoundingClientRect(); const s = getComputedStyle(arguments[0]);"
        "return [r.top, r.left, r.bottom, r.right, r.width, r.height, window.innerHeight, window.innerWidth,"
        " s.visibility];",
        element,
    )
    inside = top >= 0 and left >= 0 and bottom <= view_h and right <= view_w
    return element.is_displayed() and visibility == "visible" and width > 0 and height > 0 and inside


def _inside_its_card(driver, element) -> bool:
    """Whether the element's box lies inside the box of its card (not spilling over its edge)."""
    return driver.execute_script(
        "const r = arguments[0].getBoundingClientRect(); const c = arguments[0].closest('.card').getBoundingClientRect();"
        "return r.left >= c.left && r.right <= c.right && r.top >= c.top && r.bottom <= c.bottom;",
        element,
    )


def test_admin_page_in_the_browser(tmp_path, point_file, renderer):
    """What an admin sees at 1400x1000: the labelers' counts, the held lease with a Release button that frees it,
    the agreement, the labels per hour, the download links; the screenshot goes to docs/label_admin.png."""
    from selenium.webdriver.common.by import By

    from benchmarks.browser import wait_for
    from tests.test_label_page import make_driver

    store = LabelStore(tmp_path / "labels.db")
    ids = _team_labels(store, point_file)
    now = time.time()
    with store.engine.begin() as conn:  # the labels as given over the last hours (the fixed clock is long ago)
        conn.exec_driver_sql(f"UPDATE labels SET created = created - 1800000000 + {now - 4300}")
    assert store.next_query("dan", batch="b1")["query_id"] == ids[1]
    driver = make_driver(1400, 1000)
    try:
        with serve_in_thread(store, batch="b1", renderer=renderer, admin_token=ADMIN) as h:
            driver.get(h.url + "/admin")
            assert "admin token" in driver.page_source  # 401 without the token
            driver.get(h.url + f"/admin?admin_token={ADMIN}")
            wait_for(driver, "window.sb3cpl.state === 'ready'", timeout=60)
            cells = [td.text for td in driver.find_elements(By.CSS_SELECTOR, "#labelers tbody td")]
            assert cells[:4] == ["ada", "b1", "3", "1"] and "bob" in cells and "cy" in cells
            assert driver.find_element(By.ID, "agreement-overall").text == "57% agree (4 of 7 shared labels)"
            assert "labels in the last hour" in driver.find_element(By.ID, "rate-last").text
            bars = driver.find_elements(By.CSS_SELECTOR, "#hours .h")
            assert len(bars) == 24 and sum(b.size["height"] > 2 for b in bars) >= 2
            # the chart reads without hovering: clock labels under the bars (every 3rd hour, the last one the current
            # hour), the count above each non-empty bar, the scale's top
            ticks = [t.text for t in driver.find_elements(By.CSS_SELECTOR, "#hour-axis span")]
            hour = time.strftime("%H:00", time.gmtime(now))
            assert len(ticks) == 24 and ticks[-1] == hour and sum(bool(t) for t in ticks) == 8, ticks
            counts = [driver.execute_script("return getComputedStyle(arguments[0], '::before').content", b) for b in bars]
            shown = [c.strip('"') for c in counts if c not in ("none", "normal", "")]
            assert sum(map(int, shown)) == sum(int(b.get_attribute("data-n") or 0) for b in bars) > 0
            top = max(int(c) for c in shown)
            assert driver.find_element(By.ID, "hours-top").text == f"{top} / h"
            button = driver.find_element(By.CSS_SELECTOR, f'button[data-release="{ids[1]}"]')
            row = driver.find_element(By.CSS_SELECTOR, "#leases tbody tr").text
            assert "dan" in row and "#2 vs #3" in row
            links = driver.find_elements(By.CSS_SELECTOR, "#downloads a.dataset-link")
            assert [a.text for a in links] == ["Training dataset (.npz) for point.npz"]
            assert "combine=mean" in links[0].get_attribute("href")
            for element in (
                driver.find_element(By.ID, "labelers"),
                driver.find_element(By.ID, "agreement-overall"),
                driver.find_element(By.ID, "hours"),
                button,
                links[0],
                driver.find_element(By.ID, "raw-link"),
            ):
                assert _in_view(driver, element), element.get_attribute("id") or element.text
                assert _inside_its_card(driver, element), element.get_attribute("id") or element.text
            assert not driver.find_element(By.ID, "ratings-card").is_displayed()  # no ratings in this store
            shot = os.environ.get("SB3_CPL_SCREENSHOT_ADMIN") or str(tmp_path / "label_admin.png")
            os.makedirs(os.path.dirname(os.path.abspath(shot)), exist_ok=True)
            assert driver.save_screenshot(shot)
            button.click()
            wait_for(driver, "document.getElementById('leases-empty').hidden === false")
            assert driver.find_element(By.ID, "leases-empty").is_displayed()
            assert "released query" in driver.find_element(By.ID, "status").text
            assert store.leases() == [] and store.next_query("eve", batch="b1")["query_id"] == ids[1]
    finally:
        driver.quit()
    store.close()


def test_the_serve_command_starts_the_admin_page_and_the_rating_page(tmp_path, point_file):
    """``sb3-cpl label serve --feedback rating --admin-token-file FILE``, end to end: the printed address names the
    admin page (never its token), the page rates clips, and the admin JSON answers the file's token only."""
    import signal
    import subprocess
    import sys

    from tests.test_label_server import _free_port

    (tmp_path / "admin.txt").write_text(ADMIN + "\n")
    port = _free_port()
    cmd = [sys.executable, "-m", "sb3_cpl.cli", "label", "serve", "--store", str(tmp_path / "l.db"), "--port", str(port)]
    cmd += ["--data", point_file, "--pairs", "3", "--feedback", "rating", "--admin-token-file", str(tmp_path / "admin.txt")]
    env = {k: v for k, v in os.environ.items() if k != "SB3_CPL_LABEL_ADMIN_TOKEN"}
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.time() + 90
        while True:
            try:
                if httpx.get(url + "/api/progress", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.2)
            assert proc.poll() is None and time.time() < deadline, "the server did not start"
        r = httpx.get(url + "/api/rate/next", params={"labeler": "ada"}, timeout=60)
        assert r.status_code == 200 and r.json()["progress"]["total"] == 3
        assert httpx.get(url + "/api/admin/summary").status_code == 401
        s = httpx.get(url + "/api/admin/summary", headers={"Authorization": f"Bearer {ADMIN}"}).json()
        assert [x["labeler"] for x in s["ratings"]["leases"]] == ["ada"]
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        out = proc.communicate(timeout=60)[0].decode()
    assert f"admin page: {url}/admin?admin_token=<the admin token>" in out and ADMIN not in out
