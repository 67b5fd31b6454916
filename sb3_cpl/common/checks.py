"""Checks that turn diverging training into clear errors: non-finite losses (unknown env ids:
:mod:`sb3_cpl.envs.registry`)."""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch as th

__all__ = ["NonFiniteLossError", "check_finite_loss"]


class NonFiniteLossError(FloatingPointError):
    """A loss term became NaN or inf during training; the message names the algorithm, the step and the term."""


def check_finite_loss(
    algorithm: str, step: int, terms: Mapping[str, th.Tensor | float], applied: bool = False
) -> dict[str, float]:
    """The losses of one gradient step as floats, or :class:`NonFiniteLossError` when one is NaN or inf.

    Call it before ``optimizer.step()``, so that no update is made with a non-finite loss. The losses are
    scalars read back for the logger anyway, so the check costs no extra device synchronisation.

    :param algorithm: name of the algorithm, for the message
    :param step: the gradient step (1-based) being taken
    :param terms: the loss terms by name (scalar tensors or floats)
    :param applied: the update was already made when the check runs (said in the message)
    :return: the terms as floats
    :raises NonFiniteLossError: naming the algorithm, the step and the non-finite terms
    """
    values = {k: float(v.detach()) if isinstance(v, th.Tensor) else float(v) for k, v in terms.items()}
    bad = [f"{k} = {v}" for k, v in values.items() if not math.isfinite(v)]
    if bad:
        update = "the update with it was already applied" if applied else "no update was made with it"
        raise NonFiniteLossError(
            f"{algorithm}: training stopped at gradient step {step}: {', '.join(bad)} is not finite ({update}). "
            "Usual causes: a learning rate too high, a too large alpha / too small beta, or extreme values in the data"
        )
    return values
