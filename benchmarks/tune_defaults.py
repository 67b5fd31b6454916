"""Per-task tuning of the zoo's entries ([defaults]): one optuna study per (task, algo), the same effort for each algo.

Each study is rl-zoo3's own ``-optimize`` loop run through ``train.py`` (the [ux] objective: the success rate of the
last evaluation, here after the full 10k-step budget), with the package's samplers (``sb3_cpl.zoo.samplers``: CPL
searches alpha, lambda, lr, BC share, batch, EMA decay; SFT searches lr, batch, which segments it clones, its BC-on-all
share, EMA decay). Trial 0 of every study is the packaged ``default`` block (enqueued), so each study measures its
candidates against the current entry under the same protocol (same seed, same evaluation episodes); the other trials
are TPE's (its first ``--startup`` random). One worker per study, training seed 0 for every trial. The sampler is
seeded too, so TPE's random start-up trials draw the same parameters in every study of one algorithm (trials 1-3 are
one shared set of candidates, scored on each task); only the later trials follow each task's scores.

A study's trials are exported to ``benchmarks/results/defaults/tune/<task>_<algo>.json`` when it ends (existing files
are skipped: the sweep resumes at study granularity; the sqlite file under ``--work`` resumes an interrupted study).
``report`` writes ``tune/table.md``: per study the default's score, the best trial and its parameters.

A trial's score is one seed judged on ``--eval-episodes`` episodes, so the best trial is only a candidate: it becomes a
per-task entry of ``cpl.yml`` / ``sft.yml`` only if its 3-seed zoo run (``zoo_defaults.py``) beats the default's.

Usage::

    SB3_CPL_CACHE=/work/cache nice -n 5 python benchmarks/tune_defaults.py run --trials 6 --workers 3   # the six paper tasks
    python benchmarks/tune_defaults.py report
    # the 3-seed check of a study's best trial, through the zoo's front door:
    python benchmarks/zoo_defaults.py run --tasks door-open --algos cpl --results benchmarks/results/defaults/tuned \
        --params $(python benchmarks/tune_defaults.py best --task door-open --algo cpl)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "defaults" / "tune"

#: the packaged ``default`` blocks in the samplers' parameter names (``bc_fraction`` = bc_steps / n_timesteps)
DEFAULT_PARAMS: dict[str, dict[str, Any]] = {
    "cpl": {
        "alpha": 0.1,
        "contrastive_bias": 0.5,
        "learning_rate": 3e-4,
        "bc_fraction": 0.2,
        "batch_size": 32,
        "ema_decay": 0.99,
    },
    "sft": {"learning_rate": 3e-4, "batch_size": 32, "bc_data": "preferred", "bc_fraction": 0.0, "ema_decay": 0.0},
}


def run_study(task: str, algo: str, args: argparse.Namespace) -> dict[str, Any] | None:
    """Run one study to ``args.trials`` trials (resuming its sqlite file) and export its trials."""
    import optuna

    out = Path(args.results) / f"{task}_{algo}.json"
    if out.exists():
        return None
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    storage = f"sqlite:///{work / f'{task}_{algo}.db'}"
    name = f"{task}_{algo}"
    study = optuna.create_study(storage=storage, study_name=name, load_if_exists=True, direction="maximize")
    if not study.trials:
        study.enqueue_trial(DEFAULT_PARAMS[algo], user_attrs={"packaged_default": True})
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    left = args.trials - len(done)
    start = time.time()
    if left > 0:
        cmd = [sys.executable, str(ROOT / "train.py"), "--algo", algo, "--env", f"{task}-v2", "--seed", "0"]
        cmd += ["-n", str(args.n_timesteps), "-optimize", "--n-trials", str(left), "--max-total-trials", str(args.trials)]
        cmd += ["--n-evaluations", str(args.n_evaluations), "--eval-episodes", str(args.eval_episodes)]
        cmd += ["--sampler", "tpe", "--pruner", "none", "--n-startup-trials", str(args.startup)]
        cmd += ["--storage", storage, "--study-name", name, "--no-optim-plots", "-f", str(work / f"logs_{name}")]
        print(f"[start] {name}: {left} trials", flush=True)
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        (work / f"{name}.log").write_text(proc.stdout[-20000:] + "\n--- stderr ---\n" + proc.stderr[-20000:])
        if proc.returncode != 0:
            print(f"[failed] {name}: {proc.stderr[-2000:]}", flush=True)
            return None
    study = optuna.load_study(storage=storage, study_name=name)
    trials = [
        {
            "number": t.number,
            "packaged_default": bool(t.user_attrs.get("packaged_default", False)),
            "params": t.params,
            "score": t.value,
            "mean_return": t.user_attrs.get("mean_return"),
            "duration_s": t.duration.total_seconds() if t.duration is not None else None,
        }
        for t in study.trials
        if t.state == optuna.trial.TrialState.COMPLETE
    ]
    result = {
        "task": task,
        "algo": algo,
        "protocol": {
            "n_timesteps": args.n_timesteps,
            "n_evaluations": args.n_evaluations,
            "eval_episodes": args.eval_episodes,
            "trials": args.trials,
            "startup_trials": args.startup,
            "sampler": "tpe",
            "seed": 0,
        },
        "wall_s": round(time.time() - start, 1),
        "trials": trials,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1))
    tmp.replace(out)
    print(f"[done] {name}: {len(trials)} trials, best {max(t['score'] for t in trials):.2f}", flush=True)
    return result


def best_and_default(result: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """The best trial (ties: the earliest, so the default wins a tie) and the packaged default's trial."""
    trials = result["trials"]
    best = max(trials, key=lambda t: (t["score"], -t["number"]))
    default = next((t for t in trials if t["packaged_default"]), None)
    return best, default


