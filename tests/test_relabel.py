"""Relabeling: a segment-level classifier fit on few labels recovers a hidden preference; CLI; CPL on the toy task."""

import numpy as np
import pytest

from sb3_cpl import CPL, DatasetError, PreferenceDataset
from sb3_cpl.cli import main
from sb3_cpl.data.formats import episode_ends
from sb3_cpl.data.relabel import fit_segment_classifier, relabel, segment_features
from sb3_cpl.data.toy import make_point_dataset
from tests.conftest import success_rate
from tests.test_formats import write_minari

OBS, ACT, L, EP_LEN = 4, 2, 10, 50
HIDDEN_W = np.array([1.0, -2.0, 0.5, 0.0, 1.5, -1.0])  # hidden linear preference over sum_t concat(obs, action)


def _trajectories(seed, n_episodes=40):
    rng = np.random.default_rng(seed)
    t = n_episodes * EP_LEN
    timeouts = np.zeros(t, bool)
    timeouts[EP_LEN - 1 :: EP_LEN] = True
    return {
        "observations": rng.normal(size=(t, OBS)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(t, ACT)).astype(np.float32),
        "timeouts": timeouts,
    }


def _hidden_score(obs, action):
    return segment_features(obs, action) @ HIDDEN_W


def _few_labels(seed=0, n_segments=200, n_pairs=150):
    """Human-like labels: segments scored by the hidden linear function, hard labels."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n_segments, L, OBS))
    action = rng.uniform(-1, 1, size=(n_segments, L, ACT))
    score = _hidden_score(obs, action)
    pairs = rng.choice(n_segments, size=(n_pairs, 2))
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    label = (score[pairs[:, 1]] > score[pairs[:, 0]]).astype(np.float32)
    return PreferenceDataset(obs, action, pairs=pairs, label=label, metadata={"env_id": "Synthetic-v0"})


def _agreement(data):
    score = _hidden_score(data.obs, data.action)
    truth = score[data.pairs[:, 1]] > score[data.pairs[:, 0]]
    return float(np.mean((data.label > 0.5) == truth))


# Measured (seeds 0-2, 150 labels, logistic, interactions off): held-out accuracy 0.933 / 1.0 / 1.0, agreement of
# 5000 relabeled pairs with the hidden preference 0.984 / 0.970 / 0.976. Thresholds keep a margin.
MIN_HELD_OUT, MIN_AGREEMENT = 0.85, 0.9


@pytest.mark.parametrize("seed", [0, 1])
def test_relabel_recovers_a_hidden_linear_preference(seed):
    clf = fit_segment_classifier(_few_labels(seed), kind="logistic", val_fraction=0.2, seed=seed, interactions=False)
    assert clf.held_out_accuracy >= MIN_HELD_OUT
    traj = _trajectories(seed + 100)
    big = relabel(clf, traj, n_pairs=5000, segment_length=L, seed=seed)
    assert big.num_pairs == 5000 and big.segment_length == L
    assert (big.pairs[:, 0] != big.pairs[:, 1]).all()
    assert _agreement(big) >= MIN_AGREEMENT
    assert set(np.unique(big.label)) <= {0.0, 0.5, 1.0}
    meta = big.metadata["relabel"]
    assert meta["classifier"]["kind"] == "logistic" and meta["seed"] == seed
    assert meta["held_out_accuracy"] == clf.held_out_accuracy


def test_windows_stay_inside_episodes():
    traj = _trajectories(3, n_episodes=5)
    traj["observations"][:, 0] = np.arange(traj["observations"].shape[0]) // EP_LEN  # episode id in obs[0]
    clf = fit_segment_classifier(_few_labels(), interactions=False)
    big = relabel(clf, traj, n_pairs=300, segment_length=L, seed=0)
    assert (big.obs[:, :, 0] == big.obs[:, :1, 0]).all()  # one episode per segment
    assert episode_ends(traj).sum() == 5


def test_mlp_soft_labels_and_segment_input():
    few = _few_labels(seed=2)
    clf = fit_segment_classifier(few, kind="mlp", seed=0, interactions=False, steps=300)
    assert clf.held_out_accuracy >= 0.75  # measured 0.967 (agreement 0.97)
    big = relabel(clf, few, n_pairs=400, hard=False, seed=1)  # a PreferenceDataset's segments
    assert ((big.label > 0.01) & (big.label < 0.99)).mean() > 0.1  # soft: many labels strictly between
    assert big.metadata["relabel"]["hard"] is False and big.metadata["relabel"]["from"] == "segments"
    assert _agreement(big) >= 0.8
    with pytest.raises(DatasetError, match="segment_length"):
        relabel(clf, few, n_pairs=10, segment_length=L + 1)
    with pytest.raises(ValueError, match="segment_length"):
        relabel(clf, _trajectories(0), n_pairs=10)


def test_relabelled_segments_keep_their_fields_and_episodes(tmp_path):
    # relabel rebuilt the dataset from obs/action/reward/mask/next_obs: behaviour_log_prob (PPL), the states and
    # the episode of each segment (split's guard against overlapping windows on both sides) were lost
    from sb3_cpl.data.toy import make_point_dataset

    src = make_point_dataset(n_episodes=30, episode_length=20, segment_length=10, n_pairs=100, seed=0)
    assert src.behaviour_log_prob is not None and src.episodes() is not None
    clf = fit_segment_classifier(src, seed=0)
    out = relabel(clf, src, 40, seed=0, metadata={"env_id": "PointGoal-v0"})
    picked = [int(np.flatnonzero((src.obs == o).all(axis=(1, 2)))[0]) for o in out.obs]
    np.testing.assert_array_equal(out.behaviour_log_prob, src.behaviour_log_prob[picked])
    np.testing.assert_array_equal(out.episodes(), src.episodes()[picked])
    assert out.metadata["teacher"] == "relabel-logistic" and "summary" not in out.metadata
    arrays = {k: v for k, v in src.arrays().items() if k not in ("pairs", "label", "score")}
    np.savez(tmp_path / "segs.npz", **arrays)  # a segments file without preferences
    out = relabel(clf, tmp_path / "segs.npz", 40, seed=0)
    picked = [int(np.flatnonzero((src.obs == o).all(axis=(1, 2)))[0]) for o in out.obs]
    for key in ("reward", "next_obs", "behaviour_log_prob"):
        np.testing.assert_array_equal(getattr(out, key), getattr(src, key)[picked])
    traj = _trajectories(5)  # flat trajectories: each window's episode and start step are recorded
    out = relabel(fit_segment_classifier(_few_labels(), seed=0), traj, 50, L, seed=1)
    seg = out.metadata["segments"]
    for obs, start, episode in zip(out.obs, seg["start"], seg["episode"]):
        np.testing.assert_array_equal(obs, traj["observations"][start : start + L])
        assert episode == start // EP_LEN


def test_same_seed_same_labels():
    few, traj = _few_labels(), _trajectories(5)
    a = relabel(fit_segment_classifier(few, seed=3), traj, 200, L, seed=4)
    b = relabel(fit_segment_classifier(few, seed=3), traj, 200, L, seed=4)
    np.testing.assert_array_equal(a.pairs, b.pairs)
    np.testing.assert_array_equal(a.label, b.label)
    np.testing.assert_array_equal(a.obs, b.obs)


def test_cli_relabel_npz_and_hdf5(tmp_path, capsys):
    _few_labels().save(tmp_path / "few.npz")
    traj = _trajectories(7)
    np.savez(tmp_path / "traj.npz", **traj)
    argv = ["relabel", "--labels", str(tmp_path / "few.npz"), "--unlabeled", str(tmp_path / "traj.npz")]
    assert main([*argv, "--pairs", "500", "--out", str(tmp_path / "big.npz"), "--seed", "1"]) == 0
    out = capsys.readouterr().out
    assert "held-out accuracy" in out and "written" in out
    big = PreferenceDataset.load(tmp_path / "big.npz")
    assert big.num_pairs == 500 and big.segment_length == L and big.metadata["env_id"] == "Synthetic-v0"
    assert _agreement(big) >= MIN_AGREEMENT
    assert main([*argv, "--pairs", "5", "--out", str(tmp_path / "x.npz"), "--segment-length", str(EP_LEN + 1)]) == 2
    assert "windows" in capsys.readouterr().err
    assert main([*argv, "--pairs", "5", "--out", str(tmp_path / "x.npz"), "--val-fraction", "1.5"]) == 2
    err = capsys.readouterr().err  # the flag, not the Python parameter, is named
    assert "--val-fraction must lie in [0, 1), got 1.5" in err and "val_fraction" not in err
    h5py = pytest.importorskip("h5py")
    with h5py.File(tmp_path / "traj.hdf5", "w") as f:
        for key, value in traj.items():
            f.create_dataset(key, data=value)
    argv[-1] = str(tmp_path / "traj.hdf5")
    assert main([*argv, "--pairs", "100", "--out", str(tmp_path / "h.npz"), "--soft", "--kind", "mlp"]) == 0
    assert PreferenceDataset.load(tmp_path / "h.npz").metadata["relabel"]["hard"] is False


def test_cli_relabel_minari_dataset(tmp_path, monkeypatch, capsys):
    eps = write_minari(tmp_path / "datasets", "toy/walk-v1", lengths=(EP_LEN,) * 10, obs_dim=OBS)
    _few_labels().save(tmp_path / "few.npz")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    argv = ["relabel", "--labels", str(tmp_path / "few.npz"), "--pairs", "300", "--out", str(tmp_path / "m.npz")]
    assert main([*argv, "--unlabeled", "minari:toy/walk-v1"]) == 0
    big = PreferenceDataset.load(tmp_path / "m.npz")
    assert big.num_pairs == 300 and big.segment_length == L
    assert _agreement(big) >= MIN_AGREEMENT
    # windows stay inside episodes: each segment is a slice of one episode's observations
    flat = np.concatenate([e["observations"][:-1] for e in eps])
    starts = [int(np.flatnonzero((flat == seg[0]).all(axis=1))[0]) for seg in big.obs[:50]]
    assert all(s // EP_LEN == (s + L - 1) // EP_LEN for s in starts)
    argv.append("--force")  # m.npz exists now and holds labels: replacing it needs --force
    assert main([*argv, "--unlabeled", str(tmp_path / "datasets/toy/walk-v1"), "--interactions", "quadratic"]) == 0
    capsys.readouterr()
    assert main([*argv, "--unlabeled", "minari:toy/missing-v0"]) == 2
    err = capsys.readouterr().err
    assert "looked for" in err and "datasets/toy/missing-v0/data/main_data.hdf5" in err


# ------------------------------------------------------------------------------ CPL on the toy task
# The recipe on PointGoal-v0: n_few "human" labels (return teacher, hard) = the first pairs of make_point_dataset; a
# logistic classifier (interactions on) fit on them relabels 2000 pairs sampled from all the dataset's segments.
# CPL: 2000 steps, batch 32, lr 1e-3, [64, 64], mode comparison, success over 100 evaluation episodes; data, classifier,
# relabel and CPL seed = s. Measured on 2 busy cores (held-out accuracy on the 16 held-out labels / agreement of the
# relabeled labels with the true teacher / success few -> relabeled):
#   1500 episodes (3000 segments), 80 labels:
#     s=0 0.75/0.82 0.16->0.50   s=1 0.94/0.85 0.30->0.74   s=2 0.88/0.87 0.32->0.74   s=3 0.75/0.85 0.47->0.43
#     s=4 0.75/0.84 0.14->0.54   s=5 0.94/0.82 0.27->0.35   s=6 0.81/0.84 0.33->0.52   s=7 0.69/0.84 0.42->0.45
#     s=8 0.81/0.89 0.15->0.49   s=9 0.62/0.83 0.19->0.36   (mean 0.28 -> 0.51; relabeled ahead on 9 of 10, by >= 0.15 on 7)
#   300 episodes (600 segments, the point_data fixture), 80 labels:
#     s=0 0.62/0.81 0.39->0.27   s=1 0.88/0.82 0.27->0.50   s=2 0.88/0.85 0.38->0.66   s=3 0.88/0.86 0.20->0.34
#     s=4 0.75/0.90 0.49->0.67   s=5 0.88/0.84 0.27->0.45   (mean 0.33 -> 0.48)
#   1500 episodes, 40 labels: s=0 0.14->0.43, s=1 0.17->0.46, s=2 0.32->0.46, s=3 0.47->0.24, s=4 0.13->0.64, s=5 0.18->0.28
# So relabeling helps on most seeds, most clearly on the larger pool, and loses on some (the spread of CPL at this
# budget is large: 2000 true labels gave 0.82 / 0.81 / 0.53 on s=0/1/2). s=0 of the small pool (the setting an earlier
# version of this test used alone, then as a strict xfail) loses for every CPL seed tried, 0-4: few 0.39/0.30/0.39/
# 0.34/0.35, relabeled 0.27/0.30/0.27/0.22/0.22 (its classifier is the weakest, held-out 0.62); s=0 of the large pool
# wins for every CPL seed tried, 0-2: 0.16->0.50, 0.18->0.40, 0.16->0.41. The relabeled labels are ~15% wrong (2000 true labels
# through the same classifier: agreement 0.91); the errors are an estimation error of the obs x action weights from
# few labels (the implied action direction has mean cosine 0.65-0.75 with the goal direction at 80 labels, 0.86-0.89 at
# 2000), not a missing feature: interactions="quadratic" (agreement 0.77 at 80 labels, 0.90 at 2000), an MLP
# classifier (0.72-0.78 / 0.92-0.93) or L2 strength picked by cross-validation (0.78-0.89) do not do better; keeping only
# the most confident half of the relabeled pairs raises agreement to 0.94-0.97 but lowers success (0.29/0.32/0.40 on
# s=0/1/2 of the small pool): near-tied pairs carry the signal CPL needs.
def _few_vs_relabeled(data, n_few, seed):
    few = PreferenceDataset(data.obs, data.action, pairs=data.pairs[:n_few], label=data.label[:n_few])
    unlabeled = PreferenceDataset(data.obs, data.action, score=np.zeros(len(data), np.float32))
    clf = fit_segment_classifier(few, kind="logistic", seed=seed)
    big = relabel(clf, unlabeled, n_pairs=2000, seed=seed)
    truth = data.score[big.pairs[:, 1]] > data.score[big.pairs[:, 0]]
    kw = dict(batch_size=32, learning_rate=1e-3, policy_kwargs=dict(net_arch=[64, 64]), mode="comparison", seed=seed)
    success = {
        name: success_rate(CPL("MlpPolicy", "PointGoal-v0", d, **kw).learn(2000), n_episodes=100)
        for name, d in (("few", few), ("relabeled", big))
    }
    return {"held_out": clf.held_out_accuracy, "agreement": float(np.mean((big.label > 0.5) == truth)), **success}


def test_point_relabeled_labels_agree_with_the_teacher_and_cpl_learns(point_data):
    runs = _few_vs_relabeled(point_data, n_few=80, seed=0)  # the shared 300-episode data: fast
    assert runs["agreement"] >= 0.75  # measured 0.81
    assert runs["relabeled"] >= 0.1  # measured 0.27
    assert runs["few"] >= 0.2  # measured 0.39


@pytest.mark.slow
def test_point_cpl_on_relabeled_beats_few_labels():
    runs = _few_vs_relabeled(make_point_dataset(n_episodes=1500, seed=0), n_few=80, seed=0)
    assert runs["agreement"] >= 0.75  # measured 0.82
    assert runs["relabeled"] >= runs["few"] + 0.15  # measured 0.50 vs 0.16 (other seeds: see above)


def test_held_out_pairs_each_have_a_segment_the_fit_never_saw():
    """A split of the pairs alone put every held-out segment in training pairs too when pairs outnumber segments
    (measured: held-out accuracy 0.98, on pairs of new segments 0.76)."""
    from sb3_cpl.data.relabel import _held_out_pairs

    dense = _few_labels(seed=3, n_segments=40, n_pairs=400)  # ten pairs per segment
    val, train, n_held = _held_out_pairs(dense, 0.2, np.random.default_rng(0))
    assert val.size >= 0.2 * dense.num_pairs and train.size > 0 and 0 < n_held < 40
    seen = np.zeros(len(dense), bool)
    seen[dense.pairs[train].ravel()] = True
    assert (~seen[dense.pairs[val]]).any(axis=1).all()  # each held-out pair touches an unseen segment
    assert np.intersect1d(val, train).size == 0 and np.union1d(val, train).size == dense.num_pairs
    # segments of one episode (they overlap) go to one side together
    episodic = dense.replace(metadata={"segments": {"episode": (np.arange(40) // 4).tolist(), "start": [0] * 40}})
    val, train, _ = _held_out_pairs(episodic, 0.2, np.random.default_rng(0))
    held_episodes = set((dense.pairs[val].ravel() // 4).tolist()) - set((dense.pairs[train].ravel() // 4).tolist())
    seen = np.zeros(len(dense), bool)
    seen[dense.pairs[train].ravel()] = True
    assert held_episodes and not seen[[i for i in range(40) if i // 4 in held_episodes]].any()
    clf = fit_segment_classifier(dense, interactions=False, seed=0)
    assert clf.info["held_out_segments"] > 0 and clf.info["n_held_out"] >= 80 and clf.held_out_accuracy is not None
