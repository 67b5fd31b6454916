// The rating page: fetch a segment, loop its clip, send the labeler's score 1-5, repeat.
"use strict";
(function () {
  const { $, setStatus, media, prefetch, ready, getNext, getProgress, post, actor, done, start } =
    window.sb3cplCommon;
  // read by tests
  const page = (window.sb3cpl = { state: "loading", itemId: null, timings: [], labelsSent: 0, error: null });
  let current = null;
  let shownAt = 0;

  // clip controls (common.js): pause/play, frame step, scrub, speed
  const controls = window.sb3cplCommon.clipControls(page, "#clip-one video", () => current && current.clip.fps);
  const setProgress = (p) => window.sb3cplCommon.setProgress(p, "rated");
  const setLabeler = (name) => window.sb3cplCommon.setLabeler(name, "rating");

  async function showItem(data, t0) {
    const el = await media(data.clip, true);
    $("item").hidden = false; $("choices").hidden = false; $("done").hidden = true;
    $("clip-one").replaceChildren(el);
    $("controls").hidden = el.tagName !== "VIDEO";
    controls.playLabel(true);
    if (el.tagName === "VIDEO") el.playbackRate = controls.speed();
    $("env-one").textContent = data.clip.env_id;
    $("steps-one").textContent = data.clip.steps + " · #" + data.clip.segment;
    if (el.tagName === "VIDEO") el.play().catch(() => {});
    prefetch(data.upcoming);
    current = data; page.itemId = data.item_id;
    setProgress(data.progress);
    setLabeler(data.labeler);
    shownAt = await ready(page, t0);
  }

  async function showDone(t0) {
    current = null; page.itemId = null;
    $("item").hidden = true; $("choices").hidden = true; $("controls").hidden = true; $("done").hidden = false;
    const p = await getProgress();
    setProgress(p);
    setLabeler(p.labeler);
    const waiting = p.remaining > (p.unservable || 0);
    $("done-title").textContent = waiting ? "Nothing for you right now" : "Nothing left to rate";
    $("done-text").textContent = waiting
      ? p.remaining + " segments are still open: others are rating them. This page checks again every 20 seconds."
      : "Every segment has its ratings. Thank you! Export them with sb3-cpl label export --feedback rating.";
    done(page, t0, waiting, act);
  }

  async function loadNext(t0) {
    page.state = "loading";
    const data = await getNext("/api/rate/next");
    if (data === null) await showDone(t0);
    else await showItem(data, t0);
  }

  async function answer(what, t0) {
    if (what === "undo") {
      const out = await post("/api/rate/undo", {});
      setStatus("undone: segment #" + out.undone.segment + " (" + (out.undone.score === null ? "skip" : out.undone.score) + ")");
    } else {
      if (page.state === "done" || !current) { await loadNext(t0); return; }
      if (page.state !== "ready" || what === "recheck") return;
      if (current.responseMs === undefined) current.responseMs = t0 - shownAt;
      const score = what === "skip" ? null : Number(what);
      page.state = "loading";
      const out = await post("/api/rate", { item_id: current.item_id, score: score, response_ms: current.responseMs, next: true });
      current = null; page.itemId = null;
      page.labelsSent += 1;
      setStatus(score === null ? "skipped" : "saved: " + score);
      if (out.next) { await showItem(out.next, t0); return; }
      if (out.next === null) { await showDone(t0); return; }
    }
    await loadNext(t0);
  }
  const act = actor(page, "clip", answer, () => { current = null; page.itemId = null; }, () => current !== null);

  const keys = { 1: "1", 2: "2", 3: "3", 4: "4", 5: "5", s: "skip", S: "skip", u: "undo", U: "undo" };
  document.addEventListener("keydown", (ev) => {
    if (ev.altKey || ev.ctrlKey || ev.metaKey) return;
    if (controls.key(ev.key) && page.state === "ready") { // the clip, not a score (a held key repeats)
      ev.preventDefault();
      controls.control(controls.key(ev.key));
      return;
    }
    const what = keys[ev.key];
    if (!what) return;
    ev.preventDefault();
    if (ev.repeat) return; // a held key rates one clip
    act(what);
  });
  for (const b of document.querySelectorAll("button[data-score]")) {
    b.addEventListener("click", () => act(b.dataset.score));
  }
  start(page, loadNext, "rating");
})();
