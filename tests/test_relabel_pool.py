"""Relabeling the pool: a few labelled pairs teach a segment classifier that labels every segment's pairs (the CPL
paper's recipe for few human labels), in the offline path (``CPL(relabel=...)``)."""

import numpy as np
import pytest
import torch as th

from sb3_cpl import CPL
from sb3_cpl.data.relabel import SegmentClassifier, relabel_pool, segment_features
from tests.conftest import success_rate


def test_the_classifier_s_pool_scores_by_hand():
    # two segments of two steps, obs 1-d, action 1-d, no products: features = sums = (obs, action) per segment;
    # standardised with mean (2, 0.5) and std (1, 0.5); a linear score r = 2 * z_obs - 1 * z_action
    obs = np.array([[[1.0], [2.0]], [[0.0], [1.0]]], np.float32)  # sums 3, 1
    action = np.array([[[0.5], [0.5]], [[0.0], [0.0]]], np.float32)  # sums 1, 0
    net = th.nn.Linear(2, 1, bias=False)
    with th.no_grad():
        net.weight.copy_(th.tensor([[2.0, -1.0]]))
    clf = SegmentClassifier("logistic", "sum", False, net, np.array([2.0, 0.5], np.float32), np.array([1.0, 0.5], np.float32))
    np.testing.assert_allclose(segment_features(obs, action), [[3.0, 1.0], [1.0, 0.0]])
    # segment 0: z = (1, 1) -> r = 2 - 1 = 1; segment 1: z = (-1, -1) -> r = -2 + 1 = -1
    np.testing.assert_allclose(clf.segment_scores(obs, action), [1.0, -1.0], atol=1e-6)


def test_relabel_pool_keeps_the_person_s_pairs_and_the_confident_ones(point_data):
    few = point_data.replace(pairs=point_data.pairs[:200], label=point_data.label[:200])
    out, info = relabel_pool(few, n_pairs=3000, min_confidence=0.7, seed=0)
    np.testing.assert_array_equal(out.pairs[:200], few.pairs)  # the person's pairs first, unchanged
    np.testing.assert_array_equal(out.label[:200], few.label)
    assert info["n_labelled"] == 200 and info["n_drawn"] == 3000 and 0 < info["n_kept"] < 3000
    assert out.num_pairs == 200 + info["n_kept"] and 0.5 < info["held_out_accuracy"] <= 1.0
    new = out.pairs[200:]
    assert (new[:, 0] != new[:, 1]).all() and set(np.unique(out.label[200:])) <= {0.0, 1.0}
    # the relabelled pairs agree with the hidden teacher (the toy's return scores) far above chance
    s = point_data.score
    strict = s[new[:, 1]] != s[new[:, 0]]
    agree = np.mean(((s[new[:, 1]] > s[new[:, 0]]).astype(float) == out.label[200:])[strict])
    assert agree > 0.8
    lower, _ = relabel_pool(few, n_pairs=3000, min_confidence=0.5, seed=0)
    assert lower.num_pairs == 3200  # at 0.5 every drawn pair is kept
    with pytest.raises(ValueError, match="min_confidence"):
        relabel_pool(few, min_confidence=1.0)


def test_cpl_with_few_labels_learns_more_with_the_pool_relabelled(point_data):
    few = point_data.replace(pairs=point_data.pairs[:100], label=point_data.label[:100], score=None)
    kw = dict(batch_size=32, learning_rate=1e-3, policy_kwargs=dict(net_arch=[64, 64]), seed=0)
    plain = CPL("MlpPolicy", "PointGoal-v0", few, **kw).learn(1500)
    relabelled = CPL("MlpPolicy", "PointGoal-v0", few, relabel={"seed": 0}, **kw).learn(1500)
    assert relabelled.relabel_info["n_labelled"] == 100 and relabelled.sampler.dataset.num_pairs > 500
    s_plain, s_relabel = success_rate(plain, n_episodes=100), success_rate(relabelled, n_episodes=100)
    print(f"toy, 100 labels: CPL {s_plain:.2f}, CPL + relabel {s_relabel:.2f}")
    assert s_relabel > s_plain + 0.1
    with pytest.raises(ValueError, match="unknown keys \\['n_pair'\\]"):
        CPL("MlpPolicy", "PointGoal-v0", few, relabel={"n_pair": 5}, **kw)
