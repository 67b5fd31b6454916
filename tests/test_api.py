"""One API across CPL, SFT, P-IQL and PPO-RLHF: the data argument, precision / chunk_size, reward-model options
and restore, load_safe; and the small shared pieces (action scaling, NaN-skipping mean, the validation split)."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env

from sb3_cpl import CPL, IPL, PIQL, PPL, PPORLHF, PT, SFT, PreferenceRewardModel
from sb3_cpl.common.offline import OPTION_NAMES, OfflineOptions
from sb3_cpl.common.step import make_samplers, resolve_mode
from sb3_cpl.common.utils import nanmean, scale_action
from sb3_cpl.data.named import env_id_of, resolve
from sb3_cpl.data.toy import make_point_dataset
from sb3_cpl.envs.point import PointGoalEnv
from sb3_cpl.reward.model import REWARD_KWARGS, reward_model_options

ALGOS = [CPL, SFT, PIQL, PPORLHF]
OBS = np.random.default_rng(0).uniform(-1, 1, (32, 4)).astype(np.float32)


def tiny(algo: type) -> dict:
    """The smallest settings of each algorithm (a few steps on 16-unit networks)."""
    kw: dict = dict(policy_kwargs=dict(net_arch=[16]), seed=0)
    if algo in (CPL, SFT):
        kw.update(batch_size=8, learning_rate=1e-3)
    if algo is PIQL:
        kw.update(batch_size=8, iql_batch_size=16, reward_steps=3, critic_net_arch=[16], reward_kwargs=dict(net_arch=[16]))
    if algo is PPORLHF:
        kw.update(reward_steps=3, bc_steps=3, bc_batch_size=4, reward_val_fraction=0.0, reward_kwargs=dict(net_arch=[16]))
        kw.update(n_steps=32, batch_size=32)
    return kw


@pytest.fixture(scope="module")
def data():
    return make_point_dataset(n_episodes=20, n_pairs=100, seed=0)


# ---------------------------------------------------------------------- the shared options
@pytest.mark.parametrize("algo", [CPL, SFT, IPL, PIQL, PPL, PT])
def test_an_unknown_keyword_is_a_type_error_naming_it_and_the_algorithm(algo, data):
    """The options every offline algorithm takes as ``**kwargs`` (:class:`OfflineOptions`) refuse a keyword that is
    neither one of them nor the algorithm's own, as Python refuses an unexpected keyword argument."""
    name = rf"^{algo.__name__}\.__init__\(\) got an unexpected keyword argument"
    with pytest.raises(TypeError, match=rf"{name} 'batch_sise' \(did you mean 'batch_size'\?\)$"):
        algo("MlpPolicy", "PointGoal-v0", data, batch_sise=8)
    with pytest.raises(TypeError, match=rf"{name} 'bogus'$"):
        algo("MlpPolicy", "PointGoal-v0", data, bogus=1, seed=0)
    assert set(OPTION_NAMES) <= set(algo.constructor_names())


def test_ppl_refuses_the_cpl_parameters_it_does_not_take(data):
    """PPL passes its options on to CPL's constructor: CPL's own ``relabel`` and ``kl_reference`` stay refused."""
    for key, value in (("relabel", {}), ("kl_reference", True)):
        with pytest.raises(TypeError, match=f"PPL.__init__\\(\\) got an unexpected keyword argument '{key}'"):
            PPL("MlpPolicy", "PointGoal-v0", data, **{key: value})


class _SmallBatches(CPL):
    default_options = OfflineOptions(batch_size=8, ema_decay=0.5)


