"""The CPL paper's locomotion experiment rebuilt offline at a size two CPU cores finish: Hopper-v5 / Walker2d-v5,
datasets made here by PPO (or SAC), few labels from a noisy scripted teacher, CPL (relabelled) vs SFT, P-IQL, PT.

The paper (CPL, Hejna et al., ICLR 2024, appendix; data and human labels of Kim et al., ICLR 2023) trains on
D4RL's hopper / walker2d medium-expert (100 human queries) and medium-replay (500 queries). Neither D4RL nor the
human labels can be reached from here, so every ingredient is made again, in resumable steps::

    python benchmarks/locomotion.py plan                       # measure the rates here, write the plan's cost
    python benchmarks/locomotion.py agents --env Hopper-v5     # PPO: expert, medium checkpoint, replay rollouts
    python benchmarks/locomotion.py data   --env Hopper-v5 --queries 100,500 --temperature 0.1 --flip 0.1
    python benchmarks/locomotion.py run    --env Hopper-v5 --queries 100,500 --seeds 0,1,2 --steps 50000
    python benchmarks/locomotion.py report

- ``plan`` (alias ``rate``): measures on this machine PPO's environment steps per second, each method's gradient
  steps per second at the run's settings (``compare.py`` on segments of ``--segment-length`` steps) and the
  evaluation's policy steps per second, then writes the full plan's cost in core-hours (environments x datasets x
  label counts x methods x seeds at ``--steps``, plus the agents and the data) to ``<root>/plan_cost.json`` with
  the CPU's name and the code's revision. Other jobs on the same cores slow every rate: the file records the load
  average at the measurement.
- ``agents``: one SB3 PPO run per environment (``--algo ppo``, the default; ``--algo sac`` keeps SAC). Its end is
  the "expert". A checkpoint is saved every ``--checkpoint-freq`` environment steps (at the start of a rollout,
  after the update) and, after the run, the deterministic return of each is measured (all recorded in
  ``checkpoints.json``); the "medium" policy is the first checkpoint whose return reaches ``--medium-fraction``
  (a third) of the expert's. A callback saves the transitions of every PPO rollout at its end; those collected
  before the medium checkpoint are the "medium-replay" data. The returns of a uniformly random policy and of the
  expert are measured here: the normaliser of the report. An interrupted run resumes from its last checkpoint.
- ``data``: flat trajectories in D4RL's layout (``observations``, ``actions``, ``rewards``, ``terminals``,
  ``timeouts``, ``next_observations``), named for what they are: ``ppo-medium-expert`` = ``--rollout-steps`` of
  the medium policy + as many of the expert (stochastic actions, as D4RL's) and ``ppo-medium-replay`` = PPO's
  rollouts up to the medium checkpoint (``sac-...`` for SAC agents). Each dataset's size and return range go to
  ``<kind>.json`` beside it. Cut into non-overlapping windows of ``--segment-length`` steps inside episodes: a
  :class:`PreferenceDataset` with every segment and ``max(--queries)`` pairs labelled ONCE (seed ``--seed``) by a
  noisy teacher, Bradley-Terry on the segment's return, ``P(second preferred) = sigmoid((R2 - R1) / T)`` with
  ``T = --temperature`` times the std of the dataset's segment returns (default 0.1), sampled, then a
  ``--flip`` fraction of the answers flipped (default 0.1); both are stated in the dataset's metadata. The
  dataset of ``q`` labels holds the first ``q`` of these pairs (100 is a subset of 500), so every method sees the
  same labels. CPL gets the paper's relabelling recipe (a segment classifier fit on those labels labels
  ``--relabel-pairs`` pairs of windows of the whole data).
- ``run``: ``benchmarks/compare.py`` per dataset, label count, method and seed (CPL on the relabelled data; P-IQL,
  PT, SFT on the labelled pairs), one JSON per run under ``--results`` (commit, clean tree, data digests and CPU
  recorded by compare.py); an existing JSON is skipped.
- ``report``: normalised score ``100 * (R - R_random) / (R_expert - R_random)`` of each run's final return (the mean
  of its last 3 evaluations), mean and std over seeds, the budget each cell ran and the paper's numbers beside ours.

Everything writes atomically and skips what exists, so an interrupted step is resumed by running it again.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE / "results" / "locomotion"
ENVS = ("Hopper-v5", "Walker2d-v5")
ALGOS = ("ppo", "sac")
#: the D4RL-like datasets, named ``<algo>-<base>`` (e.g. ``ppo-medium-replay``)
BASES = ("medium-expert", "medium-replay")
#: the paper's query counts (Kim et al.'s human labels): 100 for medium-expert, 500 for medium-replay
PAPER_QUERIES = {"medium-expert": 100, "medium-replay": 500}
DEFAULT_QUERIES = (100, 500)
METHODS = ("cpl", "piql", "pt", "sft")
LABELS = {"cpl": "CPL (relabelled)", "piql": "P-IQL", "pt": "PT", "sft": "SFT"}
#: the CPL paper's normalised scores with real human labels on D4RL, as issue #22 lists them ("Walker / Hopper,
#: medium-expert and medium-replay"); the column order walker-ME, walker-MR, hopper-ME, hopper-MR is the paper's
#: table's (the design notes' ../shared/reference/PAPER-NOTES.md name the columns in that order)
PAPER = {
    "cpl": (109.2, 48.3, 109.1, 72.4),
    "piql": (99.9, 71.6, 88.6, 60.2),
    "pt": (110.2, 76.6, 86.7, 81.0),
}
PAPER_ORDER: tuple[tuple[str, str], ...] = (("Walker2d-v5", "medium-expert"), ("Walker2d-v5", "medium-replay"))
PAPER_ORDER += (("Hopper-v5", "medium-expert"), ("Hopper-v5", "medium-replay"))
#: the noisy teacher's defaults: Bradley-Terry temperature in units of the std of the segment returns, flip rate
DEFAULT_TEMPERATURE = 0.1
DEFAULT_FLIP = 0.1
#: the longest episode of both environments (their time limit): the evaluation's cost bound
MAX_EPISODE_STEPS = 1000
RESULT_DIR = re.compile(r"^(?P<env>.+-v\d+)-(?P<kind>(?:ppo|sac)-medium-(?:expert|replay))-q(?P<queries>\d+)$")


def _write_json(path: Path, obj: Any) -> None:
    from sb3_cpl.data.dataset import atomic_write

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(str(path), lambda tmp: Path(tmp).write_text(json.dumps(obj, indent=1)))


def _envs(arg: str) -> list[str]:
    envs = [e for e in arg.split(",") if e]
    for env in envs:
        if env not in ENVS:
            raise SystemExit(f"--env {env}: expected one of {', '.join(ENVS)}")
    return envs


def _int_list(arg: str, option: str, minimum: int = 1) -> list[int]:
    try:
        values = [int(v) for v in arg.split(",") if v]
    except ValueError:
        raise SystemExit(f"{option} {arg!r}: expected comma-separated integers, e.g. 100,500") from None
    if not values or min(values) < minimum:
        raise SystemExit(f"{option} {arg!r}: expected integers >= {minimum}")
    return values


def kind_name(algo: str, base: str) -> str:
    """The dataset's name: the behaviour's algorithm and D4RL's recipe, e.g. ``ppo-medium-replay``.

    :param algo: ``ppo`` or ``sac``
    :param base: ``medium-expert`` or ``medium-replay``
    """
    return f"{algo}-{base}"


def split_kind(kind: str) -> tuple[str, str]:
    """``ppo-medium-replay`` -> ``("ppo", "medium-replay")``.

    :param kind: a dataset name of :func:`kind_name`
    """
    algo, _, base = kind.partition("-")
    if algo not in ALGOS or base not in BASES:
        raise ValueError(f"dataset {kind!r}: expected <algo>-<base> with algo in {ALGOS} and base in {BASES}")
    return algo, base


def agents_folder(root: Path, algo: str, env_id: str) -> Path:
    return root / "agents" / algo / env_id


# ---------------------------------------------------------------------------------------------- agents
def episode_returns(env_id: str, policy: Any, n: int, seed: int, deterministic: bool = True) -> list[float]:
    """Undiscounted returns of ``n`` episodes.

    :param env_id: the environment
    :param policy: an SB3 model (``predict``) or None for uniformly random actions
    :param n: episodes (reset with ``seed + i``)
    :param seed: seed of the first episode and of the random actions
    :param deterministic: the policy's deterministic actions
    """
    import gymnasium as gym

    env = gym.make(env_id)
    env.action_space.seed(seed)
    returns = []
    for i in range(n):
        obs, _ = env.reset(seed=seed + i)
        done, total = False, 0.0
        while not done:
            action = env.action_space.sample() if policy is None else policy.predict(obs, deterministic=deterministic)[0]
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return returns


def replay_to_trajectories(buffer: Any) -> dict[str, np.ndarray]:
    """The filled part of an SB3 ``ReplayBuffer`` (one env) as flat trajectories (D4RL layout).

    :param buffer: the SAC agent's replay buffer
    """
    n = buffer.buffer_size if buffer.full else buffer.pos
    if buffer.full:  # oldest first
        order = np.concatenate([np.arange(buffer.pos, buffer.buffer_size), np.arange(buffer.pos)])
    else:
        order = np.arange(n)
    dones = buffer.dones[order, 0].astype(bool)
    timeouts = buffer.timeouts[order, 0].astype(bool)
    terminals = dones & ~timeouts
    timeouts = timeouts.copy()
    timeouts[-1] |= not dones[-1]  # the episode running when the buffer was saved ends there
    return {
        "observations": buffer.observations[order, 0].astype(np.float32),
        "actions": buffer.actions[order, 0].astype(np.float32),
        "rewards": buffer.rewards[order, 0].astype(np.float32),
        "terminals": terminals,
        "timeouts": timeouts,
        "next_observations": buffer.next_observations[order, 0].astype(np.float32),
    }


def _save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    from sb3_cpl.data.dataset import atomic_write

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(str(path), lambda tmp: np.savez_compressed(tmp, **arrays), suffix=".npz")  # type: ignore[arg-type]


def _ppo_callbacks(folder: Path, checkpoint_freq: int) -> list[Any]:
    """PPO's two callbacks: the rollout recorder and the periodic checkpoints (built here: SB3 is imported lazily)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class RolloutRecorder(BaseCallback):
        """Saves the transitions of each rollout (one env) at its end to ``rollouts/rollout_<end step>.npz``.

        The observation acted on is ``model._last_obs`` (still the pre-step one in ``on_step``), the action the
        clipped one the env received, the next observation the terminal one where an episode ended.
        ``first_is_reset`` marks a chunk whose first step follows a reset by ``learn`` (a resumed run), so the
        episode the previous chunk left running is closed there.
        """

        def __init__(self) -> None:
            super().__init__()
            self.rows: dict[str, list[Any]] = {}
            self.fresh = True

        def _on_rollout_start(self) -> None:
            keys = ("observations", "actions", "rewards", "terminals", "timeouts", "next_observations")
            self.rows = {k: [] for k in keys}

        def _on_training_start(self) -> None:
            if self.training_env.num_envs != 1:
                raise ValueError(
                    f"the rollout recorder needs one environment (flat trajectories), got {self.training_env.num_envs}"
                )

        def _on_step(self) -> bool:
            info = self.locals["infos"][0]
            done = bool(self.locals["dones"][0])
            truncated = done and bool(info.get("TimeLimit.truncated", False))
            new_obs = self.locals["new_obs"][0]
            self.rows["observations"].append(np.array(self.model._last_obs[0], np.float32))  # type: ignore[index]
            self.rows["actions"].append(np.array(self.locals["clipped_actions"][0], np.float32))
            self.rows["rewards"].append(float(self.locals["rewards"][0]))  # copied before PPO adds its bootstrap
            self.rows["terminals"].append(done and not truncated)
            self.rows["timeouts"].append(truncated)
            self.rows["next_observations"].append(np.array(info["terminal_observation"] if done else new_obs, np.float32))
            return True

        def _on_rollout_end(self) -> None:
            arrays = {k: np.asarray(v) for k, v in self.rows.items()}
            arrays["rewards"] = arrays["rewards"].astype(np.float32)
            arrays["first_is_reset"] = np.asarray(self.fresh)
            self.fresh = False
            _save_npz(folder / "rollouts" / f"rollout_{self.num_timesteps:09d}.npz", arrays)

    class Checkpoints(BaseCallback):
        """Saves the model at the start of every rollout whose step count is a multiple of ``checkpoint_freq``."""

        def _on_rollout_start(self) -> None:
            if self.num_timesteps % checkpoint_freq == 0:
                path = folder / "checkpoints" / f"step_{self.num_timesteps:09d}.zip"
                if not path.exists():
                    self.model.save(path)

        def _on_step(self) -> bool:
            return True

    return [RolloutRecorder(), Checkpoints()]


