"""The rl-zoo3 front door: train.py / enjoy.py end to end, the hyperparameter files, the samplers."""

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import optuna
import pytest
import yaml
from stable_baselines3.common.evaluation import evaluate_policy

pytest.importorskip("rl_zoo3")

from sb3_cpl import CPL, PreferenceDataset  # noqa: E402
from sb3_cpl.data.named import known_names  # noqa: E402
from sb3_cpl.data.toy import make_point_dataset  # noqa: E402
from sb3_cpl.io.safe_load import constructor_names  # noqa: E402
from sb3_cpl.zoo import HYPERPARAMS_DIR, algorithms, register  # noqa: E402
from sb3_cpl.zoo.samplers import SAMPLERS  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def _run(script: str, *args: str, cwd: Path) -> str:
    out = subprocess.run([sys.executable, str(ROOT / script), *args], cwd=cwd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return out.stdout


def test_train_then_enjoy_end_to_end(tmp_path):
    stdout = _run(
        "train.py", "--algo", "cpl", "--env", "PointGoal-v0", "-n", "300", "--eval-freq", "150", "--save-freq", "150",
        "--eval-episodes", "3", "--num-threads", "1", "-params", "bc_steps:100", "lr_warmup_steps:50", cwd=tmp_path,
    )  # fmt: skip
    run = tmp_path / "logs" / "cpl" / "PointGoal-v0_1"
    assert "Final evaluation" in stdout and "success rate" in stdout
    config = dict(yaml.unsafe_load((run / "PointGoal-v0" / "config.yml").read_text()))
    assert config["bc_steps"] == 100 and config["pref_data"] == "toy"
    evals = np.load(run / "evaluations.npz")
    assert evals["timesteps"].tolist() == [150, 300] and evals["successes"].shape == (2, 3)
    model = CPL.load(run / "PointGoal-v0.zip")
    assert model.bc_steps == 100 and model.num_timesteps == 300
    mean, _ = evaluate_policy(model, gym.make("PointGoal-v0"), n_eval_episodes=2, warn=False)
    assert np.isfinite(mean)
    enjoy = ["enjoy.py", "--algo", "cpl", "--env", "PointGoal-v0", "-f", "logs/", "--no-render"]
    assert "Success rate:" in _run(*enjoy, "-n", "100", cwd=tmp_path)
    assert "Episodes" in _run(*enjoy, "-n", "50", "--load-best", cwd=tmp_path)
    assert "rl_model_150_steps" in _run(*enjoy, "-n", "50", "--load-checkpoint", "150", cwd=tmp_path)
    from sb3_cpl.cli import main

    main(
        [
            "record",
            "--algo",
            "cpl",
            "--env",
            "PointGoal-v0",
            "-f",
            str(tmp_path / "logs"),
            "-n",
            "20",
            "-o",
            str(tmp_path / "vid"),
        ]
    )
    assert list((tmp_path / "vid").rglob("*.mp4"))


@pytest.mark.parametrize(
    ("algo", "extra"),
    [
        ("sft", []),
        ("piql", ["-params", "reward_steps:100"]),
        ("pt", ["-params", "reward_steps:50", "reward_kwargs:dict(embed_dim=8, n_heads=1, attn_dim=4)"]),
        ("ppl", []),
        ("ipl", []),
    ],
)
def test_baselines_train_from_the_zoo(tmp_path, algo, extra):
    stdout = _run(
        "train.py", "--algo", algo, "--env", "PointGoal-v0", "-n", "200", "--eval-freq", "200", "--eval-episodes", "2",
        *extra, cwd=tmp_path,
    )  # fmt: skip
    assert "Final evaluation" in stdout
    assert (tmp_path / "logs" / algo / "PointGoal-v0_1" / "PointGoal-v0.zip").is_file()


def test_optimize_with_rdb_storage(tmp_path):
    storage = f"sqlite:///{tmp_path / 'cpl.db'}"
    _run(
        "train.py", "--algo", "cpl", "--env", "PointGoal-v0", "-n", "200", "-optimize", "--n-trials", "2",
        "--n-evaluations", "1", "--eval-episodes", "2", "--storage", storage, "--study-name", "toy",
        "--num-threads", "1", "--no-optim-plots", cwd=tmp_path,
    )  # fmt: skip
    study = optuna.load_study(study_name="toy", storage=storage)
    assert len(study.trials) == 2
    assert {"alpha", "contrastive_bias", "learning_rate", "bc_fraction", "batch_size"} <= set(study.trials[0].params)
    for trial in (0, 1):  # retrain a trial: its values, its phase fraction as steps of the trial's -n 200
        _run(
            "train.py", "--algo", "cpl", "--env", "PointGoal-v0", "-n", "20", "--eval-freq", "-1", "--storage", storage,
            "--study-name", "toy", "--trial-id", str(trial), "--num-threads", "1", cwd=tmp_path,
        )  # fmt: skip
        run = sorted((tmp_path / "logs" / "cpl").glob("PointGoal-v0_*"))[-1]
        config = dict(yaml.unsafe_load((run / "PointGoal-v0" / "config.yml").read_text()))
        params = study.trials[trial].params
        assert config["alpha"] == params["alpha"] and config["batch_size"] == params["batch_size"]
        assert config["bc_steps"] == round(params["bc_fraction"] * 200)


def test_top_level_hyperparams_are_the_packaged_files():
    """``hyperparams/`` at the repository's top level (rl-baselines3-zoo's place) holds the packaged yml files, and
    both the default lookup and an explicit ``--conf-file hyperparams/<algo>.yml`` find them."""
    from sb3_cpl.zoo import _with_defaults

    top = ROOT / "hyperparams"
    if not top.is_dir():
        pytest.skip("not a source checkout (an installed wheel has only the packaged folder)")
    assert HYPERPARAMS_DIR == ROOT / "sb3_cpl" / "hyperparams"
    packaged = sorted(p.name for p in HYPERPARAMS_DIR.glob("*.yml"))
    assert packaged == sorted(p.name for p in top.glob("*.yml")) and {"cpl.yml", "ppo_rlhf.yml"} <= set(packaged)
    for name in packaged:
        assert (top / name).read_bytes() == (HYPERPARAMS_DIR / name).read_bytes(), name
    for algo in ("cpl", "sft", "piql", "pt", "ppo_rlhf"):
        args = _with_defaults(["--algo", algo, "--env", "PointGoal-v0"])
        conf = Path(args[args.index("--conf-file") + 1])
        assert conf == HYPERPARAMS_DIR / f"{algo}.yml" and conf.is_file()
        given = ["--algo", algo, "--conf-file", str(top / f"{algo}.yml")]
        assert _with_defaults(given)[:4] == given  # an existing path is passed through to rl-zoo3 as it is
    args = _with_defaults(["--algo", "cpl", "--conf-file", "cpl_gpu"])  # a packaged preset by name
    assert args[3] == str(HYPERPARAMS_DIR / "cpl_gpu.yml")


def test_every_hyperparameter_entry_builds_its_algorithm():
    """Each yml entry parses and constructs its algorithm (small toy data standing in for the entry's dataset)."""
    register()
    algos = algorithms()
    files = sorted(HYPERPARAMS_DIR.glob("*.yml"))
    toy = make_point_dataset(n_episodes=20, n_pairs=200)
    assert {f.stem for f in files} >= {"cpl", "sft"}
    for path in files:
        entries = yaml.safe_load(path.read_text())
        algo = path.stem.removesuffix("_gpu")
        assert algo in algos, path
        names = set(known_names()) | {"auto"}
        for task in ("bin-picking", "button-press", "door-open", "drawer-open", "plate-slide", "sweep-into"):
            for version in ("v2", "v3"):
                assert entries[f"{task}-{version}"]["pref_data"] == f"{task}-dense", (path.name, task)
        assert "default" in entries and all(e["pref_data"] in names for e in entries.values()), path.name
        for env_id, params in entries.items():
            assert "n_timesteps" in params and "policy" in params, (path.name, env_id)
            assert "pref_data" in params, (path.name, env_id)
            kwargs = {k: v for k, v in params.items() if k not in ("n_timesteps", "policy", "pref_data", "env_kwargs")}
            if isinstance(kwargs.get("policy_kwargs"), str):
                kwargs["policy_kwargs"] = eval(kwargs["policy_kwargs"])  # as rl-zoo3 does
            env, data = ("PointGoal-v0", toy) if params["policy"] != "CnnPolicy" else _image_stand_in(env_id)
            model = algos[algo](params["policy"], env, data, **kwargs)
            assert model.policy is not None, (path.name, env_id)


class _Pixels(gym.Env):
    """The spaces of the Meta-World image envs, without rendering (no OpenGL needed)."""

    observation_space = gym.spaces.Box(0, 255, (3, 64, 64), np.uint8)
    action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)


