"""Data generation: teachers, labels, segments, collect(), the cache and the ``collect`` command."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from sb3_cpl.data.dataset import PreferenceDataset
from sb3_cpl.data.generate.collect import collect
from sb3_cpl.data.generate.config import CollectConfig
from sb3_cpl.data.generate.segments import sample_starts, segments_per_episode
from sb3_cpl.data.generate.teachers import (
    expert_value,
    label_agreement,
    label_pairs,
    random_pairs,
    regret_scores,
    return_scores,
)


# ---------------------------------------------------------------------- a tiny deterministic environment
class LineEnv(gym.Env):
    """x_{t+1} = x_t + a (a in [-1, 1]), reward = x_{t+1}, starts at 0, never terminates."""

    def __init__(self) -> None:
        self.observation_space = spaces.Box(-100.0, 100.0, shape=(1,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.x = 0.0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.x = 0.0
        return np.array([self.x], dtype=np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.x += float(np.clip(action, -1.0, 1.0)[0])
        return np.array([self.x], dtype=np.float32), self.x, False, False, {"is_success": self.x >= 3.0}

    def get_sim_state(self) -> np.ndarray:
        return np.array([self.x])

    def set_sim_state(self, state: np.ndarray) -> np.ndarray:
        self.x = float(state[0])
        return np.array([self.x], dtype=np.float32)


if "TestLine-v0" not in gym.registry:
    gym.register("TestLine-v0", entry_point=LineEnv)


def half_step(obs: np.ndarray) -> np.ndarray:
    return np.array([0.5], dtype=np.float32)


def full_step(obs: np.ndarray) -> np.ndarray:
    return np.array([1.0], dtype=np.float32)


def test_regret_teacher_equals_hand_computation() -> None:
    gamma, horizon = 0.9, 3
    env = gym.make("TestLine-v0")
    env.reset(seed=0)
    # V*(x) with the expert stepping +1: rewards x+1, x+2, x+3
    assert expert_value(env, np.array([2.0]), full_step, horizon, gamma) == pytest.approx(3 + 0.9 * 4 + 0.81 * 5)
    tail = 0.729 * 5 / (1 - 0.9)  # gamma^H * last reward / (1 - gamma)
    assert expert_value(env, np.array([2.0]), full_step, horizon, gamma, bootstrap_tail=True) == pytest.approx(
        3 + 0.9 * 4 + 0.81 * 5 + tail
    )
    # one segment of length 2 from x=1 with the behaviour stepping +0.5: rewards 1.5, 2.0; ends at x=2
    v_start = 2 + 0.9 * 3 + 0.81 * 4  # V*(1)
    v_end = 3 + 0.9 * 4 + 0.81 * 5  # V*(2)
    expected = 1.5 + 0.9 * 2.0 + 0.81 * v_end - v_start
    got = regret_scores(np.array([[1.5, 2.0]]), np.array([v_start]), np.array([v_end]), gamma)
    assert got[0] == pytest.approx(expected)
    assert return_scores(np.array([[1.5, 2.0]]), gamma)[0] == pytest.approx(1.5 + 0.9 * 2.0)


def test_collect_regret_on_the_tiny_env_matches_hand_computation() -> None:
    gamma, horizon, seg_len = 0.9, 3, 2
    data = collect(
        "TestLine-v0",
        "sparse",
        "regret",
        seed=1,
        n_segments=6,
        n_pairs=3,
        n_episodes=2,
        segment_length=seg_len,
        episode_length=6,
        behaviour=half_step,
        expert=full_step,
        gamma=gamma,
        horizon=horizon,
        bootstrap_tail=False,
        workers=1,
        progress=False,
    )

    def v_star(x: float) -> float:
        return sum(gamma**k * (x + k + 1) for k in range(horizon))

    starts = data.metadata["segments"]["start"]
    assert len(starts) == 6
    assert data.reward is not None and data.score is not None
    for i, s in enumerate(starts):
        x0 = 0.5 * s
        rewards = [x0 + 0.5, x0 + 1.0]
        np.testing.assert_allclose(data.reward[i], rewards)
        expected = rewards[0] + gamma * rewards[1] + gamma**seg_len * v_star(x0 + 1.0) - v_star(x0)
        assert data.score[i] == pytest.approx(expected, rel=1e-6)
        np.testing.assert_allclose(data.next_obs[i], [x0 + 1.0])
    # labels: 1 when the second segment of the pair has the higher score
    assert data.pairs is not None and data.label is not None
    diff = data.score[data.pairs[:, 1]] - data.score[data.pairs[:, 0]]
    np.testing.assert_array_equal(data.label, np.where(diff > 0, 1.0, np.where(diff < 0, 0.0, 0.5)))


def test_labels_noise_ties_and_agreement() -> None:
    rng = np.random.default_rng(0)
    scores = np.array([0.0, 1.0, 1.0, 3.0])
    pairs = np.array([[0, 1], [1, 0], [1, 2], [3, 0]])
    np.testing.assert_array_equal(label_pairs(scores, pairs, rng), [1.0, 0.0, 0.5, 0.0])
    np.testing.assert_array_equal(label_pairs(scores, pairs, rng, mistake_rate=1.0), [0.0, 1.0, 0.5, 1.0])
    many = np.tile(np.array([[0, 1]]), (20000, 1))
    p = label_pairs(scores, many, rng, temperature=1.0).mean()
    assert p == pytest.approx(1 / (1 + np.exp(-1.0)), abs=0.02)  # Bradley-Terry: sigmoid(1 / T)
    assert label_pairs(scores, many, rng, mistake_rate=0.25).mean() == pytest.approx(0.75, abs=0.02)
    assert label_agreement(scores, scores, pairs) == 1.0
    assert label_agreement(scores, -scores, pairs) == 0.25  # only the tie agrees
    with pytest.raises(ValueError, match="mistake_rate"):
        label_pairs(scores, pairs, rng, mistake_rate=1.5)
    p2 = random_pairs(10, 5, rng)
    assert sorted(p2.ravel().tolist()) == list(range(10))
    p3 = random_pairs(4, 50, rng)
    assert (p3[:, 0] != p3[:, 1]).all()


def test_segments_spread_and_starts() -> None:
    np.testing.assert_array_equal(segments_per_episode(7, 3), [3, 2, 2])
    starts = sample_starts(250, 64, 5, np.random.default_rng(0))
    assert len(set(starts.tolist())) == 5 and starts.min() >= 0 and starts.max() <= 186
    assert sample_starts(10, 64, 3, np.random.default_rng(0)).size == 0


def test_bad_arguments_name_the_problem() -> None:
    with pytest.raises(ValueError, match="unknown teacher 'regrets'; did you mean 'regret'"):
        collect("TestLine-v0", teacher="regrets", behaviour=half_step, progress=False)
    with pytest.raises(ValueError, match="unknown preset 'medium'"):
        collect("TestLine-v0", preset="medium", behaviour=half_step, progress=False)
    with pytest.raises(ValueError, match="unknown environment id 'TestLin-v0'; did you mean 'TestLine-v0'"):
        collect("TestLin-v0", behaviour=half_step, progress=False)
    with pytest.raises(ValueError, match="needs an expert"):
        collect("TestLine-v0", teacher="regret", behaviour=half_step, episode_length=70, progress=False)
    with pytest.raises(ValueError, match="shorter than segment_length"):
        collect("TestLine-v0", teacher="return", behaviour=half_step, episode_length=10, progress=False)


def test_an_env_without_a_time_limit_is_an_error_not_an_endless_episode(monkeypatch: pytest.MonkeyPatch) -> None:
    """TestLine-v0 never ends; without episode_length the old loop stepped it forever."""
    from sb3_cpl.data.generate import workers

    monkeypatch.setattr(workers, "MAX_EPISODE_STEPS", 200)
    with pytest.raises(RuntimeError, match="TestLine-v0: an episode ran 200 steps without ending .*set episode_length"):
        collect("TestLine-v0", teacher="return", behaviour=half_step, n_episodes=1, workers=1, progress=False)
    data = collect(  # with a time limit the same call runs
        "TestLine-v0", teacher="return", behaviour=half_step, n_episodes=1, episode_length=200, workers=1, progress=False
    )
    assert data.metadata["summary"]["mean_episode_length"] == 200


def test_options_that_would_be_ignored_or_crash_later_are_refused_up_front() -> None:
    kw: dict[str, Any] = dict(teacher="return", behaviour=half_step, episode_length=20, segment_length=5, progress=False)
    with pytest.raises(ValueError, match="seed must be >= 0, got -1"):
        collect("TestLine-v0", seed=-1, **kw)
    with pytest.raises(ValueError, match="n_segments must be a whole number, got 2.5"):
        collect("TestLine-v0", n_segments=2.5, **kw)
    with pytest.raises(ValueError, match=r"env_kwargs\['max_episode_steps'\]: give the episode length as episode_length="):
        collect("TestLine-v0", env_kwargs={"max_episode_steps": 12}, **kw)
    with pytest.raises(ValueError, match="n_pairs=0 stores scores only"):
        collect("TestLine-v0", temperature=5.0, **kw)
    with pytest.raises(ValueError, match="unknown preset 'bogus'"):
        CollectConfig("TestLine-v0", preset="bogus").validate()
    one = collect("TestLine-v0", n_segments=1, n_episodes=1, **kw)  # one segment: no summary pairs, no crash
    assert len(one) == 1 and one.pairs is None


def test_one_experts_options_are_refused_for_the_mixed_presets_and_another_behaviour_drops_the_recipe() -> None:
    with pytest.raises(ValueError, match="the hard preset mixes several perturbed experts: strength"):
        CollectConfig.from_preset("drawer-open-v3", "hard", behaviour_params={"strength": [0.0, 0.05]})
    with pytest.raises(ValueError, match="the mixed preset mixes several perturbed experts: action_noise"):
        CollectConfig.from_preset("drawer-open-v3", "mixed", behaviour_params={"action_noise": 0.1})
    cfg = CollectConfig.from_preset(
        "drawer-open-v3", "hard", behaviour="perturbed-expert", behaviour_params={"strength": [0, 0.1]}
    )
    assert cfg.behaviour_params == {"strength": [0, 0.1]}  # the hard recipe belongs to the mix
    assert CollectConfig.from_preset("drawer-open-v3", "hard").behaviour_params == {"recipe": "hard"}


# ---------------------------------------------------------------------- Meta-World
SMALL = dict(
    n_segments=8,
    n_episodes=4,
    segment_length=10,
    episode_length=40,
    horizon=15,
    progress=False,
)


def test_small_metaworld_dataset_is_valid_and_records_every_parameter(tmp_path: Path) -> None:
    pytest.importorskip("metaworld")
    out = tmp_path / "drawer.npz"
    data = collect("drawer-open-v2", "sparse", "regret", seed=3, n_pairs=4, workers=2, out=out, **SMALL)  # type: ignore[arg-type]
    loaded = PreferenceDataset.load(out)
    env = gym.make("drawer-open-v3")
    loaded.check_spaces(env.observation_space, env.action_space)
    assert loaded.obs.shape == (8, 10, 39) and loaded.action.shape == (8, 10, 4) and loaded.next_obs.shape == (8, 39)
    assert loaded.num_pairs == 4 and loaded.score is not None
    md = loaded.metadata
    config = CollectConfig(**md["config"])
    assert config.key() == md["config_hash"]
    for field in (
        "n_segments",
        "n_episodes",
        "segment_length",
        "episode_length",
        "horizon",
        "gamma",
        "bootstrap_tail",
        "temperature",
        "mistake_rate",
        "behaviour_params",
        "env_kwargs",
        "seed",
    ):
        assert field in md["config"]
    assert md["env_id"] == "drawer-open-v3" and md["requested_env_id"] == "drawer-open-v2"
    assert md["preset"] == "sparse" and md["teacher"] == "regret" and md["seed"] == 3
    assert md["teacher_params"]["horizon"] == 15 and md["teacher_params"]["gamma"] == 0.99
    assert md["behaviour"]["type"] == "perturbed-expert" and md["behaviour"]["strength"] == [0.0, 0.12]
    assert md["behaviour"]["action_noise"] == 0.3
    assert len(md["episodes"]["behaviour_strength"]) == 4
    assert 0.0 <= md["behaviour_success_rate"] <= 1.0
    assert {"metaworld", "mujoco", "gymnasium", "numpy"} <= set(md["versions"])
    assert md["time_taken_s"] > 0 and md["format_version"] == 1
    assert md["labels"]["convention"].startswith("label = P(segment pairs[:, 1] preferred)")
    summary = md["summary"]
    for key in ("behaviour_success_rate", "mean_return", "label_balance", "return_regret_agreement", "time_taken_s"):
        assert key in summary
    np.testing.assert_array_equal(loaded.score, data.score)


def test_same_seed_same_arrays_whatever_the_workers() -> None:
    pytest.importorskip("metaworld")
    kw: dict[str, Any] = dict(SMALL, n_segments=6, n_episodes=3)
    a = collect("drawer-open-v3", "dense", "regret", seed=7, workers=1, **kw)
    b = collect("drawer-open-v3", "dense", "regret", seed=7, workers=2, **kw)
    c = collect("drawer-open-v3", "dense", "regret", seed=8, workers=2, **kw)
    assert a.pairs is None and a.score is not None  # dense: scores only (CPL's rank mode)
    assert a.arrays().keys() == b.arrays().keys()
    for key, arr in a.arrays().items():
        np.testing.assert_array_equal(arr, b.arrays()[key], err_msg=key)
    assert not np.array_equal(a.obs, c.obs)


def test_sb3_model_and_callable_behaviours_and_return_teacher() -> None:
    pytest.importorskip("metaworld")
    from stable_baselines3 import PPO

    env = gym.make("drawer-open-v3")
    model = PPO("MlpPolicy", env, n_steps=64, seed=0, device="cpu")
    kw: dict[str, Any] = dict(SMALL, n_segments=4, n_episodes=2)
    data = collect(
        "drawer-open-v3", "dense", "return", behaviour=model, behaviour_params={"action_noise": 0.1}, workers=2, **kw
    )
    assert data.metadata["behaviour"]["policy"] == "PPO" and data.metadata["summary"]["return_regret_agreement"] is None
    np.testing.assert_allclose(data.score, return_scores(data.reward, 0.99), rtol=1e-5)
    data2 = collect("drawer-open-v3", "dense", "return", behaviour=lambda obs: np.zeros(4, np.float32), workers=1, **kw)
    np.testing.assert_array_equal(data2.action, 0.0)


def test_cache_generates_once_and_keys_on_parameters(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("metaworld")
    from sb3_cpl.data.generate import cache

    monkeypatch.setenv("SB3_CPL_CACHE", str(tmp_path))
    params: dict[str, Any] = dict(
        env_id="drawer-open-v3", preset="dense", n_segments=4, n_episodes=2, segment_length=10, episode_length=20, horizon=5
    )
    path = cache.cached_path(**params)
    assert path.parent == tmp_path / "datasets" and not path.exists()
    first = cache.get_or_create(workers=1, progress=False, **params)
    assert path.exists() and first.metadata["config_hash"] in path.name
    mtime = path.stat().st_mtime_ns
    second = cache.get_or_create(workers=1, progress=False, **params)
    assert path.stat().st_mtime_ns == mtime
    np.testing.assert_array_equal(first.obs, second.obs)
    assert cache.cached_path(**dict(params, seed=1)) != path
    assert cache.cached_path("drawer-open-dense") != cache.cached_path("drawer-open-sparse")
    with pytest.raises(KeyError, match="did you mean 'drawer-open-dense'"):
        cache.cached_path("drawer-open-dens")


def test_cli_collect_writes_a_dataset_and_prints_a_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("metaworld")
    from sb3_cpl.cli import main

    out = tmp_path / "d.npz"
    argv = ["collect", "--env", "drawer-open-v2", "--preset", "dense", "--teacher", "regret", "--seed", "0"]
    argv += ["--out", str(out), "--segments", "4", "--episodes", "2", "--segment-length", "10"]
    argv += ["--episode-length", "20", "--horizon", "5", "--workers", "1", "--no-progress"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    for word in ("success rate", "mean return", "P(second wins)", "return/regret label agreement", "time taken"):
        assert word in text
    assert PreferenceDataset.load(out).metadata["preset"] == "dense"
    assert main(["collect", "--env", "drawer-open-v3", "--teacher", "regrets", "--out", str(out)]) == 2


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--episodes", "0"], "--episodes must be >= 1, got 0"),
        (["--episode-length", "10"], "--episode-length=10 is shorter than --segment-length=64: no segment fits"),
        (["--pairs", "0", "--mistake-rate", "0.1"], "set --pairs or leave them at 0"),
        (["--gamma", "1.5"], "--gamma must lie in [0, 1], got 1.5"),
    ],
)
def test_cli_collect_errors_name_the_flags(
    flags: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sb3_cpl.cli import main

    out = tmp_path / "d.npz"
    assert main(["collect", "--env", "drawer-open-v3", "--out", str(out), "--no-progress", *flags]) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert not any(name in err for name in ("n_episodes", "episode_length", "n_pairs", "mistake_rate")), err
    assert not out.exists()


def test_regret_from_an_sb3_critic() -> None:
    from stable_baselines3 import SAC

    from sb3_cpl.data.generate.teachers import critic_value

    model = SAC("MlpPolicy", gym.make("TestLine-v0"), learning_starts=0, seed=0, device="cpu")
    gamma = 0.9
    data = collect(
        "TestLine-v0", "dense", "regret", seed=0, n_segments=4, n_episodes=2, segment_length=2, episode_length=6,
        behaviour=half_step, critic=model, gamma=gamma, workers=1, progress=False,
    )  # fmt: skip
    assert data.metadata["config"]["value_source"] == "critic:SAC"
    assert data.reward is not None and data.next_obs is not None
    v0, v_end = critic_value(model, data.obs[:, 0]), critic_value(model, data.next_obs)
    expected = data.reward[:, 0] + gamma * data.reward[:, 1] + gamma**2 * v_end - v0
    np.testing.assert_allclose(data.score, expected, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="critic"):
        collect("TestLine-v0", teacher="return", behaviour=half_step, critic=model, episode_length=70, progress=False)


def test_cache_key_follows_the_calibration(monkeypatch):
    """Recalibrating a task's perturbation must not serve a dataset generated with the old one."""
    import sb3_cpl.data.generate.behaviour as behaviour
    from sb3_cpl.data.generate.config import CollectConfig

    cfg = CollectConfig.from_preset("drawer-open-v3", "dense")
    before = cfg.key()
    assert CollectConfig.from_preset("drawer-open-v2", "dense").key() == before  # the alias is the same data
    monkeypatch.setitem(behaviour.CALIBRATED_STRENGTH, "drawer-open-v3", (0.0, 0.5))
    assert cfg.key() != before