def _checkpoints(folder: Path) -> list[tuple[int, Path]]:
    paths = sorted((folder / "checkpoints").glob("step_*.zip"))
    return [(int(p.stem.split("_")[1]), p) for p in paths]


def train_ppo(env_id: str, folder: Path, args: argparse.Namespace) -> None:
    """PPO for ``--expert-steps`` environment steps (resumed from the last checkpoint), checkpoints and rollouts.

    :param env_id: the environment
    :param folder: the agents' folder of this environment
    :param args: the ``agents`` options
    """
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.env_util import make_vec_env

    if args.checkpoint_freq % args.ppo_n_steps:
        raise SystemExit(
            f"--checkpoint-freq {args.checkpoint_freq} must be a multiple of --ppo-n-steps {args.ppo_n_steps} "
            "(checkpoints are taken between rollouts)"
        )
    if args.expert_steps % args.ppo_n_steps:
        raise SystemExit(f"--expert-steps {args.expert_steps} must be a multiple of --ppo-n-steps {args.ppo_n_steps}")
    expert = folder / "expert.zip"
    if expert.exists():
        return
    env = make_vec_env(env_id, n_envs=1, seed=args.seed)
    (folder / "checkpoints").mkdir(parents=True, exist_ok=True)
    done = _checkpoints(folder)
    start = time.time()
    if done:
        step, path = done[-1]
        for chunk in (folder / "rollouts").glob("rollout_*.npz"):  # collected after the checkpoint: collected again
            if int(chunk.stem.split("_")[1]) > step:
                chunk.unlink()
        model = PPO.load(path, env=env)  # our own file, written by this command
        print(f"{env_id}: PPO resumed from step {step}", flush=True)
    else:
        step = 0
        model = make_ppo(env, args, seed=args.seed)
    model.learn(
        args.expert_steps - step,
        callback=CallbackList(_ppo_callbacks(folder, args.checkpoint_freq)),
        reset_num_timesteps=False,
    )
    final = folder / "checkpoints" / f"step_{args.expert_steps:09d}.zip"
    model.save(final)
    shutil.copyfile(final, expert)
    print(f"{env_id}: PPO expert after {args.expert_steps} steps ({time.time() - start:.0f} s)", flush=True)


