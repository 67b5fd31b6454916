"""Policy-labeled Preference Learning (Cho et al., ICML 2025, arXiv 2505.06273) as an SB3 algorithm.

CPL reads every segment as if an optimal policy had produced it. PPL scores a segment with the regret of the
behaviour policy pi_beta that produced it ("policy label"), which adds a discounted KL(pi_beta || pi_theta) over the
segment's future to CPL's ``alpha * log pi``; the KL enters each segment of a pair with its own sign (the paper's
contrastive KL regularization). See :func:`sb3_cpl.common.losses.ppl_segment_score` for the exact formula.

**Which reading is implemented.** The paper's final practical objective (its appendix) was not available to us. This
implements the reading that its overview figure and abstract support (see ``/work/shared/reference/METHODS-NOTES.md``
and the issue note): per segment ``S = alpha * sum_t [log pi_theta(a_t|s_t) - beta * sum_{l>t} gamma^(l-t) KL_l]``,
loss ``-log sigmoid(S(sigma+) - lambda * S(sigma-))``, with

- ``KL_l`` estimated from the one action the behaviour took at ``s_l``:
  ``log pi_beta(a_l|s_l) - log pi_theta(a_l|s_l)`` (unbiased, since ``a_l ~ pi_beta(.|s_l)``). Only the per-step
  log-probability of the stored action is needed (the dataset key ``behaviour_log_prob``), not pi_beta's parameters;
- the expectation over pi_beta's future taken along the segment itself and truncated at its end;
- ``beta = kl_coef = 1`` (the derived weight); no entropy term ``H(pi_beta)`` (the final figure drops it).

**Two forms** (``form``). The default, ``clipped``, is the configuration that learns on Meta-World (benchmark.md's
PPL-CG): a Gaussian actor clipped to the action box (the behaviours' own model), CPL's conservative ``lambda = 0.5``,
``alpha = 0.02`` and behaviour cloning on all segments for the first 40% of the first ``learn()``. ``form="paper"``
is the paper's form as we read it: a tanh-squashed Gaussian, ``lambda = 1`` (plain Bradley-Terry, the DPO form), no
BC; with the table's budget it reached 0% on all 30 Meta-World runs. An explicit argument overrides either form.
"""

from __future__ import annotations

import math
import warnings
from typing import Any, Literal

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.type_aliases import GymEnv
from typing_extensions import Unpack

from sb3_cpl.common.losses import ppl_segment_score
from sb3_cpl.common.offline import OfflineOptions
from sb3_cpl.common.policies import PreferencePolicy
from sb3_cpl.common.step import BCData, PreferenceBatch
from sb3_cpl.cpl.cpl import CPL
from sb3_cpl.data.behaviour_logp import log_prob_in_unit_box
from sb3_cpl.data.dataset import DatasetError, PreferenceDataset
from sb3_cpl.data.named import PrefData

PPLForm = Literal["clipped", "paper"]
#: the values each form gives the arguments left at None (``bc_fraction``: BC steps as a share of the first learn())
FORMS: dict[str, dict[str, Any]] = {
    "clipped": {"alpha": 0.02, "contrastive_bias": 0.5, "distribution": "clipped_gaussian", "bc_fraction": 0.4},
    "paper": {"alpha": 0.02, "contrastive_bias": 1.0, "distribution": "gaussian", "bc_fraction": 0.0},
}

#: the largest |log pi_beta(a|s)| per step taken as a log-probability (a Gaussian of std 1e-6 in 39 dimensions: ~500)
MAX_ABS_LOG_PROB = 1e4


