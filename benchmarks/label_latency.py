"""Latency of the labeling page, the code of an earlier commit and this tree side by side, in headless Chromium.

    python benchmarks/label_latency.py --before f32eda7 --out benchmarks/results/label_latency.json

Each side's server runs as a subprocess of its own checkout (``PYTHONPATH`` set to it; the earlier commit is checked
out with ``git worktree add --detach``), started as ``sb3-cpl label serve`` starts it; the sides take turns
(before, after, before, after: the same machine and load for both). A bot presses ArrowLeft/ArrowRight/ArrowDown in
the page as soon as a pair is on screen; the page records ``performance.now()`` at the key press and again when
both clips of the next pair have their first frame decoded and are painted. Meta-World drawer-open-v3 clips
(64-step segments replayed from their simulator states, 128x128 H.264). The runs of each turn:

- ``cold``: a server started on a fresh clip cache and segments never rendered (two new ones per pair); ``first
  pair`` is the time from spawning the server process to the first pair painted in the browser, then the bot labels
  at full speed (no think time): rendering is the bound;
- ``paced``: the same, the bot taking ``--think`` seconds per pair (a person watching the clips once): whether
  rendering ahead keeps up with a person;
- ``warm``: a server restarted on a clip cache that holds every clip (``first pair``: after a restart), the bot
  taking ``--warm-think`` seconds per pair (a person as fast as one can be: every pair shown, no clip watched to its
  end): the page + server + store path alone; ``warm-nothink``: the same at full speed (no think time, the bot
  pressing as soon as a pair is painted: faster than any person, it waits for the page to fetch the pair after).

The earlier page marks "painted" at the second animation frame after the clips are in the page; this tree's at the
task after the first frame (``timings``) and records the second-frame mark too (``timingsRaf2``), reported beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: how a side's server is started: ``serve()`` as ``sb3-cpl label serve`` calls it, on a store and clip cache given
LAUNCHER = (
    "import sys\nfrom sb3_cpl.label.server import serve\nserve(sys.argv[1], host='127.0.0.1', port=0, cache_dir=sys.argv[2])\n"
)


def stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms, dtype=np.float64)
    if a.size == 0:
        return {"n": 0}
    return {
        "n": int(a.size),
        "median_ms": round(float(np.median(a)), 1),
        "p90_ms": round(float(np.percentile(a, 90)), 1),
        "p99_ms": round(float(np.percentile(a, 99)), 1),
        "max_ms": round(float(a.max()), 1),
        "mean_ms": round(float(a.mean()), 1),
    }


class Server:
    """A side's labeling server in a subprocess: ``url`` once it printed it; ``stop()`` sends SIGTERM."""

    def __init__(self, root: Path, store: Path, cache: Path) -> None:
        env = dict(os.environ, PYTHONPATH=str(root))
        self.spawned = time.time()
        self.proc = subprocess.Popen(
            [sys.executable, "-c", LAUNCHER, str(store), str(cache)],
            cwd=str(root),
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: list[str] = []
        self._url = threading.Event()
        self.url = ""
        threading.Thread(target=self._read, daemon=True).start()
        if not self._url.wait(180):
            self.stop()
            raise RuntimeError("the server printed no URL:\n" + "".join(self.lines[-30:]))

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)
            if line.startswith("sb3-cpl label: http://") and not self.url:
                self.url = line.split()[2].rstrip("/")
                self._url.set()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def first_paint(driver: Any, url: str) -> float:
    """Open the page and return the unix time (s) at which its first pair is painted (a frame after 'ready')."""
    from selenium.common.exceptions import WebDriverException

    deadline = time.time() + 60
    while True:
        try:
            driver.get(url)
            break
        except WebDriverException:  # pragma: no cover - the server printed its URL: it accepts connections
            if time.time() > deadline:
                raise
            time.sleep(0.05)
    driver.set_script_timeout(300)
    return (
        driver.execute_async_script(
            "const done = arguments[arguments.length - 1];"
            "(function poll() {"
            "  if (window.sb3cpl && window.sb3cpl.state === 'ready') done(performance.timeOrigin + performance.now());"
            "  else requestAnimationFrame(poll);"
            "})();"
        )
        / 1000.0
    )