def _image_stand_in(env_id):
    """An env and a small dataset with the spaces of a CnnPolicy entry (the toy image task, or 64x64 Meta-World)."""
    from sb3_cpl.data.toy import make_point_image_dataset

    if env_id == "PointGoalImage-v0":
        return env_id, make_point_image_dataset(n_episodes=20, n_pairs=200)
    rng = np.random.default_rng(0)
    obs = rng.integers(0, 256, (64, 2, 3, 64, 64), dtype=np.uint8)
    action = rng.uniform(-1, 1, (64, 2, 4)).astype(np.float32)
    pairs = np.stack([np.arange(32), np.arange(32, 64)], axis=1)
    label = rng.integers(0, 2, 32).astype(np.float32)
    score = rng.standard_normal(64).astype(np.float32)
    return _Pixels(), PreferenceDataset(obs, action, pairs=pairs, label=label, score=score)


def test_samplers_return_constructor_arguments():
    for name, sampler in SAMPLERS.items():
        trial = optuna.trial.FixedTrial(
            {"alpha": 0.1, "contrastive_bias": 0.5, "learning_rate": 1e-3, "bc_fraction": 0.0, "batch_size": 16,
             "bc_data": "all", "reward_fraction": 0.1, "expectile": 0.7, "beta": 1.0, "beta_kl": 1.0,
             "n_steps": 256, "ent_coef": 1e-4, "kl_coef": 1.0, "gamma": 0.99, "chi2_coef": 1.0,
             "embed_dim": 32, "n_layers": 1, "reward_learning_rate": 1e-3, "ema_decay": 0.99}
        )  # fmt: skip
        params = sampler(trial, 2, 1, {"n_timesteps": 1000})
        ppo_args = {"n_steps", "ent_coef"} if name == "ppo_rlhf" else set()  # PPO's, through **ppo_kwargs
        assert params and set(params) <= set(constructor_names(algorithms()[name])) | ppo_args


