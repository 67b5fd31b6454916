"""Importers/exporters of other preference formats: fixtures written here in each format, round trips, errors."""

import pickle
import sys
import types
import warnings
import zipfile
from dataclasses import dataclass

import numpy as np
import pytest

from sb3_cpl import DatasetError, PreferenceDataset
from sb3_cpl.data.formats import (
    find_minari_dataset,
    from_cpl_npz,
    from_imitation_pairs,
    from_preference_transformer,
    load_minari,
    load_trajectories,
    to_cpl_npz,
    to_imitation_arrays,
)

M, L, OBS, ACT = 7, 5, 3, 2


@pytest.fixture
def small():
    """A dataset of 10 segments, 7 pairs (with a tie and a soft label), rewards and next_obs."""
    rng = np.random.default_rng(0)
    n = 10
    pairs = np.array([[0, 1], [2, 3], [4, 5], [6, 7], [8, 9], [1, 2], [3, 0]])
    label = np.array([1.0, 0.0, 0.5, 1.0, 0.25, 0.0, 1.0], np.float32)
    return PreferenceDataset(
        rng.normal(size=(n, L, OBS)),
        rng.uniform(-1, 1, size=(n, L, ACT)),
        pairs=pairs,
        label=label,
        reward=rng.normal(size=(n, L)),
        next_obs=rng.normal(size=(n, OBS)),
    )


def _savez(path, **arrays):
    np.savez(path, **arrays)
    return path


def _pairs_view(data):
    """Segments of each pair side by side, with labels: what a round trip must preserve exactly."""
    a, b = data.pairs[:, 0], data.pairs[:, 1]
    return data.obs[a], data.obs[b], data.action[a], data.action[b], data.label


# ------------------------------------------------------------------------------------------- CPL npz
def test_cpl_npz_round_trip(small, tmp_path):
    path = to_cpl_npz(small, tmp_path / "cpl.npz")
    with np.load(path, allow_pickle=False) as npz:  # written without pickle, in the official layout
        assert {"obs_1", "obs_2", "action_1", "action_2", "label"} <= set(npz.files)
        np.testing.assert_array_equal(npz["label"], small.label)  # same convention: 1 = second wins
        np.testing.assert_array_equal(npz["obs_2"], small.obs[small.pairs[:, 1]])
    back = from_cpl_npz(path)
    for got, want in zip(_pairs_view(back), _pairs_view(small)):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(back.reward[back.pairs[:, 1]], small.reward[small.pairs[:, 1]])
    assert back.metadata["layout"] == "paired"


def test_cpl_npz_hand_written_paired_file(tmp_path):
    rng = np.random.default_rng(1)
    obs1, obs2 = rng.normal(size=(2, M, L, OBS))
    act1, act2 = rng.normal(size=(2, M, L, ACT))
    label = (rng.random(M) > 0.5).astype(np.float32)[:, None]  # (M, 1) as some CPL files store it
    data = from_cpl_npz(_savez(tmp_path / "p.npz", obs_1=obs1, obs_2=obs2, action_1=act1, action_2=act2, label=label))
    assert data.num_pairs == M and len(data) == 2 * M
    np.testing.assert_array_equal(data.obs[data.pairs[:, 1]], obs2.astype(np.float32))
    np.testing.assert_array_equal(data.label, label[:, 0])


def test_cpl_npz_segment_stacked_with_score_key(tmp_path):
    rng = np.random.default_rng(2)
    obs, act, rew = rng.normal(size=(6, L, OBS)), rng.normal(size=(6, L, ACT)), rng.normal(size=(6, L))
    path = _savez(tmp_path / "s.npz", obs=obs, action=act, reward=rew, rl_sum=rew)
    data = from_cpl_npz(path)  # rl_sum auto-detected, (N, L) summed to a per-segment score
    np.testing.assert_allclose(data.score, rew.sum(axis=1), rtol=1e-6)
    np.testing.assert_array_equal(data.reward, rew.astype(np.float32))
    per_seg = from_cpl_npz(_savez(tmp_path / "t.npz", obs=obs, action=act, my_score=rew[:, 0]), score_key="my_score")
    np.testing.assert_array_equal(per_seg.score, rew[:, 0].astype(np.float32))
    with pytest.raises(DatasetError, match="'nope'"):
        from_cpl_npz(path, score_key="nope")
    with pytest.raises(DatasetError, match="score_key"):
        from_cpl_npz(_savez(tmp_path / "u.npz", obs=obs, action=act))


