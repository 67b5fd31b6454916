"""Probe one candidate of the ``hard`` preset's systematic error on one task, before a full-size measurement.

The ``hard`` preset (:func:`sb3_cpl.data.generate.behaviour.hard_mix`) mixes a good behaviour (random offsets in
``(0, hi / 2)``) with a poor one that sees the object(s) and goal shifted by the *same* offset in every episode.
This script collects a small dataset with a candidate offset ``k * hi`` along a direction, then trains BC (one
seed by default) on all of it and on its best 20% by the regret score (``benchmarks/data_presets.py``'s BC: MLP
256x256, lr 1e-3, batch 96, 25 evaluation episodes) and appends a line to ``benchmarks/results/hard_data/probes.jsonl``:
behaviour success, each component's success, the poor component's share of the best 20% (by score and by return),
BC on all, BC on the best 20%. The chosen offsets are :data:`sb3_cpl.envs.metaworld.HARD_OFFSET`.

Usage::

    python benchmarks/hard_probe.py --task sweep-into --k 2 --direction 0,1,0 --episodes 200 --workers 2
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))

from data_presets import bc_success, best_fifth, component_stats  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True, help="a paper task, e.g. sweep-into")
    p.add_argument("--k", type=float, default=2.0, help="the poor component's offset length in units of the calibrated hi")
    p.add_argument("--direction", default="1,0,0", help="x,y,z of the offset direction")
    p.add_argument("--episodes", type=int, default=100, help="behaviour episodes (5 segments each)")
    p.add_argument("--bc-steps", type=int, default=3000)
    p.add_argument("--bc-seeds", default="0", help="comma-separated BC seeds (the lists in the output line follow them)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--offset-from", type=int, default=0, help="the poor component's offset applies from this step on")
    p.add_argument("--no-tail", action="store_true", help="the regret teacher's V* without the tail bootstrap")
    p.add_argument("--data-dir", default=os.environ.get("SB3_CPL_BENCH_DATA", "/tmp/sb3_cpl_bench"))
    p.add_argument("--out", default=str(HERE / "results" / "hard_data" / "probes.jsonl"))
    args = p.parse_args()

    from sb3_cpl.data.generate.behaviour import hard_mix
    from sb3_cpl.data.generate.collect import collect
    from sb3_cpl.envs.metaworld import CALIBRATED_STRENGTH

    env_id = f"{args.task}-v3"
    hi = CALIBRATED_STRENGTH[env_id][1]
    direction = [float(x) for x in args.direction.split(",")]
    good, poor = hard_mix(env_id)  # the preset's components, with the candidate offset in the poor one
    # --offset-from always replaces the preset's step (door-open's 40), so the row's offset_from is what ran
    components = [
        good,
        {**poor, "strength": [args.k * hi, args.k * hi], "direction": direction, "offset_from": args.offset_from},
    ]
    tail = "-notail" if args.no_tail else ""
    late = f"-from{args.offset_from}" if args.offset_from else ""
    path = Path(args.data_dir) / f"{args.task}-hardprobe-k{args.k}-d{args.direction}-e{args.episodes}{late}{tail}.npz"
    start = time.time()
    data = collect(
        env_id,
        "dense",
        "regret",
        seed=0,
        n_episodes=args.episodes,
        n_segments=5 * args.episodes,
        workers=args.workers,
        progress=False,
        behaviour="perturbed-expert-mix",
        behaviour_params={"components": components},
        bootstrap_tail=not args.no_tail,
        out=path,
    )
    assert data.score is not None
    row = {
        "task": args.task,
        "k": args.k,
        "offset": (args.k * hi * np.asarray(direction) / np.linalg.norm(direction)).round(4).tolist(),
        "episodes": args.episodes,
        "offset_from": args.offset_from,
        "bootstrap_tail": not args.no_tail,
        "generation_s": round(time.time() - start, 1),
        "behaviour_success": data.metadata["behaviour_success_rate"],
        **(component_stats(data) or {}),
    }
    top = best_fifth(data.score)
    seeds = [int(s) for s in args.bc_seeds.split(",")]
    row["bc_steps"] = args.bc_steps
    all_ = [bc_success(data, env_id, args.bc_steps, 25, s)["success"] for s in seeds]
    top20 = [bc_success(data.subset(top), env_id, args.bc_steps, 25, s)["success"] for s in seeds]
    row["bc_all"], row["bc_top20"] = (all_[0], top20[0]) if len(seeds) == 1 else (all_, top20)
    row["bc_seeds"] = seeds
    row["command"] = " ".join(["python", *sys.argv])
    print(json.dumps(row), flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "a") as f:
        f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
