"""``sb3-cpl``: the package's command line (``sb3-cpl <command> --help`` documents each command).

The commands are one table, :data:`COMMANDS`: a :class:`Command` names its handler, its texts, its options and the
errors it reports in one line (``sb3-cpl <command>: error: ...``, exit status 2); :func:`build_parser` turns the table
into argparse parsers and :func:`_run` runs a handler. Options that several commands share are defined once
(``_STORE``, ``_OUT`` ...).
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import re
import sys
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any, NamedTuple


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

    :param message: the library's message
    :param flags: parameter name -> flag
    :return: the message in the command's words
    """
    for name, flag in flags.items():
        if "_" in name:
            pattern = rf"(?<![\w\-'\[]){re.escape(name)}\b"
        else:
            pattern = rf"(?<![\w\-'\[]){re.escape(name)}(?= (?:must\b|needs\b|and\b|[<>=]))"
        message = re.sub(pattern, flag, message)
    return message


def _one_line(e: BaseException) -> str:
    """An error's first line (SQLAlchemy's messages carry the statement and a link below it)."""
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__


def _pick(args: argparse.Namespace, *names: str) -> dict[str, Any]:
    """The parsed options ``names`` as keyword arguments of the same names.

    :param args: the parsed command line
    :param names: option destinations
    """
    return {name: getattr(args, name) for name in names}


class Option(NamedTuple):
    """One ``add_argument`` call: the flags (or a positional's name) and argparse's keywords."""

    flags: tuple[str, ...]
    kwargs: dict[str, Any]


def _opt(*flags: str, **kwargs: Any) -> Option:
    """An :class:`Option`: ``_opt("--seed", type=int, default=0, help=...)`` is ``add_argument``'s call as data.

    :param flags: the option's flags, or a positional's name
    :param kwargs: ``add_argument``'s keywords
    """
    return Option(flags, kwargs)


class Exclusive(NamedTuple):
    """Options of which a command line gives one at the most (argparse's mutually exclusive group)."""

    options: tuple[Option, ...]


@dataclass(frozen=True)
class Command:
    """One subcommand of ``sb3-cpl``: either a handler with its options, or a group of subcommands.

    :param help: the line in the parent's ``--help``
    :param description: the text at the top of its own ``--help``
    :param run: the handler: the parsed command line -> exit status; it raises one of ``errors`` to fail
    :param options: its options, in the order ``--help`` lists them
    :param errors: the exceptions reported as ``<command>: error: <message>`` (exit status 2), a dotted name for one
        of an optional dependency (looked up when an error is raised)
    :param message: an error's message
    :param interrupted: the line printed on Ctrl-C (exit status 130; ``{out}`` is ``--out``); None: Python's
    :param needs: modules imported before the handler runs; a missing one is reported with ``extra``'s pip extra
    :param extra: the pip extra that installs ``needs``
    :param dest: a group: the destination of the chosen subcommand's name
    :param subcommands: a group: its subcommands by name
    """

    help: str
    description: str | None = None
    run: Callable[[argparse.Namespace], int] | None = None
    options: tuple[Option | Exclusive, ...] = ()
    errors: tuple[type[BaseException] | str, ...] = ()
    message: Callable[[BaseException], str] = str
    interrupted: str | None = None
    needs: tuple[str, ...] = ()
    extra: str | None = None
    dest: str | None = None
    subcommands: dict[str, Command] = field(default_factory=dict)


def _error_types(errors: tuple[type[BaseException] | str, ...]) -> tuple[type[BaseException], ...]:
    """:attr:`Command.errors` as exception classes (a dotted name is imported now).

    :param errors: classes and dotted names
    """
    types = []
    for error in errors:
        if isinstance(error, str):
            module, _, name = error.rpartition(".")
            error = getattr(importlib.import_module(module), name)
        types.append(error)
    return tuple(types)


def _run(command: Command, where: str, family: str, args: argparse.Namespace) -> int:
    """Run a command's handler; its expected errors become one line on stderr.

    :param command: the table's entry
    :param where: its name in messages, e.g. ``sb3-cpl label serve``
    :param family: the top-level command's name, which reports a missing extra
    :param args: the parsed command line
    :return: the exit status
    """
    assert command.run is not None
    try:
        for module in command.needs:
            importlib.import_module(module)
    except ImportError as e:
        print(f"{family}: error: {e} (pip install 'sb3_cpl[{command.extra}]')", file=sys.stderr)
        return 2
    try:
        return command.run(args)
    except KeyboardInterrupt:
        if command.interrupted is None:
            raise
        print(f"{where}: {command.interrupted.format(out=args.out)}", file=sys.stderr)
        return 130
    except Exception as e:
        if not isinstance(e, _error_types(command.errors)):
            raise
        print(f"{where}: error: {command.message(e)}", file=sys.stderr)
        return 2


# --- collect, estimate-behaviour-logp, relabel -------------------------------------------------------------------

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
    sizes = {"n_segments": args.segments, "n_pairs": args.pairs, "n_episodes": args.episodes}
    # bootstrap_tail None: the preset's (hard, mixed: off)
    given = _pick(args, "teacher", "seed", "segment_length", "episode_length", "behaviour", "gamma", "horizon")
    given |= _pick(args, "bootstrap_tail", "temperature", "mistake_rate", "tie_tolerance")
    config = CollectConfig.from_preset(
        args.env, args.preset, env_kwargs=env_kwargs, behaviour_params=behaviour_params, **sizes, **given
    )
    checkpoint = False if args.no_checkpoint else None
    data = collect(
        config, progress=not args.no_progress, checkpoint=checkpoint, **_pick(args, "workers", "out", "ray_address")
    )
    print(format_summary(data))
    print(f"written: {args.out}")
    return 0