# ---------------------------------------------------------------------- the config API, sim_state, the resolver
@pytest.mark.parametrize("preset", ["dense", "sparse"])
def test_replaying_a_segment_from_its_sim_state_reproduces_it(preset: str) -> None:
    """Interface 3: set_sim_state(sim_state[i]) then the segment's actions give back its obs, rewards, next_obs."""
    pytest.importorskip("metaworld")
    kw: dict[str, Any] = dict(SMALL, n_segments=4, n_episodes=2, n_pairs=2 if preset == "sparse" else None)
    data = collect("drawer-open-v3", preset, "return", seed=5, workers=1, env_kwargs={"reward": "dense"}, **kw)
    md = data.metadata
    assert data.sim_state is not None and data.sim_state.shape == (4, 324) and data.sim_state.dtype == np.float64
    assert data.next_obs is not None and data.reward is not None
    env = gym.make(md["env_id"], episode_length=md["episode_length"], **md["env_kwargs"])  # a fresh env, from metadata
    env.reset(seed=123)  # another episode: set_sim_state must restore everything
    for i in range(len(data)):
        np.testing.assert_array_equal(env.unwrapped.set_sim_state(data.sim_state[i]), data.obs[i, 0])
        for t in range(data.segment_length):
            obs, reward, _, _, _ = env.step(data.action[i, t])
            expected = data.obs[i, t + 1] if t + 1 < data.segment_length else data.next_obs[i]
            np.testing.assert_array_equal(obs, expected, err_msg=f"segment {i} step {t}")
            assert np.float32(reward) == data.reward[i, t]


