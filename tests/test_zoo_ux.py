"""The zoo's daily flow: the final line of this run, own data as a plain path, success-rate evaluation and
trials, phase fractions in the samplers, progress.csv, one-line errors."""

import csv
import io
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import optuna
import pytest
import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger, make_output_format

pytest.importorskip("rl_zoo3")

from sb3_cpl import CPL  # noqa: E402
from sb3_cpl.data.toy import make_point_dataset  # noqa: E402
from sb3_cpl.io.safe_load import constructor_names  # noqa: E402
from sb3_cpl.zoo import (  # noqa: E402
    algorithms,
    error_line,
    experiment,  # noqa: E402
    final_evaluation_line,
    run_command,
    with_pref_data_option,
)
from sb3_cpl.zoo.samplers import SAMPLERS, budget  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def _run(script, *args, cwd, ok=True, env=None):
    out = subprocess.run(
        [sys.executable, str(ROOT / script), *args], cwd=cwd, capture_output=True, text=True, timeout=300, env=env
    )
    if ok:
        assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return out


# ---------------------------------------------------------------------------------------------- own data
def test_plain_pref_data_paths_are_quoted_for_rl_zoo3():
    assert with_pref_data_option(["-params", "pref_data:mine.npz", "bc_steps:10"]) == [
        "-params",
        "pref_data:'mine.npz'",
        "bc_steps:10",
    ]
    # names with colons, absolute paths, already quoted values and None are kept right
    assert with_pref_data_option(["-params", "pref_data:toy:3"]) == ["-params", "pref_data:'toy:3'"]
    assert with_pref_data_option(["--hyperparams", "pref_data:/a b/x.npz"]) == ["--hyperparams", "pref_data:'/a b/x.npz'"]
    assert with_pref_data_option(["-params", "pref_data:'x.npz'"]) == ["-params", "pref_data:'x.npz'"]
    assert with_pref_data_option(["-params", "reward_model:None"]) == ["-params", "reward_model:None"]
    # other keys stay Python values; a value after another option is not a -params entry
    assert with_pref_data_option(["-params", "alpha:0.5", "--env", "pref_data:x"]) == [
        "-params",
        "alpha:0.5",
        "--env",
        "pref_data:x",
    ]
    # --pref-data joins the one -params dict rl-zoo3 keeps (a second -params would replace the first)
    assert with_pref_data_option(["--pref-data", "d.npz", "-params", "alpha:0.5"]) == [
        "-params",
        "pref_data:'d.npz'",
        "alpha:0.5",
    ]
    assert with_pref_data_option(["--env", "E", "--pref-data=toy"]) == ["--env", "E", "-params", "pref_data:'toy'"]
    # with two -params rl-zoo3 keeps the last dict: the dataset joins that one; --hyper is --hyperparams to argparse
    assert with_pref_data_option(["--pref-data", "d.npz", "-params", "a:1", "-params", "b:2"]) == [
        "-params",
        "a:1",
        "-params",
        "pref_data:'d.npz'",
        "b:2",
    ]
    assert with_pref_data_option(["--hyper", "a:1", "--pref-data", "d.npz"]) == ["--hyper", "pref_data:'d.npz'", "a:1"]
    with pytest.raises(ValueError, match="given twice"):
        with_pref_data_option(["--pref-data", "a.npz", "-params", "pref_data:b.npz"])
    with pytest.raises(ValueError, match="needs a value"):
        with_pref_data_option(["--pref-data", "--env", "E"])


