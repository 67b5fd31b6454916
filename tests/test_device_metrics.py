"""No host sync in a training step: metrics summed on the device and read back per log dump, and a non-finite
loss that skips the update on the device (weights and optimizer state bit-identical)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import KVWriter, Logger
from stable_baselines3.common.utils import update_learning_rate

from sb3_cpl import CPL, PIQL, SFT
from sb3_cpl.common.checks import NonFiniteLossError, check_finite_loss
from sb3_cpl.common.step import DeviceMetrics, masked_step
from sb3_cpl.data.toy import make_point_dataset
from tests.conftest import TINY_ALGO_KWARGS

TINY = dict(batch_size=8, learning_rate=1e-3, policy_kwargs=dict(net_arch=[16]), seed=0)


class _Capture(KVWriter):
    def __init__(self) -> None:
        self.dumps: list[dict] = []

    def write(self, key_values, key_excluded, step=0) -> None:
        self.dumps.append({"step": step, **key_values})


def _captured(model) -> _Capture:
    cap = _Capture()
    model.set_logger(Logger(None, [cap]))
    return cap


@pytest.fixture(scope="module")
def data():
    return make_point_dataset(n_episodes=20, n_pairs=100, seed=0)


def _state(model) -> tuple[list[th.Tensor], list[th.Tensor]]:
    params = [p.detach().clone() for p in model.policy.parameters()]
    opt = model.policy.optimizer
    state = [v.clone() for p in model.policy.parameters() for v in opt.state[p].values() if isinstance(v, th.Tensor)]
    return params, state


def _equal(a, b) -> bool:
    return len(a) == len(b) and all(th.equal(x, y) for x, y in zip(a, b))


def _nan_at(model, steps: set[int], poison_grads: bool = False) -> list[dict[str, float]]:
    """Make the loss of the given 1-based steps NaN (after a real backward pass); log every step's terms."""
    original, seen = model.cpl_backward, []

    def backward(batch):
        terms = original(batch)
        if len(seen) + 1 in steps:
            terms = {k: v * float("nan") for k, v in terms.items()}
            if poison_grads:
                next(model.policy.parameters()).grad.fill_(float("inf"))
        seen.append({k: v.item() for k, v in terms.items()})
        return terms

    model.cpl_backward = backward
    return seen


class _States(BaseCallback):
    """The weights and optimizer state after every step."""

    def __init__(self) -> None:
        super().__init__()
        self.states: list[tuple[list[th.Tensor], list[th.Tensor]]] = []

    def _on_step(self) -> bool:
        self.states.append(_state(self.model))
        return True


@pytest.mark.parametrize(
    "optimizer_kwargs",
    [None, {}, "sgd"],
    ids=["fused Adam (found_inf)", "for-loop Adam (torch.where)", "SGD momentum (torch.where)"],
)
@pytest.mark.parametrize("poison_grads", [False, True])
def test_a_nan_loss_step_leaves_weights_and_optimizer_bit_identical(data, optimizer_kwargs, poison_grads):
    kw = dict(TINY["policy_kwargs"])
    if optimizer_kwargs == "sgd":
        kw.update(optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.9))
    elif optimizer_kwargs is not None:
        kw.update(optimizer_kwargs=optimizer_kwargs)
    model = CPL("MlpPolicy", "PointGoal-v0", data, **{**TINY, "policy_kwargs": kw})
    seen = _nan_at(model, {3}, poison_grads)
    cap, states = _captured(model), _States()
    with pytest.warns(
        RuntimeWarning, match=r"CPL: 1 of the 4 gradient steps 1-4 were skipped .*first at step 3: cpl_loss = nan$"
    ):
        model.learn(4, callback=states, log_interval=4)
    assert math.isnan(seen[2]["cpl_loss"]) and all(math.isfinite(seen[i]["cpl_loss"]) for i in (0, 1, 3))
    (p2, s2), (p3, s3), (p4, _) = states.states[1:]
    assert _equal(p2, p3) and _equal(s2, s3), "the NaN step changed the weights or the optimizer state"
    assert not _equal(p3, p4), "the step after it was not applied"
    dump = cap.dumps[-1]
    assert dump["train/skipped_nonfinite"] == 1
    kept = [seen[i]["cpl_loss"] for i in (0, 1, 3)]  # the skipped step is left out of the means
    assert dump["train/cpl_loss"] == pytest.approx(float(np.mean(kept)), rel=1e-12)


