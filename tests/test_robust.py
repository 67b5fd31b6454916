"""Bad input and untrusted files: unknown env ids, non-finite losses, hyperparameter ranges, loading a model
without unpickling, and seeded runs that repeat exactly.

The dataset cases of the [robust] issue (shapes, dtypes, NaN/inf, labels, pairs, empty data, truncated, pickled
and unknown-version files, space mismatches) are in tests/test_dataset.py and tests/test_cpl.py.
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import os
import pickle
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.logger import KVWriter, Logger

from sb3_cpl import CPL, PIQL, SFT
from sb3_cpl.common.checks import NonFiniteLossError
from sb3_cpl.data.toy import make_point_dataset
from sb3_cpl.envs.point import PointGoalEnv
from sb3_cpl.envs.registry import UnknownEnvIdError
from sb3_cpl.io.safe_load import UnsafeModelError

TINY = dict(batch_size=8, learning_rate=1e-3, policy_kwargs=dict(net_arch=[16]), seed=0)
PIQL_TINY = dict(iql_batch_size=16, reward_steps=3, critic_net_arch=[16], reward_kwargs=dict(net_arch=[16]))
OBS = np.random.default_rng(0).uniform(-1, 1, (64, 4)).astype(np.float32)


@pytest.fixture(scope="module")
def data():
    return make_point_dataset(n_episodes=20, n_pairs=100, seed=0)


def _make(algo, data, **kw):
    extra = PIQL_TINY if algo is PIQL else {}
    return algo("MlpPolicy", "PointGoal-v0", data, **{**TINY, **extra, **kw})


# ---------------------------------------------------------------------- unknown env ids
@pytest.mark.parametrize("algo", [CPL, SFT, PIQL])
@pytest.mark.parametrize(("env_id", "close"), [("drawer-opn-v3", "drawer-open-v3"), ("pointgoal-v0", "PointGoal-v0")])
def test_unknown_env_id_suggests_close_registered_ids(data, algo, env_id, close):
    with pytest.raises(UnknownEnvIdError, match=f"unknown environment id '{env_id}'; did you mean '{close}'") as err:
        algo("MlpPolicy", env_id, data)
    assert isinstance(err.value, gym.error.UnregisteredEnv) and isinstance(err.value, ValueError)


def test_unknown_env_id_without_close_ids():
    with pytest.raises(UnknownEnvIdError, match="'zzzzzz-v0' \\(no registered id is close\\)"):
        CPL("MlpPolicy", "zzzzzz-v0")


@pytest.mark.parametrize("command", ["collect", "train", "enjoy", "record"])
def test_cli_unknown_env_id_suggests_close_ids(command, tmp_path, monkeypatch, capsys):
    from sb3_cpl.cli import main

    monkeypatch.chdir(tmp_path)
    argv = [command, "--env", "drawer-opn-v3"] + (["--out", "x.npz"] if command == "collect" else ["--algo", "cpl"])
    message = "unknown environment id 'drawer-opn-v3'; did you mean 'drawer-open-v3'"
    if command == "collect":  # sb3-cpl collect reports the error and exits with status 2
        assert main(argv) == 2
        assert message in capsys.readouterr().err
    else:  # the zoo commands: one line on stderr, exit status 1; the exception itself with SB3_CPL_DEBUG=1
        monkeypatch.delenv("SB3_CPL_DEBUG", raising=False)
        assert main(argv) == 1
        err = capsys.readouterr().err
        assert err.startswith(f"sb3-cpl {command}: error: ") and message in err and len(err.strip().splitlines()) == 1
        monkeypatch.setenv("SB3_CPL_DEBUG", "1")
        with pytest.raises(UnknownEnvIdError, match=message):
            main(argv)


def test_named_dataset_with_unknown_env_id_suggests_close_ids():
    from sb3_cpl.data.named import load_named

    with pytest.raises(ValueError, match="unknown environment id 'drawer-opn-v3'; did you mean 'drawer-open-v3'"):
        load_named("drawer-opn-v3:dense")


# ---------------------------------------------------------------------- non-finite losses
def _poison(module: th.nn.Module) -> None:
    with th.no_grad():
        next(module.parameters()).fill_(float("nan"))


@pytest.mark.parametrize(("bc_steps", "term"), [(0, "cpl_loss"), (10, "bc_loss")])
def test_nan_loss_stops_cpl_naming_the_step_and_the_term(data, bc_steps, term):
    model = _make(CPL, data, bc_steps=bc_steps).learn(3)
    _poison(model.policy)
    before = {k: v.clone() for k, v in model.policy.optimizer.state_dict()["state"][0].items()}
    # the check runs on the device and is read back at the log dump (here: the end of learn), when every step of
    # the interval had been skipped: training cannot go on
    match = f"CPL: training stopped at gradient step 4: {term} = nan is not finite .*every step up to 8"
    with pytest.raises(NonFiniteLossError, match=match):
        model.learn(5, reset_num_timesteps=False)
    assert model.num_timesteps == 8
    after = model.policy.optimizer.state_dict()["state"][0]
    assert all(th.equal(before[k], after[k]) for k in before), "an update was made with the NaN loss"


def test_nan_loss_stops_sft(data):
    model = _make(SFT, data)
    _poison(model.policy)
    with pytest.raises(NonFiniteLossError, match="SFT: training stopped at gradient step 1: bc_loss = nan"):
        model.learn(5)
    assert isinstance(NonFiniteLossError("x"), FloatingPointError)


@pytest.mark.parametrize(
    ("steps_before", "network", "term"),
    [
        (0, "reward_model.net", "reward_loss = nan is not finite \\(no update was made with it\\)"),
        (3, "value_net", "v_loss = nan.* is not finite \\(no update was made with it\\)"),  # and Q's, the actor's
        (3, "critic", "q_loss = nan"),
        (3, "policy", "actor_loss = nan"),
    ],
)
def test_nan_loss_stops_piql_in_each_phase(data, steps_before, network, term):
    model = _make(PIQL, data)
    if steps_before:
        model.learn(steps_before)
    obj = model
    for part in network.split("."):
        obj = getattr(obj, part)
    _poison(obj)
    before = {k: v.clone() for k, v in obj.state_dict().items()}
    with pytest.raises(NonFiniteLossError, match=f"PIQL: training stopped at gradient step {steps_before + 1}: {term}"):
        model.learn(3, reset_num_timesteps=steps_before == 0)
    # no step was taken with the NaN loss (the reward model's update was applied before the check, until session 22)
    assert all(th.allclose(before[k], v, rtol=0, atol=0, equal_nan=True) for k, v in obj.state_dict().items())


# ---------------------------------------------------------------------- hyperparameter ranges
@pytest.mark.parametrize(
    ("algo", "kwargs", "match"),
    [
        (CPL, dict(alpha=float("inf")), "alpha must be a finite number > 0"),
        (CPL, dict(alpha=float("nan")), "alpha must be a finite number > 0"),
        (CPL, dict(contrastive_bias=float("nan")), "contrastive_bias"),
        (CPL, dict(learning_rate=0.0), "learning_rate must be a finite number > 0"),
        (SFT, dict(learning_rate=-1e-3), "learning_rate must be a finite number > 0"),
        (PIQL, dict(learning_rate=float("nan")), "learning_rate must be a finite number > 0"),
        (SFT, dict(batch_size=10_000), "batch_size=10000 must lie in"),
        (PIQL, dict(batch_size=10_000), "batch_size=10000 must lie in"),
        (CPL, dict(batch_size=10_000, mode="rank"), "batch_size=10000 must lie in .*half the segments"),
    ],
)
def test_hyperparameters_out_of_range(data, algo, kwargs, match):
    with pytest.raises(ValueError, match=match):
        _make(algo, data, **kwargs)


# ---------------------------------------------------------------------- loading without unpickling
class _Payload:
    """Unpickling this runs ``os.mkdir(marker)``: a stand-in for arbitrary code in a hostile file."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.mkdir, (self.marker,))