@pytest.mark.parametrize(
    "change, field",
    [
        (dict(label=np.zeros(M + 1)), "label"),
        (dict(obs_2=np.zeros((M, L, OBS + 1))), "obs_2"),
        (dict(action_1=np.zeros((M - 1, L, ACT))), "action_1"),
        (dict(label=None), "label"),
        (dict(label=np.full(M, 2.0)), "label"),
    ],
)
def test_cpl_npz_malformed_names_the_field(small, tmp_path, change, field):
    path = to_cpl_npz(small, tmp_path / "cpl.npz")
    with np.load(path) as npz:
        arrays = dict(npz)
    for key, value in change.items():
        if value is None:
            del arrays[key]
        else:
            arrays[key] = value
    bad = _savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(DatasetError, match=f"'{field}'") as e:
        from_cpl_npz(bad)
    assert "bad.npz" in str(e.value)


def test_cpl_npz_not_an_npz(tmp_path):
    (tmp_path / "x.npz").write_text("hello")
    with pytest.raises(DatasetError, match="not a zip"):
        from_cpl_npz(tmp_path / "x.npz")


# ------------------------------------------------------------------------------ Preference Transformer
def _flat_trajectories(rng, n_episodes=4, ep_len=30):
    t = n_episodes * ep_len
    timeouts = np.zeros(t, bool)
    timeouts[ep_len - 1 :: ep_len] = True
    return {
        "observations": rng.normal(size=(t, OBS)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(t, ACT)).astype(np.float32),
        "rewards": rng.normal(size=t).astype(np.float32),
        "terminals": np.zeros(t, bool),
        "timeouts": timeouts,
    }


def _pt_labels(rng, m=8, ep_len=30, n_episodes=4, query_len=L):
    ep = rng.integers(n_episodes, size=(2, m))
    off = rng.integers(ep_len - query_len + 1, size=(2, m))
    starts = ep * ep_len + off
    starts[1, 0] = starts[0, 1]  # a segment shared by two pairs (a pair of one segment with itself is refused)
    human = np.array([0, 1, 0.5, 1, 0, -1, 1, 0], dtype=np.float64)[:m]
    return starts[0], starts[1], human


def _check_pt(data, traj, s1, s2, expected_label, query_len=L):
    idx = np.arange(query_len)
    np.testing.assert_array_equal(data.obs[data.pairs[:, 0]], traj["observations"][s1[:, None] + idx])
    np.testing.assert_array_equal(data.obs[data.pairs[:, 1]], traj["observations"][s2[:, None] + idx])
    np.testing.assert_array_equal(data.action[data.pairs[:, 1]], traj["actions"][s2[:, None] + idx])
    np.testing.assert_array_equal(data.reward[data.pairs[:, 0]], traj["rewards"][s1[:, None] + idx])
    np.testing.assert_array_equal(data.label, expected_label)


def test_preference_transformer_npz_labels_and_npz_trajectories(tmp_path):
    rng = np.random.default_rng(3)
    traj = _flat_trajectories(rng)
    s1, s2, human = _pt_labels(rng)
    tpath = _savez(tmp_path / "traj.npz", **traj)
    lpath = _savez(tmp_path / "labels.npz", start_indices=s1, start_indices_2=s2, human_label=human, query_len=L)
    data = from_preference_transformer(lpath, tpath)
    # PT: 0 = first wins, 1 = second wins, -1 (and 0.5) = tie; ours is P(second wins): identical except ties
    _check_pt(data, traj, s1, s2, np.array([0, 1, 0.5, 1, 0, 0.5, 1, 0], np.float32))
    assert len(data) == np.unique(np.concatenate([s1, s2])).size  # shared starts share a segment
    assert data.metadata["segment_length"] == L