def _estimate_behaviour_logp(args: argparse.Namespace) -> int:
    from sb3_cpl.data.behaviour_logp import estimate
    from sb3_cpl.data.dataset import DatasetError, PreferenceDataset

    data = PreferenceDataset.load(args.data)
    if data.behaviour_log_prob is not None and not args.force:
        raise DatasetError(f"{args.data}: field 'behaviour_log_prob' is already there (pass --force to replace it)")
    if args.from_behaviour:
        from sb3_cpl.data.generate.upgrade import upgrade

        data = upgrade(data)
    else:
        data = estimate(data, steps=args.steps, seed=args.seed, verbose=1)
    print(f"written: {data.save(args.out)}")
    return 0


def _check_relabel_out(args: argparse.Namespace) -> None:
    """Refuse, before any fit, an output that would replace the hand labels or an existing labelled file."""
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

    _check_relabel_out(args)
    labels = PreferenceDataset.load(args.labels)
    unlabeled = load_unlabeled(args.unlabeled)  # a bad file fails now, not after the fit
    interactions: bool | str = {"none": False, "obs-action": True}.get(args.interactions, args.interactions)
    clf = fit_segment_classifier(labels, interactions=interactions, **_pick(args, "kind", "val_fraction", "seed"))
    acc = clf.held_out_accuracy
    shown = "n/a (no hold-out)" if acc is None else f"{acc:.3f}"
    print(f"classifier: {args.kind}, {labels.num_pairs} labelled pairs, held-out accuracy {shown}")
    seg_len = args.segment_length
    if seg_len is None and not isinstance(unlabeled, PreferenceDataset):
        seg_len = labels.segment_length
    meta = {k: labels.metadata[k] for k in ("env_id",) if k in labels.metadata}
    data = relabel(clf, unlabeled, args.pairs, seg_len, hard=not args.soft, seed=args.seed, metadata=meta)
    data.save(args.out)
    print(data)
    print(f"written: {args.out}")
    return 0


# --- plot, push ----------------------------------------------------------------------------------------------------


def _plot(args: argparse.Namespace) -> int:
    from sb3_cpl.zoo.plot import evaluation_curves, plot_evaluations

    path = plot_evaluations(args.log_folder, args.algo, args.env, args.out, args.key, args.title)
    curves = evaluation_curves(args.log_folder, args.algo, args.env, args.key)
    for label, (steps, mean, _, runs) in curves.items():
        print(f"{label}: {runs} run(s), {len(steps)} evaluations, last {mean[-1]:.2f} at step {int(steps[-1])}")
    print(f"written: {path}")
    return 0


def _push(args: argparse.Namespace) -> int:
    from sb3_cpl.zoo import hub

    local = args.local_dir or f"hub/{args.algo}-{args.env}"
    folder = hub.write_repo_folder(
        args.folder, args.algo, args.env, local, args.organization, args.exp_id, repo_name=args.repo_name
    )
    print(f"written: {folder}/ ({', '.join(sorted(p.name for p in folder.iterdir()))})")
    if not args.no_upload:
        url = hub.push(folder, hub.repo_id(args.organization, args.algo, args.env, args.repo_name), private=args.private)
        print(f"uploaded: {url}")
    return 0


# --- iterate -------------------------------------------------------------------------------------------------------


def _iterate_learner(args: argparse.Namespace) -> tuple[type, dict[str, Any]]:
    """``sb3-cpl iterate``: the loop's class and its learner's keywords, checked before the run folder is made (a
    refused command must not pin a config.json that blocks the rerun).

    :param args: the parsed command line
    :return: IterativeCPL or IterativeRLHF, and the keywords given (the others: the loop's defaults)
    :raises ValueError: options that do not go together, or out of range
    """
    from sb3_cpl.loop import IterativeCPL, IterativeRLHF

    if args.rounds < 1:
        raise ValueError(f"--rounds must be >= 1, got {args.rounds}")
    human = {"--store": args.store, "--serve": args.serve, "--timeout": args.timeout, "--host": args.host}
    human |= {"--port": args.port, "--poll-interval": args.poll_interval, "--batch-prefix": args.batch_prefix}
    human |= {"--token-file": args.token_file}
    ppo = {"--ppo-steps": args.ppo_steps, "--n-envs": args.n_envs, "--beta-kl": args.beta_kl}
    if args.teacher != "human" and (given := [flag for flag, on in human.items() if on not in (None, False)]):
        raise ValueError(f"{', '.join(given)} apply to --teacher human only")
    if args.learner != "ppo_rlhf" and (given := [flag for flag, on in ppo.items() if on is not None]):
        raise ValueError(f"{', '.join(given)} apply to --learner ppo_rlhf only")
    if args.port is not None and not 0 <= args.port <= 65535:
        raise ValueError(f"--port must lie in 0..65535 (0: any free one), got {args.port}")
    if args.token_file is not None and not args.serve:
        raise ValueError("--token-file applies with --serve only (the page it serves needs the token)")
    token = _label_token(None, args.token_file) if args.serve else None
    if args.poll_interval is not None and not args.poll_interval > 0:
        raise ValueError(f"--poll-interval must be > 0 seconds, got {args.poll_interval}")
    for flag, value in (("--ppo-steps", args.ppo_steps), ("--n-envs", args.n_envs)):
        if value is not None and value < 1:
            raise ValueError(f"{flag} must be >= 1, got {value}")
    learner: dict[str, Any] = {"warm_start": args.warm_start}
    if args.relabel_confidence is not None and not args.relabel:
        raise ValueError("--relabel-confidence applies with --relabel only")
    if args.relabel:
        relabel: dict[str, Any] = {"seed": args.seed}
        if args.relabel_confidence is not None:
            relabel["min_confidence"] = args.relabel_confidence
        learner["cpl_kwargs"] = {"relabel": relabel}
    loop_class: type = IterativeCPL
    if args.learner == "ppo_rlhf":
        for flag, given in (("--warm-start", args.warm_start), ("--relabel", args.relabel)):
            if given:
                raise ValueError(f"{flag} applies to --learner cpl only")
        loop_class = IterativeRLHF
        learner = _pick(args, "ppo_steps", "n_envs", "beta_kl")
    learner |= _pick(args, "host", "port", "poll_interval", "batch_prefix") | {"token": token}
    return loop_class, {key: value for key, value in learner.items() if value is not None}


