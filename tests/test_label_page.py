"""The labeling page in a real headless Chromium (Debian's chromium + chromium-driver, driven by selenium).

Set ``SB3_CPL_SCREENSHOT=docs/label_page.png`` to refresh the README's screenshot (otherwise it goes to a temp dir).
"""

from __future__ import annotations

import os
import time

import pytest

from benchmarks import browser
from benchmarks.browser import wait_for
from sb3_cpl.label.server import serve_in_thread
from sb3_cpl.label.store import LabelStore


def make_driver(width: int = 1040, height: int = 760):
    """A headless Chromium (skips the test when the binaries or selenium are missing)."""
    pytest.importorskip("selenium.webdriver")
    if browser.find_browser() is None:
        pytest.skip("Debian's chromium and chromium-driver are not installed (apt-get install chromium chromium-driver)")
    return browser.make_driver(width, height)


def press(driver, key: str) -> None:
    """Press a key and wait until the page shows the next pair (or says it is done)."""
    from selenium.webdriver.common.action_chains import ActionChains

    n = driver.execute_script("return window.sb3cpl.timings.length")
    ActionChains(driver).send_keys(key).perform()
    wait_for(driver, f"window.sb3cpl.timings.length > {n} && window.sb3cpl.state !== 'loading'")


@pytest.fixture(scope="module")
def segments(tmp_path_factory) -> str:
    from sb3_cpl.label.demo import metaworld_segments

    path = tmp_path_factory.mktemp("page") / "segments.npz"
    metaworld_segments("drawer-open-v3", n_segments=4, segment_length=8, seed=3, out=path)
    return str(path)


def test_page_keys_label_the_pairs(tmp_path, segments):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    driver = make_driver()
    store = LabelStore(tmp_path / "labels.db")
    ids = store.add_queries(segments, [[0, 1], [2, 3], [1, 2], [3, 0]], batch="b")
    try:
        with serve_in_thread(store, batch="b", clip_size=128, fps=10) as h:
            driver.get(h.url + "/?labeler=ada")
            wait_for(driver, "window.sb3cpl.state === 'ready'", timeout=120)
            for side in ("left", "right"):
                clip = driver.find_element(By.CSS_SELECTOR, f'.clip[data-side="{side}"] video')
                wait_for(driver, f"document.querySelector('.clip[data-side=\"{side}\"] video').videoWidth === 128")
                assert clip.get_attribute("src").endswith(f"/{0 if side == 'left' else 1}")
            wait_for(driver, "document.querySelector('.clip[data-side=\"left\"] video').currentTime > 0")  # playing
            assert "drawer-open-v3" in driver.find_element(By.ID, "env-left").text
            assert "steps" in driver.find_element(By.ID, "steps-right").text
            assert driver.execute_script("return window.sb3cpl.queryId") == ids[0]

            # the next pair's clips wait in the page, laid out behind the shown ones and not seen; the key shows them
            wait_for(driver, "document.querySelectorAll('#clip-left video.standby').length === 1")
            standby = driver.find_element(By.CSS_SELECTOR, "#clip-left video.standby")
            assert driver.execute_script("return getComputedStyle(arguments[0]).visibility", standby) == "hidden"
            assert not standby.is_displayed()
            waiting_src = standby.get_attribute("src")
            press(driver, Keys.ARROW_RIGHT)  # query 0: right
            shown = driver.find_element(By.CSS_SELECTOR, "#clip-left video:not(.standby):not([hidden])")
            assert shown.get_attribute("src") == waiting_src and shown.is_displayed()
            press(driver, Keys.ARROW_LEFT)  # query 1: left ...
            press(driver, "u")  # ... undone: query 1 is shown again
            assert driver.execute_script("return window.sb3cpl.queryId") == ids[1]
            press(driver, Keys.ARROW_DOWN)  # query 1: equal
            wait_for(driver, "window.sb3cpl.labelsSent === 3")  # the answer goes behind the next pair shown
            assert "2 / 4 labelled" in driver.find_element(By.ID, "progress-text").text
            bar = driver.find_element(By.ID, "progress-bar")  # the bar's value for screen readers too
            assert (bar.get_attribute("aria-valuenow"), bar.get_attribute("aria-valuemax")) == ("2", "4")
            assert driver.find_element(By.CSS_SELECTOR, '.clip[data-side="left"] video').get_attribute("aria-label")
            from tests.test_label_admin import _in_view

            # what a person sees at 1040x760: both clips, the clip controls and every choice button, none below the fold
            for css in ('.clip[data-side="left"]', '.clip[data-side="right"]', "#controls", "#choices button"):
                for element in driver.find_elements(By.CSS_SELECTOR, css):
                    assert element.is_displayed() and _in_view(driver, element), css
            time.sleep(0.6)  # let the clips play a little for the screenshot
            shot = os.environ.get("SB3_CPL_SCREENSHOT") or str(tmp_path / "label_page.png")
            os.makedirs(os.path.dirname(os.path.abspath(shot)), exist_ok=True)
            assert driver.save_screenshot(shot)
            press(driver, "s")  # query 2: skip
            driver.find_element(By.CSS_SELECTOR, 'button[data-choice="left"]').click()  # query 3: the button
            wait_for(driver, "window.sb3cpl.state === 'done'")
            assert driver.find_element(By.ID, "done").is_displayed()
    finally:
        driver.quit()
    rows = store.labels(batch="b")
    assert [(r["query_id"], r["choice"], r["labeler"]) for r in rows] == [
        (ids[0], "right", "ada"),
        (ids[1], "equal", "ada"),
        (ids[2], "skip", "ada"),
        (ids[3], "left", "ada"),
    ]
    assert all(r["response_ms"] is not None and r["response_ms"] >= 0 for r in rows)
    store.close()


