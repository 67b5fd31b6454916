"""Generate preference datasets: seeded parallel rollouts, segments, teacher scores, labels.

:func:`collect` runs a behaviour policy for ``n_episodes`` episodes in parallel worker processes,
cuts ``n_segments`` segments of ``segment_length`` steps out of them (spread evenly over the
episodes, at uniform random starts), scores every segment with a teacher and, when ``n_pairs > 0``,
labels random pairs. The result is a validated :class:`~sb3_cpl.data.dataset.PreferenceDataset`.

Reproducibility: episode ``i`` is seeded from ``(seed, i)`` alone (environment reset, behaviour
noise and perturbation, segment starts) and the expert values are computed in the worker that ran
the episode, from simulator states of that episode; so the arrays depend on the parameters and the
seed, never on the number of workers or their scheduling.

Presets (:data:`PRESETS`) follow the CPL paper: ``dense`` keeps 2,500 scored segments without pairs
(CPL's ``rank`` mode samples pairs from the scores at every batch), ``sparse`` holds 20,000
segments in 10,000 fixed labelled pairs. The paper drew one segment from each of 2,500 (dense)
episodes; by default we draw 5 segments from each of 500 (dense) or 10 from each of 2,000 (sparse)
episodes, which costs a fifth of the simulation and keeps the segments spread over many episodes
(``n_episodes`` overrides it).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import multiprocessing as mp
import os
import platform
import sys
import time
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_cpl.data.behaviour import BehaviourPolicy, make_behaviour
from sb3_cpl.data.dataset import PreferenceDataset
from sb3_cpl.data.segments import sample_starts, segments_per_episode
from sb3_cpl.data.teachers import (
    check_teacher,
    critic_value,
    discounted_sum,
    expert_value,
    label_agreement,
    label_pairs,
    random_pairs,
    regret_scores,
)

#: Bump when a change makes the same parameters generate different data (invalidates caches).
GENERATOR_VERSION = 1

#: The paper's dataset sizes (see the module docstring for the number of episodes).
PRESETS: dict[str, dict[str, int]] = {
    "dense": {"n_segments": 2500, "n_pairs": 0, "n_episodes": 500},
    "sparse": {"n_segments": 20000, "n_pairs": 10000, "n_episodes": 2000},
}

_SUMMARY_PAIRS = 10000


def _is_metaworld(env_id: str) -> bool:
    from sb3_cpl.envs.metaworld import resolve_task

    try:
        resolve_task(env_id, warn=False)
    except ValueError:
        return False
    return True


def _check_env_id(env_id: str) -> str:
    """The id to build (Meta-World names resolved to ``-v3``); unknown ids raise with suggestions."""
    import sb3_cpl.envs

    sb3_cpl.envs.register_envs()
    if _is_metaworld(env_id):
        from sb3_cpl.envs.metaworld import resolve_task

        return resolve_task(env_id)
    if env_id not in gym.registry:
        import difflib

        close = difflib.get_close_matches(env_id, list(gym.registry), n=3, cutoff=0.5)
        hint = f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""
        raise ValueError(f"unknown environment id {env_id!r}{hint}")
    return env_id


@dataclasses.dataclass
class CollectConfig:
    """Every parameter that determines a generated dataset (hashed by the dataset cache).

    :param env_id: gymnasium id (Meta-World ``-v2`` aliases are resolved to ``-v3``)
    :param preset: ``dense`` or ``sparse`` (sizes of :data:`PRESETS`; the fields below override them)
    :param teacher: ``regret`` or ``return``
    :param seed: seed of everything
    :param n_segments: number of segments N
    :param n_pairs: number of labelled pairs M (0: scores only)
    :param n_episodes: number of behaviour episodes
    :param segment_length: steps per segment L
    :param episode_length: steps per episode (Meta-World option; ``max_episode_steps`` otherwise); None: env default
    :param env_kwargs: more keyword arguments of ``gym.make`` (Meta-World: ``reward``, ``random_hand_init``, ...)
    :param behaviour: behaviour name (``perturbed-expert``, ``expert``, ``random``) or a description of a policy object
    :param behaviour_params: keyword arguments of the behaviour (e.g. ``strength``, ``action_noise``)
    :param gamma: discount of both teachers
    :param horizon: expert rollout length H for ``V*`` (regret teacher)
    :param bootstrap_tail: add ``gamma^H r_{H-1} / (1 - gamma)`` to the expert's value (regret teacher)
    :param temperature: Bradley-Terry temperature of the labels (0: hard labels)
    :param mistake_rate: probability of flipping a label
    :param tie_tolerance: score differences up to this are labelled 0.5
    :param value_source: where the regret teacher's ``V*`` comes from: ``expert`` rollouts or ``critic:<model class>``
    :param image: image observations (:data:`sb3_cpl.envs.image.IMAGE_DEFAULTS` and overrides): the segment frames
        are rendered from the saved simulator states; None for state observations. Set from an image id
        (``drawer-open-image-v3``) or ``image=...``
    """

    env_id: str
    preset: str = "dense"
    teacher: str = "regret"
    seed: int = 0
    n_segments: int = 2500
    n_pairs: int = 0
    n_episodes: int = 500
    segment_length: int = 64
    episode_length: int | None = 250
    env_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    behaviour: str = "perturbed-expert"
    behaviour_params: dict[str, Any] = dataclasses.field(default_factory=dict)
    gamma: float = 0.99
    horizon: int = 100
    bootstrap_tail: bool = True
    temperature: float = 0.0
    mistake_rate: float = 0.0
    tie_tolerance: float = 0.0
    value_source: str = "expert"
    image: dict[str, Any] | None = None

    @classmethod
    def from_preset(cls, env_id: str, preset: str = "dense", **overrides: Any) -> CollectConfig:
        """A configuration from a preset, with overrides (None values are ignored).

        :param env_id: gymnasium id
        :param preset: ``dense`` or ``sparse``
        :param overrides: any other field
        """
        if preset not in PRESETS:
            import difflib

            close = difflib.get_close_matches(preset, PRESETS, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(f"unknown preset {preset!r}{hint} (choose one of {', '.join(PRESETS)})")
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - fields)
        if unknown:
            raise TypeError(f"unknown collect parameter(s) {', '.join(unknown)} (known: {', '.join(sorted(fields))})")
        kw: dict[str, Any] = {**PRESETS[preset], **{k: v for k, v in overrides.items() if v is not None}}
        env_id, kw["image"], kw["env_kwargs"] = _image_request(env_id, kw.get("image"), kw.get("env_kwargs"))
        is_mw = _is_metaworld(env_id)
        if "episode_length" not in kw:
            kw["episode_length"] = 250 if is_mw else None
        cfg = cls(env_id=_check_env_id(env_id), preset=preset, **kw)
        cfg.validate()
        return cfg

    def validate(self) -> None:
        """Raise a ValueError naming the first bad parameter."""
        check_teacher(self.teacher)
        for name in ("n_segments", "n_episodes", "segment_length", "horizon"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.n_pairs < 0:
            raise ValueError(f"n_pairs must be >= 0, got {self.n_pairs}")
        if self.episode_length is not None and self.episode_length < self.segment_length:
            raise ValueError(
                f"episode_length={self.episode_length} is shorter than segment_length={self.segment_length}: no segment fits"
            )
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1], got {self.gamma}")
        if self.bootstrap_tail and self.gamma >= 1.0 and self.teacher == "regret":
            raise ValueError("bootstrap_tail needs gamma < 1")
        if self.temperature < 0:
            raise ValueError(f"temperature must be >= 0, got {self.temperature}")
        if not 0.0 <= self.mistake_rate <= 1.0:
            raise ValueError(f"mistake_rate must lie in [0, 1], got {self.mistake_rate}")
        if self.n_pairs > 0 and self.n_segments < 2:
            raise ValueError("pairs need at least 2 segments")
        if self.image is not None and not _is_metaworld(self.env_id):
            raise ValueError(f"image observations are rendered for Meta-World tasks only, not {self.env_id!r}")

    def to_dict(self) -> dict[str, Any]:
        """The parameters as a JSON-serialisable dict (without ``image`` for state observations, so the cache
        keys of state datasets are those from before image support)."""
        d = json.loads(json.dumps(dataclasses.asdict(self), default=_json_default))
        if d.get("image") is None:
            d.pop("image", None)
        return d

    def key(self) -> str:
        """A hash of all generation parameters and the generator version (the cache key)."""
        content: dict[str, Any] = {"config": self.to_dict(), "generator_version": GENERATOR_VERSION}
        if self.behaviour == "perturbed-expert":  # the defaults the behaviour resolves at run time are part of the data
            from sb3_cpl.data.behaviour import CALIBRATED_STRENGTH, DEFAULT_ACTION_NOISE, DEFAULT_STRENGTH

            content["behaviour_defaults"] = {
                "strength": list(CALIBRATED_STRENGTH.get(self.env_id, DEFAULT_STRENGTH)),
                "action_noise": DEFAULT_ACTION_NOISE,
            }
        blob = json.dumps(content, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _image_request(
    env_id: str, image: Mapping[str, Any] | None, env_kwargs: Mapping[str, Any] | None
) -> tuple[str, dict[str, Any] | None, dict[str, Any]]:
    """(state env id, image options or None, env kwargs without image options) of a request.

    An image id (``drawer-open-image-v3``) or ``image=...`` asks for image observations; image options given
    in ``env_kwargs`` (``frame_stack``, ``width``, ...) move to the image options.
    """
    from sb3_cpl.envs.image import IMAGE_DEFAULTS, image_options, split_image_id

    state_id, is_image = split_image_id(env_id)
    env_kwargs = dict(env_kwargs or {})
    moved = {k: env_kwargs.pop(k) for k in list(env_kwargs) if k in IMAGE_DEFAULTS}
    if not is_image and image is None:
        if moved:
            raise TypeError(f"image option(s) {', '.join(sorted(moved))} need an image env id (e.g. 'drawer-open-image-v3')")
        return env_id, None, env_kwargs
    return state_id, image_options(**{**moved, **dict(image or {})}), env_kwargs


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


# ---------------------------------------------------------------------- episodes (in the workers)
@dataclasses.dataclass
class _Job:
    config: CollectConfig
    make_kwargs: dict[str, Any]
    behaviour: BehaviourPolicy
    expert: Callable[[np.ndarray], np.ndarray] | None
    counts: np.ndarray
    use_critic: bool = False


class _Worker:
    """One environment, behaviour and expert; runs and labels whole episodes."""

    def __init__(self, job: _Job) -> None:
        self.job = job
        self.env = gym.make(job.config.env_id, **job.make_kwargs)
        self.behaviour = job.behaviour
        self.expert = job.expert
        self.camera: Any = None
        if job.config.image is not None:  # the frames of image datasets, rendered from saved states
            from sb3_cpl.envs.image import camera_for

            self.camera = camera_for(self.env.unwrapped, job.config.image)  # type: ignore[arg-type]
        if job.config.teacher == "regret" and self.expert is None and not job.use_critic:
            from sb3_cpl.envs.metaworld import ScriptedExpert

            self.expert = ScriptedExpert(job.config.env_id)

    def run(self, index: int) -> dict[str, Any]:
        cfg, base = self.job.config, self.env.unwrapped
        get_state: Callable[[], np.ndarray] | None = getattr(base, "get_sim_state", None)
        env_ss, beh_ss, seg_ss = np.random.SeedSequence([cfg.seed, 0, index]).spawn(3)
        need_states = cfg.teacher == "regret" and not self.job.use_critic
        keep_states = need_states or self.camera is not None
        if keep_states and get_state is None:
            raise TypeError(
                f"{type(base).__name__} cannot save simulator states (no get_sim_state); the regret teacher needs it"
            )
        obs, _ = self.env.reset(seed=int(env_ss.generate_state(1)[0]))
        params = self.behaviour.reset(np.random.default_rng(beh_ss))
        observations, actions, rewards, states = [obs], [], [], []
        success, terminated_at_end = False, False
        while True:
            if keep_states:
                states.append(get_state())  # type: ignore[misc]
            action = self.behaviour(obs)
            obs, reward, terminated, truncated, info = self.env.step(action)
            observations.append(obs)
            actions.append(np.asarray(action))
            rewards.append(float(reward))
            success = success or bool(info.get("is_success", False)) or bool(info.get("success", False))
            if terminated or truncated:
                terminated_at_end = bool(terminated)
                break
        if keep_states:
            states.append(get_state())  # type: ignore[misc]
        length = len(rewards)
        starts = sample_starts(length, cfg.segment_length, int(self.job.counts[index]), np.random.default_rng(seg_ss))
        obs_arr, act_arr, rew_arr = np.asarray(observations), np.asarray(actions), np.asarray(rewards)
        seg_len = cfg.segment_length
        out: dict[str, Any] = {
            "index": index,
            "length": length,
            "return": float(rew_arr.sum()),
            "success": success,
            "params": params,
            "starts": starts,
            "obs": np.stack([obs_arr[s : s + seg_len] for s in starts]) if starts.size else None,
            "action": np.stack([act_arr[s : s + seg_len] for s in starts]) if starts.size else None,
            "reward": np.stack([rew_arr[s : s + seg_len] for s in starts]) if starts.size else None,
            "next_obs": obs_arr[starts + seg_len] if starts.size else None,
            "end_terminal": (starts + seg_len == length) & terminated_at_end,
        }
        if self.camera is not None and starts.size:
            out["pixels"], out["next_pixels"] = self._render_segments(states, starts, seg_len)
        if need_states and starts.size:
            expert = self.expert
            assert expert is not None
            values: dict[int, float] = {}

            def value(t: int) -> float:
                if t == length and terminated_at_end:
                    return 0.0  # no value after termination
                if t not in values:
                    values[t] = expert_value(self.env, states[t], expert, cfg.horizon, cfg.gamma, cfg.bootstrap_tail)
                return values[t]

            out["v_start"] = np.array([value(int(s)) for s in starts])
            out["v_end"] = np.array([value(int(s) + seg_len) for s in starts])
        return out

    def _render_segments(self, states: list[np.ndarray], starts: np.ndarray, seg_len: int) -> tuple[np.ndarray, np.ndarray]:
        """The image observations of the segments and of the step after each, rendered from the saved states.

        Each step a segment needs is rendered once; with ``frame_stack = k`` the ``k - 1`` steps before a
        segment are rendered too, and steps before the episode start repeat its first frame (as the image env
        does after a reset).
        """
        assert self.job.config.image is not None
        k = int(self.job.config.image["frame_stack"])
        base: Any = self.env.unwrapped
        needed = sorted({t for s in starts for t in range(max(int(s) - k + 1, 0), int(s) + seg_len + 1)})
        frames: dict[int, np.ndarray] = {}
        for t in needed:
            base.set_sim_state(states[t])
            frames[t] = self.camera.render()

        def stacked(t: int) -> np.ndarray:
            return np.concatenate([frames[max(t - j, 0)] for j in range(k - 1, -1, -1)])

        pixels = np.stack([np.stack([stacked(int(s) + i) for i in range(seg_len)]) for s in starts])
        return pixels, np.stack([stacked(int(s) + seg_len) for s in starts])


_WORKER: _Worker | None = None


def _init_worker(job: _Job) -> None:
    global _WORKER
    if "torch" in sys.modules:
        import torch

        torch.set_num_threads(1)
    warnings.filterwarnings("ignore", message="Constant\\(s\\) may be too high")
    warnings.filterwarnings("ignore", module="gymnasium")
    _WORKER = _Worker(job)


def _run_in_worker(index: int) -> dict[str, Any]:
    assert _WORKER is not None, "worker not initialised"
    return _WORKER.run(index)


def _run_episodes(job: _Job, workers: int, progress: bool) -> list[dict[str, Any]]:
    from tqdm.auto import tqdm

    n = job.config.n_episodes
    bar = tqdm(total=n, desc=f"collect {job.config.env_id}", unit="ep", disable=not progress)
    results: list[dict[str, Any]] = []
    try:
        if workers <= 1:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="Constant\\(s\\) may be too high")
                worker = _Worker(job)
                for i in range(n):
                    results.append(worker.run(i))
                    bar.update(1)
                if worker.camera is not None:
                    worker.camera.close()
                worker.env.close()
        else:
            # fork shares the behaviour/expert objects (SB3 models included) without pickling them
            method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
            with mp.get_context(method).Pool(workers, initializer=_init_worker, initargs=(job,)) as pool:
                for res in pool.imap_unordered(_run_in_worker, range(n), chunksize=1):
                    results.append(res)
                    bar.update(1)
    finally:
        bar.close()
    results.sort(key=lambda r: r["index"])
    return results


# ---------------------------------------------------------------------- public API
def _versions() -> dict[str, str]:
    from importlib import metadata

    out = {"python": platform.python_version()}
    for pkg in ("sb3_cpl", "metaworld", "mujoco", "gymnasium", "numpy", "stable_baselines3", "torch"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            continue
    return out


def default_workers() -> int:
    """The number of CPU cores available to this process."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def collect(
    env_id: str,
    preset: str = "dense",
    teacher: str = "regret",
    seed: int = 0,
    *,
    n_segments: int | None = None,
    n_pairs: int | None = None,
    n_episodes: int | None = None,
    segment_length: int | None = None,
    episode_length: int | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    behaviour: str | BehaviourPolicy | Any = "perturbed-expert",
    behaviour_params: Mapping[str, Any] | None = None,
    expert: Callable[[np.ndarray], np.ndarray] | None = None,
    critic: Any = None,
    gamma: float | None = None,
    horizon: int | None = None,
    bootstrap_tail: bool | None = None,
    temperature: float | None = None,
    mistake_rate: float | None = None,
    tie_tolerance: float | None = None,
    workers: int | None = None,
    progress: bool = True,
    out: str | os.PathLike | None = None,
    image: Mapping[str, Any] | None = None,
) -> PreferenceDataset:
    """Generate a preference dataset (and write it atomically to ``out`` when given).

    :param env_id: gymnasium id, e.g. ``drawer-open-v3`` (``drawer-open-v2`` builds the v3 task); an image id
        (``drawer-open-image-v3``) gives image observations, rendered from the simulator states of the segment steps
        only (the behaviour and the teachers run on the state observations, which are kept in ``state``)
    :param preset: ``dense`` (2,500 scored segments) or ``sparse`` (20,000 segments in 10,000 pairs)
    :param teacher: ``regret`` (sum of optimal advantages, needs an expert and simulator states) or ``return``
    :param seed: seed of everything
    :param n_segments: override the preset's number of segments
    :param n_pairs: override the preset's number of labelled pairs (0: scores only)
    :param n_episodes: override the preset's number of behaviour episodes
    :param segment_length: steps per segment (default 64)
    :param episode_length: steps per episode (default 250 for Meta-World)
    :param env_kwargs: more ``gym.make`` keyword arguments (Meta-World: ``reward``, ``random_hand_init``, ``goal_mode``, ...)
    :param behaviour: ``perturbed-expert`` (default), ``expert``, ``random``, an SB3 model, a callable
        ``obs -> action`` or a :class:`~sb3_cpl.data.behaviour.BehaviourPolicy`
    :param behaviour_params: keyword arguments of the behaviour (``strength=(lo, hi)``, ``action_noise``, ...)
    :param expert: ``obs -> action`` used for ``V*`` by the regret teacher (default: Meta-World's scripted expert)
    :param critic: a trained SB3 SAC/TD3 model whose critic gives the regret teacher's ``V*`` instead of expert rollouts
    :param gamma: discount of the teachers (default 0.99)
    :param horizon: expert rollout length for ``V*`` (default 100)
    :param bootstrap_tail: approximate the value beyond the horizon by the last reward (default True)
    :param temperature: Bradley-Terry temperature of the labels (default 0: hard labels)
    :param mistake_rate: probability of flipping a label (default 0)
    :param tie_tolerance: score differences up to this are ties, label 0.5 (default 0)
    :param workers: worker processes (default: the number of cores); the data does not depend on it
    :param progress: show a progress bar
    :param out: write the dataset there (``.npz``) atomically
    :param image: image options (:data:`sb3_cpl.envs.image.IMAGE_DEFAULTS`: ``frame_stack``, ``width``, ...) on top
        of the paper's; with a state id, asks for image observations
    :return: the dataset; ``metadata`` records every parameter, versions, time taken and a summary
    """
    start_time = time.time()
    behaviour_name = behaviour if isinstance(behaviour, str) else None
    overrides = dict(
        n_segments=n_segments,
        n_pairs=n_pairs,
        n_episodes=n_episodes,
        segment_length=segment_length,
        episode_length=episode_length,
        gamma=gamma,
        horizon=horizon,
        bootstrap_tail=bootstrap_tail,
        temperature=temperature,
        mistake_rate=mistake_rate,
        tie_tolerance=tie_tolerance,
    )
    cfg = CollectConfig.from_preset(
        env_id,
        preset,
        teacher=check_teacher(teacher),
        seed=int(seed),
        env_kwargs=dict(env_kwargs or {}),
        behaviour=behaviour_name or "policy",
        behaviour_params=dict(behaviour_params or {}),
        value_source="expert" if critic is None else f"critic:{type(critic).__name__}",
        image=None if image is None else dict(image),
        **overrides,
    )
    if critic is not None and (cfg.teacher != "regret" or expert is not None):
        raise ValueError("critic=... gives V* to the regret teacher: use it with teacher='regret' and without expert=...")
    is_mw = _is_metaworld(cfg.env_id)
    make_kwargs: dict[str, Any] = dict(cfg.env_kwargs)
    make_kwargs["disable_env_checker"] = True
    if cfg.episode_length is not None:
        make_kwargs["episode_length" if is_mw else "max_episode_steps"] = cfg.episode_length
    if cfg.teacher == "regret" and expert is None and critic is None and not is_mw:
        raise ValueError(f"the regret teacher needs an expert for {cfg.env_id!r} (pass expert=...; Meta-World has its own)")
    if cfg.image is not None:  # MuJoCo picks its OpenGL backend at import: before the first env
        from sb3_cpl.envs.image import ensure_offscreen_gl

        ensure_offscreen_gl()
    base_env = gym.make(cfg.env_id, **make_kwargs)  # fails here, not in a worker, on bad env options
    spaces_desc = {"observation": str(base_env.observation_space), "action": str(base_env.action_space)}
    base_env.close()
    beh = make_behaviour(behaviour, cfg.env_id, cfg.behaviour_params if behaviour_name else (behaviour_params or None))
    if behaviour_name is None:
        cfg.behaviour = str(beh.config().get("policy", beh.name))
    counts = segments_per_episode(cfg.n_segments, cfg.n_episodes)
    n_workers = max(1, min(int(workers or default_workers()), cfg.n_episodes))
    job = _Job(config=cfg, make_kwargs=make_kwargs, behaviour=beh, expert=expert, counts=counts, use_critic=critic is not None)
    episodes = _run_episodes(job, n_workers, progress)

    # ---- assemble the segments in episode order
    with_segments = [e for e in episodes if e["obs"] is not None]
    if not with_segments:
        raise RuntimeError(f"no episode of {cfg.env_id} was as long as segment_length={cfg.segment_length}")
    obs = np.concatenate([e["obs"] for e in with_segments])
    action = np.concatenate([e["action"] for e in with_segments])
    reward = np.concatenate([e["reward"] for e in with_segments]).astype(np.float64)
    next_obs = np.concatenate([e["next_obs"] for e in with_segments])
    seg_episode = np.concatenate([np.full(len(e["starts"]), e["index"]) for e in with_segments])
    seg_start = np.concatenate([e["starts"] for e in with_segments])
    if len(obs) < cfg.n_segments:
        warnings.warn(
            f"{cfg.n_segments - len(obs)} of {cfg.n_segments} segments are missing: some episodes ended "
            f"before segment_length={cfg.segment_length} steps",
            UserWarning,
            stacklevel=2,
        )
    return_score = discounted_sum(reward, cfg.gamma)
    regret = None
    if cfg.teacher == "regret":
        if critic is not None:
            end_terminal = np.concatenate([e["end_terminal"] for e in with_segments])
            v_start = critic_value(critic, obs[:, 0])
            v_end = np.where(end_terminal, 0.0, critic_value(critic, next_obs))
        else:
            v_start = np.concatenate([e["v_start"] for e in with_segments])
            v_end = np.concatenate([e["v_end"] for e in with_segments])
        regret = regret_scores(reward, v_start, v_end, cfg.gamma)
    score = regret if regret is not None else return_score
    state_obs, data_env_id = None, cfg.env_id
    if cfg.image is not None:  # the dataset observes the frames; the states stay beside them
        from sb3_cpl.envs.image import image_env_id

        state_obs, obs = obs, np.concatenate([e["pixels"] for e in with_segments])
        next_obs = np.concatenate([e["next_pixels"] for e in with_segments])
        task, version = cfg.env_id.rsplit("-", 1)
        data_env_id = image_env_id(task, version)
        spaces_desc["state_observation"] = spaces_desc["observation"]
        spaces_desc["observation"] = f"Box(0, 255, {tuple(obs.shape[2:])}, uint8)"

    # ---- labels
    label_rng = np.random.default_rng([cfg.seed, 1])
    pairs = label = None
    if cfg.n_pairs > 0:
        pairs = random_pairs(len(obs), cfg.n_pairs, label_rng)
        label = label_pairs(score, pairs, label_rng, cfg.temperature, cfg.mistake_rate, cfg.tie_tolerance)
    summary_pairs = pairs if pairs is not None else random_pairs(len(obs), min(_SUMMARY_PAIRS, len(obs) // 2), label_rng)
    summary_labels = (
        label if label is not None else label_pairs(score, summary_pairs, label_rng, tie_tolerance=cfg.tie_tolerance)
    )

    elapsed = time.time() - start_time
    success = np.array([e["success"] for e in episodes], dtype=bool)
    returns = np.array([e["return"] for e in episodes])
    param_names = sorted({k for e in episodes for k in e["params"]})
    summary: dict[str, Any] = {
        "behaviour_success_rate": float(success.mean()),
        "mean_return": float(returns.mean()),
        "std_return": float(returns.std()),
        "mean_episode_length": float(np.mean([e["length"] for e in episodes])),
        "label_balance": float(summary_labels.mean()),
        "label_ties": float(np.mean(summary_labels == 0.5)),
        "label_pairs": "dataset pairs" if pairs is not None else f"{len(summary_pairs)} random pairs (summary only)",
        "return_regret_agreement": None if regret is None else label_agreement(return_score, regret, summary_pairs),
        "score_mean": float(score.mean()),
        "score_std": float(score.std()),
        "time_taken_s": round(elapsed, 2),
    }
    metadata: dict[str, Any] = {
        "generator": "sb3_cpl.data.collect",
        "generator_version": GENERATOR_VERSION,
        "config": cfg.to_dict(),
        "config_hash": cfg.key(),
        "env_id": data_env_id,
        "requested_env_id": env_id,
        "env_kwargs": cfg.env_kwargs,
        "episode_length": cfg.episode_length,
        "preset": cfg.preset,
        "segment_length": cfg.segment_length,
        "n_segments": int(len(obs)),
        "n_pairs": int(cfg.n_pairs),
        "n_episodes": int(cfg.n_episodes),
        "teacher": cfg.teacher,
        "teacher_params": {
            "gamma": cfg.gamma,
            "horizon": cfg.horizon if cfg.teacher == "regret" else None,
            "bootstrap_tail": cfg.bootstrap_tail if cfg.teacher == "regret" else None,
            "value_source": cfg.value_source if cfg.teacher == "regret" else None,
            "expert": None
            if cfg.teacher != "regret" or critic is not None
            else (repr(expert) if expert is not None else "metaworld scripted"),
        },
        "discount": cfg.gamma,
        "labels": {
            "convention": "label = P(segment pairs[:, 1] preferred); 1 = second wins, 0.5 = tie",
            "temperature": cfg.temperature,
            "mistake_rate": cfg.mistake_rate,
            "tie_tolerance": cfg.tie_tolerance,
            "score": "regret: sum_t gamma^t r_t + gamma^L V*(s_L) - V*(s_0)"
            if cfg.teacher == "regret"
            else "return: sum_t gamma^t r_t",
        },
        "behaviour": beh.config(),
        "behaviour_success_rate": summary["behaviour_success_rate"],
        "seed": cfg.seed,
        "workers": n_workers,
        "spaces": spaces_desc,
        "summary": summary,
        "episodes": {
            "success": success.astype(int).tolist(),
            "return": [round(float(r), 4) for r in returns],
            **{f"behaviour_{k}": [e["params"].get(k) for e in episodes] for k in param_names},
        },
        "segments": {"episode": seg_episode.astype(int).tolist(), "start": seg_start.astype(int).tolist()},
        **({} if cfg.image is None else {"obs_type": "pixels", "state_env_id": cfg.env_id, "image": cfg.image}),
        "versions": _versions(),
        "time_taken_s": summary["time_taken_s"],
        "created_unix": round(start_time, 1),
    }
    data = PreferenceDataset(
        obs=obs,
        action=action,
        pairs=pairs,
        label=label,
        score=score.astype(np.float32),
        reward=reward.astype(np.float32),
        next_obs=next_obs,
        metadata=metadata,
        source=str(out) if out is not None else f"collect({cfg.env_id})",
        state=state_obs,
    )
    if out is not None:
        data.save(out)
    return data


def format_summary(data: PreferenceDataset) -> str:
    """A few lines describing a generated dataset (what ``sb3-cpl collect`` prints).

    :param data: a dataset made by :func:`collect`
    """
    md, s = data.metadata, data.metadata.get("summary", {})
    agreement = s.get("return_regret_agreement")
    lines = [
        f"dataset: {data}",
        f"env: {md.get('env_id')} (requested {md.get('requested_env_id')}), preset {md.get('preset')}, "
        f"teacher {md.get('teacher')}, seed {md.get('seed')}",
        f"episodes: {md.get('n_episodes')} x {md.get('episode_length')} steps, segments: {len(data)} x {data.segment_length}, "
        f"pairs: {data.num_pairs}",
        f"behaviour: {md.get('behaviour', {}).get('type')} success rate {s.get('behaviour_success_rate', float('nan')):.3f}, "
        f"mean return {s.get('mean_return', float('nan')):.2f} (std {s.get('std_return', float('nan')):.2f})",
        f"labels: P(second wins) {s.get('label_balance', float('nan')):.3f}, ties {s.get('label_ties', float('nan')):.3f} "
        f"over {s.get('label_pairs')}",
        "return/regret label agreement: " + ("n/a (return teacher)" if agreement is None else f"{agreement:.3f}"),
        f"time taken: {s.get('time_taken_s', float('nan')):.1f} s with {md.get('workers')} workers",
    ]
    return "\n".join(lines)


def load_config(path: str | os.PathLike) -> CollectConfig:
    """The :class:`CollectConfig` recorded in a generated dataset's metadata.

    :param path: the dataset's ``.npz`` file
    """
    data = PreferenceDataset.load(Path(path))
    if "config" not in data.metadata:
        raise ValueError(f"{path}: not made by sb3_cpl.data.collect (no 'config' in its metadata)")
    return CollectConfig(**data.metadata["config"])