#: the per-task entries chosen by the tuning (benchmark.md section 17: a study's best trial whose 3-seed check has a
#: higher final success than the default's and no more collapses): (algo, task) -> (folder of the 3-seed check under
#: ``benchmarks/results/defaults``, what the entry sets beyond the study's best trial)
TUNED = {
    ("cpl", "door-open"): ("tuned_ema", {"ema_decay": 0.99}),  # the best trial + the default block's EMA (part 4)
    ("sft", "button-press"): ("tuned", {}),
    ("sft", "drawer-open"): ("tuned", {}),
}


def _zoo_params(items: list[str]) -> dict:
    """``train.py -params`` items (``key:value``) as a dict of Python values."""
    return {key: yaml.safe_load(value) for key, value in (item.split(":", 1) for item in items)}


@pytest.mark.parametrize(("algo", "task"), sorted(TUNED))
def test_tuned_entries_are_the_checked_candidates_and_build(algo, task):
    """A tuned entry is its study's best trial (``benchmarks/results/defaults/tune``, chosen by the script's own
    ``best_and_default``) plus the listed changes, exactly the candidate of its 3-seed check; it sets nothing else
    beyond the default block, and it builds with those values."""
    import importlib.util
    import inspect
    import json

    repo = HYPERPARAMS_DIR.parent.parent
    spec = importlib.util.spec_from_file_location("tune_defaults", repo / "benchmarks" / "tune_defaults.py")
    tune = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tune)
    root = repo / "benchmarks" / "results" / "defaults"
    folder, extra = TUNED[(algo, task)]
    study = json.loads((root / "tune" / f"{task}_{algo}.json").read_text())
    best = tune.best_and_default(study)[0]
    assert not best["packaged_default"], "a study whose best trial is the default gives no entry"
    params = _zoo_params(tune.as_zoo_params(best["params"], study["protocol"]["n_timesteps"])) | extra
    for seed in (0, 1, 2):
        check = json.loads((root / folder / task / f"{algo}_s{seed}.json").read_text())["command"]
        assert _zoo_params(check.split(" -params ")[1].split()) == params
    entries = yaml.safe_load((HYPERPARAMS_DIR / f"{algo}.yml").read_text())
    cls = algorithms()[algo]
    class_defaults = {k: p.default for k, p in inspect.signature(cls).parameters.items()} | cls.option_defaults()
    for env_id in (f"{task}-v2", f"{task}-v3"):
        entry = entries[env_id]
        assert {k: entry.get(k, class_defaults.get(k)) for k in params} == params
        changed = {k for k, v in entry.items() if entries["default"].get(k) != v and k != "pref_data"}
        assert changed <= set(params), f"{env_id} sets more than the checked candidate: {changed - set(params)}"
        kwargs = {k: v for k, v in entry.items() if k not in ("n_timesteps", "policy", "pref_data")}
        kwargs["policy_kwargs"] = eval(kwargs["policy_kwargs"])  # as rl-zoo3 does
        model = cls("MlpPolicy", "PointGoal-v0", make_point_dataset(n_episodes=20, n_pairs=200), **kwargs)
        assert {k: getattr(model, k) for k in params} == params