def run_bot(driver: Any, n_labels: int, think_s: float) -> dict[str, list[float]]:
    """Press a key ``n_labels`` times on the open page, each once the pair is on screen (and ``think_s`` later)."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    from benchmarks.browser import wait_for

    keys = [Keys.ARROW_LEFT, Keys.ARROW_RIGHT, Keys.ARROW_DOWN]
    for i in range(n_labels):
        if think_s:
            time.sleep(think_s)
        n = driver.execute_script("return window.sb3cpl.timings.length")
        ActionChains(driver).send_keys(keys[i % 3]).perform()
        wait_for(driver, f"window.sb3cpl.timings.length > {n} && window.sb3cpl.state !== 'loading'", timeout=300)
    wait_for(driver, f"window.sb3cpl.labelsSent >= {n_labels} || window.sb3cpl.state === 'done'", timeout=60)
    time.sleep(0.1)  # the last second-frame mark
    out = driver.execute_script("return {t: window.sb3cpl.timings, r: window.sb3cpl.timingsRaf2 || null}")
    return {"timings": [float(x) for x in out["t"]], "raf2": [float(x) for x in (out["r"] or [])]}


def one_run(driver: Any, root: Path, store: Path, cache: Path, n_labels: int, think_s: float, labeler: str) -> dict[str, Any]:
    """Spawn a side's server, time its first pair on screen, let the bot label; the run's numbers."""
    server = Server(root, store, cache)
    try:
        painted = first_paint(driver, server.url + f"/?labeler={labeler}")
        first_s = painted - server.spawned
        t0 = time.perf_counter()
        ms = run_bot(driver, n_labels, think_s)
        wall = time.perf_counter() - t0
        driver.get("about:blank")
    finally:
        server.stop()
    return {"first_pair_s": round(first_s, 3), **ms, "wall_s": round(wall, 1)}


def prerender(root: Path, store: Path, cache: Path, n_segments: int, data: Path) -> list[float]:
    """Render every segment of ``data`` into ``cache`` through a side's server, one request at a time: the seconds
    each clip took (0 once cached)."""
    import hashlib

    server = Server(root, store, cache)
    try:
        data_id = hashlib.sha1(str(data.resolve()).encode()).hexdigest()[:12]
        with urllib.request.urlopen(server.url + "/api/next?labeler=prerender", timeout=300) as r:
            r.read()  # the server knows a data file once it served a pair of it
        times = []
        for i in range(n_segments):
            t0 = time.perf_counter()
            with urllib.request.urlopen(server.url + f"/clips/{data_id}/{i}", timeout=300) as r:
                r.read()
            times.append(time.perf_counter() - t0)
        return times
    finally:
        server.stop()


def git(root: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, check=True).stdout.strip()


def checkout(rev: str, where: Path) -> Path:
    """The earlier commit checked out at ``where`` (a detached worktree; reused when it is there at that commit)."""
    commit = git(ROOT, "rev-parse", rev)
    if where.exists():
        if git(where, "rev-parse", "HEAD") != commit:
            raise SystemExit(f"{where} holds another commit than {rev}: remove it (git worktree remove {where})")
        return where
    git(ROOT, "worktree", "add", "--detach", str(where), commit)
    return where


def summarize(runs: list[dict[str, Any]], key: str = "timings") -> dict[str, Any]:
    ms = [x for r in runs for x in r[key]]
    return {**stats(ms), "first_pair_s": [r["first_pair_s"] for r in runs]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--before", default="f32eda7", help="the earlier commit (default: f32eda7)")
    parser.add_argument("--before-dir", default="/tmp/lat-before", help="where it is checked out")
    parser.add_argument("--sides", default="before,after", help="which sides to run (default: before,after)")
    parser.add_argument("--reps", type=int, default=2, help="turns of each side (default: 2)")
    parser.add_argument("--labels", type=int, default=80, help="labels of a warm run (default: 80)")
    parser.add_argument("--warm-think", type=float, default=0.5, help="seconds per pair of the warm bot (default: 0.5)")
    parser.add_argument("--nothink-labels", type=int, default=40, help="labels of a warm-nothink run (default: 40)")
    parser.add_argument("--segments", type=int, default=24, help="segments of the warm runs (default: 24)")
    parser.add_argument("--segment-length", type=int, default=64, help="steps per segment (default: 64)")
    parser.add_argument("--cold-labels", type=int, default=10, help="labels of a cold run (default: 10)")
    parser.add_argument("--paced-labels", type=int, default=10, help="labels of a paced run (default: 10)")
    parser.add_argument("--think", type=float, default=2.5, help="seconds per pair of the paced bot (default: 2.5)")
    parser.add_argument("--out", default=str(ROOT / "benchmarks/results/label_latency.json"))
    parser.add_argument(
        "--runs", default="cold,paced,warm,warm-nothink", help="which runs of a turn (default: all four, in this order)"
    )
    parser.add_argument("--note", default="", help="written into the result (e.g. what else ran on the machine)")
    args = parser.parse_args()

    from benchmarks.browser import make_driver
    from sb3_cpl.data.dataset import atomic_write
    from sb3_cpl.io.provenance import cpu_name
    from sb3_cpl.label.demo import metaworld_segments
    from sb3_cpl.label.server import random_pairs
    from sb3_cpl.label.store import LabelStore

    sides = [s for s in args.sides.split(",") if s]
    roots = {"after": ROOT}
    if "before" in sides:
        roots["before"] = checkout(args.before, Path(args.before_dir))
    commits = {s: git(roots[s], "rev-parse", "HEAD") for s in sides}
    dirty = {s: bool(git(roots[s], "status", "--porcelain", "--untracked-files=no")) for s in sides}
    load_start = os.getloadavg()
    started = time.time()
    work = Path(tempfile.mkdtemp(prefix="label_latency_"))
    L = args.segment_length
    try:
        warm_data = work / "warm.npz"
        metaworld_segments("drawer-open-v3", n_segments=args.segments, segment_length=L, seed=0, out=warm_data)
        wanted = [r for r in args.runs.split(",") if r]
        unknown = sorted(set(wanted) - {"cold", "paced", "warm", "warm-nothink"})
        if unknown:
            raise SystemExit(f"--runs: unknown {unknown} (known: cold, paced, warm, warm-nothink)")
        n_cold = max(args.cold_labels, args.paced_labels) + 2
        cold_data = work / "cold.npz"
        if {"cold", "paced"} & set(wanted):
            metaworld_segments("drawer-open-v3", n_segments=2 * n_cold, segment_length=L, seed=1, out=cold_data)

        def store(name: str, kind: str) -> Path:
            path = work / f"{name}.db"
            with LabelStore(path) as s:
                if kind == "warm":
                    s.add_queries(warm_data, random_pairs(args.segments, max(args.labels, args.nothink_labels) + 1, seed=0))
                else:  # every pair: two segments never rendered before
                    s.add_queries(cold_data, np.arange(2 * n_cold).reshape(n_cold, 2))
            return path

        render_s: dict[str, list[float]] = {}
        for side in sides:  # the warm runs' clips, rendered once per side (its own renderer and cache names)
            t = prerender(roots[side], store(f"pre-{side}", "warm"), work / f"clips-{side}", args.segments, warm_data)
            render_s[side] = t
            print(f"{side}: one clip {np.median(t):.2f} s (median of {len(t)}, one request at a time)", flush=True)

        kinds = ("warm", "warm-nothink", "cold", "paced")
        runs: dict[str, dict[str, list[dict[str, Any]]]] = {s: {k: [] for k in kinds} for s in sides}
        done: list[str] = []

        def write() -> None:  # after every run: a measurement cut short keeps what it measured
            results: dict[str, Any] = {}
            for side in sides:
                res: dict[str, Any] = {
                    "commit": commits[side],
                    "dirty": dirty[side],
                    "render_clip_median_s": round(float(np.median(render_s[side])), 3),
                    "render_clip_p90_s": round(float(np.percentile(render_s[side], 90)), 3),
                }
                for kind in kinds:
                    res[kind] = summarize(runs[side][kind])
                    if side == "after":
                        res[kind + "_second_frame"] = summarize(runs[side][kind], "raf2")
                res["runs"] = runs[side]
                results[side] = res
            out = {
                "what": "key press -> next pair on screen (both clips' first frame decoded, painted), headless "
                "Chromium; first_pair_s: server process spawned -> first pair painted",
                "command": "python benchmarks/label_latency.py " + " ".join(sys.argv[1:]),
                "cpu": cpu_name(),
                "cores": os.cpu_count(),
                "load_average_start": [round(x, 2) for x in load_start],
                "load_average_end": [round(x, 2) for x in os.getloadavg()],
                "env": "drawer-open-v3",
                "segment_length": L,
                "clip": f"128x128 H.264 yuv420p mp4, 15 fps, every 2nd of {L} steps replayed from sim_state",
                "gl": os.environ.get("MUJOCO_GL", "osmesa (default)"),
                "think_s": args.think,
                "warm_think_s": args.warm_think,
                "order": [f"{s}-{r}" for r in range(args.reps) for s in sides],
                "done": list(done),
                "complete": len(done) == args.reps * len(sides),
                "note": args.note,
                **results,
                "wall_s": round(time.time() - started, 1),
                "created_unix": round(time.time(), 1),
            }

            def _write(tmp: str) -> None:
                Path(tmp).write_text(json.dumps(out, indent=2) + "\n")

            atomic_write(args.out, _write, suffix=".json")
            Path(args.out).with_suffix(".md").write_text(table(out, sides))

        driver = make_driver()
        try:
            for rep in range(args.reps):
                for side in sides:  # before, after, before, after
                    root, tag = roots[side], f"{side}-{rep}"
                    plan = {  # run kind -> (store kind, clip cache, labels, think seconds)
                        "cold": ("cold", work / f"c-{tag}", args.cold_labels, 0.0),
                        "paced": ("cold", work / f"p-{tag}", args.paced_labels, args.think),
                        "warm": ("warm", work / f"clips-{side}", args.labels, args.warm_think),
                        "warm-nothink": ("warm", work / f"clips-{side}", args.nothink_labels, 0.0),
                    }
                    for kind in wanted:
                        data_kind, cache, n_labels, think = plan[kind]
                        r = one_run(driver, root, store(f"{kind}-{tag}", data_kind), cache, n_labels, think, "bot")
                        runs[side][kind].append(r)
                        print(f"{tag} {kind}: first pair {r['first_pair_s']} s, {stats(r['timings'])}", flush=True)
                    done.append(tag)
                    write()
        finally:
            driver.quit()
        print(Path(args.out).with_suffix(".md").read_text())
    finally:
        shutil.rmtree(work, ignore_errors=True)


def table(out: dict[str, Any], sides: list[str]) -> str:
    """The markdown table of a result: one row per side and run."""

    def cell(d: dict[str, Any]) -> str:
        return " | ".join(f"{d[k]:.0f}" for k in ("median_ms", "p90_ms", "p99_ms", "max_ms"))

    rows = []
    sides = [s for s in sides if out[s]["warm"]["n"]]
    names = {
        "warm": f"warm, {out['warm_think_s']} s per pair",
        "warm-nothink": "warm, no think time",
        "cold": "cold, no think time",
        "paced": f"cold, {out['think_s']} s per pair",
    }
    for kind in names:
        for side in sides:
            d = out[side][kind]
            if not d.get("n"):  # a kind this measurement did not run (--runs)
                continue
            first = "; ".join(f"{x:.2f}" for x in d["first_pair_s"])
            rows.append(f"| {names[kind]} | {side} | {d['n']} | {cell(d)} | {first} |")
            if side == "after":
                rows.append(f"| {names[kind]} | after, 2nd frame | {d['n']} | {cell(out[side][kind + '_second_frame'])} | |")
    renders = ", ".join(f"{s} {out[s]['render_clip_median_s']:.2f} s" for s in sides)
    commits = ", ".join(f"{s} `{out[s]['commit'][:7]}`" for s in sides)
    return (
        "| run | side | labels | median ms | p90 ms | p99 ms | max ms | first pair s (per turn) |\n"
        "|---|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n\n"
        f"One clip renders in {renders} (median). Commits: {commits}. CPU: {out['cpu']} ({out['cores']} cores), "
        f"load average {out['load_average_start'][0]} at the start, {out['load_average_end'][0]} at the end. "
        f"Turns: {', '.join(out['done'])}{'' if out['complete'] else ' (cut short)'}. {out['note']}\n"
    )


if __name__ == "__main__":
    main()
