"""Load a saved model without unpickling anything: what every algorithm's ``load`` does unless ``trust_pickle=True``.

An SB3 ``.zip`` holds

- ``data``: JSON of the algorithm's attributes. Plain values (numbers, strings, lists, dicts of them) are stored
  as JSON; every other value is ``{":type:": ..., ":serialized:": <base64 cloudpickle>, <its first-level
  attributes as JSON or str>}``. SB3's ``load`` calls ``cloudpickle.loads`` on each ``:serialized:`` entry, and
  unpickling can run arbitrary code. For our algorithms those entries are ``policy_class``,
  ``observation_space``, ``action_space``, ``lr_schedule``, ``learning_rate`` when it is a schedule,
  ``policy_kwargs`` when it holds a class (e.g. ``activation_fn``), the episode-info deques and the saved random
  streams (``_rng_states``);
- ``pytorch_variables.pth`` and one ``<name>.pth`` per state dict (``policy``, ``policy.optimizer``, ...),
  which SB3 already reads with ``torch.load(weights_only=True)``.

:meth:`ModelFileMixin.load_safe` parses ``data`` as JSON and never decodes a ``:serialized:`` entry: the spaces come from the
env you pass (checked against the types, shapes, dtypes and bounds the file records in plain JSON), the policy
class is recognised among the algorithm's ``policy_aliases`` from the plain description SB3 stores next to the
pickle, the learning rate is the saved float (a schedule is replaced by the optimizer's last learning rate,
with a warning, unless you pass one), other constant schedules (PPO-RLHF's ``clip_range``) are read from the
plain ``ConstantSchedule(val=...)`` SB3 writes beside them, classes inside ``policy_kwargs`` are resolved by name
only when they are ``torch`` / ``stable_baselines3`` / ``sb3_cpl`` classes of the expected kind, and the weights are
loaded with ``torch.load(weights_only=True)``. Predictions are identical to those of ``load``. What is lost: the saved
random streams, so continued training is not bit-identical to an uninterrupted run (use ``load`` on files you
trust for exact resumption).
"""

from __future__ import annotations

import importlib
import inspect
import io
import json
import os
import pathlib
import pickle  # only for its exception class: nothing is unpickled here
import re
import warnings
import zipfile
from collections.abc import Iterable
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import recursive_setattr
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.utils import get_device

from sb3_cpl.io.save_util import (
    atomic_save,
    check_model_archive,
    check_saved_by,
    existing_zip,
    saved_by_mismatch,
)

SelfAlgo = TypeVar("SelfAlgo")
SelfModel = TypeVar("SelfModel", bound="ModelFileMixin")

#: ``data`` entries that are rebuilt (or not needed) rather than read: never decoded
_REBUILT = ("policy_class", "observation_space", "action_space", "lr_schedule", "learning_rate", "policy_kwargs")
_DROPPED = ("ep_info_buffer", "ep_success_buffer", "env", "_last_obs", "_last_original_obs")
#: restored when stored as plain JSON (files written since), skipped when pickled (older files)
_DROPPED_IF_PICKLED = ("_rng_states",)
#: on-policy rollout state (PPO-RLHF): rebuilt by SB3's ``_setup_model`` (the buffer class from the spaces) and ``learn``
_DROPPED_ON_POLICY = ("rollout_buffer_class", "_last_episode_starts")
#: classes ``policy_kwargs`` may name, and the modules they may come from
_CLASS_KWARGS: dict[str, type] = {
    "activation_fn": th.nn.Module,
    "features_extractor_class": BaseFeaturesExtractor,
    "optimizer_class": th.optim.Optimizer,
}
_TRUSTED_MODULES = ("torch.", "stable_baselines3.", "sb3_cpl.")
_CLASS_STR = re.compile(r"^<class '([A-Za-z_][\w.]*)'>$")
_CONSTANT_SCHEDULE = re.compile(r"^ConstantSchedule\(val=([-+0-9.eE]+|inf|nan)\)$")


class UnsafeModelError(ValueError):
    """A saved model cannot be loaded without unpickling, or does not fit the given env; the message says why."""


def _is_serialized(value: Any) -> bool:
    return isinstance(value, dict) and ":serialized:" in value


