"""The offline training loop shared by CPL, SFT and P-IQL: one ``learn()`` timestep = one gradient step."""

from __future__ import annotations

import copy
import math
import sys
import time
import warnings
from abc import abstractmethod
from collections import deque
from collections.abc import Iterable, Mapping
from typing import Any, ClassVar, Literal, TypedDict, TypeVar, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common import utils
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback, ProgressBarCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import polyak_update
from typing_extensions import Unpack

from sb3_cpl.common.checks import NonFiniteLossError, check_integer, check_keywords
from sb3_cpl.common.step import (
    MODES,
    CheckedSchedule,
    DeviceMetrics,
    ModeOrAuto,
    PreferenceBatch,
    PreferenceSampler,
    SegmentBatch,
    bc_backward,
    make_samplers,
    segment_log_prob,
)
from sb3_cpl.common.utils import nanmean
from sb3_cpl.data.dataset import PreferenceDataset
from sb3_cpl.data.named import PrefData, resolve
from sb3_cpl.data.spaces import spaces_from_metadata
from sb3_cpl.envs.registry import check_env_id
from sb3_cpl.io.safe_load import ModelFileMixin, signature_names

SelfOffline = TypeVar("SelfOffline", bound="OfflinePreferenceAlgorithm")
Precision = Literal["auto", "fp32", "bf16"]
PRECISIONS = ("auto", "fp32", "bf16")


def check_training_options(precision: str, chunk_size: int | None) -> None:
    """The ``precision`` and ``chunk_size`` arguments of the algorithms that train a policy, checked in one place.

    :raises ValueError: naming the argument, the accepted values and the value found
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if chunk_size is not None and chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1 or None, got {chunk_size}")


#: the torch.cpu probes of a CPU with native bf16 matmuls
BF16_CPU_PROBES = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")


def native_bf16(device: th.device) -> bool:
    """Whether ``device`` computes bf16 matmuls natively: CUDA ``torch.cuda.is_bf16_supported()``; CPU AMX tiles
    or AVX-512 bf16 (measured on a 2-core AMD EPYC with AVX-512 bf16 and no AMX: a 256x256 CPL step 2.2x faster
    than fp32, see benchmark.md). Elsewhere (an AVX2-only CPU, MPS, ...) False.

    :param device: the training device
    """
    if device.type == "cuda":
        return bool(th.cuda.is_bf16_supported())
    if device.type == "cpu":
        cpu = getattr(th, "cpu", None)
        return any(cpu is not None and getattr(cpu, probe, lambda: False)() for probe in BF16_CPU_PROBES)
    return False


def resolve_precision(precision: str, device: th.device, warn: bool = False) -> str:
    """``auto`` -> ``bf16`` where ``device`` computes bf16 matmuls natively (:func:`native_bf16`), else ``fp32``.

    An explicit ``bf16`` stays ``bf16``; with ``warn`` it warns where the device has no native bf16, since PyTorch
    then emulates it (on an AVX2-only AMD EPYC a 256x256 MLP step ran about 15x slower than fp32).

    :param precision: ``auto``, ``fp32`` or ``bf16``
    :param device: the training device
    :param warn: warn about an explicit ``bf16`` without native support
    """
    if precision == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    if precision == "bf16" and warn and not native_bf16(device):
        warnings.warn(
            f"precision='bf16' on {device.type} without native bf16 matmuls (CPU: no AMX and no AVX-512 bf16): "
            "PyTorch emulates bf16 here, which is far slower than fp32 (about 15x for an MLP step on an AVX2-only "
            "CPU); precision='auto' picks fp32 on this machine",
            stacklevel=3,
        )
    return precision


class _StepProgressBar(ProgressBarCallback):
    """SB3's progress bar advanced by one per gradient step (an offline timestep), whatever the env."""

    def _on_step(self) -> bool:
        self.pbar.update(1)
        return True


