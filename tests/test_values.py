"""Values that cannot be right are refused by name: hyperparameters, step counts, data, CLI options."""

from __future__ import annotations

import re

import numpy as np
import pytest

from sb3_cpl import CPL, IPL, PIQL, PPL, DatasetError
from sb3_cpl.data.toy import make_point_dataset

TINY = dict(batch_size=8, learning_rate=1e-3, policy_kwargs=dict(net_arch=[16]), seed=0)


@pytest.fixture(scope="module")
def data():
    return make_point_dataset(n_episodes=8, n_pairs=24, seed=0)


@pytest.mark.parametrize("steps", [-5, 2.5, True, "10"])
def test_learn_refuses_a_step_count_that_is_not_a_whole_number_ge_0(data, steps):
    model = CPL("MlpPolicy", "PointGoal-v0", data, **TINY)
    with pytest.raises(ValueError, match=rf"total_timesteps must be an integer >= 0, got {steps!r}"):
        model.learn(steps)
    assert model.num_timesteps == 0
    assert model.learn(0).num_timesteps == 0  # zero steps stays allowed (a no-op by request)


@pytest.mark.parametrize(
    "algo, bad, match",
    [
        (IPL, {"max_weight": float("inf")}, r"max_weight must be a finite number in \(0, inf\], got inf"),
        (IPL, {"max_weight": 0.0}, r"max_weight must be a finite number in \(0, inf\], got 0.0"),
        (IPL, {"beta": 1e-12}, r"beta \(advantage temperature\) must be a finite number in \[0.001, inf\], got 1e-12"),
        (IPL, {"beta": -1.0}, r"beta \(advantage temperature\) must be a finite number in \[0.001, inf\], got -1.0"),
        (IPL, {"beta": float("nan")}, r"beta \(advantage temperature\) must be a finite number"),
        (IPL, {"chi2_coef": float("inf")}, r"chi2_coef \(c\) must be a finite number in \[0, inf\], got inf"),
        (IPL, {"n_critics": 2.5}, r"n_critics must be an integer >= 1, got 2.5"),
        (IPL, {"n_critics": 0}, r"n_critics must be an integer >= 1, got 0"),
        (PIQL, {"max_weight": float("inf")}, r"max_weight must be a finite number"),
        (PIQL, {"beta": 1e-12}, r"beta \(advantage temperature\) must be a finite number in \[0.001, inf\]"),
        (PIQL, {"n_critics": 2.5}, r"n_critics must be an integer >= 1, got 2.5"),
    ],
)
def test_ipl_and_piql_refuse_values_that_cannot_be_right(data, algo, bad, match):
    with pytest.raises(ValueError, match=match):
        algo("MlpPolicy", "PointGoal-v0", data, **TINY, **bad)


def test_ppl_refuses_behaviour_log_probs_no_density_has(data):
    assert data.behaviour_log_prob is not None
    PPL("MlpPolicy", "PointGoal-v0", data, **TINY)  # the toy's own log-probabilities are fine
    blp = data.behaviour_log_prob.copy()
    blp[3, 2] = 1e30
    with pytest.raises(DatasetError, match=r"field 'behaviour_log_prob': expected .* found 1e\+30 at segment 3, step 2"):
        PPL("MlpPolicy", "PointGoal-v0", data.replace(behaviour_log_prob=blp), **TINY)


def test_all_tie_labels_warn(data):
    ties = data.replace(label=np.full_like(data.label, 0.5))
    with pytest.warns(UserWarning, match=rf"field 'label': all {len(data.label)} labels are ties \(0.5\)"):
        CPL("MlpPolicy", "PointGoal-v0", ties, **TINY)


@pytest.mark.parametrize(
    "argv, match",
    [
        (["iterate", "--env", "PointGoal-v0", "--out", "run", "--action-noise", "nan"], "argument --action-noise: .*'nan'"),
        (["iterate", "--env", "PointGoal-v0", "--out", "run", "--action-noise", "-1"], "argument --action-noise"),
        (["iterate", "--env", "PointGoal-v0", "--out", "run", "--rounds", "0"], "--rounds must be >= 1, got 0"),
        (["iterate", "--env", "PointGoal-v0", "--out", "run", "--queries", "2.5"], "argument --queries: .*'2.5'"),
        (
            ["label", "serve", "--store", "l.db", "--data", "d.npz", "--clip-size", "-5"],
            r"argument --clip-size: .*\[16, 4096\], got -5",
        ),
        (["label", "serve", "--store", "l.db", "--data", "d.npz", "--fps", "0"], r"argument --fps: .*\[1, 240\], got 0"),
        (["collect", "--env", "PointGoal-v0", "--out", "x.npz", "--mistake-rate", "2"], "--mistake-rate must lie in"),
        (["collect", "--env", "drawer-open-v3", "--out", "x.npz", "--action-noise", "nan"], "argument --action-noise"),
    ],
)
def test_cli_options_are_checked_and_named(tmp_path, monkeypatch, capsys, argv, match):
    from sb3_cpl.cli import main

    monkeypatch.chdir(tmp_path)
    try:
        code = main(argv)  # an option its command checks itself
    except SystemExit as e:  # an option its argparse type refuses
        code = e.code
    assert code == 2
    assert re.search(match, capsys.readouterr().err)
    assert list(tmp_path.iterdir()) == []  # nothing was written


def test_the_loop_config_refuses_a_nan_action_noise(tmp_path):
    from sb3_cpl.loop.loop import IterativeCPL

    with pytest.raises(ValueError, match="action_noise must be a finite number >= 0, got nan"):
        IterativeCPL("PointGoal-v0", tmp_path / "run", teacher="return", action_noise=float("nan"))
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("n_pairs", [10**12, 0, 2.5])
def test_relabel_refuses_a_pair_count_it_cannot_hold_or_that_is_not_one(data, n_pairs):
    from sb3_cpl.data.relabel import fit_segment_classifier, relabel

    clf = fit_segment_classifier(data, seed=0, interactions=False)
    with pytest.raises(ValueError, match=r"n_pairs"):
        relabel(clf, data, n_pairs)


def test_a_directory_or_a_file_below_a_file_as_a_save_path_is_named(data, tmp_path):
    model = CPL("MlpPolicy", "PointGoal-v0", data, **TINY)
    (tmp_path / "dir.zip").mkdir()
    (tmp_path / "file").write_text("keep")
    with pytest.raises(IsADirectoryError, match=r"dir\.zip: is a directory, not a file: nothing written"):
        model.save(tmp_path / "dir.zip")
    with pytest.raises(NotADirectoryError, match=r"file/m\.zip: .*file is a file, not a folder"):
        model.save(tmp_path / "file" / "m.zip")
    with pytest.raises(NotADirectoryError, match=r"file is a file, not a folder"):
        data.save(tmp_path / "file" / "deeper" / "d.npz")
    assert (tmp_path / "file").read_text() == "keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir.zip", "file"]  # no temporary file left


def test_the_perturbed_expert_refuses_a_nan_action_noise():
    pytest.importorskip("metaworld")
    from sb3_cpl.data.generate.behaviour import PerturbedExpert

    with pytest.raises(ValueError, match="action_noise must be a finite number >= 0, got nan"):
        PerturbedExpert("drawer-open-v3", action_noise=float("nan"))
