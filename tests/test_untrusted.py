"""[robust2]: untrusted files run no code at the zoo front doors, nothing huge is allocated from a small file,
and bad inputs that used to be accepted silently (or crash unhelpfully) get a clear error."""

from __future__ import annotations

import collections
import contextlib
import os
import re
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from sb3_cpl import CPL, DatasetError, PreferenceDataset
from sb3_cpl.data.toy import make_point_dataset
from tests.conftest import edit_zip_json, zip_with_padding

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
        assert kwargs.get("trust_pickle") is True  # --trust-files is the explicit opt-in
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


@pytest.mark.parametrize("form", ["-i PATH", "-iPATH", "--trained PATH"])
def test_train_continue_from_a_model_uses_load_safe(data, tmp_path, monkeypatch, form):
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
    model = str(run / "PointGoal-v0.zip")
    argv += {"-i PATH": ["-i", model], "-iPATH": ["-i" + model], "--trained PATH": ["--trained", model]}[form]
    argv += ["-params", "batch_size:8", "bc_steps:0"]
    train(argv)
    assert calls == ["load_safe"]  # whichever spelling argparse accepts
    assert list((tmp_path / "out" / "cpl").glob("PointGoal-v0_*/PointGoal-v0.zip"))


# ---------------------------------------------------------------------- model files: sizes and hyperparameters
def _edit_zip(src: Path, dst: Path, edit) -> Path:
    return edit_zip_json(src, dst, "data", edit)


def test_load_safe_checks_layer_sizes_before_building_the_network(data, tmp_path, monkeypatch):
    from sb3_cpl.io.safe_load import UnsafeModelError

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
    with pytest.raises(ValueError, match=r"bad2\.zip: .*batch_size must be an integer >= 1, got 0"):
        CPL.load(bad) if loader == "load" else CPL.load_safe(bad, "PointGoal-v0")
    model = CPL.load(tmp_path / "m.zip", custom_objects={"learning_rate": 0.0})  # SB3's idiom to run a model only
    assert model.alpha == 0.1


@pytest.mark.parametrize("loader", ["load", "load_safe"])
def test_hyperparameters_given_to_load_are_checked_too(data, tmp_path, loader):
    # rl-zoo3's -i passes the yml's and -params' hyperparameters to load: a value the constructor refuses was trained
    # on, and the file it wrote could not be loaded again
    from sb3_cpl import IPL, PPL

    for cls, bad, match in [
        (CPL, {"alpha": -5.0}, "alpha must be a finite number > 0, got -5"),
        (PPL, {"gamma": 5.0}, "gamma must lie in \\[0, 1\\], got 5.0"),
        (IPL, {"tau": 0.0}, "tau \\(polyak coefficient\\) must lie in \\(0, 1\\], got 0.0"),
    ]:
        path = tmp_path / f"{cls.__name__}.zip"
        cls("MlpPolicy", "PointGoal-v0", data, **TINY).save(path)
        with pytest.raises(ValueError, match=rf"{cls.__name__}\.zip: a hyperparameter given to load is refused: {match}"):
            if loader == "load":
                cls.load(path, **bad)
            else:
                cls.load_safe(path, "PointGoal-v0", custom_objects=bad)
        good = dict.fromkeys(bad, 0.5)  # an allowed value given the same way is taken
        model = cls.load(path, **good) if loader == "load" else cls.load_safe(path, "PointGoal-v0", custom_objects=good)
        assert all(getattr(model, k) == 0.5 for k in good)


# ---------------------------------------------------------------------- memory from a small file
def _npz_with_header(path: Path, key: str, shape: tuple[int, ...], dtype: str = "<f4") -> Path:
    """An .npz whose ``key`` declares ``shape`` in its .npy header but holds no data."""
    import zipfile

    header = {"descr": dtype, "fortran_order": False, "shape": shape}
    buf = np.lib.format.magic(1, 0)
    text = repr(header).encode("latin1")
    pad = 64 - (len(buf) + 2 + len(text) + 1) % 64
    text += b" " * pad + b"\n"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr(f"{key}.npy", buf + len(text).to_bytes(2, "little") + text)
    return path


