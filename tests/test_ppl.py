"""PPL: the loss against hand-computed values, learning on the toy (and a broken PPL failing), save/load, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th

import sb3_cpl.ppl.ppl as ppl_module
from benchmarks.ppl_kl_probe import MUTATIONS  # the broken losses (one copy for this test and the probe)
from sb3_cpl import PPL, DatasetError, PreferenceDataset
from sb3_cpl.common.losses import ppl_loss, ppl_segment_score, segment_advantage
from tests.conftest import success_rate

# the toy's tanh-Gaussian log-probabilities are large (actions clipped to the bounds sit far in the tails),
# so a smaller alpha than CPL's 0.1 (measured: see the [algos] note)
KW = dict(batch_size=32, learning_rate=1e-3, alpha=0.02, form="paper", policy_kwargs=dict(net_arch=[64, 64]), seed=0)
STEPS = 1000
PPL_MIN_SUCCESS = 0.45


def _sp(x: float) -> float:
    return math.log1p(math.exp(x))


def test_ppl_loss_by_hand() -> None:
    """2 pairs of 3-step segments, alpha = 0.5, gamma = 0.5, beta = 1, lambda = 1; w = (0, 0.5, 0.75)."""
    log_prob = th.tensor([[-1.0, -2.0, -0.5], [0.0, -1.0, -1.0], [-0.5, -0.5, -0.5], [-3.0, 0.0, 0.0]])
    behaviour = th.tensor([[-1.0, -1.0, -1.0], [-2.0, -2.0, -2.0], [0.0, 0.0, 0.0], [-3.0, 0.0, 0.0]])
    mask = th.tensor([[1.0, 1, 1], [1, 1, 1], [1, 1, 0], [1, 1, 1]])
    pairs = th.tensor([[0, 1], [2, 3]])
    label = th.tensor([1.0, 0.0])  # segment 1 beats 0; segment 2 beats 3
    # seg 0: k = (0, 1, -0.5), per step (-1, -2 - 0.5 * 1, -0.5 - 0.75 * -0.5) = (-1, -2.5, -0.125) -> S = 0.5 * -3.625
    # seg 1: k = (-2, -1, -1), per step (0, -1 + 0.5, -1 + 0.75) -> S = 0.5 * -0.75
    # seg 2: k = (0.5, 0.5, *), per step (-0.5, -0.5 - 0.25) (last step padded) -> S = 0.5 * -1.25
    # seg 3: k = 0 -> S = 0.5 * -3
    score = ppl_segment_score(log_prob, behaviour, mask, alpha=0.5, gamma=0.5, kl_coef=1.0)
    np.testing.assert_allclose(score.numpy(), [-1.8125, -0.375, -0.625, -1.5], rtol=1e-6)
    loss = ppl_loss(log_prob, behaviour, mask, pairs, label, alpha=0.5, gamma=0.5)
    expected = 0.5 * (_sp(-(-0.375 + 1.8125)) + _sp(-(-0.625 + 1.5)))
    assert float(loss) == pytest.approx(expected, rel=1e-6)
    # lambda = 0.5 scales the loser's score
    biased = ppl_loss(log_prob, behaviour, mask, pairs, label, alpha=0.5, gamma=0.5, contrastive_bias=0.5)
    assert float(biased) == pytest.approx(0.5 * (_sp(-(-0.375 + 0.5 * 1.8125)) + _sp(-(-0.625 + 0.5 * 1.5))), rel=1e-6)
    # gamma = 1: w_l = l; beta = 0: CPL's advantage
    s1 = ppl_segment_score(log_prob, behaviour, mask, alpha=1.0, gamma=1.0)
    assert float(s1[0]) == pytest.approx(-1 + (-2 - 1) + (-0.5 - 2 * -0.5))
    np.testing.assert_allclose(
        ppl_segment_score(log_prob, behaviour, mask, 0.5, 0.5, kl_coef=0.0), segment_advantage(log_prob, mask, 0.5)
    )


def test_the_kl_term_weights_later_steps_in_the_gradient() -> None:
    """dS/d log pi_l = alpha * (1 + beta * w_l): the contrastive KL pulls harder where more of the segment sees it."""
    log_prob = th.zeros(1, 4, requires_grad=True)
    ppl_segment_score(log_prob, th.zeros(1, 4), th.ones(1, 4), alpha=0.1, gamma=0.9, kl_coef=2.0).sum().backward()
    w = np.array([0.0, 0.9, 0.9 + 0.81, 0.9 + 0.81 + 0.729])
    np.testing.assert_allclose(log_prob.grad.numpy()[0], 0.1 * (1 + 2.0 * w), rtol=1e-6)


def test_policy_labels_explain_preferences_that_actions_cannot(point_data: PreferenceDataset) -> None:
    """Two copies of each segment, from behaviours of different sharpness: the copies' actions are identical, so
    CPL (kl_coef=0) cannot order them, PPL can (lower log pi_beta = less regret under the same actions)."""
    n = 50
    base = point_data.subset(np.arange(n))
    assert base.behaviour_log_prob is not None
    obs = np.concatenate([base.obs, base.obs])
    action = np.concatenate([base.action, base.action])
    blp = np.concatenate([base.behaviour_log_prob, base.behaviour_log_prob + 1.0])  # copy 2: a sharper behaviour
    pairs = np.stack([np.arange(n, 2 * n), np.arange(n)], axis=1)
    data = PreferenceDataset(obs, action, pairs=pairs, label=np.ones(n, np.float32), behaviour_log_prob=blp)
    acc = {}
    for beta in (1.0, 0.0):
        model = PPL("MlpPolicy", "PointGoal-v0", data, **{**KW, "kl_coef": beta, "batch_size": n})
        with th.no_grad():
            acc[beta] = float(model._cpl_terms(next(model.sampler.evaluation_batches()))["accuracy"])
    assert acc[1.0] == 1.0 and acc[0.0] == 0.0  # CPL ties every pair (a tie counts as wrong)


def _train(data: PreferenceDataset, steps: int = STEPS, **kw: object) -> PPL:
    return PPL("MlpPolicy", "PointGoal-v0", data, **{**KW, **kw}).learn(steps)


def test_ppl_learns_the_toy(point_data: PreferenceDataset) -> None:
    good = success_rate(_train(point_data), n_episodes=100)
    assert good >= PPL_MIN_SUCCESS, good  # measured 0.55 (seed 0); the same run with kl_coef=0 (CPL, lambda=1): 0.18


@pytest.mark.parametrize("mutation", sorted(MUTATIONS))
def test_the_learning_test_catches_a_broken_ppl(point_data: PreferenceDataset, monkeypatch, mutation: str) -> None:
    monkeypatch.setattr(ppl_module, "ppl_segment_score", MUTATIONS[mutation](ppl_module.ppl_segment_score))
    broken = success_rate(_train(point_data), n_episodes=100)
    assert broken < PPL_MIN_SUCCESS, broken


@pytest.mark.parametrize("distribution", ["gaussian", "clipped_gaussian"])
def test_save_load_and_load_safe_give_identical_actions(point_data: PreferenceDataset, tmp_path, distribution) -> None:
    policy_kwargs = {**KW.get("policy_kwargs", {}), "distribution": distribution}
    model = _train(point_data, steps=20, policy_kwargs=policy_kwargs)
    assert model.policy.distribution == distribution
    model.save(tmp_path / "ppl.zip")
    obs = point_data.obs[:8, 0]
    for loaded in (PPL.load(tmp_path / "ppl.zip"), PPL.load_safe(tmp_path / "ppl.zip", "PointGoal-v0")):
        assert isinstance(loaded, PPL) and loaded.kl_coef == 1.0 and loaded.gamma == 0.99
        assert loaded.policy.distribution == distribution
        np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_data_without_behaviour_log_prob(point_data: PreferenceDataset) -> None:
    plain = point_data.replace(behaviour_log_prob=None)
    with pytest.raises(DatasetError, match="'behaviour_log_prob': PPL needs"):
        PPL("MlpPolicy", "PointGoal-v0", plain, **KW)
    model = PPL("MlpPolicy", "PointGoal-v0", plain.subset(np.arange(100)), estimate_behaviour=True, **KW)
    assert model.pref_data is not None and model.pref_data.metadata["behaviour_log_prob"]["source"] == "estimated"


@pytest.mark.parametrize(
    "kwargs, match",
    [(dict(gamma=1.5), "gamma"), (dict(kl_coef=-1.0), "kl_coef"), (dict(contrastive_bias=0.0), "contrastive_bias")],
)
def test_bad_hyperparameters(point_data: PreferenceDataset, kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        PPL("MlpPolicy", "PointGoal-v0", point_data, **{**KW, **kwargs})


def test_a_deterministic_policy_warns(point_data: PreferenceDataset) -> None:
    with pytest.warns(UserWarning, match="not a density"):
        PPL("MlpPolicy", "PointGoal-v0", point_data, **{**KW, "policy_kwargs": dict(distribution="deterministic")})


def test_chunked_backward_equals_the_whole_batch(point_data: PreferenceDataset) -> None:
    """Pieces of ``chunk_size`` pairs carry their segments' behaviour log-probs: the same gradients as one piece."""
    grads = []
    for chunk in (None, 8):
        model = PPL("MlpPolicy", "PointGoal-v0", point_data, **{**KW, "chunk_size": chunk, "precision": "fp32"})
        batch = model.sampler.sample()
        model.policy.optimizer.zero_grad()
        terms = model.cpl_backward(batch)
        grads.append((float(terms["ppl_loss"]), [p.grad.clone() for p in model.policy.parameters() if p.grad is not None]))
    assert grads[0][0] == pytest.approx(grads[1][0], rel=1e-5)
    for a, b in zip(grads[0][1], grads[1][1], strict=True):
        th.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


