"""The fast training paths ([perf]) against a plain step written out here: chunking and bf16 change speed, not math."""

import warnings

import numpy as np
import pytest
import torch as th
import torch.nn.functional as F

import sb3_cpl.common.offline as offline
from sb3_cpl import CPL, SFT, PreferenceDataset
from sb3_cpl.common.offline import resolve_precision
from sb3_cpl.common.step import PreferenceBatch, segment_log_prob, winners

ALPHA, LAM, BC_COEF = 0.1, 0.5, 0.3


def _data(n=48, length=6, seed=0, ties=True):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, length, 4)).astype(np.float32)
    action = rng.uniform(-1, 1, size=(n, length, 2)).astype(np.float32)
    mask = np.ones((n, length), bool)
    mask[::5, -2:] = False  # some padded steps
    pairs = rng.permutation(n).reshape(-1, 2)
    label = rng.integers(0, 2, size=len(pairs)).astype(np.float32)
    if ties:
        label[::7] = 0.5
    return PreferenceDataset(obs, action, pairs=pairs, label=label, mask=mask, score=rng.normal(size=n).astype(np.float32))


def _model(precision="fp32", chunk_size=None, bc_data="all", mode="comparison", algo=CPL, **kw):
    from gymnasium import spaces

    from sb3_cpl.envs.point import PointGoalEnv

    env = PointGoalEnv()
    env.observation_space = spaces.Box(-np.inf, np.inf, (4,), np.float32)
    env.action_space = spaces.Box(-1, 1, (2,), np.float32)
    extra = dict(alpha=ALPHA, contrastive_bias=LAM, bc_coef=BC_COEF, mode=mode) if algo is CPL else {}
    return algo(
        "MlpPolicy",
        env,
        _data(),
        batch_size=16,
        bc_data=bc_data,
        precision=precision,
        chunk_size=chunk_size,
        policy_kwargs=dict(net_arch=[32, 32]),
        seed=0,
        device="cpu",
        **extra,
        **kw,
    )


def _plain_backward(model, batch: PreferenceBatch) -> th.Tensor:
    """The CPL loss written out with no package code: -||mu(s) - a||^2, alpha-sum, softplus, BC regularizer."""
    s, length = batch.mask.shape
    mu = model.policy(batch.obs.reshape(s * length, -1), deterministic=True)
    log_prob = -((mu - batch.action.reshape(s * length, -1)) ** 2).sum(-1).view(s, length)
    adv = ALPHA * (log_prob * batch.mask).sum(1)
    a1, a2 = adv[batch.pairs[:, 0]], adv[batch.pairs[:, 1]]
    y = batch.label
    cpl = (y * F.softplus(-(a2 - LAM * a1)) + (1 - y) * F.softplus(-(a1 - LAM * a2))).mean()
    bc_mask = batch.mask if model.bc_data == "all" else batch.mask[winners(batch.pairs, batch.label)]
    bc_lp = log_prob if model.bc_data == "all" else log_prob[winners(batch.pairs, batch.label)]
    bc = -(bc_lp * bc_mask).sum() / bc_mask.sum()
    loss = cpl + BC_COEF * bc
    loss.backward()
    return loss.detach()


def _grads(model) -> th.Tensor:
    return th.cat([p.grad.reshape(-1) for p in model.policy.parameters() if p.grad is not None])


@pytest.mark.parametrize("mode", ["comparison", "rank"])
@pytest.mark.parametrize("bc_data", ["all", "preferred"])
@pytest.mark.parametrize("chunk_size", [None, 5, 16])
def test_chunked_fp32_step_matches_the_plain_step(mode, bc_data, chunk_size):
    model = _model(chunk_size=chunk_size, bc_data=bc_data, mode=mode)
    model.policy.set_training_mode(True)
    batch = model.sampler.sample()
    assert batch.pairs.shape[0] == 16
    if chunk_size == 5:
        assert len(model._pieces(batch)) == 4  # 5 + 5 + 5 + 1 pairs
    model.policy.zero_grad()
    terms = model.cpl_backward(batch)
    fast = _grads(model).clone()
    model.policy.zero_grad()
    loss = _plain_backward(model, batch)
    plain = _grads(model)
    assert th.allclose(fast, plain, rtol=1e-5, atol=1e-7), (fast - plain).abs().max()
    assert terms["cpl_loss"] + BC_COEF * terms["bc_loss"] == pytest.approx(loss.item(), rel=1e-5)
    # accuracy: pieces weighted by their decided pairs equal the whole batch's
    whole = model._cpl_terms(batch)["accuracy"]
    assert terms["accuracy"].item() == pytest.approx(whole.item(), rel=1e-6)