def _iterate(args: argparse.Namespace) -> int:
    loop_class, learner = _iterate_learner(args)
    loop = loop_class(
        args.env,
        args.out,
        progress=not args.no_progress,
        **_pick(args, "teacher", "queries", "seed", "query", "candidates", "ensemble", "workers", "store", "serve"),
        **_pick(args, "timeout", "steps", "episodes", "segments_per_episode", "segment_length", "episode_length"),
        **_pick(args, "action_noise", "eval_episodes", "temperature", "mistake_rate", "tie_tolerance"),
        **learner,
    )
    loop.run(args.rounds)
    print(f"written: {args.out}/history.json, {args.out}/policy.zip")
    return 0


# --- label ---------------------------------------------------------------------------------------------------------


def _read_token_file(token_file: str, what: str) -> str:
    """The token in the first line of a file (``what``: "token", "admin token", as the messages name it).

    :raises ValueError: a file that cannot be read, or an empty first line
    """
    try:
        with open(token_file, encoding="utf-8") as f:
            token = f.readline().strip()
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"cannot read the {what} file {token_file}: {getattr(e, 'strerror', None) or e}") from e
    if not token:
        raise ValueError(f"the {what} file {token_file} is empty: its first line is the token")
    return token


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
        return _read_token_file(token_file, "token")
    if token is None:
        token = os.environ.get(TOKEN_ENV) or None
    if token is not None and not token.strip():
        raise ValueError("the token is empty")
    return token


def _label_serve(args: argparse.Namespace) -> int:
    from sb3_cpl.label.server import check_bind, is_loopback, serve
    from sb3_cpl.label.store import LabelStore, sqlite_file, store_url

    if not 0 <= args.port <= 65535:  # before the store is opened: a refused command creates nothing
        raise ValueError(f"--port must lie in 0..65535 (0: any free one), got {args.port}")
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
        options = _pick(args, "host", "port", "data", "batch", "pairs_from", "seed", "query", "refit_every", "ahead")
        options |= _pick(args, "clip_size", "fps", "frame_step", "instructions")
        serve(store, token=token, n_pairs=args.pairs, **options, **team)
    except KeyboardInterrupt:
        pass
    return 0


def _label_export(args: argparse.Namespace) -> int:
    from sb3_cpl.label.export import export_labels

    more = _label_export_kwargs(args)
    data = export_labels(args.store, args.data, args.out, **_pick(args, "force", "batch", "combine", "raw"), **more)
    counts = data.metadata["labels"]["counts"]
    print(data)
    print(f"labels: {counts}; labelers: {', '.join(data.metadata['labels']['labelers'])}")
    if data.metadata["labels"].get("dropped_queries"):
        print(f"dropped by --combine {args.combine}: {data.metadata['labels']['dropped_queries']} queries")
    print(f"written: {data.source}" + (f", {args.raw}" if args.raw else ""))
    return 0


# --- label: the admin page and ratings (``label serve --admin-token-file``, ``label serve|export --feedback``;
# _label_serve and _label_export read them through _label_team_kwargs and _label_export_kwargs)


def _label_admin_token(token_file: str | None) -> str | None:
    """The admin page's token: the first line of ``--admin-token-file``, else ``$SB3_CPL_LABEL_ADMIN_TOKEN``, else None.

    :param token_file: a file holding it
    :raises ValueError: a file that cannot be read, or an empty token
    """
    from sb3_cpl.label.server import ADMIN_TOKEN_ENV

    if token_file is not None:
        return _read_token_file(token_file, "admin token")
    from_env = os.environ.get(ADMIN_TOKEN_ENV)
    if from_env is not None and not from_env.strip():
        raise ValueError(f"${ADMIN_TOKEN_ENV} is empty")
    return from_env or None


def _label_team_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """The LabelApp arguments of the admin and feedback options (``label serve``), checked before the store is opened."""
    if args.feedback == "rating" and (args.query != "random" or args.pairs_from is not None):
        raise ValueError("--feedback rating rates single segments: --query disagreement and --pairs-from are for pairs")
    return {"admin_token": _label_admin_token(args.admin_token_file), "feedback": args.feedback}


