"""Relabeling: a segment-level classifier fit on few labels recovers a hidden preference; CLI; CPL on the toy task."""

import numpy as np
import pytest

from sb3_cpl import CPL, DatasetError, PreferenceDataset
from sb3_cpl.cli import main
from sb3_cpl.data.formats import episode_ends
from sb3_cpl.data.relabel import fit_segment_classifier, relabel, segment_features
from tests.conftest import success_rate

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
    h5py = pytest.importorskip("h5py")
    with h5py.File(tmp_path / "traj.hdf5", "w") as f:
        for key, value in traj.items():
            f.create_dataset(key, data=value)
    argv[-1] = str(tmp_path / "traj.hdf5")
    assert main([*argv, "--pairs", "100", "--out", str(tmp_path / "h.npz"), "--soft", "--kind", "mlp"]) == 0
    assert PreferenceDataset.load(tmp_path / "h.npz").metadata["relabel"]["hard"] is False


# ------------------------------------------------------------------------------ CPL on the toy task
# 80 "human" labels (return teacher, hard) from make_point_dataset(seed=0) vs 2000 pairs relabeled from
# its 600 segments by a logistic classifier (interactions on). CPL: 2000 steps, batch 32, lr 1e-3, [64, 64],
# mode comparison, 100 evaluation episodes. Measured on 2 busy cores:
#   seed 0: held-out 0.625, relabeled labels agree with the true teacher 0.81, success few 0.36 / relabeled 0.26
#   seed 1: held-out 0.750, agreement 0.82, success few 0.32 / relabeled 0.26
# Other settings measured (seed 0): 60 labels few 0.45 / relabeled 0.23; 100 labels 0.47 / 0.41-0.47 (weight
# decay 1e-3..0.1); 200 labels 0.55 / 0.52; 80 labels at 5000 steps 0.39 / 0.28; mlp or soft labels no better;
# 2000 true labels through the same classifier (agreement 0.91): relabeled 0.70. So on this toy task, where
# CPL already learns from 80 pairs, the ~18% systematic errors of the relabeled labels cost more than the
# extra pairs give: relabeling does NOT beat the few labels. The claim is kept as a strict xfail below.
@pytest.fixture(scope="module")
def point_runs(point_data):
    n_few = 80
    few = PreferenceDataset(point_data.obs, point_data.action, pairs=point_data.pairs[:n_few], label=point_data.label[:n_few])
    unlabeled = PreferenceDataset(point_data.obs, point_data.action, score=np.zeros(len(point_data), np.float32))
    clf = fit_segment_classifier(few, kind="logistic", seed=0)
    big = relabel(clf, unlabeled, n_pairs=2000, seed=0)
    truth = point_data.score[big.pairs[:, 1]] > point_data.score[big.pairs[:, 0]]
    kw = dict(batch_size=32, learning_rate=1e-3, policy_kwargs=dict(net_arch=[64, 64]), mode="comparison", seed=0)
    success = {
        name: success_rate(CPL("MlpPolicy", "PointGoal-v0", data, **kw).learn(2000), n_episodes=100)
        for name, data in (("few", few), ("relabeled", big))
    }
    return {"agreement": float(np.mean((big.label > 0.5) == truth)), **success}


def test_point_relabeled_labels_agree_with_the_teacher_and_cpl_learns(point_runs):
    assert point_runs["agreement"] >= 0.75  # measured 0.81
    assert point_runs["relabeled"] >= 0.1  # measured 0.26
    assert point_runs["few"] >= 0.2  # measured 0.36


@pytest.mark.xfail(strict=True, reason="measured: relabeled 0.26 < few labels 0.36 on PointGoal (see the comment above)")
def test_point_cpl_on_relabeled_beats_few_labels(point_runs):
    assert point_runs["relabeled"] > point_runs["few"]
