"""Would PPL's learning test catch a dropped KL term if PPL's actor were a clipped Gaussian? (benchmark.md section 14)

    nice -n 10 python benchmarks/ppl_kl_probe.py > benchmarks/results/algos/kl_probe.jsonl

PPL with section 14.1's two changes (clipped-Gaussian actor, lambda 0.5) at ``tests/test_ppl.py``'s settings (the toy
data, 1,000 steps, batch 32, lr 1e-3, alpha 0.02, MLP 64x64, 100 evaluation episodes), intact and under each of the
test's mutations of ``ppl_segment_score`` (:data:`MUTATIONS`: sign flipped, KL term dropped), seeds 0 and 1, no BC
(``form="paper"`` with the clipped actor and lambda given). One JSON line per run. Success is
:func:`sb3_cpl.loop.evaluate_policy_success` on episodes 123..222; the recorded ``kl_probe.jsonl`` was evaluated with the
learning test's own helper (the same 100 episodes' count, other reset seeds).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import sb3_cpl.ppl.ppl as ppl_module  # noqa: E402
from sb3_cpl import PPL  # noqa: E402
from sb3_cpl.data.toy import make_point_dataset  # noqa: E402
from sb3_cpl.loop import evaluate_policy_success  # noqa: E402

#: broken forms of ``ppl_segment_score`` that a learning test must catch (tests/test_ppl.py runs them too)
MUTATIONS = {
    "sign_flipped": lambda score: lambda *a, **k: -score(*a, **k),
    # the KL term dropped: CPL's alpha * sum log pi with the same lambda = 1
    "kl_dropped": lambda score: lambda lp, blp, mask, alpha, gamma, kl_coef=1.0: score(lp, blp, mask, alpha, gamma, 0.0),
}


def main() -> None:
    th.set_num_threads(1)
    data = make_point_dataset(n_episodes=300, expert_fraction=0.3, seed=0)
    policy_kwargs = dict(net_arch=[64, 64], distribution="clipped_gaussian")
    kw = dict(batch_size=32, learning_rate=1e-3, alpha=0.02, policy_kwargs=policy_kwargs, contrastive_bias=0.5, form="paper")
    intact = ppl_module.ppl_segment_score
    try:
        for seed in (0, 1):
            for mutation in [None, *sorted(MUTATIONS)]:
                ppl_module.ppl_segment_score = intact if mutation is None else MUTATIONS[mutation](intact)
                model = PPL("MlpPolicy", "PointGoal-v0", data, seed=seed, **kw).learn(1000)
                success = evaluate_policy_success(model, "PointGoal-v0", 100, 123)["success_rate"]
                row = dict(seed=seed, steps=1000, mutation=mutation, success=success)
                print(json.dumps(row), flush=True)
    finally:
        ppl_module.ppl_segment_score = intact


if __name__ == "__main__":
    main()
