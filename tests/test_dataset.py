"""PreferenceDataset: construction, validation errors, exact round trips, splits."""

import json
import os
import pickle
import zipfile

import numpy as np
import pytest
from gymnasium import spaces

from sb3_cpl import DatasetError, PreferenceDataset


def _arrays(n=6, length=4, obs_dim=3, act_dim=2, seed=0):
    rng = np.random.default_rng(seed)
    return dict(
        obs=rng.standard_normal((n, length, obs_dim)).astype(np.float32),
        action=rng.uniform(-1, 1, (n, length, act_dim)).astype(np.float32),
        pairs=np.array([[0, 1], [2, 3], [4, 5]]),
        label=np.array([1.0, 0.0, 0.5], dtype=np.float32),
        score=rng.standard_normal(n).astype(np.float32),
        reward=rng.standard_normal((n, length)).astype(np.float32),
        mask=np.ones((n, length), dtype=bool),
        next_obs=rng.standard_normal((n, obs_dim)).astype(np.float32),
        sim_state=rng.standard_normal((n, 5)),
    )


def test_round_trip_is_exact(tmp_path):
    arrays = _arrays()
    arrays["mask"][1, -1] = False
    data = PreferenceDataset(**arrays, metadata={"env_id": "PointGoal-v0", "teacher": "regret", "gamma": 0.99})
    path = data.save(tmp_path / "d")
    assert path.name == "d.npz"
    loaded = PreferenceDataset.load(path)
    for key, value in arrays.items():
        got = getattr(loaded, key)
        assert got.dtype == value.dtype, key
        np.testing.assert_array_equal(got, value, err_msg=key)
    assert loaded.metadata == {"env_id": "PointGoal-v0", "teacher": "regret", "gamma": 0.99, "format_version": 1}
    assert len(loaded) == 6 and loaded.num_pairs == 3 and loaded.segment_length == 4
    assert "segments=6" in repr(loaded) and "pairs=3" in repr(loaded) and "teacher=regret" in repr(loaded)
    # written without pickle: loads with allow_pickle=False and metadata is a JSON string
    with np.load(path, allow_pickle=False) as npz:
        assert json.loads(str(npz["metadata"]))["teacher"] == "regret"


def test_dtypes_are_normalised():
    arrays = _arrays()
    arrays["obs"] = arrays["obs"].astype(np.float64)
    arrays["pairs"] = arrays["pairs"].astype(np.int32)
    data = PreferenceDataset(**arrays)
    assert data.obs.dtype == np.float32 and data.pairs.dtype == np.int64 and data.label.dtype == np.float32


def test_scores_only_and_discrete_actions():
    arrays = _arrays()
    data = PreferenceDataset(arrays["obs"], np.zeros((6, 4), dtype=np.int32), score=arrays["score"])
    assert data.action.dtype == np.int64 and data.pairs is None
    data.check_spaces(spaces.Box(-np.inf, np.inf, (3,)), spaces.Discrete(3))


