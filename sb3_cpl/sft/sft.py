"""SFT: behaviour cloning on the preferred segments (the CPL paper's supervised baseline), on the best-ranked
fraction of the segments (filtered BC), or on all of them."""

from __future__ import annotations

import warnings
from typing import Any, ClassVar, Literal

import numpy as np
import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.utils import update_learning_rate
from typing_extensions import Unpack

from sb3_cpl.common.losses import bc_loss
from sb3_cpl.common.offline import OfflineOptions, OfflinePreferenceAlgorithm
from sb3_cpl.common.policies import PreferencePolicy
from sb3_cpl.common.step import SFT_DATA, SFTData, winners
from sb3_cpl.data.dataset import PreferenceDataset
from sb3_cpl.data.named import PrefData
from sb3_cpl.data.relabel import fit_segment_classifier
from sb3_cpl.sft.policies import CnnPolicy, MlpPolicy, MultiInputPolicy

RankBy = Literal["labels", "classifier"]
RANK_BY: tuple[str, ...] = ("labels", "classifier")


class SFT(OfflinePreferenceAlgorithm):
    """Supervised fine-tuning baseline: maximise ``log pi(a|s)`` on the preferred segment of each comparison.

    ``bc_data="all"`` gives plain behaviour cloning on every segment. ``bc_data="top"`` is **filtered BC**: the
    segments are ranked by a score fitted to the labels alone (a Bradley-Terry fit of the labelled pairs; with
    rank-mode data, the order of its scores: :func:`~sb3_cpl.data.scores.segment_scores`), and BC trains on the best
    ``top_fraction`` of them. It needs no teacher scores, so it works from pairwise human labels. With few labels
    most segments are in no labelled pair, and a Bradley-Terry fit cannot rank them: it ranks the segments in a pair
    (the fraction is of those), and ``rank_by="classifier"`` fits a
    segment classifier to the labelled pairs (:func:`~sb3_cpl.data.relabel.fit_segment_classifier`, the model the
    CPL paper relabels its pool with) and ranks *every* segment by its score. Same policies, loop, logging and
    save/load as :class:`~sb3_cpl.CPL`; in ``rank``/``score`` data the preferred segment of a random pair is the one
    with the higher score.

    ``bc_steps > 0`` first trains that many steps on *all* segments (behaviour cloning), then on ``bc_data``: the
    pretraining of the paper's code (its SFT starts with BC on all the data). The optimizer carries on (no reset).

    :param policy: ``MlpPolicy``, ``CnnPolicy``, ``MultiInputPolicy`` or a policy class
    :param env: environment (or gymnasium id) for spaces and evaluation
    :param pref_data: the :class:`PreferenceDataset`, the path of its ``.npz`` file, a dataset name or ``auto``
        (see :func:`~sb3_cpl.data.named.resolve`); None only when loading
    :param bc_data: ``preferred`` (SFT), ``top`` (filtered BC) or ``all`` (BC)
    :param top_fraction: with ``bc_data="top"``: the share of the (training) segments BC trains on, in (0, 1]; ranked
        by the labels, the share of the segments in a labelled pair
    :param rank_by: with ``bc_data="top"``: what ranks the segments, ``labels`` (the Bradley-Terry fit of the
        labelled pairs, or rank-mode scores) or ``classifier`` (a segment classifier fitted to the labelled pairs
        scores every segment, labelled or not; its held-out agreement is in ``rank_info``)
    :param classifier_kwargs: with ``rank_by="classifier"``: arguments of
        :func:`~sb3_cpl.data.relabel.fit_segment_classifier` (default: logistic, 20% of the pairs held out)
    :param bc_steps: steps of BC on all segments before training on ``bc_data`` (paper code's pretraining; 0: none)
    :param kwargs: the options of every offline algorithm (:class:`~sb3_cpl.common.offline.OfflineOptions`), with
        the paper's ``learning_rate`` 1e-4 as default; ``batch_size`` and ``chunk_size`` count segments, ``mode``
        says which comparisons define "preferred", and ``val_fraction`` holds segments out for ``val/bc_loss``
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: PreferencePolicy

    def __init__(
        self,
        policy: str | type[PreferencePolicy],
        env: GymEnv | str | None,
        pref_data: PrefData | None = None,
        *,
        bc_data: SFTData = "preferred",
        top_fraction: float = 0.2,
        rank_by: RankBy = "labels",
        classifier_kwargs: dict[str, Any] | None = None,
        bc_steps: int = 0,
        **kwargs: Unpack[OfflineOptions],
    ) -> None:
        options = self.resolve_options(kwargs)  # an unknown keyword first, as Python's TypeError
        if bc_data not in SFT_DATA:
            raise ValueError(f"bc_data must be one of {SFT_DATA}, got {bc_data!r}")
        if isinstance(bc_steps, bool) or not isinstance(bc_steps, (int, np.integer)) or bc_steps < 0:
            raise ValueError(f"bc_steps must be >= 0 (an integer), got {bc_steps!r}")
        if isinstance(top_fraction, bool) or not (isinstance(top_fraction, (int, float)) and 0.0 < top_fraction <= 1.0):
            raise ValueError(f"top_fraction must be a number in (0, 1], got {top_fraction!r}")
        if rank_by not in RANK_BY:
            raise ValueError(f"rank_by must be one of {RANK_BY}, got {rank_by!r}")
        if classifier_kwargs is not None and not isinstance(classifier_kwargs, dict):
            raise TypeError(f"classifier_kwargs must be a dict, got {type(classifier_kwargs).__name__}")
        if rank_by == "classifier" and bc_data != "top":
            raise ValueError(f"rank_by='classifier' ranks the segments of bc_data='top', got bc_data={bc_data!r}")
        if classifier_kwargs and rank_by != "classifier":
            raise ValueError("classifier_kwargs apply with rank_by='classifier' only")
        self.bc_data = bc_data
        self.top_fraction = float(top_fraction)
        self.rank_by = rank_by
        self.classifier_kwargs = dict(classifier_kwargs or {})
        self.rank_info: dict[str, Any] = {}
        self.bc_steps = bc_steps
        super().__init__(policy, env, pref_data, **options)

    def _attach_preference_data(self, data: PreferenceDataset) -> None:
        """Attach the training data (see the base class); with ``bc_data="top"`` also rank the training segments
        (the validation split's on their own) and keep the best ``top_fraction`` of each.

        :param data: the dataset
        """
        super()._attach_preference_data(data)
        if self.bc_data != "top":
            return
        classifier = None
        if self.rank_by == "classifier":
            kwargs = {"seed": 0 if self.seed is None else int(self.seed), **self.classifier_kwargs}
            assert self.sampler is not None
            classifier = fit_segment_classifier(self.sampler.dataset, **kwargs)  # the training split's pairs only
            self.rank_info = {"rank_by": "classifier", "held_out_accuracy": classifier.held_out_accuracy}
        else:
            self.rank_info = {"rank_by": "labels"}
        for sampler in (self.sampler, self.val_sampler):
            if sampler is not None:
                ds = sampler.dataset
                scores = None if classifier is None else classifier.segment_scores(ds.obs, ds.action, ds.mask)
                sampler.set_top_segments(self.top_fraction, scores=scores)
        if self.verbose and classifier is not None:
            print(f"SFT: segments ranked by a classifier (held-out agreement {classifier.held_out_accuracy})")

    def phase_data(self, step: int | None = None) -> SFTData:
        """The segments step ``step`` (default: the next one) trains on: ``all`` during ``bc_steps``, then ``bc_data``."""
        step = self.num_timesteps if step is None else step
        return "all" if step < self.bc_steps else self.bc_data

    def _check_phases(self, total_timesteps: int) -> None:
        if self.bc_data != "all" and self.bc_steps >= total_timesteps > self.num_timesteps:
            warnings.warn(
                f"SFT: bc_steps={self.bc_steps} >= total_timesteps={total_timesteps}: this run is pure behaviour "
                f"cloning on all segments (it never trains on the {self.bc_data} ones)",
                stacklevel=3,
            )

    def train_step(self) -> None:
        assert self.sampler is not None
        lr = self.lr_schedule(self._current_progress_remaining)
        update_learning_rate(self.policy.optimizer, lr)
        data = self.phase_data()
        seg = self.sampler.sample_segments(self.batch_size, data)
        self.policy.optimizer.zero_grad(set_to_none=True)
        loss = self.bc_backward(seg)
        self.device_metrics.update(self.policy.optimizer, {"bc_loss": loss})  # a NaN/inf loss: no update
        self.device_metrics.record({"train/bc_loss": loss})
        self.logger.record("train/learning_rate", lr)
        self.logger.record("train/phase", "bc_all" if data != self.bc_data else f"bc_{data}", exclude="tensorboard")

    def validation_metrics(self) -> dict[str, float]:
        assert self.val_sampler is not None

        def _top_batches(chunk: int = 256):
            assert self.val_sampler is not None and self.val_sampler.top_idx is not None
            for start in range(0, self.val_sampler.top_idx.shape[0], chunk):
                seg = self.val_sampler.segments(self.val_sampler.top_idx[start : start + chunk], crop=False)
                yield {"bc_loss": bc_loss(self.segment_log_prob(seg), seg.mask)}, int(seg.mask.shape[0])

        def _batches():
            if self.bc_data == "top":
                yield from _top_batches()
                return
            for b in self.val_sampler.evaluation_batches():
                lp = self.segment_log_prob(b)
                idx = winners(b.pairs, b.label) if self.bc_data == "preferred" else th.arange(lp.shape[0])
                yield {"bc_loss": bc_loss(lp[idx], b.mask[idx])}, int(idx.shape[0])

        return {f"val/{key}": value for key, value in self._mean_over(_batches()).items()}
