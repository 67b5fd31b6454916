"""The benchmarks' success-rate evaluation, on scripted policies with known outcomes."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import sb3_cpl  # noqa: F401  (registers PointGoal-v0)
from sb3_cpl.common.evaluation import evaluate_success


class _Scripted:
    def __init__(self, to_goal: bool):
        self.to_goal = to_goal

    def predict(self, obs, deterministic=True):
        direction = obs[2:] - obs[:2] if self.to_goal else np.zeros(2, np.float32)
        return np.clip(direction / max(np.linalg.norm(direction), 1e-6), -1, 1), None


@pytest.mark.parametrize(("to_goal", "expected"), [(True, 1.0), (False, 0.0)])
def test_success_rate_of_scripted_policies(to_goal, expected):
    # heading straight for the goal at 0.1 per step reaches it within the 40 steps from anywhere in the box
    assert evaluate_success(_Scripted(to_goal), "PointGoal-v0", n_episodes=10, seed=0) == expected


def test_vectorized_evaluation_gives_the_sequential_result():
    from sb3_cpl import CPL
    from sb3_cpl.data.toy import make_point_dataset

    data = make_point_dataset(n_episodes=40, seed=0)
    model = CPL("MlpPolicy", "PointGoal-v0", data, batch_size=8, policy_kwargs=dict(net_arch=[16]), seed=0).learn(30)
    sequential = evaluate_success(model, "PointGoal-v0", n_episodes=23, seed=5)
    assert 0 < sequential < 1  # a half-trained policy: some episodes succeed, some do not
    for n_envs in (4, 23, 50):
        assert evaluate_success(model, "PointGoal-v0", n_episodes=23, seed=5, n_envs=n_envs) == sequential


def test_every_evaluation_runs_the_same_seeded_episodes():
    """SeededEvalCallback: episode i of every evaluation starts from the reset with seed + i (benchmark.md §1)."""
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor

    from sb3_cpl import SFT
    from sb3_cpl.common.evaluation import FixedSeedResets, SeededEvalCallback
    from sb3_cpl.data.toy import make_point_dataset

    starts: list[np.ndarray] = []

    class Recording(gym.Wrapper):
        def reset(self, **kwargs):
            obs, info = self.env.reset(**kwargs)
            starts.append(obs.copy())
            return obs, info

    n_episodes, seed = 3, 77
    cb = SeededEvalCallback(
        Monitor(Recording(gym.make("PointGoal-v0"))), seed=seed, n_eval_episodes=n_episodes, eval_freq=5, verbose=0
    )
    data = make_point_dataset(n_episodes=20, seed=0)
    SFT("MlpPolicy", "PointGoal-v0", data, batch_size=4, policy_kwargs=dict(net_arch=[8]), seed=0).learn(15, callback=cb)
    assert len(starts) == 3 * (n_episodes + 1) and cb.eval_seconds > 0
    # each evaluation: n_episodes resets, plus the vector env's automatic reset after the last episode
    per_eval = [starts[k * (n_episodes + 1) : k * (n_episodes + 1) + n_episodes] for k in range(3)]
    expected = [gym.make("PointGoal-v0").reset(seed=seed + i)[0] for i in range(n_episodes)]
    for episodes in per_eval:
        for got, want in zip(episodes, expected):
            np.testing.assert_array_equal(got, want)
    assert not np.array_equal(expected[0], expected[1])  # the episodes differ from each other
    # the wrapper alone: an explicit seed wins, restart() begins the sequence again
    env = FixedSeedResets(gym.make("PointGoal-v0"), base_seed=5)
    a, b = env.reset()[0], env.reset()[0]
    np.testing.assert_array_equal(env.reset(seed=123)[0], gym.make("PointGoal-v0").reset(seed=123)[0])
    env.restart()
    np.testing.assert_array_equal(env.reset()[0], a)
    np.testing.assert_array_equal(env.reset()[0], b)
    with pytest.raises(TypeError, match="gymnasium env"):
        SeededEvalCallback(cb.eval_env)


def _seeded_callbacks(path, env_id: str, n_episodes: int, eval_freq: int, workers: tuple[int, ...], **env_kwargs):
    """One SeededEvalCallback per entry of ``workers`` (its ``n_workers``), on the same episodes."""
    from stable_baselines3.common.monitor import Monitor

    from sb3_cpl.common.evaluation import SeededEvalCallback

    env = Monitor(gym.make(env_id, **env_kwargs))
    kw = dict(seed=11, n_eval_episodes=n_episodes, eval_freq=eval_freq, verbose=0)
    return [SeededEvalCallback(env, n_workers=n, log_path=str(path / f"w{n}"), **kw) for n in workers]


def _assert_same_evaluations(callbacks):
    first = callbacks[0]
    assert len(first.evaluations_results) >= 2 and len(first.evaluations_successes) == len(first.evaluations_results)
    for cb in callbacks[1:]:
        assert cb.evaluations_timesteps == first.evaluations_timesteps
        assert cb.evaluations_results == first.evaluations_results  # the returns, float for float, in episode order
        assert cb.evaluations_length == first.evaluations_length
        assert cb.evaluations_successes == first.evaluations_successes


def test_evaluation_in_workers_is_the_sequential_evaluation_bit_for_bit(tmp_path):
    """SeededEvalCallback(n_workers=k): each episode's return, length and success are those of the sequential
    evaluation, at every evaluation of a run (the same weights evaluated by both callbacks, side by side)."""
    from stable_baselines3.common.callbacks import CallbackList

    from sb3_cpl import CPL
    from sb3_cpl.data.toy import make_point_dataset

    callbacks = _seeded_callbacks(tmp_path, "PointGoal-v0", n_episodes=7, eval_freq=10, workers=(1, 3, 8))
    data = make_point_dataset(n_episodes=40, seed=0)
    model = CPL("MlpPolicy", "PointGoal-v0", data, batch_size=8, policy_kwargs=dict(net_arch=[16]), seed=0)
    model.learn(30, callback=CallbackList(callbacks))
    _assert_same_evaluations(callbacks)
    succ = [s for evaluation in callbacks[0].evaluations_successes for s in evaluation]
    assert any(succ) and not all(succ)  # a half-trained policy: the episodes differ in outcome
    returns = callbacks[0].evaluations_results[-1]
    assert len(set(returns)) == len(returns)  # and in return: each episode is compared with itself
    with pytest.raises(ValueError, match="n_workers"):
        _seeded_callbacks(tmp_path, "PointGoal-v0", 2, 10, (0,))


@pytest.mark.slow
def test_evaluation_in_workers_is_the_sequential_evaluation_on_metaworld(tmp_path):
    """The same on a Meta-World task (4 episodes of an untrained policy, 2 evaluations, 2 workers)."""
    from sb3_cpl import CPL

    callbacks = _seeded_callbacks(tmp_path, "drawer-open-v3", n_episodes=4, eval_freq=1, workers=(1, 2), episode_length=60)
    from stable_baselines3.common.logger import Logger

    model = CPL("MlpPolicy", "drawer-open-v3", None, policy_kwargs=dict(net_arch=[32, 32]), seed=0)
    model.set_logger(Logger(None, []))
    for cb in callbacks:
        cb.init_callback(model)
    for _ in range(2):
        for cb in callbacks:
            cb.on_step()
        with th.no_grad():  # new weights for the second evaluation
            for p in model.policy.parameters():
                p.add_(0.1 * th.randn_like(p))
    _assert_same_evaluations(callbacks)
    assert callbacks[0].evaluations_length[0] == [60] * 4
    assert len(set(callbacks[0].evaluations_results[0])) == 4