@pytest.mark.parametrize(
    ("change", "field", "words"),
    [
        (dict(obs=np.zeros((0, 4, 3), np.float32)), "obs", "empty"),
        (dict(obs=np.zeros((6, 0, 3), np.float32)), "obs", "length 0"),
        (dict(obs=np.zeros(6, np.float32)), "obs", "shape"),
        (dict(obs=np.array([["a"] * 4] * 6)), "obs", "dtype"),
        (dict(action=np.zeros((6, 5, 2), np.float32)), "action", "(6, 4)"),
        (dict(reward=np.zeros((6, 3), np.float32)), "reward", "(6, 4)"),
        (dict(mask=np.zeros((6, 4), bool)), "mask", "no real step"),
        (dict(mask=np.full((6, 4), 2)), "mask", "0/1"),
        (dict(next_obs=np.zeros((6, 2), np.float32)), "next_obs", "(6, 3)"),
        (dict(sim_state=np.zeros((5, 7))), "sim_state", "(6, S)"),
        (dict(sim_state=np.zeros((6, 4, 5))), "sim_state", "(N, S)"),
        (dict(score=np.zeros(5, np.float32)), "score", "one score per segment"),
        (dict(pairs=np.array([[0, 1], [2, 6], [4, 5]])), "pairs", "[0, 5]"),
        (dict(pairs=np.array([[0, 1], [-1, 3], [4, 5]])), "pairs", "-1"),
        (dict(pairs=np.array([0, 1, 2])), "pairs", "(M, 2)"),
        (dict(pairs=np.array([[0.0, 1.0], [2.0, 3.0], [4.0, 5.0]])), "pairs", "integer"),
        (dict(label=np.array([1.0, 0.0], np.float32)), "label", "one label per pair"),
        (dict(label=np.array([1.5, 0.0, 0.5], np.float32)), "label", "[0, 1]"),
        (dict(label=np.array([-0.1, 0.0, 0.5], np.float32)), "label", "[0, 1]"),
        (dict(label=None), "label", "together"),
    ],
)
def test_malformed_arrays_name_the_field(change, field, words):
    arrays = {**_arrays(), **change}
    with pytest.raises(DatasetError) as err:
        PreferenceDataset(**arrays)
    assert f"'{field}'" in str(err.value) and words in str(err.value)


