"""``sb3-cpl``: the package's command line (``sb3-cpl <command> --help`` documents each command)."""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
from collections import Counter
from collections.abc import Sequence
from typing import Any


def _integer(low: int, high: int | None = None) -> Any:
    """An argparse type: a whole number in [low, high] (argparse names the option in its error).

    :param low: the smallest value allowed
    :param high: the largest value allowed (None: no limit)
    """

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < low or (high is not None and value > high):
            where = f">= {low}" if high is None else f"in [{low}, {high}]"
            raise argparse.ArgumentTypeError(f"expected a whole number {where}, got {value}")
        return value

    parse.__name__ = "integer"
    return parse


def _real(low: float, high: float | None = None, low_open: bool = False, high_open: bool = False) -> Any:
    """An argparse type: a finite number between ``low`` and ``high`` (argparse names the option in its error).

    :param low: the lower bound
    :param high: the upper bound (None: no limit)
    :param low_open: ``low`` itself is refused
    :param high_open: ``high`` itself is refused
    """

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        ok = math.isfinite(value) and (value > low if low_open else value >= low)
        if high is not None:
            ok = ok and (value < high if high_open else value <= high)
        if not ok:
            lo = f"{'(' if low_open else '['}{low}"
            hi = "inf)" if high is None else f"{high}{')' if high_open else ']'}"
            raise argparse.ArgumentTypeError(f"expected a finite number in {lo}, {hi}, got {text!r}")
        return value

    parse.__name__ = "number"
    return parse


def _floats(text: str) -> tuple[float, float]:
    parts = [float(x) for x in text.split(",")]
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected two comma-separated numbers LOW,HIGH, got {text!r}")
    return parts[0], parts[1]


def _json_object(text: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r} ({err})") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object {{...}}, got {type(value).__name__}: {text!r}")
    return value


def _in_flags(message: str, flags: dict[str, str]) -> str:
    """Write the Python parameter names of a library error as the command's flags (``n_episodes`` -> ``--episodes``).

    Names with an underscore are replaced wherever they stand as a word; plain names (``gamma``) only where they
    begin a sentence about themselves (``gamma must ...``), so that ordinary words are left alone.
    """
    for name, flag in flags.items():
        if "_" in name:
            pattern = rf"(?<![\w\-'\[]){re.escape(name)}\b"
        else:
            pattern = rf"(?<![\w\-'\[]){re.escape(name)}(?= (?:must\b|needs\b|and\b|[<>=]))"
        message = re.sub(pattern, flag, message)
    return message


#: ``sb3-cpl collect``: CollectConfig's fields and the flags that set them.
_COLLECT_FLAGS = {
    "n_segments": "--segments",
    "n_episodes": "--episodes",
    "n_pairs": "--pairs",
    "segment_length": "--segment-length",
    "episode_length": "--episode-length",
    "bootstrap_tail": "--bootstrap-tail",
    "mistake_rate": "--mistake-rate",
    "tie_tolerance": "--tie-tolerance",
    "action_noise": "--action-noise",
    "behaviour_params": "--behaviour-params",
    "goal_mode": "--goal-mode",
    "seed": "--seed",
    "gamma": "--gamma",
    "horizon": "--horizon",
    "temperature": "--temperature",
    "workers": "--workers",
}

#: ``sb3-cpl relabel``: the fit's and the sampling's parameters and their flags.
_RELABEL_FLAGS = {
    "n_pairs": "--pairs",
    "val_fraction": "--val-fraction",
    "segment_length": "--segment-length",
    "interactions": "--interactions",
    "kind": "--kind",
}


def _add_collect_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "collect",
        help="generate a Meta-World preference dataset (.npz)",
        description="Roll out a behaviour policy in parallel seeded workers, cut segments, score them with a "
        "teacher (regret: sum of optimal advantages with V* from the scripted expert; return: discounted sum "
        "of rewards), label pairs, and write a validated PreferenceDataset atomically. Presets: dense = 2,500 "
        "scored segments from 500 episodes (CPL's rank mode samples pairs from the scores); sparse = 20,000 "
        "segments in 10,000 labelled pairs from 2,000 episodes. Long runs resume: the finished episodes are kept in "
        "<out>.partial until the file is written. Labels: 1 = the second segment of a pair wins.",
    )
    p.add_argument("--env", required=True, help="task id, e.g. drawer-open-v3 (the paper's drawer-open-v2 builds the v3 task)")
    p.add_argument(
        "--preset",
        default="dense",
        help=(
            "dense, sparse, mixed (dense data from a good and a poor behaviour), hard (a good behaviour and one "
            "with a systematic error, which BC on all the data cannot average out) or hard-sparse (hard's "
            "behaviours at sparse's sizes) (default: dense)"
        ),
    )
    p.add_argument("--teacher", default="regret", help="regret or return (default: regret)")
    p.add_argument("--seed", type=int, default=0, help="seed of everything; the same seed gives the same arrays (default: 0)")
    p.add_argument("--out", required=True, help="output .npz file, written atomically (required)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: the number of cores)")
    p.add_argument(
        "--ray-address",
        default=None,
        help="run the episodes on a Ray cluster (auto, ray://HEAD:10001, local; pip install 'sb3_cpl[ray]'): same data",
    )
    p.add_argument(
        "--no-checkpoint",
        action="store_true",
        help="do not keep finished episodes in <out>.partial (by default a stopped run resumes from them)",
    )
    p.add_argument("--segments", type=int, default=None, help="number of segments (default: the preset's)")
    p.add_argument("--episodes", type=int, default=None, help="number of behaviour episodes (default: the preset's)")
    p.add_argument(
        "--pairs", type=int, default=None, help="number of labelled pairs, 0 for scores only (default: the preset's)"
    )
    p.add_argument("--segment-length", type=int, default=64, help="steps per segment (default: 64)")
    p.add_argument("--episode-length", type=int, default=None, help="steps per episode (default: 250 for Meta-World)")
    p.add_argument(
        "--reward", default=None, help="Meta-World reward: dense (reward / 10) or sparse (success only); default dense"
    )
    p.add_argument("--no-hand-randomization", action="store_true", help="start each episode at the default hand position")
    p.add_argument("--goal-mode", default=None, help="Meta-World goals: mt1 (50 MT1 train goals, default), uniform or fixed")
    p.add_argument(
        "--behaviour",
        default=None,
        help="perturbed-expert, perturbed-expert-mix, expert or random (default: the preset's, perturbed-expert)",
    )
    p.add_argument(
        "--strength",
        type=_floats,
        default=None,
        help="perturbed-expert: LOW,HIGH range of the per-episode offset (metres) of the object/goal positions the "
        "expert sees (default: calibrated per task)",
    )
    p.add_argument(
        "--action-noise", type=_real(0), default=None, help="std of the Gaussian action noise (perturbed-expert: 0.3)"
    )
    p.add_argument(
        "--behaviour-params",
        type=_json_object,
        default=None,
        help="the behaviour's keyword arguments as a JSON object, over the preset's (--strength and --action-noise "
        "over these), e.g. for perturbed-expert-mix: "
        '\'{"components": [{"strength": [0, 0.05], "action_noise": 0.1}, {"strength": [0.1, 0.2], "action_noise": 0.1}]}\'',
    )
    p.add_argument("--gamma", type=float, default=0.99, help="discount of the teachers (default: 0.99)")
    p.add_argument("--horizon", type=int, default=100, help="regret: expert rollout length for V* (default: 100)")
    p.add_argument(
        "--bootstrap-tail",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="regret: extend V* beyond the horizon by the last reward (default: the preset's; on, except for hard and mixed)",
    )
    p.add_argument(
        "--temperature", type=float, default=0.0, help="Bradley-Terry label temperature, 0 for hard labels (default: 0)"
    )
    p.add_argument("--mistake-rate", type=float, default=0.0, help="probability of flipping a label (default: 0)")
    p.add_argument(
        "--tie-tolerance", type=float, default=0.0, help="score differences up to this are ties, label 0.5 (default: 0)"
    )
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=_collect)


