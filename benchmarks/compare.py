"""Train one method on one preference dataset and evaluate it: the unit run of the benchmarks.

    python benchmarks/compare.py --data drawer.npz --algo cpl --steps 6000 --seed 0 --out results/run.json

Writes a JSON file with the evaluation curve (success rate and return every ``--eval-freq`` steps),
final success (mean of the last 3 evaluations), best success, wall-clock and steps per second.
Skips the run when ``--out`` already exists (so a long benchmark can be resumed).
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
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.monitor import Monitor

import sb3_cpl
from sb3_cpl import CPL, PIQL, SFT, PreferenceDataset
from sb3_cpl.data.dataset import atomic_write

METHODS: dict[str, tuple[type, dict[str, Any]]] = {
    "cpl": (CPL, {}),
    "cpl_lambda1": (CPL, {"contrastive_bias": 1.0}),
    "sft": (SFT, {"bc_data": "preferred"}),
    "bc": (SFT, {"bc_data": "all"}),
    "piql": (PIQL, {}),
}


def _parameter_count(model: Any) -> int:
    """Trained parameters of every network the model saves (actor, critics, reward model; not target copies)."""
    seen: set[int] = set()
    total = 0
    for name in model._get_torch_save_params()[0]:
        if "target" in name:
            continue
        obj = model
        for part in name.split("."):
            obj = getattr(obj, part)
        if isinstance(obj, th.nn.Module):
            for p in obj.parameters():
                if id(p) not in seen:
                    seen.add(id(p))
                    total += p.numel()
    return total


def run(args: argparse.Namespace) -> dict[str, Any]:
    th.set_num_threads(args.threads)
    data = PreferenceDataset.load(args.data)
    env_id = data.metadata["env_id"]
    env_kwargs = data.metadata.get("env_kwargs") or {}
    algo_cls, extra = METHODS[args.algo]
    kwargs: dict[str, Any] = dict(
        learning_rate=args.lr,
        batch_size=args.batch_size,
        policy_kwargs=dict(net_arch=[args.width, args.width], dropout=args.dropout),
        seed=args.seed,
        **extra,
    )
    if algo_cls is CPL:
        kwargs.update(bc_steps=args.bc_steps, lr_warmup_steps=args.warmup, alpha=args.alpha)
        kwargs.setdefault("contrastive_bias", args.contrastive_bias)
    if algo_cls is PIQL:
        kwargs.update(reward_steps=args.reward_steps)
    env = gym.make(env_id, **env_kwargs)
    model = algo_cls("MlpPolicy", env, data, **kwargs)
    eval_env = Monitor(gym.make(env_id, **env_kwargs))
    eval_env.reset(seed=10_000 + args.seed)
    log_dir = Path(args.out).with_suffix("")  # evaluations.npz lands here (EvalCallback keeps curves only with a log_path)
    cb = EvalCallback(eval_env, n_eval_episodes=args.eval_episodes, eval_freq=args.eval_freq, log_path=str(log_dir), verbose=0)
    start = time.time()
    model.learn(args.steps, callback=cb, log_interval=args.eval_freq)
    wall = time.time() - start
    succ = np.array(cb.evaluations_successes, dtype=float).mean(axis=1) if cb.evaluations_successes else np.array([])
    params = _parameter_count(model)
    return {
        "algo": args.algo,
        "data": str(args.data),
        "env_id": env_id,
        "seed": args.seed,
        "steps": args.steps,
        "hyperparameters": {k: v for k, v in kwargs.items() if k != "policy_kwargs"} | {"net_arch": [args.width] * 2},
        "timesteps": [int(t) for t in cb.evaluations_timesteps],
        "success": succ.tolist(),
        "return": [float(np.mean(r)) for r in cb.evaluations_results],
        "final_success": float(succ[-3:].mean()) if succ.size else None,
        "best_success": float(succ.max()) if succ.size else None,
        "wall_clock_s": round(wall, 1),
        "parameters": int(params),
        "versions": {"sb3_cpl": sb3_cpl.__version__, "torch": th.__version__},
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="PreferenceDataset .npz")
    p.add_argument("--algo", choices=sorted(METHODS), default="cpl")
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--bc-steps", type=int, default=0)
    p.add_argument("--warmup", type=int, default=500)
    p.add_argument("--reward-steps", type=int, default=2000, help="P-IQL: reward-model steps (counted in --steps)")
    p.add_argument("--alpha", type=float, default=0.1)
    p.add_argument("--contrastive-bias", type=float, default=0.5)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--dropout", type=float, default=0.0)
    p.add_argument("--eval-freq", type=int, default=1000)
    p.add_argument("--eval-episodes", type=int, default=25)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", required=True, help="result JSON (skipped when it exists)")
    args = p.parse_args()
    if Path(args.out).exists():
        print(f"{args.out} exists, skipping")
        return
    result = run(args)
    atomic_write(args.out, lambda tmp: Path(tmp).write_text(json.dumps(result, indent=1)))
    print(json.dumps({k: result[k] for k in ("algo", "env_id", "seed", "final_success", "best_success", "wall_clock_s")}))


if __name__ == "__main__":
    main()
