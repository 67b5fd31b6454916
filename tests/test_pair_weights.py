"""benchmarks/pair_weights.py: CPL's gradient weight by pair kind, against hand-derived values, and a callback that
leaves the run it watches unchanged."""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch as th

from sb3_cpl import CPL
from sb3_cpl.data.toy import make_point_dataset
from sb3_cpl.envs import PointGoalEnv

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from pair_weights import (  # noqa: E402
    KINDS,
    PairWeightCallback,
    component_subset,
    pair_weight_stats,
    report,
    segment_components,
)


def _sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


def test_pair_weights_by_kind_match_the_hand_derivation():
    # margins A_w - 0.5 A_l: 0 - 0 = 0, 1 + 1 = 2, -2 - 0 = -2, 0 + 2 = 2
    stats = pair_weight_stats(
        np.array([0.0, 1.0, -2.0, 0.0]),
        np.array([0.0, -2.0, 0.0, -4.0]),
        comp_win=np.array([0, 0, 1, 1]),
        comp_lose=np.array([0, 1, 0, 1]),
        contrastive_bias=0.5,
    )
    w = [0.5, _sigmoid(-2.0), _sigmoid(2.0), _sigmoid(-2.0)]
    assert stats["share"] == {"good>good": 0.25, "good>poor": 0.25, "poor>good": 0.25, "poor>poor": 0.25}
    assert stats["mean_weight"] == pytest.approx(dict(zip(["good>good", "good>poor", "poor>good", "poor>poor"], w)))
    assert stats["poor_winner_share"] == pytest.approx((w[2] + w[3]) / sum(w))  # = 1 / 1.6192029 = 0.617588
    assert stats["poor_winner_share"] == pytest.approx(0.617588, abs=1e-6)
    assert stats["mean_weight_all"] == pytest.approx(sum(w) / 4)
    # lambda = 1: the poor-poor pair of equal advantages weighs 0.5, not sigmoid(-2)
    one = pair_weight_stats(np.array([-4.0]), np.array([-4.0]), np.array([1]), np.array([1]), 1.0)
    assert one["mean_weight"]["poor>poor"] == 0.5 and math.isnan(one["mean_weight"]["good>good"])


def _two_behaviour_data():
    data = make_point_dataset(n_episodes=20, expert_fraction=0.5, seed=0)
    episodes = np.asarray(data.metadata["segments"]["episode"])
    component = (np.arange(episodes.max() + 1) % 2).astype(float).tolist()  # odd episodes "poor"
    data.metadata["episodes"] = {"behaviour_component": component}
    return data, np.asarray(component, dtype=int)[episodes]


def test_segment_components_follow_each_segment_to_its_episode():
    data, expected = _two_behaviour_data()
    assert np.array_equal(segment_components(data), expected)
    good = component_subset(data, 0)
    keep = np.flatnonzero(expected == 0)
    assert len(good) == keep.size and np.array_equal(good.obs, data.obs[keep]) and np.array_equal(good.score, data.score[keep])
    assert np.array_equal(segment_components(good), np.zeros(keep.size, dtype=int))  # episodes follow the segments
    with pytest.raises(ValueError, match="component 7"):
        component_subset(data, 7)
    del data.metadata["episodes"]
    with pytest.raises(ValueError, match="behaviour_component"):
        segment_components(data)


def test_the_callback_records_without_changing_the_run():
    data, _ = _two_behaviour_data()

    def train(callback):
        th.manual_seed(0)
        model = CPL("MlpPolicy", PointGoalEnv(), data, batch_size=8, policy_kwargs=dict(net_arch=[16]), seed=0)
        model.learn(30, callback=callback)
        return model

    cb = PairWeightCallback(data, freq=10, n_pairs=64)
    watched, plain = train(cb), train(None)
    for a, b in zip(watched.policy.parameters(), plain.policy.parameters()):
        assert th.equal(a, b)
    assert [r["step"] for r in cb.records] == [0, 10, 20, 30]
    first, last = cb.records[0], cb.records[-1]
    assert sum(first["share"].values()) == pytest.approx(1.0)
    assert 0.0 <= last["poor_winner_share"] <= 1.0
    # the record's -log pi per step of the good segments, recomputed from the trained policy
    good = np.unique(np.concatenate([cb.win, cb.lose]))
    good = good[cb.components[good] == 0]
    obs = th.as_tensor(data.obs[good]).reshape(-1, data.obs.shape[-1])
    act = th.as_tensor(data.action[good]).reshape(-1, data.action.shape[-1])
    with th.no_grad():
        nll = -watched.policy.log_prob(obs, act).reshape(len(good), -1).mean(dim=1).mean()
    assert last["nll_per_step"]["good"] == pytest.approx(float(nll), rel=1e-5)


def test_the_report_shows_the_first_and_last_record(tmp_path):
    rec = lambda share, w: {  # noqa: E731
        "poor_winner_share": share,
        "mean_weight": dict.fromkeys(KINDS, w),
        "nll_per_step": {"good": 0.25, "poor": 1.1},
    }
    run = {"algo": "cpl", "method": "cpl_mixed", "seed": 0, "steps": 20, "success": [0.12, 0.2], "final_success": 0.16}
    with_pw = tmp_path / "a.json"
    with_pw.write_text(json.dumps(run | {"pair_weights": [rec(0.22, 0.99), rec(0.42, 0.5)]}))
    plain = tmp_path / "b.json"
    plain.write_text(json.dumps(run | {"method": "cpl_goodhalf", "seed": 1}))
    lines = report([str(with_pw), str(plain)]).splitlines()
    assert (
        lines[2]
        == "| cpl_mixed s0 (20 steps) | 16 | .12 .20 | 0.42 (start 0.22) | 0.50 | 0.50 | 0.50 | 0.50 | 0.250 / 1.100 |"
    )
    assert lines[3].startswith("| cpl_goodhalf s1 (20 steps) | 16 | .12 .20 |") and len(lines) == 4