def test_a_config_is_the_one_source_of_truth() -> None:
    kw: dict[str, Any] = dict(n_segments=6, n_pairs=3, n_episodes=2, segment_length=2, episode_length=6, gamma=0.9)
    config = CollectConfig.from_preset("TestLine-v0", "sparse", teacher="return", seed=2, **kw)
    a = collect(config, behaviour=half_step, workers=1, progress=False)
    b = collect("TestLine-v0", "sparse", "return", seed=2, behaviour=half_step, workers=1, progress=False, **kw)
    for key, arr in a.arrays().items():
        np.testing.assert_array_equal(arr, b.arrays()[key], err_msg=key)
    assert a.metadata["config"] == b.metadata["config"] and a.metadata["config"]["behaviour"] == "function"
    assert config.behaviour == "perturbed-expert"  # the caller's config is not changed
    np.testing.assert_array_equal(a.sim_state, a.obs[:, 0].astype(np.float64))  # LineEnv's state is its x
    with pytest.raises(TypeError, match="set n_segments in the config"):
        collect(config, behaviour=half_step, n_segments=4, progress=False)
    with pytest.raises(TypeError, match="set behaviour in the config"):
        collect(config, behaviour="random", progress=False)
    with pytest.raises(ValueError, match="value_source='critic:SAC' needs the model"):
        collect(CollectConfig.from_preset("TestLine-v0", value_source="critic:SAC"), expert=full_step, progress=False)