def _collect(args: argparse.Namespace) -> int:
    from sb3_cpl.data.generate.collect import collect, format_summary
    from sb3_cpl.data.generate.config import CollectConfig

    env_kwargs: dict = {}
    if args.reward is not None:
        env_kwargs["reward"] = args.reward
    if args.no_hand_randomization:
        env_kwargs["random_hand_init"] = False
    if args.goal_mode is not None:
        env_kwargs["goal_mode"] = args.goal_mode
    behaviour_params: dict = dict(args.behaviour_params or {})
    if args.strength is not None:
        behaviour_params["strength"] = args.strength
    if args.action_noise is not None:
        behaviour_params["action_noise"] = args.action_noise
    try:
        config = CollectConfig.from_preset(
            args.env,
            args.preset,
            teacher=args.teacher,
            seed=args.seed,
            n_segments=args.segments,
            n_pairs=args.pairs,
            n_episodes=args.episodes,
            segment_length=args.segment_length,
            episode_length=args.episode_length,
            env_kwargs=env_kwargs,
            behaviour=args.behaviour,
            behaviour_params=behaviour_params,
            gamma=args.gamma,
            horizon=args.horizon,
            bootstrap_tail=args.bootstrap_tail,  # None: the preset's (hard, mixed: off)
            temperature=args.temperature,
            mistake_rate=args.mistake_rate,
            tie_tolerance=args.tie_tolerance,
        )
        data = collect(
            config,
            workers=args.workers,
            progress=not args.no_progress,
            out=args.out,
            ray_address=args.ray_address,
            checkpoint=False if args.no_checkpoint else None,
        )
    except (ValueError, TypeError) as e:
        print(f"sb3-cpl collect: error: {_in_flags(str(e), _COLLECT_FLAGS)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"sb3-cpl collect: interrupted; nothing was written to {args.out}", file=sys.stderr)
        return 130
    print(format_summary(data))
    print(f"written: {args.out}")
    return 0


def _add_behaviour_logp_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "estimate-behaviour-logp",
        help="add an estimated behaviour_log_prob (PPL) to a dataset recorded without it (.npz)",
        description="Fit a Gaussian behaviour-cloning model (state-dependent mean and log-std, clipped-Gaussian "
        "likelihood at the action bounds) to every (obs, action) step of the dataset and write the dataset with "
        "behaviour_log_prob = the fitted model's log-likelihood of each stored action. One model for all segments: "
        "a mix of behaviours gets the mixture's log-probabilities (see sb3_cpl.data.behaviour_logp.estimate).",
    )
    p.add_argument("--data", required=True, help="the PreferenceDataset .npz (required)")
    p.add_argument("--out", required=True, help="the .npz to write (required)")
    p.add_argument("--steps", type=int, default=2000, help="gradient steps of the fit (default: 2000)")
    p.add_argument("--seed", type=int, default=0, help="seed (default: 0)")
    p.add_argument("--force", action="store_true", help="replace a behaviour_log_prob the dataset already has")
    p.add_argument(
        "--from-behaviour",
        action="store_true",
        help="no estimate: rebuild the exact values from the metadata of a file written by an older `sb3-cpl collect` "
        "(named behaviours with known noise; sb3_cpl.data.generate.upgrade)",
    )
    p.set_defaults(func=_estimate_behaviour_logp)


