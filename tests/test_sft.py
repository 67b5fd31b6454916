"""SFT (BC on preferred segments) and plain BC, on the same data and API as CPL."""

import numpy as np

from sb3_cpl import SFT
from tests.conftest import success_rate

KW = dict(batch_size=32, learning_rate=1e-3, policy_kwargs=dict(net_arch=[64, 64]), seed=0)


def test_sft_beats_bc_on_all_data(point_data):
    sft = success_rate(SFT("MlpPolicy", "PointGoal-v0", point_data, **KW).learn(2000), n_episodes=100)
    bc = success_rate(SFT("MlpPolicy", "PointGoal-v0", point_data, bc_data="all", **KW).learn(2000), n_episodes=100)
    print(f"toy task success: SFT {sft:.2f}, BC {bc:.2f}")
    assert sft > bc


def test_sft_save_load_and_validation(point_data, tmp_path):
    model = SFT("MlpPolicy", "PointGoal-v0", point_data, val_fraction=0.2, **KW)
    model.learn(20, log_interval=10)
    model.save(tmp_path / "sft.zip")
    obs = np.random.default_rng(0).uniform(-1, 1, (16, 4)).astype(np.float32)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], SFT.load(tmp_path / "sft").predict(obs, True)[0])
    assert np.isfinite(model.validation_metrics()["val/bc_loss"])