def test_cache_passes_the_whole_config_value_source_included(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A critic's value source cannot be cached, and is no longer dropped (which generated expert data instead)."""
    pytest.importorskip("metaworld")
    from sb3_cpl.data.generate import cache

    monkeypatch.setenv("SB3_CPL_CACHE", str(tmp_path))
    params: dict[str, Any] = dict(env_id="drawer-open-v3", n_segments=2, n_episodes=1, segment_length=10, episode_length=20)
    with pytest.raises(ValueError, match="value_source='critic:SAC' needs the model"):
        cache.get_or_create(workers=1, progress=False, value_source="critic:SAC", **params)
    assert not list(tmp_path.rglob("*.npz"))


def test_one_resolver_for_names_and_paths_only_in_the_dataset(tmp_path: Path) -> None:
    from sb3_cpl.data.dataset import DatasetError
    from sb3_cpl.data.named import env_id_of, resolve
    from sb3_cpl.data.toy import make_point_dataset

    toy = make_point_dataset(seed=3)
    np.testing.assert_array_equal(resolve("toy:3").obs, toy.obs)
    with pytest.raises(DatasetError, match="sb3_cpl.data.named.resolve"):
        PreferenceDataset.from_path_or_dataset("toy:3")
    path = toy.save(tmp_path / "toy.npz")
    np.testing.assert_array_equal(PreferenceDataset.from_path_or_dataset(path).obs, resolve(str(path)).obs)
    assert resolve(toy) is toy
    from stable_baselines3.common.env_util import make_vec_env

    assert env_id_of("TestLine-v0") == env_id_of(gym.make("TestLine-v0")) == "TestLine-v0"
    assert env_id_of(make_vec_env("TestLine-v0", n_envs=1)) == "TestLine-v0"
    # auto is the env's dense dataset, "<env id>:dense": generated by collect (which needs an expert for this env)
    with pytest.raises(ValueError, match="the regret teacher needs an expert for 'TestLine-v0'"):
        resolve("auto", "TestLine-v0")
    with pytest.raises(ValueError, match="needs an env created from a gymnasium id"):
        resolve("auto")
    with pytest.raises(DatasetError, match="did you mean 'toy'"):
        resolve("tyo")


@pytest.mark.parametrize("workers", [1, 2])
def test_a_stopped_collect_resumes_from_its_finished_episodes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, workers: int
) -> None:
    """Each finished episode is kept beside ``out``; the rerun runs only the others and writes the same arrays as an
    uninterrupted run; the folder goes once the dataset is written; another configuration's episodes are not used."""
    from sb3_cpl.data.generate.workers import EpisodeWorker

    kw: dict[str, Any] = dict(
        behaviour="random", n_segments=12, n_pairs=6, n_episodes=6, segment_length=3, episode_length=8, progress=False
    )
    whole = collect("TestLine-v0", "sparse", "return", seed=3, workers=1, **kw)
    out = tmp_path / "line.npz"
    partial = tmp_path / "line.npz.partial"
    real_run = EpisodeWorker.run
    ran: list[int] = []

    def stop_at_4(self: EpisodeWorker, index: int) -> dict[str, Any]:
        if index == 4:
            raise KeyboardInterrupt  # the machine stops in the middle of episode 4
        return real_run(self, index)

    monkeypatch.setattr(EpisodeWorker, "run", stop_at_4)
    with pytest.raises(KeyboardInterrupt):
        collect("TestLine-v0", "sparse", "return", seed=3, workers=1, out=out, **kw)
    assert not out.exists()
    assert sorted(p.name for p in partial.glob("episode_*.npz")) == [f"episode_{i:06d}.npz" for i in range(4)]

    def counting(self: EpisodeWorker, index: int) -> dict[str, Any]:
        ran.append(index)
        return real_run(self, index)

    monkeypatch.setattr(EpisodeWorker, "run", counting)
    resumed = collect("TestLine-v0", "sparse", "return", seed=3, workers=workers, out=out, **kw)
    if workers == 1:  # (forked workers count in their own memory)
        assert ran == [4, 5]
    assert resumed.metadata["resumed_episodes"] == 4 and not partial.exists()
    loaded = PreferenceDataset.load(out)
    assert loaded.arrays().keys() == whole.arrays().keys()
    for key, arr in whole.arrays().items():
        np.testing.assert_array_equal(loaded.arrays()[key], arr, err_msg=key)
    assert loaded.metadata["config_hash"] == whole.metadata["config_hash"]
    whole.save(tmp_path / "whole.npz")
    assert loaded.metadata["episodes"] == PreferenceDataset.load(tmp_path / "whole.npz").metadata["episodes"]

    # a folder left by another configuration (here: another seed) is cleared, not mixed in
    monkeypatch.setattr(EpisodeWorker, "run", stop_at_4)
    with pytest.raises(KeyboardInterrupt):
        collect("TestLine-v0", "sparse", "return", seed=9, workers=1, out=tmp_path / "b.npz", **kw)
    monkeypatch.setattr(EpisodeWorker, "run", real_run)
    with pytest.warns(UserWarning, match="episodes of another configuration"):
        other = collect("TestLine-v0", "sparse", "return", seed=3, workers=1, out=tmp_path / "b.npz", **kw)
    assert "resumed_episodes" not in other.metadata
    np.testing.assert_array_equal(other.obs, whole.obs)