def _label_export_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """The export_labels arguments of the feedback options (``label export``)."""
    if args.feedback != "rating" and (args.min_gap != 0.0 or args.max_pairs is not None):
        raise ValueError("--min-gap and --max-pairs apply with --feedback rating only")
    return {"feedback": args.feedback, "min_gap": args.min_gap, "max_pairs": args.max_pairs}


def _label_users(args: argparse.Namespace) -> int:
    from sb3_cpl.label.store import LabelStore, sqlite_file, store_url

    file = sqlite_file(store_url(args.store))
    if args.users_command != "add" and file is not None and not file.is_file():
        raise ValueError(f"no label store {file}")
    url = args.url.rstrip("/") if args.users_command == "add" else ""
    if args.users_command == "add" and not url.startswith(("http://", "https://")):
        raise ValueError(f"--url must start with http:// or https://, got {args.url!r}")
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
    return 0


# --- the table -----------------------------------------------------------------------------------------------------

_STORE = _opt("--store", required=True, help="the label store (required)")
_OUT = _opt("--out", required=True, help="output .npz, written atomically (required)")
_NO_PROGRESS = _opt("--no-progress", action="store_true", help="hide the progress bar")


def _label(*needs: str, **kwargs: Any) -> Command:
    """A ``label`` command: it needs the ``label`` extra, and reports bad input, files and the database's errors (a
    store that is not a database, a server that refuses the connection) in one line.

    :param needs: the label modules its handler imports
    :param kwargs: the other fields of its :class:`Command`
    """
    errors = (ValueError, OSError, "sqlalchemy.exc.SQLAlchemyError")
    return Command(errors=errors, message=_one_line, needs=needs, extra="label", **kwargs)


_COLLECT_OPTIONS = (
    _opt("--env", required=True, help="task id, e.g. drawer-open-v3 (the paper's drawer-open-v2 builds the v3 task)"),
    _opt(
        "--preset",
        default="dense",
        help=(
            "dense, sparse, mixed (dense data from a good and a poor behaviour), hard (a good behaviour and one "
            "with a systematic error, which BC on all the data cannot average out) or hard-sparse (hard's "
            "behaviours at sparse's sizes) (default: dense)"
        ),
    ),
    _opt("--teacher", default="regret", help="regret or return (default: regret)"),
    _opt("--seed", type=int, default=0, help="seed of everything; the same seed gives the same arrays (default: 0)"),
    _opt("--out", required=True, help="output .npz file, written atomically (required)"),
    _opt("--workers", type=int, help="worker processes (default: the number of cores)"),
    _opt(
        "--ray-address",
        help="run the episodes on a Ray cluster (auto, ray://HEAD:10001, local; pip install 'sb3_cpl[ray]'): same data",
    ),
    _opt(
        "--no-checkpoint",
        action="store_true",
        help="do not keep finished episodes in <out>.partial (by default a stopped run resumes from them)",
    ),
    _opt("--segments", type=int, help="number of segments (default: the preset's)"),
    _opt("--episodes", type=int, help="number of behaviour episodes (default: the preset's)"),
    _opt("--pairs", type=int, help="number of labelled pairs, 0 for scores only (default: the preset's)"),
    _opt("--segment-length", type=int, default=64, help="steps per segment (default: 64)"),
    _opt("--episode-length", type=int, help="steps per episode (default: 250 for Meta-World)"),
    _opt("--reward", help="Meta-World reward: dense (reward / 10) or sparse (success only); default dense"),
    _opt("--no-hand-randomization", action="store_true", help="start each episode at the default hand position"),
    _opt("--goal-mode", help="Meta-World goals: mt1 (50 MT1 train goals, default), uniform or fixed"),
    _opt(
        "--behaviour",
        help="perturbed-expert, perturbed-expert-mix, expert or random (default: the preset's, perturbed-expert)",
    ),
    _opt(
        "--strength",
        type=_floats,
        help="perturbed-expert: LOW,HIGH range of the per-episode offset (metres) of the object/goal positions the "
        "expert sees (default: calibrated per task)",
    ),
    _opt("--action-noise", type=_real(0), help="std of the Gaussian action noise (perturbed-expert: 0.3)"),
    _opt(
        "--behaviour-params",
        type=_json_object,
        help="the behaviour's keyword arguments as a JSON object, over the preset's (--strength and --action-noise "
        "over these), e.g. for perturbed-expert-mix: "
        '\'{"components": [{"strength": [0, 0.05], "action_noise": 0.1}, {"strength": [0.1, 0.2], "action_noise": 0.1}]}\'',
    ),
    _opt("--gamma", type=float, default=0.99, help="discount of the teachers (default: 0.99)"),
    _opt("--horizon", type=int, default=100, help="regret: expert rollout length for V* (default: 100)"),
    _opt(
        "--bootstrap-tail",
        action=argparse.BooleanOptionalAction,
        help="regret: extend V* beyond the horizon by the last reward (default: the preset's; on, except for hard and mixed)",
    ),
    _opt("--temperature", type=float, default=0.0, help="Bradley-Terry label temperature, 0 for hard labels (default: 0)"),
    _opt("--mistake-rate", type=float, default=0.0, help="probability of flipping a label (default: 0)"),
    _opt("--tie-tolerance", type=float, default=0.0, help="score differences up to this are ties, label 0.5 (default: 0)"),
    _NO_PROGRESS,
)

