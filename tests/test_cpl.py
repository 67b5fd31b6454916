"""CPL as an SB3 algorithm: it learns the toy task, its loss is load-bearing, save/load, callbacks, errors."""

import csv

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor

import sb3_cpl.cpl.cpl as cpl_module
from sb3_cpl import CPL, DatasetError, PreferenceDataset
from sb3_cpl.common.losses import cpl_loss, segment_advantage
from tests.conftest import success_rate

STEPS = 2000
KW = dict(batch_size=32, learning_rate=1e-3, policy_kwargs=dict(net_arch=[64, 64]), seed=0)

# Measured with the settings above (seed 0, 100 evaluation episodes): see the [core] closing note.
CPL_MIN_SUCCESS = 0.7
MIN_GAP_TO_BC = 0.3


def _train(data, **kw):
    model = CPL("MlpPolicy", "PointGoal-v0", data, **{**KW, **kw})
    return model.learn(STEPS)


@pytest.fixture(scope="module")
def bc_success(point_data):
    return success_rate(_train(point_data, bc_steps=STEPS), n_episodes=100)


def test_cpl_learns_what_bc_cannot(point_data, bc_success):
    cpl = success_rate(_train(point_data), n_episodes=100)
    print(f"toy task success: CPL {cpl:.2f}, BC on all data {bc_success:.2f}")
    assert cpl >= CPL_MIN_SUCCESS
    assert cpl - bc_success >= MIN_GAP_TO_BC


def _padded(data: PreferenceDataset, pad: int = 10) -> PreferenceDataset:
    """Append ``pad`` masked steps whose actions would mislead if counted: winners-to-be head away from the goal."""
    n, length = data.obs.shape[:2]
    last = data.obs[:, -1:]
    obs = np.concatenate([data.obs, np.repeat(last, pad, axis=1)], axis=1)
    to_goal = last[..., 2:] - last[..., :2]
    to_goal /= np.linalg.norm(to_goal, axis=-1, keepdims=True) + 1e-6
    good = (data.score > np.median(data.score))[:, None, None]
    fake = np.where(good, -to_goal, to_goal).clip(-1, 1)
    action = np.concatenate([data.action, np.repeat(fake, pad, axis=1)], axis=1).astype(np.float32)
    mask = np.zeros((n, length + pad), bool)
    mask[:, :length] = True
    return PreferenceDataset(obs, action, pairs=data.pairs, label=data.label, score=data.score, mask=mask)


def test_cpl_respects_the_mask(point_data):
    assert success_rate(_train(_padded(point_data)), n_episodes=100) >= CPL_MIN_SUCCESS


MUTATIONS = {
    # advantage with the wrong sign: A = -alpha * sum log pi
    "wrong_sign": ("segment_advantage", lambda lp, mask, alpha: -segment_advantage(lp, mask, alpha)),
    # lambda ignored: plain Bradley-Terry although contrastive_bias=0.5 is asked for
    "no_lambda": ("cpl_loss", lambda a1, a2, y, contrastive_bias=1.0: cpl_loss(a1, a2, y, 1.0)),
    # padding counted as real steps
    "no_mask": ("segment_advantage", lambda lp, mask, alpha: segment_advantage(lp, th.ones_like(mask), alpha)),
}


@pytest.mark.parametrize("mutation", sorted(MUTATIONS))
def test_learning_test_catches_a_broken_loss(point_data, monkeypatch, mutation):
    """The learning test is only worth having if a broken loss fails it."""
    name, broken = MUTATIONS[mutation]
    monkeypatch.setattr(cpl_module, name, broken)
    data = _padded(point_data) if mutation == "no_mask" else point_data
    assert success_rate(_train(data), n_episodes=100) < CPL_MIN_SUCCESS


def test_rank_mode_and_gaussian_policy_learn(point_data):
    scores_only = PreferenceDataset(point_data.obs, point_data.action, score=point_data.score)
    assert success_rate(_train(scores_only, mode="rank"), n_episodes=50) >= CPL_MIN_SUCCESS
    gauss = _train(point_data, policy_kwargs=dict(net_arch=[64, 64], distribution="gaussian"), alpha=0.1)
    assert success_rate(gauss, n_episodes=50) > 0.0


