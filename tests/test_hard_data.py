"""The ``hard`` data preset ([fair]): a good behaviour plus one with a systematic (fixed) error, and the data criterion
of ``benchmarks/data_presets.py`` (BC on the best 20% at least 15 points above BC on all, behaviour success 30-60%)."""

import importlib.util
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("data_presets", ROOT / "benchmarks" / "data_presets.py")
assert spec is not None and spec.loader is not None
data_presets = importlib.util.module_from_spec(spec)
spec.loader.exec_module(data_presets)


def test_hard_mix_is_a_random_good_half_and_the_table_s_fixed_offset() -> None:
    from sb3_cpl.data.generate.behaviour import PerturbedExpertMix, hard_mix
    from sb3_cpl.envs.metaworld import CALIBRATED_STRENGTH, HARD_OFFSET

    for env_id, offset in HARD_OFFSET.items():
        hi = CALIBRATED_STRENGTH[env_id][1]
        good, poor = hard_mix(env_id)
        assert good == {"strength": [0.0, 0.5 * hi], "action_noise": 0.3}
        length = float(np.linalg.norm(offset))
        assert poor["strength"] == [length, length] and poor["action_noise"] == 0.3
        np.testing.assert_allclose(np.multiply(poor["direction"], length), offset)
    pytest.importorskip("metaworld")
    mix = PerturbedExpertMix("door-open-v3", recipe="hard")
    rng = np.random.default_rng(0)
    seen_poor = 0
    for _ in range(12):
        k = int(mix.reset(rng)["component"])
        if k == 1:  # the systematic error: the same offset in every poor episode
            seen_poor += 1
            np.testing.assert_allclose(mix._active._obj_offset, HARD_OFFSET["door-open-v3"])
            np.testing.assert_allclose(mix._active._goal_offset, HARD_OFFSET["door-open-v3"])
        else:
            assert np.linalg.norm(mix._active._obj_offset) <= 0.5 * CALIBRATED_STRENGTH["door-open-v3"][1] + 1e-12
    assert 0 < seen_poor < 12
    with pytest.raises(ValueError, match="unknown recipe 'hrad'"):
        PerturbedExpertMix("door-open-v3", recipe="hrad")


def test_the_hard_preset_is_named_keyed_apart_and_keeps_its_recipe_under_overrides() -> None:
    from sb3_cpl.data.generate.cache import NAMED_DATASETS, config_for
    from sb3_cpl.data.generate.config import CollectConfig

    assert NAMED_DATASETS["sweep-into-hard"]["preset"] == "hard"
    hard = config_for("sweep-into-hard")
    assert hard.behaviour == "perturbed-expert-mix" and hard.behaviour_params == {"recipe": "hard"}
    keys = {config_for(f"sweep-into-{p}").key() for p in ("dense", "mixed", "hard")}
    assert len(keys) == 3
    cfg = CollectConfig.from_preset("sweep-into-v3", "hard", behaviour_params={"weights": [0.3, 0.7]})
    assert cfg.behaviour_params == {"recipe": "hard", "weights": [0.3, 0.7]}
    assert CollectConfig.from_preset("sweep-into-v3", "dense").behaviour_params == {}
    from sb3_cpl.data.generate.config import PRESETS

    assert PRESETS["hard"]["behaviour_params"] == {"recipe": "hard"}  # the preset itself is not changed by overrides


