"""The table v3's pre-registered plan: the runner runs what the file lists and refuses anything else."""

import argparse
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("dense_table", ROOT / "benchmarks" / "dense_table.py")
dense_table = importlib.util.module_from_spec(spec)
spec.loader.exec_module(dense_table)
SCRIPT = str(ROOT / "benchmarks" / "dense_table.py")


def test_the_v3_plan_file_lists_its_columns_and_varies_the_data_with_the_seed(tmp_path):
    plan = dense_table.load_plan("v3")
    assert plan.data == "hard" and plan.seeded_data and plan.results == ROOT / "benchmarks" / "results" / "dense_v3"
    assert "--steps" in plan.compare_args and plan.compare_args[plan.compare_args.index("--steps") + 1] == "30000"
    jobs = dense_table.plan_jobs(plan.groups, tmp_path, tmp_path / "res", plan.data, seeded_data=True)
    cells = {}
    for j in jobs:
        cells.setdefault(j.method, set()).add((j.task, j.seed))
        assert j.data.name == f"{j.task}-hard-regret-s{j.seed}.npz"  # seed s trains on the data of seed s
    six = set(dense_table.PAPER_TASKS)
    for m in ("cpl", "cpl_zoo", "sft", "fbc", "sft_bcpre"):
        assert cells[m] == {(t, s) for t in six for s in range(5)}, m
    for m in ("fbc10", "fbc50"):
        assert cells[m] == {(t, s) for t in ("drawer-open", "sweep-into") for s in range(5)}, m
    for m in ("piql", "ipl"):
        assert cells[m] == {(t, s) for t in ("drawer-open", "sweep-into") for s in range(3)}, m
    assert [j.seed for j in jobs] == sorted(j.seed for j in jobs)  # seed-major


def test_the_runner_refuses_what_the_plan_does_not_list(tmp_path):
    base = [sys.executable, SCRIPT, "run", "--plan", "v3", "--dry-run", "--data-dir", str(tmp_path)]
    out = subprocess.run(base, capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.startswith("182 runs in"), out.stdout + out.stderr
    for extra, message in (
        (["--methods", "ppl"], "--methods ppl: not in the plan"),
        (["--seeds", "0,7"], "--seeds 7: not in the plan"),
        (["--extra", "--steps 5"], "--extra would change what the plan"),
        (["--preset", "gpu"], "--preset would change"),
        (["--data", "dense"], "--data would change"),
        (["--results", str(tmp_path / "elsewhere")], "its runs go to"),
    ):
        bad = subprocess.run([*base, *extra], capture_output=True, text=True)
        assert bad.returncode != 0 and message in bad.stderr, (extra, bad.stderr)
    assert not any(tmp_path.iterdir())  # nothing generated, nothing run


def _args(**kw):
    defaults = dict(
        plan="v3", methods="", tasks="", seeds="", extra="", preset="cpu", data="dense", data_given=False, results=None
    )
    return argparse.Namespace(**{**defaults, **kw})


def test_a_planned_run_from_a_dirty_tree_is_refused(monkeypatch):
    monkeypatch.setattr(dense_table, "dirty_files", lambda: ["sb3_cpl/cpl/cpl.py"])
    with pytest.raises(SystemExit, match="uncommitted changes .*sb3_cpl/cpl/cpl.py"):
        dense_table.plan_file_options(_args(dry_run=False))
    args = _args(dry_run=True)  # listing the runs is fine
    dense_table.plan_file_options(args)
    assert args.data == "hard" and args.plan_file.name == "v3"


def test_a_broken_plan_file_is_refused_naming_the_field(tmp_path):
    good = (ROOT / "benchmarks" / "plans" / "v3.yml").read_text()
    for old, new, message in (
        ("methods: [cpl, cpl_zoo", "methods: [cpl, nope", "unknown methods \\['nope'\\]"),
        ("tasks: [drawer-open, sweep-into]\n    seeds: [0, 1, 2]\n", "tasks: [door-close]\n    seeds: [0]\n", "unknown tasks"),
        ("seeds: [0, 1, 2]\n", "seeds: [0, 1.5]\n", "seeds must be integers"),
        ("preset: hard", "preset: easy", "data.preset"),
    ):
        path = tmp_path / "p.yml"
        assert old in good
        path.write_text(good.replace(old, new, 1))
        with pytest.raises(SystemExit, match=message):
            dense_table.load_plan(str(path))