@pytest.mark.parametrize(
    ("algo", "defaults"),
    [
        (CPL, dict(learning_rate=1e-4, batch_size=96, precision="auto", chunk_size=32)),
        (IPL, dict(learning_rate=3e-4, batch_size=16, precision="fp32", chunk_size=None)),
        (PIQL, dict(learning_rate=3e-4, batch_size=96, precision="fp32", chunk_size=None, reward_schedule="joint")),
        (PT, dict(learning_rate=3e-4, batch_size=96, reward_schedule="sequential", reward_normalization="length")),
        (_SmallBatches, dict(learning_rate=1e-4, batch_size=8, ema_decay=0.5, chunk_size=32)),
    ],
)
def test_class_level_defaults_are_what_an_instance_gets_unless_given(algo, defaults, data):
    """A class's ``default_options`` (over its bases') and PT's ``default_reward_*`` are an instance's values when the
    caller gives none, and the caller's value wins when given."""
    build = dict(_init_setup_model=False)
    model = algo("MlpPolicy", "PointGoal-v0", data, **build)
    assert {key: getattr(model, key) for key in defaults} == defaults
    assert {k: v for k, v in algo.option_defaults().items() if k in defaults} == {
        k: v for k, v in defaults.items() if k in OPTION_NAMES
    }
    given = dict(learning_rate=5e-4, batch_size=4, precision="bf16", chunk_size=2, ema_decay=0.25)
    if algo in (PIQL, PT):
        given.update(reward_schedule="joint" if algo is PT else "sequential", reward_normalization="standardize")
    model = algo("MlpPolicy", "PointGoal-v0", data, **given, **build)
    assert {key: getattr(model, key) for key in given} == given
    assert CPL.option_defaults()["batch_size"] == 96  # a subclass's defaults leave its base's as they are


# ---------------------------------------------------------------------- the data argument
def test_resolve_checks_pref_data_the_same_way_for_every_kind_of_env():
    """``resolve`` is the one check of ``pref_data``: ``auto`` needs an env made from a gymnasium id, of any kind."""
    assert env_id_of("PointGoal-v0") == "PointGoal-v0"
    assert env_id_of(gym.make("PointGoal-v0")) == "PointGoal-v0"
    assert env_id_of(make_vec_env("PointGoal-v0", n_envs=2)) == "PointGoal-v0"
    with pytest.raises(ValueError, match="needs an env created from a gymnasium id"):
        env_id_of(None)
    data = make_point_dataset(n_episodes=2, n_pairs=2, seed=0)
    assert resolve(data, None) is data
    assert len(resolve("toy", None)) > 0
    with pytest.raises(ValueError, match="needs an env created from a gymnasium id"):
        resolve("auto", None)
    with pytest.raises(TypeError, match="pref_data must be a PreferenceDataset.*got int"):
        resolve(3, "PointGoal-v0")  # type: ignore[arg-type]


def _outcome(fn):
    try:
        return ("ok", len(fn().pref_data))
    except Exception as e:  # the same exception, with the same message, is the point
        return (type(e).__name__, str(e))


@pytest.mark.parametrize("algo", [SFT, PIQL, PPORLHF])
def test_auto_and_names_mean_the_same_for_the_four(algo, data, tmp_path):
    """``auto`` is refused by none and means what it means for CPL; a path and a name load the same data."""
    kw = tiny(algo)
    assert _outcome(lambda: algo("MlpPolicy", "PointGoal-v0", pref_data="auto", **kw)) == _outcome(
        lambda: CPL("MlpPolicy", "PointGoal-v0", pref_data="auto", **tiny(CPL))
    )
    data.save(tmp_path / "d.npz")
    by_path = algo("MlpPolicy", "PointGoal-v0", pref_data=tmp_path / "d.npz", **kw)
    np.testing.assert_array_equal(by_path.pref_data.obs, data.obs)
    by_name = algo("MlpPolicy", "PointGoal-v0", pref_data="toy", **kw)
    assert len(by_name.pref_data) == len(CPL("MlpPolicy", "PointGoal-v0", pref_data="toy", **tiny(CPL)).pref_data)
    with pytest.raises(TypeError, match="pref_data must be"):
        algo("MlpPolicy", "PointGoal-v0", pref_data=[1, 2], **kw)
    with pytest.raises(ValueError, match="pref_data='auto' needs an env created from a gymnasium id"):
        algo("MlpPolicy", make_vec_env(lambda: PointGoalEnv(), n_envs=1), pref_data="auto", **kw)