def test_the_hard_preset_scores_without_the_tail_bootstrap_and_the_cli_keeps_it(monkeypatch: pytest.MonkeyPatch) -> None:
    """V* of ``hard`` is the 100-step expert rollout alone (the tail ranked poor segments among the best on
    sweep-into); other presets keep the tail, an explicit value wins, and ``sb3-cpl collect`` passes the preset's."""
    import sb3_cpl.data.generate.collect as collect_module
    from sb3_cpl.cli import main
    from sb3_cpl.data.generate.config import CollectConfig

    assert CollectConfig.from_preset("door-open-v3", "hard").bootstrap_tail is False
    assert CollectConfig.from_preset("door-open-v3", "dense").bootstrap_tail is True
    assert CollectConfig.from_preset("door-open-v3", "hard", bootstrap_tail=True).bootstrap_tail is True
    assert (
        CollectConfig.from_preset("door-open-v3", "hard").key()
        != CollectConfig.from_preset("door-open-v3", "hard", bootstrap_tail=True).key()
    )
    seen: list[CollectConfig] = []

    def fake_collect(config: CollectConfig, **kwargs: Any) -> Any:
        seen.append(config)
        raise ValueError("stop here")

    monkeypatch.setattr(collect_module, "collect", fake_collect)
    for preset, extra, tail in (
        ("hard", [], False),
        ("hard", ["--bootstrap-tail"], True),
        ("dense", [], True),
        ("dense", ["--no-bootstrap-tail"], False),
    ):
        assert main(["collect", "--env", "door-open-v3", "--preset", preset, *extra, "--out", "/nonexistent/x.npz"]) == 2
        assert seen[-1].preset == preset and seen[-1].bootstrap_tail is tail


def test_collect_hard_records_both_components_and_their_offsets() -> None:
    pytest.importorskip("metaworld")
    from sb3_cpl.data.generate.collect import collect
    from sb3_cpl.envs.metaworld import HARD_OFFSET

    kw: dict[str, Any] = dict(n_segments=6, n_episodes=6, segment_length=5, episode_length=15, progress=False, workers=1)
    data = collect("door-open-v3", "hard", "return", seed=4, **kw)
    md = data.metadata
    good, poor = md["behaviour"]["components"]
    assert "direction" not in good and poor["strength"][0] == poor["strength"][1]
    np.testing.assert_allclose(np.multiply(poor["direction"], poor["strength"][0]), HARD_OFFSET["door-open-v3"])
    components = np.asarray(md["episodes"]["behaviour_component"])
    strength = np.asarray(md["episodes"]["behaviour_strength"])
    np.testing.assert_allclose(strength[components == 1], poor["strength"][0])
    stats = data_presets.component_stats(data)
    assert stats is not None and sum(stats["component_episodes"]) == 6
    assert 0.0 <= stats["top20_poor_share_by_score"] <= 1.0


def _entry(rate: float, bc_all: list[float], top: list[float]) -> dict[str, Any]:
    return {
        "behaviour_success_rate": rate,
        "bc_all": [{"success": s, "seed": i} for i, s in enumerate(bc_all)],
        "bc_top20": [{"success": s, "seed": i} for i, s in enumerate(top)],
    }