def test_bf16_step_stays_within_bf16_tolerance_of_fp32():
    fp32, bf16 = _model(precision="fp32", chunk_size=5), _model(precision="bf16", chunk_size=5)
    assert bf16.resolved_precision == "bf16"
    batch = fp32.sampler.sample()
    fp32.policy.zero_grad()
    bf16.policy.zero_grad()
    fp32.cpl_backward(batch)
    bf16.cpl_backward(batch)
    g32, g16 = _grads(fp32), _grads(bf16)
    rel = ((g32 - g16).norm() / g32.norm()).item()
    assert rel < 5e-2  # bf16 has 8 mantissa bits: ~0.4% per op; measured about 1e-2 here
    assert rel > 0  # and it really ran in bf16


def test_chunked_bc_steps_match_the_whole_batch():
    whole, chunked = _model(chunk_size=None, algo=SFT), _model(chunk_size=3, algo=SFT)
    seg = whole.sampler.sample_segments(16, "all")
    for m in (whole, chunked):
        m.policy.zero_grad()
        m.bc_backward(seg)
    assert th.allclose(_grads(whole), _grads(chunked), rtol=1e-5, atol=1e-7)


def test_score_batches_are_never_cut():
    model = _model(chunk_size=2, mode="score")
    assert len(model._pieces(model.sampler.sample())) == 1


def test_resolve_precision(monkeypatch):
    cpu = th.device("cpu")
    assert resolve_precision("fp32", cpu) == "fp32" and resolve_precision("bf16", cpu) == "bf16"
    monkeypatch.setattr(th.cpu, "_is_amx_tile_supported", lambda: False)
    monkeypatch.setattr(th.cpu, "_is_avx512_bf16_supported", lambda: False)
    assert resolve_precision("auto", cpu) == "fp32"
    monkeypatch.setattr(th.cpu, "_is_avx512_bf16_supported", lambda: True)
    assert resolve_precision("auto", cpu) == "bf16"
    assert resolve_precision("auto", th.device("meta")) == "fp32"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # native bf16 (the probe above says so): an explicit bf16 is silent
        assert resolve_precision("bf16", cpu, warn=True) == "bf16"
    monkeypatch.setattr(th.cpu, "_is_avx512_bf16_supported", lambda: False)
    with pytest.warns(UserWarning, match="without native bf16 matmuls"):
        assert resolve_precision("bf16", cpu, warn=True) == "bf16"  # warned, but what was asked for
    with pytest.warns(UserWarning, match="emulates bf16"):
        assert _model(precision="bf16").resolved_precision == "bf16"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert resolve_precision("fp32", cpu, warn=True) == "fp32" and _model(precision="auto").resolved_precision == "fp32"
    with pytest.raises(ValueError, match="precision must be one of"):
        _model(precision="fp16")
    with pytest.raises(ValueError, match="chunk_size must be >= 1"):
        _model(chunk_size=0)
    assert offline.PRECISIONS == ("auto", "fp32", "bf16")


def test_a_full_chunked_bf16_run_is_deterministic():
    runs = []
    for _ in range(2):
        m = _model(precision="bf16", chunk_size=5)
        m.learn(20)
        runs.append(th.cat([p.detach().reshape(-1) for p in m.policy.parameters()]))
    assert th.equal(runs[0], runs[1])


@pytest.mark.parametrize("seed", range(4))
def test_accuracy_without_boolean_indexing_equals_the_indexed_mean(seed):
    """preference_accuracy counts with masks (no device sync); the value is the boolean-indexed mean's, NaN on all ties."""
    from sb3_cpl.common.losses import preference_accuracy

    g = th.Generator().manual_seed(seed)
    a1, a2 = th.randn(37, generator=g), th.randn(37, generator=g)
    label = th.randint(0, 3, (37,), generator=g).float() / 2  # 0, 0.5 (tie), 1
    decided = label != 0.5
    reference = ((a2 > a1) == (label > 0.5))[decided].float().mean()
    assert th.equal(preference_accuracy(a1, a2, label), reference)
    assert preference_accuracy(a1, a2, th.full((37,), 0.5)).isnan()


def _fused_available():
    from sb3_cpl.common.policies import _fused_linear_relu_available

    return _fused_linear_relu_available()


NO_FUSED = "oneDNN's bf16 Linear + ReLU does not run on this CPU or torch build (no AVX-512 bf16 kernels)"


