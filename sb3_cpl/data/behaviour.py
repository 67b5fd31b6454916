"""Alias of :mod:`sb3_cpl.data.generate.behaviour` (the module moved there); kept so old imports work."""

from sb3_cpl.data.generate.behaviour import (
    BEHAVIOURS,
    CALIBRATED_STRENGTH,
    DEFAULT_ACTION_NOISE,
    DEFAULT_STRENGTH,
    BehaviourPolicy,
    PerturbedExpert,
    PolicyBehaviour,
    RandomBehaviour,
    make_behaviour,
)

__all__ = [
    "BEHAVIOURS",
    "CALIBRATED_STRENGTH",
    "DEFAULT_ACTION_NOISE",
    "DEFAULT_STRENGTH",
    "BehaviourPolicy",
    "PerturbedExpert",
    "PolicyBehaviour",
    "RandomBehaviour",
    "make_behaviour",
]
