"""Batches of segments and comparisons served from tensors on the training device."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any, Literal, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_cpl.common.utils import scale_action
from sb3_cpl.data.dataset import DatasetError, PreferenceDataset
from sb3_cpl.data.scores import segment_scores, top_segments

Mode = Literal["comparison", "rank", "score"]
MODES = ("comparison", "rank", "score")
#: a mode, or ``auto``: ``comparison`` when the data has pairs, ``rank`` otherwise (see :func:`resolve_mode`)
ModeOrAuto = Literal["auto", "comparison", "rank", "score"]
BCData = Literal["all", "preferred"]
BC_DATA = ("all", "preferred")
#: the segments SFT can clone: :data:`BC_DATA`, or ``top`` (filtered BC: the best-ranked fraction, see
#: :meth:`PreferenceSampler.set_top_segments`)
SFTData = Literal["all", "preferred", "top"]
SFT_DATA = ("all", "preferred", "top")


class SegmentBatch(NamedTuple):
    """Segments: ``obs`` (S, L, \\*obs_shape), ``action`` (S, L, \\*act_shape), ``mask`` (S, L) float,
    and the behaviour's ``log pi_beta(a|s)`` (S, L) when the data has it (``behaviour_log_prob``, else None)."""

    obs: th.Tensor
    action: th.Tensor
    mask: th.Tensor
    behaviour_log_prob: th.Tensor | None = None


class PreferenceBatch(NamedTuple):
    """Segments plus comparisons between them: ``pairs`` (P, 2) index the S segments, ``label`` (P,);
    ``behaviour_log_prob`` (S, L) as in :class:`SegmentBatch`."""

    obs: th.Tensor
    action: th.Tensor
    mask: th.Tensor
    pairs: th.Tensor
    label: th.Tensor
    behaviour_log_prob: th.Tensor | None = None


def label_from_scores(score_first: th.Tensor, score_second: th.Tensor) -> th.Tensor:
    """1.0 where the second segment scores higher, 0.0 where lower, 0.5 on ties."""
    return 0.5 * (th.sign(score_second - score_first) + 1.0)