def test_a_header_declaring_terabytes_is_refused_before_reading(tmp_path):
    from sb3_cpl import DatasetError, PreferenceDataset
    from sb3_cpl.data.formats import from_cpl_npz

    bad = _npz_with_header(tmp_path / "huge.npz", "obs", (10**12, 20, 4))
    match = r"huge\.npz: field 'obs' declares shape \(1000000000000, 20, 4\) of float32 = 320,000,000,000,000 bytes, above"
    with pytest.raises(DatasetError, match=match):
        PreferenceDataset.load(bad)
    with pytest.raises(DatasetError, match=match):
        from_cpl_npz(bad)


def test_a_small_deflated_file_that_inflates_past_the_limit_is_refused(tmp_path, monkeypatch):
    import zipfile

    from sb3_cpl import DatasetError, PreferenceDataset

    path = tmp_path / "bomb.npz"
    obs = np.zeros((200, 64, 39), np.float32)  # 2 MB of zeros: a few KB deflated
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z, z.open("obs.npy", "w") as f:
        np.lib.format.write_array(f, obs)
    assert path.stat().st_size < 50_000
    with pytest.raises(
        DatasetError,
        match=r"field 'obs' declares shape \(200, 64, 39\) of float32 = 1,996,800 bytes, above the limit of 1,000,000",
    ):
        PreferenceDataset.load(path, max_bytes=1_000_000)
    monkeypatch.setenv("SB3_CPL_MAX_ARRAY_BYTES", "1e6")
    with pytest.raises(
        DatasetError, match=r"above the limit of 1,000,000 bytes; pass max_bytes= or set \$SB3_CPL_MAX_ARRAY_BYTES"
    ):
        PreferenceDataset.load(path)
    monkeypatch.setenv("SB3_CPL_MAX_ARRAY_BYTES", "1e7")
    with pytest.raises(DatasetError, match="required field 'action' is missing"):  # under the limit: read, then validated
        PreferenceDataset.load(path)


