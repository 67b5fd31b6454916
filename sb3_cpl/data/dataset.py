"""The canonical preference dataset: segments, comparisons, scores, metadata.

On disk a :class:`PreferenceDataset` is one ``.npz`` file (no pickle) with the arrays

=========== ===================== ==============================================================
key         shape                 meaning
=========== ===================== ==============================================================
``obs``     (N, L, \\*obs_shape)  segment observations (float32, or uint8 for images)
``action``  (N, L, \\*act_shape)  actions taken (float32, or int64 for discrete actions)
``reward``  (N, L)                optional environment reward (analysis only; CPL never reads it)
``mask``    (N, L)                optional, True where a step is real (shorter segments are padded)
``pairs``   (M, 2)                int64 indices into the N segments
``label``   (M,)                  float32 P(segment ``pairs[:, 1]`` is preferred over ``pairs[:, 0]``)
``score``   (N,)                  optional teacher score per segment (dense modes ``rank``/``score``)
``next_obs`` (N, \\*obs_shape)    optional observation after the last step (TD baselines)
``state``   (N, L, \\*state_shape) optional state observations beside image ``obs`` (analysis only)
``sim_state`` (N, S)              optional float64 simulator state before each segment's first step (NaN where the
                                  simulator has a value unset, e.g. a Meta-World reward's episode state); replaying
                                  the segment's actions from it reproduces the segment (clips for the labeling page,
                                  new teachers; ``metadata["env_id"]`` and ``metadata["env_kwargs"]`` rebuild the env)
``behaviour_log_prob`` (N, L)     optional float32 log-probability of each stored action under the behaviour policy
                                  that took it, in the env's action units (PPL reads it; see
                                  :mod:`sb3_cpl.data.behaviour_logp` for what is computed at clipped bounds)
``metadata`` ()                   JSON string: format version, env id, teacher, seed, ...
=========== ===================== ==============================================================

The label convention is the one of the CPL paper's code: ``label == 1`` means the *second*
segment of the pair wins, ``0.5`` is a tie.
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_cpl.data.spaces import specs_from_strings

FORMAT_VERSION = 1
SUPPORTED_FORMAT_VERSIONS = (1,)

_ALL_KEYS = (
    "obs",
    "action",
    "reward",
    "mask",
    "pairs",
    "label",
    "score",
    "next_obs",
    "state",
    "sim_state",
    "behaviour_log_prob",
    "metadata",
)


def _non_string_key(value: Any) -> Any:
    """The first dict key inside ``value`` that is not a string (JSON turns it into one on the way back), else None."""
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                return key
            found = _non_string_key(item)
            if found is not None:
                return found
    elif isinstance(value, (list, tuple)):
        for item in value:
            found = _non_string_key(item)
            if found is not None:
                return found
    return None


#: the arrays with one entry per segment besides ``score`` (what a subset or relabelled dataset keeps in step)
SEGMENT_FIELDS = ("obs", "action", "reward", "mask", "next_obs", "state", "sim_state", "behaviour_log_prob")
#: metadata describing a dataset's preferences (its teacher and labels), not its segments: dropped when the
#: segments get other preferences (a human's export, a relabelling)
LABEL_METADATA_KEYS = ("teacher", "teacher_params", "labels", "n_pairs", "summary")


class DatasetError(ValueError):
    """A preference dataset (array, file or field) is malformed. The message names the problem."""


def _where(source: str | None) -> str:
    return f"{source}: " if source else ""


def atomic_write(path: str | os.PathLike, write_fn: Any, suffix: str = "") -> Path:
    """Write a file through a temporary file in the same folder and rename it into place.

    A crash mid-write leaves any previous file at ``path`` intact.

    :param path: final location
    :param write_fn: called with the temporary path (a ``str``) and must write the whole file there
    :param suffix: suffix of the temporary file (some writers, like ``np.savez``, insist on one)
    :return: the final path
    """
    final = Path(path)
    if final.is_symlink():  # write the file the link points to, and keep the link
        final = Path(os.path.realpath(final))
    if final.is_dir():
        raise IsADirectoryError(f"{final}: is a directory, not a file: nothing written (give a file name)")
    blocking = next((p for p in final.parents if p.exists() and not p.is_dir()), None)
    if blocking is not None:
        raise NotADirectoryError(f"{final}: {blocking} is a file, not a folder: nothing written")
    final.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temp_files(final)
    fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.{os.getpid()}.", suffix=f".tmp{suffix}", dir=final.parent)
    os.close(fd)
    try:
        write_fn(tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        if final.exists():  # a replaced file keeps its permissions (a 0640 dataset stays 0640)
            os.chmod(tmp, final.stat().st_mode & 0o7777)
        else:
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file the usual permissions
        os.replace(tmp, final)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return final


#: a temporary file of :func:`atomic_write` older than this (seconds) is stale whatever its writer
STALE_TEMP_SECONDS = 3600


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def remove_stale_temp_files(final: Path, max_age: float = STALE_TEMP_SECONDS) -> list[Path]:
    """Delete the temporary files a killed :func:`atomic_write` left beside ``final`` (``.<name>.<pid>.*.tmp*``).

    A file is stale when its writer's process is gone or it is older than ``max_age`` seconds; a live writer's
    recent file is kept.

    :param final: the target file
    :param max_age: age in seconds beyond which any temporary file is stale
    :return: the files removed
    """
    import glob
    import time

    removed = []
    now = time.time()
    for name in glob.glob(os.path.join(glob.escape(str(final.parent)), f".{glob.escape(final.name)}.*.tmp*")):
        rest = os.path.basename(name)[len(final.name) + 2 :]
        pid_text = rest.split(".", 1)[0]
        try:
            age = now - os.path.getmtime(name)
        except OSError:
            continue
        dead = pid_text.isdigit() and int(pid_text) != os.getpid() and not _pid_alive(int(pid_text))
        if dead or age > max_age:
            try:
                os.unlink(name)
                removed.append(Path(name))
            except OSError:
                pass
    return removed


class PreferenceDataset:
    """Segments of behaviour and preferences between them.

    :param obs: segment observations, shape (N, L, \\*obs_shape)
    :param action: segment actions, shape (N, L, \\*act_shape) for continuous actions, (N, L) for discrete
    :param pairs: (M, 2) indices into the N segments, or None when only scores are given
    :param label: (M,) probability that segment ``pairs[:, 1]`` is preferred (1 = second wins, 0.5 = tie)
    :param score: optional (N,) teacher score per segment, used by the dense modes
    :param reward: optional (N, L) environment reward, kept for analysis only
    :param mask: optional (N, L) boolean, True where a step is real
    :param next_obs: optional (N, \\*obs_shape) observation after each segment's last step
    :param metadata: JSON-serialisable dict (env id, teacher, seed, ...)
    :param source: where the data came from, used in error messages (a file name)
    :param state: optional (N, L, \\*state_shape) state observations kept beside image ``obs`` (analysis only;
        no algorithm reads them)
    :param sim_state: optional (N, S) float64 simulator state before each segment's first step (restorable with the
        env's ``set_sim_state``; replaying the segment's actions from it reproduces the segment: clips, new teachers).
        One state per segment instead of one per step: a Meta-World state has 324 numbers, so per-step states would make
        the dense preset 65x larger (420 MB instead of 6.5 MB)
    :param behaviour_log_prob: optional (N, L) finite float32 ``log pi_beta(a_t | s_t)`` of each stored action under the
        behaviour policy that took it (in the env's action units; padded steps hold any finite value, 0 by convention)
    """

    def __init__(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        pairs: np.ndarray | None = None,
        label: np.ndarray | None = None,
        score: np.ndarray | None = None,
        reward: np.ndarray | None = None,
        mask: np.ndarray | None = None,
        next_obs: np.ndarray | None = None,
        metadata: Mapping[str, Any] | None = None,
        source: str | None = None,
        state: np.ndarray | None = None,
        sim_state: np.ndarray | None = None,
        behaviour_log_prob: np.ndarray | None = None,
    ) -> None:
        self.source = source
        self.obs = np.asarray(obs)
        self.action = np.asarray(action)
        self.pairs = None if pairs is None else np.asarray(pairs)
        self.label = None if label is None else np.asarray(label)
        self.score = None if score is None else np.asarray(score)
        self.reward = None if reward is None else np.asarray(reward)
        self.mask = None if mask is None else np.asarray(mask)
        self.next_obs = None if next_obs is None else np.asarray(next_obs)
        self.state = None if state is None else np.asarray(state)
        self.sim_state = None if sim_state is None else np.asarray(sim_state)
        self.behaviour_log_prob = None if behaviour_log_prob is None else np.asarray(behaviour_log_prob)
        self.metadata: dict[str, Any] = dict(metadata or {})
        self._normalize_dtypes()
        self.validate()

    # ------------------------------------------------------------------ validation
    def _err(self, key: str, msg: str) -> DatasetError:
        return DatasetError(f"{_where(self.source)}field '{key}': {msg}")

    def _normalize_dtypes(self) -> None:
        """Cast to the canonical dtypes where that loses nothing (ints to int64, floats to float32; never complex)."""
        for key in _ALL_KEYS[:-1]:
            arr = getattr(self, key)
            if arr is not None and np.issubdtype(arr.dtype, np.complexfloating):
                raise self._err(key, f"expected real numbers, found dtype {arr.dtype} (the imaginary part would be dropped)")
        if self.obs.dtype != np.uint8 and np.issubdtype(self.obs.dtype, np.number):
            self.obs = self.obs.astype(np.float32, copy=False)
        if np.issubdtype(self.action.dtype, np.floating):
            self.action = self.action.astype(np.float32, copy=False)
        elif np.issubdtype(self.action.dtype, np.integer):
            self.action = self.action.astype(np.int64, copy=False)
        for key in ("label", "score", "reward", "behaviour_log_prob"):
            arr = getattr(self, key)
            if arr is not None and np.issubdtype(arr.dtype, np.number) and not np.issubdtype(arr.dtype, np.bool_):
                setattr(self, key, arr.astype(np.float32, copy=False))
        if self.pairs is not None and np.issubdtype(self.pairs.dtype, np.integer):
            self.pairs = self.pairs.astype(np.int64, copy=False)
        if self.next_obs is not None and self.next_obs.dtype != np.uint8 and np.issubdtype(self.next_obs.dtype, np.number):
            self.next_obs = self.next_obs.astype(np.float32, copy=False)
        if self.state is not None and np.issubdtype(self.state.dtype, np.number):
            self.state = self.state.astype(np.float32, copy=False)
        if self.sim_state is not None and np.issubdtype(self.sim_state.dtype, np.number):
            self.sim_state = self.sim_state.astype(np.float64, copy=False)

    def validate(self) -> None:
        """Check shapes, dtypes, finiteness and ranges; raise :class:`DatasetError` naming the problem."""
        obs, action = self.obs, self.action
        if obs.dtype not in (np.float32, np.uint8):
            raise self._err("obs", f"expected a float or uint8 array, found dtype {obs.dtype}")
        if obs.ndim < 2:
            raise self._err("obs", f"expected shape (N, L, *obs_shape) with at least 2 dims, found shape {obs.shape}")
        n, seg_len = obs.shape[:2]
        if n == 0:
            raise self._err("obs", "the dataset is empty (N = 0 segments)")
        if seg_len == 0:
            raise self._err("obs", f"segments have length 0 (shape {obs.shape})")
        if action.dtype not in (np.float32, np.int64):
            raise self._err("action", f"expected a float or integer array, found dtype {action.dtype}")
        if action.shape[:2] != (n, seg_len):
            raise self._err("action", f"expected leading shape (N, L) = ({n}, {seg_len}), found shape {action.shape}")
        if obs.dtype == np.float32 and not np.isfinite(obs).all():
            raise self._err("obs", f"contains {int((~np.isfinite(obs)).sum())} NaN or inf values")
        if action.dtype == np.float32 and not np.isfinite(action).all():
            raise self._err("action", f"contains {int((~np.isfinite(action)).sum())} NaN or inf values")
        if action.dtype == np.int64 and (action < 0).any():
            raise self._err("action", f"discrete actions must be >= 0, found minimum {int(action.min())}")
        if self.mask is not None:
            if self.mask.shape != (n, seg_len):
                raise self._err("mask", f"expected shape ({n}, {seg_len}), found {self.mask.shape}")
            if self.mask.dtype != np.bool_:
                if not np.isin(self.mask, (0, 1)).all():
                    raise self._err("mask", f"expected booleans, found dtype {self.mask.dtype} with values other than 0/1")
                self.mask = self.mask.astype(bool)
            empty = np.flatnonzero(~self.mask.any(axis=1))
            if empty.size:
                raise self._err("mask", f"{empty.size} segments have no real step (first: segment {int(empty[0])})")
            gaps = np.flatnonzero((self.mask[:, 1:] & ~self.mask[:, :-1]).any(axis=1))
            if gaps.size:
                row = self.mask[gaps[0]].astype(int).tolist()
                raise self._err(
                    "mask",
                    f"padding must come at the end of a segment (True... then False...); {gaps.size} segments have "
                    f"a real step after a padded one (first: segment {int(gaps[0])}, mask {row})",
                )
        if self.reward is not None:
            if self.reward.dtype != np.float32:
                raise self._err("reward", f"expected real numbers, found dtype {self.reward.dtype}")
            if self.reward.shape != (n, seg_len):
                raise self._err("reward", f"expected shape ({n}, {seg_len}), found {self.reward.shape}")
            if not np.isfinite(self.reward).all():
                raise self._err("reward", "contains NaN or inf values")
        if self.next_obs is not None:
            if self.next_obs.dtype != obs.dtype:
                raise self._err("next_obs", f"expected the dtype of 'obs' ({obs.dtype}), found {self.next_obs.dtype}")
            if self.next_obs.shape != (n, *obs.shape[2:]):
                raise self._err("next_obs", f"expected shape {(n, *obs.shape[2:])}, found {self.next_obs.shape}")
            if self.next_obs.dtype == np.float32 and not np.isfinite(self.next_obs).all():
                raise self._err("next_obs", "contains NaN or inf values")
        if self.state is not None:
            if self.state.shape[:2] != (n, seg_len):
                raise self._err("state", f"expected leading shape (N, L) = ({n}, {seg_len}), found shape {self.state.shape}")
            if self.state.dtype != np.float32 or not np.isfinite(self.state).all():
                raise self._err("state", f"expected finite float values, found dtype {self.state.dtype}")
        if self.sim_state is not None:
            if self.sim_state.ndim != 2 or self.sim_state.shape[0] != n:
                raise self._err("sim_state", f"expected shape (N, S) = ({n}, S), found shape {self.sim_state.shape}")
            if self.sim_state.dtype != np.float64:
                raise self._err("sim_state", f"expected float values, found dtype {self.sim_state.dtype}")
            if np.isinf(self.sim_state).any():  # NaN is allowed: simulators mark unset values with it (Meta-World does)
                raise self._err("sim_state", f"contains {int(np.isinf(self.sim_state).sum())} inf values")
        if self.behaviour_log_prob is not None:
            blp = self.behaviour_log_prob
            if blp.shape != (n, seg_len):
                raise self._err("behaviour_log_prob", f"expected shape (N, L) = ({n}, {seg_len}), found {blp.shape}")
            if blp.dtype != np.float32:
                raise self._err("behaviour_log_prob", f"expected a float array, found dtype {blp.dtype}")
            if not np.isfinite(blp).all():
                raise self._err("behaviour_log_prob", f"contains {int((~np.isfinite(blp)).sum())} NaN or inf values")
        if self.score is not None:
            if self.score.shape != (n,):
                raise self._err("score", f"expected shape ({n},), one score per segment, found {self.score.shape}")
            if self.score.dtype != np.float32:
                raise self._err("score", f"expected a float array, found dtype {self.score.dtype}")
            if not np.isfinite(self.score).all():
                raise self._err("score", f"contains {int((~np.isfinite(self.score)).sum())} NaN or inf values")
        if (self.pairs is None) != (self.label is None):
            missing = "label" if self.label is None else "pairs"
            raise self._err(missing, "'pairs' and 'label' must be given together; this one is missing")
        if self.pairs is not None and self.label is not None:
            pairs, label = self.pairs, self.label
            if pairs.ndim != 2 or pairs.shape[1] != 2:
                raise self._err("pairs", f"expected shape (M, 2), found {pairs.shape}")
            if pairs.dtype != np.int64:
                raise self._err("pairs", f"expected integer indices, found dtype {pairs.dtype}")
            if pairs.size and (pairs.min() < 0 or pairs.max() >= n):
                bad = int(pairs.min()) if pairs.min() < 0 else int(pairs.max())
                raise self._err("pairs", f"indices must lie in [0, {n - 1}] (N = {n} segments), found {bad}")
            same = np.flatnonzero(pairs[:, 0] == pairs[:, 1]) if pairs.size else np.zeros(0, np.int64)
            if same.size:
                i = int(same[0])
                raise self._err(
                    "pairs",
                    f"{same.size} pairs compare a segment with itself (first: pair {i} = ({pairs[i, 0]}, {pairs[i, 1]})); "
                    "a preference needs two different segments",
                )
            if label.shape != (pairs.shape[0],):
                raise self._err("label", f"expected shape ({pairs.shape[0]},), one label per pair, found {label.shape}")
            if label.dtype != np.float32:
                raise self._err("label", f"expected a float array, found dtype {label.dtype}")
            if not np.isfinite(label).all():
                raise self._err("label", "contains NaN or inf values")
            if label.size and (label.min() < 0 or label.max() > 1):
                raise self._err("label", f"labels are probabilities in [0, 1], found range [{label.min()}, {label.max()}]")
        if self.pairs is None and self.score is None:
            raise self._err("pairs", "the dataset has neither 'pairs'/'label' nor 'score': there is no preference")
        bad_key = _non_string_key(self.metadata)
        if bad_key is not None:
            raise self._err("metadata", f"keys must be strings (JSON's), found {bad_key!r} ({type(bad_key).__name__})")
        try:
            json.dumps(self.metadata, sort_keys=True)  # as save() writes it
        except (TypeError, ValueError) as e:
            raise self._err("metadata", f"must be JSON-serialisable: {e}") from e

    def check_spaces(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        """Check that the segments fit an environment's spaces.

        :param observation_space: the environment's observation space
        :param action_space: the environment's action space
        :raises DatasetError: naming the field, the expected shape/type and what was found
        """
        if isinstance(observation_space, spaces.Dict):
            raise self._err("obs", "dict observation spaces are not supported by the .npz dataset format yet")
        if self.obs.shape[2:] != observation_space.shape:
            raise self._err(
                "obs", f"per-step shape {self.obs.shape[2:]} does not match the env's observation space {observation_space}"
            )
        if isinstance(observation_space, spaces.Box) and (observation_space.dtype == np.uint8) != (self.obs.dtype == np.uint8):
            found = f"dtype {self.obs.dtype} in [{self.obs.min()}, {self.obs.max()}]"
            raise self._err(
                "obs",
                f"the env's observations are {observation_space} but the dataset's are {found}: images must be stored "
                "as uint8 in the env's range (CnnPolicy divides by 255), other observations as float",
            )
        if isinstance(observation_space, spaces.Box) and self.obs.dtype == np.uint8:
            outside = (self.obs < observation_space.low) | (self.obs > observation_space.high)
            if outside.any():
                raise self._err(
                    "obs", f"{int(outside.sum())} values lie outside the env's observation bounds {observation_space}"
                )
        if isinstance(action_space, spaces.Box):
            if self.action.dtype != np.float32:
                raise self._err("action", f"the env has continuous actions {action_space} but the dataset's are discrete")
            if self.action.shape[2:] != action_space.shape:
                raise self._err(
                    "action", f"per-step shape {self.action.shape[2:]} does not match the env's action space {action_space}"
                )
            tol = 1e-4
            low, high = action_space.low - tol, action_space.high + tol
            outside = (self.action < low) | (self.action > high)
            if outside.any():
                raise self._err("action", f"{int(outside.sum())} values lie outside the env's action bounds {action_space}")
        elif isinstance(action_space, spaces.Discrete):
            if self.action.dtype != np.int64:
                raise self._err("action", f"the env has discrete actions {action_space} but the dataset's are continuous")
            if self.action.shape[2:] != ():
                raise self._err("action", f"expected shape (N, L) for discrete actions, found {self.action.shape}")
            if self.action.max() >= action_space.n + action_space.start or self.action.min() < action_space.start:
                found = f"range [{self.action.min()}, {self.action.max()}]"
                raise self._err("action", f"values outside the env's {action_space}: {found}")
        else:
            raise self._err("action", f"unsupported action space {action_space} (Box and Discrete are supported)")

    # ------------------------------------------------------------------ properties
    def __len__(self) -> int:
        """Number of segments."""
        return int(self.obs.shape[0])

    @property
    def num_segments(self) -> int:
        return len(self)

    @property
    def num_pairs(self) -> int:
        return 0 if self.pairs is None else int(self.pairs.shape[0])

    @property
    def segment_length(self) -> int:
        return int(self.obs.shape[1])

    @property
    def obs_shape(self) -> tuple[int, ...]:
        return tuple(self.obs.shape[2:])

    @property
    def action_shape(self) -> tuple[int, ...]:
        return tuple(self.action.shape[2:])

    def __repr__(self) -> str:
        parts = [f"segments={len(self)}", f"length={self.segment_length}"]
        parts += [f"obs={self.obs_shape}", f"action={self.action_shape}"]
        if self.pairs is not None and self.label is not None:
            ties = float(np.mean(self.label == 0.5)) if self.num_pairs else 0.0
            parts += [f"pairs={self.num_pairs}", f"P(second wins)={float(self.label.mean()):.2f}", f"ties={ties:.2f}"]
        if self.score is not None:
            parts.append(f"score=[{float(self.score.min()):.3g}, {float(self.score.max()):.3g}]")
        for key in ("env_id", "teacher"):
            if key in self.metadata:
                parts.append(f"{key}={self.metadata[key]}")
        return f"PreferenceDataset({', '.join(parts)})"

    def replace(self, **changes: Any) -> PreferenceDataset:
        """A new, validated dataset with some fields changed and the others kept (``None`` removes an optional one).

        ``data.replace(pairs=p, label=l, score=None)`` keeps the segments and gives them new preferences.

        :param changes: any constructor argument (``obs``, ``pairs``, ``label``, ``score``, ``metadata``, ...)
        """
        fields = {key: getattr(self, key) for key in _ALL_KEYS[:-1]}
        unknown = sorted(set(changes) - set(fields) - {"metadata", "source"})
        if unknown:
            raise TypeError(f"unknown dataset field(s) {', '.join(unknown)} (known: {', '.join(_ALL_KEYS)})")
        kw: dict[str, Any] = {**fields, "metadata": self.metadata, "source": self.source, **changes}
        return PreferenceDataset(**kw)

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays that are present, keyed as on disk (without ``metadata``)."""
        out = {}
        for key in _ALL_KEYS[:-1]:
            arr = getattr(self, key)
            if arr is not None:
                out[key] = arr
        return out

    # ------------------------------------------------------------------ subsets
    def subset(self, segment_indices: np.ndarray) -> PreferenceDataset:
        """A dataset of the given segments, keeping only the pairs whose both segments are in it.

        :param segment_indices: indices of the segments to keep (their order is kept), or a boolean mask of them
        """
        given = np.asarray(segment_indices)
        if given.dtype == bool:  # a mask: as int64 it would read as the indices 0 and 1
            if given.shape != (len(self),):
                raise ValueError(f"a boolean segment mask must have shape ({len(self)},), got {given.shape}")
            given = np.flatnonzero(given)
        idx = given.astype(np.int64)
        remap = np.full(len(self), -1, dtype=np.int64)
        remap[idx] = np.arange(idx.size)
        kw: dict[str, Any] = {}
        for key in (*SEGMENT_FIELDS, "score"):
            arr = getattr(self, key)
            kw[key] = None if arr is None else arr[idx]
        if self.pairs is not None and self.label is not None:
            new_pairs = remap[self.pairs]
            keep = (new_pairs >= 0).all(axis=1)
            kw["pairs"], kw["label"] = new_pairs[keep], self.label[keep]
            if kw["score"] is None and not keep.any():
                raise DatasetError(f"{_where(self.source)}the subset of {idx.size} segments holds no complete pair")
        metadata = dict(self.metadata)
        seg = metadata.get("segments")
        if isinstance(seg, dict):  # per-segment lists (episode, start) follow the segments
            metadata["segments"] = {
                k: (np.asarray(v)[idx].tolist() if isinstance(v, list) and len(v) == len(self) else v) for k, v in seg.items()
            }
        return PreferenceDataset(metadata=metadata, source=self.source, **kw)

    def episodes(self) -> np.ndarray | None:
        """The episode of each segment, from ``metadata["segments"]["episode"]`` (None when not recorded)."""
        seg = self.metadata.get("segments")
        episode = seg.get("episode") if isinstance(seg, dict) else None
        if episode is None:
            return None
        episode = np.asarray(episode)
        if episode.shape != (len(self),) or not np.issubdtype(episode.dtype, np.integer):
            raise self._err(
                "metadata", f"'segments.episode' must hold one integer per segment ({len(self)}), found shape {episode.shape}"
            )
        return episode.astype(np.int64)

    def split(self, val_fraction: float, seed: int | None = 0) -> tuple[PreferenceDataset, PreferenceDataset]:
        """Split into a training and a validation dataset without leaking steps or segments between them.

        Whole groups go to one side: the episodes of ``metadata["segments"]["episode"]`` when recorded (segments
        cut from one episode overlap, so they must not sit on both sides), otherwise the connected components of
        the pairs (each pair stays whole). Pairs whose segments end up on both sides (pairs between episodes, or
        a component larger than the training side, which is then split at random) are dropped, with a warning
        that says how many.

        :param val_fraction: fraction of segments in the validation dataset, in (0, 1)
        :param seed: seed of the random split
        :return: (train, validation)
        """
        if not 0.0 < val_fraction < 1.0:
            raise ValueError(f"val_fraction must lie in (0, 1), got {val_fraction}")
        n = len(self)
        n_val = int(round(n * val_fraction))
        if n_val < 2 or n - n_val < 2:
            raise DatasetError(f"{_where(self.source)}{n} segments are too few to split with val_fraction={val_fraction}")
        rng = np.random.default_rng(seed)
        episodes = self.episodes()
        if episodes is not None:
            comp, by = episodes, "episode"
        else:
            comp = _connected_components(n, self.pairs) if self.pairs is not None else np.arange(n)
            by = "connected groups of pairs"
        comp_ids, comp_sizes = np.unique(comp, return_counts=True)
        # groups in random order go to validation until it holds n_val segments; a group that would overshoot by
        # more than the smallest group's size minus one is left to training (with equal groups: exactly the first
        # ones, the last of them crossing n_val), so one large group neither floods validation nor forces a split
        # that cuts episodes
        slack, total, val_groups = int(comp_sizes.min()) - 1, 0, []
        for g in rng.permutation(comp_ids.size):
            if total >= n_val:
                break
            if total + comp_sizes[g] <= n_val + slack:
                val_groups.append(g)
                total += int(comp_sizes[g])
        if total >= 2 and n - total >= 2:
            is_val = np.isin(comp, comp_ids[val_groups])
        else:
            by = f"segment (its groups, up to {int(comp_sizes.max())} of {n} segments, cannot be split whole)"
            is_val = np.zeros(n, dtype=bool)
            is_val[rng.permutation(n)[:n_val]] = True
        if self.pairs is not None and self.num_pairs:
            sides = is_val[self.pairs]
            dropped = int((sides[:, 0] != sides[:, 1]).sum())
            if dropped:
                warnings.warn(
                    f"{_where(self.source)}split(val_fraction={val_fraction}) by {by}: {dropped} of {self.num_pairs} "
                    f"pairs ({100 * dropped / self.num_pairs:.1f}%) join a training and a validation segment and are "
                    f"dropped; {int(is_val.sum())} of {n} segments are held out",
                    UserWarning,
                    stacklevel=2,
                )
        return self.subset(np.flatnonzero(~is_val)), self.subset(np.flatnonzero(is_val))

    # ------------------------------------------------------------------ I/O
    def save(self, path: str | os.PathLike) -> Path:
        """Write the dataset to one ``.npz`` file, atomically (temporary file, then rename).

        :param path: destination; ``.npz`` is appended when missing
        :return: the path written
        """
        final = Path(path)
        if final.suffix != ".npz":
            final = final.with_name(final.name + ".npz")
        metadata = dict(self.metadata)
        metadata["format_version"] = FORMAT_VERSION
        if "space_specs" not in metadata and (specs := specs_from_strings(metadata)) is not None:
            metadata["space_specs"] = specs  # machine-readable spaces: a model can be built from the data alone
        arrays = self.arrays()
        arrays_and_meta = {**arrays, "metadata": np.array(json.dumps(metadata, sort_keys=True))}

        def _write(tmp: str) -> None:
            with open(tmp, "wb") as f:
                np.savez(f, **arrays_and_meta)  # type: ignore[arg-type]

        return atomic_write(final, _write)

    @classmethod
    def load(cls, path: str | os.PathLike, max_bytes: int | None = None) -> PreferenceDataset:
        """Load and validate a dataset written by :meth:`save`. Never unpickles anything.

        :param path: the ``.npz`` file
        :param max_bytes: the most bytes its arrays may declare (default: ``$SB3_CPL_MAX_ARRAY_BYTES`` or 1/8 of
            physical memory; see :func:`read_npz`)
        :raises DatasetError: when the file is missing, not an npz, needs pickle, too large, or a field is malformed
        """
        source = str(path)
        arrays = read_npz(source, "preference dataset", known_keys=_ALL_KEYS, max_bytes=max_bytes)
        metadata: dict[str, Any] = {}
        if "metadata" in arrays:
            try:
                metadata = json.loads(str(arrays.pop("metadata")))
            except json.JSONDecodeError as e:
                raise DatasetError(f"{source}: field 'metadata': not valid JSON ({e})") from e
            if not isinstance(metadata, dict):
                raise DatasetError(f"{source}: field 'metadata': expected a JSON object, found {type(metadata).__name__}")
        version = metadata.get("format_version", FORMAT_VERSION)
        if version not in SUPPORTED_FORMAT_VERSIONS:
            raise DatasetError(
                f"{source}: field 'metadata': unknown format_version {version!r} "
                f"(this sb3_cpl reads {', '.join(map(str, SUPPORTED_FORMAT_VERSIONS))}); upgrade sb3_cpl"
            )
        for key in ("obs", "action"):
            if key not in arrays:
                raise DatasetError(f"{source}: required field '{key}' is missing (found: {', '.join(sorted(arrays))})")
        return cls(metadata=metadata, source=source, **arrays)

    @classmethod
    def from_path_or_dataset(cls, data: PreferenceDataset | str | os.PathLike) -> PreferenceDataset:
        """Return ``data`` itself, or load it when it is a path. Names are not read here (loading a file never starts a
        simulation): :func:`sb3_cpl.data.named.resolve` maps ``toy``, ``auto``, ``drawer-open-dense``, ... to datasets.

        :param data: the dataset or the path of its ``.npz`` file
        :raises DatasetError: for a string that is no existing file (a dataset name)
        """
        if isinstance(data, PreferenceDataset):
            return data
        if isinstance(data, (str, os.PathLike)):
            if os.path.exists(data) or str(data).endswith(".npz"):
                return cls.load(data)
            raise DatasetError(
                f"{str(data)!r} is not an existing .npz file; dataset names (toy, auto, drawer-open-dense, "
                "<env-id>:<preset>) are resolved by sb3_cpl.data.named.resolve(pref_data, env)"
            )
        raise TypeError(f"expected a PreferenceDataset or a path to an .npz file, got {type(data).__name__}")


#: environment variable that sets the largest array (in bytes) :func:`read_npz` reads; see :func:`max_array_bytes`
MAX_ARRAY_BYTES_ENV = "SB3_CPL_MAX_ARRAY_BYTES"


def max_array_bytes() -> int:
    """The default limit of :func:`read_npz` on the bytes one ``.npz`` file declares (each field and all together).

    ``$SB3_CPL_MAX_ARRAY_BYTES`` when set, else 1/8 of the machine's physical memory (at least 1 GiB): a small
    file can declare (or inflate to) far more than it holds, so sizes are checked in the headers before reading.
    """
    text = os.environ.get(MAX_ARRAY_BYTES_ENV)
    if text is not None:
        try:
            value = int(float(text))
        except ValueError:
            raise ValueError(f"${MAX_ARRAY_BYTES_ENV} must be a number of bytes, got {text!r}") from None
        if value <= 0:
            raise ValueError(f"${MAX_ARRAY_BYTES_ENV} must be > 0, got {text!r}")
        return value
    try:
        physical = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        physical = 8 * 2**30
    return max(2**30, physical // 8)


def check_inflated_size(source: str | os.PathLike, archive: zipfile.ZipFile, error: type[Exception] = DatasetError) -> None:
    """Refuse a zip whose members inflate past :func:`max_array_bytes` in all, by the sizes its directory declares
    (before anything is inflated; :mod:`zipfile` inflates no member past its declared size).

    :param source: the file's name, for the message
    :param archive: the open zip
    :param error: the exception class raised (the caller's own: ``DatasetError``, ``UnsafeModelError``, ...)
    """
    limit, total = max_array_bytes(), 0
    for info in archive.infolist():
        total += info.file_size
        if total > limit:
            raise error(
                f"{source}: member '{info.filename}' inflates to {info.file_size:,} bytes ({total:,} with the members "
                f"before it), above the limit of {limit:,} bytes; set ${MAX_ARRAY_BYTES_ENV} to load it"
            )


def _declared_sizes(source: str, archive: zipfile.ZipFile) -> dict[str, tuple[tuple[int, ...], np.dtype, int]]:
    """Shape, dtype and bytes each ``.npy`` member of an ``.npz`` declares in its header (nothing else is read)."""
    out: dict[str, tuple[tuple[int, ...], np.dtype, int]] = {}
    fmt = np.lib.format
    for info in archive.infolist():
        if info.is_dir():
            continue
        if not info.filename.endswith(".npy"):  # np.load serves these too (raw bytes, or an array by its magic)
            raise DatasetError(
                f"{source}: member '{info.filename}' is not an .npy array ({info.file_size:,} bytes inflated); "
                "an .npz holds .npy members only"
            )
        key = info.filename[: -len(".npy")]
        with archive.open(info) as f:
            try:
                version = fmt.read_magic(f)
                if version == (1, 0):
                    shape, _, dtype = fmt.read_array_header_1_0(f)
                elif version == (2, 0):
                    shape, _, dtype = fmt.read_array_header_2_0(f)
                else:
                    shape, _, dtype = fmt._read_array_header(f, version)  # type: ignore[attr-defined]
            except (ValueError, OSError, EOFError, SyntaxError) as e:
                raise DatasetError(f"{source}: field '{key}' has no valid .npy header ({e})") from e
        if any(int(d) < 0 for d in shape):
            raise DatasetError(f"{source}: field '{key}' has no valid .npy header (negative dimension in shape {shape})")
        count = 1
        for d in shape:
            count *= int(d)
        out[key] = (tuple(int(d) for d in shape), dtype, count * max(int(dtype.itemsize), 1))
    return out


def _existing_npz(path: str | os.PathLike, what: str) -> str:
    """``path`` as a string when it is a zip file; else the error :func:`read_npz` and :func:`npz_fields` give."""
    source = str(path)
    if os.path.isdir(source):
        raise DatasetError(f"{source}: is a directory, not a {what} file (.npz)")
    if not os.path.isfile(source):
        raise FileNotFoundError(f"{source}: no such {what} file")
    if not zipfile.is_zipfile(source):
        raise DatasetError(f"{source}: not an .npz file ({what}; not a zip archive: truncated or another format?)")
    return source


def npz_fields(path: str | os.PathLike, what: str) -> list[str]:
    """The field names of an ``.npz`` file (nothing is read), with :func:`read_npz`'s errors for a bad file.

    :param path: the file
    :param what: what the file should be, for the messages
    """
    source = _existing_npz(path, what)
    try:
        with zipfile.ZipFile(source) as archive:
            return [n[: -len(".npy")] if n.endswith(".npy") else n for n in archive.namelist()]
    except (zipfile.BadZipFile, OSError, zlib.error) as e:
        raise DatasetError(f"{source}: corrupt or truncated .npz file ({type(e).__name__}: {e})") from e


def read_npz(
    path: str | os.PathLike, what: str, known_keys: tuple[str, ...] | None = None, max_bytes: int | None = None
) -> dict[str, np.ndarray]:
    """All arrays of an ``.npz`` file, loaded without pickle; every failure a clear error naming the file.

    The sizes the arrays declare in their headers are checked before anything is read: a few MB of deflated
    zeros can inflate to gigabytes, and a header can declare any shape.

    :param path: the file
    :param what: what the file should be, for the messages ("preference dataset", "trajectory", ...)
    :param known_keys: when given, any other key is an error
    :param max_bytes: the most bytes the file's arrays may declare, each and together (default:
        :func:`max_array_bytes`, ``$SB3_CPL_MAX_ARRAY_BYTES`` or 1/8 of physical memory)
    :raises FileNotFoundError: when there is no such file
    :raises DatasetError: not a zip/npz, truncated, an unknown key, an array that needs pickle, or larger than
        ``max_bytes``
    """
    source = _existing_npz(path, what)
    limit = max_array_bytes() if max_bytes is None else int(max_bytes)
    arrays: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(source) as archive:
            declared = _declared_sizes(source, archive)
        total = 0
        for key, (shape, dtype, size) in declared.items():
            total += size
            if size > limit or total > limit:
                which = f"declares shape {shape} of {dtype} = {size:,} bytes"
                if size <= limit:
                    which += f", {total:,} bytes with the fields before it"
                raise DatasetError(
                    f"{source}: field '{key}' {which}, above the limit of {limit:,} bytes; pass max_bytes= or set "
                    f"${MAX_ARRAY_BYTES_ENV} to read it anyway"
                )
        with np.load(source, allow_pickle=False) as npz:
            for key in npz.files:
                if known_keys is not None and key not in known_keys:
                    raise DatasetError(f"{source}: unknown field '{key}' (known fields: {', '.join(known_keys)})")
                try:
                    arrays[key] = npz[key]
                except ValueError as e:
                    if "pickle" in str(e).lower():
                        raise DatasetError(
                            f"{source}: field '{key}' holds Python objects that need pickle to load; refused "
                            f"(a {what} must be plain arrays)"
                        ) from e
                    raise DatasetError(f"{source}: field '{key}' cannot be read: {e}") from e
    except (zipfile.BadZipFile, OSError, EOFError, zlib.error) as e:
        raise DatasetError(f"{source}: corrupt or truncated .npz file ({type(e).__name__}: {e})") from e
    except MemoryError as e:
        raise DatasetError(f"{source}: not enough memory to read it ({e}); lower ${MAX_ARRAY_BYTES_ENV}") from e
    return arrays


def _connected_components(n: int, pairs: np.ndarray) -> np.ndarray:
    """Label each of ``n`` nodes with the smallest node index of its connected component (vectorised)."""
    comp = np.arange(n)
    if pairs.size == 0:
        return comp
    a, b = pairs[:, 0], pairs[:, 1]
    while True:
        m = np.minimum(comp[a], comp[b])
        new = comp.copy()
        np.minimum.at(new, a, m)
        np.minimum.at(new, b, m)
        new = new[new]  # pointer jumping
        if np.array_equal(new, comp):
            return comp
        comp = new
