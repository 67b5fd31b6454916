"""The benchmarks' success-rate evaluation, on scripted policies with known outcomes."""

import numpy as np
import pytest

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
