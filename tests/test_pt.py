"""PT (Preference Transformer + IQL): P-IQL with another reward model; it learns the toy task, relabels by segment,
saves and loads (safely too), refuses bad arguments."""

import numpy as np
import pytest
import torch as th

from sb3_cpl import PIQL, PT
from sb3_cpl.reward.transformer import PreferenceTransformerRewardModel
from tests.conftest import success_rate

RM = dict(embed_dim=16, attn_dim=8, n_heads=2, dropout=0.1, learning_rate=1e-3)
KW = dict(
    batch_size=32,
    learning_rate=1e-3,
    reward_steps=800,
    segment_length=10,
    iql_batch_size=256,
    reward_kwargs=RM,
    policy_kwargs=dict(net_arch=[64, 64]),
    critic_net_arch=[64, 64],
    reward_normalization="standardize",  # see below: on this toy the default (length) learns less
    seed=0,
)
SMALL = {
    **KW,
    "reward_normalization": "length",
    "reward_steps": 5,
    "iql_batch_size": 32,
    "policy_kwargs": dict(net_arch=[16]),
    "critic_net_arch": [16],
}

# Measured with KW (800 reward-model steps on 10-step crops, then 1000 IQL steps; 100 evaluation episodes, 2 busy
# cores, ~40 s): success 0.32, reward-model accuracy 0.71 (seed 0). With the earlier block (attention dropout 0.1):
# 0.37; whole segments 0.28 (seed 1: 0.20; 2000 IQL steps: 0.34), beta=100 (~BC on all the data) 0.15. P-IQL's MLP
# reward model gets ~0.8 in its own test. The untrained policy: 0.01. Session 18, seeds 0 / 1 / 2 (KW with each seed
# and each reward_normalization, 100 episodes): standardize 0.32 / 0.22 / 0.32, none 0.28 / 0.26 / 0.28, length (PT's
# default, chosen on Meta-World, where standardised rewards leave PT at 1%) 0.16 / 0.17 / 0.25.
PT_MIN_SUCCESS, UNTRAINED_MAX_SUCCESS = 0.15, 0.05


@pytest.mark.slow
def test_pt_learns_the_toy_task(point_data):
    untrained = PT("MlpPolicy", "PointGoal-v0", point_data, **KW)
    pt = PT("MlpPolicy", "PointGoal-v0", point_data, **KW).learn(1800)
    s_pt, s_untrained = success_rate(pt, n_episodes=100), success_rate(untrained, n_episodes=100)
    acc = pt.reward_model.evaluate(point_data)["reward_accuracy"]
    print(f"toy task success: PT {s_pt:.2f}, untrained {s_untrained:.2f}; reward-model accuracy {acc:.2f}")
    assert pt.reward_done and pt._reward_updates == 800
    assert acc >= 0.65
    assert s_pt >= PT_MIN_SUCCESS and s_untrained <= UNTRAINED_MAX_SUCCESS


def test_pt_is_piql_with_the_transformer_reward_model(point_data):
    pt = PT("MlpPolicy", "PointGoal-v0", point_data, **SMALL)
    piql = PIQL("MlpPolicy", "PointGoal-v0", point_data, **{**SMALL, "reward_kwargs": None})
    assert isinstance(pt, PIQL) and isinstance(pt.reward_model, PreferenceTransformerRewardModel)
    assert pt.reward_schedule == "sequential" and pt.reward_normalization == "length"
    for name in ("policy", "critic", "value_net"):
        a, b = getattr(pt, name).state_dict(), getattr(piql, name).state_dict()
        assert {k: v.shape for k, v in a.items()} == {k: v.shape for k, v in b.items()}, name
    assert pt.reward_model.embed_dim == 16 and "net_arch" not in pt.reward_kwargs


