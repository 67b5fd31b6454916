"""benchmarks/compare.py: one table run, as dense_table.py launches it (the toy task, a few steps)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sb3_cpl.data.toy import make_point_dataset

ROOT = Path(__file__).resolve().parents[1]


def _run(tmp_path: Path, algo: str, *extra: str) -> dict:
    data = tmp_path / "toy.npz"
    if not data.exists():
        make_point_dataset(n_episodes=20, expert_fraction=0.3, seed=0).save(data)
    out = tmp_path / f"{algo}.json"
    cmd = [sys.executable, str(ROOT / "benchmarks" / "compare.py"), "--data", str(data), "--algo", algo, "--steps", "20"]
    cmd += ["--eval-freq", "10", "--eval-episodes", "1", "--width", "8", "--precision", "fp32", "--out", str(out), *extra]
    subprocess.run(cmd, check=True, cwd=ROOT, capture_output=True, timeout=300)
    return json.loads(out.read_text())


@pytest.mark.parametrize(
    "algo, distribution, lam, bc_steps, beta",
    [
        ("ppl", None, 1.0, 0, 1.0),
        ("ppl_bcpre", None, 1.0, 8, 1.0),
        ("ppl_cg", "clipped_gaussian", 0.5, 8, 1.0),
        ("ppl_cg_beta0", "clipped_gaussian", 0.5, 8, 0.0),  # PPL-CG without its KL term
    ],
)
def test_ppl_variants_train_with_their_own_settings(tmp_path, algo, distribution, lam, bc_steps, beta):
    r = _run(tmp_path, algo)
    hp = r["hyperparameters"]
    assert hp.get("distribution") == distribution
    assert hp["contrastive_bias"] == lam and hp["bc_steps"] == bc_steps  # BC on 40% of the 20 steps
    assert hp["alpha"] == 0.02 and hp["kl_coef"] == beta  # PPL's own alpha and beta, not CPL's --alpha
    assert r["timesteps"] == [10, 20] and r["gradient_steps"] == 20
    # what makes two runs comparable is recorded: the evaluation, the code's commit, the data as it was loaded
    assert r["evaluation"] == {"episodes": 1, "every": 10, "every_unit": "gradient steps", "deterministic": True}
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    assert r["versions"]["sb3_cpl_commit"] == (commit or None) and r["versions"]["sb3_cpl_dirty"] in (True, False, None)
    from sb3_cpl.io.provenance import arrays_digest

    assert r["data_arrays_sha256"] == arrays_digest(tmp_path / "toy.npz")


def test_evaluation_workers_give_the_sequential_curve(tmp_path):
    """--eval-workers 3: each evaluation's episodes in 3 processes, the same success and return curves exactly."""
    import numpy as np

    sequential = _run(tmp_path, "cpl", "--eval-episodes", "5")
    (tmp_path / "cpl.json").rename(tmp_path / "sequential.json")
    (tmp_path / "cpl").rename(tmp_path / "sequential")  # its evaluations.npz: every episode's return and length
    parallel = _run(tmp_path, "cpl", "--eval-episodes", "5", "--eval-workers", "3")
    assert parallel["evaluation"]["workers"] == 3 and "workers" not in sequential["evaluation"]
    assert parallel["success"] == sequential["success"] and parallel["return"] == sequential["return"]
    assert len(parallel["return"]) == 2
    with np.load(tmp_path / "sequential" / "evaluations.npz") as a, np.load(tmp_path / "cpl" / "evaluations.npz") as b:
        assert sorted(a.files) == sorted(b.files) and all(np.array_equal(a[k], b[k]) for k in a.files)
        assert a["results"].shape == (2, 5)


def test_a_command_line_distribution_overrides_the_variants(tmp_path):
    r = _run(tmp_path, "ppl_cg", "--distribution", "gaussian", "--ppl-lambda", "0.9")
    assert r["hyperparameters"]["distribution"] == "gaussian"
    assert r["hyperparameters"]["contrastive_bias"] == 0.5  # the variant's own lambda is part of its definition


