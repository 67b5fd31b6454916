"""Batch sampling: the three modes, crops within real steps, BC segments, action scaling."""

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_cpl import DatasetError, PreferenceDataset
from sb3_cpl.common.step import PreferenceSampler, label_from_scores


def _data(n=20, length=6, with_pairs=True):
    # segment i has obs[..., 0] == i and obs[..., 1] == t, so batches can be traced back exactly
    obs = np.zeros((n, length, 2), np.float32)
    obs[..., 0] = np.arange(n)[:, None]
    obs[..., 1] = np.arange(length)[None, :]
    action = np.broadcast_to((np.arange(n, dtype=np.float32) / n)[:, None, None], (n, length, 1)).copy()
    score = np.arange(n, dtype=np.float32) % 7  # ties exist
    kw = {}
    if with_pairs:
        kw = dict(pairs=np.stack([np.arange(0, n, 2), np.arange(1, n, 2)], 1), label=np.tile([1.0, 0.0], n // 4))
    return PreferenceDataset(obs, action, score=score, **kw)


def test_comparison_batches_match_the_stored_pairs():
    data = _data()
    s = PreferenceSampler(data, batch_size=5, mode="comparison", seed=0)
    b = s.sample()
    assert b.obs.shape == (10, 6, 2) and b.pairs.tolist() == [[i, i + 5] for i in range(5)]
    seg_ids = b.obs[:, 0, 0].long()
    first, second = seg_ids[b.pairs[:, 0]], seg_ids[b.pairs[:, 1]]
    assert (second == first + 1).all() and (first % 2 == 0).all()
    expected = th.tensor(data.label)[first // 2]
    assert th.equal(b.label, expected)


def test_rank_batches_are_labelled_by_score():
    data = _data()
    s = PreferenceSampler(data, batch_size=8, mode="rank", seed=0)
    b = s.sample()
    seg = b.obs[:, 0, 0].long()
    sc = th.tensor(data.score)
    np.testing.assert_array_equal(b.label, label_from_scores(sc[seg[b.pairs[:, 0]]], sc[seg[b.pairs[:, 1]]]))
    assert label_from_scores(th.tensor([1.0, 2.0, 3.0]), th.tensor([2.0, 2.0, 1.0])).tolist() == [1.0, 0.5, 0.0]


def test_rank_batches_never_pair_a_segment_with_itself():
    data = _data()  # 20 segments; obs[:, 0, 0] is the segment's index
    s = PreferenceSampler(data, batch_size=10, mode="rank", seed=0)
    seen = set()
    for _ in range(200):
        b = s.sample()
        seg = b.obs[:, 0, 0].long()
        first, second = seg[b.pairs[:, 0]], seg[b.pairs[:, 1]]
        assert (first != second).all()  # with replacement, ~1 pair in 20 compared a segment with itself
        seen |= {(int(a), int(c)) for a, c in zip(first, second)}
    assert len({a for a, _ in seen} | {c for _, c in seen}) == 20 and len(seen) > 300  # every segment, many pairs


def test_score_batches_hold_every_pair():
    data = _data()
    s = PreferenceSampler(data, batch_size=6, mode="score", seed=0)
    b = s.sample()
    assert b.obs.shape[0] == 6 and b.pairs.shape == (15, 2)
    assert len(set(b.obs[:, 0, 0].tolist())) == 6  # distinct segments
    assert (b.pairs[:, 0] < b.pairs[:, 1]).all()


def test_crops_are_windows_inside_the_real_steps():
    data = _data()
    data.mask = np.ones((20, 6), bool)
    data.mask[:, 4:] = False  # 4 real steps
    s = PreferenceSampler(data, batch_size=10, mode="comparison", segment_length=3, seed=0)
    starts = set()
    for _ in range(20):
        b = s.sample()
        t = b.obs[..., 1]
        assert (t[:, 1:] - t[:, :-1] == 1).all()  # consecutive steps
        assert (b.obs[..., 0] == b.obs[:, :1, 0]).all()  # one segment each
        assert b.mask.all() and (t <= 3).all()
        starts |= set(t[:, 0].long().tolist())
    assert starts == {0, 1}


def test_bc_segments_preferred_are_winners():
    data = _data()
    s = PreferenceSampler(data, batch_size=4, mode="comparison", seed=0)
    seg = s.sample_segments(200, "preferred").obs[:, 0, 0].long()
    # pair k = (2k, 2k+1) with label 1 for even k (second wins) and 0 for odd k (first wins)
    k = seg // 2
    expected = th.where(k % 2 == 0, 2 * k + 1, 2 * k)
    assert th.equal(seg, expected)
    ranked = PreferenceSampler(data, batch_size=4, mode="rank", seed=0)
    winners = ranked.sample_segments(4000, "preferred").obs[:, 0, 0].long()
    everyone = ranked.sample_segments(4000, "all").obs[:, 0, 0].long()
    sc = th.tensor(data.score)
    # hand-computed: E[max of two different segments' scores] - E[score] = 4.011 - 2.85 = 1.16 (std of this
    # 4000-sample estimate ~0.04); BC on all segments would give 0
    assert sc[winners].float().mean() > sc[everyone].float().mean() + 1.0


def test_box_actions_are_rescaled_to_unit_range():
    data = _data()
    s = PreferenceSampler(data, batch_size=2, action_space=spaces.Box(0.0, 2.0, (1,)), seed=0)
    np.testing.assert_allclose(s.action.numpy(), data.action - 1.0, atol=1e-6)


def test_same_seed_same_batches():
    a = PreferenceSampler(_data(), batch_size=4, mode="rank", seed=3)
    b = PreferenceSampler(_data(), batch_size=4, mode="rank", seed=3)
    for _ in range(3):
        x, y = a.sample(), b.sample()
        assert th.equal(x.obs, y.obs) and th.equal(x.label, y.label)


def test_evaluation_batches_cover_fixed_pairs():
    data = _data()
    s = PreferenceSampler(data, batch_size=4, mode="comparison", seed=0)
    batches = list(s.evaluation_batches(chunk=4))
    assert sum(b.pairs.shape[0] for b in batches) == 10
    r1 = [b.label for b in PreferenceSampler(data, 4, mode="rank", seed=0).evaluation_batches()]
    r2 = [b.label for b in PreferenceSampler(data, 4, mode="rank", seed=9).evaluation_batches()]
    assert all(th.equal(x, y) for x, y in zip(r1, r2))


def test_bad_sampler_arguments():
    data = _data()
    with pytest.raises(ValueError, match="batch_size=11 must lie in \\[1, 10\\]"):
        PreferenceSampler(data, batch_size=11, mode="comparison")
    with pytest.raises(ValueError, match="mode must be one of"):
        PreferenceSampler(data, batch_size=2, mode="pairs")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="segment_length=7"):
        PreferenceSampler(data, batch_size=2, segment_length=7)
    with pytest.raises(DatasetError, match="needs 'pairs'"):
        PreferenceSampler(_data(with_pairs=False), batch_size=2, mode="comparison")
    no_score = PreferenceDataset(data.obs, data.action, pairs=data.pairs, label=data.label)
    with pytest.raises(DatasetError, match="needs a per-segment 'score'"):
        PreferenceSampler(no_score, batch_size=2, mode="rank")
    with pytest.raises(ValueError, match="bc_data"):
        PreferenceSampler(data, batch_size=2).sample_segments(3, "best")  # type: ignore[arg-type]
