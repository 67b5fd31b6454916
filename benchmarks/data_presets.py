"""Measure the dense data preset on the paper's six Meta-World tasks.

For each task: generate the ``dense`` preset (2,500 segments of 64 steps from 500 episodes of 250
steps, perturbed-expert behaviour, regret teacher), record the behaviour success rate, the
generation time and the dataset summary; then train pure BC on all segments
(``CPL(..., bc_steps=total_steps)``, MLP 256x256, Adam lr 1e-3, batch 96) and, as a reference for what the data's best
segments show, BC on the top 20% of segments by teacher score; evaluate each on 25 episodes.

Results are appended task by task to ``benchmarks/results/data_presets.json`` (rerunning a task
replaces its entry), so an interrupted run keeps what it measured.

Usage::

    nice -n 10 python benchmarks/data_presets.py --tasks drawer-open,bin-picking --workers 2
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

RESULTS = Path(__file__).parent / "results" / "data_presets.json"
PAPER_TASKS = ("drawer-open", "bin-picking", "button-press", "door-open", "plate-slide", "sweep-into")


def bc_success(data: Any, env_id: str, steps: int, eval_episodes: int, seed: int) -> dict[str, Any]:
    """Pure BC (CPL with bc_steps = total steps) on ``data``, then its success rate."""
    import torch

    from sb3_cpl import CPL
    from sb3_cpl.common.evaluation import evaluate_success

    torch.set_num_threads(1)
    start = time.time()
    model = CPL(
        "MlpPolicy",
        gym.make(env_id, disable_env_checker=True),
        data,
        learning_rate=1e-3,
        batch_size=min(96, len(data) // 2),
        bc_steps=steps,
        policy_kwargs=dict(net_arch=[256, 256]),
        seed=seed,
        device="cpu",
    )
    model.learn(steps)
    train_s = time.time() - start
    success = evaluate_success(model, env_id, eval_episodes, seed=10_000 + 100 * seed)
    return {"success": success, "steps": steps, "seed": seed, "train_s": round(train_s, 1), "eval_episodes": eval_episodes}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default=",".join(PAPER_TASKS), help="comma-separated task names")
    parser.add_argument("--workers", type=int, default=2, help="collection workers")
    parser.add_argument("--episodes", type=int, default=None, help="override the preset's 500 episodes")
    parser.add_argument("--bc-steps", type=int, default=3000, help="BC gradient steps")
    parser.add_argument("--bc-seeds", default="0", help="comma-separated BC seeds")
    parser.add_argument("--eval-episodes", type=int, default=25)
    parser.add_argument("--no-bc", action="store_true", help="only generate and measure the data")
    parser.add_argument("--data-dir", default=os.environ.get("SB3_CPL_BENCH_DATA", "/tmp/sb3_cpl_bench"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--reuse", action="store_true", help="load the dataset from --data-dir when it exists")
    args = parser.parse_args()

    from sb3_cpl.data.collect import collect
    from sb3_cpl.data.dataset import PreferenceDataset

    results: dict[str, Any] = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    for task in args.tasks.split(","):
        env_id = f"{task}-v3"
        out = Path(args.data_dir) / f"{task}-dense-regret-s{args.seed}.npz"
        if args.reuse and out.exists():
            data = PreferenceDataset.load(out)
            print(f"reusing {out} (generated in {data.metadata['time_taken_s']} s)", flush=True)
        else:
            data = collect(
                env_id,
                "dense",
                "regret",
                seed=args.seed,
                n_episodes=args.episodes,
                workers=args.workers,
                progress=False,
                out=out,
            )
        md = data.metadata
        entry: dict[str, Any] = {
            "env_id": env_id,
            "preset": "dense",
            "teacher": "regret",
            "seed": args.seed,
            "n_segments": len(data),
            "segment_length": data.segment_length,
            "n_episodes": md["n_episodes"],
            "episode_length": md["episode_length"],
            "behaviour": md["behaviour"],
            "behaviour_success_rate": md["behaviour_success_rate"],
            "generation_time_s": md["time_taken_s"],
            "workers": md["workers"],
            "summary": md["summary"],
            "dataset": str(out),
        }
        print(json.dumps({k: entry[k] for k in ("env_id", "behaviour_success_rate", "generation_time_s")}), flush=True)
        if not args.no_bc:
            seeds = [int(s) for s in args.bc_seeds.split(",")]
            entry["bc_all"] = [bc_success(data, env_id, args.bc_steps, args.eval_episodes, s) for s in seeds]
            assert data.score is not None
            top = np.argsort(data.score)[-len(data) // 5 :]
            entry["bc_top20"] = [bc_success(data.subset(top), env_id, args.bc_steps, args.eval_episodes, s) for s in seeds]
            print(json.dumps({"env_id": env_id, "bc_all": entry["bc_all"], "bc_top20": entry["bc_top20"]}), flush=True)
        entry["versions"] = md["versions"]
        entry["command"] = " ".join(["python", *sys.argv])
        previous = results.get(env_id, {})
        if args.reuse and previous.get("dataset") == entry["dataset"]:  # keep earlier BC seeds
            for key in ("bc_all", "bc_top20"):
                done = {r["seed"] for r in entry.get(key, [])}
                entry[key] = [r for r in previous.get(key, []) if r["seed"] not in done] + entry.get(key, [])
        results[env_id] = entry
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(json.dumps(results, indent=2, sort_keys=True))


if __name__ == "__main__":
    main()
