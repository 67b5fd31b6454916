"""Safe defaults for the rl-zoo3 front doors that read someone else's files (``enjoy``, ``record``, ``train -i``).

rl-zoo3 reads a run's ``args.yml`` / ``config.yml`` with yaml's unsafe loader (a ``!!python/object/apply`` tag
runs code), ``eval``-uates the ``normalize`` string of ``config.yml``, imports and calls the ``env_wrapper`` /
``vec_env_wrapper`` / ``callback`` it names, unpickles ``vecnormalize.pkl`` and loads the model with SB3's
unpickling ``load``. :func:`safe_files` patches those places for the length of one command:

- yaml: the safe loader, plus the two tags rl-zoo3's own ``yaml.dump`` writes (``collections.OrderedDict`` and
  ``python/tuple``); any other tag is refused with :class:`UntrustedFileError` naming the file and line;
- ``config.yml``: ``normalize`` must be a literal (``{'norm_obs': True}`` or ``dict(norm_obs=True)``), wrappers and
  callbacks must come from gymnasium / stable_baselines3 / sb3_contrib / rl_zoo3 / sb3_cpl;
- models: ``load_safe`` (JSON + ``weights_only`` tensors, spaces from the env rl-zoo3 built); an algorithm
  without ``load_safe`` (rl-zoo3's own PPO, SAC, ...) is refused; ``vecnormalize.pkl`` is refused.

``--trust-files`` (see :func:`pop_trust_flag`) keeps rl-zoo3's own behaviour, for files you made yourself.
"""

from __future__ import annotations

import ast
import collections
import contextlib
import os
from collections.abc import Iterator, Sequence
from typing import Any

import yaml

from sb3_cpl.io.safe_load import ModelFileMixin

TRUST_FLAG = "--trust-files"
_TRUSTED_MODULES = ("gymnasium", "stable_baselines3", "sb3_contrib", "rl_zoo3", "sb3_cpl")
_YAML_LOAD = yaml.load  # the real one (yaml.load itself is patched within safe_files)
_HINT = f"pass {TRUST_FLAG} to read it the unsafe way (only for files you made or trust)"


class UntrustedFileError(ValueError):
    """A run's file would run code (or unpickle) when read; the message names the file and the way around."""


def pop_trust_flag(argv: Sequence[str]) -> tuple[list[str], bool]:
    """``argv`` without ``--trust-files``, and whether it was there.

    :param argv: command-line arguments of a zoo command
    """
    args = list(argv)
    trust = TRUST_FLAG in args
    return [a for a in args if a != TRUST_FLAG], trust


class ZooSafeLoader(yaml.SafeLoader):
    """yaml's safe loader plus the tags rl-zoo3's ``yaml.dump`` writes (an ``OrderedDict`` of args, tuples)."""


def _ordered_dict(loader: yaml.SafeLoader, node: yaml.Node) -> collections.OrderedDict:
    if not isinstance(node, yaml.SequenceNode):
        raise yaml.constructor.ConstructorError(
            None, None, "OrderedDict: expected a list of [key, value] pairs", node.start_mark
        )
    args = loader.construct_sequence(node, deep=True)
    return collections.OrderedDict(args[0] if args else [])


def _tuple(loader: yaml.SafeLoader, node: yaml.Node) -> tuple:
    return tuple(loader.construct_sequence(node, deep=True))  # type: ignore[arg-type]


ZooSafeLoader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered_dict)
ZooSafeLoader.add_constructor("tag:yaml.org,2002:python/tuple", _tuple)


def _literal(name: str, key: str, text: str) -> Any:
    """The value of ``text`` when it is a literal or ``dict(k=literal, ...)``, else :class:`UntrustedFileError`."""
    try:
        tree = ast.parse(text, mode="eval").body
        if isinstance(tree, ast.Call) and isinstance(tree.func, ast.Name) and tree.func.id == "dict" and not tree.args:
            return {kw.arg: ast.literal_eval(kw.value) for kw in tree.keywords if kw.arg is not None}
        return ast.literal_eval(tree)
    except (SyntaxError, ValueError, TypeError) as e:
        raise UntrustedFileError(
            f"{name}: field '{key}' = {text!r} is not a literal (rl-zoo3 would eval it): refused; {_HINT}"
        ) from e


def _class_names(value: Any) -> list[str]:
    if isinstance(value, str):
        return [value]
    if isinstance(value, dict):
        return [str(k) for k in value]
    if isinstance(value, (list, tuple)):
        return [n for v in value for n in _class_names(v)]
    return []


def check_config(name: str, hyperparams: Any) -> Any:
    """A run's ``config.yml`` with nothing rl-zoo3 would ``eval`` or import from outside the trusted packages.

    :param name: the file (for messages)
    :param hyperparams: what the yaml held
    :return: the hyperparameters, ``normalize`` rewritten as the ``repr`` of its literal value
    :raises UntrustedFileError: naming the file and the field
    """
    if not isinstance(hyperparams, dict):
        return hyperparams
    if isinstance(hyperparams.get("normalize"), str):
        value = _literal(name, "normalize", hyperparams["normalize"])
        hyperparams["normalize"] = repr(value) if isinstance(value, dict) else bool(value)
    for key in ("env_wrapper", "vec_env_wrapper", "callback"):
        for class_name in _class_names(hyperparams.get(key)):
            if class_name.split(".")[0] not in _TRUSTED_MODULES:
                raise UntrustedFileError(
                    f"{name}: field '{key}' names {class_name!r}, outside {' / '.join(_TRUSTED_MODULES)}: "
                    f"not imported; {_HINT}"
                )
    return hyperparams