def choose_medium(
    records: Sequence[dict[str, Any]], expert_return: float, random_return: float, fraction: float
) -> dict[str, Any]:
    """The first checkpoint after step 0 whose return reaches ``fraction`` of the expert's (counted from random).

    The target is ``R_random + fraction * (R_expert - R_random)``: a third of the way in normalised score, the
    sense of D4RL's "medium". Where no checkpoint before the last reaches it, the last one is taken.

    :param records: ``{"step", "return"}`` of every checkpoint, in step order
    :param expert_return: the expert's mean return
    :param random_return: the random policy's mean return
    :param fraction: the share of the expert's normalised return, e.g. 1/3
    """
    candidates = [r for r in records if r["step"] > 0]
    if not candidates:
        raise ValueError("no checkpoint after step 0 to choose the medium policy from; lower --checkpoint-freq")
    target = random_return + fraction * (expert_return - random_return)
    return next((r for r in candidates if r["return"] >= target), candidates[-1])


def ppo_rollouts_until(folder: Path, step: int) -> dict[str, np.ndarray]:
    """PPO's saved rollouts collected before ``step`` as flat trajectories; the episode running then is cut.

    :param folder: the agents' folder (its ``rollouts/``)
    :param step: the medium checkpoint's step
    """
    chunks = sorted((folder / "rollouts").glob("rollout_*.npz"))
    chunks = [c for c in chunks if int(c.stem.split("_")[1]) <= step]
    if not chunks:
        raise SystemExit(f"{folder}: no saved rollout before step {step}; run agents again")
    parts: list[dict[str, np.ndarray]] = []
    for chunk in chunks:
        with np.load(chunk) as f:
            part = {k: f[k] for k in f.files}
        if bool(part.pop("first_is_reset")) and parts:  # a resumed run reset the env: close the previous episode
            parts[-1]["timeouts"][-1] |= not parts[-1]["terminals"][-1]
        parts.append(part)
    traj = concat(*parts)
    traj["timeouts"][-1] |= not traj["terminals"][-1]
    return traj


def cmd_agents(args: argparse.Namespace) -> None:
    import torch as th
    from stable_baselines3 import PPO, SAC

    th.set_num_threads(1)
    cls = PPO if args.algo == "ppo" else SAC
    for env_id in _envs(args.env):
        folder = agents_folder(args.root, args.algo, env_id)
        folder.mkdir(parents=True, exist_ok=True)
        if args.algo == "ppo":
            train_ppo(env_id, folder, args)
        else:
            train_sac(env_id, folder, args)
        returns_file = folder / "returns.json"
        if returns_file.exists():
            continue
        n, s = args.eval_episodes, args.seed + 1000
        records_file = folder / "checkpoints.json"
        records: list[dict[str, Any]] = json.loads(records_file.read_text()) if records_file.exists() else []
        measured = {r["step"] for r in records}
        for step, path in _checkpoints(folder):  # resumable: one record per checkpoint
            if step not in measured:
                rets = episode_returns(env_id, cls.load(path), n, s)
                records.append({"step": step, "return": float(np.mean(rets)), "return_std": float(np.std(rets))})
                records.sort(key=lambda r: r["step"])
                _write_json(records_file, records)
        rand = float(np.mean(episode_returns(env_id, None, n, s)))
        if args.algo == "ppo":
            expert_return = float(np.mean(episode_returns(env_id, PPO.load(folder / "expert.zip"), n, s)))
            medium = choose_medium(records, expert_return, rand, args.medium_fraction)
            shutil.copyfile(folder / "checkpoints" / f"step_{medium['step']:09d}.zip", folder / "medium.zip")
            _save_npz(folder / "medium-replay.npz", ppo_rollouts_until(folder, medium["step"]))
            medium_step, medium_return = int(medium["step"]), float(medium["return"])
        else:
            expert_return = float(np.mean(episode_returns(env_id, SAC.load(folder / "expert.zip"), n, s)))
            medium_step = args.medium_steps
            medium_return = float(np.mean(episode_returns(env_id, SAC.load(folder / "medium.zip"), n, s)))
        out = {
            "env_id": env_id,
            "algo": args.algo,
            "episodes": n,
            "deterministic": True,
            "random": rand,
            "medium": medium_return,
            "expert": expert_return,
            "medium_steps": medium_step,
            "expert_steps": args.expert_steps,
            "medium_fraction": args.medium_fraction if args.algo == "ppo" else None,
            "checkpoints": records,
        }
        _write_json(returns_file, out)
        print(f"{env_id}: random {rand:.1f}, medium {medium_return:.1f} (step {medium_step}), expert {expert_return:.1f}")


def train_sac(env_id: str, folder: Path, args: argparse.Namespace) -> None:
    """SAC: the checkpoint after ``--medium-steps`` is the medium policy (its replay buffer the medium-replay data).

    :param env_id: the environment
    :param folder: the agents' folder of this environment
    :param args: the ``agents`` options
    """
    import gymnasium as gym
    from stable_baselines3 import SAC

    medium, expert, replay = folder / "medium.zip", folder / "expert.zip", folder / "medium-replay.npz"
    sac_kw: dict[str, Any] = dict(learning_starts=min(args.learning_starts, args.medium_steps), seed=args.seed, verbose=0)
    if not medium.exists():
        start = time.time()
        model = SAC("MlpPolicy", env_id, buffer_size=max(args.expert_steps, 1), **sac_kw)
        model.learn(args.medium_steps)
        _save_npz(replay, replay_to_trajectories(model.replay_buffer))
        model.save_replay_buffer(folder / "buffer.pkl")
        model.save(medium)
        print(f"{env_id}: medium agent after {args.medium_steps} SAC steps ({time.time() - start:.0f} s)", flush=True)
    if not expert.exists():
        start = time.time()
        model = SAC.load(medium, env=gym.make(env_id))  # our own file, written above
        model.load_replay_buffer(folder / "buffer.pkl")
        model.learn(args.expert_steps - args.medium_steps, reset_num_timesteps=False)
        model.save(expert)
        print(f"{env_id}: expert agent after {args.expert_steps} SAC steps ({time.time() - start:.0f} s)", flush=True)


