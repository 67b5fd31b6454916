"""The reward model, the learned-reward VecEnv wrapper and PPO-RLHF: accuracy, exact rewards, learning, save/load."""

import copy
import csv
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_cpl import PreferenceDataset
from sb3_cpl.rlhf import PPORLHF, LearnedRewardVecEnv, PreferenceRewardModel
from sb3_cpl.rlhf.policies import RLHFActorCriticPolicy
from tests.conftest import success_rate, zip_with_padding

ENV = gym.make("PointGoal-v0")
RM_KW = dict(net_arch=[64, 64], learning_rate=1e-3, batch_size=32, seed=0)

# Measured (seed 0, 1000 steps, 20% of the segments held out): held-out accuracy 0.84-0.87 over the last
# checkpoints (chance: 0.5); correlation of r_hat with the true per-step reward 0.88.
RM_MIN_HELD_OUT_ACCURACY = 0.75

# PPO-RLHF on the toy task with PPO_KW + 20,480 online transitions, 100 evaluation episodes (~20 s), with the KL
# penalty on the sampled action (session 22): success 0.75 / 0.68 / 0.82 (seeds 0 / 1 / 2) from a BC start of
# 0.06 / 0.05 / 0.03 (the clipped-action penalty before: 0.62 / 0.73 / 0.74).
# beta_kl=2 (the paper's best on Meta-World) keeps this policy near BC here (0.14; 1.0 gives 0.32): the
# per-step log-ratio of two Gaussians with std 0.37 is large next to a reward bounded in [-1, 1].
PPO_KW = dict(
    beta_kl=0.5,
    reward_steps=1000,
    bc_steps=1000,
    reward_kwargs=dict(net_arch=[64, 64], learning_rate=1e-3, batch_size=32),
    policy_kwargs=dict(net_arch=[64, 64]),
    learning_rate=1e-3,
    gamma=0.95,
    n_steps=256,
    batch_size=64,
    seed=0,
)
PPO_STEPS = 20_000
PPO_MIN_SUCCESS = 0.45
PPO_MIN_GAIN_OVER_BC = 0.3
SMALL = dict(
    reward_steps=10,
    bc_steps=10,
    reward_kwargs=dict(net_arch=[16]),
    policy_kwargs=dict(net_arch=[16]),
    n_steps=32,
    batch_size=32,
    seed=0,
)


# ---------------------------------------------------------------------- reward model
def test_reward_model_ranks_held_out_pairs(point_data):
    train, held_out = point_data.split(0.2, seed=1)
    rm = PreferenceRewardModel(ENV.observation_space, ENV.action_space, **RM_KW)
    metrics = rm.fit(train, 1000, val_fraction=0.0)
    acc = rm.evaluate(held_out)["reward_accuracy"]
    print(f"reward model: train accuracy {metrics['train/reward_accuracy']:.2f}, held-out {acc:.2f}")
    assert acc >= RM_MIN_HELD_OUT_ACCURACY
    untrained = PreferenceRewardModel(ENV.observation_space, ENV.action_space, **RM_KW).evaluate(held_out)
    assert acc - untrained["reward_accuracy"] >= 0.15


def test_reward_model_fit_reports_validation_and_ensembles(point_data):
    rm = PreferenceRewardModel(ENV.observation_space, ENV.action_space, net_arch=[16], n_ensemble=3, seed=0)
    metrics = rm.fit(point_data, 20, val_fraction=0.2, log_interval=10)
    assert set(metrics) == {"train/reward_loss", "train/reward_accuracy", "val/reward_loss", "val/reward_accuracy"}
    obs, act = point_data.obs[:7, 0], point_data.action[:7, 0]
    members = rm.predict(obs, act, reduce=False)
    assert members.shape == (3, 7) and not np.allclose(members[0], members[1])
    np.testing.assert_allclose(rm.predict(obs, act), members.mean(axis=0), rtol=1e-5, atol=1e-6)
    assert rm.predict(obs[0], act[0]).shape == ()
    # the mask: padded steps add nothing to a segment's return
    batch = next(iter_eval_batch(rm, point_data))
    ret = rm.segment_returns(batch)
    masked = batch._replace(mask=th.zeros_like(batch.mask))
    assert th.all(rm.segment_returns(masked) == 0) and ret.shape[0] == 3


