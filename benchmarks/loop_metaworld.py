"""Iterative CPL on Meta-World vs offline CPL and vs the online RLHF loop, at equal labels ([loop], issue 19).

Every method of a task starts from the same data, the task's cached ``<task>-dense`` dataset (2,500 segments of
64 steps from 500 perturbed-expert episodes of 250 steps, regret scores), labels with the same teacher
(regret, hard labels) and is evaluated on the same episodes (reset seeds 10,000 .. 10,000 + EVAL_EPISODES - 1,
250 steps, success = ``info["is_success"]`` at the end). ``N`` labels in ``ROUNDS`` rounds of ``N / ROUNDS``:

- ``offline``: N random pairs of the dense dataset labelled once; CPL trained from scratch on the first
  N/3, 2N/3 and N of them (the same three trainings as the loop's rounds; the last gives the table's number).
- ``iter-random`` / ``iter-disagreement``: :class:`~sb3_cpl.loop.IterativeCPL`, round 0 = the dense dataset's
  segments (queries among them), rounds 1.. roll out the last CPL policy (0.3 exploration noise) for
  ``EPISODES`` episodes cut into 5 segments each; queries random or where 5 reward models disagree most;
  CPL from scratch on all labels each round.
- ``rlhf-loop``: :class:`~sb3_cpl.loop.IterativeRLHF`, the same rounds, queries (random) and teacher; each round
  refits the reward model on all labels and continues PPO (KL 2 to a BC reference on round 0's labelled
  segments) for ``PPO_STEPS`` online transitions; PPO's policy rolls out the next round's segments.
  ``rlhf-loop-2k``: the same with one PPO rollout (2,048 transitions) per round, nearer CPL's wall-clock.

CPL: MLP 256x256, batch 32 pairs, lr 1e-3, ``CPL_STEPS`` gradient steps per training, one torch thread.

One JSON per run under ``benchmarks/results/loop_metaworld/<task>/`` (an existing one is skipped; a loop's
rounds are kept in ``--work`` so a killed run resumes after its last finished round). ``report`` writes
``table.md`` (mean ± std over seeds, paired per seed against offline CPL) and ``success_vs_labels.png``.

Usage::

    export SB3_CPL_CACHE=/work/cache
    nice -n 10 python benchmarks/loop_metaworld.py run --task drawer-open --labels 300 --seeds 0,1,2
    python benchmarks/loop_metaworld.py report
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from sb3_cpl import CPL, PreferenceDataset
from sb3_cpl.data.generate.teachers import label_pairs, random_pairs
from sb3_cpl.data.named import resolve
from sb3_cpl.loop import IterativeCPL, IterativeRLHF, evaluate_policy_success

RESULTS = Path(__file__).parent / "results" / "loop_metaworld"
ROUNDS, EPISODES, SEGMENTS_PER_EPISODE, EPISODE_LENGTH = 3, 20, 5, 250
CPL_STEPS, EVAL_EPISODES, EVAL_SEED = 1000, 25, 10_000
CPL_KWARGS: dict[str, Any] = {"batch_size": 32, "learning_rate": 1e-3, "policy_kwargs": {"net_arch": [256, 256]}}
PPO_STEPS, REWARD_STEPS, BC_STEPS = 8192, 1000, 1000
RLHF_KWARGS: dict[str, Any] = {"reward_kwargs": {"net_arch": [256, 256], "batch_size": 32}}
#: the RLHF loop's PPO transitions per round: ``rlhf-loop`` PPO_STEPS, ``rlhf-loop-2k`` one rollout (2,048), closer to
#: iterative CPL's wall-clock (the reward model's refit alone costs about what a CPL training does)
RLHF_PPO_STEPS = {"rlhf-loop": PPO_STEPS, "rlhf-loop-2k": 2048}
METHODS = ["offline", "iter-random", "iter-disagreement", "rlhf-loop", "rlhf-loop-2k"]
DEFAULT_METHODS = METHODS[:4]


def _dataset(task: str) -> PreferenceDataset:
    data = resolve(f"{task}-dense")
    if data.score is None or data.metadata.get("teacher") != "regret":
        raise SystemExit(f"{data.source}: no regret scores; the benchmark needs the cached dense dataset")
    return data


def _env_id(task: str) -> str:
    return f"{task}-v3"


def _cpl(data: PreferenceDataset, env_id: str, seed: int) -> CPL:
    kw = json.loads(json.dumps(CPL_KWARGS))
    kw["batch_size"] = min(kw["batch_size"], data.num_pairs)
    return CPL("MlpPolicy", env_id, data, seed=seed, device="cpu", **kw).learn(CPL_STEPS, log_interval=None)


def _evaluate(model: Any, env_id: str) -> dict[str, float]:
    return evaluate_policy_success(model, env_id, EVAL_EPISODES, EVAL_SEED, {"episode_length": EPISODE_LENGTH})


def run_offline(task: str, n_labels: int, seed: int) -> dict[str, Any]:
    start = time.perf_counter()
    data, env_id = _dataset(task), _env_id(task)
    rng = np.random.default_rng([seed, 7])
    pairs = random_pairs(len(data), n_labels, rng)
    labels = label_pairs(data.score, pairs, rng)  # type: ignore[arg-type]
    out: dict[str, Any] = {"labels": [], "success": [], "return": [], "cumulative_seconds": []}
    step = n_labels // ROUNDS
    for m in range(step, n_labels + 1, step):
        used, local = np.unique(pairs[:m], return_inverse=True)
        seg = data.subset(used)
        train = PreferenceDataset(seg.obs, seg.action, pairs=local.reshape(-1, 2), label=labels[:m], metadata=data.metadata)
        ev = _evaluate(_cpl(train, env_id, seed), env_id)
        out["labels"].append(m)
        out["success"].append(ev["success_rate"])
        out["return"].append(ev["mean_return"])
        out["cumulative_seconds"].append(round(time.perf_counter() - start, 2))
    out["seconds"] = time.perf_counter() - start
    out["online_transitions"] = 0
    out["rollout_transitions"] = 0
    return out


def run_loop(task: str, method: str, n_labels: int, seed: int, work: Path, ppo_steps: int | None = None) -> dict[str, Any]:
    data, env_id = _dataset(task), _env_id(task)
    folder = work / task / f"{method}_n{n_labels}_s{seed}"
    common: dict[str, Any] = dict(
        teacher="regret", queries=n_labels // ROUNDS, seed=seed, behaviour_data=data, workers=1, verbose=1,
        episodes=EPISODES, segments_per_episode=SEGMENTS_PER_EPISODE, episode_length=EPISODE_LENGTH,
        eval_episodes=EVAL_EPISODES, eval_seed=EVAL_SEED,
    )  # fmt: skip
    loop: IterativeCPL
    if method.startswith("rlhf-loop"):
        ppo_steps = RLHF_PPO_STEPS[method] if ppo_steps is None else ppo_steps
        loop = IterativeRLHF(
            env_id,
            folder,
            query="random",
            steps=REWARD_STEPS,
            bc_steps=BC_STEPS,
            ppo_steps=ppo_steps,
            rlhf_kwargs=RLHF_KWARGS,
            **common,
        )
    else:
        query = method.split("-", 1)[1]
        loop = IterativeCPL(env_id, folder, query=query, steps=CPL_STEPS, cpl_kwargs=CPL_KWARGS, **common)
    history = loop.run(ROUNDS)
    rollout = sum(e["new_segments"] // SEGMENTS_PER_EPISODE * EPISODE_LENGTH for e in history[1:])
    return {
        "labels": [e["labels"] for e in history],
        "success": [e["success_rate"] for e in history],
        "return": [e["mean_return"] for e in history],
        "rollout_success": [e["rollout_success_rate"] for e in history],
        "cumulative_seconds": [e["cumulative_wall_clock_s"] for e in history],
        "seconds": history[-1]["cumulative_wall_clock_s"],
        "online_transitions": int(history[-1].get("online_transitions", 0)),
        "rollout_transitions": int(rollout),
        "history": history,
        "config": loop.config.to_dict(),
    }


def cmd_run(args: argparse.Namespace) -> None:
    th.set_num_threads(1)
    out = Path(args.results) / args.task
    out.mkdir(parents=True, exist_ok=True)
    methods = args.methods.split(",")
    for method in methods:
        if method not in METHODS:
            raise SystemExit(f"unknown method {method!r} (known: {', '.join(METHODS)})")
    for n_labels in (int(n) for n in args.labels.split(",")):
        if n_labels % ROUNDS:
            raise SystemExit(f"--labels {n_labels}: must be a multiple of the {ROUNDS} rounds")
        for seed in (int(s) for s in args.seeds.split(",")):
            for method in methods:
                path = out / f"{method}_n{n_labels}_s{seed}.json"
                if path.exists():
                    continue
                print(f"{args.task} {method} N={n_labels} seed {seed} ...", flush=True)
                cpu0 = time.process_time()
                if method == "offline":
                    res = run_offline(args.task, n_labels, seed)
                else:
                    res = run_loop(args.task, method, n_labels, seed, Path(args.work), args.ppo_steps)
                rec = {"task": args.task, "method": method, "n_labels": n_labels, "seed": seed, **res}
                rec["process_seconds"] = round(time.process_time() - cpu0, 1)  # this process only (not a resumed part)
                rec["machine"] = {"cpu": _cpu(), "torch": th.__version__, "threads": 1, "python": platform.python_version()}
                tmp = path.with_suffix(".tmp")
                tmp.write_text(json.dumps(rec, indent=1))
                shutil.move(tmp, path)
                print(
                    f"{args.task} {method} N={n_labels} seed {seed}: success {rec['success']} at {rec['labels']} labels, "
                    f"{rec['seconds']:.0f} s",
                    flush=True,
                )


# ---------------------------------------------------------------------- report
def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _load(results: Path = RESULTS) -> dict[tuple[str, int, str], dict[int, dict[str, Any]]]:
    runs: dict[tuple[str, int, str], dict[int, dict[str, Any]]] = {}
    for path in sorted(results.glob("*/*.json")):
        rec = json.loads(path.read_text())
        runs.setdefault((rec["task"], int(rec["n_labels"]), rec["method"]), {})[int(rec["seed"])] = rec
    return runs


def _ms(x: list[float], fmt: str = ".2f") -> str:
    a = np.asarray(x, dtype=float)
    std = a.std(ddof=1) if len(a) > 1 else 0.0
    return f"{a.mean():{fmt}} ± {std:{fmt.lstrip('+')}}"


def cmd_report(args: argparse.Namespace) -> None:
    results = Path(args.results)
    results.mkdir(parents=True, exist_ok=True)
    runs = _load(results)
    lines = [
        "| task | labels | method | seeds | success (mean ± std) | per seed | return | paired Δ success vs offline "
        "| wall-clock s | CPU s | PPO transitions | rollout transitions |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for task, n_labels in sorted({(t, n) for t, n, _ in runs}):
        base = runs.get((task, n_labels, "offline"), {})
        for method in METHODS:
            rows = runs.get((task, n_labels, method))
            if not rows:
                continue
            seeds = sorted(rows)
            succ = [rows[s]["success"][-1] for s in seeds]
            cpu = [rows[s]["process_seconds"] for s in seeds if "process_seconds" in rows[s]]
            cpu_cell = _ms(cpu, ".0f") if len(cpu) == len(seeds) else "—"
            ret = [rows[s]["return"][-1] for s in seeds]
            paired = [rows[s]["success"][-1] - base[s]["success"][-1] for s in seeds if s in base]
            delta = "—" if method == "offline" or not paired else f"{_ms(paired, '+.2f')} ({len(paired)})"
            lines.append(
                f"| {task} | {n_labels} | {method} | {len(seeds)} | {_ms(succ)} | "
                + " / ".join(f"{x:.2f}" for x in succ)
                + f" | {_ms(ret, '.0f')} | {delta} | {_ms([rows[s]['seconds'] for s in seeds], '.0f')} | {cpu_cell} | "
                f"{int(np.mean([rows[s]['online_transitions'] for s in seeds])):,} | "
                f"{int(np.mean([rows[s]['rollout_transitions'] for s in seeds])):,} |"
            )
    table = "\n".join(lines) + "\n"
    (results / "table.md").write_text(table)
    print(table)
    _plot(runs, results)


def _plot(runs: dict[tuple[str, int, str], dict[int, dict[str, Any]]], results: Path = RESULTS) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed (pip install sb3_cpl[plots]): no plot")
        return
    tasks = sorted({t for t, _, _ in runs})
    if not tasks:
        return
    fig, axes = plt.subplots(len(tasks), 2, figsize=(13, 4.5 * len(tasks)), squeeze=False)
    for (ax, ax_t), task in zip(axes, tasks):
        budgets = sorted({n for t, n, _ in runs if t == task})
        for n_labels in budgets:
            for i, method in enumerate(METHODS):
                rows = runs.get((task, n_labels, method))
                if not rows:
                    continue
                seeds = sorted(rows)
                x = np.asarray(rows[seeds[0]]["labels"])
                y = np.asarray([rows[s]["success"] for s in seeds], dtype=float)
                secs = np.asarray([rows[s]["cumulative_seconds"] for s in seeds], dtype=float).mean(0)
                style = "-" if n_labels == budgets[0] else ":"
                label = f"{method} (N={n_labels}, {len(seeds)} seeds)"
                ax.errorbar(x + 3 * (i - 2), y.mean(0), yerr=y.std(0), fmt="o" + style, capsize=3, color=f"C{i}", label=label)
                ax_t.plot(secs, y.mean(0), "o" + style, color=f"C{i}", label=label)
        ax.set_xlabel("labels (preference pairs)")
        ax.set_title(f"{task}-v3: success vs labels ({ROUNDS} rounds; mean ± std over seeds)")
        ax_t.set_xlabel("cumulative wall-clock s (mean over seeds; shared 2-core machine)")
        ax_t.set_title(f"{task}-v3: success vs wall-clock")
        for a in (ax, ax_t):
            a.set_ylabel(f"success rate ({EVAL_EPISODES} fixed episodes)")
            a.set_ylim(-0.02, 1.02)
            a.grid(alpha=0.3)
            a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(results / "success_vs_labels.png", dpi=110)
    print(f"wrote {results / 'success_vs_labels.png'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("run", help="run the missing runs (one JSON each)")
    p.add_argument("--task", default="drawer-open", help="Meta-World task with a cached <task>-dense dataset")
    p.add_argument("--labels", default="300", help="comma-separated label budgets N (multiples of the rounds)")
    p.add_argument("--seeds", default="0,1,2", help="comma-separated seeds")
    p.add_argument("--methods", default=",".join(DEFAULT_METHODS), help=f"comma-separated, of {', '.join(METHODS)}")
    p.add_argument("--ppo-steps", type=int, default=None, help="rlhf-loop*: PPO transitions per round (default: by method)")
    p.add_argument("--work", default="/tmp/sb3_cpl_loop_metaworld", help="the loops' run folders (resumable)")
    p.add_argument("--results", default=str(RESULTS), help="results folder (one <task>/ folder of JSONs per task)")
    p.set_defaults(func=cmd_run)
    r = sub.add_parser("report", help="table.md and success_vs_labels.png from the results")
    r.add_argument("--results", default=str(RESULTS), help="results folder")
    r.set_defaults(func=cmd_report)
    args = parser.parse_args()
    args.func(args)


if __name__ == "__main__":
    main()