def rng_state_tensor(state: Any, name: str) -> th.Tensor:
    """A saved random stream's state (a list of bytes, or the array older files hold) as torch's ByteTensor.

    :param state: the saved state
    :param name: which stream (for the message)
    :raises ValueError: when it is not a sequence of bytes
    """
    try:
        values = np.asarray(state)
        if values.ndim != 1 or values.dtype.kind not in "iu" or values.size == 0:
            raise ValueError
        if values.min() < 0 or values.max() > 255:
            raise ValueError
    except (ValueError, TypeError):
        raise ValueError(f"the saved random stream '_rng_states[{name!r}]' is not a sequence of bytes") from None
    return th.from_numpy(values.astype(np.uint8))


class OfflineOptions(TypedDict, total=False):
    """The keyword options every offline algorithm takes, besides its own parameters:
    ``CPL("MlpPolicy", env, data, alpha=0.1, batch_size=64, seed=0)``. Each algorithm's constructor takes them as
    ``**kwargs``; one not given takes the algorithm's default (:meth:`OfflinePreferenceAlgorithm.option_defaults`:
    the ``default_options`` of the class and of its bases, e.g. IPL's ``batch_size`` 16 and P-IQL's ``precision``
    ``fp32``). A keyword that is neither raises ``TypeError`` naming it and the algorithm."""

    #: learning rate, or a schedule of the remaining progress (1 to 0)
    learning_rate: float | Schedule
    #: pairs per batch (``comparison``, ``rank``) or segments per batch (``score``)
    batch_size: int
    #: ``comparison``, ``rank`` or ``score`` (see :class:`~sb3_cpl.common.step.PreferenceSampler`); ``auto``
    #: picks ``comparison`` when the data has pairs and ``rank`` otherwise
    mode: ModeOrAuto
    #: train on random crops of this many steps (None for whole segments)
    segment_length: int | None
    #: fraction of segments held out to log ``val/*`` metrics (0 for none); they are computed with the trained weights
    #: (not the EMA average), on whole segments (not cropped to ``segment_length``), over the held-out pairs' first
    #: 4,096 (score-only data: a fixed random pairing of up to 4,096), each chunk weighted by its pairs
    val_fraction: float
    #: keyword arguments of the policy (``net_arch``, ``dropout``, ``distribution``, ...)
    policy_kwargs: dict[str, Any] | None
    #: tensorboard log folder (None for no tensorboard)
    tensorboard_log: str | None
    #: 0 silent, 1 training logs, 2 debug
    verbose: int
    #: ``cpu``, ``cuda`` or ``auto``
    device: th.device | str
    #: seed of the networks and the batch sampler
    seed: int | None
    #: ``fp32``, ``bf16`` (autocast of the policy's forward pass in training, and of the critics' where the algorithm
    #: has them; losses, targets and optimizer states stay fp32) or ``auto``: bf16 where the hardware computes it
    #: natively (CUDA GPUs with bf16, CPUs with AMX or AVX-512 bf16), fp32 elsewhere. See :func:`resolve_precision`;
    #: ``fp32`` for exact work
    precision: Precision
    #: pairs (segments in BC steps, transitions in P-IQL's actor step) per forward/backward piece of a batch; the
    #: gradients of the pieces add up to the whole batch's (pairs stay together), so it changes speed and memory,
    #: not the math. None: the whole batch at once
    chunk_size: int | None
    #: keep an exponential moving (Polyak) average of the policy's weights,
    #: ``ema <- ema_decay * ema + (1 - ema_decay) * policy`` after every gradient step, and act with it
    #: (``predict``, hence evaluation callbacks and ``enjoy``); saved with the model. 0: off, act with the trained
    #: weights. The average over about the last ``1 / (1 - ema_decay)`` steps smooths the step-to-step swings of the
    #: policy's behaviour
    ema_decay: float
    #: build the networks at construction (``load`` builds them after reading the file)
    _init_setup_model: bool


#: the keys of :class:`OfflineOptions`
OPTION_NAMES: tuple[str, ...] = tuple(OfflineOptions.__annotations__)