# ---------------------------------------------------------------------- precision / chunk_size
@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize(
    ("kwargs", "match"), [(dict(precision="fp16"), "precision must be one of"), (dict(chunk_size=0), "chunk_size")]
)
def test_precision_and_chunk_size_are_checked_alike(algo, data, kwargs, match):
    with pytest.raises(ValueError, match=match):
        algo("MlpPolicy", "PointGoal-v0", pref_data=data, **tiny(algo), **kwargs)


def _piql_one_iql_step(data, rm, **kwargs):
    model = PIQL("MlpPolicy", "PointGoal-v0", pref_data=data, **{**tiny(PIQL), "reward_steps": 0}, reward_model=rm, **kwargs)
    model.learn(1)
    return model


def test_piql_actor_chunks_give_the_gradient_of_the_whole_batch(data):
    rm = PreferenceRewardModel(gym.make("PointGoal-v0").observation_space, gym.make("PointGoal-v0").action_space, [16], seed=0)
    rm.fit(data, 5, val_fraction=0.0)
    whole, chunked = _piql_one_iql_step(data, rm), _piql_one_iql_step(data, rm, chunk_size=5)  # 16 = 5 + 5 + 5 + 1
    for a, b in zip(whole.policy.parameters(), chunked.policy.parameters()):
        th.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    moved = any(
        not th.equal(a, b)
        for a, b in zip(whole.policy.parameters(), PIQL("MlpPolicy", "PointGoal-v0", **tiny(PIQL)).policy.parameters())
    )
    assert moved  # one actor step was taken


def test_piql_bf16_runs_the_actor_under_autocast(data, monkeypatch):
    rm = PreferenceRewardModel(gym.make("PointGoal-v0").observation_space, gym.make("PointGoal-v0").action_space, [16], seed=0)
    seen: list[bool] = []
    model = PIQL(
        "MlpPolicy", "PointGoal-v0", pref_data=data, **{**tiny(PIQL), "reward_steps": 0}, reward_model=rm, precision="bf16"
    )
    log_prob = model.policy.log_prob

    def spy(obs, act):
        seen.append(th.is_autocast_enabled("cpu"))
        return log_prob(obs, act)

    monkeypatch.setattr(model.policy, "log_prob", spy)
    model.learn(1)
    assert seen == [True]
    assert _piql_one_iql_step(data, rm).resolved_precision == "fp32"  # P-IQL's default keeps fp32


def test_piql_bf16_runs_the_critics_and_value_net_under_autocast_and_stays_near_fp32(data, monkeypatch):
    """precision bf16: Q, target Q and V forward passes autocast (fp32: none do); losses stay fp32 and one step's
    critic update is within bf16 rounding of the fp32 step's."""
    rm = PreferenceRewardModel(gym.make("PointGoal-v0").observation_space, gym.make("PointGoal-v0").action_space, [16], seed=0)
    rm.fit(data, 5, val_fraction=0.0)
    models = {}
    for precision in ("fp32", "bf16"):
        model = PIQL(
            "MlpPolicy", "PointGoal-v0", pref_data=data, **{**tiny(PIQL), "reward_steps": 0}, reward_model=rm,
            precision=precision,
        )  # fmt: skip
        seen: dict[str, list[bool]] = {"critic": [], "critic_target": [], "value_net": []}
        for name in seen:
            net = getattr(model, name)
            forward = net.forward

            def spy(*args, _forward=forward, _log=seen[name], **kw):
                _log.append(th.is_autocast_enabled("cpu"))
                return _forward(*args, **kw)

            monkeypatch.setattr(net, "forward", spy)
        model.learn(1)
        want = precision == "bf16"
        assert seen == {"critic": [want], "critic_target": [want], "value_net": [want, want]}
        models[precision] = model
    moved = 0.0
    initial = PIQL("MlpPolicy", "PointGoal-v0", **tiny(PIQL)).critic.parameters()
    for a, b, c in zip(models["fp32"].critic.parameters(), models["bf16"].critic.parameters(), initial):
        assert a.dtype == b.dtype == th.float32
        th.testing.assert_close(a, b, rtol=0, atol=5e-3)  # Adam's first step moves each weight by about lr = 1e-3
        moved = max(moved, float((a - c).detach().abs().max()))
    assert moved > 1e-4  # the critic did take a step