def _read_zip(
    path: pathlib.Path | str, device: th.device, source: Any = None
) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any] | None]:
    """``data`` as plain JSON, the state dicts and the PyTorch variables, each ``.pth`` with ``weights_only=True``.

    :param path: the file's name (for the messages)
    :param device: where the tensors go
    :param source: a file object to read instead of opening ``path``
    """
    name = "(directory)"
    try:
        with zipfile.ZipFile(source if source is not None else path) as archive:
            check_model_archive(path, archive, UnsafeModelError)
            names = archive.namelist()
            if "data" not in names:
                raise UnsafeModelError(f"{path}: not an SB3 model file (no 'data' member)")
            name = "data"
            data = json.loads(archive.read("data").decode())
            params: dict[str, Any] = {}
            variables = None
            for name in names:
                if os.path.splitext(name)[1] != ".pth":
                    continue
                with archive.open(name) as f:
                    obj = th.load(io.BytesIO(f.read()), map_location=device, weights_only=True)
                check_finite(path, name, obj)
                if name in ("pytorch_variables.pth", "tensors.pth"):
                    variables = obj
                else:
                    params[os.path.splitext(name)[0]] = obj
    except UnsafeModelError:
        raise
    except zipfile.BadZipFile as e:
        raise UnsafeModelError(f"{path}: not an SB3 model file, or a damaged one (member {name!r}: {e})") from e
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise UnsafeModelError(f"{path}: not an SB3 model file: member 'data' is not valid JSON ({e})") from e
    except RecursionError as e:  # before RuntimeError, its base class
        raise UnsafeModelError(f"{path}: 'data' is nested too deeply to be a model's parameters") from e
    except (RuntimeError, pickle.UnpicklingError) as e:  # weights_only refuses anything but tensors and plain containers
        raise UnsafeModelError(f"{path}: member '{name}' holds more than tensors and plain values: refused ({e})") from e
    except ValueError as e:  # e.g. a 5000-digit integer in 'data'
        raise UnsafeModelError(f"{path}: member '{name}' cannot be read: {e}") from e
    if not isinstance(data, dict):
        raise UnsafeModelError(f"{path}: 'data' is not a JSON object")
    return data, params, variables


def check_finite(path: Any, member: str, obj: Any, where: str = "") -> None:
    """Every floating-point tensor inside ``obj`` (nested dicts and lists) must be finite.

    :param path: the file (for the message)
    :param member: the zip member the tensors come from
    :param obj: a state dict, or anything holding tensors
    :param where: the key path so far
    :raises UnsafeModelError: naming the file, the member and the tensor
    """
    if isinstance(obj, th.Tensor):
        if obj.is_floating_point() and not bool(th.isfinite(obj).all()):
            n_bad = int((~th.isfinite(obj)).sum())
            raise UnsafeModelError(
                f"{path}: member '{member}', tensor '{where or '(root)'}' holds {n_bad} non-finite value(s) (NaN or "
                "inf): weights must be finite"
            )
    elif isinstance(obj, dict):
        for key, value in obj.items():
            check_finite(path, member, value, f"{where}.{key}" if where else str(key))
    elif isinstance(obj, (list, tuple)):
        for i, value in enumerate(obj):
            check_finite(path, member, value, f"{where}[{i}]")


def _parse_array(text: Any) -> np.ndarray | None:
    """The numbers of a numpy ``str(array)`` (None when abbreviated with ``...`` or not numbers)."""
    if not isinstance(text, str) or "..." in text:
        return None
    try:
        return np.array([float(x) for x in text.replace("[", " ").replace("]", " ").split()])
    except ValueError:
        return None


def _check_space(path: pathlib.Path, key: str, saved: Any, space: spaces.Space) -> None:
    """Compare the env's space with the plain description SB3 stores next to the pickled one."""
    if not _is_serialized(saved):
        raise UnsafeModelError(f"{path}: field '{key}' is missing from the file")
    found = f"the env's {key} is {space}"
    saved_type = saved.get(":type:", "")
    if f".{type(space).__name__}'" not in saved_type:
        raise UnsafeModelError(f"{path}: field '{key}': the model was trained on {saved_type}, {found}")
    if "_shape" in saved and tuple(saved["_shape"] or ()) != tuple(space.shape or ()):
        raise UnsafeModelError(f"{path}: field '{key}': the model expects shape {tuple(saved['_shape'])}, {found}")
    if "dtype" in saved and space.dtype is not None and str(saved["dtype"]) != str(space.dtype):
        raise UnsafeModelError(f"{path}: field '{key}': the model expects dtype {saved['dtype']}, {found}")
    if isinstance(space, spaces.Box):
        for bound in ("low", "high"):
            values = _parse_array(saved.get(bound))
            expected = getattr(space, bound).reshape(-1).astype(np.float64)
            same = values is None or values.size != expected.size or np.allclose(values, expected, 1e-5, 1e-6, True)
            if not same:
                raise UnsafeModelError(f"{path}: field '{key}': the model's {bound} bound is {saved[bound]}, {found}")
    if isinstance(space, spaces.Discrete):
        for attr in ("n", "start"):
            if attr in saved and str(saved[attr]) != str(getattr(space, attr)):
                raise UnsafeModelError(f"{path}: field '{key}': the model has {attr}={saved[attr]}, {found}")