def test_criterion_by_hand(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    c = data_presets.criterion(_entry(0.45, [0.20, 0.24, 0.28], [0.36, 0.40, 0.44]))  # 0.40 - 0.24 = 0.16
    assert c["gap"] == pytest.approx(0.16) and c["holds"]
    c = data_presets.criterion(_entry(0.45, [0.20, 0.24, 0.28], [0.32, 0.40, 0.44]))  # gap 0.1467 < 0.15
    assert c["gap"] == pytest.approx(0.44 / 3 + 0.0) and not c["gap_ok"] and not c["holds"]
    assert data_presets.criterion(_entry(0.45, [0.20, 0.24, 0.28], [0.35, 0.39, 0.43]))["holds"]  # 0.15 exactly
    assert not data_presets.criterion(_entry(0.64, [0.0] * 3, [0.6] * 3))["holds"]  # behaviour above 60%
    assert not data_presets.criterion(_entry(0.45, [0.0, 0.0], [0.6, 0.6]))["holds"]  # 2 BC seeds only
    monkeypatch.setattr(data_presets, "RESULTS_DIR", tmp_path)
    results = {"a-v3": _entry(0.45, [0.2] * 3, [0.6] * 3), "b-v3": _entry(0.64, [0.6] * 3, [0.6] * 3)}
    results["a-v3"]["summary"] = {"return_regret_agreement": 0.7}
    (tmp_path / "data_presets_hard.json").write_text(json.dumps(results))
    table = data_presets.report("hard")
    assert "| a | 45% | 20 ± 0 (3) | 60 ± 0 (3) | +40 | holds | - | 0.70 |" in table
    assert "| b | 64% | 60 ± 0 (3) | 60 ± 0 (3) | +0 | gap < 15, behaviour outside 30-60% | - | nan |" in table
    assert table.endswith("The criterion holds on 1 of 2 tasks.")


def test_offset_from_keeps_the_true_positions_until_its_step() -> None:
    pytest.importorskip("metaworld")
    from sb3_cpl.data.generate.behaviour import PerturbedExpert

    beh = PerturbedExpert("door-open-v3", strength=(0.1, 0.1), direction=(1, 0, 0), offset_from=3, action_noise=0.0)
    assert beh.config()["offset_from"] == 3
    assert "offset_from" not in PerturbedExpert("door-open-v3", strength=(0.1, 0.1)).config()  # old configs unchanged
    obs = np.zeros(39)
    obs[4:7] = (0.1, 0.7, 0.15)  # the door handle (object slot 0)
    obs[36:39] = (0.2, 0.8, 0.15)  # the goal
    for episode in range(2):  # reset starts the count again
        beh.reset(np.random.default_rng(episode))
        for step in range(5):
            seen = beh.perceived(obs)
            shift = 0.1 if step >= 3 else 0.0
            np.testing.assert_allclose(seen[4:7], obs[4:7] + (shift, 0, 0))
            np.testing.assert_allclose(seen[36:39], obs[36:39] + (shift, 0, 0))
            beh(obs)
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="offset_from must be an integer >= 0"):
            PerturbedExpert("door-open-v3", offset_from=bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="needs the episode step"):
        PerturbedExpert("door-open-v3", strength=(0.1, 0.1), offset_from=3).log_prob(obs, np.zeros(4))


