// The rating page: fetch a segment, loop its clip, send the labeler's score 1-5, repeat.
"use strict";
(function () {
  const params = new URLSearchParams(window.location.search);
  const labeler = params.get("labeler") || "";
  const qs = labeler ? "?labeler=" + encodeURIComponent(labeler) : "";
  const $ = (id) => document.getElementById(id);
  // read by tests
  const page = (window.sb3cpl = { state: "loading", itemId: null, timings: [], labelsSent: 0, error: null });
  let current = null;
  let shownAt = 0;
  let busy = false;
  let recheck = null;
  const prefetched = new Set();

  function setStatus(text) { $("status").textContent = text || ""; }
  function setProgress(p) {
    if (!p) return;
    const target = p.target || p.total || 0;
    const done = p.labelled + p.skipped;
    $("progress-fill").style.width = target ? (100 * done / target).toFixed(1) + "%" : "0";
    $("progress-bar").setAttribute("aria-valuemax", String(target));
    $("progress-bar").setAttribute("aria-valuenow", String(done));
    let text = p.labelled + " / " + target + " rated";
    if (p.skipped) text += " · " + p.skipped + " skipped";
    if (p.mine !== undefined) text += " · you: " + p.mine;
    $("progress-text").textContent = text;
  }
  function setLabeler(name) { if (name) $("labeler").textContent = "rating as " + name; }

  function media(side) {
    return new Promise((resolve, reject) => {
      let el;
      if (side.kind === "video") {
        el = document.createElement("video");
        el.muted = true; el.playsInline = true; el.preload = "auto"; el.loop = true;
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

  async function showItem(data, t0) {
    const el = await media(data.clip);
    $("item").hidden = false; $("choices").hidden = false; $("done").hidden = true;
    $("clip-one").replaceChildren(el);
    $("env-one").textContent = data.clip.env_id;
    $("steps-one").textContent = data.clip.steps + " · #" + data.clip.segment;
    if (el.tagName === "VIDEO") el.play().catch(() => {});
    for (const url of data.upcoming || []) {
      if (!prefetched.has(url)) { prefetched.add(url); fetch(url, { credentials: "same-origin" }).catch(() => {}); }
    }
    current = data;
    page.itemId = data.item_id;
    setProgress(data.progress);
    setLabeler(data.labeler);
    if (document.activeElement && document.activeElement.tagName === "BUTTON") document.activeElement.blur();
    await new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)));
    shownAt = performance.now();
    if (t0 !== undefined) page.timings.push(shownAt - t0);
    page.state = "ready";
  }

  async function showDone(t0) {
    current = null; page.itemId = null;
    $("item").hidden = true; $("choices").hidden = true; $("done").hidden = false;
    const p = await fetch("/api/progress" + qs).then((r) => r.json());
    setProgress(p);
    setLabeler(p.labeler);
    const waiting = p.remaining > (p.unservable || 0);
    $("done-title").textContent = waiting ? "Nothing for you right now" : "Nothing left to rate";
    $("done-text").textContent = waiting
      ? p.remaining + " segments are still open: others are rating them. This page checks again every 20 seconds."
      : "Every segment has its ratings. Thank you! Export them with sb3-cpl label export --feedback rating.";
    if (t0 !== undefined) page.timings.push(performance.now() - t0);
    page.state = "done";
    clearTimeout(recheck);
    recheck = setTimeout(() => { if (page.state === "done" && !busy) act("recheck"); }, waiting ? 20000 : 10000);
  }

  async function loadNext(t0) {
    page.state = "loading";
    const resp = await fetch("/api/rate/next" + qs, { credentials: "same-origin" });
    if (resp.status === 204) { await showDone(t0); return; }
    if (!resp.ok) throw new Error((await resp.json()).detail || resp.statusText);
    await showItem(await resp.json(), t0);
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

  async function act(what) {
    if (busy) return;
    const t0 = performance.now();
    busy = true;
    try {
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
    } catch (e) {
      if (e.status === 409) { current = null; page.itemId = null; }
      page.error = String(e.message || e);
      setStatus("error: " + page.error + (current ? "" : " (press a key to load the next clip)"));
      if (page.state !== "done") page.state = "ready";
    } finally {
      busy = false;
    }
  }

  const keys = { 1: "1", 2: "2", 3: "3", 4: "4", 5: "5", s: "skip", S: "skip", u: "undo", U: "undo" };
  document.addEventListener("keydown", (ev) => {
    if (ev.altKey || ev.ctrlKey || ev.metaKey) return;
    const what = keys[ev.key];
    if (!what) return;
    ev.preventDefault();
    if (ev.repeat) return; // a held key rates one clip
    act(what);
  });
  for (const b of document.querySelectorAll("button[data-score]")) {
    b.addEventListener("click", () => act(b.dataset.score));
  }
  setLabeler(labeler);
  fetch("/api/instructions" + qs, { credentials: "same-origin" }).then((r) => (r.ok ? r.json() : null)).then((out) => {
    if (out && out.html) { $("instructions-body").innerHTML = out.html; $("instructions").hidden = false; }
  }).catch(() => {});
  loadNext().catch((e) => {
    page.error = String(e.message || e);
    setStatus("error: " + page.error + " (press a key to try again)");
    page.state = "ready";
  });
})();
