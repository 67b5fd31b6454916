"""benchmarks/dense_table.py: the table v2's plan (dry run, resumable), the paired per-seed comparison, the report."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("dense_table", ROOT / "benchmarks" / "dense_table.py")
dense_table = importlib.util.module_from_spec(spec)
spec.loader.exec_module(dense_table)


def test_plan_v2_has_every_column_with_its_seeds(tmp_path):
    jobs = dense_table.plan_jobs(dense_table.PLANS["v2"], tmp_path / "data", tmp_path / "res")
    count = {}
    for j in jobs:
        count.setdefault(j.method, set()).add((j.task, j.seed))
    six = set(dense_table.PAPER_TASKS)
    for m in ("cpl", "sft", "sft_bcpre", "piql", "pt"):
        assert count[m] == {(t, s) for t in six for s in range(5)}, m
    assert count["ppo_rlhf_kl2"] == {(t, s) for t in six for s in range(3)} and "ppo_rlhf_kl5" not in count
    assert count["ppo_rlhf_kl2_x4"] == {(t, s) for t in ("drawer-open", "button-press") for s in range(3)}
    for m in ("cpl_lambda1", "cpl_bcpre", "cpl_kl", "cpl_sparse", "sft_sparse"):
        assert {t for t, _ in count[m]} == {"drawer-open", "sweep-into"} and len(count[m]) == 10, m
    assert len(jobs) == len({(j.task, j.method, j.seed) for j in jobs}) == 5 * 30 + 18 + 6 + 5 * 10
    assert [j.seed for j in jobs] == sorted(j.seed for j in jobs)  # seed-major: a partial sweep is a usable table
    sparse = [j for j in jobs if j.method == "cpl_sparse"][0]
    assert sparse.data.name == f"{sparse.task}-sparse-regret-s0.npz"
    cmd = dense_table.compare_command(sparse, [])
    assert cmd[cmd.index("--algo") + 1] == "cpl" and cmd[cmd.index("--label") + 1] == "cpl_sparse"


def test_plan_algos_pairs_ppl_and_ipl_with_cpl_and_the_mixed_data(tmp_path):
    jobs = dense_table.plan_jobs(dense_table.PLANS["algos"], tmp_path / "data", tmp_path / "res")
    six = set(dense_table.PAPER_TASKS)
    for m in ("cpl", "ppl", "ipl", "ppl_cg", "cpl_mixed", "ppl_mixed", "ppl_cg_mixed"):
        assert {(j.task, j.seed) for j in jobs if j.method == m} == {(t, s) for t in six for s in range(5)}, m
    mixed = [j for j in jobs if j.method == "ppl_mixed"][0]
    assert mixed.data.name == f"{mixed.task}-mixed-regret-s0.npz"
    cmd = dense_table.compare_command(mixed, [])
    assert cmd[cmd.index("--algo") + 1] == "ppl" and cmd[cmd.index("--label") + 1] == "ppl_mixed"
    cg = [j for j in jobs if j.method == "ppl_cg_mixed"][0]  # PPL-CG's settings (compare.py --algo ppl_cg), mixed data
    cmd = dense_table.compare_command(cg, [])
    assert cg.data.name.endswith("-mixed-regret-s0.npz") and cmd[cmd.index("--algo") + 1] == "ppl_cg"
    assert {"ppl", "ipl", "ppl_cg"} <= set(dense_table.BASELINES)
    beta0 = {(j.task, j.seed) for j in jobs if j.method == "ppl_cg_beta0"}  # PPL-CG's KL ablation on two tasks
    assert beta0 == {(t, s) for t in ("drawer-open", "sweep-into") for s in range(5)}


def test_dry_run_lists_the_runs_and_skips_existing_ones(tmp_path):
    res = tmp_path / "res"
    (res / "drawer-open").mkdir(parents=True)
    (res / "drawer-open" / "cpl_s0.json").write_text("{}")
    args = ["run", "--plan", "v2", "--dry-run", "--results", str(res), "--data-dir", str(tmp_path / "data")]
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "dense_table.py"), *args], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[0].startswith("224 runs in") and "1 exist, 223 to run" in out.stdout
    assert "[exists] drawer-open cpl seed 0" in out.stdout and "[to run] sweep-into sft_sparse seed 4" in out.stdout
    assert not (tmp_path / "data").exists()  # nothing generated, nothing run
    narrowed = [*args, "--methods", "piql", "--tasks", "door-open", "--seeds", "0,1"]
    script = str(ROOT / "benchmarks" / "dense_table.py")
    out = subprocess.run([sys.executable, script, *narrowed], capture_output=True, text=True)
    assert out.stdout.splitlines()[0].startswith("2 runs in"), out.stdout
    # a method keeps its group's tasks and seeds: the ablation runs on its two tasks, not on all six
    out = subprocess.run([sys.executable, script, *args, "--methods", "cpl_kl,sft"], capture_output=True, text=True)
    lines = out.stdout.splitlines()
    assert lines[0].startswith("40 runs in"), out.stdout  # cpl_kl: 2 tasks x 5 seeds; sft: 6 tasks x 5 seeds
    assert {line.split("] ")[1].split()[0] for line in lines if "cpl_kl seed" in line} == set(dense_table.TWO_TASKS)
    bad = subprocess.run([sys.executable, script, *args, "--methods", "nope"], capture_output=True, text=True)
    assert bad.returncode != 0 and "not in the v2 plan" in bad.stderr
    bad = subprocess.run([sys.executable, script, *args, "--tasks", "door-close"], capture_output=True, text=True)
    assert bad.returncode != 0 and "unknown task 'door-close'" in bad.stderr


def test_paired_comparison_by_hand():
    p = dense_table.paired({0: 0.5, 1: 0.6, 2: 0.7, 3: 0.9}, {0: 0.4, 1: 0.6, 2: 0.5, 4: 0.1})
    # common seeds 0, 1, 2: differences 10, 0, 20 points; mean 10, sample std 10, t = 10 / (10 / sqrt 3) = 1.73
    assert p["seeds"] == [0, 1, 2] and p["diff"] == pytest.approx([10, 0, 20])
    assert p["mean"] == pytest.approx(10) and p["std"] == pytest.approx(10) and p["t"] == pytest.approx(3**0.5)
    assert (p["wins"], p["ties"], p["losses"]) == (2, 1, 0) and not dense_table.significant(p)
    assert dense_table.paired({0: 0.5}, {1: 0.5}) is None
    strong = dense_table.paired({s: 0.8 + 0.01 * s for s in range(5)}, dict.fromkeys(range(5), 0.5))
    assert dense_table.significant(strong) and dense_table._fmt_paired(strong).startswith("+32 ± 2 (5/5, t +")
    # +100 on every seed has no spread: t is infinite, and the most lopsided result counts as significant
    lopsided = dense_table.paired(dict.fromkeys(range(5), 1.0), dict.fromkeys(range(5), 0.0))
    assert lopsided["t"] == float("inf") and dense_table.significant(lopsided)
    assert dense_table.paired(dict.fromkeys(range(3), 0.5), dict.fromkeys(range(3), 0.5))["t"] is None  # all ties
    # Student's t beyond 10 seeds (not 1.96): 2.20 at 11 degrees of freedom, 12.71 at 1, 2.78 at 4
    assert [round(dense_table.t_critical(df), 2) for df in (1, 4, 11)] == [12.71, 2.78, 2.2]
    twelve = {"seeds": list(range(12)), "t": 2.1}
    assert not dense_table.significant(twelve)


def test_report_pairs_runs_by_seed(tmp_path):
    res = tmp_path / "res"
    finals = {"cpl": [0.8, 0.7, 0.9], "sft": [0.6, 0.7, 0.5], "cpl_sparse": [0.5, 0.5, 0.5], "sft_sparse": [0.4, 0.6, 0.5]}
    finals |= {"cpl_mixed": [0.3, 0.5, 0.4], "ppl_mixed": [0.0, 0.0, 0.0], "ppl_cg_mixed": [0.5, 0.6, 0.5]}
    finals |= {"ppl_cg": [0.5, 0.5, 0.6], "ppl_cg_beta0": [0.5, 0.3, 0.4]}
    for method, values in finals.items():
        algo = method.split("_")[0]
        for seed, v in enumerate(values):
            r = {"algo": algo, "method": method, "seed": seed, "final_success": v, "best_success": v, "parameters": 10}
            r |= {"success": [v], "timesteps": [1], "gradient_steps": 1, "train_s": 1, "eval_s": 1}
            (res / "drawer-open").mkdir(parents=True, exist_ok=True)
            (res / "drawer-open" / f"{method}_s{seed}.json").write_text(json.dumps(r))
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "dense_table.py"), "report", "--results", str(res)],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    table = (res / "table.md").read_text()
    assert "| 80 ± 10 (3) | 60 ± 10 (3) |" in table  # sample std over the 3 seeds
    assert "| drawer-open | +20 ± 20 (2/3, t +1.7) |" in table  # CPL − SFT: 20, 0, 40 points
    assert "CPL (sparse) − SFT (sparse)" in table and "| drawer-open | +0 ± 10 (1/3, t +0.0) |" in table
    # CPL minus each PPL variant on the mixed data: +30, +50, +40 (t 6.9 > 4.30: significant), -20, -10, -10 (t -4.0)
    # the mixed column's behaviour cell is the mixed preset's data check, blank where there is none (never the main
    # preset's drawer-open value)
    mixed_rate = dense_table._data_presets("mixed").get("drawer-open-v3", {}).get("behaviour_success_rate")
    mixed_cell = "" if mixed_rate is None else f"{mixed_rate * 100:.0f}"
    assert f"| drawer-open | {mixed_cell} | 40 ± 10 (3) | 0 ± 0 (3) | 53 ± 6 (3) |" in table
    assert "| task | CPL (mixed data) − PPL (mixed data) | CPL (mixed data) − PPL-CG (mixed data) |" in table
    assert "| drawer-open | +40 ± 10 (3/3, t +6.9*) | -13 ± 6 (0/3, t -4.0) |" in table
    # PPL-CG minus its beta = 0 ablation: 0, +20, +20
    assert "| task | PPL-CG − PPL-CG β=0 |" in table and "| drawer-open | +13 ± 12 (2/3, t +2.0) |" in table
    assert "- CPL vs SFT: CPL higher on 1 of 1 tasks (significantly on 0); significantly lower on 0" in table
    assert "tests, each at 5% without a multiple-comparison correction" in table


def test_report_refuses_a_seed_twice_and_names_runs_it_cannot_show(tmp_path):
    res = tmp_path / "res"
    (res / "drawer-open").mkdir(parents=True)
    (res / "door-close").mkdir()
    base = {"algo": "cpl", "method": "cpl", "best_success": 0.5, "parameters": 10, "success": [0.5], "timesteps": [1]}
    base |= {"gradient_steps": 1, "train_s": 1, "eval_s": 1}
    for seed, v in enumerate([0.5, 0.7]):
        (res / "drawer-open" / f"cpl_s{seed}.json").write_text(json.dumps({**base, "seed": seed, "final_success": v}))
    (res / "drawer-open" / "sft_s0.json").write_text(json.dumps({**base, "method": "sft", "seed": 0, "final_success": None}))
    (res / "drawer-open" / "my_variant_s0.json").write_text(json.dumps({**base, "method": "my_variant", "seed": 0}))
    (res / "door-close" / "cpl_s0.json").write_text(json.dumps({**base, "seed": 0, "final_success": 0.1}))
    cmd = [sys.executable, str(ROOT / "benchmarks" / "dense_table.py"), "report", "--results", str(res)]
    out = subprocess.run(cmd, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr  # a run without an evaluation (None) no longer crashes the mean row
    assert "warning: door-close: not one of the paper's tasks; its 1 runs are not reported" in out.stdout
    assert "warning: method 'my_variant' has no column" in out.stdout
    assert "drawer-open cpl: its runs differ" not in out.stdout  # the seed differs by design
    r1 = json.loads((res / "drawer-open" / "cpl_s1.json").read_text())
    (res / "drawer-open" / "cpl_s1.json").write_text(json.dumps(r1 | {"steps": 99, "hyperparameters": {"alpha": 0.2}}))
    (res / "drawer-open" / "cpl_s0.json").write_text(json.dumps({**base, "seed": 0, "final_success": 0.5,
                                                                 "hyperparameters": {"alpha": 0.1}}))  # fmt: skip
    out = subprocess.run(cmd, capture_output=True, text=True)
    assert "warning: drawer-open cpl: its runs differ in steps, hyperparameters.alpha" in out.stdout
    table = (res / "table.md").read_text()
    assert "| **mean over tasks** | | 60 (1 tasks) | – |" in table
    (res / "drawer-open" / "cpl_s01.json").write_text(json.dumps({**base, "seed": 1, "final_success": 0.7}))
    out = subprocess.run(cmd, capture_output=True, text=True)
    assert out.returncode != 0 and "cpl seed 1 on drawer-open is also in" in out.stderr


def test_the_hard_data_swaps_the_main_columns_datasets_only(tmp_path):
    jobs = dense_table.plan_jobs(dense_table.PLANS["v2"], tmp_path / "data", tmp_path / "res", data="hard")
    by_method = {}
    for j in jobs:
        by_method.setdefault(j.method, set()).add(j.data.name.split("-regret-")[0].rsplit("-", 1)[1])
    assert by_method["cpl"] == by_method["piql"] == by_method["cpl_kl"] == {"hard"}
    # the sparse column: hard's behaviours and teacher with sparse labels, so it differs from the main ones in labels only
    assert {j.data.name for j in jobs if j.method in ("cpl_sparse", "sft_sparse")} == {
        f"{t}-hard-sparse-regret-s0.npz" for t in ("drawer-open", "sweep-into")
    }
    hard, sparse = (dense_table.expected_config("sweep-into", p) for p in ("hard", "hard-sparse"))
    assert (sparse.behaviour, sparse.behaviour_params, sparse.bootstrap_tail) == (
        hard.behaviour,
        hard.behaviour_params,
        hard.bootstrap_tail,
    )
    assert (sparse.n_segments, sparse.n_pairs, sparse.n_episodes) == (20000, 10000, 2000) and sparse.key() != hard.key()
    assert dense_table.default_results("v2", "hard").name == "dense_v2_hard"
    assert dense_table.default_results("v2") == dense_table.RESULTS["v2"]


def test_provenance_counts_digests_cpus_and_precisions_per_dataset_and_warns_on_a_changed_file(tmp_path):
    from sb3_cpl.io.provenance import file_digest

    f = tmp_path / "d.npz"
    f.write_bytes(b"abc")
    # sha256("abc") = ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad
    assert file_digest(f) == "ba7816bf8f01cfea"
    assert file_digest(f, chunk_bytes=1) == "ba7816bf8f01cfea"  # read piece by piece, the same digest

    def run(data, digest=None, cpu=None, precision="bf16", arrays=None):
        r = {"data": f"/x/{data}", "precision": precision}
        if digest:
            r["data_sha256"] = digest
        if arrays:
            r["data_arrays_sha256"] = arrays
        if cpu:
            r["cpu"] = cpu
        return r

    table = {
        "drawer-open": {
            "cpl": [run("a.npz"), run("a.npz", "1111", "AMD EPYC", "fp32"), run("s.npz", "3333", "AMD EPYC", "fp32")],
            "sft": [run("a.npz"), run("a.npz", "1111", "AMD EPYC", "fp32")],
        }
    }
    lines = dense_table.provenance_lines(table, ["drawer-open"])
    rows = [ln for ln in lines if ln.startswith("| drawer-open")]
    nr = "not recorded"
    assert rows == [
        f"| drawer-open | a.npz | {nr} (2), 1111 (2) | {nr} (4) | {nr} (2), AMD EPYC (2) | bf16 (2), fp32 (2) |",
        f"| drawer-open | s.npz | 3333 (1) | {nr} (1) | AMD EPYC (1) | fp32 (1) |",
    ]
    assert not any("Warning" in ln for ln in lines)  # unrecorded digests are not a second file
    table["drawer-open"]["sft"].append(run("a.npz", "2222"))
    warn = [ln for ln in dense_table.provenance_lines(table, ["drawer-open"]) if ln.startswith("Warning")]
    assert len(warn) == 1 and "not every file's arrays digest" in warn[0] and warn[0].endswith(": a.npz.")
    # two files (regenerated: new creation time) with the same arrays: the same data, no warning
    table["drawer-open"] = {"cpl": [run("a.npz", "1111", arrays="aaaa"), run("a.npz", "2222", arrays="aaaa")]}
    assert not any(ln.startswith("Warning") for ln in dense_table.provenance_lines(table, ["drawer-open"]))
    # different arrays: different data, whatever the files
    table["drawer-open"]["sft"] = [run("a.npz", "2222", arrays="bbbb")]
    warn = [ln for ln in dense_table.provenance_lines(table, ["drawer-open"]) if ln.startswith("Warning")]
    assert warn == ["Warning: runs on different data under one dataset name are pooled: a.npz."]


def test_arrays_digest_ignores_the_metadata_and_sees_every_array(tmp_path):
    from sb3_cpl.data.toy import make_point_dataset
    from sb3_cpl.io.provenance import arrays_digest, file_digest

    data = make_point_dataset(n_episodes=6, episode_length=10, segment_length=5, n_pairs=8, seed=0)
    a, b = data.save(tmp_path / "a.npz"), tmp_path / "b.npz"
    data.metadata["created_unix"] = data.metadata.get("created_unix", 0) + 1.0  # a regeneration: a later time
    data.save(b)
    assert file_digest(a) != file_digest(b)
    assert arrays_digest(a) == arrays_digest(b)
    data.action[0, 0, 0] += 1e-3  # one value of one array
    data.save(b)
    assert arrays_digest(a) != arrays_digest(b)
    # by hand: the digest of a file with one array
    import hashlib

    import numpy as np

    x = np.arange(3, dtype=np.int16)
    np.savez(tmp_path / "c.npz", x=x, metadata=np.array("{}"))
    want = hashlib.sha256(b"x|<i2|(3,)|" + x.tobytes()).hexdigest()[:16]
    assert arrays_digest(tmp_path / "c.npz") == want


def test_an_existing_dataset_is_checked_against_the_presets_recipe(tmp_path, monkeypatch):
    """ensure_dataset generates a missing file with the preset's config, reuses a matching one untouched, and
    refuses one the preset would no longer generate, naming the file and the field that differs."""
    pytest.importorskip("metaworld")
    from sb3_cpl.data.dataset import PreferenceDataset
    from sb3_cpl.data.generate.config import CollectConfig

    tail = {"on": False}

    def tiny(task, preset, seed=0):
        small = dict(n_segments=4, n_episodes=2, segment_length=6, episode_length=20, bootstrap_tail=tail["on"])
        return CollectConfig.from_preset(f"{task}-v3", preset, teacher="return", seed=0, **small)

    monkeypatch.setattr(dense_table, "expected_config", tiny)
    path = dense_table.ensure_dataset(tmp_path, "drawer-open", 1, "mixed")
    assert path == tmp_path / "drawer-open-mixed-regret-s0.npz"
    assert PreferenceDataset.load(path).metadata["config_hash"] == tiny("drawer-open", "mixed").key()
    before = (path.stat().st_mtime_ns, path.read_bytes())
    assert dense_table.ensure_dataset(tmp_path, "drawer-open", 1, "mixed") == path
    assert (path.stat().st_mtime_ns, path.read_bytes()) == before  # reused, not rewritten
    # generated again elsewhere from the same recipe: other bytes (the metadata's creation time), the same arrays
    from sb3_cpl.io.provenance import arrays_digest, file_digest

    again = dense_table.ensure_dataset(tmp_path / "again", "drawer-open", 1, "mixed")
    assert file_digest(again) != file_digest(path) and arrays_digest(again) == arrays_digest(path)

    tail["on"] = True  # the preset's recipe changes after the file was written
    with pytest.raises(SystemExit, match="bootstrap_tail: file False, preset True") as err:
        dense_table.ensure_dataset(tmp_path, "drawer-open", 1, "mixed")
    assert str(path) in str(err.value)
    assert path.read_bytes() == before[1]  # the refused file is left as it was


def test_the_mixed_preset_scores_without_the_tail_bootstrap_as_hard_does():
    from sb3_cpl.data.generate.config import PRESETS, CollectConfig

    assert PRESETS["mixed"]["bootstrap_tail"] is False and PRESETS["hard"]["bootstrap_tail"] is False
    assert CollectConfig.from_preset("drawer-open-v3", "mixed").bootstrap_tail is False
    assert CollectConfig.from_preset("drawer-open-v3", "dense").bootstrap_tail is True


def _job(tmp_path, name="cpl_s0.json"):
    out = tmp_path / "drawer-open" / name
    return dense_table.Job("drawer-open", "cpl", 0, tmp_path / "d.npz", out)


def _writer(monkeypatch, calls):
    """compare_command replaced by a child that records its run and writes the result file."""

    def cmd(job, extra, out=None):
        calls.append(job.out)
        return [sys.executable, "-c", f"import pathlib; pathlib.Path({str(job.out)!r}).write_text('{{}}')"]

    monkeypatch.setattr(dense_table, "compare_command", cmd)


def test_a_claimed_run_is_left_to_its_holder_and_a_stale_claim_is_taken_over(tmp_path, monkeypatch):
    import os
    import socket

    calls: list = []
    _writer(monkeypatch, calls)
    job = _job(tmp_path)
    job.out.parent.mkdir(parents=True)
    claim = dense_table.claim_path(job.out)
    claim.write_text(f"{socket.gethostname()} {os.getpid()}")  # a live process on this host holds it
    msg, _ = dense_table.run_one(job, [])
    assert "skipped (claimed by" in msg and calls == [] and not job.out.exists() and claim.exists()

    claim.write_text("some-other-host 1")  # another machine's claim cannot be checked: it counts as held
    assert "claimed by some-other-host 1" in dense_table.run_one(job, [])[0] and calls == []

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    claim.write_text(f"{socket.gethostname()} {int(gone.stdout)}")  # its process has ended: stale
    msg, _ = dense_table.run_one(job, [])
    assert msg.endswith(": ok") and calls == [job.out] and job.out.read_text() == "{}"
    assert not claim.exists()  # released after the run

    msg, _ = dense_table.run_one(job, [])  # the result exists now (another command wrote it): not run again
    assert "skipped (exists)" in msg and calls == [job.out]


def test_claim_is_atomic_and_names_the_child(tmp_path):
    import os

    out = tmp_path / "r.json"
    assert dense_table.claim(out) is None  # taken
    assert dense_table.claim(out) is not None  # a second taker is refused (this process still lives)
    assert dense_table.claim(out, (12345,)) is None
    assert dense_table.claim_path(out).read_text().split()[1:] == [str(os.getpid()), "12345"]


def test_the_sparse_column_s_dataset_is_generated_with_its_own_preset_and_its_progress_shown(tmp_path, monkeypatch):
    """``run`` generates ``<task>-hard-sparse`` with the task and preset of its jobs (the file name alone splits as
    task ``drawer-open-hard``, preset ``sparse``), and ``--dry-run`` shows how far a stopped generation got."""
    import argparse

    data = tmp_path / "data"
    partial = data / "drawer-open-hard-sparse-regret-s0.npz.partial"
    partial.mkdir(parents=True)
    for i in range(3):
        (partial / f"episode_{i:06d}.npz").write_bytes(b"")
    args = ["run", "--plan", "v2", "--data", "hard", "--methods", "cpl_sparse", "--seeds", "0", "--dry-run"]
    args += ["--results", str(tmp_path / "res"), "--data-dir", str(data), "--tasks", "drawer-open"]
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "dense_table.py"), *args], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert (
        f"dataset {data / 'drawer-open-hard-sparse-regret-s0.npz'}: generated first (3 episodes kept in "
        "drawer-open-hard-sparse-regret-s0.npz.partial: it resumes there)" in out.stdout
    )
    made: list[tuple[str, str]] = []

    def fake_ensure(data_dir, task, workers, preset="dense", seed=0):
        made.append((task, preset))
        raise SystemExit("stop after the dataset step")

    monkeypatch.setattr(dense_table, "ensure_dataset", fake_ensure)
    ns = argparse.Namespace(
        data_dir=str(data),
        results=str(tmp_path / "res"),
        plan="v2",
        data="hard",
        methods="cpl_sparse,sft_sparse",
        tasks="drawer-open",
        seeds="0",
        preset="cpu",
        extra="",
        dry_run=False,
        ray_address=None,
        workers=1,
    )
    with pytest.raises(SystemExit, match="stop after the dataset step"):
        dense_table.cmd_run(ns)
    assert made == [("drawer-open", "hard-sparse")]


def test_report_blocks_are_copied_into_their_section_only(tmp_path):
    md = tmp_path / "bench.md"
    before = [
        "# title",
        "## 1. Table",
        "",
        "**Final success** (old caption)",
        "",
        "| a | b |",
        "|---|---|",
        "| 1 | 2 |",
        "",
        "Prose that stays.",
        "",
        "**Cost** (per run)",
        "",
        "- old",
        "## 2. Other",
        "",
        "**Final success** (another table of the same title)",
        "",
        "| x |",
        "",
    ]
    md.write_text("\n".join(before))
    report = ["<!-- header -->", "", "**Final success** (new caption)", "", "| a | b |", "|---|---|", "| 3 | 4 |"]
    report += ["| 5 | 6 |", "", "**Not in the file**", "", "| z |", "", "**Cost** (per run)", "", "- new", "- newer"]
    done = dense_table.update_markdown(md, report, "## 1. ")
    assert done == ["**Final success**", "**Cost**"]
    after = md.read_text().split("\n")
    assert after[:4] == before[:3] + ["**Final success** (new caption)"]
    assert after[4:12] == ["", "| a | b |", "|---|---|", "| 3 | 4 |", "| 5 | 6 |", "", "Prose that stays.", ""]
    assert after[12:16] == ["**Cost** (per run)", "", "- new", "- newer"]
    assert after[16:] == before[14:]  # section 2 untouched, its table of the same title too
    # a title twice in the section: refused, the file as it was
    md.write_text("\n".join(before[:9] + before[3:9] + before[14:]))
    kept = md.read_text()
    with pytest.raises(SystemExit, match="appears 2 times"):
        dense_table.update_markdown(md, report, "## 1. ")
    assert md.read_text() == kept
    with pytest.raises(SystemExit, match="no heading"):
        dense_table.update_markdown(md, report, "## 9. ")