def test_an_interval_of_only_skipped_steps_stops_training_with_the_weights_unchanged(data):
    """A NaN step alone in its interval (learn(1)): NonFiniteLossError at the end of learn, naming the step and the
    term; the weights and the optimizer state (Adam's step count included) are those before it, bit for bit."""
    model = CPL("MlpPolicy", "PointGoal-v0", data, **TINY)
    _nan_at(model, {3}, poison_grads=True)
    _captured(model)
    model.learn(2, log_interval=None)
    params, state = _state(model)
    steps_before = [model.policy.optimizer.state[p]["step"].clone() for p in model.policy.parameters()]
    with pytest.raises(NonFiniteLossError, match="CPL: training stopped at gradient step 3: cpl_loss = nan is not"):
        model.learn(1, reset_num_timesteps=False)  # alone in its interval: every step skipped, an error at the end
    params_after, state_after = _state(model)
    assert _equal(params, params_after) and _equal(state, state_after)
    assert all(th.equal(s, model.policy.optimizer.state[p]["step"]) for s, p in zip(steps_before, model.policy.parameters()))


def test_logged_means_over_an_interval_equal_the_per_step_mean(data):
    model = CPL("MlpPolicy", "PointGoal-v0", data, **TINY)
    seen = _nan_at(model, set())
    cap = _captured(model)
    model.learn(6, log_interval=3)
    assert [d["step"] for d in cap.dumps] == [3, 6]
    for dump, steps in zip(cap.dumps, (seen[:3], seen[3:])):
        for key in ("cpl_loss", "bc_loss", "accuracy"):
            assert dump[f"train/{key}"] == pytest.approx(float(np.mean([s[key] for s in steps])), rel=1e-12, abs=1e-15)
        assert "train/skipped_nonfinite" not in dump


def _old_step(model) -> dict[str, float]:
    """The step as it was before the device-side metrics: per-step floats (a host sync) and a host-side check."""
    update_learning_rate(model.policy.optimizer, model._learning_rate())
    model.policy.optimizer.zero_grad(set_to_none=True)
    terms = model.cpl_backward(model.sampler.sample())
    check_finite_loss("CPL", model.num_timesteps + 1, {"cpl_loss": terms["cpl_loss"]})
    model.policy.optimizer.step()
    return {k: v.item() for k, v in terms.items()}


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_the_new_step_equals_the_old_per_step_logging_step(data, precision):
    new = CPL("MlpPolicy", "PointGoal-v0", data, precision=precision, **TINY)
    old = CPL("MlpPolicy", "PointGoal-v0", data, precision=precision, **TINY)
    cap = _captured(new)
    new.learn(5, log_interval=5)
    old_terms = []
    for _ in range(5):
        old_terms.append(_old_step(old))
        old.num_timesteps += 1
    assert all(th.equal(a, b) for a, b in zip(new.policy.parameters(), old.policy.parameters()))
    assert cap.dumps[-1]["train/cpl_loss"] == pytest.approx(np.mean([t["cpl_loss"] for t in old_terms]), rel=1e-12)


@pytest.mark.parametrize("algo", [SFT, PIQL])
def test_sft_and_piql_log_from_the_device_buffers(data, algo):
    extra = (
        dict(iql_batch_size=16, reward_steps=2, critic_net_arch=[16], reward_kwargs=dict(net_arch=[16]))
        if algo is PIQL
        else {}
    )
    model = algo("MlpPolicy", "PointGoal-v0", data, **TINY, **extra)
    cap = _captured(model)
    model.learn(6, log_interval=6)
    key = "train/actor_loss" if algo is PIQL else "train/bc_loss"
    assert math.isfinite(cap.dumps[-1][key]) and "train/skipped_nonfinite" not in cap.dumps[-1]


def test_device_metrics_by_hand():
    m = DeviceMetrics("cpu")
    w = th.nn.Parameter(th.tensor([1.0, 2.0]))
    opt = th.optim.Adam([w], lr=0.1, fused=True)
    for step, loss_value in enumerate([1.0, float("inf"), 3.0], start=1):
        m.start_step()
        opt.zero_grad()
        (w.sum() * loss_value).backward()
        loss = th.tensor(loss_value)
        before = w.detach().clone()
        applied = m.update(opt, {"loss": loss})
        m.record({"train/loss": loss, "train/const": 2.0})
        assert bool(applied) == (step != 2)
        assert th.equal(w.detach(), before) == (step == 2)
    out = m.flush()
    assert out.means == {"train/loss": 2.0, "train/const": 2.0} and out.counts == {"train/loss": 2, "train/const": 2}
    assert (out.steps, out.skipped, out.first_skipped, out.bad_values) == (3, 1, 2, {"loss": math.inf})
    assert m.empty and m.flush().steps == 0


