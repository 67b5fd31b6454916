"""Filtered BC: segment scores fitted to the labels alone (Bradley-Terry), then BC on the best-ranked fraction."""

import math

import numpy as np
import pytest

from sb3_cpl import SFT, PreferenceDataset
from sb3_cpl.data.scores import bradley_terry_scores, segment_scores, top_segments
from tests.conftest import success_rate

KW = dict(batch_size=32, learning_rate=1e-3, policy_kwargs=dict(net_arch=[64, 64]), seed=0)


def test_bradley_terry_two_segments_by_hand():
    # segment 1 wins 3 of 4 comparisons with segment 0: the likelihood 3 log s(d) + log s(-d) peaks at
    # sigmoid(d) = 3/4, d = log 3, and the zero-mean gauge puts the scores at -+ log(3) / 2
    pairs, label = np.array([[0, 1]] * 4), np.array([1.0, 1.0, 1.0, 0.0])
    s = bradley_terry_scores(pairs, label, 2, l2=0.0)
    np.testing.assert_allclose(s, [-math.log(3) / 2, math.log(3) / 2], atol=1e-9)
    # with the prior l2/2 (s0^2 + s1^2) = l2 d^2 / 4 the optimum solves 3 - 4 sigmoid(d) = l2 d / 2
    s = bradley_terry_scores(pairs, label, 2, l2=0.5)
    d = s[1] - s[0]
    assert abs(3 - 4 / (1 + math.exp(-d)) - 0.5 * d / 2) < 1e-9
    assert 0 < d < math.log(3) and abs(s.sum()) < 1e-12


def test_bradley_terry_chain_soft_labels_and_ties():
    # a tree of comparisons: each edge's difference is fitted on its own, the label's logit (0.75: log 3, 0.9: log 9)
    s = bradley_terry_scores(np.array([[0, 1], [1, 2]]), np.array([0.75, 0.9]), 3, l2=0.0)
    np.testing.assert_allclose(np.diff(s), [math.log(3), math.log(9)], atol=1e-9)
    assert abs(s.sum()) < 1e-9
    # a tie leaves two segments level; a segment in no pair keeps the prior's 0
    s = bradley_terry_scores(np.array([[0, 1]]), np.array([0.5]), 3)
    np.testing.assert_allclose(s, [0.0, 0.0, 0.0], atol=1e-12)


def test_bradley_terry_recovers_order_and_checks_input():
    true = np.arange(6, dtype=float)
    pairs = np.array([(i, j) for i in range(6) for j in range(6) if i != j] * 3)
    label = (true[pairs[:, 1]] > true[pairs[:, 0]]).astype(float)  # perfectly separable: the prior keeps it finite
    s = bradley_terry_scores(pairs, label, 6)
    assert np.all(np.isfinite(s)) and np.abs(s).max() < 100
    assert list(np.argsort(s)) == list(range(6))
    with pytest.raises(ValueError, match="outside"):
        bradley_terry_scores(np.array([[0, 5]]), np.array([1.0]), 3)
    with pytest.raises(ValueError, match="probabilities"):
        bradley_terry_scores(np.array([[0, 1]]), np.array([2.0]), 2)
    with pytest.raises(ValueError, match="l2"):
        bradley_terry_scores(np.array([[0, 1]]), np.array([1.0]), 2, l2=-1.0)


def test_top_segments_picks_exactly_the_top_fraction():
    scores = np.array([0.1, 5.0, 3.0, 5.0, -1.0, 2.0, 0.0, 4.0, 1.0, 2.5])
    assert top_segments(scores, 0.3).tolist() == [1, 3, 7]  # the tie at 5 by the lower index first
    assert top_segments(scores, 0.2).tolist() == [1, 3]
    assert top_segments(scores, 0.01).tolist() == [1]  # at least one segment
    assert sorted(top_segments(scores, 1.0).tolist()) == list(range(10))
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ValueError, match="top_fraction"):
            top_segments(scores, bad)
    # among candidates only (the segments a score says something about): the fraction is of them
    assert top_segments(scores, 0.5, candidates=[0, 4, 6, 8]).tolist() == [8, 0]  # scores 1.0, 0.1 of 0.1/-1/0/1
    assert top_segments(scores, 0.25, candidates=np.array([9, 2, 2, 5])).tolist() == [2]  # 3 distinct: round(0.75)
    for bad in ([], [10], [-1]):
        with pytest.raises(ValueError, match="candidates"):
            top_segments(scores, 0.5, candidates=bad)


def test_filtered_bc_on_few_labels_ranks_only_the_labelled_segments():
    """10 segments, 2 labelled pairs: the 6 segments in no pair keep the fit's 0, which says nothing of them; the
    top half is the best half of the 4 labelled ones (the winners), not winners plus unlabelled ones by index."""
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, size=(10, 4, 4)).astype(np.float32)  # 10 segments of 4 steps, PointGoal-v0's spaces
    action = rng.uniform(-1, 1, size=(10, 4, 2)).astype(np.float32)
    data = PreferenceDataset(obs, action, pairs=np.array([[7, 3], [9, 5]]), label=np.array([1.0, 0.0]))
    model = SFT("MlpPolicy", "PointGoal-v0", data, bc_data="top", top_fraction=0.5, batch_size=2, seed=0)
    assert sorted(model.sampler.top_idx.tolist()) == [3, 9]  # 3 beat 7, 9 beat 5