def _estimate_behaviour_logp(args: argparse.Namespace) -> int:
    from sb3_cpl.data.behaviour_logp import estimate
    from sb3_cpl.data.dataset import DatasetError, PreferenceDataset

    try:
        data = PreferenceDataset.load(args.data)
        if data.behaviour_log_prob is not None and not args.force:
            raise DatasetError(f"{args.data}: field 'behaviour_log_prob' is already there (pass --force to replace it)")
        if args.from_behaviour:
            from sb3_cpl.data.generate.upgrade import upgrade

            data = upgrade(data)
        else:
            data = estimate(data, steps=args.steps, seed=args.seed, verbose=1)
    except (DatasetError, ValueError) as e:
        print(f"sb3-cpl estimate-behaviour-logp: error: {e}", file=sys.stderr)
        return 2
    print(f"written: {data.save(args.out)}")
    return 0


def _add_relabel_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "relabel",
        help="label many segment pairs of an unlabeled dataset from a few labels (.npz)",
        description="Fit a segment-level Bradley-Terry classifier (logistic regression, or a small MLP, over the "
        "sum of each segment's obs/action features) on the labelled pairs, print its held-out accuracy, sample "
        "segment pairs from the unlabeled data (a segment .npz, flat trajectories .npz/.hdf5 with observations, "
        "actions and optional terminals/timeouts, or a local Minari dataset), label them and write a "
        "PreferenceDataset atomically.",
    )
    p.add_argument("--labels", required=True, help="the labelled PreferenceDataset .npz (few pairs) (required)")
    p.add_argument(
        "--unlabeled",
        required=True,
        help="segments .npz, flat trajectories .npz/.hdf5, or a local Minari dataset: minari:<dataset-id> (looked up "
        "under $MINARI_DATASETS_PATH, else ~/.minari/datasets) or the dataset's folder (required)",
    )
    p.add_argument("--pairs", type=int, required=True, help="number of pairs to label (required)")
    p.add_argument("--out", required=True, help="output .npz, written atomically (required)")
    p.add_argument("--kind", default="logistic", choices=["logistic", "mlp"], help="classifier (default: logistic)")
    p.add_argument(
        "--interactions",
        default="obs-action",
        choices=["none", "obs-action", "quadratic"],
        help="products added to the per-step features: none, obs x action, or every degree-2 product (default: obs-action)",
    )
    p.add_argument("--soft", action="store_true", help="soft labels P(second wins) instead of hard 0/1")
    p.add_argument(
        "--segment-length", type=int, default=None, help="window length for flat trajectories (default: the labels')"
    )
    p.add_argument("--val-fraction", type=float, default=0.2, help="fraction of labelled pairs held out (default: 0.2)")
    p.add_argument("--seed", type=int, default=0, help="seed of the fit and of the sampling (default: 0)")
    p.add_argument("--force", action="store_true", help="replace an existing --out that holds labels")
    p.set_defaults(func=_relabel)


def _check_relabel_out(args: argparse.Namespace) -> None:
    """Refuse, before any fit, an output that would replace the hand labels or an existing labelled file."""
    import os
    from pathlib import Path

    from sb3_cpl.data.dataset import npz_fields

    out = Path(args.out if str(args.out).endswith(".npz") else f"{args.out}.npz")
    if args.pairs < 1:
        raise ValueError(f"--pairs must be >= 1, got {args.pairs}")
    if out.is_dir() or Path(args.out).is_dir():
        raise ValueError(f"--out {args.out}: is a directory; give a file name (.npz)")
    labels = Path(args.labels)
    if labels.exists() and out.exists() and os.path.samefile(out, labels):
        raise ValueError(f"--out {args.out} is the --labels file: it would replace the hand labels; write elsewhere")
    if out.exists() and not args.force:
        try:
            labelled = "pairs" in npz_fields(out, "output")
        except ValueError:
            labelled = False
        if labelled:
            raise ValueError(f"--out {args.out} exists and holds labels; pass --force to replace it")
    if out.parent.is_dir() and not os.access(out.parent, os.W_OK):
        raise ValueError(f"--out {args.out}: the folder {out.parent} is not writable")
    unlabeled = str(args.unlabeled)
    if not unlabeled.startswith("minari:") and not os.path.exists(unlabeled):
        raise FileNotFoundError(f"--unlabeled {unlabeled}: no such file or folder")


def _relabel(args: argparse.Namespace) -> int:
    from sb3_cpl.data.dataset import PreferenceDataset
    from sb3_cpl.data.relabel import fit_segment_classifier, load_unlabeled, relabel

    try:
        _check_relabel_out(args)
        labels = PreferenceDataset.load(args.labels)
        unlabeled = load_unlabeled(args.unlabeled)  # a bad file fails now, not after the fit
        interactions: bool | str = {"none": False, "obs-action": True}.get(args.interactions, args.interactions)
        clf = fit_segment_classifier(
            labels, kind=args.kind, val_fraction=args.val_fraction, seed=args.seed, interactions=interactions
        )
        acc = clf.held_out_accuracy
        shown = "n/a (no hold-out)" if acc is None else f"{acc:.3f}"
        print(f"classifier: {args.kind}, {labels.num_pairs} labelled pairs, held-out accuracy {shown}")
        seg_len = args.segment_length
        if seg_len is None and not isinstance(unlabeled, PreferenceDataset):
            seg_len = labels.segment_length
        meta = {k: labels.metadata[k] for k in ("env_id",) if k in labels.metadata}
        data = relabel(clf, unlabeled, args.pairs, seg_len, hard=not args.soft, seed=args.seed, metadata=meta)
        data.save(args.out)
    except (ValueError, TypeError, ImportError, FileNotFoundError) as e:
        print(f"sb3-cpl relabel: error: {_in_flags(str(e), _RELABEL_FLAGS)}", file=sys.stderr)
        return 2
    print(data)
    print(f"written: {args.out}")
    return 0


