"""``sb3-cpl``: the package's command line (``sb3-cpl <command> --help`` documents each command)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def _floats(text: str) -> tuple[float, float]:
    parts = [float(x) for x in text.split(",")]
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected two comma-separated numbers LOW,HIGH, got {text!r}")
    return parts[0], parts[1]


def _add_collect_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "collect",
        help="generate a Meta-World preference dataset (.npz)",
        description="Roll out a behaviour policy in parallel seeded workers, cut segments, score them with a "
        "teacher (regret: sum of optimal advantages with V* from the scripted expert; return: discounted sum "
        "of rewards), label pairs, and write a validated PreferenceDataset atomically. Presets: dense = 2,500 "
        "scored segments from 500 episodes (CPL's rank mode samples pairs from the scores); sparse = 20,000 "
        "segments in 10,000 labelled pairs from 2,000 episodes. Labels: 1 = the second segment of a pair wins.",
    )
    p.add_argument("--env", required=True, help="task id, e.g. drawer-open-v3 (the paper's drawer-open-v2 builds the v3 task)")
    p.add_argument("--preset", default="dense", help="dense or sparse (default: dense)")
    p.add_argument("--teacher", default="regret", help="regret or return (default: regret)")
    p.add_argument("--seed", type=int, default=0, help="seed of everything; the same seed gives the same arrays (default: 0)")
    p.add_argument("--out", required=True, help="output .npz file, written atomically (required)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: the number of cores)")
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
        "--behaviour", default="perturbed-expert", help="perturbed-expert, expert or random (default: perturbed-expert)"
    )
    p.add_argument(
        "--strength",
        type=_floats,
        default=None,
        help="perturbed-expert: LOW,HIGH range of the per-episode offset (metres) of the object/goal positions the "
        "expert sees (default: calibrated per task)",
    )
    p.add_argument("--action-noise", type=float, default=None, help="std of the Gaussian action noise (perturbed-expert: 0.3)")
    p.add_argument("--gamma", type=float, default=0.99, help="discount of the teachers (default: 0.99)")
    p.add_argument("--horizon", type=int, default=100, help="regret: expert rollout length for V* (default: 100)")
    p.add_argument(
        "--no-bootstrap-tail", action="store_true", help="regret: do not extend V* beyond the horizon by the last reward"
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
    behaviour_params: dict = {}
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
            bootstrap_tail=not args.no_bootstrap_tail,
            temperature=args.temperature,
            mistake_rate=args.mistake_rate,
            tie_tolerance=args.tie_tolerance,
        )
        data = collect(config, workers=args.workers, progress=not args.no_progress, out=args.out)
    except (ValueError, TypeError) as e:
        print(f"sb3-cpl collect: error: {e}", file=sys.stderr)
        return 2
    print(format_summary(data))
    print(f"written: {args.out}")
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
    p.set_defaults(func=_relabel)


def _relabel(args: argparse.Namespace) -> int:
    from sb3_cpl.data.dataset import PreferenceDataset
    from sb3_cpl.data.relabel import fit_segment_classifier, load_unlabeled, relabel

    try:
        labels = PreferenceDataset.load(args.labels)
        interactions: bool | str = {"none": False, "obs-action": True}.get(args.interactions, args.interactions)
        clf = fit_segment_classifier(
            labels, kind=args.kind, val_fraction=args.val_fraction, seed=args.seed, interactions=interactions
        )
        acc = clf.held_out_accuracy
        shown = "n/a (no hold-out)" if acc is None else f"{acc:.3f}"
        print(f"classifier: {args.kind}, {labels.num_pairs} labelled pairs, held-out accuracy {shown}")
        unlabeled = load_unlabeled(args.unlabeled)
        seg_len = args.segment_length
        if seg_len is None and not isinstance(unlabeled, PreferenceDataset):
            seg_len = labels.segment_length
        meta = {k: labels.metadata[k] for k in ("env_id",) if k in labels.metadata}
        data = relabel(clf, unlabeled, args.pairs, seg_len, hard=not args.soft, seed=args.seed, metadata=meta)
        data.save(args.out)
    except (ValueError, TypeError, ImportError, FileNotFoundError) as e:
        print(f"sb3-cpl relabel: error: {e}", file=sys.stderr)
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
    p.add_argument("--exp-id", type=int, default=0, help="run id (default: 0, the latest)")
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
        folder = hub.write_repo_folder(args.folder, args.algo, args.env, local, args.organization, args.exp_id)
        print(f"written: {folder}/ ({', '.join(sorted(p.name for p in folder.iterdir()))})")
        if not args.no_upload:
            url = hub.push(folder, hub.repo_id(args.organization, args.algo, args.env, args.repo_name), private=args.private)
            print(f"uploaded: {url}")
    except (ValueError, ImportError, FileNotFoundError, KeyError) as e:
        print(f"sb3-cpl push: error: {e}", file=sys.stderr)
        return 2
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
    _add_plot_parser(sub)
    _add_push_parser(sub)
    return parser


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
