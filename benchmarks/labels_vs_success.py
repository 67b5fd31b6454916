"""Success against the number of labels on the toy (PointGoal-v0): offline CPL on N labels, and the same N labels
with the pool relabelled (``CPL(relabel=...)``: a segment classifier fitted on the N labels labels random pairs of
all the segments, keeping those it is confident of).

Every point trains the same CPL as ``benchmarks/loop_toy.py``'s ``offline-toydata`` (the toy's own dataset:
``make_point_dataset(n_episodes=300, expert_fraction=0.3, seed=<seed>)``, 600 segments of 20 steps; MLP 64x64,
batch 32, lr 1e-3, 2,000 gradient steps, one torch thread) and is evaluated on the same 100 episodes (seeds
10,000..10,099). The N labels are the dataset's first N return-teacher pairs. "All labels" is the dataset's 1,996.

    nice -n 10 python benchmarks/labels_vs_success.py --seeds 0,1,2,3,4          # resumable: one JSON per point
    python benchmarks/labels_vs_success.py --report                             # the table (mean ± std over seeds)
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
from sb3_cpl import CPL
from sb3_cpl.data.dataset import atomic_write
from sb3_cpl.data.toy import make_point_dataset
from sb3_cpl.io.provenance import code_revision, cpu_name
from sb3_cpl.loop import evaluate_policy_success
from sb3_cpl.loop.loop import TOY_CPL_KWARGS

ENV_ID = "PointGoal-v0"
RESULTS = Path(__file__).parent / "results" / "labels_vs_success"
LABELS = (25, 50, 100, 200, 400, 1996)
METHODS = {"offline": None, "offline-relabel": {"seed": 0}}
STEPS, EVAL_EPISODES, EVAL_SEED = 2000, 100, 10_000


def run_point(method: str, n_labels: int, seed: int) -> dict[str, Any]:
    """One point: CPL on the first ``n_labels`` pairs of the seed's toy dataset (relabelled for ``offline-relabel``)."""
    th.set_num_threads(1)
    start, cpu = time.perf_counter(), time.process_time()
    data = make_point_dataset(n_episodes=300, expert_fraction=0.3, seed=seed)
    assert data.pairs is not None and data.label is not None
    n = min(n_labels, data.num_pairs)
    few = data.replace(pairs=data.pairs[:n], label=data.label[:n], score=None)  # the labels only, no teacher scores
    kw = json.loads(json.dumps(TOY_CPL_KWARGS))
    kw["batch_size"] = min(kw["batch_size"], n)
    relabel = METHODS[method]
    model = CPL("MlpPolicy", ENV_ID, few, seed=seed, device="cpu", relabel=relabel, **kw)
    model.learn(STEPS, log_interval=None)
    ev = evaluate_policy_success(model, ENV_ID, EVAL_EPISODES, EVAL_SEED)
    return {
        "method": method,
        "labels": n,
        "seed": seed,
        "success": ev["success_rate"],
        "mean_return": ev["mean_return"],
        "relabel": model.relabel_info,
        "training_pairs": int(model.sampler.dataset.num_pairs) if model.sampler is not None else None,
        "wall_s": round(time.perf_counter() - start, 1),
        "cpu_s": round(time.process_time() - cpu, 1),
        "cpu": cpu_name(),
        "commit": code_revision(),
    }


def report(results: Path = RESULTS) -> list[str]:
    runs = [json.loads(f.read_text()) for f in sorted(results.glob("*.json"))]
    lines = ["| labels | " + " | ".join(METHODS) + " |", "|---|" + "---|" * len(METHODS)]
    for n in LABELS:
        cells = []
        for m in METHODS:
            v = [r["success"] for r in runs if r["method"] == m and r["labels"] == n]
            cells.append(f"{np.mean(v):.2f} ± {np.std(v, ddof=1) if len(v) > 1 else 0:.2f} ({len(v)})" if v else "–")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", default="0")
    p.add_argument("--labels", default=",".join(map(str, LABELS)))
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--results", default=str(RESULTS))
    p.add_argument("--report", action="store_true", help="print the table of the results and stop")
    args = p.parse_args()
    results = Path(args.results)
    if args.report:
        print("\n".join(report(results)))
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