def _pairs_only(data: PreferenceDataset) -> PreferenceDataset:
    """The same data without the teacher's per-segment scores (as a human-labelled file is)."""
    arrays = {k: getattr(data, k) for k in ("obs", "action", "mask", "pairs", "label") if getattr(data, k) is not None}
    return PreferenceDataset(**arrays, metadata=data.metadata)


def test_filtered_bc_trains_on_exactly_the_best_ranked_segments(point_data):
    data = _pairs_only(point_data)
    model = SFT("MlpPolicy", "PointGoal-v0", data, bc_data="top", top_fraction=0.1, **KW)
    expected = top_segments(bradley_terry_scores(data.pairs, data.label, len(data)), 0.1)
    assert model.sampler.top_idx.tolist() == expected.tolist()
    assert len(expected) == round(0.1 * len(data))
    seg = model.sampler.sample_segments(200, "top")
    top_obs = {data.obs[i].tobytes() for i in expected}
    assert all(o.tobytes() in top_obs for o in seg.obs.numpy())
    # rank-mode data (scores only): the order of its scores
    d = point_data
    ranked = PreferenceDataset(obs=d.obs, action=d.action, score=d.score, metadata=d.metadata)
    model = SFT("MlpPolicy", "PointGoal-v0", ranked, bc_data="top", top_fraction=0.2, **KW)
    assert model.sampler.top_idx.tolist() == top_segments(point_data.score, 0.2).tolist()
    np.testing.assert_array_equal(segment_scores(ranked), point_data.score)
    with pytest.raises(ValueError, match="top_fraction"):
        SFT("MlpPolicy", "PointGoal-v0", data, bc_data="top", top_fraction=0.0, **KW)


def test_filtered_bc_from_pairs_beats_bc_on_all(point_data, tmp_path):
    data = _pairs_only(point_data)
    fbc = SFT("MlpPolicy", "PointGoal-v0", data, bc_data="top", top_fraction=0.2, val_fraction=0.2, **KW).learn(2000)
    bc = SFT("MlpPolicy", "PointGoal-v0", data, bc_data="all", **KW).learn(2000)
    s_fbc, s_bc = success_rate(fbc, n_episodes=100), success_rate(bc, n_episodes=100)
    print(f"toy task success: filtered BC {s_fbc:.2f}, BC {s_bc:.2f}")
    assert s_fbc > s_bc + 0.1
    assert np.isfinite(fbc.validation_metrics()["val/bc_loss"])
    fbc.save(tmp_path / "fbc.zip")
    loaded = SFT.load(tmp_path / "fbc.zip")
    assert loaded.bc_data == "top" and loaded.top_fraction == 0.2


def test_classifier_ranks_the_segments_no_label_reaches(point_data, tmp_path):
    """With 200 labels most of the 600 segments are in no pair: the Bradley-Terry fit leaves them at the prior's 0,
    a segment classifier fitted to the 200 pairs scores them all, and BC on its top 20% learns what BC on the
    Bradley-Terry top 20% does not (measured on seeds 0-2 of the toy: 0.74 against 0.63)."""
    from sb3_cpl.data.relabel import fit_segment_classifier

    d = _pairs_only(point_data)
    few = d.replace(pairs=d.pairs[:200], label=d.label[:200])
    in_pairs = set(few.pairs.ravel().tolist())
    by_labels = SFT("MlpPolicy", "PointGoal-v0", few, bc_data="top", **KW)
    by_clf = SFT("MlpPolicy", "PointGoal-v0", few, bc_data="top", rank_by="classifier", **KW)
    clf = fit_segment_classifier(few, seed=0)
    expected = top_segments(clf.segment_scores(few.obs, few.action, few.mask), 0.2)
    assert by_clf.sampler.top_idx.tolist() == expected.tolist()
    assert by_clf.rank_info["rank_by"] == "classifier" and 0.5 < by_clf.rank_info["held_out_accuracy"] <= 1.0
    assert len(set(expected.tolist()) - in_pairs) > 0  # it reaches segments no label touches
    assert set(by_labels.sampler.top_idx.tolist()) <= in_pairs  # the fit ranks only labelled segments above 0
    s_clf = success_rate(by_clf.learn(2000), n_episodes=100)
    s_bt = success_rate(by_labels.learn(2000), n_episodes=100)
    print(f"toy task, 200 labels: filtered BC ranked by a classifier {s_clf:.2f}, by the Bradley-Terry fit {s_bt:.2f}")
    assert s_clf > s_bt + 0.1
    by_clf.save(tmp_path / "fbc.zip")
    assert SFT.load(tmp_path / "fbc.zip").rank_by == "classifier"
    with pytest.raises(ValueError, match="rank_by must be one of"):
        SFT("MlpPolicy", "PointGoal-v0", few, bc_data="top", rank_by="teacher", **KW)
    with pytest.raises(ValueError, match="ranks the segments of bc_data='top', got bc_data='preferred'"):
        SFT("MlpPolicy", "PointGoal-v0", few, rank_by="classifier", **KW)
    with pytest.raises(ValueError, match="classifier_kwargs apply with rank_by='classifier' only"):
        SFT("MlpPolicy", "PointGoal-v0", few, bc_data="top", classifier_kwargs={"kind": "mlp"}, **KW)
