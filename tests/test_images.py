"""Image observations: the DrQ encoder and its augmentation, CnnPolicy, the toy image task, Meta-World from pixels.

The Meta-World tests render offscreen through MuJoCo and skip, with the reason, where no OpenGL backend
works (``MUJOCO_GL=egl`` needs a GPU driver, ``osmesa`` the OSMesa library). MuJoCo reads ``MUJOCO_GL``
once, at import, so this module picks a working backend when it is collected, before any test imports MuJoCo.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_cpl import CPL, PIQL, SFT, PreferenceDataset
from sb3_cpl.common.torch_layers import DrQEncoder, RandomShift
from sb3_cpl.data.toy import make_point_image_dataset
from sb3_cpl.envs.point_image import render_point_obs
from tests.conftest import success_rate

HAS_METAWORLD = importlib.util.find_spec("metaworld") is not None
if HAS_METAWORLD:
    from sb3_cpl.envs.image import GL_BACKENDS, ensure_offscreen_gl, offscreen_gl_backend

    ensure_offscreen_gl()  # at collection: before any test imports MuJoCo
ROOT = Path(__file__).resolve().parent.parent
IMG = spaces.Box(0, 255, (3, 16, 16), np.uint8)
ACT = spaces.Box(-1, 1, (2,), np.float32)
# a DrQ encoder sized for 16x16 pictures (the paper's 64x64 default has 4 layers of 32 filters)
SMALL = dict(features_dim=32, n_filters=16, n_layers=2)


def _lr(_):
    return 1e-3


# ---------------------------------------------------------------------- augmentation and encoder
def test_random_shift_moves_by_at_most_pad_with_replicated_edges():
    pad = 2
    x = th.rand(64, 3, 9, 9)
    out = RandomShift(pad)(x)
    assert out.shape == x.shape and out.dtype == x.dtype
    padded = th.nn.functional.pad(x, (pad,) * 4, mode="replicate")
    shifts = set()
    for i in range(x.shape[0]):
        # the output is one of the (2 pad + 1)^2 crops of the replicate-padded input
        match = [
            (dy, dx)
            for dy in range(2 * pad + 1)
            for dx in range(2 * pad + 1)
            if th.equal(out[i], padded[i, :, dy : dy + 9, dx : dx + 9])
        ]
        assert match, f"image {i} is not a shift of its input by at most {pad} pixels"
        shifts.add(match[0])
    assert len(shifts) > 5  # random offsets per image, not one for the whole batch
    assert th.equal(RandomShift(0)(x), x)
    with pytest.raises(ValueError, match="pad must be >= 0"):
        RandomShift(-1)


def test_encoder_augments_in_training_mode_only():
    th.manual_seed(0)
    enc = DrQEncoder(IMG, augment=True, pad=2, **SMALL)
    plain = DrQEncoder(IMG, augment=False, pad=2, **SMALL)
    plain.load_state_dict(enc.state_dict())
    obs = th.rand(8, 3, 16, 16)
    enc.train()
    assert not th.equal(enc(obs), enc(obs))  # a fresh random shift at every call
    enc.eval()
    th.testing.assert_close(enc(obs), enc(obs))
    th.testing.assert_close(enc(obs), plain.train()(obs))  # evaluation = no augmentation
    assert enc(obs).shape == (8, 32)
    with pytest.raises(ValueError, match="channel-first image"):
        DrQEncoder(spaces.Box(-1, 1, (4,), np.float32))
    with pytest.raises(ValueError, match="too small"):
        DrQEncoder(spaces.Box(0, 255, (3, 8, 8), np.uint8), n_layers=4)


def test_cnn_policy_is_drq_and_prediction_ignores_augmentation():
    policy = CPL.policy_aliases["CnnPolicy"](IMG, ACT, _lr, net_arch=[16], features_extractor_kwargs=dict(pad=2, **SMALL))
    assert isinstance(policy.features_extractor, DrQEncoder) and policy.features_extractor.augment
    obs = np.random.default_rng(0).integers(0, 256, (5, 3, 16, 16), dtype=np.uint8)
    policy.set_training_mode(True)
    a1, _ = policy.predict(obs, deterministic=True)  # predict switches to evaluation mode
    a2, _ = policy.predict(obs, deterministic=True)
    np.testing.assert_array_equal(a1, a2)
    assert not policy.features_extractor.training
    for algo in (SFT, PIQL):
        assert algo.policy_aliases["CnnPolicy"] is CPL.policy_aliases["CnnPolicy"]


# ---------------------------------------------------------------------- the toy image task
def test_toy_image_env_and_dataset_agree():
    env = gym.make("PointGoalImage-v0")
    assert env.observation_space == IMG
    obs, info = env.reset(seed=0)
    assert obs.shape == (3, 16, 16) and obs.dtype == np.uint8
    np.testing.assert_array_equal(obs, render_point_obs(info["state"]))
    red, green = np.unravel_index(obs[0].argmax(), (16, 16)), np.unravel_index(obs[1].argmax(), (16, 16))
    x, y, gx, gy = info["state"]
    assert abs(red[1] - (x + 1) * 7.5) <= 0.5 and abs(red[0] - (1 - y) * 7.5) <= 0.5
    assert abs(green[1] - (gx + 1) * 7.5) <= 0.5 and abs(green[0] - (1 - gy) * 7.5) <= 0.5
    data = make_point_image_dataset(n_episodes=10, n_pairs=50)
    assert data.obs.dtype == np.uint8 and data.obs.shape == (20, 20, 3, 16, 16)
    assert data.state is not None and data.state.shape == (20, 20, 4)
    np.testing.assert_array_equal(data.obs, render_point_obs(data.state))
    data.check_spaces(env.observation_space, env.action_space)


def test_dataset_keeps_states_through_save_load_and_split(tmp_path):
    data = make_point_image_dataset(n_episodes=10, n_pairs=50)
    loaded = PreferenceDataset.load(data.save(tmp_path / "img.npz"))
    assert loaded.obs.dtype == np.uint8 and loaded.next_obs is not None and loaded.next_obs.dtype == np.uint8
    np.testing.assert_array_equal(loaded.state, data.state)
    train, val = loaded.split(0.25, seed=0)
    assert train.state is not None and train.state.shape[0] == len(train)
    with pytest.raises(ValueError, match="field 'state'"):
        PreferenceDataset(data.obs, data.action, score=data.score, state=data.state[:, :5])


# CPL vs BC on the toy image task (600 behaviour episodes, 30% expert, return-teacher scores), both with the
# DrQ encoder and random shifts of 1 pixel, fp32 so that the numbers do not depend on the CPU's bf16 support.
# Measured (100 evaluation episodes): CPL 0.79, BC 0.28 at seed 0; CPL 0.87, BC 0.33 at seed 1.
IMAGE_STEPS = 600
IMAGE_KW = dict(
    batch_size=16,
    learning_rate=1e-3,
    mode="score",
    seed=0,
    precision="fp32",
    policy_kwargs=dict(net_arch=[64, 64], features_extractor_kwargs=dict(augment=True, pad=1, **SMALL)),
)
IMAGE_CPL_MIN_SUCCESS = 0.6
IMAGE_MIN_GAP_TO_BC = 0.3


@pytest.fixture(scope="module")
def image_data():
    return make_point_image_dataset(seed=0)


def test_cpl_learns_the_toy_image_task_better_than_bc(image_data):
    cpl = CPL("CnnPolicy", "PointGoalImage-v0", image_data, **IMAGE_KW).learn(IMAGE_STEPS)
    bc = CPL("CnnPolicy", "PointGoalImage-v0", image_data, bc_steps=IMAGE_STEPS, **IMAGE_KW).learn(IMAGE_STEPS)
    cpl_success = success_rate(cpl, "PointGoalImage-v0", n_episodes=100)
    bc_success = success_rate(bc, "PointGoalImage-v0", n_episodes=100)
    print(f"toy image task success: CPL {cpl_success:.2f}, BC on all data {bc_success:.2f}")
    assert cpl_success >= IMAGE_CPL_MIN_SUCCESS
    assert cpl_success - bc_success >= IMAGE_MIN_GAP_TO_BC


@pytest.mark.parametrize("algo", [CPL, SFT, PIQL])
def test_cnn_policy_save_load_round_trip(algo, tmp_path):
    data = make_point_image_dataset(n_episodes=20, n_pairs=100)
    kw = dict(batch_size=8, seed=0, policy_kwargs=dict(net_arch=[16], features_extractor_kwargs=dict(pad=1, **SMALL)))
    if algo is PIQL:
        kw.update(reward_steps=5, iql_batch_size=32)
    model = algo("CnnPolicy", "PointGoalImage-v0", data, **kw).learn(10)
    model.save(tmp_path / "model")
    loaded = algo.load(tmp_path / "model", device="cpu")
    assert isinstance(loaded.policy.features_extractor, DrQEncoder)
    assert loaded.policy.features_extractor.augment and loaded.policy.features_extractor.pad == 1
    obs = data.obs[:6, 0]
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    loaded.set_preference_data(data)
    loaded.learn(3, reset_num_timesteps=False)  # goes on training with augmentation
    safe = algo.load_safe(tmp_path / "model", "PointGoalImage-v0", device="cpu")  # the encoder's n_layers is no PT's
    assert isinstance(safe.policy.features_extractor, DrQEncoder) and safe.policy.features_extractor.pad == 1
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], safe.predict(obs, deterministic=True)[0])


@pytest.mark.skipif(importlib.util.find_spec("rl_zoo3") is None, reason="needs rl-zoo3 (the zoo extra)")
def test_zoo_trains_cnn_policy_on_the_toy_image_task(tmp_path):
    args = ["--algo", "cpl", "--env", "PointGoalImage-v0", "-n", "60", "--eval-freq", "30", "--eval-episodes", "2"]
    out = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *args, "-params", "bc_steps:20", "lr_warmup_steps:10"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "Final evaluation" in out.stdout
    model = CPL.load(tmp_path / "logs" / "cpl" / "PointGoalImage-v0_1" / "PointGoalImage-v0.zip")
    assert isinstance(model.policy.features_extractor, DrQEncoder)


# ---------------------------------------------------------------------- Meta-World from pixels
@pytest.fixture(scope="module")
def gl():
    """Skip unless MuJoCo renders offscreen in this process (the backend in use, or why not)."""
    if not HAS_METAWORLD:
        pytest.skip("needs metaworld (the metaworld extra)")
    backend = offscreen_gl_backend()
    if backend is None:
        tried = os.environ.get("MUJOCO_GL") or " and ".join(GL_BACKENDS)
        pytest.skip(
            f"no offscreen OpenGL for MuJoCo (tried MUJOCO_GL={tried}): egl needs a GPU driver, osmesa the OSMesa "
            "library (apt-get install libosmesa6)"
        )
    try:
        env = gym.make("drawer-open-image-v3", disable_env_checker=True)
        env.reset(seed=0)
        env.close()
    except RuntimeError as e:
        pytest.skip(f"offscreen rendering fails in this process (MuJoCo was imported before MUJOCO_GL was set?): {e}")
    return backend


def test_image_ids_are_registered_with_string_entry_points():
    if not HAS_METAWORLD:
        pytest.skip("needs metaworld (the metaworld extra)")
    from sb3_cpl.envs.image import all_image_env_ids, split_image_id

    for env_id in all_image_env_ids():
        spec = gym.spec(env_id)
        assert spec.entry_point == "sb3_cpl.envs.image:MetaWorldImageEnv"
        state_id, is_image = split_image_id(env_id)
        assert is_image and spec.kwargs == {"task": state_id}
    assert split_image_id("drawer-open-v3") == ("drawer-open-v3", False)


def test_metaworld_image_env_shape_dtype_and_determinism(gl):
    env = gym.make("drawer-open-image-v3", disable_env_checker=True)
    assert env.observation_space == spaces.Box(0, 255, (3, 64, 64), np.uint8)
    obs, info = env.reset(seed=5)
    assert obs.shape == (3, 64, 64) and obs.dtype == np.uint8 and info["state"].shape == (39,)
    assert obs.std() > 10  # a scene, not a blank frame
    actions = np.random.default_rng(0).uniform(-1, 1, (3, 4)).astype(np.float32)
    frames = [obs] + [env.step(a)[0] for a in actions]
    assert not np.array_equal(frames[0], frames[-1])
    other = gym.make("drawer-open-image-v3", disable_env_checker=True)
    again = [other.reset(seed=5)[0]] + [other.step(a)[0] for a in actions]
    for a, b in zip(frames, again):
        np.testing.assert_array_equal(a, b)  # same seed and actions, same pixels
    assert not np.array_equal(env.reset(seed=6)[0], frames[0])
    mw = env.unwrapped.unwrapped_metaworld
    goal = mw.model.site("goal").id
    assert mw.model.site_rgba[goal, 3] == 0  # the goal marker is hidden
    stacked = gym.make("drawer-open-image-v3", frame_stack=3, disable_env_checker=True)
    obs, _ = stacked.reset(seed=5)
    assert obs.shape == (9, 64, 64)
    np.testing.assert_array_equal(obs[6:], frames[0])
    np.testing.assert_array_equal(obs[:3], frames[0])  # the first frame fills the stack
    obs = stacked.step(actions[0])[0]
    np.testing.assert_array_equal(obs[3:6], frames[0])
    np.testing.assert_array_equal(obs[6:], frames[1])


def test_frames_rendered_from_saved_states_equal_the_live_frames(gl):
    """Image datasets render segment frames from saved simulator states; they must be the env's own frames."""
    from sb3_cpl.envs.image import camera_for

    env = gym.make("drawer-open-image-v3", disable_env_checker=True).unwrapped
    obs, _ = env.reset(seed=1)
    states, frames = [env.get_sim_state()], [obs]
    for a in np.random.default_rng(1).uniform(-1, 1, (4, 4)).astype(np.float32):
        frames.append(env.step(a)[0])
        states.append(env.get_sim_state())
    state_env = gym.make("drawer-open-v3", disable_env_checker=True).unwrapped
    camera = camera_for(state_env, env.image_options)
    for state, frame in list(zip(states, frames))[::-1]:  # any order: each state is restored on its own
        state_env.set_sim_state(state)
        np.testing.assert_array_equal(camera.render(), frame)


