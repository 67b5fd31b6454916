"""Generate preference datasets: seeded parallel rollouts, segments, teacher scores, labels.

:func:`collect` runs a behaviour policy for ``n_episodes`` episodes in parallel worker processes
(:mod:`~sb3_cpl.data.generate.workers`), cuts ``n_segments`` segments of ``segment_length`` steps out of them
(spread evenly over the episodes, at uniform random starts), scores every segment with a teacher
(:mod:`~sb3_cpl.data.generate.teachers`) and, when ``n_pairs > 0``, labels random pairs. Every parameter is a
field of :class:`~sb3_cpl.data.generate.config.CollectConfig`; the result is a validated
:class:`~sb3_cpl.data.dataset.PreferenceDataset`, with ``sim_state`` (the simulator state before each segment's
first step) whenever the env can save its state (Meta-World).
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_cpl.data.dataset import PreferenceDataset
from sb3_cpl.data.generate.behaviour import BEHAVIOURS, BehaviourPolicy, PolicyBehaviour, RandomBehaviour, make_behaviour
from sb3_cpl.data.generate.checkpoint import EpisodeCheckpoint
from sb3_cpl.data.generate.config import GENERATOR_VERSION, CollectConfig, build_env_id
from sb3_cpl.data.generate.segments import segments_per_episode
from sb3_cpl.data.generate.teachers import (
    critic_value,
    discounted_sum,
    label_agreement,
    label_pairs,
    random_pairs,
    regret_scores,
)
from sb3_cpl.data.generate.workers import EpisodeJob, run_episodes
from sb3_cpl.envs.image import ensure_offscreen_gl
from sb3_cpl.envs.metaworld import is_metaworld, parse_env_id

_SUMMARY_PAIRS = 10000
Expert = Callable[[np.ndarray], np.ndarray]


def collect(
    config: CollectConfig | str,
    preset: str | None = None,
    teacher: str | None = None,
    seed: int | None = None,
    *,
    behaviour: str | BehaviourPolicy | Any = None,
    expert: Expert | None = None,
    critic: Any = None,
    workers: int | None = None,
    progress: bool = True,
    out: str | os.PathLike | None = None,
    ray_address: str | None = None,
    checkpoint: bool | None = None,
    **fields: Any,
) -> PreferenceDataset:
    """Generate a preference dataset (and write it atomically to ``out`` when given).

    ``collect(CollectConfig.from_preset("drawer-open-v3", "dense", seed=1))``, or the same in one call:
    ``collect("drawer-open-v3", "dense", "regret", seed=1, n_segments=100)``, where every keyword besides
    the objects below is a field of :class:`CollectConfig` (built with :meth:`CollectConfig.from_preset`).

    :param config: the parameters, or a gymnasium id (e.g. ``drawer-open-v3``; ``drawer-open-v2`` builds the v3 task;
        an image id such as ``drawer-open-image-v3`` gives image observations, rendered from the simulator states of
        the segment steps only, while the behaviour and the teachers run on the state observations, kept in ``state``)
    :param preset: with an id: ``dense`` (2,500 scored segments, default) or ``sparse`` (20,000 segments in 10,000 pairs)
    :param teacher: with an id: ``regret`` (default; sum of optimal advantages, needs an expert and simulator states)
        or ``return``
    :param seed: with an id: seed of everything (default 0)
    :param behaviour: ``perturbed-expert`` (the default), ``expert`` or ``random`` with an id; or, with either form, an
        SB3 model, a callable ``obs -> action`` or a :class:`~sb3_cpl.data.generate.behaviour.BehaviourPolicy`
        (``behaviour_params`` are then the keyword arguments of its wrapper)
    :param expert: ``obs -> action`` used for ``V*`` by the regret teacher (default: Meta-World's scripted expert)
    :param critic: a trained SB3 SAC/TD3 model whose critic gives the regret teacher's ``V*`` instead of expert rollouts
    :param workers: worker processes (default: the number of cores; with ``ray_address``: Ray actors, default the
        cluster's CPUs); the data does not depend on it
    :param ray_address: run the episodes on this Ray cluster (``auto``, ``ray://HEAD:10001``, ``local``; see
        :mod:`~sb3_cpl.data.generate.ray_pool`; the ``ray`` extra) instead of local processes; the same data
    :param progress: show a progress bar
    :param out: write the dataset there (``.npz``) atomically
    :param checkpoint: keep each finished episode in ``<out>.partial/`` so that a stopped run, started again with the
        same configuration, resumes where it stopped (:mod:`~sb3_cpl.data.generate.checkpoint`; the same arrays as an
        uninterrupted run; the folder is removed once ``out`` is written). Default: on when ``out`` is given and the
        configuration names everything that makes the data (a named behaviour, the default expert, no critic); an
        SB3 model or a callable has no key that would tell its episodes apart, so ``checkpoint=True`` with one raises
    :param fields: with an id: more fields of :class:`CollectConfig` (``n_segments``, ``env_kwargs``, ``gamma``, ...)
    :return: the dataset; ``metadata`` records every parameter, versions, time taken and a summary
    """
    start_time = time.time()
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers must be an integer >= 1 (or None: the number of cores), got {workers!r}")
    requested_env_id = config.env_id if isinstance(config, CollectConfig) else config
    cfg, policy = _resolve_config(config, preset, teacher, seed, behaviour, critic, fields)
    if critic is not None and (cfg.teacher != "regret" or expert is not None):
        raise ValueError("critic=... gives V* to the regret teacher: use it with teacher='regret' and without expert=...")
    make_kwargs = _make_kwargs(cfg)
    if cfg.teacher == "regret" and expert is None and critic is None and not is_metaworld(cfg.env_id):
        raise ValueError(f"the regret teacher needs an expert for {cfg.env_id!r} (pass expert=...; Meta-World has its own)")
    probe_env = _probe_env(cfg, make_kwargs)
    spaces_desc = {"observation": str(probe_env.observation_space), "action": str(probe_env.action_space)}
    action_space = probe_env.action_space
    try:
        beh = make_behaviour(policy if policy is not None else cfg.behaviour, cfg.env_id, cfg.behaviour_params)
        if isinstance(beh, RandomBehaviour) and beh.action_space is None:
            beh.bind(action_space)  # the env's own action space (not Meta-World's 4 dimensions)
        if isinstance(beh, PolicyBehaviour):
            beh.bind(action_space)  # clip to the env's bounds, not [-1, 1] (unless the caller gave bounds)
        if policy is not None:
            name = str(beh.config().get("policy", beh.name))
            # an object, not the named behaviour of the same kind: its parameters are not the preset's
            cfg.behaviour = f"object:{name}" if name in BEHAVIOURS else name
        counts = segments_per_episode(cfg.n_segments, cfg.n_episodes)
        remote = None
        if ray_address is not None:
            from sb3_cpl.data.generate.ray_pool import ray_episodes, ray_session

            address = ray_address
            remote = lambda job, n, todo, on_result: ray_episodes(job, n, todo, address, on_result)  # noqa: E731
            if workers is None:
                workers = max(1, int(ray_session(ray_address).cluster_resources().get("CPU", 1)))
        n_workers = max(1, min(int(workers or default_workers()), cfg.n_episodes))
        job = EpisodeJob(cfg, make_kwargs, beh, expert, counts, use_critic=critic is not None)
    except BaseException:
        probe_env.close()
        raise
    keyed = policy is None and expert is None and critic is None
    if checkpoint and (out is None or not keyed):
        probe_env.close()
        why = "no out= file to keep them beside" if out is None else "a behaviour, expert or critic object has no key"
        raise ValueError(f"checkpoint=True needs a configuration that names everything that makes the data ({why})")
    store = None
    if out is not None and keyed and checkpoint is not False:  # episodes of other code versions are not reused
        made_by = {k: v for k, v in _versions().items() if k in ("sb3_cpl", "metaworld", "mujoco", "gymnasium", "numpy")}
        store = EpisodeCheckpoint(out, json.dumps({"config_hash": cfg.key(), "versions": made_by}, sort_keys=True))
    done = store.load() if store is not None else {}
    if remote is not None:
        probe_env.close()
        probe_env = None
    on_episode = store.save if store is not None else None
    # the probe env is reused (and closed)
    episodes = run_episodes(job, n_workers, progress, remote, env=probe_env, done=done, on_episode=on_episode)

    seg = _segments(episodes, cfg)
    return_score, regret = _scores(seg, cfg, critic)
    score = regret if regret is not None else return_score
    data_env_id = _image_observations(seg, cfg, spaces_desc)
    pairs, label, summary_pairs, summary_labels = _labels(score, cfg)
    summary = _summary(episodes, score, return_score, regret, pairs, summary_pairs, summary_labels)
    summary["time_taken_s"] = round(time.time() - start_time, 2)
    metadata = _metadata(cfg, episodes, seg, summary, spaces_desc, beh, expert, critic, n_workers)
    metadata.update(env_id=data_env_id, requested_env_id=requested_env_id, created_unix=round(start_time, 1))
    if done:  # time_taken_s is this call's; the episodes before it were run by earlier calls
        metadata["resumed_episodes"] = len(done)
    data = PreferenceDataset(
        obs=seg["obs"],
        action=seg["action"],
        pairs=pairs,
        label=label,
        score=score.astype(np.float32),
        reward=seg["reward"].astype(np.float32),
        next_obs=seg["next_obs"],
        metadata=metadata,
        source=str(out) if out is not None else f"collect({cfg.env_id})",
        state=seg.get("state"),
        sim_state=seg.get("sim_state"),
        behaviour_log_prob=seg.get("behaviour_log_prob"),
    )
    if out is not None:
        data.save(out)
        if store is not None:
            store.remove()
    return data


# ---------------------------------------------------------------------- the steps of collect()
def _resolve_config(
    config: CollectConfig | str,
    preset: str | None,
    teacher: str | None,
    seed: int | None,
    behaviour: Any,
    critic: Any,
    fields: dict[str, Any],
) -> tuple[CollectConfig, Any]:
    """(a checked copy of the configuration, the behaviour object or None).

    A ``CollectConfig`` is taken as it is (no more parameters allowed: one source of truth); an env id with keywords
    is turned into one by :meth:`CollectConfig.from_preset`. A behaviour object is not a field: the config records
    ``policy`` until the object has described itself. ``value_source`` follows ``critic``.
    """
    policy = None if behaviour is None or isinstance(behaviour, str) else behaviour
    if isinstance(config, CollectConfig):
        given = {"preset": preset, "teacher": teacher, "seed": seed, **fields}
        extra = sorted(k for k, v in given.items() if v is not None)
        if extra or isinstance(behaviour, str):
            names = ", ".join(extra + (["behaviour"] if isinstance(behaviour, str) else []))
            raise TypeError(f"collect(CollectConfig, ...) takes no parameter besides the config: set {names} in the config")
        cfg = dataclasses.replace(config, env_id=build_env_id(config.env_id))
        if policy is not None:
            cfg.behaviour = "policy"
    else:
        fields = dict(fields, teacher=teacher, seed=None if seed is None else int(seed))
        fields["behaviour"] = "policy" if policy is not None else behaviour
        cfg = CollectConfig.from_preset(config, preset or "dense", **fields)
    if critic is not None:
        cfg.value_source = f"critic:{type(critic).__name__}"
    elif cfg.value_source != "expert":
        raise ValueError(f"value_source={cfg.value_source!r} needs the model: pass critic=...")
    cfg.validate()
    return cfg, policy


def _make_kwargs(cfg: CollectConfig) -> dict[str, Any]:
    """The ``gym.make`` keyword arguments of the episodes (the episode length is a Meta-World option)."""
    make_kwargs: dict[str, Any] = {**cfg.env_kwargs, "disable_env_checker": True}
    if cfg.episode_length is not None:
        make_kwargs["episode_length" if is_metaworld(cfg.env_id) else "max_episode_steps"] = cfg.episode_length
    return make_kwargs


def _probe_env(cfg: CollectConfig, make_kwargs: dict[str, Any]) -> Any:
    """Build the env once here, so bad env options fail now, not in a worker; the episodes reuse it (building a
    Meta-World env compiles its MuJoCo model: about 0.13 s, most of the fixed cost of a call)."""
    if cfg.image is not None:  # MuJoCo picks its OpenGL backend at import: before the first env
        ensure_offscreen_gl()
    return gym.make(cfg.env_id, **make_kwargs)


def _segments(episodes: list[dict[str, Any]], cfg: CollectConfig) -> dict[str, Any]:
    """The segments of all episodes in episode order, concatenated (warns when some episodes were too short)."""
    with_segments = [e for e in episodes if e["obs"] is not None]
    if not with_segments:
        raise RuntimeError(f"no episode of {cfg.env_id} was as long as segment_length={cfg.segment_length}")
    seg: dict[str, Any] = {
        key: np.concatenate([e[key] for e in with_segments])
        for key in ("obs", "action", "reward", "next_obs", "starts", "end_terminal")
    }
    seg["reward"] = seg["reward"].astype(np.float64)
    seg["episode"] = np.concatenate([np.full(len(e["starts"]), e["index"]) for e in with_segments])
    if all("behaviour_log_prob" in e for e in with_segments):
        seg["behaviour_log_prob"] = np.concatenate([e["behaviour_log_prob"] for e in with_segments])
    for key in ("sim_state", "v_start", "v_end", "pixels", "next_pixels"):
        if key in with_segments[0]:
            seg[key] = np.concatenate([e[key] for e in with_segments])
    if len(seg["obs"]) < cfg.n_segments:
        warnings.warn(
            f"{cfg.n_segments - len(seg['obs'])} of {cfg.n_segments} segments are missing: some episodes ended "
            f"before segment_length={cfg.segment_length} steps",
            UserWarning,
            stacklevel=3,
        )
    return seg


def _scores(seg: dict[str, Any], cfg: CollectConfig, critic: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """(the return teacher's scores, the regret teacher's scores or None for the return teacher)."""
    return_score = discounted_sum(seg["reward"], cfg.gamma)
    if cfg.teacher != "regret":
        return return_score, None
    if critic is not None:
        v_start = critic_value(critic, seg["obs"][:, 0])
        v_end = np.where(seg["end_terminal"], 0.0, critic_value(critic, seg["next_obs"]))
    else:
        v_start, v_end = seg["v_start"], seg["v_end"]
    return return_score, regret_scores(seg["reward"], v_start, v_end, cfg.gamma)


def _image_observations(seg: dict[str, Any], cfg: CollectConfig, spaces_desc: dict[str, str]) -> str:
    """Image datasets observe the rendered frames, the state observations stay beside them; the dataset's env id."""
    if cfg.image is None:
        return cfg.env_id
    seg["state"], seg["obs"], seg["next_obs"] = seg["obs"], seg["pixels"], seg["next_pixels"]
    spaces_desc["state_observation"] = spaces_desc["observation"]
    spaces_desc["observation"] = f"Box(0, 255, {tuple(seg['obs'].shape[2:])}, uint8)"
    parsed = parse_env_id(cfg.env_id)
    assert parsed is not None  # validated: images are rendered for Meta-World only
    return parsed.image_id


def _labels(score: np.ndarray, cfg: CollectConfig) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray, np.ndarray]:
    """(pairs, labels) of the dataset (None for scores only), and the pairs and labels the summary describes."""
    rng = np.random.default_rng([cfg.seed, 1])
    n = len(score)
    pairs = label = None
    if cfg.n_pairs > 0:
        pairs = random_pairs(n, cfg.n_pairs, rng)
        label = label_pairs(score, pairs, rng, cfg.temperature, cfg.mistake_rate, cfg.tie_tolerance)
    if pairs is None and n < 2:  # one segment: nothing to compare in the summary either
        return None, None, np.zeros((0, 2), np.int64), np.zeros(0, np.float32)
    summary_pairs = pairs if pairs is not None else random_pairs(n, min(_SUMMARY_PAIRS, n // 2), rng)
    summary_labels = label if label is not None else label_pairs(score, summary_pairs, rng, tie_tolerance=cfg.tie_tolerance)
    return pairs, label, summary_pairs, summary_labels


def _summary(
    episodes: list[dict[str, Any]],
    score: np.ndarray,
    return_score: np.ndarray,
    regret: np.ndarray | None,
    pairs: np.ndarray | None,
    summary_pairs: np.ndarray,
    summary_labels: np.ndarray,
) -> dict[str, Any]:
    """Behaviour success, returns and label statistics (what :func:`format_summary` prints)."""
    success = np.array([e["success"] for e in episodes], dtype=bool)
    returns = np.array([e["return"] for e in episodes])
    return {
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
    }


def _metadata(
    cfg: CollectConfig,
    episodes: list[dict[str, Any]],
    seg: dict[str, Any],
    summary: dict[str, Any],
    spaces_desc: dict[str, str],
    beh: BehaviourPolicy,
    expert: Expert | None,
    critic: Any,
    n_workers: int,
) -> dict[str, Any]:
    """Every parameter, the teacher and labels, the behaviour, per-episode and per-segment records, versions."""
    regret = cfg.teacher == "regret"
    param_names = sorted({k for e in episodes for k in e["params"]})
    return {
        "generator": "sb3_cpl.data.collect",
        "generator_version": GENERATOR_VERSION,
        "config": cfg.to_dict(),
        "config_hash": cfg.key(),
        "env_id": cfg.env_id,
        "requested_env_id": cfg.env_id,
        "env_kwargs": cfg.env_kwargs,
        "episode_length": cfg.episode_length,
        "preset": cfg.preset,
        "segment_length": cfg.segment_length,
        "n_segments": int(len(seg["obs"])),
        "n_pairs": int(cfg.n_pairs),
        "n_episodes": int(cfg.n_episodes),
        "teacher": cfg.teacher,
        "teacher_params": {
            "gamma": cfg.gamma,
            "horizon": cfg.horizon if regret else None,
            "bootstrap_tail": cfg.bootstrap_tail if regret else None,
            "value_source": cfg.value_source if regret else None,
            "expert": None
            if not regret or critic is not None
            else (repr(expert) if expert is not None else "metaworld scripted"),
        },
        "discount": cfg.gamma,
        "labels": {
            "convention": "label = P(segment pairs[:, 1] preferred); 1 = second wins, 0.5 = tie",
            "temperature": cfg.temperature,
            "mistake_rate": cfg.mistake_rate,
            "tie_tolerance": cfg.tie_tolerance,
            "score": "regret: sum_t gamma^t r_t + gamma^L V*(s_L) - V*(s_0)" if regret else "return: sum_t gamma^t r_t",
        },
        "behaviour": beh.config(),
        "behaviour_success_rate": summary["behaviour_success_rate"],
        "seed": cfg.seed,
        "workers": n_workers,
        "spaces": spaces_desc,
        "summary": summary,
        "episodes": {
            "success": [int(e["success"]) for e in episodes],
            "return": [round(float(e["return"]), 4) for e in episodes],
            **{f"behaviour_{k}": [e["params"].get(k) for e in episodes] for k in param_names},
        },
        "segments": {"episode": seg["episode"].astype(int).tolist(), "start": seg["starts"].astype(int).tolist()},
        **({} if cfg.image is None else {"obs_type": "pixels", "state_env_id": cfg.env_id, "image": cfg.image}),
        "versions": _versions(),
        "time_taken_s": summary["time_taken_s"],
    }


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
