"""Alias of :mod:`sb3_cpl.data.generate.teachers` (the module moved there); kept so old imports work."""

from sb3_cpl.data.generate.teachers import (
    TEACHERS,
    check_teacher,
    critic_value,
    discounted_sum,
    expert_value,
    label_agreement,
    label_pairs,
    random_pairs,
    regret_scores,
    return_scores,
)

__all__ = [
    "TEACHERS",
    "check_teacher",
    "critic_value",
    "discounted_sum",
    "expert_value",
    "label_agreement",
    "label_pairs",
    "random_pairs",
    "regret_scores",
    "return_scores",
]
