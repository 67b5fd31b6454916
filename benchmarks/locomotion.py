"""The CPL paper's locomotion experiment rebuilt offline: Hopper-v5 / Walker2d-v5, D4RL-recipe data of our own.

The paper (CPL, Hejna et al., ICLR 2024, appendix; data and human labels of Kim et al., ICLR 2023) trains on
D4RL's hopper / walker2d medium-expert (100 human queries) and medium-replay (500 queries). Neither D4RL nor the
human labels can be reached from here, so every ingredient is made again, in four resumable steps::

    python benchmarks/locomotion.py agents --env Hopper-v5 --medium-steps 100000 --expert-steps 1000000
    python benchmarks/locomotion.py data   --env Hopper-v5 --rollout-steps 100000
    python benchmarks/locomotion.py run    --env Hopper-v5 --methods cpl,piql,pt,sft --seeds 0,1,2 --steps 100000
    python benchmarks/locomotion.py report

- ``agents``: one SB3 SAC run; its checkpoint after ``--medium-steps`` is the "medium" policy (its replay
  buffer up to then is saved as medium-replay), the end of the run is the "expert". The returns of a uniformly
  random policy and of the expert (deterministic) are measured here: the normaliser of the report.
- ``data``: flat trajectories in D4RL's layout (``observations``, ``actions``, ``rewards``, ``terminals``,
  ``timeouts``, ``next_observations``): medium-expert = ``--rollout-steps`` of the medium policy + as many of the
  expert (stochastic actions, as D4RL's), medium-replay = the medium agent's replay buffer. Cut into
  non-overlapping windows of ``--segment-length`` steps inside episodes: a :class:`PreferenceDataset` with every
  segment (P-IQL's and PT's IQL read all their transitions) and ``--queries`` labelled pairs among them (default:
  the paper's 100 for medium-expert, 500 for medium-replay), labelled by the scripted ``return`` teacher
  (undiscounted segment return, hard labels, ties 0.5). CPL gets the paper's relabelling recipe
  (``sb3-cpl relabel``: a segment classifier fit on those queries labels ``--relabel-pairs`` pairs of windows of
  the whole data).
- ``run``: ``benchmarks/compare.py`` per method and seed (CPL on the relabelled data; P-IQL, PT, SFT on the
  queries), one JSON per run under ``--results``; an existing JSON is skipped.
- ``report``: normalised score ``100 * (R - R_random) / (R_expert - R_random)`` of each run's final return (the mean
  of its last 3 evaluations), mean and std over seeds, with the paper's numbers beside ours.

Everything writes atomically and skips what exists, so an interrupted step is resumed by running it again.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE / "results" / "locomotion"
ENVS = ("Hopper-v5", "Walker2d-v5")
KINDS = ("medium-expert", "medium-replay")
#: the paper's query counts (Kim et al.'s human labels): 100 for medium-expert, 500 for medium-replay
PAPER_QUERIES = {"medium-expert": 100, "medium-replay": 500}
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
PAPER_ORDER = (("Walker2d-v5", "medium-expert"), ("Walker2d-v5", "medium-replay"), ("Hopper-v5", "medium-expert"))
PAPER_ORDER += (("Hopper-v5", "medium-replay"),)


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


# ---------------------------------------------------------------------------------------------- agents
def episode_returns(env_id: str, policy: Any, n: int, seed: int, deterministic: bool = True) -> list[float]:
    """Undiscounted returns of ``n`` episodes (``policy`` None: uniformly random actions)."""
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
    """The filled part of an SB3 ``ReplayBuffer`` (one env) as flat trajectories (D4RL layout)."""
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
    atomic_write(str(path), lambda tmp: np.savez_compressed(tmp, **arrays), suffix=".npz")


def cmd_agents(args: argparse.Namespace) -> None:
    import torch as th
    from stable_baselines3 import SAC

    th.set_num_threads(1)
    for env_id in _envs(args.env):
        folder = args.root / "agents" / env_id
        folder.mkdir(parents=True, exist_ok=True)
        medium, expert, replay = folder / "medium.zip", folder / "expert.zip", folder / "medium-replay.npz"
        sac_kw = dict(learning_starts=min(args.learning_starts, args.medium_steps), seed=args.seed, verbose=0)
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
            import gymnasium as gym

            model = SAC.load(medium, env=gym.make(env_id))  # our own file, written above
            model.load_replay_buffer(folder / "buffer.pkl")
            model.learn(args.expert_steps - args.medium_steps, reset_num_timesteps=False)
            model.save(expert)
            print(f"{env_id}: expert agent after {args.expert_steps} SAC steps ({time.time() - start:.0f} s)", flush=True)
        returns_file = folder / "returns.json"
        if not returns_file.exists():
            n, s = args.eval_episodes, args.seed + 1000
            out = {
                "env_id": env_id,
                "episodes": n,
                "random": float(np.mean(episode_returns(env_id, None, n, s))),
                "medium": float(np.mean(episode_returns(env_id, SAC.load(medium), n, s))),
                "expert": float(np.mean(episode_returns(env_id, SAC.load(expert), n, s))),
                "medium_steps": args.medium_steps,
                "expert_steps": args.expert_steps,
            }
            _write_json(returns_file, out)
            print(f"{env_id}: returns {out}", flush=True)


# ------------------------------------------------------------------------------------------------ data
def rollouts(env_id: str, policy: Any, n_steps: int, seed: int) -> dict[str, np.ndarray]:
    """``n_steps`` transitions of ``policy`` (stochastic actions) in flat trajectories; the last episode is cut."""
    import gymnasium as gym

    env = gym.make(env_id)
    cols: dict[str, list[Any]] = {k: [] for k in ("observations", "actions", "rewards", "terminals", "timeouts")}
    nxt: list[np.ndarray] = []
    obs, _ = env.reset(seed=seed)
    episode = 0
    for t in range(n_steps):
        action = policy.predict(obs, deterministic=False)[0]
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


def segment_dataset(
    traj: dict[str, np.ndarray], env_id: str, kind: str, segment_length: int, n_queries: int, seed: int
) -> Any:
    """Every non-overlapping in-episode window as a segment, ``n_queries`` random pairs labelled by return."""
    import gymnasium as gym

    from sb3_cpl import PreferenceDataset
    from sb3_cpl.data.formats.trajectories import cut_windows, episode_ends, valid_window_starts
    from sb3_cpl.data.spaces import spaces_to_metadata

    ends = episode_ends(traj)
    first_step = np.concatenate([[0], np.flatnonzero(ends)[:-1] + 1]) if ends.any() else np.zeros(1, np.int64)
    episode_start = first_step[np.searchsorted(first_step, np.arange(ends.size), side="right") - 1]
    starts = valid_window_starts(traj, segment_length)
    starts = starts[(starts - episode_start[starts]) % segment_length == 0]
    if starts.size < 2:
        raise SystemExit(f"{env_id} {kind}: fewer than 2 windows of {segment_length} steps fit inside its episodes")
    seg = cut_windows(traj, starts, segment_length)
    score = seg["reward"].sum(axis=1).astype(np.float32)  # the scripted teacher: the segment's return
    rng = np.random.default_rng(seed)
    first = rng.integers(starts.size, size=n_queries)
    second = (first + rng.integers(1, starts.size, size=n_queries)) % starts.size
    pairs = np.stack([first, second], axis=1).astype(np.int64)
    label = (0.5 * (np.sign(score[second] - score[first]) + 1.0)).astype(np.float32)
    env = gym.make(env_id)
    metadata = {
        **spaces_to_metadata(env.observation_space, env.action_space),
        "env_id": env_id,
        "dataset": kind,
        "segment_length": segment_length,
        "teacher": {"name": "return", "discount": 1.0, "labels": "hard", "queries": int(n_queries)},
        "generator": "benchmarks/locomotion.py data (D4RL recipe, our own SAC agents)",
        "seed": seed,
    }
    # no per-segment score in the file: the methods see the labelled queries only (no dense rank mode)
    return PreferenceDataset(
        seg["obs"], seg["action"], pairs=pairs, label=label, reward=seg["reward"], next_obs=seg["next_obs"], metadata=metadata
    )


def data_paths(root: Path, env_id: str, kind: str, queries: int) -> dict[str, Path]:
    folder = root / "data" / env_id
    return {
        "flat": folder / f"{kind}.npz",
        "labels": folder / f"{kind}-q{queries}.npz",
        "relabel": folder / f"{kind}-q{queries}-relabel.npz",
    }


def _queries(args: argparse.Namespace, kind: str) -> int:
    return PAPER_QUERIES[kind] if args.queries is None else args.queries


def cmd_data(args: argparse.Namespace) -> None:
    from stable_baselines3 import SAC

    from sb3_cpl import PreferenceDataset
    from sb3_cpl.data.formats.trajectories import load_trajectories
    from sb3_cpl.data.relabel import fit_segment_classifier, relabel

    for env_id in _envs(args.env):
        agents = args.root / "agents" / env_id
        for kind in KINDS:
            q = _queries(args, kind)
            paths = data_paths(args.root, env_id, kind, q)
            if not paths["flat"].exists():
                if kind == "medium-replay":
                    traj = load_trajectories(str(agents / "medium-replay.npz"))[0]
                else:
                    medium, expert = SAC.load(agents / "medium.zip"), SAC.load(agents / "expert.zip")
                    n = args.rollout_steps
                    traj = concat(rollouts(env_id, medium, n, args.seed), rollouts(env_id, expert, n, args.seed + 10**6))
                _save_npz(paths["flat"], {k: np.asarray(v) for k, v in traj.items()})
                print(f"{env_id} {kind}: {len(traj['observations'])} transitions -> {paths['flat']}", flush=True)
            traj = load_trajectories(str(paths["flat"]))[0]
            if not paths["labels"].exists():
                data = segment_dataset(traj, env_id, kind, args.segment_length, q, args.seed)
                data.save(paths["labels"])
                print(f"{env_id} {kind}: {len(data)} segments, {q} labelled queries -> {paths['labels']}", flush=True)
            if not paths["relabel"].exists():
                labels = PreferenceDataset.load(paths["labels"])
                clf = fit_segment_classifier(labels, kind="logistic", seed=args.seed)
                meta = {k: labels.metadata[k] for k in ("env_id", "spaces", "space_specs") if k in labels.metadata}
                meta["dataset"] = kind
                relabelled = relabel(clf, traj, args.relabel_pairs, args.segment_length, seed=args.seed, metadata=meta)
                relabelled.save(paths["relabel"])
                print(
                    f"{env_id} {kind}: classifier held-out accuracy {clf.held_out_accuracy}, {args.relabel_pairs} "
                    f"relabelled pairs -> {paths['relabel']}",
                    flush=True,
                )


# ------------------------------------------------------------------------------------------------- run
def run_command(args: argparse.Namespace, env_id: str, kind: str, method: str, seed: int) -> tuple[list[str], Path]:
    paths = data_paths(args.root, env_id, kind, _queries(args, kind))
    out = args.results / f"{env_id}-{kind}" / f"{method}_s{seed}.json"
    data = paths["relabel"] if method == "cpl" else paths["labels"]
    cmd = [sys.executable, str(HERE / "compare.py"), "--data", str(data), "--algo", method, "--seed", str(seed)]
    cmd += ["--steps", str(args.steps), "--eval-freq", str(args.eval_freq), "--eval-episodes", str(args.eval_episodes)]
    cmd += ["--width", str(args.width), "--batch-size", str(args.batch_size), "--out", str(out)]
    if method in ("piql", "pt"):
        cmd += ["--iql-batch-size", str(args.iql_batch_size)]
    return cmd, out


def cmd_run(args: argparse.Namespace) -> None:
    methods = [m for m in args.methods.split(",") if m]
    unknown = set(methods) - set(METHODS)
    if unknown:
        raise SystemExit(f"--methods: unknown {sorted(unknown)}; known: {', '.join(METHODS)}")
    seeds = [int(s) for s in args.seeds.split(",") if s]
    kinds = [k for k in args.kinds.split(",") if k]
    jobs = [(e, k, m, s) for s in seeds for e in _envs(args.env) for k in kinds for m in methods]
    for env_id, kind, method, seed in jobs:
        cmd, out = run_command(args, env_id, kind, method, seed)
        if out.exists():
            print(f"[exists] {out}")
            continue
        print(f"[run] {env_id} {kind} {method} seed {seed}", flush=True)
        if args.dry_run:
            print("  " + " ".join(cmd))
            continue
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE.parent), os.environ.get("PYTHONPATH", "")]))
        subprocess.run(["nice", "-n", str(args.nice), *cmd], check=True, env=env)


# ---------------------------------------------------------------------------------------------- report
def final_return(result: dict[str, Any]) -> float:
    """Mean return of a run's last 3 evaluations."""
    returns = result["return"]
    if not returns:
        raise ValueError(f"{result.get('data')}: the run holds no evaluation")
    return float(np.mean(returns[-3:]))