def test_checkpoint_needs_a_keyed_configuration(tmp_path: Path) -> None:
    kw: dict[str, Any] = dict(n_segments=4, n_episodes=2, segment_length=3, episode_length=8, progress=False, workers=1)
    with pytest.raises(ValueError, match="behaviour, expert or critic object has no key"):
        collect("TestLine-v0", "sparse", "return", behaviour=half_step, out=tmp_path / "x.npz", checkpoint=True, **kw)
    with pytest.raises(ValueError, match="no out= file"):
        collect("TestLine-v0", "sparse", "return", behaviour="random", checkpoint=True, **kw)
    data = collect("TestLine-v0", "sparse", "return", behaviour=half_step, out=tmp_path / "x.npz", **kw)  # no folder
    assert len(data) == 4 and not (tmp_path / "x.npz.partial").exists()


def test_cli_collect_takes_the_behaviours_parameters_as_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--behaviour-params sets a mix's components (here the mixed preset's two behaviours at one noise level);
    --action-noise still goes over it; bad JSON, a non-object and an unknown parameter are refused by name."""
    pytest.importorskip("metaworld")
    from sb3_cpl.cli import main

    out = tmp_path / "d.npz"
    comps = [{"strength": [0.0, 0.02], "action_noise": 0.1}, {"strength": [0.1, 0.2], "action_noise": 0.1}]
    argv = ["collect", "--env", "drawer-open-v3", "--preset", "mixed", "--teacher", "return", "--seed", "0"]
    argv += ["--out", str(out), "--segments", "4", "--episodes", "2", "--segment-length", "10"]
    argv += ["--episode-length", "20", "--workers", "1", "--no-progress"]
    assert main([*argv, "--behaviour-params", json.dumps({"components": comps, "weights": [0.5, 0.5]})]) == 0
    meta = PreferenceDataset.load(out).metadata
    assert meta["config"]["behaviour_params"] == {"components": comps, "weights": [0.5, 0.5]}
    assert [c["action_noise"] for c in meta["behaviour"]["components"]] == [0.1, 0.1]
    capsys.readouterr()
    before = out.read_bytes()
    with pytest.raises(SystemExit):
        main([*argv, "--behaviour-params", "{components: 1}"])
    assert "--behaviour-params: expected a JSON object" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*argv, "--behaviour-params", "[1, 2]"])
    assert "got list" in capsys.readouterr().err
    assert main([*argv, "--behaviour-params", '{"noise": 0.1}']) == 2
    assert "noise" in capsys.readouterr().err
    assert out.read_bytes() == before  # nothing replaced the good file


@pytest.mark.parametrize("damage", ["empty", "truncated"])
def test_a_damaged_checkpoint_episode_is_dropped_and_run_again(tmp_path: Path, damage: str) -> None:
    from sb3_cpl.data.generate.checkpoint import EpisodeCheckpoint

    ckpt = EpisodeCheckpoint(tmp_path / "out.npz", key="k")
    ckpt.save({"index": 0, "obs": np.zeros((3, 1), np.float32)})
    ckpt.save({"index": 1, "obs": np.ones((3, 1), np.float32)})
    bad = ckpt.folder / "episode_000001.npz"
    bad.write_bytes(b"" if damage == "empty" else bad.read_bytes()[:40])
    with pytest.warns(UserWarning, match="unreadable"):
        done = ckpt.load()
    assert sorted(done) == [0] and not bad.exists()