def iter_eval_batch(rm, data):
    from sb3_cpl.common.step import PreferenceSampler

    return PreferenceSampler(data, 4, action_space=rm.action_space).evaluation_batches(max_pairs=4)


def test_reward_model_save_load_is_pickle_free(point_data, tmp_path):
    rm = PreferenceRewardModel(ENV.observation_space, ENV.action_space, net_arch=[16, 8], n_ensemble=2, seed=3)
    rm.fit(point_data, 5, val_fraction=0.0)
    path = rm.save(tmp_path / "rm")
    assert path.endswith("rm.zip")
    with zipfile.ZipFile(path) as zf:
        assert sorted(zf.namelist()) == ["config.json", "optimizer.pth", "state_dict.pth"]
    loaded = PreferenceRewardModel.load(path)
    obs, act = point_data.obs[:16, 0], point_data.action[:16, 0]
    np.testing.assert_array_equal(rm.predict(obs, act), loaded.predict(obs, act))
    assert loaded.config() == rm.config() and loaded.n_updates == 5
    (tmp_path / "bad.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a reward-model file"):
        PreferenceRewardModel.load(tmp_path / "bad.zip")
    with pytest.raises(FileNotFoundError):
        PreferenceRewardModel.load(tmp_path / "missing.zip")


def test_reward_model_load_refuses_members_that_inflate_past_the_limit(tmp_path, monkeypatch):
    rm = PreferenceRewardModel(ENV.observation_space, ENV.action_space, net_arch=[8], seed=0)
    path = rm.save(tmp_path / "rm")
    zip_with_padding(path, tmp_path / "bomb.zip", "padding.bin", 3_000_000)
    assert (tmp_path / "bomb.zip").stat().st_size < 100_000
    monkeypatch.setenv("SB3_CPL_MAX_ARRAY_BYTES", "2000000")
    with pytest.raises(ValueError, match=r"bomb\.zip: member 'padding\.bin' inflates to 3,000,000 bytes .*above the limit"):
        PreferenceRewardModel.load(tmp_path / "bomb.zip")
    assert PreferenceRewardModel.load(path).config() == rm.config()  # the file itself is under the limit


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(n_ensemble=0), "n_ensemble"),
        (dict(activation_fn="swish"), "activation_fn"),
        (dict(learning_rate=0.0), "learning_rate"),
        (dict(batch_size=0), "batch_size"),
        (dict(mode="pairs"), "mode"),
        (dict(net_arch=[0]), "net_arch"),
    ],
)
def test_reward_model_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PreferenceRewardModel(ENV.observation_space, ENV.action_space, **kwargs)


def test_reward_model_bad_inputs(point_data):
    rm = PreferenceRewardModel(ENV.observation_space, ENV.action_space, net_arch=[8])
    with pytest.raises(ValueError, match="obs must have shape"):
        rm.predict(np.zeros((3, 5), np.float32), np.zeros((3, 2), np.float32))
    with pytest.raises(ValueError, match="different batch sizes"):
        rm.predict(np.zeros((3, 4), np.float32), np.zeros((2, 2), np.float32))
    with pytest.raises(ValueError, match="val_fraction"):
        rm.fit(point_data, 1, val_fraction=1.0)
    with pytest.raises(ValueError, match="steps"):
        rm.fit(point_data, -1)


# ---------------------------------------------------------------------- the wrapper
def _policy(seed: int) -> RLHFActorCriticPolicy:
    th.manual_seed(seed)
    return RLHFActorCriticPolicy(ENV.observation_space, ENV.action_space, lambda _: 1e-3, net_arch=[8], log_std_init=-0.5)


