"""The hub push writes and uploads only its own files, for names the Hub accepts, from a real model file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sb3_cpl import CPL
from sb3_cpl.data.toy import make_point_dataset


def _run(root: Path) -> Path:
    run = root / "logs" / "cpl" / "PointGoal-v0_1"
    (run / "PointGoal-v0").mkdir(parents=True)
    CPL("MlpPolicy", "PointGoal-v0", make_point_dataset(n_episodes=6, n_pairs=20), batch_size=4).save(run / "PointGoal-v0.zip")
    np.savez(run / "evaluations.npz", timesteps=[5], results=[[1.0]], ep_lengths=[[1]])
    return run


def _push(root: Path, *extra: str) -> int:
    from sb3_cpl.cli import main

    return main(["push", "--algo", "cpl", "--env", "PointGoal-v0", "-f", str(root / "logs"), "--no-upload", *extra])


@pytest.mark.parametrize(
    "option, value",
    [
        ("--organization", "me/you"),
        ("--organization", ""),
        ("--organization", "me; rm -rf ~"),
        ("--organization", "me\nlibrary_name: x"),
        ("--organization", "-me"),
        ("--repo-name", "a--b"),
        ("--repo-name", "x" * 97),
        ("--repo-name", "repo.name."),
        ("--repo-name", "it's"),
    ],
)
def test_hub_names_follow_the_hubs_rules(tmp_path, capsys, option, value):
    _run(tmp_path)
    extra = [f"{option}={value}"] + (["-orga", "me"] if option == "--repo-name" else [])
    assert _push(tmp_path, "--local-dir", str(tmp_path / "out"), *extra) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "must be a Hub name" in err and ("organization" in err or "repo-name" in err)
    assert not (tmp_path / "out").exists()


def test_the_push_refuses_foreign_files_a_run_folder_and_a_model_that_is_not_one(tmp_path, capsys):
    run = _run(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / "secrets.txt").write_text("token")
    assert _push(tmp_path, "-orga", "me", "--local-dir", str(out)) == 2
    assert "holds files the push does not write (secrets.txt)" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["secrets.txt"]

    before = sorted(p.name for p in run.iterdir())
    assert _push(tmp_path, "-orga", "me", "--local-dir", str(run)) == 2
    assert "lies inside the run folder" in capsys.readouterr().err
    assert sorted(p.name for p in run.iterdir()) == before

    (run / "PointGoal-v0.zip").write_text("not a model")
    assert _push(tmp_path, "-orga", "me", "--local-dir", str(tmp_path / "out2")) == 2
    assert "PointGoal-v0.zip: not an SB3 model" in capsys.readouterr().err
    assert not (tmp_path / "out2").exists()


def test_push_uploads_only_the_folders_files(tmp_path, monkeypatch):
    from sb3_cpl.zoo import hub

    _run(tmp_path)
    folder = hub.write_repo_folder(str(tmp_path / "logs"), "cpl", "PointGoal-v0", tmp_path / "out", "me")
    (folder / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match=r"out: not a folder written by write_repo_folder .*notes\.txt.*not uploaded"):
        hub.push(folder, "me/cpl-PointGoal-v0")