def test_transitions_are_relabelled_with_each_segments_causal_rewards(point_data):
    std_kw = {**SMALL, "reward_normalization": "standardize"}
    model = PT("MlpPolicy", "PointGoal-v0", point_data, **std_kw).learn(6)  # 5 reward-model steps, 1 IQL step
    tr = model.relabelled_transitions()
    r, _ = model.reward_model.predict_segments(point_data.obs, point_data.action, point_data.mask)
    flat = r[tr["seg"].numpy(), tr["t"].numpy()]
    mean, std = model.reward_stats
    assert mean == pytest.approx(float(flat.mean()), rel=1e-4) and std == pytest.approx(float(flat.std(ddof=1)), rel=1e-3)
    expected = (flat - mean) / std  # reward_normalization="standardize"
    np.testing.assert_allclose(tr["reward"][tr["seg"], tr["t"]].numpy(), expected, rtol=1e-4, atol=1e-5)
    # joint schedule: IQL reads the model as it is now, segment by segment
    joint = PT("MlpPolicy", "PointGoal-v0", point_data, **{**std_kw, "reward_schedule": "joint", "reward_steps": 100})
    with pytest.warns(UserWarning, match="stops short"):
        joint.learn(2)
    _, _, reward, _ = joint._iql_batch()
    assert reward.shape == (32,) and th.isfinite(reward).all() and reward.std() > 0


@pytest.mark.parametrize("crop", [10, None])
def test_length_normalization_divides_each_reward_by_its_scored_window(point_data, crop):
    """reward_normalization="length": r_t / H, H the window the reward model scored (crops of 10 of the 20-step
    segments, or the whole segments), in the cache and in the joint phase."""
    n, length = point_data.obs.shape[:2]
    lengths = point_data.mask.sum(axis=1) if point_data.mask is not None else np.full(n, length)
    assert lengths.min() == 20
    lengths = np.minimum(lengths, crop or length)
    kw = {**SMALL, "segment_length": crop, "reward_normalization": "length"}
    model = PT("MlpPolicy", "PointGoal-v0", point_data, **kw).learn(6)
    tr = model.relabelled_transitions()
    r, _ = model.reward_model.predict_segments(point_data.obs, point_data.action, point_data.mask)
    seg, t = tr["seg"].numpy(), tr["t"].numpy()
    np.testing.assert_allclose(tr["reward"][tr["seg"], tr["t"]].numpy(), r[seg, t] / lengths[seg], rtol=1e-4, atol=1e-7)
    assert model.reward_stats[1] == pytest.approx(float(r[seg, t].std(ddof=1)), rel=1e-3)  # stats of the raw rewards
    # joint schedule: the same division on the model's current rewards
    joint = PT(
        "MlpPolicy",
        "PointGoal-v0",
        point_data,
        **{**kw, "reward_schedule": "joint", "reward_steps": 100},
    )
    with pytest.warns(UserWarning, match="stops short"):
        joint.learn(2)
    state = joint._transition_generator.get_state()
    _, _, reward, _ = joint._iql_batch()
    joint._transition_generator.set_state(state)
    joint.reward_normalization = "none"
    _, _, raw, _ = joint._iql_batch()  # the same transitions (same generator state), the model's raw rewards
    tr = joint.relabelled_transitions()
    joint._transition_generator.set_state(state)
    idx = th.randint(tr["seg"].shape[0], (32,), generator=joint._transition_generator)  # iql_batch_size=32
    expected = raw / th.as_tensor(lengths, dtype=th.float32)[tr["seg"][idx]]
    np.testing.assert_allclose(reward.numpy(), expected.numpy(), rtol=1e-5)
    assert not np.allclose(reward.numpy(), raw.numpy())


