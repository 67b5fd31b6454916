"""Where CPL's gradient goes on two-behaviour data: the weight of each pair by the behaviours of its two segments.

For one pair, ``L = softplus(-(A_w - lambda * A_l))`` with ``A = alpha * sum_t log pi(a_t|s_t)``, so

    dL/dA_w = -w,   dL/dA_l = lambda * w,   w = sigmoid(-(A_w - lambda * A_l))

``w`` is the pair's weight: a pair the policy already orders with a wide margin (``w`` near 0) teaches nothing.
CPL raises the likelihood of each winner's actions with weight ``alpha * w`` and lowers each loser's with
``alpha * lambda * w``: a *weighted behaviour cloning of the winners*. On data from a good and a poor behaviour
(``perturbed-expert-mix``: each episode's ``behaviour_component``, 0 good and 1 poor) the pairs fall in four kinds
by (winner, loser): good-good, good-poor, poor-good, poor-poor. The question it was built for: where the poor half's
actions are much noisier, are the good-poor pairs decided at once (``w`` near 0), leaving the winners of the
good-good and poor-poor pairs, many of them poor segments, to be imitated? (benchmark.md section 14.5: they are, but
CPL on the good half alone learns little too, so that is not the whole story.)

:class:`PairWeightCallback` records, every ``freq`` steps of an offline run, on fixed pairs of the dataset:
the share and mean weight ``w`` of each kind, the share of the total winner weight that goes to poor winners
(``poor_winner_share``), and the policy's mean per-step ``-log pi(a|s)`` on each behaviour's segments. It draws
its pairs with its own generator and runs without gradients, so the run it watches is unchanged.
``compare.py --pair-weights`` attaches it and writes its records in the result's ``pair_weights``.

    python benchmarks/pair_weights.py subset --data drawer-open-mixed-regret-s0.npz --component 0 --out good.npz
    python benchmarks/pair_weights.py report benchmarks/results/pair_weights/*.json
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_cpl.common.losses import segment_advantage
from sb3_cpl.common.step import SegmentBatch
from sb3_cpl.common.utils import scale_action
from sb3_cpl.data import PreferenceDataset

KINDS = ("good>good", "good>poor", "poor>good", "poor>poor")


def segment_components(data: PreferenceDataset) -> np.ndarray:
    """(S,) behaviour component (0 good, 1 poor, ...) of each segment, from the metadata of a generated dataset.

    :param data: a dataset generated with ``perturbed-expert-mix`` (``metadata['episodes']['behaviour_component']``
        and ``metadata['segments']['episode']``)
    :raises ValueError: when the metadata lack either field
    """
    episode = data.episodes()  # checked there: one integer per segment (DatasetError, a ValueError, otherwise)
    try:
        comp = np.asarray((data.metadata or {})["episodes"]["behaviour_component"], dtype=np.int64)
    except (KeyError, TypeError) as e:
        raise ValueError(
            f"{data.source or 'dataset'}: metadata needs episodes.behaviour_component (a perturbed-expert-mix dataset); "
            f"missing {e}"
        ) from None
    if episode is None:
        raise ValueError(f"{data.source or 'dataset'}: metadata needs segments.episode (a perturbed-expert-mix dataset)")
    return comp[episode]


def pair_weight_stats(
    adv_win: np.ndarray, adv_lose: np.ndarray, comp_win: np.ndarray, comp_lose: np.ndarray, contrastive_bias: float
) -> dict[str, Any]:
    """The weight ``w = sigmoid(-(A_w - lambda A_l))`` of each pair, summarised by the pair's kind.

    :param adv_win: (P,) advantage of each pair's preferred segment
    :param adv_lose: (P,) advantage of its other segment
    :param comp_win: (P,) behaviour component of the preferred segment (0 good, anything else poor)
    :param comp_lose: (P,) component of the other segment
    :param contrastive_bias: lambda
    :return: ``share`` and ``mean_weight`` of each kind (NaN where a kind has no pair), ``poor_winner_share``
        (sum of ``w`` over pairs with a poor winner / sum of ``w``) and ``mean_weight`` over all pairs
    """
    margin = np.asarray(adv_win, dtype=np.float64) - contrastive_bias * np.asarray(adv_lose, dtype=np.float64)
    w = 1.0 / (1.0 + np.exp(margin))  # sigmoid(-margin)
    win_poor, lose_poor = np.asarray(comp_win) != 0, np.asarray(comp_lose) != 0
    masks = {
        "good>good": ~win_poor & ~lose_poor,
        "good>poor": ~win_poor & lose_poor,
        "poor>good": win_poor & ~lose_poor,
        "poor>poor": win_poor & lose_poor,
    }
    n = max(len(w), 1)
    total = float(w.sum())
    return {
        "share": {k: float(m.sum() / n) for k, m in masks.items()},
        "mean_weight": {k: float(w[m].mean()) if m.any() else float("nan") for k, m in masks.items()},
        "poor_winner_share": float(w[win_poor].sum() / total) if total > 0 else float("nan"),
        "mean_weight_all": float(w.mean()) if len(w) else float("nan"),
    }


class PairWeightCallback(BaseCallback):
    """Every ``freq`` steps, :func:`pair_weight_stats` of the model's policy on ``n_pairs`` fixed pairs of ``data``.

    The pairs are drawn once (``seed``) from all segments and labelled by the dataset's ``score`` (pairs with equal
    scores are left out); each record also holds the policy's mean per-step ``-log pi(a|s)`` on the good and the poor
    segments of those pairs. For CPL-KL (a model with a ``ref_policy``) the advantage is the one it trains on,
    ``alpha * sum_t (log pi - log pi_ref)``; the ``-log pi`` stays the policy's own.

    :param data: the training dataset, with scores and behaviour components (:func:`segment_components`)
    :param freq: record every this many calls (training steps); also once at the start
    :param n_pairs: fixed pairs per record
    :param chunk: segments per forward pass
    :param seed: seed of the pairs
    """

    def __init__(self, data: PreferenceDataset, freq: int = 1000, n_pairs: int = 1024, chunk: int = 256, seed: int = 0):
        super().__init__(verbose=0)
        if data.score is None:
            raise ValueError(f"{data.source or 'dataset'}: PairWeightCallback needs per-segment scores")
        self.data, self.freq, self.chunk = data, int(freq), int(chunk)
        self.components = segment_components(data)
        rng = np.random.default_rng(seed)
        idx = rng.integers(len(data), size=(n_pairs, 2))
        s = np.asarray(data.score)
        idx = idx[(s[idx[:, 0]] != s[idx[:, 1]]) & (idx[:, 0] != idx[:, 1])]
        first_wins = s[idx[:, 0]] > s[idx[:, 1]]
        self.win = np.where(first_wins, idx[:, 0], idx[:, 1])
        self.lose = np.where(first_wins, idx[:, 1], idx[:, 0])
        # the pairs' segments, each once, and where each pair's two segments sit among them
        self.segs, where = np.unique(np.concatenate([self.win, self.lose]), return_inverse=True)
        self.win_at, self.lose_at = where[: len(self.win)], where[len(self.win) :]
        mask = data.mask[self.segs] if data.mask is not None else np.ones((len(self.segs), data.obs.shape[1]), dtype=bool)
        self.mask = th.as_tensor(mask, dtype=th.float32)
        self.action: np.ndarray | None = None  # the segments' actions on the policy's scale, set at the start
        self.records: list[dict[str, Any]] = []

    def _on_training_start(self) -> None:
        self.action = scale_action(self.model.action_space, self.data.action[self.segs])
        self._record()

    def _on_step(self) -> bool:
        if self.n_calls % self.freq == 0:
            self._record()
        return True

    @th.no_grad()
    def _record(self) -> None:
        model, segs, action = self.model, self.segs, self.action
        assert action is not None
        device = model.device
        was_training = model.policy.training
        model.policy.set_training_mode(False)
        ref = getattr(model, "ref_policy", None)  # CPL-KL: the advantage is relative to its frozen reference
        per_step: list[th.Tensor] = []
        ratio: list[th.Tensor] = []
        try:
            for i in range(0, len(segs), self.chunk):
                sl = slice(i, i + self.chunk)
                seg = SegmentBatch(
                    th.as_tensor(self.data.obs[segs[sl]], device=device),
                    th.as_tensor(action[sl], device=device),
                    self.mask[sl].to(device),
                )
                lp = model.segment_log_prob(seg).float()
                per_step.append(lp.cpu())
                ratio.append((lp if ref is None else lp - model.segment_log_prob(seg, ref).float()).cpu())
        finally:
            model.policy.set_training_mode(was_training)
        log_prob, m = th.cat(per_step), self.mask
        adv = segment_advantage(th.cat(ratio), m, float(model.alpha)).numpy()
        stats = pair_weight_stats(
            adv[self.win_at],
            adv[self.lose_at],
            self.components[self.win],
            self.components[self.lose],
            float(model.contrastive_bias),
        )
        nll = (-(log_prob * m).sum(dim=1) / m.sum(dim=1).clamp_min(1)).numpy()
        comp = self.components[segs]
        stats["nll_per_step"] = {
            "good": float(nll[comp == 0].mean()) if (comp == 0).any() else float("nan"),
            "poor": float(nll[comp != 0].mean()) if (comp != 0).any() else float("nan"),
        }
        stats["step"] = int(self.num_timesteps)
        self.records.append(stats)


def component_subset(data: PreferenceDataset, component: int) -> PreferenceDataset:
    """The segments of one behaviour component only (e.g. 0: the good half of the mixed data), as a dataset.

    :param data: a ``perturbed-expert-mix`` dataset
    :param component: the component to keep
    """
    keep = np.flatnonzero(segment_components(data) == component)
    if keep.size == 0:
        raise ValueError(f"{data.source or 'dataset'}: no segment of behaviour component {component}")
    return data.subset(keep)


def report(paths: list[str]) -> str:
    """A markdown table of compare.py results: final success and, for runs with ``pair_weights``, the last record's
    poor-winner share, mean weight per pair kind and ``-log pi`` per step of each behaviour's segments.

    :param paths: compare.py result files
    """
    import json

    lines = [
        "| run | final success | curve | poor-winner share | w good>good | w good>poor | w poor>good | w poor>poor "
        "| -log pi good / poor |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for path in paths:
        r = json.loads(Path(path).read_text())
        curve = " ".join(f"{x:.2f}".lstrip("0") for x in r["success"])
        row = [f"{r.get('method', r['algo'])} s{r['seed']} ({r['steps']} steps)", f"{100 * r['final_success']:.0f}", curve]
        if r.get("pair_weights"):
            last = r["pair_weights"][-1]
            row.append(f"{last['poor_winner_share']:.2f} (start {r['pair_weights'][0]['poor_winner_share']:.2f})")
            row += [f"{last['mean_weight'][k]:.2f}" for k in KINDS]
            row.append(f"{last['nll_per_step']['good']:.3f} / {last['nll_per_step']['poor']:.3f}")
        else:
            row += [""] * 6
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def main() -> None:
    import argparse

    p = argparse.ArgumentParser(description="The mixed data's probe: one behaviour's segments as a dataset, or a report.")
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("subset", help="write the segments of one behaviour component as a dataset")
    s.add_argument("--data", required=True, help="a perturbed-expert-mix dataset (.npz)")
    s.add_argument("--component", type=int, default=0, help="the component to keep (0: the good half)")
    s.add_argument("--out", required=True, help="the new dataset (.npz)")
    r = sub.add_parser("report", help="a markdown table of compare.py results (with --pair-weights records)")
    r.add_argument("results", nargs="+", help="compare.py result files")
    args = p.parse_args()
    if args.cmd == "report":
        print(report(args.results))
        return
    data = component_subset(PreferenceDataset.load(args.data), args.component)
    data.save(args.out)
    print(f"{args.out}: {len(data)} segments of component {args.component}")


if __name__ == "__main__":
    main()