def test_preference_transformer_one_hot_labels_dict_and_query_len_argument():
    rng = np.random.default_rng(4)
    traj = _flat_trajectories(rng)
    s1, s2, _ = _pt_labels(rng, query_len=6)
    one_hot = np.array([[1, 0], [0, 1], [0.5, 0.5], [0, 1], [1, 0], [0, 1], [1, 0], [0.5, 0.5]])
    data = from_preference_transformer({"start_indices": s1, "start_indices_2": s2, "labels": one_hot}, traj, query_len=6)
    _check_pt(data, traj, s1, s2, one_hot[:, 1].astype(np.float32), query_len=6)


def test_preference_transformer_hdf5_trajectories(tmp_path):
    h5py = pytest.importorskip("h5py")
    rng = np.random.default_rng(5)
    traj = _flat_trajectories(rng)
    with h5py.File(tmp_path / "d4rl.hdf5", "w") as f:
        for key, value in traj.items():
            f.create_dataset(key, data=value)
    s1, s2, human = _pt_labels(rng)
    labels = {"start_indices": s1, "start_indices_2": s2, "human_label": human}
    data = from_preference_transformer(labels, tmp_path / "d4rl.hdf5", query_len=L)
    _check_pt(data, traj, s1, s2, np.where(human == -1, 0.5, human).astype(np.float32))


def test_preference_transformer_errors(tmp_path):
    rng = np.random.default_rng(6)
    traj = _flat_trajectories(rng)
    s1, s2, human = _pt_labels(rng)
    ok = {"start_indices": s1, "start_indices_2": s2, "human_label": human}
    with pytest.raises(DatasetError, match="'query_len'"):
        from_preference_transformer(ok, traj)
    with pytest.raises(DatasetError, match="'start_indices_2'"):
        from_preference_transformer({**ok, "start_indices_2": s2[:-1]}, traj, query_len=L)
    with pytest.raises(DatasetError, match="'start_indices'.*must start in"):
        from_preference_transformer({**ok, "start_indices": s1 + 1000}, traj, query_len=L)
    with pytest.raises(DatasetError, match="'human_label'"):
        from_preference_transformer({**ok, "human_label": human + 3}, traj, query_len=L)
    with pytest.raises(DatasetError, match="cross an episode boundary"):
        from_preference_transformer({**ok, "start_indices": np.full_like(s1, 28)}, traj, query_len=L)
    with pytest.raises(DatasetError, match="'actions'"):
        from_preference_transformer(ok, {"observations": traj["observations"]}, query_len=L)
    with pytest.raises(DatasetError, match="'rewards'"):
        from_preference_transformer(ok, {**traj, "rewards": traj["rewards"][:-1]}, query_len=L)


# ----------------------------------------------------------------------------------------------- Minari
MINARI_LENGTHS = (12, 9, 15)  # steps (actions) per episode


def write_minari(
    root, dataset_id="toy/pref-v0", lengths=MINARI_LENGTHS, dict_obs=False, seed=0, data_format="hdf5", obs_dim=OBS
):
    """A local Minari dataset in the layout minari writes: <root>/<id>/data/{metadata.json, main_data.hdf5}."""
    import json

    h5py = pytest.importorskip("h5py")
    rng = np.random.default_rng(seed)
    data_dir = root / dataset_id / "data"
    data_dir.mkdir(parents=True)
    episodes = []
    with h5py.File(data_dir / "main_data.hdf5", "w") as f:
        for i, t in enumerate(lengths):
            ep = {
                "observations": rng.normal(size=(t + 1, obs_dim)).astype(np.float32),
                "actions": rng.uniform(-1, 1, size=(t, ACT)).astype(np.float32),
                "rewards": rng.normal(size=t).astype(np.float32),
                "terminations": np.zeros(t, bool),
                "truncations": np.zeros(t, bool),
            }
            ep["terminations" if i == 0 else "truncations"][-1] = True
            g = f.create_group(f"episode_{i}")
            g.attrs["id"], g.attrs["total_steps"] = i, t
            for key, value in ep.items():
                if key == "observations" and dict_obs:  # a Dict space: one array per key
                    obs_group = g.create_group("observations")
                    obs_group.create_dataset("observation", data=value[:, :2])
                    obs_group.create_dataset("desired_goal", data=value[:, 2:])
                else:
                    g.create_dataset(key, data=value)
            g.create_group("infos").create_dataset("success", data=np.zeros(t, bool))
            episodes.append(ep)
    meta = {"dataset_id": dataset_id, "data_format": data_format, "total_episodes": len(lengths), "total_steps": sum(lengths)}
    (data_dir / "metadata.json").write_text(json.dumps(meta))
    return episodes