def _gaussian_log_prob(policy, obs, act):
    """log N(a; mu(s), std) by hand: the mean from the policy's actor head, the std from its clamped log_std."""
    with th.no_grad():
        obs_t = th.as_tensor(obs)
        mu = policy.action_net(policy.mlp_extractor.forward_actor(policy.extract_features(obs_t))).numpy()
        log_std = policy.log_std.clamp(*policy.log_std_bounds).numpy()
    z = (act - mu) / np.exp(log_std)
    return (-0.5 * z**2 - log_std - 0.5 * np.log(2 * np.pi)).sum(axis=1)


def _venv(n=3):
    venv = DummyVecEnv([lambda: Monitor(gym.make("PointGoal-v0")) for _ in range(n)])
    venv.seed(7)
    return venv


def test_wrapper_reward_is_r_hat_minus_beta_times_log_ratio_and_keeps_the_true_reward():
    rm = PreferenceRewardModel(ENV.observation_space, ENV.action_space, net_arch=[8], seed=0)
    policy, ref = _policy(1), _policy(2)
    beta, loc, scale, offset = 2.0, 0.1, 0.5, -0.05
    env = LearnedRewardVecEnv(
        _venv(), rm, policy, ref, beta_kl=beta, reward_bound="tanh", reward_loc=loc, reward_scale=scale, reward_offset=offset
    )
    plain = _venv()
    obs, plain_obs = env.reset(), plain.reset()
    np.testing.assert_array_equal(obs, plain_obs)
    actions = np.random.default_rng(0).uniform(-1, 1, (3, 2)).astype(np.float32)
    _, reward, _, infos = env.step(actions)
    _, true_reward, _, plain_infos = plain.step(actions)

    r_hat = rm.predict(obs, actions)
    lp, lp_ref = _gaussian_log_prob(policy, obs, actions), _gaussian_log_prob(ref, obs, actions)
    assert np.all(np.abs(lp - lp_ref) > 1e-3)  # the two policies differ: the KL term is exercised
    expected = np.tanh((r_hat - loc) / scale) + offset - beta * (lp - lp_ref)
    np.testing.assert_allclose(reward, expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose([i["true_reward"] for i in infos], true_reward, rtol=1e-6)
    np.testing.assert_allclose([i["log_ratio"] for i in infos], lp - lp_ref, rtol=1e-4, atol=1e-5)
    for info, plain_info in zip(infos, plain_infos):
        assert info["is_success"] == plain_info["is_success"] and info["success"] == plain_info["success"]
    stats = env.pop_statistics()
    assert stats["true_reward"] == pytest.approx(float(np.mean(true_reward)))
    assert stats["reward"] == pytest.approx(float(np.mean(reward)), abs=1e-6)
    assert env.pop_statistics() == {}


def test_wrapper_clip_bound_episode_stats_and_errors():
    rm = PreferenceRewardModel(ENV.observation_space, ENV.action_space, net_arch=[8], seed=0)
    env = LearnedRewardVecEnv(_venv(1), rm, reward_bound="clip", bound=0.01)
    obs = env.reset()
    zero = np.zeros((1, 2), np.float32)
    expected = np.clip(rm.predict(obs, zero), -0.01, 0.01)
    _, reward, _, _ = env.step(zero)
    np.testing.assert_allclose(reward, expected, rtol=1e-6)
    # Monitor inside: episode statistics carry the TRUE return
    env.reset()
    true_return, learned_return, infos = 0.0, 0.0, [{}]
    for _ in range(40):  # PointGoal-v0's time limit
        _, r, dones, infos = env.step(np.ones((1, 2), np.float32))
        true_return += infos[0]["true_reward"]
        learned_return += float(r[0])
        if dones[0]:
            break
    assert infos[0]["episode"]["r"] == pytest.approx(true_return, abs=1e-5)
    assert abs(learned_return - true_return) > 1e-3
    with pytest.raises(ValueError, match="needs both policy and ref_policy"):
        e = LearnedRewardVecEnv(_venv(1), rm, beta_kl=1.0)
        e.reset()
        e.step(zero)
    for kwargs, match in [
        (dict(reward_bound="sigmoid"), "reward_bound"),
        (dict(bound=0.0), "bound"),
        (dict(reward_scale=0.0), "reward_scale"),
        (dict(beta_kl=-1.0), "beta_kl"),
    ]:
        with pytest.raises(ValueError, match=match):
            LearnedRewardVecEnv(_venv(1), rm, **kwargs)


# ---------------------------------------------------------------------- PPO-RLHF
def test_ppo_rlhf_learns_the_toy_task_online(point_data, tmp_path):
    env = make_vec_env("PointGoal-v0", n_envs=4, seed=0)
    model = PPORLHF("MlpPolicy", env, point_data, **PPO_KW)
    model.pretrain()
    bc = success_rate(model, n_episodes=100)
    assert model.pretrain_metrics["val/reward_accuracy"] > 0.7
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(PPO_STEPS)
    final = success_rate(model, n_episodes=100)
    print(f"toy task success: PPO-RLHF {final:.2f} after {model.online_transitions} online transitions (BC start {bc:.2f})")
    assert final >= PPO_MIN_SUCCESS
    assert final - bc >= PPO_MIN_GAIN_OVER_BC
    assert model.online_transitions == model.num_timesteps == 20 * 4 * 256
    assert model.dataset_state_actions == point_data.obs.shape[0] * point_data.obs.shape[1]
    with open(tmp_path / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    last = rows[-1]
    assert int(float(last["rlhf/online_transitions"])) == model.online_transitions
    for key in ("rlhf/learned_reward_mean", "rlhf/log_ratio_mean", "rlhf/true_reward_mean", "rollout/ep_rew_mean"):
        assert last[key] != "", key
    # Monitor sits inside the wrapper: ep_rew_mean is the true return (progress towards the goal, at most ~2.5)
    assert 0.0 < float(last["rollout/ep_rew_mean"]) < 2.6


def test_ppo_rlhf_save_load_round_trip(point_data, tmp_path):
    model = PPORLHF("MlpPolicy", "PointGoal-v0", point_data, **SMALL)
    model.fit_reward_model()  # the stages can run one by one; the wrapper gets the fitted normalization
    assert model.env.reward_loc == model.reward_loc != 0.0 and model.env.reward_scale == model.reward_scale != 1.0
    model.learn(64)
    assert isinstance(model.env, LearnedRewardVecEnv) and model.online_transitions == 64
    model.save(tmp_path / "ppo_rlhf")
    obs = np.random.default_rng(0).uniform(-1, 1, (32, 4)).astype(np.float32)
    before, _ = model.predict(obs, deterministic=True)
    loaded = PPORLHF.load(tmp_path / "ppo_rlhf.zip", env=make_vec_env("PointGoal-v0", n_envs=1))
    after, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(before, after)
    for name in ("policy", "ref_policy"):
        a, b = getattr(model, name).state_dict(), getattr(loaded, name).state_dict()
        assert all(th.equal(a[k], b[k]) for k in a), name
    act = obs[:, :2]
    np.testing.assert_array_equal(model.reward_model.predict(obs, act), loaded.reward_model.predict(obs, act))
    assert (loaded.reward_loc, loaded.reward_scale) == (model.reward_loc, model.reward_scale)
    assert isinstance(loaded.env, LearnedRewardVecEnv) and loaded.env.policy is loaded.policy
    assert loaded.env.ref_policy is loaded.ref_policy and loaded.pref_data is None
    loaded.learn(32, reset_num_timesteps=False)  # no data needed: the offline stages are done
    assert loaded.online_transitions == 96
    # the reward model continues where it was (IterativeRLHF refits a loaded model each round): Adam's moments and
    # the update count (they were dropped: 20 updates came back as 0, the optimizer state as empty)
    assert loaded.reward_model.n_updates == model.reward_model.n_updates == 10
    a, b = model.reward_model.optimizer.state_dict(), loaded.reward_model.optimizer.state_dict()
    assert a["state"] and a["state"].keys() == b["state"].keys()
    assert all(th.equal(a["state"][k]["exp_avg"], b["state"][k]["exp_avg"]) for k in a["state"])
    safe = PPORLHF.load_safe(tmp_path / "ppo_rlhf.zip", "PointGoal-v0")
    assert safe.reward_model.n_updates == 10 and safe.reward_model.optimizer.state_dict()["state"].keys() == a["state"].keys()


def test_ppo_rlhf_loads_a_file_saved_without_the_reward_optimizer(point_data, tmp_path):
    model = PPORLHF("MlpPolicy", "PointGoal-v0", point_data, **SMALL)
    model.fit_reward_model()
    model.save(tmp_path / "new.zip")
    with zipfile.ZipFile(tmp_path / "new.zip") as src, zipfile.ZipFile(tmp_path / "old.zip", "w") as dst:
        for item in src.infolist():  # the file as the package wrote it before: no reward_model.optimizer.pth
            if item.filename != "reward_model.optimizer.pth":
                dst.writestr(item, src.read(item.filename))
    obs = np.zeros((1, 4), np.float32)
    for loader in (PPORLHF.load, lambda f: PPORLHF.load_safe(f, "PointGoal-v0")):
        old = loader(tmp_path / "old.zip")
        np.testing.assert_array_equal(old.reward_model.predict(obs, obs[:, :2]), model.reward_model.predict(obs, obs[:, :2]))
        assert old.reward_model.optimizer.state_dict()["state"] == {}  # a fresh Adam
    with zipfile.ZipFile(tmp_path / "new.zip") as src, zipfile.ZipFile(tmp_path / "broken.zip", "w") as dst:
        for item in src.infolist():  # another network missing is still refused
            if item.filename != "ref_policy.pth":
                dst.writestr(item, src.read(item.filename))
    with pytest.raises((RuntimeError, ValueError), match="ref_policy"):
        PPORLHF.load(tmp_path / "broken.zip")


def test_ppo_rlhf_refuses_normalized_observations_foreign_reward_models_and_a_clamped_log_std(point_data):
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(make_vec_env("PointGoal-v0", n_envs=1), norm_obs=True, norm_reward=False)
    with pytest.raises(ValueError, match="VecNormalize env with norm_obs=True"):
        PPORLHF("MlpPolicy", venv, point_data, **SMALL)
    PPORLHF("MlpPolicy", VecNormalize(make_vec_env("PointGoal-v0", n_envs=1), norm_obs=False), point_data, **SMALL)
    wide = gym.spaces.Box(-5.0, 5.0, (2,), np.float32)  # the same size, other bounds: actions would be rescaled
    fitted = PreferenceRewardModel(ENV.observation_space, wide, net_arch=[16], seed=0)
    with pytest.raises(ValueError, match="action_space is Box"):
        PPORLHF("MlpPolicy", "PointGoal-v0", point_data, reward_model=fitted, **SMALL)
    with pytest.raises(ValueError, match=r"log_std_init must lie in log_std_bounds \[-5.0, 0.0\], got 1.0"):
        PPORLHF("MlpPolicy", "PointGoal-v0", point_data, **{**SMALL, "policy_kwargs": {"net_arch": [16], "log_std_init": 1.0}})


def test_reward_accuracy_is_measured_on_every_pair_not_the_first_4096():
    # the newest labels of the loop come last: a prefix of 4096 pairs never scored them
    rng = np.random.default_rng(0)
    n, length = 200, 3
    obs = rng.normal(size=(n, length, 4)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(n, length, 2)).astype(np.float32)
    pairs = rng.integers(0, n, size=(6000, 2))
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    rm = PreferenceRewardModel(ENV.observation_space, ENV.action_space, net_arch=[8], seed=0)
    r = rm.predict(obs.reshape(-1, 4), act.reshape(-1, 2)).reshape(n, length).sum(axis=1)
    label = (r[pairs[:, 1]] > r[pairs[:, 0]]).astype(np.float32)  # what the model itself prefers
    label[4096:] = 1.0 - label[4096:]  # the last pairs disagree
    data = PreferenceDataset(obs, act, pairs=pairs, label=label)
    acc = rm.evaluate(data)["reward_accuracy"]
    assert acc == pytest.approx(4096 / len(pairs), abs=1e-3)  # it was 1.0
    assert rm.evaluate(data, max_pairs=4096)["reward_accuracy"] == pytest.approx(1.0)


def test_ppo_rlhf_kl_penalty_is_the_log_ratio_of_the_sampled_action_not_the_clipped_one(point_data, tmp_path):
    """The penalty is taken in the rollout buffer on the action PPO sampled: with pi's mean at 3 (outside the
    [-1, 1] box) and pi_ref's at 0, both std s, its mean is KL(pi || pi_ref) = 2 * 3**2 / (2 s**2) = 66.5 for s = e**-1.
    The clipped action (1, 1) would give log pi(1) - log pi_ref(1) = 2 * (1 - 4) / (2 s**2) = -22.2: a bonus."""
    beta = 0.5
    model = PPORLHF("MlpPolicy", "PointGoal-v0", point_data, **{**SMALL, "bc_steps": 0, "beta_kl": beta})
    model.pretrain()
    with th.no_grad():  # pi: mean 3 whatever the state; pi_ref: mean 0
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.fill_(3.0)
        model.ref_policy.action_net.weight.zero_()
        model.ref_policy.action_net.bias.zero_()
    sampled_policy = copy.deepcopy(model.policy)  # PPO's update after the rollout changes model.policy
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(32)  # one rollout of 32 steps: no time limit (40) is reached, so no reward is bootstrapped
    buf = model.rollout_buffer
    obs, actions = buf.observations.reshape(32, 4), buf.actions.reshape(32, 2)  # one env (flattened by PPO's train)
    assert np.mean(np.abs(actions) > 1.0) > 0.9  # nearly every sampled action lies outside the box
    log_ratio = _gaussian_log_prob(sampled_policy, obs, actions) - _gaussian_log_prob(model.ref_policy, obs, actions)
    learned = model.env.rewards(obs, np.clip(actions, -1, 1))["learned_reward"]
    np.testing.assert_allclose(buf.rewards[:, 0], learned - beta * log_ratio, rtol=1e-4, atol=1e-3)
    kl = 2 * 3.0**2 / (2 * np.exp(-1.0) ** 2)
    assert abs(log_ratio.mean() - kl) < 4 * 2 * 3.0 / np.exp(-1.0) / np.sqrt(32)  # 4 standard errors
    with open(tmp_path / "progress.csv") as f:
        last = list(csv.DictReader(f))[-1]
    assert float(last["rlhf/log_ratio_mean"]) == pytest.approx(log_ratio.mean(), rel=1e-4)
    assert float(last["rlhf/reward_mean"]) == pytest.approx(float(np.mean(learned - beta * log_ratio)), rel=1e-3)
    with pytest.raises(ValueError, match="rollout_buffer_class must derive"):
        PPORLHF("MlpPolicy", "PointGoal-v0", point_data, rollout_buffer_class=RolloutBuffer, **SMALL)


def test_ppo_rlhf_std_is_bounded_and_starts_from_bc(point_data):
    model = PPORLHF(
        "MlpPolicy", "PointGoal-v0", point_data, **{**SMALL, "policy_kwargs": dict(net_arch=[16], log_std_bounds=(-2.0, -1.5))}
    )
    with th.no_grad():
        model.policy.log_std.fill_(3.0)
    obs_t = th.zeros((1, 4))
    with th.no_grad():
        std = model.policy.get_distribution(obs_t).distribution.stddev
    np.testing.assert_allclose(std.numpy(), np.exp(-1.5), rtol=1e-6)
    model.pretrain()
    for k, v in model.policy.state_dict().items():
        assert th.equal(v, model.ref_policy.state_dict()[k]), k  # the PPO policy starts as pi_ref


def test_ppo_rlhf_needs_data_and_checks_it(point_data):
    model = PPORLHF("MlpPolicy", "PointGoal-v0", None, **SMALL)
    with pytest.raises(ValueError, match="no preference data"):
        model.learn(32)
    discrete = PreferenceDataset(point_data.obs, np.zeros(point_data.obs.shape[:2], np.int64), score=point_data.score)
    with pytest.raises(ValueError, match="continuous actions"):
        PPORLHF("MlpPolicy", "PointGoal-v0", discrete, **SMALL)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(beta_kl=-1.0), "beta_kl"),
        (dict(reward_steps=-1), "reward_steps"),
        (dict(reward_steps=0), "reward_steps must be >= 1 unless"),
        (dict(reward_bound="sigmoid"), "reward_bound"),
        (dict(reward_bound_value=0.0), "reward_bound_value"),
        (dict(reward_val_fraction=1.0), "reward_val_fraction"),
        (dict(bc_steps=-1), "bc_steps"),
        (dict(bc_batch_size=0), "bc_batch_size"),
        (dict(bc_data="best"), "bc_data"),
        (dict(reward_kwargs=dict(layers=[3])), "unknown reward_kwargs"),
        (dict(policy_kwargs=dict(log_std_bounds=(0.0, -1.0))), "log_std_bounds"),
    ],
)
def test_ppo_rlhf_bad_arguments(point_data, kwargs, match):
    with pytest.raises(ValueError, match=match):
        PPORLHF("MlpPolicy", "PointGoal-v0", point_data, **{**SMALL, **kwargs})


