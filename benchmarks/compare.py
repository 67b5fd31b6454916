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
from scipy.stats import spearmanr
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor

import sb3_cpl
from sb3_cpl import CPL, IPL, PIQL, PPL, PT, SFT, PreferenceDataset
from sb3_cpl.common.evaluation import SeededEvalCallback, parameter_count
from sb3_cpl.data.dataset import atomic_write
from sb3_cpl.io.provenance import arrays_digest, code_revision, cpu_name, file_digest
from sb3_cpl.rlhf import PPORLHF

METHODS: dict[str, tuple[type, dict[str, Any]]] = {
    "cpl": (CPL, {}),
    "cpl_lambda1": (CPL, {"contrastive_bias": 1.0}),
    "sft": (SFT, {"bc_data": "preferred"}),
    "bc": (SFT, {"bc_data": "all"}),
    "piql": (PIQL, {}),
    "pt": (PT, {}),
    "ppo_rlhf_kl2": (PPORLHF, {"beta_kl": 2.0}),
    "ppo_rlhf_kl5": (PPORLHF, {"beta_kl": 5.0}),
}
# Runs with a share of BC pretraining: BC_PRETRAIN_FRACTION (the paper's 200k of 500k) of the steps on all segments
# first. "cpl_bcpre": then CPL with a fresh optimizer; "sft_bcpre": then BC on the preferred segments (the paper
# code's SFT); "cpl_kl": the paper code's CPL-KL (alpha 0.2, lambda 0.75, advantage relative to the policy at the
# end of BC).
BC_PRETRAIN_FRACTION = 0.4
EVAL_SEED = 10_000
METHODS["cpl_bcpre"] = (CPL, {})
METHODS["sft_bcpre"] = (SFT, {"bc_data": "preferred"})
METHODS["cpl_kl"] = (CPL, {"kl_reference": True, "alpha": 0.2, "contrastive_bias": 0.75})
BC_PRETRAIN = ("cpl_bcpre", "sft_bcpre", "cpl_kl", "ppl_bcpre", "ppl_cg", "ppl_cg_beta0")
# PPO-RLHF with at least PPO_DATA_FACTOR times the dataset's state-action pairs as online transitions (the
# comparison "CPL matches PPO with a quarter of its data": 640k transitions for the 160k of the dense preset)
PPO_DATA_FACTOR = 4
METHODS["ppo_rlhf_kl2_x4"] = (PPORLHF, {"beta_kl": 2.0})
# beyond the CPL paper: PPL (Cho et al., ICML 2025; needs behaviour_log_prob in the data) and IPL (Hejna & Sadigh,
# NeurIPS 2023); their own options are --ppl-alpha, --kl-coef, --ppl-gamma, --ppl-lambda and --chi2-coef
METHODS["ppl"] = (PPL, {"form": "paper"})  # the paper's form (PPL's default form is PPL-CG's configuration)
METHODS["ipl"] = (IPL, {})
# PPL (the paper form) after BC on all segments (BC_PRETRAIN_FRACTION of the steps), as cpl_bcpre
METHODS["ppl_bcpre"] = (PPL, {"form": "paper"})
# PPL with the two changes benchmark.md section 14.1 measured on drawer-open (seed 0): an actor that can fit actions on
# the bounds (a Gaussian clipped to the box, the behaviours' own model) and CPL's conservative lambda 0.5, after BC
# on all segments. Chosen on one task and one seed, then run unchanged on all six.
METHODS["ppl_cg"] = (PPL, {"form": "clipped", "contrastive_bias": 0.5})  # PPL's defaults
# its ablation without the contrastive KL term (beta = kl_coef = 0): CPL's loss with PPL-CG's actor, alpha, lambda, BC
METHODS["ppl_cg_beta0"] = (PPL, {"form": "clipped", "contrastive_bias": 0.5, "kl_coef": 0.0})
# filtered BC: BC on the best-ranked fraction of the segments, ranked by a score fitted to the labels alone
# (sb3_cpl.data.scores); 0.2 is the table v3's pre-registered fraction, 0.1 and 0.5 its ablation
METHODS["fbc"] = (SFT, {"bc_data": "top", "top_fraction": 0.2})
METHODS["fbc10"] = (SFT, {"bc_data": "top", "top_fraction": 0.1})
METHODS["fbc50"] = (SFT, {"bc_data": "top", "top_fraction": 0.5})
# CPL as the package ships it: the settings of sb3_cpl/hyperparams/cpl.yml for the task (what train.py gives: BC
# pretraining, the averaged policy, door-open's tuned values), at the run's --steps
METHODS["cpl_zoo"] = (CPL, {})
ZOO_METHODS = {"cpl_zoo": "cpl"}
#: the yml keys a zoo method takes (the budget, the data and the network come from the run's own options)
ZOO_KEYS = ("learning_rate", "batch_size", "alpha", "contrastive_bias", "bc_steps", "lr_warmup_steps", "ema_decay", "mode")
# a variant's own action distribution (--distribution overrides it)
DISTRIBUTIONS = {"ppl_cg": "clipped_gaussian", "ppl_cg_beta0": "clipped_gaussian"}


