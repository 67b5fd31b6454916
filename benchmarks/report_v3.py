"""The table v3's report: every number of benchmark.md's first table and of the text around it, from the raw files.

    python benchmarks/report_v3.py                      # prints the report (writes nothing)
    python benchmarks/report_v3.py --into benchmark.md --table-md benchmarks/results/dense_v3/table.md
                                                        # and replaces benchmark.md's v3 blocks, writes table.md

It reads the plan (``benchmarks/plans/v3.yml``), every ``<results>/<task>/<method>_s<seed>.json`` and, for the costly
methods the plan does not rerun on a task, the table v2's cells (``benchmarks/results/dense_v2_hard``, 6,000 steps),
marked as such. Statistics, as the plan fixes them: per task, a paired t-test for every pair of headline methods
over the seeds both have (same seed = same data and evaluation episodes), two-sided, Holm-corrected over all the
tests of the table at once; a method is *picked* on a task when its mean final success is the highest, and where it
is not significantly above the next best, the cheaper of the two is named instead.
"""

from __future__ import annotations

import argparse
import importlib.util
import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).parent
_spec = importlib.util.spec_from_file_location("dense_table", HERE / "dense_table.py")
assert _spec is not None and _spec.loader is not None
dense_table = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(dense_table)
LABELS, PAPER_TASKS = dense_table.LABELS, dense_table.PAPER_TASKS
V2_RESULTS = HERE / "results" / "dense_v2_hard"
#: relative cost of a gradient step (measured in the table v2's runs on one CPU: SFT and filtered BC clone one
#: segment per sample, CPL compares two, P-IQL and IPL train critics on every transition): the pick's tie-break
COST_RANK = {"fbc": 0, "fbc10": 0, "fbc50": 0, "sft": 0, "sft_bcpre": 0, "cpl": 1, "cpl_zoo": 1, "piql": 2, "ipl": 2}
#: a curve whose last third rises faster than this (success points per 10k steps) is called still rising
RISING = 5.0
#: the seeds a method needs on a task before the report picks between methods there
PICK_SEEDS = 3


def holm(pvalues: list[float]) -> list[float]:
    """Holm's step-down adjusted p-values (family-wise error control over all the tests given), in input order.

    :param pvalues: the raw p-values
    """
    m = len(pvalues)
    order = sorted(range(m), key=lambda i: pvalues[i])
    adjusted, running = [0.0] * m, 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * pvalues[i]))
        adjusted[i] = running
    return adjusted


def paired_test(a: dict[int, float], b: dict[int, float]) -> dict[str, Any] | None:
    """The paired comparison of two methods over their common seeds (:func:`dense_table.paired`) with its
    two-sided p-value (Student's t, n - 1 degrees of freedom; 0 for identical non-zero differences, 1 for all zero).
    None with fewer than 2 common seeds."""
    p = dense_table.paired(a, b)
    if p is None or len(p["seeds"]) < 2:
        return None
    from scipy.stats import t as student_t

    if p["t"] is None:
        p["p"] = 1.0
    elif math.isinf(p["t"]):
        p["p"] = 0.0
    else:
        p["p"] = float(2 * student_t.sf(abs(p["t"]), len(p["seeds"]) - 1))
    return p


def last_third_slope(timesteps: list[int], success: list[float]) -> float | None:
    """The least-squares slope of success (points) over the last third of a run's evaluations, per 10k steps; None
    with fewer than 2 points there."""
    n = len(success)
    k = max(2, math.ceil(n / 3))
    if n < 2:
        return None
    x, y = np.asarray(timesteps[-k:], dtype=float), 100 * np.asarray(success[-k:], dtype=float)
    return float(np.polyfit(x, y, 1)[0] * 10_000)


