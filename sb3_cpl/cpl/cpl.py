"""Contrastive Preference Learning (Hejna et al., ICLR 2024) as an SB3 algorithm."""

from __future__ import annotations

import copy
import math
import warnings
from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.utils import update_learning_rate
from typing_extensions import Unpack

from sb3_cpl.common.losses import bc_loss, cpl_loss, preference_accuracy, segment_advantage
from sb3_cpl.common.offline import OfflineOptions, OfflinePreferenceAlgorithm
from sb3_cpl.common.policies import PreferencePolicy
from sb3_cpl.common.step import BC_DATA, BCData, PreferenceBatch, bc_backward, segment_log_prob, winners
from sb3_cpl.cpl.policies import CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_cpl.data.dataset import PreferenceDataset
from sb3_cpl.data.named import PrefData
from sb3_cpl.data.relabel import RELABEL_POOL_KEYS, relabel_pool


def _has_random_shift(policy: th.nn.Module) -> bool:
    extractor = getattr(policy, "features_extractor", None)
    return extractor is not None and bool(getattr(extractor, "augment", False)) and hasattr(extractor, "shift")


def _rng_state(device: th.device) -> th.Tensor:
    return th.cuda.get_rng_state(device) if device.type == "cuda" else th.get_rng_state()


def _set_rng_state(device: th.device, state: th.Tensor) -> None:
    if device.type == "cuda":
        th.cuda.set_rng_state(state, device)
    else:
        th.set_rng_state(state)


