"""The dataset key ``behaviour_log_prob``: format, what the behaviours write, and the BC estimate."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.stats import norm

from sb3_cpl.data import behaviour_logp as bl
from sb3_cpl.data.dataset import DatasetError, PreferenceDataset
from sb3_cpl.data.generate.behaviour import PolicyBehaviour, RandomBehaviour
from sb3_cpl.data.toy import make_point_dataset
from sb3_cpl.distributions import clipped_gaussian_log_prob_np


def _tiny(n: int = 3, length: int = 4, **kw: Any) -> PreferenceDataset:
    rng = np.random.default_rng(0)
    return PreferenceDataset(
        rng.normal(size=(n, length, 2)).astype(np.float32),
        rng.uniform(-1, 1, size=(n, length, 1)).astype(np.float32),
        pairs=np.array([[0, 1], [1, 2]]),
        label=np.array([1.0, 0.0], np.float32),
        **kw,
    )


def test_clipped_gaussian_log_prob_by_hand() -> None:
    # inside the bounds: the Gaussian density; on a bound: the mass beyond it
    inside = clipped_gaussian_log_prob_np(np.array([0.5]), np.array([0.0]), 1.0)
    assert inside == pytest.approx(-0.125 - 0.5 * math.log(2 * math.pi))
    upper = clipped_gaussian_log_prob_np(np.array([1.0]), np.array([0.0]), 1.0)
    assert upper == pytest.approx(math.log(norm.sf(1.0)))  # P(N(0,1) >= 1) = 0.1587
    lower = clipped_gaussian_log_prob_np(np.array([-1.0]), np.array([0.5]), 0.5)
    assert lower == pytest.approx(math.log(norm.cdf(-3.0)))  # P(N(0.5, 0.25) <= -1)
    both = clipped_gaussian_log_prob_np(np.array([[0.5, 1.0]]), np.array([[0.0, 0.0]]), 1.0)
    np.testing.assert_allclose(both, [inside + upper])
    with pytest.raises(ValueError, match="std must be > 0"):
        clipped_gaussian_log_prob_np(np.array([0.0]), np.array([0.0]), 0.0)


def test_clipped_gaussian_is_a_probability_distribution() -> None:
    # density inside + the two atoms integrate to one
    mu, sigma = 0.7, 0.4
    grid = np.linspace(-1, 1, 200_001)[1:-1]
    density = np.exp(clipped_gaussian_log_prob_np(grid[:, None], np.full((grid.size, 1), mu), sigma))
    atoms = np.exp(clipped_gaussian_log_prob_np(np.array([[-1.0], [1.0]]), np.full((2, 1), mu), sigma))
    assert np.trapezoid(density, grid) + atoms.sum() == pytest.approx(1.0, abs=1e-4)


def test_dataset_key_validation_round_trip_subset_replace(tmp_path: Path) -> None:
    blp = -np.arange(12, dtype=np.float32).reshape(3, 4)
    data = _tiny(behaviour_log_prob=blp.astype(np.float64))
    assert data.behaviour_log_prob is not None and data.behaviour_log_prob.dtype == np.float32
    loaded = PreferenceDataset.load(data.save(tmp_path / "d.npz"))
    np.testing.assert_array_equal(loaded.behaviour_log_prob, blp)
    np.testing.assert_array_equal(data.subset(np.array([2, 1])).behaviour_log_prob, blp[[2, 1]])
    np.testing.assert_array_equal(data.replace(label=np.array([0.0, 1.0])).behaviour_log_prob, blp)
    assert data.replace(behaviour_log_prob=None).behaviour_log_prob is None
    with pytest.raises(DatasetError, match=r"'behaviour_log_prob': expected shape \(N, L\) = \(3, 4\), found \(3, 5\)"):
        _tiny(behaviour_log_prob=np.zeros((3, 5), np.float32))
    bad = blp.copy()
    bad[1, 2] = np.nan
    with pytest.raises(DatasetError, match="'behaviour_log_prob': contains 1 NaN or inf"):
        _tiny(behaviour_log_prob=bad)


class _Fixed:
    is_deterministic = True

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.array([0.9, -0.2], dtype=np.float32)


def test_behaviours_state_the_likelihood_of_their_actions() -> None:
    beh = PolicyBehaviour(_Fixed(), action_noise=0.3)
    beh.reset(np.random.default_rng(1))
    for _ in range(20):
        a = beh(np.zeros(2))
        assert beh.last_log_prob == pytest.approx(float(clipped_gaussian_log_prob_np(a, np.array([0.9, -0.2]), 0.3)))
    unknown = PolicyBehaviour(lambda obs: np.zeros(2, np.float32), action_noise=0.3)  # may sample: unknown
    unknown.reset(np.random.default_rng(1))
    unknown(np.zeros(2))
    assert unknown.last_log_prob is None
    noiseless = PolicyBehaviour(_Fixed())
    noiseless.reset(np.random.default_rng(1))
    noiseless(np.zeros(2))
    assert noiseless.last_log_prob is None  # a point mass has no density
    rand = RandomBehaviour(action_dim=3, low=-1.0, high=1.0)
    rand.reset(np.random.default_rng(0))
    rand(np.zeros(1))
    assert rand.last_log_prob == pytest.approx(-3 * math.log(2.0))


def test_collect_writes_the_behaviour_log_prob() -> None:
    from sb3_cpl.data.generate.collect import collect
    from tests.test_collect import LineEnv  # noqa: F401  (registers TestLine-v0)

    class Half:
        is_deterministic = True

        def __call__(self, obs: np.ndarray) -> np.ndarray:
            return np.array([0.5], dtype=np.float32)

    kw: dict[str, Any] = dict(n_segments=4, n_episodes=2, segment_length=5, episode_length=12, progress=False, workers=1)
    data = collect("TestLine-v0", teacher="return", behaviour=Half(), behaviour_params={"action_noise": 0.4}, **kw)
    assert data.behaviour_log_prob is not None and data.behaviour_log_prob.shape == (4, 5)
    expected = clipped_gaussian_log_prob_np(data.action, np.full(data.action.shape, 0.5), 0.4)
    np.testing.assert_allclose(data.behaviour_log_prob, expected, rtol=1e-5)
    plain = collect("TestLine-v0", teacher="return", behaviour=Half(), **kw)  # no noise: no density
    assert plain.behaviour_log_prob is None


def test_perturbed_expert_log_prob_is_the_clipped_gaussian_around_the_misled_expert() -> None:
    pytest.importorskip("metaworld")
    from sb3_cpl.data.generate.behaviour import PerturbedExpert
    from sb3_cpl.data.generate.collect import collect

    kw: dict[str, Any] = dict(n_segments=4, n_episodes=2, segment_length=6, episode_length=20, progress=False, workers=1)
    data = collect("drawer-open-v3", "dense", "return", seed=3, **kw)
    assert data.behaviour_log_prob is not None
    episode = np.asarray(data.metadata["segments"]["episode"])
    beh = PerturbedExpert("drawer-open-v3")
    for i in range(len(data)):  # the episode's offsets come first from its own generator (see workers.EpisodeWorker)
        beh.reset(np.random.default_rng(np.random.SeedSequence([3, 0, int(episode[i])]).spawn(3)[1]))
        mean = np.stack([beh.expert(beh.perceived(o)) for o in data.obs[i]])
        expected = clipped_gaussian_log_prob_np(data.action[i], mean, 0.3)
        np.testing.assert_allclose(data.behaviour_log_prob[i], expected, rtol=1e-4, atol=1e-4)


def test_toy_has_it_and_bc_estimate_agrees_on_a_single_behaviour() -> None:
    data = make_point_dataset(n_episodes=60, n_pairs=50, expert_fraction=1.0, seed=2)
    assert data.behaviour_log_prob is not None
    est = bl.estimate(data.replace(behaviour_log_prob=None), steps=800, seed=0)
    assert est.metadata["behaviour_log_prob"]["source"] == "estimated"
    agree = bl.agreement(est.behaviour_log_prob, data.behaviour_log_prob)
    assert agree["step_pearson"] > 0.85, agree  # measured 0.96 with 150 episodes and 2,000 steps
    assert abs(agree["step_bias"]) < 0.3, agree
    untrained = bl.estimate(data.replace(behaviour_log_prob=None), steps=1, seed=0)
    assert bl.agreement(untrained.behaviour_log_prob, data.behaviour_log_prob)["step_mae"] > 2 * agree["step_mae"]


def test_cli_estimates_and_refuses_to_overwrite(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sb3_cpl.cli import main

    data = make_point_dataset(n_episodes=10, n_pairs=20, seed=0)
    src = data.replace(behaviour_log_prob=None).save(tmp_path / "in.npz")
    assert main(["estimate-behaviour-logp", "--data", str(src), "--out", str(tmp_path / "out.npz"), "--steps", "5"]) == 0
    out = PreferenceDataset.load(tmp_path / "out.npz")
    assert out.behaviour_log_prob is not None and out.behaviour_log_prob.shape == data.action.shape[:2]
    again = ["estimate-behaviour-logp", "--data", str(tmp_path / "out.npz"), "--out", str(tmp_path / "x.npz")]
    assert main(again) == 2
    assert "already there" in capsys.readouterr().err
    # --steps -5 wrote log-probs of a model never fitted, with exit 0
    bad = ["estimate-behaviour-logp", "--data", str(src), "--out", str(tmp_path / "bad.npz"), "--steps", "-5"]
    assert main(bad) == 2 and not (tmp_path / "bad.npz").exists()
    assert "steps must be an integer >= 1, got -5" in capsys.readouterr().err


def test_mixed_preset_labels_each_segment_with_its_own_behaviour() -> None:
    pytest.importorskip("metaworld")
    from sb3_cpl.data.generate.behaviour import PerturbedExpertMix, default_mix
    from sb3_cpl.data.generate.cache import NAMED_DATASETS, config_for
    from sb3_cpl.data.generate.collect import collect

    kw: dict[str, Any] = dict(n_segments=6, n_episodes=6, segment_length=5, episode_length=15, progress=False, workers=1)
    data = collect("drawer-open-v3", "mixed", "return", seed=4, **kw)
    md = data.metadata
    assert md["behaviour"]["type"] == "perturbed-expert-mix" and len(md["behaviour"]["components"]) == 2
    components = np.asarray(md["episodes"]["behaviour_component"])
    assert set(components.tolist()) == {0.0, 1.0}  # both behaviours present (seed 4)
    mix = default_mix("drawer-open-v3")
    assert [c["action_noise"] for c in md["behaviour"]["components"]] == [m["action_noise"] for m in mix] == [0.1, 0.5]
    episode = np.asarray(md["segments"]["episode"])
    beh = PerturbedExpertMix("drawer-open-v3")
    assert data.behaviour_log_prob is not None
    for i in range(len(data)):
        beh.reset(np.random.default_rng(np.random.SeedSequence([4, 0, int(episode[i])]).spawn(3)[1]))
        active = beh._active
        assert active is beh.components[int(components[episode[i]])]
        mean = np.stack([active.expert(active.perceived(o)) for o in data.obs[i]])
        expected = clipped_gaussian_log_prob_np(data.action[i], mean, active.action_noise)
        np.testing.assert_allclose(data.behaviour_log_prob[i], expected, rtol=1e-4, atol=1e-4)
    assert NAMED_DATASETS["drawer-open-mixed"]["preset"] == "mixed"
    assert config_for("drawer-open-mixed").behaviour == "perturbed-expert-mix"
    assert config_for("drawer-open-mixed").key() != config_for("drawer-open-dense").key()
    with pytest.raises(ValueError, match="weights must be 2 probabilities"):
        PerturbedExpertMix("drawer-open-v3", weights=[0.9, 0.3])


@pytest.mark.parametrize("preset", ["dense", "mixed", "hard"])
def test_older_collect_files_get_the_same_values_rebuilt_from_their_metadata(
    tmp_path: Path, preset: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("metaworld")
    from sb3_cpl.data.generate import cache, upgrade
    from sb3_cpl.data.generate.collect import collect

    kw: dict[str, Any] = dict(n_segments=4, n_episodes=3, segment_length=5, episode_length=15, progress=False, workers=1)
    data = collect("drawer-open-v3", preset, "return", seed=2, **kw)
    assert data.behaviour_log_prob is not None
    rebuilt = upgrade.behaviour_log_prob_from_metadata(data.replace(behaviour_log_prob=None))
    np.testing.assert_allclose(rebuilt, data.behaviour_log_prob, rtol=1e-5, atol=1e-5)
    # a cached file of the previous generator version moves to the current key, with the key filled in
    name = f"drawer-open-{preset}"
    params = dict(n_segments=4, n_episodes=3, segment_length=5, episode_length=15, teacher="return", seed=2)
    md = dict(data.metadata, generator_version=2, config_hash="old")
    old = data.replace(behaviour_log_prob=None, metadata=md)
    folder = tmp_path / "datasets"
    folder.mkdir()
    old.save(folder / f"{name}-0123456789abcdef.npz")
    orig_config_for = cache.config_for  # the named dataset, with these small parameters
    monkeypatch.setattr(cache, "config_for", lambda n, **p: orig_config_for(n, **{**params, **p}))
    monkeypatch.setattr(cache, "cached_path", lambda n, **p: folder / f"{n}-{orig_config_for(n, **params).key()}.npz")
    written = upgrade.upgrade_cached(name, tmp_path)
    assert upgrade.upgrade_cached(name, tmp_path) is None  # done once
    assert written is not None and written.name == f"{name}-{orig_config_for(name, **params).key()}.npz"
    new = PreferenceDataset.load(written)
    np.testing.assert_allclose(new.behaviour_log_prob, data.behaviour_log_prob, rtol=1e-5, atol=1e-5)
    assert new.metadata["generator_version"] == 3 and new.metadata["upgraded_from_version"] == 2
    np.testing.assert_array_equal(new.obs, data.obs)


def test_an_episode_s_log_probs_in_one_call_equal_the_per_step_values_exactly() -> None:
    from sb3_cpl.data.generate.behaviour import episode_log_probs

    rng = np.random.default_rng(0)
    beh = PolicyBehaviour(_Fixed(), action_noise=0.5)  # mean (0.9, -0.2): many draws clip at +1
    beh.reset(rng)
    steps, per_step = [], []
    for _ in range(50):
        beh(np.zeros(2))
        assert beh.last_gaussian is not None
        steps.append(beh.last_gaussian)
        per_step.append(beh.last_log_prob)  # computed from the same tuple, one step at a time
    assert any(s[0][0] == 1.0 for s in steps)  # the bound's atom is exercised
    assert episode_log_probs(steps) == per_step  # float64 values, bit for bit
    # a float step (a known density of another kind) stays as it is; another noise level goes step by step
    other = (np.array([0.1, 0.2]), np.array([0.0, 0.0]), 0.2, -1.0, 1.0)
    mixed = episode_log_probs([steps[0], -1.5, other])
    assert mixed == [per_step[0], -1.5, float(clipped_gaussian_log_prob_np(*other))]
    assert episode_log_probs([steps[0], None]) is None  # one unknown step: unknown for the episode
    assert episode_log_probs([]) == []


def test_the_misled_expert_sees_offsets_on_present_objects_and_the_goal_only() -> None:
    pytest.importorskip("metaworld")
    from sb3_cpl.data.generate.behaviour import PerturbedExpert

    beh = PerturbedExpert("drawer-open-v3")
    beh.reset(np.random.default_rng(0))
    beh._obj_offset, beh._goal_offset = np.array([0.1, 0.2, 0.3]), np.array([-1.0, 0.0, 2.0])
    obs = np.arange(1, 40, dtype=np.float64)
    obs[11:18] = 0.0  # no second object (this frame)
    obs[29:36] = 0.0  # nor in the previous frame
    seen = beh.perceived(obs)
    expected = obs.copy()
    expected[4:7] += [0.1, 0.2, 0.3]  # object 1, this frame
    expected[22:25] += [0.1, 0.2, 0.3]  # object 1, previous frame
    expected[36:39] += [-1.0, 0.0, 2.0]  # the goal
    np.testing.assert_array_equal(seen, expected)
    assert obs[4] == 5.0  # the observation itself is not changed


def test_a_fixed_direction_gives_every_episode_the_same_offsets_and_is_recorded() -> None:
    pytest.importorskip("metaworld")
    from sb3_cpl.data.generate.behaviour import PerturbedExpert, make_behaviour

    beh = PerturbedExpert("drawer-open-v3", strength=(0.1, 0.3), direction=[3.0, 0.0, 4.0])
    rng = np.random.default_rng(1)
    for _ in range(5):
        s = beh.reset(rng)["strength"]
        assert 0.1 <= s <= 0.3
        np.testing.assert_allclose(beh._obj_offset, [0.6 * s, 0.0, 0.8 * s])  # normalised: (3, 0, 4) / 5
        np.testing.assert_allclose(beh._goal_offset, beh._obj_offset)
    assert beh.config()["direction"] == [0.6, 0.0, 0.8]
    rebuilt = make_behaviour("perturbed-expert", "drawer-open-v3", {k: beh.config()[k] for k in ("strength", "direction")})
    assert isinstance(rebuilt, PerturbedExpert) and rebuilt.direction is not None
    np.testing.assert_array_equal(rebuilt.direction, beh.direction)
    assert "direction" not in PerturbedExpert("drawer-open-v3").config()  # random directions: the config of before
    for bad in ([0.0, 0.0, 0.0], [1.0, 2.0], [1.0, float("nan"), 0.0]):
        with pytest.raises(ValueError, match="direction must be 3 finite numbers"):
            PerturbedExpert("drawer-open-v3", direction=bad)


def test_a_policy_and_random_actions_keep_the_env_s_bounds_and_the_metadata_says_so() -> None:
    # Pendulum's actions lie in [-2, 2]: a policy's 1.8 was stored as 1.0 (clipped to [-1, 1]), the random
    # behaviour's metadata said [-1, 1], and the values rebuilt from it were those of a [-1, 1]^4 box
    from sb3_cpl.data.generate import upgrade
    from sb3_cpl.data.generate.collect import collect

    kw: dict[str, Any] = dict(n_segments=4, n_pairs=2, n_episodes=2, segment_length=5, episode_length=20, workers=1)
    kw.update(progress=False)
    data = collect("Pendulum-v1", "dense", "return", seed=0, behaviour=lambda obs: np.array([1.8], np.float32), **kw)
    np.testing.assert_allclose(data.action, 1.8, rtol=1e-6)
    assert data.metadata["behaviour"]["low"] == -2.0 and data.metadata["behaviour"]["high"] == 2.0

    class _AtOnePointEight:
        is_deterministic = True  # its mean is known: the noise's likelihood is recorded

        def __call__(self, obs: np.ndarray) -> np.ndarray:
            return np.array([1.8], dtype=np.float32)

    noisy = PolicyBehaviour(_AtOnePointEight(), action_noise=0.1)
    data = collect("Pendulum-v1", "dense", "return", seed=0, behaviour=noisy, **kw)
    assert data.action.max() > 1.0 and data.action.max() <= 2.0
    inside = data.action[..., 0] < 2.0  # the density of N(1.8, 0.1) where the action was not clipped at +2
    want = norm.logpdf(data.action[..., 0], loc=1.8, scale=0.1)
    np.testing.assert_allclose(data.behaviour_log_prob[inside], want[inside], rtol=1e-5)
    data = collect("Pendulum-v1", "dense", "return", seed=0, behaviour="random", **kw)
    assert data.metadata["behaviour"]["low"] == -2.0 and data.metadata["behaviour"]["high"] == 2.0
    np.testing.assert_allclose(data.behaviour_log_prob, -math.log(4.0), rtol=1e-6)
    rebuilt = upgrade.behaviour_log_prob_from_metadata(data.replace(behaviour_log_prob=None))
    np.testing.assert_allclose(rebuilt, -math.log(4.0), rtol=1e-6)  # it rebuilt -log(2**4) = -2.77


def test_a_behaviour_object_is_not_recorded_as_the_named_behaviour() -> None:
    pytest.importorskip("metaworld")
    from sb3_cpl.data.generate import upgrade
    from sb3_cpl.data.generate.behaviour import PerturbedExpert
    from sb3_cpl.data.generate.collect import collect

    kw: dict[str, Any] = dict(n_segments=2, n_episodes=2, segment_length=5, episode_length=15, progress=False, workers=1)
    beh = PerturbedExpert("drawer-open-v3", strength=(0.0, 0.0), action_noise=0.05)
    data = collect("drawer-open-v3", "dense", "return", seed=0, behaviour=beh, **kw)
    assert data.metadata["config"]["behaviour"] == "object:perturbed-expert"  # it said "perturbed-expert", params {}
    named = collect("drawer-open-v3", "dense", "return", seed=0, **kw)
    assert data.metadata["config_hash"] != named.metadata["config_hash"]
    with pytest.raises(DatasetError, match="cannot be rebuilt from the metadata"):  # it rebuilt noise 0.3's values
        upgrade.behaviour_log_prob_from_metadata(data.replace(behaviour_log_prob=None))
