"""PPL and IPL next to CPL on the toy task (PointGoal-v0), same data, same budget, same evaluation episodes.

    nice -n 10 python benchmarks/algos_toy.py --seeds 0,1,2 --steps 2000 --out benchmarks/results/algos

One JSON per (method, seed) under ``--out`` (existing ones are skipped: the run is resumable), then ``summary.md``.
Each method uses its ``PointGoal-v0`` entry of ``sb3_cpl/hyperparams/<algo>.yml`` (lr 1e-3, MLP 64x64, batch 32)
with ``--steps`` gradient steps; success rate over 100 evaluation episodes (seeds 123 + i), deterministic actions.

Methods: ``cpl`` (alpha 0.1, lambda 0.5, deterministic actor: the package's CPL), ``ppl`` (alpha 0.02, beta 1, lambda
1, Gaussian actor), ``ppl_beta0`` (PPL without its KL term: CPL's loss with PPL's alpha, lambda and Gaussian actor,
the ablation of the KL term), ``ppl_estimated`` (PPL on BC-estimated behaviour log-probabilities instead of the
true ones), ``ipl`` (chi^2 weight 0.5, expectile 0.75, beta 1/3), ``ppl_cg_nobc`` (PPL with a clipped-Gaussian
actor and lambda 0.5, benchmark.md section 14.1) and ``ppl_cg`` (the same after BC on all segments for 40% of the
steps: the six-task table's PPL-CG), ``ppl_cg_nobc_beta0`` (``ppl_cg_nobc`` without its KL term).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from sb3_cpl import CPL, IPL, PPL
from sb3_cpl.data.behaviour_logp import agreement, estimate
from sb3_cpl.data.dataset import atomic_write
from sb3_cpl.data.toy import make_point_dataset
from sb3_cpl.io.provenance import cpu_name

BASE = dict(learning_rate=1e-3, batch_size=32, mode="comparison", policy_kwargs=dict(net_arch=[64, 64]))
PPL_CG = dict(alpha=0.02, contrastive_bias=0.5, policy_kwargs=dict(net_arch=[64, 64], distribution="clipped_gaussian"))
METHODS: dict[str, tuple[type, dict[str, Any]]] = {
    "cpl": (CPL, dict(alpha=0.1, contrastive_bias=0.5)),
    "ppl": (PPL, dict(alpha=0.02)),
    "ppl_beta0": (PPL, dict(alpha=0.02, kl_coef=0.0)),
    "ppl_estimated": (PPL, dict(alpha=0.02)),
    "ipl": (IPL, dict(chi2_coef=0.5)),
    # benchmark.md section 14.1's two changes (a clipped-Gaussian actor, lambda 0.5), without and with BC first, and
    # without the KL term (kl_coef 0: CPL's loss with that actor, alpha and lambda)
    "ppl_cg_nobc": (PPL, PPL_CG),
    "ppl_cg": (PPL, PPL_CG),
    "ppl_cg_nobc_beta0": (PPL, {**PPL_CG, "kl_coef": 0.0}),
}
#: methods with BC on all segments for this share of the steps first (compare.py's BC_PRETRAIN_FRACTION)
BC_FIRST = {"ppl_cg": 0.4}


def success_rate(model: Any, n_episodes: int = 100, seed: int = 123) -> float:
    env = gym.make("PointGoal-v0")
    wins = 0
    for i in range(n_episodes):
        obs, _ = env.reset(seed=seed + i)
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, term, trunc, info = env.step(action)
            done = term or trunc
        wins += bool(info.get("is_success"))
    return wins / n_episodes


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--out", default="benchmarks/results/algos")
    args = p.parse_args()
    th.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = make_point_dataset(n_episodes=300, expert_fraction=0.3, seed=0)  # the tests' toy data
    estimated = None
    for seed in (int(s) for s in args.seeds.split(",")):
        for method in args.methods.split(","):
            path = out / f"{method}_s{seed}.json"
            if path.exists():
                continue
            cls, kw = METHODS[method]
            train = data
            extra: dict[str, Any] = {}
            if method == "ppl_estimated":
                if estimated is None:
                    estimated = estimate(data.replace(behaviour_log_prob=None), steps=2000, seed=0)
                train = estimated
                assert data.behaviour_log_prob is not None and estimated.behaviour_log_prob is not None
                extra["estimate_agreement"] = agreement(estimated.behaviour_log_prob, data.behaviour_log_prob)
            if method in BC_FIRST:
                kw = {**kw, "bc_steps": int(BC_FIRST[method] * args.steps)}
            start = time.time()
            model = cls("MlpPolicy", "PointGoal-v0", train, seed=seed, **{**BASE, **kw})
            model.learn(args.steps)
            train_s = time.time() - start
            result = {
                "method": method,
                "seed": seed,
                "steps": args.steps,
                "success": success_rate(model),
                "train_s": round(train_s, 1),
                "hyperparameters": {**BASE, **kw},
                "cpu": cpu_name(),
                **extra,
            }
            atomic_write(path, lambda tmp, r=result: Path(tmp).write_text(json.dumps(r, indent=1, default=str)))
            print(json.dumps({k: result[k] for k in ("method", "seed", "success", "train_s")}), flush=True)
    rows = []
    for method in METHODS:
        runs = [json.loads(f.read_text()) for f in sorted(out.glob(f"{method}_s*.json"))]
        if runs:
            succ = np.array([r["success"] for r in runs])
            per_seed = ", ".join(f"{r['success']:.2f}" for r in runs)
            std = succ.std(ddof=1) if len(succ) > 1 else 0.0
            rows.append(
                f"| {method} | {len(runs)} | {succ.mean():.2f} ± {std:.2f} | {per_seed} | "
                f"{np.median([r['train_s'] for r in runs]):.0f} |"
            )
    table = ["| method | seeds | success (mean ± std) | per seed | train s (median) |", "|---|---|---|---|---|", *rows]
    summary = out / "summary.md"
    atomic_write(summary, lambda tmp: Path(tmp).write_text("\n".join(table) + "\n"))
    print("\n".join(table))


if __name__ == "__main__":
    main()
