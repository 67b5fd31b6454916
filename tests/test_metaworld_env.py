"""Meta-World registration, the paper-protocol environment, the scripted experts, state restore."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

import sb3_cpl  # noqa: F401  (registers the ids)
from sb3_cpl.data.generate.teachers import expert_value
from sb3_cpl.envs import metaworld as mw_envs
from sb3_cpl.envs.metaworld import METAWORLD_TASKS, PAPER_TASKS, MetaWorldEnv, get_expert, resolve_task

metaworld = pytest.importorskip("metaworld")


def test_static_task_list_matches_metaworld() -> None:
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    assert sorted(f"{t}-v3" for t in METAWORLD_TASKS) == sorted(ALL_V3_ENVIRONMENTS)
    assert set(PAPER_TASKS) <= set(METAWORLD_TASKS)
    from metaworld.policies import ENV_POLICY_MAP

    assert {f"{t}-v3" for t in METAWORLD_TASKS} <= set(ENV_POLICY_MAP)


def test_every_task_is_registered_with_a_string_entry_point() -> None:
    for task in METAWORLD_TASKS:
        for version in ("v3", "v2"):
            spec = gym.spec(f"{task}-{version}")
            assert spec.entry_point == "sb3_cpl.envs.metaworld:MetaWorldEnv"
            assert json.loads(spec.to_json())["kwargs"] == {"task": f"{task}-{version}"}


def test_registration_does_not_import_mujoco() -> None:
    code = "import sys, gymnasium as gym, sb3_cpl; assert 'drawer-open-v3' in gym.registry; print('mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_v2_alias_builds_the_v3_task_and_warns_once(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(mw_envs, "_warned_aliases", set())
    with pytest.warns(UserWarning, match="building drawer-open-v3 instead"):
        env = gym.make("drawer-open-v2", disable_env_checker=True)
    assert env.unwrapped.task_id == "drawer-open-v3"
    assert type(env.unwrapped.unwrapped_metaworld).__name__ == "SawyerDrawerOpenEnvV3"
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*building drawer-open-v3.*")
        assert resolve_task("drawer-open-v2") == "drawer-open-v3"  # second time: silent


def test_unknown_task_suggests_close_names() -> None:
    with pytest.raises(ValueError, match="did you mean 'drawer-open-v3'"):
        resolve_task("drawer-opn-v3")
    with pytest.raises(ValueError, match="unknown reward 'shaped'"):
        MetaWorldEnv("drawer-open-v3", reward="shaped")
    with pytest.raises(ValueError, match="goal_mode"):
        MetaWorldEnv("drawer-open-v3", goal_mode="sometimes")


def test_protocol_obs_info_truncation_and_seeding() -> None:
    env = gym.make("drawer-open-v3", episode_length=30)
    obs, info = env.reset(seed=3)
    assert obs.shape == (39,) and obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert info["success"] == 0.0 and info["is_success"] is False
    assert np.any(obs[36:39] != 0), "the goal is observable"
    rewards, truncs = [], []
    for _ in range(30):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert not term and "success" in info and "is_success" in info
        rewards.append(r)
        truncs.append(trunc)
    assert truncs == [False] * 29 + [True]
    assert all(0.0 <= r <= 1.0 for r in rewards)  # dense reward / 10

    def first_obs(seed: int) -> np.ndarray:
        return env.reset(seed=seed)[0]

    np.testing.assert_array_equal(first_obs(5), first_obs(5))
    assert not np.array_equal(first_obs(5)[:3], first_obs(6)[:3]), "the hand start is randomized"


def test_sparse_reward_and_any_success_so_far() -> None:
    env = MetaWorldEnv("drawer-open-v3", reward="sparse", episode_length=250)
    expert = get_expert("drawer-open-v2")
    obs, _ = env.reset(seed=0)
    seen_success = False
    for _ in range(250):
        obs, r, _, trunc, info = env.step(expert(obs))
        assert r == info["success"] and r in (0.0, 1.0)
        seen_success = seen_success or bool(info["success"])
        assert info["is_success"] == seen_success
    assert trunc and seen_success, "the scripted expert solves drawer-open"
    action, _ = expert.predict(np.stack([obs, obs]))
    assert action.shape == (2, 4)


@pytest.mark.parametrize("task", PAPER_TASKS)
def test_expert_value_from_restored_state_equals_original(task: str) -> None:
    env = MetaWorldEnv(f"{task}-v3", episode_length=250)
    expert = get_expert(f"{task}-v3")
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=11)
    for _ in range(40):
        obs, *_ = env.step(rng.uniform(-1, 1, size=4))
    state = env.get_sim_state()
    # the original: keep running the expert from the live state
    gamma, horizon, original, discount = 0.99, 60, 0.0, 1.0
    live_obs = obs
    for _ in range(horizon):
        live_obs, r, *_ = env.step(expert(live_obs))
        original += discount * r
        discount *= gamma
    # restored in the same env after another episode, and in a fresh env
    env.reset(seed=12)
    for _ in range(5):
        env.step(rng.uniform(-1, 1, size=4))
    restored = expert_value(env, state, expert, horizon, gamma)
    fresh = expert_value(MetaWorldEnv(f"{task}-v3"), state, expert, horizon, gamma)
    assert restored == original
    assert fresh == original
    np.testing.assert_array_equal(env.set_sim_state(state), obs)


def test_hand_starts_where_the_reward_is_undefined_are_redrawn(monkeypatch: pytest.MonkeyPatch) -> None:
    # bin-picking's reward raises in metaworld ("margin must be non-negative") when the hand starts
    # right at the object; seed 289 draws such a start first (about 1 reset in 300 does)
    env = MetaWorldEnv("bin-picking-v3", episode_length=250)
    probe = env._reward_defined
    verdicts: list[bool] = []

    def recording(obs: np.ndarray) -> bool:
        verdicts.append(probe(obs))
        return verdicts[-1]

    monkeypatch.setattr(env, "_reward_defined", recording)
    env.reset(seed=289)
    assert verdicts[0] is False and verdicts[-1] is True
    env.step(np.zeros(4, dtype=np.float32))  # would raise without the redraw
    assert env.unwrapped_metaworld._target_to_obj_init is not None


def test_one_parser_of_meta_world_ids() -> None:
    from sb3_cpl.envs.metaworld import MetaWorldId, is_metaworld, parse_env_id, split_image_id

    assert parse_env_id("drawer-open-v2") == MetaWorldId("drawer-open", "v2", False)
    assert parse_env_id("drawer-open") == MetaWorldId("drawer-open", None, False)
    assert parse_env_id("Meta-World/drawer-open-goal-observable-v3") == MetaWorldId("drawer-open", "v3", False)
    image = parse_env_id("drawer-open-image-v2")
    assert image == MetaWorldId("drawer-open", "v2", True)
    assert (image.v3_id, image.state_id, image.image_id) == ("drawer-open-v3", "drawer-open-v2", "drawer-open-image-v2")
    assert parse_env_id("drawer-opn-v3") is None and parse_env_id("PointGoal-v0") is None
    assert parse_env_id("drawer-open-image") is None  # an image id always has a version
    assert is_metaworld("sweep-into-image-v3") and not is_metaworld("PointGoalImage-v0")
    assert split_image_id("drawer-open-image-v2") == ("drawer-open-v2", True)
    with pytest.raises(ValueError, match="unknown Meta-World task 'drawer-open-image-v3'"):
        resolve_task("drawer-open-image-v3")  # the state env does not build an image id


def test_the_task_table_feeds_the_calibration_and_the_named_datasets() -> None:
    from sb3_cpl.data.generate.behaviour import CALIBRATED_STRENGTH as behaviour_strength
    from sb3_cpl.data.generate.cache import NAMED_DATASETS
    from sb3_cpl.envs.metaworld import CALIBRATED_STRENGTH, PAPER_TASK_TABLE

    assert tuple(PAPER_TASK_TABLE) == PAPER_TASKS and behaviour_strength is CALIBRATED_STRENGTH
    assert {f"{t}-v3": row.strength for t, row in PAPER_TASK_TABLE.items()} == CALIBRATED_STRENGTH
    suffixes = ("dense", "sparse", "mixed", "hard", "hard-sparse", "image-dense", "image-tiny")
    assert set(NAMED_DATASETS) == {f"{t}-{s}" for t in PAPER_TASKS for s in suffixes}


def test_one_check_env_id() -> None:
    from sb3_cpl.common import checks
    from sb3_cpl.data.generate.config import CollectConfig
    from sb3_cpl.envs.registry import UnknownEnvIdError

    assert not hasattr(checks, "check_env_id")  # one home: sb3_cpl.envs.registry (no alias elsewhere)
    with pytest.raises(UnknownEnvIdError, match="unknown environment id 'drawer-opn-v3'; did you mean 'drawer-open-v3'"):
        CollectConfig.from_preset("drawer-opn-v3")


def test_the_experts_saturation_warning_is_ignored_only_where_it_comes_from() -> None:
    """The scripted expert's "Constant(s) may be too high" (Meta-World's ``move``, a gain that saturates) is ignored
    by one filter scoped to that module, kept first in the list: an ``error`` filter added after it does not turn the
    expected warning into an exception, and the same message from any other module still reaches the user."""
    import metaworld.policies.policy as mw_policy

    expert = get_expert("drawer-open-v3")
    obs = np.zeros(39)
    obs[4:7] = (0.0, 0.9, 0.1)  # the handle far from the hand: the policy's move saturates and warns
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        mw_policy.move(np.zeros(3), np.ones(3), p=50.0)  # "always" in front of the filter: shown
        assert [str(w.message) for w in seen] == ["Constant(s) may be too high. Environments clip response to [-1, 1]"]
        warnings.simplefilter("error")  # put in front of everything, as `-W error` would
        action = expert(obs)  # the expert re-installs its filter first: no exception
        np.testing.assert_array_equal(action, [0.0, 1.0, 1.0, -1.0])
        assert warnings.filters[0][0] == "ignore" and warnings.filters[0][3].pattern == r"metaworld\.policies\.policy\Z"
        with pytest.raises(UserWarning, match="may be too high"):  # another module's warning is not hidden
            warnings.warn("Constant(s) may be too high", UserWarning, stacklevel=1)
    expert(obs)  # outside the block the list is restored (perhaps without the filter): installed again
    count = len(warnings.filters)
    expert(obs)  # and then only checked
    assert len(warnings.filters) == count and warnings.filters[0] is mw_envs._MOVE_FILTER


def test_uniform_goals_reset_where_the_task_redraws_its_goal():
    """sweep-into's reset_model redraws the object position until it is 0.15 from the goal; a uniform draw that broke
    the rule was frozen and redrawn forever (seed 1 hung). The goals now come from metaworld's own seeded draw."""
    import signal

    def hung(*_):
        raise TimeoutError("reset did not return in 20 s")

    previous = signal.signal(signal.SIGALRM, hung)
    try:
        env = MetaWorldEnv("sweep-into-v3", goal_mode="uniform")
        goals = []
        for seed in (1, 8, 2, 3):
            signal.alarm(20)
            env.reset(seed=seed)
            signal.alarm(0)
            goals.append(env.unwrapped._config[: env.unwrapped._default_goal.size].copy())
        space = env.unwrapped._mw._random_reset_space
        for g in goals:
            assert np.all(g >= space.low - 1e-9) and np.all(g <= space.high + 1e-9)
            assert np.linalg.norm(g[:2] - env.unwrapped._mw._target_pos[:2]) >= 0.15  # the task's own rule
        assert len({tuple(np.round(g, 6)) for g in goals}) == 4
        first, _ = env.reset(seed=1)
        again, _ = MetaWorldEnv("sweep-into-v3", goal_mode="uniform").reset(seed=1)
        np.testing.assert_array_equal(first, again)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