@pytest.mark.parametrize("algo", ["cpl", "sft"])
def test_untuned_paper_tasks_keep_the_default_block(algo):
    """Where the tuning kept the default (its best trial was the default, or the 3-seed check did not beat it), the
    paper task's entries are the ``default`` block with their dataset, nothing else."""
    entries = yaml.safe_load((HYPERPARAMS_DIR / f"{algo}.yml").read_text())
    tasks = ("bin-picking", "button-press", "door-open", "drawer-open", "plate-slide", "sweep-into")
    kept = [t for t in tasks if (algo, t) not in TUNED]
    assert kept, "every task tuned: this test then has nothing to check"
    for task in kept:
        for env_id in (f"{task}-v2", f"{task}-v3"):
            assert entries[env_id] == entries["default"] | {"pref_data": f"{task}-dense"}, env_id


def test_defaults_see_the_option_spellings_argparse_accepts():
    from sb3_cpl.zoo import _with_defaults

    args = _with_defaults(["--algo", "cpl", "--eval-f", "200", "--eval-ep", "3"])  # abbreviations
    assert "--eval-freq" not in args and "--eval-episodes" not in args and args[3] == "200"
    for spelling in ("-conf=cpl_gpu", "--conf=cpl_gpu", "--conf-file=cpl_gpu"):
        args = _with_defaults(["--algo", "cpl", spelling])
        assert args[2] == f"{spelling.split('=')[0]}={HYPERPARAMS_DIR / 'cpl_gpu.yml'}", spelling
    args = _with_defaults(["--algo", "sft", "--algo", "cpl"])  # the last value counts, as argparse keeps it
    assert args[args.index("--conf-file") + 1] == str(HYPERPARAMS_DIR / "cpl.yml")


def test_a_study_trial_is_loaded_back_as_the_algorithms_hyperparameters(tmp_path):
    """`--trial-id N`: the sampler replayed on the trial's values, with the budget the trial ran with."""
    from types import SimpleNamespace

    import optuna

    from sb3_cpl.zoo.experiment import ExperimentManager
    from sb3_cpl.zoo.samplers import SAMPLERS

    storage = f"sqlite:///{tmp_path / 's.db'}"
    for algo in ("cpl", "pt"):
        study = optuna.create_study(storage=storage, study_name=algo, direction="maximize")
        sampled = []
        for value in (0.2, 0.9):
            trial = study.ask()
            trial.set_user_attr("n_timesteps", 600)
            sampled.append(SAMPLERS[algo](trial, 0, 1, {}))
            study.tell(trial, value)
        manager = SimpleNamespace(algo=algo, n_timesteps=10_000, n_envs=1)  # another -n now: the trial's 600 counts
        assert ExperimentManager.load_trial(manager, storage, algo, 0) == sampled[0]
        assert ExperimentManager.load_trial(manager, storage, algo, None) == sampled[1]  # the best trial
    assert "reward_kwargs" in sampled[1] and "n_layers" in sampled[1]["reward_kwargs"]  # PT's, back in reward_kwargs
