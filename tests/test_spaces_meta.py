"""Spaces from a dataset's metadata: parsing gymnasium's strings, specs written at save time, models built from
the data alone (``CPL("MlpPolicy", None, data)``) and the errors where that is not possible."""

import json

import numpy as np
import pytest
from gymnasium import spaces

from sb3_cpl import CPL, PIQL, PPORLHF, SFT, PreferenceDataset
from sb3_cpl.data.spaces import parse_space, space_from_spec, space_to_spec, spaces_from_metadata
from sb3_cpl.data.toy import make_point_dataset

BOXES = [
    spaces.Box(-1.0, 1.0, (4,), np.float32),
    spaces.Box(np.array([-0.5, -np.inf, 0.05], np.float32), np.array([0.525, np.inf, 1.0], np.float32), (3,), np.float32),
    spaces.Box(0, 255, (3, 8, 8), np.uint8),
    spaces.Discrete(5),
    spaces.Discrete(3, start=-1),
]


@pytest.mark.parametrize("space", BOXES, ids=str)
def test_spaces_round_trip_through_strings_and_specs(space):
    assert parse_space(str(space)) == space
    spec = space_to_spec(space)
    assert space_from_spec(json.loads(json.dumps(spec))) == space  # JSON-safe, inf included


def test_parse_the_strings_collect_writes():
    box = parse_space("Box(-1.0, 1.0, (4,), float32)")
    assert box == spaces.Box(-1.0, 1.0, (4,), np.float32)
    two = parse_space("Box([-1.  -2.5], [1.  inf], (2,), float64)")
    assert two.low.tolist() == [-1.0, -2.5] and two.high.tolist() == [1.0, np.inf] and two.dtype == np.float64
    assert parse_space("Discrete(7)") == spaces.Discrete(7)
    for bad in ("Dict('a': Box(0, 1, (1,), float32))", "Box([-1. ... 1.], [1. ... 1.], (5000,), float32)", "Box(1, 2)"):
        with pytest.raises(ValueError, match="cannot parse the space"):
            parse_space(bad)


def test_models_build_from_the_dataset_alone(tmp_path):
    data = make_point_dataset(n_episodes=10, n_pairs=60)
    path = data.save(tmp_path / "d.npz")
    on_disk = json.loads(str(np.load(path)["metadata"]))
    assert on_disk["space_specs"]["action"] == {"type": "Box", "low": -1.0, "high": 1.0, "shape": [2], "dtype": "float32"}
    model = CPL("MlpPolicy", None, str(path), batch_size=8)
    assert model.observation_space == spaces.Box(-1.0, 1.0, (4,), np.float32)
    assert model.action_space == spaces.Box(-1.0, 1.0, (2,), np.float32)
    model.learn(5)
    action, _ = model.predict(np.zeros(4, np.float32), deterministic=True)
    assert action.shape == (2,)
    model.save(tmp_path / "m")
    assert CPL.load(tmp_path / "m").observation_space == model.observation_space
    for cls, kw in ((SFT, {}), (PIQL, {"reward_steps": 2})):
        assert cls("MlpPolicy", None, data, batch_size=8, **kw).action_space == model.action_space


def test_old_files_with_only_the_strings_still_build(tmp_path):
    data = make_point_dataset(n_episodes=10, n_pairs=60)
    meta = {k: v for k, v in data.metadata.items() if k != "space_specs"}
    old = PreferenceDataset(data.obs, data.action, pairs=data.pairs, label=data.label, metadata=meta)
    assert "space_specs" not in old.metadata
    model = SFT("MlpPolicy", None, old, batch_size=8)
    assert model.observation_space.shape == (4,)
    # saving fills in the machine-readable specs from the strings
    saved = PreferenceDataset.load(old.save(tmp_path / "old.npz"))
    assert spaces_from_metadata(saved.metadata) == (model.observation_space, model.action_space)
    assert saved.metadata["space_specs"]["observation"]["shape"] == [4]


def test_clear_errors_without_spaces_or_for_ppo_rlhf():
    data = make_point_dataset(n_episodes=10, n_pairs=60)
    bare = PreferenceDataset(data.obs, data.action, pairs=data.pairs, label=data.label)
    with pytest.raises(ValueError, match="no 'space_specs' nor 'spaces'.*pass an env"):
        CPL("MlpPolicy", None, bare, batch_size=8)
    with pytest.raises(ValueError, match="PPORLHF needs an env"):
        PPORLHF("MlpPolicy", None, data, reward_steps=1)
    broken = {**data.metadata, "space_specs": {"observation": {"type": "Tuple"}, "action": {}}}
    with pytest.raises(ValueError, match="'space_specs' is malformed"):
        spaces_from_metadata(broken, "x.npz")
    with pytest.raises(ValueError, match="needs an env .* or pref_data"):
        CPL("MlpPolicy", None, None)