def test_default_array_limit_is_an_eighth_of_memory():
    from sb3_cpl.data.dataset import max_array_bytes

    physical = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    assert max_array_bytes() == max(2**30, physical // 8)


# ---------------------------------------------------------------------- silent acceptance
def _episode_data(n_episodes: int = 30, per_episode: int = 4, seed: int = 0):
    """Overlapping segments, ``per_episode`` from each episode, random pairs across the whole dataset."""
    from sb3_cpl import PreferenceDataset

    rng = np.random.default_rng(seed)
    n = n_episodes * per_episode
    pairs = rng.integers(n, size=(300, 2))
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    meta = {"segments": {"episode": np.repeat(np.arange(n_episodes), per_episode).tolist(), "start": [0] * n}}
    return PreferenceDataset(
        rng.uniform(-1, 1, (n, 5, 4)).astype(np.float32),
        rng.uniform(-1, 1, (n, 5, 2)).astype(np.float32),
        pairs=pairs,
        label=rng.integers(0, 2, len(pairs)).astype(np.float32),
        score=np.arange(n, dtype=np.float32),  # the original index of each segment
        metadata=meta,
    )


def test_split_keeps_episodes_on_one_side_and_reports_dropped_pairs():
    data = _episode_data()
    with pytest.warns(UserWarning, match=r"split\(val_fraction=0.2\) by episode: (\d+) of (\d+) pairs") as record:
        train, val = data.split(0.2, seed=0)
    ep_train, ep_val = set(train.metadata["segments"]["episode"]), set(val.metadata["segments"]["episode"])
    assert not ep_train & ep_val and len(ep_train | ep_val) == 30
    assert len(val) == 24 and len(train) == 96  # 6 whole episodes of 4 segments
    orig_val = set(val.score.astype(int).tolist())
    sides = np.isin(data.pairs, list(orig_val))
    crossing = int((sides[:, 0] != sides[:, 1]).sum())
    assert f"{crossing} of {data.num_pairs} pairs" in str(record[0].message)
    assert train.num_pairs + val.num_pairs == data.num_pairs - crossing
    for part in (train, val):  # episode lists follow the segments they describe
        np.testing.assert_array_equal(part.metadata["segments"]["episode"], part.score.astype(int) // 4)


def test_toy_split_by_episode():
    data = make_point_dataset(n_episodes=40, n_pairs=200, seed=0)
    with pytest.warns(UserWarning, match="by episode"):
        train, val = data.split(0.25, seed=0)
    assert not set(train.metadata["segments"]["episode"]) & set(val.metadata["segments"]["episode"])


def test_self_pairs_and_masks_with_gaps_are_refused():
    from sb3_cpl import DatasetError, PreferenceDataset

    obs, act = np.zeros((4, 3, 2), np.float32), np.zeros((4, 3, 1), np.float32)
    with pytest.raises(
        DatasetError, match=r"field 'pairs'.*1 pairs compare a segment with itself \(first: pair 1 = \(2, 2\)\)"
    ):
        PreferenceDataset(obs, act, pairs=np.array([[0, 1], [2, 2]]), label=np.ones(2, np.float32))
    mask = np.ones((4, 3), bool)
    mask[2] = [True, False, True]
    with pytest.raises(DatasetError, match=r"field 'mask'.*padding must come at the end.*first: segment 2, mask \[1, 0, 1\]"):
        PreferenceDataset(obs, act, pairs=np.array([[0, 1]]), label=np.ones(1, np.float32), mask=mask)
    mask[2] = [False, True, True]
    with pytest.raises(DatasetError, match="padding must come at the end"):
        PreferenceDataset(obs, act, pairs=np.array([[0, 1]]), label=np.ones(1, np.float32), mask=mask)
    mask[2] = [True, True, False]
    assert PreferenceDataset(obs, act, pairs=np.array([[0, 1]]), label=np.ones(1, np.float32), mask=mask).num_pairs == 1


def test_float_images_for_a_uint8_env_are_refused():
    from gymnasium import spaces

    from sb3_cpl import DatasetError, PreferenceDataset

    obs = np.random.default_rng(0).uniform(0, 1, (4, 2, 3, 8, 8)).astype(np.float32)
    data = PreferenceDataset(obs, np.zeros((4, 2, 2), np.float32), pairs=np.array([[0, 1]]), label=np.ones(1, np.float32))
    image, box = spaces.Box(0, 255, (3, 8, 8), np.uint8), spaces.Box(-1, 1, (2,), np.float32)
    with pytest.raises(
        DatasetError,
        match=r"field 'obs'.*the env's observations are Box\(0, 255, \(3, 8, 8\), uint8\) but the dataset's are dtype float32",
    ):
        data.check_spaces(image, box)
    narrow = spaces.Box(0, 100, (3, 8, 8), np.uint8)
    as_uint8 = PreferenceDataset((obs * 255).astype(np.uint8), data.action, pairs=data.pairs, label=data.label)
    with pytest.raises(DatasetError, match="values lie outside the env's observation bounds"):
        as_uint8.check_spaces(narrow, box)
    as_uint8.check_spaces(image, box)


def test_fractional_batch_size_and_zero_pairs_are_refused(data):
    from sb3_cpl import DatasetError, PreferenceDataset

    with pytest.raises(ValueError, match=r"batch_size must be an integer >= 1, got 2.5"):
        CPL("MlpPolicy", "PointGoal-v0", data, batch_size=2.5)
    no_pairs = PreferenceDataset(
        data.obs, data.action, pairs=np.zeros((0, 2), np.int64), label=np.zeros(0, np.float32), score=data.score
    )
    with pytest.raises(
        DatasetError, match=r"mode 'comparison' needs labelled pairs, found 0 pairs \(it has scores: use mode='rank'"
    ):
        CPL("MlpPolicy", "PointGoal-v0", no_pairs, mode="comparison", batch_size=8)


def test_nan_learning_rate_is_refused_before_the_update(data):
    import torch as th

    snapshot: list[th.Tensor] = []

    def schedule(progress: float) -> float:
        if progress > 0.3:
            return 1e-3
        snapshot.extend(p.detach().clone() for p in model.policy.parameters())
        return float("nan")

    model = CPL("MlpPolicy", "PointGoal-v0", data, **{**TINY, "learning_rate": schedule, "lr_warmup_steps": 0})
    with pytest.raises(
        ValueError, match=r"the learning-rate schedule returned nan at progress_remaining=0.25.*refused before the update"
    ):
        model.learn(4)
    assert model.num_timesteps == 3 and snapshot
    for a, b in zip(snapshot, model.policy.parameters()):
        assert th.equal(a, b.detach())


def test_random_behaviour_samples_the_envs_own_action_space():
    from sb3_cpl.data import collect

    data = collect("Pendulum-v1", preset="dense", teacher="return", n_segments=4, n_episodes=2, n_pairs=2,
                   segment_length=5, episode_length=20, behaviour="random", workers=1, progress=False)  # fmt: skip
    assert data.action.shape == (4, 5, 1)
    assert data.action.min() >= -2.0 and data.action.max() <= 2.0 and np.abs(data.action).max() > 1.0  # Box(-2, 2, (1,))


def test_preference_transformer_fractional_query_len_and_infinite_labels_are_refused(tmp_path):
    from sb3_cpl import DatasetError
    from sb3_cpl.data.formats import from_preference_transformer

    traj = {"observations": np.zeros((50, 3), np.float32), "actions": np.zeros((50, 2), np.float32)}
    base = {"start_indices": np.array([0, 10]), "start_indices_2": np.array([20, 30]), "human_label": np.array([0, 1])}
    with pytest.raises(DatasetError, match=r"field 'query_len': expected a whole number of steps, found 5.5"):
        from_preference_transformer({**base, "query_len": np.array(5.5)}, traj)
    with pytest.raises(DatasetError, match=r"field 'query_len': expected a whole number of steps, found 2.5"):
        from_preference_transformer(base, traj, query_len=2.5)
    two_col = {**base, "human_label": np.array([[np.inf, 1.0], [1.0, 0.0]])}
    with pytest.raises(DatasetError, match=r"field 'human_label': row 0 of the two-column labels is not finite: \[inf, 1.0\]"):
        from_preference_transformer(two_col, traj, query_len=5)
    assert from_preference_transformer({**base, "query_len": np.array(5.0)}, traj).segment_length == 5
    self_pair = {**base, "start_indices_2": np.array([0, 30])}
    with pytest.raises(
        DatasetError,
        match=r"field 'start_indices_2': 1 pairs compare a segment with itself \(first: entry 0, both start at 0\)",
    ):
        from_preference_transformer(self_pair, traj, query_len=5)


@pytest.mark.parametrize(
    ("option", "value", "match"),
    [
        ("--temperature", "nan", "--temperature must be a finite number >= 0, got nan"),
        ("--tie-tolerance", "nan", "--tie-tolerance must be a finite number >= 0, got nan"),
        ("--workers", "-3", "--workers must be an integer >= 1 .* got -3"),
    ],
)
def test_collect_refuses_nan_and_negative_options(tmp_path, capsys, option, value, match):
    import re

    from sb3_cpl.cli import main

    out = tmp_path / "d.npz"
    argv = ["collect", "--env", "Pendulum-v1", "--teacher", "return", "--behaviour", "random", "--segments", "4"]
    argv += ["--episodes", "2", "--pairs", "2", "--segment-length", "5", "--episode-length", "20", "--out", str(out)]
    assert main([*argv, "--no-progress", option, value]) == 2
    assert re.search(match, capsys.readouterr().err) and not out.exists()


# ---------------------------------------------------------------------- overwrites
def _labels_file(path: Path, seed: int = 0) -> Path:
    from sb3_cpl import PreferenceDataset

    rng = np.random.default_rng(seed)
    obs, act = rng.standard_normal((40, 4, 3)).astype(np.float32), rng.uniform(-1, 1, (40, 4, 2)).astype(np.float32)
    pairs = np.stack([np.arange(0, 40, 2), np.arange(1, 40, 2)], axis=1)
    PreferenceDataset(obs, act, pairs=pairs, label=rng.integers(0, 2, 20).astype(np.float32)).save(path)
    return path


@pytest.mark.parametrize(
    ("case", "match"),
    [
        ("same", "is the --labels file: it would replace the hand labels"),
        ("labelled", "exists and holds labels; pass --force to replace it"),
        ("pairs0", "--pairs must be >= 1, got 0"),
        ("missing", "--unlabeled .*missing.npz: no such file or folder"),
        ("dir", "is a directory; give a file name"),
    ],
)
def test_relabel_refuses_bad_outputs_before_fitting(tmp_path, capsys, monkeypatch, case, match):
    import sb3_cpl.data.relabel as relabel_module
    from sb3_cpl.cli import main

    labels = _labels_file(tmp_path / "few.npz")
    other = _labels_file(tmp_path / "other.npz", seed=1)
    before = labels.read_bytes(), other.read_bytes()
    fitted = []
    monkeypatch.setattr(relabel_module, "fit_segment_classifier", lambda *a, **k: fitted.append(1))
    out = {"same": labels, "labelled": other, "dir": tmp_path}.get(case, tmp_path / "new.npz")
    unlabeled = tmp_path / "missing.npz" if case == "missing" else other
    pairs = "0" if case == "pairs0" else "10"
    argv = ["relabel", "--labels", str(labels), "--unlabeled", str(unlabeled), "--pairs", pairs, "--out", str(out)]
    assert main(argv) == 2
    assert re.search(match, capsys.readouterr().err)
    assert fitted == [] and (labels.read_bytes(), other.read_bytes()) == before


def test_relabel_force_replaces_a_labelled_output(tmp_path, capsys):
    from sb3_cpl import PreferenceDataset
    from sb3_cpl.cli import main

    labels, other = _labels_file(tmp_path / "few.npz"), _labels_file(tmp_path / "other.npz", seed=1)
    argv = ["relabel", "--labels", str(labels), "--unlabeled", str(labels), "--pairs", "7", "--out", str(other)]
    assert main([*argv, "--val-fraction", "0", "--force"]) == 0
    assert PreferenceDataset.load(other).num_pairs == 7


def test_saving_through_a_symlink_writes_the_target(tmp_path):
    from sb3_cpl import PreferenceDataset

    target = _labels_file(tmp_path / "real.npz")
    link = tmp_path / "link.npz"
    link.symlink_to(target)
    data = PreferenceDataset.load(target)
    PreferenceDataset(data.obs[:10], data.action[:10], pairs=data.pairs[:5], label=data.label[:5]).save(link)
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert PreferenceDataset.load(target).num_pairs == 5


def test_stale_temp_files_of_a_killed_writer_are_removed_on_the_next_write(tmp_path):
    import subprocess
    import time

    from sb3_cpl import PreferenceDataset

    target = _labels_file(tmp_path / "d.npz")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale_pid = tmp_path / f".d.npz.{dead.pid}.abcd1234.tmp"  # its writer is gone
    old = tmp_path / ".d.npz.k2j3h4.tmp"  # no pid (older format), two hours old
    live = tmp_path / f".d.npz.{os.getppid()}.zz99.tmp"  # a live writer, recent: kept
    other = tmp_path / f".e.npz.{dead.pid}.x.tmp"  # another target: kept
    for f in (stale_pid, old, live, other):
        f.write_bytes(b"partial")
    os.utime(old, (time.time() - 7200, time.time() - 7200))
    PreferenceDataset.load(target).save(target)
    assert not stale_pid.exists() and not old.exists()
    assert live.exists() and other.exists()


# ---------------------------------------------------------------------- unhelpful errors
def test_clear_errors_for_a_bad_toy_seed_a_directory_and_zero_imitation_pairs(tmp_path):
    from sb3_cpl import DatasetError, PreferenceDataset
    from sb3_cpl.data.formats import from_imitation_pairs
    from sb3_cpl.data.named import resolve

    with pytest.raises(DatasetError, match=r"pref_data='toy:abc': the seed of toy:<seed> must be an integer, found 'abc'"):
        resolve("toy:abc")
    with pytest.raises(DatasetError, match=r"is a directory, not a preference dataset file"):
        PreferenceDataset.load(tmp_path)
    with pytest.raises(IsADirectoryError, match=r"is a directory, not a model file"):
        CPL.load(tmp_path)
    with pytest.raises(IsADirectoryError, match=r"is a directory, not a model file"):
        CPL.load_safe(tmp_path, "PointGoal-v0")
    empty = {
        "obs_1": np.zeros((0, 4, 2)),
        "act_1": np.zeros((0, 3, 1)),
        "obs_2": np.zeros((0, 4, 2)),
        "act_2": np.zeros((0, 3, 1)),
    }
    with pytest.raises(DatasetError, match=r"field 'act_1': no pair to import \(M = 0"):
        from_imitation_pairs({**empty, "preferences": np.zeros(0)})


def test_ctrl_c_during_collect_ends_with_one_line(tmp_path, capsys, monkeypatch):
    import sb3_cpl.data.generate.collect as collect_module
    from sb3_cpl.cli import main

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(collect_module, "collect", interrupted)
    out = tmp_path / "d.npz"
    argv = ["collect", "--env", "Pendulum-v1", "--teacher", "return", "--behaviour", "random", "--out", str(out)]
    assert main([*argv, "--no-progress"]) == 130
    err = capsys.readouterr().err
    assert err.strip() == f"sb3-cpl collect: interrupted; nothing was written to {out}"


def test_collect_workers_ignore_ctrl_c_so_only_the_parent_reports_it():
    import signal

    from sb3_cpl.data.generate import workers

    saved = signal.getsignal(signal.SIGINT)
    try:
        with pytest.raises(Exception):  # noqa: B017  (no real job: building the worker fails after the signal is set)
            workers._init_worker(None)  # type: ignore[arg-type]
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, saved)


def test_npz_members_that_are_not_npy_are_refused_before_reading(tmp_path):
    import io
    import zipfile

    from sb3_cpl.data.dataset import read_npz

    buf = io.BytesIO()
    np.save(buf, np.zeros((2000, 50, 100), np.float32))  # 40 MB of zeros, a few kB deflated
    with zipfile.ZipFile(tmp_path / "bomb.npz", "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("obs", buf.getvalue())  # np.load serves a member without the .npy suffix too
    with pytest.raises(DatasetError, match=r"member 'obs' is not an \.npy array \(40,000,128 bytes inflated\)"):
        read_npz(tmp_path / "bomb.npz", "x", max_bytes=1_000_000)


def test_a_corrupt_deflate_stream_is_a_dataset_error_naming_the_file(tmp_path):
    import zipfile

    rng = np.random.default_rng(0)
    path = tmp_path / "c.npz"
    obs = rng.normal(size=(50, 10, 4)).astype(np.float32)
    np.savez_compressed(path, obs=obs, action=np.zeros((50, 10, 1), np.float32), score=np.zeros(50, np.float32))
    raw = bytearray(path.read_bytes())
    info = zipfile.ZipFile(path).getinfo("obs.npy")
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    for i in range(start + 5, start + 40):
        raw[i] ^= 0xFF
    (tmp_path / "bad.npz").write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match=r"bad\.npz: corrupt or truncated \.npz file \((error|BadZipFile)"):
        PreferenceDataset.load(tmp_path / "bad.npz")


def test_load_safe_bounds_network_counts(data, tmp_path, monkeypatch):
    from sb3_cpl.io.safe_load import UnsafeModelError
    from sb3_cpl.piql import PIQL

    kw = dict(batch_size=8, reward_steps=2, iql_batch_size=16, policy_kwargs=dict(net_arch=[16]), critic_net_arch=[16])
    PIQL("MlpPolicy", "PointGoal-v0", data, **kw).learn(3).save(tmp_path / "p.zip")
    built = []
    monkeypatch.setattr(PIQL, "_setup_model", lambda self: built.append(1))

    def many_critics(d):
        d["n_critics"] = 10**7

    def many_members(d):
        d["reward_kwargs"]["n_ensemble"] = 10**7

    for edit, field in ((many_critics, "n_critics"), (many_members, "n_ensemble")):
        bad = _edit_zip(tmp_path / "p.zip", tmp_path / f"{field}.zip", edit)
        with pytest.raises(UnsafeModelError, match=rf"'{field}'\] holds 10000000: a number of networks must be"):
            PIQL.load_safe(bad, "PointGoal-v0")
    assert built == []


def test_load_safe_refuses_members_that_inflate_past_the_limit(data, tmp_path, monkeypatch):
    from sb3_cpl.io.safe_load import UnsafeModelError

    CPL("MlpPolicy", "PointGoal-v0", data, **TINY).save(tmp_path / "m.zip")
    zip_with_padding(tmp_path / "m.zip", tmp_path / "bomb.zip", "extra.pth", 3_000_000)
    assert (tmp_path / "bomb.zip").stat().st_size < 200_000
    monkeypatch.setenv("SB3_CPL_MAX_ARRAY_BYTES", "2000000")
    with pytest.raises(UnsafeModelError, match=r"bomb\.zip: member 'extra\.pth' inflates to 3,000,000 bytes"):
        CPL.load_safe(tmp_path / "bomb.zip", "PointGoal-v0")
    monkeypatch.delenv("SB3_CPL_MAX_ARRAY_BYTES")
    assert CPL.load_safe(tmp_path / "m.zip", "PointGoal-v0").policy is not None


def test_load_safe_names_the_file_for_a_missing_module_and_deep_json(data, tmp_path):
    from sb3_cpl.io.safe_load import UnsafeModelError

    CPL("MlpPolicy", "PointGoal-v0", data, **TINY).save(tmp_path / "m.zip")

    def no_module(d):
        d["policy_kwargs"]["activation_fn"] = "<class 'torch.nn.nope.ReLU'>"

    bad = _edit_zip(tmp_path / "m.zip", tmp_path / "nomod.zip", no_module)
    with pytest.raises(
        UnsafeModelError, match=r"nomod\.zip: policy_kwargs\['activation_fn'\] = torch\.nn\.nope\.ReLU: no such"
    ):
        CPL.load_safe(bad, "PointGoal-v0")

    import zipfile

    with zipfile.ZipFile(tmp_path / "m.zip") as zin, zipfile.ZipFile(tmp_path / "deep.zip", "w") as zout:
        for item in zin.infolist():
            raw = zin.read(item.filename)
            zout.writestr(item, b"[" * 100_000 + b"]" * 100_000 if item.filename == "data" else raw)
    with pytest.raises(UnsafeModelError, match=r"deep\.zip: 'data' is nested too deeply"):
        CPL.load_safe(tmp_path / "deep.zip", "PointGoal-v0")


# ---------------------------------------------------------------------- load is safe by default
class _Marker:
    """A picklable object whose unpickling leaves a trace (what a hostile ``data`` entry could do instead)."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self):
        return (os.mkdir, (self.path,))


def _with_pickled_entry(src: Path, dst: Path, key: str, obj) -> Path:
    import base64
    import pickle

    def add(d):
        d[key] = {":type:": "<class 'object'>", ":serialized:": base64.b64encode(pickle.dumps(obj)).decode()}

    return _edit_zip(src, dst, add)


def test_load_refuses_a_pickled_data_entry_unless_trusted(data, tmp_path):
    from sb3_cpl.io.safe_load import UnsafeModelError

    CPL("MlpPolicy", "PointGoal-v0", data, **TINY).save(tmp_path / "m.zip")
    marker = tmp_path / "code-ran"
    bad = _with_pickled_entry(tmp_path / "m.zip", tmp_path / "extra.zip", "extra", _Marker(str(marker)))
    with pytest.raises(
        UnsafeModelError, match=r"extra\.zip: member 'data', field\(s\) 'extra' hold a pickle.*trust_pickle=True"
    ):
        CPL.load(bad)
    assert not marker.exists()
    with contextlib.suppress(Exception):
        CPL.load(bad, trust_pickle=True)
    assert marker.exists()  # the opt-in is SB3's load: it unpickles

    harmless = _with_pickled_entry(tmp_path / "m.zip", tmp_path / "ok.zip", "extra", collections.OrderedDict(a=1))
    with pytest.raises(UnsafeModelError, match="'extra' hold a pickle"):
        CPL.load(harmless)
    assert CPL.load(harmless, trust_pickle=True).extra == {"a": 1}


def test_a_normal_saved_model_loads_by_default_without_unpickling_and_predicts_the_same(data, tmp_path, monkeypatch):
    import pickle

    import cloudpickle
    import gymnasium as gym

    model = CPL("MlpPolicy", "PointGoal-v0", data, **TINY).learn(4)
    model.save(tmp_path / "m.zip")
    obs = np.random.default_rng(0).uniform(-1, 1, (7, 4)).astype(np.float32)
    expected = model.predict(obs, deterministic=True)[0]

    def refuse(*args, **kwargs):
        raise AssertionError("load unpickled something")

    for mod in (pickle, cloudpickle):
        monkeypatch.setattr(mod, "loads", refuse)
        monkeypatch.setattr(mod, "load", refuse)
    for loaded in (
        CPL.load(tmp_path / "m"),  # no env: the spaces are rebuilt from the file's plain description
        CPL.load(tmp_path / "m.zip", env=gym.make("PointGoal-v0")),
        CPL.load(open(tmp_path / "m.zip", "rb")),  # noqa: SIM115 -- a file object, as SB3 accepts
    ):
        np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], expected)
        assert loaded.observation_space == model.observation_space
        assert loaded.action_space == model.action_space
        assert loaded.num_timesteps == 4
    monkeypatch.undo()
    trusted = CPL.load(tmp_path / "m.zip", trust_pickle=True)
    np.testing.assert_array_equal(trusted.predict(obs, deterministic=True)[0], expected)


@pytest.mark.parametrize("algo", ["SFT", "PIQL", "PPL", "IPL", "PT"])
def test_every_algorithm_loads_safely_by_default(data, tmp_path, algo):
    import sb3_cpl

    cls = getattr(sb3_cpl, algo)
    model = cls("MlpPolicy", "PointGoal-v0", data, batch_size=8, seed=0)
    model.save(tmp_path / "m.zip")
    obs = np.zeros((3, 4), np.float32)
    loaded = cls.load(tmp_path / "m.zip")
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_spaces_not_described_exactly_need_the_env_or_trust(data, tmp_path):
    from sb3_cpl.io.safe_load import UnsafeModelError

    CPL("MlpPolicy", "PointGoal-v0", data, **TINY).save(tmp_path / "m.zip")

    def rounded(d):
        d["action_space"]["low"] = "[-0.12345678 -1.        ]"

    bad = _edit_zip(tmp_path / "m.zip", tmp_path / "rounded.zip", rounded)
    with pytest.raises(UnsafeModelError, match=r"rounded\.zip: field 'action_space' .* pass env=.*trust_pickle=True"):
        CPL.load(bad)


def test_loaded_weights_must_be_finite(data, tmp_path):
    import io
    import zipfile

    import torch as th

    from sb3_cpl.io.safe_load import UnsafeModelError

    CPL("MlpPolicy", "PointGoal-v0", data, **TINY).save(tmp_path / "m.zip")
    with zipfile.ZipFile(tmp_path / "m.zip") as z:
        state = th.load(io.BytesIO(z.read("policy.pth")), weights_only=True)
    key = next(iter(state))
    state[key][0] = float("nan")
    buf = io.BytesIO()
    th.save(state, buf)
    with zipfile.ZipFile(tmp_path / "m.zip") as zin, zipfile.ZipFile(tmp_path / "nan.zip", "w") as zout:
        for item in zin.infolist():
            zout.writestr(item.filename, buf.getvalue() if item.filename == "policy.pth" else zin.read(item.filename))
    for kw in ({}, {"trust_pickle": True}):
        with pytest.raises(UnsafeModelError, match=rf"nan\.zip: member 'policy\.pth', tensor '{re.escape(key)}' holds"):
            CPL.load(tmp_path / "nan.zip", **kw)
    with pytest.raises(UnsafeModelError, match="must be finite"):
        CPL.load_safe(tmp_path / "nan.zip", "PointGoal-v0")


def test_duplicate_and_inflating_model_members_are_refused(data, tmp_path):
    import warnings
    import zipfile

    from sb3_cpl.io.save_util import MAX_MODEL_TEXT_BYTES

    CPL("MlpPolicy", "PointGoal-v0", data, **TINY).save(tmp_path / "m.zip")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns on the duplicate name
        with zipfile.ZipFile(tmp_path / "m.zip") as zin, zipfile.ZipFile(tmp_path / "dup.zip", "w") as zout:
            policy = zin.read("policy.pth")
            for item in zin.infolist():
                zout.writestr(item.filename, zin.read(item.filename))
            zout.writestr("policy.pth", policy)
    for kw in ({}, {"trust_pickle": True}):
        with pytest.raises(ValueError, match=r"dup\.zip: member 'policy\.pth' appears twice"):
            CPL.load(tmp_path / "dup.zip", **kw)

    with zipfile.ZipFile(tmp_path / "m.zip") as zin, zipfile.ZipFile(tmp_path / "bomb.zip", "w") as zout:
        for item in zin.infolist():
            raw = zin.read(item.filename)
            if item.filename == "data":
                raw = raw + b" " * (MAX_MODEL_TEXT_BYTES + 1)  # valid JSON, padded with whitespace
            zout.writestr(item.filename, raw, compress_type=zipfile.ZIP_DEFLATED)
    assert (tmp_path / "bomb.zip").stat().st_size < 1_000_000
    for kw in ({}, {"trust_pickle": True}):
        with pytest.raises(ValueError, match=r"bomb\.zip: member 'data' inflates to 67,\d{3},\d{3} bytes.*before inflating"):
            CPL.load(tmp_path / "bomb.zip", **kw)
