"""IPL: the critic loss against hand-computed values, learning on the toy (and a broken IPL failing), save/load."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th

import sb3_cpl.ipl.ipl as ipl_module
from sb3_cpl import IPL, PreferenceDataset
from sb3_cpl.common.losses import ipl_loss
from sb3_cpl.common.step import PreferenceBatch
from tests.conftest import success_rate

KW = dict(batch_size=32, learning_rate=1e-3, chi2_coef=0.5, policy_kwargs=dict(net_arch=[64, 64]), seed=0)
STEPS = 600
IPL_MIN_SUCCESS = 0.5  # measured 0.72 with these settings (seed 0); 0.94 after 1,000 steps


def _sp(x: float) -> float:
    return math.log1p(math.exp(x))


def test_ipl_loss_by_hand() -> None:
    """2 pairs of 3-transition segments, gamma = 0.5, c = 0.1, two critics (the second one = the first + 1)."""
    q1 = th.tensor([[1.0, 0, 2], [0, 0, 0], [1, 1, 1], [2, -1, 0]])
    q = th.stack([q1, q1 + 1.0])
    v_next = th.tensor([[2.0, 0, 0], [0, 2, 0], [0, 0, 4], [0, 0, 0]])
    mask = th.tensor([[1.0, 1, 1], [1, 1, 1], [1, 1, 0], [1, 1, 1]])
    pairs, label = th.tensor([[0, 1], [2, 3]]), th.tensor([1.0, 0.0])
    # critic 1: r = q - 0.5 v' = (0, 0, 2), (0, -1, 0), (1, 1, -), (2, -1, 0); returns 2, -1, 2, 1
    #   logits R(second) - R(first) = -3, -1; BCE = softplus(x) - y x: softplus(3), softplus(-1)
    #   chi2 = 0.1 * (4 + 1 + 2 + 5) / 11 real transitions
    k1 = 0.5 * (_sp(3.0) + _sp(-1.0)) + 0.1 * 12 / 11
    # critic 2: r + 1 on real steps; returns 5, 2, 4, 4; logits -3, 0; chi2 = 0.1 * (11 + 2 + 8 + 10) / 11
    k2 = 0.5 * (_sp(3.0) + math.log(2.0)) + 0.1 * 31 / 11
    assert float(ipl_loss(q, v_next, mask, pairs, label, gamma=0.5, chi2_coef=0.1)) == pytest.approx((k1 + k2) / 2)
    # without the regularizer: the preference term alone
    assert float(ipl_loss(q[:1], v_next, mask, pairs, label, 0.5, 0.0)) == pytest.approx(0.5 * (_sp(3.0) + _sp(-1.0)))


def test_transitions_stay_inside_segments_and_skip_padding() -> None:
    obs = th.arange(2 * 4, dtype=th.float32).view(2, 4, 1)
    action = -obs
    mask = th.tensor([[1.0, 1, 1, 1], [1, 1, 0, 0]])
    batch = PreferenceBatch(obs, action, mask, th.tensor([[0, 1]]), th.tensor([1.0]))
    s, a, s2, m = IPL._transitions(batch)
    np.testing.assert_array_equal(s.view(-1).numpy(), [0, 1, 2, 4, 5, 6])
    np.testing.assert_array_equal(s2.view(-1).numpy(), [1, 2, 3, 5, 6, 7])
    np.testing.assert_array_equal(a.view(-1).numpy(), [0, -1, -2, -4, -5, -6])
    np.testing.assert_array_equal(m.numpy(), [[1, 1, 1], [1, 0, 0]])


def _train(data: PreferenceDataset, steps: int = STEPS, **kw: object) -> IPL:
    return IPL("MlpPolicy", "PointGoal-v0", data, **{**KW, **kw}).learn(steps)


def test_ipl_learns_the_toy(point_data: PreferenceDataset) -> None:
    success = success_rate(_train(point_data), n_episodes=100)
    assert success >= IPL_MIN_SUCCESS, success


def test_the_learning_test_catches_a_broken_ipl(point_data: PreferenceDataset, monkeypatch) -> None:
    """Preferences read the wrong way round (the logits' sign flipped): measured 0.03."""
    original = ipl_module.ipl_loss
    monkeypatch.setattr(ipl_module, "ipl_loss", lambda q, v, m, p, y, g, c: original(q, v, m, p, 1.0 - y, g, c))
    success = success_rate(_train(point_data), n_episodes=100)
    assert success < IPL_MIN_SUCCESS / 2, success


def test_save_load_and_load_safe_give_identical_actions(point_data: PreferenceDataset, tmp_path) -> None:
    model = _train(point_data, steps=10)
    model.save(tmp_path / "ipl.zip")
    obs = point_data.obs[:8, 0]
    for loaded in (IPL.load(tmp_path / "ipl.zip"), IPL.load_safe(tmp_path / "ipl.zip", "PointGoal-v0")):
        assert isinstance(loaded, IPL) and loaded.chi2_coef == 0.5 and loaded.expectile == 0.75
        np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
        for name in ("critic", "critic_target", "value_net"):
            for a, b in zip(getattr(loaded, name).parameters(), getattr(model, name).parameters(), strict=True):
                assert th.equal(a, b), name


def test_validation_metrics(point_data: PreferenceDataset) -> None:
    model = IPL("MlpPolicy", "PointGoal-v0", point_data, val_fraction=0.2, **KW)
    model.learn(5)
    metrics = model.validation_metrics()
    assert {"val/q_loss", "val/v_loss", "val/actor_loss", "val/accuracy"} <= set(metrics)
    assert all(math.isfinite(v) for v in metrics.values())


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(gamma=-0.1), "gamma"),
        (dict(chi2_coef=-1.0), "chi2_coef"),
        (dict(expectile=1.0), "expectile"),
        (dict(beta=0.0), "beta"),
        (dict(tau=0.0), "tau"),
        (dict(segment_length=1), "segment_length"),
    ],
)
def test_bad_hyperparameters(point_data: PreferenceDataset, kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        IPL("MlpPolicy", "PointGoal-v0", point_data, **{**KW, **kwargs})


def test_bf16_autocasts_every_network_and_still_learns_the_toy(point_data: PreferenceDataset, monkeypatch) -> None:
    """precision bf16: the Q, target-Q, V and actor forward passes run under autocast (fp32: none), the weights stay
    fp32, and IPL still passes the learning test."""
    for precision in ("fp32", "bf16"):
        model = IPL("MlpPolicy", "PointGoal-v0", point_data, precision=precision, **KW)
        seen: dict[str, list[bool]] = {"critic": [], "critic_target": [], "value_net": [], "policy": []}
        for name, log in seen.items():
            net = getattr(model, name)
            method = "log_prob" if name == "policy" else "forward"
            original = getattr(net, method)

            def spy(*args, _original=original, _log=log, **kw):
                _log.append(th.is_autocast_enabled("cpu"))
                return _original(*args, **kw)

            monkeypatch.setattr(net, method, spy)
        model.learn(1)
        want = precision == "bf16"
        assert seen == {"critic": [want], "critic_target": [want], "value_net": [want, want], "policy": [want]}
        assert all(p.dtype == th.float32 for p in model.critic.parameters())
    success = success_rate(_train(point_data, precision="bf16"), n_episodes=100)
    assert success >= IPL_MIN_SUCCESS, success