def _rewrite_zip(src: Path, dst: Path, edit_data=None, replace: dict[str, bytes] | None = None) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for name in zin.namelist():
            raw = zin.read(name)
            if name == "data" and edit_data is not None:
                data = json.loads(raw)
                edit_data(data)
                raw = json.dumps(data).encode()
            if replace and name in replace:
                raw = replace[name]
            zout.writestr(name, raw)
    return dst


def _cpl_model(data):
    kw = dict(bc_steps=3, kl_reference=True, learning_rate=lambda progress: 1e-3 * progress)
    kw["policy_kwargs"] = dict(net_arch=[16], dropout=0.25, activation_fn=th.nn.Tanh)
    return _make(CPL, data, **kw).learn(8)


def test_load_safe_gives_the_predictions_of_load_and_never_unpickles(data, tmp_path, monkeypatch):
    model = _cpl_model(data)
    model.save(tmp_path / "cpl")
    expected, _ = CPL.load(tmp_path / "cpl").predict(OBS, deterministic=True)

    def refuse(*args, **kwargs):
        raise AssertionError("load_safe unpickled something")

    import cloudpickle

    for mod in (pickle, cloudpickle):
        monkeypatch.setattr(mod, "loads", refuse)
        monkeypatch.setattr(mod, "load", refuse)
    with pytest.warns(UserWarning, match="schedule exists only pickled"):
        safe = CPL.load_safe(tmp_path / "cpl", env="PointGoal-v0")
    np.testing.assert_array_equal(safe.predict(OBS, deterministic=True)[0], expected)
    assert safe.policy_kwargs == {"net_arch": [16], "dropout": 0.25, "activation_fn": th.nn.Tanh}
    assert (safe.alpha, safe.contrastive_bias, safe.kl_reference, safe.num_timesteps) == (0.1, 0.5, True, 8)
    for a, b in zip(model.ref_policy.state_dict().values(), safe.ref_policy.state_dict().values()):
        assert th.equal(a, b)
    monkeypatch.undo()
    safe.set_preference_data(data)  # it trains on
    safe.learn(2, reset_num_timesteps=False)
    assert safe.num_timesteps == 10