@pytest.mark.skipif(not _fused_available(), reason=NO_FUSED)
@pytest.mark.parametrize("dropout", [0.0, 0.25])
def test_fused_linear_relu_bf16_step_is_the_unfused_step_bit_for_bit(monkeypatch, dropout):
    """Under CPU bf16 autocast the hidden Linear + ReLU pairs run as one oneDNN op with a hand-written backward:
    the same weights after several steps (and the same losses) as autocast's unfused layers."""
    import sb3_cpl.common.policies as layers

    kw = dict(precision="bf16", chunk_size=5)
    fused = _model(**kw)
    plain = _model(**kw)
    if dropout:
        for m in (fused, plain):
            m.policy.latent_pi = _with_dropout(m.policy.latent_pi, dropout)
    calls = []
    original = layers._LinearReLU.apply
    monkeypatch.setattr(layers._LinearReLU, "apply", lambda *a: calls.append(1) or original(*a))
    th.manual_seed(1)
    fused.learn(4)
    assert len(calls) >= 2 * 4, "the fused op did not run"
    monkeypatch.setattr(layers, "FUSE_LINEAR_RELU", False)
    calls.clear()
    th.manual_seed(1)
    plain.learn(4)
    assert not calls
    for a, b in zip(fused.policy.parameters(), plain.policy.parameters()):
        assert th.equal(a, b)
    assert th.equal(_eval_log_prob(fused), _eval_log_prob(plain))


def _with_dropout(mlp, p):
    """The hidden layers with Dropout after each ReLU (as ``policy_kwargs=dict(dropout=p)`` builds them)."""
    return th.nn.Sequential(
        *[m for layer in mlp for m in ((layer, th.nn.Dropout(p)) if isinstance(layer, th.nn.ReLU) else (layer,))]
    )


def _eval_log_prob(model):
    model.policy.set_training_mode(False)
    batch = model.sampler.sample()
    with th.no_grad():
        return segment_log_prob(model.policy.log_prob, batch, bf16=False)


def test_without_the_fused_op_bf16_autocast_runs_the_unfused_layers(monkeypatch):
    """Where oneDNN cannot run the bf16 op (an AVX2-only CPU refuses its primitive), mlp_forward falls back to the
    plain layers under autocast: no error, no NaN carrier, the unfused output exactly."""
    import sb3_cpl.common.policies as layers

    monkeypatch.setattr(layers, "_fused_linear_relu_available", lambda: False)
    calls = []
    monkeypatch.setattr(layers._LinearReLU, "apply", lambda *a: calls.append(1))
    mlp = th.nn.Sequential(th.nn.Linear(4, 8), th.nn.ReLU(), th.nn.Linear(8, 8), th.nn.ReLU())
    x = th.randn(16, 4)
    with th.autocast("cpu", dtype=th.bfloat16):
        out, carrier = layers.mlp_forward_checked(mlp, x)
        assert carrier is None and not calls
        assert out.dtype == th.bfloat16 and th.equal(out, mlp(x))


def test_the_fused_op_is_used_exactly_where_its_probe_runs():
    """The availability probe agrees with what oneDNN does on this CPU: where it says yes, the op runs and gives
    relu(x W^T + b); where it says no, calling the op raises (so the fallback is needed, not a guess)."""
    from sb3_cpl.common.policies import _fused_linear_relu_available

    if not (th.backends.mkldnn.is_available() and hasattr(th.ops.mkldnn, "_linear_pointwise")):
        pytest.skip("no oneDNN _linear_pointwise in this torch build")
    x = th.tensor([[1.0, -2.0]], dtype=th.bfloat16)
    w = th.tensor([[1.0, 1.0], [-1.0, 0.5]], dtype=th.bfloat16)
    b = th.tensor([0.5, 0.0], dtype=th.bfloat16)
    if _fused_linear_relu_available():
        out = th.ops.mkldnn._linear_pointwise(x, w, b, "relu", [], "")
        assert out.tolist() == [[0.0, 0.0]]  # (1 - 2 + 0.5, -1 - 1 + 0) = (-0.5, -2) -> relu -> 0, 0
        out = th.ops.mkldnn._linear_pointwise(-x, w, b, "relu", [], "")
        assert out.tolist() == [[1.5, 2.0]]  # (-1 + 2 + 0.5, 1 + 1) = (1.5, 2)
    else:
        with pytest.raises(RuntimeError):
            th.ops.mkldnn._linear_pointwise(x, w, b, "relu", [], "")


@pytest.mark.skipif(not _fused_available(), reason=NO_FUSED)
def test_fused_linear_relu_keeps_a_nan_of_the_weights_in_the_output():
    """oneDNN's fused ReLU maps NaN to 0; mlp_forward puts the NaN back, so a poisoned policy still gives a NaN loss."""
    from sb3_cpl.common.policies import mlp_forward

    mlp = th.nn.Sequential(th.nn.Linear(4, 8), th.nn.ReLU(), th.nn.Linear(8, 8), th.nn.ReLU())
    x = th.randn(16, 4)
    with th.autocast("cpu", dtype=th.bfloat16):
        assert th.equal(mlp_forward(mlp, x), mlp(x))
    with th.no_grad():
        mlp[2].weight[0, 0] = float("nan")
    with th.autocast("cpu", dtype=th.bfloat16):  # a new region: autocast caches its weight casts within one
        assert mlp(x).isnan().any() and mlp_forward(mlp, x).isnan().all()
