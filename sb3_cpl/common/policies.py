"""The actor that CPL, SFT and P-IQL train: SB3 feature extractor + MLP + action head.

Its forward pass is all here: the MLP (with the fused Linear + ReLU that runs under CPU bf16 autocast) and the
images' per-segment shift (:func:`shift_per_segment`); the image layers themselves are in
:mod:`~sb3_cpl.common.torch_layers`.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, Literal

import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import CategoricalDistribution, SquashedDiagGaussianDistribution
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    create_mlp,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_cpl.common.torch_layers import DrQEncoder, RandomShift
from sb3_cpl.distributions import clipped_gaussian_log_prob

Distribution = Literal["deterministic", "gaussian", "clipped_gaussian"]
DISTRIBUTIONS = ("deterministic", "gaussian", "clipped_gaussian")


@contextmanager
def shift_per_segment(module: nn.Module, frames: int) -> Iterator[None]:
    """Within the block, every :class:`RandomShift` in ``module`` shifts each run of ``frames`` consecutive images
    of a batch by one offset: a flat batch of segments (S * L images, segment by segment) gets one random shift per
    segment, consistent over its frames, as the CPL paper's code augments. Batches whose size is not a multiple
    of ``frames`` are shifted image by image as usual.

    :param module: a policy (or any module holding image encoders)
    :param frames: images per segment
    """
    shifts = [m for m in module.modules() if isinstance(m, RandomShift)]
    before = [m.group_size for m in shifts]
    for m in shifts:
        m.group_size = max(int(frames), 1)
    try:
        yield
    finally:
        for m, g in zip(shifts, before):
            m.group_size = g


# ---------------------------------------------------------------------- fused Linear + ReLU (bf16 on CPU)
#: use the fused oneDNN Linear + ReLU under CPU bf16 autocast (set False to compare with the unfused layers)
FUSE_LINEAR_RELU = True


@functools.cache
def _fused_linear_relu_available() -> bool:
    """oneDNN's bf16 ``_linear_pointwise`` exists and runs on this CPU: oneDNN has bf16 kernels only where the
    CPU has AVX-512 (an AVX2-only CPU, e.g. some AMD EPYC, refuses the primitive: "could not create a primitive
    descriptor"), so the op is tried once on a tiny input; elsewhere the unfused layers run, under autocast as
    before."""
    mkldnn = th.ops.mkldnn
    if not (th.backends.mkldnn.is_available() and hasattr(mkldnn, "_linear_pointwise")):
        return False
    if hasattr(mkldnn, "_is_mkldnn_bf16_supported") and not mkldnn._is_mkldnn_bf16_supported():
        return False
    try:
        one = th.ones(1, 1, dtype=th.bfloat16)
        return bool(mkldnn._linear_pointwise(one, one, one.view(1), "relu", [], "").item() == 2.0)  # relu(1*1 + 1)
    except RuntimeError:
        return False


class _LinearReLU(th.autograd.Function):
    """``relu(x @ W^T + b)`` in bf16 with oneDNN's fused ReLU post-op; the backward pass makes the same bf16 ops
    as autograd makes for autocast's ``addmm`` + ``relu`` (ReLU's ``threshold_backward``, ``grad @ W``,
    ``grad^T @ x``, ``grad.sum(0)``), so the gradients are the unfused layers' bit for bit."""

    @staticmethod
    def forward(ctx: th.autograd.function.FunctionCtx, x: th.Tensor, weight: th.Tensor, bias: th.Tensor) -> th.Tensor:
        xb, wb, bb = x.to(th.bfloat16), weight.to(th.bfloat16), bias.to(th.bfloat16)
        out = th.ops.mkldnn._linear_pointwise(xb, wb, bb, "relu", [], "")
        ctx.save_for_backward(xb, wb, out)
        ctx.dtypes = (x.dtype, weight.dtype, bias.dtype)  # type: ignore[attr-defined]
        return out

    @staticmethod
    def backward(ctx: th.autograd.function.FunctionCtx, grad: th.Tensor) -> tuple[th.Tensor | None, ...]:
        xb, wb, out = ctx.saved_tensors  # type: ignore[attr-defined]
        x_dtype, w_dtype, b_dtype = ctx.dtypes  # type: ignore[attr-defined]
        gz = th.ops.aten.threshold_backward(grad.to(th.bfloat16), out, 0)
        needs = ctx.needs_input_grad  # type: ignore[attr-defined]
        gx = gz.mm(wb).to(x_dtype) if needs[0] else None
        gw = gz.t().mm(xb).to(w_dtype) if needs[1] else None
        gb = gz.sum(0).to(b_dtype) if needs[2] else None
        return gx, gw, gb