class PPL(CPL):
    """Policy-labeled Preference Learning: CPL's contrastive loss on scores measured relative to each segment's
    behaviour policy (needs ``behaviour_log_prob`` in the data, or ``estimate_behaviour=True``).

    Per segment ``S = alpha * sum_l [log pi(a_l|s_l) - beta * w_l * (log pi_beta(a_l|s_l) - log pi(a_l|s_l))]``,
    ``w_l = gamma + ... + gamma^l``; per pair ``softplus(-(S_win - lambda * S_lose))``
    (:func:`~sb3_cpl.common.losses.ppl_loss`). Shares CPL's loop, sampler, BC pretraining and chunked backward.

    The policy should have a density, since the KL compares ``log pi`` with the behaviour's log-density: the default
    form's ``clipped_gaussian`` (a Gaussian clipped to the box: a density inside, a mass on the faces) is the same
    model as the package's behaviours (Gaussian noise, then the env's clip), for data with many actions on the
    bounds; ``form="paper"`` uses ``gaussian`` (tanh-squashed). The behaviour's
    log-probabilities (env action units) are shifted by ``sum log((high - low) / 2)`` to the policy's [-1, 1] scale.

    :param policy: ``MlpPolicy``, ``CnnPolicy``, ``MultiInputPolicy`` or a policy class
    :param env: environment (or gymnasium id) for spaces and evaluation
    :param pref_data: the dataset, its path, a dataset name or ``auto`` (see :class:`~sb3_cpl.cpl.CPL`)
    :param alpha: temperature of ``alpha * log pi`` (None: the form's, 0.02)
    :param gamma: discount of the KL terms over a segment's future (0.99)
    :param kl_coef: beta, the weight of the KL terms (1: the derived objective; 0: CPL with the same lambda)
    :param contrastive_bias: lambda in (0, 1], weight of the losing segment (None: the form's, ``clipped`` 0.5,
        ``paper`` 1: plain Bradley-Terry)
    :param form: ``clipped`` (default: the configuration that learns on Meta-World) or ``paper`` (the paper's form
        as read here); it fills the arguments left at None (``alpha``, ``contrastive_bias``, ``bc_steps``, the
        policy's ``distribution``)
    :param estimate_behaviour: data without ``behaviour_log_prob`` gets a BC estimate
        (:func:`sb3_cpl.data.behaviour_logp.estimate`) instead of an error
    :param bc_steps: behaviour-cloning steps before the PPL loss (None: the form's, ``clipped`` 40% of the first
        ``learn()``'s steps, ``paper`` 0)
    :param bc_coef: weight of a BC regularizer added to the PPL loss
    :param bc_data: segments BC uses, ``all`` or ``preferred``
    :param lr_warmup_steps: learning-rate warm-up after BC pretraining
    :param kwargs: the options of every offline algorithm (:class:`~sb3_cpl.common.offline.OfflineOptions`), with
        CPL's defaults; ``policy_kwargs["distribution"]`` defaults to the form's
    """

    _pref_loss = "ppl_loss"

    def __init__(
        self,
        policy: str | type[PreferencePolicy],
        env: GymEnv | str | None,
        pref_data: PrefData | None = None,
        *,
        alpha: float | None = None,
        gamma: float = 0.99,
        kl_coef: float = 1.0,
        contrastive_bias: float | None = None,
        form: PPLForm = "clipped",
        estimate_behaviour: bool = False,
        bc_steps: int | None = None,
        bc_coef: float = 0.0,
        bc_data: BCData = "all",
        lr_warmup_steps: int = 1000,
        **kwargs: Unpack[OfflineOptions],
    ) -> None:
        options = self.resolve_options(kwargs)  # CPL's relabel and kl_reference are not PPL's: refused here
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1], got {gamma}")
        if not (kl_coef >= 0 and math.isfinite(kl_coef)):
            raise ValueError(f"kl_coef (beta) must be a finite number >= 0, got {kl_coef}")
        if form not in FORMS:
            raise ValueError(f"form must be one of {tuple(FORMS)}, got {form!r}")
        defaults = FORMS[form]
        alpha = defaults["alpha"] if alpha is None else alpha
        contrastive_bias = defaults["contrastive_bias"] if contrastive_bias is None else contrastive_bias
        # BC's length as a share of the first learn(), fixed to steps when it starts (saved as bc_steps)
        self._bc_fraction: float | None = defaults["bc_fraction"] if bc_steps is None else None
        self.form = form
        self.gamma = gamma
        self.kl_coef = kl_coef
        self.estimate_behaviour = estimate_behaviour
        policy_kwargs = options["policy_kwargs"] = dict(options["policy_kwargs"] or {})
        policy_kwargs.setdefault("distribution", defaults["distribution"])
        if policy_kwargs["distribution"] == "deterministic":
            warnings.warn(
                "PPL with a deterministic policy: its 'log pi' is -||mu(s) - a||^2, not a density, so the KL to the "
                "behaviour's log-density is off by an unknown constant per step; use distribution='gaussian' or "
                "'clipped_gaussian'",
                UserWarning,
                stacklevel=2,
            )
        bc_steps = 0 if bc_steps is None else bc_steps  # the form's share is fixed at the first learn()
        super().__init__(
            policy,
            env,
            pref_data,
            alpha=alpha,
            contrastive_bias=contrastive_bias,
            bc_steps=bc_steps,
            bc_coef=bc_coef,
            bc_data=bc_data,
            lr_warmup_steps=lr_warmup_steps,
            **options,
        )

    def _check_phases(self, total_timesteps: int) -> None:
        fraction = getattr(self, "_bc_fraction", None)
        if fraction is not None and self.num_timesteps == 0:  # the form's BC share of this first learn()
            self.bc_steps = int(fraction * total_timesteps)
            self._bc_done = self.bc_steps == 0
            self._bc_fraction = None
        super()._check_phases(total_timesteps)

    def _attach_preference_data(self, data: PreferenceDataset) -> None:
        """Attach the data (see :meth:`CPL._attach_preference_data`); it must hold ``behaviour_log_prob`` unless
        ``estimate_behaviour`` is set.

        :param data: the dataset
        """
        if data.behaviour_log_prob is None:
            if not self.estimate_behaviour:
                raise DatasetError(
                    f"{data.source or 'dataset'}: field 'behaviour_log_prob': PPL needs the behaviour policy's "
                    "log-probability of every action, and this dataset has none. Generate the data with a behaviour of "
                    "known noise (collect, the toy), run `sb3-cpl estimate-behaviour-logp`, or pass "
                    "estimate_behaviour=True"
                )
            from sb3_cpl.data.behaviour_logp import estimate

            data = estimate(data, seed=self.seed or 0, verbose=self.verbose)
        if isinstance(self.action_space, spaces.Box):  # env units -> the policy's [-1, 1] scale
            low, high = self.action_space.low, self.action_space.high
            if not (np.isfinite(low).all() and np.isfinite(high).all()):
                raise ValueError(f"PPL needs finite action bounds (the policy works in [-1, 1]), got {self.action_space}")
            assert data.behaviour_log_prob is not None
            # per step: a density gains log(half width) in each dimension inside the box, a mass on a bound nothing
            data = data.replace(behaviour_log_prob=log_prob_in_unit_box(data.behaviour_log_prob, low, high, data.action))
        assert data.behaviour_log_prob is not None
        blp = np.abs(data.behaviour_log_prob)
        if blp.size and float(blp.max()) > MAX_ABS_LOG_PROB:
            seg, step = np.unravel_index(int(np.argmax(blp)), blp.shape)
            raise DatasetError(
                f"{data.source or 'dataset'}: field 'behaviour_log_prob': expected log-probabilities of size at most "
                f"{MAX_ABS_LOG_PROB:g} per step (a density's log over a few dozen action dimensions), found "
                f"{float(data.behaviour_log_prob[seg, step]):.4g} at segment {int(seg)}, step {int(step)}: the KL "
                "term would swamp the preference loss"
            )
        super()._attach_preference_data(data)

    # ------------------------------------------------------------------ the math
    def _cpl_terms(self, batch: PreferenceBatch) -> dict[str, th.Tensor]:
        """PPL loss, accuracy (by the PPL scores) and BC regularizer of a batch (with gradients)."""
        if batch.behaviour_log_prob is None:
            raise DatasetError("PPL: the batch has no behaviour_log_prob (the data must hold it)")
        log_prob = self.segment_log_prob(batch)  # log pi_theta(a_t|s_t), (S, L)
        behaviour = batch.behaviour_log_prob  # log pi_beta(a_t|s_t), in the policy's units (_attach_preference_data)
        score = ppl_segment_score(log_prob, behaviour, batch.mask, self.alpha, self.gamma, self.kl_coef)
        return self._pair_terms(batch, score, log_prob)