def test_collect_renders_an_image_dataset(gl, tmp_path):
    from sb3_cpl.data.generate.collect import collect
    from sb3_cpl.data.generate.config import CollectConfig

    kw = dict(n_segments=3, n_episodes=2, segment_length=4, episode_length=12, workers=1, progress=False)
    data = collect("drawer-open-image-v3", "dense", "return", seed=0, env_kwargs={"frame_stack": 2}, **kw)
    assert data.obs.shape == (3, 4, 6, 64, 64) and data.obs.dtype == np.uint8
    assert data.next_obs is not None and data.next_obs.shape == (3, 6, 64, 64)
    assert data.state is not None and data.state.shape == (3, 4, 39)
    np.testing.assert_array_equal(data.obs[:, 1:, :3], data.obs[:, :-1, 3:])  # frame stacking within segments
    np.testing.assert_array_equal(data.next_obs[:, :3], data.obs[:, -1, 3:])
    md = data.metadata
    assert md["env_id"] == "drawer-open-image-v3" and md["state_env_id"] == "drawer-open-v3"
    assert md["obs_type"] == "pixels" and md["image"]["frame_stack"] == 2 and md["image"]["camera_fovy"] == 20.0
    env = gym.make("drawer-open-image-v3", frame_stack=2, disable_env_checker=True)
    data.check_spaces(env.observation_space, env.action_space)
    state_data = collect("drawer-open-v3", "dense", "return", seed=0, **kw)
    np.testing.assert_array_equal(state_data.obs, data.state)  # the same behaviour, seen as states
    # the state datasets' cache keys do not change; an image dataset has its own
    state_cfg = CollectConfig.from_preset("drawer-open-v3")
    assert "image" not in state_cfg.to_dict()
    assert CollectConfig.from_preset("drawer-open-image-v3").key() != state_cfg.key()
    with pytest.raises(TypeError, match="need an image env id"):
        CollectConfig.from_preset("drawer-open-v3", env_kwargs={"frame_stack": 2})