_NUMBER = re.compile(r"^[-+]?(?:\d+\.?(\d*)|\.(\d+))(?:e[-+]?\d+)?$|^[-+]?inf$|^nan$")


def _exact_numbers(text: Any, size: int) -> np.ndarray | None:
    """The ``size`` numbers of a numpy ``str(array)`` when they are exact (None otherwise).

    numpy prints at most 8 fractional digits, so a number printed with 8 may have been rounded: not exact. An array
    abbreviated with ``...`` is taken only when every number shown is the same (an image space's 0 and 255).
    """
    if not isinstance(text, str):
        return None
    tokens = text.replace("[", " ").replace("]", " ").split()
    abbreviated = "..." in tokens
    tokens = [t for t in tokens if t != "..."]
    values = []
    for token in tokens:
        match = _NUMBER.match(token.lower())
        if match is None or len(match.group(1) or match.group(2) or "") >= 8:
            return None
        values.append(float(token))
    if abbreviated:
        return np.full(size, values[0]) if values and len(set(values)) == 1 else None
    return np.array(values) if len(values) == size else None


def _int_field(saved: dict[str, Any], key: str) -> int | None:
    try:
        return int(str(saved[key]))
    except (KeyError, ValueError):
        return None


def space_from_file(path: Any, key: str, saved: Any) -> spaces.Space:
    """A Box / Discrete / MultiDiscrete / MultiBinary space rebuilt from the plain description SB3 stores beside the
    pickled one (nothing is unpickled).

    :param path: the file (for the message)
    :param key: ``observation_space`` or ``action_space``
    :param saved: the ``data`` entry
    :raises UnsafeModelError: when the description does not give the space exactly (pass the env instead)
    """
    if not _is_serialized(saved):
        raise UnsafeModelError(f"{path}: field '{key}' is missing from the file")
    kind = str(saved.get(":type:", ""))
    unclear = UnsafeModelError(
        f"{path}: field '{key}' ({kind}) exists exactly only pickled: pass env=... (the environment it was trained "
        "for), or trust_pickle=True to unpickle it (only for a file you trust)"
    )
    try:
        shape = tuple(int(d) for d in saved.get("_shape") or ())
        dtype = np.dtype(str(saved.get("dtype")))
    except (TypeError, ValueError):
        raise unclear from None
    if any(d < 0 for d in shape) or int(np.prod(shape, dtype=np.float64)) > 2**31:
        raise UnsafeModelError(f"{path}: field '{key}' declares the shape {shape}: not a space a model can have")
    if kind == "<class 'gymnasium.spaces.box.Box'>":
        size = int(np.prod(shape))
        low, high = _exact_numbers(saved.get("low"), size), _exact_numbers(saved.get("high"), size)
        if low is None or high is None:
            raise unclear
        return spaces.Box(low.reshape(shape).astype(dtype), high.reshape(shape).astype(dtype), shape, dtype)
    if kind == "<class 'gymnasium.spaces.discrete.Discrete'>":
        n, start = _int_field(saved, "n"), _int_field(saved, "start")
        if n is None or n < 1:
            raise unclear
        return spaces.Discrete(n, start=start or 0)
    if kind == "<class 'gymnasium.spaces.multi_discrete.MultiDiscrete'>":
        nvec = _exact_numbers(saved.get("nvec"), int(np.prod(shape)))
        starts = _exact_numbers(saved.get("start", str(np.zeros(shape, int))), int(np.prod(shape)))
        if nvec is None or starts is None or (nvec < 1).any():
            raise unclear
        return spaces.MultiDiscrete(nvec.reshape(shape).astype(dtype), dtype=dtype, start=starts.reshape(shape).astype(dtype))
    if kind == "<class 'gymnasium.spaces.multi_binary.MultiBinary'>":
        return spaces.MultiBinary(list(shape) if len(shape) != 1 else shape[0])
    raise unclear


def _class_description(klass: type) -> dict[str, Any]:
    """What SB3's ``data_to_json`` writes beside a pickled class: its ``__dict__`` as JSON or ``str``."""
    out: dict[str, Any] = {}
    for name, value in vars(klass).items():
        try:
            json.dumps(value)
            out[name] = value
        except TypeError:
            out[name] = str(value)
    return out


def _same_description(saved: dict[str, Any], klass: type) -> bool:
    mine = _class_description(klass)
    for key in ("__module__", "__doc__", "__init__"):
        a, b = saved.get(key), mine.get(key)
        if key == "__init__" and isinstance(a, str) and isinstance(b, str):
            a, b = a.split(" at 0x")[0], b.split(" at 0x")[0]  # "<function X.__init__ at 0x...>"
        if a != b:
            return False
    return True


