"""[robust2]: untrusted files run no code at the zoo front doors, nothing huge is allocated from a small file,
and bad inputs that used to be accepted silently (or crash unhelpfully) get a clear error."""

from __future__ import annotations

import collections
import contextlib
from pathlib import Path

import pytest
import yaml

from sb3_cpl import CPL
from sb3_cpl.envs import make_point_dataset

pytest.importorskip("rl_zoo3")

TINY = dict(batch_size=8, learning_rate=1e-3, policy_kwargs=dict(net_arch=[16]), seed=0)


@pytest.fixture(scope="module")
def data():
    return make_point_dataset(n_episodes=20, n_pairs=100, seed=0)


def _run_folder(root: Path, data, args: dict | None = None, config: str | None = None) -> Path:
    """A log folder as rl-zoo3's train writes it: logs/cpl/PointGoal-v0_1/{PointGoal-v0.zip, PointGoal-v0/*.yml}."""
    run = root / "logs" / "cpl" / "PointGoal-v0_1"
    (run / "PointGoal-v0").mkdir(parents=True)
    CPL("MlpPolicy", "PointGoal-v0", data, **TINY).save(run / "PointGoal-v0.zip")
    ordered = collections.OrderedDict(sorted({"env": "PointGoal-v0", "env_kwargs": None, **(args or {})}.items()))
    (run / "PointGoal-v0" / "args.yml").write_text(yaml.dump(ordered))  # rl-zoo3's own format (an OrderedDict tag)
    if config is not None:
        (run / "PointGoal-v0" / "config.yml").write_text(config)
    return run


def _enjoy(root: Path, *extra: str) -> None:
    from sb3_cpl.zoo import enjoy

    enjoy(["--algo", "cpl", "--env", "PointGoal-v0", "-f", str(root / "logs"), "--no-render", "-n", "5", *extra])


def test_enjoy_loads_with_load_safe_by_default_and_with_load_when_trusted(data, tmp_path, monkeypatch):
    _run_folder(tmp_path, data)
    calls = []
    real_safe = CPL.load_safe.__func__

    def spy_load(cls, *args, **kwargs):
        calls.append("load")
        raise RuntimeError("unpickling load called")

    def spy_safe(cls, *args, **kwargs):
        calls.append("load_safe")
        return real_safe(cls, *args, **kwargs)

    monkeypatch.setattr(CPL, "load", classmethod(spy_load))
    monkeypatch.setattr(CPL, "load_safe", classmethod(spy_safe))
    _enjoy(tmp_path)
    assert calls == ["load_safe"]
    with pytest.raises(RuntimeError, match="unpickling load called"):
        _enjoy(tmp_path, "--trust-files")
    assert calls == ["load_safe", "load"]


@pytest.mark.parametrize("name", ["args.yml", "config.yml"])
def test_code_in_a_runs_yaml_does_not_run_and_gives_a_clear_error(data, tmp_path, name):
    from sb3_cpl.zoo.trust import UntrustedFileError

    marker = tmp_path / "code-ran"
    line = f'!!python/object/apply:os.system ["touch {marker}"]'
    if name == "args.yml":
        run = _run_folder(tmp_path, data)
        (run / "PointGoal-v0" / "args.yml").write_text(f"env: PointGoal-v0\nenv_kwargs: {line}\n")
    else:
        run = _run_folder(tmp_path, data, config=f"normalize: false\nframe_stack: {line}\n")
    with pytest.raises(
        UntrustedFileError, match=rf"{name}: line 2: .*tag:yaml.org,2002:python/object/apply:os.system.*--trust-files"
    ):
        _enjoy(tmp_path)
    assert not marker.exists()
    with contextlib.suppress(Exception):  # rl-zoo3's old path: the code runs (rl-zoo3 may choke on its result)
        _enjoy(tmp_path, "--trust-files")
    assert marker.exists()


