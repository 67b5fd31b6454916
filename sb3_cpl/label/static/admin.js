// The admin page: progress per labeler, held leases (release), agreement, labels per hour, downloads.
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const page = (window.sb3cpl = { state: "loading", summary: null, error: null, refreshes: 0 });
  const params = new URLSearchParams(window.location.search);
  const batch = params.get("batch");
  const bq = batch !== null ? "batch=" + encodeURIComponent(batch) : "";

  function cell(text, cls) {
    const td = document.createElement("td");
    td.textContent = text;
    if (cls) td.className = cls;
    return td;
  }
  function fillTable(id, rows) {
    const body = $(id).querySelector("tbody");
    body.replaceChildren(...rows);
    if ($(id + "-empty")) { $(id + "-empty").hidden = rows.length > 0; $(id).hidden = rows.length === 0; }
  }
  function ago(t, now) {
    const s = Math.max(0, Math.round(now - t));
    if (s < 60) return s + " s ago";
    if (s < 3600) return Math.round(s / 60) + " min ago";
    return (s / 3600).toFixed(1) + " h ago";
  }
  let shownDownloads = null;
  const pct = (f) => (f === null || f === undefined ? "–" : (100 * f).toFixed(0) + "%");

  function render(s) {
    const p = s.progress;
    const done = p.labelled + p.skipped;
    $("progress-fill").style.width = p.total ? (100 * done / p.total).toFixed(1) + "%" : "0";
    $("progress-bar").setAttribute("aria-valuemax", String(p.total));
    $("progress-bar").setAttribute("aria-valuenow", String(done));
    $("progress-text").textContent = p.labelled + " / " + p.total + " labelled · " + p.labels + " labels · overlap " + s.overlap;
    $("store-batch").textContent = s.batch === null ? "all batches" : "batch " + (s.batch || "(unnamed)");

    const rate = s.rate.by_labeler;
    fillTable("labelers", s.labelers.map((r) => {
      const tr = document.createElement("tr");
      const mine = rate[r.labeler] || {};
      tr.append(cell(r.labeler), cell(r.batch || "(unnamed)"), cell(String(r.labels), "n"), cell(String(r.skips), "n"),
        cell(String(mine.last_hour || 0), "n"), cell(mine.pace_per_hour ? mine.pace_per_hour.toFixed(0) : "–", "n"),
        cell(ago(r.last, s.now)));
      return tr;
    }));

    fillTable("leases", s.leases.map((l) => {
      const tr = document.createElement("tr");
      const button = document.createElement("button");
      button.className = "secondary"; button.textContent = "Release"; button.dataset.release = String(l.query_id);
      button.addEventListener("click", () => release(l.query_id));
      const td = document.createElement("td"); td.append(button);
      tr.append(cell(String(l.query_id), "n"), cell(l.labeler), cell(l.batch || "(unnamed)"),
        cell("#" + l.first + " vs #" + l.second), cell(Math.max(0, Math.round(l.expires - s.now)) + " s", "n"), td);
      return tr;
    }));

    const o = s.agreement.overall;
    $("agreement-overall").textContent = o.pairs ? pct(o.fraction) + " agree (" + o.agree + " of " + o.pairs + " shared labels)" : "No pair has two labelers yet";
    fillTable("agreement", s.agreement.by_labelers.map((a) => {
      const tr = document.createElement("tr");
      tr.append(cell(a.labelers.join(" · ")), cell(String(a.queries), "n"), cell(String(a.agree), "n"), cell(pct(a.fraction), "n"));
      return tr;
    }));

    $("rate-last").textContent = s.rate.last_hour + " labels in the last hour";
    const top = Math.max(1, ...s.rate.hours.map((h) => h.labels));
    const clock = (h) => new Date(h.hour * 1000).toISOString().slice(11, 16);
    $("hours").replaceChildren(...s.rate.hours.map((h) => {
      const bar = document.createElement("div");
      bar.className = "h"; bar.style.height = (100 * h.labels / top).toFixed(1) + "%";
      bar.title = clock(h) + " UTC: " + h.labels;
      if (h.labels) bar.dataset.n = String(h.labels); // the count above the bar (CSS ::before)
      return bar;
    }));
    const every = Math.max(1, Math.ceil(s.rate.hours.length / 8)); // about eight clock labels under the bars
    $("hour-axis").replaceChildren(...s.rate.hours.map((h, i) => {
      const tick = document.createElement("span");
      tick.textContent = (s.rate.hours.length - 1 - i) % every === 0 ? clock(h) : "";
      return tick;
    }));
    $("hours-top").textContent = top + " / h";

    renderRatings(s);
    $("raw-link").href = "/api/admin/export/raw" + (bq ? "?" + bq : "");
    const combine = $("combine").value;
    const key = combine + " " + s.data.map((d) => d.id).join(" ");
    if (key === shownDownloads) return; // the links stay put between refreshes (one may be under the pointer)
    shownDownloads = key;
    $("downloads").replaceChildren(...s.data.map((d) => {
      const li = document.createElement("li");
      const a = document.createElement("a");
      a.href = "/api/admin/export/dataset?data=" + d.id + "&combine=" + combine + (bq ? "&" + bq : "");
      a.textContent = "Training dataset (.npz) for " + d.name;
      a.setAttribute("download", "");
      a.className = "dataset-link";
      li.append(a);
      return li;
    }));
  }

  let shownRatingDownloads = null;
  function renderRatings(s) {
    const r = s.ratings;
    $("ratings-card").hidden = !(r.progress.total > 0 || r.labelers.length > 0);
    if ($("ratings-card").hidden) return;
    $("ratings-progress").textContent = r.progress.labelled + " / " + r.progress.total + " segments rated · " + r.progress.labels + " ratings";
    fillTable("raters", r.labelers.map((x) => {
      const tr = document.createElement("tr");
      tr.append(cell(x.labeler), cell(x.batch || "(unnamed)"), cell(String(x.ratings), "n"), cell(String(x.skips), "n"), cell(ago(x.last, s.now)));
      return tr;
    }));
    fillTable("rating-leases", r.leases.map((l) => {
      const tr = document.createElement("tr");
      const button = document.createElement("button");
      button.className = "secondary"; button.textContent = "Release"; button.dataset.releaseItem = String(l.item_id);
      button.addEventListener("click", () => release(l.item_id, "item_id"));
      const td = document.createElement("td"); td.append(button);
      tr.append(cell(String(l.item_id), "n"), cell(l.labeler), cell(l.batch || "(unnamed)"), cell("#" + l.segment),
        cell(Math.max(0, Math.round(l.expires - s.now)) + " s", "n"), td);
      return tr;
    }));
    $("raw-ratings-link").href = "/api/admin/export/raw?feedback=rating" + (bq ? "&" + bq : "");
    const key = r.data.map((d) => d.id).join(" ");
    if (key === shownRatingDownloads) return;
    shownRatingDownloads = key;
    $("rating-downloads").replaceChildren(...r.data.map((d) => {
      const li = document.createElement("li");
      const a = document.createElement("a");
      a.href = "/api/admin/export/dataset?feedback=rating&data=" + d.id + (bq ? "&" + bq : "");
      a.textContent = "Training dataset of the ratings (.npz) for " + d.name;
      a.setAttribute("download", "");
      a.className = "rating-dataset-link";
      li.append(a);
      return li;
    }));
  }

  async function refresh() {
    try {
      const resp = await fetch("/api/admin/summary" + (bq ? "?" + bq : ""), { credentials: "same-origin" });
      const out = await resp.json();
      if (!resp.ok) throw new Error(out.detail || resp.statusText);
      page.summary = out;
      render(out);
      page.error = null;
      page.refreshes += 1;
      page.state = "ready";
      $("status").textContent = "updated " + new Date().toLocaleTimeString();
    } catch (e) {
      page.error = String(e.message || e);
      $("status").textContent = "error: " + page.error;
    }
  }

  async function release(queryId, key) {
    const resp = await fetch("/api/admin/release", {
      method: "POST", credentials: "same-origin",
      headers: { "Content-Type": "application/json" }, body: JSON.stringify({ [key || "query_id"]: queryId }),
    });
    const out = await resp.json().catch(() => ({}));
    await refresh();
    page.released = resp.ok ? queryId : null;
    $("status").textContent = resp.ok
      ? "released " + (key === "item_id" ? "clip " : "query ") + queryId + (out.released ? " (held by " + out.released + ")" : "")
      : "error: " + (out.detail || resp.statusText);
  }

  $("combine").addEventListener("change", () => { if (page.summary) render(page.summary); });
  refresh();
  setInterval(refresh, 5000);
})();
