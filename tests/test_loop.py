"""Iterative CPL (sb3_cpl.loop): rounds on the toy, the run folder, resuming, query selection, teachers."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sb3_cpl import CPL, PreferenceDataset
from sb3_cpl.common.evaluation import evaluate_success
from sb3_cpl.loop import (
    IterativeCPL,
    PointToyBehaviour,
    SyntheticTeacher,
    candidate_pairs,
    classifier_disagreement,
    classifier_ensemble,
    cpl_disagreement,
    ensemble_disagreement,
    evaluate_policy_success,
    select_queries,
)

ENV = "PointGoal-v0"
# a round in about a second: 20 episodes, a 16-unit network, 30 gradient steps
TINY = dict(
    queries=10,
    steps=30,
    episodes=20,
    eval_episodes=5,
    ensemble_size=2,
    ensemble_steps=20,
    cpl_kwargs={"policy_kwargs": {"net_arch": [16]}, "batch_size": 8},
)


def _tiny_loop(out: Path, **kw) -> IterativeCPL:
    return IterativeCPL(ENV, out, workers=1, verbose=0, **{**TINY, **kw})


def _files(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


def test_two_rounds_on_the_toy(tmp_path):
    loop = _tiny_loop(tmp_path / "run", query="disagreement")
    first = loop.run_round()
    assert first["round"] == 0 and first["labels"] == 10 and loop.rounds_done == 1
    loop.run_round()
    hist = loop.history
    assert [e["round"] for e in hist] == [0, 1]
    assert [e["labels"] for e in hist] == [10, 20]
    assert json.loads((tmp_path / "run" / "history.json").read_text()) == hist
    for k in (0, 1):
        rdir = tmp_path / "run" / f"round-{k:03d}"
        for name in ("segments.npz", "queries.json", "labels.npz", "policy.zip", "evaluation.json", "DONE"):
            assert (rdir / name).exists(), f"{rdir / name} missing"
        assert json.loads((rdir / "DONE").read_text()) == hist[k]
        assert json.loads((rdir / "evaluation.json").read_text())["success_rate"] == hist[k]["success_rate"]

    seg0 = PreferenceDataset.load(tmp_path / "run" / "round-000" / "segments.npz")
    seg1 = PreferenceDataset.load(tmp_path / "run" / "round-001" / "segments.npz")
    n0, n1 = len(seg0), len(seg1)
    assert hist[1]["segments"] == n0 + n1
    scores = np.concatenate([seg0.score, seg1.score])
    # the return teacher's score is the discounted return (gamma 0.99) of each segment
    np.testing.assert_allclose(seg1.score, seg1.reward.astype(np.float64) @ 0.99 ** np.arange(seg1.segment_length), rtol=1e-5)
    asked = []
    for k in (0, 1):
        with np.load(tmp_path / "run" / f"round-{k:03d}" / "labels.npz") as f:
            pairs, label = f["pairs"], f["label"]
        # hard labels: 1 where the second segment's score is higher
        np.testing.assert_array_equal(label, (scores[pairs[:, 1]] > scores[pairs[:, 0]]).astype(np.float32))
        new = (pairs >= n0) & (pairs < n0 + n1) if k == 1 else pairs < n0
        assert new.any(axis=1).all(), "every query holds a segment of its own round"
        asked += [tuple(sorted(p)) for p in pairs.tolist()]
    assert len(set(asked)) == len(asked) == 20, "no pair is asked twice"
    sel = json.loads((tmp_path / "run" / "round-001" / "queries.json").read_text())["selection"]
    assert sel["method"] == "disagreement" and sel["disagreement_chosen"] >= sel["disagreement_candidates"]

    # the pool numbers episodes across rounds (split keeps an episode's overlapping segments on one side); the
    # training data is the labelled segments with their episodes, without the collected teacher scores
    pool, new_idx = loop._pool(1, seg1)
    ep0, ep1, ep = seg0.episodes(), seg1.episodes(), pool.episodes()
    assert ep is not None and ep0 is not None and ep1 is not None
    np.testing.assert_array_equal(ep[:n0], ep0 - ep0.min())
    np.testing.assert_array_equal(ep[n0:], ep1 - ep1.min() + ep0.max() - ep0.min() + 1)
    np.testing.assert_array_equal(new_idx, np.arange(n0, n0 + n1))
    assert pool.metadata["space_specs"] == seg1.metadata["space_specs"]
    used = np.unique(pairs)
    train = loop._labelled(pool, pairs, label)
    assert train.score is None and train.num_pairs == len(pairs)
    np.testing.assert_array_equal(train.episodes(), ep[used])
    np.testing.assert_array_equal(train.obs, pool.obs[used])

    # policy.zip is the latest policy and loads with CPL.load
    latest = CPL.load(tmp_path / "run" / "policy.zip", device="cpu")
    last = CPL.load(tmp_path / "run" / "round-001" / "policy.zip", device="cpu")
    obs = np.random.default_rng(0).uniform(-1, 1, size=(16, 4)).astype(np.float32)
    np.testing.assert_array_equal(latest.predict(obs, deterministic=True)[0], last.predict(obs, deterministic=True)[0])
    # round 1's rollouts came from round 0's policy, not from the behaviour
    assert seg1.metadata["behaviour"]["type"] == "policy" and seg1.metadata["behaviour"]["policy"] == "cpl-round-0"
    assert seg0.metadata["behaviour"]["type"] == "point-toy"


def test_resumed_run_repeats_an_uninterrupted_one(tmp_path):
    # warm start: the resumed round 1 trains on from round 0's saved policy, optimizer and random streams
    whole = _tiny_loop(tmp_path / "a", warm_start=True)
    whole.run(2)
    part = _tiny_loop(tmp_path / "b", warm_start=True)
    part.run_round()
    del part
    resumed = _tiny_loop(tmp_path / "b", warm_start=True)
    assert resumed.rounds_done == 1
    resumed.run(2)
    for k in (0, 1):
        a, b = tmp_path / "a" / f"round-{k:03d}", tmp_path / "b" / f"round-{k:03d}"
        for name in ("labels.npz",):
            assert _files(a)[name] == _files(b)[name]
        da, db = PreferenceDataset.load(a / "segments.npz"), PreferenceDataset.load(b / "segments.npz")
        np.testing.assert_array_equal(da.obs, db.obs)
        assert json.loads((a / "queries.json").read_text()) == json.loads((b / "queries.json").read_text())
        assert json.loads((a / "evaluation.json").read_text()) == json.loads((b / "evaluation.json").read_text())


def test_warm_start_trains_on_from_the_last_policy(tmp_path):
    loop = _tiny_loop(tmp_path / "warm", warm_start=True)
    loop.run(2)
    warm = CPL.load(tmp_path / "warm" / "round-001" / "policy.zip", device="cpu")
    assert warm.num_timesteps == 30 and warm._n_updates == 60  # 30 steps of round 0 + 30 of round 1
    scratch = _tiny_loop(tmp_path / "scratch", warm_start=False)
    scratch.run(2)
    assert CPL.load(tmp_path / "scratch" / "round-001" / "policy.zip", device="cpu")._n_updates == 30


def test_config_mismatch_and_bad_arguments(tmp_path):
    _tiny_loop(tmp_path / "run")
    with pytest.raises(ValueError, match="queries=10.*queries=11"):
        _tiny_loop(tmp_path / "run", queries=11)
    with pytest.raises(ValueError, match="unknown teacher 'retrun'.*did you mean 'return'"):
        _tiny_loop(tmp_path / "x", teacher="retrun")
    with pytest.raises(ValueError, match="unknown query method"):
        _tiny_loop(tmp_path / "x", query="uncertainty")
    with pytest.raises(ValueError, match="regret teacher.*PointGoal-v0"):
        _tiny_loop(tmp_path / "x", teacher="regret")
    with pytest.raises(ValueError, match="label store"):
        _tiny_loop(tmp_path / "x", teacher="human")
    with pytest.raises(RuntimeError, match="no round has finished"):
        _ = _tiny_loop(tmp_path / "run").policy


def test_behaviour_data_gives_round_zero(tmp_path):
    from sb3_cpl.data.toy import make_point_dataset

    data = make_point_dataset(n_episodes=20, episode_length=40, segment_length=10, n_pairs=50, seed=3)
    loop = _tiny_loop(tmp_path / "run", behaviour_data=data)
    loop.run_round()
    seg0 = PreferenceDataset.load(tmp_path / "run" / "round-000" / "segments.npz")
    np.testing.assert_array_equal(seg0.obs, data.obs)
    assert seg0.pairs is None  # the loop asks its own queries
    np.testing.assert_allclose(seg0.score, data.reward.astype(np.float64) @ 0.99 ** np.arange(10), rtol=1e-5)


def test_episode_length_applies_to_rollouts_and_evaluation(tmp_path):
    loop = _tiny_loop(tmp_path / "run", episode_length=12)
    loop.run_round()
    seg = PreferenceDataset.load(tmp_path / "run" / "round-000" / "segments.npz")
    assert seg.metadata["episode_length"] == 12 and max(seg.metadata["segments"]["start"]) <= 12 - 10
    evaluation = json.loads((tmp_path / "run" / "round-000" / "evaluation.json").read_text())
    assert 1 <= evaluation["mean_length"] <= 12


def test_kill_between_rounds_and_resume(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "sb3_cpl.cli", "iterate", "--env", ENV, "--teacher", "return", "--rounds", "3",
           "--queries", "10", "--seed", "1", "--out", str(out), "--steps", "300", "--episodes", "20",
           "--eval-episodes", "5", "--workers", "1", "--no-progress"]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    marker = out / "round-001" / "DONE"
    deadline = time.monotonic() + 120
    while not marker.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert marker.exists(), proc.communicate()[0] if proc.poll() is not None else "round 1 did not finish in 120 s"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = {k: _files(out / f"round-{k:03d}") for k in (0, 1)}
    done_before = sum((out / f"round-{k:03d}" / "DONE").exists() for k in range(3))
    assert done_before in (2, 3)
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    if done_before == 2:
        assert "resuming after round 1 (2 of 3 done)" in res.stdout
        assert "round 2:" in res.stdout and "round 1:" not in res.stdout
    assert {k: _files(out / f"round-{k:03d}") for k in (0, 1)} == before, "finished rounds are not rewritten"
    hist = json.loads((out / "history.json").read_text())
    assert [e["round"] for e in hist] == [0, 1, 2] and [e["labels"] for e in hist] == [10, 20, 30]
    assert CPL.load(out / "policy.zip", device="cpu").num_timesteps == 300


# ---------------------------------------------------------------------- queries
def test_candidate_pairs_hold_a_new_segment_and_are_distinct():
    rng = np.random.default_rng(0)
    pairs = candidate_pairs(np.arange(10, 20), 20, 40, rng, exclude=np.array([[10, 0], [3, 11]]))
    assert pairs.shape == (40, 2)
    assert ((pairs >= 10).any(axis=1)).all()
    keys = {tuple(sorted(p)) for p in pairs.tolist()}
    assert len(keys) == 40 and (0, 10) not in keys and (3, 11) not in keys
    assert (pairs[:, 0] != pairs[:, 1]).all()
    # one new segment (2) among 3: only the pairs {2, 0} and {2, 1} exist
    few = candidate_pairs(np.array([2]), 3, 5, rng)
    assert sorted(tuple(sorted(p)) for p in few.tolist()) == [(0, 2), (1, 2)]


class _FixedRewards:
    """A stand-in reward model: member i gives every step of segment s the reward table[i, s] / L."""

    def __init__(self, table: np.ndarray, length: int) -> None:
        self.table, self.length, self.n_ensemble = table, length, table.shape[0]

    def predict(self, obs, action, reduce=True):
        seg = obs[:, 0].astype(int)  # the tests put the segment index in obs[..., 0]
        return (self.table[:, seg] / self.length).astype(np.float32)


def test_ensemble_disagreement_matches_hand_computed_values():
    n, length = 3, 4
    obs = np.repeat(np.arange(n, dtype=np.float32)[:, None, None], length, axis=1).repeat(2, axis=2)
    data = PreferenceDataset(obs, np.zeros((n, length, 1), np.float32), score=np.zeros(n))
    # members' segment returns: member 0 (0, 1, 0), member 1 (0, -1, 0)
    table = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    d = ensemble_disagreement(_FixedRewards(table, length), data, np.array([[0, 1], [0, 2]]))
    s = 1 / (1 + np.exp(-1.0))  # P(second) = sigmoid(1) for member 0, sigmoid(-1) = 1 - s for member 1
    np.testing.assert_allclose(d, [abs(s - (1 - s)) / 2, 0.0], atol=1e-6)


def test_disagreement_falls_back_to_random_without_labels():
    from gymnasium import spaces

    data = PreferenceDataset(np.zeros((6, 3, 4), np.float32), np.zeros((6, 3, 2), np.float32), score=np.zeros(6))
    box4, box2 = spaces.Box(-1, 1, (4,)), spaces.Box(-1, 1, (2,))
    pairs, info = select_queries("disagreement", data, box4, box2, np.arange(6), 3, np.random.default_rng(0))
    assert info["method"] == "random (no labels yet)" and pairs.shape == (3, 2)
    with pytest.raises(ValueError, match="unknown query method"):
        select_queries("most-uncertain", data, box4, box2, np.arange(6), 3, np.random.default_rng(0))


# ---------------------------------------------------------------------- teachers, behaviour, evaluation
def test_synthetic_teacher_labels_and_noise():
    data = PreferenceDataset(np.zeros((3, 2, 1), np.float32), np.zeros((3, 2, 1), np.float32), score=[0.0, 1.0, 1.0])
    pairs = np.array([[0, 1], [1, 0], [1, 2]])
    _, label = SyntheticTeacher().label(data, pairs, np.random.default_rng(0), 0, Path("."))
    np.testing.assert_array_equal(label, [1.0, 0.0, 0.5])
    _, flipped = SyntheticTeacher(mistake_rate=1.0).label(data, pairs, np.random.default_rng(0), 0, Path("."))
    np.testing.assert_array_equal(flipped, [0.0, 1.0, 0.5])  # ties are never flipped


def test_point_toy_behaviour_heads_for_the_goal_or_a_decoy():
    expert = PointToyBehaviour(expert_fraction=1.0, action_noise=0.0)
    assert expert.reset(np.random.default_rng(0)) == {"expert": 1.0}
    np.testing.assert_allclose(expert(np.array([0.0, 0.0, 0.3, 0.4])), [0.6, 0.8], rtol=1e-6)  # (0.3, 0.4) / 0.5
    np.testing.assert_allclose(expert(np.array([0.0, 0.0, 0.03, 0.04])), [0.3, 0.4], rtol=1e-6)  # / max(0.05, 0.1)
    decoy = PointToyBehaviour(expert_fraction=0.0, action_noise=0.0)
    assert decoy.reset(np.random.default_rng(0)) == {"expert": 0.0}
    a = decoy(np.array([0.0, 0.0, 0.3, 0.4]))
    assert not np.allclose(a, [0.6, 0.8]) and np.all(np.abs(a) <= 1)


def test_evaluation_agrees_with_evaluate_success(point_data):
    model = CPL("MlpPolicy", ENV, point_data, seed=0, policy_kwargs={"net_arch": [16]}, device="cpu").learn(50)
    ours = evaluate_policy_success(model, ENV, 20, seed=7)
    assert ours["success_rate"] == evaluate_success(model, ENV, 20, seed=7)
    assert ours["episodes"] == 20 and np.isfinite(ours["mean_return"])


def test_cpl_disagreement_matches_hand_computed_advantages(point_data):
    import torch as th

    from sb3_cpl.common.step import PreferenceSampler

    models = [
        CPL("MlpPolicy", ENV, point_data, seed=s, policy_kwargs={"net_arch": [8]}, batch_size=8, device="cpu").learn(5)
        for s in (0, 1)
    ]
    pairs = np.array([[0, 1], [2, 3], [4, 0]])
    d = cpl_disagreement(models, point_data, pairs)
    # by hand: A_i = alpha * sum_t log pi_i(a_t | s_t), actions rescaled to [-1, 1] as in training
    sampler = PreferenceSampler(point_data, 1, mode="rank", action_space=models[0].action_space)
    seg = sampler.segments(th.arange(5), crop=False)
    with th.no_grad():
        adv = np.stack([m.alpha * m.segment_log_prob(seg).sum(dim=1).numpy() for m in models])
    p = 1 / (1 + np.exp(-(adv[:, pairs[:, 1]] - adv[:, pairs[:, 0]])))
    np.testing.assert_allclose(d, p.std(axis=0), rtol=1e-5, atol=1e-7)


def test_two_rounds_with_a_cpl_ensemble(tmp_path):
    loop = _tiny_loop(tmp_path / "run", query="disagreement", ensemble="cpl")
    loop.run(2)
    sel = json.loads((tmp_path / "run" / "round-001" / "queries.json").read_text())["selection"]
    assert sel["method"] == "disagreement (cpl)" and sel["candidates"] == 100
    assert sel["disagreement_chosen"] >= sel["disagreement_candidates"]


class _FixedScores:
    """A stand-in segment classifier whose score of segment i is ``scores[i]``."""

    def __init__(self, scores):
        self.scores = np.asarray(scores, dtype=np.float64)

    def segment_scores(self, obs, action, mask=None):
        return self.scores[obs[:, 0, 0].astype(int)]  # the tests put the segment index in obs[..., 0]


def test_classifier_disagreement_matches_hand_computed_values():
    n, length = 3, 4
    obs = np.repeat(np.arange(n, dtype=np.float32)[:, None, None], length, axis=1).repeat(2, axis=2)
    data = PreferenceDataset(obs, np.zeros((n, length, 1), np.float32), score=np.zeros(n))
    members = [_FixedScores([0.0, 2.0, 0.0]), _FixedScores([0.0, 0.0, 0.0]), _FixedScores([0.0, -2.0, 1.0])]
    d = classifier_disagreement(members, data, np.array([[0, 1], [0, 2], [2, 0]]))
    s = 1 / (1 + np.exp(-2.0))
    # pair (0, 1): P(second) = s, 1/2, 1 - s; pair (0, 2): 1/2, 1/2, sigmoid(1); pair (2, 0): the mirror of (0, 2)
    expect = [np.std([s, 0.5, 1 - s]), np.std([0.5, 0.5, 1 / (1 + np.exp(-1.0))])]
    np.testing.assert_allclose(d, [expect[0], expect[1], expect[1]], atol=1e-12)
    with pytest.raises(ValueError, match=">= 2 classifiers"):
        classifier_disagreement(members[:1], data, np.array([[0, 1]]))


def test_classifier_ensemble_members_fit_bootstrap_resamples(point_data):
    labelled = point_data.replace(pairs=np.array([[i, i + 1] for i in range(0, 40, 2)]), label=np.ones(20), score=None)
    a = classifier_ensemble(labelled, 3, seed=5)
    b = classifier_ensemble(labelled, 3, seed=5)
    pairs = np.array([[0, 1], [2, 3], [4, 7]])
    np.testing.assert_array_equal(classifier_disagreement(a, point_data, pairs), classifier_disagreement(b, point_data, pairs))
    r = [m.segment_scores(point_data.obs[:10], point_data.action[:10]) for m in a]
    assert not np.allclose(r[0], r[1])  # different resamples give different members
    # member i is the classifier of resample i: refit by hand from the same draw
    from sb3_cpl.data.relabel import fit_segment_classifier

    take = np.random.default_rng(6).integers(0, 20, 20)
    own = fit_segment_classifier(
        labelled.replace(pairs=labelled.pairs[take], label=labelled.label[take]), seed=6, val_fraction=0.0, refit=False
    )
    np.testing.assert_allclose(own.segment_scores(point_data.obs[:10], point_data.action[:10]), r[1], rtol=1e-6)


def test_two_rounds_with_a_classifier_ensemble(tmp_path):
    loop = _tiny_loop(tmp_path / "run", query="disagreement", ensemble="classifier", ensemble_size=3)
    loop.run(2)
    sel = json.loads((tmp_path / "run" / "round-001" / "queries.json").read_text())["selection"]
    assert sel["method"] == "disagreement (classifier)" and sel["candidates"] == 100
    assert sel["disagreement_chosen"] >= sel["disagreement_candidates"] > 0


def test_cli_rejects_bad_arguments(tmp_path, capsys):
    from sb3_cpl.cli import main

    assert main(["iterate", "--env", ENV, "--teacher", "human", "--out", str(tmp_path / "x")]) == 2
    assert "needs a label store" in capsys.readouterr().err
    assert main(["iterate", "--env", ENV, "--teacher", "regret", "--out", str(tmp_path / "y")]) == 2
    assert "regret teacher" in capsys.readouterr().err
    args = ["iterate", "--env", ENV, "--teacher", "return", "--store", "l.db", "--timeout", "5", "--out", str(tmp_path / "z")]
    assert main(args) == 2
    assert "--store, --timeout apply to --teacher human only" in capsys.readouterr().err
    assert not (tmp_path / "z").exists()
    # options the run would ignore, and --rounds 0 (it wrote config.json first, which then refused the corrected rerun)
    base = ["iterate", "--env", ENV, "--out", str(tmp_path / "w")]
    for extra, message in [
        (["--rounds", "0"], "--rounds must be >= 1, got 0"),
        (["--host", "0.0.0.0", "--port", "99"], "--host, --port apply to --teacher human only"),
        (["--poll-interval", "1", "--batch-prefix", "X"], "--poll-interval, --batch-prefix apply to --teacher human only"),
        (["--ppo-steps", "5", "--beta-kl", "1"], "--ppo-steps, --beta-kl apply to --learner ppo_rlhf only"),
        (["--teacher", "human", "--store", "l.db", "--port", "99999"], "--port must lie in 0..65535"),
        (["--teacher", "human", "--store", "l.db", "--poll-interval", "-1"], "--poll-interval must be > 0"),
        (["--learner", "ppo_rlhf", "--n-envs", "0"], "--n-envs must be >= 1, got 0"),
    ]:
        assert main(base + extra) == 2, extra
        assert message in capsys.readouterr().err, extra
        assert not (tmp_path / "w").exists(), extra


def test_no_pair_left_to_ask_is_an_error_not_an_empty_round():
    from sb3_cpl import PreferenceDataset
    from sb3_cpl.loop.queries import select_queries

    pool = PreferenceDataset(np.zeros((3, 2, 4), np.float32), np.zeros((3, 2, 2), np.float32), score=np.zeros(3))
    asked = np.array([[0, 2], [2, 1]])  # segment 2 (this round's only one) was compared with both others
    with pytest.raises(ValueError, match="no pair of segments is left to ask"):
        select_queries("random", pool, None, None, np.array([2]), 2, np.random.default_rng(0), asked=asked)
    with pytest.warns(UserWarning, match="only 1 new pairs of segments are left to ask, 2 were asked for"):
        pairs, _ = select_queries("random", pool, None, None, np.array([2]), 2, np.random.default_rng(0), asked=asked[:1])
    assert pairs.tolist() in ([[1, 2]], [[2, 1]])


def test_candidate_pairs_find_the_last_pairs_left_in_a_large_pool():
    """1000 segments, 10 new ones, every pair asked but one: the random draws give up, the listing finds it."""
    new = np.arange(990, 1000)
    everything = np.array([(a, b) for a in new for b in range(1000) if a != b])
    left = everything[123]
    exclude = np.delete(everything, 123, axis=0)
    for seed in range(5):
        got = candidate_pairs(new, 1000, 5, np.random.default_rng(seed), exclude=exclude)
        assert sorted(got.ravel().tolist()) == sorted(left.tolist()) and got.shape == (1, 2)


def test_relabeling_inside_the_loop_and_a_resumed_run_relabels_alike(tmp_path):
    """cpl_kwargs relabel: each round's labels teach a classifier that relabels the round's pool before CPL trains;
    the round records it, and a resumed run gives the same labels and the same relabeling as an uninterrupted one."""
    kw = {"cpl_kwargs": {**TINY["cpl_kwargs"], "relabel": {"seed": 0, "steps": 50, "n_pairs": 400}}}
    whole = _tiny_loop(tmp_path / "a", **kw)
    history = whole.run(2)
    for k, entry in enumerate(history):
        r = entry["relabel"]
        assert r["n_labelled"] == entry["labels"] == 10 * (k + 1) and r["n_drawn"] == 400 and 0 < r["n_kept"] <= 400
    part = _tiny_loop(tmp_path / "b", **kw)
    part.run_round()
    del part
    resumed = _tiny_loop(tmp_path / "b", **kw)
    resumed.run(2)
    assert [e["relabel"] for e in resumed.history] == [e["relabel"] for e in history]
    for k in (0, 1):
        a, b = tmp_path / "a" / f"round-{k:03d}", tmp_path / "b" / f"round-{k:03d}"
        assert _files(a)["labels.npz"] == _files(b)["labels.npz"]


def test_iterate_relabel_flag_relabels_each_round(tmp_path):
    from sb3_cpl.cli import main

    out = tmp_path / "r"
    args = ["iterate", "--env", ENV, "--teacher", "return", "--rounds", "1", "--queries", "10", "--seed", "1"]
    args += ["--out", str(out), "--steps", "30", "--episodes", "20", "--eval-episodes", "2", "--workers", "1"]
    assert main([*args, "--no-progress", "--relabel", "--relabel-confidence", "0.7"]) == 0
    entry = json.loads((out / "round-000" / "DONE").read_text())
    assert entry["relabel"]["n_labelled"] == 10 and entry["relabel"]["min_confidence"] == 0.7
    assert main([*args[:-2], "--out", str(tmp_path / "s"), "--relabel-confidence", "0.7"]) == 2  # needs --relabel