def load(plan: Any, results: Path, v2: Path = V2_RESULTS) -> tuple[dict[str, dict[str, list[dict[str, Any]]]], dict]:
    """The v3 runs by task and method, and for each (task, method) of the headline that the plan does not run, the
    table v2's runs of it (the costly methods' 6,000-step cells)."""
    table = dense_table.load_results(results) if results.exists() else {}
    headline = [plan.raw["headline"]["reference"], *plan.raw["headline"]["compare_with"]]
    planned = {(t, m) for g in plan.groups for t in g.tasks for m in g.methods}
    old: dict[str, dict[str, list[dict[str, Any]]]] = {}
    v2_table = dense_table.load_results(v2) if v2.exists() else {}
    for t in PAPER_TASKS:
        for m in headline:
            if (t, m) not in planned and v2_table.get(t, {}).get(m):
                old.setdefault(t, {})[m] = v2_table[t][m]
    return table, old


def _cell(runs: list[dict[str, Any]]) -> str:
    values = [100 * r["final_success"] for r in runs if r.get("final_success") is not None]
    if not values:
        return "–"
    m, sd = dense_table.mean_std(values)
    return f"{m:.0f} ± {sd:.0f} ({len(values)})"


def report(plan: Any, results: Path, v2: Path = V2_RESULTS) -> list[str]:
    """The report's markdown lines (blocks with bold titles, as ``dense_table.update_markdown`` copies them)."""
    table, old = load(plan, results, v2)
    ref = plan.raw["headline"]["reference"]
    headline = [ref, *plan.raw["headline"]["compare_with"]]
    tasks = [t for t in PAPER_TASKS if t in table]
    steps = plan.compare_args[plan.compare_args.index("--steps") + 1]
    runs = [r for t in table.values() for rs in t.values() for r in rs]
    lines = [f"<!-- written by: python benchmarks/report_v3.py --results {results} -->", ""]
    n_planned = len(dense_table.plan_jobs(plan.groups, Path("."), results, plan.data, plan.seeded_data))
    lines += [
        f"**Table v3: final success** (%, mean ± sample std over seeds, seeds in brackets; {int(steps):,} gradient steps; "
        f"{len(runs)} of the plan's {n_planned} runs done; † = the table v2's cell at 6,000 steps, on one dataset)",
        "",
    ]
    lines += ["| task | " + " | ".join(LABELS[m] for m in headline) + " |", "|---|" + "---|" * len(headline)]
    for t in PAPER_TASKS:
        cells = []
        for m in headline:
            if table.get(t, {}).get(m):
                cells.append(_cell(table[t][m]))
            elif old.get(t, {}).get(m):
                cells.append(_cell(old[t][m]) + " †")
            else:
                cells.append("–")
        lines += [f"| {t} | " + " | ".join(cells) + " |"]
    lines += [""]

    # the tests: every pair of headline methods with 2+ common seeds on a task, Holm over all of them
    tests: list[tuple[str, str, str, dict[str, Any]]] = []
    for t in tasks:
        have = [m for m in headline if table[t].get(m)]
        for a, b in itertools.combinations(have, 2):
            p = paired_test(dense_table.by_seed(table[t][a]), dense_table.by_seed(table[t][b]))
            if p is not None:
                tests.append((t, a, b, p))
    adjusted = holm([p["p"] for *_, p in tests])
    for (*_, p), q in zip(tests, adjusted):
        p["p_holm"] = q
    by_pair = {(t, a, b): p for t, a, b, p in tests}

    def get(t: str, a: str, b: str) -> tuple[float, dict[str, Any]] | None:
        """``a`` minus ``b`` on ``t`` (sign flipped when the test was made the other way round)."""
        if (t, a, b) in by_pair:
            return 1.0, by_pair[(t, a, b)]
        if (t, b, a) in by_pair:
            return -1.0, by_pair[(t, b, a)]
        return None

    lines += [
        f"**Paired differences** ({LABELS[ref]} minus each method, final success points: mean ± sample std over "
        f"common seeds (ahead on k of n), Holm-adjusted p over all {len(tests)} tests of the table; * = below 0.05)",
        "",
    ]
    others = [m for m in headline[1:] if any(get(t, ref, m) for t in tasks)]
    if not others:
        lines += [f"- none yet: no method shares 2 or more seeds with {LABELS[ref]} on a task", ""]
    else:
        lines += ["| task | " + " | ".join(f"− {LABELS[m]}" for m in others) + " |", "|---|" + "---|" * len(others)]
    for t in tasks if others else []:
        cells = []
        for m in others:
            got = get(t, ref, m)
            if got is None:
                cells.append("–")
                continue
            sign, p = got
            wins = p["wins"] if sign > 0 else p["losses"]
            star = "*" if p["p_holm"] < 0.05 else ""
            cells.append(f"{sign * p['mean']:+.0f} ± {p['std']:.0f} ({wins}/{len(p['seeds'])}), p {p['p_holm']:.2g}{star}")
        lines += [f"| {t} | " + " | ".join(cells) + " |"]
    lines += [""]

    # flattened? the slope of the last third of each run's evaluations, mean over seeds
    lines += [
        f"**Slope of the last third** (success points per 10k steps, mean over seeds; above +{RISING:.0f}: still rising)",
        "",
    ]
    lines += ["| task | " + " | ".join(LABELS[m] for m in headline) + " |", "|---|" + "---|" * len(headline)]
    rising: list[str] = []
    for t in tasks:
        cells = []
        for m in headline:
            slopes = [last_third_slope(r["timesteps"], r["success"]) for r in table[t].get(m, [])]
            slopes = [s for s in slopes if s is not None]
            if not slopes:
                cells.append("–")
                continue
            s = float(np.mean(slopes))
            cells.append(f"{s:+.1f}")
            if s > RISING:
                rising.append(f"{LABELS[m]} on {t}")
        lines += [f"| {t} | " + " | ".join(cells) + " |"]
    lines += [""]

    # what to pick, per task: the text's numbers come from here
    picks = []
    for t in tasks:
        means = {
            m: np.mean([r["final_success"] for r in table[t][m]]) for m in headline if len(table[t].get(m, [])) >= PICK_SEEDS
        }
        if not means:
            so_far = sorted(
                ((np.mean([r["final_success"] for r in table[t][m]]), m) for m in headline if table[t].get(m)), reverse=True
            )
            seen = "; ".join(f"{LABELS[m]} {100 * v:.0f} ({len(table[t][m])})" for v, m in so_far)
            tail = f"; so far, % (seeds): {seen}" if seen else ""
            picks.append(f"- **{t}**: not yet (no method has {PICK_SEEDS} seeds here){tail}")
            continue
        order = sorted(means, key=lambda m: -means[m])
        best = order[0]
        why = f"highest mean, {100 * means[best]:.0f}%"
        if len(order) > 1:
            got = get(t, best, order[1])
            significant = got is not None and got[1]["p_holm"] < 0.05
            if not significant and COST_RANK.get(order[1], 9) < COST_RANK.get(best, 9):
                why = (
                    f"{100 * means[order[1]]:.0f}%: not detectably below {LABELS[best]}'s {100 * means[best]:.0f}%, "
                    "and cheaper per step"
                )
                best = order[1]
            elif not significant:
                why += f", not detectably above {LABELS[order[1]]} ({100 * means[order[1]]:.0f}%)"
        loses = []
        for m in headline:
            if m == ref or not table[t].get(m):
                continue
            got = get(t, ref, m)
            if got is not None and got[0] * got[1]["mean"] < 0 and got[1]["p_holm"] < 0.05:
                loses.append(f"{LABELS[m]} ({got[0] * got[1]['mean']:+.0f} points)")
        tail = f"; {LABELS[ref]} loses significantly to {', '.join(loses)}" if loses else ""
        picks.append(f"- **{t}**: {LABELS[best]} ({why}){tail}")
    lines += ["**What to pick at this budget** (from the tables above; generated)", "", *picks]
    if rising:
        lines += [f"- Still rising at the end (last-third slope above +{RISING:.0f}): {', '.join(rising)}."]
    lines += [""]

    # the cost: core-hours of the runs made, and of the plan at the median cost of each method's runs so far
    jobs = dense_table.plan_jobs(plan.groups, Path("."), results, plan.data, plan.seeded_data)
    planned_by_method: dict[str, int] = {}
    for j in jobs:
        planned_by_method[j.method] = planned_by_method.get(j.method, 0) + 1
    lines += [
        "**Cost of the table v3** (core-seconds of a run: its process CPU time where recorded, else its wall-clock "
        "time, an upper bound on a shared machine; the plan's estimate: each method's median run times its planned runs)",
        "",
        "| method | runs made / planned | median core-s per run | core-hours made | plan's core-hours (est.) |",
        "|---|---|---|---|---|",
    ]
    total_made, total_plan, unknown = 0.0, 0.0, []
    for m, n_planned in planned_by_method.items():
        done = [r for t in table.values() for r in t.get(m, [])]
        secs = [float(r.get("process_cpu_s") or r.get("wall_clock_s") or 0) for r in done]
        made = sum(secs) / 3600
        total_made += made
        if secs:
            med = float(np.median(secs))
            est = med * n_planned / 3600
            total_plan += est
            lines += [f"| {LABELS[m]} | {len(done)} / {n_planned} | {med:.0f} | {made:.1f} | {est:.1f} |"]
        else:
            unknown.append(LABELS[m])
            lines += [f"| {LABELS[m]} | 0 / {n_planned} | – | 0.0 | – |"]
    tail = f" (without {', '.join(unknown)}: no run yet)" if unknown else ""
    lines += [f"| **all** | {len(runs)} / {len(jobs)} | | {total_made:.1f} | {total_plan:.1f}{tail} |", ""]

    # the plan as the runs saw it
    digests = {(r.get("plan") or {}).get("sha256") for r in runs}
    changed = sorted(d for d in digests if d != plan.sha256)
    dirty = [r for r in runs if (r.get("versions") or {}).get("sb3_cpl_dirty") is not False]
    cpus = sorted({r.get("cpu", "not recorded") for r in runs})
    precisions = sorted({r.get("precision", "not recorded") for r in runs})
    commits = sorted({(r.get("versions") or {}).get("sb3_cpl_commit") or "none" for r in runs})
    lines += ["**Provenance of the table v3**", ""]
    lines += [
        f"- Plan file {plan.path.name} sha256[:16] {plan.sha256}; "
        + (f"runs made under other versions of it: {', '.join(map(str, changed))}" if changed else "every run made under it"),
        f"- Runs from a tree with uncommitted changes or no commit recorded: {len(dirty)}",
        f"- Commits: {', '.join(c[:10] for c in commits)}; CPUs: {', '.join(cpus)}; precision: {', '.join(precisions)}",
        f"- Tests in the Holm family: {len(tests)}",
        "",
    ]
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--plan", default="v3", help="the plan file's name (benchmarks/plans/<name>.yml) or path")
    p.add_argument("--results", default=None, help="results folder (default: the plan's)")
    p.add_argument("--v2", default=str(V2_RESULTS), help="the table v2's results, for the cells v3 does not rerun")
    p.add_argument("--into", default=None, help="also replace the blocks of this markdown file (benchmark.md) by title")
    p.add_argument("--section", default="## 1. ", help="with --into: the heading of the section holding the blocks")
    p.add_argument("--table-md", default=None, help="also write the whole report to this file (e.g. <results>/table.md)")
    args = p.parse_args()
    plan = dense_table.load_plan(args.plan)
    results = Path(args.results) if args.results else plan.results
    lines = report(plan, results, Path(args.v2))
    print("\n".join(lines))
    if args.table_md:
        Path(args.table_md).write_text("\n".join(lines) + "\n")
        print(f"wrote {args.table_md}")
    if args.into:
        done = dense_table.update_markdown(Path(args.into), lines, args.section)
        print(f"updated {args.into} ({args.section!r}): {', '.join(done) or 'no block matched'}")


if __name__ == "__main__":
    main()
