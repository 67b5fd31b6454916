// The labeling page: fetch a pair, show both clips in sync, send the labeler's choice, repeat.
"use strict";
(function () {
  const { $, setStatus, media, prefetch, ready, getNext, getProgress, post, actor, done, start } =
    window.sb3cplCommon;
  // read by tests and the latency benchmark
  const page = (window.sb3cpl = { state: "loading", queryId: null, timings: [], labelsSent: 0, error: null });
  let current = null;
  let shownAt = 0;

  const setProgress = (p) => window.sb3cplCommon.setProgress(p, "labelled");
  const setLabeler = (name) => window.sb3cplCommon.setLabeler(name, "labeling");

  function playInSync(left, right) {
    const videos = [left, right].filter((el) => el.tagName === "VIDEO");
    if (!videos.length) return;
    let ended = 0;
    for (const v of videos) {
      v.currentTime = 0;
      v.addEventListener("ended", () => {
        ended += 1;
        if (ended >= videos.length) { // both at their last frame: restart together
          ended = 0;
          for (const w of videos) { w.currentTime = 0; w.play().catch(() => {}); }
        }
      });
      v.play().catch(() => {});
    }
  }

  // clip controls: both clips together (pause/play, one frame back or on, scrub, 0.5x-2x)
  const SPEEDS = [0.5, 0.75, 1, 1.5, 2];
  let speed = 1;
  function videos() { return Array.from(document.querySelectorAll("#pair video")); }
  function setSpeed(s) {
    speed = s;
    for (const v of videos()) v.playbackRate = s;
    $("speed").textContent = s + "x";
  }
  function control(what) {
    const vs = videos();
    if (!vs.length) return;
    const step = 1 / ((current && current.left && current.left.fps) || 15);
    if (what === "play") {
      const paused = vs.every((v) => v.paused);
      for (const v of vs) { if (paused) v.play().catch(() => {}); else v.pause(); }
      $("play-button").innerHTML = (paused ? "<kbd>Space</kbd> Pause" : "<kbd>Space</kbd> Play");
    } else if (what === "back" || what === "forward") {
      for (const v of vs) {
        v.pause();
        v.currentTime = Math.min(Math.max(0, v.currentTime + (what === "back" ? -step : step)), v.duration || 0);
      }
      $("play-button").innerHTML = "<kbd>Space</kbd> Play";
    } else if (what === "slower" || what === "faster") {
      const i = SPEEDS.indexOf(speed) + (what === "faster" ? 1 : -1);
      setSpeed(SPEEDS[Math.min(Math.max(i, 0), SPEEDS.length - 1)]);
    }
    page.clip = { paused: vs.map((v) => v.paused), time: vs.map((v) => v.currentTime), rate: vs.map((v) => v.playbackRate) };
  }
  $("scrub").addEventListener("input", () => {
    const f = Number($("scrub").value) / 1000;
    for (const v of videos()) { v.pause(); v.currentTime = f * (v.duration || 0); }
    $("play-button").innerHTML = "<kbd>Space</kbd> Play";
  });
  setInterval(() => { // the slider follows the clips while they play
    const v = videos()[0];
    if (v && !v.paused && v.duration) $("scrub").value = String(Math.round((1000 * v.currentTime) / v.duration));
  }, 100);
  for (const b of document.querySelectorAll("button[data-control]")) {
    b.addEventListener("click", () => { control(b.dataset.control); b.blur(); });
  }

  async function show(data, t0) {
    const [left, right] = await Promise.all([media(data.left, false), media(data.right, false)]);
    $("clip-left").replaceChildren(left);
    $("clip-right").replaceChildren(right);
    for (const side of ["left", "right"]) {
      const d = data[side];
      $("env-" + side).textContent = d.env_id;
      $("steps-" + side).textContent = d.steps + " · #" + d.segment;
    }
    playInSync(left, right);
    const hasVideo = [left, right].some((el) => el.tagName === "VIDEO");
    $("controls").hidden = !hasVideo;
    for (const v of videos()) v.playbackRate = speed;
    $("play-button").innerHTML = "<kbd>Space</kbd> Pause";
    prefetch(data.upcoming);
    current = data; page.queryId = data.query_id;
    setProgress(data.progress);
    setLabeler(data.labeler);
    shownAt = await ready(page, t0);
  }

  async function showDone(t0) {
    current = null; page.queryId = null;
    $("pair").hidden = true; $("choices").hidden = true; $("controls").hidden = true; $("done").hidden = false;
    const p = await getProgress();
    setProgress(p);
    setLabeler(p.labeler);
    // pairs left that another labeler holds (or that this one labelled, with overlap): free again later
    const waiting = p.remaining > (p.unservable || 0);
    $("done-title").textContent = waiting ? "Nothing for you right now" : "Nothing left to label";
    $("done-text").textContent = waiting
      ? p.remaining + " pairs are still open: others are labelling them, or they wait for another labeler's view. " +
        "This page checks again every 20 seconds (or press an arrow key)."
      : "Every pair has its labels. Thank you! New pairs (the loop's next round) show up here by themselves; " +
        "export the labels with sb3-cpl label export.";
    done(page, t0, waiting, act);
  }

  async function showPair(data, t0) {
    $("pair").hidden = false; $("choices").hidden = false; $("done").hidden = true;
    await show(data, t0);
  }

  async function loadNext(t0) {
    page.state = "loading";
    const data = await getNext("/api/next");
    if (data === null) await showDone(t0);
    else await showPair(data, t0);
  }

  async function answer(choice, t0) {
    if (choice === "undo") {
      const out = await post("/api/undo", {});
      setStatus("undone: query " + out.undone.query_id + " (" + out.undone.choice + ")");
    } else {
      if (page.state === "done" && choice !== "skip") { await loadNext(t0); return; } // a pair may be free again
      if (page.state !== "ready" || choice === "recheck") return;
      if (!current) { await loadNext(t0); return; } // the last pair failed to load: any key tries again
      // the time to the first answer: a retry after an error does not add the failed request's time
      if (current.responseMs === undefined) current.responseMs = t0 - shownAt;
      const rms = current.responseMs;
      page.state = "loading";
      const out = await post("/api/label", { query_id: current.query_id, choice: choice, response_ms: rms, next: true });
      current = null; page.queryId = null; // labelled: never sent again, even if the next pair fails to load
      page.labelsSent += 1;
      setStatus(choice === "skip" ? "skipped" : "saved: " + choice + (choice === "equal" ? "" : " is better"));
      if (out.next) { await showPair(out.next, t0); return; }
      if (out.next === null) { await showDone(t0); return; }
    }
    await loadNext(t0);
  }
  const act = actor(
    page, "pair", answer,
    () => { current = null; page.queryId = null; }, // labelled or taken already: move on
    () => current !== null,
  );

  const keys = { ArrowLeft: "left", ArrowRight: "right", ArrowDown: "equal", s: "skip", S: "skip", u: "undo", U: "undo" };
  const controlKeys = { " ": "play", ",": "back", ".": "forward", "[": "slower", "]": "faster" };
  document.addEventListener("keydown", (ev) => {
    if (ev.altKey || ev.ctrlKey || ev.metaKey) return;
    if (controlKeys[ev.key] && page.state === "ready") { // the clips, not a label (a held key repeats: frame by frame)
      ev.preventDefault();
      control(controlKeys[ev.key]);
      return;
    }
    if (ev.repeat) { if (keys[ev.key]) ev.preventDefault(); return; } // a held key labels one pair, not each one shown
    const choice = keys[ev.key];
    if (!choice) return;
    ev.preventDefault();
    act(choice);
  });
  for (const b of document.querySelectorAll("button[data-choice]")) {
    b.addEventListener("click", () => act(b.dataset.choice));
  }
  start(page, loadNext, "labeling");
})();