def test_behaviour_log_probs_move_to_the_policy_scale(point_data: PreferenceDataset) -> None:
    """Actions in [-2, 2] are halved into the policy's [-1, 1]: densities double, log-probs gain D * log 2."""
    import gymnasium as gym
    from gymnasium import spaces

    class Wide(gym.Env):
        observation_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        action_space = spaces.Box(-2.0, 2.0, (2,), np.float32)

    from sb3_cpl.data.behaviour_logp import log_prob_in_unit_box
    from sb3_cpl.distributions import clipped_gaussian_log_prob_np as clipped_gaussian_log_prob

    data = point_data.subset(np.arange(64))
    action = 2.0 * data.action
    action[:, ::3, 0] = 2.0  # every third step's first dimension on the upper bound (a clipped action)
    data = data.replace(action=action, metadata={})
    model = PPL("MlpPolicy", Wide(), data, **KW)
    inside = ((action > -2.0) & (action < 2.0)).sum(axis=-1)
    assert set(np.unique(inside[:, ::3])) <= {0, 1} and (inside[:, 1::3] == 2).mean() > 0.5
    expected = data.behaviour_log_prob.astype(np.float64) + inside * math.log(2.0)  # a mass on a bound gains nothing
    np.testing.assert_allclose(model.pref_data.behaviour_log_prob, expected, rtol=1e-6, atol=1e-5)
    # the same behaviour written in either scale gives the same likelihood once converted (the old constant shift
    # of 2 log 2 was log 2 off on every step with a dimension on a bound)
    rng = np.random.default_rng(0)
    mean = rng.uniform(-1.5, 1.5, (50, 2))
    act = np.clip(mean + 0.5 * rng.standard_normal((50, 2)), -2.0, 2.0)
    act[:10, 1] = 2.0
    env_units = clipped_gaussian_log_prob(act, mean, 0.5, -2.0, 2.0)
    unit_box = clipped_gaussian_log_prob(act / 2.0, mean / 2.0, 0.25, -1.0, 1.0)
    low, high = np.full(2, -2.0), np.full(2, 2.0)
    np.testing.assert_allclose(log_prob_in_unit_box(env_units, low, high, act), unit_box, rtol=1e-5, atol=1e-5)