def zoo_hyperparameters(algo: str, env_id: str) -> dict[str, Any]:
    """The settings :data:`ZOO_KEYS` of ``env_id`` in the package's ``hyperparams/<algo>.yml`` (its ``default`` entry
    for an env it does not list), as ``train.py --algo <algo> --env <env_id>`` reads them.

    :param algo: the yml's name (``cpl``)
    :param env_id: the gymnasium id
    """
    import yaml

    from sb3_cpl.zoo import HYPERPARAMS_DIR

    table = yaml.safe_load((HYPERPARAMS_DIR / f"{algo}.yml").read_text())
    entry = table.get(env_id, table["default"])
    return {k: entry[k] for k in ZOO_KEYS if k in entry}


def dataset_state_actions(data: PreferenceDataset) -> int:
    """The real steps of every segment of a dataset (its state-action pairs)."""
    return int(data.mask.sum()) if data.mask is not None else int(np.prod(data.obs.shape[:2]))


@th.no_grad()
def iql_reward_diagnosis(model: PIQL, data: PreferenceDataset, batches: int = 8) -> dict[str, float]:
    """The relabelled rewards as IQL saw them at the end of a P-IQL / PT run, and what they did to its actor weights.

    ``step_reward_pearson``: Pearson correlation of each transition's reward with the environment's (when the data
    records it); ``segment_score_spearman``: Spearman correlation of each segment's summed reward with the teacher's
    score (when recorded); ``iql_reward_std``: std of the rewards after ``reward_normalization``; over ``batches``
    IQL batches, ``weight_clipped`` is the share of actor weights ``exp((Q - V) / beta)`` at ``max_weight`` and
    ``weight_ess`` the weights' effective sample size as a share of the batch, ``(sum w)^2 / (n sum w^2)`` (1: all
    weights equal; 1/n: one transition carries the batch).
    """
    tr = model.relabelled_transitions()
    seg, t = tr["seg"], tr["t"]
    reward = tr["reward"][seg, t].double().cpu().numpy()
    out: dict[str, float] = {"iql_reward_std": float(reward.std())}
    if data.reward is not None:
        env_reward = np.asarray(data.reward, dtype=float)[seg.cpu().numpy(), t.cpu().numpy()]
        out["step_reward_pearson"] = float(np.corrcoef(reward, env_reward)[0, 1])
    if data.score is not None:
        seg_sum = (tr["reward"] * tr["valid"]).sum(dim=1).double().cpu().numpy()
        out["segment_score_spearman"] = float(spearmanr(seg_sum, np.asarray(data.score))[0])
    weights = []
    for _ in range(batches):
        obs, action, _, _ = model._iql_batch()
        adv = model.critic_target(obs, action).min(dim=0).values.float() - model.value_net(obs).float()
        weights.append(th.exp(adv / model.beta).clamp(max=model.max_weight).double())
    w = th.cat(weights)
    out["weight_clipped"] = float((w >= model.max_weight).double().mean())
    out["weight_ess"] = float(w.sum() ** 2 / (w.numel() * w.square().sum()))
    return {key: round(value, 4) for key, value in out.items()}