_ESTIMATE_OPTIONS = (
    _opt("--data", required=True, help="the PreferenceDataset .npz (required)"),
    _opt("--out", required=True, help="the .npz to write (required)"),
    _opt("--steps", type=int, default=2000, help="gradient steps of the fit (default: 2000)"),
    _opt("--seed", type=int, default=0, help="seed (default: 0)"),
    _opt("--force", action="store_true", help="replace a behaviour_log_prob the dataset already has"),
    _opt(
        "--from-behaviour",
        action="store_true",
        help="no estimate: rebuild the exact values from the metadata of a file written by an older `sb3-cpl collect` "
        "(named behaviours with known noise; sb3_cpl.data.generate.upgrade)",
    ),
)

_RELABEL_OPTIONS = (
    _opt("--labels", required=True, help="the labelled PreferenceDataset .npz (few pairs) (required)"),
    _opt(
        "--unlabeled",
        required=True,
        help="segments .npz, flat trajectories .npz/.hdf5, or a local Minari dataset: minari:<dataset-id> (looked up "
        "under $MINARI_DATASETS_PATH, else ~/.minari/datasets) or the dataset's folder (required)",
    ),
    _opt("--pairs", type=int, required=True, help="number of pairs to label (required)"),
    _OUT,
    _opt("--kind", default="logistic", choices=["logistic", "mlp"], help="classifier (default: logistic)"),
    _opt(
        "--interactions",
        default="obs-action",
        choices=["none", "obs-action", "quadratic"],
        help="products added to the per-step features: none, obs x action, or every degree-2 product (default: obs-action)",
    ),
    _opt("--soft", action="store_true", help="soft labels P(second wins) instead of hard 0/1"),
    _opt("--segment-length", type=int, help="window length for flat trajectories (default: the labels')"),
    _opt("--val-fraction", type=float, default=0.2, help="fraction of labelled pairs held out (default: 0.2)"),
    _opt("--seed", type=int, default=0, help="seed of the fit and of the sampling (default: 0)"),
    _opt("--force", action="store_true", help="replace an existing --out that holds labels"),
)

_PLOT_OPTIONS = (
    _opt("-f", "--log-folder", default="logs", help="rl-zoo3's log folder (default: logs)"),
    _opt("-a", "--algo", nargs="+", required=True, help="algorithms, e.g. cpl sft (required)"),
    _opt("-e", "--env", nargs="+", required=True, help="env ids, e.g. PointGoal-v0 (required)"),
    _opt("-k", "--key", default="successes", help="successes, results (returns) or ep_lengths (default: successes)"),
    _opt("-o", "--out", required=True, help="the PNG file to write (required)"),
    _opt("--title", help="figure title (default: the env ids)"),
)

_PUSH_OPTIONS = (
    _opt("--algo", required=True, help="algorithm, e.g. cpl (required)"),
    _opt("--env", required=True, help="env id (required)"),
    _opt("-f", "--folder", default="logs", help="rl-zoo3's log folder (default: logs)"),
    _opt("--exp-id", type=_integer(0), default=0, help="run id (default: 0, the latest)"),
    _opt("-orga", "--organization", required=True, help="Hub user or organisation (required)"),
    _opt("-name", "--repo-name", help="repository name (default: <algo>-<env>)"),
    _opt("--local-dir", help="where to write the folder (default: hub/<algo>-<env>)"),
    _opt("--no-upload", action="store_true", help="write the folder only"),
    _opt("--private", action="store_true", help="create a private repository"),
)

