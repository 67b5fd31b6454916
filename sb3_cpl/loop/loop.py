"""Iterative CPL: label, train, collect with the new policy, ask the most useful questions, repeat.

One round (:meth:`IterativeCPL.run_round`):

1. **collect**: roll out the current policy (round 0: the behaviour data or policy the user gives, by
   default the env's own behaviour) with Gaussian exploration noise, seeded, in parallel workers
   (:func:`sb3_cpl.data.collect`, which keeps simulator states where the env has them), cut into segments
   and scored by the synthetic teacher;
2. **ask**: choose ``queries`` pairs among the new and old segments, ``random`` or where an ensemble of
   reward models disagrees most (:mod:`sb3_cpl.loop.queries`);
3. **label**: a synthetic teacher (``return``, ``regret``, with noise options) or people (``human``: the
   label store of :mod:`sb3_cpl.label`, the round waits until the queries are answered);
4. **train** CPL on all labels so far (warm start from the last policy, or from scratch), **evaluate**
   (success rate and return over fixed seeds), **save**.

The run folder (``out``)::

    config.json                 the loop's parameters (a resumed run must use the same ones)
    history.json                one entry per finished round: labels so far, success rate, return, wall-clock
    policy.zip                  the latest policy (``CPL.load``)
    round-000/segments.npz      the round's new segments (a PreferenceDataset with teacher scores, no pairs)
    round-000/queries.json      the pairs asked (indices into the pool of all segments, round 0 first)
    round-000/labels.npz        the answered pairs (same indices) and their labels
    round-000/policy.zip        the policy after the round
    round-000/evaluation.json   its success rate and return
    round-000/DONE              written last: a round only counts once it exists (it holds the history entry)

Each file is written atomically; an interrupted run restarts at the first round without ``DONE`` and
reuses the stage files that round had already written. Round ``k`` is seeded from ``(seed, k)`` alone,
so a resumed run makes the same files as an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_cpl.cpl import CPL
from sb3_cpl.data.dataset import PreferenceDataset, atomic_write
from sb3_cpl.data.generate.teachers import check_label_noise, discounted_sum
from sb3_cpl.loop.behaviours import default_behaviour
from sb3_cpl.loop.queries import ENSEMBLES, check_query_method, select_queries
from sb3_cpl.loop.state import read_json
from sb3_cpl.loop.teachers import HumanTeacher, SyntheticTeacher, check_loop_teacher

DONE = "DONE"
#: the loop's CPL settings on the toy (those of ``benchmarks/toy_baselines.py``) and elsewhere
TOY_CPL_KWARGS: dict[str, Any] = {"batch_size": 32, "learning_rate": 1e-3, "policy_kwargs": {"net_arch": [64, 64]}}
DEFAULT_CPL_KWARGS: dict[str, Any] = {"batch_size": 96, "learning_rate": 3e-4, "policy_kwargs": {"net_arch": [256, 256]}}


def _is_toy(env_id: str) -> bool:
    return env_id.startswith("PointGoal")


def _is_metaworld(env_id: str) -> bool:
    from sb3_cpl.envs.metaworld import resolve_task

    try:
        resolve_task(env_id, warn=False)
    except ValueError:
        return False
    return True


@dataclasses.dataclass
class LoopConfig:
    """Every parameter that determines a loop's results (saved to ``config.json``; a resumed run must match).

    :param env_id: gymnasium id (``PointGoal-v0``, a Meta-World task)
    :param teacher: ``return``, ``regret`` or ``human``
    :param queries: pairs asked per round
    :param seed: seed of everything
    :param query: ``random`` or ``disagreement``
    :param warm_start: train each round from the last policy (default False: a new policy on all labels, which did
        better on the toy, see ``benchmarks/results/loop/loop_toy.md``)
    :param steps: CPL gradient steps per round
    :param episodes: rollout episodes per round (None: 100 on the toy, 50 elsewhere)
    :param segments_per_episode: segments cut from each episode
    :param segment_length: steps per segment (None: 10 on the toy, 64 elsewhere)
    :param episode_length: steps per episode (None: ``collect``'s default)
    :param action_noise: std of the Gaussian exploration noise on the policy's (deterministic) actions
    :param gamma: discount of the teachers
    :param temperature: Bradley-Terry temperature of synthetic labels (0: hard labels)
    :param mistake_rate: probability that a synthetic label is flipped
    :param tie_tolerance: score differences up to this are labelled 0.5
    :param eval_episodes: evaluation episodes per round (None: 100 on the toy, 25 elsewhere)
    :param eval_seed: seed of the first evaluation episode (the same episodes every round)
    :param cpl_kwargs: CPL arguments on top of the loop's defaults (:data:`TOY_CPL_KWARGS` / :data:`DEFAULT_CPL_KWARGS`)
    :param candidates: ``new``: each query holds a segment of the current round and one from any round;
        ``pool``: any two segments collected so far
    :param ensemble: ``disagreement`` of ``reward`` models (PreferenceRewardModel), of ``cpl`` policies (their
        advantages), trained on the labels so far with ``ensemble_steps`` steps each, or of segment classifiers
        (``classifier``: the relabeling's model) fit on bootstrap resamples of the labels
    :param candidate_factor: ``disagreement`` scores this many candidate pairs per query
    :param ensemble_size: reward models in the ``disagreement`` ensemble
    :param ensemble_steps: gradient steps of the ensemble per round
    :param env_kwargs: ``gym.make`` keyword arguments (collection and evaluation)
    :param behaviour: description of round 0's behaviour (set by :class:`IterativeCPL`)
    :param behaviour_params: keyword arguments of a named round-0 behaviour
    """

    env_id: str
    teacher: str = "return"
    queries: int = 50
    seed: int = 0
    query: str = "random"
    warm_start: bool = False
    steps: int = 2000
    episodes: int | None = None
    segments_per_episode: int = 2
    segment_length: int | None = None
    episode_length: int | None = None
    action_noise: float = 0.3
    gamma: float = 0.99
    temperature: float = 0.0
    mistake_rate: float = 0.0
    tie_tolerance: float = 0.0
    eval_episodes: int | None = None
    eval_seed: int = 10_000
    cpl_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    candidates: str = "new"
    ensemble: str = "reward"
    candidate_factor: int = 10
    ensemble_size: int = 5
    ensemble_steps: int = 1000
    env_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    behaviour: str = "default"
    behaviour_params: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        toy = _is_toy(self.env_id)
        if self.episodes is None:
            self.episodes = 100 if toy else 50
        if self.segment_length is None:
            self.segment_length = 10 if toy else 64
        if self.eval_episodes is None:
            self.eval_episodes = 100 if toy else 25
        self.validate()

    def validate(self) -> None:
        """Raise a ValueError naming the first bad parameter."""
        check_loop_teacher(self.teacher)
        check_query_method(self.query)
        if self.ensemble not in ENSEMBLES:
            raise ValueError(f"ensemble must be one of {ENSEMBLES}, got {self.ensemble!r}")
        if self.candidates not in ("new", "pool"):
            raise ValueError(f"candidates must be 'new' or 'pool', got {self.candidates!r}")
        for name in ("queries", "steps", "episodes", "segments_per_episode", "segment_length", "eval_episodes"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not (math.isfinite(self.action_noise) and self.action_noise >= 0):
            raise ValueError(f"action_noise must be a finite number >= 0, got {self.action_noise}")
        if self.candidate_factor < 1:
            raise ValueError(f"candidate_factor must be >= 1, got {self.candidate_factor}")
        for name in ("ensemble_size", "ensemble_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must lie in (0, 1], got {self.gamma}")
        check_label_noise(self.temperature, self.mistake_rate, self.tie_tolerance)
        if self.query == "disagreement" and self.ensemble_size < 2:
            raise ValueError(f"disagreement queries need ensemble_size >= 2, got {self.ensemble_size}")
        if self.teacher == "regret" and _is_toy(self.env_id):
            raise ValueError(f"the regret teacher needs simulator states and an expert; {self.env_id} has none (use return)")

    def to_dict(self) -> dict[str, Any]:
        """The parameters as a JSON-serialisable dict."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    def resolved_cpl_kwargs(self) -> dict[str, Any]:
        """The CPL arguments: the loop's defaults for the env, updated by ``cpl_kwargs``."""
        base = TOY_CPL_KWARGS if _is_toy(self.env_id) else DEFAULT_CPL_KWARGS
        kw = json.loads(json.dumps(base))
        kw.update(self.cpl_kwargs)
        return kw


class NothingToTrainError(ValueError):
    """A round has no labels to train on (every query so far was skipped)."""


def _seed(seed: int, round_index: int, stream: int) -> int:
    """A 31-bit seed of one random stream of one round, from ``(seed, round, stream)`` alone."""
    return int(np.random.SeedSequence([seed, round_index, stream]).generate_state(1)[0] % (2**31))


def _write_json(path: Path, obj: Any) -> None:
    atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(obj, indent=2, sort_keys=True)))