def test_save_load_gives_identical_actions_without_data(point_data, tmp_path):
    model = CPL("MlpPolicy", "PointGoal-v0", point_data, **{**KW, "policy_kwargs": dict(net_arch=[32], dropout=0.25)})
    model.learn(50)
    model.save(tmp_path / "cpl")
    obs = np.random.default_rng(0).uniform(-1, 1, (64, 4)).astype(np.float32)
    before, _ = model.predict(obs, deterministic=True)
    loaded = CPL.load(tmp_path / "cpl.zip")
    after, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(before, after)
    assert loaded.pref_data is None and loaded.sampler is None
    assert loaded.policy.dropout == 0.25 and loaded.alpha == model.alpha
    with pytest.raises(ValueError, match="no preference data"):
        loaded.learn(1)
    loaded.set_env(gym.make("PointGoal-v0"))
    loaded.set_preference_data(point_data)
    loaded.learn(5, reset_num_timesteps=False)
    assert loaded.num_timesteps == 55


def test_eval_and_checkpoint_callbacks_and_progress_bar(point_data, tmp_path):
    eval_cb = EvalCallback(Monitor(gym.make("PointGoal-v0")), eval_freq=100, n_eval_episodes=5, log_path=str(tmp_path))
    ckpt = CheckpointCallback(save_freq=150, save_path=str(tmp_path / "ckpt"), name_prefix="cpl")
    model = CPL("MlpPolicy", "PointGoal-v0", point_data, **KW)
    model.learn(300, callback=[eval_cb, ckpt], progress_bar=True, log_interval=100)
    evals = np.load(tmp_path / "evaluations.npz")
    assert evals["timesteps"].tolist() == [100, 200, 300]
    assert evals["successes"].shape == (3, 5)
    assert sorted(p.name for p in (tmp_path / "ckpt").iterdir()) == ["cpl_150_steps.zip", "cpl_300_steps.zip"]
    assert not model.policy.training  # the last evaluation's predict() switched dropout off ...
    model.learn(1, reset_num_timesteps=False)
    assert model.policy.training  # ... and the next gradient step switches it back on


