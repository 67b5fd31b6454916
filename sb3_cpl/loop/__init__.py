"""Iterative CPL: rounds of collecting with the current policy, asking, labelling and training."""

from sb3_cpl.loop.behaviours import PointToyBehaviour, default_behaviour
from sb3_cpl.loop.loop import IterativeCPL, LoopConfig, evaluate_policy_success
from sb3_cpl.loop.queries import (
    QUERY_METHODS,
    candidate_pairs,
    classifier_disagreement,
    classifier_ensemble,
    cpl_disagreement,
    ensemble_disagreement,
    select_queries,
)
from sb3_cpl.loop.rlhf_loop import IterativeRLHF, RLHFLoopConfig
from sb3_cpl.loop.teachers import LOOP_TEACHERS, HumanTeacher, SyntheticTeacher

__all__ = [
    "LOOP_TEACHERS",
    "QUERY_METHODS",
    "HumanTeacher",
    "IterativeCPL",
    "IterativeRLHF",
    "LoopConfig",
    "PointToyBehaviour",
    "RLHFLoopConfig",
    "SyntheticTeacher",
    "candidate_pairs",
    "classifier_disagreement",
    "classifier_ensemble",
    "cpl_disagreement",
    "default_behaviour",
    "ensemble_disagreement",
    "evaluate_policy_success",
    "select_queries",
]
