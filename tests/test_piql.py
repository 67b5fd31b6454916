"""P-IQL: it learns the toy task (and its advantage weighting is load-bearing), transitions, save/load, errors."""

import csv

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import configure

from sb3_cpl import PreferenceDataset
from sb3_cpl.piql import PIQL
from sb3_cpl.piql.piql import expectile_loss
from sb3_cpl.rlhf import PreferenceRewardModel
from tests.conftest import success_rate

REWARD_STEPS, STEPS = 1000, 2000  # 1000 reward-model steps, then 1000 IQL steps (CPL's test: 2000 steps)
KW = dict(
    batch_size=32,
    learning_rate=1e-3,
    reward_steps=REWARD_STEPS,
    reward_kwargs=dict(net_arch=[64, 64], learning_rate=1e-3),
    policy_kwargs=dict(net_arch=[64, 64]),
    critic_net_arch=[64, 64],
    seed=0,
)
SMALL = {**KW, "reward_steps": 10, "iql_batch_size": 32, "policy_kwargs": dict(net_arch=[16]), "critic_net_arch": [16]}

# Measured with KW (100 evaluation episodes, 2 busy cores, ~10 s a run): success 0.81 (seed 0), 0.87 (seed 1),
# 0.96 (seed 2); with beta=100 (weights ~1: BC on all the data) 0.15. CPL gets ~0.8 with the same budget.
PIQL_MIN_SUCCESS = 0.65
BC_LIKE_MAX_SUCCESS = 0.4


def test_piql_learns_the_toy_task_and_the_advantage_weights_matter(point_data):
    piql = PIQL("MlpPolicy", "PointGoal-v0", point_data, **KW).learn(STEPS)
    bc_like = PIQL("MlpPolicy", "PointGoal-v0", point_data, **{**KW, "beta": 100.0}).learn(STEPS)
    s_piql, s_bc = success_rate(piql, n_episodes=100), success_rate(bc_like, n_episodes=100)
    print(f"toy task success: P-IQL {s_piql:.2f}, P-IQL with beta=100 (~BC) {s_bc:.2f}")
    assert piql.reward_done and piql._reward_updates == REWARD_STEPS
    assert s_piql >= PIQL_MIN_SUCCESS
    assert s_bc <= BC_LIKE_MAX_SUCCESS


def test_expectile_loss_by_hand():
    diff = th.tensor([1.0, -2.0, 0.5])
    # |0.7 - 0| * 1 + |0.7 - 1| * 4 + 0.7 * 0.25, averaged
    assert expectile_loss(diff, 0.7).item() == pytest.approx((0.7 + 0.3 * 4 + 0.7 * 0.25) / 3)
    assert expectile_loss(diff, 0.5).item() == pytest.approx(0.5 * (1 + 4 + 0.25) / 3)


def _tiny_data(next_obs: bool, mask: bool) -> PreferenceDataset:
    n, length = 4, 3
    obs = np.arange(n * length * 4, dtype=np.float32).reshape(n, length, 4) / 100.0
    act = np.zeros((n, length, 2), np.float32)
    m = np.ones((n, length), bool)
    if mask:
        m[0, 2] = False  # segment 0 has 2 real steps
    nxt = np.full((n, 4), 9.0, np.float32) if next_obs else None
    return PreferenceDataset(
        obs, act, pairs=np.array([[0, 1], [2, 3]]), label=np.array([1.0, 0.0], np.float32), mask=m, next_obs=nxt
    )


@pytest.mark.parametrize(
    ("next_obs", "mask", "expected"), [(True, False, 12), (False, False, 8), (True, True, 11), (False, True, 7)]
)
def test_transitions_use_next_obs_and_the_mask(next_obs, mask, expected):
    data = _tiny_data(next_obs, mask)
    model = PIQL("MlpPolicy", "PointGoal-v0", data, **{**SMALL, "batch_size": 2})
    tr = model.relabelled_transitions()
    assert tr["seg"].shape[0] == expected == tr["reward"].shape[0]
    seg, t = tr["seg"], tr["t"]
    nxt = tr["obs"][seg, t + 1].numpy()
    lengths = np.where(seg.numpy() == 0, 2 if mask else 3, 3)
    is_last = t.numpy() == lengths - 1
    if next_obs:
        np.testing.assert_array_equal(nxt[is_last], 9.0)  # after a segment's last real step: next_obs
    else:
        assert not is_last.any()  # without next_obs the last step of each segment is dropped
    inner = ~is_last
    np.testing.assert_array_equal(nxt[inner], data.obs[seg.numpy()[inner], t.numpy()[inner] + 1])