def test_ppl_defaults_are_the_form_that_learns_on_metaworld(point_data: PreferenceDataset, tmp_path) -> None:
    """PPL() with no options is PPL-CG (clipped Gaussian, lambda 0.5, alpha 0.02, BC for 40% of the first learn());
    form="paper" is the tanh-Gaussian, lambda 1, no BC; explicit arguments override a form."""
    tiny = dict(batch_size=32, policy_kwargs=dict(net_arch=[16]), seed=0)
    model = PPL("MlpPolicy", "PointGoal-v0", point_data, **tiny)
    assert (model.alpha, model.contrastive_bias, model.policy.distribution) == (0.02, 0.5, "clipped_gaussian")
    model.learn(50)
    assert model.bc_steps == 20 and model._bc_done  # 40% of 50, then PPL for the other 30 steps
    model.save(tmp_path / "ppl.zip")
    loaded = PPL.load(tmp_path / "ppl.zip", pref_data=point_data)
    loaded.learn(10, reset_num_timesteps=False)
    assert loaded.bc_steps == 20  # fixed by the first learn(), not re-derived
    paper = PPL("MlpPolicy", "PointGoal-v0", point_data, form="paper", **tiny)
    assert (paper.contrastive_bias, paper.policy.distribution) == (1.0, "gaussian")
    paper.learn(10)
    assert paper.bc_steps == 0
    mixed = PPL("MlpPolicy", "PointGoal-v0", point_data, form="paper", contrastive_bias=0.7, bc_steps=3, **tiny)
    assert (mixed.contrastive_bias, mixed.bc_steps) == (0.7, 3)
    with pytest.raises(ValueError, match="form must be one of"):
        PPL("MlpPolicy", "PointGoal-v0", point_data, form="cg", **tiny)
