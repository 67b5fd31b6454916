"""The Preference Transformer reward model: preference attention by hand, causality, save/load, learning."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_cpl.reward.model import PreferenceRewardModel, reward_model_options
from sb3_cpl.reward.transformer import PreferenceAttention, PreferenceTransformerRewardModel

SMALL = dict(embed_dim=16, attn_dim=8, n_heads=2, seed=0)


def _hand_layer() -> PreferenceAttention:
    """attn_dim 1 and no biases: q_t = x_t[0], k_t = x_t[1], r_t = x_t[0] + x_t[1]."""
    layer = PreferenceAttention(embed_dim=2, attn_dim=1)
    with th.no_grad():
        layer.proj.weight.copy_(th.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]))
        layer.proj.bias.zero_()
    return layer


def test_preference_attention_by_hand():
    x = th.tensor([[[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]])  # q = (1, 0, 1), k = (0, 1, 1), r = (1, 1, 2)
    with th.no_grad():
        score, r, w = _hand_layer()(x, th.ones(1, 3, dtype=th.bool))
    e = math.e
    # logits q_i k_t: rows i=0 and i=2 are (0, 1, 1) -> (1, e, e) / (1 + 2e); row i=1 is (0, 0, 0) -> 1/3 each
    row = np.array([1.0, e, e]) / (1 + 2 * e)
    w_hand = (2 * row + np.full(3, 1 / 3)) / 3
    np.testing.assert_allclose(r[0].numpy(), [1.0, 1.0, 2.0], rtol=1e-6)
    np.testing.assert_allclose(w[0].numpy(), w_hand, rtol=1e-6)
    assert w[0].sum().item() == pytest.approx(1.0)
    assert score.item() == pytest.approx(float(w_hand @ [1.0, 1.0, 2.0]), rel=1e-6)
    # the same score is the mean over the queries of z_i = sum_t A_it r_t (the paper's form)
    z = [row @ [1, 1, 2], np.full(3, 1 / 3) @ [1, 1, 2], row @ [1, 1, 2]]
    assert score.item() == pytest.approx(float(np.mean(z)), rel=1e-6)


def test_preference_attention_leaves_out_padded_steps():
    x = th.tensor([[[1.0, 0.0], [0.0, 1.0], [50.0, 50.0]]])  # the last step is padding: its huge r must not count
    with th.no_grad():
        score, _, w = _hand_layer()(x, th.tensor([[True, True, False]]))
    e = math.e
    row0, row1 = np.array([1.0, e]) / (1 + e), np.array([0.5, 0.5])  # keys 0, 1 only; queries 0, 1 averaged
    w_hand = (row0 + row1) / 2
    np.testing.assert_allclose(w[0].numpy(), [*w_hand, 0.0], rtol=1e-6, atol=1e-7)
    assert score.item() == pytest.approx(float(w_hand @ [1.0, 1.0]), rel=1e-6)


@pytest.fixture(scope="module")
def spaces():
    env = gym.make("PointGoal-v0")
    return env.observation_space, env.action_space


def test_rewards_are_causal_and_weights_sum_to_one(spaces):
    rm = PreferenceTransformerRewardModel(*spaces, **SMALL)
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (2, 6, 4)).astype(np.float32)
    act = rng.uniform(-1, 1, (2, 6, 2)).astype(np.float32)
    r, w = rm.predict_segments(obs, act)
    later = obs.copy()
    later[:, 4:] += 1.0  # change steps 4 and 5 only
    r2, w2 = rm.predict_segments(later, act)
    np.testing.assert_allclose(r2[:, :4], r[:, :4], rtol=1e-5, atol=1e-6)  # r_t reads steps <= t only
    assert not np.allclose(r2[:, 4:], r[:, 4:])
    assert not np.allclose(w2[:, :4], w[:, :4])  # the weights are bidirectional
    np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=1e-5)
    # step_rewards (P-IQL's relabelling) gives the same r_t as the whole segments
    seg, t = th.tensor([1, 0, 1]), th.tensor([5, 2, 0])
    with th.no_grad():
        rm.net.eval()
        got = rm.step_rewards(th.as_tensor(obs), th.as_tensor(act), th.ones(2, 6, dtype=th.bool), seg, t)
    np.testing.assert_allclose(got.numpy(), r[[1, 0, 1], [5, 2, 0]], rtol=1e-5)
    with pytest.raises(TypeError, match="non-Markovian"):
        rm.predict(obs[:, 0], act[:, 0])


def test_a_model_fit_on_crops_reads_each_reward_from_the_window_ending_at_its_step(spaces):
    """With crops of k steps only timestep embeddings 0..k-1 are trained: r_t for t >= k is the last position of the
    window t-k+1..t (PT's label_mode=last), never an untrained embedding (before: one pass over the whole segment)."""
    k = 3
    rm = PreferenceTransformerRewardModel(*spaces, **SMALL, segment_length=k)
    rng = np.random.default_rng(1)
    obs = rng.uniform(-1, 1, (2, 7, 4)).astype(np.float32)
    act = rng.uniform(-1, 1, (2, 7, 2)).astype(np.float32)
    r, _ = rm.predict_segments(obs, act)
    rm.net.eval()
    with th.no_grad():
        o, a, m = th.as_tensor(obs), th.as_tensor(act), th.ones(2, 7, dtype=th.bool)
        first = rm.net(o[:, :k], a[:, :k], m[:, :k])[1].numpy()
        np.testing.assert_allclose(r[:, :k], first, rtol=1e-5, atol=1e-6)
        for t in range(k, 7):
            window = rm.net(o[:, t - k + 1 : t + 1], a[:, t - k + 1 : t + 1], m[:, :k])[1][:, -1].numpy()
            np.testing.assert_allclose(r[:, t], window, rtol=1e-5, atol=1e-6)
        # so no reward depends on an embedding row that crops never train
        rm.net.transformer.time_embed.weight[k:] += 5.0
        r_untrained_changed, _ = rm.predict_segments(obs, act)
        np.testing.assert_allclose(r_untrained_changed, r, rtol=1e-5, atol=1e-6)
        seg, t = th.tensor([0, 1, 1]), th.tensor([6, 4, 1])
        got = rm.step_rewards(o, a, m, seg, t)
    np.testing.assert_allclose(got.numpy(), r[[0, 1, 1], [6, 4, 1]], rtol=1e-5, atol=1e-6)


def test_save_load_round_trip(spaces, point_data, tmp_path):
    rm = PreferenceTransformerRewardModel(*spaces, **SMALL, dropout=0.1, batch_size=8)
    rm.fit(point_data, 3, val_fraction=0.0)
    path = rm.save(tmp_path / "pt_rm")
    loaded = PreferenceTransformerRewardModel.load(path)
    assert loaded.config() == rm.config() and loaded.n_updates == 3
    a, b = rm.net.state_dict(), loaded.net.state_dict()
    assert a.keys() == b.keys() and all(th.equal(a[k], b[k]) for k in a)
    r, w = rm.predict_segments(point_data.obs[:10], point_data.action[:10])
    r2, w2 = loaded.predict_segments(point_data.obs[:10], point_data.action[:10])
    np.testing.assert_array_equal(r, r2)
    np.testing.assert_array_equal(w, w2)
    with pytest.raises(ValueError, match="a PreferenceTransformerRewardModel file, not a PreferenceRewardModel"):
        PreferenceRewardModel.load(path)
    kwargs, fitted = reward_model_options(None, path, model_class=PreferenceTransformerRewardModel)
    assert fitted is not None and kwargs["embed_dim"] == 16
    with pytest.raises(ValueError, match="unknown reward_kwargs \\['net_arch'\\]"):
        reward_model_options({"net_arch": [8]}, model_class=PreferenceTransformerRewardModel)


def test_bad_arguments(spaces):
    with pytest.raises(ValueError, match="n_heads=3 must divide embed_dim=16"):
        PreferenceTransformerRewardModel(*spaces, embed_dim=16, n_heads=3)
    with pytest.raises(ValueError, match="dropout"):
        PreferenceTransformerRewardModel(*spaces, dropout=1.0)
    rm = PreferenceTransformerRewardModel(*spaces, **SMALL, max_length=4)
    with pytest.raises(ValueError, match="longer than the model's max_length=4"):
        rm.predict_segments(np.zeros((1, 5, 4), np.float32), np.zeros((1, 5, 2), np.float32))


# Measured (300 steps, 2 busy cores, ~20 s): accuracy over the data's comparisons: untrained 0.50, trained 0.71,
# trained on flipped labels 0.26.
STEPS, MIN_ACCURACY, FLIPPED_MAX_ACCURACY = 300, 0.65, 0.38


def test_learns_the_toy_preferences_and_flipped_labels_fail(spaces, point_data):
    kw = dict(**SMALL, dropout=0.0, batch_size=32, learning_rate=1e-3)
    rm = PreferenceTransformerRewardModel(*spaces, **kw)
    before = rm.evaluate(point_data)["reward_accuracy"]
    rm.fit(point_data, STEPS, val_fraction=0.0)
    flipped = PreferenceTransformerRewardModel(*spaces, **kw)
    flipped.fit(point_data.replace(label=1.0 - point_data.label), STEPS, val_fraction=0.0)
    acc, acc_flipped = rm.evaluate(point_data)["reward_accuracy"], flipped.evaluate(point_data)["reward_accuracy"]
    print(f"PT reward model accuracy: untrained {before:.2f}, trained {acc:.2f}, on flipped labels {acc_flipped:.2f}")
    assert acc >= MIN_ACCURACY
    assert acc_flipped <= FLIPPED_MAX_ACCURACY