def test_device_metrics_with_several_updates_per_step_and_changing_key_sets():
    """Updates of several optimizers in a step (P-IQL, IPL): a step is skipped once however many of its updates
    are; a key recorded in calls with different key sets (a phase change) gets one mean over all of them."""
    m = DeviceMetrics("cpu")
    ws = [th.nn.Parameter(th.tensor([1.0])) for _ in range(2)]
    opts = [th.optim.Adam([w], lr=0.1, fused=True) for w in ws]
    values = [(1.0, 2.0), (float("nan"), float("nan")), (3.0, float("-inf")), (5.0, 6.0)]
    for step, (a, b) in enumerate(values, start=1):
        m.start_step()
        for w, opt in zip(ws, opts):
            opt.zero_grad()
            w.sum().backward()
        m.update(opts[0], {"a": th.tensor(a)})
        m.update(opts[1], {"b": th.tensor(b), "c": th.tensor(1.0)})
        terms = {"train/a": th.tensor(a), "train/b": th.tensor(b)}
        m.record(terms if step < 4 else {"train/a": th.tensor(a), "train/d": 7.0})  # the set changes at step 4
    out = m.flush()
    assert (out.steps, out.skipped, out.first_skipped) == (4, 2, 2)
    assert math.isnan(out.bad_values["a"]) and math.isnan(out.bad_values["b"]) and "c" not in out.bad_values
    assert out.means == {"train/a": 3.0, "train/b": 2.0, "train/d": 7.0}  # a: steps 1 and 4 (2 and 3 skipped)
    assert out.counts == {"train/a": 2, "train/b": 1, "train/d": 1}


def test_masked_step_with_a_false_flag_changes_nothing_for_state_made_by_the_step():
    w = th.nn.Parameter(th.tensor([1.0, -1.0]))
    opt = th.optim.Adam([w], lr=0.1)  # for-loop Adam: its state is created by the first step
    w.grad = th.tensor([float("nan"), 1.0])
    masked_step(opt, th.tensor(False))
    assert th.equal(w.detach(), th.tensor([1.0, -1.0]))
    assert th.equal(opt.state[w]["exp_avg"], th.zeros(2)) and float(opt.state[w]["step"]) == 0.0
    w.grad = th.tensor([1.0, 1.0])
    masked_step(opt, th.tensor(True))
    assert th.allclose(w.detach(), th.tensor([0.9, -1.1]))  # Adam's first step: lr * sign(grad)


class _StrictPairs(KVWriter):
    """A writer that needs, as SB3's stdout and tensorboard writers do, one exclusion entry per value."""

    def __init__(self) -> None:
        self.dumps: list[tuple[list[str], list[str]]] = []

    def write(self, key_values, key_excluded, step=0) -> None:
        self.dumps.append((sorted(key_values), sorted(key_excluded)))


@pytest.mark.parametrize("algo", list(TINY_ALGO_KWARGS))
def test_every_dump_pairs_each_value_with_its_exclusions(data, algo):
    """The device means enter the logger with an exclusion entry each: SB3's stdout writer zips the two strictly,
    so a missing entry crashed ``learn(log_interval=...)`` with ``verbose=1`` (and train.py on button-press-v2)."""
    import io

    from stable_baselines3.common.logger import HumanOutputFormat

    import sb3_cpl

    extra = TINY_ALGO_KWARGS[algo]
    model = getattr(sb3_cpl, algo)("MlpPolicy", "PointGoal-v0", data, **TINY, **extra)
    strict, text = _StrictPairs(), io.StringIO()
    model.set_logger(Logger(None, [strict, HumanOutputFormat(text)]))
    model.learn(6, log_interval=3)
    assert len(strict.dumps) == 2
    for values, excluded in strict.dumps:
        assert values == excluded and any(k.endswith("_loss") for k in values)
    assert "_loss" in text.getvalue()


def test_the_skipped_steps_count_is_written_by_the_stdout_writer(data):
    import io

    from stable_baselines3.common.logger import HumanOutputFormat

    model = CPL("MlpPolicy", "PointGoal-v0", data, **TINY)
    _nan_at(model, {2})
    text = io.StringIO()
    model.set_logger(Logger(None, [HumanOutputFormat(text)]))
    with pytest.warns(RuntimeWarning, match="1 of the 4 gradient steps 1-4 were skipped"):
        model.learn(4, log_interval=4)
    assert "skipped_nonfinite | 1" in text.getvalue()