def test_validation_split_is_logged(point_data, tmp_path):
    model = CPL("MlpPolicy", "PointGoal-v0", point_data, val_fraction=0.2, **KW)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(200, log_interval=100)
    with open(tmp_path / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2
    for key in ("train/cpl_loss", "train/accuracy", "val/cpl_loss", "val/accuracy", "val/bc_loss", "train/learning_rate"):
        assert rows[-1][key] != "", key
    assert len(model.sampler.dataset) + len(model.val_sampler.dataset) == len(point_data)


class _LrRecorder(BaseCallback):
    """The optimizer's learning rate after each step."""

    def __init__(self, seen: list) -> None:
        super().__init__()
        self.seen = seen

    def _on_step(self) -> bool:
        self.seen.append(self.model.policy.optimizer.param_groups[0]["lr"])
        return True


def test_bc_phase_recreates_optimizer_and_warms_up(point_data, tmp_path):
    model = CPL("MlpPolicy", "PointGoal-v0", point_data, bc_steps=5, lr_warmup_steps=4, **{**KW, "learning_rate": 1e-3})
    model.learn(5)
    bc_optimizer = model.policy.optimizer
    assert not model._bc_done and len(bc_optimizer.state) > 0
    model.learn(1, reset_num_timesteps=False)
    assert model._bc_done and model.policy.optimizer is not bc_optimizer
    lrs = [model.policy.optimizer.param_groups[0]["lr"]]
    for _ in range(4):
        model.learn(1, reset_num_timesteps=False)
        lrs.append(model.policy.optimizer.param_groups[0]["lr"])
    assert lrs == pytest.approx([2.5e-4, 5e-4, 7.5e-4, 1e-3, 1e-3])
    # a later learn() that restarts the step counter does not warm up again: the optimizer is warm since BC ended
    # (before: the first 5 steps at 1e-3, then 2.5e-4 at step 6, as if BC had just ended)
    seen = []
    model.learn(8, reset_num_timesteps=True, callback=_LrRecorder(seen))
    assert seen == pytest.approx([1e-3] * 8) and model._cpl_steps == 13
    model.save(tmp_path / "warm")
    assert CPL.load(tmp_path / "warm")._cpl_steps == 13


def test_kl_reference_is_the_policy_at_the_end_of_bc(point_data, tmp_path):
    model = CPL("MlpPolicy", "PointGoal-v0", point_data, bc_steps=20, kl_reference=True, alpha=0.2, **KW)
    model.learn(20)
    model.learn(1, reset_num_timesteps=False)  # first CPL step freezes the reference
    frozen = {k: v.clone() for k, v in model.ref_policy.state_dict().items()}
    model.learn(30, reset_num_timesteps=False)
    assert all(th.equal(frozen[k], v) for k, v in model.ref_policy.state_dict().items())
    assert not all(th.equal(frozen[k], v) for k, v in model.policy.state_dict().items())
    model.save(tmp_path / "kl")
    loaded = CPL.load(tmp_path / "kl")
    assert all(th.equal(frozen[k], v) for k, v in loaded.ref_policy.state_dict().items())


def test_same_seed_same_weights(point_data):
    a = CPL("MlpPolicy", "PointGoal-v0", point_data, **KW).learn(30)
    b = CPL("MlpPolicy", "PointGoal-v0", point_data, **KW).learn(30)
    for (ka, va), (_, vb) in zip(a.policy.state_dict().items(), b.policy.state_dict().items()):
        assert th.equal(va, vb), ka


class LineWalk(gym.Env):
    """Discrete toy task: walk right from 0 to 8 in at most 16 steps (actions 0 left, 1 right); obs = x / 8."""

    observation_space = spaces.Box(0.0, 1.0, (1,), np.float32)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = 0, 0
        return np.array([self.x / 8], np.float32), {}

    def step(self, action):
        self.x = int(np.clip(self.x + (1 if action == 1 else -1), 0, 8))
        self.t += 1
        success = self.x == 8
        return np.array([self.x / 8], np.float32), float(success), success, self.t >= 16, {"is_success": success}


def test_discrete_actions_learn_from_preferences():
    rng = np.random.default_rng(0)
    n, length = 400, 8
    x, p_right = rng.integers(0, 9, n), rng.uniform(0.0, 0.7, n)  # behaviour mostly walks left
    obs, act = np.zeros((n, length, 1), np.float32), np.zeros((n, length), np.int64)
    for t in range(length):
        obs[:, t, 0] = x / 8
        act[:, t] = rng.random(n) < p_right
        x = np.clip(x + np.where(act[:, t] == 1, 1, -1), 0, 8)
    data = PreferenceDataset(obs, act, score=(act == 1).sum(axis=1).astype(np.float32))
    states = np.arange(9, dtype=np.float32)[:, None] / 8
    kw = dict(mode="rank", batch_size=32, learning_rate=3e-3, policy_kwargs=dict(net_arch=[32, 32]), seed=0)
    model = CPL("MlpPolicy", LineWalk(), data, **kw).learn(300)
    assert model.predict(states, deterministic=True)[0].tolist() == [1] * 9
    assert success_rate(model, env_id=None, env=LineWalk(), n_episodes=3) == 1.0
    bc = CPL("MlpPolicy", LineWalk(), data, bc_steps=300, **kw).learn(300)
    assert bc.predict(states, deterministic=True)[0].tolist() == [0] * 9  # BC copies the majority: left


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(contrastive_bias=0.0), "contrastive_bias"),
        (dict(contrastive_bias=1.5), "contrastive_bias"),
        (dict(alpha=0.0), "alpha"),
        (dict(alpha=-1.0), "alpha"),
        (dict(bc_steps=-1), "bc_steps"),
        (dict(bc_coef=-0.1), "bc_coef"),
        (dict(bc_data="winners"), "bc_data"),
        (dict(kl_reference=True), "kl_reference"),
        (dict(mode="dense"), "mode"),
        (dict(batch_size=5000), "batch_size=5000"),
        (dict(val_fraction=1.0), "val_fraction"),
        (dict(policy_kwargs=dict(dropout=1.0)), "dropout"),
        (dict(policy_kwargs=dict(distribution="beta")), "distribution"),
    ],
)
def test_bad_hyperparameters(point_data, kwargs, match):
    with pytest.raises(ValueError, match=match):
        CPL("MlpPolicy", "PointGoal-v0", point_data, **kwargs)