@pytest.mark.parametrize("algo", [SFT, PIQL])
def test_load_safe_sft_and_piql(data, tmp_path, algo):
    model = _make(algo, data).learn(6)
    model.save(tmp_path / "m")
    safe = algo.load_safe(tmp_path / "m.zip", gym.make("PointGoal-v0"))
    np.testing.assert_array_equal(safe.predict(OBS, deterministic=True)[0], model.predict(OBS, deterministic=True)[0])
    names = ["policy", "critic", "critic_target", "value_net", "reward_model.net"] if algo is PIQL else ["policy"]
    for name in names:
        a, b = model, safe
        for part in name.split("."):
            a, b = getattr(a, part), getattr(b, part)
        for (key, va), vb in zip(a.state_dict().items(), b.state_dict().values()):
            assert th.equal(va, vb), f"{name}.{key}"


def test_hostile_pickle_runs_only_under_load_with_trust_pickle(data, tmp_path):
    model = _cpl_model(data)
    model.save(tmp_path / "cpl")
    marker = tmp_path / "code-ran"
    evil = base64.b64encode(pickle.dumps(_Payload(str(marker)))).decode()

    def inject(d):
        for key in ("policy_class", "observation_space", "action_space", "lr_schedule"):
            d[key][":serialized:"] = evil

    hostile = _rewrite_zip(tmp_path / "cpl.zip", tmp_path / "hostile.zip", edit_data=inject)
    for load in (lambda: CPL.load_safe(hostile, "PointGoal-v0"), lambda: CPL.load(hostile)):
        with pytest.warns(UserWarning, match="schedule"):
            safe = load()
        assert not marker.exists()
        np.testing.assert_array_equal(safe.predict(OBS, deterministic=True)[0], model.predict(OBS, deterministic=True)[0])
    with contextlib.suppress(Exception):
        CPL.load(hostile, trust_pickle=True)  # SB3's own load unpickles: the payload runs
    assert marker.exists()


def test_load_safe_refuses_pickled_weights(data, tmp_path):
    _make(SFT, data).save(tmp_path / "sft")
    marker = tmp_path / "code-ran"
    buf = io.BytesIO()
    th.save({"weight": _Payload(str(marker))}, buf)
    bad = _rewrite_zip(tmp_path / "sft.zip", tmp_path / "bad.zip", replace={"policy.pth": buf.getvalue()})
    with pytest.raises(UnsafeModelError, match=r"bad\.zip: member 'policy\.pth' holds more than tensors.*refused"):
        SFT.load_safe(bad, "PointGoal-v0")
    assert not marker.exists()


class _WideActions(PointGoalEnv):
    def __init__(self) -> None:
        super().__init__()
        self.action_space = spaces.Box(-2.0, 2.0, shape=(2,), dtype=np.float32)


class _DiscreteActions(PointGoalEnv):
    def __init__(self) -> None:
        super().__init__()
        self.action_space = spaces.Discrete(4)