def safe_yaml_load(stream: Any, Loader: Any = None) -> Any:  # noqa: N803  (yaml.load's own argument name)
    """``yaml.load`` with :class:`ZooSafeLoader` whatever loader is asked for (a safe one asked for is used).

    :param stream: a file object or a string
    :param Loader: ignored unless it is a ``SafeLoader`` subclass
    :raises UntrustedFileError: on a tag the safe loader does not know, naming the file and line
    """
    loader = Loader if isinstance(Loader, type) and issubclass(Loader, yaml.SafeLoader) else ZooSafeLoader
    name = getattr(stream, "name", "<yaml text>")
    try:
        value = _YAML_LOAD(stream, Loader=loader)  # noqa: S506  (a safe loader)
    except yaml.constructor.ConstructorError as e:
        where = f"line {e.problem_mark.line + 1}" if e.problem_mark is not None else "?"
        raise UntrustedFileError(
            f"{name}: {where}: {e.problem} -- tags other than plain yaml could run code and are refused; {_HINT}"
        ) from e
    except yaml.YAMLError as e:
        raise ValueError(f"{name}: not valid YAML ({e})") from e
    if os.path.basename(str(name)) == "config.yml":
        value = check_config(str(name), value)
    return value


class _SafeAlgo:
    """An entry of rl-zoo3's ``ALGOS`` whose ``load`` is the algorithm's ``load_safe`` (everything else as the class)."""

    def __init__(self, cls: type, envs: list[Any]) -> None:
        self._cls = cls
        self._envs = envs

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self._cls(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._cls, name)

    def load(self, path: Any, env: Any = None, device: Any = "auto", custom_objects: Any = None, **kwargs: Any) -> Any:
        name = getattr(self._cls, "__name__", str(self._cls))
        if not hasattr(self._cls, "load_safe"):
            raise UntrustedFileError(f"{path}: {name} has no load_safe: loading it would unpickle the file; {_HINT}")
        env = env if env is not None else (self._envs[-1] if self._envs else None)
        kwargs.pop("buffer_size", None)
        kwargs.pop("optimize_memory_usage", None)
        return self._cls.load_safe(path, env, device=device, custom_objects=kwargs or None)


class _TrustedAlgo:
    """An entry of rl-zoo3's ``ALGOS`` whose ``load`` unpickles (``trust_pickle=True``): ``--trust-files``."""

    def __init__(self, cls: type) -> None:
        self._cls: Any = cls

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self._cls(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._cls, name)

    def load(self, *args: Any, **kwargs: Any) -> Any:
        return self._cls.load(*args, trust_pickle=True, **kwargs)


def _refuse_pickle(path: Any, *args: Any, **kwargs: Any) -> Any:
    raise UntrustedFileError(f"{path}: a pickle (VecNormalize statistics): not unpickled; {_HINT}")


@contextlib.contextmanager
def safe_files(trust: bool = False, models: bool = True) -> Iterator[None]:
    """Within the block, rl-zoo3 reads run files safely (see the module docstring); nothing changes when ``trust``.

    :param trust: keep rl-zoo3's unsafe loaders (``--trust-files``)
    :param models: also load models with ``load_safe`` and refuse ``vecnormalize.pkl``
    """
    import rl_zoo3.utils

    if trust:  # this package's algorithms load safely unless told: told here, as rl-zoo3 expects
        algos = rl_zoo3.utils.ALGOS
        saved_algos = dict(algos)
        try:
            for key, cls in saved_algos.items():
                if isinstance(cls, type) and issubclass(cls, ModelFileMixin):
                    algos[key] = _TrustedAlgo(cls)  # type: ignore[assignment]
            yield
        finally:
            algos.clear()
            algos.update(saved_algos)
        return
    import rl_zoo3.enjoy
    import rl_zoo3.utils
    from stable_baselines3.common.vec_env import VecNormalize

    patches: list[tuple[Any, str, Any]] = [
        (yaml, "load", safe_yaml_load),
        (yaml, "unsafe_load", safe_yaml_load),
        (yaml, "full_load", safe_yaml_load),
    ]
    envs: list[Any] = []
    algos = rl_zoo3.utils.ALGOS
    saved_algos = dict(algos)
    if models:
        create = rl_zoo3.utils.create_test_env

        def create_test_env(*args: Any, **kwargs: Any) -> Any:
            env = create(*args, **kwargs)
            envs.append(env)
            return env

        patches += [
            (rl_zoo3.utils, "create_test_env", create_test_env),
            (rl_zoo3.enjoy, "create_test_env", create_test_env),
            (VecNormalize, "load", staticmethod(_refuse_pickle)),
        ]
    saved = [(obj, attr, obj.__dict__[attr]) for obj, attr, _ in patches]
    try:
        for obj, attr, value in patches:
            setattr(obj, attr, value)
        if models:
            for key, cls in saved_algos.items():
                algos[key] = _SafeAlgo(cls, envs)  # type: ignore[assignment]
        yield
    finally:
        for obj, attr, value in saved:
            setattr(obj, attr, value)
        algos.clear()
        algos.update(saved_algos)


__all__ = [
    "TRUST_FLAG",
    "UntrustedFileError",
    "ZooSafeLoader",
    "check_config",
    "pop_trust_flag",
    "safe_files",
    "safe_yaml_load",
]