def test_door_open_s_poor_component_goes_wrong_from_its_step_and_only_its_key_says_so(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import sb3_cpl.data.generate.config as config_module
    from sb3_cpl.data.generate.behaviour import hard_mix
    from sb3_cpl.data.generate.cache import config_for
    from sb3_cpl.envs.metaworld import HARD_OFFSET_FROM, PAPER_TASKS

    assert {f"{t}-v3": 40 if t == "door-open" else 0 for t in PAPER_TASKS} == HARD_OFFSET_FROM
    for task in PAPER_TASKS:
        good, poor = hard_mix(f"{task}-v3")
        assert "offset_from" not in good
        assert poor.get("offset_from", 0) == HARD_OFFSET_FROM[f"{task}-v3"]
    # the key of a task without a step is the one its datasets were generated with (the no-tail hard data)
    assert config_for("sweep-into-hard").key() == "730d79284b32ee80"
    door = config_for("door-open-hard").key()
    monkeypatch.setitem(config_module.HARD_OFFSET_FROM, "door-open-v3", 0)
    assert config_for("door-open-hard").key() != door


def test_bc_runs_are_written_as_they_end_and_a_rerun_resumes(tmp_path: Path) -> None:
    """An interrupted criterion run keeps the BC runs it finished; ``--reuse`` runs only the missing ones; a
    regenerated dataset (other bytes) or other BC steps start afresh; an entry without BC keeps the recorded runs."""
    results_file = tmp_path / "data_presets_mixed.json"
    calls: list[tuple[str, int, int]] = []

    def run_fn(data: str, env_id: str, steps: int, eval_episodes: int, seed: int) -> dict[str, Any]:
        if len(calls) == stop_after:
            raise KeyboardInterrupt  # the machine stops mid-run
        calls.append((data, seed, steps))
        return {
            "success": 0.1 * seed + (0.5 if data == "top" else 0.0),
            "seed": seed,
            "steps": steps,
            "eval_episodes": eval_episodes,
        }

    def measure(sha: str, steps: int, runs: dict[str, Any], reuse: bool = True) -> dict[str, Any]:
        entry = {"env_id": "a-v3", "dataset": "/d/a.npz", "dataset_sha256": sha, "behaviour_success_rate": 0.4}
        return data_presets.measure_bc(results_file, entry, runs, [0, 1, 2], run_fn, steps, 25, reuse)

    both = {"bc_all": "all", "bc_top20": "top"}
    stop_after = 4
    with pytest.raises(KeyboardInterrupt):
        measure("abc", 100, both, reuse=False)
    saved = json.loads(results_file.read_text())["a-v3"]
    assert [r["seed"] for r in saved["bc_all"]] == [0, 1, 2] and [r["seed"] for r in saved["bc_top20"]] == [0]
    stop_after = -1
    calls.clear()
    entry = measure("abc", 100, both)
    assert calls == [("top", 1, 100), ("top", 2, 100)]  # only the two missing runs
    assert [r["success"] for r in entry["bc_top20"]] == pytest.approx([0.5, 0.6, 0.7])
    assert data_presets.criterion(entry)["gap"] == pytest.approx(0.5)
    calls.clear()
    assert measure("abc", 100, {})["bc_all"] == entry["bc_all"] and calls == []  # --no-bc keeps them
    measure("abc", 200, both)
    assert len(calls) == 6 and {r["steps"] for r in json.loads(results_file.read_text())["a-v3"]["bc_all"]} == {200}
    calls.clear()
    fresh = measure("def", 200, {"bc_all": "all"}, reuse=False)  # regenerated: the old runs are dropped
    assert fresh["bc_top20"] == [] and len(fresh["bc_all"]) == 3 and len(calls) == 3
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary file left behind


def test_file_mode_measures_an_existing_dataset_of_any_name(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``data_presets.py --file PATH --out JSON``: the task, preset and seed come from the file's metadata, BC runs on
    all its segments and on its best fifth by score, and the results go to --out (the preset's file is untouched)."""
    pytest.importorskip("metaworld")
    from sb3_cpl.data.generate.collect import collect

    kw: dict[str, Any] = dict(n_segments=10, n_episodes=4, segment_length=5, episode_length=15, progress=False, workers=1)
    path = tmp_path / "my-own-name.npz"
    data = collect("door-open-v3", "hard", "return", seed=3, out=path, **kw)
    seen: list[tuple[int, int]] = []

    def fake_bc(d: Any, env_id: str, steps: int, eval_episodes: int, seed: int) -> dict[str, Any]:
        assert env_id == "door-open-v3" and steps == 7
        seen.append((len(d), seed))
        return {"success": float(len(d)) / 100, "seed": seed, "steps": steps, "eval_episodes": eval_episodes}

    monkeypatch.setattr(data_presets, "bc_success", fake_bc)
    monkeypatch.setattr(data_presets, "RESULTS_DIR", tmp_path / "preset_results")
    out = tmp_path / "crit.json"
    argv = ["data_presets.py", "--file", str(path), "--out", str(out), "--bc-seeds", "0,1", "--bc-steps", "7"]
    monkeypatch.setattr(sys, "argv", argv)
    data_presets.main()
    entry = json.loads(out.read_text())["door-open-v3"]
    assert entry["preset"] == "hard" and entry["seed"] == 3 and entry["teacher"] == "return"
    assert entry["dataset"] == str(path) and entry["behaviour_success_rate"] == data.metadata["behaviour_success_rate"]
    assert seen == [(10, 0), (10, 1), (2, 0), (2, 1)]  # all 10 segments, then the best fifth (2)
    assert [r["success"] for r in entry["bc_top20"]] == [0.02, 0.02]
    assert not (tmp_path / "preset_results").exists()
    monkeypatch.setattr(sys, "argv", ["data_presets.py", "--file", str(path)])
    with pytest.raises(SystemExit):  # --file without --out: refused by argparse
        data_presets.main()
