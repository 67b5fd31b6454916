"""A reward model ``r(s, a)`` learned from preferences: the first stage of P-IQL and of the PPO baseline.

The preference model is Bradley-Terry on *summed* segment rewards (the classic two-phase RLHF recipe
that CPL replaces)::

    R(sigma)          = sum_t r(s_t, a_t)                     (over the real steps of the segment)
    P(sigma2 > sigma1) = sigmoid(R(sigma2) - R(sigma1))
    loss               = -[y log P + (1 - y) log (1 - P)]     = cpl_loss(R1, R2, y, contrastive_bias=1)

With an ensemble of ``k`` members each member is trained on the same batches (from its own random
initialisation) and the prediction is the members' mean.
"""

from __future__ import annotations

import io
import json
import os
import pickle  # only for its exception class: nothing is unpickled
import zipfile
from typing import Any, TypedDict

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_action_dim, get_flattened_obs_dim, preprocess_obs
from stable_baselines3.common.torch_layers import create_mlp
from stable_baselines3.common.utils import get_device
from torch import nn
from typing_extensions import Unpack

from sb3_cpl.common.checks import check_finite_loss, check_integer, check_keywords, check_number
from sb3_cpl.common.losses import cpl_loss, preference_accuracy
from sb3_cpl.common.step import MODES, Mode, ModeOrAuto, PreferenceBatch, PreferenceSampler, make_samplers, resolve_mode
from sb3_cpl.common.utils import nanmean, scale_action
from sb3_cpl.data.dataset import PreferenceDataset, atomic_write
from sb3_cpl.data.named import resolve

FILE_FORMAT_VERSION = 1
ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "gelu": nn.GELU}
#: the ``reward_kwargs`` keys of P-IQL and PPO-RLHF: the :class:`PreferenceRewardModel` options (the architecture
#: and optimizer; the batching of :meth:`PreferenceRewardModel.fit`)
REWARD_KWARGS = (
    "net_arch",
    "n_ensemble",
    "activation_fn",
    "learning_rate",
    "weight_decay",
    "batch_size",
    "mode",
    "segment_length",
)
#: the keys that say how batches are drawn (P-IQL draws its reward-model batches with its own options of these names)
BATCH_KWARGS = ("batch_size", "mode", "segment_length")


class RewardModelOptions(TypedDict, total=False):
    """The options every reward model takes as ``**kwargs`` besides its network's (:class:`PreferenceRewardModel`,
    :class:`~sb3_cpl.reward.transformer.PreferenceTransformerRewardModel`): the optimizer, the batching of
    :meth:`PreferenceRewardModel.fit`, the device and the seed. Defaults: :data:`REWARD_MODEL_DEFAULTS`."""

    #: Adam learning rate (P-IQL's paper: 3e-4; PT's: warm-up to 1e-3 then cosine, a constant rate here)
    learning_rate: float
    #: Adam weight decay
    weight_decay: float
    #: pairs per batch (``comparison``/``rank``) or segments per batch (``score``) in :meth:`~PreferenceRewardModel.fit`
    batch_size: int
    #: ``auto``, ``comparison``, ``rank`` or ``score`` (see :class:`PreferenceSampler`) in
    #: :meth:`~PreferenceRewardModel.fit`
    mode: ModeOrAuto
    #: random crops of this many steps in :meth:`~PreferenceRewardModel.fit` (None: whole segments)
    segment_length: int | None
    #: ``cpu``, ``cuda`` or ``auto``
    device: th.device | str
    #: seed of the initial weights (and of :meth:`~PreferenceRewardModel.fit`'s batches and split)
    seed: int | None


#: the defaults of :class:`RewardModelOptions`
REWARD_MODEL_DEFAULTS = RewardModelOptions(
    learning_rate=3e-4, weight_decay=0.0, batch_size=64, mode="auto", segment_length=None, device="auto", seed=None
)


