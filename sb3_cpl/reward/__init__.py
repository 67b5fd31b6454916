"""The preference reward models: :mod:`~sb3_cpl.reward.model` (:class:`PreferenceRewardModel`, an MLP ensemble fit
with Bradley-Terry, used by P-IQL, PPO-RLHF and the loop's disagreement queries) and :mod:`~sb3_cpl.reward.transformer`
(the Preference Transformer, PT's). Above :mod:`sb3_cpl.common` (their fit uses its sampler and losses), below the
algorithms."""
