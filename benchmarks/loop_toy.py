"""Iterative CPL on the toy (PointGoal-v0): the loop's final policy vs offline CPL at equal labels.

Every method gets 200 return-teacher labels in the end and trains the same CPL (MLP 64x64, batch 32,
lr 1e-3, 2,000 gradient steps per training, one torch thread); success is over the same 100 evaluation
episodes (seeds 10,000..10,099) for every method.

- ``loop-<query>-<start>``: ``IterativeCPL`` with ``rounds=4, queries=50``; round 0 rolls out the toy's own
  behaviour (30% expert, 70% heading for decoys, 0.3 action noise) for 100 episodes, rounds 1-3 roll out the
  current policy with 0.3 exploration noise; 2 segments of 10 steps per episode; ``query`` random or
  disagreement (5 reward models, 10 candidates per query), ``start`` warm (train on from the last policy) or
  scratch (a new policy each round). Its success after each round gives the curve at 50/100/150/200 labels.
  On request: ``loop-disagreement-pool-scratch`` (candidate pairs from any two segments so far) and
  ``loop-random-scratch-e400`` (400 episodes per round, 1 segment each: 4x the rollouts, more diverse segments),
  ``loop-disagreement-cpl-scratch`` (disagreement of 5 CPL policies' advantages instead of reward models).
- ``rlhf-loop`` (on request): the online RLHF baseline at equal labels, ``IterativeRLHF`` with the same rounds,
  queries (random), teacher and evaluation: each round refits a reward model on all labels so far (2,000 gradient
  steps; round 0 also clones a BC reference on the labelled segments) and continues PPO (KL 2 to that reference,
  the loop's toy PPO settings) for 8,192 online transitions; rounds 1-3 label rollouts of PPO's policy.
- ``offline``: the same behaviour rolled out for 400 episodes (the loop's total), 200 random pairs labelled
  once; CPL trained from scratch on the first 50, 100, 150 and 200 of them (the curve).
- ``offline-toydata``: CPL on 200 labels of the toy's own dataset (``make_point_dataset``: 300 episodes that
  do not stop at the goal, segments of 20 steps), the issue's reference setting.

One JSON per run under ``benchmarks/results/loop/per_run/`` (an existing one is kept, so an interrupted sweep
resumes); ``--summarize`` writes ``loop_toy.json``, ``loop_toy.md`` (mean ± std over seeds) and ``loop_toy.png``.

Usage::

    nice -n 10 python benchmarks/loop_toy.py --seeds 0,1,2,3,4
    python benchmarks/loop_toy.py --summarize
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

import sb3_cpl  # noqa: F401  (registers PointGoal-v0)
from sb3_cpl import CPL, PreferenceDataset
from sb3_cpl.data import collect
from sb3_cpl.data.generate.teachers import label_pairs, random_pairs
from sb3_cpl.data.toy import make_point_dataset
from sb3_cpl.io.provenance import code_revision, cpu_name
from sb3_cpl.loop import IterativeCPL, IterativeRLHF, PointToyBehaviour, evaluate_policy_success
from sb3_cpl.loop.loop import TOY_CPL_KWARGS

ENV_ID = "PointGoal-v0"
RESULTS = Path(__file__).parent / "results" / "loop"
ROUNDS, QUERIES, STEPS, EPISODES, EVAL_EPISODES, EVAL_SEED = 4, 50, 2000, 100, 100, 10_000
LOOP_METHODS = {
    "loop-random-warm": {"query": "random", "warm_start": True},
    "loop-random-scratch": {"query": "random", "warm_start": False},
    "loop-disagreement-warm": {"query": "disagreement", "warm_start": True},
    "loop-disagreement-scratch": {"query": "disagreement", "warm_start": False},
    "loop-disagreement-pool-scratch": {"query": "disagreement", "warm_start": False, "candidates": "pool"},
    "loop-random-scratch-e400": {"query": "random", "warm_start": False, "episodes": 400, "segments_per_episode": 1},
    "loop-disagreement-cpl-scratch": {"query": "disagreement", "warm_start": False, "ensemble": "cpl"},
    # each round's labels teach a segment classifier that relabels the pool before CPL trains (CPL(relabel=...))
    "loop-random-scratch-relabel": {"query": "random", "warm_start": False, "cpl_kwargs": {"relabel": {"seed": 0}}},
    "loop-disagreement-scratch-relabel": {
        "query": "disagreement",
        "warm_start": False,
        "cpl_kwargs": {"relabel": {"seed": 0}},
    },
    # queries where an ensemble of segment classifiers (the relabeling's model, bootstrap resamples) disagrees most
    "loop-classifier-scratch-relabel": {
        "query": "disagreement",
        "warm_start": False,
        "ensemble": "classifier",
        "cpl_kwargs": {"relabel": {"seed": 0}},
    },
}
#: the online RLHF baseline at equal labels: IterativeRLHF's rounds (reward model refit on all labels, PPO continued
#: for RLHF_PPO_STEPS transitions, random queries, the loop's toy PPO settings; its segments are PPO's rollouts)
RLHF_PPO_STEPS = 8192
METHODS = ["offline", "offline-toydata", *LOOP_METHODS, "rlhf-loop"]
DEFAULT_METHODS = METHODS[:-7]  # pool candidates, 400 episodes, the CPL ensemble and relabeling on request (--methods)
RUNS = RESULTS / "per_run"  # one JSON per run (a folder named runs/ is ignored by git)


def _cpl(data: PreferenceDataset, seed: int) -> CPL:
    kw = json.loads(json.dumps(TOY_CPL_KWARGS))
    kw["batch_size"] = min(kw["batch_size"], data.num_pairs)
    return CPL("MlpPolicy", ENV_ID, data, seed=seed, device="cpu", **kw).learn(STEPS, log_interval=None)


def run_loop(method: str, seed: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        common = dict(
            teacher="return", queries=QUERIES, seed=seed, steps=STEPS, eval_episodes=EVAL_EPISODES,
            eval_seed=EVAL_SEED, workers=1, verbose=0, episodes=EPISODES,
        )  # fmt: skip
        loop: IterativeCPL
        if method == "rlhf-loop":  # steps: the reward model's gradient steps per round (and the BC reference's)
            loop = IterativeRLHF(ENV_ID, Path(tmp) / "run", query="random", ppo_steps=RLHF_PPO_STEPS, **common)
        else:
            loop = IterativeCPL(ENV_ID, Path(tmp) / "run", **{**common, **LOOP_METHODS[method]})
        history = loop.run(ROUNDS)
        config = loop.config.to_dict()
    return {
        "labels": [e["labels"] for e in history],
        "success": [e["success_rate"] for e in history],
        "return": [e["mean_return"] for e in history],
        "rollout_success": [e["rollout_success_rate"] for e in history],
        "seconds": history[-1]["cumulative_wall_clock_s"],
        "history": history,
        "config": config,
    }


def run_offline(seed: int) -> dict[str, Any]:
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*segments are missing")
        data = collect(
            ENV_ID, teacher="return", seed=seed, n_segments=2 * EPISODES * ROUNDS, n_pairs=0,
            n_episodes=EPISODES * ROUNDS, segment_length=10, behaviour=PointToyBehaviour(), workers=1, progress=False,
        )  # fmt: skip
    rng = np.random.default_rng([seed, 7])
    pairs = random_pairs(len(data), QUERIES * ROUNDS, rng)
    labels = label_pairs(data.score, pairs, rng)
    out: dict[str, Any] = {"labels": [], "success": [], "return": [], "segments": len(data)}
    for m in range(QUERIES, QUERIES * ROUNDS + 1, QUERIES):
        train = PreferenceDataset(data.obs, data.action, pairs=pairs[:m], label=labels[:m], reward=data.reward)
        ev = evaluate_policy_success(_cpl(train, seed), ENV_ID, EVAL_EPISODES, EVAL_SEED)
        out["labels"].append(m)
        out["success"].append(ev["success_rate"])
        out["return"].append(ev["mean_return"])
    out["seconds"] = time.perf_counter() - start
    out["behaviour_success_rate"] = data.metadata["summary"]["behaviour_success_rate"]
    return out


def run_offline_toydata(seed: int) -> dict[str, Any]:
    start = time.perf_counter()
    data = make_point_dataset(n_episodes=300, expert_fraction=0.3, seed=seed, n_pairs=QUERIES * ROUNDS + 20)
    assert data.pairs is not None and data.label is not None
    m = QUERIES * ROUNDS
    train = PreferenceDataset(data.obs, data.action, pairs=data.pairs[:m], label=data.label[:m], reward=data.reward)
    ev = evaluate_policy_success(_cpl(train, seed), ENV_ID, EVAL_EPISODES, EVAL_SEED)
    seconds = time.perf_counter() - start
    return {"labels": [m], "success": [ev["success_rate"]], "return": [ev["mean_return"]], "seconds": seconds}


def run(method: str, seed: int) -> dict[str, Any]:
    if method == "offline":
        return run_offline(seed)
    if method == "offline-toydata":
        return run_offline_toydata(seed)
    return run_loop(method, seed)


# ---------------------------------------------------------------------- summary
def _load_runs() -> dict[str, dict[int, dict[str, Any]]]:
    runs: dict[str, dict[int, dict[str, Any]]] = {}
    for path in sorted(RUNS.glob("*.json")):
        rec = json.loads(path.read_text())
        runs.setdefault(rec["method"], {})[int(rec["seed"])] = rec
    return runs


def summarize() -> None:
    runs = _load_runs()
    table: dict[str, Any] = {}
    for method in [m for m in METHODS if m in runs]:
        seeds = sorted(runs[method])
        labels = runs[method][seeds[0]]["labels"]
        succ = np.array([runs[method][s]["success"] for s in seeds])
        ret = np.array([runs[method][s]["return"] for s in seeds])
        secs = np.array([runs[method][s]["seconds"] for s in seeds])
        table[method] = {
            "seeds": seeds,
            "labels": labels,
            "success_mean": succ.mean(axis=0).tolist(),
            "success_std": succ.std(axis=0).tolist(),
            "return_mean": ret.mean(axis=0).tolist(),
            "return_std": ret.std(axis=0).tolist(),
            "final_success_per_seed": succ[:, -1].tolist(),
            "seconds_mean": float(secs.mean()),
        }
    summary = {
        "task": ENV_ID,
        "setting": {
            "rounds": ROUNDS,
            "queries": QUERIES,
            "steps_per_training": STEPS,
            "episodes_per_round": EPISODES,
            "evaluation_episodes": EVAL_EPISODES,
            "cpl": TOY_CPL_KWARGS,
        },  # fmt: skip
        "machine": {"python": platform.python_version(), "torch": th.__version__, "threads": 1, "cpu": _cpu()},
        "methods": table,
    }
    (RESULTS / "loop_toy.json").write_text(json.dumps(summary, indent=2))
    lines = [
        "| method | labels | success at 50 / 100 / 150 / 200 labels (mean ± std) | final success per seed "
        "| final return | s per run |",
        "|---|---|---|---|---|---|",
    ]
    for method, row in table.items():
        cells = " / ".join(f"{m:.2f} ± {s:.2f}" for m, s in zip(row["success_mean"], row["success_std"]))
        per_seed = " / ".join(f"{x:.2f}" for x in row["final_success_per_seed"])
        lines.append(
            f"| {method} | {row['labels'][-1]} | {cells} | {per_seed} | {row['return_mean'][-1]:.3f} ± "
            f"{row['return_std'][-1]:.3f} | {row['seconds_mean']:.0f} |"
        )
    (RESULTS / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    _plot(table)


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _plot(table: dict[str, Any]) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed (pip install sb3_cpl[plots]): no plot")
        return
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for method, row in table.items():
        x, m, s = np.array(row["labels"]), np.array(row["success_mean"]), np.array(row["success_std"])
        style = "o--" if method.startswith("offline") else "o-"
        ax.plot(x, m, style, label=f"{method} ({len(row['seeds'])} seeds)")
        ax.fill_between(x, m - s, m + s, alpha=0.12)
    ax.set_xlabel("labels (preference pairs)")
    ax.set_ylabel("success rate (100 episodes)")
    ax.set_title(f"{ENV_ID}: iterative CPL (4 rounds x 50 queries) vs offline CPL")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(RESULTS / "loop_toy.png", dpi=120)
    print(f"wrote {RESULTS / 'loop_toy.png'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", default="0,1,2,3,4", help="comma-separated seeds")
    parser.add_argument("--methods", default=",".join(DEFAULT_METHODS), help="comma-separated methods")
    parser.add_argument("--summarize", action="store_true", help="only rebuild the summary, table and plot")
    parser.add_argument("--redo", action="store_true", help="rerun runs that have a result already")
    parser.add_argument("--no-summary", action="store_true", help="run only: keep the summary, table and plot as they are")
    args = parser.parse_args()
    th.set_num_threads(1)
    if not args.summarize:
        RUNS.mkdir(parents=True, exist_ok=True)
        for method in args.methods.split(","):
            if method not in METHODS:
                raise SystemExit(f"unknown method {method!r} (known: {', '.join(METHODS)})")
            for seed in (int(s) for s in args.seeds.split(",")):
                path = RUNS / f"{method}-s{seed}.json"
                if path.exists() and not args.redo:
                    continue
                rec = {"method": method, "seed": seed, "commit": code_revision(), "cpu": cpu_name(), **run(method, seed)}
                tmp = path.with_suffix(".tmp")
                tmp.write_text(json.dumps(rec, indent=1))
                shutil.move(tmp, path)
                took = f"{rec['seconds']:.0f} s"
                print(f"{method} seed {seed}: success {rec['success']} at labels {rec['labels']} ({took})", flush=True)
    if not args.no_summary:
        summarize()


if __name__ == "__main__":
    main()