def test_final_line_speaks_of_this_run_and_own_data_trains(tmp_path):
    """Run 1 evaluates (own data via -params pref_data:mine.npz), run 2 does not (via --pref-data): the last line
    of run 2 names run 2 and says that it made no evaluation, not run 1's numbers."""
    make_point_dataset(n_episodes=30, n_pairs=200, seed=1).save(tmp_path / "mine.npz")
    common = ["--algo", "cpl", "--env", "PointGoal-v0", "--eval-episodes", "2"]
    out1 = _run("train.py", *common, "-n", "100", "--eval-freq", "50", "-params", "pref_data:mine.npz", cwd=tmp_path)
    last1 = out1.stdout.strip().splitlines()[-1]
    assert last1.startswith(f"Final evaluation ({os.path.join('logs', 'cpl', 'PointGoal-v0_1', 'evaluations.npz')})")
    assert "step 100" in last1 and "success rate" in last1
    out2 = _run("train.py", *common, "-n", "60", "--eval-freq", "1000", "--pref-data", "mine.npz", cwd=tmp_path)
    last2 = out2.stdout.strip().splitlines()[-1]
    run2 = os.path.join("logs", "cpl", "PointGoal-v0_2")
    assert last2 == f"No evaluation in this run ({run2}): it evaluates every 1000 steps (--eval-freq) and trained 60 (-n)"
    for run in ("PointGoal-v0_1", "PointGoal-v0_2"):
        config = dict(yaml.unsafe_load((tmp_path / "logs" / "cpl" / run / "PointGoal-v0" / "config.yml").read_text()))
        assert config["pref_data"] == "mine.npz"
    # progress.csv by default: the evaluation rows hold eval/* only, train/* come at the algorithm's log dump
    rows = list(csv.DictReader((tmp_path / "logs" / "cpl" / "PointGoal-v0_1" / "progress.csv").open()))
    assert [r["time/total_timesteps"] for r in rows] == ["50", "100"]
    assert all(r["eval/success_rate"] != "" for r in rows)
    assert not any(k.startswith("train/") for k in rows[0])
    model = CPL.load(tmp_path / "logs" / "cpl" / "PointGoal-v0_1" / "PointGoal-v0.zip")
    assert model.num_timesteps == 100


def test_final_evaluation_line_reads_the_given_run(tmp_path):
    np.savez(
        tmp_path / "evaluations.npz",
        timesteps=[10, 20],
        results=[[1.0, 2.0], [3.0, 5.0]],
        ep_lengths=[[5, 5], [5, 5]],
        successes=[[1.0, 0.0], [0.0, 0.0]],
    )
    line = final_evaluation_line(str(tmp_path), 10, 20)
    assert line == (f"Final evaluation ({tmp_path / 'evaluations.npz'}): step 20, return 4.00, success rate 0.0% (best 50.0%)")
    assert final_evaluation_line(str(tmp_path / "x"), 10, 20) == (
        f"No evaluation in this run ({tmp_path / 'x'}): it stopped before its first evaluation (step 10)"
    )
    assert final_evaluation_line(str(tmp_path / "x"), 0, 20) == (
        f"No evaluation in this run ({tmp_path / 'x'}): evaluation is off (--eval-freq 0)"
    )


# ---------------------------------------------------------------------------------------- success-rate eval
class _Scripted:
    """Stands in for ``evaluate_policy``: evaluation k returns the k-th (returns, successes)."""

    def __init__(self, script):
        self.script = list(script)

    def __call__(self, model, env, n_eval_episodes, callback, **kwargs):
        returns, successes = self.script.pop(0)
        for s in successes:
            callback({"done": True, "info": {"is_success": s}}, {})
        return list(returns), [5] * len(returns)


class _Counter(BaseCallback):
    def __init__(self):
        super().__init__()
        self.calls = 0

    def _on_step(self):
        self.calls += 1
        return True


def _eval_callback(tmp_path, monkeypatch, script, cls=experiment.SuccessEvalCallback, **kwargs):
    monkeypatch.setattr(experiment, "evaluate_policy", _Scripted(script))
    model = CPL("MlpPolicy", "PointGoal-v0", make_point_dataset(n_episodes=10, n_pairs=50), batch_size=4)
    stream = io.StringIO()
    logger = Logger(None, [make_output_format("csv", str(tmp_path)), make_output_format("stdout", str(tmp_path))])
    logger.output_formats[1].file = stream
    model.set_logger(logger)
    saved = []
    monkeypatch.setattr(model, "save", lambda path: saved.append((model.num_timesteps, str(path))))
    cb = cls(gym.make("PointGoal-v0"), eval_freq=1, log_path=str(tmp_path), best_model_save_path=str(tmp_path), **kwargs)
    cb.init_callback(model)
    return model, cb, saved, stream


