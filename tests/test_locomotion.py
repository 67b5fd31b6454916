"""benchmarks/locomotion.py: windows and labels of the D4RL-recipe data, the noisy teacher, the medium checkpoint's
choice, PPO's rollouts as trajectories, the replay-buffer export, the normalised score, the report from raw result
files, the run plan (dry run), the plan's cost, and the whole pipeline at toy size (tiny PPO)."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("locomotion", ROOT / "benchmarks" / "locomotion.py")
loco = importlib.util.module_from_spec(spec)
spec.loader.exec_module(loco)


def _traj(lengths, obs_dim=11, act_dim=3):
    """Episodes of the given lengths; reward = 1 + step index (within the episode) / 100."""
    n = sum(lengths)
    rng = np.random.default_rng(0)
    terminals, timeouts, rewards = np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, np.float32)
    start = 0
    for i, length in enumerate(lengths):
        rewards[start : start + length] = 1 + np.arange(length) / 100
        (terminals if i % 2 == 0 else timeouts)[start + length - 1] = True
        start += length
    return {
        "observations": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (n, act_dim)).astype(np.float32),
        "rewards": rewards,
        "terminals": terminals,
        "timeouts": timeouts,
        "next_observations": rng.normal(size=(n, obs_dim)).astype(np.float32),
    }


def test_segments_are_non_overlapping_windows_inside_episodes_labelled_by_return():
    traj = _traj([25, 7, 12])  # windows of 5: 5 in the first episode, 1 in the second, 2 in the third
    data = loco.segment_dataset(traj, "Hopper-v5", "medium-replay", 5, n_queries=30, seed=0)
    assert len(data) == 8 and data.num_pairs == 30 and data.score is None
    starts = [0, 5, 10, 15, 20, 25, 32, 37]
    np.testing.assert_array_equal(data.obs, traj["observations"][np.array(starts)[:, None] + np.arange(5)])
    np.testing.assert_array_equal(data.next_obs, traj["next_observations"][np.array(starts) + 4])
    ret = data.reward.sum(axis=1)
    first, second = data.pairs[:, 0], data.pairs[:, 1]
    assert (first != second).all()
    expected = np.where(ret[second] > ret[first], 1.0, np.where(ret[second] < ret[first], 0.0, 0.5))
    np.testing.assert_array_equal(data.label, expected)
    # later windows of an episode earn more (reward grows with the step): window 4 of episode 1 beats window 0
    assert ret[4] > ret[0]
    assert data.metadata["env_id"] == "Hopper-v5" and data.metadata["teacher"]["queries"] == 30


def test_replay_buffer_export_orders_a_full_buffer_and_splits_terminals_from_timeouts():
    size, pos = 5, 2
    buf = SimpleNamespace(
        buffer_size=size,
        pos=pos,
        full=True,
        observations=np.arange(size, dtype=np.float32).reshape(size, 1, 1),
        next_observations=np.arange(size, dtype=np.float32).reshape(size, 1, 1) + 0.5,
        actions=np.zeros((size, 1, 2), np.float32),
        rewards=np.arange(size, dtype=np.float32).reshape(size, 1),
        dones=np.array([[0], [1], [1], [0], [1]], np.float32),  # index 2: a timeout, 4 and 1: terminals
        timeouts=np.array([[0], [0], [1], [0], [0]], np.float32),
    )
    out = loco.replay_to_trajectories(buf)
    np.testing.assert_array_equal(out["observations"][:, 0], [2, 3, 4, 0, 1])  # oldest (pos) first
    np.testing.assert_array_equal(out["terminals"], [False, False, True, False, True])
    np.testing.assert_array_equal(out["timeouts"], [True, False, False, False, False])
    buf.full, buf.pos, buf.dones = False, 4, np.array([[0], [1], [0], [0], [0]], np.float32)
    out = loco.replay_to_trajectories(buf)
    assert out["observations"].shape == (4, 1) and out["timeouts"][-1]  # the running episode is closed


def test_normalized_score_by_hand():
    assert loco.normalized(55.0, 10.0, 100.0) == pytest.approx(50.0)
    assert loco.normalized(10.0, 10.0, 100.0) == 0.0 and loco.normalized(100.0, 10.0, 100.0) == 100.0
    with pytest.raises(ValueError, match="equal"):
        loco.normalized(1.0, 5.0, 5.0)


def test_report_from_raw_result_files(tmp_path):
    agents = tmp_path / "agents" / "ppo" / "Hopper-v5"
    agents.mkdir(parents=True)
    ref = {"random": 10.0, "medium": 40.0, "expert": 110.0, "medium_steps": 1, "expert_steps": 2, "episodes": 3}
    (agents / "returns.json").write_text(json.dumps(ref))
    stats = {"transitions": 1000, "episodes": 4, "return_min": 1.0, "return_mean": 2.0, "return_max": 3.0}
    (tmp_path / "data" / "Hopper-v5").mkdir(parents=True)
    (tmp_path / "data" / "Hopper-v5" / "ppo-medium-replay.json").write_text(json.dumps(stats))
    res = tmp_path / "results" / "Hopper-v5-ppo-medium-replay-q500"
    res.mkdir(parents=True)
    # final return = mean of the last 3 evaluations; normalised: 100 * (R - 10) / 100
    runs = {("cpl", 0): [0, 50, 60, 70], ("cpl", 1): [0, 30, 30, 30], ("pt", 0): [90, 90, 90]}
    for (method, seed), returns in runs.items():
        hp = {"batch_size": 32} | ({"iql_batch_size": 256} if method == "pt" else {})
        result = {"env_id": "Hopper-v5", "method": method, "seed": seed, "return": returns, "gradient_steps": 50_000}
        (res / f"{method}_s{seed}.json").write_text(json.dumps(result | {"hyperparameters": hp}))
    (tmp_path / "results" / "not-a-run").mkdir()
    (tmp_path / "results" / "not-a-run" / "x.json").write_text("{}")  # ignored: not a run's folder
    table = loco.collect(tmp_path / "results", tmp_path)
    row = table[("Hopper-v5", "ppo-medium-replay", 500)]
    assert row["scores"]["cpl"] == pytest.approx([50.0, 20.0]) and row["scores"]["pt"] == pytest.approx([80.0])
    text = loco.report_markdown(table, tmp_path)
    line = next(line for line in text.splitlines() if line.startswith("| Hopper-v5 ppo-medium-replay | 500"))
    assert "35.0 ± 15.0 (n=2)" in line and "80.0 ± 0.0 (n=1)" in line
    assert "| 72.4 | 60.2 | 81.0 |" in line  # the paper's hopper medium-replay numbers beside ours
    assert "PT (CPL loses here)" in line and "the data, the labels" in text
    # the budget column: each method's own where they differ
    assert "CPL (relabelled): 50k steps, batch 32; PT: 50k steps, batch 32, IQL 256 |" in line
    assert "| Hopper-v5 ppo-medium-replay | 1000 | 4 | 1.0 | 2.0 | 3.0 |" in text  # the dataset's size and returns


def test_run_dry_run_lists_every_job(tmp_path):
    args = ["--root", str(tmp_path), "run", "--seeds", "0,1", "--results", str(tmp_path / "res"), "--dry-run"]
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "locomotion.py"), *args], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    runs = [line for line in out.stdout.splitlines() if line.startswith("[run]")]
    assert len(runs) == 2 * 2 * 2 * 4 * 2  # envs x datasets x label counts x methods x seeds
    assert "ppo-medium-expert-q100-relabel.npz --algo cpl" in out.stdout
    assert "ppo-medium-replay-q500.npz --algo pt" in out.stdout and "--iql-batch-size 256" in out.stdout
    assert "--steps 50000" in out.stdout and not (tmp_path / "res").exists()


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def test_noisy_teacher_by_hand():
    returns = np.array([0.0, 2.0, 2.0])  # std 0.9428...
    pairs = np.array([[0, 1], [1, 0], [1, 2]])
    # T -> 0: the hard return label (ties 0.5)
    label, t_abs = loco.noisy_teacher(returns, pairs, temperature=1e-9, flip=0.0, seed=0)
    np.testing.assert_array_equal(label, [1.0, 0.0, 0.5])
    assert t_abs == pytest.approx(1e-9 * np.std(returns))
    # flip = 1 flips every answer but the tie
    np.testing.assert_array_equal(loco.noisy_teacher(returns, pairs, 0.0, 1.0, seed=0)[0], [0.0, 1.0, 0.5])
    # the preference rate at a known gap: returns 0 and g, std g / 2, T = 1 std -> P = sigmoid(g / (g / 2)) = sigmoid(2)
    two = np.array([0.0, 3.0])
    many = np.tile([[0, 1]], (40_000, 1))
    label, t_abs = loco.noisy_teacher(two, many, temperature=1.0, flip=0.0, seed=1)
    assert t_abs == pytest.approx(1.5)
    assert label.mean() == pytest.approx(_sigmoid(2.0), abs=0.01)
    # with flips: P = (1 - f) sigmoid + f (1 - sigmoid)
    label = loco.noisy_teacher(two, many, temperature=1.0, flip=0.2, seed=2)[0]
    assert label.mean() == pytest.approx(0.8 * _sigmoid(2.0) + 0.2 * (1 - _sigmoid(2.0)), abs=0.01)
    # the first k answers of M pairs are those of k pairs (a smaller label budget holds the same labels)
    np.testing.assert_array_equal(loco.noisy_teacher(two, many[:100], 1.0, 0.2, seed=2)[0], label[:100])
    with pytest.raises(ValueError, match="mistake_rate"):
        loco.noisy_teacher(two, many, 1.0, 1.5, seed=0)


def test_noisy_labels_in_the_dataset_and_the_smaller_budget_is_a_prefix():
    traj = _traj([50] * 8)
    data = loco.segment_dataset(traj, "Hopper-v5", "ppo-medium-replay", 5, n_queries=20, seed=3, temperature=0.5, flip=0.1)
    teacher = data.metadata["teacher"]
    assert teacher["temperature"] == 0.5 and teacher["flip"] == 0.1 and teacher["model"] == "bradley-terry, sampled"
    assert teacher["temperature_abs"] == pytest.approx(0.5 * np.std(data.reward.sum(axis=1)), rel=1e-5)
    assert len(np.unique(data.pairs)) == 40  # 80 segments: each pair of distinct, unused segments
    small = loco.first_queries(data, 5)
    np.testing.assert_array_equal(small.pairs, data.pairs[:5])
    np.testing.assert_array_equal(small.label, data.label[:5])
    np.testing.assert_array_equal(small.obs, data.obs)
    assert small.metadata["teacher"]["queries"] == 5 and small.metadata["teacher"]["drawn"] == 20
    with pytest.raises(ValueError, match="21 queries asked of a dataset with 20"):
        loco.first_queries(data, 21)


def test_medium_is_the_first_checkpoint_at_a_third_of_the_expert():
    records = [{"step": 0, "return": 50.0}, {"step": 10, "return": 30.0}, {"step": 20, "return": 45.0}]
    records += [{"step": 30, "return": 80.0}, {"step": 40, "return": 40.0}]
    # random 10, expert 100: target 10 + 90 / 3 = 40; step 0 (the untrained policy) is never the medium one
    assert loco.choose_medium(records, 100.0, 10.0, 1 / 3)["step"] == 20
    assert loco.choose_medium(records, 400.0, 10.0, 1 / 3)["step"] == 40  # none reaches 140: the last
    with pytest.raises(ValueError, match="no checkpoint after step 0"):
        loco.choose_medium(records[:1], 100.0, 10.0, 1 / 3)


def _chunk(path, n, start, first_is_reset, terminal_at=()):
    terminals = np.zeros(n, bool)
    terminals[list(terminal_at)] = True
    obs = np.arange(start, start + n, dtype=np.float32)[:, None]
    arrays = {
        "observations": obs,
        "actions": np.zeros((n, 1), np.float32),
        "rewards": np.ones(n, np.float32),
        "terminals": terminals,
        "timeouts": np.zeros(n, bool),
        "next_observations": obs + 0.5,
        "first_is_reset": np.asarray(first_is_reset),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)


def test_ppo_rollouts_until_the_medium_step(tmp_path):
    rollouts = tmp_path / "rollouts"
    _chunk(rollouts / "rollout_000000004.npz", 4, 0, True, terminal_at=[1])
    _chunk(rollouts / "rollout_000000008.npz", 4, 4, False)  # the episode of step 2 goes on here
    _chunk(rollouts / "rollout_000000012.npz", 4, 8, True)  # a resumed run: the env was reset
    _chunk(rollouts / "rollout_000000016.npz", 4, 12, False)  # after the medium step: left out
    traj = loco.ppo_rollouts_until(tmp_path, 12)
    np.testing.assert_array_equal(traj["observations"][:, 0], np.arange(12))
    assert "first_is_reset" not in traj
    np.testing.assert_array_equal(np.flatnonzero(traj["terminals"]), [1])
    np.testing.assert_array_equal(np.flatnonzero(traj["timeouts"]), [7, 11])  # closed by the reset, and the end
    with pytest.raises(SystemExit, match="no saved rollout before step 3"):
        loco.ppo_rollouts_until(tmp_path, 3)


def test_plan_cost_by_hand():
    measured = {
        "ppo_env_steps_per_s": {"Hopper-v5": 1000.0},
        "policy_steps_per_s": {"Hopper-v5": 2000.0},
        "gradient_steps_per_s": {"Hopper-v5": {"cpl": 10.0, "pt": 5.0}},
    }
    plan = {"envs": ["Hopper-v5"], "datasets": ["medium-expert", "medium-replay"], "label_counts": [100, 500]}
    plan |= {"methods": ["cpl", "pt"], "seeds": [0, 1, 2], "steps": 36_000, "eval_freq": 12_000, "eval_episodes": 2}
    plan |= {"expert_steps": 360_000, "checkpoint_freq": 36_000, "rollout_steps": 360_000}
    cost = loco.plan_cost(measured, plan)
    assert cost["runs"] == 24
    hours = cost["core_hours"]
    # 12 runs of 36k steps at 10/s: 12 h; at 5/s: 24 h
    assert hours["runs"] == {"Hopper-v5 cpl": 12.0, "Hopper-v5 pt": 24.0}
    # 3 evaluations x 2 episodes x 1000 steps / 2000 per s = 3 s a run, 12 runs: 0.01 h
    assert hours["evaluation"]["Hopper-v5 cpl"] == 0.01
    # PPO 360 s + 10 checkpoints x 2 episodes x 1000 steps / 2000 per s = 370 s; data 720k / 2000 = 360 s
    assert hours["agents"]["Hopper-v5"] == round(370 / 3600, 2) and hours["data"]["Hopper-v5"] == 0.1
    assert cost["core_hours_total"]["all"] == pytest.approx(12 + 24 + 0.02 + 370 / 3600 + 0.1, abs=0.02)


def test_plan_from_earlier_rates_at_another_budget(tmp_path):
    rates = {"ppo_env_steps_per_s": {"Hopper-v5": 1000.0}, "policy_steps_per_s": {"Hopper-v5": 2000.0}}
    rates["gradient_steps_per_s"] = {"Hopper-v5": dict.fromkeys(loco.METHODS, 10.0)}
    earlier = {"cpu": "a CPU", "cores": 2, "code_revision": {"commit": "abc", "dirty": False}, "measured": rates}
    earlier |= {"load_average_1_5_15": {"before": [1, 1, 1], "after": [1, 1, 1]}, "measurement": {}}
    (tmp_path / "earlier.json").write_text(json.dumps(earlier))
    args = ["--root", str(tmp_path), "plan", "--env", "Hopper-v5", "--measured", str(tmp_path / "earlier.json")]
    loco.main([*args, "--steps", "36000", "--out", str(tmp_path / "plan.json")])
    plan = json.loads((tmp_path / "plan.json").read_text())
    # 4 methods x 2 datasets x 2 label counts x 3 seeds = 48 runs of 36k steps at 10/s: 48 h
    assert plan["runs"] == 48 and plan["core_hours_total"]["runs"] == 48.0
    assert plan["cpu"] == "a CPU" and plan["rates_from"].endswith("earlier.json")
    assert plan["core_hours_all_at_steps"]["36000"] == plan["core_hours_total"]["all"]
    assert plan["core_hours_all_at_steps"]["10000"] < plan["core_hours_all_at_steps"]["100000"]
    with pytest.raises(SystemExit, match="no rate for Walker2d-v5"):
        loco.main(["--root", str(tmp_path), "plan", "--measured", str(tmp_path / "earlier.json")])


TINY_PPO = ["--expert-steps", "1024", "--checkpoint-freq", "256", "--ppo-n-steps", "256", "--ppo-batch-size", "64"]
TINY_PPO += ["--ppo-epochs", "1", "--net-width", "16", "--eval-episodes", "2"]
TINY_DATA = ["--rollout-steps", "600", "--segment-length", "10", "--queries", "8,16", "--relabel-pairs", "40"]


def test_pipeline_at_toy_size(tmp_path):
    """Tiny PPO (1k env steps) -> checkpoints, medium, rollouts -> datasets with noisy labels -> CPL run -> report."""
    root = tmp_path / "loco"
    loco.main(["--root", str(root), "agents", "--env", "Hopper-v5", *TINY_PPO])
    agents = root / "agents" / "ppo" / "Hopper-v5"
    ref = json.loads((agents / "returns.json").read_text())
    assert [r["step"] for r in ref["checkpoints"]] == [0, 256, 512, 768, 1024]
    assert ref["medium_steps"] > 0 and ref["expert_steps"] == 1024 and ref["random"] != ref["expert"]
    assert len(list((agents / "rollouts").glob("*.npz"))) == 4
    replay = np.load(agents / "medium-replay.npz")
    assert len(replay["observations"]) == ref["medium_steps"]  # the rollouts collected before the medium checkpoint
    # the recorder pairs each observation with the action taken in it: inside an episode, s'_t is s_{t+1}
    inside = ~(replay["terminals"] | replay["timeouts"])[:-1]
    np.testing.assert_array_equal(replay["next_observations"][:-1][inside], replay["observations"][1:][inside])
    assert replay["terminals"].any() and np.abs(replay["actions"]).max() <= 1.0  # Hopper falls; actions clipped
    # resumable: an interrupted run (no expert, no last checkpoint) goes on from its last checkpoint
    for name in ("expert.zip", "returns.json", "checkpoints/step_000001024.zip", "rollouts/rollout_000001024.npz"):
        (agents / name).unlink()
    loco.main(["--root", str(root), "agents", "--env", "Hopper-v5", *TINY_PPO])
    assert (agents / "expert.zip").exists() and (agents / "rollouts" / "rollout_000001024.npz").exists()

    loco.main(["--root", str(root), "data", "--env", "Hopper-v5", *TINY_DATA, "--temperature", "0.2", "--flip", "0.1"])
    folder = root / "data" / "Hopper-v5"
    from sb3_cpl import PreferenceDataset

    small, large = (
        PreferenceDataset.load(folder / "ppo-medium-expert-q8.npz"),
        PreferenceDataset.load(folder / "ppo-medium-expert-q16.npz"),
    )
    np.testing.assert_array_equal(small.pairs, large.pairs[:8])  # the same labels in both budgets
    np.testing.assert_array_equal(small.label, large.label[:8])
    assert small.metadata["teacher"]["temperature"] == 0.2 and small.metadata["teacher"]["flip"] == 0.1
    stats = json.loads((folder / "ppo-medium-expert.json").read_text())
    assert stats["transitions"] == 1200 and stats["return_min"] <= stats["return_max"]
    with pytest.raises(SystemExit, match="labelled with --temperature 0.2"):
        loco.main(["--root", str(root), "data", "--env", "Hopper-v5", *TINY_DATA, "--temperature", "0.3"])

    results = tmp_path / "res"
    run = ["--root", str(root), "run", "--env", "Hopper-v5", "--kinds", "medium-expert", "--queries", "8"]
    run += ["--methods", "cpl", "--seeds", "0", "--steps", "10", "--eval-freq", "5", "--eval-episodes", "1"]
    run += ["--width", "16", "--batch-size", "4", "--results", str(results), "--nice", "0"]
    loco.main(run)
    result = json.loads((results / "Hopper-v5-ppo-medium-expert-q8" / "cpl_s0.json").read_text())
    assert result["data"].endswith("ppo-medium-expert-q8-relabel.npz") and result["gradient_steps"] == 10
    # provenance: the commit, whether the tree was clean, the data's digest, the CPU
    assert {"sb3_cpl_commit", "sb3_cpl_dirty"} <= set(result["versions"])
    assert result["data_arrays_sha256"] and result["cpu"]
    loco.main(run)  # resumable: the existing result is skipped
    table = loco.collect(results, root)
    text = loco.report_markdown(table, root)
    assert "| Hopper-v5 ppo-medium-expert | 8 |" in text and "10 steps, batch 4" in text


@pytest.mark.slow
def test_every_method_and_sac_at_toy_size(tmp_path):
    """The four methods on both toy datasets (one label budget), and the SAC behaviours (``--algo sac``)."""
    root = tmp_path / "loco"
    loco.main(["--root", str(root), "agents", "--env", "Hopper-v5", *TINY_PPO])
    loco.main(["--root", str(root), "data", "--env", "Hopper-v5", *TINY_DATA])
    results = tmp_path / "res"
    run = ["--root", str(root), "run", "--env", "Hopper-v5", "--queries", "8", "--seeds", "0", "--steps", "10"]
    run += ["--eval-freq", "5", "--eval-episodes", "1", "--width", "16", "--batch-size", "4", "--iql-batch-size", "32"]
    loco.main([*run, "--results", str(results), "--nice", "0"])
    table = loco.collect(results, root)
    for kind in ("ppo-medium-expert", "ppo-medium-replay"):
        assert set(table[("Hopper-v5", kind, 8)]["scores"]) == set(loco.METHODS)
    assert "IQL 32" in loco.report_markdown(table, root)
    sac = ["--root", str(root), "agents", "--algo", "sac", "--env", "Hopper-v5", "--medium-steps", "300"]
    loco.main([*sac, "--expert-steps", "400", "--learning-starts", "100", "--eval-episodes", "1"])
    ref = json.loads((root / "agents" / "sac" / "Hopper-v5" / "returns.json").read_text())
    assert ref["algo"] == "sac" and ref["medium_steps"] == 300
    loco.main(["--root", str(root), "data", "--algo", "sac", "--env", "Hopper-v5", *TINY_DATA])
    assert (root / "data" / "Hopper-v5" / "sac-medium-replay-q16-relabel.npz").exists()
