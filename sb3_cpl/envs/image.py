"""Meta-World from pixels: the CPL paper's image observations, rendered offscreen through MuJoCo.

``gym.make("drawer-open-image-v3")`` (or the paper's name ``drawer-open-image-v2``, which builds the v3 task)
is :class:`~sb3_cpl.envs.metaworld.MetaWorldEnv` with the paper's image observation instead of the
39 numbers:

- 64x64 RGB, channel-first ``uint8``: ``Box(0, 255, (3 * frame_stack, 64, 64))``;
- from the ``corner2`` camera moved as in the paper (field of view 20, position ``(1.5, -0.35, 1.1)``),
  turned upright (MuJoCo renders that camera upside down);
- the goal marker hidden (the goal sites made transparent), so the goal must be inferred from the scene;
- optional frame stacking (``frame_stack=k``: the last ``k`` frames along the channels, oldest first;
  after a reset the first frame fills the stack);
- ``info["state"]`` holds the 39-number state observation.

Every option of :class:`MetaWorldEnv` (episode length, reward, goal mode, ...) works unchanged, as do
:meth:`~MetaWorldEnv.get_sim_state` and :meth:`~MetaWorldEnv.set_sim_state` (which returns the *state*
observation). Image datasets are rendered from the saved simulator states of the segment steps, with the
same :class:`MetaWorldCamera`, so a dataset's frames are exactly the frames this environment shows
(:func:`sb3_cpl.data.generate.collect.collect` with an image id).

Offscreen OpenGL: MuJoCo picks its backend from ``MUJOCO_GL`` when it is first imported: ``egl`` on a GPU
machine, ``osmesa`` on a CPU-only one (software rendering: about 12 frames per second at 64x64 with the
default lighting, ~70 with ``fast_render=True``). When ``MUJOCO_GL`` is unset and MuJoCo not yet imported,
building an image env probes ``egl`` then ``osmesa`` (then ``glfw`` with a display) in a subprocess and sets
``MUJOCO_GL`` to the first that renders (:func:`ensure_offscreen_gl`).
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import os
import subprocess
import sys
import weakref
from collections.abc import Sequence
from typing import Any, TypedDict

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from typing_extensions import Unpack

# the image ids are parsed with the other Meta-World ids in sb3_cpl.envs.metaworld (re-exported here)
from sb3_cpl.envs.metaworld import (
    IMAGE_MARKER,
    METAWORLD_TASKS,
    VERSIONS,
    MetaWorldEnv,
    all_image_env_ids,
    image_env_id,
    split_image_id,
)

__all__ = [
    "GL_BACKENDS",
    "IMAGE_DEFAULTS",
    "IMAGE_ENTRY_POINT",
    "IMAGE_MARKER",
    "PAPER_CAMERA",
    "PAPER_CAMERA_FOVY",
    "PAPER_CAMERA_POS",
    "PAPER_IMAGE_SIZE",
    "CameraOptions",
    "MetaWorldCamera",
    "MetaWorldImageEnv",
    "all_image_env_ids",
    "camera_for",
    "ensure_offscreen_gl",
    "image_env_id",
    "image_options",
    "offscreen_gl_backend",
    "probe_gl_backend",
    "register_image_envs",
    "split_image_id",
]

#: The paper's camera: ``corner2`` with field of view 20 at this position.
PAPER_CAMERA = "corner2"
PAPER_CAMERA_POS: tuple[float, float, float] = (1.5, -0.35, 1.1)
PAPER_CAMERA_FOVY = 20.0
PAPER_IMAGE_SIZE = 64


class CameraOptions(TypedDict, total=False):
    """How :class:`MetaWorldCamera` renders (the image options but ``frame_stack``; defaults :data:`IMAGE_DEFAULTS`)."""

    #: image width in pixels
    width: int
    #: image height in pixels
    height: int
    #: name of a camera of the model (Meta-World: ``corner``, ``corner2``, ..., ``topview``)
    camera: str
    #: new position of the camera (None: keep the model's)
    camera_pos: Sequence[float] | None
    #: new vertical field of view in degrees (None: keep the model's)
    camera_fovy: float | None
    #: make the goal sites (``goal`` and the task's target sites) transparent
    hide_goal: bool
    #: turn the image by 180 degrees (the corner cameras of Meta-World are mounted upside down)
    upright: bool
    #: no shadows, reflections or skybox (much faster software rendering; other pixels)
    fast_render: bool


#: The image options (keyword arguments of :class:`MetaWorldImageEnv` besides those of :class:`MetaWorldEnv`)
#: and their defaults, the paper's. Image datasets record them; they are part of the dataset cache key.
IMAGE_DEFAULTS: dict[str, Any] = {
    "width": PAPER_IMAGE_SIZE,
    "height": PAPER_IMAGE_SIZE,
    "frame_stack": 1,
    "camera": PAPER_CAMERA,
    "camera_pos": list(PAPER_CAMERA_POS),
    "camera_fovy": PAPER_CAMERA_FOVY,
    "hide_goal": True,
    "upright": True,
    "fast_render": False,
}

IMAGE_ENTRY_POINT = "sb3_cpl.envs.image:MetaWorldImageEnv"
GL_BACKENDS = ("egl", "osmesa")

_PROBE = (
    "import mujoco\n"
    "m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size=\"1\"/></worldbody></mujoco>')\n"
    "r = mujoco.Renderer(m, 8, 8)\n"
    "r.update_scene(mujoco.MjData(m))\n"
    "assert r.render().shape == (8, 8, 3)\n"
)


# ---------------------------------------------------------------------- offscreen OpenGL
@functools.cache
def probe_gl_backend(backend: str, timeout: float = 60.0) -> bool:
    """Whether MuJoCo renders offscreen with ``MUJOCO_GL=backend`` (tried in a subprocess; cached per process).

    :param backend: ``egl``, ``osmesa``, ``glfw``, ...
    :param timeout: seconds to wait for the subprocess
    """
    env = {**os.environ, "MUJOCO_GL": backend}
    if backend == "osmesa":
        env["PYOPENGL_PLATFORM"] = "osmesa"
    elif backend == "egl":
        env["PYOPENGL_PLATFORM"] = "egl"
    try:
        out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, timeout=timeout)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return out.returncode == 0


def offscreen_gl_backend() -> str | None:
    """The offscreen OpenGL backend MuJoCo will use: ``MUJOCO_GL`` when it is set and works, else the first
    of ``egl``, ``osmesa`` (and ``glfw`` when there is a display) that renders; None when none does."""
    given = os.environ.get("MUJOCO_GL")
    if given:
        return given if probe_gl_backend(given) else None
    candidates = [*GL_BACKENDS, *(("glfw",) if os.environ.get("DISPLAY") else ())]
    return next((b for b in candidates if probe_gl_backend(b)), None)


def ensure_offscreen_gl() -> str | None:
    """Set ``MUJOCO_GL`` to a working offscreen backend when it is unset and MuJoCo is not imported yet.

    MuJoCo reads ``MUJOCO_GL`` once, at import; after that, and when ``MUJOCO_GL`` is set, nothing changes.

    :return: the backend in ``MUJOCO_GL`` afterwards (None when unset)
    """
    if not os.environ.get("MUJOCO_GL") and "mujoco" not in sys.modules:
        backend = offscreen_gl_backend()
        if backend is not None:
            os.environ["MUJOCO_GL"] = backend
            if backend in ("egl", "osmesa"):
                os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return os.environ.get("MUJOCO_GL") or None


def _gl_help(error: BaseException) -> str:
    backend = os.environ.get("MUJOCO_GL") or "unset (MuJoCo's default, glfw, needs a display)"
    return (
        f"offscreen rendering through MuJoCo failed (MUJOCO_GL={backend}): {type(error).__name__}: {error}. "
        "Set MUJOCO_GL=egl on a machine with a GPU, or MUJOCO_GL=osmesa on a CPU-only one "
        "(Debian/Ubuntu: apt-get install libosmesa6), before MuJoCo is first imported."
    )


# ---------------------------------------------------------------------- camera
_OPEN_CAMERAS: weakref.WeakSet[MetaWorldCamera] = weakref.WeakSet()
_atexit_registered = False


def _close_open_cameras() -> None:
    """Free the OpenGL contexts still open at exit, before MuJoCo's EGL/OSMesa display is torn down."""
    for camera in list(_OPEN_CAMERAS):
        with contextlib.suppress(Exception):
            camera.close()