class OfflinePreferenceAlgorithm(ModelFileMixin, BaseAlgorithm):
    """Base class of the algorithms that learn from a :class:`PreferenceDataset` without acting.

    The environment is used for its spaces and for evaluation (``EvalCallback``); training reads
    only the dataset. ``learn(total_timesteps)`` runs ``total_timesteps`` gradient steps and calls
    ``callback.on_step()`` after each, so SB3's callbacks work unchanged. The dataset is not saved
    with the model; ``load`` needs none, and :meth:`set_preference_data` attaches one to go on training.

    :param policy: policy class or alias (``MlpPolicy``, ``CnnPolicy``, ``MultiInputPolicy``)
    :param env: environment (or its gymnasium id) for spaces and evaluation
    :param pref_data: the dataset, a path to its ``.npz`` file, a dataset name (:func:`sb3_cpl.data.named.resolve`),
        or ``auto`` for the env's dense dataset (``<env id>:dense``, generated and cached on first use)
    :param kwargs: the options every offline algorithm takes (:class:`OfflineOptions`); those not given take the
        class's :meth:`option_defaults`. A keyword that is none of them raises ``TypeError`` naming it
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {}
    policy: Any

    #: the defaults of the options (:class:`OfflineOptions`); a subclass lists only those it changes, over its bases'
    #: (:meth:`option_defaults`). The learning rate and batch size are the CPL paper's
    default_options: ClassVar[OfflineOptions] = OfflineOptions(
        learning_rate=1e-4,
        batch_size=96,
        mode="auto",
        segment_length=None,
        val_fraction=0.0,
        policy_kwargs=None,
        tensorboard_log=None,
        verbose=0,
        device="auto",
        seed=None,
        precision="auto",
        chunk_size=32,
        ema_decay=0.0,
        _init_setup_model=True,
    )

    @classmethod
    def option_defaults(cls) -> OfflineOptions:
        """The defaults of the options of this class: its ``default_options`` over those of its bases."""
        merged: dict[str, Any] = {}
        for klass in reversed(cls.__mro__):
            merged.update(vars(klass).get("default_options", {}))
        return cast(OfflineOptions, merged)

    @classmethod
    def resolve_options(cls, given: Mapping[str, Any]) -> OfflineOptions:
        """The options of a constructor call: those given over the class's defaults (:meth:`option_defaults`).
        A subclass calls it before its checks that read an option, or before it forwards ``**kwargs`` to a base with
        parameters of its own (so that a keyword the subclass does not take is refused, not passed on).

        :param given: the ``**kwargs`` of the constructor
        :raises TypeError: as Python's for a call, naming the algorithm and a keyword that is no option (with the
            closest of the constructor's keywords)
        """
        check_keywords(f"{cls.__name__}.__init__", given, OPTION_NAMES, cls.constructor_names())
        return cast(OfflineOptions, {**cls.option_defaults(), **given})

    @classmethod
    def constructor_names(cls) -> list[str]:
        """The keywords the constructor takes: its own parameters, then the options (:class:`OfflineOptions`)."""
        own = signature_names(cls)
        return [*own, *(name for name in OPTION_NAMES if name not in own)]

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str | None,
        pref_data: PrefData | None,
        **kwargs: Unpack[OfflineOptions],
    ) -> None:
        options = self.resolve_options(kwargs)
        learning_rate = options["learning_rate"]
        if isinstance(env, str):
            check_env_id(env)  # an unknown id: a clear error with the closest registered ids
        if not callable(learning_rate) and not (learning_rate > 0 and math.isfinite(learning_rate)):
            raise ValueError(f"learning_rate must be a finite number > 0 (or a schedule), got {learning_rate}")
        super().__init__(
            policy,
            env,
            learning_rate,
            policy_kwargs=options["policy_kwargs"],
            tensorboard_log=options["tensorboard_log"],
            verbose=options["verbose"],
            device=options["device"],
            seed=options["seed"],
            supported_action_spaces=(spaces.Box, spaces.Discrete),
        )
        batch_size, mode, val_fraction = options["batch_size"], options["mode"], options["val_fraction"]
        precision, chunk_size, ema_decay = options["precision"], options["chunk_size"], options["ema_decay"]
        if mode != "auto" and mode not in MODES:
            raise ValueError(f"mode must be 'auto' or one of {MODES}, got {mode!r}")
        if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
            raise ValueError(f"batch_size must be an integer >= 1, got {batch_size!r}")
        check_training_options(precision, chunk_size)
        if isinstance(ema_decay, bool) or not (isinstance(ema_decay, (int, float)) and 0.0 <= ema_decay < 1.0):
            raise ValueError(f"ema_decay must be a number in [0, 1) (0: off), got {ema_decay!r}")
        self.ema_decay = float(ema_decay)
        self.policy_ema: Any = None
        self.precision = precision
        self.chunk_size = chunk_size
        if not 0.0 <= val_fraction < 1.0:
            raise ValueError(f"val_fraction must lie in [0, 1), got {val_fraction}")
        self.batch_size = batch_size
        self.mode = mode
        self.segment_length = options["segment_length"]
        self.val_fraction = val_fraction
        # the one resolve of pref_data (it checks the argument before anything is loaded or generated)
        self.pref_data = None if pref_data is None else resolve(pref_data, self.env)
        if env is None and self.pref_data is not None:  # the spaces the data was recorded in (its metadata)
            source = str(self.pref_data.source or "the dataset")
            self.observation_space, self.action_space = spaces_from_metadata(self.pref_data.metadata, source)
        self.sampler: PreferenceSampler | None = None
        self.val_sampler: PreferenceSampler | None = None
        self.algorithm_name = type(self).__name__  # saved with the model; checked by load()
        if options["_init_setup_model"]:
            self._setup_model()

    # ------------------------------------------------------------------ setup
    def _setup_lr_schedule(self) -> None:
        super()._setup_lr_schedule()
        self.lr_schedule = CheckedSchedule(self.lr_schedule)

    def _setup_model(self) -> None:
        if getattr(self, "observation_space", None) is None:
            raise ValueError(
                f"{type(self).__name__} needs an env (or env id) for its observation and action spaces, "
                "or pref_data whose metadata holds them"
            )
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self.resolved_precision = resolve_precision(self.precision, self.device, warn=True)
        self.policy = self.policy_class(self.observation_space, self.action_space, self.lr_schedule, **self.policy_kwargs)
        self.policy = self.policy.to(self.device)
        self._setup_networks()
        if getattr(self, "ema_decay", 0.0) > 0:
            self.policy_ema = copy.deepcopy(self.policy)
            self.policy_ema.set_training_mode(False)
            self.policy_ema.requires_grad_(False)
        if self.pref_data is not None:  # the constructor's dataset passes resolve as it is; load(pref_data=...) a name
            self.set_preference_data(self.pref_data)

    def _setup_networks(self) -> None:
        """Hook for algorithms with networks besides ``self.policy`` (reference policy, critics)."""

    def set_preference_data(self, pref_data: PrefData) -> None:
        """Attach (or replace) the training data: checked against the env's spaces, split for validation.

        :param pref_data: the dataset, the path of its ``.npz`` file or a name (:func:`~sb3_cpl.data.named.resolve`)
        """
        self._attach_preference_data(resolve(pref_data, self.env))

    def _attach_preference_data(self, data: PreferenceDataset) -> None:
        """Attach a resolved dataset (:meth:`set_preference_data` resolves it, once). Algorithms that prepare or check
        the data further (relabel, rank, estimate) extend this method.

        :param data: the dataset
        """
        data.check_spaces(self.observation_space, self.action_space)
        if data.label is not None and len(data.label) and bool(np.all(data.label == 0.5)):
            warnings.warn(
                f"{data.source or 'dataset'}: field 'label': all {len(data.label)} labels are ties (0.5): the "
                "preferences carry no signal (the loss only pulls the two segments together) and the accuracy is "
                "undefined (NaN); label some pairs one way",
                UserWarning,
                stacklevel=2,
            )
        self.pref_data = data
        if getattr(self, "_split_seed", None) is None:  # drawn once and saved: a reload holds out the same segments
            self._split_seed = self.seed if self.seed is not None else int(np.random.SeedSequence().generate_state(1)[0])
        self.sampler, self.val_sampler = make_samplers(
            data,
            self.batch_size,
            self.val_fraction,
            self.mode,
            self.segment_length,
            self.action_space,
            self.device,
            self.seed,
            split_seed=self._split_seed,
        )
        self._restore_rng_states()

    # The random streams a resumed run needs to repeat an uninterrupted one exactly: the batch sampler's
    # generator and torch's global generator (dropout). Saved with the model (as plain lists of bytes: the file's
    # ``data`` stays JSON), restored by set_preference_data.
    def _capture_rng_states(self) -> None:
        self._rng_states: dict[str, Any] | None = {
            "torch": th.get_rng_state().tolist(),
            "sampler": None if self.sampler is None else self.sampler.generator.get_state().tolist(),
            "sampler_device": None if self.sampler is None else self.sampler.device.type,
        }

    def _restorable_rng_states(self) -> dict[str, Any] | None:
        """The saved streams when they can be restored here (saved with a sampler on this sampler's device)."""
        states = getattr(self, "_rng_states", None)
        if not states or self.sampler is None or states.get("sampler") is None:
            return None
        return states if states["sampler_device"] == self.sampler.device.type else None

    def _restore_rng_states(self) -> None:
        states = self._restorable_rng_states()
        if self.sampler is None:
            return
        if states is not None:
            self.sampler.generator.set_state(rng_state_tensor(states["sampler"], "sampler"))
            th.set_rng_state(rng_state_tensor(states["torch"], "torch"))
        self._rng_states = None  # used once: a later set_preference_data starts fresh streams

    def _excluded_save_params(self) -> list[str]:
        excluded = ["pref_data", "sampler", "val_sampler", "_metrics", "_metrics_start", "policy_ema"]
        return [*super()._excluded_save_params(), *excluded]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer", *(["policy_ema"] if self.policy_ema is not None else [])], []

    def update_ema(self) -> None:
        """One Polyak step of the averaged policy towards the trained one (no-op when ``ema_decay`` is 0)."""
        if self.policy_ema is None:
            return
        polyak_update(self.policy.parameters(), self.policy_ema.parameters(), 1.0 - self.ema_decay)
        polyak_update(self.policy.buffers(), self.policy_ema.buffers(), 1.0)  # buffers are copied, as SB3's SAC does

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """SB3's ``predict``, with the averaged policy when ``ema_decay > 0``."""
        policy = self.policy_ema if self.policy_ema is not None else self.policy
        return policy.predict(observation, state, episode_start, deterministic)

    # ------------------------------------------------------------------ training
    def segment_log_prob(self, seg: SegmentBatch | PreferenceBatch, policy: Any = None) -> th.Tensor:
        """(S, L) per-step ``log pi(a|s)`` of a batch of segments under ``policy`` (default: ``self.policy``).

        The forward pass runs under bf16 autocast when the resolved precision is ``bf16``; the result is fp32.
        """
        policy = self.policy if policy is None else policy
        return segment_log_prob(policy.log_prob, seg, self._bf16)

    @property
    def _bf16(self) -> bool:
        """Whether the policy's forward passes in training run under bf16 autocast."""
        return getattr(self, "resolved_precision", "fp32") == "bf16"

    def _autocast(self) -> th.autocast:
        """bf16 autocast on the training device when the resolved precision is ``bf16``, else a disabled one (for the
        forward passes of networks other than the policy's log-likelihood, e.g. P-IQL's and IPL's critics)."""
        return th.autocast(self.device.type, dtype=th.bfloat16, enabled=self._bf16)

    def bc_backward(self, seg: SegmentBatch) -> th.Tensor:
        """Backpropagate the BC loss of ``seg`` piece by piece (``chunk_size`` segments); return its detached value."""
        return bc_backward(self.policy.log_prob, seg, self.chunk_size, self._bf16)

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        """SB3's ``_setup_learn`` without resetting the env: offline training never steps it (and may have none)."""
        self.start_time = time.time_ns()
        if self.ep_info_buffer is None or reset_num_timesteps:
            self.ep_info_buffer = deque(maxlen=self._stats_window_size)
            self.ep_success_buffer = deque(maxlen=self._stats_window_size)
        if reset_num_timesteps:
            self.num_timesteps = 0
        else:
            total_timesteps += self.num_timesteps
        self._total_timesteps = total_timesteps
        self._num_timesteps_at_start = self.num_timesteps
        if not self._custom_logger:
            self._logger = utils.configure_logger(self.verbose, self.tensorboard_log, tb_log_name, reset_num_timesteps)
        return total_timesteps, self._init_callback(callback, progress_bar)

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        """SB3's, with a progress bar that counts gradient steps and works without an env (SB3's counts
        ``training_env.num_envs`` per step, and a loaded model may have no env)."""
        if isinstance(callback, list):
            callback = CallbackList(callback)
        if not isinstance(callback, BaseCallback):
            callback = ConvertCallback(callback)
        if progress_bar:
            callback = CallbackList([callback, _StepProgressBar()])
        try:
            callback.init_callback(self)
        except AssertionError as e:
            if self.get_env() is None:
                raise ValueError(
                    f"{type(self).__name__} has no env, and a callback needs one ({e}): pass env= to the constructor "
                    "or to load(), or call set_env()"
                ) from e
            raise
        return callback

    @property
    def device_metrics(self) -> DeviceMetrics:
        """The training metrics of the current log interval, kept on the device (:class:`~sb3_cpl.common.step.DeviceMetrics`).

        ``train_step`` applies its updates with ``self.device_metrics.update(optimizer, losses)`` (no update when a
        loss is not finite, decided on the device) and records its metrics with ``self.device_metrics.record``.
        """
        metrics = getattr(self, "_metrics", None)
        if metrics is None or metrics.device != self.device:
            metrics = self._metrics = DeviceMetrics(self.device)
            self._metrics_start = self.num_timesteps
        return metrics

    def _flush_metrics(self) -> None:
        """Move the interval's means into the logger (merged with any pending ``record_mean`` of the same key) and
        report the skipped steps: ``train/skipped_nonfinite`` and a ``RuntimeWarning``, or
        :class:`~sb3_cpl.common.checks.NonFiniteLossError` when every step of the interval was skipped (training
        cannot go on: the weights or the data give non-finite losses at each step)."""
        metrics = getattr(self, "_metrics", None)
        if metrics is None or metrics.empty:
            return
        start = getattr(self, "_metrics_start", self.num_timesteps - metrics.steps)
        out = metrics.flush()
        self._metrics_start = self.num_timesteps
        log = self.logger
        for key, mean in out.means.items():
            n_old, n_new = log.name_to_count.get(key, 0), out.counts[key]
            old = log.name_to_value.get(key, 0.0) if n_old else 0.0
            log.name_to_value[key] = (old * n_old + mean * n_new) / (n_old + n_new)
            log.name_to_count[key] = n_old + n_new
            # every writer pairs the values with their exclusions key by key (SB3 zips the two, strictly)
            log.name_to_excluded.setdefault(key, log.to_tuple(None))
        if not out.skipped:
            return
        key = "train/skipped_nonfinite"
        log.name_to_value[key] = log.name_to_value.get(key, 0) + out.skipped
        log.name_to_excluded.setdefault(key, log.to_tuple(None))
        first, last = start + out.first_skipped, start + out.steps
        bad = ", ".join(f"{k} = {v}" for k, v in out.bad_values.items())
        name = type(self).__name__
        if out.skipped >= out.steps:
            raise NonFiniteLossError(
                f"{name}: training stopped at gradient step {first}: {bad} is not finite (no update was made with it), "
                f"and every step up to {last} had a non-finite loss too (skipped: the weights are those before step "
                f"{first}). Usual causes: a learning rate too high, a too large alpha / too small beta, or extreme "
                "values in the data"
            )
        warnings.warn(
            f"{name}: {out.skipped} of the {out.steps} gradient steps {start + 1}-{last} were skipped (no update): a "
            f"loss was not finite, first at step {first}: {bad}",
            RuntimeWarning,
            stacklevel=2,
        )

    @abstractmethod
    def train_step(self) -> None:
        """One gradient step: updates through ``self.device_metrics.update``, metrics with ``.record``."""

    def _check_phases(self, total_timesteps: int) -> None:
        """Hook called by :meth:`learn` before the first step with the step the run ends at: set up the phases
        of the run and warn (``UserWarning``, naming the numbers) when one cannot fit in it."""

    def validation_metrics(self) -> dict[str, float]:
        """Metrics on the validation split (empty without one). Called at each log dump, without gradients."""
        return {}

    def learn(
        self: SelfOffline,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int | None = 1000,
        tb_log_name: str = "run",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfOffline:
        """Run ``total_timesteps`` gradient steps.

        :param total_timesteps: number of gradient steps
        :param callback: SB3 callback(s), called after every step
        :param log_interval: dump the logs every this many steps
        :param tb_log_name: name of the tensorboard run
        :param reset_num_timesteps: start counting steps (and schedules) from 0
        :param progress_bar: show a progress bar (tqdm + rich)
        """
        check_integer("total_timesteps", total_timesteps, 0)
        if self.sampler is None:
            raise ValueError(
                f"{type(self).__name__} has no preference data: pass pref_data=... or call set_preference_data() "
                "(a loaded model does not carry its dataset)"
            )
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        self._check_phases(total_timesteps)
        self._flush_metrics()  # steps made outside learn() (direct train_step calls) start their own interval
        self._metrics_start = self.num_timesteps  # after a reset too: step numbers in messages count from here
        metrics = self.device_metrics
        callback.on_training_start(locals(), globals())
        while self.num_timesteps < total_timesteps:
            self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
            self.policy.set_training_mode(True)
            metrics.start_step()
            self.train_step()
            self.update_ema()
            self.num_timesteps += 1
            self._n_updates += 1
            callback.update_locals(locals())
            if not callback.on_step():
                break
            if log_interval is not None and log_interval > 0 and self.num_timesteps % log_interval == 0:
                self.dump_logs()
        self._flush_metrics()  # the last steps' means wait in the logger for the next dump, as record_mean's do
        callback.on_training_end()
        return self

    def dump_logs(self) -> None:
        """Write the averaged training metrics, the validation metrics and timing to the logger."""
        self._flush_metrics()
        time_elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        steps = self.num_timesteps - self._num_timesteps_at_start
        if self.val_sampler is not None:
            was_training = self.policy.training
            self.policy.set_training_mode(False)
            with th.no_grad():
                for key, value in self.validation_metrics().items():
                    self.logger.record(key, value)
            self.policy.set_training_mode(was_training)
        self.logger.record("time/steps_per_second", int(steps / time_elapsed))
        self.logger.record("time/time_elapsed", int(time_elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.dump(step=self.num_timesteps)

    def _mean_over(self, batches: Iterable[dict[str, Any] | tuple[dict[str, Any], float]]) -> dict[str, float]:
        """Average per-batch metric dicts (NaNs skipped), each batch weighted by the weight it comes with (its number
        of pairs or segments: the last chunk of an evaluation is smaller), else equally."""
        acc: dict[str, tuple[list[float], list[float]]] = {}
        for item in batches:
            metrics, weight = item if isinstance(item, tuple) else (item, 1.0)
            for key, value in metrics.items():
                values, weights = acc.setdefault(key, ([], []))
                values.append(float(value.detach()) if isinstance(value, th.Tensor) else float(value))
                weights.append(float(weight))
        return {key: nanmean(values, weights) for key, (values, weights) in acc.items()}

    # ------------------------------------------------------------------ persistence
    def _before_save(self) -> None:
        """The optimizer state, step counter, training phase and random streams are saved too, so that
        ``load`` + ``set_preference_data`` + ``learn(rest, reset_num_timesteps=False)`` repeats the
        uninterrupted run exactly (on the same device)."""
        self._capture_rng_states()