def mlp_forward(mlp: nn.Sequential, x: th.Tensor) -> th.Tensor:
    """``mlp(x)``, with the fused Linear + ReLU of :func:`mlp_forward_checked` under CPU bf16 autocast."""
    out, nonfinite = mlp_forward_checked(mlp, x)
    return out if nonfinite is None else out + nonfinite.to(out.dtype)


def mlp_forward_checked(mlp: nn.Sequential, x: th.Tensor) -> tuple[th.Tensor, th.Tensor | None]:
    """``mlp(x)``, with each ``nn.Linear`` followed by ``nn.ReLU`` run as one fused oneDNN op when the step runs
    under CPU bf16 autocast (the same values and gradients, fewer passes over memory); otherwise ``mlp(x)``.

    oneDNN's ReLU post-op maps NaN to 0, where torch's relu keeps it; so the second value, when not None, is a
    () tensor, 0 or NaN (the non-finite values a fused layer could hide: its input's and its parameters' sums),
    that the caller adds to a result computed from the output (cheapest on the smallest one, the log-probability),
    so that a NaN loss still skips the update (:mod:`~sb3_cpl.common.step`).

    :param mlp: the hidden layers (``Linear``, activation, optional ``Dropout``, ...)
    :param x: (B, in) features
    :return: the output and the () NaN-carrier (None when nothing was fused)
    """
    fuse = (
        FUSE_LINEAR_RELU
        and x.device.type == "cpu"
        and x.dim() == 2
        and th.is_autocast_enabled("cpu")
        and th.get_autocast_dtype("cpu") == th.bfloat16
        and _fused_linear_relu_available()
    )
    if not fuse:
        return mlp(x), None
    modules = list(mlp)
    seen: list[th.Tensor] = [x.detach().sum(dtype=th.float32)]
    i = 0
    while i < len(modules):
        m = modules[i]
        nxt = modules[i + 1] if i + 1 < len(modules) else None
        if type(m) is nn.Linear and m.bias is not None and type(nxt) is nn.ReLU:
            seen += [m.weight.detach().sum(), m.bias.detach().sum()]
            x = _LinearReLU.apply(x, m.weight, m.bias)
            i += 2
        else:
            x = m(x)
            i += 1
    return x, th.stack(seen).sum() * 0  # 0, or NaN when something was not finite


def mlp_with_dropout(input_dim: int, net_arch: list[int], activation_fn: type[nn.Module], dropout: float) -> nn.Sequential:
    """SB3's ``create_mlp`` hidden layers, with ``nn.Dropout(dropout)`` after each activation when ``dropout > 0``."""
    layers: list[nn.Module] = []
    for module in create_mlp(input_dim, -1, net_arch, activation_fn):
        layers.append(module)
        if dropout > 0 and isinstance(module, activation_fn):
            layers.append(nn.Dropout(dropout))
    return nn.Sequential(*layers)