class CPL(OfflinePreferenceAlgorithm):
    """Contrastive Preference Learning: a policy trained directly on preferences, without RL.

    Per segment ``A = alpha * sum_t log pi(a_t|s_t)``; per pair ``softplus(-(A_win - lambda * A_lose))``
    (see :mod:`sb3_cpl.common.losses`). Optionally ``bc_steps`` of behaviour cloning first; when
    they end the optimizer is re-created and the learning rate warms up over ``lr_warmup_steps``
    (the paper's recipe). ``kl_reference=True`` gives the paper code's CPL-KL variant, with
    advantage ``alpha * (log pi - log pi_ref)`` and ``pi_ref`` frozen at the end of BC.

    :param policy: ``MlpPolicy``, ``CnnPolicy``, ``MultiInputPolicy`` or a policy class
    :param env: environment (or gymnasium id) for spaces and evaluation
    :param pref_data: the :class:`PreferenceDataset`, the path of its ``.npz`` file, a dataset name or ``auto``
        (see :func:`~sb3_cpl.data.named.resolve`); None only when loading
    :param alpha: temperature of the advantage ``alpha * log pi`` (paper: 0.1)
    :param contrastive_bias: lambda in (0, 1], weight of the losing segment (paper: 0.5)
    :param bc_steps: behaviour-cloning steps before the CPL loss (paper: 200k of 500k)
    :param bc_coef: weight of a BC regularizer added to the CPL loss (paper's CPL+BC: 1.0 with lambda 1.0)
    :param bc_data: segments BC uses, ``all`` or ``preferred`` (the winner of each pair)
    :param lr_warmup_steps: linear learning-rate warm-up after BC pretraining (unused without BC). Default 1,000, a
        tenth of the paper's 10k: sized for runs of ~10k steps (the package's CPU scale), where 10k would spend the
        whole CPL phase warming up; ``cpl_gpu.yml`` sets the paper's 10,000 for its 500k-step runs
    :param kl_reference: CPL-KL: advantage relative to the frozen policy at the end of BC (needs ``bc_steps > 0``)
    :param relabel: few labels, many segments: the arguments of :func:`~sb3_cpl.data.relabel.relabel_pool`
        (``n_pairs``, ``min_confidence``, ``kind``, ...; ``{}`` for its defaults) to relabel the whole pool of segments
        with a classifier fitted on the labelled pairs before training (the CPL paper's recipe for 100-500 human
        labels); None: train on the labelled pairs only
    :param kwargs: the options of every offline algorithm (:class:`~sb3_cpl.common.offline.OfflineOptions`), with
        the paper's ``learning_rate`` 1e-4 and ``batch_size`` 96 as defaults; ``chunk_size`` counts pairs (segments
        in BC steps)
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: PreferencePolicy
    #: the key of the preference loss in :meth:`_cpl_terms` (logged as ``train/<key>``)
    _pref_loss: ClassVar[str] = "cpl_loss"

    def __init__(
        self,
        policy: str | type[PreferencePolicy],
        env: GymEnv | str | None,
        pref_data: PrefData | None = None,
        *,
        alpha: float = 0.1,
        contrastive_bias: float = 0.5,
        bc_steps: int = 0,
        bc_coef: float = 0.0,
        bc_data: BCData = "all",
        lr_warmup_steps: int = 1000,
        kl_reference: bool = False,
        relabel: dict[str, Any] | None = None,
        **kwargs: Unpack[OfflineOptions],
    ) -> None:
        options = self.resolve_options(kwargs)  # an unknown keyword first, as Python's TypeError
        if not (alpha > 0 and math.isfinite(alpha)):
            raise ValueError(f"alpha must be a finite number > 0, got {alpha}")
        if not 0 < contrastive_bias <= 1:
            raise ValueError(f"contrastive_bias (lambda) must lie in (0, 1], got {contrastive_bias}")
        if bc_steps < 0 or lr_warmup_steps < 0:
            raise ValueError(f"bc_steps and lr_warmup_steps must be >= 0, got {bc_steps} and {lr_warmup_steps}")
        if bc_coef < 0:
            raise ValueError(f"bc_coef must be >= 0, got {bc_coef}")
        if bc_data not in BC_DATA:
            raise ValueError(f"bc_data must be one of {BC_DATA}, got {bc_data!r}")
        if kl_reference and bc_steps == 0:
            raise ValueError("kl_reference=True needs bc_steps > 0: the reference is the policy at the end of BC")
        self.alpha = alpha
        self.contrastive_bias = contrastive_bias
        self.bc_steps = bc_steps
        self.bc_coef = bc_coef
        self.bc_data = bc_data
        self.lr_warmup_steps = lr_warmup_steps
        self.kl_reference = kl_reference
        if relabel is not None:
            if not isinstance(relabel, dict):
                raise ValueError(f"relabel must be a dict of relabel_pool's arguments or None, got {relabel!r}")
            unknown = sorted(set(relabel) - set(RELABEL_POOL_KEYS))
            if unknown:
                raise ValueError(f"relabel: unknown keys {unknown}; relabel_pool takes {', '.join(RELABEL_POOL_KEYS)}")
        self.relabel = None if relabel is None else dict(relabel)
        self.relabel_info: dict[str, Any] | None = None
        self.ref_policy: PreferencePolicy | None = None
        self._bc_done = bc_steps == 0
        self._cpl_steps: int | None = None  # CPL-phase steps since BC ended (the warm-up counts them)
        super().__init__(policy, env, pref_data, **options)

    def _attach_preference_data(self, data: PreferenceDataset) -> None:
        """Attach the training data (see the base class). With ``relabel``, the few labelled pairs first teach a
        segment classifier that labels the whole pool of segments (:func:`~sb3_cpl.data.relabel.relabel_pool`); CPL
        then trains on the person's pairs and the relabelled ones it is confident of. ``relabel_info`` holds the
        classifier's held-out agreement with the person and the counts (logged as ``relabel/*``).

        :param data: the dataset
        """
        options = getattr(self, "relabel", None)
        if options is not None:
            data, info = relabel_pool(data, **options)
            self.relabel_info = {k: v for k, v in info.items() if k != "classifier"}
        super()._attach_preference_data(data)

    def dump_logs(self) -> None:
        """The base class's logs, and the relabeling's summary (``relabel/held_out_accuracy``, ``relabel/n_kept``)."""
        info = getattr(self, "relabel_info", None)
        if info:
            for key in ("held_out_accuracy", "n_labelled", "n_kept"):
                if info.get(key) is not None:
                    self.logger.record(f"relabel/{key}", info[key])
        super().dump_logs()

    def _setup_networks(self) -> None:
        if self.kl_reference:
            self.ref_policy = copy.deepcopy(self.policy)
            self.ref_policy.set_training_mode(False)
            self.ref_policy.requires_grad_(False)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        if self.kl_reference:
            state_dicts.append("ref_policy")
        return state_dicts, variables

    # ------------------------------------------------------------------ the math
    def _cpl_terms(self, batch: PreferenceBatch) -> dict[str, th.Tensor]:
        """CPL loss, accuracy and BC regularizer of a batch (with gradients)."""
        shared = self.ref_policy is not None and self.policy.training and _has_random_shift(self.ref_policy)
        before = _rng_state(batch.obs.device) if shared else None
        log_prob = segment_log_prob(self.policy.log_prob, batch, self._bf16)
        log_ratio = log_prob
        if self.ref_policy is not None:  # CPL-KL: advantage relative to the frozen reference
            with th.no_grad():
                if before is not None:  # the reference sees the images shifted exactly as the policy saw them
                    after = _rng_state(batch.obs.device)
                    _set_rng_state(batch.obs.device, before)  # the shift's offsets are the forward pass's first draw
                    encoder = self.ref_policy.features_extractor
                    encoder.train()  # the encoder only (the MLP's dropout stays off)
                    try:
                        ref_log_prob = segment_log_prob(self.ref_policy.log_prob, batch, self._bf16)
                    finally:
                        encoder.eval()
                        _set_rng_state(batch.obs.device, after)
                else:
                    ref_log_prob = segment_log_prob(self.ref_policy.log_prob, batch, self._bf16)
            log_ratio = log_prob - ref_log_prob
        adv = segment_advantage(log_ratio, batch.mask, self.alpha)  # A = alpha * sum_t log pi
        return self._pair_terms(batch, adv, log_prob)

    def _pair_terms(self, batch: PreferenceBatch, score: th.Tensor, log_prob: th.Tensor) -> dict[str, th.Tensor]:
        """The preference loss (``self._pref_loss``) and accuracy of the batch's pairs from the segments' scores, and
        the BC loss of its segments (a regularizer with ``bc_coef > 0``, else a metric).

        :param batch: the batch
        :param score: (S,) the segments' scores (CPL: the advantage ``alpha * sum_t log pi``; PPL: its score)
        :param log_prob: (S, L) the policy's per-step ``log pi(a|s)``
        """
        first, second = score[batch.pairs[:, 0]], score[batch.pairs[:, 1]]
        terms = {
            self._pref_loss: cpl_loss(first, second, batch.label, self.contrastive_bias),
            "accuracy": preference_accuracy(first, second, batch.label),
        }
        bc_log_prob = log_prob if self.bc_coef > 0 else log_prob.detach()  # a metric only: no graph for it
        if self.bc_data == "all":
            terms["bc_loss"] = bc_loss(bc_log_prob, batch.mask)
        else:
            win = winners(batch.pairs, batch.label)
            terms["bc_loss"] = bc_loss(bc_log_prob[win], batch.mask[win])
        return terms

    # ------------------------------------------------------------------ training
    def _learning_rate(self) -> float:
        lr = self.lr_schedule(self._current_progress_remaining)
        if self.bc_steps > 0 and self._bc_done and self.lr_warmup_steps > 0:
            # counted from the end of BC, not from num_timesteps: a later learn(reset_num_timesteps=True) restarts the
            # step counter, and with it the warm-up, when the optimizer has long been warm
            lr *= min(1.0, (self._steps_since_bc() + 1) / self.lr_warmup_steps)
        return lr

    def _steps_since_bc(self) -> int:
        """CPL-phase gradient steps so far (counted from the end of BC, across ``learn`` calls)."""
        if self._cpl_steps is None:  # a model saved before the counter existed: its step counter was never reset
            return max(self.num_timesteps - self.bc_steps, 0)
        return self._cpl_steps

    def _check_phases(self, total_timesteps: int) -> None:
        if not self._bc_done and self.bc_steps >= total_timesteps > self.num_timesteps:
            warnings.warn(
                f"CPL: bc_steps={self.bc_steps} >= total_timesteps={total_timesteps}: this run is pure behaviour "
                "cloning (the CPL loss never starts)",
                stacklevel=3,
            )

    def _end_bc(self) -> None:
        """End of BC pretraining: freeze the reference (CPL-KL) and start a fresh optimizer."""
        if self.ref_policy is not None:
            self.ref_policy.load_state_dict(self.policy.state_dict())
        self.policy.optimizer = self.policy.optimizer_class(  # type: ignore[call-arg]
            self.policy.parameters(), lr=self.lr_schedule(self._current_progress_remaining), **self.policy.optimizer_kwargs
        )
        self._bc_done = True
        self._cpl_steps = 0

    def _pieces(self, batch: PreferenceBatch) -> list[PreferenceBatch]:
        """The batch cut into pieces of ``chunk_size`` pairs, each with its own segments.

        Only when every segment belongs to exactly one pair (``comparison`` and ``rank`` batches: pair ``i`` is
        segments ``(i, i + P)``); ``score`` batches compare all segments with each other and stay whole.
        """
        n_pairs = batch.pairs.shape[0]
        c = self.chunk_size
        one_pair_each = n_pairs * 2 == batch.mask.shape[0] and (self.sampler is None or self.sampler.mode != "score")
        if c is None or c >= n_pairs or not one_pair_each:
            return [batch]
        pieces = []
        for start in range(0, n_pairs, c):
            rows = batch.pairs[start : start + c]
            seg = th.cat([rows[:, 0], rows[:, 1]])
            local = th.arange(rows.shape[0], device=seg.device)
            pairs = th.stack([local, local + rows.shape[0]], dim=1)
            obs, action, mask = (t.index_select(0, seg) for t in (batch.obs, batch.action, batch.mask))  # row copies
            blp = None if batch.behaviour_log_prob is None else batch.behaviour_log_prob.index_select(0, seg)
            pieces.append(PreferenceBatch(obs, action, mask, pairs, batch.label[start : start + c], blp))
        return pieces

    def _bc_mask(self, batch: PreferenceBatch) -> th.Tensor:
        return batch.mask if self.bc_data == "all" else batch.mask[winners(batch.pairs, batch.label)]

    def cpl_backward(self, batch: PreferenceBatch) -> dict[str, th.Tensor]:
        """Backpropagate ``cpl_loss + bc_coef * bc_loss`` (PPL: ``ppl_loss``) of ``batch`` into ``.grad``, piece by piece.

        Each piece's terms (means over its own pairs / steps) are weighted by its share of the batch's pairs,
        BC steps and decided pairs, so the summed gradients and the returned (detached) terms equal those of
        the whole batch at once (:meth:`_cpl_terms`), up to float rounding.
        """
        pieces = self._pieces(batch)
        if len(pieces) == 1:  # the whole batch at once: every weight is 1 (the same values, fewer ops)
            terms = self._cpl_terms(batch)
            loss = terms[self._pref_loss]
            if self.bc_coef > 0:
                loss = loss + self.bc_coef * terms["bc_loss"]
            loss.backward()
            return {key: value.detach() for key, value in terms.items()}
        n_pairs = batch.pairs.shape[0]
        bc_steps = self._bc_mask(batch).sum().clamp_min(1.0)
        decided = (batch.label != 0.5).sum()
        totals: dict[str, th.Tensor] = {}
        for piece in pieces:
            terms = self._cpl_terms(piece)
            weights: dict[str, float | th.Tensor] = {
                self._pref_loss: piece.pairs.shape[0] / n_pairs,
                "bc_loss": self._bc_mask(piece).sum() / bc_steps,
                "accuracy": (piece.label != 0.5).sum() / decided.clamp_min(1),
            }
            loss = terms[self._pref_loss] * weights[self._pref_loss]
            if self.bc_coef > 0:
                loss = loss + self.bc_coef * terms["bc_loss"] * weights["bc_loss"]
            loss.backward()
            for key, value in terms.items():
                contribution = value.detach() * weights[key]
                if key == "accuracy":  # a piece with only ties has accuracy NaN and weight 0
                    contribution = th.nan_to_num(contribution)
                totals[key] = totals[key] + contribution if key in totals else contribution
        totals["accuracy"] = th.where(decided > 0, totals["accuracy"], float("nan"))  # NaN when every pair ties
        return totals

    def train_step(self) -> None:
        assert self.sampler is not None
        if not self._bc_done and self.num_timesteps >= self.bc_steps:
            self._end_bc()
        lr = self._learning_rate()
        update_learning_rate(self.policy.optimizer, lr)
        self.policy.optimizer.zero_grad(set_to_none=True)
        if not self._bc_done:
            seg = self.sampler.sample_segments(self.batch_size, self.bc_data)
            bc = bc_backward(self.policy.log_prob, seg, self.chunk_size, self._bf16)
            terms, in_loss = {"bc_loss": bc}, ["bc_loss"]
        else:
            terms = self.cpl_backward(self.sampler.sample())
            in_loss = [self._pref_loss, "bc_loss"] if self.bc_coef > 0 else [self._pref_loss]
            self._cpl_steps = self._steps_since_bc() + 1
        metrics = self.device_metrics  # no host sync: a NaN/inf loss skips the update on the device
        metrics.update(self.policy.optimizer, {key: terms[key] for key in in_loss})
        metrics.record({f"train/{key}": value for key, value in terms.items()})
        self.logger.record("train/learning_rate", lr)
        self.logger.record("train/phase", "bc" if not self._bc_done else "cpl", exclude="tensorboard")

    def validation_metrics(self) -> dict[str, float]:
        assert self.val_sampler is not None
        batches = (
            ({k: v.detach() for k, v in self._cpl_terms(b).items()}, b.pairs.shape[0])  # weighted by its pairs
            for b in self.val_sampler.evaluation_batches()
        )
        return {f"val/{key}": value for key, value in self._mean_over(batches).items()}
