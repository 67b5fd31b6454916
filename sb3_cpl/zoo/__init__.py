"""rl-zoo3 glue: this package's algorithms in rl-zoo3's ``ALGOS``, its hyperparameter files and optuna samplers.

``train.py`` / ``enjoy.py`` at the repository root and ``sb3-cpl train|enjoy`` call :func:`train` and
:func:`enjoy`, which register the algorithms, point rl-zoo3 at ``sb3_cpl/hyperparams/<algo>.yml`` (unless
``--conf-file`` is given; a source checkout also has them at the top level: ``hyperparams/``, a link to that
folder) and hand over to rl-zoo3's own experiment manager, logs, callbacks and optuna.

The commands that read a run someone else made (``enjoy``, ``record``, ``train -i``) read it safely unless
``--trust-files`` is given: yaml's safe loader, ``load_safe`` for the model, no pickle (see :mod:`sb3_cpl.zoo.trust`).
"""

from __future__ import annotations

import ast
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sb3_cpl.zoo.samplers import SAMPLERS
from sb3_cpl.zoo.trust import pop_trust_flag, safe_files

HYPERPARAMS_DIR = Path(__file__).resolve().parent.parent / "hyperparams"
#: default ``--eval-freq`` per algorithm (in its timesteps: gradient steps, or online transitions for ppo_rlhf)
EVAL_FREQ = {"ppo_rlhf": 10_000}


def algorithms() -> dict[str, Any]:
    """The algorithms this package adds to rl-zoo3, by ``--algo`` name."""
    from sb3_cpl import CPL, IPL, PIQL, PPL, PPORLHF, PT, SFT

    algos: dict[str, Any] = {
        "cpl": CPL, "sft": SFT, "piql": PIQL, "pt": PT, "ppo_rlhf": PPORLHF, "ppl": PPL, "ipl": IPL,
    }  # fmt: skip
    return algos


def register() -> None:
    """Add the algorithms to ``rl_zoo3.utils.ALGOS`` and their samplers to ``HYPERPARAMS_SAMPLER`` (idempotent)."""
    import rl_zoo3.hyperparams_opt
    import rl_zoo3.utils

    import sb3_cpl  # noqa: F401  (registers the environments)

    rl_zoo3.utils.ALGOS.update(algorithms())
    rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER.update(SAMPLERS)


def _spells(arg: str, name: str) -> bool:
    """Whether ``arg`` (before any ``=``) is ``name`` or an abbreviation argparse takes for it (``--eval-f``)."""
    head = arg.split("=", 1)[0]
    return head == name or (name.startswith("--") and len(head) > 3 and head.startswith("--") and name.startswith(head))


def _option_index(argv: Sequence[str], *names: str) -> int | None:
    """The index of the last use of an option (rl-zoo3's argparse keeps the last value)."""
    for i in reversed(range(len(argv))):
        if any(_spells(argv[i], name) for name in names):
            return i
    return None


def _option(argv: Sequence[str], *names: str) -> str | None:
    i = _option_index(argv, *names)
    if i is None:
        return None
    if "=" in argv[i]:
        return argv[i].split("=", 1)[1]
    return argv[i + 1] if i + 1 < len(argv) else None


def _with_defaults(argv: Sequence[str]) -> list[str]:
    """Point rl-zoo3 at this package's hyperparameter file for the chosen algorithm unless one is given,
    and set the evaluation defaults of offline training (``--eval-freq 1000 --eval-episodes 25 --num-threads 1``).

    ``--conf-file NAME`` with NAME a packaged preset (e.g. ``cpl_gpu``) is resolved to its file.
    """
    args = list(argv)
    algo = _option(args, "--algo") or "ppo"
    # rl-zoo3's own defaults (evaluate every 25,000 steps, 5 episodes, all CPU threads) suit long online RL runs;
    # offline runs are 10k steps, so evaluate more often, over 25 episodes (the paper's protocol), on one thread
    # (small networks on a shared 2-core CPU run faster on one thread than on two).
    if _option(args, "--eval-freq") is None:
        args += ["--eval-freq", str(EVAL_FREQ.get(algo, 1000))]
    if _option(args, "--eval-episodes") is None:
        args += ["--eval-episodes", "25"]
    if _option(args, "--num-threads") is None:
        args += ["--num-threads", "1"]
    given = _option(args, "--conf-file", "-conf", "--conf")
    if given is None:
        conf = HYPERPARAMS_DIR / f"{algo}.yml"
        if conf.is_file():
            args += ["--conf-file", str(conf)]
    elif not os.path.exists(given) and (HYPERPARAMS_DIR / f"{given}.yml").is_file():  # a packaged preset: cpl_gpu
        i = _option_index(args, "--conf-file", "-conf", "--conf")
        assert i is not None  # _option found it
        if "=" in args[i]:
            args[i] = f"{args[i].split('=', 1)[0]}={HYPERPARAMS_DIR / given}.yml"
        else:
            args[i + 1] = str(HYPERPARAMS_DIR / f"{given}.yml")
    return args