def normalized(value: float, random: float, expert: float) -> float:
    """``100 * (R - R_random) / (R_expert - R_random)``."""
    if expert == random:
        raise ValueError(f"expert and random returns are equal ({expert}): no scale to normalise with")
    return 100.0 * (value - random) / (expert - random)


def collect(results: Path, root: Path) -> dict[tuple[str, str], dict[str, list[float]]]:
    """Normalised scores by (env, kind) and method, one per seed."""
    table: dict[tuple[str, str], dict[str, list[float]]] = {}
    for path in sorted(results.glob("*/*.json")):
        result = json.loads(path.read_text())
        env_id = result["env_id"]
        kind = path.parent.name[len(env_id) + 1 :]
        ref = json.loads((root / "agents" / env_id / "returns.json").read_text())
        score = normalized(final_return(result), ref["random"], ref["expert"])
        table.setdefault((env_id, kind), {}).setdefault(result["method"], []).append(score)
    return table


def report_markdown(table: dict[tuple[str, str], dict[str, list[float]]], root: Path) -> str:
    methods = [m for m in METHODS if any(m in row for row in table.values())]
    head = "| dataset | " + " | ".join(f"{LABELS[m]} (ours)" for m in methods)
    head += " | " + " | ".join(f"{LABELS[m]} (paper)" for m in PAPER) + " | best of ours |"
    lines = [head, "|" + "---|" * (2 + len(methods) + len(PAPER))]
    for key in sorted(table):
        env_id, kind = key
        row = table[key]
        cells = []
        for m in methods:
            v = row.get(m, [])
            cells.append(f"{np.mean(v):.1f} ± {np.std(v):.1f} (n={len(v)})" if v else "—")
        paper_i = PAPER_ORDER.index(key) if key in PAPER_ORDER else None
        paper = [f"{PAPER[m][paper_i]:.1f}" if paper_i is not None else "—" for m in PAPER]
        best = max(methods, key=lambda m: np.mean(row[m]) if row.get(m) else -np.inf)
        verdict = LABELS[best] + (" (CPL loses here)" if "cpl" in row and best != "cpl" else "")
        lines.append(f"| {env_id} {kind} | " + " | ".join(cells) + " | " + " | ".join(paper) + f" | {verdict} |")
    refs = []
    for env_id in sorted({k[0] for k in table}):
        ref = json.loads((root / "agents" / env_id / "returns.json").read_text())
        refs.append(
            f"{env_id}: random {ref['random']:.1f}, medium {ref['medium']:.1f}, expert {ref['expert']:.1f} "
            f"(SAC {ref['medium_steps']} / {ref['expert_steps']} steps, {ref['episodes']} episodes)"
        )
    note = (
        "\nNormalised score 100 * (R - R_random) / (R_expert - R_random) of the final return (mean of the last 3 "
        "evaluations), mean ± std over seeds, against our own random and expert returns: "
        + "; ".join(refs)
        + ". The paper's numbers (real human labels on D4RL, normalised by D4RL's reference returns) are for "
        "orientation only: the data, the labels (our scripted return teacher) and the normaliser differ."
    )
    return "\n".join(lines) + "\n" + note + "\n"


