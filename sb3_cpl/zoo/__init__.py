"""rl-zoo3 glue: this package's algorithms in rl-zoo3's ``ALGOS``, its hyperparameter files and optuna samplers.

``train.py`` / ``enjoy.py`` at the repository root and ``sb3-cpl train|enjoy`` call :func:`train` and
:func:`enjoy`, which register the algorithms, point rl-zoo3 at ``sb3_cpl/hyperparams/<algo>.yml`` (unless
``--conf-file`` is given; a source checkout also has them at the top level: ``hyperparams/``, a link to that
folder) and hand over to rl-zoo3's own experiment manager, logs, callbacks and optuna.

The commands that read a run someone else made (``enjoy``, ``record``, ``train -i``) read it safely unless
``--trust-files`` is given: yaml's safe loader, ``load_safe`` for the model, no pickle (see :mod:`sb3_cpl.zoo.trust`).
"""

from __future__ import annotations

import glob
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
    from sb3_cpl import CPL, PIQL, PPORLHF, SFT

    algos: dict[str, Any] = {"cpl": CPL, "sft": SFT, "piql": PIQL, "ppo_rlhf": PPORLHF}
    return algos


def register() -> None:
    """Add the algorithms to ``rl_zoo3.utils.ALGOS`` and their samplers to ``HYPERPARAMS_SAMPLER`` (idempotent)."""
    import rl_zoo3.hyperparams_opt
    import rl_zoo3.utils

    import sb3_cpl  # noqa: F401  (registers the environments)

    rl_zoo3.utils.ALGOS.update(algorithms())
    rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER.update(SAMPLERS)


def _option(argv: Sequence[str], *names: str) -> str | None:
    for i, arg in enumerate(argv):
        for name in names:
            if arg == name and i + 1 < len(argv):
                return argv[i + 1]
            if arg.startswith(name + "="):
                return arg.split("=", 1)[1]
    return None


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
        i = next(i for i, a in enumerate(args) if a in ("--conf-file", "-conf", "--conf") or a.startswith("--conf-file="))
        if args[i].startswith("--conf-file="):
            args[i] = f"--conf-file={HYPERPARAMS_DIR / given}.yml"
        else:
            args[i + 1] = str(HYPERPARAMS_DIR / f"{given}.yml")
    return args


def _check_env_option(argv: Sequence[str]) -> None:
    """An unknown ``--env`` id fails here with the closest registered ids (rl-zoo3's enjoy would report a missing folder).

    Skipped with ``--gym-packages``: those register their ids when rl-zoo3 imports them.
    """
    env_id = _option(argv, "--env")
    if env_id is not None and not any(a.startswith("--gym") for a in argv):
        from sb3_cpl.common.checks import check_env_id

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

    :param argv: command-line arguments (default: ``sys.argv[1:]``)
    """
    register()
    import rl_zoo3.train

    given, trust = pop_trust_flag(sys.argv[1:] if argv is None else argv)
    args = _with_defaults(given)
    with safe_files(trust, models=_option(args, "-i", "--trained-agent") not in (None, "")):
        _run(rl_zoo3.train.train, "train.py", args)
    if _option(args, "-optimize", "--optimize-hyperparameters") is None and "-optimize" not in args:
        print_final_evaluation(
            _option(args, "-f", "--log-folder") or "logs", _option(args, "--algo") or "ppo", _option(args, "--env")
        )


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


def print_final_evaluation(log_folder: str, algo: str, env_id: str | None) -> None:
    """Print the last evaluation (success rate and return) of the newest run of ``algo`` on ``env_id``."""
    import numpy as np

    pattern = os.path.join(log_folder, algo, f"{env_id or '*'}_*", "evaluations.npz")
    runs = sorted(glob.glob(pattern), key=os.path.getmtime)
    if not runs:
        return
    evals = np.load(runs[-1])
    if evals["timesteps"].size == 0:
        return
    line = f"Final evaluation ({runs[-1]}): step {int(evals['timesteps'][-1])}, return {evals['results'][-1].mean():.2f}"
    if "successes" in evals.files and evals["successes"].size:
        success = evals["successes"].mean(axis=1)
        line += f", success rate {100 * success[-1]:.1f}% (best {100 * success.max():.1f}%)"
    print(line)
