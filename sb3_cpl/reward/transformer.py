"""The Preference Transformer reward model (Kim, Park, Shin, Lee, Abbeel, Lee; ICLR 2023).

Humans are modelled as judging a segment by a *weighted* sum of *non-Markovian* rewards::

    x_t          = CausalTransformer(s_0, a_0, ..., s_t, a_t)          context of step t (steps 0..t only)
    q_t, k_t, r_t = Linear(x_t)                                         (attn_dim, attn_dim, 1)
    A_it         = softmax_t( q_i . k_t / sqrt(attn_dim) )              bidirectional, over the real steps
    z_i          = sum_t A_it r_t                                       "preference attention"
    S(sigma)     = (1/H) sum_i z_i = sum_t w_t r_t,   w_t = (1/H) sum_i A_it   (the w_t sum to 1)
    P(sigma2 > sigma1) = sigmoid(S(sigma2) - S(sigma1))                 Bradley-Terry (2-way softmax) loss

The causal transformer embeds ``s_t`` and ``a_t`` with one linear layer each plus a learned timestep
embedding (the step's index within the segment, as PT's code), interleaves them into ``2H`` tokens
``(s_0, a_0, s_1, a_1, ...)`` (WiseRL's order; PT's code uses ``(a_t, s_t)``), applies LayerNorm and GPT-2 style
pre-LN causal blocks, and reads ``x_t`` at the action token ``a_t``: a summary of ``s_0, a_0, ..., s_t, a_t``.

**Per-transition rewards for IQL** (the reading used here): the reward of step ``t`` is ``r_t``, the
non-Markovian per-step reward at ``t`` given its causal context (the segment's steps ``0..t``), *not* ``z_t`` and
not ``w_t r_t``. This is PT's code (``train_offline.py``: ``label_mode=last``, the model's per-step value at the last
position of the window that ends at ``t``); because ``r_t`` depends only on steps ``<= t``, one pass over a whole
segment gives every step's reward at once, with the segment's start as the start of the context window. A model fit
on crops of ``segment_length`` = k steps has trained only the first k timestep embeddings, so its reward of a step
``t >= k`` is read from the window of the k steps ending at ``t`` (its last position), as PT's code does; steps
``t < k`` from the segment's first k steps.

Padded steps (``mask`` False, always at the end of a segment in a :class:`PreferenceDataset`) are left out of the
preference attention's keys and of the average over queries; the causal blocks need no padding mask, since a real
step never attends to a later (padded) one.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_action_dim, get_flattened_obs_dim, preprocess_obs
from torch import nn
from typing_extensions import Unpack

from sb3_cpl.common.step import PreferenceBatch
from sb3_cpl.common.utils import scale_action
from sb3_cpl.data.dataset import PreferenceDataset
from sb3_cpl.reward.model import PreferenceRewardModel, RewardModelOptions

#: the ``reward_kwargs`` keys of PT: the :class:`PreferenceTransformerRewardModel` options
PT_REWARD_KWARGS = (
    "embed_dim",
    "n_layers",
    "n_heads",
    "attn_dim",
    "dropout",
    "attn_dropout",
    "max_length",
    "learning_rate",
    "weight_decay",
    "batch_size",
    "mode",
    "segment_length",
)
NON_MARKOVIAN = (
    "PreferenceTransformerRewardModel's rewards are non-Markovian: they need the segment up to the step; "
    "use segment_rewards / step_rewards (tensors) or predict_segments (arrays)"
)


class PreferenceAttention(nn.Module):
    """PT's preference attention layer: per-step rewards ``r_t`` and weights ``w_t`` from context vectors ``x_t``.

    :param embed_dim: size of the context vectors ``x_t``
    :param attn_dim: size of the queries and keys (PT: 256)
    """

    def __init__(self, embed_dim: int, attn_dim: int) -> None:
        super().__init__()
        self.attn_dim = attn_dim
        self.proj = nn.Linear(embed_dim, 2 * attn_dim + 1)  # x_t -> (q_t, k_t, r_t), one layer as PT's code

    def forward(self, x: th.Tensor, mask: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Segment scores ``S = sum_t w_t r_t`` (S,), rewards ``r_t`` (S, L) and weights ``w_t`` (S, L).

        :param x: (S, L, embed_dim) context vectors
        :param mask: (S, L) True (or 1) where a step is real; every segment needs at least one
        """
        real = mask.bool()
        q, k, r = th.split(self.proj(x), [self.attn_dim, self.attn_dim, 1], dim=-1)
        r = r.squeeze(-1)
        logits = q @ k.transpose(1, 2) / math.sqrt(self.attn_dim)  # (S, L_query, L_key)
        logits = logits.masked_fill(~real[:, None, :], float("-inf"))
        attn = th.softmax(logits, dim=-1)  # A_it: each query's weights over the real steps t
        n_real = real.sum(dim=1, keepdim=True).clamp_min(1)
        w = (attn * real[:, :, None]).sum(dim=1) / n_real  # w_t = (1/H) sum over the real queries i of A_it
        return (w * r).sum(dim=1), r, w