def run(args: argparse.Namespace) -> dict[str, Any]:
    th.set_num_threads(args.threads)
    if args.eval_workers > 1 and args.device != "cpu":
        raise SystemExit(f"--eval-workers {args.eval_workers} needs --device cpu (the workers are forked processes)")
    digests = file_digest(args.data), arrays_digest(args.data)  # of the file as it is loaded, not as it is at the end
    data = PreferenceDataset.load(args.data)
    if arrays_digest(args.data) != digests[1]:
        raise SystemExit(f"{args.data}: the file changed while it was being loaded; run again when it is written")
    revision = code_revision()  # before training: the code this run starts with
    if args.plan is not None and revision["dirty"] is not False:
        state = "has uncommitted changes" if revision["dirty"] else "is not a git checkout"
        raise SystemExit(f"--plan {args.plan}: the package's checkout {state}; a planned run must record a commit")
    env_id = data.metadata["env_id"]
    env_kwargs = data.metadata.get("env_kwargs") or {}
    algo_cls, extra = METHODS[args.algo]
    net = dict(net_arch=[args.width, args.width])
    extra = dict(extra)
    if algo_cls is CPL:  # --alpha / --contrastive-bias, unless the variant has its own (cpl_lambda1, cpl_kl)
        extra.setdefault("alpha", args.alpha)
        extra.setdefault("contrastive_bias", args.contrastive_bias)
    if algo_cls is PPL:  # PPL's lambda defaults to 1 (plain Bradley-Terry), not CPL's --contrastive-bias
        ppl_args = dict(alpha=args.ppl_alpha, kl_coef=args.kl_coef, gamma=args.ppl_gamma, contrastive_bias=args.ppl_lambda)
        extra = ppl_args | extra  # a variant's own settings (ppl_cg's lambda) stay
    if algo_cls is IPL:
        extra.update(chi2_coef=args.chi2_coef, critic_net_arch=[args.width, args.width])
    zoo = zoo_hyperparameters(ZOO_METHODS[args.algo], env_id) if args.algo in ZOO_METHODS else {}
    kwargs: dict[str, Any] = dict(learning_rate=args.lr, seed=args.seed, device=args.device, **extra)
    distribution = args.distribution if args.distribution is not None else DISTRIBUTIONS.get(args.algo)
    ppo_reward_steps = 2000 if args.reward_steps is None else args.reward_steps
    if algo_cls is PPORLHF:
        # online: --ppo-transitions environment transitions after the offline reward-model and BC stages
        kwargs.update(
            reward_steps=ppo_reward_steps,
            bc_steps=args.ppo_bc_steps,
            reward_kwargs=dict(net_arch=[args.width, args.width], batch_size=args.batch_size),
            policy_kwargs=net,
            n_steps=args.ppo_n_steps,
            batch_size=64,
            n_epochs=10,
        )
        env: Any = make_vec_env(env_id, n_envs=args.ppo_envs, seed=args.seed, env_kwargs=env_kwargs)
        total = args.ppo_transitions
        if args.algo.endswith("_x4"):
            total = max(total, PPO_DATA_FACTOR * dataset_state_actions(data))
        eval_freq = max(args.ppo_eval_freq // args.ppo_envs, 1)
    else:
        kwargs.update(batch_size=args.batch_size, policy_kwargs=net | dict(dropout=args.dropout))
        if distribution is not None:
            kwargs["policy_kwargs"]["distribution"] = distribution
        # every offline method at --precision (default auto: bf16 on this CPU); P-IQL's and PT's IQL networks too
        kwargs.update(precision=args.precision)
        bc_steps = int(BC_PRETRAIN_FRACTION * args.steps) if args.algo in BC_PRETRAIN else args.bc_steps
        if algo_cls in (CPL, PPL):
            kwargs.update(bc_steps=bc_steps, lr_warmup_steps=args.warmup)
        kwargs.update(zoo)  # a zoo method: the yml's settings replace the table's
        if algo_cls is SFT and args.algo != "bc":
            kwargs.update(bc_steps=bc_steps)
        if issubclass(algo_cls, PIQL):
            # the paper code's P-IQL: reward model and IQL together from step 0, the reward model for
            # --reward-fraction of the steps; IQL on all the transitions of a pair batch's segments; every network
            # as wide as the actor
            kwargs.update(
                reward_fraction=args.reward_fraction,
                reward_steps=args.reward_steps,
                iql_batch_size=args.iql_batch_size,
                critic_net_arch=[args.width, args.width],
            )
            if args.reward_schedule is not None:  # default: each algorithm's own (P-IQL joint, PT sequential)
                kwargs.update(reward_schedule=args.reward_schedule)
            if args.reward_normalization is not None:  # default: each algorithm's own (P-IQL none, PT length)
                kwargs.update(reward_normalization=args.reward_normalization)
            if algo_cls is PIQL:
                kwargs.update(reward_kwargs=dict(net_arch=[args.width, args.width]))
            else:  # PT: the Preference Transformer's defaults, tokens --pt-embed-dim wide
                kwargs.update(reward_kwargs=dict(embed_dim=args.pt_embed_dim, attn_dim=args.pt_embed_dim))
        env = gym.make(env_id, **env_kwargs)
        total, eval_freq = args.steps, args.eval_freq
    model = algo_cls("MlpPolicy", env, data, **kwargs)
    eval_env = Monitor(gym.make(env_id, **env_kwargs))
    log_dir = Path(args.out).with_suffix("")  # evaluations.npz lands here (EvalCallback keeps curves only with a log_path)
    # episode i of every evaluation is reset with EVAL_SEED + i: the same episodes for every method, seed and checkpoint
    cb = SeededEvalCallback(
        eval_env,
        seed=EVAL_SEED,
        n_workers=args.eval_workers,  # > 1: the same episodes in forked processes, the same results bit for bit
        n_eval_episodes=args.eval_episodes,
        eval_freq=eval_freq,
        log_path=str(log_dir),
        verbose=0,
    )
    callbacks: list[Any] = [cb]
    if args.pair_weights:  # CPL's gradient weight by the behaviours of each pair (benchmarks/pair_weights.py)
        from pair_weights import PairWeightCallback

        if algo_cls is not CPL:
            raise SystemExit(f"--pair-weights needs a CPL method, got --algo {args.algo}")
        callbacks.append(PairWeightCallback(data, freq=eval_freq))
    start, start_cpu = time.time(), time.process_time()
    if algo_cls is PPORLHF:
        model.learn(total, callback=cb)
    else:
        model.learn(total, callback=cb if len(callbacks) == 1 else CallbackList(callbacks), log_interval=args.eval_freq)
    wall = time.time() - start
    succ = np.array(cb.evaluations_successes, dtype=float).mean(axis=1) if cb.evaluations_successes else np.array([])
    params = parameter_count(model)
    train_s = wall - cb.eval_seconds
    result: dict[str, Any] = {
        "algo": args.algo,
        "method": args.label or args.algo,
        "eval_seed": EVAL_SEED,
        "data": str(args.data),
        "data_sha256": digests[0],
        "data_arrays_sha256": digests[1],
        "env_id": env_id,
        "seed": args.seed,
        "steps": total,
        "hyperparameters": {k: v for k, v in kwargs.items() if k not in ("policy_kwargs", "reward_kwargs")}
        | {"net_arch": [args.width] * 2, "dropout": args.dropout}
        | ({"distribution": distribution} if distribution is not None else {})
        | (  # the reward relabelling as the model ran it (its class's defaults when not given)
            {"reward_schedule": model.reward_schedule, "reward_normalization": model.reward_normalization}
            if isinstance(model, PIQL)
            else {}
        ),
        "dataset_state_actions": dataset_state_actions(data),
        "timesteps": [int(t) for t in cb.evaluations_timesteps],
        "success": succ.tolist(),
        "return": [float(np.mean(r)) for r in cb.evaluations_results],
        "final_success": float(succ[-3:].mean()) if succ.size else None,
        "best_success": float(succ.max()) if succ.size else None,
        "wall_clock_s": round(wall, 1),
        "process_cpu_s": round(time.process_time() - start_cpu, 1),  # training and evaluation, this process's threads
        "eval_s": round(cb.eval_seconds, 1),
        "train_s": round(train_s, 1),
        "parameters": int(params),
        "precision": getattr(model, "resolved_precision", "fp32"),
        "threads": args.threads,
        "cpu": cpu_name(),
        "versions": {"sb3_cpl": sb3_cpl.__version__, "torch": th.__version__}
        | {"sb3_cpl_commit": revision["commit"], "sb3_cpl_dirty": revision["dirty"]},
        "plan": None if args.plan is None else {"file": args.plan, "sha256": args.plan_sha256},
        "evaluation": {
            "episodes": args.eval_episodes,
            "every": eval_freq * args.ppo_envs if isinstance(model, PPORLHF) else eval_freq,
            "every_unit": "online transitions" if isinstance(model, PPORLHF) else "gradient steps",
            "deterministic": True,
        }
        | ({"workers": args.eval_workers} if args.eval_workers > 1 else {}),
    }
    if args.pair_weights:
        result["pair_weights"] = callbacks[1].records
    if isinstance(model, PPORLHF):
        n_updates = int(model._n_updates) * (args.ppo_envs * args.ppo_n_steps // 64)
        result |= {
            "online_transitions": int(model.online_transitions),
            "dataset_state_actions": int(model.dataset_state_actions),
            "gradient_steps": ppo_reward_steps + args.ppo_bc_steps + n_updates,
            "reward_val_accuracy": model.pretrain_metrics.get("val/reward_accuracy"),
        }
    else:
        result["gradient_steps"] = total
    if isinstance(model, PIQL):  # the reward model as IQL used it, on the data it was fit on (up to 4,096 pairs)
        metrics = model.reward_model.evaluate(data)
        result["reward_train_accuracy"] = round(float(metrics["reward_accuracy"]), 4)
        result["reward_stats"] = [round(float(x), 6) for x in model.reward_stats]  # mean, std of the raw rewards
        result["iql_reward_diagnosis"] = iql_reward_diagnosis(model, data)
    result["gradient_steps_per_s"] = round(result["gradient_steps"] / max(train_s, 1e-9), 2)
    return result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="PreferenceDataset .npz")
    p.add_argument("--algo", choices=sorted(METHODS), default="cpl")
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--bc-steps", type=int, default=0)
    p.add_argument("--warmup", type=int, default=500)
    p.add_argument(
        "--reward-steps",
        type=int,
        default=None,
        help="P-IQL: a fixed number of reward-model steps (default: --reward-fraction); PPO-RLHF: its "
        "reward-model steps (default 2000)",
    )
    p.add_argument("--reward-fraction", type=float, default=0.1, help="P-IQL: share of the steps that train the reward model")
    p.add_argument(
        "--reward-schedule",
        default=None,
        choices=["joint", "sequential"],
        help="P-IQL / PT: reward model and IQL together (joint) or one after the other (default: P-IQL joint, PT sequential)",
    )
    p.add_argument(
        "--reward-normalization",
        default=None,
        choices=["none", "standardize", "length"],
        help="P-IQL / PT: scale of the relabelled rewards (default: P-IQL none, PT length: divided by the steps the "
        "reward model scored; standardize: zero mean, unit std)",
    )
    p.add_argument("--pt-embed-dim", type=int, default=64, help="PT: token and attention size of the transformer")
    p.add_argument(
        "--iql-batch-size",
        type=int,
        default=None,
        help="P-IQL: transitions per IQL step (default: all of a pair batch's segments)",
    )
    p.add_argument("--alpha", type=float, default=0.1)
    p.add_argument("--contrastive-bias", type=float, default=0.5)
    p.add_argument("--ppl-alpha", type=float, default=0.02, help="PPL: alpha (its yml default)")
    p.add_argument("--kl-coef", type=float, default=1.0, help="PPL: beta, the weight of the KL terms")
    p.add_argument("--ppl-gamma", type=float, default=0.99, help="PPL: discount of the KL terms")
    p.add_argument("--ppl-lambda", type=float, default=1.0, help="PPL's contrastive bias (1: plain Bradley-Terry)")
    p.add_argument("--chi2-coef", type=float, default=3.0, help="IPL: weight c of the chi^2 regularizer (Meta-World: 3)")
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--dropout", type=float, default=0.0)
    p.add_argument(
        "--distribution",
        choices=("deterministic", "gaussian", "clipped_gaussian"),
        default=None,
        help="the policy's action distribution (default: the algorithm's own; CPL/SFT deterministic, PPL gaussian)",
    )
    p.add_argument("--eval-freq", type=int, default=1000)
    p.add_argument("--eval-episodes", type=int, default=25)
    p.add_argument(
        "--eval-workers",
        type=int,
        default=1,
        help="processes that run each evaluation's episodes (1: one after another in this process); the results "
        "are the same bit for bit, the wall time shorter",
    )
    p.add_argument("--ppo-transitions", type=int, default=100_000, help="PPO-RLHF: online environment transitions")
    p.add_argument("--ppo-bc-steps", type=int, default=2000, help="PPO-RLHF: BC steps of the reference policy")
    p.add_argument("--ppo-envs", type=int, default=4, help="PPO-RLHF: parallel environments (in-process)")
    p.add_argument("--ppo-n-steps", type=int, default=512, help="PPO-RLHF: rollout steps per environment")
    p.add_argument("--ppo-eval-freq", type=int, default=20_000, help="PPO-RLHF: evaluate every this many transitions")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--device", default="cpu", help="cpu, cuda or auto (training device)")
    p.add_argument(
        "--precision",
        default="auto",
        choices=["auto", "fp32", "bf16"],
        help="training precision of every offline method (P-IQL / PT: actor, Q and V; their reward model stays fp32)",
    )
    p.add_argument(
        "--pair-weights",
        action="store_true",
        help="CPL on two-behaviour data: record each pair kind's gradient weight (benchmarks/pair_weights.py)",
    )
    p.add_argument("--label", default=None, help="method name recorded in the result (default: --algo), e.g. cpl_sparse")
    p.add_argument(
        "--plan",
        default=None,
        help="the pre-registered plan file this run belongs to (recorded; the run is refused from a tree with "
        "uncommitted changes)",
    )
    p.add_argument("--plan-sha256", default=None, help="with --plan: the digest of the plan file as the runner read it")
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
