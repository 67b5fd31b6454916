"""Latency of the labeling page: from a key press to the next pair on screen, in headless Chromium.

    python benchmarks/label_latency.py --labels 200 --out benchmarks/results/label_latency.json

A bot presses ArrowLeft/ArrowRight/ArrowDown in the page as soon as a pair is on screen; the page records
``performance.now()`` at the key press and again when both clips of the next pair have their first frame decoded
and two animation frames have passed (painted). Two runs on Meta-World drawer-open-v3 clips (64-step segments
replayed from their simulator states, 128x128 H.264):

- ``warm``: the pairs' clips are in the cache (render-ahead kept up): the page + server + store path alone;
- ``paced``: a cold cache, every pair made of two segments never rendered before, the bot "thinking" ``--think``
  seconds per pair: whether rendering ahead in the background hides the rendering from a labeler of that speed.

Also written: the render time of one clip (the machine-side bound when every pair brings new segments) and a
markdown section (``label_latency.md``) for benchmark.md.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms, dtype=np.float64)
    return {
        "n": int(a.size),
        "median_ms": round(float(np.median(a)), 1),
        "p90_ms": round(float(np.percentile(a, 90)), 1),
        "p99_ms": round(float(np.percentile(a, 99)), 1),
        "max_ms": round(float(a.max()), 1),
        "mean_ms": round(float(a.mean()), 1),
    }


def run_page(driver, url: str, n_labels: int, think_s: float) -> list[float]:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    from benchmarks.browser import wait_for

    keys = [Keys.ARROW_LEFT, Keys.ARROW_RIGHT, Keys.ARROW_DOWN]
    driver.get(url)
    wait_for(driver, "window.sb3cpl.state === 'ready'", timeout=300)
    for i in range(n_labels):
        if think_s:
            time.sleep(think_s)
        n = driver.execute_script("return window.sb3cpl.timings.length")
        ActionChains(driver).send_keys(keys[i % 3]).perform()
        wait_for(driver, f"window.sb3cpl.timings.length > {n} && window.sb3cpl.state !== 'loading'", timeout=300)
    return [float(x) for x in driver.execute_script("return window.sb3cpl.timings")]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--labels", type=int, default=200, help="labels of the warm run (default: 200)")
    parser.add_argument("--segments", type=int, default=24, help="segments of the warm run (default: 24)")
    parser.add_argument("--segment-length", type=int, default=64, help="steps per segment (default: 64)")
    parser.add_argument("--paced-labels", type=int, default=20, help="labels of the paced run (default: 20)")
    parser.add_argument("--think", type=float, default=2.5, help="seconds per pair of the paced bot (default: 2.5)")
    parser.add_argument("--out", default=str(ROOT / "benchmarks/results/label_latency.json"))
    args = parser.parse_args()

    from benchmarks.browser import make_driver
    from sb3_cpl.data.dataset import atomic_write
    from sb3_cpl.io.provenance import cpu_name
    from sb3_cpl.label.demo import metaworld_segments
    from sb3_cpl.label.render import ClipRenderer
    from sb3_cpl.label.server import random_pairs, serve_in_thread
    from sb3_cpl.label.store import LabelStore

    load_start = os.getloadavg()[0]
    work = Path(tempfile.mkdtemp(prefix="label_latency_"))
    try:
        L = args.segment_length
        warm_data = work / "warm.npz"
        metaworld_segments("drawer-open-v3", n_segments=args.segments, segment_length=L, seed=0, out=warm_data)
        paced_data = work / "paced.npz"
        metaworld_segments("drawer-open-v3", n_segments=2 * args.paced_labels + 2, segment_length=L, seed=1, out=paced_data)

        renderer = ClipRenderer(work / "clips", size=128, fps=15, frame_step=2)  # the server's defaults
        t0 = time.perf_counter()
        renderer.get(str(warm_data), 0)  # worker start-up (spawn, imports, OpenGL context)
        startup_s = time.perf_counter() - t0
        render_s = []
        for i in range(1, args.segments):
            t0 = time.perf_counter()
            renderer.get(str(warm_data), i)
            render_s.append(time.perf_counter() - t0)
        print(f"render: start-up {startup_s:.1f} s, one {L}-step clip {np.median(render_s):.2f} s (median)", flush=True)

        driver = make_driver()
        results: dict = {}
        try:
            store = LabelStore(work / "warm.db")
            store.add_queries(warm_data, random_pairs(args.segments, args.labels + 1, seed=0))
            with serve_in_thread(store, renderer=renderer) as h:
                t0 = time.perf_counter()
                ms = run_page(driver, h.url + "/?labeler=bot", args.labels, 0.0)
                wall = time.perf_counter() - t0
            n_stored = len(store.labels())
            store.close()
            results["warm"] = {**stats(ms), "labels_stored": n_stored, "wall_s": round(wall, 1)}
            print("warm:", results["warm"], flush=True)

            store = LabelStore(work / "paced.db")
            n = args.paced_labels + 1
            store.add_queries(paced_data, np.arange(2 * n).reshape(n, 2))  # every pair: two new segments
            with serve_in_thread(store, renderer=renderer, ahead=3) as h:
                ms = run_page(driver, h.url + "/?labeler=bot", args.paced_labels, args.think)
            store.close()
            results["paced"] = {**stats(ms), "think_s": args.think}
            print("paced:", results["paced"], flush=True)
        finally:
            driver.quit()
            renderer.close()

        clip_s = float(np.median(render_s))
        warm_med = results["warm"]["median_ms"] / 1000.0
        out = {
            "what": "key press -> next pair on screen (both clips' first frame decoded, painted), headless Chromium",
            "command": "python benchmarks/label_latency.py " + " ".join(sys.argv[1:]),
            "cpu": cpu_name(),
            "cores": os.cpu_count(),
            "env": "drawer-open-v3",
            "segment_length": L,
            "clip": f"128x128 H.264 yuv420p mp4, 15 fps, every 2nd of {L} steps replayed from sim_state",
            "gl_backend": renderer.gl_backend,
            "load_average_1min": {"start": round(load_start, 2), "end": round(os.getloadavg()[0], 2)},
            "render_worker_startup_s": round(startup_s, 2),
            "render_clip_median_s": round(clip_s, 3),
            "render_clip_p90_s": round(float(np.percentile(render_s, 90)), 3),
            **results,
            "machine_bound_labels_per_min": {
                "cached_clips": round(60.0 / warm_med, 0),
                "two_new_clips_per_pair_one_worker": round(60.0 / (2 * clip_s), 1),
            },
            "created_unix": round(time.time(), 1),
        }

        def _write(tmp: str) -> None:
            Path(tmp).write_text(json.dumps(out, indent=2) + "\n")

        atomic_write(args.out, _write, suffix=".json")
        md = Path(args.out).with_suffix(".md")
        w, p = out["warm"], out["paced"]
        if p["median_ms"] > 3 * w["median_ms"]:
            verdict = (
                f"At {p['think_s']} s per pair with two never-rendered segments per pair it does not keep up here (the "
                "paced median is the rendering the labeler waits for): software rendering on these shared cores is the "
                "bottleneck for fresh segments. Segments that recur across pairs (random pairs of a pool, as in the "
                "dense preset) are rendered once; a GPU (`MUJOCO_GL=egl`) or `--clip-size`/`--frame-step` lower the cost."
            )
        else:
            verdict = f"At {p['think_s']} s per pair with two never-rendered segments per pair rendering ahead keeps up."
        paced_cells = " | ".join([str(p["n"])] + [f"{p[k]} ms" for k in ("median_ms", "p90_ms", "p99_ms", "max_ms")])
        text = f"""## Labeling page latency (`sb3-cpl label`)