@pytest.mark.parametrize("field", ["obs", "action", "score", "label", "reward"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_values_are_rejected(field, bad):
    arrays = _arrays()
    arrays[field].reshape(-1)[1] = bad
    with pytest.raises(DatasetError, match=f"'{field}'.*(NaN|inf)"):
        PreferenceDataset(**arrays)


def test_no_preference_at_all():
    a = _arrays()
    with pytest.raises(DatasetError, match="neither"):
        PreferenceDataset(a["obs"], a["action"])


def test_space_checks():
    data = PreferenceDataset(**_arrays())
    data.check_spaces(spaces.Box(-np.inf, np.inf, (3,)), spaces.Box(-1, 1, (2,)))
    with pytest.raises(DatasetError, match="'obs'.*observation space"):
        data.check_spaces(spaces.Box(-np.inf, np.inf, (4,)), spaces.Box(-1, 1, (2,)))
    with pytest.raises(DatasetError, match="'action'.*action space"):
        data.check_spaces(spaces.Box(-np.inf, np.inf, (3,)), spaces.Box(-1, 1, (3,)))
    with pytest.raises(DatasetError, match="outside the env's action bounds"):
        data.check_spaces(spaces.Box(-np.inf, np.inf, (3,)), spaces.Box(-0.5, 0.5, (2,)))
    with pytest.raises(DatasetError, match="discrete actions.*continuous"):
        data.check_spaces(spaces.Box(-np.inf, np.inf, (3,)), spaces.Discrete(4))
    discrete = PreferenceDataset(data.obs, np.full((6, 4), 3), score=data.score)
    with pytest.raises(DatasetError, match="continuous actions.*discrete"):
        discrete.check_spaces(spaces.Box(-np.inf, np.inf, (3,)), spaces.Box(-1, 1, (2,)))
    with pytest.raises(DatasetError, match="outside the env's Discrete"):
        discrete.check_spaces(spaces.Box(-np.inf, np.inf, (3,)), spaces.Discrete(3))


def test_load_refuses_pickle_and_names_the_file(tmp_path):
    path = tmp_path / "evil.npz"
    a = _arrays()
    np.savez(path, obs=a["obs"], action=np.array([object()] * 3, dtype=object), score=a["score"])
    with pytest.raises(DatasetError, match=r"evil\.npz.*'action'.*pickle"):
        PreferenceDataset.load(path)


def test_load_truncated_and_non_npz(tmp_path):
    good = PreferenceDataset(**_arrays()).save(tmp_path / "good.npz")
    raw = good.read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(DatasetError, match=r"truncated\.npz"):
        PreferenceDataset.load(truncated)
    text = tmp_path / "notes.npz"
    text.write_text("hello")
    with pytest.raises(DatasetError, match=r"notes\.npz: not an \.npz"):
        PreferenceDataset.load(text)
    with pytest.raises(FileNotFoundError, match="missing.npz"):
        PreferenceDataset.load(tmp_path / "missing.npz")


def test_load_unknown_version_missing_and_unknown_fields(tmp_path):
    a = _arrays()
    p = tmp_path / "v99.npz"
    np.savez(p, obs=a["obs"], action=a["action"], score=a["score"], metadata=np.array(json.dumps({"format_version": 99})))
    with pytest.raises(DatasetError, match="format_version 99"):
        PreferenceDataset.load(p)
    p = tmp_path / "noact.npz"
    np.savez(p, obs=a["obs"], score=a["score"])
    with pytest.raises(DatasetError, match="required field 'action'"):
        PreferenceDataset.load(p)
    p = tmp_path / "extra.npz"
    np.savez(p, obs=a["obs"], action=a["action"], score=a["score"], rewards=a["reward"])
    with pytest.raises(DatasetError, match="unknown field 'rewards'"):
        PreferenceDataset.load(p)
    p = tmp_path / "badlabel.npz"
    np.savez(p, obs=a["obs"], action=a["action"], pairs=a["pairs"], label=a["label"] * 3)
    with pytest.raises(DatasetError, match=r"badlabel\.npz: field 'label'"):
        PreferenceDataset.load(p)


def test_failed_save_keeps_the_previous_file(tmp_path, monkeypatch):
    data = PreferenceDataset(**_arrays())
    path = data.save(tmp_path / "d.npz")
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        PreferenceDataset(**_arrays(seed=1)).save(path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["d.npz"]  # no temporary file left behind


def test_metadata_that_save_would_refuse_or_change_is_refused_at_construction(tmp_path):
    # an int key passed json.dumps, then save's sort_keys raised (str < int), and it would come back as "0"
    with pytest.raises(DatasetError, match=r"field 'metadata': keys must be strings \(JSON's\), found 0 \(int\)"):
        PreferenceDataset(**_arrays(), metadata={"counts": {0: 1, "b": 2}})
    with pytest.raises(DatasetError, match=r"field 'metadata': keys must be strings"):
        PreferenceDataset(**_arrays(), metadata={"runs": [{1.5: "x"}]})
    data = PreferenceDataset(**_arrays(), metadata={"counts": {"0": 1, "b": 2}})
    assert PreferenceDataset.load(data.save(tmp_path / "d.npz")).metadata["counts"] == {"0": 1, "b": 2}


def test_a_replaced_file_keeps_its_permissions(tmp_path):
    path = tmp_path / "d.npz"
    PreferenceDataset(**_arrays()).save(path)
    os.chmod(path, 0o640)
    PreferenceDataset(**_arrays(seed=1)).save(path)
    assert (path.stat().st_mode & 0o777) == 0o640


def test_split_keeps_pairs_whole_and_disjoint():
    rng = np.random.default_rng(0)
    n = 100
    a = dict(
        obs=rng.standard_normal((n, 3, 2)).astype(np.float32),
        action=rng.uniform(-1, 1, (n, 3, 1)).astype(np.float32),
        pairs=np.arange(n).reshape(-1, 2),
        label=rng.integers(0, 2, n // 2).astype(np.float32),
        score=np.arange(n, dtype=np.float32),
    )
    data = PreferenceDataset(**a)
    train, val = data.split(0.2, seed=0)
    assert len(train) + len(val) == n and abs(len(val) - 20) <= 2
    assert train.num_pairs + val.num_pairs == n // 2  # no pair lost: each pair is its own group
    train_ids, val_ids = set(train.score.tolist()), set(val.score.tolist())  # score = original index
    assert not train_ids & val_ids
    for part in (train, val):  # each kept pair still points at the same two segments, with its label
        orig = part.score[part.pairs].astype(int)
        np.testing.assert_array_equal(orig[:, 1] - orig[:, 0], 1)
        np.testing.assert_array_equal(part.label, a["label"][orig[:, 0] // 2])
    again = data.split(0.2, seed=0)[1]
    np.testing.assert_array_equal(again.score, val.score)


def test_split_of_one_connected_graph_drops_crossing_pairs():
    n = 40
    rng = np.random.default_rng(1)
    pairs = np.stack([np.arange(n - 1), np.arange(1, n)], axis=1)  # a chain: one component
    data = PreferenceDataset(
        rng.standard_normal((n, 2, 1)).astype(np.float32),
        rng.uniform(-1, 1, (n, 2, 1)).astype(np.float32),
        pairs=pairs,
        label=np.ones(n - 1, np.float32),
    )
    train, val = data.split(0.25, seed=0)
    assert len(train) == 30 and len(val) == 10
    assert train.num_pairs + val.num_pairs < n - 1


def test_split_arguments():
    data = PreferenceDataset(**_arrays())
    with pytest.raises(ValueError, match="val_fraction"):
        data.split(1.5)
    with pytest.raises(DatasetError, match="too few"):
        data.split(0.1)


def test_pickle_module_not_needed_for_load(tmp_path, monkeypatch):
    path = PreferenceDataset(**_arrays()).save(tmp_path / "d.npz")
    monkeypatch.setattr(pickle, "loads", lambda *a, **k: pytest.fail("unpickled"))
    monkeypatch.setattr(pickle, "load", lambda *a, **k: pytest.fail("unpickled"))
    assert len(PreferenceDataset.load(path)) == 6
    assert zipfile.is_zipfile(path)


def test_replace_changes_only_the_given_fields():
    arrays = _arrays()
    data = PreferenceDataset(**arrays, metadata={"env_id": "PointGoal-v0"})
    new = data.replace(pairs=np.array([[5, 0]]), label=np.array([1.0], np.float32), score=None, metadata={"x": 1})
    assert new.score is None and new.metadata == {"x": 1}
    np.testing.assert_array_equal(new.pairs, [[5, 0]])
    for key in ("obs", "action", "reward", "mask", "next_obs", "sim_state"):
        assert getattr(new, key) is getattr(data, key), key
    assert data.score is not None and data.num_pairs == 3  # the original is untouched
    with pytest.raises(DatasetError, match="neither"):
        data.replace(pairs=None, label=None, score=None)  # validated like a new dataset
    with pytest.raises(TypeError, match="unknown dataset field.*labels"):
        data.replace(labels=None)


def test_split_keeps_a_large_episode_whole_and_near_the_asked_fraction():
    """Episodes of 60, 20 and 20 segments: split(0.3) held out 80 (the 60 drawn second), split(0.45) fell back to a
    split by segment that put every episode on both sides."""
    import warnings as _warnings

    rng = np.random.default_rng(0)
    obs = rng.normal(size=(100, 4, 2)).astype(np.float32)
    act = rng.uniform(-1, 1, (100, 4, 1)).astype(np.float32)
    episode = [0] * 60 + [1] * 20 + [2] * 20
    data = PreferenceDataset(obs, act, score=rng.normal(size=100), metadata={"segments": {"episode": episode}})
    for fraction in (0.3, 0.45):
        for seed in range(6):
            with _warnings.catch_warnings():
                _warnings.simplefilter("ignore")
                train, val = data.split(fraction, seed=seed)
            assert len(val) <= round(100 * fraction) + 19, (fraction, seed, len(val))  # by at most min group - 1
            assert not set(train.episodes().tolist()) & set(val.episodes().tolist())
    # equal episodes: exactly as before (the first groups in random order, the last one crossing n_val)
    equal = data.replace(metadata={"segments": {"episode": np.repeat(np.arange(20), 5).tolist()}})
    _, val = equal.split(0.23, seed=1)
    assert len(val) == 25


def test_subset_takes_a_boolean_mask_as_a_selection():
    data = PreferenceDataset(np.zeros((6, 3, 2), np.float32), np.zeros((6, 3, 1), np.float32), score=np.arange(6.0))
    keep = np.array([True, False, True, True, False, False])
    np.testing.assert_array_equal(data.subset(keep).score, [0.0, 2.0, 3.0])  # not the indices 1, 0, 1, 1, 0, 0
    with pytest.raises(ValueError, match="boolean segment mask must have shape"):
        data.subset(keep[:4])