def evaluate_policy_success(
    model: Any, env_id: str, n_episodes: int, seed: int, env_kwargs: dict[str, Any] | None = None
) -> dict[str, float]:
    """Success rate and return of the model's deterministic policy, episode ``i`` reset with ``seed + i``.

    The success rate is that of :func:`sb3_cpl.common.evaluation.evaluate_success` (``info["is_success"]`` at
    the episode's end), measured in the same pass as the returns.

    :param model: anything with SB3's ``predict``
    :param env_id: gymnasium id
    :param n_episodes: episodes
    :param seed: seed of the first episode
    :param env_kwargs: ``gym.make`` keyword arguments
    """
    env = gym.make(env_id, disable_env_checker=True, **(env_kwargs or {}))
    successes, returns, lengths = 0, [], []
    for i in range(n_episodes):
        obs, _ = env.reset(seed=seed + i)
        total, done, steps = 0.0, False, 0
        info: dict[str, Any] = {}
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            steps += 1
            done = terminated or truncated
        successes += bool(info.get("is_success", False))
        returns.append(total)
        lengths.append(steps)
    env.close()
    return {
        "success_rate": successes / n_episodes,
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "mean_length": float(np.mean(lengths)),
        "episodes": n_episodes,
    }


class IterativeCPL:
    """Iterative CPL: rounds of collect, ask, label, train, evaluate (see the module docstring).

    ::

        loop = IterativeCPL("PointGoal-v0", "runs/loop", teacher="return", queries=50, seed=0)
        loop.run_round()          # round 0: the behaviour's data
        loop.history[-1]          # {"round": 0, "labels": 50, "success_rate": ..., ...}
        loop.run(4)               # rounds 1..3 (a new object on the same folder resumes)
        model = loop.policy       # the latest CPL model

    :param env_id: gymnasium id
    :param out: the run folder (created; an existing one is resumed)
    :param teacher: ``return``, ``regret`` (Meta-World) or ``human`` (needs ``store``)
    :param queries: pairs asked per round
    :param seed: seed of everything
    :param query: ``random`` or ``disagreement``
    :param warm_start: each round trains the last policy further (default False: a new policy from scratch)
    :param behaviour: round 0's behaviour: a name for ``collect`` (``perturbed-expert``, ``expert``, ``random``),
        an SB3 model, a callable ``obs -> action`` or a ``BehaviourPolicy`` (None: the env's default, see
        :func:`sb3_cpl.loop.behaviours.default_behaviour`)
    :param behaviour_data: round 0's segments (a PreferenceDataset or its path) instead of rolling out a behaviour;
        its pairs and labels are not used (the loop asks its own queries)
    :param workers: rollout worker processes (default: the number of cores); the data does not depend on it
    :param store: the label store (path, URL or object) of the ``human`` teacher
    :param serve: ``human``: serve the labeling page in a thread and print its address
    :param host: ``human``: the page's host
    :param port: ``human``: the page's port (0: any free port)
    :param token: ``human``: the secret every request to the page must carry (required off loopback; not saved in
        ``config.json``)
    :param poll_interval: ``human``: seconds between progress checks
    :param timeout: ``human``: give up waiting for labels after this many seconds (None: never)
    :param batch_prefix: ``human``: prepended to the store's batch names ``round-<k>`` (runs sharing a store)
    :param progress: show progress bars
    :param verbose: 1 prints a line per stage
    :param print_fn: where messages go
    :param config_kwargs: more :class:`LoopConfig` fields (``steps``, ``episodes``, ``action_noise``, ``cpl_kwargs``, ...)
    """

    #: the configuration class (a learner with more parameters subclasses :class:`LoopConfig`)
    config_class: type[LoopConfig] = LoopConfig

    def __init__(
        self,
        env_id: str,
        out: str | os.PathLike,
        teacher: str = "return",
        queries: int = 50,
        seed: int = 0,
        query: str = "random",
        warm_start: bool = False,
        behaviour: Any = None,
        behaviour_data: PreferenceDataset | str | os.PathLike | None = None,
        workers: int | None = None,
        store: Any = None,
        serve: bool = False,
        host: str = "127.0.0.1",
        port: int = 0,
        token: str | None = None,
        poll_interval: float = 2.0,
        timeout: float | None = None,
        batch_prefix: str = "",
        progress: bool = False,
        verbose: int = 1,
        print_fn: Callable[[str], Any] = print,
        **config_kwargs: Any,
    ) -> None:
        import sb3_cpl.envs

        sb3_cpl.envs.register_envs()
        if behaviour is not None and behaviour_data is not None:
            raise ValueError("give round 0 either a behaviour (to roll out) or behaviour_data (its segments), not both")
        self._behaviour = default_behaviour(env_id) if behaviour is None else behaviour
        self._behaviour_data = behaviour_data
        if behaviour_data is not None:
            desc = f"data:{getattr(behaviour_data, 'source', None) or behaviour_data}"
        elif isinstance(self._behaviour, str):
            desc = self._behaviour
        else:
            cfg = getattr(self._behaviour, "config", None)
            desc = json.dumps(cfg(), sort_keys=True) if callable(cfg) else type(self._behaviour).__name__
        self.config = self.config_class(
            env_id=env_id, teacher=teacher, queries=queries, seed=seed, query=query, warm_start=warm_start,
            behaviour=desc, **config_kwargs,
        )  # fmt: skip
        if teacher == "human" and store is None:
            raise ValueError("the human teacher needs a label store: pass store='labels.db' (a path or a SQLAlchemy URL)")
        self.out = Path(out)
        self.workers = workers
        self.progress = progress
        self.verbose = verbose
        self.print_fn = print_fn
        self.teacher: SyntheticTeacher | HumanTeacher
        if teacher == "human":
            self.teacher = HumanTeacher(
                store,
                serve=serve,
                host=host,
                port=port,
                token=token,
                poll_interval=poll_interval,
                timeout=timeout,
                print_fn=print_fn,
                batch_prefix=batch_prefix,
            )
        else:
            self.teacher = SyntheticTeacher(self.config.temperature, self.config.mistake_rate, self.config.tie_tolerance)
        self._check_or_write_config()
        self._history = self._finished_rounds()
        if self._history:
            self._write_top_level()

    # ------------------------------------------------------------------ state on disk
    def _check_or_write_config(self) -> None:
        path = self.out / "config.json"
        mine = self.config.to_dict()
        if path.exists():
            saved = read_json(path)
            for key in sorted(set(saved) | set(mine)):
                if saved.get(key) != mine.get(key):
                    raise ValueError(
                        f"{path}: the run in {self.out} was started with {key}={saved.get(key)!r}, this one has "
                        f"{key}={mine.get(key)!r} (use another --out, or the same parameters to resume)"
                    )
            return
        self.out.mkdir(parents=True, exist_ok=True)
        _write_json(path, mine)

    def round_dir(self, k: int) -> Path:
        """The folder of round ``k``."""
        return self.out / f"round-{k:03d}"

    def _finished_rounds(self) -> list[dict[str, Any]]:
        """The history entries of rounds 0, 1, ... that have their marker (stops at the first without)."""
        entries = []
        k = 0
        while (self.round_dir(k) / DONE).exists():
            entries.append(read_json(self.round_dir(k) / DONE))
            k += 1
        return entries

    def _write_top_level(self) -> None:
        _write_json(self.out / "history.json", self._history)
        src = self.round_dir(len(self._history) - 1) / "policy.zip"
        atomic_write(self.out / "policy.zip", lambda tmp: shutil.copyfile(src, tmp), suffix=".zip")

    @property
    def history(self) -> list[dict[str, Any]]:
        """One entry per finished round (a copy)."""
        return [dict(e) for e in self._history]

    @property
    def rounds_done(self) -> int:
        """Number of finished rounds."""
        return len(self._history)

    @property
    def policy(self) -> Any:
        """The latest policy (loaded from ``policy.zip``: a CPL model here, the learner's model in subclasses)."""
        if not self._history:
            raise RuntimeError(f"{self.out}: no round has finished yet, so there is no policy")
        return self._load_policy(self.out / "policy.zip")

    def _load_policy(self, path: Path) -> Any:
        """Load a policy file that a round saved (the learner's ``load``)."""
        return CPL.load(path, device="cpu")

    def _round_extras(self, model: Any) -> dict[str, Any]:
        """Learner-specific entries of a round's history entry (none for CPL)."""
        return {}

    def _log(self, msg: str) -> None:
        if self.verbose:
            self.print_fn(msg)

    # ------------------------------------------------------------------ stages
    def _collect(self, k: int) -> PreferenceDataset:
        """The round's new segments (``segments.npz``, reused when it exists)."""
        cfg = self.config
        path = self.round_dir(k) / "segments.npz"
        if path.exists():
            return PreferenceDataset.load(path)
        score_teacher = "regret" if cfg.teacher == "regret" else "return"
        if k == 0 and self._behaviour_data is not None:
            data = PreferenceDataset.from_path_or_dataset(self._behaviour_data)
            if score_teacher == "return":
                if data.reward is None:
                    raise ValueError(f"{data.source}: field 'reward' is missing; the return teacher scores segments by it")
                score = discounted_sum(data.reward, cfg.gamma)
            else:
                if data.score is None or data.metadata.get("teacher") != "regret":
                    raise ValueError(
                        f"{data.source}: the regret teacher needs regret scores (field 'score', teacher 'regret')"
                    )
                score = data.score
            if data.segment_length != cfg.segment_length:
                raise ValueError(
                    f"{data.source}: segments of {data.segment_length} steps, the loop cuts {cfg.segment_length} "
                    "(pass segment_length to match)"
                )
            segments = data.replace(pairs=None, label=None, score=score, metadata={**data.metadata, "loop_round": 0})
        else:
            from sb3_cpl.data.generate.behaviour import PolicyBehaviour
            from sb3_cpl.data.generate.collect import collect

            if k == 0:
                behaviour, params = self._behaviour, (cfg.behaviour_params or None)
            else:
                model = self._load_policy(self.round_dir(k - 1) / "policy.zip")
                space = model.action_space
                low, high = (space.low, space.high) if isinstance(space, gym.spaces.Box) else (None, None)
                name = f"{type(model).__name__.lower()}-round-{k - 1}"
                behaviour = PolicyBehaviour(
                    model, action_noise=cfg.action_noise, deterministic=True, low=low, high=high, name=name
                )
                params = None
            assert cfg.episodes is not None and cfg.segment_length is not None
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                segments = collect(
                    cfg.env_id,
                    teacher=score_teacher,
                    seed=_seed(cfg.seed, k, 0),
                    n_segments=cfg.episodes * cfg.segments_per_episode,
                    n_pairs=0,
                    n_episodes=cfg.episodes,
                    segment_length=cfg.segment_length,
                    episode_length=cfg.episode_length,
                    env_kwargs=cfg.env_kwargs,
                    behaviour=behaviour,
                    behaviour_params=params,
                    gamma=cfg.gamma,
                    workers=self.workers,
                    progress=self.progress,
                )
            for w in caught:  # short episodes (a policy that reaches the goal early) are expected: logged, not warned
                if "segments are missing" in str(w.message):
                    self._log(f"round {k}: {w.message}")
                else:
                    warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
            segments.metadata["loop_round"] = k
        segments.save(path)
        return PreferenceDataset.load(path)

    def _pool(self, k: int, new: PreferenceDataset) -> tuple[PreferenceDataset, np.ndarray]:
        """All segments of rounds 0..k (round 0 first) and the indices of round ``k``'s in it."""
        parts = [PreferenceDataset.load(self.round_dir(j) / "segments.npz") for j in range(k)] + [new]
        offset = sum(len(p) for p in parts[:-1])

        def cat(key: str) -> np.ndarray | None:
            arrays = [getattr(p, key) for p in parts]
            if any(a is None for a in arrays):
                return None
            return np.concatenate(arrays)

        mask = None
        if any(p.mask is not None for p in parts):
            mask = np.concatenate([p.mask if p.mask is not None else np.ones(p.obs.shape[:2], bool) for p in parts])
        pool = PreferenceDataset(
            cat("obs"),  # type: ignore[arg-type]
            cat("action"),  # type: ignore[arg-type]
            score=cat("score"),
            reward=cat("reward"),
            mask=mask,
            next_obs=cat("next_obs"),
            state=cat("state"),
            sim_state=cat("sim_state"),
            behaviour_log_prob=cat("behaviour_log_prob"),
            metadata=self._pool_metadata(k, parts),
            source=f"{self.out} (rounds 0-{k})",
        )
        return pool, np.arange(offset, offset + len(new))

    def _pool_metadata(self, k: int, parts: list[PreferenceDataset]) -> dict[str, Any]:
        """The pool's metadata: the env, the spaces of the newest round, and each segment's episode and start
        (episodes numbered across rounds, so ``split`` keeps every episode's overlapping segments on one side)."""
        metadata: dict[str, Any] = {"env_id": self.config.env_id, "env_kwargs": self.config.env_kwargs, "loop_rounds": k + 1}
        for key in ("spaces", "space_specs"):
            if key in parts[-1].metadata:
                metadata[key] = parts[-1].metadata[key]
        episodes = [p.episodes() for p in parts]
        starts = [p.metadata.get("segments", {}).get("start") for p in parts]
        starts_ok = all(isinstance(s, list) and len(s) == len(p) for s, p in zip(starts, parts))
        if starts_ok and all(e is not None for e in episodes):
            numbered, first = [], 0
            for e in episodes:
                assert e is not None
                numbered.append(e - e.min() + first if e.size else e)
                first = int(numbered[-1].max()) + 1 if e.size else first
            metadata["segments"] = {
                "episode": np.concatenate(numbered).astype(int).tolist(),
                "start": [int(x) for s in starts for x in s],
            }
        return metadata

    def _asked_before(self, k: int) -> np.ndarray:
        """Every pair asked in rounds before ``k``, answered or skipped (pool indices)."""
        asked = [np.zeros((0, 2), np.int64)]
        for j in range(k):
            record = read_json(self.round_dir(j) / "queries.json")
            asked.append(np.asarray(record["pairs"], dtype=np.int64).reshape(-1, 2))
        return np.concatenate(asked)

    def _labels_before(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        pairs, labels = [np.zeros((0, 2), np.int64)], [np.zeros(0, np.float32)]
        for j in range(k):
            with np.load(self.round_dir(j) / "labels.npz", allow_pickle=False) as f:
                pairs.append(f["pairs"].astype(np.int64))
                labels.append(f["label"].astype(np.float32))
        return np.concatenate(pairs), np.concatenate(labels)

    @staticmethod
    def _labelled(pool: PreferenceDataset, pairs: np.ndarray, labels: np.ndarray) -> PreferenceDataset:
        """The labelled pairs as a training dataset holding only their segments."""
        used, local = np.unique(pairs, return_inverse=True)
        # the labels only: the collected teacher scores (score) must not reach the training batches
        return pool.subset(used).replace(pairs=local.reshape(-1, 2), label=labels, score=None)

    def _ask(
        self, k: int, pool: PreferenceDataset, new: np.ndarray, old_pairs: np.ndarray, old_labels: np.ndarray
    ) -> np.ndarray:
        cfg = self.config
        path = self.round_dir(k) / "queries.json"
        if path.exists():
            return np.asarray(read_json(path)["pairs"], dtype=np.int64).reshape(-1, 2)
        env = gym.make(cfg.env_id, disable_env_checker=True, **cfg.env_kwargs)
        obs_space, act_space = env.observation_space, env.action_space
        env.close()
        pairs, info = select_queries(
            cfg.query,
            pool,
            obs_space,
            act_space,
            new,
            cfg.queries,
            np.random.default_rng(_seed(cfg.seed, k, 1)),
            asked=self._asked_before(k),  # skipped pairs too: a pair is never asked twice
            labelled=self._labelled(pool, old_pairs, old_labels) if len(old_pairs) else None,
            candidate_factor=cfg.candidate_factor,
            ensemble_size=cfg.ensemble_size,
            ensemble_steps=cfg.ensemble_steps,
            seed=_seed(cfg.seed, k, 2),
            candidates=cfg.candidates,
            ensemble=cfg.ensemble,
            make_cpl=lambda data, seed: self._new_cpl(data, seed).learn(cfg.ensemble_steps, log_interval=None),
        )
        _write_json(path, {"pairs": pairs.tolist(), "selection": info})
        return pairs

    def _label(self, k: int, pool: PreferenceDataset, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        path = self.round_dir(k) / "labels.npz"
        if not path.exists():
            answered, labels = self.teacher.label(
                pool, pairs, np.random.default_rng(_seed(self.config.seed, k, 3)), k, self.round_dir(k)
            )
            if len(answered) == 0 and k == 0:  # not written: a rerun asks the store again (after skips are undone)
                raise NothingToTrainError(
                    f"round {k}: every query was skipped, nothing to train on (undo skips on the labeling page, "
                    "or label the round's pairs, and run the same command again)"
                )

            def write(tmp: str) -> None:
                with open(tmp, "wb") as f:
                    np.savez(f, pairs=answered.astype(np.int64), label=labels.astype(np.float32))

            atomic_write(path, write)
        with np.load(path, allow_pickle=False) as f:
            return f["pairs"].astype(np.int64), f["label"].astype(np.float32)

    def _new_cpl(self, data: PreferenceDataset, seed: int) -> CPL:
        """A new CPL model with the loop's settings on ``data`` (batch size at most its number of pairs)."""
        kw = self.config.resolved_cpl_kwargs()
        batch_size = min(int(kw.pop("batch_size", 96)), data.num_pairs)  # few labels in the first rounds
        return CPL("MlpPolicy", self.config.env_id, data, seed=seed, device="cpu", batch_size=batch_size, **kw)

    def _train(self, k: int, data: PreferenceDataset) -> Any:
        cfg = self.config
        if cfg.warm_start and k > 0:
            batch_size = min(int(cfg.resolved_cpl_kwargs().get("batch_size", 96)), data.num_pairs)
            model = CPL.load(self.round_dir(k - 1) / "policy.zip", env=None, device="cpu", batch_size=batch_size)
            model.set_preference_data(data)
        else:
            model = self._new_cpl(data, _seed(cfg.seed, k, 4))
        model.learn(cfg.steps, log_interval=None, progress_bar=self.progress)
        return model

    # ------------------------------------------------------------------ rounds
    def run_round(self) -> dict[str, Any]:
        """Run the next round (collect, ask, label, train, evaluate, save) and return its history entry."""
        cfg = self.config
        k = self.rounds_done
        rdir = self.round_dir(k)
        rdir.mkdir(parents=True, exist_ok=True)
        start, cpu_start = time.perf_counter(), time.process_time()
        times: dict[str, float] = {}

        def lap(name: str, t0: float) -> float:
            now = time.perf_counter()
            times[name] = round(now - t0, 3)
            return now

        t = start
        new = self._collect(k)
        t = lap("collect_s", t)
        pool, new_idx = self._pool(k, new)
        old_pairs, old_labels = self._labels_before(k)
        self._log(f"round {k}: {len(new)} new segments, {len(pool)} in all")
        pairs = self._ask(k, pool, new_idx, old_pairs, old_labels)
        t = lap("ask_s", t)
        self._log(f"round {k}: {len(pairs)} queries ({cfg.query}), labelling with the {cfg.teacher} teacher")
        answered, labels = self._label(k, pool, pairs)
        t = lap("label_s", t)
        all_pairs, all_labels = np.concatenate([old_pairs, answered]), np.concatenate([old_labels, labels])
        if len(all_pairs) == 0:
            raise NothingToTrainError(f"round {k}: no labels so far (every query was skipped), nothing to train on")
        model = self._train(k, self._labelled(pool, all_pairs, all_labels))
        t = lap("train_s", t)
        model.save(rdir / "policy.zip")
        eval_kwargs = dict(cfg.env_kwargs)
        if cfg.episode_length is not None:  # the rollouts' episode length (collect's convention)
            eval_kwargs["episode_length" if _is_metaworld(cfg.env_id) else "max_episode_steps"] = cfg.episode_length
        evaluation = evaluate_policy_success(model, cfg.env_id, int(cfg.eval_episodes or 1), cfg.eval_seed, eval_kwargs)
        _write_json(rdir / "evaluation.json", evaluation)
        lap("evaluate_s", t)
        summary = new.metadata.get("summary", {})
        entry: dict[str, Any] = {
            "round": k,
            "labels": int(len(all_pairs)),
            "new_labels": int(len(answered)),
            "segments": int(len(pool)),
            "new_segments": int(len(new)),
            "success_rate": evaluation["success_rate"],
            "mean_return": evaluation["mean_return"],
            "rollout_success_rate": summary.get("behaviour_success_rate"),
            "rollout_mean_return": summary.get("mean_return"),
            "label_balance": float(np.mean(labels)) if len(labels) else None,
            "wall_clock_s": round(time.perf_counter() - start, 3),
            "process_cpu_s": round(time.process_time() - cpu_start, 3),  # this process (rollout workers not counted)
            "cumulative_wall_clock_s": round(
                (self._history[-1]["cumulative_wall_clock_s"] if self._history else 0.0) + time.perf_counter() - start, 3
            ),
            **times,
            **self._round_extras(model),
        }
        if getattr(model, "relabel_info", None):  # cpl_kwargs relabel: the pool relabelled from this round's labels
            entry["relabel"] = dict(model.relabel_info)
            self._log(
                f"round {k}: relabelled the pool: {entry['relabel']['n_kept']} confident pairs of "
                f"{entry['relabel']['n_drawn']}, held-out agreement {entry['relabel']['held_out_accuracy']}"
            )
        _write_json(rdir / DONE, entry)
        self._history.append(entry)
        self._write_top_level()
        self._log(
            f"round {k}: {entry['labels']} labels, success {entry['success_rate']:.3f}, "
            f"return {entry['mean_return']:.3f}, {entry['wall_clock_s']:.1f} s"
        )
        return dict(entry)

    def run(self, rounds: int) -> list[dict[str, Any]]:
        """Run rounds until ``rounds`` have finished (resuming after the finished ones); return the history.

        :param rounds: total number of rounds
        """
        if rounds < 1:
            raise ValueError(f"rounds must be >= 1, got {rounds}")
        if self.rounds_done:
            self._log(f"{self.out}: resuming after round {self.rounds_done - 1} ({self.rounds_done} of {rounds} done)")
        try:
            while self.rounds_done < rounds:
                self.run_round()
        finally:
            self.close()
        return self.history

    def close(self) -> None:
        """Stop the labeling server the human teacher started and close the store it opened (``run`` does this
        at its end; call it, or use the loop as a context manager, after calling ``run_round`` yourself)."""
        if isinstance(self.teacher, HumanTeacher):
            self.teacher.close()

    def __enter__(self) -> IterativeCPL:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