def test_ppo_rlhf_bc_chunks_give_the_gradient_of_the_whole_batch(data):
    models = []
    for chunk_size in (None, 3):  # bc_batch_size 4 = 3 + 1 segments
        model = PPORLHF("MlpPolicy", "PointGoal-v0", pref_data=data, **{**tiny(PPORLHF), "bc_steps": 2}, chunk_size=chunk_size)
        model.fit_reference_policy()
        models.append(model)
    for a, b in zip(models[0].policy.parameters(), models[1].policy.parameters()):
        th.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


# ---------------------------------------------------------------------- reward-model options and restore
def test_reward_kwargs_one_set_checked_in_one_place():
    assert REWARD_KWARGS == (
        "net_arch",
        "n_ensemble",
        "activation_fn",
        "learning_rate",
        "weight_decay",
        "batch_size",
        "mode",
        "segment_length",
    )
    kw, fitted = reward_model_options(dict(net_arch=[8], segment_length=10), None)
    assert kw == dict(net_arch=[8], segment_length=10) and fitted is None
    kw, _ = reward_model_options(
        dict(net_arch=[8], batch_size=32), batching=dict(batch_size=32, mode="auto", segment_length=None)
    )
    assert kw == dict(net_arch=[8], batch_size=32, mode="auto", segment_length=None)
    with pytest.raises(ValueError, match=r"reward_kwargs\['batch_size'\]=16 disagrees with batch_size=32"):
        reward_model_options(dict(batch_size=16), batching=dict(batch_size=32))
    for algo in (PIQL, PPORLHF):
        with pytest.raises(ValueError, match="unknown reward_kwargs.*known: \\['net_arch'"):
            algo("MlpPolicy", "PointGoal-v0", reward_kwargs=dict(hidden=[3]))


def test_piql_takes_the_batching_keys_as_its_own(data):
    model = PIQL(
        "MlpPolicy", "PointGoal-v0", pref_data=data, **{**tiny(PIQL), "reward_kwargs": dict(net_arch=[16], batch_size=8)}
    )
    assert model.reward_model.batch_size == 8 == model.sampler.batch_size
    with pytest.raises(ValueError, match="disagrees with batch_size=8"):
        PIQL("MlpPolicy", "PointGoal-v0", **{**tiny(PIQL), "reward_kwargs": dict(batch_size=32)})


@pytest.mark.parametrize("algo", [PIQL, PPORLHF])
def test_a_fitted_reward_model_comes_back_with_its_optimizer_state(algo, data, tmp_path):
    env = gym.make("PointGoal-v0")
    rm = PreferenceRewardModel(env.observation_space, env.action_space, [16], n_ensemble=2, learning_rate=1e-3, seed=1)
    rm.fit(data, 4, val_fraction=0.0)
    rm.save(tmp_path / "rm.zip")
    for given in (rm, tmp_path / "rm.zip"):
        model = algo("MlpPolicy", "PointGoal-v0", pref_data=data, **{**tiny(algo), "reward_steps": 0}, reward_model=given)
        assert model.reward_model.n_ensemble == 2 and model.reward_model.n_updates == 4
        mine, theirs = model.reward_model.optimizer.state_dict(), rm.optimizer.state_dict()
        assert mine["param_groups"][0]["lr"] == 1e-3 and len(mine["state"]) == len(theirs["state"]) > 0
        for key, state in theirs["state"].items():
            for name in ("exp_avg", "exp_avg_sq", "step"):
                assert th.equal(mine["state"][key][name], state[name])
        np.testing.assert_array_equal(model.reward_model.predict(OBS, OBS[:, :2]), rm.predict(OBS, OBS[:, :2]))


