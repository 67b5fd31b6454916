"""PT: the Preference Transformer's reward model and IQL on the transitions it relabels (Kim et al., ICLR 2023).

The CPL paper's second baseline. It is P-IQL (:class:`~sb3_cpl.piql.PIQL`: the shared offline loop, the same
IQL code and networks) with the reward model swapped for :class:`PreferenceTransformerRewardModel`::

    reward model: S(sigma) = sum_t w_t r_t  (causal transformer over (s, a) tokens, preference attention weights w_t)
                  fit with Bradley-Terry on S(sigma1), S(sigma2)
    IQL:          transitions (s_t, a_t, r_t, s_{t+1}) of the segments, r_t = the model's reward at step t given
                  the segment's steps 0..t (PT's code, ``label_mode=last``), then P-IQL's V / Q / actor losses

Defaults that follow PT's recipe rather than P-IQL's: the reward model first, then IQL on the frozen model's
rewards (``reward_schedule="sequential"``, PT's two-stage pipeline). The rewards' scale is free: the Bradley-Terry
loss on a *weighted mean* ``sum_t w_t r_t`` (the ``w_t`` sum to 1) fixes the mean's scale, so ``r_t`` comes out about
``H`` times a summed model's per-step reward (``H`` the segment length). The default
``reward_normalization="length"`` divides each ``r_t`` by its segment's ``H``: IQL then sees rewards in the units of
P-IQL's summed ones, at the same ``beta`` and ``expectile``, so P-IQL and PT differ only in the reward model. PT's
code rescales by the range of trajectory returns instead (IQL's D4RL recipe, tuned with IQL's D4RL ``beta``).
Measured on drawer-open (benchmark.md section 15.1, seed 0): with standardised rewards (std 1) ``exp(A / beta)``
puts the actor's weight on a few transitions (effective sample size 8% of a batch) and PT ends at 1%; with
``length`` the weights stay even and PT ends at 67%.
"""

from __future__ import annotations

from typing import Any, ClassVar

from sb3_cpl.piql.piql import PIQL, RewardNormalization, RewardSchedule
from sb3_cpl.reward.model import PreferenceRewardModel
from sb3_cpl.reward.transformer import PT_REWARD_KWARGS, PreferenceTransformerRewardModel

__all__ = ["PT", "PT_REWARD_KWARGS"]


class PT(PIQL):
    """Preference Transformer + IQL: P-IQL with the Preference Transformer as its reward model.

    Every parameter is P-IQL's (see :class:`~sb3_cpl.piql.PIQL`, the same constructor); these differ:

    :param reward_schedule: ``sequential`` (default, PT's two stages: the reward model alone for ``reward_steps``
        or ``reward_fraction`` of the steps, then IQL on its frozen rewards) or ``joint`` (P-IQL's default)
    :param reward_normalization: ``length`` (default; each reward divided by its segment's real steps),
        ``standardize`` (zero mean, unit std over the transitions) or ``none``
    :param reward_model: a fitted :class:`PreferenceTransformerRewardModel` (or its file) to start from
    :param reward_kwargs: the reward model's options (:data:`PT_REWARD_KWARGS`): ``embed_dim`` (64), ``n_layers``
        (1), ``n_heads`` (4), ``attn_dim`` (64), ``dropout`` (0.1), ``attn_dropout`` (0), ``max_length`` (1000),
        ``learning_rate`` (3e-4), ``weight_decay`` (0); ``batch_size``, ``mode`` and ``segment_length`` are the algorithm's own
    """

    # policy_aliases: P-IQL's (pt/policies.py names the same classes)
    reward_model_class: ClassVar[type[PreferenceRewardModel]] = PreferenceTransformerRewardModel
    _display_name: ClassVar[str] = "PT"
    default_reward_schedule: ClassVar[RewardSchedule] = "sequential"  # PT's two stages
    default_reward_normalization: ClassVar[RewardNormalization] = "length"  # IQL sees P-IQL's reward units
    reward_model: PreferenceTransformerRewardModel

    def _reward_model_defaults(self) -> dict[str, Any]:
        return {}  # the transformer's own sizes (no MLP widths to take from the actor)
