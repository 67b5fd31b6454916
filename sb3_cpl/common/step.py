"""What a gradient step is made of besides the policy and the loss: the batch it draws, its per-step
log-probabilities, and the update that closes it; all on the training device, with no host synchronisation.

- :class:`PreferenceSampler`: batches of segments and comparisons served from tensors on the training device;
- :func:`segment_log_prob`, :func:`bc_backward`: a policy's ``log pi(a|s)`` of a batch of segments, and the BC
  loss backpropagated piece by piece;
- :class:`CheckedSchedule`: the learning rate, checked before the update uses it;
- :class:`DeviceMetrics`: the metrics kept on the device between log dumps, and the optimizer step skipped on
  the device when a loss is not finite.

The metrics and the skipped steps, in detail. A step's loss terms are added to on-device sums (float64) and read
back once per log dump (one ``.cpu()`` for all of them). Before each ``optimizer.step()`` a device-side flag says
whether the step's losses are all finite; a step whose flag is false changes neither the weights nor the optimizer
state, in the way AMP's ``GradScaler`` skips a step with ``found_inf``:

- fused Adam / AdamW (the package's default optimizer) get the flag as ``found_inf``: the fused kernel leaves
  parameters, moments and step count as they were;
- any other optimizer: its parameters and state are copied before the step and put back with ``torch.where``
  after it (state on another device than the flag, such as a CUDA Adam's CPU step counters, costs a copy of the
  flag there).

The skipped steps are reported at the next dump (:meth:`DeviceMetrics.flush`): the count, the first skipped step
and the non-finite values it had.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.type_aliases import Schedule

from sb3_cpl.common.losses import bc_loss
from sb3_cpl.common.policies import shift_per_segment
from sb3_cpl.common.utils import scale_action
from sb3_cpl.data.dataset import DatasetError, PreferenceDataset
from sb3_cpl.data.scores import ranked_segments, segment_scores, top_segments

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
        Bradley-Terry fit of the labelled pairs, among the segments in a pair; or the per-segment scores of
        rank-mode data), or all of them by ``scores`` when given, and keep the best ``fraction`` of those ranked for
        ``sample_segments(n, "top")``.

        :param fraction: share of the segments kept, in (0, 1]
        :param l2: the Bradley-Terry fit's prior weight
        :param scores: (N,) a score per segment of this sampler's dataset (e.g. a segment classifier's)
        :return: the number of segments kept
        """
        candidates = None
        if scores is None:  # from the labels: only the segments in a labelled pair have a rank
            scores, candidates = segment_scores(self.dataset, l2=l2), ranked_segments(self.dataset)
        elif np.shape(scores) != (len(self.dataset),):
            raise ValueError(f"scores must hold one number per segment, shape ({len(self.dataset)},), got {np.shape(scores)}")
        idx = top_segments(scores, fraction, candidates)
        self.top_idx = th.as_tensor(idx, device=self.device)
        return int(idx.shape[0])

    def __len__(self) -> int:
        return self.obs.shape[0]  # the dataset's segments, on the device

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


# ---------------------------------------------------------------------- log-probabilities of segments
#: ``(obs, actions) -> log pi(a|s)`` of a batch of steps
LogProbFn = Callable[[th.Tensor, th.Tensor], th.Tensor]


def segment_log_prob(log_prob_fn: LogProbFn, seg: SegmentBatch | PreferenceBatch, bf16: bool = False) -> th.Tensor:
    """(S, L) per-step ``log pi(a|s)`` of a batch of segments, in fp32.

    When ``log_prob_fn`` is a policy's bound method, its image augmentation
    (:class:`~sb3_cpl.common.torch_layers.RandomShift`) shifts each segment by one random offset, the same for all its
    frames (:func:`~sb3_cpl.common.policies.shift_per_segment`).

    :param log_prob_fn: the policy's log-probability of a flat batch of steps
    :param seg: the segments
    :param bf16: run the forward pass under bf16 autocast
    """
    s, length = seg.mask.shape
    obs = seg.obs.reshape(s * length, *seg.obs.shape[2:])
    act = seg.action.reshape(s * length, *seg.action.shape[2:])
    owner = getattr(log_prob_fn, "__self__", None)  # the policy of a bound log_prob: image shifts per segment
    shifts = shift_per_segment(owner, length) if isinstance(owner, th.nn.Module) else contextlib.nullcontext()
    with shifts, th.autocast(seg.obs.device.type, dtype=th.bfloat16, enabled=bf16):
        log_prob = log_prob_fn(obs, act)
    return log_prob.float().view(s, length)


