"""Measure a data preset (``dense``, ``hard`` or ``mixed``) on the paper's six Meta-World tasks, and [fair]'s criterion.

For each task: generate the ``dense`` preset (2,500 segments of 64 steps from 500 episodes of 250
steps, perturbed-expert behaviour, regret teacher), record the behaviour success rate, the
generation time and the dataset summary; then train pure BC on all segments
(``CPL(..., bc_steps=total_steps)``, MLP 256x256, Adam lr 1e-3, batch 96) and, as a reference for what the data's best
segments show, BC on the top 20% of segments by teacher score; evaluate each on 25 episodes.

Results go to ``benchmarks/results/data_presets.json`` (``--preset hard``: ``data_presets_hard.json``). A task's entry
is written as soon as its data is measured, and each BC run is added to it the moment it ends, so an interrupted run
keeps every BC run it finished. With ``--reuse``, the BC runs already recorded for the same dataset file (same
SHA-256) with the same steps and evaluation episodes are kept and not run again: the command resumes where it stopped.
A regenerated dataset starts its BC runs afresh.
``--report`` prints the table with [fair]'s criterion: BC on the best 20% at least 15 points above BC on all the
data (means over the BC seeds, at least 3) and a behaviour success rate in 30-60%; it also draws
``results/data_presets.png`` (both presets side by side).

Usage::

    nice -n 10 python benchmarks/data_presets.py --tasks drawer-open,bin-picking --workers 2
    python benchmarks/data_presets.py --preset hard --bc-seeds 0,1,2 --workers 2
    python benchmarks/data_presets.py --preset hard --report
    python benchmarks/data_presets.py --preset hard --report --into benchmark.md   # and its table in section 2.1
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

RESULTS_DIR = Path(__file__).parent / "results"
sys.path.insert(0, str(RESULTS_DIR.parent))

from dense_table import data_check_path, update_markdown  # noqa: E402  (the results files' naming rule, shared with the report)

#: [fair]'s criterion
MIN_GAP, MIN_BC_SEEDS, BEHAVIOUR_RANGE = 0.15, 3, (0.30, 0.60)
#: an entry's BC runs: on all segments, and on the best 20% by the teacher's score
BC_KEYS = ("bc_all", "bc_top20")
#: the criterion's BC (pure BC: CPL with ``bc_steps`` = all steps); not the table's SFT budget (lr 3e-4, batch 32,
#: ``compare.py --algo bc``), so its numbers are the data's, not a column of the table
BC_LR, BC_BATCH, BC_NET = 1e-3, 96, [256, 256]


def results_path(preset: str) -> Path:
    """Where a preset's measurements go (``dense`` keeps the file of before): :func:`dense_table.data_check_path`,
    the file the table's report reads the behaviour column from."""
    return data_check_path(preset, RESULTS_DIR)