def _policy_class(path: pathlib.Path, algo: Any, saved: Any, policy: str | type[BasePolicy] | None) -> type[BasePolicy]:
    aliases: dict[str, type[BasePolicy]] = dict(algo.policy_aliases)
    if policy is not None:
        if isinstance(policy, str):
            if policy not in aliases:
                raise UnsafeModelError(f"policy {policy!r} is not one of {algo.__name__}'s: {', '.join(aliases)}")
            return aliases[policy]
        return policy
    if _is_serialized(saved):
        for klass in aliases.values():
            if _same_description(saved, klass):
                return klass
    raise UnsafeModelError(
        f"{path}: field 'policy_class': not one of {algo.__name__}'s policies ({', '.join(aliases)}) as far as "
        "the file's plain description shows; pass policy=... (the class it was trained with)"
    )


def _resolve_class(path: pathlib.Path, key: str, text: Any, base: type) -> type:
    """A class named ``"<class 'module.Name'>"``, when it is a ``base`` from a trusted package (imported, not unpickled)."""
    match = _CLASS_STR.match(text) if isinstance(text, str) else None
    if match is None:
        raise UnsafeModelError(f"{path}: policy_kwargs['{key}'] = {text!r} is not a class name")
    module_name, _, name = match.group(1).rpartition(".")
    if not module_name.startswith(_TRUSTED_MODULES) and module_name not in ("torch", "stable_baselines3", "sb3_cpl"):
        raise UnsafeModelError(
            f"{path}: policy_kwargs['{key}'] is {match.group(1)}, outside torch / stable_baselines3 / sb3_cpl: "
            "not imported; pass custom_objects={'policy_kwargs': ...}"
        )
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise UnsafeModelError(f"{path}: policy_kwargs['{key}'] = {match.group(1)}: no such module ({e})") from e
    klass = getattr(module, name, None)
    if not (isinstance(klass, type) and issubclass(klass, base)):
        raise UnsafeModelError(f"{path}: policy_kwargs['{key}'] = {match.group(1)} is not a {base.__name__}")
    return klass


def _policy_kwargs(path: pathlib.Path, saved: Any) -> dict[str, Any]:
    if saved is None:
        return {}
    if not isinstance(saved, dict):
        raise UnsafeModelError(f"{path}: field 'policy_kwargs' is not a JSON object: {saved!r}")
    kwargs: dict[str, Any] = {}
    for key, value in saved.items():
        if key in (":type:", ":serialized:"):
            continue
        if key in _CLASS_KWARGS and isinstance(value, str):
            kwargs[key] = _resolve_class(path, key, value, _CLASS_KWARGS[key])
        elif isinstance(value, str) and value.startswith("<"):
            raise UnsafeModelError(
                f"{path}: policy_kwargs['{key}'] = {value!r} exists only pickled; pass custom_objects={{'policy_kwargs': ...}}"
            )
        else:
            kwargs[key] = value
    return kwargs


def _constant_schedule(saved: dict[str, Any]) -> float | None:
    """The value of a constant SB3 schedule (``FloatSchedule(ConstantSchedule(val=x))``) from its plain description."""
    if not str(saved.get(":type:", "")).endswith(".FloatSchedule'>"):
        return None
    match = _CONSTANT_SCHEDULE.match(str(saved.get("value_schedule", "")))
    return float(match.group(1)) if match else None


#: constructor arguments that are not hyperparameters read back from a file (or cannot be passed again as saved)
_NOT_REVALIDATED = frozenset(
    (
        "self",
        "policy",
        "env",
        "pref_data",
        "policy_kwargs",
        "tensorboard_log",
        "verbose",
        "device",
        "seed",
        "_init_setup_model",
    )
)


#: values a caller may give ``load`` that the constructor would refuse (a learning rate of 0 to run a model only)
_GIVEN_UNCHECKED = frozenset(("learning_rate", "lr_schedule"))