def test_best_model_follows_the_success_rate_not_the_return(tmp_path, monkeypatch):
    script = [([10.0, 10.0], [False, False]), ([1.0, 1.0], [True, True]), ([9.0, 9.0], [True, False])]
    new_best = _Counter()
    model, cb, saved, stream = _eval_callback(tmp_path, monkeypatch, script, callback_on_new_best=new_best)
    for step in (1, 2, 3):
        model.num_timesteps = step
        model.logger.record_mean("train/loss", float(step))  # pending training means, not the evaluation's
        assert cb.on_step()
        assert cb.score_kind == "success_rate"
    # step 1 is the first best (0%), step 2 has 100% with a lower return, step 3 (50%) is no new best
    assert [s for s, _ in saved] == [1, 2] and all(p.endswith("best_model") for _, p in saved)
    assert new_best.calls == 2 and cb.best_score == 1.0 and cb.last_score == 0.5
    assert cb.best_mean_reward == 10.0 and cb.last_mean_reward == 9.0  # the returns keep their SB3 meaning
    evals = np.load(tmp_path / "evaluations.npz")
    assert evals["successes"].tolist() == [[0, 0], [1, 1], [1, 0]]
    # the eval tables hold eval/* only; the training means wait for the algorithm's dump, count intact
    assert "train/" not in stream.getvalue() and "success_rate" in stream.getvalue()
    assert model.logger.name_to_value["train/loss"] == pytest.approx(2.0)  # mean of 1, 2, 3
    assert model.logger.name_to_count["train/loss"] == 3


def test_best_model_follows_the_return_without_success(tmp_path, monkeypatch):
    script = [([1.0], []), ([3.0], []), ([2.0], [])]
    model, cb, saved, _ = _eval_callback(tmp_path, monkeypatch, script, n_eval_episodes=1)
    for step in (1, 2, 3):
        model.num_timesteps = step
        cb.on_step()
    assert [s for s, _ in saved] == [1, 2] and cb.score_kind == "return" and cb.best_score == 3.0
    assert experiment.evaluation_score(2.5, []) == (2.5, "return")
    assert experiment.evaluation_score(2.5, [True, False, False, False]) == (0.25, "success_rate")


def test_trial_callback_reports_the_success_rate(tmp_path, monkeypatch):
    study = optuna.create_study(direction="maximize")
    trial = study.ask()
    script = [([10.0], [False]), ([0.0], [True])]
    model, cb, _, _ = _eval_callback(tmp_path, monkeypatch, script, experiment.SuccessTrialEvalCallback, trial=trial)
    for step in (1, 2):
        model.num_timesteps = step
        assert cb.on_step()
    assert study.trials[0].intermediate_values == {1: 0.0, 2: 1.0}
    assert study.trials[0].user_attrs["score"] == 1.0 and study.trials[0].user_attrs["score_kind"] == "success_rate"


# ------------------------------------------------------------------------------------------------ samplers
@pytest.mark.parametrize("algo", ["cpl", "sft", "piql", "pt", "ppo_rlhf", "ppl"])
def test_samplers_size_phases_from_the_budget(algo):
    params = {
        "alpha": 0.1, "contrastive_bias": 0.5, "learning_rate": 1e-3, "batch_size": 16, "bc_fraction": 0.2,
        "reward_fraction": 0.1, "expectile": 0.7, "beta": 1.0, "bc_data": "all", "beta_kl": 0.5, "n_steps": 256,
        "ent_coef": 1e-4, "kl_coef": 1.0, "gamma": 0.99, "embed_dim": 32, "n_layers": 1, "reward_learning_rate": 1e-3,
        "ema_decay": 0.99,
    }  # fmt: skip
    trial = optuna.trial.FixedTrial(params)
    trial.set_user_attr("n_timesteps", 600)
    sampled = SAMPLERS[algo](trial, 2, 1, {})
    assert set(sampled) <= set(constructor_names(algorithms()[algo])) | {"n_steps", "ent_coef"}
    if "bc_steps" in sampled:
        assert sampled["bc_steps"] == 120  # 20% of -n 600
    if "reward_steps" in sampled:
        assert sampled["reward_steps"] == 60  # 10% of 600
    # the same fractions under another budget, given by rl-zoo3's additional_args
    other = SAMPLERS[algo](optuna.trial.FixedTrial(params), 2, 1, {"n_timesteps": 100_000})
    assert other.get("bc_steps", 20_000) == 20_000 and other.get("reward_steps", 10_000) == 10_000
    if algo in ("cpl", "sft"):
        assert sampled["ema_decay"] == 0.99
    with pytest.raises(ValueError, match="budget"):
        SAMPLERS[algo](optuna.trial.FixedTrial(params), 2, 1, {})
    model_kwargs = {k: v for k, v in sampled.items() if k not in ("n_steps",)}
    env = "PointGoal-v0"
    model = algorithms()[algo]("MlpPolicy", env, make_point_dataset(n_episodes=10, n_pairs=50), **model_kwargs)
    assert model.learning_rate == pytest.approx(1e-3)


