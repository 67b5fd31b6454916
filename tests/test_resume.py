"""A training run killed with SIGKILL resumes from its last checkpoint and ends where the uninterrupted run ends."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import gymnasium as gym
import pytest
import torch as th

from sb3_cpl import CPL
from sb3_cpl.data.toy import make_point_dataset

TOTAL, EVERY = 600, 100
KW = dict(batch_size=16, learning_rate=1e-3, policy_kwargs=dict(net_arch=[32, 32]), bc_steps=150, lr_warmup_steps=50, seed=0)

SCRIPT = textwrap.dedent(
    f"""
    import time, torch
    torch.set_num_threads(1)
    from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
    from sb3_cpl import CPL
    from sb3_cpl.data.toy import make_point_dataset

    class Slow(BaseCallback):  # leave the parent time to kill the run mid-way
        def _on_step(self):
            time.sleep(0.01)
            return True

    data = make_point_dataset(n_episodes=60, n_pairs=400, seed=0)
    model = CPL("MlpPolicy", "PointGoal-v0", data, **{KW!r})
    model.learn({TOTAL}, callback=[CheckpointCallback({EVERY}, "ckpt", name_prefix="run"), Slow()])
    """
)


@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL")
def test_sigkilled_run_resumes_to_the_same_weights(tmp_path: Path):
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT], cwd=tmp_path, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while not (tmp_path / "ckpt" / f"run_{3 * EVERY}_steps.zip").exists():
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:] if proc.stderr else "the run died"
        assert time.time() < deadline, "no checkpoint in time"
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    steps = sorted(int(p.name.split("_")[1]) for p in (tmp_path / "ckpt").glob("run_*_steps.zip"))
    assert steps[-1] < TOTAL  # it really was interrupted
    latest = CPL.load(tmp_path / "ckpt" / f"run_{steps[-1]}_steps.zip", env=gym.make("PointGoal-v0"))
    data = make_point_dataset(n_episodes=60, n_pairs=400, seed=0)
    latest.set_preference_data(data)
    latest.learn(TOTAL - latest.num_timesteps, reset_num_timesteps=False)
    assert latest.num_timesteps == TOTAL
    th.set_num_threads(1)
    straight = CPL("MlpPolicy", "PointGoal-v0", data, **KW).learn(TOTAL)
    for (key, a), (_, b) in zip(straight.policy.state_dict().items(), latest.policy.state_dict().items()):
        assert th.equal(a, b), key


WRITER = textwrap.dedent(
    """
    import numpy as np
    from sb3_cpl import PreferenceDataset

    rng = np.random.default_rng(0)
    n = 2000
    data = PreferenceDataset(rng.standard_normal((n, 64, 39), dtype=np.float32),
                             rng.uniform(-1, 1, (n, 64, 4)).astype(np.float32), score=np.arange(n, dtype=np.float32))
    i = 0
    while True:  # overwrite the same file until killed
        data.metadata["generation"] = i
        data.save("data.npz")
        i += 1
    """
)


@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL")
def test_killed_writer_leaves_a_valid_dataset(tmp_path: Path):
    from sb3_cpl import PreferenceDataset

    proc = subprocess.Popen([sys.executable, "-c", WRITER], cwd=tmp_path, stderr=subprocess.PIPE)
    deadline = time.time() + 60
    while not (tmp_path / "data.npz").exists():
        assert proc.poll() is None and time.time() < deadline
        time.sleep(0.02)
    time.sleep(0.5)  # now it is (most likely) in the middle of another save
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    data = PreferenceDataset.load(tmp_path / "data.npz")  # the last complete save, never a partial file
    assert len(data) == 2000 and data.metadata["generation"] >= 0


def test_a_model_without_a_seed_holds_out_the_same_segments_after_a_reload(tmp_path: Path):
    # the split was drawn again at each set_preference_data: 10 of the 12 validation segments after the reload
    # had been trained on
    data = make_point_dataset(n_episodes=30, n_pairs=400, seed=0)
    kw = dict(batch_size=8, learning_rate=1e-3, policy_kwargs=dict(net_arch=[16]), val_fraction=0.2)  # no seed

    def segments(sampler) -> set[bytes]:
        return {sampler.obs[i].cpu().numpy().tobytes() for i in range(len(sampler))}

    model = CPL("MlpPolicy", "PointGoal-v0", data, **kw)
    model.learn(5, log_interval=None)
    model.save(tmp_path / "m.zip")
    for loaded in (CPL.load(tmp_path / "m.zip"), CPL.load_safe(tmp_path / "m.zip", "PointGoal-v0")):
        loaded.set_preference_data(data)
        assert segments(loaded.val_sampler) == segments(model.val_sampler)
        assert not segments(loaded.val_sampler) & segments(model.sampler)
    other = CPL("MlpPolicy", "PointGoal-v0", data, **kw)  # another unseeded model draws its own split
    assert other._split_seed != model._split_seed


def test_progress_bar_and_step_numbers_without_an_env(tmp_path: Path, capsys):
    from stable_baselines3.common.callbacks import EvalCallback

    from sb3_cpl.common.checks import NonFiniteLossError

    data = make_point_dataset(n_episodes=10, n_pairs=60, seed=0)
    CPL("MlpPolicy", "PointGoal-v0", data, batch_size=8, policy_kwargs=dict(net_arch=[16]), seed=0).save(tmp_path / "m")
    model = CPL.load(tmp_path / "m.zip")  # no env: SB3's progress bar read training_env.num_envs and asserted
    model.set_preference_data(data)
    model.learn(7, progress_bar=True, reset_num_timesteps=False)
    assert model.num_timesteps == 7
    with pytest.raises(ValueError, match="has no env, and a callback needs one"):
        model.learn(2, callback=EvalCallback(gym.make("PointGoal-v0"), eval_freq=1))
    with th.no_grad():
        for p in model.policy.parameters():
            p.fill_(float("nan"))
    with pytest.raises(NonFiniteLossError, match="stopped at gradient step 1: .* every step up to 1 "):  # not 8
        model.learn(3, log_interval=1)


def test_a_validation_split_without_pairs_names_val_fraction():
    # episodes are held out whole: with few pairs, those of the held-out episodes may hold none (it said "the
    # dataset has no pairs, use mode='rank'")
    data = make_point_dataset(n_episodes=30, n_pairs=20, seed=0)
    with pytest.raises(ValueError, match=r"val_fraction=0.1: the \d+ held-out segments hold no complete pair of the"):
        CPL("MlpPolicy", "PointGoal-v0", data, val_fraction=0.1, seed=0, batch_size=8, policy_kwargs=dict(net_arch=[16]))