def test_load_safe_refuses_without_env_with_other_spaces_or_other_algorithms(data, tmp_path):
    from stable_baselines3 import PPO

    _make(SFT, data).save(tmp_path / "sft")
    path = tmp_path / "sft.zip"
    with pytest.raises(UnsafeModelError, match="needs the env"):
        SFT.load_safe(path, None)  # type: ignore[arg-type]
    with pytest.raises(UnsafeModelError, match=r"sft\.zip: field 'observation_space': the model expects shape \(4,\)"):
        SFT.load_safe(path, "Pendulum-v1")
    with pytest.raises(UnsafeModelError, match="field 'action_space': the model's low bound is"):
        SFT.load_safe(path, _WideActions())
    with pytest.raises(UnsafeModelError, match="field 'action_space': the model was trained on .*Box.*Discrete"):
        SFT.load_safe(path, _DiscreteActions())
    with pytest.raises(UnsafeModelError, match="field 'observation_space': the model's low bound is"):
        SFT.load_safe(path, "CartPole-v1")  # the same shape (4,), other bounds
    with pytest.raises(UnsafeModelError, match="saved by SFT, not by CPL"):
        CPL.load_safe(path, "PointGoal-v0")
    PPO("MlpPolicy", "PointGoal-v0", n_steps=16, batch_size=16).save(tmp_path / "ppo")
    with pytest.raises(UnsafeModelError, match=r"ppo\.zip: saved by another algorithm \(not sb3_cpl\), not by CPL"):
        CPL.load_safe(tmp_path / "ppo.zip", "PointGoal-v0")
    (tmp_path / "junk.zip").write_text("not a zip")
    with pytest.raises(ValueError, match=r"junk\.zip: not an SB3 model"):
        CPL.load_safe(tmp_path / "junk.zip", "PointGoal-v0")
    unknown = _rewrite_zip(path, tmp_path / "custom.zip", edit_data=lambda d: d["policy_class"].update(__doc__="Mine."))
    with pytest.raises(UnsafeModelError, match="field 'policy_class'.*pass policy="):
        SFT.load_safe(unknown, "PointGoal-v0")
    assert SFT.load_safe(unknown, "PointGoal-v0", policy="MlpPolicy").num_timesteps == 0


# ---------------------------------------------------------------------- seeded runs repeat exactly
class _LossCurve(KVWriter):
    """The logged values of each dump (log_interval=1: each step's; the metrics are read back from the device at
    the dump, not at every step)."""

    def __init__(self, keys: tuple[str, ...]) -> None:
        self.keys = keys
        self.curve: list[tuple[float, ...]] = []

    def write(self, key_values, key_excluded, step=0) -> None:
        self.curve.append(tuple(float(key_values[k]) for k in self.keys if k in key_values))


@pytest.mark.parametrize(
    ("algo", "kw", "keys"),
    [
        (CPL, dict(bc_steps=5, policy_kwargs=dict(net_arch=[16], dropout=0.1)), ("train/bc_loss", "train/cpl_loss")),
        (SFT, dict(policy_kwargs=dict(net_arch=[16], dropout=0.1)), ("train/bc_loss",)),
        (PIQL, {}, ("train/reward_loss", "train/v_loss", "train/q_loss", "train/actor_loss")),
    ],
)
def test_same_seed_repeats_loss_curve_and_saved_weights_exactly(data, tmp_path, algo, kw, keys):
    def run(seed: int, name: str) -> list[tuple[float, ...]]:
        model = _make(algo, data, **{**kw, "seed": seed})
        curve = _LossCurve(keys)
        model.set_logger(Logger(folder=None, output_formats=[curve]))
        model.learn(15, log_interval=1)
        model.save(tmp_path / name)
        return curve.curve

    a, b, other = run(0, "a"), run(0, "b"), run(1, "c")
    assert len(a) == 15 and all(a) and a == b
    assert a != other
    with zipfile.ZipFile(tmp_path / "a.zip") as za, zipfile.ZipFile(tmp_path / "b.zip") as zb:
        pth = [n for n in za.namelist() if n.endswith(".pth")]
        assert "policy.pth" in pth and sorted(pth) == sorted(n for n in zb.namelist() if n.endswith(".pth"))
        for name in pth:
            sa = th.load(io.BytesIO(za.read(name)), weights_only=True)
            sb = th.load(io.BytesIO(zb.read(name)), weights_only=True)
            assert _same(sa, sb), name  # the same tensors, optimizer states and step counts


def _same(a, b) -> bool:
    if isinstance(a, th.Tensor):
        return isinstance(b, th.Tensor) and a.dtype == b.dtype and th.equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b