def cmd_report(args: argparse.Namespace) -> None:
    table = collect(args.results, args.root)
    if not table:
        raise SystemExit(f"no result under {args.results}")
    text = report_markdown(table, args.root)
    print(text)
    if args.out:
        from sb3_cpl.data.dataset import atomic_write

        atomic_write(str(args.out), lambda tmp: Path(tmp).write_text(text))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--root", type=Path, default=ROOT, help=f"agents/ and data/ go here (default: {ROOT})")
    sub = p.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("agents", help="train the SAC medium and expert checkpoints, measure random/expert returns")
    a.add_argument("--env", default=",".join(ENVS))
    a.add_argument("--medium-steps", type=int, default=100_000)
    a.add_argument("--expert-steps", type=int, default=1_000_000)
    a.add_argument("--learning-starts", type=int, default=10_000)
    a.add_argument("--eval-episodes", type=int, default=10)
    a.add_argument("--seed", type=int, default=0)
    a.set_defaults(func=cmd_agents)
    d = sub.add_parser("data", help="medium-expert / medium-replay trajectories, labelled queries, CPL's relabelling")
    d.add_argument("--env", default=",".join(ENVS))
    d.add_argument("--rollout-steps", type=int, default=100_000, help="transitions of each policy in medium-expert")
    d.add_argument("--segment-length", type=int, default=100, help="query length (PT's D4RL queries: 100)")
    d.add_argument("--queries", type=int, default=None, help="labelled pairs (default: 100 medium-expert, 500 replay)")
    d.add_argument("--relabel-pairs", type=int, default=10_000, help="pairs CPL's segment classifier labels")
    d.add_argument("--seed", type=int, default=0)
    d.set_defaults(func=cmd_data)
    r = sub.add_parser("run", help="compare.py per (env, dataset, method, seed); existing results are skipped")
    r.add_argument("--env", default=",".join(ENVS))
    r.add_argument("--kinds", default=",".join(KINDS))
    r.add_argument("--methods", default=",".join(METHODS))
    r.add_argument("--seeds", default="0,1,2")
    r.add_argument("--queries", type=int, default=None, help="as given to data (default: the paper's counts)")
    r.add_argument("--steps", type=int, default=100_000)
    r.add_argument("--eval-freq", type=int, default=10_000)
    r.add_argument("--eval-episodes", type=int, default=10)
    r.add_argument("--width", type=int, default=256)
    r.add_argument("--batch-size", type=int, default=32)
    r.add_argument("--iql-batch-size", type=int, default=256)
    r.add_argument("--nice", type=int, default=10)
    r.add_argument("--results", type=Path, default=ROOT / "results")
    r.add_argument("--dry-run", action="store_true", help="list the runs and their commands, run nothing")
    r.set_defaults(func=cmd_run)
    t = sub.add_parser("report", help="the markdown table of normalised scores, paper numbers beside ours")
    t.add_argument("--results", type=Path, default=ROOT / "results")
    t.add_argument("--out", type=Path, default=None, help="also write the table here")
    t.set_defaults(func=cmd_report)
    args = p.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