def test_minari_dataset_by_id_path_and_env_var(tmp_path, monkeypatch):
    eps = write_minari(tmp_path / "datasets")
    arrays = load_minari("toy/pref-v0", root=tmp_path / "datasets")
    np.testing.assert_array_equal(arrays["observations"], np.concatenate([e["observations"][:-1] for e in eps]))
    np.testing.assert_array_equal(arrays["next_observations"], np.concatenate([e["observations"][1:] for e in eps]))
    np.testing.assert_array_equal(arrays["actions"], np.concatenate([e["actions"] for e in eps]))
    np.testing.assert_array_equal(arrays["rewards"], np.concatenate([e["rewards"] for e in eps]))
    np.testing.assert_array_equal(arrays["terminals"], np.concatenate([e["terminations"] for e in eps]))
    np.testing.assert_array_equal(arrays["timeouts"], np.concatenate([e["truncations"] for e in eps]))
    assert np.flatnonzero(arrays["episode_starts"]).tolist() == [0, 12, 21]
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    for source in ("minari:toy/pref-v0", "minari:toy/pref", tmp_path / "datasets/toy/pref-v0"):
        traj, _ = load_trajectories(source)  # by id (version-less: the highest local one) or by folder
        np.testing.assert_array_equal(traj["actions"], arrays["actions"])
    main = tmp_path / "datasets/toy/pref-v0/data/main_data.hdf5"
    np.testing.assert_array_equal(load_trajectories(main)[0]["observations"], arrays["observations"])
    assert find_minari_dataset("toy/pref-v0") == tmp_path / "datasets/toy/pref-v0/data"


def test_minari_dict_observations_are_flattened_in_sorted_key_order(tmp_path):
    eps = write_minari(tmp_path, "d-v1", dict_obs=True)
    arrays = load_minari(tmp_path / "d-v1")
    want = np.concatenate([np.concatenate([e["observations"][:-1, 2:], e["observations"][:-1, :2]], 1) for e in eps])
    np.testing.assert_array_equal(arrays["observations"], want)  # desired_goal, then observation


def test_preference_transformer_labels_over_a_minari_dataset(tmp_path, monkeypatch):
    eps = write_minari(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    flat = {k: np.concatenate([e[k] for e in eps]) for k in ("actions", "rewards")}
    flat["observations"] = np.concatenate([e["observations"][:-1] for e in eps])
    s1, s2 = np.array([0, 13, 22, 5]), np.array([7, 21, 30, 16])  # flat indices: episodes start at 0, 12, 21
    data = from_preference_transformer(
        {"start_indices": s1, "start_indices_2": s2, "human_label": np.array([1, 0, -1, 1])}, "minari:toy/pref-v0", 5
    )
    _check_pt(data, flat, s1, s2, np.array([1, 0, 0.5, 1], np.float32))
    assert data.metadata["trajectories_file"] == "minari:toy/pref-v0"
    with pytest.raises(DatasetError, match="cross an episode boundary"):  # 10..14 runs past episode 0's end (11)
        from_preference_transformer(
            {"start_indices": s1, "start_indices_2": np.array([10, 0, 1, 2]), "labels": np.ones(4)},
            tmp_path / "toy/pref-v0",
            5,
        )


def test_minari_errors_say_where_they_looked(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "nowhere"))
    with pytest.raises(FileNotFoundError, match="nope-v0.*looked for .*nowhere/nope-v0/data/main_data.hdf5") as e:
        load_trajectories("minari:nope-v0")
    assert "MINARI_DATASETS_PATH" in str(e.value)
    write_minari(tmp_path / "nowhere", "here-v0")
    with pytest.raises(FileNotFoundError, match="local datasets there: here-v0"):
        load_minari("nope-v0")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="main_data.hdf5.*not a Minari dataset"):
        load_minari(tmp_path / "empty")
    write_minari(tmp_path, "arrow-v0", data_format="arrow")
    with pytest.raises(DatasetError, match="'data_format'.*'arrow'"):
        load_minari(tmp_path / "arrow-v0")


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda ep: ep.__delitem__("actions"), "'episode_1/actions': required"),
        (lambda ep: ep.__setitem__("observations", ep.pop("observations")[:-1]), "'episode_1/observations': expected 10 rows"),
        (lambda ep: ep.__setitem__("rewards", ep.pop("rewards")[:-2]), "'episode_1/rewards': expected shape \\(9,\\)"),
    ],
)
def test_minari_malformed_episode_names_the_field(tmp_path, edit, match):
    h5py = pytest.importorskip("h5py")
    write_minari(tmp_path, "bad-v0")
    path = tmp_path / "bad-v0/data/main_data.hdf5"
    with h5py.File(path, "a") as f:
        ep = {k: f["episode_1"][k][()] for k in ("observations", "actions", "rewards")}
        edit(ep)
        for k in ("observations", "actions", "rewards"):
            del f["episode_1"][k]
        for k, v in ep.items():
            f["episode_1"].create_dataset(k, data=v)
    with pytest.raises(DatasetError, match=match) as e:
        load_minari(tmp_path / "bad-v0")
    assert "main_data.hdf5" in str(e.value)


