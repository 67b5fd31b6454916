"""CPL next to its baselines (SFT, P-IQL, PPO-RLHF) on the toy PointGoal-v0 task: success and wall-clock.

Same data (``make_point_dataset(n_episodes=300, expert_fraction=0.3, seed=0)``: 600 segments of 20 steps,
12,000 state-action pairs, 1,996 labelled pairs) and the same small networks (64x64) for every method:

- CPL:      2,000 CPL steps, batch 32, lr 1e-3 (the [core] learning test)
- SFT:      2,000 BC steps on the preferred segments, same settings
- P-IQL:    1,000 reward-model steps + 1,000 IQL steps, lr 1e-3, reward MLP 64x64
- PPO-RLHF: 1,000 reward-model steps + 1,000 BC steps offline, then PPO for 20,480 online transitions
  (4 envs x 256 steps, 20 iterations, beta_kl 0.5, gamma 0.95, lr 1e-3), and the same with beta_kl 2.0
  (the paper's best on Meta-World)

Success is over 100 deterministic evaluation episodes. Wall-clock is per 1,000 gradient steps of each
phase (per 1,000 online transitions for PPO), single torch thread; on a shared machine compare the
numbers of one run with each other, not across runs.

Results go to ``benchmarks/results/toy_baselines.json``; rerunning a method replaces its entry.

Usage::

    nice -n 10 python benchmarks/toy_baselines.py --seeds 0,1,2
    nice -n 10 python benchmarks/toy_baselines.py --methods piql --seeds 0
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env

import sb3_cpl  # noqa: F401  (registers PointGoal-v0)
from sb3_cpl import CPL, SFT
from sb3_cpl.common.evaluation import evaluate_success
from sb3_cpl.data.toy import make_point_dataset
from sb3_cpl.piql import PIQL
from sb3_cpl.rlhf import PPORLHF

RESULTS = Path(__file__).parent / "results" / "toy_baselines.json"
ENV_ID = "PointGoal-v0"
NET = dict(net_arch=[64, 64])


def success_rate(model: Any, n_episodes: int = 100, seed: int = 123) -> float:
    """Fraction of deterministic episodes that end in success (episode i uses seed + i)."""
    return evaluate_success(model, ENV_ID, n_episodes, seed)


def _timed(fn: Any) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def run_cpl(data: Any, seed: int, sft: bool = False) -> dict[str, Any]:
    kw = dict(batch_size=32, learning_rate=1e-3, policy_kwargs=NET, seed=seed)
    model = SFT("MlpPolicy", ENV_ID, data, **kw) if sft else CPL("MlpPolicy", ENV_ID, data, **kw)
    seconds = _timed(lambda: model.learn(2000))
    return {"success": success_rate(model), "gradient_steps": 2000, "seconds_per_1k_steps": seconds / 2}


def run_piql(data: Any, seed: int) -> dict[str, Any]:
    kw = dict(
        batch_size=32,
        learning_rate=1e-3,
        reward_steps=1000,
        reward_schedule="sequential",  # the recipe benchmark.md section 5 measured: reward model first, then IQL
        iql_batch_size=256,
        reward_kwargs=dict(net_arch=[64, 64], learning_rate=1e-3),
        policy_kwargs=NET,
        critic_net_arch=[64, 64],
        seed=seed,
    )
    model = PIQL("MlpPolicy", ENV_ID, data, **kw)
    # one schedule as learn(2000); split in two calls to time the phases
    t_reward = _timed(lambda: model.learn(1000))
    t_iql = _timed(lambda: model.learn(1000, reset_num_timesteps=False))
    return {
        "success": success_rate(model),
        "gradient_steps": 2000,
        "reward_model_seconds_per_1k_steps": t_reward,
        "iql_seconds_per_1k_steps": t_iql,
        "seconds_per_1k_steps": (t_reward + t_iql) / 2,
    }


def run_ppo(data: Any, seed: int, beta_kl: float) -> dict[str, Any]:
    n_envs, n_steps, batch_size, n_epochs, iterations = 4, 256, 64, 10, 20
    model = PPORLHF(
        "MlpPolicy",
        make_vec_env(ENV_ID, n_envs=n_envs, seed=seed),
        data,
        beta_kl=beta_kl,
        reward_steps=1000,
        bc_steps=1000,
        reward_kwargs=dict(net_arch=[64, 64], learning_rate=1e-3, batch_size=32),
        policy_kwargs=NET,
        learning_rate=1e-3,
        gamma=0.95,
        n_steps=n_steps,
        batch_size=batch_size,
        n_epochs=n_epochs,
        seed=seed,
    )
    t_reward = _timed(model.fit_reward_model)
    t_bc = _timed(model.fit_reference_policy)
    bc_success = success_rate(model)
    transitions = n_envs * n_steps * iterations
    t_ppo = _timed(lambda: model.learn(transitions))
    ppo_updates = iterations * n_epochs * (n_envs * n_steps // batch_size)
    return {
        "success": success_rate(model),
        "bc_start_success": bc_success,
        "beta_kl": beta_kl,
        "online_transitions": model.online_transitions,
        "dataset_state_actions": model.dataset_state_actions,
        "reward_val_accuracy": model.pretrain_metrics.get("val/reward_accuracy"),
        "reward_model_seconds_per_1k_steps": t_reward,
        "bc_seconds_per_1k_steps": t_bc,
        "ppo_seconds_per_1k_transitions": t_ppo / transitions * 1000,
        "ppo_gradient_steps": ppo_updates,
        "ppo_seconds_per_1k_gradient_steps": t_ppo / ppo_updates * 1000,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated seeds")
    parser.add_argument("--methods", default="cpl,sft,piql,ppo_rlhf,ppo_rlhf_kl2", help="comma-separated methods")
    args = parser.parse_args()
    th.set_num_threads(1)
    seeds = [int(s) for s in args.seeds.split(",")]
    methods = args.methods.split(",")
    data = make_point_dataset(n_episodes=300, expert_fraction=0.3, seed=0)
    runners = {
        "cpl": lambda s: run_cpl(data, s),
        "sft": lambda s: run_cpl(data, s, sft=True),
        "piql": lambda s: run_piql(data, s),
        "ppo_rlhf": lambda s: run_ppo(data, s, beta_kl=0.5),
        "ppo_rlhf_kl2": lambda s: run_ppo(data, s, beta_kl=2.0),
    }
    results: dict[str, Any] = {
        "task": ENV_ID,
        "dataset": {"segments": len(data), "segment_length": data.segment_length, "pairs": data.num_pairs},
        "evaluation_episodes": 100,
        "machine": {"python": platform.python_version(), "torch": th.__version__, "threads": 1},
        "methods": {},
    }
    if RESULTS.exists():  # rerunning a method replaces its entry and keeps the others
        results["methods"] = json.loads(RESULTS.read_text()).get("methods", {})
    for method in methods:
        runs = {}
        for seed in seeds:
            runs[str(seed)] = runners[method](seed)
            print(f"{method} seed {seed}: " + json.dumps(runs[str(seed)]), flush=True)
        succ = [r["success"] for r in runs.values()]
        keys = [k for k in runs[str(seeds[0])] if "seconds" in k]
        results["methods"][method] = {
            "runs": runs,
            "success_mean": float(np.mean(succ)),
            "success_std": float(np.std(succ)),
            **{f"{k}_mean": float(np.mean([r[k] for r in runs.values()])) for k in keys},
        }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=2))
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