# ---------------------------------------------------------------------- spaces <-> JSON
def space_to_json(space: spaces.Space) -> dict[str, Any]:
    """A JSON description of a Box or Discrete space (what :func:`space_from_json` rebuilds)."""
    if isinstance(space, spaces.Box):
        return {
            "type": "Box",
            "shape": list(space.shape),
            "dtype": str(space.dtype),
            "low": space.low.astype(np.float64).tolist(),
            "high": space.high.astype(np.float64).tolist(),
        }
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    raise ValueError(f"PreferenceRewardModel supports Box and Discrete spaces, got {space}")


def space_from_json(desc: dict[str, Any]) -> spaces.Space:
    """Rebuild a space described by :func:`space_to_json`."""
    if desc["type"] == "Box":
        dtype = np.dtype(desc["dtype"])
        low = np.asarray(desc["low"], dtype=np.float64).reshape(desc["shape"]).astype(dtype)
        high = np.asarray(desc["high"], dtype=np.float64).reshape(desc["shape"]).astype(dtype)
        return spaces.Box(low, high, shape=tuple(desc["shape"]), dtype=dtype)
    if desc["type"] == "Discrete":
        return spaces.Discrete(desc["n"], start=desc["start"])
    raise ValueError(f"unknown space type {desc['type']!r} in a reward-model file")


