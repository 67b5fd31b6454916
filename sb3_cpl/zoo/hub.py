"""``sb3-cpl push``: a zoo run as a Hugging Face Hub model repository (the files of rl-zoo3's ``push_to_hub``).

:func:`write_repo_folder` writes the folder (no network): ``<algo>-<env>.zip`` (the model), ``config.yml``,
``args.yml``, ``env_kwargs.yml`` (the run's), ``evaluations.npz``, ``train_eval_metrics.zip`` (evaluations and
monitor files), ``results.json`` (the last evaluation) and ``README.md`` (the model card, with the Hub's header).
:func:`push` uploads that folder with ``huggingface_hub`` (``huggingface-cli login`` first). The file names
follow rl-zoo3's, so
``sb3-cpl load-from-hub --algo cpl --env <env> -orga <you> -f logs/`` (rl-zoo3's ``load_from_hub`` with this
package's algorithms registered) puts it into a zoo log folder where ``sb3-cpl enjoy`` finds it.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

#: the run files copied into the repository, from ``<run>/<env>/``
RUN_FILES = ("config.yml", "args.yml", "env_kwargs.yml")
#: the files of the folder besides the model ``<algo>-<env>.zip`` (what :func:`write_repo_folder` writes)
FOLDER_FILES = (*RUN_FILES, "evaluations.npz", "train_eval_metrics.zip", "results.json", "README.md")
#: a Hub user, organisation or repository name: letters, digits, '-', '_', '.'; no '--' or '..'; not starting or
#: ending with '-' or '.'; at most 96 characters
_HUB_NAME = re.compile(r"^(?![-.])(?!.*(--|\.\.))[A-Za-z0-9_.-]{1,96}(?<![-.])$")


def check_hub_name(value: str | None, option: str) -> None:
    """Refuse a Hub user / organisation / repository name the Hub would refuse (it goes into the model card too).

    :param value: the name
    :param option: the option that gave it (for the message)
    :raises ValueError: naming the option, the rule and the value
    """
    if not isinstance(value, str) or not _HUB_NAME.match(value):
        raise ValueError(
            f"{option} must be a Hub name: 1-96 letters, digits, '-', '_' or '.', not starting or ending with '-' "
            f"or '.', without '--' or '..'; got {value!r}"
        )


def _run_folder(log_folder: str, algo: str, env_id: str, exp_id: int) -> Path:
    base = Path(log_folder) / algo
    if exp_id == 0:  # the latest run with a final model (a run that failed early leaves an empty folder)
        runs = sorted(
            (p for p in base.glob(f"{env_id}_*") if p.name[len(env_id) + 1 :].isdigit() and (p / f"{env_id}.zip").is_file()),
            key=lambda p: int(p.name[len(env_id) + 1 :]),
        )
        if not runs:
            raise FileNotFoundError(f"no finished run of {algo} on {env_id} under {base}/ (train one first)")
        return runs[-1]
    run = base / f"{env_id}_{exp_id}"
    if not run.is_dir():
        raise FileNotFoundError(f"{run}: no such run folder (--exp-id {exp_id})")
    return run


def last_evaluation(run: Path) -> dict[str, Any]:
    """``results.json`` of a run: the last evaluation's step, mean and std return, success rate, episodes.

    :param run: the run folder
    :raises ValueError: when the run has no evaluation
    """
    path = run / "evaluations.npz"
    if not path.is_file():
        raise ValueError(f"{run}: no evaluations.npz; train with --eval-freq <= -n so that the card has results")
    evals = np.load(path)
    if evals["timesteps"].size == 0:
        raise ValueError(f"{path}: no evaluation in it")
    returns = np.asarray(evals["results"][-1], dtype=np.float64)
    out: dict[str, Any] = {
        "step": int(evals["timesteps"][-1]),
        "mean_reward": round(float(returns.mean()), 4),
        "std_reward": round(float(returns.std()), 4),
        "n_eval_episodes": int(returns.size),
    }
    if "successes" in evals.files and evals["successes"].size:
        out["success_rate"] = round(float(np.mean(evals["successes"][-1])), 4)
    return out


def model_card(
    algo: str, env_id: str, organization: str, results: dict[str, Any], hyperparams: str, repo_name: str | None = None
) -> str:
    """The repository's ``README.md``: the Hub metadata header (tags, model-index) and how to use the model.

    :param algo: the ``--algo`` name
    :param env_id: the env id
    :param organization: the Hub user or organisation
    :param results: :func:`last_evaluation`
    :param hyperparams: the run's ``config.yml`` text
    :param repo_name: the repository's name when it is not ``<algo>-<env>`` (the load command names it)
    """
    from sb3_cpl.zoo import algorithms

    class_name = algorithms()[algo].__name__
    metrics = [
        f"      - type: mean_reward\n        value: {results['mean_reward']:.2f} +/- {results['std_reward']:.2f}\n"
        "        name: mean_reward\n        verified: false"
    ]
    if "success_rate" in results:
        metrics.append(
            f"      - type: success_rate\n        value: {100 * results['success_rate']:.1f}\n"
            "        name: success_rate (%)\n        verified: false"
        )
    header = "\n".join(
        [
            "---",
            "library_name: stable-baselines3",
            "tags:",
            f"- {env_id}",
            "- deep-reinforcement-learning",
            "- reinforcement-learning",
            "- stable-baselines3",
            "- sb3-cpl",
            "- preference-learning",
            "model-index:",
            f"- name: {class_name}",
            "  results:",
            "  - task:",
            "      type: reinforcement-learning",
            "      name: reinforcement-learning",
            "    dataset:",
            f"      name: {env_id}",
            f"      type: {env_id}",
            "    metrics:",
            *metrics,
            "---",
        ]
    )
    success = f", success rate {100 * results['success_rate']:.1f}%" if "success_rate" in results else ""
    name_option = f" -name {repo_name}" if repo_name else ""
    push_option = name_option.replace("-name", "--repo-name")
    return f"""{header}

