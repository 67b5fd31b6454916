"""benchmarks/report_v3.py: Holm's correction and the last-third slope by hand, and the report on made-up runs."""

import importlib.util
import json
import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("report_v3", ROOT / "benchmarks" / "report_v3.py")
report_v3 = importlib.util.module_from_spec(spec)
spec.loader.exec_module(report_v3)


def test_holm_by_hand():
    # sorted 0.01, 0.02, 0.03, 0.5 times 4, 3, 2, 1 = 0.04, 0.06, 0.06 (monotone), 0.5; back in input order
    assert report_v3.holm([0.03, 0.5, 0.01, 0.02]) == pytest.approx([0.06, 0.5, 0.04, 0.06])
    assert report_v3.holm([0.9, 0.8]) == pytest.approx([1.0, 1.0])  # capped at 1, then kept monotone
    assert report_v3.holm([]) == []


def test_last_third_slope_by_hand():
    steps = [2000 * i for i in range(1, 16)]  # 15 evaluations: the last 5 count
    success = [0.0] * 10 + [0.50, 0.52, 0.54, 0.56, 0.58]  # +2 points per 2,000 steps = +10 per 10k
    assert report_v3.last_third_slope(steps, success) == pytest.approx(10.0)
    assert report_v3.last_third_slope([1], [0.5]) is None


def test_paired_test_p_value_by_hand():
    # differences +10, +20, +30 points: mean 20, sd 10, t = 20 / (10 / sqrt 3) = 3.464, df 2: p = 0.0742
    p = report_v3.paired_test({0: 0.5, 1: 0.6, 2: 0.7}, {0: 0.4, 1: 0.4, 2: 0.4})
    assert p["t"] == pytest.approx(2 * math.sqrt(3)) and p["p"] == pytest.approx(0.0742, abs=1e-4)
    assert report_v3.paired_test({0: 0.5}, {0: 0.4}) is None


def _write(results: Path, task: str, method: str, seed: int, final: float, sha: str) -> None:
    (results / task).mkdir(parents=True, exist_ok=True)
    r = {
        "algo": method,
        "method": method,
        "seed": seed,
        "final_success": final,
        "best_success": final,
        "timesteps": [2000, 4000, 6000],
        "success": [final, final, final],
        "plan": {"file": "v3.yml", "sha256": sha},
        "versions": {"sb3_cpl_commit": "abc1234567", "sb3_cpl_dirty": False},
        "cpu": "AMD EPYC",
        "precision": "fp32",
    }
    (results / task / f"{method}_s{seed}.json").write_text(json.dumps(r))


def test_the_report_picks_the_cheaper_of_two_level_methods_and_names_a_significant_loss(tmp_path):
    plan = report_v3.dense_table.load_plan("v3")
    res = tmp_path / "res"
    for s in range(5):
        # drawer-open: filtered BC far above CPL on every seed; CPL and SFT level
        _write(res, "drawer-open", "cpl_zoo", s, 0.40 + 0.01 * s, plan.sha256)
        _write(res, "drawer-open", "fbc", s, 0.80 + 0.02 * s, plan.sha256)
        _write(res, "drawer-open", "sft", s, 0.40 + 0.01 * ((s * 3) % 5), plan.sha256)
        # door-open: CPL 2 points above filtered BC with noise: not detectable, and filtered BC is cheaper
        _write(res, "door-open", "cpl_zoo", s, [0.90, 0.85, 0.95, 0.90, 0.92][s], "older")
        _write(res, "door-open", "fbc", s, [0.88, 0.90, 0.86, 0.89, 0.90][s], plan.sha256)
    lines = report_v3.report(plan, res, tmp_path / "no_v2")
    text = "\n".join(lines)
    picks = {line.split("**")[1]: line for line in lines if line.startswith("- **")}
    assert picks["drawer-open"].startswith("- **drawer-open**: Filtered BC (top 20%) (highest mean, 84%")
    assert "loses significantly to Filtered BC (top 20%) (-42 points)" in picks["drawer-open"]
    assert picks["door-open"] == (
        "- **door-open**: Filtered BC (top 20%) (89%: not detectably below CPL (package defaults)'s 90%, and cheaper per step)"
    )
    # 3 pairs on drawer-open + 1 on door-open = 4 tests, named; a run made under another plan version is named
    assert "Tests in the Holm family: 4" in text and "runs made under other versions of it: older" in text
    assert "25 of the plan's 182 runs done" in text


def test_a_task_without_three_seeds_lists_the_means_so_far(tmp_path):
    plan = report_v3.dense_table.load_plan("v3")
    res = tmp_path / "res"
    _write(res, "plate-slide", "cpl_zoo", 0, 0.61, plan.sha256)
    _write(res, "plate-slide", "cpl_zoo", 1, 0.55, plan.sha256)
    _write(res, "plate-slide", "fbc", 0, 0.28, plan.sha256)
    lines = report_v3.report(plan, res, tmp_path / "no_v2")
    picks = {line.split("**")[1]: line for line in lines if line.startswith("- **")}
    assert picks["plate-slide"] == (
        "- **plate-slide**: not yet (no method has 3 seeds here); so far, % (seeds): "
        "CPL (package defaults) 58 (2); Filtered BC (top 20%) 28 (1)"
    )