def _offsets_of(out: th.Tensor, x: th.Tensor, pad: int) -> list[tuple[int, int]]:
    """The crop offset of each shifted image ``out[i]`` of ``x[i]`` (the first match of the (2 pad + 1)^2 crops)."""
    h, w = x.shape[-2:]
    padded = th.nn.functional.pad(x, (pad,) * 4, mode="replicate")
    found = []
    for i in range(x.shape[0]):
        match = [
            (dy, dx)
            for dy in range(2 * pad + 1)
            for dx in range(2 * pad + 1)
            if th.equal(out[i], padded[i, :, dy : dy + h, dx : dx + w])
        ]
        assert match, f"image {i} is not a shift of its input"
        found.append(match[0])
    return found


def test_training_shifts_each_segment_by_one_offset_for_all_its_frames():
    """As the paper's code: one random shift per segment, the same for all its frames (not one per frame)."""
    from sb3_cpl.common.policies import shift_per_segment
    from sb3_cpl.common.step import SegmentBatch, segment_log_prob

    pad, n_seg, length = 2, 12, 5
    policy = CPL.policy_aliases["CnnPolicy"](IMG, ACT, _lr, net_arch=[16], features_extractor_kwargs=dict(pad=pad, **SMALL))
    policy.set_training_mode(True)
    shift = policy.features_extractor.shift
    seen: list[tuple[th.Tensor, th.Tensor]] = []
    handle = shift.register_forward_hook(lambda _m, inp, out: seen.append((inp[0].detach(), out.detach())))
    g = th.Generator().manual_seed(0)
    obs = th.randint(0, 256, (n_seg, length, 3, 16, 16), generator=g, dtype=th.uint8)
    seg = SegmentBatch(obs, th.zeros(n_seg, length, 2), th.ones(n_seg, length))
    th.manual_seed(0)
    lp = segment_log_prob(policy.log_prob, seg)
    handle.remove()
    assert lp.shape == (n_seg, length) and len(seen) == 1
    offsets = _offsets_of(seen[0][1], seen[0][0], pad)
    per_segment = [set(offsets[i * length : (i + 1) * length]) for i in range(n_seg)]
    assert all(len(s) == 1 for s in per_segment), per_segment  # every frame of a segment: the same shift
    assert len({next(iter(s)) for s in per_segment}) > 3  # different segments: different shifts
    assert shift.group_size == 1  # outside the training pass: image by image again
    flat = shift(seen[0][0])
    assert len(set(_offsets_of(flat, seen[0][0], pad)[:length])) > 1
    with shift_per_segment(policy, 7):  # a batch that is no whole number of segments: image by image
        assert shift.group_size == 7
        assert len(set(_offsets_of(shift(seen[0][0][:10]), seen[0][0][:10], pad))) > 1


def test_cpl_kl_reference_sees_the_images_shifted_as_the_policy_does():
    data = make_point_image_dataset(n_episodes=10, n_pairs=50)
    fe = dict(features_extractor_kwargs=dict(pad=2, **SMALL))
    model = CPL("CnnPolicy", "PointGoalImage-v0", data, batch_size=4, bc_steps=1, kl_reference=True, seed=0,
                policy_kwargs=dict(net_arch=[16], dropout=0.5, **fe))  # fmt: skip
    model.learn(2)  # BC, then one CPL step: the reference is the policy at the end of BC
    seen: dict[str, th.Tensor] = {}
    hooks = [
        p.features_extractor.shift.register_forward_hook(lambda _m, _i, out, name=name: seen.__setitem__(name, out.detach()))
        for name, p in (("policy", model.policy), ("ref", model.ref_policy))
    ]
    model.policy.set_training_mode(True)
    batch = model.sampler.sample()
    model._cpl_terms(batch)
    for h in hooks:
        h.remove()
    assert set(seen) == {"policy", "ref"} and th.equal(seen["policy"], seen["ref"])
    assert not model.ref_policy.features_extractor.training and not model.ref_policy.training  # back to evaluation
