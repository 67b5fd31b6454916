import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.evaluation import evaluate_policy

import sb3_cpl  # noqa: F401  (registers PointGoal-v0)
from sb3_cpl.data.toy import make_point_dataset


@pytest.fixture(autouse=True)
def _one_thread():
    th.set_num_threads(1)
    yield


@pytest.fixture(scope="session")
def point_data():
    """The toy task's behaviour data: 300 episodes, 30% expert, return-teacher labels."""
    return make_point_dataset(n_episodes=300, expert_fraction=0.3, seed=0)


def success_rate(model, env_id: str | None = "PointGoal-v0", n_episodes: int = 50, seed: int = 123, env=None) -> float:
    """Fraction of evaluation episodes that end in success (deterministic actions)."""
    env = gym.make(env_id) if env is None else env
    env.reset(seed=seed)
    successes = []

    def _cb(local_vars, _globals):
        if local_vars["done"]:
            successes.append(bool(local_vars["info"].get("is_success")))

    evaluate_policy(model, env, n_eval_episodes=n_episodes, callback=_cb, warn=False)
    return float(np.mean(successes))


#: the extra arguments each algorithm needs (next to tiny policy settings) to train its policy in every step of a
#: short run on the toy: tiny critics and reward models, P-IQL / PT with their reward model trained alongside IQL
TINY_ALGO_KWARGS: dict[str, dict] = {
    "CPL": {},
    "SFT": {},
    "PPL": {},
    "IPL": dict(critic_net_arch=[16]),
    "PIQL": dict(reward_steps=2, iql_batch_size=16, critic_net_arch=[16], reward_kwargs=dict(net_arch=[16])),
    "PT": dict(
        reward_steps=2,
        reward_schedule="joint",
        iql_batch_size=16,
        critic_net_arch=[16],
        segment_length=10,
        reward_kwargs=dict(embed_dim=8, attn_dim=8, n_heads=2),
    ),
}


def edit_zip_json(src, dst, member: str, edit):
    """A copy of the zip ``src`` at ``dst`` whose JSON member ``member`` went through ``edit`` (a dict, changed in
    place): how the tests craft a model or reward-model file that a loader must refuse."""
    import json
    import zipfile

    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            raw = zin.read(item.filename)
            if item.filename == member:
                d = json.loads(raw)
                edit(d)
                raw = json.dumps(d).encode()
            zout.writestr(item, raw)
    return dst


def zip_with_padding(src, dst, member: str, n_bytes: int):
    """A copy of the zip ``src`` at ``dst`` with one more member of ``n_bytes`` zeros, deflated (a few KB on disk):
    how the tests craft a file whose members inflate past the size limit."""
    import zipfile

    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            zout.writestr(item, zin.read(item.filename))
        zout.writestr(zipfile.ZipInfo(member), b"\0" * n_bytes, compress_type=zipfile.ZIP_DEFLATED)
    return dst


# the labeling tool's tests (test_label_*.py): a data file to label and a render worker, one of each a module
@pytest.fixture(scope="module")
def point_file(tmp_path_factory) -> str:
    """A tiny PointGoal dataset (8 segments; no simulator states: its clips are plots, quick to make)."""
    path = tmp_path_factory.mktemp("point") / "point.npz"
    make_point_dataset(n_episodes=6, episode_length=10, segment_length=5, n_pairs=4, seed=0).save(path)
    return str(path)


@pytest.fixture(scope="module")
def renderer(tmp_path_factory):
    """One render worker shared by the servers of a module (starting one costs seconds)."""
    from sb3_cpl.label.render import ClipRenderer

    r = ClipRenderer(tmp_path_factory.mktemp("clips"), size=64, fps=10)
    yield r
    r.close()