def test_a_pair_that_fails_to_load_does_not_stick_the_page(tmp_path, segments):
    """The next pair's clips fail to load after a label was saved: a key press loads it again, never resends the old."""
    from selenium.webdriver.common.keys import Keys

    driver = make_driver()
    store = LabelStore(tmp_path / "labels.db")
    ids = store.add_queries(segments, [[0, 1], [2, 3]], batch="b")
    try:
        with serve_in_thread(store, batch="b", clip_size=64, fps=10) as h:
            driver.execute_cdp_cmd("Network.enable", {})
            driver.execute_cdp_cmd("Network.setCacheDisabled", {"cacheDisabled": True})
            driver.execute_cdp_cmd("Network.setBlockedURLs", {"urls": ["*/clips/*/2", "*/clips/*/3"]})
            driver.get(h.url + "/?labeler=ada")
            wait_for(driver, "window.sb3cpl.state === 'ready'", timeout=120)
            assert driver.execute_script("return window.sb3cpl.queryId") == ids[0]
            from selenium.webdriver.common.action_chains import ActionChains

            ActionChains(driver).send_keys(Keys.ARROW_LEFT).perform()  # saved; the next pair's clips are blocked
            wait_for(driver, "window.sb3cpl.error && window.sb3cpl.state === 'ready'")
            assert "cannot load" in driver.execute_script("return window.sb3cpl.error")
            assert driver.execute_script("return window.sb3cpl.queryId") is None
            driver.execute_script("window.sb3cpl.error = null")
            ActionChains(driver).send_keys(Keys.ARROW_RIGHT).perform()  # still blocked: it tries again, posts nothing
            wait_for(driver, "window.sb3cpl.error && window.sb3cpl.state === 'ready'")
            assert "cannot load" in driver.execute_script("return window.sb3cpl.error")  # not a 409 of the old pair
            driver.execute_cdp_cmd("Network.setBlockedURLs", {"urls": []})
            press(driver, Keys.ARROW_RIGHT)  # loads the pair now
            assert driver.execute_script("return window.sb3cpl.queryId") == ids[1]
            press(driver, Keys.ARROW_DOWN)
            wait_for(driver, "window.sb3cpl.state === 'done'")
            assert driver.execute_script("return window.sb3cpl.labelsSent") == 2
    finally:
        driver.quit()
    assert [(r["query_id"], r["choice"]) for r in store.labels(batch="b")] == [(ids[0], "left"), (ids[1], "equal")]
    store.close()


