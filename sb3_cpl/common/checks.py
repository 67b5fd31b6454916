"""Checks that turn diverging training into clear errors: non-finite losses (unknown env ids:
:mod:`sb3_cpl.envs.registry`)."""

from __future__ import annotations

import difflib
import math
from collections.abc import Collection, Iterable, Mapping
from typing import Any

import numpy as np
import torch as th

__all__ = ["NonFiniteLossError", "check_finite_loss"]


class NonFiniteLossError(FloatingPointError):
    """A loss term became NaN or inf during training; the message names the algorithm, the step and the term."""


#: the smallest advantage temperature of IPL / P-IQL's weights exp(A / beta): below it they are max_weight or 0
MIN_BETA = 1e-3


def check_number(name: str, value: Any, low: float | None = None, high: float | None = None, low_open: bool = False) -> float:
    """A hyperparameter that must be a finite real number in [low, high] (``(low, high]`` when ``low_open``).

    :param name: the argument's name (for the message)
    :param value: the value given
    :param low: the smallest value allowed (None: no bound)
    :param high: the largest value allowed (None: no bound)
    :param low_open: ``low`` itself is refused
    :raises ValueError: naming the argument, the range and the value
    """
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    ok = ok and math.isfinite(float(value))
    if ok and low is not None:
        ok = float(value) > low if low_open else float(value) >= low
    if ok and high is not None:
        ok = float(value) <= high
    if not ok:
        lo = "-inf" if low is None else f"{low:g}"
        hi = "inf" if high is None else f"{high:g}"
        raise ValueError(f"{name} must be a finite number in {'(' if low_open else '['}{lo}, {hi}], got {value!r}")
    return float(value)


def check_keywords(owner: str, given: Iterable[str], allowed: Collection[str], known: Iterable[str] = ()) -> None:
    """Refuse a keyword argument that a constructor taking options as ``**kwargs`` does not know, with Python's own
    message for an unexpected keyword argument (and the closest known keyword).

    :param owner: what was called, e.g. ``CPL.__init__``
    :param given: the keywords given as options
    :param allowed: the options' names
    :param known: every keyword the call takes (for the suggestion; default: ``allowed``)
    :raises TypeError: naming ``owner`` and the first unknown keyword
    """
    for name in given:
        if name not in allowed:
            close = difflib.get_close_matches(name, list(known) or list(allowed), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise TypeError(f"{owner}() got an unexpected keyword argument {name!r}{hint}")


def check_integer(name: str, value: Any, low: int = 0) -> int:
    """A hyperparameter that must be a whole number >= ``low`` (``2.5``, ``True`` and ``"3"`` are refused).

    :param name: the argument's name (for the message)
    :param value: the value given
    :param low: the smallest value allowed
    :raises ValueError: naming the argument and the value
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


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