# ---------------------------------------------------------------------- the network
class RewardEnsemble(nn.Module):
    """``k`` independent MLPs ``r_i(s, a)``; input = flattened (preprocessed) observation ++ action.

    Box actions are expected in the policy scale [-1, 1] (as :class:`PreferenceSampler` serves them),
    Discrete actions are one-hot encoded.

    :param observation_space: observation space (Box or Discrete)
    :param action_space: action space (Box or Discrete)
    :param net_arch: hidden layer sizes of each member
    :param n_ensemble: number of members
    :param activation_fn: activation after each hidden layer
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        net_arch: list[int],
        n_ensemble: int,
        activation_fn: type[nn.Module],
    ) -> None:
        super().__init__()
        self.observation_space = observation_space
        self.action_space = action_space
        self.n_actions = int(action_space.n) if isinstance(action_space, spaces.Discrete) else 0
        in_dim = get_flattened_obs_dim(observation_space) + get_action_dim(action_space)
        if self.n_actions:
            in_dim += self.n_actions - 1  # one-hot instead of one index
        self.members = nn.ModuleList(nn.Sequential(*create_mlp(in_dim, 1, net_arch, activation_fn)) for _ in range(n_ensemble))

    def inputs(self, obs: th.Tensor, action: th.Tensor) -> th.Tensor:
        """(B, in_dim) network input from (B, \\*obs_shape) observations and (B, \\*act_shape) actions."""
        x = preprocess_obs(obs, self.observation_space, normalize_images=True)
        assert isinstance(x, th.Tensor)
        x = x.float().reshape(x.shape[0], -1)
        if self.n_actions:
            a = nn.functional.one_hot(action.reshape(-1).long() - int(self.action_space.start), self.n_actions).float()  # type: ignore[attr-defined]
        else:
            a = action.float().reshape(action.shape[0], -1)
        return th.cat([x, a], dim=1)

    def forward(self, obs: th.Tensor, action: th.Tensor) -> th.Tensor:
        """(k, B) per-member rewards."""
        x = self.inputs(obs, action)
        return th.stack([m(x).squeeze(-1) for m in self.members], dim=0)


# ---------------------------------------------------------------------- the model
class PreferenceRewardModel:
    """A reward ``r(s, a)`` (MLP, optional ensemble) fit to preferences with the Bradley-Terry loss.

    Usable on its own::

        rm = PreferenceRewardModel(env.observation_space, env.action_space, seed=0)
        metrics = rm.fit(data, steps=5000, val_fraction=0.1)    # {"val/reward_accuracy": ..., ...}
        r = rm.predict(obs, action)                             # numpy (B,), actions in the env's scale
        rm.save("reward.zip"); rm = PreferenceRewardModel.load("reward.zip")

    P-IQL and :class:`~sb3_cpl.rlhf.PPORLHF` drive it batch by batch through :meth:`train_step`.

    :param observation_space: the environment's observation space (Box or Discrete)
    :param action_space: the environment's action space (Box or Discrete)
    :param net_arch: hidden layer sizes of each member (paper's P-IQL: an MLP, 256x256 here)
    :param n_ensemble: number of members; the prediction is their mean
    :param activation_fn: ``relu``, ``tanh``, ``elu`` or ``gelu``
    :param kwargs: the options of every reward model (:class:`RewardModelOptions`: ``learning_rate``,
        ``weight_decay``, ``batch_size``, ``mode``, ``segment_length``, ``device``, ``seed``)
    """

    #: the options an algorithm's ``reward_kwargs`` may set (see :func:`reward_model_options`)
    reward_kwargs_keys: tuple[str, ...] = REWARD_KWARGS

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        net_arch: list[int] | tuple[int, ...] = (256, 256),
        n_ensemble: int = 1,
        activation_fn: str = "relu",
        **kwargs: Unpack[RewardModelOptions],
    ) -> None:
        if n_ensemble < 1:
            raise ValueError(f"n_ensemble must be >= 1, got {n_ensemble}")
        if activation_fn not in ACTIVATIONS:
            raise ValueError(f"activation_fn must be one of {sorted(ACTIVATIONS)}, got {activation_fn!r}")
        if any(int(h) < 1 for h in net_arch):
            raise ValueError(f"net_arch must hold positive layer sizes, got {list(net_arch)}")
        self.net_arch = [int(h) for h in net_arch]
        self.n_ensemble = int(n_ensemble)
        self.activation_fn = activation_fn
        self._init_common(observation_space, action_space, kwargs)

    def _init_common(self, observation_space: spaces.Space, action_space: spaces.Space, given: RewardModelOptions) -> None:
        """Check and keep the options every reward model shares (``given`` over :data:`REWARD_MODEL_DEFAULTS`),
        build :attr:`net` (:meth:`_build_net`, seeded by ``seed``) and its Adam optimizer.

        :raises TypeError: for a keyword that is no option, as Python's for an unexpected keyword argument
        """
        name = type(self).__name__
        check_keywords(f"{name}.__init__", given, REWARD_MODEL_DEFAULTS)
        options = RewardModelOptions(**{**REWARD_MODEL_DEFAULTS, **given})
        learning_rate, weight_decay, batch_size = options["learning_rate"], options["weight_decay"], options["batch_size"]
        mode, segment_length, seed = options["mode"], options["segment_length"], options["seed"]
        if not isinstance(observation_space, (spaces.Box, spaces.Discrete)):
            raise ValueError(f"{name} supports Box and Discrete observation spaces, got {observation_space}")
        if not isinstance(action_space, (spaces.Box, spaces.Discrete)):
            raise ValueError(f"{name} supports Box and Discrete action spaces, got {action_space}")
        check_number("learning_rate", learning_rate, 0.0, low_open=True)
        check_number("weight_decay", weight_decay, 0.0)
        check_integer("batch_size", batch_size, 1)
        if mode != "auto" and mode not in MODES:
            raise ValueError(f"mode must be 'auto' or one of {MODES}, got {mode!r}")
        self.observation_space = observation_space
        self.action_space = action_space
        self.learning_rate = float(learning_rate)
        self.weight_decay = float(weight_decay)
        self.batch_size = int(batch_size)
        self.mode = mode
        self.segment_length = segment_length
        self.seed = seed
        self.device = get_device(options["device"])
        self.n_updates = 0
        with th.random.fork_rng(devices=[]):  # seed the initial weights without touching the global generator
            if seed is not None:
                th.manual_seed(seed)
            self.net = self._build_net()
        self.net.to(self.device)
        self.optimizer = th.optim.Adam(self.net.parameters(), lr=self.learning_rate, weight_decay=self.weight_decay)

    def _build_net(self) -> nn.Module:
        """The network (called once by the constructor, under its seed)."""
        return RewardEnsemble(
            self.observation_space, self.action_space, self.net_arch, self.n_ensemble, ACTIVATIONS[self.activation_fn]
        )

    def config(self) -> dict[str, Any]:
        """The constructor arguments as a JSON-serialisable dict (spaces included)."""
        return self._common_config() | {
            "net_arch": self.net_arch,
            "n_ensemble": self.n_ensemble,
            "activation_fn": self.activation_fn,
        }

    def _common_config(self) -> dict[str, Any]:
        """The options of :meth:`_init_common` as JSON (spaces included)."""
        return {
            "observation_space": space_to_json(self.observation_space),
            "action_space": space_to_json(self.action_space),
            "learning_rate": self.learning_rate,
            "weight_decay": self.weight_decay,
            "batch_size": self.batch_size,
            "mode": self.mode,
            "segment_length": self.segment_length,
            "seed": self.seed,
        }

    def restore_from(self, fitted: PreferenceRewardModel) -> None:
        """Continue from a fitted model: its weights, its optimizer state (Adam's moments) and its update count.

        :param fitted: a model with the same spaces and architecture (e.g. from :func:`reward_model_options`)
        """
        for name in ("observation_space", "action_space"):  # a box of other bounds would rescale actions otherwise
            ours, theirs = getattr(self, name), getattr(fitted, name)
            if ours != theirs:
                raise ValueError(f"the fitted reward model's {name} is {theirs}, this one's is {ours}: fit it on these spaces")
        self.net.load_state_dict(fitted.net.state_dict())
        self.optimizer.load_state_dict(fitted.optimizer.state_dict())
        self.n_updates = fitted.n_updates

    def __repr__(self) -> str:
        return f"PreferenceRewardModel(net_arch={self.net_arch}, n_ensemble={self.n_ensemble}, n_updates={self.n_updates})"

    # ------------------------------------------------------------------ rewards
    def reward(self, obs: th.Tensor, action: th.Tensor, reduce: bool = True) -> th.Tensor:
        """Rewards of tensors on the model's device, Box actions in the policy scale [-1, 1].

        :param obs: (B, \\*obs_shape) observations
        :param action: (B, \\*act_shape) actions (scaled to [-1, 1] for Box spaces)
        :param reduce: average the ensemble members (B,) rather than return them all (k, B)
        """
        r = self.net(obs, action)
        return r.mean(dim=0) if reduce else r

    def segment_rewards(self, obs: th.Tensor, action: th.Tensor, mask: th.Tensor) -> th.Tensor:
        """(S, L) reward of every step of segments (ensemble mean; padded steps get a value too, ignore them).

        :param obs: (S, L, \\*obs_shape) observations (or (S, L + 1, ...): the extra last step is ignored)
        :param action: (S, L, \\*act_shape) actions, in the policy scale [-1, 1] for Box spaces
        :param mask: (S, L) True / 1 where a step is real
        """
        s, length = action.shape[:2]
        flat_obs = obs[:, :length].reshape(s * length, *obs.shape[2:])
        flat_act = action.reshape(s * length, *action.shape[2:])
        return self.reward(flat_obs, flat_act).view(s, length)

    def step_rewards(self, obs: th.Tensor, action: th.Tensor, mask: th.Tensor, seg: th.Tensor, t: th.Tensor) -> th.Tensor:
        """(B,) rewards of the steps ``(seg[i], t[i])`` of segments: what P-IQL relabels its transitions with.

        This Markovian model needs only each step's own (s, a); a non-Markovian one (the Preference Transformer)
        reads the segment up to the step.

        :param obs: (S, L[+1], \\*obs_shape) observations of the segments
        :param action: (S, L, \\*act_shape) actions (policy scale)
        :param mask: (S, L) real steps
        :param seg: (B,) segment of each step
        :param t: (B,) time index of each step
        """
        return self.reward(obs[seg, t], action[seg, t])

    def segment_returns(self, batch: PreferenceBatch) -> th.Tensor:
        """(k, S) per-member ``R(sigma) = sum_t r(s_t, a_t)`` over the real steps of each segment."""
        s, length = batch.mask.shape
        obs = batch.obs.reshape(s * length, *batch.obs.shape[2:])
        act = batch.action.reshape(s * length, *batch.action.shape[2:])
        r = self.net(obs, act).view(self.n_ensemble, s, length)
        return (r * batch.mask[None]).sum(dim=2)

    def batch_terms(self, batch: PreferenceBatch) -> dict[str, th.Tensor]:
        """Bradley-Terry loss (mean over members) and accuracy (of the ensemble mean) of a batch."""
        ret = self.segment_returns(batch)
        first, second = ret[:, batch.pairs[:, 0]], ret[:, batch.pairs[:, 1]]
        loss = th.stack([cpl_loss(first[i], second[i], batch.label, contrastive_bias=1.0) for i in range(self.n_ensemble)])
        accuracy = preference_accuracy(first.mean(dim=0), second.mean(dim=0), batch.label)
        return {"reward_loss": loss.mean(), "reward_accuracy": accuracy}

    def train_step(self, batch: PreferenceBatch, owner: tuple[str, int] | None = None) -> dict[str, float]:
        """One Adam step on a batch; returns ``reward_loss`` and ``reward_accuracy``.

        :param batch: the preference batch
        :param owner: (algorithm, its gradient step) to name in the error (default: this model and its own step)
        :raises NonFiniteLossError: when the loss is NaN or inf, before the step (the weights stay as they were)
        """
        self.net.train()
        terms = self.batch_terms(batch)
        self.optimizer.zero_grad(set_to_none=True)
        terms["reward_loss"].backward()
        values = {key: float(value.detach()) for key, value in terms.items()}
        name, step = owner if owner is not None else (type(self).__name__, self.n_updates + 1)
        check_finite_loss(name, step, {"reward_loss": values["reward_loss"]})
        self.optimizer.step()
        self.n_updates += 1
        return values

    @th.no_grad()
    def accuracy(self, sampler: PreferenceSampler, max_pairs: int | None = 4096) -> dict[str, float]:
        """Loss and accuracy over fixed, uncropped comparisons of a sampler's data (its pairs, or a fixed pairing
        by score); every batch weighs by its pairs (the last one is smaller), NaN accuracy (all ties) skipped.

        :param sampler: the data
        :param max_pairs: at most this many comparisons, the first ones (the validation during a fit); None: all
        """
        self.net.eval()
        losses, accs, sizes = [], [], []
        for batch in sampler.evaluation_batches(max_pairs=max_pairs):
            terms = self.batch_terms(batch)
            losses.append(float(terms["reward_loss"]))
            accs.append(float(terms["reward_accuracy"]))
            sizes.append(float(batch.pairs.shape[0]))
        return {"reward_loss": nanmean(losses, sizes), "reward_accuracy": nanmean(accs, sizes)}

    def evaluate(
        self, data: PreferenceDataset | str | os.PathLike, mode: ModeOrAuto | None = None, max_pairs: int | None = None
    ) -> dict[str, float]:
        """Bradley-Terry loss and accuracy of the model on a dataset (e.g. a held-out one), on every pair by default.

        :param data: the dataset or its path
        :param mode: ``comparison`` (the data's pairs) or ``rank`` (a fixed pairing by score); default: the model's mode
        :param max_pairs: at most this many comparisons, the first ones (None: all; the loop's newest labels are last)
        """
        data = resolve(data)
        mode = self._resolved_mode(data) if mode is None else mode
        sampler = PreferenceSampler(data, 1, mode=resolve_mode(mode, data), action_space=self.action_space, device=self.device)
        return self.accuracy(sampler, max_pairs=max_pairs)

    def _resolved_mode(self, data: PreferenceDataset) -> Mode:
        return resolve_mode(self.mode, data)

    @th.no_grad()
    def predict(self, obs: np.ndarray, action: np.ndarray, reduce: bool = True) -> np.ndarray:
        """Rewards of a batch, actions in the env's own scale (as stored in a dataset or sent to ``env.step``).

        :param obs: (B, \\*obs_shape) observations, or one observation
        :param action: (B, \\*act_shape) actions, or one action
        :param reduce: average the ensemble members (B,) rather than return them all (k, B)
        :return: float32 rewards
        """
        obs = np.asarray(obs)
        action = np.asarray(action)
        single = obs.shape == self.observation_space.shape
        if single:
            obs, action = obs[None], action[None]
        if obs.shape[1:] != self.observation_space.shape:
            raise ValueError(f"obs must have shape (B, *{self.observation_space.shape}), got {obs.shape}")
        if obs.shape[0] != action.shape[0]:
            raise ValueError(f"obs and action hold different batch sizes: {obs.shape[0]} and {action.shape[0]}")
        self.net.eval()
        obs_t = th.as_tensor(obs, device=self.device)
        if isinstance(self.action_space, spaces.Discrete):
            action = action.astype(np.int64)
        act_t = th.as_tensor(scale_action(self.action_space, action), device=self.device)
        r = self.reward(obs_t, act_t, reduce=reduce).cpu().numpy().astype(np.float32)
        return r[..., 0] if single else r

    # ------------------------------------------------------------------ fitting
    def fit(
        self,
        data: PreferenceDataset | str | os.PathLike,
        steps: int,
        val_fraction: float = 0.1,
        log_interval: int = 1000,
        logger: Any = None,
        progress_bar: bool = False,
        verbose: int = 0,
    ) -> dict[str, float]:
        """Train for ``steps`` batches on a dataset; return the last metrics (train and validation).

        :param data: the :class:`PreferenceDataset` or its path
        :param steps: gradient steps
        :param val_fraction: fraction of segments held out for ``val/reward_accuracy`` (0: no validation)
        :param log_interval: record (and, with ``logger``, dump) metrics every this many steps
        :param logger: an SB3 ``Logger`` to record ``train/reward_*`` and ``val/reward_*`` to (None: none)
        :param progress_bar: show a tqdm progress bar
        :param verbose: 1 prints the metrics at each log interval
        :return: ``train/reward_loss``, ``train/reward_accuracy`` (mean of the last interval) and ``val/*``
        """
        if steps < 0:
            raise ValueError(f"steps must be >= 0, got {steps}")
        if not 0.0 <= val_fraction < 1.0:
            raise ValueError(f"val_fraction must lie in [0, 1), got {val_fraction}")
        data = resolve(data)
        data.check_spaces(self.observation_space, self.action_space)
        sampler, val_sampler = make_samplers(
            data, self.batch_size, val_fraction, self.mode, self.segment_length, self.action_space, self.device, self.seed
        )
        iterator: Any = range(steps)
        if progress_bar:
            from tqdm.auto import tqdm

            iterator = tqdm(iterator, desc="reward model", total=steps)
        window: dict[str, list[float]] = {}
        metrics: dict[str, float] = {}
        for step in iterator:
            for key, value in self.train_step(sampler.sample()).items():
                window.setdefault(key, []).append(value)
            if (step + 1) % max(log_interval, 1) == 0 or step + 1 == steps:
                metrics = {f"train/{k}": nanmean(v) for k, v in window.items()}
                window = {}
                if val_sampler is not None:
                    metrics.update({f"val/{k}": v for k, v in self.accuracy(val_sampler).items()})
                if logger is not None:
                    for key, value in metrics.items():
                        logger.record(key, value)
                    logger.record("train/reward_updates", self.n_updates)
                    logger.dump(step=self.n_updates)
                if verbose:
                    print(f"reward model step {self.n_updates}: " + ", ".join(f"{k}={v:.4f}" for k, v in metrics.items()))
        if steps == 0 and val_sampler is not None:
            metrics.update({f"val/{k}": v for k, v in self.accuracy(val_sampler).items()})
        return metrics

    @th.no_grad()
    def reward_statistics(self, data: PreferenceDataset, chunk: int = 65536) -> tuple[float, float]:
        """Mean and standard deviation of the predicted reward over the dataset's real steps."""
        obs = data.obs.reshape(-1, *data.obs_shape)
        act = data.action.reshape(-1, *data.action_shape)
        if data.mask is not None:
            keep = data.mask.reshape(-1)
            obs, act = obs[keep], act[keep]
        r = np.concatenate([self.predict(obs[i : i + chunk], act[i : i + chunk]) for i in range(0, len(obs), chunk)])
        return float(r.mean()), float(r.std())

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> str:
        """Write ``config.json`` and the weights (``state_dict.pth``, ``optimizer.pth``) into one zip, atomically.

        No pickle: :meth:`load` reads the weights with ``torch.load(weights_only=True)``.

        :param path: destination (``.zip`` is appended when it has no suffix)
        :return: the path written
        """
        final = str(path)
        if not os.path.splitext(final)[1]:
            final += ".zip"
        config = {"format_version": FILE_FORMAT_VERSION, "class": type(self).__name__, **self.config()}
        config["n_updates"] = self.n_updates

        def _tensor_bytes(obj: Any) -> bytes:
            buf = io.BytesIO()
            th.save(obj, buf)
            return buf.getvalue()

        def _write(tmp: str) -> None:
            with zipfile.ZipFile(tmp, "w") as zf:
                zf.writestr("config.json", json.dumps(config, indent=2))
                zf.writestr("state_dict.pth", _tensor_bytes(self.net.state_dict()))
                zf.writestr("optimizer.pth", _tensor_bytes(self.optimizer.state_dict()))

        return str(atomic_write(final, _write, suffix=".zip"))

    @classmethod
    def load(cls, path: str | os.PathLike, device: th.device | str = "auto") -> PreferenceRewardModel:
        """Load a model written by :meth:`save` (weights read with ``weights_only=True``).

        :param path: the zip file
        :param device: device of the loaded networks
        """
        source = str(path)
        if not os.path.isfile(source) and os.path.isfile(source + ".zip"):
            source += ".zip"
        if not os.path.isfile(source):
            raise FileNotFoundError(f"{source}: no such reward-model file")
        if not zipfile.is_zipfile(source):
            raise ValueError(f"{source}: not a reward-model file (not a zip archive)")
        from sb3_cpl.data.dataset import check_inflated_size
        from sb3_cpl.io.safe_load import check_layer_sizes

        with zipfile.ZipFile(source) as zf:
            names = set(zf.namelist())
            for required in ("config.json", "state_dict.pth"):
                if required not in names:
                    raise ValueError(f"{source}: not a reward-model file ('{required}' is missing)")
            check_inflated_size(source, zf, ValueError)
            try:
                config = json.loads(zf.read("config.json"))
                state = th.load(io.BytesIO(zf.read("state_dict.pth")), map_location="cpu", weights_only=True)
                optim = None
                if "optimizer.pth" in names:
                    optim = th.load(io.BytesIO(zf.read("optimizer.pth")), map_location="cpu", weights_only=True)
            except (json.JSONDecodeError, UnicodeDecodeError, RecursionError, RuntimeError, pickle.UnpicklingError) as e:
                raise ValueError(f"{source}: not a readable reward-model file ({type(e).__name__}: {e})") from e
        if not isinstance(config, dict):
            raise ValueError(f"{source}: config.json is not a JSON object")
        version = config.pop("format_version", None)
        if version != FILE_FORMAT_VERSION:
            raise ValueError(
                f"{source}: unknown reward-model format_version {version!r} (this sb3_cpl reads {FILE_FORMAT_VERSION})"
            )
        saved_class = config.pop("class", cls.__name__)
        if saved_class != cls.__name__:
            raise ValueError(f"{source}: a {saved_class} file, not a {cls.__name__} one; load it with {saved_class}.load")
        n_updates = int(config.pop("n_updates", 0))
        for key in ("observation_space", "action_space"):
            if key not in config:
                raise ValueError(f"{source}: config.json has no '{key}'")
            config[key] = space_from_json(config[key])
        # the sizes it declares must be those of its stored weights, before the networks are built (a ValueError)
        check_layer_sizes(source, {"state_dict": state}, config=config)
        try:
            model = cls(device=device, **config)
            model.net.load_state_dict(state)
            if optim is not None:
                model.optimizer.load_state_dict(optim)
        except (TypeError, RuntimeError, ValueError) as e:
            raise ValueError(f"{source}: config.json or the weights do not fit a {cls.__name__}: {e}") from e
        model.n_updates = n_updates
        return model


def reward_model_options(
    reward_kwargs: dict[str, Any] | None,
    reward_model: PreferenceRewardModel | str | os.PathLike | None = None,
    batching: dict[str, Any] | None = None,
    model_class: type[PreferenceRewardModel] | None = None,
) -> tuple[dict[str, Any], PreferenceRewardModel | None]:
    """The ``reward_kwargs`` / ``reward_model`` arguments of P-IQL and PPO-RLHF, checked in one place.

    :param reward_kwargs: options of :class:`PreferenceRewardModel`, any of :data:`REWARD_KWARGS`: ``net_arch``
        ([256, 256]), ``n_ensemble`` (1), ``activation_fn`` (``relu``), ``learning_rate`` (3e-4), ``weight_decay``
        (0), and the batching of :meth:`PreferenceRewardModel.fit`: ``batch_size`` (64), ``mode`` (``auto``),
        ``segment_length`` (None)
    :param reward_model: a fitted model (or its file) to start from: its options replace ``reward_kwargs``; the
        algorithm restores it with :meth:`PreferenceRewardModel.restore_from` (weights and optimizer state)
    :param batching: for an algorithm that draws the reward-model batches with its own ``batch_size`` / ``mode`` /
        ``segment_length`` (P-IQL): those values, which then fill these keys (given in ``reward_kwargs`` too,
        they must agree)
    :param model_class: the reward-model class (default :class:`PreferenceRewardModel`); its ``reward_kwargs_keys``
        are the known keys
    :return: the options to build the reward model with, and the fitted model (None when not given)
    :raises ValueError: an unknown key, or a batching key that disagrees with the algorithm's own
    """
    model_class = PreferenceRewardModel if model_class is None else model_class
    known = model_class.reward_kwargs_keys
    kwargs = dict(reward_kwargs or {})
    unknown = set(kwargs) - set(known)
    if unknown:
        raise ValueError(f"unknown reward_kwargs {sorted(unknown)}; known: {list(known)}")
    for key, value in (batching or {}).items():
        if key in kwargs and kwargs[key] != value:
            raise ValueError(
                f"reward_kwargs[{key!r}]={kwargs[key]!r} disagrees with {key}={value!r}: this algorithm draws the "
                f"reward-model batches with its own {key}; set that one"
            )
    fitted = None
    if reward_model is not None:
        fitted = reward_model if isinstance(reward_model, PreferenceRewardModel) else model_class.load(reward_model)
        if not isinstance(fitted, model_class):
            raise ValueError(f"reward_model: expected a {model_class.__name__}, got a {type(fitted).__name__}")
        kwargs = {k: v for k, v in fitted.config().items() if k in known}
    kwargs.update(batching or {})
    return kwargs, fitted