def bc_backward(log_prob_fn: LogProbFn, seg: SegmentBatch, chunk_size: int | None = None, bf16: bool = False) -> th.Tensor:
    """Backpropagate the BC loss (:func:`~sb3_cpl.common.losses.bc_loss`) of ``seg`` piece by piece
    (``chunk_size`` segments: the pieces' gradients add up to the whole batch's); return its detached value.

    :param log_prob_fn: the policy's log-probability of a flat batch of steps
    :param seg: the segments
    :param chunk_size: segments per forward/backward piece (None: all at once)
    :param bf16: run the forward passes under bf16 autocast
    """
    c = chunk_size or seg.mask.shape[0]
    if c >= seg.mask.shape[0]:  # one piece: its weight is 1 (the same value, fewer ops)
        loss = bc_loss(segment_log_prob(log_prob_fn, seg, bf16), seg.mask)
        loss.backward()
        return loss.detach()
    total_steps = seg.mask.sum().clamp_min(1.0)
    value = th.zeros((), device=seg.mask.device)
    for start in range(0, seg.mask.shape[0], c):
        blp = None if seg.behaviour_log_prob is None else seg.behaviour_log_prob[start : start + c]
        piece = SegmentBatch(seg.obs[start : start + c], seg.action[start : start + c], seg.mask[start : start + c], blp)
        loss = bc_loss(segment_log_prob(log_prob_fn, piece, bf16), piece.mask) * (piece.mask.sum() / total_steps)
        loss.backward()
        value = value + loss.detach()
    return value


# ---------------------------------------------------------------------- the update and the metrics
class CheckedSchedule:
    """A learning-rate schedule whose every value is checked before it is used (a NaN never reaches an optimizer).

    :param schedule: the schedule of the remaining progress (1 to 0)
    """

    def __init__(self, schedule: Schedule) -> None:
        self.schedule = schedule

    def __call__(self, progress_remaining: float) -> float:
        lr = float(self.schedule(progress_remaining))
        if not (math.isfinite(lr) and lr >= 0):
            raise ValueError(
                f"the learning-rate schedule returned {lr} at progress_remaining={progress_remaining:.4g}: a learning "
                "rate must be a finite number >= 0; refused before the update (the weights are unchanged)"
            )
        return lr

    def __repr__(self) -> str:
        return f"CheckedSchedule({self.schedule!r})"


def all_finite(terms: Mapping[str, th.Tensor]) -> th.Tensor:
    """A () bool tensor on the terms' device: True when every term is finite (no host synchronisation)."""
    values = [t.detach().float().reshape(()) for t in terms.values()]
    return th.stack(values).isfinite().all()


def _supports_found_inf(optimizer: th.optim.Optimizer) -> bool:
    return isinstance(optimizer, (th.optim.Adam, th.optim.AdamW)) and bool(optimizer.defaults.get("fused"))