def test_save_load_and_load_safe(point_data, tmp_path):
    model = PT("MlpPolicy", "PointGoal-v0", point_data, **SMALL).learn(8)
    model.save(tmp_path / "pt")
    obs = np.random.default_rng(0).uniform(-1, 1, (32, 4)).astype(np.float32)
    before, _ = model.predict(obs, deterministic=True)
    for loaded in (PT.load(tmp_path / "pt.zip"), PT.load_safe(tmp_path / "pt.zip", env="PointGoal-v0")):
        after, _ = loaded.predict(obs, deterministic=True)
        np.testing.assert_array_equal(before, after)
        a, b = model.reward_model.net.state_dict(), loaded.reward_model.net.state_dict()
        assert all(th.equal(a[k], b[k]) for k in a)
        assert isinstance(loaded.reward_model, PreferenceTransformerRewardModel) and loaded.reward_done
        r1, w1 = model.reward_model.predict_segments(point_data.obs[:4], point_data.action[:4])
        r2, w2 = loaded.reward_model.predict_segments(point_data.obs[:4], point_data.action[:4])
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(w1, w2)
    # a fitted PT reward model starts a run (and a P-IQL one is refused)
    model.reward_model.save(tmp_path / "rm")
    again = PT("MlpPolicy", "PointGoal-v0", point_data, **{**SMALL, "reward_steps": 0, "reward_model": tmp_path / "rm.zip"})
    assert again.reward_done and again.reward_kwargs["embed_dim"] == 16


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(reward_kwargs=dict(net_arch=[8])), r"unknown reward_kwargs \['net_arch'\]"),
        (dict(reward_kwargs=dict(embed_dim=10, n_heads=4)), "n_heads=4 must divide embed_dim=10"),
        (dict(reward_kwargs=dict(batch_size=7)), "disagrees with batch_size"),
        (dict(reward_schedule="alternating"), "reward_schedule must be one of"),
    ],
)
def test_bad_arguments(point_data, kwargs, match):
    with pytest.raises(ValueError, match=match):
        PT("MlpPolicy", "PointGoal-v0", point_data, **kwargs)


def test_a_piql_reward_model_is_refused(point_data, tmp_path):
    piql = PIQL("MlpPolicy", "PointGoal-v0", point_data, **{**SMALL, "reward_kwargs": None}).learn(6)
    piql.reward_model.save(tmp_path / "mlp")
    with pytest.raises(ValueError, match="a PreferenceRewardModel file, not a PreferenceTransformerRewardModel"):
        PT("MlpPolicy", "PointGoal-v0", point_data, **{**SMALL, "reward_steps": 0, "reward_model": tmp_path / "mlp.zip"})


def test_load_safe_refuses_more_blocks_than_the_file_holds(point_data, tmp_path, monkeypatch):
    """``n_layers`` of a file's reward_kwargs must match the stored blocks: checked before anything is built."""
    import json
    import zipfile

    from sb3_cpl.io.safe_load import UnsafeModelError

    PT("MlpPolicy", "PointGoal-v0", point_data, **SMALL).save(tmp_path / "pt.zip")

    def rewrite(n_layers: object, name: str) -> object:
        with zipfile.ZipFile(tmp_path / "pt.zip") as zin, zipfile.ZipFile(tmp_path / name, "w") as zout:
            for item in zin.infolist():
                raw = zin.read(item.filename)
                if item.filename == "data":
                    d = json.loads(raw)
                    assert d["reward_kwargs"].get("n_layers", 1) == 1  # SMALL keeps the default: one block
                    d["reward_kwargs"]["n_layers"] = n_layers
                    raw = json.dumps(d).encode()
                zout.writestr(item, raw)
        return tmp_path / name

    built: list[int] = []
    monkeypatch.setattr(PT, "_setup_model", lambda self: built.append(1))
    with pytest.raises(UnsafeModelError, match=r"many\.zip: reward_kwargs\['n_layers'\] declares 100000 transformer "):
        PT.load_safe(rewrite(100_000, "many.zip"), env="PointGoal-v0")
    with pytest.raises(UnsafeModelError, match=r"zero\.zip: reward_kwargs\['n_layers'\] holds 0"):
        PT.load_safe(rewrite(0, "zero.zip"), env="PointGoal-v0")
    assert built == []


def test_pt_names_itself_in_its_warnings(point_data):
    with pytest.warns(UserWarning, match=r"^PT: the reward phase \(reward_steps=50: 50 reward-model steps to go\)"):
        PT("MlpPolicy", "PointGoal-v0", point_data, **{**SMALL, "reward_steps": 50}).learn(10)