# --------------------------------------------------------------------------------------------- imitation
def test_imitation_arrays_round_trip_flips_the_convention(small, tmp_path):
    arrays = to_imitation_arrays(small)
    np.testing.assert_array_equal(arrays["preferences"], 1.0 - small.label)  # imitation: P(first preferred)
    assert arrays["obs_1"].shape == (M, L + 1, OBS)  # imitation's fragments carry the final observation
    path = tmp_path / "imit.npz"
    np.savez(path, **arrays)
    for back in (from_imitation_pairs(path), from_imitation_pairs(arrays)):
        for got, want in zip(_pairs_view(back), _pairs_view(small)):
            np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(back.next_obs[back.pairs[:, 1]], small.next_obs[small.pairs[:, 1]])


def test_imitation_round_trip_is_exact_for_soft_labels_below_a_half(small):
    # 1 - x in float32 rounds for x < 0.5 (0.1 came back as 0.10000002); the export writes float64
    labels = np.array([0.1, 0.3, 0.2, 0.7, 1e-7, 0.0, 1.0], np.float32)
    back = from_imitation_pairs(to_imitation_arrays(small.replace(label=labels)))
    np.testing.assert_array_equal(back.label, labels)


def test_cpl_npz_names_its_own_score_key_for_nan(tmp_path):
    rng = np.random.default_rng(2)
    obs, act, rew = rng.normal(size=(6, L, OBS)), rng.normal(size=(6, L, ACT)), rng.normal(size=(6, L))
    rew[2, 1] = np.nan
    with pytest.raises(DatasetError, match=r"s\.npz: field 'rl_sum': contains 1 NaN or inf values"):
        from_cpl_npz(_savez(tmp_path / "s.npz", obs=obs, action=act, rl_sum=rew))


def test_preference_transformer_segments_keep_their_episode_through_subset_and_split():
    rng = np.random.default_rng(0)
    T = 40
    traj = {"observations": rng.normal(size=(T, 3)).astype(np.float32), "actions": rng.normal(size=(T, 2)).astype(np.float32),
            "timeouts": np.zeros(T, bool)}  # fmt: skip
    traj["timeouts"][19] = True  # episodes: steps 0-19 and 20-39
    labels = {"start_indices": np.array([0, 2, 20, 4]), "start_indices_2": np.array([2, 22, 24, 26]),
              "human_label": np.array([0, 1, 0, 1]), "query_len": np.array(5)}  # fmt: skip
    data = from_preference_transformer(labels, traj)
    assert data.metadata["segments"] == {"episode": [0, 0, 0, 1, 1, 1, 1], "start": [0, 2, 4, 20, 22, 24, 26]}
    sub = data.subset(np.array([3, 4, 5, 6]))
    assert sub.metadata["segments"]["start"] == [20, 22, 24, 26]  # in step with the segments kept
    train, val = data.split(0.4, seed=1)
    for part in (train, val):  # each segment's recorded start is where its observations come from
        for obs, start in zip(part.obs, part.metadata["segments"]["start"]):
            np.testing.assert_array_equal(obs, traj["observations"][start : start + 5])
    assert not set(train.episodes().tolist()) & set(val.episodes().tolist())  # overlapping windows stay together
    crossing = {**labels, "start_indices": np.array([0, 2, 20, 4]), "start_indices_2": np.array([2, 18, 24, 26])}
    with pytest.raises(DatasetError, match=r"field 'start_indices_2': 1 segments .* first at entry 1 \(start 18\)"):
        from_preference_transformer(crossing, traj)