def test_the_next_pair_is_shown_without_a_request_and_each_answer_stored_once(tmp_path, point_file):
    """While a pair is on screen the next one is leased and its clips loaded: with every request blocked, a key
    shows it at once. The answer sent behind it fails (blocked): it is not stored, and its pair comes back after the
    one on screen; answered again, each pair has exactly one label."""
    from selenium.webdriver.common.keys import Keys

    store = LabelStore(tmp_path / "labels.db")
    ids = store.add_queries(point_file, [[0, 1], [2, 3], [4, 5]], batch="b")
    driver = make_driver()
    try:
        with serve_in_thread(store, batch="b", clip_size=64, fps=10) as h:
            driver.get(h.url + "/?labeler=ada")
            wait_for(driver, "window.sb3cpl.state === 'ready'", timeout=120)
            wait_for(driver, f"window.sb3cpl.queued.length === 1 && window.sb3cpl.queued[0] === {ids[1]}")
            assert {q["query_id"]: q["labeler"] for q in store.leases(batch="b")} == {ids[0]: "ada", ids[1]: "ada"}
            driver.execute_cdp_cmd("Network.enable", {})
            driver.execute_cdp_cmd("Network.setBlockedURLs", {"urls": ["*/api/*", "*/clips/*"]})
            press(driver, Keys.ARROW_LEFT)  # nothing can be fetched: the pair shown was ready before the key
            assert driver.execute_script("return [window.sb3cpl.queryId, window.sb3cpl.fromQueue]") == [ids[1], 1]
            wait_for(driver, "window.sb3cpl.error !== null")  # the answer could not be sent
            assert driver.execute_script("return window.sb3cpl.queued") == [ids[0]]  # it comes back next
            assert store.labels(batch="b") == [] and driver.execute_script("return window.sb3cpl.labelsSent") == 0
            driver.execute_cdp_cmd("Network.setBlockedURLs", {"urls": []})
            press(driver, Keys.ARROW_RIGHT)  # ids[1]: right; ids[0] shown again
            assert driver.execute_script("return window.sb3cpl.queryId") == ids[0]
            press(driver, Keys.ARROW_DOWN)  # ids[0]: equal, this time sent
            assert driver.execute_script("return window.sb3cpl.queryId") == ids[2]
            press(driver, Keys.ARROW_LEFT)
            wait_for(driver, "window.sb3cpl.state === 'done' && window.sb3cpl.labelsSent === 3")
    finally:
        driver.quit()
    rows = store.labels(batch="b")
    assert [(r["query_id"], r["choice"]) for r in rows] == [(ids[1], "right"), (ids[0], "equal"), (ids[2], "left")]
    assert store.leases(batch="b") == []
    store.close()


