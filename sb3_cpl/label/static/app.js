// The labeling page: fetch a pair, show both clips in sync, send the labeler's choice, repeat. While a pair is on
// screen the next one is leased and its clips loaded (the queue), so that a key shows it at once; the answer is
// sent behind it, the answers one after the other. An answer the server did not take (not a 409: it was answered or
// taken already) comes back after the pair on screen, to be answered again.
"use strict";
(function () {
  const { $, setStatus, media, prefetch, ready, getNext, getProgress, post, actor, done, start } =
    window.sb3cplCommon;
  // read by tests and the latency benchmark
  const page = (window.sb3cpl = {
    state: "loading", queryId: null, timings: [], timingsRaf2: [], labelsSent: 0, error: null,
    fromQueue: 0, // pairs shown from the queue (no request between the key and the paint)
  });
  let current = null; // the pair on screen: {data, left, right, responseMs}
  let queue = []; // the pairs after it, leased to this labeler, their clips loaded
  let preparing = 0; // pairs of the queue on their way (their clips loading)
  let drained = false; // the server had nothing more after the queue (asked again when the queue runs out)
  let chain = Promise.resolve(); // the answers and the queue's requests, one after the other (never rejects)
  let chained = 0; // links of the chain not done yet
  let shownAt = 0;
  Object.defineProperty(page, "queued", { get: () => queue.map((e) => e.data.query_id) }); // read by tests

  const setProgress = (p) => window.sb3cplCommon.setProgress(p, "labelled");
  const setLabeler = (name) => window.sb3cplCommon.setLabeler(name, "labeling");

  function playInSync(left, right) {
    const videos = [left, right].filter((el) => el.tagName === "VIDEO");
    if (!videos.length) return;
    let ended = 0;
    for (const v of videos) {
      if (v.currentTime !== 0) v.currentTime = 0; // a seek costs: a new clip is at its first frame already
      v.onended = () => { // a pair shown again (after an undo) keeps one handler
        ended += 1;
        if (ended >= videos.length) { // both at their last frame: restart together
          ended = 0;
          for (const w of videos) { w.currentTime = 0; w.play().catch(() => {}); }
        }
      };
      v.play().catch(() => {});
    }
  }

  // clip controls: both clips together (common.js)
  const controls = window.sb3cplCommon.clipControls(
    page, "#pair video:not([hidden]):not(.standby)", () => current && current.data.left && current.data.left.fps,
  );

  async function prepare(data) { // a pair with its two clip elements, resolved once both can show their first frame
    const [left, right] = await Promise.all([media(data.left, false), media(data.right, false)]);
    return { data: data, left: left, right: right, responseMs: undefined };
  }

  function standby(el) { // a clip waiting behind the shown ones: still, at its first frame, not seen
    if (el.tagName === "VIDEO") { el.onended = null; el.pause(); if (el.currentTime) el.currentTime = 0; }
    el.classList.add("standby");
  }

  function clearClips() { // no pair on screen (the done screen): the shown and the waiting clips leave the page
    for (const id of ["clip-left", "clip-right"]) {
      for (const el of Array.from($(id).children)) { if (el.tagName === "VIDEO") el.pause(); el.remove(); }
    }
  }

  function display(entry) { // put a prepared pair on screen (no request, no wait); then() starts it playing
    const data = entry.data;
    $("pair").hidden = false; $("choices").hidden = false; $("done").hidden = true;
    const old = [];
    const waiting = new Set(queue.flatMap((e) => [e.left, e.right]));
    for (const [id, el] of [["clip-left", entry.left], ["clip-right", entry.right]]) {
      const box = $(id);
      for (const child of Array.from(box.children)) {
        if (child === el) continue;
        if (waiting.has(child)) standby(child); // a queued pair's clip (the undone pair's): behind, not seen
        else { child.hidden = true; old.push(child); } // removed once the new pair is painted
      }
      if (el.parentNode !== box) box.prepend(el);
      el.classList.remove("standby"); el.hidden = false;
    }
    for (const side of ["left", "right"]) {
      const d = data[side];
      $("env-" + side).textContent = d.env_id;
      $("steps-" + side).textContent = d.steps + " · #" + d.segment;
    }
    const hasVideo = [entry.left, entry.right].some((el) => el.tagName === "VIDEO");
    $("controls").hidden = !hasVideo;
    controls.playLabel(true);
    current = entry; page.queryId = data.query_id;
    setLabeler(data.labeler);
    return () => { // once painted: what the first frame on screen need not wait for
      for (const el of old) { if (el.tagName === "VIDEO") el.pause(); el.remove(); }
      for (const el of [entry.left, entry.right]) if (el.tagName === "VIDEO") el.playbackRate = controls.speed();
      playInSync(entry.left, entry.right);
      prefetch(data.upcoming);
    };
  }

  async function showPair(entry, t0, fresh) { // fresh: the server's data of just now (its progress is current)
    const then = display(entry);
    if (fresh && entry.data.progress) setProgress(entry.data.progress);
    shownAt = await ready(page, t0);
    then();
    fill();
  }

  function held() { return (current ? [current.data.query_id] : []).concat(queue.map((e) => e.data.query_id)); }

  function link(run) { // run after the answers and requests before it; errors are run's own
    chained += 1;
    chain = chain.then(run).catch(() => {}).then(() => { chained -= 1; });
    return chain;
  }

  async function settle() { // until no answer is on its way and the queue is not being filled
    while (chained || preparing) {
      await chain;
      if (preparing) await new Promise((r) => setTimeout(r, 5));
    }
  }

  function enqueue(data) { // lease taken: load its clips, then it joins the queue
    preparing += 1;
    prepare(data).then((entry) => {
      if (held().includes(data.query_id) || page.state === "done") return; // the done screen: not wanted now
      for (const [id, el] of [["clip-left", entry.left], ["clip-right", entry.right]]) { // laid out, not seen
        standby(el); $(id).appendChild(el);
      }
      queue.push(entry);
    }).catch(() => {}).finally(() => { preparing -= 1; }); // not loaded: the key press asks the server again
  }

  function fill() { // lease the pair after the one on screen while it is shown
    link(async () => {
      if (!current || queue.length || preparing || drained) return;
      const data = await getNext("/api/next", held());
      if (data === null) drained = true;
      else if (!held().includes(data.query_id)) enqueue(data);
    });
  }

  function send(entry, choice) { // the answer of a pair no longer on screen, behind the answers before it
    link(async () => {
      const wantNext = !queue.length && !preparing && !drained;
      const body = { query_id: entry.data.query_id, choice: choice, response_ms: entry.responseMs, next: wantNext };
      if (current) body.shown = current.data.query_id; // its lease restarts now that it is on screen
      if (wantNext) body.exclude = held();
      try {
        const out = await post("/api/label", body);
        page.labelsSent += 1;
        setStatus(choice === "skip" ? "skipped" : "saved: " + choice + (choice === "equal" ? "" : " is better"));
        setProgress(out.progress);
        if (wantNext) {
          if (out.next === null) drained = true;
          else if (out.next && !held().includes(out.next.query_id)) enqueue(out.next);
        }
      } catch (e) {
        page.error = String(e.message || e);
        if (e.status === 409) { setStatus("not saved: " + page.error); return; } // answered or taken already
        setStatus("error: " + page.error + " (not saved: that pair comes back next)");
        queue.unshift(entry); // shown again after the pair on screen
      }
    });
  }

  async function showDone(t0) {
    current = null; page.queryId = null; queue = []; drained = false;
    clearClips();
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

  async function showData(data, t0) { // the server's next pair (null: nothing left); its entry if queued already
    if (data === null) { await showDone(t0); return; }
    const i = queue.findIndex((e) => e.data.query_id === data.query_id);
    const entry = i >= 0 ? queue.splice(i, 1)[0] : await prepare(data);
    if (i >= 0) setProgress(data.progress);
    await showPair(entry, t0, i < 0);
  }

  async function loadNext(t0) {
    page.state = "loading";
    await settle();
    await showData(await getNext("/api/next"), t0);
  }

  async function answer(choice, t0) {
    if (choice === "undo") {
      page.state = "loading";
      await settle(); // the answers sent first: the last one is the one undone
      const out = await post("/api/undo", {});
      setStatus("undone: query " + out.undone.query_id + " (" + out.undone.choice + ")");
      setProgress(out.progress);
      if (current) { queue.unshift(current); current = null; page.queryId = null; } // shown again after the undone
      drained = false;
      await loadNext(t0); // the undone pair: leased back to this labeler, served first
      return;
    }
    if (page.state === "done" && choice !== "skip") { await loadNext(t0); return; } // a pair may be free again
    if (page.state !== "ready" || choice === "recheck") return;
    if (!current) { await loadNext(t0); return; } // the last pair failed to load: any key tries again
    // the time to the first answer: a retry after an error does not add the failed request's time
    if (current.responseMs === undefined) current.responseMs = t0 - shownAt;
    const answered = current;
    if (!queue.length && (preparing || chained)) { page.state = "loading"; await settle(); } // the next is on its way
    const entry = queue.shift();
    if (entry) { // the next pair is here: shown at once, the answer sent behind it
      const then = display(entry);
      page.fromQueue += 1;
      send(answered, choice);
      shownAt = await ready(page, t0);
      then();
      fill();
      return;
    }
    page.state = "loading"; // nothing ready after it: answer and get the next pair in one round trip
    const out = await post("/api/label", {
      query_id: answered.data.query_id, choice: choice, response_ms: answered.responseMs, next: true,
    });
    current = null; page.queryId = null; drained = false; // labelled: never sent again, even if the next fails to load
    page.labelsSent += 1;
    setStatus(choice === "skip" ? "skipped" : "saved: " + choice + (choice === "equal" ? "" : " is better"));
    setProgress(out.progress);
    if (out.next !== undefined) { await showData(out.next, t0); return; }
    await loadNext(t0); // the next pair could not be served with the answer: ask for it
  }
  const act = actor(
    page, "pair", answer,
    () => { current = null; page.queryId = null; }, // labelled or taken already: move on
    () => current !== null,
  );

  const keys = { ArrowLeft: "left", ArrowRight: "right", ArrowDown: "equal", s: "skip", S: "skip", u: "undo", U: "undo" };
  document.addEventListener("keydown", (ev) => {
    if (ev.altKey || ev.ctrlKey || ev.metaKey) return;
    if (controls.key(ev.key) && page.state === "ready") { // the clips, not a label (a held key repeats: frame by frame)
      ev.preventDefault();
      controls.control(controls.key(ev.key));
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