def masked_step(optimizer: th.optim.Optimizer, finite: th.Tensor) -> None:
    """``optimizer.step()`` when ``finite`` (a () bool tensor) is True, no change at all when it is False,
    decided on the device.

    :param optimizer: the optimizer, with the step's gradients in its parameters' ``.grad``
    :param finite: whether the step's losses are finite
    """
    if _supports_found_inf(optimizer):
        optimizer.found_inf = (~finite).float()  # type: ignore[attr-defined]  # read by Adam.step (fused kernel)
        try:
            optimizer.step()
        finally:
            del optimizer.found_inf  # type: ignore[attr-defined]
        return
    params = [p for group in optimizer.param_groups for p in group["params"]]
    old_params = [p.detach().clone() for p in params]
    old_state = {id(p): {k: v.clone() for k, v in optimizer.state[p].items() if isinstance(v, th.Tensor)} for p in params}
    optimizer.step()
    flags: dict[th.device, th.Tensor] = {finite.device: finite}
    with th.no_grad():
        for p, old in zip(params, old_params):
            p.copy_(th.where(finite, p, old))
        for p in params:
            for key, value in optimizer.state[p].items():
                if not isinstance(value, th.Tensor):
                    continue
                flag = flags.setdefault(value.device, finite.to(value.device))
                before = old_state[id(p)].get(key)  # state created by this step: as if never made (zeros)
                value.copy_(th.where(flag, value, th.zeros_like(value) if before is None else before))


@dataclass
class _Bad:
    """The non-finite record of a set of loss terms (one entry per term, in the set's order)."""

    count: th.Tensor  # (K,) steps at which each term was not finite
    first: th.Tensor  # (K,) the first such step, 1-based within the interval (0: none)
    value: th.Tensor  # (K,) float64, each term's value at that step


@dataclass
class _Sums:
    """The running sums of a set of metrics recorded together (one entry per metric, in the set's order)."""

    sums: th.Tensor  # (K,) float64
    count: th.Tensor  # () int64, the steps that added to them