def test_a_held_key_a_focused_button_and_a_pair_freed_later(tmp_path):
    """A held arrow key labels one pair (the keyboard's auto-repeat labelled every pair shown next: 15 in one
    second); Space after a mouse click does not press the clicked button again on the next pair; the page names the
    labeler the server files labels under (from the cookie when the URL has none); and on the "nothing for you"
    screen, a key asks again for a pair that another labeler's lease held."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    from sb3_cpl.data.toy import make_point_dataset

    data = tmp_path / "point.npz"
    make_point_dataset(n_episodes=6, episode_length=10, segment_length=5, n_pairs=4, seed=0).save(data)
    store = LabelStore(tmp_path / "labels.db")
    ids = store.add_queries(data, [[0, 1], [2, 3], [4, 5], [6, 7], [8, 9]], batch="b")
    driver = make_driver()

    def key(typ: str, repeat: bool = False) -> None:
        driver.execute_cdp_cmd(
            "Input.dispatchKeyEvent",
            {"type": typ, "key": "ArrowLeft", "code": "ArrowLeft", "windowsVirtualKeyCode": 37, "autoRepeat": repeat},
        )

    try:
        with serve_in_thread(store, batch="b", clip_size=64, fps=10) as h:
            driver.get(h.url + "/?labeler=ada")
            wait_for(driver, "window.sb3cpl.state === 'ready'", timeout=120)
            key("keyDown")
            for _ in range(20):  # the auto-repeat of a key held for about a second
                time.sleep(0.04)
                key("keyDown", repeat=True)
            key("keyUp")
            wait_for(driver, "window.sb3cpl.labelsSent === 1 && window.sb3cpl.state === 'ready'")
            time.sleep(0.3)
            assert [r["choice"] for r in store.labels(batch="b")] == ["left"]
            driver.find_element(By.CSS_SELECTOR, 'button[data-choice="right"]').click()
            wait_for(driver, "window.sb3cpl.labelsSent === 2 && window.sb3cpl.state === 'ready'")
            ActionChains(driver).send_keys(Keys.SPACE).perform()
            time.sleep(0.5)
            assert [r["choice"] for r in store.labels(batch="b")] == ["left", "right"]
            # ada's page holds ids[2] (on screen) and ids[3] (the next, ready): bob gets ids[4]
            wait_for(driver, "window.sb3cpl.fromQueue >= 1")
            assert {q["query_id"] for q in store.leases(batch="b")} == {ids[2], ids[3]}
            assert store.next_query("bob", batch="b")["query_id"] == ids[4]
            driver.get(h.url + "/")  # no ?labeler=: the cookie's name, shown
            wait_for(driver, "window.sb3cpl.state === 'ready'", timeout=60)
            assert driver.find_element(By.ID, "labeler").text == "labeling as ada"
            assert driver.execute_script("return window.sb3cpl.queryId") == ids[3]  # the newest lease she holds
            press(driver, Keys.ARROW_DOWN)
            press(driver, Keys.ARROW_DOWN)  # ids[2], the other one she held
            wait_for(driver, "window.sb3cpl.state === 'done'")
            assert driver.find_element(By.ID, "done-title").text == "Nothing for you right now"  # bob's pair is open
            store.release("bob", ids[4])  # bob closes his tab (or his lease runs out)
            press(driver, Keys.ARROW_RIGHT)  # asks again: bob's pair is served
            assert driver.execute_script("return window.sb3cpl.queryId") == ids[4]
            press(driver, Keys.ARROW_RIGHT)
            assert driver.find_element(By.ID, "done-title").text == "Nothing left to label"
    finally:
        driver.quit()
    rows = store.labels(batch="b")
    assert [(r["query_id"], r["choice"], r["labeler"]) for r in rows] == [
        (ids[0], "left", "ada"),
        (ids[1], "right", "ada"),
        (ids[3], "equal", "ada"),
        (ids[2], "equal", "ada"),
        (ids[4], "right", "ada"),
    ]
    store.close()


def _in_view(driver, element) -> bool:
    """Whether a person sees the element: displayed, and its whole box inside the window without scrolling."""
    box = driver.execute_script(
        "const r = arguments[0].getBoundingClientRect();"
        "return [r.top, r.left, r.bottom, r.right, r.width, r.height, window.innerHeight, window.innerWidth];",
        element,
    )
    top, left, bottom, right, width, height, view_h, view_w = box
    inside = top >= 0 and left >= 0 and bottom <= view_h and right <= view_w
    return element.is_displayed() and width > 0 and height > 0 and inside


def test_the_done_screen_shows_the_message_and_no_pair(tmp_path):
    """At 1280x800, once the last pair is labelled and on a fresh page with nothing to label, a person sees
    "Nothing left to label" without scrolling, and neither the last pair's clips nor the choice buttons (the
    stylesheet's ``display: flex`` overrode the ``hidden`` attribute: the last pair stayed with live buttons)."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    from sb3_cpl.data.toy import make_point_dataset

    data = tmp_path / "point.npz"
    make_point_dataset(n_episodes=4, episode_length=10, segment_length=5, n_pairs=2, seed=0).save(data)
    store = LabelStore(tmp_path / "labels.db")
    (qid,) = store.add_queries(data, [[0, 1]], batch="b")
    driver = make_driver(1280, 800)

    def check_done() -> None:
        wait_for(driver, "window.sb3cpl.state === 'done'")
        title = driver.find_element(By.ID, "done-title")
        assert title.text == "Nothing left to label"
        assert _in_view(driver, title) and _in_view(driver, driver.find_element(By.ID, "done-text"))
        for selector in (".clip", "#choices button", "#pair .caption"):
            seen = [e for e in driver.find_elements(By.CSS_SELECTOR, selector) if e.is_displayed()]
            assert not seen, f"{selector} still shown on the done screen"
        assert driver.execute_script("return getComputedStyle(document.getElementById('pair')).display") == "none"

    try:
        with serve_in_thread(store, batch="b", clip_size=64, fps=10) as h:
            driver.get(h.url + "/?labeler=ada")
            wait_for(driver, "window.sb3cpl.state === 'ready'", timeout=120)
            clip = driver.find_element(By.CSS_SELECTOR, '.clip[data-side="left"]')
            button = driver.find_element(By.CSS_SELECTOR, 'button[data-choice="left"]')
            assert _in_view(driver, clip) and _in_view(driver, button)
            press(driver, Keys.ARROW_LEFT)
            check_done()
            # SB3_CPL_SCREENSHOT_DONE=docs/label_done.png refreshes the docs' picture of the done screen
            driver.save_screenshot(os.environ.get("SB3_CPL_SCREENSHOT_DONE") or str(tmp_path / "label_done.png"))
            driver.get(h.url + "/?labeler=ada")  # a fresh page with nothing to label: no empty grey boxes either
            check_done()
    finally:
        driver.quit()
    assert [(r["query_id"], r["choice"]) for r in store.labels(batch="b")] == [(qid, "left")]
    store.close()


