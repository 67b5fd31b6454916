"""Behaviour policies: who acts in the environment while preference data is collected.

A behaviour policy is used one episode at a time: :meth:`BehaviourPolicy.reset` is called at the
start of each episode with that episode's random generator (so episodes are reproducible whatever
worker runs them) and returns the episode's parameters (recorded in the dataset); calling the
policy maps an observation to an action.

- :class:`PerturbedExpert` (the default for Meta-World): the scripted expert acting on a per-episode
  offset of the object and goal positions it sees, plus Gaussian action noise. The offset's length
  (the *strength*) is drawn per episode from a range, so the quality of the episodes varies
  continuously from near-expert to useless; BC on all of it cannot average the mistakes away
  because each episode is consistently wrong about where things are. :data:`CALIBRATED_STRENGTH`
  (a column of :data:`sb3_cpl.envs.metaworld.PAPER_TASK_TABLE`) holds ranges measured to give 30–60% behaviour
  success on the paper's tasks.
- :class:`PolicyBehaviour`: any SB3 model (anything with ``predict``) or callable ``obs -> action``,
  with optional Gaussian action noise.

Where the distribution of the action is known, a behaviour sets ``last_log_prob`` after each call: the
log-likelihood of the action it returned (:func:`sb3_cpl.distributions.clipped_gaussian_log_prob_np` for
Gaussian noise clipped to the bounds, the uniform density for ``random``); ``collect`` stores it as the
dataset's ``behaviour_log_prob``. It stays None where the distribution is unknown (no noise on a deterministic
policy: a point mass; an SB3 model sampling its own actions).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from sb3_cpl.distributions import clipped_gaussian_log_prob_np as clipped_gaussian_log_prob
from sb3_cpl.distributions import uniform_log_prob

# the calibration is a column of the Meta-World task table; CALIBRATED_STRENGTH is that one dict (re-exported)
from sb3_cpl.envs.metaworld import (
    CALIBRATED_STRENGTH,
    DEFAULT_STRENGTH,
    HARD_OFFSET,
    HARD_OFFSET_FROM,
    OBS_GOAL,
    OBS_OBJECT_SLOTS,
    ScriptedExpert,
    resolve_task,
)

DEFAULT_ACTION_NOISE = 0.3

PolicyLike = Callable[[np.ndarray], np.ndarray] | Any


class BehaviourPolicy:
    """Base class: one episode at a time, ``reset(rng)`` then ``policy(obs) -> action``."""

    name = "behaviour"
    #: ``(action, mean, std, low, high)`` when the last action was drawn from a Gaussian clipped to the bounds (None
    #: otherwise): its likelihood is then computed only when asked for, and ``collect`` computes an episode's in one
    #: vectorized call at the episode's end instead of one small call per step
    last_gaussian: tuple[np.ndarray, np.ndarray, float, Any, Any] | None = None
    _last_log_prob: float | None = None

    @property
    def last_log_prob(self) -> float | None:
        """Log-likelihood of the last action returned, where the behaviour knows it (None: unknown)."""
        g = self.last_gaussian
        if g is not None:
            return float(clipped_gaussian_log_prob(*g))
        return self._last_log_prob

    @last_log_prob.setter
    def last_log_prob(self, value: float | None) -> None:
        self.last_gaussian = None
        self._last_log_prob = value

    def reset(self, rng: np.random.Generator) -> dict[str, float]:
        """Start an episode.

        :param rng: the episode's random generator (use it for all randomness of the episode)
        :return: the episode's parameters (JSON-serialisable numbers), recorded in the dataset
        """
        self._rng = rng
        return {}

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def log_prob(self, obs: np.ndarray, action: np.ndarray) -> float | None:
        """Log-likelihood of ``action`` at ``obs`` under the current episode's parameters (set by :meth:`reset`),
        the quantity ``last_log_prob`` reports for the action the behaviour took; None where it is unknown.

        :param obs: the observation the behaviour acted on
        :param action: a (stored) action
        """
        return None

    def config(self) -> dict[str, Any]:
        """The parameters that define this behaviour (recorded in the dataset's metadata)."""
        return {"type": self.name}


#: the indices of each object slot of the observation (4 x 7) and of its position (4 x 3), for ``perceived``
_SLOT_INDEX = np.array([np.arange(start, end) for start, end in OBS_OBJECT_SLOTS])
_SLOT_POSITION = _SLOT_INDEX[:, :3]


def _unit_vector(rng: np.random.Generator, dim: int = 3) -> np.ndarray:
    v = rng.standard_normal(dim)
    return v / max(float(np.linalg.norm(v)), 1e-12)


class PerturbedExpert(BehaviourPolicy):
    """Meta-World's scripted expert misled about where the object and the goal are, plus action noise.

    Each episode draws a strength ``s ~ U(strength)`` and two independent random directions; the
    expert sees the object position(s) shifted by ``s * u_object`` and the goal shifted by
    ``s * u_goal`` (in both frames of the observation). Gaussian noise of std ``action_noise`` is
    added to its actions, which are then clipped to [-1, 1]. With ``action_noise > 0`` each action's
    ``last_log_prob`` is its clipped-Gaussian log-likelihood around the misled expert's action (given the episode's
    offsets, which the behaviour knows).

    :param env_id: Meta-World task id (``-v2`` aliases allowed)
    :param strength: (low, high) range of the per-episode offset length in metres; None uses
        :data:`CALIBRATED_STRENGTH` for the task (or :data:`DEFAULT_STRENGTH`, with a warning)
    :param action_noise: std of the Gaussian action noise
    :param perturb_goal: also shift the goal the expert sees
    :param direction: a fixed direction (3 numbers, normalised here) of both offsets in every episode, instead of
        two random directions per episode. Random offsets cancel out over episodes, so BC on all the data recovers
        the expert; a fixed direction is a *systematic* error that averaging keeps (the ``hard`` preset's poor
        component, [fair])
    :param offset_from: the episode step from which the offsets apply (before it the expert sees the true
        positions): a behaviour that starts right and goes wrong later shares its early states with good data, so BC
        on all the data averages the two where they meet (door-open's ``hard`` poor component). 0: from the start
    """

    name = "perturbed-expert"

    def __init__(
        self,
        env_id: str,
        strength: tuple[float, float] | None = None,
        action_noise: float = DEFAULT_ACTION_NOISE,
        perturb_goal: bool = True,
        direction: Sequence[float] | None = None,
        offset_from: int = 0,
    ) -> None:
        self.env_id = resolve_task(env_id)
        if isinstance(offset_from, bool) or int(offset_from) != offset_from or offset_from < 0:
            raise ValueError(f"offset_from must be an integer >= 0 (an episode step), got {offset_from!r}")
        self.offset_from = int(offset_from)
        self._step = 0
        self.direction: np.ndarray | None = None
        if direction is not None:
            d = np.asarray(direction, dtype=np.float64).reshape(-1)
            norm = float(np.linalg.norm(d)) if d.shape == (3,) and np.isfinite(d).all() else 0.0
            if norm == 0.0:
                raise ValueError(f"direction must be 3 finite numbers, not all zero, got {direction!r}")
            self.direction = d / norm
        if strength is None:
            if self.env_id in CALIBRATED_STRENGTH:
                strength = CALIBRATED_STRENGTH[self.env_id]
            else:
                warnings.warn(
                    f"{self.env_id}: no calibrated perturbation strength; using {DEFAULT_STRENGTH} "
                    "(check the behaviour success rate in the dataset's metadata)",
                    UserWarning,
                    stacklevel=2,
                )
                strength = DEFAULT_STRENGTH
        lo, hi = (float(x) for x in strength)
        if not 0.0 <= lo <= hi:
            raise ValueError(f"strength must be a range (low, high) with 0 <= low <= high, got {strength!r}")
        if not (math.isfinite(action_noise) and action_noise >= 0):
            raise ValueError(f"action_noise must be a finite number >= 0, got {action_noise}")
        self.strength = (lo, hi)
        self.action_noise = float(action_noise)
        self.perturb_goal = bool(perturb_goal)
        self.expert = ScriptedExpert(self.env_id)
        self._rng = np.random.default_rng(0)
        self._obj_offset = np.zeros(3)
        self._goal_offset = np.zeros(3)

    def reset(self, rng: np.random.Generator) -> dict[str, float]:
        self._rng = rng
        self._step = 0
        s = float(rng.uniform(*self.strength))
        if self.direction is None:
            self._obj_offset = s * _unit_vector(rng)
            self._goal_offset = s * _unit_vector(rng) if self.perturb_goal else np.zeros(3)
        else:
            self._obj_offset = s * self.direction
            self._goal_offset = s * self.direction if self.perturb_goal else np.zeros(3)
        return {"strength": s}

    def perceived(self, obs: np.ndarray) -> np.ndarray:
        """The observation as the misled expert sees it.

        :param obs: the true 39-dim observation
        """
        seen = np.array(obs, dtype=np.float64, copy=True)
        if self._step < self.offset_from:
            return seen
        present = seen[_SLOT_INDEX].any(axis=1, keepdims=True)  # padded (absent) object slots stay zero
        seen[_SLOT_POSITION] += present * self._obj_offset
        seen[OBS_GOAL] += self._goal_offset
        return seen

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        mean = self.expert(self.perceived(obs))
        self._step += 1
        action = mean
        if self.action_noise > 0:
            action = mean + self.action_noise * self._rng.standard_normal(mean.shape)
        action = np.minimum(np.maximum(action, -1.0), 1.0).astype(np.float32)  # np.clip's values, cheaper per call
        self.last_log_prob = None
        if self.action_noise > 0:
            self.last_gaussian = (action, mean, self.action_noise, -1.0, 1.0)
        return action

    def log_prob(self, obs: np.ndarray, action: np.ndarray) -> float | None:
        if self.action_noise <= 0:
            return None
        if self.offset_from > 0:  # what the expert saw depends on the step, which the observation does not hold
            raise ValueError(f"log_prob of a perturbed expert with offset_from={self.offset_from} needs the episode step")
        mean = self.expert(self.perceived(obs))
        return float(clipped_gaussian_log_prob(np.asarray(action), mean, self.action_noise, -1.0, 1.0))

    def config(self) -> dict[str, Any]:
        return {
            "type": self.name,
            "env_id": self.env_id,
            "strength": list(self.strength),
            "action_noise": self.action_noise,
            "perturb_goal": self.perturb_goal,
            **({} if self.direction is None else {"direction": self.direction.tolist()}),
            **({} if self.offset_from == 0 else {"offset_from": self.offset_from}),
            "expert": "metaworld.policies." + type(self.expert._policy).__name__,
        }


class PolicyBehaviour(BehaviourPolicy):
    """Any SB3 model (``predict``) or callable ``obs -> action``, with optional Gaussian action noise.

    ``last_log_prob`` is the clipped-Gaussian log-likelihood of each action when ``action_noise > 0`` and the policy
    itself is deterministic (``predict`` with ``deterministic=True``, or a policy marked ``is_deterministic = True``
    such as :class:`~sb3_cpl.envs.metaworld.ScriptedExpert`); None otherwise.

    :param policy: an object with SB3's ``predict(obs, deterministic=...)`` or a callable
    :param action_noise: std of Gaussian noise added to the actions (then clipped to ``low``/``high``)
    :param deterministic: passed to ``predict``
    :param low: lower action bound for clipping (None: no clipping; ``"env"``, the default: the env's, which
        ``collect`` binds; -1 until then)
    :param high: upper action bound for clipping (None: no clipping; ``"env"``: the env's, as ``low``)
    :param name: a description recorded in the metadata (default: the policy's class name)
    """

    name = "policy"

    def __init__(
        self,
        policy: PolicyLike,
        action_noise: float = 0.0,
        deterministic: bool = False,
        low: float | np.ndarray | str | None = "env",
        high: float | np.ndarray | str | None = "env",
        name: str | None = None,
    ) -> None:
        for bound, value in (("low", low), ("high", high)):
            if isinstance(value, str) and value != "env":
                raise ValueError(f"{bound} must be a number, an array, None or 'env', got {value!r}")
        if not (hasattr(policy, "predict") or callable(policy)):
            raise TypeError(
                f"the behaviour policy must have .predict (an SB3 model) or be callable, got {type(policy).__name__}"
            )
        if action_noise < 0:
            raise ValueError(f"action_noise must be >= 0, got {action_noise}")
        self.policy = policy
        self.action_noise = float(action_noise)
        self.deterministic = bool(deterministic)
        self._env_bounds = (isinstance(low, str), isinstance(high, str))  # to be taken from the env (bind)
        self.low: float | np.ndarray | None = -1.0 if isinstance(low, str) else low
        self.high: float | np.ndarray | None = 1.0 if isinstance(high, str) else high
        self.description = name or type(policy).__name__
        self._rng = np.random.default_rng(0)

    def bind(self, action_space: Any) -> None:
        """Clip to the env's action bounds where ``low`` / ``high`` were left to the env (a Box space only).

        :param action_space: the env's action space
        """
        if hasattr(action_space, "low"):
            if self._env_bounds[0]:
                self.low = np.asarray(action_space.low, dtype=np.float64)
            if self._env_bounds[1]:
                self.high = np.asarray(action_space.high, dtype=np.float64)

    def reset(self, rng: np.random.Generator) -> dict[str, float]:
        self._rng = rng
        seed_fn = getattr(self.policy, "set_random_seed", None)
        if callable(seed_fn):  # SB3 models: make the policy's own sampling follow the episode's seed
            seed_fn(int(rng.integers(2**31)))
        return {}

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if hasattr(self.policy, "predict"):
            action, _ = self.policy.predict(obs, deterministic=self.deterministic)
        else:
            action = self.policy(obs)
        action = np.asarray(action)
        mean = action
        noisy = self.action_noise > 0 and np.issubdtype(action.dtype, np.floating)
        if noisy:
            action = action + self.action_noise * self._rng.standard_normal(action.shape)
        if np.issubdtype(action.dtype, np.floating):
            if self.low is not None or self.high is not None:
                action = np.clip(action, self.low, self.high)
            action = action.astype(np.float32)
        self.last_log_prob = None
        if noisy and self._deterministic_policy:
            self.last_gaussian = (action, mean, self.action_noise, self.low, self.high)
        return action

    def log_prob(self, obs: np.ndarray, action: np.ndarray) -> float | None:
        if not (self.action_noise > 0 and self._deterministic_policy):
            return None
        if hasattr(self.policy, "predict"):
            mean, _ = self.policy.predict(obs, deterministic=self.deterministic)
        else:
            mean = self.policy(obs)
        return float(clipped_gaussian_log_prob(np.asarray(action), np.asarray(mean), self.action_noise, self.low, self.high))

    @property
    def _deterministic_policy(self) -> bool:
        """Whether the wrapped policy's own output is a function of the observation (no sampling of its own)."""
        if getattr(self.policy, "is_deterministic", False):
            return True
        return hasattr(self.policy, "predict") and self.deterministic

    def config(self) -> dict[str, Any]:
        return {
            "type": self.name,
            "policy": self.description,
            "action_noise": self.action_noise,
            "deterministic": self.deterministic,
            "low": _bound_json(self.low),
            "high": _bound_json(self.high),
        }


def _bound_json(value: float | np.ndarray | None) -> float | list[float] | None:
    """A clipping bound as JSON (one number when every dimension has the same one)."""
    if value is None:
        return None
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0 or np.all(arr == arr.flat[0]):
        return float(arr.flat[0])
    return [float(x) for x in arr.ravel()]


def default_mix(env_id: str) -> list[dict[str, Any]]:
    """The two components of the ``mixed`` preset for a task, from its calibrated strength range ``(lo, hi)``:
    ``good`` = offsets in ``(0, hi / 2)`` with action noise 0.1, ``poor`` = offsets in ``(hi, 2 hi)`` with noise 0.5.

    :param env_id: Meta-World task id
    """
    hi = float(CALIBRATED_STRENGTH.get(resolve_task(env_id), DEFAULT_STRENGTH)[1])
    return [
        {"strength": [0.0, 0.5 * hi], "action_noise": 0.1},
        {"strength": [hi, 2.0 * hi], "action_noise": 0.5},
    ]


def hard_mix(env_id: str) -> list[dict[str, Any]]:
    """The two components of the ``hard`` preset for a task ([fair]: data where BC on all of it stays well below BC
    on its best segments): ``good`` = random offsets in ``(0, hi / 2)`` with action noise 0.3, ``poor`` = the task's
    fixed offset :data:`~sb3_cpl.envs.metaworld.HARD_OFFSET` (the same in every episode) with action noise 0.3.

    Why a fixed offset: random per-episode offsets are zero-mean, so BC on all the data averages them out and
    recovers something close to the expert (``dense``: BC on all 60% = BC on the best 20% on door-open). A fixed
    offset is a systematic error that averaging keeps, while the good half still holds segments worth imitating.
    Where the table gives a step :data:`~sb3_cpl.envs.metaworld.HARD_OFFSET_FROM` (door-open), the poor component
    sees the offset only from that step on: it starts like the good half and goes wrong where the task is decided,
    so the two share states and BC on all the data averages them there. Tasks without a row get ``(2 hi, 0, 0)``.

    :param env_id: Meta-World task id
    """
    task = resolve_task(env_id)
    hi = float(CALIBRATED_STRENGTH.get(task, DEFAULT_STRENGTH)[1])
    offset = np.asarray(HARD_OFFSET.get(task, (2.0 * hi, 0.0, 0.0)), dtype=np.float64)
    length = float(np.linalg.norm(offset))
    poor: dict[str, Any] = {"strength": [length, length], "action_noise": DEFAULT_ACTION_NOISE}
    poor["direction"] = (offset / length).tolist()
    if HARD_OFFSET_FROM.get(task, 0):
        poor["offset_from"] = int(HARD_OFFSET_FROM[task])
    return [{"strength": [0.0, 0.5 * hi], "action_noise": DEFAULT_ACTION_NOISE}, poor]


#: The named two-behaviour recipes of :class:`PerturbedExpertMix` (the ``mixed`` and ``hard`` presets).
MIX_RECIPES: dict[str, Callable[[str], list[dict[str, Any]]]] = {"mixed": default_mix, "hard": hard_mix}


class PerturbedExpertMix(BehaviourPolicy):
    """Episodes from one of several :class:`PerturbedExpert` behaviours of different quality (the "mixed behaviour"
    data of PPL's heterogeneous setting): each episode draws its component with probabilities ``weights`` and keeps
    it; ``last_log_prob`` is that component's (each segment is labelled with its own policy's likelihood). The
    episode's ``component`` index is recorded with its other parameters.

    :param env_id: Meta-World task id
    :param components: keyword arguments of each :class:`PerturbedExpert` (``strength``, ``action_noise``,
        ``direction``, ...); None: the ``recipe``'s
    :param weights: probability of each component (None: equal)
    :param recipe: the components when none are given: ``mixed`` (:func:`default_mix`) or ``hard`` (:func:`hard_mix`)
    """

    name = "perturbed-expert-mix"

    def __init__(
        self,
        env_id: str,
        components: list[dict[str, Any]] | None = None,
        weights: list[float] | None = None,
        recipe: str = "mixed",
    ) -> None:
        self.env_id = resolve_task(env_id)
        if recipe not in MIX_RECIPES:
            raise ValueError(f"unknown recipe {recipe!r} (choose one of {', '.join(MIX_RECIPES)})")
        specs = MIX_RECIPES[recipe](self.env_id) if components is None else [dict(c) for c in components]
        if len(specs) < 1:
            raise ValueError("components must hold at least one behaviour")
        w = np.full(len(specs), 1.0 / len(specs)) if weights is None else np.asarray(weights, dtype=np.float64)
        if w.shape != (len(specs),) or (w < 0).any() or not np.isclose(w.sum(), 1.0):
            raise ValueError(f"weights must be {len(specs)} probabilities summing to 1, got {weights!r}")
        self.specs = specs
        self.weights = w
        self.components = [
            PerturbedExpert(self.env_id, **{**c, "strength": None if c.get("strength") is None else tuple(c["strength"])})
            for c in specs
        ]
        self._active = self.components[0]

    def reset(self, rng: np.random.Generator) -> dict[str, float]:
        self._rng = rng
        k = int(rng.choice(len(self.components), p=self.weights))
        self._active = self.components[k]
        return {"component": float(k), **self._active.reset(rng)}

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        action = self._active(obs)
        self.last_log_prob = self._active._last_log_prob
        self.last_gaussian = self._active.last_gaussian
        return action

    def log_prob(self, obs: np.ndarray, action: np.ndarray) -> float | None:
        return self._active.log_prob(obs, action)

    def config(self) -> dict[str, Any]:
        return {
            "type": self.name,
            "env_id": self.env_id,
            "components": [c.config() for c in self.components],
            "weights": self.weights.tolist(),
        }


BEHAVIOURS = ("perturbed-expert", "perturbed-expert-mix", "expert", "random")


def make_behaviour(
    behaviour: str | BehaviourPolicy | PolicyLike,
    env_id: str,
    params: Mapping[str, Any] | None = None,
) -> BehaviourPolicy:
    """Build a behaviour policy from a name, an SB3 model, a callable or a :class:`BehaviourPolicy`.

    Names: ``perturbed-expert`` (:class:`PerturbedExpert`; params ``strength``, ``action_noise``,
    ``perturb_goal``), ``perturbed-expert-mix`` (:class:`PerturbedExpertMix`; params ``components``,
    ``weights``, ``recipe``), ``expert`` (the scripted expert with optional ``action_noise``), ``random`` (uniform actions
    in [-1, 1]).

    :param behaviour: the name or the policy
    :param env_id: the environment (Meta-World task id for the expert-based behaviours)
    :param params: keyword arguments of the named behaviour, or of :class:`PolicyBehaviour`
    """
    kw = dict(params or {})
    if isinstance(behaviour, BehaviourPolicy):
        if kw:
            raise ValueError(f"behaviour parameters {sorted(kw)} cannot be applied to a ready BehaviourPolicy")
        return behaviour
    if isinstance(behaviour, str):
        if behaviour == "perturbed-expert":
            if "strength" in kw and kw["strength"] is not None:
                kw["strength"] = tuple(kw["strength"])
            return PerturbedExpert(env_id, **kw)
        if behaviour == "perturbed-expert-mix":
            return PerturbedExpertMix(env_id, **kw)
        if behaviour == "expert":
            expert = ScriptedExpert(env_id)
            return PolicyBehaviour(expert, name=f"scripted-expert:{expert.env_id}", **kw)
        if behaviour == "random":
            return RandomBehaviour(**kw)
        import difflib

        close = difflib.get_close_matches(behaviour, BEHAVIOURS, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ValueError(f"unknown behaviour {behaviour!r}{hint} (choose one of {', '.join(BEHAVIOURS)}, or pass a policy)")
    return PolicyBehaviour(behaviour, **kw)


class RandomBehaviour(BehaviourPolicy):
    """Uniform random actions from the env's action space (``collect`` binds it), or in ``[low, high]^action_dim``.

    :param action_dim: action dimension; default: the env's (4 when never bound to an env)
    :param low: lower bound (default: the env's, -1 when never bound)
    :param high: upper bound (default: the env's, 1 when never bound)
    """

    name = "random"

    def __init__(self, action_dim: int | None = None, low: float | None = None, high: float | None = None) -> None:
        self._given = {"action_dim": action_dim, "low": low, "high": high}
        self.action_dim = 4 if action_dim is None else int(action_dim)
        self.low = -1.0 if low is None else float(low)
        self.high = 1.0 if high is None else float(high)
        self.action_space: Any = None
        self._rng = np.random.default_rng(0)

    def bind(self, action_space: Any) -> None:
        """Sample ``action_space`` (a Box or Discrete space); a given ``low`` / ``high`` still applies.

        :param action_space: the env's action space
        :raises ValueError: when a given ``action_dim`` does not fit it
        """
        from gymnasium import spaces

        if isinstance(action_space, spaces.Box):
            dim = int(np.prod(action_space.shape))
            given = self._given["action_dim"]
            if given is not None and int(given) != dim:
                raise ValueError(f"random behaviour: action_dim={given} but the env's actions are {action_space}")
            self.action_dim = dim
        elif not isinstance(action_space, spaces.Discrete):
            raise ValueError(f"random behaviour: unsupported action space {action_space} (Box or Discrete)")
        self.action_space = action_space

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        space = self.action_space
        if space is None:
            self.last_log_prob = uniform_log_prob(self.low, self.high, self.action_dim)
            return self._rng.uniform(self.low, self.high, size=self.action_dim).astype(np.float32)
        if not hasattr(space, "low"):  # Discrete
            self.last_log_prob = -float(np.log(int(space.n)))
            return np.asarray(int(space.start) + int(self._rng.integers(int(space.n))))
        low, high = self._box_bounds()
        self.last_log_prob = uniform_log_prob(low, high, int(np.prod(space.shape)))
        return self._rng.uniform(low, high, size=space.shape).astype(space.dtype)

    def log_prob(self, obs: np.ndarray, action: np.ndarray) -> float | None:
        space = self.action_space
        if space is None:
            return uniform_log_prob(self.low, self.high, self.action_dim)
        if not hasattr(space, "low"):
            return -float(np.log(int(space.n)))
        low, high = self._box_bounds()
        return uniform_log_prob(low, high, int(np.prod(space.shape)))

    def _box_bounds(self) -> tuple[Any, Any]:
        """The bounds actions are drawn from in a bound Box space: the given ones, else the space's (finite ones;
        -1 / 1 where the space is unbounded)."""
        space: Any = self.action_space
        low = np.where(np.isfinite(space.low), space.low, -1.0) if self._given["low"] is None else self.low
        high = np.where(np.isfinite(space.high), space.high, 1.0) if self._given["high"] is None else self.high
        return low, high

    def config(self) -> dict[str, Any]:
        low: Any = self.low
        high: Any = self.high
        space = self.action_space
        if space is not None and hasattr(space, "low"):  # the bounds the actions are drawn from, once bound
            low, high = (_bound_json(b) for b in self._box_bounds())
        out: dict[str, Any] = {"type": self.name, "action_dim": self.action_dim, "low": low, "high": high}
        if space is not None:
            out["action_space"] = str(space)
        return out


def episode_log_probs(steps: list[Any]) -> list[float] | None:
    """The log-likelihoods of an episode's actions from what the behaviour stated at each step (``last_gaussian``
    where set, else ``last_log_prob``); None when one of them is unknown.

    The clipped-Gaussian steps of one noise level and bounds (the usual case: one behaviour for the whole episode)
    go through :func:`~sb3_cpl.distributions.clipped_gaussian_log_prob_np` in one call on the stacked arrays;
    it is elementwise before its sum over the action dimensions, so each value equals the per-step call's.

    :param steps: per step, a ``(action, mean, std, low, high)`` tuple or a float (or None: unknown)
    """
    if any(step is None for step in steps):
        return None
    out = [float("nan") if isinstance(step, tuple) else float(step) for step in steps]
    gauss = [i for i, step in enumerate(steps) if isinstance(step, tuple)]
    if not gauss:
        return out
    first = steps[gauss[0]]

    def same_spec(step: tuple[Any, ...]) -> bool:
        return all(x is y or np.array_equal(x, y) for x, y in zip(step[2:], first[2:], strict=True))

    if all(same_spec(steps[i]) for i in gauss):
        actions = np.stack([np.asarray(steps[i][0]) for i in gauss])
        means = np.stack([np.asarray(steps[i][1]) for i in gauss])
        values = clipped_gaussian_log_prob(actions, means, *first[2:])
        for i, v in zip(gauss, values.tolist(), strict=True):
            out[i] = v
    else:
        for i in gauss:
            out[i] = float(clipped_gaussian_log_prob(*steps[i]))
    return out