def _add_plot_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plot",
        help="plot the evaluation curves of zoo runs as a PNG (needs sb3_cpl[plots])",
        description="Read logs/<algo>/<env>_<id>/evaluations.npz of every run and draw the mean over runs "
        "(shaded: standard error) of the per-evaluation success rate, return or episode length; writes a PNG. "
        "rl-zoo3's python -m rl_zoo3.plots.all_plots shows the same data in a window.",
    )
    p.add_argument("-f", "--log-folder", default="logs", help="rl-zoo3's log folder (default: logs)")
    p.add_argument("-a", "--algo", nargs="+", required=True, help="algorithms, e.g. cpl sft (required)")
    p.add_argument("-e", "--env", nargs="+", required=True, help="env ids, e.g. PointGoal-v0 (required)")
    p.add_argument("-k", "--key", default="successes", help="successes, results (returns) or ep_lengths (default: successes)")
    p.add_argument("-o", "--out", required=True, help="the PNG file to write (required)")
    p.add_argument("--title", default=None, help="figure title (default: the env ids)")
    p.set_defaults(func=_plot)


def _plot(args: argparse.Namespace) -> int:
    from sb3_cpl.zoo.plot import evaluation_curves, plot_evaluations

    try:
        path = plot_evaluations(args.log_folder, args.algo, args.env, args.out, args.key, args.title)
        curves = evaluation_curves(args.log_folder, args.algo, args.env, args.key)
    except (ValueError, ImportError) as e:
        print(f"sb3-cpl plot: error: {e}", file=sys.stderr)
        return 2
    for label, (steps, mean, _, runs) in curves.items():
        print(f"{label}: {runs} run(s), {len(steps)} evaluations, last {mean[-1]:.2f} at step {int(steps[-1])}")
    print(f"written: {path}")
    return 0


def _add_push_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "push",
        help="share a zoo run on the Hugging Face Hub (model, config, results, model card)",
        description="Write the repository folder of a run (<algo>-<env>.zip, config.yml, args.yml, env_kwargs.yml, "
        "evaluations.npz, results.json, README.md with the model card) and upload it to <orga>/<algo>-<env> with "
        "huggingface_hub (huggingface-cli login first). --no-upload stops after writing the folder.",
    )
    p.add_argument("--algo", required=True, help="algorithm, e.g. cpl (required)")
    p.add_argument("--env", required=True, help="env id (required)")
    p.add_argument("-f", "--folder", default="logs", help="rl-zoo3's log folder (default: logs)")
    p.add_argument("--exp-id", type=_integer(0), default=0, help="run id (default: 0, the latest)")
    p.add_argument("-orga", "--organization", required=True, help="Hub user or organisation (required)")
    p.add_argument("-name", "--repo-name", default=None, help="repository name (default: <algo>-<env>)")
    p.add_argument("--local-dir", default=None, help="where to write the folder (default: hub/<algo>-<env>)")
    p.add_argument("--no-upload", action="store_true", help="write the folder only")
    p.add_argument("--private", action="store_true", help="create a private repository")
    p.set_defaults(func=_push)


def _push(args: argparse.Namespace) -> int:
    from sb3_cpl.zoo import hub

    local = args.local_dir or f"hub/{args.algo}-{args.env}"
    try:
        folder = hub.write_repo_folder(
            args.folder, args.algo, args.env, local, args.organization, args.exp_id, repo_name=args.repo_name
        )
        print(f"written: {folder}/ ({', '.join(sorted(p.name for p in folder.iterdir()))})")
        if not args.no_upload:
            url = hub.push(folder, hub.repo_id(args.organization, args.algo, args.env, args.repo_name), private=args.private)
            print(f"uploaded: {url}")
    except (ValueError, ImportError, FileNotFoundError, KeyError) as e:
        print(f"sb3-cpl push: error: {e}", file=sys.stderr)
        return 2
    return 0