class CausalBlock(nn.Module):
    """A GPT-2 block: ``x + Attn(LN(x))`` (causal, multi-head), then ``x + MLP(LN(x))`` (4x wide, GELU).

    The attention is :func:`torch.nn.functional.scaled_dot_product_attention` with ``is_causal=True`` (no mask
    tensor: with ``attn_dropout=0`` the fused kernel applies and the attention matrix is never built).

    :param embed_dim: token size
    :param n_heads: heads (must divide ``embed_dim``)
    :param dropout: dropout of both residual branches
    :param attn_dropout: dropout of the attention weights
    """

    def __init__(self, embed_dim: int, n_heads: int, dropout: float, attn_dropout: float = 0.0) -> None:
        super().__init__()
        self.n_heads = n_heads
        self.attn_dropout = attn_dropout
        self.ln_attn = nn.LayerNorm(embed_dim)
        self.qkv = nn.Linear(embed_dim, 3 * embed_dim)
        self.out = nn.Linear(embed_dim, embed_dim)
        self.ln_mlp = nn.LayerNorm(embed_dim)
        self.mlp = nn.Sequential(nn.Linear(embed_dim, 4 * embed_dim), nn.GELU(), nn.Linear(4 * embed_dim, embed_dim))
        self.resid_drop = nn.Dropout(dropout)

    def forward(self, x: th.Tensor) -> th.Tensor:
        b, n, d = x.shape
        q, k, v = self.qkv(self.ln_attn(x)).view(b, n, 3, self.n_heads, d // self.n_heads).permute(2, 0, 3, 1, 4)
        p = self.attn_dropout if self.training else 0.0
        y = nn.functional.scaled_dot_product_attention(q, k, v, dropout_p=p, is_causal=True)
        x = x + self.resid_drop(self.out(y.transpose(1, 2).reshape(b, n, d)))
        return x + self.resid_drop(self.mlp(self.ln_mlp(x)))


#: the sizes of a :class:`CausalTransformer` besides its inputs' (what :class:`PreferenceTransformer` passes on)
CAUSAL_TRANSFORMER_KEYS = ("embed_dim", "n_layers", "n_heads", "dropout", "max_length", "attn_dropout")


class CausalTransformer(nn.Module):
    """Context vectors ``x_t`` of a segment's (s, a) tokens: embeddings + timestep embedding, GPT-2 style causal blocks.

    :param obs_dim: size of a (flattened, preprocessed) observation
    :param act_dim: size of an action (one-hot size for Discrete actions)
    :param embed_dim: token size
    :param n_layers: transformer blocks
    :param n_heads: attention heads per block
    :param dropout: dropout of the embeddings and the residual branches (PT: 0.1)
    :param max_length: the longest segment (size of the timestep embedding; PT: 1000)
    :param attn_dropout: dropout of the attention weights (PT: 0.1)
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        embed_dim: int,
        n_layers: int,
        n_heads: int,
        dropout: float,
        max_length: int,
        attn_dropout: float = 0.0,
    ) -> None:
        super().__init__()
        self.max_length = max_length
        self.obs_embed = nn.Linear(obs_dim, embed_dim)
        self.act_embed = nn.Linear(act_dim, embed_dim)
        self.time_embed = nn.Embedding(max_length, embed_dim)
        self.embed_ln = nn.LayerNorm(embed_dim)
        self.embed_drop = nn.Dropout(dropout)
        self.blocks = nn.Sequential(*(CausalBlock(embed_dim, n_heads, dropout, attn_dropout) for _ in range(n_layers)))
        self.final_ln = nn.LayerNorm(embed_dim)

    def forward(self, obs: th.Tensor, action: th.Tensor) -> th.Tensor:
        """(S, L, embed_dim) context ``x_t`` (read at the token of ``a_t``) of (S, L, obs_dim) / (S, L, act_dim) inputs."""
        s, length = obs.shape[:2]
        if length > self.max_length:
            raise ValueError(f"segments of {length} steps are longer than the model's max_length={self.max_length}")
        time = self.time_embed(th.arange(length, device=obs.device))[None]
        tokens = th.stack([self.obs_embed(obs) + time, self.act_embed(action) + time], dim=2).reshape(s, 2 * length, -1)
        h = self.final_ln(self.blocks(self.embed_drop(self.embed_ln(tokens))))
        return h[:, 1::2]


class PreferenceTransformer(nn.Module):
    """Causal transformer + preference attention over segments of a Box / Discrete observation and action space.

    :param observation_space: the observation space (Box or Discrete)
    :param action_space: the action space (Box or Discrete)
    :param attn_dim: query/key size of the :class:`PreferenceAttention` layer
    :param transformer: the :class:`CausalTransformer`'s sizes but the input ones (:data:`CAUSAL_TRANSFORMER_KEYS`)
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, attn_dim: int, **transformer: Any) -> None:
        super().__init__()
        self.observation_space = observation_space
        self.action_space = action_space
        self.n_actions = int(action_space.n) if isinstance(action_space, spaces.Discrete) else 0
        act_dim = self.n_actions or get_action_dim(action_space)
        self.transformer = CausalTransformer(get_flattened_obs_dim(observation_space), act_dim, **transformer)
        self.attention = PreferenceAttention(transformer["embed_dim"], attn_dim)

    def inputs(self, obs: th.Tensor, action: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """(S, L, obs_dim) and (S, L, act_dim) float inputs from (S, L, \\*obs_shape) / (S, L, \\*act_shape) tensors."""
        s, length = action.shape[:2]
        x = preprocess_obs(obs[:, :length].reshape(s * length, *obs.shape[2:]), self.observation_space, normalize_images=True)
        assert isinstance(x, th.Tensor)
        x = x.float().reshape(s, length, -1)
        if self.n_actions:
            start = int(self.action_space.start)  # type: ignore[attr-defined]
            a = nn.functional.one_hot(action.reshape(s, length).long() - start, self.n_actions).float()
        else:
            a = action.float().reshape(s, length, -1)
        return x, a

    def forward(self, obs: th.Tensor, action: th.Tensor, mask: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Scores (S,), per-step rewards ``r_t`` (S, L) and weights ``w_t`` (S, L) of segments (see
        :class:`PreferenceAttention`); ``obs`` may hold one extra last step (ignored)."""
        x, a = self.inputs(obs, action)
        return self.attention(self.transformer(x, a), mask)


class PreferenceTransformerRewardModel(PreferenceRewardModel):
    """PT's reward model: non-Markovian rewards and attention weights, fit with Bradley-Terry on ``sum_t w_t r_t``.

    The same interface as :class:`PreferenceRewardModel` (``fit``, ``train_step``, ``evaluate``, ``accuracy``,
    ``step_rewards``, ``segment_rewards``, ``save`` / ``load``), so P-IQL and PT differ only in this model. Rewards
    need a segment (its steps up to ``t``), so the per-transition :meth:`reward` / :meth:`predict` of the Markovian
    model are refused; use :meth:`segment_rewards` / :meth:`predict_segments`::

        rm = PreferenceTransformerRewardModel(env.observation_space, env.action_space, seed=0)
        rm.fit(data, steps=2000, val_fraction=0.1)
        r, w = rm.predict_segments(data.obs, data.action, data.mask)   # (N, L) rewards r_t and weights w_t

    Small defaults for CPU runs (PT's D4RL command: embed_dim 256, 1 layer, 4 heads, attention dim 256).

    :param observation_space: the environment's observation space (Box or Discrete)
    :param action_space: the environment's action space (Box or Discrete)
    :param embed_dim: token size of the causal transformer
    :param n_layers: causal transformer blocks
    :param n_heads: attention heads per block (must divide ``embed_dim``)
    :param attn_dim: query/key size of the preference attention layer
    :param dropout: dropout of the causal transformer's embeddings and residual branches (PT: 0.1)
    :param attn_dropout: dropout of its attention weights (PT: 0.1; the default 0 lets the fused attention kernel run,
        2-3x faster a step on a CPU)
    :param max_length: longest segment the timestep embedding covers (PT: 1000)
    :param kwargs: the options of every reward model (:class:`~sb3_cpl.reward.model.RewardModelOptions`)
    """

    reward_kwargs_keys = PT_REWARD_KWARGS
    net: PreferenceTransformer

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        embed_dim: int = 64,
        n_layers: int = 1,
        n_heads: int = 4,
        attn_dim: int = 64,
        dropout: float = 0.1,
        attn_dropout: float = 0.0,
        max_length: int = 1000,
        **kwargs: Unpack[RewardModelOptions],
    ) -> None:
        for name, value in (("embed_dim", embed_dim), ("n_layers", n_layers), ("n_heads", n_heads)):
            if int(value) < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        if int(attn_dim) < 1 or int(max_length) < 1:
            raise ValueError(f"attn_dim and max_length must be >= 1, got {attn_dim} and {max_length}")
        if embed_dim % n_heads:
            raise ValueError(f"n_heads={n_heads} must divide embed_dim={embed_dim}")
        for rate_name, rate in (("dropout", dropout), ("attn_dropout", attn_dropout)):
            if not 0.0 <= rate < 1.0:
                raise ValueError(f"{rate_name} must lie in [0, 1), got {rate}")
        self.embed_dim, self.n_layers, self.n_heads = int(embed_dim), int(n_layers), int(n_heads)
        self.attn_dim, self.dropout, self.max_length = int(attn_dim), float(dropout), int(max_length)
        self.attn_dropout = float(attn_dropout)
        self.n_ensemble = 1
        self._init_common(observation_space, action_space, kwargs)

    def _build_net(self) -> nn.Module:
        sizes = {key: getattr(self, key) for key in CAUSAL_TRANSFORMER_KEYS}
        return PreferenceTransformer(self.observation_space, self.action_space, self.attn_dim, **sizes)

    def config(self) -> dict[str, Any]:
        return self._common_config() | {key: getattr(self, key) for key in (*CAUSAL_TRANSFORMER_KEYS, "attn_dim")}

    def __repr__(self) -> str:
        return (
            f"PreferenceTransformerRewardModel(embed_dim={self.embed_dim}, n_layers={self.n_layers}, "
            f"n_heads={self.n_heads}, attn_dim={self.attn_dim}, n_updates={self.n_updates})"
        )

    # ------------------------------------------------------------------ rewards
    def reward(self, obs: th.Tensor, action: th.Tensor, reduce: bool = True) -> th.Tensor:
        raise TypeError(NON_MARKOVIAN)

    def segment_rewards(self, obs: th.Tensor, action: th.Tensor, mask: th.Tensor) -> th.Tensor:
        """(S, L) rewards ``r_t`` of every step given its causal context (see the module docstring): one pass, or
        with ``segment_length`` k < L the windows of k steps that end at each step ``t >= k``."""
        k, length = self.segment_length, action.shape[1]
        if k is None or k >= length:
            return self.net(obs, action, mask)[1]
        obs = obs[:, :length]  # it may hold one extra last step (P-IQL's transitions), which the net ignores
        first = self.net(obs[:, :k], action[:, :k], mask[:, :k])[1]  # steps 0..k-1: the first window
        idx = (th.arange(1, length - k + 1, device=obs.device)[:, None] + th.arange(k, device=obs.device)[None]).reshape(-1)
        n_win = length - k

        def windows(x: th.Tensor) -> th.Tensor:  # (S, L, ...) -> (S * n_win, k, ...), window j = steps j+1 .. j+k
            return x[:, idx].reshape(x.shape[0] * n_win, k, *x.shape[2:])

        last = self.net(windows(obs), windows(action), windows(mask))[1][:, -1].reshape(obs.shape[0], n_win)
        return th.cat([first, last], dim=1)

    def step_rewards(self, obs: th.Tensor, action: th.Tensor, mask: th.Tensor, seg: th.Tensor, t: th.Tensor) -> th.Tensor:
        """(B,) rewards ``r_t`` of the steps ``(seg[i], t[i])``: one pass over each segment they come from."""
        rows, inverse = th.unique(seg, return_inverse=True)
        return self.segment_rewards(obs[rows], action[rows], mask[rows])[inverse, t]

    def segment_returns(self, batch: PreferenceBatch) -> th.Tensor:
        """(1, S) segment scores ``S(sigma) = sum_t w_t r_t`` (what the Bradley-Terry loss compares). Segments longer
        than the training crops (``segment_length``; the uncropped validation batches) are scored on their first
        ``segment_length`` steps: the later timestep embeddings were never trained."""
        k = self.segment_length
        if k is not None and batch.obs.shape[1] > k:
            return self.net(batch.obs[:, :k], batch.action[:, :k], batch.mask[:, :k])[0][None]
        return self.net(batch.obs, batch.action, batch.mask)[0][None]

    @th.no_grad()
    def predict_segments(
        self, obs: np.ndarray, action: np.ndarray, mask: np.ndarray | None = None, chunk: int = 256
    ) -> tuple[np.ndarray, np.ndarray]:
        """Rewards ``r_t`` and weights ``w_t`` (both (N, L) float32) of segments, actions in the env's own scale.

        :param obs: (N, L, \\*obs_shape) observations
        :param action: (N, L, \\*act_shape) actions
        :param mask: (N, L) real steps (None: all)
        :param chunk: segments per forward pass
        """
        obs, action = np.asarray(obs), np.asarray(action)
        if obs.shape[2:] != self.observation_space.shape or obs.shape[:2] != action.shape[:2]:
            raise ValueError(
                f"obs must have shape (N, L, *{self.observation_space.shape}) and action the same (N, L), "
                f"got {obs.shape} and {action.shape}"
            )
        mask = np.ones(obs.shape[:2], dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if isinstance(self.action_space, spaces.Discrete):
            action = action.astype(np.int64)
        self.net.eval()
        rewards, weights = [], []
        for i in range(0, len(obs), chunk):
            dev = self.device
            o = th.as_tensor(obs[i : i + chunk], device=dev)
            a = th.as_tensor(scale_action(self.action_space, action[i : i + chunk]), device=dev)
            m = th.as_tensor(mask[i : i + chunk], device=dev)
            _, r, w = self.net(o, a, m)
            if self.segment_length is not None and self.segment_length < o.shape[1]:
                r = self.segment_rewards(o, a, m)  # the trained windows (the module docstring)
            rewards.append(r.cpu().numpy())
            weights.append(w.cpu().numpy())
        return np.concatenate(rewards).astype(np.float32), np.concatenate(weights).astype(np.float32)

    def predict(self, obs: np.ndarray, action: np.ndarray, reduce: bool = True) -> np.ndarray:
        raise TypeError(NON_MARKOVIAN)

    def reward_statistics(self, data: PreferenceDataset, chunk: int = 256) -> tuple[float, float]:
        """Mean and standard deviation of ``r_t`` over the dataset's real steps."""
        r, _ = self.predict_segments(data.obs, data.action, data.mask, chunk=chunk)
        flat = r[data.mask] if data.mask is not None else r.reshape(-1)
        return float(flat.mean()), float(flat.std())