def test_dataset_that_does_not_fit_the_env(point_data):
    with pytest.raises(DatasetError, match="'obs'.*observation space"):
        CPL("MlpPolicy", "Pendulum-v1", point_data)
    discrete = PreferenceDataset(point_data.obs, np.zeros(point_data.obs.shape[:2], np.int64), score=point_data.score)
    with pytest.raises(DatasetError, match="continuous actions.*discrete"):
        CPL("MlpPolicy", "PointGoal-v0", discrete)


def test_pref_data_as_path(point_data, tmp_path):
    path = point_data.save(tmp_path / "toy.npz")
    model = CPL("MlpPolicy", "PointGoal-v0", str(path), **KW)
    assert len(model.pref_data) == len(point_data)


def test_load_refuses_other_algorithms_and_bad_files(point_data, tmp_path):
    from stable_baselines3 import PPO

    from sb3_cpl import SFT

    PPO("MlpPolicy", "PointGoal-v0", n_steps=16, batch_size=16).save(tmp_path / "ppo")
    with pytest.raises(ValueError, match=r"ppo\.zip: saved by another algorithm \(not sb3_cpl\), not by CPL"):
        CPL.load(tmp_path / "ppo")
    SFT("MlpPolicy", "PointGoal-v0", point_data, **KW).save(tmp_path / "sft")
    with pytest.raises(ValueError, match="saved by SFT, not by CPL"):
        CPL.load(tmp_path / "sft.zip")
    (tmp_path / "junk.zip").write_text("not a zip")
    with pytest.raises(ValueError, match="junk.zip: not an SB3 model"):
        CPL.load(tmp_path / "junk.zip")
    with pytest.raises(FileNotFoundError, match="nothing"):
        CPL.load(tmp_path / "nothing")


class _StopAt(BaseCallback):
    def __init__(self, step: int):
        super().__init__()
        self.step = step

    def _on_step(self) -> bool:
        return self.num_timesteps < self.step


@pytest.mark.parametrize("bc_steps", [0, 30])
def test_resume_from_checkpoint_repeats_the_uninterrupted_run(point_data, tmp_path, bc_steps):
    """Optimizer state, step counter, BC/CPL phase, lr schedule and random streams all survive save/load."""
    kw = {**KW, "policy_kwargs": dict(net_arch=[32], dropout=0.1), "bc_steps": bc_steps, "lr_warmup_steps": 20}
    kw["learning_rate"] = lambda progress: 1e-3 * progress  # a schedule: resuming must keep its progress
    straight = CPL("MlpPolicy", "PointGoal-v0", point_data, **kw).learn(80)
    ckpt = CheckpointCallback(save_freq=40, save_path=str(tmp_path), name_prefix="run")
    # the same 80-step run, interrupted right after its checkpoint at step 40
    CPL("MlpPolicy", "PointGoal-v0", point_data, **kw).learn(80, callback=[ckpt, _StopAt(40)])
    # the lambda schedule exists only pickled: exact resumption of your own run needs trust_pickle=True
    resumed = CPL.load(tmp_path / "run_40_steps.zip", env=gym.make("PointGoal-v0"), trust_pickle=True)
    resumed.set_preference_data(point_data)
    resumed.learn(40, reset_num_timesteps=False)
    assert resumed.num_timesteps == 80
    for (key, a), (_, b) in zip(straight.policy.state_dict().items(), resumed.policy.state_dict().items()):
        assert th.equal(a, b), key


def test_validation_metrics_weight_each_chunk_by_its_pairs(point_data):
    """A validation set of 300 pairs is scored in chunks of 256 and 44: the mean is over pairs, not chunks."""
    model = CPL("MlpPolicy", "PointGoal-v0", point_data, **{**KW, "val_fraction": 0.0})
    big = [({"cpl_loss": th.tensor(1.0)}, 256), ({"cpl_loss": th.tensor(2.0)}, 44)]
    assert model._mean_over(big)["cpl_loss"] == pytest.approx((256 * 1.0 + 44 * 2.0) / 300)
    assert model._mean_over([{"x": 1.0}, {"x": float("nan")}, {"x": 3.0}])["x"] == 2.0  # unweighted, NaNs skipped
