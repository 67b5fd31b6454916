"""The per-task tuning script ([defaults]): a trial's parameters become the train.py -params of its 3-seed check,
the best trial is picked with ties going to the packaged default, and trial 0 of a study is that default."""

import importlib.util
from pathlib import Path

import optuna

from sb3_cpl.zoo.samplers import sample_cpl_params, sample_sft_params

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("tune_defaults", ROOT / "benchmarks" / "tune_defaults.py")
tune = importlib.util.module_from_spec(spec)
spec.loader.exec_module(tune)


def test_fractions_become_steps_and_strings_stay_quoted():
    items = tune.as_zoo_params({"bc_fraction": 0.2724, "learning_rate": 3e-4, "bc_data": "all", "batch_size": 96}, 10000)
    assert items == ["batch_size:96", "bc_data:'all'", "bc_steps:2724", "learning_rate:0.0003"]


def test_ties_go_to_the_packaged_default():
    result = {
        "trials": [
            {"number": 0, "packaged_default": True, "score": 0.7, "params": {}},
            {"number": 1, "packaged_default": False, "score": 0.7, "params": {}},
            {"number": 2, "packaged_default": False, "score": 0.5, "params": {}},
        ]
    }
    best, default = tune.best_and_default(result)
    assert best["number"] == 0 and default["number"] == 0
    result["trials"][2]["score"] = 0.72
    assert tune.best_and_default(result)[0]["number"] == 2


def test_the_enqueued_defaults_are_what_the_samplers_give_back_and_match_the_yml():
    """Trial 0 of a study replays DEFAULT_PARAMS through the package's samplers: they must be valid there and give
    the packaged ``default`` block's constructor values (bc_steps from the fraction)."""
    import yaml

    from sb3_cpl.zoo import HYPERPARAMS_DIR

    for algo, sampler in (("cpl", sample_cpl_params), ("sft", sample_sft_params)):
        study = optuna.create_study(direction="maximize")
        study.enqueue_trial(tune.DEFAULT_PARAMS[algo])
        trial = study.ask()
        trial.set_user_attr("n_timesteps", 10000)
        sampled = sampler(trial, 4, 1, {})
        yml = yaml.safe_load((HYPERPARAMS_DIR / f"{algo}.yml").read_text())["default"]
        for key, value in sampled.items():
            assert value == yml.get(key, {"bc_steps": 0, "ema_decay": 0.0}.get(key)), (algo, key, value)
