"""Training metrics kept on the device between log dumps, and optimizer steps skipped on the device when a loss
is not finite: no host synchronisation in a training step.

A step's loss terms are added to on-device sums (float64) and read back once per log dump (one ``.cpu()`` for
all of them). Before each ``optimizer.step()`` a device-side flag says whether the step's losses are all finite;
a step whose flag is false changes neither the weights nor the optimizer state, in the way AMP's ``GradScaler``
skips a step with ``found_inf``:

- fused Adam / AdamW (the package's default optimizer) get the flag as ``found_inf``: the fused kernel leaves
  parameters, moments and step count as they were;
- any other optimizer: its parameters and state are copied before the step and put back with ``torch.where``
  after it (state on another device than the flag, such as a CUDA Adam's CPU step counters, costs a copy of the
  flag there).

The skipped steps are reported at the next dump (:meth:`DeviceMetrics.flush`): the count, the first skipped step
and the non-finite values it had.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import torch as th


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