# ---------------------------------------------------------------------- load_safe for the four
@pytest.mark.parametrize("algo", ALGOS)
def test_load_safe_for_the_four_predicts_as_load(algo, data, tmp_path, monkeypatch):
    kw = tiny(algo)
    if algo is PPORLHF:
        kw["clip_range"] = 0.3
    model = algo("MlpPolicy", "PointGoal-v0", pref_data=data, **kw).learn(32 if algo is PPORLHF else 4)
    model.save(tmp_path / "m")
    expected = algo.load(tmp_path / "m").predict(OBS, deterministic=True)[0]
    import cloudpickle

    def refuse(*args, **kwargs):
        raise AssertionError("load_safe unpickled something")

    for mod in (pickle, cloudpickle):
        monkeypatch.setattr(mod, "loads", refuse)
    safe = algo.load_safe(tmp_path / "m.zip", "PointGoal-v0")
    np.testing.assert_array_equal(safe.predict(OBS, deterministic=True)[0], expected)
    assert safe.num_timesteps == model.num_timesteps
    if algo is PPORLHF:
        assert safe.clip_range(1.0) == 0.3 and (safe.reward_loc, safe.reward_scale) == (model.reward_loc, model.reward_scale)
        assert safe.env.reward_loc == model.reward_loc  # the learned-reward wrapper has the fitted normalization
        for a, b in zip(model.ref_policy.state_dict().values(), safe.ref_policy.state_dict().values()):
            assert th.equal(a, b)
        with pytest.raises(ValueError, match="saved by PPORLHF, not by CPL"):
            CPL.load(tmp_path / "m")


# ---------------------------------------------------------------------- the small shared pieces
def test_scale_action_maps_the_bounds_to_minus_one_one():
    box = spaces.Box(np.array([-2.0, 0.0], dtype=np.float32), np.array([2.0, 4.0], dtype=np.float32))
    out = scale_action(box, np.array([[1.0, 3.0], [-2.0, 4.0]]))
    np.testing.assert_array_equal(out, np.array([[0.5, 0.5], [-1.0, 1.0]], dtype=np.float32))
    assert out.dtype == np.float32
    discrete = np.array([0, 2])
    assert scale_action(spaces.Discrete(3), discrete) is discrete and scale_action(None, discrete) is discrete


def test_nanmean_skips_nan_and_gives_nan_for_none():
    assert nanmean([1.0, float("nan"), 4.0]) == 2.5
    assert np.isnan(nanmean([float("nan")])) and np.isnan(nanmean([]))


def test_make_samplers_holds_out_segments_and_sizes_the_validation_batches(data):
    sampler, val = make_samplers(data, 8, val_fraction=0.2, mode="auto", seed=3)
    train_part, val_part = data.split(0.2, seed=3)
    assert val is not None and len(sampler) == len(train_part) and len(val) == len(val_part)
    assert sampler.mode == val.mode == resolve_mode("auto", data) == "comparison"
    assert val.batch_size == min(8, val_part.num_pairs) and sampler.batch_size == 8
    assert make_samplers(data, 8)[1] is None


def test_ppo_rlhf_files_from_before_algorithm_name_still_load(data, tmp_path):
    import json
    import zipfile

    model = PPORLHF("MlpPolicy", "PointGoal-v0", pref_data=data, **tiny(PPORLHF))
    model.save(tmp_path / "new.zip")
    with zipfile.ZipFile(tmp_path / "new.zip") as src, zipfile.ZipFile(tmp_path / "old.zip", "w") as dst:
        for name in src.namelist():
            content = src.read(name)
            if name == "data":
                saved = json.loads(content)
                del saved["algorithm_name"]
                content = json.dumps(saved).encode()
            dst.writestr(name, content)
    expected = model.predict(OBS, deterministic=True)[0]
    for loader in (PPORLHF.load, lambda p: PPORLHF.load_safe(p, "PointGoal-v0")):
        np.testing.assert_array_equal(loader(tmp_path / "old.zip").predict(OBS, deterministic=True)[0], expected)
    with pytest.raises(ValueError, match="not by SFT"):
        SFT.load(tmp_path / "old.zip")