def test_imitation_arrays_preference_one_means_first_wins():
    rng = np.random.default_rng(7)
    arrays = {f"obs_{i}": rng.normal(size=(3, L, OBS)) for i in (1, 2)}
    arrays.update({f"act_{i}": rng.normal(size=(3, L, ACT)) for i in (1, 2)})
    data = from_imitation_pairs({**arrays, "preferences": np.array([1.0, 0.0, 0.5])})
    np.testing.assert_array_equal(data.label, [0.0, 1.0, 0.5])
    with pytest.raises(DatasetError, match="'preferences'"):
        from_imitation_pairs({**arrays, "preferences": np.array([1.0, 0.0])})
    with pytest.raises(DatasetError, match="'obs_2'"):
        from_imitation_pairs({**arrays, "obs_2": rng.normal(size=(3, L + 3, OBS)), "preferences": np.ones(3)})


@dataclass(frozen=True)
class _FakeTrajectoryWithRew:
    obs: np.ndarray
    acts: np.ndarray
    infos: object
    terminal: bool
    rews: np.ndarray


class _FakePreferenceDataset:
    def __init__(self, f1, f2, preferences):
        self.fragments1, self.fragments2, self.preferences, self.max_size = f1, f2, preferences, None


def _write_imitation_pickle(path, small):
    """A pickle whose classes live in 'imitation.*' modules, as imitation's PreferenceDataset.save writes it."""
    mods = {
        "imitation": types.ModuleType("imitation"),
        "imitation.data.types": types.ModuleType("imitation.data.types"),
        "imitation.algorithms.preference_comparisons": types.ModuleType("imitation.algorithms.preference_comparisons"),
    }
    for cls, mod, name in (
        (_FakeTrajectoryWithRew, "imitation.data.types", "TrajectoryWithRew"),
        (_FakePreferenceDataset, "imitation.algorithms.preference_comparisons", "PreferenceDataset"),
    ):
        cls.__module__, cls.__qualname__, cls.__name__ = mod, name, name
        setattr(mods[mod], name, cls)
    arrays = to_imitation_arrays(small)
    frags = {
        i: [
            _FakeTrajectoryWithRew(arrays[f"obs_{i}"][k], arrays[f"act_{i}"][k], None, False, arrays[f"rews_{i}"][k])
            for k in range(M)
        ]
        for i in (1, 2)
    }
    saved = {k: sys.modules.get(k) for k in mods}
    sys.modules.update(mods)
    try:
        with open(path, "wb") as f:
            pickle.dump(_FakePreferenceDataset(frags[1], frags[2], arrays["preferences"]), f)
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


def test_imitation_pickle_needs_trust_and_loads_without_imitation(small, tmp_path):
    path = tmp_path / "prefs.pkl"
    _write_imitation_pickle(path, small)
    with pytest.raises(DatasetError, match="trust_pickle=True"):
        from_imitation_pairs(path)
    with pytest.warns(UserWarning, match="unpickling"):
        back = from_imitation_pairs(path, trust_pickle=True)
    for got, want in zip(_pairs_view(back), _pairs_view(small)):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(back.reward[back.pairs[:, 0]], small.reward[small.pairs[:, 0]])


def test_everything_written_is_pickle_free(small, tmp_path):
    path = to_cpl_npz(small, tmp_path / "cpl.npz")
    with zipfile.ZipFile(path) as z:
        assert all(name.endswith(".npy") for name in z.namelist())
    with np.load(path, allow_pickle=False) as npz:
        assert all(npz[k].dtype != object for k in npz.files)