@dataclass
class Flushed:
    """What :meth:`DeviceMetrics.flush` read back: the means, the steps of the interval and the skipped ones.

    :param means: mean of each term over the steps that recorded it and were not skipped
    :param counts: number of those steps per term
    :param steps: steps in the interval
    :param skipped: steps skipped because a loss was not finite
    :param first_skipped: the first skipped step, 1-based within the interval (0: none)
    :param bad_values: the non-finite terms at the first skipped step and their values
    """

    means: dict[str, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    steps: int = 0
    skipped: int = 0
    first_skipped: int = 0
    bad_values: dict[str, float] = field(default_factory=dict)


def _stacked(terms: Mapping[str, th.Tensor | float], device: th.device) -> th.Tensor:
    """(K,) float64 tensor on ``device`` of the scalar terms, in their order: one ``stack`` and one cast for the
    usual case (float32 tensors on ``device``), instead of a cast per term."""
    tensors = [v.detach().reshape(()) for v in terms.values() if isinstance(v, th.Tensor)]
    if len(tensors) == len(terms) and all(t.device == device and t.dtype == tensors[0].dtype for t in tensors):
        return th.stack(tensors).to(th.float64)
    return th.stack([th.as_tensor(v, dtype=th.float64, device=device).detach().reshape(()) for v in terms.values()])


class DeviceMetrics:
    """Running sums of the training metrics on the device; read back by :meth:`flush`, once per log dump.

    The terms that a call of :meth:`update` or :meth:`record` gets together are kept as one vector (a handful of
    device ops per call, whatever their number).

    :param device: the training device
    """

    def __init__(self, device: th.device | str) -> None:
        self.device = th.device(device)
        self._true = th.ones((), dtype=th.bool, device=self.device)  # never written in place
        self._reset()

    def _reset(self) -> None:
        self.sums: dict[tuple[str, ...], _Sums] = {}
        self.bad: dict[tuple[str, ...], _Bad] = {}
        self.steps = 0
        self._updated_steps = 0  # steps that made at least one update (a skipped step is one of them)
        self._kept = th.zeros((), dtype=th.int64, device=self.device)  # ... and whose updates were all made
        self._step_ok = self._true  # no update of the current step was skipped
        self._step_updated = False

    @property
    def empty(self) -> bool:
        """Nothing was recorded since the last flush."""
        return self.steps == 0 and not self.sums and not self.bad

    def _close_step(self) -> None:
        if self._step_updated:
            self._updated_steps += 1
            self._kept += self._step_ok
        self._step_ok, self._step_updated = self._true, False

    def start_step(self) -> None:
        """Count one more step of the interval (call once per training step, before the updates)."""
        self._close_step()
        self.steps += 1

    def update(self, optimizer: th.optim.Optimizer, losses: Mapping[str, th.Tensor]) -> th.Tensor:
        """``optimizer.step()`` unless a term of ``losses`` is not finite (decided on the device); return the flag.

        :param optimizer: the optimizer, with the gradients of ``losses`` in ``.grad``
        :param losses: the loss terms that made the gradients, by logger name (without ``train/``)
        :return: () bool tensor, True when the step was applied
        """
        values = _stacked(losses, self.device)
        finite_each = values.isfinite()
        finite = finite_each.all()
        self._note(tuple(losses), values, finite_each, finite)
        masked_step(optimizer, finite)
        return finite

    def note_losses(self, losses: Mapping[str, th.Tensor], finite: th.Tensor) -> None:
        """Record which of ``losses`` are not finite and that the step is skipped when ``finite`` is False.

        :param losses: the loss terms by name
        :param finite: the flag of :func:`all_finite` for them
        """
        values = _stacked(losses, self.device)
        self._note(tuple(losses), values, values.isfinite(), finite)

    def _note(self, keys: tuple[str, ...], values: th.Tensor, finite_each: th.Tensor, finite: th.Tensor) -> None:
        b = self.bad.get(keys)
        if b is None:
            zeros = th.zeros(len(keys), dtype=th.int64, device=self.device)
            b = self.bad[keys] = _Bad(zeros, zeros.clone(), th.zeros(len(keys), dtype=th.float64, device=self.device))
        bad = ~finite_each
        new = bad & (b.first == 0)
        b.value = th.where(new, values, b.value)
        b.first = th.where(new, self.steps, b.first)  # the step index, 1-based (a Python int: no device counter)
        b.count += bad
        self._step_ok = self._step_ok & finite
        self._step_updated = True

    def record(self, terms: Mapping[str, th.Tensor | float]) -> None:
        """Add the step's metrics to the running sums, except when the step was skipped.

        :param terms: metrics by logger key (scalar tensors or floats)
        """
        if not terms:
            return
        keys = tuple(terms)
        values = _stacked(terms, self.device)
        s = self.sums.get(keys)
        if s is None:
            s = self.sums[keys] = _Sums(
                th.zeros(len(keys), dtype=th.float64, device=self.device), th.zeros((), dtype=th.int64, device=self.device)
            )
        s.sums += th.where(self._step_ok, values, 0.0)
        s.count += self._step_ok

    def flush(self) -> Flushed:
        """Read the interval back (one device-to-host copy) and start a new interval."""
        self._close_step()
        sums, bad = list(self.sums.items()), list(self.bad.items())
        parts = [self._kept.double().reshape(1)]
        parts += [t for _, s in sums for t in (s.sums, s.count.double().reshape(1))]
        parts += [t for _, b in bad for t in (b.first.double(), b.value)]
        host = th.cat(parts).cpu().tolist()
        out = Flushed(steps=self.steps, skipped=self._updated_steps - int(host[0]))
        i = 1
        totals: dict[str, float] = {}
        for keys, _ in sums:
            count = int(host[i + len(keys)])
            for k, value in zip(keys, host[i : i + len(keys)]):
                totals[k] = totals.get(k, 0.0) + value
                out.counts[k] = out.counts.get(k, 0) + count
            i += len(keys) + 1
        out.means = {k: totals[k] / n for k, n in out.counts.items() if n}
        firsts: dict[str, tuple[int, float]] = {}
        for keys, _ in bad:
            n = len(keys)
            for k, first, value in zip(keys, host[i : i + n], host[i + n : i + 2 * n]):
                if first > 0 and (k not in firsts or first < firsts[k][0]):
                    firsts[k] = (int(first), value)
            i += 2 * n
        if firsts:
            out.first_skipped = min(f for f, _ in firsts.values())
            out.bad_values = {k: v for k, (f, v) in firsts.items() if f == out.first_skipped}
        self._reset()
        return out