Time from a key press to the next pair on screen (both clips' first frame decoded and painted), measured with
`performance.now()` in the page, headless Chromium driven by selenium, on {out["cpu"]} ({out["cores"]} cores shared
with other work), Meta-World drawer-open-v3, {L}-step segments replayed from `sim_state` (every 2nd step), 128x128
H.264 clips at 15 fps.
Command: `{out["command"]}` (1-minute load average {out["load_average_1min"]["start"]} at the start,
{out["load_average_1min"]["end"]} at the end: other jobs shared the cores).

| run | labels | median | p90 | p99 | max |
|---|---|---|---|---|---|
| warm (clips rendered ahead) | {w["n"]} | {w["median_ms"]} ms | {w["p90_ms"]} ms | {w["p99_ms"]} ms | {w["max_ms"]} ms |
| paced cold ({p["think_s"]} s per pair, two new segments per pair) | {paced_cells} |

Rendering one {L}-step clip takes {clip_s:.2f} s (median; software OpenGL, {out["gl_backend"]}), the render worker
starts in {startup_s:.1f} s. All {w["labels_stored"]} labels of the warm run are in the store.

Labels per minute: a person could not be measured here. The machine-side bound is about
{out["machine_bound_labels_per_min"]["cached_clips"]:.0f} labels/min when the clips are cached (the warm median), and
{out["machine_bound_labels_per_min"]["two_new_clips_per_pair_one_worker"]} labels/min when every pair brings two segments
never rendered before (one render worker, {2 * clip_s:.1f} s per pair). A person watching a
{(L // 2 + 1) / 15:.1f} s clip pair at least once and deciding needs several seconds per pair, so the person, not the
page, sets the pace as long as rendering keeps up. {verdict}
"""
        md.write_text(text)
        print(json.dumps(out, indent=2))
        print(text)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