def test_the_reward_relabelling_is_recorded_as_run(tmp_path):
    """P-IQL and PT record the reward schedule and normalization they ran with: each class's default, or the flag's."""
    pt = _run(tmp_path, "pt", "--reward-steps", "5", "--pt-embed-dim", "8")["hyperparameters"]
    result = _run(tmp_path, "piql", "--reward-steps", "5", "--reward-normalization", "standardize")
    piql = result["hyperparameters"]
    from sb3_cpl import PT

    assert pt["reward_schedule"] == "sequential" and pt["reward_normalization"] == PT.default_reward_normalization
    assert piql["reward_schedule"] == "joint" and piql["reward_normalization"] == "standardize"
    assert 0.0 <= result["reward_train_accuracy"] <= 1.0 and result["reward_stats"][1] > 0


def test_the_iql_reward_diagnosis_against_hand_derived_cases():
    """The diagnosis reads the rewards IQL trains on: the environment's own rewards correlate 1 with themselves and
    rank the segments as a score equal to their sums; equal weights have an ESS of 1 and none clipped, weights all at
    the clip are all clipped (the diagnosis rounds to 4 decimals)."""
    import numpy as np
    import torch as th

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from compare import iql_reward_diagnosis

    from sb3_cpl import PIQL
    from sb3_cpl.envs import PointGoalEnv

    data = make_point_dataset(n_episodes=20, expert_fraction=0.3, seed=0)
    assert data.next_obs is not None  # so every step of a segment is a transition
    data.score = data.reward.sum(axis=1).astype(np.float32)
    model = PIQL("MlpPolicy", PointGoalEnv(), data, reward_steps=2, batch_size=8, seed=0, policy_kwargs={"net_arch": [8]})
    model.learn(4)
    tr = model.relabelled_transitions()
    tr["reward"] = th.as_tensor(data.reward, dtype=th.float32)
    model.beta = 1e9  # exp(A / beta) = 1 for every transition
    d = iql_reward_diagnosis(model, data, batches=2)
    assert d["step_reward_pearson"] == pytest.approx(1.0) and d["segment_score_spearman"] == pytest.approx(1.0)
    assert d["iql_reward_std"] == pytest.approx(float(data.reward.std()), abs=1e-4)
    assert d["weight_clipped"] == 0.0 and d["weight_ess"] == pytest.approx(1.0)
    model.max_weight = 1e-30  # every weight at the clip
    d = iql_reward_diagnosis(model, data, batches=2)
    assert d["weight_clipped"] == 1.0 and d["weight_ess"] == pytest.approx(1.0)


def test_filtered_bc_and_the_package_defaults_run_as_the_v3_plan_names_them(tmp_path):
    fbc = _run(tmp_path, "fbc")
    assert fbc["hyperparameters"]["bc_data"] == "top" and fbc["hyperparameters"]["top_fraction"] == 0.2
    # CPL with the package's defaults: the task's entry of hyperparams/cpl.yml (the toy's: no BC, no EMA, lr 1e-3)
    zoo = _run(tmp_path, "cpl_zoo")["hyperparameters"]
    assert (zoo["learning_rate"], zoo["bc_steps"], zoo["ema_decay"], zoo["mode"]) == (0.001, 0, 0.0, "comparison")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import compare
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    drawer = compare.zoo_hyperparameters("cpl", "drawer-open-v3")
    assert (drawer["bc_steps"], drawer["ema_decay"], drawer["batch_size"]) == (2000, 0.99, 32)
    assert compare.zoo_hyperparameters("cpl", "door-open-v3")["batch_size"] == 96  # the tuned entry
    # a planned run records its plan, and refuses to start from a checkout with uncommitted changes
    planned = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"], capture_output=True)
    if planned.stdout.strip():
        with pytest.raises(subprocess.CalledProcessError):
            _run(tmp_path, "sft", "--plan", "benchmarks/plans/v3.yml", "--plan-sha256", "x")
    else:
        assert _run(tmp_path, "sft", "--plan", "p.yml", "--plan-sha256", "x")["plan"] == {"file": "p.yml", "sha256": "x"}