def test_the_done_page_shows_new_pairs_by_itself(tmp_path):
    """Between two rounds of the loop the page says "Nothing left to label"; the next round's pairs, added to the
    store, appear on it without a key press or a reload."""
    from sb3_cpl.data.toy import make_point_dataset

    data = tmp_path / "point.npz"
    make_point_dataset(n_episodes=4, episode_length=10, segment_length=5, n_pairs=2, seed=0).save(data)
    store = LabelStore(tmp_path / "labels.db")
    driver = make_driver()
    try:
        with serve_in_thread(store, clip_size=64, fps=10) as h:
            driver.get(h.url + "/?labeler=ada")
            wait_for(driver, "window.sb3cpl.state === 'done'", timeout=120)
            (qid,) = store.add_queries(data, [[0, 1]], batch="round-1")  # the loop's next round
            wait_for(driver, f"window.sb3cpl.state === 'ready' && window.sb3cpl.queryId === {qid}", timeout=90)
    finally:
        driver.quit()
    store.close()


def test_instructions_above_the_clips_and_the_clip_controls_by_key(tmp_path, segments):
    """--instructions FILE: the Markdown shows above the clips (raw HTML in it as text, never run); Space pauses both
    clips, '.' and ',' step one frame on and back, ']' and '[' change the speed of both, and none of them labels."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    md = tmp_path / "task.md"
    md.write_text("# Drawer task\n\nPrefer the arm that **opens** the drawer.\n\n<script>window.pwned = 1</script>\n")
    driver = make_driver(1280, 900)
    store = LabelStore(tmp_path / "labels.db")
    ids = store.add_queries(segments, [[0, 1], [2, 3]], batch="b")

    def keys(k: str) -> None:
        ActionChains(driver).send_keys(k).perform()

    def clips(expr: str) -> list:
        shown = "Array.from(document.querySelectorAll('#pair video:not(.standby)'))"
        return driver.execute_script(f"return {shown}.map((v) => {expr})")

    try:
        with serve_in_thread(store, batch="b", clip_size=64, fps=10, instructions=md) as h:
            driver.get(h.url + "/?labeler=ada")
            wait_for(driver, "window.sb3cpl.state === 'ready'", timeout=120)
            wait_for(driver, "document.querySelector('#instructions-body strong') !== null")
            body = driver.find_element(By.ID, "instructions-body")
            assert body.is_displayed() and _in_view(driver, body)
            assert "Prefer the arm that opens the drawer." in body.text and "<script>" in body.text  # shown as text
            assert driver.execute_script("return window.pwned") is None
            assert driver.find_element(By.ID, "controls").is_displayed()
            wait_for(driver, "document.querySelector('#pair video:not(.standby)').currentTime > 0")
            keys(" ")
            wait_for(driver, "Array.from(document.querySelectorAll('#pair video:not(.standby)')).every((v) => v.paused)")
            settled = "Array.from(document.querySelectorAll('#pair video:not(.standby)')).every((v) => !v.seeking)"
            clips("(v.currentTime = 0.3)")  # both on a frame (10 fps): a seek lands on a frame
            wait_for(driver, settled)
            keys(".")
            wait_for(driver, settled)
            assert clips("v.currentTime") == pytest.approx([0.4, 0.4], abs=0.02)  # one frame (1/fps) on, both
            keys(",")
            wait_for(driver, settled)
            assert clips("v.currentTime") == pytest.approx([0.3, 0.3], abs=0.02)  # and back
            keys("]")
            keys("]")
            assert clips("v.playbackRate") == [2.0, 2.0] and driver.find_element(By.ID, "speed").text == "2x"
            keys("[")
            assert clips("v.playbackRate") == [1.5, 1.5]
            assert store.labels(batch="b") == []  # the control keys label nothing
            press(driver, Keys.ARROW_LEFT)
            assert driver.execute_script("return window.sb3cpl.queryId") == ids[1]
            assert clips("v.playbackRate") == [1.5, 1.5]  # the speed stays for the next pair
            assert not any(clips("v.paused"))  # and it plays
    finally:
        driver.quit()
    assert [(r["query_id"], r["choice"]) for r in store.labels(batch="b")] == [(ids[0], "left")]
    store.close()
    with pytest.raises(ValueError, match="no such file"):
        from sb3_cpl.label.server import render_instructions

        render_instructions(tmp_path / "missing.md")