def test_phase_fraction_rounds_and_keeps_a_minimum():
    from sb3_cpl.zoo.samplers import phase_steps

    trial = optuna.trial.FixedTrial({"reward_fraction": 0.001})
    assert phase_steps(trial, "reward", 600, 0.0, 0.5, at_least=1) == 1
    assert phase_steps(optuna.trial.FixedTrial({"bc_fraction": 0.5}), "bc", 601, 0.0, 0.5) == 300
    assert budget(optuna.trial.FixedTrial({}), {"n_timesteps": 7}) == 7


def test_optimize_maximises_the_success_rate(tmp_path):
    storage = f"sqlite:///{tmp_path / 'cpl.db'}"
    _run(
        "train.py", "--algo", "cpl", "--env", "PointGoal-v0", "-n", "200", "-optimize", "--n-trials", "3",
        "--n-jobs", "2", "--n-evaluations", "1", "--eval-episodes", "4", "--storage", storage, "--study-name", "s",
        "--no-optim-plots", cwd=tmp_path,
    )  # fmt: skip
    study = optuna.load_study(study_name="s", storage=storage)
    assert len(study.trials) == 3  # two at a time in threads: each scored by the success-rate callback
    for t in study.trials:
        assert t.user_attrs["score_kind"] == "success_rate" and t.user_attrs["n_timesteps"] == 200
        assert t.value == t.user_attrs["score"] and t.value in (0.0, 0.25, 0.5, 0.75, 1.0)
        assert t.params["bc_fraction"] <= 0.5 and "bc_steps" not in t.params


