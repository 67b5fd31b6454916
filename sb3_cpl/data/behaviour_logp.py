"""The behaviour policy's log-probability of each stored action (dataset key ``behaviour_log_prob``).

Known behaviours (:mod:`sb3_cpl.data.generate.behaviour`, the toy) write it while they act; :func:`estimate` fits a
behaviour-cloning model for data without it.

**What is computed at the action bounds.** Our behaviours draw ``a_pre ~ N(mu(s), sigma^2 I)`` and store
``a = clip(a_pre, low, high)``. The stored action then has a density inside the bounds and a point mass on each
bound, so its exact log-likelihood (with respect to Lebesgue measure plus atoms at the bounds) is, per dimension,

- ``log N(a; mu, sigma^2)`` where ``low < a < high`` (the Gaussian density: clipping does not move the action),
- ``log Phi((low - mu) / sigma)`` where ``a == low`` (the Gaussian's mass below the bound),
- ``log Phi((mu - high) / sigma)`` where ``a == high`` (its mass above the bound),

summed over the action dimensions (:func:`~sb3_cpl.distributions.clipped_gaussian_log_prob_np`). This is the
likelihood of the data that is actually stored; the log-density of the pre-clip action is not recoverable from the
file and would overstate the probability of a saturated action far from the mean. The values are in the env's action
units (a policy that works in [-1, 1] adds ``log((high_d - low_d) / 2)`` for each dimension inside the box to compare:
:func:`log_prob_in_unit_box`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sb3_cpl.data.dataset import DatasetError, PreferenceDataset
from sb3_cpl.distributions import clipped_gaussian_log_prob


def log_prob_in_unit_box(log_prob: np.ndarray, low: np.ndarray, high: np.ndarray, action: np.ndarray) -> np.ndarray:
    """Clipped-Gaussian log-likelihoods in the env's action units converted to the [-1, 1] scale SB3 policies work in.

    ``a' = 2 (a - low) / (high - low) - 1`` multiplies a density by ``(high - low) / 2`` in each dimension, so a
    dimension strictly inside the box gains ``log((high_d - low_d) / 2)``. A dimension on a bound holds the mass
    beyond it, which the change of scale leaves as it is: it gains nothing. The shift therefore depends on the step.

    :param log_prob: (..., ) summed log-likelihoods, in env units
    :param low: the action space's lower bounds, (D,)
    :param high: its upper bounds, (D,)
    :param action: the stored actions, (..., D), in env units: which dimensions sit on a bound
    """
    low64, high64 = np.asarray(low, np.float64), np.asarray(high, np.float64)
    act = np.asarray(action)
    inside = (act > low64) & (act < high64)
    shift = (inside * np.log((high64 - low64) / 2.0)).sum(axis=-1)
    return (np.asarray(log_prob, dtype=np.float64) + shift).astype(np.float32)


# ---------------------------------------------------------------------------------------------- estimation
def estimate(
    data: PreferenceDataset,
    steps: int = 2000,
    net_arch: tuple[int, ...] = (64, 64),
    learning_rate: float = 1e-3,
    batch_size: int = 256,
    low: float | np.ndarray | None = None,
    high: float | np.ndarray | None = None,
    seed: int = 0,
    verbose: int = 0,
) -> PreferenceDataset:
    """The dataset with ``behaviour_log_prob`` estimated by behaviour cloning (for data recorded without it).

    Fits a Gaussian ``N(mu_phi(s), diag(sigma_phi(s))^2)`` (an MLP with a mean and a bounded log-std head) to all the
    stored ``(s, a)`` steps by maximum likelihood, with the clipped-Gaussian likelihood of
    :func:`~sb3_cpl.distributions.clipped_gaussian_log_prob` (the stored actions are clipped to ``low``/``high``;
    default: the action bounds in ``metadata`` where finite, else none), then writes the fitted model's log-likelihood
    of every stored action. One model for the whole dataset: a mixture of behaviours is fitted by one
    state-conditioned Gaussian, which cannot tell two policies apart in the same state (the estimate is then the
    mixture's, not each segment's own policy's). Discrete actions are not supported.

    :param data: the dataset (continuous actions)
    :param steps: gradient steps of the fit
    :param net_arch: hidden layers of the MLP
    :param learning_rate: Adam's learning rate
    :param batch_size: steps per batch
    :param low: lower action bound of the clip (None: from the metadata's action space)
    :param high: upper action bound of the clip (None: from the metadata's action space)
    :param seed: seed of the network and the batches
    :param verbose: 1: print the final negative log-likelihood
    :return: a new dataset with ``behaviour_log_prob`` (and ``metadata["behaviour_log_prob"]`` saying how)
    """
    import torch as th
    from torch import nn

    for name, value in (("steps", steps), ("batch_size", batch_size)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r} (the fit would leave the model untrained)")
    if not (isinstance(learning_rate, (int, float)) and math.isfinite(learning_rate) and learning_rate > 0):
        raise ValueError(f"learning_rate must be a finite number > 0, got {learning_rate!r}")
    if data.action.dtype != np.float32:
        raise DatasetError(f"{data.source or 'dataset'}: field 'action': estimate() needs continuous actions")
    if low is None or high is None:
        b_low, b_high = _action_bounds(data)
        low = b_low if low is None else low
        high = b_high if high is None else high
    n, length = data.action.shape[:2]
    mask = data.mask if data.mask is not None else np.ones((n, length), dtype=bool)
    obs = th.as_tensor(data.obs.reshape(n * length, -1), dtype=th.float32)
    act = th.as_tensor(data.action.reshape(n * length, -1), dtype=th.float32)
    real = th.as_tensor(mask.reshape(-1))
    gen = th.Generator().manual_seed(seed)
    th.manual_seed(seed)
    obs_dim, act_dim = obs.shape[1], act.shape[1]
    layers: list[nn.Module] = []
    last = obs_dim
    for width in net_arch:
        layers += [nn.Linear(last, width), nn.ReLU()]
        last = width
    body = nn.Sequential(*layers)
    head = nn.Linear(last, 2 * act_dim)
    params = [*body.parameters(), *head.parameters()]
    optimizer = th.optim.Adam(params, lr=learning_rate)
    lo_t = None if low is None else th.as_tensor(np.broadcast_to(low, (act_dim,)).copy(), dtype=th.float32)
    hi_t = None if high is None else th.as_tensor(np.broadcast_to(high, (act_dim,)).copy(), dtype=th.float32)

    def log_lik(o: th.Tensor, a: th.Tensor) -> th.Tensor:
        mu, log_std = head(body(o)).chunk(2, dim=-1)
        return clipped_gaussian_log_prob(a, mu, log_std.clamp(-5.0, 2.0), lo_t, hi_t)

    real_idx = th.nonzero(real).squeeze(1)
    loss = th.zeros(())
    for _ in range(steps):
        k = real_idx[th.randint(real_idx.shape[0], (min(batch_size, real_idx.shape[0]),), generator=gen)]
        loss = -log_lik(obs[k], act[k]).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    if verbose:
        print(f"behaviour_logp.estimate: final NLL per step {float(loss.detach()):.4f}")
    with th.no_grad():
        est = th.cat([log_lik(obs[i : i + 65536], act[i : i + 65536]) for i in range(0, obs.shape[0], 65536)])
    blp = est.view(n, length).numpy().astype(np.float32)
    blp[~mask] = 0.0
    metadata = dict(data.metadata)
    metadata["behaviour_log_prob"] = {
        "source": "estimated",
        "method": "bc-gaussian (clipped-Gaussian likelihood, state-dependent mean and log-std)",
        "steps": steps,
        "net_arch": list(net_arch),
        "seed": seed,
        "low": None if low is None else np.broadcast_to(low, (act_dim,)).tolist(),
        "high": None if high is None else np.broadcast_to(high, (act_dim,)).tolist(),
    }
    return data.replace(behaviour_log_prob=blp, metadata=metadata)


def _action_bounds(data: PreferenceDataset) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The finite action bounds recorded in the metadata (None where absent or infinite)."""
    from sb3_cpl.data.spaces import spaces_from_metadata

    try:
        space: Any = spaces_from_metadata(data.metadata, str(data.source or "dataset"))[1]
    except ValueError:  # no spaces recorded
        return None, None
    low, high = getattr(space, "low", None), getattr(space, "high", None)
    if low is None or high is None or not (np.isfinite(low).all() and np.isfinite(high).all()):
        return None, None
    return np.asarray(low, np.float64).reshape(-1), np.asarray(high, np.float64).reshape(-1)


def agreement(estimated: np.ndarray, true: np.ndarray, mask: np.ndarray | None = None) -> dict[str, float]:
    """How close estimated per-step log-probs are to the true ones: Pearson and Spearman correlation, mean absolute
    error, mean difference (estimated - true), over the real steps; and the same correlations of the per-segment sums.
    """
    from scipy.stats import pearsonr, spearmanr

    m = np.ones(true.shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    e, t = np.asarray(estimated, np.float64), np.asarray(true, np.float64)
    seg_e, seg_t = (e * m).sum(axis=1), (t * m).sum(axis=1)
    return {
        "step_pearson": float(pearsonr(e[m], t[m])[0]),
        "step_spearman": float(spearmanr(e[m], t[m])[0]),
        "step_mae": float(np.abs(e[m] - t[m]).mean()),
        "step_bias": float((e[m] - t[m]).mean()),
        "segment_pearson": float(pearsonr(seg_e, seg_t)[0]),
        "segment_spearman": float(spearmanr(seg_e, seg_t)[0]),
    }
