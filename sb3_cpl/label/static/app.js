// The labeling page: fetch a pair, show both clips in sync, send the labeler's choice, repeat.
"use strict";
(function () {
  const params = new URLSearchParams(window.location.search);
  const labeler = params.get("labeler") || "";
  const qs = labeler ? "?labeler=" + encodeURIComponent(labeler) : "";
  const $ = (id) => document.getElementById(id);
  // read by tests and the latency benchmark
  const page = (window.sb3cpl = { state: "loading", queryId: null, timings: [], labelsSent: 0, error: null });
  let current = null;
  let shownAt = 0;
  let busy = false;
  const prefetched = new Set();

  function setStatus(text) { $("status").textContent = text || ""; }

  function setProgress(p) {
    if (!p) return;
    const target = p.target || p.total || 0;
    const done = p.labelled + p.skipped;
    $("progress-fill").style.width = target ? (100 * done / target).toFixed(1) + "%" : "0";
    $("progress-bar").setAttribute("aria-valuemax", String(target));
    $("progress-bar").setAttribute("aria-valuenow", String(done));
    let text = p.labelled + " / " + target + " labelled";
    if (p.skipped) text += " · " + p.skipped + " skipped";
    if (p.mine !== undefined) text += " · you: " + p.mine;
    $("progress-text").textContent = text;
  }

  function setLabeler(name) { // the name the server files the labels under (the URL's, else the cookie's)
    if (name) $("labeler").textContent = "labeling as " + name;
  }

  function media(side) {
    // an element for one side, resolved once its first frame can be shown
    return new Promise((resolve, reject) => {
      let el;
      if (side.kind === "video") {
        el = document.createElement("video");
        el.muted = true; el.playsInline = true; el.preload = "auto";
        el.setAttribute("aria-label", "segment " + side.segment + " (" + side.steps + ")");
        el.addEventListener("loadeddata", () => resolve(el), { once: true });
      } else {
        el = document.createElement("img");
        el.alt = "segment " + side.segment;
        if (side.kind === "image") el.className = "plot";
        el.addEventListener("load", () => resolve(el), { once: true });
      }
      el.addEventListener("error", () => reject(new Error("cannot load " + side.clip)), { once: true });
      el.src = side.clip;
    });
  }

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
    const [left, right] = await Promise.all([media(data.left), media(data.right)]);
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
    for (const url of data.upcoming || []) { // warm the browser's cache with the next pairs' clips
      if (!prefetched.has(url)) { prefetched.add(url); fetch(url, { credentials: "same-origin" }).catch(() => {}); }
    }
    current = data;
    page.queryId = data.query_id;
    setProgress(data.progress);
    setLabeler(data.labeler);
    // a clicked button keeps the focus, and Space or Enter would press it again on this new pair
    if (document.activeElement && document.activeElement.tagName === "BUTTON") document.activeElement.blur();
    await new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))); // painted
    shownAt = performance.now();
    if (t0 !== undefined) page.timings.push(shownAt - t0);
    page.state = "ready";
  }

  let recheck = null;

  async function showDone(t0) {
    current = null; page.queryId = null;
    $("pair").hidden = true; $("choices").hidden = true; $("controls").hidden = true; $("done").hidden = false;
    const p = await fetch("/api/progress" + qs).then((r) => r.json());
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
    if (t0 !== undefined) page.timings.push(performance.now() - t0);
    page.state = "done";
    clearTimeout(recheck);
    // asks again: a pair another labeler held may be free, or new pairs were added (the loop's next round)
    recheck = setTimeout(() => { if (page.state === "done" && !busy) act("recheck"); }, waiting ? 20000 : 10000);
  }

  async function showPair(data, t0) {
    $("pair").hidden = false; $("choices").hidden = false; $("done").hidden = true;
    await show(data, t0);
  }

  async function loadNext(t0) {
    page.state = "loading";
    const resp = await fetch("/api/next" + qs, { credentials: "same-origin" });
    if (resp.status === 204) { await showDone(t0); return; }
    if (!resp.ok) throw new Error((await resp.json()).detail || resp.statusText);
    await showPair(await resp.json(), t0);
  }

  async function post(path, body) {
    const resp = await fetch(path + qs, {
      method: "POST", credentials: "same-origin",
      headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
    });
    const out = await resp.json().catch(() => ({}));
    if (!resp.ok) { const err = new Error(out.detail || resp.statusText); err.status = resp.status; throw err; }
    return out;
  }

  async function act(choice) {
    if (busy) return;
    const t0 = performance.now();
    busy = true;
    try {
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
    } catch (e) {
      if (e.status === 409) { current = null; page.queryId = null; } // labelled or taken already: move on
      page.error = String(e.message || e);
      setStatus("error: " + page.error + (current ? "" : " (press a key to load the next pair)"));
      if (page.state !== "done") page.state = "ready";
    } finally {
      busy = false;
    }
  }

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
  setLabeler(labeler);
  fetch("/api/instructions" + qs, { credentials: "same-origin" }).then((r) => (r.ok ? r.json() : null)).then((out) => {
    if (out && out.html) { $("instructions-body").innerHTML = out.html; $("instructions").hidden = false; }
  }).catch(() => {});
  loadNext().catch((e) => {
    page.error = String(e.message || e);
    setStatus("error: " + page.error + " (press a key to try again)");
    page.state = "ready"; // with no pair shown, a key press loads one
  });
})();