def test_minari_package_reads_what_the_h5py_reader_reads(tmp_path, monkeypatch):
    """A dataset written by the minari package itself reads the same through the package and through h5py."""
    minari = pytest.importorskip("minari")
    pytest.importorskip("h5py")
    import gymnasium as gym
    from minari.data_collector import EpisodeBuffer

    import sb3_cpl  # noqa: F401  (registers PointGoal-v0)

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    rng = np.random.default_rng(0)
    episodes = []
    for t in (5, 7, 3):
        terminations = [False] * (t - 1) + [True]
        episodes.append(
            EpisodeBuffer(
                observations=rng.uniform(-1, 1, (t + 1, 4)).astype(np.float32),
                actions=rng.uniform(-1, 1, (t, 2)).astype(np.float32),
                rewards=list(rng.normal(size=t)),
                terminations=terminations,
                truncations=[False] * t,
            )
        )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # minari's notes on the missing eval env / reference scores
        minari.create_dataset_from_buffers("toy/point-v0", episodes, env=gym.make("PointGoal-v0"), algorithm_name="random")
    by_package = load_minari("toy/point-v0", backend="minari")
    by_h5py = load_minari("toy/point-v0", backend="h5py")
    assert by_package.keys() == by_h5py.keys() >= {"observations", "next_observations", "actions", "episode_starts"}
    for key, value in by_h5py.items():
        np.testing.assert_array_equal(by_package[key], value, err_msg=key)
    np.testing.assert_array_equal(by_package["next_observations"][:5], episodes[0].observations[1:])
    assert by_package["episode_starts"].nonzero()[0].tolist() == [0, 5, 12]
    with pytest.raises(ValueError, match="backend must be"):
        load_minari("toy/point-v0", backend="arrow")


# ----------------------------------------------------------------------------------------------- review of the importers
def test_segment_stacked_cpl_file_keeps_its_pairs_and_labels(tmp_path):
    rng = np.random.default_rng(11)
    obs, act = rng.normal(size=(6, L, OBS)).astype(np.float32), rng.normal(size=(6, L, ACT)).astype(np.float32)
    pairs, label = np.array([[0, 1], [2, 3], [4, 5]]), np.array([1.0, 0.0, 0.5], np.float32)
    _savez(tmp_path / "seg.npz", obs=obs, action=act, rl_sum=rng.normal(size=6), pairs=pairs, label=label)
    data = from_cpl_npz(tmp_path / "seg.npz")
    np.testing.assert_array_equal(data.pairs, pairs)
    np.testing.assert_array_equal(data.label, label)
    np.testing.assert_array_equal(data.obs, obs)


def test_pt_start_indices_beyond_int64_are_refused_not_wrapped():
    rng = np.random.default_rng(6)
    traj = _flat_trajectories(rng)
    s1, s2, human = _pt_labels(rng)
    huge = s1.astype(np.uint64)
    huge[2] = np.iinfo(np.uint64).max  # becomes -1 as int64
    with pytest.raises(DatasetError, match=r"'start_indices'.*entry 2 = 18446744073709551615 is not a step index"):
        from_preference_transformer({"start_indices": huge, "start_indices_2": s2, "human_label": human}, traj, query_len=L)


def test_imitation_export_refuses_padded_segments(small):
    mask = np.ones(small.obs.shape[:2], bool)
    mask[3, -2:] = False
    with pytest.raises(DatasetError, match="'mask'.*1 segments here are padded"):
        to_imitation_arrays(small.replace(mask=mask))


def test_reward_and_next_obs_of_the_wrong_kind_are_refused():
    obs, act = np.zeros((2, 3, 4), np.float32), np.zeros((2, 3, 1), np.float32)
    with pytest.raises(DatasetError, match="field 'reward': expected real numbers, found dtype <U1"):
        PreferenceDataset(obs, act, score=np.zeros(2), reward=np.full((2, 3), "a"))
    with pytest.raises(DatasetError, match="field 'reward': expected real numbers, found dtype bool"):
        PreferenceDataset(obs, act, score=np.zeros(2), reward=np.ones((2, 3), bool))
    with pytest.raises(DatasetError, match=r"field 'next_obs': expected the dtype of 'obs' \(float32\), found bool"):
        PreferenceDataset(obs, act, score=np.zeros(2), next_obs=np.ones((2, 4), bool))