# ------------------------------------------------------------------------------------------------ data
def rollouts(env_id: str, policy: Any, n_steps: int, seed: int) -> dict[str, np.ndarray]:
    """``n_steps`` transitions of ``policy`` (stochastic actions) in flat trajectories; the last episode is cut.

    :param env_id: the environment
    :param policy: an SB3 model
    :param n_steps: transitions
    :param seed: seed of the first episode (episode ``i`` is reset with ``seed + i``)
    """
    import gymnasium as gym

    env = gym.make(env_id)
    low, high = env.action_space.low, env.action_space.high  # type: ignore[attr-defined]  # Box: both environments
    cols: dict[str, list[Any]] = {k: [] for k in ("observations", "actions", "rewards", "terminals", "timeouts")}
    nxt: list[np.ndarray] = []
    obs, _ = env.reset(seed=seed)
    episode = 0
    for t in range(n_steps):
        action = policy.predict(obs, deterministic=False)[0]
        action = np.clip(action, low, high)  # what the env applies (PPO's are unbounded)
        new_obs, reward, terminated, truncated, _ = env.step(action)
        cols["observations"].append(obs)
        cols["actions"].append(action)
        cols["rewards"].append(reward)
        cols["terminals"].append(terminated)
        cols["timeouts"].append(truncated or (t == n_steps - 1 and not terminated))
        nxt.append(new_obs)
        obs = new_obs
        if terminated or truncated:
            episode += 1
            obs, _ = env.reset(seed=seed + episode)
    out = {k: np.asarray(v) for k, v in cols.items()}
    out["next_observations"] = np.asarray(nxt)
    for key in ("observations", "next_observations", "actions", "rewards"):
        out[key] = out[key].astype(np.float32)
    return out


def concat(*parts: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def dataset_stats(traj: dict[str, np.ndarray]) -> dict[str, Any]:
    """Size and return range of flat trajectories: transitions, episodes (a cut last one counts) and their returns.

    :param traj: flat trajectories (D4RL layout)
    """
    from sb3_cpl.data.formats.trajectories import episode_ends

    ends = np.flatnonzero(episode_ends(traj))
    returns = np.add.reduceat(np.asarray(traj["rewards"], np.float64), np.concatenate([[0], ends[:-1] + 1]))
    return {
        "transitions": int(len(traj["observations"])),
        "episodes": int(ends.size),
        "return_min": float(returns.min()),
        "return_mean": float(returns.mean()),
        "return_max": float(returns.max()),
        "terminals": int(np.asarray(traj["terminals"]).sum()),
    }


def noisy_teacher(
    returns: np.ndarray, pairs: np.ndarray, temperature: float, flip: float, seed: int
) -> tuple[np.ndarray, float]:
    """Labels as a person would give them: Bradley-Terry on the segment return, sampled, then a fraction flipped.

    ``P(second preferred) = sigmoid((R2 - R1) / T)`` with ``T = temperature * std(returns)`` (0: the hard return
    label, ties 0.5), then each answer is flipped with probability ``flip`` (the package's
    :func:`~sb3_cpl.data.generate.teachers.label_pairs`).

    :param returns: (N,) the segments' undiscounted returns
    :param pairs: (M, 2) segment indices
    :param temperature: T in units of the std of ``returns``, >= 0
    :param flip: probability of flipping an answer, in [0, 1]
    :param seed: seed of the sampling and the flips
    :return: (M,) labels in {0, 0.5, 1} and the absolute temperature
    """
    from sb3_cpl.data.generate.teachers import check_label_noise, label_pairs

    check_label_noise(temperature, flip, 0.0)
    scale = float(np.std(returns))
    t_abs = temperature * scale if scale > 0 else 0.0
    # the Bradley-Terry draws and the flips from two streams: the first k answers of M pairs are those of k pairs
    label = label_pairs(returns, pairs, np.random.default_rng([seed, 1]), temperature=t_abs)
    flipped = (np.random.default_rng([seed, 2]).random(len(label)) < flip) & (label != 0.5)
    label[flipped] = 1.0 - label[flipped]
    return label, t_abs


def segment_dataset(
    traj: dict[str, np.ndarray],
    env_id: str,
    kind: str,
    segment_length: int,
    n_queries: int,
    seed: int,
    temperature: float = 0.0,
    flip: float = 0.0,
) -> Any:
    """Every non-overlapping in-episode window as a segment, ``n_queries`` random pairs labelled by the teacher.

    :param traj: flat trajectories (D4RL layout)
    :param env_id: the environment (its spaces go to the metadata)
    :param kind: the dataset's name
    :param segment_length: steps per segment
    :param n_queries: labelled pairs
    :param seed: seed of the pairs and the labels
    :param temperature: the noisy teacher's Bradley-Terry temperature in std of the segment returns (0: hard labels)
    :param flip: the noisy teacher's share of flipped answers
    """
    import gymnasium as gym

    from sb3_cpl import PreferenceDataset
    from sb3_cpl.data.formats.trajectories import cut_windows, episode_ends, valid_window_starts
    from sb3_cpl.data.generate.teachers import random_pairs
    from sb3_cpl.data.spaces import spaces_to_metadata

    ends = episode_ends(traj)
    first_step = np.concatenate([[0], np.flatnonzero(ends)[:-1] + 1]) if ends.any() else np.zeros(1, np.int64)
    episode_start = first_step[np.searchsorted(first_step, np.arange(ends.size), side="right") - 1]
    starts = valid_window_starts(traj, segment_length)
    starts = starts[(starts - episode_start[starts]) % segment_length == 0]
    if starts.size < 2:
        raise SystemExit(f"{env_id} {kind}: fewer than 2 windows of {segment_length} steps fit inside its episodes")
    seg = cut_windows(traj, starts, segment_length)
    score = seg["reward"].sum(axis=1).astype(np.float64)  # the teacher's score: the segment's return
    rng = np.random.default_rng(seed)
    pairs = random_pairs(starts.size, n_queries, rng)
    label, t_abs = noisy_teacher(score, pairs, temperature, flip, seed + 1)
    hard = 0.5 * (np.sign(score[pairs[:, 1]] - score[pairs[:, 0]]) + 1.0)
    env = gym.make(env_id)
    metadata = {
        **spaces_to_metadata(env.observation_space, env.action_space),
        "env_id": env_id,
        "dataset": kind,
        "segment_length": segment_length,
        "teacher": {
            "name": "return",
            "model": "bradley-terry, sampled" if t_abs > 0 else "hard",
            "discount": 1.0,
            "temperature": float(temperature),
            "temperature_unit": "std of the dataset's segment returns",
            "temperature_abs": float(t_abs),
            "flip": float(flip),
            "queries": int(n_queries),
            "seed": seed,
            "agreement_with_hard_label": float(np.mean(label == hard)) if len(label) else None,
        },
        "generator": "benchmarks/locomotion.py data (D4RL recipe, our own agents)",
        "seed": seed,
    }
    # no per-segment score in the file: the methods see the labelled queries only (no dense rank mode)
    return PreferenceDataset(
        seg["obs"],
        seg["action"],
        pairs=pairs,
        label=label,
        reward=seg["reward"],
        next_obs=seg["next_obs"],
        metadata=metadata,
    )


def first_queries(data: Any, n: int) -> Any:
    """The same segments with the first ``n`` labelled pairs (a smaller label budget, the same labels).

    :param data: a :class:`PreferenceDataset` with at least ``n`` pairs
    :param n: pairs to keep
    """
    from sb3_cpl import PreferenceDataset

    if n > data.num_pairs:
        raise ValueError(f"{n} queries asked of a dataset with {data.num_pairs} labelled pairs")
    meta = json.loads(json.dumps(data.metadata))
    meta["teacher"] = dict(meta["teacher"], queries=int(n), drawn=int(data.num_pairs))
    return PreferenceDataset(
        data.obs,
        data.action,
        pairs=data.pairs[:n],
        label=data.label[:n],
        reward=data.reward,
        next_obs=data.next_obs,
        metadata=meta,
    )


def data_paths(root: Path, env_id: str, kind: str, queries: int) -> dict[str, Path]:
    folder = root / "data" / env_id
    return {
        "flat": folder / f"{kind}.npz",
        "stats": folder / f"{kind}.json",
        "labels": folder / f"{kind}-q{queries}.npz",
        "relabel": folder / f"{kind}-q{queries}-relabel.npz",
    }


def cmd_data(args: argparse.Namespace) -> None:
    from stable_baselines3 import PPO, SAC

    from sb3_cpl import PreferenceDataset
    from sb3_cpl.data.formats.trajectories import load_trajectories
    from sb3_cpl.data.relabel import fit_segment_classifier, relabel

    cls = PPO if args.algo == "ppo" else SAC
    queries = _int_list(args.queries, "--queries")
    for env_id in _envs(args.env):
        agents = agents_folder(args.root, args.algo, env_id)
        if not (agents / "returns.json").exists():
            raise SystemExit(f"{agents}: no agents yet; run `locomotion.py agents --algo {args.algo} --env {env_id}`")
        for base in BASES:
            kind = kind_name(args.algo, base)
            paths = data_paths(args.root, env_id, kind, max(queries))
            if not paths["flat"].exists():
                if base == "medium-replay":
                    traj = load_trajectories(str(agents / "medium-replay.npz"))[0]
                else:
                    medium, expert = cls.load(agents / "medium.zip"), cls.load(agents / "expert.zip")
                    n = args.rollout_steps
                    traj = concat(rollouts(env_id, medium, n, args.seed), rollouts(env_id, expert, n, args.seed + 10**6))
                _save_npz(paths["flat"], {k: np.asarray(v) for k, v in traj.items()})
            traj = load_trajectories(str(paths["flat"]))[0]
            if not paths["stats"].exists():
                stats = {"env_id": env_id, "dataset": kind} | dataset_stats(traj)
                _write_json(paths["stats"], stats)
                print(f"{env_id} {kind}: {stats}", flush=True)
            if not paths["labels"].exists():  # the largest label budget, drawn once
                data = segment_dataset(
                    traj, env_id, kind, args.segment_length, max(queries), args.seed, args.temperature, args.flip
                )
                data.save(paths["labels"])
                print(f"{env_id} {kind}: {len(data)} segments, {max(queries)} labelled pairs -> {paths['labels']}")
            full = PreferenceDataset.load(paths["labels"])
            teacher = full.metadata["teacher"]
            if (teacher.get("temperature"), teacher.get("flip")) != (args.temperature, args.flip):
                raise SystemExit(
                    f"{paths['labels']} was labelled with --temperature {teacher.get('temperature')} --flip "
                    f"{teacher.get('flip')}, not {args.temperature} / {args.flip}; move it away to label again"
                )
            for q in queries:
                qpaths = data_paths(args.root, env_id, kind, q)
                if not qpaths["labels"].exists():
                    first_queries(full, q).save(qpaths["labels"])
                if qpaths["relabel"].exists():
                    continue
                labels = PreferenceDataset.load(qpaths["labels"])
                clf = fit_segment_classifier(labels, kind="logistic", seed=args.seed)
                meta: dict[str, Any] = {
                    k: labels.metadata[k] for k in ("env_id", "spaces", "space_specs") if k in labels.metadata
                }
                meta |= {"dataset": kind, "relabelled_from": {"queries": q, "teacher": labels.metadata["teacher"]}}
                relabelled = relabel(clf, traj, args.relabel_pairs, args.segment_length, seed=args.seed, metadata=meta)
                relabelled.save(qpaths["relabel"])
                print(
                    f"{env_id} {kind} q{q}: classifier held-out accuracy {clf.held_out_accuracy}, "
                    f"{args.relabel_pairs} relabelled pairs -> {qpaths['relabel']}",
                    flush=True,
                )


# ------------------------------------------------------------------------------------------------- run
def run_command(
    args: argparse.Namespace, env_id: str, kind: str, queries: int, method: str, seed: int
) -> tuple[list[str], Path]:
    paths = data_paths(args.root, env_id, kind, queries)
    out = args.results / f"{env_id}-{kind}-q{queries}" / f"{method}_s{seed}.json"
    data = paths["relabel"] if method == "cpl" else paths["labels"]
    cmd = [sys.executable, str(HERE / "compare.py"), "--data", str(data), "--algo", method, "--seed", str(seed)]
    cmd += ["--steps", str(args.steps), "--eval-freq", str(args.eval_freq), "--eval-episodes", str(args.eval_episodes)]
    cmd += ["--width", str(args.width), "--batch-size", str(args.batch_size), "--out", str(out)]
    if method in ("piql", "pt"):
        cmd += ["--iql-batch-size", str(args.iql_batch_size)]
    return cmd, out


def _methods(arg: str) -> list[str]:
    methods = [m for m in arg.split(",") if m]
    unknown = set(methods) - set(METHODS)
    if unknown:
        raise SystemExit(f"--methods: unknown {sorted(unknown)}; known: {', '.join(METHODS)}")
    return methods


def cmd_run(args: argparse.Namespace) -> None:
    methods = _methods(args.methods)
    seeds = _int_list(args.seeds, "--seeds", minimum=0)
    queries = _int_list(args.queries, "--queries")
    kinds = [kind_name(args.algo, b) for b in args.kinds.split(",") if b]
    for kind in kinds:
        split_kind(kind)
    jobs = [(e, k, q, m, s) for s in seeds for e in _envs(args.env) for k in kinds for q in queries for m in methods]
    for env_id, kind, q, method, seed in jobs:
        cmd, out = run_command(args, env_id, kind, q, method, seed)
        if out.exists():
            print(f"[exists] {out}")
            continue
        print(f"[run] {env_id} {kind} q{q} {method} seed {seed}", flush=True)
        if args.dry_run:
            print("  " + " ".join(cmd))
            continue
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE.parent), os.environ.get("PYTHONPATH", "")]))
        subprocess.run(["nice", "-n", str(args.nice), *cmd], check=True, env=env)


