"""P-IQL: it learns the toy task (and its advantage weighting is load-bearing), transitions, save/load, errors."""

import csv

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import configure

from sb3_cpl import SFT, PreferenceDataset
from sb3_cpl.piql import PIQL
from sb3_cpl.piql.piql import expectile_loss
from sb3_cpl.rlhf import PreferenceRewardModel
from tests.conftest import success_rate

REWARD_STEPS, STEPS = 1000, 2000  # 1000 reward-model steps, then 1000 IQL steps (CPL's test: 2000 steps)
KW = dict(
    batch_size=32,
    learning_rate=1e-3,
    reward_steps=REWARD_STEPS,
    reward_schedule="sequential",
    iql_batch_size=256,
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
    model.learn(11)  # the 10 reward-model steps, one IQL step: then every transition is relabelled
    tr = model.relabelled_transitions()
    assert tr["seg"].shape[0] == expected == int(tr["valid"].sum())
    assert tr["reward"].shape == (4, 3) and th.isfinite(tr["reward"][tr["seg"], tr["t"]]).all()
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
        (dict(reward_steps=0), r"reward_steps must be >= 1 \(or reward_fraction > 0\) unless"),
        (dict(reward_fraction=0.0), r"reward_steps must be >= 1 \(or reward_fraction > 0\) unless"),
        (dict(reward_fraction=1.5), "reward_fraction must lie in"),
        (dict(reward_schedule="alternating"), "reward_schedule must be one of"),
        (dict(expectile=1.0), "expectile"),
        (dict(beta=0.0), "beta"),
        (dict(max_weight=0.0), "max_weight"),
        (dict(tau=0.0), "tau"),
        (dict(gamma=1.5), "gamma"),
        (dict(iql_batch_size=0), "iql_batch_size must be >= 1 or None"),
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


# ---------------------------------------------------------------------- trained as the paper's code trains it
# P-IQL with its own defaults (joint schedule, reward model for the first 10% of the steps, IQL on every transition
# of 2 x 96 segments, critics and reward model as wide as the actor), a 64x64 actor and lr 1e-3 for both methods,
# 3,000 steps, 100 evaluation episodes (Intel Xeon, 2 cores shared with 4 other developers):
#   P-IQL 0.71 / 0.69 / 0.69, SFT 0.72 / 0.67 / 0.66, untrained policy 0.01 / 0.03 / 0.00 (seeds 0 / 1 / 2)
# At 1,000 steps (100 reward-model steps) P-IQL gets only 0.24 / 0.18 / 0.20 (seeds 0-2) against SFT's 0.71 / 0.70 /
# 0.66: the reward model's 10% share is too short there (with reward_fraction=0.5: 0.70 against 0.71, seed 0).
DEFAULT_RUN_STEPS = 3000
DEFAULTS_MIN_SUCCESS = 0.5  # untrained: ~0.01; SFT: ~0.7


@pytest.mark.slow
def test_piql_with_its_defaults_learns_the_toy_task_near_sft(point_data):
    kw = dict(learning_rate=1e-3, policy_kwargs=dict(net_arch=[64, 64]), seed=0)
    untrained = success_rate(PIQL("MlpPolicy", "PointGoal-v0", point_data, **kw), n_episodes=100)
    piql = PIQL("MlpPolicy", "PointGoal-v0", point_data, **kw).learn(DEFAULT_RUN_STEPS)
    sft = SFT("MlpPolicy", "PointGoal-v0", point_data, **kw).learn(DEFAULT_RUN_STEPS)
    s_piql, s_sft = success_rate(piql, n_episodes=100), success_rate(sft, n_episodes=100)
    print(f"toy task success with the defaults: P-IQL {s_piql:.2f}, SFT {s_sft:.2f}, untrained {untrained:.2f}")
    assert piql._reward_updates == DEFAULT_RUN_STEPS // 10 and piql.iql_batch_size is None
    assert s_piql >= DEFAULTS_MIN_SUCCESS and s_piql >= untrained + 0.4
    assert s_piql >= s_sft - 0.15


DEFAULTS_TINY = dict(batch_size=8, policy_kwargs=dict(net_arch=[16]), seed=0)  # P-IQL's own defaults otherwise


def test_defaults_train_reward_model_and_iql_together_from_the_first_step(point_data, monkeypatch):
    model = PIQL("MlpPolicy", "PointGoal-v0", point_data, **DEFAULTS_TINY)
    assert model.reward_schedule == "joint" and model.reward_fraction == 0.1 and model.iql_batch_size is None
    assert model.reward_steps is None and not model.reward_done
    order: list[str] = []
    for name in ("_reward_step", "_iql_step"):
        original = getattr(model, name)
        monkeypatch.setattr(model, name, lambda original=original, name=name: (order.append(name), original())[1])
    model.learn(25)
    # ceil(0.1 * 25) = 3 reward-model steps, each in the same step as an IQL step; IQL in all 25
    assert order[:6] == ["_reward_step", "_iql_step"] * 3
    assert order.count("_reward_step") == 3 and order.count("_iql_step") == 25
    assert model._reward_updates == 3 and model.reward_done
    # continuing the run to 50 steps: the reward model's share of the longer run is 5
    model.learn(25, reset_num_timesteps=False)
    assert model._reward_updates == 5 and order.count("_iql_step") == 50
    # sequential (the older two-phase recipe): reward model alone first
    seq = PIQL("MlpPolicy", "PointGoal-v0", point_data, reward_steps=4, reward_schedule="sequential", **DEFAULTS_TINY)
    calls: list[str] = []
    for name in ("_reward_step", "_iql_step"):
        original = getattr(seq, name)
        monkeypatch.setattr(seq, name, lambda original=original, name=name: (calls.append(name), original())[1])
    seq.learn(10)
    assert calls == ["_reward_step"] * 4 + ["_iql_step"] * 6


def test_iql_batch_defaults_to_every_transition_of_a_pair_batch(point_data):
    model = PIQL("MlpPolicy", "PointGoal-v0", point_data, **DEFAULTS_TINY)
    model.learn(1)
    obs, action, reward, next_obs = model._iql_batch()
    # 2 * batch_size = 16 segments of 20 steps, every step a transition (the toy data has next_obs)
    assert obs.shape == (16 * 20, 4) and action.shape == (320, 2) and reward.shape == (320,) and next_obs.shape == (320, 4)
    # s_{t+1} of step t is the next row of the same segment (or the segment's next_obs after its last step)
    tr = model.relabelled_transitions()
    row = int(th.nonzero((tr["obs"][:, 0] == obs[0]).all(-1))[0])
    th.testing.assert_close(next_obs[0], tr["obs"][row, 1])
    # the rewards of the (now frozen) reward model
    th.testing.assert_close(reward, model.reward_model.reward(obs, action).float())
    fixed = PIQL("MlpPolicy", "PointGoal-v0", point_data, iql_batch_size=32, **DEFAULTS_TINY).learn(1)
    assert fixed._iql_batch()[0].shape == (32, 4)


def test_joint_iql_reads_the_reward_model_as_it_is_now(point_data):
    model = PIQL("MlpPolicy", "PointGoal-v0", point_data, reward_steps=10**6, **DEFAULTS_TINY)
    with pytest.warns(UserWarning, match="stops short"):
        model.learn(3)
    assert not model.reward_done and "reward" not in model.relabelled_transitions()
    obs, action, reward, _ = model._iql_batch()
    th.testing.assert_close(reward, model.reward_model.reward(obs, action).float())


def test_every_network_is_as_wide_as_the_actor_by_default(point_data):
    model = PIQL("MlpPolicy", "PointGoal-v0", point_data, policy_kwargs=dict(net_arch=[24, 24]), seed=0)
    assert model.critic_net_arch == [24, 24] and model.reward_kwargs["net_arch"] == [24, 24]
    assert model.reward_model.net_arch == [24, 24]
    widths = {m.out_features for net in (model.critic, model.value_net) for m in net.modules() if isinstance(m, th.nn.Linear)}
    assert widths == {24, 1}
    given = PIQL("MlpPolicy", "PointGoal-v0", point_data, critic_net_arch=[8], reward_kwargs=dict(net_arch=[4]), seed=0)
    assert given.critic_net_arch == [8] and given.reward_model.net_arch == [4]


@pytest.mark.parametrize("schedule", ["constant", "cosine"])
def test_resume_from_checkpoint_repeats_the_uninterrupted_run(point_data, tmp_path, schedule):
    """The IQL transition batches' random stream and the cosine actor schedule survive save/load."""
    from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

    class StopAt(BaseCallback):
        def _on_step(self) -> bool:
            return self.num_timesteps < 20

    kw = {**SMALL, "reward_steps": 5, "actor_schedule": schedule}
    straight = PIQL("MlpPolicy", "PointGoal-v0", point_data, **kw).learn(40)
    ckpt = CheckpointCallback(save_freq=20, save_path=str(tmp_path), name_prefix="run")
    PIQL("MlpPolicy", "PointGoal-v0", point_data, **kw).learn(40, callback=[ckpt, StopAt()])
    resumed = PIQL.load(tmp_path / "run_20_steps.zip", env=gym.make("PointGoal-v0"))
    resumed.set_preference_data(point_data)
    resumed.learn(20, reset_num_timesteps=False)
    assert resumed.num_timesteps == 40
    for net in ("policy", "critic", "value_net"):
        a, b = getattr(straight, net).state_dict(), getattr(resumed, net).state_dict()
        for key in a:
            assert th.equal(a[key], b[key]), f"{net}.{key}"