def _check_env_option(argv: Sequence[str]) -> None:
    """An unknown ``--env`` id fails here with the closest registered ids (rl-zoo3's enjoy would report a missing folder).

    Skipped with ``--gym-packages``: those register their ids when rl-zoo3 imports them.
    """
    env_id = _option(argv, "--env")
    if env_id is not None and not any(a.startswith("--gym") for a in argv):
        from sb3_cpl.envs.registry import check_env_id

        check_env_id(env_id)


def _run(module_main: Any, prog: str, argv: Sequence[str]) -> None:
    _check_env_option(argv)
    saved = sys.argv
    sys.argv = [prog, *argv]
    try:
        module_main()
    finally:
        sys.argv = saved


def train(argv: Sequence[str] | None = None) -> None:
    """rl-zoo3's ``train.py`` with this package's algorithms and hyperparameters; prints a final success line.

    Besides rl-zoo3's options: ``--pref-data NAME_OR_PATH`` (the dataset, as ``-params pref_data:...``), and
    ``-params pref_data:mine.npz`` / ``reward_model:fit.pt`` take a plain path or name (rl-zoo3 evaluates the
    values of ``-params`` as Python; these two are quoted for it).

    :param argv: command-line arguments (default: ``sys.argv[1:]``)
    """
    register()
    import rl_zoo3.train

    from sb3_cpl.zoo import experiment

    given, trust = pop_trust_flag(with_pref_data_option(sys.argv[1:] if argv is None else argv))
    args = _with_defaults(given)
    experiment.LAST_RUN = None
    # models=True always: argparse also takes `-iPATH` and abbreviations (`--trained PATH`), so whether a model is
    # loaded cannot be told from the arguments; and rl-zoo3 reads `<env>/vecnormalize.pkl` from the working directory
    with experiment.our_experiment_manager(), safe_files(trust, models=True):
        _run(rl_zoo3.train.train, "train.py", args)
    run = experiment.LAST_RUN
    if run is not None and not run.optimize_hyperparameters:
        print(final_evaluation_line(run.save_path, run.eval_freq, run.n_timesteps))


def enjoy(argv: Sequence[str] | None = None) -> None:
    """rl-zoo3's ``enjoy.py`` (evaluate or render a saved policy) with this package's algorithms.

    :param argv: command-line arguments (default: ``sys.argv[1:]``)
    """
    register()
    import rl_zoo3.enjoy

    args, trust = pop_trust_flag(sys.argv[1:] if argv is None else argv)
    with safe_files(trust):
        _run(rl_zoo3.enjoy.enjoy, "enjoy.py", args)


def record_video(argv: Sequence[str] | None = None) -> None:
    """rl-zoo3's ``record_video`` (an mp4 of a saved policy) with this package's algorithms.

    Meta-World renders offscreen through MuJoCo: set ``MUJOCO_GL=egl`` on a GPU machine, ``MUJOCO_GL=osmesa``
    on a CPU-only one (needs the OSMesa library, e.g. Debian's ``libosmesa6``).

    :param argv: command-line arguments (default: ``sys.argv[1:]``), e.g.
        ``--algo cpl --env drawer-open-v2 -f logs/ -n 1000 -o videos/``
    """
    import runpy

    register()
    args, trust = pop_trust_flag(sys.argv[1:] if argv is None else argv)
    _check_env_option(args)
    saved = sys.argv
    sys.argv = ["record_video.py", *args]
    try:
        with safe_files(trust):
            runpy.run_module("rl_zoo3.record_video", run_name="__main__")
    finally:
        sys.argv = saved


def load_from_hub(argv: Sequence[str] | None = None) -> None:
    """rl-zoo3's ``load_from_hub`` (a model repository of the Hugging Face Hub into a zoo log folder) with this
    package's algorithms registered, e.g. ``--algo cpl --env PointGoal-v0 -orga <user> -f logs/``.

    :param argv: command-line arguments (default: ``sys.argv[1:]``)
    """
    import runpy

    register()
    saved = sys.argv
    sys.argv = ["load_from_hub.py", *(sys.argv[1:] if argv is None else argv)]
    try:
        runpy.run_module("rl_zoo3.load_from_hub", run_name="__main__")
    finally:
        sys.argv = saved


def final_evaluation_line(run_folder: str, eval_freq: int, n_timesteps: int) -> str:
    """The last evaluation (success rate and return) of the run in ``run_folder``, or why there is none.

    :param run_folder: the run's log folder (``logs/<algo>/<env>_<id>``)
    :param eval_freq: the run's evaluation period (steps; 0 or less: no evaluation)
    :param n_timesteps: the run's training steps
    """
    import numpy as np

    path = os.path.join(run_folder, "evaluations.npz")
    evals = np.load(path) if os.path.isfile(path) else None
    if evals is None or evals["timesteps"].size == 0:
        if eval_freq <= 0:
            why = "evaluation is off (--eval-freq 0)"
        elif eval_freq > n_timesteps:
            why = f"it evaluates every {eval_freq} steps (--eval-freq) and trained {n_timesteps} (-n)"
        else:
            why = f"it stopped before its first evaluation (step {eval_freq})"
        return f"No evaluation in this run ({run_folder}): {why}"
    line = f"Final evaluation ({path}): step {int(evals['timesteps'][-1])}, return {evals['results'][-1].mean():.2f}"
    if "successes" in evals.files and evals["successes"].size:
        success = evals["successes"].mean(axis=1)
        line += f", success rate {100 * success[-1]:.1f}% (best {100 * success.max():.1f}%)"
    return line