class PreferenceSampler:
    """Serves training batches from a :class:`PreferenceDataset` held as tensors on ``device``.

    Modes (those of the CPL paper's code):

    - ``comparison``: ``batch_size`` labelled pairs drawn from the dataset's pairs;
    - ``rank``: ``2 * batch_size`` random segments paired up and labelled by their ``score``
      (the paper's dense state-based setting);
    - ``score``: ``batch_size`` random segments and every pair among them, labelled by ``score``
      (the paper's dense image setting).

    Sampling is index arithmetic on the device; no Python loop over the batch.

    :param dataset: the data
    :param batch_size: pairs per batch (``comparison``, ``rank``) or segments per batch (``score``)
    :param mode: one of ``comparison``, ``rank``, ``score``
    :param segment_length: crop each sampled segment to a random window of this length (None: whole segments)
    :param action_space: the env's action space; Box actions are rescaled to [-1, 1] as SB3 policies expect
    :param device: training device
    :param seed: seed of the sampler's own random generator
    """

    def __init__(
        self,
        dataset: PreferenceDataset,
        batch_size: int,
        mode: Mode = "comparison",
        segment_length: int | None = None,
        action_space: spaces.Space | None = None,
        device: th.device | str = "cpu",
        seed: int | None = None,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if mode == "comparison" and dataset.pairs is None:
            raise DatasetError(f"{dataset.source or 'dataset'}: mode 'comparison' needs 'pairs'/'label'; it only has scores")
        if mode in ("rank", "score") and dataset.score is None:
            raise DatasetError(f"{dataset.source or 'dataset'}: mode {mode!r} needs a per-segment 'score'; it has none")
        if mode == "comparison" and dataset.num_pairs == 0:
            raise DatasetError(
                f"{dataset.source or 'dataset'}: field 'pairs': mode 'comparison' needs labelled pairs, found 0 pairs"
                + (" (it has scores: use mode='rank' or 'score')" if dataset.score is not None else "")
            )
        n = len(dataset)
        limit = dataset.num_pairs if mode == "comparison" else (n // 2 if mode == "rank" else n)
        if batch_size < 1 or batch_size > limit:
            what = {"comparison": "pairs", "rank": "half the segments", "score": "segments"}[mode]
            raise ValueError(f"batch_size={batch_size} must lie in [1, {limit}] ({what} in the dataset, mode {mode!r})")
        if segment_length is not None and not 1 <= segment_length <= dataset.segment_length:
            raise ValueError(f"segment_length={segment_length} must lie in [1, {dataset.segment_length}] (the data's length)")
        self.dataset = dataset
        self.batch_size = batch_size
        self.mode = mode
        self.device = th.device(device)
        self.segment_length = segment_length or dataset.segment_length
        self.generator = th.Generator(device=self.device)
        self.generator.manual_seed(int(np.random.SeedSequence(seed).generate_state(1)[0]))

        action = scale_action(action_space, dataset.action)
        self.obs = th.as_tensor(dataset.obs, device=self.device)
        self.action = th.as_tensor(action, device=self.device)
        mask = dataset.mask if dataset.mask is not None else np.ones(dataset.obs.shape[:2], dtype=bool)
        self.mask = th.as_tensor(mask, device=self.device, dtype=th.float32)
        self.lengths = self.mask.sum(dim=1).long()  # padding sits at the end of a segment
        self.pairs = None if dataset.pairs is None else th.as_tensor(dataset.pairs, device=self.device)
        self.label = None if dataset.label is None else th.as_tensor(dataset.label, device=self.device)
        self.score = None if dataset.score is None else th.as_tensor(dataset.score, device=self.device)
        blp = dataset.behaviour_log_prob
        self.behaviour_log_prob = None if blp is None else th.as_tensor(blp, device=self.device)
        self._offsets = th.arange(self.segment_length, device=self.device)
        self.top_idx: th.Tensor | None = None  # the segments ``sample_segments(n, "top")`` draws from

    def set_top_segments(self, fraction: float, l2: float = 1e-2, scores: np.ndarray | None = None) -> int:
        """Rank this sampler's segments by what its labels say (:func:`~sb3_cpl.data.scores.segment_scores`: a
        Bradley-Terry fit of the labelled pairs, or the per-segment scores of rank-mode data), or by ``scores``
        when given, and keep the best ``fraction`` for ``sample_segments(n, "top")``.

        :param fraction: share of the segments kept, in (0, 1]
        :param l2: the Bradley-Terry fit's prior weight
        :param scores: (N,) a score per segment of this sampler's dataset (e.g. a segment classifier's)
        :return: the number of segments kept
        """
        if scores is None:
            scores = segment_scores(self.dataset, l2=l2)
        elif np.shape(scores) != (len(self.dataset),):
            raise ValueError(f"scores must hold one number per segment, shape ({len(self.dataset)},), got {np.shape(scores)}")
        idx = top_segments(scores, fraction)
        self.top_idx = th.as_tensor(idx, device=self.device)
        return int(idx.shape[0])

    def __len__(self) -> int:
        return len(self.dataset)

    def _randint(self, high: int, size: int) -> th.Tensor:
        return th.randint(high, (size,), generator=self.generator, device=self.device)

    def segments(self, idx: th.Tensor, crop: bool = True) -> SegmentBatch:
        """The segments ``idx``, each cropped to a random window of ``segment_length`` real steps when ``crop``."""
        blp = self.behaviour_log_prob
        if not crop or self.segment_length == self.obs.shape[1]:  # index_select: whole rows copied (4x aten::index)
            obs, action, mask = (t.index_select(0, idx) for t in (self.obs, self.action, self.mask))
            return SegmentBatch(obs, action, mask, None if blp is None else blp.index_select(0, idx))
        max_start = (self.lengths[idx] - self.segment_length).clamp_min(0)
        u = th.rand(idx.shape[0], generator=self.generator, device=self.device)
        start = (u * (max_start + 1).float()).long().clamp_max(max_start)
        t = start[:, None] + self._offsets[None, :]
        rows = idx[:, None]
        return SegmentBatch(self.obs[rows, t], self.action[rows, t], self.mask[rows, t], None if blp is None else blp[rows, t])

    def _random_scored_pairs(self, n_pairs: int) -> tuple[th.Tensor, th.Tensor]:
        assert self.score is not None
        n = len(self)
        first = self._randint(n, n_pairs)
        second = (first + 1 + self._randint(n - 1, n_pairs)) % n  # uniform over the other n - 1: never itself
        idx = th.stack([first, second], dim=1)
        return idx, label_from_scores(self.score[idx[:, 0]], self.score[idx[:, 1]])

    def sample(self) -> PreferenceBatch:
        """One training batch in the sampler's mode."""
        b = self.batch_size
        if self.mode == "comparison":
            assert self.pairs is not None and self.label is not None
            k = self._randint(self.pairs.shape[0], b)
            seg_idx, label = self.pairs[k].T.reshape(-1), self.label[k]
            local = th.arange(b, device=self.device)
            pairs = th.stack([local, local + b], dim=1)
        elif self.mode == "rank":
            idx, label = self._random_scored_pairs(b)
            seg_idx = idx.T.reshape(-1)
            local = th.arange(b, device=self.device)
            pairs = th.stack([local, local + b], dim=1)
        else:  # "score": all pairs among b segments
            assert self.score is not None
            seg_idx = th.randperm(len(self), generator=self.generator, device=self.device)[:b]
            pairs = th.triu_indices(b, b, offset=1, device=self.device).T
            s = self.score[seg_idx]
            label = label_from_scores(s[pairs[:, 0]], s[pairs[:, 1]])
        seg = self.segments(seg_idx)
        return PreferenceBatch(seg.obs, seg.action, seg.mask, pairs, label, seg.behaviour_log_prob)

    def sample_segments(self, n: int, bc_data: SFTData = "all") -> SegmentBatch:
        """``n`` segments for behaviour cloning: any segment (``all``), the winner of a comparison (``preferred``) or
        one of the best-ranked segments (``top``, after :meth:`set_top_segments`).

        In ``preferred`` mode with scores only, random pairs are drawn and the higher-scored segment is kept.
        """
        if bc_data not in SFT_DATA:
            raise ValueError(f"bc_data must be one of {SFT_DATA}, got {bc_data!r}")
        if bc_data == "all":
            return self.segments(self._randint(len(self), n))
        if bc_data == "top":
            if self.top_idx is None:
                raise ValueError("bc_data='top' needs set_top_segments(fraction) first")
            return self.segments(self.top_idx[self._randint(self.top_idx.shape[0], n)])
        if self.pairs is not None and self.label is not None and self.mode == "comparison":
            k = self._randint(self.pairs.shape[0], n)
            pairs, label = self.pairs[k], self.label[k]
        else:
            pairs, label = self._random_scored_pairs(n)
        return self.segments(winners(pairs, label))

    def evaluation_batches(self, max_pairs: int | None = 4096, chunk: int = 256, seed: int = 0) -> Iterator[PreferenceBatch]:
        """Fixed, uncropped comparisons for validation: the dataset's pairs, or a fixed random pairing by score.

        :param max_pairs: at most this many comparisons (the first pairs; None: all of them)
        :param chunk: comparisons per batch
        :param seed: seed of the pairing by score
        """
        if self.mode == "comparison":
            assert self.pairs is not None and self.label is not None
            pairs, label = self.pairs[:max_pairs], self.label[:max_pairs]
        else:
            assert self.score is not None
            g = th.Generator(device="cpu").manual_seed(seed)
            perm = th.randperm(len(self), generator=g).to(self.device)
            m = len(self) // 2 if max_pairs is None else min(len(self) // 2, max_pairs)
            pairs = th.stack([perm[:m], perm[m : 2 * m]], dim=1)
            label = label_from_scores(self.score[pairs[:, 0]], self.score[pairs[:, 1]])
        for i in range(0, pairs.shape[0], chunk):
            p, lab = pairs[i : i + chunk], label[i : i + chunk]
            m = p.shape[0]
            seg = self.segments(p.T.reshape(-1), crop=False)
            local = th.arange(m, device=self.device)
            yield PreferenceBatch(
                seg.obs, seg.action, seg.mask, th.stack([local, local + m], dim=1), lab, seg.behaviour_log_prob
            )


def resolve_mode(mode: ModeOrAuto, data: PreferenceDataset) -> Mode:
    """``mode`` itself, or for ``auto`` the one the data allows: ``comparison`` with pairs, ``rank`` with scores only.

    :param mode: ``auto``, ``comparison``, ``rank`` or ``score``
    :param data: the dataset
    """
    if mode != "auto":
        return mode
    return "comparison" if data.pairs is not None else "rank"


def make_samplers(
    data: PreferenceDataset,
    batch_size: int,
    val_fraction: float = 0.0,
    mode: ModeOrAuto = "auto",
    segment_length: int | None = None,
    action_space: spaces.Space | None = None,
    device: th.device | str = "cpu",
    seed: int | None = None,
    split_seed: int | None = None,
) -> tuple[PreferenceSampler, PreferenceSampler | None]:
    """Hold out ``val_fraction`` of the segments (:meth:`PreferenceDataset.split`) and build a training sampler
    and, when something is held out, a validation sampler (batches of at most ``batch_size``).

    :param data: the dataset
    :param batch_size: training batch size (see :class:`PreferenceSampler`)
    :param val_fraction: fraction of segments held out (0: no validation sampler)
    :param mode: ``auto`` (see :func:`resolve_mode`), ``comparison``, ``rank`` or ``score``
    :param segment_length: random crops of this length (None: whole segments)
    :param action_space: the env's action space (Box actions rescaled to [-1, 1]; None: as stored)
    :param device: device of the batches
    :param seed: seed of the split and of both samplers
    :param split_seed: seed of the split only, when it differs from ``seed`` (an algorithm without a seed draws one
        once and keeps it, so that a reloaded model holds out the same segments)
    :return: (training sampler, validation sampler or None)
    :raises ValueError: when, with labelled pairs, the held-out segments hold no complete pair
    """
    mode = resolve_mode(mode, data)
    split = seed if split_seed is None else split_seed
    train, val = (data, None) if val_fraction == 0 else data.split(val_fraction, seed=split)
    if val is not None and mode == "comparison" and val.num_pairs == 0:
        raise ValueError(
            f"val_fraction={val_fraction}: the {len(val)} held-out segments hold no complete pair of the dataset's "
            f"{data.num_pairs} (pairs joining a training and a held-out segment are dropped): use a larger "
            "val_fraction, or 0 for no validation"
        )
    kw: dict[str, Any] = dict(mode=mode, segment_length=segment_length, action_space=action_space, device=device, seed=seed)
    sampler = PreferenceSampler(train, batch_size, **kw)
    if val is None:
        return sampler, None
    n_val = val.num_pairs if mode == "comparison" else len(val) // 2
    return sampler, PreferenceSampler(val, max(min(batch_size, n_val), 1), **kw)


def winners(pairs: th.Tensor, label: th.Tensor) -> th.Tensor:
    """Index of the preferred segment of each pair (the second one on ties)."""
    return th.where(label >= 0.5, pairs[:, 1], pairs[:, 0])