class MetaWorldCamera:
    """Renders a :class:`MetaWorldEnv`'s current simulator state as the paper's image observation.

    Moves the chosen camera of the env's MuJoCo model (position, field of view) and hides the goal
    sites at construction; the OpenGL context is created at the first :meth:`render` (so a camera may
    be built before worker processes fork).

    :param env: the Meta-World environment (its MuJoCo model is modified: camera and goal-site colours)
    :param options: how it renders (:class:`CameraOptions`; the paper's camera by default, :data:`IMAGE_DEFAULTS`;
        checked by :func:`image_options`)
    """

    def __init__(self, env: MetaWorldEnv, **options: Unpack[CameraOptions]) -> None:
        import mujoco

        opts = image_options(**options)  # the defaults, checked (an unknown option: a TypeError naming the known ones)
        width, height, camera = opts["width"], opts["height"], opts["camera"]
        camera_pos, camera_fovy = opts["camera_pos"], opts["camera_fovy"]
        if width < 1 or height < 1:
            raise ValueError(f"width and height must be >= 1, got {width}x{height}")
        self._mujoco = mujoco
        self.env = env
        self.width, self.height = int(width), int(height)
        self.upright = bool(opts["upright"])
        self.fast_render = bool(opts["fast_render"])
        mw = env.unwrapped_metaworld
        self.model, self.data = mw.model, mw.data
        self.camera_id = int(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera))
        if self.camera_id < 0:
            names = [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(self.model.ncam)]
            raise ValueError(f"{env.task_id} has no camera {camera!r} (cameras: {', '.join(map(str, names))})")
        if camera_pos is not None:
            pos = np.asarray(camera_pos, dtype=np.float64)
            if pos.shape != (3,):
                raise ValueError(f"camera_pos must be 3 numbers (x, y, z), got {camera_pos!r}")
            self.model.cam_pos[self.camera_id] = pos
        if camera_fovy is not None:
            if not 0 < camera_fovy < 180:
                raise ValueError(f"camera_fovy must lie in (0, 180) degrees, got {camera_fovy}")
            self.model.cam_fovy[self.camera_id] = float(camera_fovy)
        self.hide_goal = bool(opts["hide_goal"])
        self._goal_hidden = False
        self._renderer: Any = None

    def _hide_goal_sites(self) -> None:
        """Make ``goal`` and the task's target sites transparent (the targets are known after the first reset)."""
        mujoco = self._mujoco
        names = {"goal"}
        with contextlib.suppress(AssertionError, AttributeError, TypeError):  # no target before the first reset
            names |= {name for name, _ in self.env.unwrapped_metaworld._target_site_config}
            self._goal_hidden = True
        for name in names:
            site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, name)
            if site >= 0:
                self.model.site_rgba[site, 3] = 0.0

    def _make_renderer(self) -> Any:
        global _atexit_registered
        mujoco = self._mujoco
        vis = self.model.vis.global_
        vis.offwidth, vis.offheight = max(int(vis.offwidth), self.width), max(int(vis.offheight), self.height)
        try:
            renderer = mujoco.Renderer(self.model, self.height, self.width)
        except Exception as e:  # the GL backends raise many different types
            raise RuntimeError(_gl_help(e)) from e
        if self.fast_render:
            for flag in ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX"):
                renderer.scene.flags[getattr(mujoco.mjtRndFlag, flag)] = False
        if not _atexit_registered:  # after MuJoCo's GL module registered its own exit handler: runs before it
            atexit.register(_close_open_cameras)
            _atexit_registered = True
        _OPEN_CAMERAS.add(self)
        return renderer

    def render(self) -> np.ndarray:
        """The current state as a ``(3, height, width)`` uint8 image."""
        if self.hide_goal and not self._goal_hidden:
            self._hide_goal_sites()
        if self._renderer is None:
            self._renderer = self._make_renderer()
        self._renderer.update_scene(self.data, camera=self.camera_id)
        img = self._renderer.render()
        if self.upright:
            img = img[::-1, ::-1]
        return np.ascontiguousarray(img.transpose(2, 0, 1))

    def close(self) -> None:
        """Free the OpenGL context."""
        if self._renderer is not None:
            renderer, self._renderer = self._renderer, None
            _OPEN_CAMERAS.discard(self)
            renderer.close()


