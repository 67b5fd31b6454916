"""Success against the number of labels on the toy (PointGoal-v0): offline CPL on N labels, and the same N labels
with the pool relabelled (``CPL(relabel=...)``: a segment classifier fitted on the N labels labels random pairs of
all the segments, keeping those it is confident of); filtered BC on the same N labels (``SFT(bc_data="top")``, the
top 20% of the segments ranked by the Bradley-Terry fit of the N pairs, ``fbc``, or by a segment classifier fitted
to them, ``fbc-classifier``; same network, batch, learning rate and steps). Ratings instead of comparisons
(``ratings``: CPL, ``ratings-fbc``: filtered BC): N answers are N segments (drawn at random) rated 1-5 by a synthetic
rater, the quintile of the segment's return among the dataset's 600 segments, turned into pairs by the labeling
export's rule (``ratings_to_pairs``: every two rated segments with different ratings; ties give no pair); past 600
answers every segment is rated. A rating shows one clip, a comparison two.

Every point trains the same CPL as ``benchmarks/loop_toy.py``'s ``offline-toydata`` (the toy's own dataset:
``make_point_dataset(n_episodes=300, expert_fraction=0.3, seed=<seed>)``, 600 segments of 20 steps; MLP 64x64,
batch 32, lr 1e-3, 2,000 gradient steps, one torch thread) and is evaluated on the same 100 episodes (seeds
10,000..10,099). The N labels are the dataset's first N return-teacher pairs. "All labels" is the dataset's 1,996.

    nice -n 10 python benchmarks/labels_vs_success.py --seeds 0,1,2,3,4          # resumable: one JSON per point
    nice -n 10 python benchmarks/labels_vs_success.py --seeds 0,1,2,3,4 --methods fbc,fbc-classifier
    python benchmarks/labels_vs_success.py --report --plot docs/labels_vs_success.png   # table and figure
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

import sb3_cpl  # noqa: F401  (registers PointGoal-v0)
from sb3_cpl import CPL, SFT
from sb3_cpl.data.dataset import atomic_write
from sb3_cpl.data.toy import make_point_dataset
from sb3_cpl.io.provenance import code_revision, cpu_name
from sb3_cpl.label.export import ratings_to_pairs
from sb3_cpl.loop import evaluate_policy_success
from sb3_cpl.loop.loop import TOY_CPL_KWARGS

ENV_ID = "PointGoal-v0"
RESULTS = Path(__file__).parent / "results" / "labels_vs_success"
LABELS = (25, 50, 100, 200, 400, 1996)
# method -> (algorithm, its arguments beyond the toy's CPL settings)
METHODS: dict[str, tuple[str, dict[str, Any]]] = {
    "offline": ("cpl", {}),
    "offline-relabel": ("cpl", {"relabel": {"seed": 0}}),
    "fbc": ("sft", {"bc_data": "top", "top_fraction": 0.2}),
    "fbc-classifier": ("sft", {"bc_data": "top", "top_fraction": 0.2, "rank_by": "classifier"}),
    "ratings": ("cpl", {}),
    "ratings-fbc": ("sft", {"bc_data": "top", "top_fraction": 0.2}),
}
NAMES = {
    "offline": "CPL",
    "offline-relabel": "CPL, pool relabelled",
    "fbc": "filtered BC, Bradley-Terry ranks",
    "fbc-classifier": "filtered BC, classifier ranks",
    "ratings": "CPL, N ratings 1-5",
    "ratings-fbc": "filtered BC, N ratings 1-5",
}
STEPS, EVAL_EPISODES, EVAL_SEED = 2000, 100, 10_000


def synthetic_ratings(data: Any, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, dict[int, int]]:
    """N random segments rated 1-5 (the quintile of their return among all segments) and the pairs they give.

    :return: (pairs, label, the ratings by segment)
    """
    edges = np.quantile(data.score, [0.2, 0.4, 0.6, 0.8])
    rated = np.random.default_rng(10_000 + seed).permutation(len(data))[:n]
    ratings = {int(i): int(1 + np.searchsorted(edges, data.score[i], side="right")) for i in rated}
    pairs, label, _ = ratings_to_pairs({i: float(r) for i, r in ratings.items()})
    return pairs, label, ratings


def run_point(method: str, n_labels: int, seed: int) -> dict[str, Any]:
    """One point: CPL on the first ``n_labels`` pairs of the seed's toy dataset (relabelled for ``offline-relabel``)."""
    th.set_num_threads(1)
    start, cpu = time.perf_counter(), time.process_time()
    data = make_point_dataset(n_episodes=300, expert_fraction=0.3, seed=seed)
    assert data.pairs is not None and data.label is not None
    if method.startswith("ratings"):
        n = min(n_labels, len(data))
        pairs, label, _ = synthetic_ratings(data, n, seed)
        few = data.replace(pairs=pairs, label=label, score=None)
    else:
        n = min(n_labels, data.num_pairs)
        few = data.replace(pairs=data.pairs[:n], label=data.label[:n], score=None)  # the labels only, no teacher scores
    kw = json.loads(json.dumps(TOY_CPL_KWARGS))
    kw["batch_size"] = min(kw["batch_size"], n)
    algo, extra = METHODS[method]
    cls = CPL if algo == "cpl" else SFT
    model = cls("MlpPolicy", ENV_ID, few, seed=seed, device="cpu", **kw, **extra)
    model.learn(STEPS, log_interval=None)
    ev = evaluate_policy_success(model, ENV_ID, EVAL_EPISODES, EVAL_SEED)
    return {
        "method": method,
        "labels": n,
        "seed": seed,
        "success": ev["success_rate"],
        "mean_return": ev["mean_return"],
        "algo": algo,
        "arguments": extra,
        "relabel": getattr(model, "relabel_info", None),
        "rank": getattr(model, "rank_info", None),
        "training_pairs": int(model.sampler.dataset.num_pairs) if model.sampler is not None else None,
        "wall_s": round(time.perf_counter() - start, 1),
        "cpu_s": round(time.process_time() - cpu, 1),
        "cpu": cpu_name(),
        "commit": code_revision(),
    }