def _add_iterate_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "iterate",
        help="iterative CPL: rounds of collect with the policy, ask, label, train (a resumable run folder)",
        description="Each round rolls out the current policy (round 0: the env's default behaviour) with "
        "exploration noise in parallel seeded workers, cuts segments, chooses --queries pairs among the new and "
        "old segments (random, or where an ensemble of reward models disagrees most), labels them (a synthetic "
        "teacher, or people through a label store), trains CPL on all labels so far and evaluates it. --out holds "
        "one folder per round, history.json and policy.zip (the latest policy, CPL.load); rerunning the same "
        "command resumes after the last finished round.",
    )
    p.add_argument("--env", required=True, help="env id: PointGoal-v0 (the toy) or a Meta-World task (required)")
    p.add_argument(
        "--teacher", default="return", help="return, regret (Meta-World) or human (needs --store) (default: return)"
    )
    p.add_argument("--rounds", type=int, default=4, help="total number of rounds (default: 4)")
    p.add_argument("--queries", type=_integer(1), default=50, help="pairs asked per round (default: 50)")
    p.add_argument("--seed", type=_integer(0), default=0, help="seed of everything (default: 0)")
    p.add_argument("--out", required=True, help="the run folder; an existing one is resumed (required)")
    p.add_argument("--query", default="random", choices=["random", "disagreement"], help="query selection (default: random)")
    p.add_argument(
        "--candidates",
        default="new",
        choices=["new", "pool"],
        help="query pairs: new = one segment of the current round and one from any round; pool = any two (default: new)",
    )
    p.add_argument(
        "--ensemble",
        default="reward",
        choices=["reward", "cpl"],
        help="disagreement of an ensemble of reward models or of CPL policies (their advantages) (default: reward)",
    )
    p.add_argument(
        "--relabel",
        action="store_true",
        help="cpl learner: before each round's training, a segment classifier fitted on the labels so far relabels "
        "random pairs of all the round's segments, keeping the confident ones (CPL(relabel=...))",
    )
    p.add_argument(
        "--relabel-confidence",
        type=_real(0.5, 1.0, high_open=True),
        default=None,
        help="with --relabel: the classifier's confidence a relabelled pair needs (default: 0.6)",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument("--warm-start", dest="warm_start", action="store_true", default=False, help="train on from the last policy")
    g.add_argument("--from-scratch", dest="warm_start", action="store_false", help="train a new policy each round (default)")
    p.add_argument("--store", default=None, help="human teacher: the label store, a path (SQLite) or a SQLAlchemy URL")
    p.add_argument("--serve", action="store_true", help="human teacher: serve the labeling page and print its address")
    p.add_argument("--host", default=None, help="human teacher: the page's host (default: 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="human teacher: the page's port (default: any free one)")
    p.add_argument(
        "--token-file",
        default=None,
        help="human teacher with --serve: a file holding the page's token (default: $SB3_CPL_LABEL_TOKEN if set; "
        "a --host other than loopback needs one)",
    )
    p.add_argument(
        "--timeout", type=_real(0, low_open=True), default=None, help="human teacher: stop waiting after this many seconds"
    )
    p.add_argument("--poll-interval", type=float, default=None, help="human teacher: seconds between checks (default: 2)")
    p.add_argument("--batch-prefix", default=None, help="human teacher: prefix of the store's batch names round-<k>")
    p.add_argument(
        "--learner",
        default="cpl",
        choices=["cpl", "ppo_rlhf"],
        help="cpl (iterative CPL) or ppo_rlhf (the online RLHF loop: reward model refit on all labels + PPO with a "
        "KL penalty to a BC reference, continued each round) (default: cpl)",
    )
    p.add_argument("--ppo-steps", type=int, default=None, help="ppo_rlhf: PPO's online transitions per round (default: 20000)")
    p.add_argument("--n-envs", type=int, default=None, help="ppo_rlhf: PPO's environments (default: 4)")
    p.add_argument("--beta-kl", type=_real(0), default=None, help="ppo_rlhf: KL coefficient to the BC reference (default: 2)")
    p.add_argument(
        "--steps", type=_integer(1), default=2000, help="CPL (ppo_rlhf: reward-model) gradient steps per round (default: 2000)"
    )
    p.add_argument(
        "--episodes", type=_integer(1), default=None, help="rollout episodes per round (default: 100 toy, 50 Meta-World)"
    )
    p.add_argument("--segments-per-episode", type=_integer(1), default=2, help="segments cut from each episode (default: 2)")
    p.add_argument(
        "--segment-length", type=_integer(1), default=None, help="steps per segment (default: 10 toy, 64 Meta-World)"
    )
    p.add_argument("--episode-length", type=_integer(1), default=None, help="steps per episode (default: collect's)")
    p.add_argument("--action-noise", type=_real(0), default=0.3, help="std of the exploration noise (default: 0.3)")
    p.add_argument(
        "--eval-episodes", type=_integer(1), default=None, help="evaluation episodes per round (default: 100 toy, 25)"
    )
    p.add_argument(
        "--temperature", type=_real(0), default=0.0, help="Bradley-Terry temperature of synthetic labels (default: 0)"
    )
    p.add_argument(
        "--mistake-rate", type=_real(0, 1), default=0.0, help="probability of a flipped synthetic label (default: 0)"
    )
    p.add_argument("--tie-tolerance", type=_real(0), default=0.0, help="score differences counted as ties (default: 0)")
    p.add_argument("--workers", type=_integer(1), default=None, help="rollout worker processes (default: the number of cores)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    p.set_defaults(func=_iterate)


def _iterate(args: argparse.Namespace) -> int:
    from sb3_cpl.loop import IterativeCPL, IterativeRLHF

    def error(msg: str) -> int:
        print(f"sb3-cpl iterate: error: {msg}", file=sys.stderr)
        return 2

    # checked before the run folder is made: a refused command must not pin a config.json that blocks the rerun
    if args.rounds < 1:
        return error(f"--rounds must be >= 1, got {args.rounds}")
    human = {"--store": args.store, "--serve": args.serve, "--timeout": args.timeout, "--host": args.host}
    human |= {"--port": args.port, "--poll-interval": args.poll_interval, "--batch-prefix": args.batch_prefix}
    human |= {"--token-file": args.token_file}
    ppo = {"--ppo-steps": args.ppo_steps, "--n-envs": args.n_envs, "--beta-kl": args.beta_kl}
    if args.teacher != "human" and (given := [flag for flag, on in human.items() if on not in (None, False)]):
        return error(f"{', '.join(given)} apply to --teacher human only")
    if args.learner != "ppo_rlhf" and (given := [flag for flag, on in ppo.items() if on is not None]):
        return error(f"{', '.join(given)} apply to --learner ppo_rlhf only")
    if args.port is not None and not 0 <= args.port <= 65535:
        return error(f"--port must lie in 0..65535 (0: any free one), got {args.port}")
    if args.token_file is not None and not args.serve:
        return error("--token-file applies with --serve only (the page it serves needs the token)")
    token = None
    if args.serve:
        try:
            token = _label_token(None, args.token_file)
        except (ValueError, ImportError) as e:
            return error(str(e))
    if args.poll_interval is not None and not args.poll_interval > 0:
        return error(f"--poll-interval must be > 0 seconds, got {args.poll_interval}")
    for flag, value in (("--ppo-steps", args.ppo_steps), ("--n-envs", args.n_envs)):
        if value is not None and value < 1:
            return error(f"{flag} must be >= 1, got {value}")
    learner: dict[str, Any] = {"warm_start": args.warm_start}
    if args.relabel_confidence is not None and not args.relabel:
        return error("--relabel-confidence applies with --relabel only")
    if args.relabel:
        relabel: dict[str, Any] = {"seed": args.seed}
        if args.relabel_confidence is not None:
            relabel["min_confidence"] = args.relabel_confidence
        learner["cpl_kwargs"] = {"relabel": relabel}
    loop_class: type[IterativeCPL] = IterativeCPL
    if args.learner == "ppo_rlhf":
        for flag, given in (("--warm-start", args.warm_start), ("--relabel", args.relabel)):
            if given:
                return error(f"{flag} applies to --learner cpl only")
        loop_class = IterativeRLHF
        learner = {"ppo_steps": args.ppo_steps, "n_envs": args.n_envs, "beta_kl": args.beta_kl}
    learner |= {"host": args.host, "port": args.port, "poll_interval": args.poll_interval, "batch_prefix": args.batch_prefix}
    learner |= {"token": token}
    learner = {key: value for key, value in learner.items() if value is not None}  # the others: the loop's defaults
    try:
        loop = loop_class(
            args.env,
            args.out,
            teacher=args.teacher,
            queries=args.queries,
            seed=args.seed,
            query=args.query,
            candidates=args.candidates,
            ensemble=args.ensemble,
            workers=args.workers,
            store=args.store,
            serve=args.serve,
            timeout=args.timeout,
            progress=not args.no_progress,
            steps=args.steps,
            episodes=args.episodes,
            segments_per_episode=args.segments_per_episode,
            segment_length=args.segment_length,
            episode_length=args.episode_length,
            action_noise=args.action_noise,
            eval_episodes=args.eval_episodes,
            temperature=args.temperature,
            mistake_rate=args.mistake_rate,
            tie_tolerance=args.tie_tolerance,
            **learner,
        )
        loop.run(args.rounds)
    except (ValueError, TypeError, ImportError, FileNotFoundError, TimeoutError) as e:
        print(f"sb3-cpl iterate: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"sb3-cpl iterate: interrupted; the finished rounds are kept in {args.out} (the same command resumes)",
            file=sys.stderr,
        )
        return 130
    print(f"written: {args.out}/history.json, {args.out}/policy.zip")
    return 0


ZOO_COMMANDS = {
    "train": "train an algorithm: rl-zoo3's train.py with sb3_cpl's algorithms (sb3-cpl train --help)",
    "enjoy": "evaluate or render a saved policy: rl-zoo3's enjoy.py (sb3-cpl enjoy --help)",
    "record": "record an mp4 of a saved policy: rl-zoo3's record_video (sb3-cpl record --help)",
    "load-from-hub": "download a shared model into a zoo log folder: rl-zoo3's load_from_hub (--help)",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sb3-cpl", description="Contrastive Preference Learning for Stable-Baselines3")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, text in ZOO_COMMANDS.items():  # parsed by rl-zoo3 itself, see main()
        sub.add_parser(name, help=text, add_help=False)
    _add_collect_parser(sub)
    _add_relabel_parser(sub)
    _add_behaviour_logp_parser(sub)
    _add_plot_parser(sub)
    _add_push_parser(sub)
    _add_iterate_parser(sub)
    _add_label_parser(sub)
    return parser


def _add_label_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "label",
        help="label preferences in a browser: serve the page, export the labels",
        description="People compare two clips of segments side by side and say which is better; labels are kept in "
        "a store (an SQLite file, or a SQLAlchemy URL such as postgresql://user@host/db for a team).",
    )
    lsub = p.add_subparsers(dest="label_command", required=True)
    s = lsub.add_parser(
        "serve",
        help="serve the labeling page (http://127.0.0.1:8000/)",
        description="Serve the labeling page and its JSON API (GET /api/next, POST /api/label, GET /api/progress). "
        "Keys: ArrowLeft = left better, ArrowRight = right better, ArrowDown = equal, s = skip, u = undo. With --data "
        "and no queries for that file in the store, random pairs of its segments (or --pairs-from) are added.",
    )
    s.add_argument("--store", required=True, help="SQLite file (created when missing) or SQLAlchemy URL (required)")
    s.add_argument("--data", action="append", default=[], help="segments .npz to label (repeatable)")
    s.add_argument("--host", default="127.0.0.1", help="bind address (default: 127.0.0.1; others need a token)")
    s.add_argument("--port", type=int, default=8000, help="TCP port (default: 8000; 0 picks a free one)")
    s.add_argument(
        "--token",
        default=None,
        help="secret every request must carry (Bearer header or ?token= once); --token-file or $SB3_CPL_LABEL_TOKEN "
        "keep it out of the process list",
    )
    s.add_argument("--token-file", default=None, help="a file holding the token (its first line)")
    s.add_argument("--batch", default=None, help="serve and add queries of this batch only (default: all)")
    s.add_argument("--pairs", type=_integer(1), default=None, help="random pairs per data file (default: #segments, <= 1000)")
    s.add_argument("--pairs-from", default=None, help=".npy/.npz of (M, 2) pairs, or a dataset whose pairs to ask")
    s.add_argument("--overlap", type=_integer(1), default=None, help="labels per query from different labelers (default: 1)")
    s.add_argument("--query", default="random", choices=["random", "disagreement"], help="query order (default: random)")
    s.add_argument(
        "--refit-every", type=_integer(1), default=20, help="disagreement: refit after this many labels (default: 20)"
    )
    s.add_argument("--ahead", type=_integer(0), default=3, help="pairs rendered ahead of the labeler (default: 3)")
    s.add_argument("--clip-size", type=_integer(16, 4096), default=128, help="clip width and height in pixels (default: 128)")
    s.add_argument("--fps", type=_integer(1, 240), default=15, help="clip frames per second (default: 15)")
    s.add_argument("--frame-step", type=_integer(1), default=2, help="replayed clips show every N-th step (default: 2)")
    s.add_argument("--seed", type=_integer(0), default=0, help="seed of the random pairs (default: 0)")
    s.add_argument(
        "--instructions", default=None, metavar="FILE", help="a Markdown file of task instructions shown above the clips"
    )
    s.set_defaults(func=_label_serve)
    e = lsub.add_parser(
        "export",
        help="write the labels as a PreferenceDataset (.npz)",
        description="right (second segment) preferred -> label 1.0, left -> 0.0, equal -> 0.5, skips dropped; several "
        "labels of one query are combined by --combine (the metadata reports agreement). The data file's teacher "
        "score is dropped. --raw also writes every label as given (labeler, choice, time, response time) as CSV.",
    )
    e.add_argument("--store", required=True, help="the label store (required)")
    e.add_argument("--data", required=True, help="the segments .npz that was labelled (required)")
    e.add_argument("--out", required=True, help="output .npz, written atomically (required)")
    e.add_argument("--batch", default=None, help="only labels of this batch (default: all)")
    e.add_argument(
        "--combine",
        default="mean",
        choices=["mean", "majority", "unanimous"],
        help="several labels of one query: their mean (one left + one right = 0.5), the majority's (a tie drops the "
        "query), or only when all agree (default: mean)",
    )
    e.add_argument("--raw", default=None, help="also write each label as given to this .csv table")
    e.add_argument("--force", action="store_true", help="overwrite --out (and --raw) when it exists")
    e.set_defaults(func=_label_export)
    _add_label_users_parser(lsub)
    _add_label_team_options(s, e)


def _add_label_users_parser(lsub: argparse._SubParsersAction) -> None:
    u = lsub.add_parser(
        "users",
        help="labelers' accounts: one token each, labels filed under the account",
        description="Each account has its own token: its link (/?token=...) opens the page as that labeler, whatever "
        "name the URL gives. Once a store has accounts, its page needs a token from everyone.",
    )
    usub = u.add_subparsers(dest="users_command", required=True)
    add = usub.add_parser("add", help="make an account and print that person's link (shown once)")
    add.add_argument("name", help="the labeler's name (their labels are filed under it)")
    add.add_argument("--store", required=True, help="the label store (required)")
    add.add_argument("--url", default="http://127.0.0.1:8000", help="the page's address (default: http://127.0.0.1:8000)")
    rm = usub.add_parser("remove", help="delete an account: its link stops working (its labels stay)")
    rm.add_argument("name", help="the account")
    rm.add_argument("--store", required=True, help="the label store (required)")
    ls = usub.add_parser("list", help="the accounts and how many labels each gave")
    ls.add_argument("--store", required=True, help="the label store (required)")
    u.set_defaults(func=_label_users)


# ---------------------------------------------------------------------- label: the admin page and ratings
# (one block: ``label serve --admin-token-file``, ``label serve|export --feedback``; _label_serve and _label_export
# read them through _label_team_kwargs and _label_export_kwargs)
def _add_label_team_options(serve: argparse.ArgumentParser, export: argparse.ArgumentParser) -> None:
    """The options of the admin page (``label serve``) and of the kind of feedback (``label serve`` and ``export``)."""
    serve.add_argument(
        "--admin-token-file",
        default=None,
        metavar="FILE",
        help="turns on the admin page (/admin: progress per labeler, leases, agreement, downloads); FILE's first line "
        "is its token (or $SB3_CPL_LABEL_ADMIN_TOKEN; never on the command line)",
    )
    serve.add_argument(
        "--feedback",
        default="comparison",
        choices=["comparison", "rating"],
        help="comparison: two clips, which is better (default); rating: one clip, a score 1 (bad) to 5 (good) by the "
        "keys 1-5 (--pairs: how many segments to rate per data file)",
    )
    export.add_argument(
        "--feedback",
        default="comparison",
        choices=["comparison", "rating"],
        help="rating: turn the 1-5 scores into pairs: a segment's score is the mean of its ratings, every two rated "
        "segments with different scores give a pair preferring the higher one, ties give none (default: comparison)",
    )
    export.add_argument(
        "--min-gap",
        type=float,
        default=0.0,
        help="with --feedback rating: only pairs whose scores differ by at least this (default: 0, any difference)",
    )
    export.add_argument(
        "--max-pairs",
        type=_integer(1),
        default=None,
        help="with --feedback rating: keep this many of the pairs, drawn at random (default: all; N rated segments "
        "give up to N(N-1)/2)",
    )


def _label_admin_token(token_file: str | None) -> str | None:
    """The admin page's token: the first line of ``--admin-token-file``, else ``$SB3_CPL_LABEL_ADMIN_TOKEN``, else None.

    :param token_file: a file holding it
    :raises ValueError: a file that cannot be read, or an empty token
    """
    from sb3_cpl.label.server import ADMIN_TOKEN_ENV

    if token_file is not None:
        try:
            with open(token_file, encoding="utf-8") as f:
                token = f.readline().strip()
        except (OSError, UnicodeDecodeError) as e:
            raise ValueError(f"cannot read the admin token file {token_file}: {getattr(e, 'strerror', None) or e}") from e
        if not token:
            raise ValueError(f"the admin token file {token_file} is empty: its first line is the token")
        return token
    token = os.environ.get(ADMIN_TOKEN_ENV)
    if token is not None and not token.strip():
        raise ValueError(f"${ADMIN_TOKEN_ENV} is empty")
    return token or None


def _label_team_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """The LabelApp arguments of this block's options (``label serve``), checked before the store is opened."""
    if args.feedback == "rating" and (args.query != "random" or args.pairs_from is not None):
        raise ValueError("--feedback rating rates single segments: --query disagreement and --pairs-from are for pairs")
    return {"admin_token": _label_admin_token(args.admin_token_file), "feedback": args.feedback}


def _label_export_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """The export_labels arguments of this block's options (``label export``)."""
    if args.feedback != "rating" and (args.min_gap != 0.0 or args.max_pairs is not None):
        raise ValueError("--min-gap and --max-pairs apply with --feedback rating only")
    return {"feedback": args.feedback, "min_gap": args.min_gap, "max_pairs": args.max_pairs}


# ---------------------------------------------------------------------- end of the block


def _label_users(args: argparse.Namespace) -> int:
    try:
        from sb3_cpl.label.store import LabelStore, sqlite_file, store_url
    except ImportError as e:
        print(f"sb3-cpl label: error: {e} (pip install 'sb3_cpl[label]')", file=sys.stderr)
        return 2
    where = f"sb3-cpl label users {args.users_command}"
    file = sqlite_file(store_url(args.store))
    if args.users_command != "add" and file is not None and not file.is_file():
        print(f"{where}: error: no label store {file}", file=sys.stderr)
        return 2
    url = args.url.rstrip("/") if args.users_command == "add" else ""
    if args.users_command == "add" and not url.startswith(("http://", "https://")):
        print(f"{where}: error: --url must start with http:// or https://, got {args.url!r}", file=sys.stderr)
        return 2
    try:
        with LabelStore(args.store) as store:
            if args.users_command == "add":
                token = store.add_account(args.name)
                print(f"{args.name}: {url}/?token={token}")
                print("give this link to that person only; it is not shown again (remove and add the account anew)")
            elif args.users_command == "remove":
                if not store.remove_account(args.name):
                    names = ", ".join(a["name"] for a in store.accounts()) or "none"
                    raise ValueError(f"no account {args.name!r} (accounts: {names})")
                print(f"removed: {args.name} (the labels stay)")
            else:
                counts = Counter(r["labeler"] for r in store.labels() if r["choice"] != "skip")
                for a in store.accounts():
                    print(f"{a['name']}\t{counts.get(a['name'], 0)} labels")
    except (ValueError, OSError, _sql_error()) as e:
        print(f"{where}: error: {_one_line(e)}", file=sys.stderr)
        return 2
    return 0


def _sql_error() -> type[Exception]:
    """SQLAlchemy's base error (a store that is not a database, a server that refuses the connection)."""
    import sqlalchemy.exc

    return sqlalchemy.exc.SQLAlchemyError


def _one_line(e: BaseException) -> str:
    """An error's first line (SQLAlchemy's messages carry the statement and a link below it)."""
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__


def _label_token(token: str | None, token_file: str | None) -> str | None:
    """The labeling server's token: ``--token``, else the first line of ``--token-file``, else ``$SB3_CPL_LABEL_TOKEN``.

    :param token: given on the command line (visible to every user of the machine in the process list)
    :param token_file: a file holding it
    :return: None when none is given
    :raises ValueError: both given, a file that cannot be read, or an empty token
    """
    from sb3_cpl.label.server import TOKEN_ENV

    if token is not None and token_file is not None:
        raise ValueError("give the token once: --token or --token-file, not both")
    if token_file is not None:
        try:
            with open(token_file, encoding="utf-8") as f:
                token = f.readline().strip()
        except (OSError, UnicodeDecodeError) as e:
            raise ValueError(f"cannot read the token file {token_file}: {getattr(e, 'strerror', None) or e}") from e
        if not token:
            raise ValueError(f"the token file {token_file} is empty: its first line is the token")
        return token
    if token is None:
        token = os.environ.get(TOKEN_ENV) or None
    if token is not None and not token.strip():
        raise ValueError("the token is empty")
    return token


def _label_serve(args: argparse.Namespace) -> int:
    try:
        from sb3_cpl.label.server import check_bind, is_loopback, serve
        from sb3_cpl.label.store import LabelStore, sqlite_file, store_url
    except ImportError as e:
        print(f"sb3-cpl label: error: {e} (pip install 'sb3_cpl[label]')", file=sys.stderr)
        return 2
    if not 0 <= args.port <= 65535:  # before the store is opened: a refused command creates nothing
        print(f"sb3-cpl label serve: error: --port must lie in 0..65535 (0: any free one), got {args.port}", file=sys.stderr)
        return 2
    try:
        token = _label_token(args.token, args.token_file)
        team = _label_team_kwargs(args)
        if not token and not is_loopback(args.host):  # before the store is made; labelers' accounts are tokens too
            file = sqlite_file(store_url(args.store))
            accounts = False
            if file is None or file.is_file():
                with LabelStore(args.store) as existing:
                    accounts = existing.has_accounts()
            check_bind(args.host, token, accounts=accounts)
        store = LabelStore(args.store, overlap=args.overlap)
        serve(
            store,
            host=args.host,
            port=args.port,
            token=token,
            data=args.data,
            batch=args.batch,
            n_pairs=args.pairs,
            pairs_from=args.pairs_from,
            seed=args.seed,
            query=args.query,
            refit_every=args.refit_every,
            ahead=args.ahead,
            clip_size=args.clip_size,
            fps=args.fps,
            frame_step=args.frame_step,
            instructions=args.instructions,
            **team,
        )
    except (ValueError, OSError, _sql_error()) as e:
        print(f"sb3-cpl label serve: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        pass
    return 0


def _label_export(args: argparse.Namespace) -> int:
    try:
        from sb3_cpl.label.export import export_labels
    except ImportError as e:
        print(f"sb3-cpl label: error: {e} (pip install 'sb3_cpl[label]')", file=sys.stderr)
        return 2
    try:
        more = _label_export_kwargs(args)
        data = export_labels(
            args.store,
            args.data,
            args.out,
            force=args.force,
            batch=args.batch,
            combine=args.combine,
            raw=args.raw,
            **more,
        )
    except (ValueError, OSError, _sql_error()) as e:
        print(f"sb3-cpl label export: error: {_one_line(e)}", file=sys.stderr)
        return 2
    counts = data.metadata["labels"]["counts"]
    print(data)
    print(f"labels: {counts}; labelers: {', '.join(data.metadata['labels']['labelers'])}")
    if data.metadata["labels"].get("dropped_queries"):
        print(f"dropped by --combine {args.combine}: {data.metadata['labels']['dropped_queries']} queries")
    print(f"written: {data.source}" + (f", {args.raw}" if args.raw else ""))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ZOO_COMMANDS:
        from sb3_cpl import zoo

        commands = {"train": zoo.train, "enjoy": zoo.enjoy, "record": zoo.record_video, "load-from-hub": zoo.load_from_hub}
        command = commands[argv[0]]
        return zoo.run_command(command, f"sb3-cpl {argv[0]}", argv[1:])
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