# ---------------------------------------------------------------------------------------------- report
def final_return(result: dict[str, Any]) -> float:
    """Mean return of a run's last 3 evaluations.

    :param result: a compare.py result
    """
    returns = result["return"]
    if not returns:
        raise ValueError(f"{result.get('data')}: the run holds no evaluation")
    return float(np.mean(returns[-3:]))


def normalized(value: float, random: float, expert: float) -> float:
    """``100 * (R - R_random) / (R_expert - R_random)``.

    :param value: the return R
    :param random: the random policy's return
    :param expert: the expert's return
    """
    if expert == random:
        raise ValueError(f"expert and random returns are equal ({expert}): no scale to normalise with")
    return 100.0 * (value - random) / (expert - random)


def budget(result: dict[str, Any]) -> str:
    """The budget a run ran: gradient steps, pair batch and (P-IQL, PT) IQL batch.

    :param result: a compare.py result
    """
    steps = int(result.get("gradient_steps", result.get("steps", 0)))
    hp = result.get("hyperparameters", {})
    text = f"{steps / 1000:g}k steps" if steps >= 1000 else f"{steps} steps"
    if "batch_size" in hp:
        text += f", batch {hp['batch_size']}"
    if hp.get("iql_batch_size"):
        text += f", IQL {hp['iql_batch_size']}"
    return text


Row = dict[str, Any]