_ITERATE_OPTIONS = (
    _opt("--env", required=True, help="env id: PointGoal-v0 (the toy) or a Meta-World task (required)"),
    _opt("--teacher", default="return", help="return, regret (Meta-World) or human (needs --store) (default: return)"),
    _opt("--rounds", type=int, default=4, help="total number of rounds (default: 4)"),
    _opt("--queries", type=_integer(1), default=50, help="pairs asked per round (default: 50)"),
    _opt("--seed", type=_integer(0), default=0, help="seed of everything (default: 0)"),
    _opt("--out", required=True, help="the run folder; an existing one is resumed (required)"),
    _opt("--query", default="random", choices=["random", "disagreement"], help="query selection (default: random)"),
    _opt(
        "--candidates",
        default="new",
        choices=["new", "pool"],
        help="query pairs: new = one segment of the current round and one from any round; pool = any two (default: new)",
    ),
    _opt(
        "--ensemble",
        default="reward",
        choices=["reward", "cpl", "classifier"],
        help="disagreement of an ensemble of reward models, of CPL policies (their advantages) or of segment classifiers "
        "on bootstrap resamples of the labels (default: reward)",
    ),
    _opt(
        "--relabel",
        action="store_true",
        help="cpl learner: before each round's training, a segment classifier fitted on the labels so far relabels "
        "random pairs of all the round's segments, keeping the confident ones (CPL(relabel=...))",
    ),
    _opt(
        "--relabel-confidence",
        type=_real(0.5, 1.0, high_open=True),
        help="with --relabel: the classifier's confidence a relabelled pair needs (default: 0.6)",
    ),
    Exclusive(
        (
            _opt("--warm-start", dest="warm_start", action="store_true", default=False, help="train on from the last policy"),
            _opt("--from-scratch", dest="warm_start", action="store_false", help="train a new policy each round (default)"),
        )
    ),
    _opt("--store", help="human teacher: the label store, a path (SQLite) or a SQLAlchemy URL"),
    _opt("--serve", action="store_true", help="human teacher: serve the labeling page and print its address"),
    _opt("--host", help="human teacher: the page's host (default: 127.0.0.1)"),
    _opt("--port", type=int, help="human teacher: the page's port (default: any free one)"),
    _opt(
        "--token-file",
        help="human teacher with --serve: a file holding the page's token (default: $SB3_CPL_LABEL_TOKEN if set; "
        "a --host other than loopback needs one)",
    ),
    _opt("--timeout", type=_real(0, low_open=True), help="human teacher: stop waiting after this many seconds"),
    _opt("--poll-interval", type=float, help="human teacher: seconds between checks (default: 2)"),
    _opt("--batch-prefix", help="human teacher: prefix of the store's batch names round-<k>"),
    _opt(
        "--learner",
        default="cpl",
        choices=["cpl", "ppo_rlhf"],
        help="cpl (iterative CPL) or ppo_rlhf (the online RLHF loop: reward model refit on all labels + PPO with a "
        "KL penalty to a BC reference, continued each round) (default: cpl)",
    ),
    _opt("--ppo-steps", type=int, help="ppo_rlhf: PPO's online transitions per round (default: 20000)"),
    _opt("--n-envs", type=int, help="ppo_rlhf: PPO's environments (default: 4)"),
    _opt("--beta-kl", type=_real(0), help="ppo_rlhf: KL coefficient to the BC reference (default: 2)"),
    _opt(
        "--steps", type=_integer(1), default=2000, help="CPL (ppo_rlhf: reward-model) gradient steps per round (default: 2000)"
    ),
    _opt("--episodes", type=_integer(1), help="rollout episodes per round (default: 100 toy, 50 Meta-World)"),
    _opt("--segments-per-episode", type=_integer(1), default=2, help="segments cut from each episode (default: 2)"),
    _opt("--segment-length", type=_integer(1), help="steps per segment (default: 10 toy, 64 Meta-World)"),
    _opt("--episode-length", type=_integer(1), help="steps per episode (default: collect's)"),
    _opt("--action-noise", type=_real(0), default=0.3, help="std of the exploration noise (default: 0.3)"),
    _opt("--eval-episodes", type=_integer(1), help="evaluation episodes per round (default: 100 toy, 25)"),
    _opt("--temperature", type=_real(0), default=0.0, help="Bradley-Terry temperature of synthetic labels (default: 0)"),
    _opt("--mistake-rate", type=_real(0, 1), default=0.0, help="probability of a flipped synthetic label (default: 0)"),
    _opt("--tie-tolerance", type=_real(0), default=0.0, help="score differences counted as ties (default: 0)"),
    _opt("--workers", type=_integer(1), help="rollout worker processes (default: the number of cores)"),
    _opt("--no-progress", action="store_true", help="hide the progress bars"),
)

_LABEL_SERVE_OPTIONS = (
    _opt("--store", required=True, help="SQLite file (created when missing) or SQLAlchemy URL (required)"),
    _opt("--data", action="append", default=[], help="segments .npz to label (repeatable)"),
    _opt("--host", default="127.0.0.1", help="bind address (default: 127.0.0.1; others need a token)"),
    _opt("--port", type=int, default=8000, help="TCP port (default: 8000; 0 picks a free one)"),
    _opt(
        "--token",
        help="secret every request must carry (Bearer header or ?token= once); --token-file or $SB3_CPL_LABEL_TOKEN "
        "keep it out of the process list",
    ),
    _opt("--token-file", help="a file holding the token (its first line)"),
    _opt("--batch", help="serve and add queries of this batch only (default: all)"),
    _opt("--pairs", type=_integer(1), help="random pairs per data file (default: #segments, <= 1000)"),
    _opt("--pairs-from", help=".npy/.npz of (M, 2) pairs, or a dataset whose pairs to ask"),
    _opt("--overlap", type=_integer(1), help="labels per query from different labelers (default: 1)"),
    _opt("--query", default="random", choices=["random", "disagreement"], help="query order (default: random)"),
    _opt("--refit-every", type=_integer(1), default=20, help="disagreement: refit after this many labels (default: 20)"),
    _opt("--ahead", type=_integer(0), default=3, help="pairs rendered ahead of the labeler (default: 3)"),
    _opt("--clip-size", type=_integer(16, 4096), default=128, help="clip width and height in pixels (default: 128)"),
    _opt("--fps", type=_integer(1, 240), default=15, help="clip frames per second (default: 15)"),
    _opt("--frame-step", type=_integer(1), default=2, help="replayed clips show every N-th step (default: 2)"),
    _opt("--seed", type=_integer(0), default=0, help="seed of the random pairs (default: 0)"),
    _opt("--instructions", metavar="FILE", help="a Markdown file of task instructions shown above the clips"),
    _opt(
        "--admin-token-file",
        metavar="FILE",
        help="turns on the admin page (/admin: progress per labeler, leases, agreement, downloads); FILE's first line "
        "is its token (or $SB3_CPL_LABEL_ADMIN_TOKEN; never on the command line)",
    ),
    _opt(
        "--feedback",
        default="comparison",
        choices=["comparison", "rating"],
        help="comparison: two clips, which is better (default); rating: one clip, a score 1 (bad) to 5 (good) by the "
        "keys 1-5 (--pairs: how many segments to rate per data file)",
    ),
)

