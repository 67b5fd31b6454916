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
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor

import sb3_cpl
from sb3_cpl import CPL, PIQL, SFT, PreferenceDataset
from sb3_cpl.common.evaluation import parameter_count
from sb3_cpl.data.dataset import atomic_write
from sb3_cpl.rlhf import PPORLHF

METHODS: dict[str, tuple[type, dict[str, Any]]] = {
    "cpl": (CPL, {}),
    "cpl_lambda1": (CPL, {"contrastive_bias": 1.0}),
    "sft": (SFT, {"bc_data": "preferred"}),
    "bc": (SFT, {"bc_data": "all"}),
    "piql": (PIQL, {}),
    "ppo_rlhf_kl2": (PPORLHF, {"beta_kl": 2.0}),
    "ppo_rlhf_kl5": (PPORLHF, {"beta_kl": 5.0}),
}
# Ablations of CPL: "cpl_bcpre" spends the paper's share (40%) of the steps on BC pretraining first.
BC_PRETRAIN_FRACTION = 0.4
METHODS["cpl_bcpre"] = (CPL, {})


class TimedEvalCallback(EvalCallback):
    """SB3's EvalCallback that also adds up the seconds spent evaluating (so training speed excludes them)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.eval_seconds = 0.0

    def _on_step(self) -> bool:
        start = time.time()
        result = super()._on_step()
        self.eval_seconds += time.time() - start
        return result


def run(args: argparse.Namespace) -> dict[str, Any]:
    th.set_num_threads(args.threads)
    data = PreferenceDataset.load(args.data)
    env_id = data.metadata["env_id"]
    env_kwargs = data.metadata.get("env_kwargs") or {}
    algo_cls, extra = METHODS[args.algo]
    net = dict(net_arch=[args.width, args.width])
    kwargs: dict[str, Any] = dict(learning_rate=args.lr, seed=args.seed, device=args.device, **extra)
    if algo_cls is PPORLHF:
        # online: --ppo-transitions environment transitions after the offline reward-model and BC stages
        kwargs.update(
            reward_steps=args.reward_steps,
            bc_steps=args.ppo_bc_steps,
            reward_kwargs=dict(net_arch=[args.width, args.width], batch_size=args.batch_size),
            policy_kwargs=net,
            n_steps=args.ppo_n_steps,
            batch_size=64,
            n_epochs=10,
        )
        env: Any = make_vec_env(env_id, n_envs=args.ppo_envs, seed=args.seed, env_kwargs=env_kwargs)
        total, eval_freq = args.ppo_transitions, max(args.ppo_eval_freq // args.ppo_envs, 1)
    else:
        kwargs.update(batch_size=args.batch_size, policy_kwargs=net | dict(dropout=args.dropout))
        if algo_cls is not PIQL:
            kwargs.update(precision=args.precision)
        if algo_cls is CPL:
            bc_steps = int(BC_PRETRAIN_FRACTION * args.steps) if args.algo == "cpl_bcpre" else args.bc_steps
            kwargs.update(bc_steps=bc_steps, lr_warmup_steps=args.warmup, alpha=args.alpha)
            kwargs.setdefault("contrastive_bias", args.contrastive_bias)
        if algo_cls is PIQL:
            kwargs.update(reward_steps=args.reward_steps)
        env = gym.make(env_id, **env_kwargs)
        total, eval_freq = args.steps, args.eval_freq
    model = algo_cls("MlpPolicy", env, data, **kwargs)
    eval_env = Monitor(gym.make(env_id, **env_kwargs))
    eval_env.reset(seed=10_000 + args.seed)
    log_dir = Path(args.out).with_suffix("")  # evaluations.npz lands here (EvalCallback keeps curves only with a log_path)
    cb = TimedEvalCallback(eval_env, n_eval_episodes=args.eval_episodes, eval_freq=eval_freq, log_path=str(log_dir), verbose=0)
    start = time.time()
    if algo_cls is PPORLHF:
        model.learn(total, callback=cb)
    else:
        model.learn(total, callback=cb, log_interval=args.eval_freq)
    wall = time.time() - start
    succ = np.array(cb.evaluations_successes, dtype=float).mean(axis=1) if cb.evaluations_successes else np.array([])
    params = parameter_count(model)
    train_s = wall - cb.eval_seconds
    result: dict[str, Any] = {
        "algo": args.algo,
        "data": str(args.data),
        "env_id": env_id,
        "seed": args.seed,
        "steps": total,
        "hyperparameters": {k: v for k, v in kwargs.items() if k not in ("policy_kwargs", "reward_kwargs")}
        | {"net_arch": [args.width] * 2},
        "timesteps": [int(t) for t in cb.evaluations_timesteps],
        "success": succ.tolist(),
        "return": [float(np.mean(r)) for r in cb.evaluations_results],
        "final_success": float(succ[-3:].mean()) if succ.size else None,
        "best_success": float(succ.max()) if succ.size else None,
        "wall_clock_s": round(wall, 1),
        "eval_s": round(cb.eval_seconds, 1),
        "train_s": round(train_s, 1),
        "parameters": int(params),
        "precision": getattr(model, "resolved_precision", "fp32"),
        "threads": args.threads,
        "versions": {"sb3_cpl": sb3_cpl.__version__, "torch": th.__version__},
    }
    if isinstance(model, PPORLHF):
        n_updates = int(model._n_updates) * (args.ppo_envs * args.ppo_n_steps // 64)
        result |= {
            "online_transitions": int(model.online_transitions),
            "dataset_state_actions": int(model.dataset_state_actions),
            "gradient_steps": args.reward_steps + args.ppo_bc_steps + n_updates,
            "reward_val_accuracy": model.pretrain_metrics.get("val/reward_accuracy"),
        }
    else:
        result["gradient_steps"] = total
    result["gradient_steps_per_s"] = round(result["gradient_steps"] / max(train_s, 1e-9), 2)
    return result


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
    p.add_argument("--ppo-transitions", type=int, default=100_000, help="PPO-RLHF: online environment transitions")
    p.add_argument("--ppo-bc-steps", type=int, default=2000, help="PPO-RLHF: BC steps of the reference policy")
    p.add_argument("--ppo-envs", type=int, default=4, help="PPO-RLHF: parallel environments (in-process)")
    p.add_argument("--ppo-n-steps", type=int, default=512, help="PPO-RLHF: rollout steps per environment")
    p.add_argument("--ppo-eval-freq", type=int, default=20_000, help="PPO-RLHF: evaluate every this many transitions")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--device", default="cpu", help="cpu, cuda or auto (training device)")
    p.add_argument("--precision", default="auto", choices=["auto", "fp32", "bf16"], help="CPL/SFT training precision")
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