def test_bad_hdf5_files_name_the_file_and_field(tmp_path):
    h5py = pytest.importorskip("h5py")
    (tmp_path / "fake.hdf5").write_bytes(b"not hdf5 at all")
    with pytest.raises(DatasetError, match=r"fake\.hdf5: not a readable HDF5 file"):
        load_trajectories(tmp_path / "fake.hdf5")
    with h5py.File(tmp_path / "grp.hdf5", "w") as f:
        f.create_group("observations").create_dataset("x", data=np.zeros(3))
        f.create_dataset("actions", data=np.zeros((3, 1)))
    with pytest.raises(DatasetError, match=r"grp\.hdf5.*'observations'.*expected an array, found an HDF5 Group"):
        load_trajectories(tmp_path / "grp.hdf5")


def test_unlabelled_segments_with_a_scalar_obs_are_refused(tmp_path):
    from sb3_cpl.data.relabel import load_unlabeled

    _savez(tmp_path / "u.npz", obs=np.float32(1.0), action=np.zeros((2, 3, 1), np.float32))
    with pytest.raises(DatasetError, match=r"field 'obs': expected shape \(N, L, \.\.\.\), found \(\)"):
        load_unlabeled(tmp_path / "u.npz")


def test_hdf5_arrays_are_size_checked_before_reading(tmp_path, monkeypatch):
    h5py = pytest.importorskip("h5py")
    with h5py.File(tmp_path / "big.hdf5", "w") as f:
        f.create_dataset("observations", data=np.zeros((1000, 50), np.float32), compression="gzip")  # 200,000 bytes
        f.create_dataset("actions", data=np.zeros((1000, 2), np.float32))
    monkeypatch.setenv("SB3_CPL_MAX_ARRAY_BYTES", "100000")
    with pytest.raises(DatasetError, match=r"big\.hdf5.*'observations'.*200,000 bytes.*above the limit of 100,000"):
        load_trajectories(tmp_path / "big.hdf5")
    monkeypatch.setenv("SB3_CPL_MAX_ARRAY_BYTES", "1000000")
    assert load_trajectories(tmp_path / "big.hdf5")[0]["observations"].shape == (1000, 50)


def test_hdf5_sizes_a_small_file_cannot_hold_are_refused_before_reading(tmp_path, monkeypatch):
    h5py = pytest.importorskip("h5py")
    write_minari(tmp_path, "huge-v0")
    path = tmp_path / "huge-v0/data/main_data.hdf5"
    with h5py.File(path, "a") as f:
        del f["episode_1"]["actions"]  # declared (2.4e8, 4) float32, 3.8 GB, nothing stored: a few kB on disk
        f["episode_1"].create_dataset("actions", shape=(240_000_000, 4), dtype="f4", chunks=(4096, 4), compression="gzip")
    assert path.stat().st_size < 100_000
    read = []
    real = np.asarray
    monkeypatch.setattr(np, "asarray", lambda a, *args, **kw: read.append(getattr(a, "shape", None)) or real(a, *args, **kw))
    with pytest.raises(DatasetError, match=r"main_data\.hdf5.*'episode_1/actions'.*\(240000000, 4\).*cannot hold"):
        load_minari(tmp_path / "huge-v0")
    monkeypatch.undo()
    assert (240_000_000, 4) not in read

    with h5py.File(tmp_path / "flat.hdf5", "w") as f:  # D4RL layout, uncompressed, declared but never written
        f.create_dataset("observations", shape=(10**8, 17), dtype="f8")
        f.create_dataset("actions", data=np.zeros((3, 1)))
    with pytest.raises(DatasetError, match=r"flat\.hdf5.*'observations'.*13,600,000,000 bytes.*stores 0 bytes"):
        load_trajectories(tmp_path / "flat.hdf5")


def test_a_truncated_hdf5_file_is_named(tmp_path):
    h5py = pytest.importorskip("h5py")
    with h5py.File(tmp_path / "t.hdf5", "w") as f:
        f.create_dataset("observations", data=np.ones((20000, 8), np.float32))
        f.create_dataset("actions", data=np.ones((20000, 2), np.float32))
    raw = (tmp_path / "t.hdf5").read_bytes()
    (tmp_path / "t.hdf5").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(DatasetError, match=r"t\.hdf5"):
        load_trajectories(tmp_path / "t.hdf5")