_LABEL_EXPORT_OPTIONS = (
    _STORE,
    _opt("--data", required=True, help="the segments .npz that was labelled (required)"),
    _OUT,
    _opt("--batch", help="only labels of this batch (default: all)"),
    _opt(
        "--combine",
        default="mean",
        choices=["mean", "majority", "unanimous"],
        help="several labels of one query: their mean (one left + one right = 0.5), the majority's (a tie drops the "
        "query), or only when all agree (default: mean)",
    ),
    _opt("--raw", help="also write each label as given to this .csv table"),
    _opt("--force", action="store_true", help="overwrite --out (and --raw) when it exists"),
    _opt(
        "--feedback",
        default="comparison",
        choices=["comparison", "rating"],
        help="rating: turn the 1-5 scores into pairs: a segment's score is the mean of its ratings, every two rated "
        "segments with different scores give a pair preferring the higher one, ties give none (default: comparison)",
    ),
    _opt(
        "--min-gap",
        type=float,
        default=0.0,
        help="with --feedback rating: only pairs whose scores differ by at least this (default: 0, any difference)",
    ),
    _opt(
        "--max-pairs",
        type=_integer(1),
        help="with --feedback rating: keep this many of the pairs, drawn at random (default: all; N rated segments "
        "give up to N(N-1)/2)",
    ),
)

_LABEL_USERS = Command(
    help="labelers' accounts: one token each, labels filed under the account",
    description="Each account has its own token: its link (/?token=...) opens the page as that labeler, whatever "
    "name the URL gives. Once a store has accounts, its page needs a token from everyone.",
    dest="users_command",
    subcommands={
        "add": _label(
            "sb3_cpl.label.store",
            help="make an account and print that person's link (shown once)",
            run=_label_users,
            options=(
                _opt("name", help="the labeler's name (their labels are filed under it)"),
                _STORE,
                _opt("--url", default="http://127.0.0.1:8000", help="the page's address (default: http://127.0.0.1:8000)"),
            ),
        ),
        "remove": _label(
            "sb3_cpl.label.store",
            help="delete an account: its link stops working (its labels stay)",
            run=_label_users,
            options=(_opt("name", help="the account"), _STORE),
        ),
        "list": _label(
            "sb3_cpl.label.store",
            help="the accounts and how many labels each gave",
            run=_label_users,
            options=(_STORE,),
        ),
    },
)

_LABEL_COMMAND = Command(
    help="label preferences in a browser: serve the page, export the labels",
    description="People compare two clips of segments side by side and say which is better; labels are kept in "
    "a store (an SQLite file, or a SQLAlchemy URL such as postgresql://user@host/db for a team).",
    dest="label_command",
    subcommands={
        "serve": _label(
            "sb3_cpl.label.server",
            "sb3_cpl.label.store",
            help="serve the labeling page (http://127.0.0.1:8000/)",
            description="Serve the labeling page and its JSON API (GET /api/next, POST /api/label, GET /api/progress). "
            "Keys: ArrowLeft = left better, ArrowRight = right better, ArrowDown = equal, s = skip, u = undo. With "
            "--data and no queries for that file in the store, random pairs of its segments (or --pairs-from) are added.",
            run=_label_serve,
            options=_LABEL_SERVE_OPTIONS,
        ),
        "export": _label(
            "sb3_cpl.label.export",
            help="write the labels as a PreferenceDataset (.npz)",
            description="right (second segment) preferred -> label 1.0, left -> 0.0, equal -> 0.5, skips dropped; "
            "several labels of one query are combined by --combine (the metadata reports agreement). The data file's "
            "teacher score is dropped. --raw also writes every label as given (labeler, choice, time, response time) "
            "as CSV.",
            run=_label_export,
            options=_LABEL_EXPORT_OPTIONS,
        ),
        "users": _LABEL_USERS,
    },
)

#: the commands rl-zoo3 parses itself (see :func:`main`): name -> the line in ``sb3-cpl --help``
ZOO_COMMANDS = {
    "train": "train an algorithm: rl-zoo3's train.py with sb3_cpl's algorithms (sb3-cpl train --help)",
    "enjoy": "evaluate or render a saved policy: rl-zoo3's enjoy.py (sb3-cpl enjoy --help)",
    "record": "record an mp4 of a saved policy: rl-zoo3's record_video (sb3-cpl record --help)",
    "load-from-hub": "download a shared model into a zoo log folder: rl-zoo3's load_from_hub (--help)",
}

