"""How the regret teacher's V* estimate ranks segments, with and without the tail bootstrap, on one dataset.

For ``n`` random segments of a two-behaviour dataset (``mixed``/``hard``): restore the simulator state before the
segment, replay its actions, and roll the scripted expert out 250 steps from both ends. From the same rollouts:
``V_100 + tail`` (the package's default: 100 steps plus ``gamma^100 r_99 / (1 - gamma)``), ``V_100`` (no tail) and
``V_250``. For each, the regret scores of the ``n`` segments, the poor component's share of their best 20% and
the score's spread within each component. Raw rows go to ``<dataset>.vstar.json``.

Usage::

    python benchmarks/regret_tail_check.py /path/to/sweep-into-hard-regret-s0.npz sweep-into-v3 120
"""

from __future__ import annotations

import json
import sys
from typing import Any

import gymnasium as gym
import numpy as np


def main() -> None:
    import sb3_cpl  # noqa: F401  (registers the ids)
    from sb3_cpl.data.dataset import PreferenceDataset
    from sb3_cpl.data.generate.teachers import regret_scores
    from sb3_cpl.envs.metaworld import ScriptedExpert

    path, env_id, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
    gamma = 0.99
    d = PreferenceDataset.load(path)
    assert d.sim_state is not None
    md = d.metadata
    comp_of_episode = np.array(md["episodes"]["behaviour_component"])
    seg_episode = np.array(md["segments"]["episode"])
    env = gym.make(env_id, disable_env_checker=True)
    env.reset(seed=0)
    base: Any = env.unwrapped
    expert = ScriptedExpert(env_id)
    idx = np.random.default_rng(0).choice(len(d), n, replace=False)

    def rollout(state: np.ndarray, steps: int) -> list[float]:
        obs = base.set_sim_state(state)
        rewards = []
        for _ in range(steps):
            obs, r, terminated, _, _ = base.step(expert(obs))
            rewards.append(float(r))
            if terminated:
                break
        return rewards

    def value(rewards: list[float], horizon: int, tail: bool) -> float:
        v = sum(gamma**k * r for k, r in enumerate(rewards[:horizon]))
        if tail and len(rewards) >= horizon:
            v += gamma**horizon * rewards[horizon - 1] / (1 - gamma)
        return v

    rows = []
    for i in idx:
        start_rewards = rollout(d.sim_state[i], 250)
        base.set_sim_state(d.sim_state[i])
        for a in d.action[i]:
            base.step(a)
        end_rewards = rollout(base.get_sim_state(), 250)
        rows.append(
            {
                "segment": int(i),
                "component": int(comp_of_episode[seg_episode[i]]),
                "stored_score": float(d.score[i]),
                **{
                    name: [value(start_rewards, h, tail), value(end_rewards, h, tail)]
                    for name, h, tail in (("v100_tail", 100, True), ("v100", 100, False), ("v250", 250, False))
                },
            }
        )
    with open(path + ".vstar.json", "w") as f:
        json.dump(rows, f)
    comp = np.array([r["component"] for r in rows])
    rewards = d.reward[idx]
    summary = {}
    for name in ("v100_tail", "v100", "v250"):
        v = np.array([r[name] for r in rows])
        score = regret_scores(rewards, v[:, 0], v[:, 1], gamma)
        top = np.argsort(score)[-len(score) // 5 :]
        summary[name] = {
            "poor_share_of_top20": float((comp[top] == 1).mean()),
            "corr_score_good": float(np.corrcoef(score, -comp)[0, 1]),
            "std_good": float(score[comp == 0].std()),
            "std_poor": float(score[comp == 1].std()),
            "mean_good": float(score[comp == 0].mean()),
            "mean_poor": float(score[comp == 1].mean()),
        }
    print(json.dumps({"dataset": path, "segments": n, "summary": summary}, indent=2))


if __name__ == "__main__":
    main()
