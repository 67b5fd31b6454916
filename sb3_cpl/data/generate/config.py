"""What a generated dataset is made of: :class:`CollectConfig` (every generation parameter, the cache key) and
the paper's :data:`PRESETS`.

Presets follow the CPL paper: ``dense`` keeps 2,500 scored segments without pairs (CPL's ``rank`` mode samples
pairs from the scores at every batch), ``sparse`` holds 20,000 segments in 10,000 fixed labelled pairs. ``mixed``
is ``dense`` collected by two behaviours of different quality (PPL's heterogeneous data; Meta-World:
:class:`~sb3_cpl.data.generate.behaviour.PerturbedExpertMix`, half the episodes each). ``hard`` is ``dense``
collected by a good behaviour and one with a *systematic* error, the same offset in every episode
(:func:`~sb3_cpl.data.generate.behaviour.hard_mix`), so that BC on all the data cannot average the errors out
([fair]'s criterion: BC on the best 20% of segments well above BC on all of it); ``hard-sparse`` is ``hard``'s
behaviours and teacher at ``sparse``'s sizes. The paper
drew one segment from each of 2,500 (dense) episodes; by default we draw 5 segments from each of 500 (dense) or 10
from each of 2,000 (sparse) episodes, which costs a fifth of the simulation and keeps the segments spread over many
episodes (``n_episodes`` overrides it).
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
from collections.abc import Mapping
from typing import Any

import numpy as np

from sb3_cpl.data.generate.behaviour import CALIBRATED_STRENGTH, DEFAULT_ACTION_NOISE, DEFAULT_STRENGTH
from sb3_cpl.data.generate.teachers import check_label_noise, check_teacher
from sb3_cpl.envs.image import IMAGE_DEFAULTS, image_options
from sb3_cpl.envs.metaworld import HARD_OFFSET, HARD_OFFSET_FROM, is_metaworld, parse_env_id, resolve_task, split_image_id
from sb3_cpl.envs.registry import check_env_id

#: Bump when a change makes the same parameters generate different data (invalidates caches).
#: 2: every dataset of an env with ``get_sim_state`` (Meta-World) holds ``sim_state``.
#: 3: datasets of behaviours with a known action distribution hold ``behaviour_log_prob``.
GENERATOR_VERSION = 3

#: The paper's dataset sizes (see the module docstring for the number of episodes).
PRESETS: dict[str, dict[str, Any]] = {
    "dense": {"n_segments": 2500, "n_pairs": 0, "n_episodes": 500},
    "sparse": {"n_segments": 20000, "n_pairs": 10000, "n_episodes": 2000},
    "mixed": {
        "n_segments": 2500,
        "n_pairs": 0,
        "n_episodes": 500,
        "behaviour": "perturbed-expert-mix",
        # as ``hard``: with the tail bootstrap 11.6% of drawer-open's best fifth by regret came from the poor half
        # (0.2% by return; the benchmark notebook's section 14.3, docs/notes/2026-12-notebook-toy-algos.md)
        "bootstrap_tail": False,
    },
    "hard": {
        "n_segments": 2500,
        "n_pairs": 0,
        "n_episodes": 500,
        "behaviour": "perturbed-expert-mix",
        "behaviour_params": {"recipe": "hard"},
        # V* from the 100-step expert rollout alone: the tail bootstrap ranks the poor half's segments near a
        # high-reward state among the best (sweep-into: 49% of the best fifth by regret vs 4% without; [fair])
        "bootstrap_tail": False,
    },
}
#: ``hard``'s behaviours and teacher at ``sparse``'s sizes: the table v2's sparse column, which then differs from its
#: main columns only in the labels (20,000 segments in 10,000 fixed pairs instead of 2,500 scored ones)
PRESETS["hard-sparse"] = {**PRESETS["hard"], **PRESETS["sparse"]}


def build_env_id(env_id: str) -> str:
    """The id to build: Meta-World names resolved to ``-v3`` (``-v2`` warns once), others checked with
    :func:`sb3_cpl.envs.registry.check_env_id` (unknown ids raise naming the closest registered ones).

    :param env_id: a state env id (image ids are split off by :meth:`CollectConfig.from_preset`)
    """
    parsed = parse_env_id(env_id)
    if parsed is not None and parsed.image:
        raise ValueError(
            f"{env_id!r} is an image id: build the config with CollectConfig.from_preset({env_id!r}), which sets "
            f"env_id={parsed.state_id!r} and image=..."
        )
    return resolve_task(env_id) if parsed is not None else check_env_id(env_id)


@dataclasses.dataclass
class CollectConfig:
    """Every parameter that determines a generated dataset (hashed by the dataset cache).

    :param env_id: gymnasium id (Meta-World ``-v2`` aliases are resolved to ``-v3``)
    :param preset: ``dense``, ``sparse``, ``mixed``, ``hard`` or ``hard-sparse`` (:data:`PRESETS`): the name of the
        preset the fields come from. :meth:`from_preset` applies a preset's fields; the constructor takes the fields as
        given and records the name only
    :param teacher: ``regret`` or ``return``
    :param seed: seed of everything
    :param n_segments: number of segments N
    :param n_pairs: number of labelled pairs M (0: scores only)
    :param n_episodes: number of behaviour episodes
    :param segment_length: steps per segment L
    :param episode_length: steps per episode (Meta-World option; ``max_episode_steps`` otherwise); None: env default
    :param env_kwargs: more keyword arguments of ``gym.make`` (Meta-World: ``reward``, ``random_hand_init``, ...)
    :param behaviour: behaviour name (``perturbed-expert``, ``expert``, ``random``) or a description of a policy object
    :param behaviour_params: keyword arguments of the behaviour (e.g. ``strength``, ``action_noise``)
    :param gamma: discount of both teachers
    :param horizon: expert rollout length H for ``V*`` (regret teacher)
    :param bootstrap_tail: add ``gamma^H r_{H-1} / (1 - gamma)`` to the expert's value (regret teacher; the ``hard``
        and ``mixed`` presets turn it off)
    :param temperature: Bradley-Terry temperature of the labels (0: hard labels)
    :param mistake_rate: probability of flipping a label
    :param tie_tolerance: score differences up to this are labelled 0.5
    :param value_source: where the regret teacher's ``V*`` comes from: ``expert`` rollouts or ``critic:<model class>``
    :param image: image observations (:data:`sb3_cpl.envs.image.IMAGE_DEFAULTS` and overrides): the segment frames
        are rendered from the saved simulator states; None for state observations. Set from an image id
        (``drawer-open-image-v3``) or ``image=...``
    """

    env_id: str
    preset: str = "dense"
    teacher: str = "regret"
    seed: int = 0
    n_segments: int = 2500
    n_pairs: int = 0
    n_episodes: int = 500
    segment_length: int = 64
    episode_length: int | None = 250
    env_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    behaviour: str = "perturbed-expert"
    behaviour_params: dict[str, Any] = dataclasses.field(default_factory=dict)
    gamma: float = 0.99
    horizon: int = 100
    bootstrap_tail: bool = True
    temperature: float = 0.0
    mistake_rate: float = 0.0
    tie_tolerance: float = 0.0
    value_source: str = "expert"
    image: dict[str, Any] | None = None

    @classmethod
    def from_preset(cls, env_id: str, preset: str = "dense", **overrides: Any) -> CollectConfig:
        """A configuration from a preset, with overrides (None values are ignored).

        :param env_id: gymnasium id
        :param preset: a key of :data:`PRESETS` (``dense``, ``sparse``, ``mixed``, ``hard``, ``hard-sparse``)
        :param overrides: any other field
        """
        if preset not in PRESETS:
            close = difflib.get_close_matches(preset, PRESETS, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(f"unknown preset {preset!r}{hint} (choose one of {', '.join(PRESETS)})")
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - fields)
        if unknown:
            raise TypeError(f"unknown collect parameter(s) {', '.join(unknown)} (known: {', '.join(sorted(fields))})")
        kw: dict[str, Any] = {**PRESETS[preset], **{k: v for k, v in overrides.items() if v is not None}}
        # the preset's behaviour parameters (``hard``: its recipe) stay unless overridden one by one, and belong to
        # the preset's behaviour only: another behaviour starts from its own defaults
        own = kw.get("behaviour", "perturbed-expert") == PRESETS[preset].get("behaviour", "perturbed-expert")
        preset_params = PRESETS[preset].get("behaviour_params", {}) if own else {}
        kw["behaviour_params"] = {**preset_params, **(overrides.get("behaviour_params") or {})}
        if kw.get("behaviour") == "perturbed-expert-mix":
            one = sorted({"strength", "action_noise"} & set(kw["behaviour_params"]))
            if one:
                raise ValueError(
                    f"the {preset} preset mixes several perturbed experts: {', '.join(one)} (--strength / "
                    "--action-noise) set one expert's; give --behaviour perturbed-expert, or the mix's components "
                    "in --behaviour-params"
                )
        env_id, kw["image"], kw["env_kwargs"] = _image_request(env_id, kw.get("image"), kw.get("env_kwargs"))
        if "episode_length" not in kw:
            kw["episode_length"] = 250 if is_metaworld(env_id) else None
        cfg = cls(env_id=build_env_id(env_id), preset=preset, **kw)
        cfg.validate()
        return cfg

    def validate(self) -> None:
        """Raise a ValueError naming the first bad parameter."""
        check_teacher(self.teacher)
        if self.preset not in PRESETS:
            raise ValueError(f"unknown preset {self.preset!r} (choose one of {', '.join(PRESETS)})")
        for name in ("seed", "n_segments", "n_episodes", "segment_length", "horizon", "n_pairs"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f"{name} must be a whole number, got {value!r}")
        for name in ("n_segments", "n_episodes", "segment_length", "horizon"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.n_pairs < 0:
            raise ValueError(f"n_pairs must be >= 0, got {self.n_pairs}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        for key in ("episode_length", "max_episode_steps"):
            if key in self.env_kwargs:
                raise ValueError(f"env_kwargs[{key!r}]: give the episode length as episode_length= (it would be overridden)")
        if self.episode_length is not None and self.episode_length < self.segment_length:
            raise ValueError(
                f"episode_length={self.episode_length} is shorter than segment_length={self.segment_length}: no segment fits"
            )
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1], got {self.gamma}")
        if self.bootstrap_tail and self.gamma >= 1.0 and self.teacher == "regret":
            raise ValueError("bootstrap_tail needs gamma < 1")
        check_label_noise(self.temperature, self.mistake_rate, self.tie_tolerance)
        if self.n_pairs == 0 and (self.temperature > 0 or self.mistake_rate > 0):
            raise ValueError(
                "temperature and mistake_rate make the labels of pairs noisy, and n_pairs=0 stores scores only "
                "(no labels): set n_pairs or leave them at 0"
            )
        if self.n_pairs > 0 and self.n_segments < 2:
            raise ValueError("pairs need at least 2 segments")
        if self.image is not None and not is_metaworld(self.env_id):
            raise ValueError(f"image observations are rendered for Meta-World tasks only, not {self.env_id!r}")

    def to_dict(self) -> dict[str, Any]:
        """The parameters as a JSON-serialisable dict (without ``image`` for state observations, so the cache
        keys of state datasets are those from before image support)."""
        d = json.loads(json.dumps(dataclasses.asdict(self), default=_json_default))
        if d.get("image") is None:
            d.pop("image", None)
        return d

    def key(self) -> str:
        """A hash of all generation parameters and the generator version (the cache key)."""
        content: dict[str, Any] = {"config": self.to_dict(), "generator_version": GENERATOR_VERSION}
        if self.behaviour in ("perturbed-expert", "perturbed-expert-mix"):  # run-time defaults are part of the data
            content["behaviour_defaults"] = {
                "strength": list(CALIBRATED_STRENGTH.get(self.env_id, DEFAULT_STRENGTH)),
                "action_noise": DEFAULT_ACTION_NOISE,
            }
            if self.behaviour_params.get("recipe") == "hard":  # the table's offset (only here: other keys unchanged)
                content["behaviour_defaults"]["hard_offset"] = list(HARD_OFFSET.get(self.env_id, ()))
                if HARD_OFFSET_FROM.get(self.env_id, 0):  # only where set: the other tasks' keys stay
                    content["behaviour_defaults"]["hard_offset_from"] = HARD_OFFSET_FROM[self.env_id]
        blob = json.dumps(content, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _image_request(
    env_id: str, image: Mapping[str, Any] | None, env_kwargs: Mapping[str, Any] | None
) -> tuple[str, dict[str, Any] | None, dict[str, Any]]:
    """(state env id, image options or None, env kwargs without image options) of a request.

    An image id (``drawer-open-image-v3``) or ``image=...`` asks for image observations; image options given
    in ``env_kwargs`` (``frame_stack``, ``width``, ...) move to the image options.
    """
    state_id, is_image = split_image_id(env_id)
    env_kwargs = dict(env_kwargs or {})
    moved = {k: env_kwargs.pop(k) for k in list(env_kwargs) if k in IMAGE_DEFAULTS}
    if not is_image and image is None:
        if moved:
            raise TypeError(f"image option(s) {', '.join(sorted(moved))} need an image env id (e.g. 'drawer-open-image-v3')")
        return env_id, None, env_kwargs
    return state_id, image_options(**{**moved, **dict(image or {})}), env_kwargs


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")