#: ``-params`` keys whose value is a path or a name: a plain value is quoted for rl-zoo3's ``eval``
PATH_PARAMS = ("pref_data", "reward_model")
_PARAMS_FLAGS = ("-params", "--hyperparams")


def _quote_path_param(token: str) -> str:
    key, sep, value = token.partition(":")
    if not sep or key not in PATH_PARAMS:
        return token
    try:
        literal = ast.literal_eval(value)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        literal = ...
    if isinstance(literal, str) or literal is None:
        return token  # already quoted ('mine.npz'), or None
    return f"{key}:{value!r}"


def _is_params_flag(arg: str) -> bool:
    """``-params``, ``--hyperparams`` or an abbreviation argparse accepts for it (``--hyper``)."""
    return arg in _PARAMS_FLAGS or (arg.startswith("--hy") and "--hyperparams".startswith(arg))


def with_pref_data_option(argv: Sequence[str]) -> list[str]:
    """``--pref-data X`` -> ``pref_data:X`` in ``-params``; plain paths/names of :data:`PATH_PARAMS` quoted.

    rl-zoo3 keeps one ``-params`` dict (a later ``-params`` replaces an earlier one), so the value joins the last one.

    :param argv: the command line of ``train``
    :raises ValueError: ``--pref-data`` without a value
    """
    args: list[str] = []
    pref_data: str | None = None
    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg == "--pref-data":
            if i + 1 >= len(argv) or argv[i + 1].startswith("-"):
                raise ValueError("--pref-data needs a value: a dataset .npz path or a name (toy, drawer-open-dense, ...)")
            pref_data, i = argv[i + 1], i + 2
            continue
        if arg.startswith("--pref-data="):
            pref_data, i = arg.split("=", 1)[1], i + 1
            continue
        args.append(arg)
        i += 1
    in_params = False
    for j, arg in enumerate(args):
        if _is_params_flag(arg):
            in_params = True
        elif arg.startswith("-") and not arg[1:2].isdigit():
            in_params = False
        elif in_params:
            args[j] = _quote_path_param(arg)
    if pref_data is not None:
        if any(a.startswith("pref_data:") for a in args):
            raise ValueError("the dataset is given twice: --pref-data and -params pref_data:...; keep one")
        token = _quote_path_param(f"pref_data:{pref_data}")
        flag = next((j for j in reversed(range(len(args))) if _is_params_flag(args[j])), None)
        if flag is None:
            args += ["-params", token]
        else:
            args.insert(flag + 1, token)
    return args


#: set to 1 to see the full traceback of an error of the zoo commands
DEBUG_ENV = "SB3_CPL_DEBUG"
#: errors that come from what the user asked for (a path, a name, a value): shown without their type
USER_ERRORS = (ValueError, FileNotFoundError, NotADirectoryError, IsADirectoryError, PermissionError, AssertionError)


def error_line(prog: str, error: BaseException) -> str:
    """The one-line message of an error of a zoo command: ``<prog>: error: <message>``.

    :param prog: the command (``train.py``, ``sb3-cpl train``, ...)
    :param error: the exception
    """
    message = " ".join(str(error).split()) or type(error).__name__
    if "tensorboard" in message.lower() and "not installed" in message.lower():
        message += " (pip install 'sb3_cpl[tb]')"
    if isinstance(error, (NameError, SyntaxError)):
        message = (
            f"{type(error).__name__}: {message} (rl-zoo3 reads -params values as Python: quote text as "
            "key:\"'text'\"; pref_data and reward_model take a plain path)"
        )
    elif isinstance(error, (ImportError, KeyError)):
        message = f"{type(error).__name__}: {message}"
    elif not isinstance(error, USER_ERRORS):
        message = f"{type(error).__name__}: {message} ({DEBUG_ENV}=1 shows the traceback)"
    return f"{prog}: error: {message}"


def run_command(command: Any, prog: str, argv: Sequence[str] | None = None) -> int:
    """Run a zoo command; an error prints one line (:func:`error_line`) on stderr and gives exit status 1,
    unless ``SB3_CPL_DEBUG=1`` (then the traceback is raised as it is).

    :param command: :func:`train`, :func:`enjoy` or :func:`record_video`
    :param prog: the command's name in the message
    :param argv: its arguments (default: ``sys.argv[1:]``)
    :return: the exit status
    """
    try:
        command(argv)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Exception as e:
        if os.environ.get(DEBUG_ENV, "") not in ("", "0"):
            raise
        print(error_line(prog, e), file=sys.stderr)
        return 1
    return 0