def test_reward_model_load_checks_its_config_before_building(point_data, tmp_path):
    from tests.conftest import edit_zip_json

    rm = PreferenceRewardModel(ENV.observation_space, ENV.action_space, net_arch=[16, 8], n_ensemble=2, seed=3)
    path = rm.save(tmp_path / "rm")

    def edited(name, edit):
        return edit_zip_json(path, tmp_path / f"{name}.zip", "config.json", edit)

    huge = edited("huge", lambda c: c.update(net_arch=[10**6, 10**6]))
    with pytest.raises(ValueError, match=r"huge\.zip: config\['net_arch'\] declares a layer of size 1000000"):
        PreferenceRewardModel.load(huge)
    many = edited("many", lambda c: c.update(n_ensemble=10**7))
    with pytest.raises(ValueError, match=r"many\.zip: config\['n_ensemble'\] holds 10000000"):
        PreferenceRewardModel.load(many)
    extra = edited("extra", lambda c: c.update(foo=1))
    with pytest.raises(ValueError, match=r"extra\.zip: config\.json or the weights do not fit.*'foo'"):
        PreferenceRewardModel.load(extra)
    nospace = edited("nospace", lambda c: c.pop("action_space"))
    with pytest.raises(ValueError, match=r"nospace\.zip: config\.json has no 'action_space'"):
        PreferenceRewardModel.load(nospace)


