"""The zoo's default run on the paper's six tasks ([defaults]): ``python train.py --algo cpl|sft --env <task>-v2``.

Each run is the real front door (``train.py`` in a subprocess, the packaged ``cpl.yml`` / ``sft.yml``, rl-zoo3's
evaluation every 1,000 steps on 25 episodes, one torch thread), one seed. Its evaluation curve (``evaluations.npz``:
success rate per evaluation) is copied into one JSON per (task, algo, seed) under
``benchmarks/results/defaults/zoo/<task>/``; existing files are skipped, so the sweep resumes. The run folders (model
files) go to ``--log-folder`` (default ``/tmp/sb3_cpl_zoo_defaults``).

``report`` writes ``benchmarks/results/defaults/zoo/table.md`` and ``curves_<task>.png`` and checks the issue's two goals:
CPL's final success (mean of the last 3 evaluations) at least 10 points above SFT's, and no evaluation after the first
third of the run below half of the run's final success ("no collapse").

Usage::

    SB3_CPL_CACHE=/work/cache nice -n 5 python benchmarks/zoo_defaults.py run --seeds 0,1,2 --workers 2
    python benchmarks/zoo_defaults.py report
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

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "defaults" / "zoo"
PAPER_TASKS = ("bin-picking", "button-press", "door-open", "drawer-open", "plate-slide", "sweep-into")


def run_one(
    task: str, algo: str, seed: int, log_folder: Path, results: Path, params: list[str] | None = None
) -> dict[str, Any] | None:
    out = results / task / f"{algo}_s{seed}.json"
    if out.exists():
        return None
    folder = log_folder / task / f"{algo}_s{seed}"
    cmd = [sys.executable, str(ROOT / "train.py"), "--algo", algo, "--env", f"{task}-v2", "--seed", str(seed)]
    cmd += ["-f", str(folder)]
    if params:
        cmd += ["-params", *params]  # a candidate entry (e.g. a tuning study's best trial) on top of the yml's
    start = time.time()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.time() - start
    if proc.returncode != 0:
        print(f"[failed] {task} {algo} s{seed}: {proc.stderr[-2000:]}", flush=True)
        return None
    found = sorted(folder.glob(f"{algo}/*/evaluations.npz"))
    if not found:
        print(f"[failed] {task} {algo} s{seed}: no evaluations.npz under {folder}", flush=True)
        return None
    evals = np.load(found[-1])
    result = {
        "task": task,
        "algo": algo,
        "seed": seed,
        "command": " ".join(cmd[1:]),
        "timesteps": evals["timesteps"].tolist(),
        "success": evals["successes"].mean(axis=1).tolist(),
        "return": evals["results"].mean(axis=1).tolist(),
        "wall_s": round(wall, 1),
        "final_line": proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else "",
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1))
    tmp.replace(out)
    print(f"[done] {task} {algo} s{seed}: final {final(result['success']):.2f} in {wall:.0f} s", flush=True)
    return result


def final(curve: list[float]) -> float:
    """The run's final success: mean of its last 3 evaluations."""
    return float(np.mean(curve[-3:]))


def collapsed(curve: list[float]) -> bool:
    """An evaluation after the first third of the run below half of the run's final success."""
    return bool(min(curve[len(curve) // 3 :]) < 0.5 * final(curve))


def cmd_run(args: argparse.Namespace) -> None:
    jobs = [
        (task, algo, int(seed))
        for seed in args.seeds.split(",")
        for task in args.tasks.split(",")
        for algo in args.algos.split(",")
    ]
    with ThreadPoolExecutor(max_workers=args.workers) as pool:
        list(pool.map(lambda job: run_one(*job, Path(args.log_folder), Path(args.results), args.params), jobs))


def cmd_report(args: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = Path(args.results)
    lines = [
        "| task | CPL final (seeds) | SFT final (seeds) | CPL - SFT | CPL +10 goal | CPL collapses | CPL curves (seed 0) |",
        "|---|---|---|---|---|---|---|",
    ]
    met_gap = met_stable = 0
    tasks = [t for t in PAPER_TASKS if (results / t).is_dir()]
    for task in tasks:
        runs = {a: [json.loads(f.read_text()) for f in sorted((results / task).glob(f"{a}_s*.json"))] for a in ("cpl", "sft")}
        finals = {algo: [final(r["success"]) for r in rs] for algo, rs in runs.items()}
        cpl, sft = finals["cpl"], finals["sft"]

        def fmt(xs: list[float]) -> str:
            std = 100 * np.std(xs, ddof=1) if len(xs) > 1 else 0.0
            return f"{100 * np.mean(xs):.0f} ± {std:.0f} ({len(xs)})" if xs else "-"

        gap = 100 * (np.mean(cpl) - np.mean(sft)) if cpl and sft else float("nan")
        n_collapse = sum(collapsed(r["success"]) for r in runs["cpl"])
        met_gap += bool(gap >= 10)
        met_stable += bool(runs["cpl"]) and n_collapse == 0
        seed0 = next((r for r in runs["cpl"] if r["seed"] == 0), None)
        curve0 = " ".join(f"{x:.2f}".lstrip("0") if x < 1 else "1" for x in seed0["success"]) if seed0 else "-"
        lines.append(
            f"| {task} | {fmt(cpl)} | {fmt(sft)} | {gap:+.0f} | {'yes' if gap >= 10 else '**no**'} | "
            f"{n_collapse} of {len(runs['cpl'])} | {curve0} |"
        )
        fig, ax = plt.subplots(figsize=(6, 3.5))
        for algo, color in (("cpl", "C0"), ("sft", "C1")):
            for i, r in enumerate(runs[algo]):
                ax.plot(r["timesteps"], r["success"], color=color, alpha=0.8, label=algo.upper() if i == 0 else None)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("gradient steps")
        ax.set_ylabel("success rate (25 episodes)")
        ax.set_title(f"{task}-v2: python train.py --algo cpl|sft (seeds as run)")
        ax.legend()
        fig.tight_layout()
        fig.savefig(results / f"curves_{task}.png", dpi=90)
        plt.close(fig)
    lines.append("")
    n = len(tasks)
    lines.append(f"CPL at least 10 points above SFT on {met_gap} of {n} tasks; no CPL collapse on {met_stable} of {n}.")
    text = "\n".join(lines) + "\n"
    (results / "table.md").write_text(text)
    print(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="cmd", required=True)
    run = sub.add_parser("run", help="run the missing (task, algo, seed) runs")
    run.add_argument("--tasks", default=",".join(PAPER_TASKS))
    run.add_argument("--algos", default="cpl,sft")
    run.add_argument("--seeds", default="0,1,2")
    run.add_argument("--workers", type=int, default=2, help="runs side by side")
    run.add_argument("--log-folder", default="/tmp/sb3_cpl_zoo_defaults")
    run.add_argument("--results", default=str(RESULTS))
    run.add_argument(
        "--params", nargs="+", default=None, help="train.py -params on top of the yml (key:value ...); use --results too"
    )
    run.set_defaults(func=cmd_run)
    report = sub.add_parser("report", help="table.md, curves_<task>.png and the goal checks")
    report.add_argument("--results", default=str(RESULTS))
    report.set_defaults(func=cmd_report)
    args = parser.parse_args()
    args.func(args)


if __name__ == "__main__":
    main()