def _runs(results: Path) -> list[dict[str, Any]]:
    """The points, each with ``asked``: the label count it was run for (the file's ``n``; ``labels`` is what it got,
    fewer where the data has fewer: ratings of all 600 segments for 1,996)."""
    runs = []
    for f in sorted(results.glob("*.json")):
        r = json.loads(f.read_text())
        r["asked"] = int(f.stem.rsplit("_n", 1)[1].split("_s")[0])
        runs.append(r)
    return runs


def report(results: Path = RESULTS) -> list[str]:
    runs = _runs(results)
    lines = ["| labels | " + " | ".join(METHODS) + " |", "|---|" + "---|" * len(METHODS)]
    for n in LABELS:
        cells = []
        for m in METHODS:
            v = [r["success"] for r in runs if r["method"] == m and r["asked"] == n]
            cells.append(f"{np.mean(v):.2f} ± {np.std(v, ddof=1) if len(v) > 1 else 0:.2f} ({len(v)})" if v else "–")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return lines


def plot(out: Path, results: Path = RESULTS) -> None:
    """Success against labels (log scale), mean ± std over the seeds per method, with all 1,996 labels marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = _runs(results)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for m in METHODS:
        ns = [n for n in LABELS if any(r["method"] == m and r["asked"] == n for r in runs)]
        if not ns:
            continue
        vals = [[r["success"] for r in runs if r["method"] == m and r["asked"] == n] for n in ns]
        mean, std = np.array([np.mean(v) for v in vals]), np.array([np.std(v, ddof=1) if len(v) > 1 else 0 for v in vals])
        lo, hi = min(map(len, vals)), max(map(len, vals))
        seeds = f"{lo} seeds" if lo == hi else f"{lo}-{hi} seeds"
        ax.plot(ns, mean, marker="o", label=f"{NAMES.get(m, m)} ({seeds})")
        ax.fill_between(ns, mean - std, mean + std, alpha=0.15)
    full = [r["success"] for r in runs if r["method"] == "offline" and r["asked"] == max(LABELS)]
    if full:
        ax.axhline(0.9 * np.mean(full), color="grey", ls="--", lw=1, label="90% of CPL on all labels")
    ax.set_xscale("log")
    ax.set_xticks(list(LABELS), [str(n) for n in LABELS])
    ax.set_xlabel("answers: labelled pairs, or rated segments (log scale; ratings: all 600 at the right)")
    ax.set_ylabel("success rate (100 episodes)")
    ax.set_title("PointGoal-v0: success against labels (mean ± std over seeds)")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    atomic_write(out, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", default="0")
    p.add_argument("--labels", default=",".join(map(str, LABELS)))
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--results", default=str(RESULTS))
    p.add_argument("--report", action="store_true", help="print the table of the results and stop")
    p.add_argument("--plot", default=None, help="with --report: also draw the figure into this PNG file")
    args = p.parse_args()
    results = Path(args.results)
    if args.report:
        print("\n".join(report(results)))
        if args.plot:
            plot(Path(args.plot), results)
        return
    results.mkdir(parents=True, exist_ok=True)
    for seed in map(int, args.seeds.split(",")):
        for n in map(int, args.labels.split(",")):
            for method in args.methods.split(","):
                out = results / f"{method}_n{n}_s{seed}.json"
                if out.exists():
                    continue
                r = run_point(method, n, seed)
                atomic_write(out, lambda tmp, r=r: Path(tmp).write_text(json.dumps(r, indent=1)))
                print(f"{out.name}: success {r['success']:.2f} ({r['wall_s']:.0f} s)", flush=True)
    print("\n".join(report(results)))


if __name__ == "__main__":
    main()
