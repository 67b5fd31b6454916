"""The averaged (EMA / Polyak) policy: the recursion, acting with it, saving it, and its errors."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_cpl import CPL, IPL, PIQL, PPL, PT, SFT
from tests.conftest import TINY_ALGO_KWARGS

KW = dict(batch_size=8, learning_rate=1e-2, policy_kwargs=dict(net_arch=[16]), seed=0, precision="fp32")


class RecordWeights(BaseCallback):
    """The trained policy's weights after every gradient step (the callback runs after the EMA update)."""

    def __init__(self) -> None:
        super().__init__()
        self.history: list[list[th.Tensor]] = []

    def _on_step(self) -> bool:
        self.history.append([p.detach().clone() for p in self.model.policy.parameters()])
        return True


@pytest.mark.parametrize("algo", [CPL, SFT, PPL, IPL, PIQL, PT], ids=lambda a: a.__name__)
def test_ema_follows_the_polyak_recursion(point_data, algo):
    decay = 0.75
    model = algo("MlpPolicy", "PointGoal-v0", point_data, ema_decay=decay, **{**KW, **TINY_ALGO_KWARGS[algo.__name__]})
    start = [p.detach().clone() for p in model.policy.parameters()]
    record = RecordWeights()
    model.learn(5, callback=record)
    expected = start
    for weights in record.history:  # ema_k = decay * ema_{k-1} + (1 - decay) * theta_k, ema_0 = theta_0
        expected = [decay * e + (1 - decay) * w for e, w in zip(expected, weights)]
    for e, got in zip(expected, model.policy_ema.parameters()):
        th.testing.assert_close(got, e, rtol=1e-6, atol=1e-7)
    # the average is not the trained weights (lr 1e-2, 5 steps)
    assert any(not th.equal(a, b) for a, b in zip(model.policy.parameters(), model.policy_ema.parameters()))


def test_predict_acts_with_the_average_and_save_load_keeps_it(point_data, tmp_path):
    model = CPL("MlpPolicy", "PointGoal-v0", point_data, ema_decay=0.9, **KW).learn(20)
    obs = np.stack([point_data.obs[i, 0] for i in range(6)])
    with th.no_grad():
        ema_action = model.policy_ema.predict(obs, deterministic=True)[0]
        raw_action = model.policy.predict(obs, deterministic=True)[0]
    assert not np.allclose(ema_action, raw_action)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], ema_action)

    model.save(tmp_path / "m.zip")
    loaded = CPL.load(tmp_path / "m.zip")
    assert loaded.ema_decay == 0.9
    for a, b in zip(model.policy_ema.state_dict().values(), loaded.policy_ema.state_dict().values()):
        assert th.equal(a, b)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], ema_action)
    safe = CPL.load_safe(tmp_path / "m.zip", "PointGoal-v0")
    np.testing.assert_array_equal(safe.predict(obs, deterministic=True)[0], ema_action)


def test_without_ema_predict_is_the_policy(point_data):
    model = CPL("MlpPolicy", "PointGoal-v0", point_data, **KW).learn(5)
    assert model.policy_ema is None
    obs = point_data.obs[0, :4]
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], model.policy.predict(obs, deterministic=True)[0])


@pytest.mark.parametrize("bad", [-0.1, 1.0, 1.5, True, "0.9", float("nan")])
def test_bad_ema_decay_is_refused(point_data, bad):
    with pytest.raises(ValueError, match="ema_decay"):
        CPL("MlpPolicy", "PointGoal-v0", point_data, ema_decay=bad, **KW)