def as_zoo_params(params: dict[str, Any], n_timesteps: int) -> list[str]:
    """A trial's parameters as ``train.py -params`` items: the samplers' ``<phase>_fraction`` become step counts
    (:func:`sb3_cpl.zoo.samplers.fraction_steps`, as the samplers compute them)."""
    from sb3_cpl.zoo.samplers import fraction_steps

    items = []
    for key, value in sorted(params.items()):
        if key.endswith("_fraction"):
            key, value = f"{key.removesuffix('_fraction')}_steps", fraction_steps(value, n_timesteps)
        items.append(f"{key}:{value!r}" if isinstance(value, str) else f"{key}:{value}")
    return items


def cmd_best(args: argparse.Namespace) -> None:
    result = json.loads((Path(args.results) / f"{args.task}_{args.algo}.json").read_text())
    best, _ = best_and_default(result)
    print(" ".join(as_zoo_params(best["params"], result["protocol"]["n_timesteps"])))


def cmd_run(args: argparse.Namespace) -> None:
    jobs = [(task, algo) for task in args.tasks.split(",") for algo in args.algos.split(",")]
    with ThreadPoolExecutor(max_workers=args.workers) as pool:
        list(pool.map(lambda job: run_study(*job, args), jobs))


def cmd_report(args: argparse.Namespace) -> None:
    results = Path(args.results)
    lines = [
        "| task | algo | trials | default's score | best score (trial) | best trial's parameters | trial scores in order |",
        "|---|---|---|---|---|---|---|",
    ]
    for path in sorted(results.glob("*.json")):
        result = json.loads(path.read_text())
        best, default = best_and_default(result)
        params = ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in sorted(best["params"].items()))
        scores = " ".join(f"{t['score']:.2f}" for t in sorted(result["trials"], key=lambda t: t["number"]))
        default_score = f"{default['score']:.2f}" if default is not None else "-"
        shown = "(the default)" if best["packaged_default"] else params
        lines.append(
            f"| {result['task']} | {result['algo']} | {len(result['trials'])} | {default_score} | "
            f"{best['score']:.2f} ({best['number']}) | {shown} | {scores} |"
        )
    text = "\n".join(lines) + "\n"
    (results / "table.md").write_text(text)
    print(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="cmd", required=True)
    run = sub.add_parser("run", help="run the missing studies")
    run.add_argument("--tasks", default="bin-picking,button-press,door-open,drawer-open,plate-slide,sweep-into")
    run.add_argument("--algos", default="cpl,sft")
    run.add_argument("--trials", type=int, default=6, help="trials per study, the packaged default included")
    run.add_argument("--startup", type=int, default=3, help="TPE's random trials (after the enqueued default)")
    run.add_argument("--n-timesteps", type=int, default=10000, help="each trial's budget: the zoo's full run")
    run.add_argument("--n-evaluations", type=int, default=2)
    run.add_argument("--eval-episodes", type=int, default=50)
    run.add_argument("--workers", type=int, default=2, help="studies side by side")
    run.add_argument("--work", default="/tmp/sb3_cpl_tune", help="sqlite studies and rl-zoo3 log folders")
    run.add_argument("--results", default=str(RESULTS))
    run.set_defaults(func=cmd_run)
    report = sub.add_parser("report", help="tune/table.md")
    report.add_argument("--results", default=str(RESULTS))
    report.set_defaults(func=cmd_report)
    best = sub.add_parser("best", help="the best trial of a study as train.py -params items")
    best.add_argument("--task", required=True)
    best.add_argument("--algo", required=True)
    best.add_argument("--results", default=str(RESULTS))
    best.set_defaults(func=cmd_best)
    args = parser.parse_args()
    args.func(args)


if __name__ == "__main__":
    main()