def test_the_reported_reward_accuracy_is_the_fitted_models(point_data):
    model = PPORLHF("MlpPolicy", "PointGoal-v0", point_data, reward_steps=60, bc_steps=1, n_steps=32, batch_size=16,
                    reward_kwargs=dict(net_arch=[8]), policy_kwargs=dict(net_arch=[8]), seed=0)  # fmt: skip
    model.fit_reward_model()
    final = model.reward_model.evaluate(point_data)["reward_accuracy"]
    assert model.pretrain_metrics["reward_accuracy"] == pytest.approx(final)
    assert model.pretrain_metrics["train/reward_accuracy"] != pytest.approx(final)  # the fit's running mean differs


def test_reward_model_accuracy_weighs_each_pair_the_same(point_data, monkeypatch):
    """300 pairs scored in chunks of 256 and 44 give the loss of all 300 at once (a chunk's mean is not a pair's)."""
    from sb3_cpl.common.step import PreferenceSampler

    rm = PreferenceRewardModel(ENV.observation_space, ENV.action_space, net_arch=[8], seed=0)
    sampler = PreferenceSampler(point_data, 1, mode="comparison", action_space=rm.action_space)
    assert sampler.pairs.shape[0] >= 300
    chunked = rm.accuracy(sampler, max_pairs=300)
    real = PreferenceSampler.evaluation_batches
    monkeypatch.setattr(PreferenceSampler, "evaluation_batches", lambda self, **kw: real(self, **{**kw, "chunk": 300}))
    whole = rm.accuracy(sampler, max_pairs=300)
    assert chunked["reward_loss"] == pytest.approx(whole["reward_loss"], rel=1e-5)
