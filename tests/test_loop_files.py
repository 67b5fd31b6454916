"""The loop's run folder read back with errors that name the file; an interrupt ends in one line."""

from __future__ import annotations

import json

import pytest

from sb3_cpl.loop.loop import IterativeCPL

ARGS = ["iterate", "--env", "PointGoal-v0", "--teacher", "return", "--rounds", "1", "--no-progress"]


@pytest.mark.parametrize("text", ["", "{not json", "[1, 2]", "[" * 100_000, '{"seed": ' + "9" * 5000 + "}"])
def test_a_damaged_config_json_is_named(tmp_path, capsys, text):
    from sb3_cpl.cli import main

    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.json").write_text(text)
    assert main([*ARGS, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "config.json: " in err and "restore or remove it" in err
    assert (tmp_path / "run" / "config.json").read_text() == text  # left as it was


def test_a_damaged_round_marker_is_named(tmp_path):
    IterativeCPL("PointGoal-v0", tmp_path / "run", teacher="return")  # writes config.json
    (tmp_path / "run" / "round-000").mkdir()
    (tmp_path / "run" / "round-000" / "DONE").write_text("oops")
    with pytest.raises(ValueError, match=r"round-000/DONE: not a JSON object the loop wrote"):
        IterativeCPL("PointGoal-v0", tmp_path / "run", teacher="return")
    assert json.loads((tmp_path / "run" / "config.json").read_text())["env_id"] == "PointGoal-v0"


def test_ctrl_c_in_iterate_prints_one_line(tmp_path, capsys, monkeypatch):
    from sb3_cpl.cli import main

    def interrupted(self, rounds):
        raise KeyboardInterrupt

    monkeypatch.setattr(IterativeCPL, "run", interrupted)
    assert main([*ARGS, "--out", str(tmp_path / "run")]) == 130
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and "interrupted; the finished rounds are kept in" in captured.err
    assert "Traceback" not in captured.err + captured.out