def image_options(**overrides: Any) -> dict[str, Any]:
    """:data:`IMAGE_DEFAULTS` with ``overrides`` on top, checked and JSON-friendly (``camera_pos`` a list).

    :raises TypeError: for an unknown option, naming the known ones
    """
    unknown = sorted(set(overrides) - set(IMAGE_DEFAULTS))
    if unknown:
        raise TypeError(f"unknown image option(s) {', '.join(unknown)} (known: {', '.join(IMAGE_DEFAULTS)})")
    opts = {**IMAGE_DEFAULTS, **overrides}
    if int(opts["frame_stack"]) < 1:
        raise ValueError(f"frame_stack must be >= 1, got {opts['frame_stack']}")
    opts["width"], opts["height"], opts["frame_stack"] = int(opts["width"]), int(opts["height"]), int(opts["frame_stack"])
    if opts["camera_pos"] is not None:
        opts["camera_pos"] = [float(v) for v in opts["camera_pos"]]
    if opts["camera_fovy"] is not None:
        opts["camera_fovy"] = float(opts["camera_fovy"])
    for key in ("hide_goal", "upright", "fast_render"):
        opts[key] = bool(opts[key])
    return opts


def camera_for(env: MetaWorldEnv, options: dict[str, Any]) -> MetaWorldCamera:
    """A :class:`MetaWorldCamera` on ``env`` from image options (:func:`image_options`; ``frame_stack`` is ignored)."""
    return MetaWorldCamera(env, **{k: v for k, v in options.items() if k != "frame_stack"})