def collect(results: Path, root: Path) -> dict[tuple[str, str, int], Row]:
    """Normalised scores by (env, dataset, queries) and method, one per seed, with each method's budgets.

    :param results: the run results' folder
    :param root: the agents' root (the random and expert returns)
    """
    table: dict[tuple[str, str, int], Row] = {}
    for path in sorted(results.glob("*/*.json")):
        match = RESULT_DIR.match(path.parent.name)
        if match is None:
            continue
        result = json.loads(path.read_text())
        env_id, kind, q = match["env"], match["kind"], int(match["queries"])
        algo, _ = split_kind(kind)
        ref = json.loads((agents_folder(root, algo, env_id) / "returns.json").read_text())
        score = normalized(final_return(result), ref["random"], ref["expert"])
        row = table.setdefault((env_id, kind, q), {"scores": {}, "budgets": {}})
        row["scores"].setdefault(result["method"], []).append(score)
        row["budgets"].setdefault(result["method"], set()).add(budget(result))
    return table


def report_markdown(table: dict[tuple[str, str, int], Row], root: Path) -> str:
    methods = [m for m in METHODS if any(m in row["scores"] for row in table.values())]
    head = "| dataset | labels | " + " | ".join(f"{LABELS[m]} (ours)" for m in methods)
    head += " | " + " | ".join(f"{LABELS[m]} (paper)" for m in PAPER) + " | best of ours | budget |"
    lines = [head, "|" + "---|" * (4 + len(methods) + len(PAPER))]
    for key in sorted(table):
        env_id, kind, q = key
        scores, budgets = table[key]["scores"], table[key]["budgets"]
        cells = []
        for m in methods:
            v = scores.get(m, [])
            cells.append(f"{np.mean(v):.1f} ± {np.std(v):.1f} (n={len(v)})" if v else "—")
        base = split_kind(kind)[1]
        paper_i = PAPER_ORDER.index((env_id, base)) if (env_id, base) in PAPER_ORDER else None
        paper = [f"{PAPER[m][paper_i]:.1f}" if paper_i is not None else "—" for m in PAPER]
        best = max(methods, key=lambda m: np.mean(scores[m]) if scores.get(m) else -np.inf)
        verdict = LABELS[best] + (" (CPL loses here)" if "cpl" in scores and best != "cpl" else "")
        distinct = {b for m in methods for b in budgets.get(m, ())}
        if len(distinct) == 1:
            spent = distinct.pop()
        else:
            spent = "; ".join(f"{LABELS[m]}: {' / '.join(sorted(budgets[m]))}" for m in methods if m in budgets)
        lines.append(
            f"| {env_id} {kind} | {q} | " + " | ".join(cells) + " | " + " | ".join(paper) + f" | {verdict} | {spent} |"
        )
    refs = []
    for env_id, algo in sorted({(k[0], split_kind(k[1])[0]) for k in table}):
        ref = json.loads((agents_folder(root, algo, env_id) / "returns.json").read_text())
        refs.append(
            f"{env_id}: random {ref['random']:.1f}, medium {ref['medium']:.1f}, expert {ref['expert']:.1f} "
            f"({algo.upper()} {ref['medium_steps']} / {ref['expert_steps']} steps, {ref['episodes']} episodes)"
        )
    stats = []
    for env_id, kind in sorted({(k[0], k[1]) for k in table}):
        path = root / "data" / env_id / f"{kind}.json"
        if path.exists():
            s = json.loads(path.read_text())
            stats.append(
                f"| {env_id} {kind} | {s['transitions']} | {s['episodes']} | {s['return_min']:.1f} | "
                f"{s['return_mean']:.1f} | {s['return_max']:.1f} |"
            )
    note = (
        "\nNormalised score 100 * (R - R_random) / (R_expert - R_random) of the final return (mean of the last 3 "
        "evaluations), mean ± std over seeds, against our own random and expert returns: "
        + "; ".join(refs)
        + ". The paper's numbers (real human labels on D4RL, 100 queries on medium-expert and 500 on medium-replay, "
        "normalised by D4RL's reference returns) are for orientation only: the data, the labels (our noisy "
        "scripted teacher) and the normaliser differ."
    )
    text = "\n".join(lines) + "\n" + note + "\n"
    if stats:
        text += "\n| dataset | transitions | episodes | return min | return mean | return max |\n|---|---|---|---|---|---|\n"
        text += "\n".join(stats) + "\n"
    return text


def cmd_report(args: argparse.Namespace) -> None:
    table = collect(args.results, args.root)
    if not table:
        raise SystemExit(f"no result under {args.results}")
    text = report_markdown(table, args.root)
    print(text)
    if args.out:
        from sb3_cpl.data.dataset import atomic_write

        atomic_write(str(args.out), lambda tmp: Path(tmp).write_text(text))


# ------------------------------------------------------------------------------------------------ plan
def _timed(fn: Callable[[], Any]) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def make_ppo(env: Any, args: argparse.Namespace, seed: int) -> Any:
    """The PPO that ``agents`` trains and ``plan`` times: SB3's MlpPolicy, actor and critic ``--net-width`` x
    ``--net-width``, the ``--ppo-*`` settings.

    :param env: the environment (or its id)
    :param args: the command's options
    :param seed: PPO's seed
    """
    from stable_baselines3 import PPO

    width = [args.net_width, args.net_width]
    return PPO(
        "MlpPolicy",
        env,
        n_steps=args.ppo_n_steps,
        batch_size=args.ppo_batch_size,
        n_epochs=args.ppo_epochs,
        policy_kwargs=dict(net_arch=dict(pi=width, vf=width)),
        seed=seed,
        verbose=0,
    )


def ppo_rate(env_id: str, steps: int, args: argparse.Namespace) -> float:
    """PPO's environment steps per second (collection and updates) at the ``agents`` defaults, one thread.

    :param env_id: the environment
    :param steps: environment steps to time (after one untimed rollout)
    :param args: the plan's options (PPO's settings)
    """
    model = make_ppo(env_id, args, seed=0)
    model.learn(args.ppo_n_steps)  # warm-up (imports, first allocations)
    return steps / _timed(lambda: model.learn(steps, reset_num_timesteps=False))


def _dims(env: Any) -> tuple[int, int]:
    """The observation and action sizes of a flat Box environment (both of ours)."""
    obs_shape, act_shape = env.observation_space.shape, env.action_space.shape
    if obs_shape is None or act_shape is None or len(obs_shape) != 1 or len(act_shape) != 1:
        raise ValueError(f"{env.spec.id if env.spec else env}: expected flat Box spaces, got {obs_shape} / {act_shape}")
    return int(obs_shape[0]), int(act_shape[0])


def policy_rate(env_id: str, steps: int, width: int) -> float:
    """Steps per second of an evaluation episode: an MLP actor ``width`` x ``width`` and the environment.

    :param env_id: the environment
    :param steps: steps to time
    :param width: the actor's hidden width
    """
    import gymnasium as gym
    import torch as th

    env = gym.make(env_id)
    obs_dim, act_dim = _dims(env)
    actor = th.nn.Sequential(th.nn.Linear(obs_dim, width), th.nn.ReLU(), th.nn.Linear(width, width), th.nn.ReLU())
    actor.append(th.nn.Linear(width, act_dim))
    obs, _ = env.reset(seed=0)

    def loop() -> None:
        nonlocal obs
        for _ in range(steps):
            with th.no_grad():
                action = th.tanh(actor(th.as_tensor(obs, dtype=th.float32))).numpy()
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                obs, _ = env.reset()

    return steps / _timed(loop)


