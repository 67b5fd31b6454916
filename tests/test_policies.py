"""The preference actor: log-probabilities against their formulas, action scaling, image and dict inputs."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from torch.distributions import Normal

from sb3_cpl import CPL, SFT, PreferenceDataset
from sb3_cpl.common.policies import PreferencePolicy
from sb3_cpl.cpl.policies import CnnPolicy, MultiInputPolicy


def _lr(_):
    return 1e-3


BOX_OBS = spaces.Box(-1, 1, (3,), np.float32)
BOX_ACT = spaces.Box(-1, 1, (2,), np.float32)


def test_deterministic_log_prob_is_negative_squared_error():
    policy = PreferencePolicy(BOX_OBS, BOX_ACT, _lr, net_arch=[8])
    obs = th.randn(5, 3)
    act = th.rand(5, 2) * 2 - 1
    mu = th.tanh(policy.mu(policy.latent_pi(obs)))
    expected = -((mu - act) ** 2).sum(dim=1)
    th.testing.assert_close(policy.log_prob(obs, act), expected)
    th.testing.assert_close(policy._predict(obs, deterministic=True), mu)


def test_gaussian_log_prob_is_tanh_squashed_normal():
    policy = PreferencePolicy(BOX_OBS, BOX_ACT, _lr, net_arch=[8], distribution="gaussian", log_std_bounds=(-2.0, 0.5))
    obs = th.randn(5, 3)
    act = th.rand(5, 2) * 1.8 - 0.9
    latent = policy.latent_pi(obs)
    mean, log_std = policy.mu(latent), policy.log_std(latent).clamp(-2.0, 0.5)
    pre_tanh = th.atanh(act)
    expected = Normal(mean, log_std.exp()).log_prob(pre_tanh).sum(1) - th.log(1 - act**2 + 1e-6).sum(1)
    th.testing.assert_close(policy.log_prob(obs, act), expected, rtol=1e-4, atol=1e-4)
    assert (policy._predict(obs, deterministic=False).abs() < 1).all()
    th.testing.assert_close(policy._predict(obs, deterministic=True), th.tanh(mean))


def test_clipped_gaussian_log_prob_by_hand_and_equal_to_the_behaviours_likelihood():
    """Density inside the box, the Gaussian's mass beyond a face on it: hand values, and the same numbers as the
    numpy likelihood the behaviours write into ``behaviour_log_prob``."""
    import math

    from scipy.stats import norm

    from sb3_cpl.distributions import clipped_gaussian_log_prob
    from sb3_cpl.distributions import clipped_gaussian_log_prob_np as np_clipped

    mu = th.tensor([[0.0, 0.0], [0.5, 0.0]])
    log_std = th.log(th.tensor([[1.0, 1.0], [0.5, 1.0]]))
    act = th.tensor([[0.5, 1.0], [-1.0, 0.0]])
    got = clipped_gaussian_log_prob(act, mu, log_std)
    want0 = (-0.125 - 0.5 * math.log(2 * math.pi)) + math.log(norm.sf(1.0))  # N(0.5; 0, 1) + P(N(0,1) >= 1)
    want1 = math.log(norm.cdf(-3.0)) + (-0.5 * math.log(2 * math.pi))  # P(N(0.5, 0.25) <= -1) + N(0; 0, 1)
    th.testing.assert_close(got, th.tensor([want0, want1]), rtol=1e-5, atol=1e-5)
    std = log_std.exp().numpy()
    ref = [np_clipped(act[i].numpy(), mu[i].numpy(), std[i]) for i in range(2)]
    th.testing.assert_close(got, th.tensor(ref, dtype=th.float32), rtol=1e-5, atol=1e-5)
    assert th.isfinite(clipped_gaussian_log_prob(th.ones(1, 2), th.full((1, 2), -3.0), th.zeros(1, 2))).all()


def test_clipped_gaussian_policy_log_prob_predict_and_round_trip(tmp_path):
    from sb3_cpl.distributions import clipped_gaussian_log_prob

    policy = PreferencePolicy(BOX_OBS, BOX_ACT, _lr, net_arch=[8], distribution="clipped_gaussian", log_std_bounds=(-2.0, 0.5))
    with th.no_grad():
        policy.mu.bias.fill_(3.0)  # means far beyond the upper face: the deterministic action is clipped to it
    obs = th.randn(5, 3)
    act = th.tensor([[1.0, 0.2], [-1.0, -0.3], [0.1, 1.0], [0.0, 0.0], [1.0, 1.0]])
    latent = policy.latent_pi(obs)
    mean, log_std = policy.mu(latent), policy.log_std(latent).clamp(-2.0, 0.5)
    th.testing.assert_close(policy.log_prob(obs, act), clipped_gaussian_log_prob(act, mean, log_std))
    th.testing.assert_close(policy._predict(obs, deterministic=True), mean.clamp(-1, 1))
    assert (policy._predict(obs, deterministic=True) == 1.0).all()
    with th.no_grad():  # means near 0 and std e^0.5 = 1.65: about half the draws inside the box, half on a face
        policy.mu.weight.zero_()
        policy.mu.bias.fill_(0.0)
        policy.log_std.weight.zero_()
        policy.log_std.bias.fill_(0.5)
    th.manual_seed(0)
    samples = th.stack([policy._predict(obs, deterministic=False) for _ in range(200)])
    assert samples.abs().max() <= 1.0 and not th.equal(samples[0], samples[1])
    assert ((samples.abs() < 1.0).float().mean() > 0.2) and ((samples.abs() == 1.0).float().mean() > 0.0)
    rebuilt = PreferencePolicy(**policy._get_constructor_parameters() | {"lr_schedule": _lr})
    assert rebuilt.distribution == "clipped_gaussian" and hasattr(rebuilt, "log_std")
    with pytest.raises(ValueError, match="distribution must be one of"):
        PreferencePolicy(BOX_OBS, BOX_ACT, _lr, distribution="beta")


def test_categorical_log_prob_is_log_softmax():
    policy = PreferencePolicy(BOX_OBS, spaces.Discrete(4), _lr, net_arch=[8])
    obs = th.randn(6, 3)
    act = th.tensor([0, 1, 2, 3, 0, 1])
    logits = policy.mu(policy.latent_pi(obs))
    th.testing.assert_close(policy.log_prob(obs, act), th.log_softmax(logits, -1)[th.arange(6), act])


def test_dropout_is_on_in_training_only():
    policy = PreferencePolicy(BOX_OBS, BOX_ACT, _lr, net_arch=[64, 64], dropout=0.5)
    assert sum(isinstance(m, th.nn.Dropout) for m in policy.latent_pi) == 2
    obs = th.randn(4, 3)
    policy.set_training_mode(False)
    th.testing.assert_close(policy._predict(obs), policy._predict(obs))
    policy.set_training_mode(True)
    assert not th.equal(policy._predict(obs), policy._predict(obs))


def test_actions_are_scaled_to_the_env_bounds():
    """Data in the env's units [0, 4] is learned in [-1, 1] and predicted back in the env's units."""
    act_space = spaces.Box(0.0, 4.0, (1,), np.float32)

    class Const(gym.Env):
        observation_space, action_space = BOX_OBS, act_space

    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (50, 4, 3)).astype(np.float32)
    data = PreferenceDataset(obs, np.full((50, 4, 1), 3.0, np.float32), score=rng.standard_normal(50).astype(np.float32))
    model = SFT("MlpPolicy", Const(), data, bc_data="all", batch_size=16, learning_rate=3e-3, seed=0).learn(300)
    pred, _ = model.predict(obs[:5, 0], deterministic=True)
    np.testing.assert_allclose(pred, 3.0, atol=0.1)


def test_cnn_policy_on_images():
    img = spaces.Box(0, 255, (3, 36, 36), np.uint8)
    policy = CnnPolicy(img, BOX_ACT, _lr, net_arch=[16], features_extractor_kwargs=dict(features_dim=32))
    obs = th.randint(0, 256, (4, 3, 36, 36), dtype=th.uint8)
    assert policy.log_prob(obs, th.zeros(4, 2)).shape == (4,)
    action, _ = policy.predict(obs.numpy(), deterministic=True)
    assert action.shape == (4, 2)


def test_multi_input_policy_on_dict_observations():
    obs_space = spaces.Dict({"state": BOX_OBS, "goal": spaces.Box(-1, 1, (2,), np.float32)})
    policy = MultiInputPolicy(obs_space, BOX_ACT, _lr, net_arch=[16])
    obs = {"state": th.randn(4, 3), "goal": th.randn(4, 2)}
    assert policy.log_prob(obs, th.zeros(4, 2)).shape == (4,)


def test_unsupported_action_space():
    with pytest.raises(ValueError, match="Box and Discrete"):
        PreferencePolicy(BOX_OBS, spaces.MultiBinary(3), _lr)


def test_policy_aliases():
    assert CPL.policy_aliases["MlpPolicy"] is PreferencePolicy and SFT.policy_aliases["CnnPolicy"] is CnnPolicy


def test_each_algorithm_folder_has_its_policies_module():
    """CPL, SFT and P-IQL train the same actor, each folder naming it in its own ``policies.py``; PPO-RLHF has
    its bounded-std actor-critics; the reward model lives in ``reward/`` (no alias at its old paths)."""
    import importlib.util

    import sb3_cpl.reward.model
    from sb3_cpl import PIQL, PPORLHF, PreferenceRewardModel
    from sb3_cpl.cpl import policies as cpl_policies
    from sb3_cpl.piql import policies as piql_policies
    from sb3_cpl.rlhf import policies as rlhf_policies
    from sb3_cpl.sft import policies as sft_policies

    for algo, module in ((CPL, cpl_policies), (SFT, sft_policies), (PIQL, piql_policies), (PPORLHF, rlhf_policies)):
        for alias in ("MlpPolicy", "CnnPolicy", "MultiInputPolicy"):
            assert algo.policy_aliases[alias] is getattr(module, alias), (algo.__name__, alias)
    assert sft_policies.SFTPolicy is cpl_policies.CPLPolicy is PreferencePolicy
    for old in ("sb3_cpl.rlhf.reward_model", "sb3_cpl.common.reward_model", "sb3_cpl.common.preference_transformer"):
        assert importlib.util.find_spec(old) is None
    assert PreferenceRewardModel is sb3_cpl.reward.model.PreferenceRewardModel


def test_discrete_actions_that_do_not_start_at_zero_are_refused_by_name():
    """Discrete(3, start=1) crashed P-IQL's Q gather with an index error (the reward model shifted by start, the
    Q-networks and the policy did not)."""
    with pytest.raises(ValueError, match=r"Discrete actions that start at 0, got Discrete\(3, start=1\)"):
        PreferencePolicy(spaces.Box(-1, 1, (3,)), spaces.Discrete(3, start=1), lambda _: 1e-3)
    PreferencePolicy(spaces.Box(-1, 1, (3,)), spaces.Discrete(3), lambda _: 1e-3)  # start 0: accepted