# ---------------------------------------------------------------------- the environment
class MetaWorldImageEnv(MetaWorldEnv):
    """:class:`~sb3_cpl.envs.metaworld.MetaWorldEnv` observed through the paper's camera (see the module docstring).

    :param task: task id (``drawer-open-v3``; ``-v2`` builds the v3 task and warns once)
    :param width: image width (paper: 64)
    :param height: image height (paper: 64)
    :param frame_stack: stack the last this many frames along the channels
    :param camera: camera name (paper: ``corner2``)
    :param camera_pos: camera position (paper: ``(1.5, -0.35, 1.1)``; None keeps metaworld's)
    :param camera_fovy: field of view in degrees (paper: 20; None keeps metaworld's)
    :param hide_goal: hide the goal marker (paper: hidden)
    :param upright: turn the corner camera's upside-down image by 180 degrees
    :param fast_render: no shadows, reflections or skybox (faster on CPU; not the paper's images)
    :param kwargs: options of :class:`~sb3_cpl.envs.metaworld.MetaWorldEnv` (``episode_length``, ``reward``,
        ``render_mode`` for videos through metaworld's own renderer, ...)
    """

    def __init__(
        self,
        task: str = "drawer-open-v3",
        width: int = PAPER_IMAGE_SIZE,
        height: int = PAPER_IMAGE_SIZE,
        frame_stack: int = 1,
        camera: str = PAPER_CAMERA,
        camera_pos: Sequence[float] | None = PAPER_CAMERA_POS,
        camera_fovy: float | None = PAPER_CAMERA_FOVY,
        hide_goal: bool = True,
        upright: bool = True,
        fast_render: bool = False,
        **kwargs: Any,
    ) -> None:
        ensure_offscreen_gl()
        self.image_options = image_options(
            width=width,
            height=height,
            frame_stack=frame_stack,
            camera=camera,
            camera_pos=camera_pos,
            camera_fovy=camera_fovy,
            hide_goal=hide_goal,
            upright=upright,
            fast_render=fast_render,
        )
        super().__init__(task, **kwargs)
        self.frame_stack = self.image_options["frame_stack"]
        self.camera = camera_for(self, self.image_options)
        shape = (3 * self.frame_stack, self.camera.height, self.camera.width)
        self.observation_space = spaces.Box(0, 255, shape=shape, dtype=np.uint8)  # type: ignore[assignment]
        self._frames = np.zeros(shape, dtype=np.uint8)

    def _push(self, frame: np.ndarray, reset: bool) -> np.ndarray:
        if reset:
            self._frames[:] = np.tile(frame, (self.frame_stack, 1, 1))
        else:
            self._frames = np.concatenate([self._frames[3:], frame])
        return self._frames.copy()

    def _forward_kinematics(self) -> None:
        """Bring the body positions up to date with the simulator state without changing the simulation.

        metaworld's reset ends with ``mj_step`` (positions one substep behind the state) where its ``step``
        ends with ``mj_forward``; ``mj_forward`` also overwrites the solver's warm start, which is put back so
        the episode continues exactly as in the state env.
        """
        mj, model, data = self._mujoco, self._mw.model, self._mw.data
        phys = np.empty(self._state_size, dtype=np.float64)
        mj.mj_getState(model, data, phys, self._state_spec)
        mj.mj_forward(model, data)
        mj.mj_setState(model, data, phys, self._state_spec)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode (as :meth:`MetaWorldEnv.reset`); the observation is the first frame (stacked)."""
        state, info = super().reset(seed=seed, options=options)
        self._forward_kinematics()  # the frame of the state (as rendered from a saved state)
        return self._push(self.camera.render(), reset=True), {**info, "state": state}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply an action (as :meth:`MetaWorldEnv.step`); the observation is the new frame (stacked)."""
        state, reward, terminated, truncated, info = super().step(action)
        info["state"] = state
        return self._push(self.camera.render(), reset=False), reward, terminated, truncated, info

    def set_sim_state(self, state: np.ndarray) -> np.ndarray:
        """Restore a simulator state (as :meth:`MetaWorldEnv.set_sim_state`, returning the *state* observation);
        the frame stack is refilled with the frame of the restored state."""
        obs = super().set_sim_state(state)
        self._push(self.camera.render(), reset=True)
        return obs

    def close(self) -> None:
        self.camera.close()
        super().close()

    def __repr__(self) -> str:
        shape = "x".join(map(str, self.observation_space.shape))
        return f"MetaWorldImageEnv({self.task_id!r}, obs={shape} uint8, episode_length={self.episode_length})"


# ---------------------------------------------------------------------- ids
def register_image_envs() -> None:
    """Register ``<task>-image-v3`` and ``<task>-image-v2`` for every Meta-World task (idempotent, imports nothing)."""
    for task in METAWORLD_TASKS:
        for version in VERSIONS:
            env_id = image_env_id(task, version)
            if env_id not in gym.registry:
                gym.register(env_id, entry_point=IMAGE_ENTRY_POINT, kwargs={"task": f"{task}-{version}"})