class _SpacesOnly:
    """Just the spaces of a model, for re-running its constructor's checks without its env."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        import gymnasium as gym

        class _Env(gym.Env):
            def __init__(self) -> None:
                self.observation_space = observation_space
                self.action_space = action_space

        self.env = _Env()


def constructor_names(cls: type) -> list[str]:
    """The keywords ``cls(...)`` takes: ``cls.constructor_names()`` where the class has it (an offline algorithm: its
    parameters and the options it takes as ``**kwargs``), else the named parameters of ``cls.__init__``.

    :param cls: the algorithm class
    """
    names = getattr(cls, "constructor_names", None)
    return list(names()) if names is not None else signature_names(cls)


def signature_names(cls: type) -> list[str]:
    """The named parameters of the constructor of ``cls`` (not ``*args`` or ``**kwargs``).

    :param cls: the class
    """
    kinds = (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)
    return [n for n, p in inspect.signature(cls).parameters.items() if p.kind not in kinds]


def check_hyperparameters(model: Any, source: Any, given: Iterable[str] = ()) -> None:
    """Re-run the constructor's checks on the hyperparameters of a model read back from a file.

    A file may hold values its constructor refuses (``alpha=-5``); this calls the constructor again, without
    building anything (``_init_setup_model=False``), with each constructor argument the model has as an attribute.
    Values the caller gave to ``load`` (``kwargs``, ``custom_objects``; rl-zoo3's ``-i`` passes the yml's
    hyperparameters so) are checked too, and named as given, except schedules and other callables, which the
    constructor's checks do not read, and a given ``learning_rate`` (SB3's ``custom_objects={"learning_rate": 0.0}``
    for a model that is only run).

    :param model: the loaded model (before or after its networks are built)
    :param source: the file (for the message)
    :param given: the names of the values the caller gave instead of the file's
    :raises ValueError: the constructor's message, prefixed with the file and whether the value came from it
    """
    cls = type(model)
    given_names = set(given)
    values = {
        name: getattr(model, name)
        for name in constructor_names(cls)
        if name not in _NOT_REVALIDATED and name in vars(model) and not callable(getattr(model, name))
    }
    env = _SpacesOnly(model.observation_space, model.action_space).env
    # SB3's idiom for loading a model to run it, custom_objects={"learning_rate": 0.0}, stays allowed
    values = {k: v for k, v in values.items() if not (k in given_names and k in _GIVEN_UNCHECKED)}
    from_file = {k: v for k, v in values.items() if k not in given_names}
    checks = [(from_file, "read back from the file")]
    if len(from_file) < len(values):  # then with the caller's values too
        checks.append((values, "given to load"))
    for checked, where in checks:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                cls(policy=model.policy_class, env=env, _init_setup_model=False, **checked)
        except (ValueError, TypeError, AssertionError) as e:
            raise ValueError(f"{source}: a hyperparameter {where} is refused: {e}") from e


def _tensor_dims(obj: Any, out: set[int]) -> set[int]:
    if isinstance(obj, th.Tensor):
        out.update(int(d) for d in obj.shape)
    elif isinstance(obj, dict):
        for value in obj.values():
            _tensor_dims(value, out)
    elif isinstance(obj, (list, tuple)):
        for value in obj:
            _tensor_dims(value, out)
    return out


def _layer_sizes(value: Any, key: str, where: str, found: list[tuple[str, Any]]) -> None:
    """Every entry of the ``*net_arch*`` / ``features_dim`` arguments inside ``value`` (nested dicts and lists)."""
    # embed_dim / max_length: the Preference Transformer's token size and timestep-embedding rows (PT's reward_kwargs)
    layer_key = "net_arch" in key or key in (
        "pi", "vf", "qf", "features_dim", "embed_dim", "max_length", "attn_dim", "n_filters"
    )  # fmt: skip
    if isinstance(value, dict):
        for k, v in value.items():
            _layer_sizes(v, str(k), f"{where}[{k!r}]", found)
    elif isinstance(value, (list, tuple)) and layer_key:
        for v in value:
            _layer_sizes(v, key, where, found)
    elif layer_key and value is not None:
        found.append((where, value))


def _block_indices(obj: Any, out: set[int], prefix: str = "") -> set[int]:
    """The indices ``i`` of every stored key ``...blocks.<i>....`` (the Preference Transformer's blocks)."""
    if isinstance(obj, dict):
        for key, value in obj.items():
            name = f"{prefix}.{key}" if prefix else str(key)
            if isinstance(value, th.Tensor):
                match = re.search(r"(?:^|\.)blocks\.(\d+)\.", name)
                if match:
                    out.add(int(match.group(1)))
            else:
                _block_indices(value, out, name)
    return out


def _block_counts(value: Any, where: str) -> list[tuple[str, Any]]:
    """Every ``n_layers`` entry inside ``value`` (nested dicts), with where it sits."""
    found: list[tuple[str, Any]] = []
    if isinstance(value, dict):
        for k, v in value.items():
            if k == "n_layers":
                found.append((f"{where}[{k!r}]", v))
            elif k != "features_extractor_kwargs":  # the image encoder's n_layers counts conv layers, not blocks
                found.extend(_block_counts(v, f"{where}[{k!r}]"))
    return found


def _counts(value: Any, where: str) -> list[tuple[str, Any]]:
    """Every ``n_critics`` / ``n_ensemble`` entry inside ``value`` (nested dicts): numbers of networks."""
    found: list[tuple[str, Any]] = []
    if isinstance(value, dict):
        for k, v in value.items():
            if k in ("n_critics", "n_ensemble"):
                found.append((f"{where}[{k!r}]", v))
            else:
                found.extend(_counts(v, f"{where}[{k!r}]"))
    return found


def _n_tensors(obj: Any) -> int:
    if isinstance(obj, th.Tensor):
        return 1
    if isinstance(obj, dict):
        return sum(_n_tensors(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return sum(_n_tensors(v) for v in obj)
    return 0


def check_layer_sizes(path: Any, params: dict[str, Any], **sources: Any) -> None:
    """Every layer size a file's ``net_arch`` / ``features_dim`` declares must be a dimension of a stored tensor.

    Checked before the networks are built from the file's arguments: ``net_arch=[10**6, 10**6]`` would otherwise
    allocate terabytes before the weights are found not to fit.

    :param path: the file (for the message)
    :param params: the stored state dicts
    :param sources: the arguments that declare layers, by name (``policy_kwargs=...``, ``data=...``)
    :raises UnsafeModelError: naming the entry, the size and the sizes the stored tensors have
    """
    dims = _tensor_dims(params, set())
    blocks = _block_indices(params, set())
    n_tensors = _n_tensors(params)
    for name, value in sources.items():
        for where, count in _counts(value, name):  # each network holds at least one stored tensor
            if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= n_tensors:
                raise UnsafeModelError(
                    f"{path}: {where} holds {count!r}: a number of networks must be an integer in [1, {n_tensors}] "
                    "(the stored tensors): refused before building the networks"
                )
        for where, count in _block_counts(value, name):
            if isinstance(count, bool) or not isinstance(count, int) or count < 1:
                raise UnsafeModelError(f"{path}: {where} holds {count!r}: a number of blocks must be an integer >= 1")
            if count != len(blocks):
                raise UnsafeModelError(
                    f"{path}: {where} declares {count} transformer blocks, but the stored weights hold {len(blocks)}: "
                    "refused before building the network"
                )
        found: list[tuple[str, Any]] = []
        _layer_sizes(value, name, name, found)
        for where, size in found:
            if isinstance(size, bool) or not isinstance(size, int) or size < 1:
                raise UnsafeModelError(f"{path}: {where} holds {size!r}: layer sizes must be integers >= 1")
            stored = 2 * size + 1 if where.endswith("['attn_dim']") else size  # PT's (q, k, r) projection
            if stored not in dims:
                shown = sorted(dims)[:20]
                raise UnsafeModelError(
                    f"{path}: {where} declares a layer of size {size}, which no stored tensor has (their sizes: "
                    f"{shown}): refused before building the network"
                )


def _last_learning_rate(params: dict[str, Any]) -> float | None:
    try:
        return float(params["policy.optimizer"]["param_groups"][0]["lr"])
    except (KeyError, IndexError, TypeError):
        return None


def load_plain(
    algo_cls: type[SelfAlgo],
    path: str | os.PathLike | io.BufferedIOBase,
    env: GymEnv | str | None,
    device: th.device | str = "auto",
    custom_objects: dict[str, Any] | None = None,
    policy: str | type[BasePolicy] | None = None,
    refuse_pickles: bool = False,
    print_system_info: bool = False,
) -> SelfAlgo:
    """A model saved by ``algo_cls`` loaded without unpickling anything (:meth:`ModelFileMixin.load_safe`), with the
    spaces rebuilt from the file's plain description when ``env`` is None.

    :param algo_cls: the algorithm class the file was saved by
    :param path: the ``.zip`` file (``.zip`` may be left out), or a file object
    :param env: the environment (or its id); None: the spaces are rebuilt from the file (Box, Discrete,
        MultiDiscrete, MultiBinary described exactly in plain JSON)
    :param device: device to load the networks on
    :param custom_objects: values to use for ``data`` entries
    :param policy: the policy class or alias, when it cannot be recognised from the file
    :param refuse_pickles: refuse a pickled ``data`` entry that is not rebuilt (else it is skipped with a warning)
    :param print_system_info: print the system info the file records
    :raises UnsafeModelError: as :meth:`ModelFileMixin.load_safe`, and for an entry that exists only pickled when
        ``refuse_pickles``
    """
    file_obj = path if isinstance(path, io.BufferedIOBase) else None
    zip_path: Any = getattr(path, "name", "<file object>") if file_obj is not None else existing_zip(path)  # type: ignore[arg-type]
    dev = get_device(device)
    data, params, variables = _read_zip(zip_path, dev, file_obj)
    if print_system_info:
        with zipfile.ZipFile(file_obj if file_obj is not None else zip_path) as archive:
            if "system_info.txt" in archive.namelist():
                print(f"== Saved system info ({zip_path}) ==\n{archive.read('system_info.txt').decode(errors='replace')}")
    custom = dict(custom_objects or {})
    given = set(custom)
    other = saved_by_mismatch(data, algo_cls.__name__, getattr(algo_cls, "_legacy_key", None))
    if other is not None:
        raise UnsafeModelError(f"{zip_path}: saved by {other}, not by {algo_cls.__name__}")
    file_spaces = {}
    if env is None:
        for key in ("observation_space", "action_space"):
            file_spaces[key] = custom.pop(key, None) or space_from_file(zip_path, key, data.get(key))

    policy_class = _policy_class(zip_path, algo_cls, custom.pop("policy_class", data.get("policy_class")), policy)
    model: Any = algo_cls(policy=policy_class, env=env, device=device, _init_setup_model=False)  # type: ignore[call-arg]
    if env is None:
        model.__dict__.update(file_spaces)
    for key in ("observation_space", "action_space"):
        _check_space(zip_path, key, data.get(key), getattr(model, key))

    policy_kwargs = custom.pop("policy_kwargs", None)
    if policy_kwargs is None:
        policy_kwargs = _policy_kwargs(zip_path, data.get("policy_kwargs"))
    policy_kwargs = {k: v for k, v in policy_kwargs.items() if k != "device"}

    learning_rate = custom.pop("learning_rate", data.get("learning_rate"))
    if _is_serialized(learning_rate):
        learning_rate = _last_learning_rate(params)
        warnings.warn(
            f"{zip_path}: the learning-rate schedule exists only pickled; using the last learning rate "
            f"{learning_rate} as a constant (pass custom_objects={{'learning_rate': schedule}} to keep the schedule)",
            UserWarning,
            stacklevel=2,
        )
        if learning_rate is None:
            raise UnsafeModelError(f"{zip_path}: field 'learning_rate' exists only pickled; pass custom_objects=...")

    skipped = []
    plain: dict[str, Any] = {}
    for key, value in data.items():
        if key in _REBUILT or key in _DROPPED or key in _DROPPED_ON_POLICY or key in custom:
            continue
        if key in _DROPPED_IF_PICKLED and _is_serialized(value):
            continue
        if _is_serialized(value):
            constant = _constant_schedule(value)
            if constant is None:
                skipped.append(key)
                continue
            value = constant  # e.g. PPO's clip_range: the constant it was built from (SB3 rebuilds the schedule)
        plain[key] = value
    if skipped and refuse_pickles:
        raise UnsafeModelError(
            f"{zip_path}: member 'data', field(s) {', '.join(repr(k) for k in sorted(skipped))} hold a pickle, which "
            "loading would unpickle (running code from the file): refused; pass trust_pickle=True (--trust-files) "
            "only for a file you trust"
        )
    if skipped:
        warnings.warn(
            f"{zip_path}: not restored (they exist only pickled): {', '.join(sorted(skipped))}", UserWarning, stacklevel=2
        )

    env_obj = model.env
    model.__dict__.update(plain)
    model.__dict__.update(custom)
    model.policy_kwargs = policy_kwargs
    model.learning_rate = learning_rate
    model.env = env_obj
    if env_obj is not None:
        model.n_envs = env_obj.num_envs
    else:
        model.n_envs = int(plain.get("n_envs", 1))
    model._last_obs = None
    check_layer_sizes(
        zip_path,
        params,
        policy_kwargs=policy_kwargs,
        data={k: plain[k] for k in ("n_critics", "n_ensemble") if k in plain},  # numbers of networks of the algorithm
        **{k: v for k, v in plain.items() if isinstance(v, dict) or "net_arch" in k},
    )
    check_hyperparameters(model, zip_path, given=given)
    model._setup_model()
    try:
        model.set_parameters(params, exact_match=True, device=dev)
    except (RuntimeError, ValueError) as e:
        raise UnsafeModelError(f"{zip_path}: the saved weights do not fit the rebuilt {algo_cls.__name__}: {e}") from e
    for name, value in (variables or {}).items():
        if value is not None:
            recursive_setattr(model, f"{name}.data", value.data)
    return model


class ModelFileMixin:
    """``load`` (checked), ``load_safe`` and atomic ``save`` for an SB3 algorithm of this package (put it first
    among the bases, before SB3's class). The algorithm records ``self.algorithm_name = type(self).__name__``.
    """

    #: a ``data`` key only this algorithm saves, accepted in place of ``algorithm_name`` (older files)
    _legacy_key: ClassVar[str | None] = None

    @classmethod
    def load(
        cls: type[SelfModel],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        trust_pickle: bool = False,
        **kwargs: Any,
    ) -> SelfModel:
        """Load a saved model; nothing in the file is unpickled unless ``trust_pickle=True``.

        By default the file is read as :meth:`load_safe` reads it (``data`` as plain JSON, the weights with
        ``weights_only=True``); without ``env`` the spaces are rebuilt from their plain description in the file.
        A file whose content exists only pickled (a pickled entry in ``data`` other than those rebuilt, a policy
        class or ``policy_kwargs`` class outside torch / SB3 / sb3_cpl, spaces not described exactly) is refused
        with an error naming the file and the entry. ``trust_pickle=True`` is SB3's ``load`` (cloudpickle: it runs
        code from the file, so only for a file you trust), after checking that this algorithm saved it.

        :param path: the ``.zip`` file (``.zip`` may be left out) or a file object
        :param env: environment for evaluation or further training (optional)
        :param device: device to load the networks on
        :param custom_objects: objects to use instead of the file's entries (see SB3)
        :param print_system_info: print the saved system info
        :param force_reset: as in SB3
        :param trust_pickle: unpickle the file's pickled entries (SB3's ``load``): runs code from the file
        :param kwargs: attributes to change on load
        """
        if not trust_pickle:
            try:
                return load_plain(
                    cls,
                    path,  # type: ignore[arg-type]
                    env,
                    device=device,
                    custom_objects={**(custom_objects or {}), **kwargs},
                    refuse_pickles=True,
                    print_system_info=print_system_info,
                )
            except UnsafeModelError as e:
                if "trust_pickle" in str(e) or not any(w in str(e) for w in ("pickle", "policy=", "custom_objects=")):
                    raise
                raise UnsafeModelError(f"{e}; or pass trust_pickle=True to unpickle it (only for a file you trust)") from e
        source: Any = path
        if not isinstance(path, io.BufferedIOBase):
            source = check_saved_by(path, cls.__name__, cls._legacy_key)
        model = super().load(source, env, device, custom_objects, print_system_info, force_reset, **kwargs)  # type: ignore[misc]
        for name, module in model.get_parameters().items():
            check_finite(source, f"{name}.pth", module)
        check_hyperparameters(model, source, given={*(custom_objects or {}), *kwargs})
        return model

    @classmethod
    def load_safe(
        cls: type[SelfModel],
        path: str | os.PathLike,
        env: GymEnv | str,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        policy: str | type[BasePolicy] | None = None,
    ) -> SelfModel:
        """Load a saved model without unpickling anything (for files you do not trust).

        SB3's :meth:`load` unpickles (cloudpickle) the ``:serialized:`` entries of the zip's ``data``; this
        reads only its plain JSON, takes the spaces from ``env`` and loads the weights with ``weights_only=True``
        (:func:`load_plain`).

        :param path: the ``.zip`` file (``.zip`` may be left out)
        :param env: the environment (or its gymnasium id) the model was trained for; it gives the spaces
        :param device: device to load the networks on
        :param custom_objects: values to use for ``data`` entries (never read from the file when given here), e.g.
            ``{"learning_rate": schedule}`` to continue training on a schedule, or ``{"policy_kwargs": {...}}``
        :param policy: the policy class or alias, when it cannot be recognised from the file
        :return: the model, with the weights, optimizer states and hyperparameters of the file
        :raises UnsafeModelError: without an env, when the env's spaces differ from the model's, when the file was
            saved by another algorithm, or when something it needs exists only pickled
        """
        if env is None:
            raise UnsafeModelError(
                f"{cls.__name__}.load_safe needs the env (or its id): the saved spaces exist only pickled in the file"
            )
        return load_plain(cls, path, env, device, custom_objects, policy)

    def _before_save(self) -> None:
        """Hook: called by :meth:`save` before anything is written."""

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """Save as SB3 does, but atomically: a temporary zip is renamed into place, so a crash keeps the old file.

        :param path: destination (``.zip`` is appended when it has no suffix), or a file object
        :param exclude: extra attributes not to save
        :param include: attributes to save although excluded by default
        """
        self._before_save()
        base_save = super().save  # type: ignore[misc]
        atomic_save(path, lambda dest: base_save(dest, exclude=exclude, include=include))


__all__ = [
    "ModelFileMixin",
    "UnsafeModelError",
    "check_finite",
    "check_hyperparameters",
    "check_layer_sizes",
    "constructor_names",
    "load_plain",
    "signature_names",
    "space_from_file",
]