#: ``sb3-cpl``'s own commands, in the order ``sb3-cpl --help`` lists them (after :data:`ZOO_COMMANDS`)
COMMANDS: dict[str, Command] = {
    "collect": Command(
        help="generate a Meta-World preference dataset (.npz)",
        description="Roll out a behaviour policy in parallel seeded workers, cut segments, score them with a "
        "teacher (regret: sum of optimal advantages with V* from the scripted expert; return: discounted sum "
        "of rewards), label pairs, and write a validated PreferenceDataset atomically. Presets: dense = 2,500 "
        "scored segments from 500 episodes (CPL's rank mode samples pairs from the scores); sparse = 20,000 "
        "segments in 10,000 labelled pairs from 2,000 episodes. Long runs resume: the finished episodes are kept in "
        "<out>.partial until the file is written. Labels: 1 = the second segment of a pair wins.",
        run=_collect,
        options=_COLLECT_OPTIONS,
        errors=(ValueError, TypeError),
        message=lambda e: _in_flags(str(e), _COLLECT_FLAGS),
        interrupted="interrupted; nothing was written to {out}",
    ),
    "relabel": Command(
        help="label many segment pairs of an unlabeled dataset from a few labels (.npz)",
        description="Fit a segment-level Bradley-Terry classifier (logistic regression, or a small MLP, over the "
        "sum of each segment's obs/action features) on the labelled pairs, print its held-out accuracy, sample "
        "segment pairs from the unlabeled data (a segment .npz, flat trajectories .npz/.hdf5 with observations, "
        "actions and optional terminals/timeouts, or a local Minari dataset), label them and write a "
        "PreferenceDataset atomically.",
        run=_relabel,
        options=_RELABEL_OPTIONS,
        errors=(ValueError, TypeError, ImportError, FileNotFoundError),
        message=lambda e: _in_flags(str(e), _RELABEL_FLAGS),
    ),
    "estimate-behaviour-logp": Command(
        help="add an estimated behaviour_log_prob (PPL) to a dataset recorded without it (.npz)",
        description="Fit a Gaussian behaviour-cloning model (state-dependent mean and log-std, clipped-Gaussian "
        "likelihood at the action bounds) to every (obs, action) step of the dataset and write the dataset with "
        "behaviour_log_prob = the fitted model's log-likelihood of each stored action. One model for all segments: "
        "a mix of behaviours gets the mixture's log-probabilities (see sb3_cpl.data.behaviour_logp.estimate).",
        run=_estimate_behaviour_logp,
        options=_ESTIMATE_OPTIONS,
        errors=(ValueError,),
    ),
    "plot": Command(
        help="plot the evaluation curves of zoo runs as a PNG (needs sb3_cpl[plots])",
        description="Read logs/<algo>/<env>_<id>/evaluations.npz of every run and draw the mean over runs "
        "(shaded: standard error) of the per-evaluation success rate, return or episode length; writes a PNG. "
        "rl-zoo3's python -m rl_zoo3.plots.all_plots shows the same data in a window.",
        run=_plot,
        options=_PLOT_OPTIONS,
        errors=(ValueError, ImportError),
    ),
    "push": Command(
        help="share a zoo run on the Hugging Face Hub (model, config, results, model card)",
        description="Write the repository folder of a run (<algo>-<env>.zip, config.yml, args.yml, env_kwargs.yml, "
        "evaluations.npz, results.json, README.md with the model card) and upload it to <orga>/<algo>-<env> with "
        "huggingface_hub (huggingface-cli login first). --no-upload stops after writing the folder.",
        run=_push,
        options=_PUSH_OPTIONS,
        errors=(ValueError, ImportError, FileNotFoundError, KeyError),
    ),
    "iterate": Command(
        help="iterative CPL: rounds of collect with the policy, ask, label, train (a resumable run folder)",
        description="Each round rolls out the current policy (round 0: the env's default behaviour) with "
        "exploration noise in parallel seeded workers, cuts segments, chooses --queries pairs among the new and "
        "old segments (random, or where an ensemble of reward models disagrees most), labels them (a synthetic "
        "teacher, or people through a label store), trains CPL on all labels so far and evaluates it. --out holds "
        "one folder per round, history.json and policy.zip (the latest policy, CPL.load); rerunning the same "
        "command resumes after the last finished round.",
        run=_iterate,
        options=_ITERATE_OPTIONS,
        errors=(ValueError, TypeError, ImportError, FileNotFoundError, TimeoutError),
        interrupted="interrupted; the finished rounds are kept in {out} (the same command resumes)",
    ),
    "label": _LABEL_COMMAND,
}


def _add_command(sub: argparse._SubParsersAction, name: str, command: Command, where: str, family: str) -> None:
    """Add one table entry (and its subcommands) to argparse.

    :param sub: the parent's subparsers
    :param name: the subcommand's name
    :param command: its entry
    :param where: its full name, e.g. ``sb3-cpl label serve``
    :param family: the top-level command's full name, e.g. ``sb3-cpl label``
    """
    parser = sub.add_parser(name, help=command.help, description=command.description)
    for option in command.options:
        if isinstance(option, Exclusive):
            group = parser.add_mutually_exclusive_group()
            for member in option.options:
                group.add_argument(*member.flags, **member.kwargs)
        else:
            parser.add_argument(*option.flags, **option.kwargs)
    if command.subcommands:
        inner = parser.add_subparsers(dest=command.dest, required=True)
        for sub_name, subcommand in command.subcommands.items():
            _add_command(inner, sub_name, subcommand, f"{where} {sub_name}", family)
    else:
        parser.set_defaults(func=partial(_run, command, where, family))


def build_parser() -> argparse.ArgumentParser:
    """``sb3-cpl``'s parser, built from :data:`ZOO_COMMANDS` and :data:`COMMANDS`."""
    parser = argparse.ArgumentParser(prog="sb3-cpl", description="Contrastive Preference Learning for Stable-Baselines3")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, text in ZOO_COMMANDS.items():  # parsed by rl-zoo3 itself, see main()
        sub.add_parser(name, help=text, add_help=False)
    for name, command in COMMANDS.items():
        _add_command(sub, name, command, f"sb3-cpl {name}", f"sb3-cpl {name}")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``sb3-cpl``.

    :param argv: the arguments (default: ``sys.argv[1:]``)
    :return: the exit status
    """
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