def method_rates(env_id: str, args: argparse.Namespace, folder: Path) -> dict[str, dict[str, Any]]:
    """Each method's gradient steps per second: compare.py at the run's settings on stand-in segments.

    The segments (64 episodes of ``--segment-length`` random steps, 500 labelled pairs) have the shapes of the
    real ones; the cost of a gradient step does not depend on the values.

    :param env_id: the environment
    :param args: the plan's options
    :param folder: scratch folder
    """
    import gymnasium as gym

    env = gym.make(env_id)
    length, episodes = args.segment_length, 64
    n = length * episodes
    rng = np.random.default_rng(0)
    timeouts = np.zeros(n, bool)
    timeouts[length - 1 :: length] = True
    obs_dim, act_dim = _dims(env)
    obs = rng.normal(size=(n, obs_dim)).astype(np.float32)
    traj = {
        "observations": obs,
        "actions": rng.uniform(-1, 1, (n, act_dim)).astype(np.float32),
        "rewards": rng.normal(size=n).astype(np.float32),
        "terminals": np.zeros(n, bool),
        "timeouts": timeouts,
        "next_observations": obs + 0.01,
    }
    data = segment_dataset(traj, env_id, "rate", length, 500, 0, DEFAULT_TEMPERATURE, DEFAULT_FLIP)
    path = folder / f"{env_id}-rate.npz"
    data.save(path)
    out: dict[str, dict[str, Any]] = {}
    env_vars = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE.parent), os.environ.get("PYTHONPATH", "")]))
    for method in _methods(args.methods):
        res = folder / f"{env_id}-{method}.json"
        cmd = [sys.executable, str(HERE / "compare.py"), "--data", str(path), "--algo", method, "--seed", "0"]
        cmd += ["--steps", str(args.rate_steps), "--eval-freq", str(args.rate_steps), "--eval-episodes", "1"]
        cmd += ["--width", str(args.width), "--batch-size", str(args.batch_size), "--out", str(res)]
        if method in ("piql", "pt"):
            cmd += ["--iql-batch-size", str(args.iql_batch_size)]
        subprocess.run(cmd, check=True, env=env_vars, stdout=subprocess.DEVNULL)
        result = json.loads(res.read_text())
        out[method] = {k: result[k] for k in ("gradient_steps_per_s", "train_s", "gradient_steps", "precision")}
        print(f"{env_id} {method}: {out[method]['gradient_steps_per_s']:.1f} gradient steps/s", flush=True)
    return out


def plan_cost(measured: dict[str, Any], plan: dict[str, Any]) -> dict[str, Any]:
    """The plan's cost in core-hours from measured rates (one core per process).

    - agents: ``expert_steps`` PPO steps per environment, plus the checkpoints' evaluation (``eval_episodes``
      episodes of up to 1000 steps each, every ``checkpoint_freq`` steps);
    - data: ``2 * rollout_steps`` policy steps of medium-expert per environment;
    - runs: environments x datasets x label counts x methods x seeds runs of ``steps`` gradient steps, each with
      ``steps / eval_freq`` evaluations of ``eval_episodes`` episodes of up to 1000 steps (an upper bound).

    :param measured: ``{"ppo_env_steps_per_s": {env: rate}, "gradient_steps_per_s": {env: {method: rate}},
        "policy_steps_per_s": {env: rate}}``
    :param plan: the plan's sizes
    """
    hours: dict[str, Any] = {"agents": {}, "data": {}, "runs": {}, "evaluation": {}}
    n_runs_per_method = len(plan["datasets"]) * len(plan["label_counts"]) * len(plan["seeds"])
    for env_id in plan["envs"]:
        pol = measured["policy_steps_per_s"][env_id]
        ckpt_eval = plan["expert_steps"] / plan["checkpoint_freq"] * plan["eval_episodes"] * MAX_EPISODE_STEPS / pol
        hours["agents"][env_id] = (plan["expert_steps"] / measured["ppo_env_steps_per_s"][env_id] + ckpt_eval) / 3600
        hours["data"][env_id] = 2 * plan["rollout_steps"] / pol / 3600
        run_eval = plan["steps"] / plan["eval_freq"] * plan["eval_episodes"] * MAX_EPISODE_STEPS / pol
        for method in plan["methods"]:
            rate = measured["gradient_steps_per_s"][env_id][method]
            hours["runs"][f"{env_id} {method}"] = n_runs_per_method * plan["steps"] / rate / 3600
            hours["evaluation"][f"{env_id} {method}"] = n_runs_per_method * run_eval / 3600
    total = {part: sum(v.values()) for part, v in hours.items()}
    rounded = {part: {k: round(v, 2) for k, v in d.items()} for part, d in hours.items()}
    n_runs = len(plan["envs"]) * len(plan["methods"]) * n_runs_per_method
    return {
        "core_hours": rounded,
        "core_hours_total": {k: round(v, 2) for k, v in total.items()} | {"all": round(sum(total.values()), 2)},
        "runs": n_runs,
    }


def cmd_plan(args: argparse.Namespace) -> None:
    import tempfile

    import torch as th

    from sb3_cpl.io.provenance import code_revision, cpu_name

    th.set_num_threads(1)
    envs = _envs(args.env)
    revision = code_revision()  # before measuring: the code the rates are of
    load_before = os.getloadavg()
    measured: dict[str, Any] = {"ppo_env_steps_per_s": {}, "gradient_steps_per_s": {}, "policy_steps_per_s": {}}
    details: dict[str, Any] = {}
    earlier: dict[str, Any] | None = None
    if args.measured is not None:  # the rates of an earlier plan file: only the cost is computed again
        earlier = json.loads(args.measured.read_text())
        measured, details = earlier["measured"], earlier.get("method_details", {})
        missing = [e for e in envs if e not in measured["ppo_env_steps_per_s"]]
        missing += [
            f"{e} {m}" for e in envs for m in _methods(args.methods) if m not in measured["gradient_steps_per_s"].get(e, {})
        ]
        if missing:
            raise SystemExit(f"--measured {args.measured}: no rate for {', '.join(missing)}; measure them (drop --measured)")
    with tempfile.TemporaryDirectory() as tmp:
        for env_id in envs if earlier is None else []:
            measured["ppo_env_steps_per_s"][env_id] = round(ppo_rate(env_id, args.rate_ppo_steps, args), 1)
            measured["policy_steps_per_s"][env_id] = round(policy_rate(env_id, args.rate_policy_steps, args.width), 1)
            print(
                f"{env_id}: PPO {measured['ppo_env_steps_per_s'][env_id]:.0f} env steps/s, evaluation "
                f"{measured['policy_steps_per_s'][env_id]:.0f} policy steps/s",
                flush=True,
            )
            details[env_id] = method_rates(env_id, args, Path(tmp))
            measured["gradient_steps_per_s"][env_id] = {m: d["gradient_steps_per_s"] for m, d in details[env_id].items()}
    plan = {
        "envs": envs,
        "datasets": list(BASES),
        "label_counts": _int_list(args.queries, "--queries"),
        "methods": _methods(args.methods),
        "seeds": _int_list(args.seeds, "--seeds", minimum=0),
        "steps": args.steps,
        "batch_size": args.batch_size,
        "iql_batch_size": args.iql_batch_size,
        "width": args.width,
        "segment_length": args.segment_length,
        "eval_freq": args.eval_freq,
        "eval_episodes": args.eval_episodes,
        "expert_steps": args.expert_steps,
        "checkpoint_freq": args.checkpoint_freq,
        "rollout_steps": args.rollout_steps,
        "ppo": {
            "n_steps": args.ppo_n_steps,
            "batch_size": args.ppo_batch_size,
            "epochs": args.ppo_epochs,
            "width": args.net_width,
        },
    }
    at_steps = {}
    for steps in sorted({10_000, 20_000, 50_000, 100_000, args.steps}):
        at_steps[str(steps)] = plan_cost(measured, plan | {"steps": steps})["core_hours_total"]["all"]
    where: dict[str, Any] = {"cpu": cpu_name(), "cores": os.cpu_count(), "code_revision": revision}
    if earlier is not None:
        where = {k: earlier[k] for k in ("cpu", "cores", "code_revision", "load_average_1_5_15", "measurement")}
        where["rates_from"] = str(args.measured)
    else:
        where["load_average_1_5_15"] = {"before": list(load_before), "after": list(os.getloadavg())}
        where["measurement"] = {
            "ppo_steps": args.rate_ppo_steps,
            "gradient_steps": args.rate_steps,
            "policy_steps": args.rate_policy_steps,
        }
    out = (
        where
        | {
            "note": "rates measured on one thread per process while other jobs may load the same cores (see the load "
            "average): a busy machine's rates, an upper bound of the cost on a free one",
            "measured": measured,
            "method_details": details,
            "plan": plan,
        }
        | plan_cost(measured, plan)
    )
    out["core_hours_all_at_steps"] = at_steps  # the same plan at other budgets, to choose one
    _write_json(args.out or args.root / "plan_cost.json", out)
    print(json.dumps({k: out[k] for k in ("measured", "core_hours_total", "core_hours_all_at_steps", "runs")}, indent=1))


