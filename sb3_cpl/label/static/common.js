// What the two labeling pages share (index.html: pairs, rate.html: one clip to score): the labeler's name from the
// URL, the status line and progress bar, the clip elements and the JSON requests. Loaded before app.js / rate.js.
"use strict";
window.sb3cplCommon = (function () {
  const params = new URLSearchParams(window.location.search);
  const labeler = params.get("labeler") || "";
  const qs = labeler ? "?labeler=" + encodeURIComponent(labeler) : "";
  const $ = (id) => document.getElementById(id);
  const prefetched = new Set();

  function setStatus(text) { $("status").textContent = text || ""; }

  function setProgress(p, verb) { // verb: what a done item is ("labelled", "rated")
    if (!p) return;
    const target = p.target || p.total || 0;
    const done = p.labelled + p.skipped;
    $("progress-fill").style.width = target ? (100 * done / target).toFixed(1) + "%" : "0";
    $("progress-bar").setAttribute("aria-valuemax", String(target));
    $("progress-bar").setAttribute("aria-valuenow", String(done));
    let text = p.labelled + " / " + target + " " + verb;
    if (p.skipped) text += " · " + p.skipped + " skipped";
    if (p.mine !== undefined) text += " · you: " + p.mine;
    $("progress-text").textContent = text;
  }

  function setLabeler(name, doing) { // the name the server files the answers under (the URL's, else the cookie's)
    if (name) $("labeler").textContent = doing + " as " + name;
  }

  function media(side, loop) {
    // an element for one clip, resolved once its first frame can be shown (loop: a video plays on and on)
    return new Promise((resolve, reject) => {
      let el;
      if (side.kind === "video") {
        el = document.createElement("video");
        el.muted = true; el.playsInline = true; el.preload = "auto";
        if (loop) el.loop = true;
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

  function prefetch(urls) { // warm the browser's cache with the next items' clips
    for (const url of urls || []) {
      if (!prefetched.has(url)) { prefetched.add(url); fetch(url, { credentials: "same-origin" }).catch(() => {}); }
    }
  }

  function painted() { // resolves once the page as it is now has been painted: the task after the next frame's
    // rendering (a second animation frame would wait one frame more, ~17 ms)
    return new Promise((resolve) => requestAnimationFrame(() => {
      const channel = new MessageChannel();
      channel.port1.onmessage = () => resolve();
      channel.port2.postMessage(null);
    }));
  }

  async function ready(page, t0) { // a new item is in the page: once it is painted, the time it is shown at
    // a clicked button keeps the focus, and Space or Enter would press it again on the new item
    if (document.activeElement && document.activeElement.tagName === "BUTTON") document.activeElement.blur();
    if (t0 !== undefined && page.timingsRaf2) { // the same time taken at the second animation frame (as before)
      requestAnimationFrame(() => requestAnimationFrame(() => page.timingsRaf2.push(performance.now() - t0)));
    }
    await painted();
    const shownAt = performance.now();
    if (t0 !== undefined) page.timings.push(shownAt - t0);
    page.state = "ready";
    return shownAt;
  }

  async function getNext(path, exclude) { // the next item's JSON, null when nothing is left (exclude: ids not to get)
    let url = path + qs;
    if (exclude && exclude.length) url += (qs ? "&" : "?") + "exclude=" + exclude.join(",");
    const resp = await fetch(url, { credentials: "same-origin" });
    if (resp.status === 204) return null;
    if (!resp.ok) throw new Error((await resp.json()).detail || resp.statusText);
    return resp.json();
  }

  function getProgress() { return fetch("/api/progress" + qs).then((r) => r.json()); }

  async function post(path, body) {
    const resp = await fetch(path + qs, {
      method: "POST", credentials: "same-origin", keepalive: true, // an answer on its way outlives a closed tab
      headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
    });
    const out = await resp.json().catch(() => ({}));
    if (!resp.ok) { const err = new Error(out.detail || resp.statusText); err.status = resp.status; throw err; }
    return out;
  }

  function actor(page, item, run, forget, showing) {
    // act(what): one answer (or undo, or recheck) at a time, run by run(what, t0); on an error the status line says
    // it, forget() drops the item shown when it was answered or taken already (409), showing(): an item is shown
    let busy = false;
    async function act(what) {
      if (busy) return;
      const t0 = performance.now();
      busy = true;
      try {
        await run(what, t0);
      } catch (e) {
        if (e.status === 409) forget(); // answered or taken already: move on
        page.error = String(e.message || e);
        setStatus("error: " + page.error + (showing() ? "" : " (press a key to load the next " + item + ")"));
        if (page.state !== "done") page.state = "ready";
      } finally {
        busy = false;
      }
    }
    act.busy = () => busy;
    return act;
  }

  let recheck = null;
  function done(page, t0, waiting, act) { // the done screen is shown: time it, ask again later
    if (t0 !== undefined) page.timings.push(performance.now() - t0);
    page.state = "done";
    clearTimeout(recheck);
    // asks again: an item another labeler held may be free, or new items were added (the loop's next round)
    recheck = setTimeout(() => { if (page.state === "done" && !act.busy()) act("recheck"); }, waiting ? 20000 : 10000);
  }

  function start(page, loadNext, doing) { // the name, the instructions, the first item
    setLabeler(labeler, doing);
    fetch("/api/instructions" + qs, { credentials: "same-origin" }).then((r) => (r.ok ? r.json() : null)).then((out) => {
      if (out && out.html) { $("instructions-body").innerHTML = out.html; $("instructions").hidden = false; }
    }).catch(() => {});
    loadNext().catch((e) => {
      page.error = String(e.message || e);
      setStatus("error: " + page.error + " (press a key to try again)");
      page.state = "ready"; // with nothing shown, a key press loads the next item
    });
  }

  // the clip controls of a page (#controls): its videos together, pause/play, one frame back or on, scrub, 0.5x-2x;
  // keys Space , . [ ] (key(ev.key) names the control of a key, or undefined). fps(): the frames per second shown
  const SPEEDS = [0.5, 0.75, 1, 1.5, 2];
  const CONTROL_KEYS = { " ": "play", ",": "back", ".": "forward", "[": "slower", "]": "faster" };
  const CONTROLS_HTML = // the buttons of #controls, the same on both pages
    '<button data-control="play" class="secondary" id="play-button"><kbd>Space</kbd> Pause</button>' +
    '<button data-control="back" class="secondary" title="one frame back (paused)"><kbd>,</kbd> Frame</button>' +
    '<button data-control="forward" class="secondary" title="one frame on (paused)">Frame <kbd>.</kbd></button>' +
    '<input type="range" id="scrub" min="0" max="1000" value="0" aria-label="position in the clips">' +
    '<button data-control="slower" class="secondary" title="slower"><kbd>[</kbd></button>' +
    '<span id="speed" aria-label="playback speed">1x</span>' +
    '<button data-control="faster" class="secondary" title="faster"><kbd>]</kbd></button>';
  function clipControls(page, selector, fps) {
    $("controls").innerHTML = CONTROLS_HTML;
    let speed = 1;
    const videos = () => Array.from(document.querySelectorAll(selector));
    const playLabel = (playing) => { $("play-button").innerHTML = "<kbd>Space</kbd> " + (playing ? "Pause" : "Play"); };
    function setSpeed(s) {
      speed = s;
      for (const v of videos()) v.playbackRate = s;
      $("speed").textContent = s + "x";
    }
    function control(what) {
      const vs = videos();
      if (!vs.length) return;
      const step = 1 / (fps() || 15);
      if (what === "play") {
        const paused = vs.every((v) => v.paused);
        for (const v of vs) { if (paused) v.play().catch(() => {}); else v.pause(); }
        playLabel(paused);
      } else if (what === "back" || what === "forward") {
        for (const v of vs) {
          v.pause();
          v.currentTime = Math.min(Math.max(0, v.currentTime + (what === "back" ? -step : step)), v.duration || 0);
        }
        playLabel(false);
      } else if (what === "slower" || what === "faster") {
        const i = SPEEDS.indexOf(speed) + (what === "faster" ? 1 : -1);
        setSpeed(SPEEDS[Math.min(Math.max(i, 0), SPEEDS.length - 1)]);
      }
      page.clip = { paused: vs.map((v) => v.paused), time: vs.map((v) => v.currentTime), rate: vs.map((v) => v.playbackRate) };
    }
    $("scrub").addEventListener("input", () => {
      const f = Number($("scrub").value) / 1000;
      for (const v of videos()) { v.pause(); v.currentTime = f * (v.duration || 0); }
      playLabel(false);
    });
    setInterval(() => { // the slider follows the clips while they play
      const v = videos()[0];
      if (v && !v.paused && v.duration) $("scrub").value = String(Math.round((1000 * v.currentTime) / v.duration));
    }, 100);
    for (const b of document.querySelectorAll("button[data-control]")) {
      b.addEventListener("click", () => { control(b.dataset.control); b.blur(); });
    }
    return { control, playLabel, speed: () => speed, key: (k) => CONTROL_KEYS[k] };
  }

  return { labeler, $, setStatus, setProgress, setLabeler, media, prefetch, ready, getNext, getProgress, post, actor,
    done, start, clipControls };
})();