class PreferencePolicy(BasePolicy):
    """Policy trained from preferences.

    For ``Box`` actions the output is squashed by ``tanh`` into [-1, 1] (rescaled to the env's bounds by
    ``predict``, as in SB3). Two distributions:

    - ``deterministic`` (the CPL paper's Meta-World choice): ``log pi(a|s) = -||mu(s) - a||^2``;
    - ``gaussian``: a tanh-squashed diagonal Gaussian with state-dependent, bounded log-std
      (SB3's ``SquashedDiagGaussianDistribution``);
    - ``clipped_gaussian``: a diagonal Gaussian whose samples are clipped to [-1, 1] (the mean unsquashed, the
      same log-std head): a density inside the box and a probability mass on its faces
      (:func:`clipped_gaussian_log_prob`), the model of the package's own behaviours (Gaussian noise, then the
      env's clip). Data with many actions on the bounds gives the tanh-Gaussian a log-likelihood dominated by
      ``atanh`` near +-1; this one stays finite and moderate there.

    ``Discrete`` actions use a categorical distribution (``log_softmax`` of the logits).

    :param observation_space: observation space
    :param action_space: action space (Box or Discrete)
    :param lr_schedule: learning-rate schedule (sets the optimizer's initial learning rate)
    :param net_arch: hidden layer sizes of the MLP after the feature extractor
    :param activation_fn: activation after each hidden layer
    :param dropout: dropout probability after each hidden activation (paper: 0.25 for state, 0.5 for images)
    :param distribution: ``deterministic`` or ``gaussian`` (Box actions only)
    :param log_std_bounds: clamp of the Gaussian's log-std
    :param features_extractor_class: SB3 features extractor
    :param features_extractor_kwargs: its keyword arguments
    :param normalize_images: divide image observations by 255
    :param optimizer_class: optimizer
    :param optimizer_kwargs: its keyword arguments (besides the learning rate); None: ``fused=True`` for Adam/AdamW
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        dropout: float = 0.0,
        distribution: Distribution = "deterministic",
        log_std_bounds: tuple[float, float] = (-5.0, 2.0),
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ) -> None:
        if not isinstance(action_space, (spaces.Box, spaces.Discrete)):
            raise ValueError(f"PreferencePolicy supports Box and Discrete action spaces, got {action_space}")
        if isinstance(action_space, spaces.Discrete) and int(action_space.start) != 0:
            # the policy's categorical and the Q-networks index actions from 0: refused rather than shifted in one
            # place and not another
            raise ValueError(
                f"PreferencePolicy needs Discrete actions that start at 0, got {action_space} (start={action_space.start}); "
                "wrap the env so its actions are 0..n-1 (e.g. gymnasium.wrappers.TransformAction)"
            )
        if distribution not in DISTRIBUTIONS:
            raise ValueError(f"distribution must be one of {DISTRIBUTIONS}, got {distribution!r}")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {dropout}")
        if optimizer_kwargs is None and optimizer_class in (th.optim.Adam, th.optim.AdamW):
            optimizer_kwargs = {"fused": True}  # one kernel for all parameters (CPU and CUDA); same math as for-loop Adam
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=isinstance(action_space, spaces.Box),
            normalize_images=normalize_images,
        )
        self.net_arch = [256, 256] if net_arch is None else list(net_arch)
        self.activation_fn = activation_fn
        self.dropout = dropout
        self.distribution = distribution
        self.log_std_bounds = log_std_bounds
        self.features_extractor = self.make_features_extractor()
        self.latent_pi = mlp_with_dropout(self.features_extractor.features_dim, self.net_arch, activation_fn, dropout)
        last = self.net_arch[-1] if self.net_arch else self.features_extractor.features_dim
        self.action_dist: CategoricalDistribution | SquashedDiagGaussianDistribution | None = None
        if isinstance(action_space, spaces.Discrete):
            self.action_dist = CategoricalDistribution(int(action_space.n))
            self.mu = nn.Linear(last, int(action_space.n))
        else:
            action_dim = get_action_dim(action_space)
            self.mu = nn.Linear(last, action_dim)
            if distribution == "gaussian":
                self.action_dist = SquashedDiagGaussianDistribution(action_dim)
            if distribution in ("gaussian", "clipped_gaussian"):
                self.log_std = nn.Linear(last, action_dim)
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            dropout=self.dropout,
            distribution=self.distribution,
            log_std_bounds=self.log_std_bounds,
            features_extractor_class=self.features_extractor_class,
            features_extractor_kwargs=self.features_extractor_kwargs,
            normalize_images=self.normalize_images,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
        )
        return data

    def _latent(self, obs: PyTorchObs) -> th.Tensor:
        return mlp_forward(self.latent_pi, self.extract_features(obs, self.features_extractor))  # fused under CPU bf16

    def _dist(self, latent: th.Tensor) -> CategoricalDistribution | SquashedDiagGaussianDistribution:
        assert self.action_dist is not None
        if isinstance(self.action_dist, CategoricalDistribution):
            return self.action_dist.proba_distribution(self.mu(latent))
        log_std = self.log_std(latent).clamp(*self.log_std_bounds)
        return self.action_dist.proba_distribution(self.mu(latent), log_std)

    def log_prob(self, obs: PyTorchObs, actions: th.Tensor) -> th.Tensor:
        """``log pi(a | s)`` per sample (for Box actions, ``actions`` are in the policy's [-1, 1] scale).

        For the deterministic policy this is ``-||tanh(mu(s)) - a||^2``.

        :param obs: (B, \\*obs_shape) observations
        :param actions: (B, \\*act_shape) actions
        :return: (B,) log-probabilities
        """
        latent, nonfinite = mlp_forward_checked(self.latent_pi, self.extract_features(obs, self.features_extractor))
        if isinstance(self.action_dist, CategoricalDistribution):
            log_prob = self._dist(latent).log_prob(actions.reshape(-1).long())
        elif self.distribution == "clipped_gaussian":
            log_std = self.log_std(latent).clamp(*self.log_std_bounds)
            log_prob = clipped_gaussian_log_prob(actions.reshape(log_std.shape), self.mu(latent), log_std)
        elif self.action_dist is None:
            mean = th.tanh(self.mu(latent))
            log_prob = -th.square(mean - actions.reshape(mean.shape)).sum(dim=-1)
        else:
            log_prob = self._dist(latent).log_prob(actions.reshape(latent.shape[0], -1))
        return log_prob if nonfinite is None else log_prob + nonfinite  # a NaN the fused ReLU hid (fused path)

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        latent = self._latent(observation)
        if self.action_dist is not None:  # categorical or tanh-Gaussian
            return self._dist(latent).get_actions(deterministic=deterministic)
        if self.distribution == "clipped_gaussian":
            mean = self.mu(latent)
            if not deterministic:
                mean = mean + self.log_std(latent).clamp(*self.log_std_bounds).exp() * th.randn_like(mean)
            return mean.clamp(-1.0, 1.0)
        return th.tanh(self.mu(latent))


class CnnPreferencePolicy(PreferencePolicy):
    """:class:`PreferencePolicy` for image observations, with the DrQ-v2 style :class:`~sb3_cpl.common.torch_layers.DrQEncoder`
    (random-shift augmentation in training mode only) as features extractor.

    Its options go in ``features_extractor_kwargs``, e.g. ``dict(augment=False)`` or ``dict(pad=4, features_dim=50)``;
    ``features_extractor_class=NatureCNN`` gives SB3's Atari network instead.
    """

    def __init__(self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = DrQEncoder, **kwargs: Any):
        kwargs["features_extractor_class"] = features_extractor_class
        super().__init__(*args, **kwargs)


class MultiInputPreferencePolicy(PreferencePolicy):
    """:class:`PreferencePolicy` with SB3's ``CombinedExtractor`` (dict observations)."""

    def __init__(self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor, **kwargs: Any):
        kwargs["features_extractor_class"] = features_extractor_class
        super().__init__(*args, **kwargs)
