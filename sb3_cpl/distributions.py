"""The action distributions' log-likelihoods, numpy (for data: the behaviours, the toy) and torch (for policies) side
by side: the bottom layer that :mod:`sb3_cpl.data` and :mod:`sb3_cpl.common` both import, so neither imports the other
upwards.

**What is computed at the action bounds.** The package's behaviours draw ``a_pre ~ N(mu(s), sigma^2 I)`` and store
``a = clip(a_pre, low, high)``. The stored action then has a density inside the bounds and a point mass on each
bound, so its exact log-likelihood (with respect to Lebesgue measure plus atoms at the bounds) is, per dimension,

- ``log N(a; mu, sigma^2)`` where ``low < a < high`` (the Gaussian density: clipping does not move the action),
- ``log Phi((low - mu) / sigma)`` where ``a == low`` (the Gaussian's mass below the bound),
- ``log Phi((mu - high) / sigma)`` where ``a == high`` (its mass above the bound),

summed over the action dimensions.
"""

from __future__ import annotations

import math

import numpy as np
import torch as th
from scipy.special import log_ndtr

LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def clipped_gaussian_log_prob_np(
    action: np.ndarray,
    mean: np.ndarray,
    std: float | np.ndarray,
    low: float | np.ndarray | None = -1.0,
    high: float | np.ndarray | None = 1.0,
) -> np.ndarray:
    """Log-likelihood of ``action = clip(mean + std * eps, low, high)``, ``eps ~ N(0, I)``, summed over the last axis.

    Inside the bounds the Gaussian log-density, on a bound the log of the Gaussian's mass beyond it (see the module
    docstring). ``low``/``high`` None: no clipping on that side.

    :param action: (..., D) stored (clipped) actions
    :param mean: (..., D) means of the Gaussian before clipping
    :param std: its standard deviation(s), > 0
    :param low: lower bound(s) of the clip
    :param high: upper bound(s) of the clip
    :return: (...) float64 log-likelihoods
    """
    a = np.asarray(action, dtype=np.float64)
    mu = np.asarray(mean, dtype=np.float64)
    sigma = np.broadcast_to(np.asarray(std, dtype=np.float64), a.shape)
    if not (sigma > 0).all():
        raise ValueError(f"std must be > 0, got {np.min(sigma)}")
    z = (a - mu) / sigma
    out = -0.5 * z**2 - np.log(sigma) - LOG_SQRT_2PI
    if low is not None:
        lo = np.broadcast_to(np.asarray(low, dtype=np.float64), a.shape)
        at_low = a <= lo
        out = np.where(at_low, log_ndtr((lo - mu) / sigma), out)
    if high is not None:
        hi = np.broadcast_to(np.asarray(high, dtype=np.float64), a.shape)
        at_high = a >= hi
        out = np.where(at_high, log_ndtr((mu - hi) / sigma), out)
    return out.sum(axis=-1)


def uniform_log_prob(low: float | np.ndarray, high: float | np.ndarray, action_dim: int) -> float:
    """``log`` of the uniform density on the box ``[low, high]^D``."""
    width = np.broadcast_to(np.asarray(high, dtype=np.float64) - np.asarray(low, dtype=np.float64), (action_dim,))
    return float(-np.log(width).sum())


def clipped_gaussian_log_prob(
    actions: th.Tensor,
    mean: th.Tensor,
    log_std: th.Tensor,
    low: float | th.Tensor | None = -1.0,
    high: float | th.Tensor | None = 1.0,
) -> th.Tensor:
    """Log-likelihood of ``a = clip(mean + std * eps, low, high)``, ``eps ~ N(0, I)``, summed over the last axis:
    the Gaussian log-density inside the bounds, the log of the Gaussian's mass beyond a bound on it::

        log pi(a|s) = sum_d  log N(a_d; mu_d, sigma_d)          low < a_d < high
                             log Phi((mu_d - high) / sigma_d)     a_d >= high   (P[mu + sigma eps >= high])
                             log Phi((low - mu_d) / sigma_d)      a_d <= low

    the torch twin of :func:`clipped_gaussian_log_prob_np` (the behaviours' own likelihood), so a policy and its
    data's ``behaviour_log_prob`` are in the same units; also the likelihood that
    :func:`sb3_cpl.data.behaviour_logp.estimate` fits.

    :param actions: (B, D) actions
    :param mean: (B, D) means before the clip
    :param log_std: (B, D) log standard deviations
    :param low: lower bound(s) of the clip (None: no clip on that side)
    :param high: upper bound(s) of the clip (None: no clip on that side)
    :return: (B,) log-likelihoods
    """
    a, mu = actions.float(), mean.float()
    sigma = log_std.float().exp()
    out = -0.5 * th.square((a - mu) / sigma) - th.log(sigma) - LOG_SQRT_2PI
    if low is not None:
        out = th.where(a <= low, th.special.log_ndtr((low - mu) / sigma), out)
    if high is not None:
        out = th.where(a >= high, th.special.log_ndtr((mu - high) / sigma), out)
    return out.sum(dim=-1)