def test_training_logs_the_reward_and_iql_metrics(point_data, tmp_path):
    model = PIQL("MlpPolicy", "PointGoal-v0", point_data, val_fraction=0.2, **{**SMALL, "reward_steps": 20})
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(40, log_interval=20)
    with open(tmp_path / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["train/phase"] for r in rows] == ["reward", "iql"]
    for key in ("train/reward_loss", "train/reward_accuracy", "val/reward_accuracy", "val/reward_loss"):
        assert rows[0][key] != "", key
    for key in ("train/q_loss", "train/v_loss", "train/actor_loss", "train/q_mean", "train/v_mean", "train/adv_mean"):
        assert rows[1][key] != "", key
    assert 0.0 <= float(rows[1]["val/reward_accuracy"]) <= 1.0
    lr = float(rows[1]["train/actor_learning_rate"])
    assert 0.0 < lr < 0.01 * KW["learning_rate"]  # cosine schedule over the IQL steps: ~0 at the last one


def test_save_load_restores_every_network(point_data, tmp_path):
    model = PIQL("MlpPolicy", "PointGoal-v0", point_data, **{**SMALL, "policy_kwargs": dict(net_arch=[16], dropout=0.25)})
    model.learn(30)
    model.save(tmp_path / "piql")
    obs = np.random.default_rng(0).uniform(-1, 1, (64, 4)).astype(np.float32)
    before, _ = model.predict(obs, deterministic=True)
    loaded = PIQL.load(tmp_path / "piql.zip")
    after, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(before, after)
    for name in ("policy", "critic", "critic_target", "value_net"):
        a, b = getattr(model, name).state_dict(), getattr(loaded, name).state_dict()
        assert all(th.equal(a[k], b[k]) for k in a), name
    act = point_data.action[:5, 0]
    np.testing.assert_array_equal(model.reward_model.predict(obs[:5], act), loaded.reward_model.predict(obs[:5], act))
    assert loaded.pref_data is None and loaded.reward_done and loaded.beta == model.beta
    with pytest.raises(ValueError, match="no preference data"):
        loaded.learn(1)
    loaded.set_preference_data(point_data)
    loaded.learn(5, reset_num_timesteps=False)
    assert loaded.num_timesteps == 35


def test_starts_from_a_fitted_reward_model(point_data, tmp_path):
    env = gym.make("PointGoal-v0")
    rm = PreferenceRewardModel(env.observation_space, env.action_space, net_arch=[16], seed=0)
    rm.fit(point_data, 20, val_fraction=0.0)
    rm.save(tmp_path / "rm")
    model = PIQL(
        "MlpPolicy", "PointGoal-v0", point_data, **{**SMALL, "reward_steps": 0, "reward_model": str(tmp_path / "rm.zip")}
    )
    assert model.reward_done and model.reward_kwargs["net_arch"] == [16]
    obs, act = point_data.obs[:8, 0], point_data.action[:8, 0]
    np.testing.assert_array_equal(model.reward_model.predict(obs, act), rm.predict(obs, act))
    model.learn(3)


def test_same_seed_same_weights(point_data):
    a = PIQL("MlpPolicy", "PointGoal-v0", point_data, **SMALL).learn(25)
    b = PIQL("MlpPolicy", "PointGoal-v0", point_data, **SMALL).learn(25)
    for (k, va), (_, vb) in zip(a.policy.state_dict().items(), b.policy.state_dict().items()):
        assert th.equal(va, vb), k


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(reward_steps=-1), "reward_steps"),
        (dict(reward_steps=0), "reward_steps must be >= 1 unless"),
        (dict(expectile=1.0), "expectile"),
        (dict(beta=0.0), "beta"),
        (dict(max_weight=0.0), "max_weight"),
        (dict(tau=0.0), "tau"),
        (dict(gamma=1.5), "gamma"),
        (dict(iql_batch_size=0), "iql_batch_size"),
        (dict(actor_schedule="linear"), "actor_schedule"),
        (dict(reward_normalization="minmax"), "reward_normalization"),
        (dict(n_critics=0), "n_critics"),
        (dict(reward_kwargs=dict(hidden=[3])), "unknown reward_kwargs"),
        (dict(reward_kwargs=dict(n_ensemble=0)), "n_ensemble"),
        (dict(batch_size=5000), "batch_size=5000"),
    ],
)
def test_bad_hyperparameters(point_data, kwargs, match):
    with pytest.raises(ValueError, match=match):
        PIQL("MlpPolicy", "PointGoal-v0", point_data, **kwargs)