# **{class_name}** agent on **{env_id}**

A **{class_name}** policy trained with sb3_cpl (Contrastive Preference Learning and baselines for
Stable-Baselines3) through the [RL Zoo](https://github.com/DLR-RM/rl-baselines3-zoo). Last evaluation: step
{results["step"]}, return {results["mean_reward"]:.2f} +/- {results["std_reward"]:.2f} over
{results["n_eval_episodes"]} episodes{success}.

## Usage

```bash
pip install "sb3_cpl[zoo]"
sb3-cpl load-from-hub --algo {algo} --env {env_id} -orga {organization}{name_option} -f logs/
sb3-cpl enjoy --algo {algo} --env {env_id} -f logs/ --no-render
```

or in Python (`load_safe` unpickles nothing, so it is the loader for a downloaded file; it needs no dataset):

```python
from sb3_cpl import {class_name}
model = {class_name}.load_safe("{algo}-{env_id}.zip", "{env_id}")
```

## Training

```bash
sb3-cpl train --algo {algo} --env {env_id}
sb3-cpl push --algo {algo} --env {env_id} -f logs/ -orga {organization}{push_option}
```

## Hyperparameters (config.yml)

```yaml
{hyperparams.strip()}
```
"""


def write_repo_folder(
    log_folder: str,
    algo: str,
    env_id: str,
    out: str | os.PathLike,
    organization: str,
    exp_id: int = 0,
    repo_name: str | None = None,
) -> Path:
    """Write the repository folder of a run (no network). The run's files replace an earlier call's; a run file
    (``config.yml``, ``args.yml``) this run lacks is removed, so no other run's file is uploaded with it.

    :param log_folder: rl-zoo3's ``-f`` folder
    :param algo: the ``--algo`` name
    :param env_id: the env id
    :param out: the folder to write (created; files of an earlier call are replaced)
    :param organization: the Hub user or organisation (for the card's commands)
    :param exp_id: the run id (0: the latest with a final model)
    :param repo_name: the repository's name when it is not ``<algo>-<env>`` (for the card's load command)
    :return: the folder
    """
    from sb3_cpl.io.save_util import check_saved_by
    from sb3_cpl.zoo import algorithms

    check_hub_name(organization, "-orga/--organization")
    if repo_name is not None:
        check_hub_name(repo_name, "-name/--repo-name")
    run = _run_folder(log_folder, algo, env_id, exp_id)
    model = run / f"{env_id}.zip"
    if not model.is_file():
        raise FileNotFoundError(f"{model}: the run has no final model (was it interrupted?)")
    cls = algorithms()[algo]
    check_saved_by(model, cls.__name__, getattr(cls, "_legacy_key", None))  # a model of this algorithm, not any file
    results = last_evaluation(run)
    folder = Path(out)
    here, there = folder.resolve(), run.resolve()
    if here == there or there in here.parents or here in there.parents:
        raise ValueError(f"--local-dir {folder}: it holds or lies inside the run folder {run}: give a folder of its own")
    model_name = f"{algo}-{env_id}.zip"
    if folder.is_dir():
        foreign = sorted(p.name for p in folder.iterdir() if p.name not in (model_name, *FOLDER_FILES))
        if foreign:
            raise ValueError(
                f"--local-dir {folder}: holds files the push does not write ({', '.join(foreign[:10])}): they would be "
                "uploaded; give an empty folder or remove them"
            )
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(model, folder / model_name)
    shutil.copyfile(run / "evaluations.npz", folder / "evaluations.npz")
    for name in RUN_FILES:
        if (run / env_id / name).is_file():
            shutil.copyfile(run / env_id / name, folder / name)
        elif name == "env_kwargs.yml":  # rl-zoo3's load_from_hub downloads it
            (folder / name).write_text("{}\n")
        else:
            (folder / name).unlink(missing_ok=True)  # an earlier run's, not this one's
    with zipfile.ZipFile(folder / "train_eval_metrics.zip", "w") as zf:  # what load_from_hub unpacks into the run
        for path in sorted([run / "evaluations.npz", *run.glob("*monitor.csv")]):
            zf.write(path, path.name)
    config = (run / env_id / "config.yml").read_text() if (run / env_id / "config.yml").is_file() else "{}"
    (folder / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    (folder / "README.md").write_text(model_card(algo, env_id, organization, results, config, repo_name))
    return folder


def repo_id(organization: str, algo: str, env_id: str, repo_name: str | None = None) -> str:
    """``<organization>/<repo_name or algo-env>``, rl-zoo3's naming (each part checked against the Hub's rules)."""
    name = repo_name or f"{algo}-{env_id}"
    check_hub_name(organization, "-orga/--organization")
    check_hub_name(name, "-name/--repo-name" if repo_name else "the repository name <algo>-<env>")
    return f"{organization}/{name}"


def push(folder: str | os.PathLike, repo: str, commit_message: str = "Upload sb3_cpl model", private: bool = False) -> str:
    """Create the Hub repository (if needed) and upload ``folder`` to it.

    :param folder: :func:`write_repo_folder`'s folder
    :param repo: ``<organization>/<name>``
    :param commit_message: the commit's message
    :param private: create a private repository
    :return: the repository's URL
    """
    try:
        from huggingface_hub import HfApi
    except ImportError as e:
        raise ImportError("sb3-cpl push needs huggingface_hub: pip install 'sb3_cpl[hub]'") from e
    names = sorted(p.name for p in Path(folder).iterdir())
    allowed = [n for n in names if n in FOLDER_FILES or n.endswith(".zip")]
    if names != allowed or not any(n.endswith(".zip") and n != "train_eval_metrics.zip" for n in names):
        raise ValueError(
            f"{folder}: not a folder written by write_repo_folder (files {', '.join(names[:10]) or 'none'}): not uploaded"
        )
    api = HfApi()
    url = api.create_repo(repo_id=repo, exist_ok=True, private=private)
    api.upload_folder(repo_id=repo, folder_path=str(folder), commit_message=commit_message, allow_patterns=allowed)
    return str(url)