def best_fifth(score: np.ndarray) -> np.ndarray:
    """Indices of the best 20% of segments by ``score`` (the criterion's "best segments", the same set everywhere)."""
    return np.argsort(score)[-len(score) // 5 :]


def _mean_std(runs: list[dict[str, Any]]) -> tuple[float, float, int]:
    x = np.array([r["success"] for r in runs], dtype=np.float64)
    return float(x.mean()) if len(x) else float("nan"), float(x.std(ddof=1)) if len(x) > 1 else 0.0, len(x)


def criterion(entry: dict[str, Any]) -> dict[str, Any]:
    """[fair]'s data criterion for one task's entry: the gap (BC top 20% minus BC on all, means over seeds), whether
    it holds (gap >= 15 points on >= 3 seeds, behaviour success in 30-60%)."""
    a, _, n_a = _mean_std(entry.get("bc_all", []))
    t, _, n_t = _mean_std(entry.get("bc_top20", []))
    rate = entry["behaviour_success_rate"]
    gap = t - a
    behaviour_ok = BEHAVIOUR_RANGE[0] <= rate <= BEHAVIOUR_RANGE[1]
    return {
        "gap": gap,
        "seeds": min(n_a, n_t),
        "behaviour_ok": behaviour_ok,
        "gap_ok": bool(gap >= MIN_GAP - 1e-9),
        "holds": bool(gap >= MIN_GAP - 1e-9 and min(n_a, n_t) >= MIN_BC_SEEDS and behaviour_ok),
    }


def component_stats(data: Any) -> dict[str, Any] | None:
    """For two-behaviour data: each component's success rate and the share of the poor component (index 1) among
    the best 20% of segments by the teacher's score and by the segment return (how well the teacher separates them)."""
    from sb3_cpl.data.generate.teachers import return_scores

    episodes = data.metadata.get("episodes", {})
    if "behaviour_component" not in episodes or data.score is None:
        return None
    comp = np.asarray(episodes["behaviour_component"], dtype=np.int64)
    success = np.asarray(episodes["success"], dtype=np.float64)
    seg_comp = comp[np.asarray(data.metadata["segments"]["episode"])]
    top_score = best_fifth(data.score)
    out: dict[str, Any] = {
        "component_success": [float(success[comp == c].mean()) for c in range(int(comp.max()) + 1)],
        "component_episodes": [int((comp == c).sum()) for c in range(int(comp.max()) + 1)],
        "top20_poor_share_by_score": float((seg_comp[top_score] == 1).mean()),
    }
    if data.reward is not None:
        top_return = best_fifth(return_scores(data.reward, 1.0))
        out["top20_poor_share_by_return"] = float((seg_comp[top_return] == 1).mean())
    return out


def report(preset: str) -> str:
    """The markdown table of a preset's measurements with the criterion."""
    results = json.loads(results_path(preset).read_text())
    lines = [
        f"**Data preset `{preset}`: [fair]'s criterion** (BC on the best 20% by the teacher's score at least "
        f"{MIN_GAP * 100:.0f} points above BC on all, mean over >= {MIN_BC_SEEDS} BC seeds; behaviour success "
        f"{BEHAVIOUR_RANGE[0] * 100:.0f}-{BEHAVIOUR_RANGE[1] * 100:.0f}%). BC here: MLP {'x'.join(map(str, BC_NET))}, "
        f"lr {BC_LR:g}, batch {BC_BATCH} pairs, both segments of each (the table's SFT: lr 3e-4, batch 32 segments)",
        "",
        "| task | behaviour success | BC on all | BC on top 20% | gap | criterion | poor share of top 20% (score / return) "
        "| return/regret label agreement |",
        "|---|---|---|---|---|---|---|---|",
    ]
    held = 0
    for env_id in sorted(results):
        e = results[env_id]
        a, sa, na = _mean_std(e.get("bc_all", []))
        t, st, nt = _mean_std(e.get("bc_top20", []))
        c = criterion(e)
        held += c["holds"]
        why = (
            "holds"
            if c["holds"]
            else ", ".join(
                w
                for w, bad in (
                    ("gap < 15", not c["gap_ok"]),
                    ("behaviour outside 30-60%", not c["behaviour_ok"]),
                    (f"{c['seeds']} BC seeds", c["seeds"] < MIN_BC_SEEDS),
                )
                if bad
            )
        )
        comp = e.get("components") or {}
        by_return = comp.get("top20_poor_share_by_return", float("nan"))
        share = f"{comp['top20_poor_share_by_score'] * 100:.0f}% / {by_return * 100:.0f}%" if comp else "-"
        rate = e["behaviour_success_rate"]
        lines.append(
            f"| {env_id.removesuffix('-v3')} | {rate * 100:.0f}% | {a * 100:.0f} ± {sa * 100:.0f} ({na}) "
            f"| {t * 100:.0f} ± {st * 100:.0f} ({nt}) | {c['gap'] * 100:+.0f} | {why} | {share} "
            f"| {e.get('summary', {}).get('return_regret_agreement', float('nan')):.2f} |"
        )
    lines += ["", f"The criterion holds on {held} of {len(results)} tasks."]
    return "\n".join(lines)


def plot(presets: tuple[str, ...] = ("dense", "hard")) -> Path:
    """Bars of BC on all vs BC on the best 20% per task, one panel per preset (mean and std over the BC seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [p for p in presets if results_path(p).exists()]
    fig, axes = plt.subplots(1, len(shown), figsize=(6 * len(shown), 3.6), squeeze=False)
    for ax, preset in zip(axes[0], shown, strict=True):
        results = json.loads(results_path(preset).read_text())
        tasks = sorted(results)
        x = np.arange(len(tasks))
        for j, (key, label) in enumerate((("bc_all", "BC on all"), ("bc_top20", "BC on best 20%"))):
            stats = [_mean_std(results[t].get(key, [])) for t in tasks]
            ax.bar(
                x + (j - 0.5) * 0.38, [100 * m for m, _, _ in stats], 0.38, yerr=[100 * s for _, s, _ in stats], label=label
            )
        ax.scatter(
            x,
            [100 * results[t]["behaviour_success_rate"] for t in tasks],
            color="k",
            marker="_",
            s=300,
            zorder=3,
            label="behaviour success",
        )
        ax.set_xticks(x, [t.removesuffix("-v3") for t in tasks], rotation=30, ha="right")
        ax.set_ylim(0, 105)
        ax.set_ylabel("success (%)")
        ax.set_title(f"preset {preset}")
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    out = RESULTS_DIR / "data_presets.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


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
        learning_rate=BC_LR,
        batch_size=min(BC_BATCH, len(data) // 2),
        bc_steps=steps,
        policy_kwargs=dict(net_arch=list(BC_NET)),
        seed=seed,
        device="cpu",
    )
    model.learn(steps)
    train_s = time.time() - start
    success = evaluate_success(model, env_id, eval_episodes, seed=10_000 + 100 * seed)
    return {"success": success, "steps": steps, "seed": seed, "train_s": round(train_s, 1), "eval_episodes": eval_episodes}


def _update_results(results_file: Path, change: Any) -> dict[str, Any]:
    """Apply ``change(results)`` to the results file under an exclusive lock and write it atomically.

    Two processes measuring different tasks share one file; the lock keeps one from overwriting the other's entry.
    """
    import fcntl

    from sb3_cpl.data.dataset import atomic_write

    results_file.parent.mkdir(parents=True, exist_ok=True)
    with open(results_file.with_name(results_file.name + ".lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        results: dict[str, Any] = json.loads(results_file.read_text()) if results_file.exists() else {}
        change(results)
        text = json.dumps(results, indent=2, sort_keys=True)
        atomic_write(results_file, lambda tmp: Path(tmp).write_text(text))
    return results


def _same_dataset(previous: dict[str, Any], entry: dict[str, Any], reuse: bool) -> bool:
    """Whether ``previous``'s BC runs were measured on ``entry``'s dataset: the same file bytes (SHA-256); entries from
    before the digest was recorded count as the same when the file was reused from the same path."""
    if "dataset_sha256" in previous:
        return bool(previous["dataset_sha256"] == entry["dataset_sha256"])
    return reuse and previous.get("dataset") == entry["dataset"]


def measure_bc(
    results_file: Path,
    entry: dict[str, Any],
    runs: dict[str, Any],
    seeds: list[int],
    run_fn: Any,
    steps: int,
    eval_episodes: int,
    reuse: bool,
) -> dict[str, Any]:
    """Record ``entry`` and then each BC run as it ends; runs already recorded on the same data are kept.

    :param results_file: the preset's results file
    :param entry: the task's entry without BC runs (``env_id`` and ``dataset_sha256`` set)
    :param runs: for each key of the entry (of ``BC_KEYS``) the dataset its BC runs train on; empty: only the
        entry is written (the runs recorded on the same data stay)
    :param seeds: BC seeds
    :param run_fn: ``run_fn(data, env_id, steps, eval_episodes, seed)`` -> one run's record (``bc_success``)
    :param steps: BC gradient steps; a recorded run with other steps or evaluation episodes is run again
    :param eval_episodes: evaluation episodes per run
    :param reuse: whether the dataset was reused rather than generated now
    :return: the entry as written, with its BC runs
    """
    env_id = entry["env_id"]

    def put_entry(results: dict[str, Any]) -> None:
        previous = results.get(env_id, {})
        kept = _same_dataset(previous, entry, reuse)
        results[env_id] = {**entry, **{key: list(previous.get(key, [])) if kept else [] for key in BC_KEYS}}

    results = _update_results(results_file, put_entry)
    for key, data in runs.items():
        for seed in seeds:
            done = [
                r
                for r in results[env_id][key]
                if r["seed"] == seed and r.get("steps") == steps and r.get("eval_episodes") == eval_episodes
            ]
            if done:
                print(f"{env_id} {key} seed {seed}: kept ({done[0]['success']:.2f})", flush=True)
                continue
            run = run_fn(data, env_id, steps, eval_episodes, seed)
            print(json.dumps({"env_id": env_id, key: run}), flush=True)

            def add_run(results: dict[str, Any], key: str = key, run: dict[str, Any] = run) -> None:
                results.setdefault(env_id, dict(entry)).setdefault(key, [])
                results[env_id][key] = [r for r in results[env_id][key] if r["seed"] != run["seed"]] + [run]

            results = _update_results(results_file, add_run)
    return dict(results[env_id])


def main() -> None:
    from sb3_cpl.data.generate.config import PRESETS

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
    parser.add_argument("--preset", default="dense", choices=tuple(PRESETS), help="the data preset (sb3_cpl PRESETS)")
    parser.add_argument(
        "--file",
        default=None,
        help="measure this existing dataset (any file name; its task, preset and seed from its metadata) instead of "
        "--tasks; needs --out",
    )
    parser.add_argument("--out", default=None, help="results file (default: the preset's, results/data_presets_*.json)")
    parser.add_argument("--report", action="store_true", help="print the criterion table of --preset and stop")
    parser.add_argument("--into", default=None, help="with --report: also replace the table in this markdown file")
    parser.add_argument("--section", default="### 2.1 ", help="with --into: the heading the table stands under")
    args = parser.parse_args()
    if args.report:
        table = report(args.preset)
        print(table)
        if args.into:
            done = update_markdown(Path(args.into), table.split("\n"), args.section)
            print(f"updated {args.into} ({args.section!r}): {', '.join(done) or 'no block matched'}")
        print(f"\nplot: {plot()}")
        return
    if args.file and not args.out:
        parser.error("--file needs --out (the preset's results file keeps the preset's own datasets)")
    results_file = Path(args.out) if args.out else results_path(args.preset)

    from sb3_cpl.data.dataset import PreferenceDataset
    from sb3_cpl.data.generate.collect import collect
    from sb3_cpl.io.provenance import arrays_digest, file_digest

    tasks = [""] if args.file else args.tasks.split(",")
    for task in tasks:
        env_id = f"{task}-v3"
        out = Path(args.file) if args.file else Path(args.data_dir) / f"{task}-{args.preset}-regret-s{args.seed}.npz"
        if args.file or (args.reuse and out.exists()):
            data = PreferenceDataset.load(out)
            print(f"reusing {out} (generated in {data.metadata['time_taken_s']} s)", flush=True)
            if args.file:
                env_id, args.preset, args.seed = data.metadata["env_id"], data.metadata["preset"], data.metadata["seed"]
        else:
            data = collect(
                env_id,
                args.preset,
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
            "preset": args.preset,
            "teacher": md.get("teacher", "regret"),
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
            "dataset_sha256": file_digest(out),
            "dataset_arrays_sha256": arrays_digest(out),
            "components": component_stats(data),
        }
        print(json.dumps({k: entry[k] for k in ("env_id", "behaviour_success_rate", "generation_time_s")}), flush=True)
        entry["versions"] = md["versions"]
        entry["command"] = " ".join(["python", *sys.argv])
        runs: dict[str, Any] = {}
        if not args.no_bc:
            assert data.score is not None
            runs = {"bc_all": data, "bc_top20": data.subset(best_fifth(data.score))}
        seeds = [int(s) for s in args.bc_seeds.split(",")]
        measure_bc(
            results_file, entry, runs, seeds, bc_success, args.bc_steps, args.eval_episodes, args.reuse or bool(args.file)
        )


if __name__ == "__main__":
    main()