def test_config_normalize_string_is_not_evaluated(data, tmp_path):
    from sb3_cpl.zoo.trust import UntrustedFileError

    marker = tmp_path / "code-ran"
    _run_folder(tmp_path, data, config=f"normalize: __import__('os').mkdir('{marker}')\n")
    with pytest.raises(UntrustedFileError, match=r"config\.yml: field 'normalize' = .* is not a literal"):
        _enjoy(tmp_path)
    assert not marker.exists()
    (tmp_path / "logs" / "cpl" / "PointGoal-v0_1" / "PointGoal-v0" / "config.yml").write_text("env_wrapper: os.system\n")
    with pytest.raises(UntrustedFileError, match=r"field 'env_wrapper' names 'os.system', outside gymnasium"):
        _enjoy(tmp_path)


def test_vecnormalize_pickle_is_refused_unless_trusted(data, tmp_path):
    from sb3_cpl.zoo.trust import UntrustedFileError

    run = _run_folder(tmp_path, data, config="normalize: \"{'norm_obs': True, 'norm_reward': False}\"\n")
    (run / "PointGoal-v0" / "vecnormalize.pkl").write_bytes(b"not read")
    with pytest.raises(UntrustedFileError, match=r"vecnormalize\.pkl: a pickle .*not unpickled"):
        _enjoy(tmp_path)


def test_train_continue_from_a_model_uses_load_safe(data, tmp_path, monkeypatch):
    from sb3_cpl.zoo import train

    run = _run_folder(tmp_path, data)
    calls = []
    real_safe = CPL.load_safe.__func__

    def spy_safe(cls, *args, **kwargs):
        calls.append("load_safe")
        return real_safe(cls, *args, **kwargs)

    monkeypatch.setattr(CPL, "load_safe", classmethod(spy_safe))
    monkeypatch.chdir(tmp_path)
    argv = ["--algo", "cpl", "--env", "PointGoal-v0", "-n", "4", "--eval-freq", "-1", "-f", str(tmp_path / "out")]
    argv += ["-i", str(run / "PointGoal-v0.zip"), "-params", "batch_size:8", "bc_steps:0"]
    train(argv)
    assert calls == ["load_safe"]
    assert list((tmp_path / "out" / "cpl").glob("PointGoal-v0_*/PointGoal-v0.zip"))


# ---------------------------------------------------------------------- model files: sizes and hyperparameters
def _edit_zip(src: Path, dst: Path, edit) -> Path:
    import json
    import zipfile

    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            raw = zin.read(item.filename)
            if item.filename == "data":
                d = json.loads(raw)
                edit(d)
                raw = json.dumps(d).encode()
            zout.writestr(item, raw)
    return dst


def test_load_safe_checks_layer_sizes_before_building_the_network(data, tmp_path, monkeypatch):
    from sb3_cpl.common.safe_load import UnsafeModelError

    CPL("MlpPolicy", "PointGoal-v0", data, **TINY).save(tmp_path / "m.zip")

    def huge(d):
        d["policy_kwargs"]["net_arch"] = [10**6, 10**6]

    bad = _edit_zip(tmp_path / "m.zip", tmp_path / "huge.zip", huge)
    built = []
    monkeypatch.setattr(CPL, "_setup_model", lambda self: built.append(1))
    with pytest.raises(UnsafeModelError, match=r"huge\.zip: policy_kwargs\['net_arch'\] declares a layer of size 1000000"):
        CPL.load_safe(bad, "PointGoal-v0")
    assert built == []


@pytest.mark.parametrize("loader", ["load", "load_safe"])
def test_hyperparameters_read_back_from_a_file_are_revalidated(data, tmp_path, loader):
    CPL("MlpPolicy", "PointGoal-v0", data, **TINY).save(tmp_path / "m.zip")
    bad = _edit_zip(tmp_path / "m.zip", tmp_path / "bad.zip", lambda d: d.update(alpha=-5))
    with pytest.raises(ValueError, match=r"bad\.zip: .*alpha must be a finite number > 0, got -5"):
        CPL.load(bad) if loader == "load" else CPL.load_safe(bad, "PointGoal-v0")
    bad = _edit_zip(tmp_path / "m.zip", tmp_path / "bad2.zip", lambda d: d.update(batch_size=0))
    with pytest.raises(ValueError, match=r"bad2\.zip: .*batch_size must be >= 1, got 0"):
        CPL.load(bad) if loader == "load" else CPL.load_safe(bad, "PointGoal-v0")
    model = CPL.load(tmp_path / "m.zip", custom_objects={"learning_rate": 0.0})  # given by the caller: not checked
    assert model.alpha == 0.1