# ------------------------------------------------------------------------------------------------- errors
def test_zoo_errors_are_one_line(tmp_path):
    env = {**os.environ, "SB3_CPL_DEBUG": ""}
    out = _run("train.py", "--algo", "cpl", "--env", "PointGoal-v0", "--pref-data", "none.npz", "-n", "5",
               cwd=tmp_path, ok=False, env=env)  # fmt: skip
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines() == ["train.py: error: none.npz: no such preference dataset file"]
    out = _run("enjoy.py", "--algo", "cpl", "--env", "PointGoal-v0", "-f", "nowhere", cwd=tmp_path, ok=False, env=env)
    assert out.returncode == 1 and out.stderr.strip().splitlines() == ["enjoy.py: error: The nowhere/cpl folder was not found"]
    out = subprocess.run(
        [sys.executable, "-m", "sb3_cpl.cli", "train", "--algo", "cpl", "--env", "PointGoal-v0", "-params", "alpha:x"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert out.stderr.strip().startswith("sb3-cpl train: error: NameError: name 'x' is not defined (rl-zoo3 reads")
    debug = {**os.environ, "SB3_CPL_DEBUG": "1"}
    out = _run("enjoy.py", "--algo", "cpl", "--env", "PointGoal-v0", "-f", "nowhere", cwd=tmp_path, ok=False, env=debug)
    assert out.returncode != 0 and "Traceback" in out.stderr


def test_error_line_names_the_kind_of_error(monkeypatch):
    assert error_line("p", ValueError("bad\n value")) == "p: error: bad value"
    assert error_line("p", RuntimeError("boom")) == "p: error: RuntimeError: boom (SB3_CPL_DEBUG=1 shows the traceback)"
    assert error_line("p", AssertionError("tensorboard is not installed")).endswith("(pip install 'sb3_cpl[tb]')")

    def fail(argv):
        raise ValueError(f"no {argv[0]}")

    monkeypatch.delenv("SB3_CPL_DEBUG", raising=False)
    assert run_command(fail, "p", ["x"]) == 1
    monkeypatch.setenv("SB3_CPL_DEBUG", "1")
    with pytest.raises(ValueError, match="no x"):
        run_command(fail, "p", ["x"])


# -------------------------------------------------------------------------------------------------- plots
def _fake_run(root, algo, env_id, run, timesteps, successes, results):
    folder = root / algo / f"{env_id}_{run}"
    folder.mkdir(parents=True)
    np.savez(folder / "evaluations.npz", timesteps=timesteps, results=results, ep_lengths=results, successes=successes)


def test_plot_writes_the_mean_success_curve_over_runs(tmp_path):
    pytest.importorskip("matplotlib")
    from sb3_cpl.cli import main
    from sb3_cpl.zoo.plot import evaluation_curves

    _fake_run(tmp_path, "cpl", "PointGoal-v0", 1, [10, 20], [[0, 0], [1, 0]], [[1.0, 3.0], [2.0, 2.0]])
    _fake_run(tmp_path, "cpl", "PointGoal-v0", 2, [10, 20, 30], [[1, 1], [1, 1], [1, 1]], [[0.0, 0.0]] * 3)
    (tmp_path / "cpl" / "PointGoal-v0_3").mkdir()  # a run without evaluations is left out
    curves = evaluation_curves(str(tmp_path), ["cpl"], ["PointGoal-v0"])
    steps, mean, err, runs = curves["cpl PointGoal-v0"]
    assert runs == 2 and steps.tolist() == [10, 20]  # the timesteps both runs have
    assert mean.tolist() == [50.0, 75.0]  # runs at 0% and 100%, then 50% and 100%
    assert err == pytest.approx([50.0 / np.sqrt(2), 25.0 / np.sqrt(2)])
    ret = evaluation_curves(str(tmp_path), ["cpl"], ["PointGoal-v0"], "results")["cpl PointGoal-v0"][1]
    assert ret.tolist() == [1.0, 1.0]
    out = tmp_path / "docs" / "curve.png"
    assert main(["plot", "-f", str(tmp_path), "-a", "cpl", "-e", "PointGoal-v0", "-o", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["plot", "-f", str(tmp_path), "-a", "sft", "-e", "PointGoal-v0", "-o", str(out)]) == 2
    with pytest.raises(ValueError, match="key must be one of"):
        evaluation_curves(str(tmp_path), ["cpl"], ["PointGoal-v0"], "reward")
    # a run evaluated every 20 steps is aligned by timestep, not by position (its step-40 value was drawn at 20)
    _fake_run(tmp_path, "sft", "PointGoal-v0", 1, [10, 20, 30, 40], [[0]] * 4, [[0.0]] * 4)
    _fake_run(tmp_path, "sft", "PointGoal-v0", 2, [20, 40], [[1], [0]], [[0.0]] * 2)
    steps, mean, _, _ = evaluation_curves(str(tmp_path), ["sft"], ["PointGoal-v0"])["sft PointGoal-v0"]
    assert steps.tolist() == [20, 40] and mean.tolist() == [50.0, 0.0]
    _fake_run(tmp_path, "sft", "PointGoal-v0", 3, [15], [[1]], [[0.0]])
    with pytest.raises(ValueError, match="share no evaluation timestep"):
        evaluation_curves(str(tmp_path), ["sft"], ["PointGoal-v0"])


# ---------------------------------------------------------------------------------------------------- hub
def test_push_writes_the_repo_folder_and_uploads_it(tmp_path, monkeypatch):
    from sb3_cpl.cli import main

    run = tmp_path / "logs" / "cpl" / "PointGoal-v0_2"
    (run / "PointGoal-v0").mkdir(parents=True)
    (tmp_path / "logs" / "cpl" / "PointGoal-v0_1").mkdir()  # older run: --exp-id 0 takes the latest (2)
    (tmp_path / "logs" / "cpl" / "PointGoal-v0_3").mkdir()  # a run that failed early: no model, skipped
    model = CPL("MlpPolicy", "PointGoal-v0", make_point_dataset(n_episodes=10, n_pairs=50), batch_size=4)
    model.save(run / "PointGoal-v0.zip")
    (run / "PointGoal-v0" / "config.yml").write_text("!!python/object/apply:collections.OrderedDict\n- - - alpha\n    - 0.1\n")
    np.savez(
        run / "evaluations.npz", timesteps=[5, 10], results=[[0.0, 0.0], [1.0, 3.0]], ep_lengths=[[1, 1], [1, 1]],
        successes=[[0.0, 0.0], [1.0, 0.0]],
    )  # fmt: skip
    calls = []

    class FakeApi:
        def create_repo(self, repo_id, exist_ok, private):
            calls.append(("create", repo_id, private))
            return f"https://huggingface.co/{repo_id}"

        def upload_folder(self, repo_id, folder_path, commit_message, allow_patterns):
            assert sorted(allow_patterns) == sorted(os.listdir(folder_path))  # only the files the push wrote
            calls.append(("upload", repo_id, sorted(allow_patterns)))

    import huggingface_hub

    monkeypatch.setattr(huggingface_hub, "HfApi", FakeApi)
    monkeypatch.chdir(tmp_path)
    assert main(["push", "--algo", "cpl", "--env", "PointGoal-v0", "-orga", "me", "--no-upload"]) == 0
    folder = tmp_path / "hub" / "cpl-PointGoal-v0"
    files = sorted(os.listdir(folder))
    assert files == [
        "README.md", "config.yml", "cpl-PointGoal-v0.zip", "env_kwargs.yml", "evaluations.npz", "results.json",
        "train_eval_metrics.zip",
    ]  # fmt: skip
    assert calls == []
    results = __import__("json").loads((folder / "results.json").read_text())
    assert results == {"step": 10, "mean_reward": 2.0, "std_reward": 1.0, "n_eval_episodes": 2, "success_rate": 0.5}
    card = (folder / "README.md").read_text()
    header = yaml.safe_load(card.split("---")[1])
    assert header["library_name"] == "stable-baselines3" and "PointGoal-v0" in header["tags"]
    metrics = header["model-index"][0]["results"][0]["metrics"]
    assert [m["value"] for m in metrics] == ["2.00 +/- 1.00", 50.0]
    assert "sb3-cpl load-from-hub --algo cpl --env PointGoal-v0 -orga me -f logs/" in card
    assert 'CPL.load_safe("cpl-PointGoal-v0.zip", "PointGoal-v0")' in card  # the card's loader unpickles nothing
    loaded = CPL.load_safe(folder / "cpl-PointGoal-v0.zip", "PointGoal-v0")  # as the card shows it
    assert loaded.observation_space == model.observation_space
    assert main(["push", "--algo", "cpl", "--env", "PointGoal-v0", "-orga", "me", "-name", "x", "--private"]) == 0
    assert calls == [("create", "me/x", True), ("upload", "me/x", files)]
    card = (folder / "README.md").read_text()  # the card's commands name the repository that was pushed
    assert "sb3-cpl load-from-hub --algo cpl --env PointGoal-v0 -orga me -name x -f logs/" in card
    assert "-orga me --repo-name x" in card
    assert main(["push", "--algo", "cpl", "--env", "PointGoal-v0", "-orga", "me", "--exp-id", "1"]) == 2
    # a run without a config.yml pushed into the same folder: the earlier run's config.yml is not left behind
    run4 = tmp_path / "logs" / "cpl" / "PointGoal-v0_4"
    (run4 / "PointGoal-v0").mkdir(parents=True)
    model.save(run4 / "PointGoal-v0.zip")
    np.savez(run4 / "evaluations.npz", timesteps=[5], results=[[0.0]], ep_lengths=[[1]], successes=[[0.0]])
    assert main(["push", "--algo", "cpl", "--env", "PointGoal-v0", "-orga", "me", "--exp-id", "4", "--no-upload"]) == 0
    assert not (folder / "config.yml").exists() and (folder / "env_kwargs.yml").read_text() == "{}\n"


def test_a_pushed_folder_loads_back_through_rl_zoo3s_load_from_hub(tmp_path, monkeypatch, capsys):
    """push --no-upload, then load-from-hub with the download served from that folder, then enjoy: the round trip
    of a shared model, offline up to the network."""
    huggingface_sb3 = pytest.importorskip("huggingface_sb3")
    import requests

    from sb3_cpl.cli import main

    monkeypatch.chdir(tmp_path)
    _run("train.py", "--algo", "cpl", "--env", "PointGoal-v0", "-n", "60", "--eval-freq", "60", "--eval-episodes", "2",
         cwd=tmp_path)  # fmt: skip
    assert main(["push", "--algo", "cpl", "--env", "PointGoal-v0", "-orga", "me", "--no-upload"]) == 0
    served = tmp_path / "hub" / "cpl-PointGoal-v0"
    asked = []

    def fake_download(repo_id, filename):  # the Hub answers 404 (an HTTPError) for a file the repo lacks
        asked.append((str(repo_id), filename))
        if not (served / filename).is_file():
            raise requests.exceptions.HTTPError(f"404: {filename}")
        return str(served / filename)

    monkeypatch.setattr(huggingface_sb3, "load_from_hub", fake_download)
    assert main(["load-from-hub", "--algo", "cpl", "--env", "PointGoal-v0", "-orga", "me", "-f", "shared/"]) == 0
    assert ("me/cpl-PointGoal-v0", "cpl-PointGoal-v0.zip") in asked
    run = tmp_path / "shared" / "cpl" / "PointGoal-v0_1"
    assert (run / "PointGoal-v0.zip").read_bytes() == (tmp_path / "logs/cpl/PointGoal-v0_1/PointGoal-v0.zip").read_bytes()
    assert (run / "evaluations.npz").is_file() and (run / "PointGoal-v0" / "config.yml").is_file()
    capsys.readouterr()
    assert main(["enjoy", "--algo", "cpl", "--env", "PointGoal-v0", "-f", "shared/", "--no-render", "-n", "40"]) == 0
    assert "Success rate:" in capsys.readouterr().out