def _ppo_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ppo-n-steps", type=int, default=2048, help="PPO: rollout steps (SB3's default)")
    p.add_argument("--ppo-batch-size", type=int, default=64, help="PPO: minibatch (SB3's default)")
    p.add_argument("--ppo-epochs", type=int, default=10, help="PPO: epochs per rollout (SB3's default)")
    p.add_argument("--net-width", type=int, default=64, help="PPO: hidden width of actor and critic (SB3's 64)")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--root", type=Path, default=ROOT, help=f"agents/ and data/ go here (default: {ROOT})")
    sub = p.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("agents", help="train the expert, choose the medium checkpoint, measure random/expert returns")
    a.add_argument("--algo", choices=ALGOS, default="ppo", help="the behaviours' algorithm (default: ppo)")
    a.add_argument("--env", default=",".join(ENVS))
    a.add_argument("--expert-steps", type=int, default=1_000_000, help="environment steps of the whole run")
    a.add_argument("--checkpoint-freq", type=int, default=20_480, help="PPO: a checkpoint every this many steps")
    a.add_argument("--medium-fraction", type=float, default=1 / 3, help="PPO: the medium checkpoint's share of the expert")
    a.add_argument("--medium-steps", type=int, default=100_000, help="SAC: the medium checkpoint's step")
    a.add_argument("--learning-starts", type=int, default=10_000, help="SAC: random steps before learning")
    a.add_argument("--eval-episodes", type=int, default=10)
    a.add_argument("--seed", type=int, default=0)
    _ppo_options(a)
    a.set_defaults(func=cmd_agents)
    d = sub.add_parser("data", help="medium-expert / medium-replay trajectories, noisy labels, CPL's relabelling")
    d.add_argument("--algo", choices=ALGOS, default="ppo", help="whose agents (default: ppo)")
    d.add_argument("--env", default=",".join(ENVS))
    d.add_argument("--rollout-steps", type=int, default=100_000, help="transitions of each policy in medium-expert")
    d.add_argument("--segment-length", type=int, default=100, help="query length (PT's D4RL queries: 100)")
    d.add_argument("--queries", default="100,500", help="label budgets, the smaller ones the first pairs of the largest")
    d.add_argument(
        "--temperature",
        type=float,
        default=DEFAULT_TEMPERATURE,
        help="the teacher's Bradley-Terry temperature in std of the segment returns (0: hard labels)",
    )
    d.add_argument("--flip", type=float, default=DEFAULT_FLIP, help="the teacher's share of flipped answers")
    d.add_argument("--relabel-pairs", type=int, default=10_000, help="pairs CPL's segment classifier labels")
    d.add_argument("--seed", type=int, default=0)
    d.set_defaults(func=cmd_data)

    def run_options(r: argparse.ArgumentParser) -> None:
        r.add_argument("--env", default=",".join(ENVS))
        r.add_argument("--methods", default=",".join(METHODS))
        r.add_argument("--seeds", default="0,1,2")
        r.add_argument("--queries", default="100,500", help="label budgets, as given to data")
        r.add_argument("--steps", type=int, default=50_000, help="gradient steps of every method")
        r.add_argument("--eval-freq", type=int, default=10_000)
        r.add_argument("--eval-episodes", type=int, default=10)
        r.add_argument("--width", type=int, default=256)
        r.add_argument("--batch-size", type=int, default=32)
        r.add_argument("--iql-batch-size", type=int, default=256, help="P-IQL / PT: IQL's transitions per step")

    r = sub.add_parser("run", help="compare.py per (env, dataset, labels, method, seed); existing results are skipped")
    run_options(r)
    r.add_argument("--algo", choices=ALGOS, default="ppo", help="whose datasets (default: ppo)")
    r.add_argument("--kinds", default=",".join(BASES), help="datasets (without the algorithm's prefix)")
    r.add_argument("--nice", type=int, default=10)
    r.add_argument("--results", type=Path, default=ROOT / "results")
    r.add_argument("--dry-run", action="store_true", help="list the runs and their commands, run nothing")
    r.set_defaults(func=cmd_run)
    for name in ("plan", "rate"):
        c = sub.add_parser(name, help="measure the rates here and write the full plan's cost in core-hours")
        run_options(c)
        _ppo_options(c)
        c.add_argument("--segment-length", type=int, default=100)
        c.add_argument("--expert-steps", type=int, default=1_000_000, help="PPO steps of each environment's run")
        c.add_argument("--checkpoint-freq", type=int, default=20_480)
        c.add_argument("--rollout-steps", type=int, default=100_000, help="as given to data")
        c.add_argument("--rate-ppo-steps", type=int, default=4096, help="PPO steps timed per environment")
        c.add_argument("--rate-steps", type=int, default=200, help="gradient steps timed per method")
        c.add_argument("--rate-policy-steps", type=int, default=2000, help="evaluation steps timed per environment")
        c.add_argument("--out", type=Path, default=None, help="default: <root>/plan_cost.json")
        c.add_argument("--measured", type=Path, default=None, help="take the rates of this earlier plan file")
        c.set_defaults(func=cmd_plan)
    t = sub.add_parser("report", help="the markdown table of normalised scores, paper numbers beside ours")
    t.add_argument("--results", type=Path, default=ROOT / "results")
    t.add_argument("--out", type=Path, default=None, help="also write the table here")
    t.set_defaults(func=cmd_report)
    args = p.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
