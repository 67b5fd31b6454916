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

``--task drawer-open`` (any of the paper's six): the same methods on a Meta-World task, on the table v3's seed-0
dataset of it (``<data-dir>/<task>-hard-regret-s0.npz``, 2,500 segments of 64 steps, generated when missing). The N
labels are N random pairs of its segments labelled by its regret teacher (hard labels; the pairs and labels drawn with
the point's seed, as ``loop_metaworld.py``'s offline CPL draws them); MLP 256x256, batch 32, lr 1e-3,
``META_STEPS`` gradient steps, 25 evaluation episodes (reset seeds 10,000..10,024). Results under
``results/labels_vs_success/<task>/``; ``--report --task T`` prints that task's table.

    nice -n 10 python benchmarks/labels_vs_success.py --task drawer-open --labels 100,400 --seeds 0,1,2 \
        --methods offline,offline-relabel,fbc,fbc-classifier --data-dir /work/bench_data
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

import sb3_cpl  # noqa: F401  (registers PointGoal-v0)
from sb3_cpl import CPL, SFT
from sb3_cpl.data.dataset import PreferenceDataset, atomic_write
from sb3_cpl.data.generate.teachers import label_pairs, random_pairs
from sb3_cpl.data.toy import make_point_dataset
from sb3_cpl.io.provenance import arrays_digest, code_revision, cpu_name, file_digest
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
#: a Meta-World point (``--task``): the budget, evaluation and network
META_STEPS, META_EVAL_EPISODES = 4000, 25
META_KWARGS: dict[str, Any] = {"batch_size": 32, "learning_rate": 1e-3, "policy_kwargs": {"net_arch": [256, 256]}}
META_METHODS = ("offline", "offline-relabel", "fbc", "fbc-classifier")


def synthetic_ratings(data: Any, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, dict[int, int]]:
    """N random segments rated 1-5 (the quintile of their return among all segments) and the pairs they give.

    :return: (pairs, label, the ratings by segment)
    """
    edges = np.quantile(data.score, [0.2, 0.4, 0.6, 0.8])
    rated = np.random.default_rng(10_000 + seed).permutation(len(data))[:n]
    ratings = {int(i): int(1 + np.searchsorted(edges, data.score[i], side="right")) for i in rated}
    pairs, label, _ = ratings_to_pairs({i: float(r) for i, r in ratings.items()})
    return pairs, label, ratings


def meta_dataset(task: str, data_dir: Path) -> Path:
    """The table v3's seed-0 dataset file of ``task`` (generated when missing, as ``dense_table.py run`` does)."""
    sys.path.insert(0, str(Path(__file__).parent))
    import dense_table

    return dense_table.ensure_dataset(data_dir, task, 1, "hard", 0)


def _data_record(path: Path) -> dict[str, str]:
    return {"path": str(path), "sha256": file_digest(path)[:16], "arrays_sha256": arrays_digest(path)[:16]}


def _labelled(method: str, n_labels: int, seed: int, task: str | None, path: Path | None) -> tuple[Any, int, str, dict]:
    """The point's training data, the labels it got, its env id and its training settings (``path``: the Meta-World
    task's dataset file)."""
    if task is not None:  # Meta-World: N random pairs of the dataset's segments, labelled by its regret teacher
        if method not in META_METHODS:
            raise SystemExit(f"--task: method {method!r} is toy-only (Meta-World: {', '.join(META_METHODS)})")
        assert path is not None
        data = PreferenceDataset.load(path)
        assert data.score is not None
        rng = np.random.default_rng([seed, 7])
        pairs = random_pairs(len(data), n_labels, rng)
        few = data.replace(pairs=pairs, label=label_pairs(data.score, pairs, rng), score=None)
        return few, n_labels, f"{task}-v3", json.loads(json.dumps(META_KWARGS))
    data = make_point_dataset(n_episodes=300, expert_fraction=0.3, seed=seed)
    assert data.pairs is not None and data.label is not None
    if method.startswith("ratings"):
        n = min(n_labels, len(data))
        pairs, label, _ = synthetic_ratings(data, n, seed)
        return data.replace(pairs=pairs, label=label, score=None), n, ENV_ID, json.loads(json.dumps(TOY_CPL_KWARGS))
    n = min(n_labels, data.num_pairs)
    few = data.replace(pairs=data.pairs[:n], label=data.label[:n], score=None)  # the labels only, no teacher scores
    return few, n, ENV_ID, json.loads(json.dumps(TOY_CPL_KWARGS))


def run_point(method: str, n_labels: int, seed: int, task: str | None = None, data_dir: Path = Path(".")) -> dict[str, Any]:
    """One point: CPL on the first ``n_labels`` pairs of the seed's toy dataset (relabelled for ``offline-relabel``),
    or, with ``task``, on ``n_labels`` labelled pairs of the Meta-World task's dataset."""
    th.set_num_threads(1)
    start, cpu = time.perf_counter(), time.process_time()
    path = None if task is None else meta_dataset(task, data_dir)  # generated or checked once for the point
    few, n, env_id, kw = _labelled(method, n_labels, seed, task, path)
    kw["batch_size"] = min(kw["batch_size"], n)
    algo, extra = METHODS[method]
    cls = CPL if algo == "cpl" else SFT
    model = cls("MlpPolicy", env_id, few, seed=seed, device="cpu", **kw, **extra)
    model.learn(STEPS if task is None else META_STEPS, log_interval=None)
    episodes = EVAL_EPISODES if task is None else META_EVAL_EPISODES
    ev = evaluate_policy_success(model, env_id, episodes, EVAL_SEED)
    return {
        "method": method,
        "task": task or ENV_ID,
        "labels": n,
        "seed": seed,
        "success": ev["success_rate"],
        "mean_return": ev["mean_return"],
        "algo": algo,
        "arguments": extra,
        "steps": STEPS if task is None else META_STEPS,
        "eval_episodes": episodes,
        "relabel": getattr(model, "relabel_info", None),
        "rank": getattr(model, "rank_info", None),
        "training_pairs": int(model.sampler.dataset.num_pairs) if model.sampler is not None else None,
        "wall_s": round(time.perf_counter() - start, 1),
        "cpu_s": round(time.process_time() - cpu, 1),
        "cpu": cpu_name(),
        "commit": code_revision(),
    } | ({} if path is None else {"data": _data_record(path)})  # digests outside the timing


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
    methods = [m for m in METHODS if any(r["method"] == m for r in runs)]
    lines = ["| labels | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for n in sorted({r["asked"] for r in runs}):
        cells = []
        for m in methods:
            v = [r["success"] for r in runs if r["method"] == m and r["asked"] == n]
            cells.append(f"{np.mean(v):.2f} ± {np.std(v, ddof=1) if len(v) > 1 else 0:.2f} ({len(v)})" if v else "–")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return lines


def plot(out: Path, results: Path = RESULTS, task: str | None = None) -> None:
    """Success against labels (log scale), mean ± std over the seeds per method, with all 1,996 labels marked (the
    toy), or the label counts run (``task``: a Meta-World task's results)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = _runs(results)
    counts = sorted({r["asked"] for r in runs}) if task is not None else list(LABELS)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for m in METHODS:
        ns = [n for n in counts if any(r["method"] == m and r["asked"] == n for r in runs)]
        if not ns:
            continue
        vals = [[r["success"] for r in runs if r["method"] == m and r["asked"] == n] for n in ns]
        mean, std = np.array([np.mean(v) for v in vals]), np.array([np.std(v, ddof=1) if len(v) > 1 else 0 for v in vals])
        lo, hi = min(map(len, vals)), max(map(len, vals))
        seeds = f"{lo} seeds" if lo == hi else f"{lo}-{hi} seeds"
        ax.plot(ns, mean, marker="o", label=f"{NAMES.get(m, m)} ({seeds})")
        ax.fill_between(ns, mean - std, mean + std, alpha=0.15)
    full = [r["success"] for r in runs if r["method"] == "offline" and r["asked"] == max(LABELS)]
    if full and task is None:
        ax.axhline(0.9 * np.mean(full), color="grey", ls="--", lw=1, label="90% of CPL on all labels")
    ax.set_xscale("log")
    ax.set_xticks(counts, [str(n) for n in counts])
    if task is None:
        ax.set_xlabel("answers: labelled pairs, or rated segments (log scale; ratings: all 600 at the right)")
    else:
        ax.set_xlabel("labelled pairs (log scale)")
    ax.set_ylabel(f"success rate ({EVAL_EPISODES if task is None else META_EVAL_EPISODES} episodes)")
    ax.set_title(f"{task or 'PointGoal-v0'}: success against labels (mean ± std over seeds)")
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
    p.add_argument("--methods", default=None, help="comma-separated (default: all; with --task, META_METHODS)")
    p.add_argument("--results", default=str(RESULTS))
    p.add_argument("--report", action="store_true", help="print the table of the results and stop")
    p.add_argument("--plot", default=None, help="with --report: also draw the figure into this PNG file")
    p.add_argument("--task", default=None, help="a Meta-World task of the paper's six (default: the toy)")
    p.add_argument("--data-dir", default="benchmarks/data", help="--task: where the table v3's datasets are")
    args = p.parse_args()
    results = Path(args.results) if args.task is None else Path(args.results) / args.task
    if args.report:
        print("\n".join(report(results)))
        if args.plot:
            plot(Path(args.plot), results, args.task)
        return
    methods = (args.methods or ",".join(METHODS if args.task is None else META_METHODS)).split(",")
    for method in methods:  # all refused before the first point runs
        if method not in METHODS or (args.task is not None and method not in META_METHODS):
            raise SystemExit(f"unknown method {method!r} (known: {', '.join(METHODS if args.task is None else META_METHODS)})")
    results.mkdir(parents=True, exist_ok=True)
    for seed in map(int, args.seeds.split(",")):
        for n in map(int, args.labels.split(",")):
            for method in methods:
                out = results / f"{method}_n{n}_s{seed}.json"
                if out.exists():
                    continue
                r = run_point(method, n, seed, args.task, Path(args.data_dir))
                atomic_write(out, lambda tmp, r=r: Path(tmp).write_text(json.dumps(r, indent=1)))
                print(f"{out.name}: success {r['success']:.2f} ({r['wall_s']:.0f} s)", flush=True)
    print("\n".join(report(results)))


if __name__ == "__main__":
    main()
