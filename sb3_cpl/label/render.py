"""Clips of segments for the labeling page, rendered ahead in a worker process and cached on disk.

A segment with a simulator state (dataset key ``sim_state``: the state before its first step) is replayed:
the env is rebuilt from ``metadata["env_id"]`` and ``metadata.get("env_kwargs", {})``, the state restored with
``env.unwrapped.set_sim_state``, and every frame rendered offscreen while its actions are stepped again (MuJoCo is
deterministic, so this is the segment the teacher saw). Frames are encoded as H.264 mp4 (yuv420p, which every
browser plays) through imageio-ffmpeg, or as an animated GIF when ffmpeg is missing. Image datasets (uint8 ``obs``)
are encoded from their own frames. Anything else becomes a PNG plot of the segment's observations over time
(matplotlib is not needed: the plot is drawn with Pillow).

Rendering runs in worker processes (one per core, at most 2 by default; spawned, so their ``MUJOCO_GL`` is set
before MuJoCo is imported and a crash of the OpenGL driver cannot take the server down). A worker exits by itself
when the server process is gone, however it ended (a ``SIGKILL`` included).
"""

from __future__ import annotations

import ctypes.util
import hashlib
import json
import os
import sys
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

RENDER_VERSION = 4  # 4: no multisampling (software OpenGL draws a frame 2.5x faster without it)
MEDIA_TYPES = {".mp4": "video/mp4", ".gif": "image/gif", ".png": "image/png"}
# Meta-World's corner cameras are mounted upside down; the paper's image experiments use corner2
METAWORLD_CAMERA = "corner2"
BACKGROUND = (196, 206, 218)


@dataclass(frozen=True)
class Clip:
    """A rendered clip on disk.

    :param path: the file
    :param media_type: ``video/mp4``, ``image/gif`` or ``image/png``
    """

    path: Path
    media_type: str

    @property
    def kind(self) -> str:
        """``video`` (an mp4 the page plays in a ``<video>``) or ``image`` (an ``<img>``: animated GIF or plot)."""
        return "video" if self.media_type.startswith("video/") else "image"


def clip_key(data_path: str | os.PathLike, index: int, size: int, fps: int, frame_step: int = 1) -> str:
    """The cache name of a clip: changes with the data file (path, size, mtime), the segment and the settings."""
    p = Path(data_path).resolve()
    st = p.stat()
    text = json.dumps([str(p), st.st_size, st.st_mtime_ns, int(index), int(size), int(fps), int(frame_step), RENDER_VERSION])
    return hashlib.sha1(text.encode()).hexdigest()[:20]


def find_cached(cache_dir: Path, key: str) -> Clip | None:
    """The cached clip of a key, if it was rendered before."""
    for ext, media in MEDIA_TYPES.items():
        path = cache_dir / f"{key}{ext}"
        if path.exists():
            return Clip(path, media)
    return None


def default_gl_backend() -> str:
    """``MUJOCO_GL`` if set, else ``osmesa`` when libOSMesa is installed (works everywhere, no GPU), else ``egl``."""
    given = os.environ.get("MUJOCO_GL")
    if given:
        return given
    return "osmesa" if ctypes.util.find_library("OSMesa") else "egl"


def default_workers() -> int:
    """Render workers by default: one per core the process may use, at most 2."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    return max(1, min(2, cores))


# ---------------------------------------------------------------------- worker-process side
_DATA: dict[str, Any] = {}
_ENVS: dict[str, Any] = {}
_RENDERERS: dict[str, Any] = {}


WATCH_PARENT_S = 0.5  # how often a worker checks that the server that started it still runs


def _exit_without(parent: int) -> None:
    """End this worker once its parent process is gone (the worker is then re-parented).

    :param parent: the pid of the server process that started the worker
    """
    while os.getppid() == parent:
        time.sleep(WATCH_PARENT_S)
    os._exit(0)  # a render on its way is dropped: nobody is left to read it


def _init_worker(gl_backend: str, parent: int | None = None, one_thread: bool = False) -> None:
    if parent is not None:  # not only on a clean shutdown: a killed server cannot tell its worker to stop
        threading.Thread(target=_exit_without, args=(parent,), name="sb3-cpl-parent-watch", daemon=True).start()
    os.environ["MUJOCO_GL"] = gl_backend
    if gl_backend in ("osmesa", "egl"):
        os.environ["PYOPENGL_PLATFORM"] = gl_backend
    if one_thread:  # workers side by side: one rasterizer thread each (llvmpipe starts one per core otherwise)
        os.environ.setdefault("LP_NUM_THREADS", "1")
    if "torch" in sys.modules:  # pragma: no cover - the worker does not import it (sb3_cpl imports it lazily)
        sys.modules["torch"].set_num_threads(1)


def _load(data_path: str) -> Any:
    from sb3_cpl.data.dataset import PreferenceDataset

    if data_path not in _DATA:
        _DATA[data_path] = PreferenceDataset.load(data_path)
    return _DATA[data_path]


def _env_for(metadata: dict[str, Any]) -> Any:
    import gymnasium as gym

    import sb3_cpl  # noqa: F401  (registers the envs)

    env_id, env_kwargs = metadata["env_id"], dict(metadata.get("env_kwargs", {}) or {})
    key = json.dumps([env_id, env_kwargs], sort_keys=True)
    if key not in _ENVS:
        try:
            _ENVS[key] = gym.make(env_id, render_mode="rgb_array", **env_kwargs)
        except TypeError:  # an env without a render_mode argument
            _ENVS[key] = gym.make(env_id, **env_kwargs)
    return _ENVS[key]


def _frame_fn(env: Any, key: str, size: int) -> Any:
    """A function returning the current frame: MuJoCo's renderer on a Meta-World env (no shadows or reflections,
    which software OpenGL draws 5x slower), else the env's own ``render()``."""
    base = env.unwrapped
    mw = getattr(base, "unwrapped_metaworld", None)
    if mw is not None:
        import mujoco

        if key not in _RENDERERS:
            vis = mw.model.vis.global_
            vis.offwidth, vis.offheight = max(int(vis.offwidth), size), max(int(vis.offheight), size)
            mw.model.vis.quality.offsamples = 0  # no multisampling: 2.5x faster in software, a 128-pixel clip barely shows it
            renderer = mujoco.Renderer(mw.model, size, size)
            for flag in ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX"):
                renderer.scene.flags[getattr(mujoco.mjtRndFlag, flag)] = False
            _RENDERERS[key] = renderer
        renderer = _RENDERERS[key]

        def frame() -> np.ndarray:
            renderer.update_scene(mw.data, camera=METAWORLD_CAMERA)
            img = np.ascontiguousarray(renderer.render()[::-1, ::-1])
            img[img.max(axis=2) == 0] = BACKGROUND  # no skybox (it doubles the software rendering time)
            return img

        return frame
    return lambda: np.asarray(env.render())


def replay_frames(data: Any, index: int, size: int = 128, frame_step: int = 1) -> list[np.ndarray]:
    """Frames of a segment replayed from its simulator state: the state, then one frame every ``frame_step`` real
    steps (and after the last one).

    :param data: a :class:`~sb3_cpl.data.dataset.PreferenceDataset` with ``sim_state`` and ``metadata["env_id"]``
    :param index: the segment
    :param size: frame width and height (Meta-World); other envs render at their own size
    :param frame_step: render every this many steps (software OpenGL is the cost of a clip)
    """
    if frame_step < 1:
        raise ValueError(f"frame_step must be >= 1, got {frame_step}")
    if data.sim_state is None or "env_id" not in data.metadata:
        raise ValueError("the dataset has no sim_state or no metadata['env_id']: nothing to replay")
    env = _env_for(data.metadata)
    base = env.unwrapped
    if not hasattr(base, "set_sim_state"):
        raise ValueError(f"{data.metadata['env_id']} cannot restore simulator states (no set_sim_state)")
    if not getattr(base, "_sb3_cpl_label_reset", False):
        env.reset(seed=0)  # some envs need one reset before their state can be set
        base._sb3_cpl_label_reset = True
    base.set_sim_state(data.sim_state[index])
    frame = _frame_fn(env, json.dumps([data.metadata["env_id"], size]), size)
    frames = [frame()]
    steps = data.segment_length if data.mask is None else int(data.mask[index].sum())
    for t in range(steps):
        env.step(data.action[index, t])
        if (t + 1) % frame_step == 0 or t == steps - 1:
            frames.append(frame())
    return frames


def image_frames(data: Any, index: int) -> list[np.ndarray] | None:
    """The segment's own frames when its observations are RGB images (channels first or last, frame stacks: the
    newest frame), else None."""
    obs = data.obs[index]
    if obs.dtype != np.uint8 or obs.ndim != 4:
        return None
    if obs.shape[1] % 3 == 0 and obs.shape[1] <= 12:  # (L, 3k, H, W)
        frames = obs[:, -3:].transpose(0, 2, 3, 1)
    elif obs.shape[-1] % 3 == 0 and obs.shape[-1] <= 12:  # (L, H, W, 3k)
        frames = obs[..., -3:]
    else:
        return None
    steps = data.segment_length if data.mask is None else int(data.mask[index].sum())
    return [np.ascontiguousarray(f) for f in frames[:steps]]


def encode(frames: list[np.ndarray], out_base: Path, fps: int) -> Path:
    """Write frames as an H.264 mp4 (yuv420p, faststart), or an animated GIF when ffmpeg fails; atomically.

    :param frames: (H, W, 3) uint8 images
    :param out_base: the file name without its suffix
    :param fps: frames per second
    :return: the file written
    """
    from sb3_cpl.data.dataset import atomic_write

    def _mp4(tmp: str) -> None:
        import imageio.v2 as iio

        writer = iio.get_writer(
            tmp,
            format="FFMPEG",  # type: ignore[arg-type]
            fps=fps,
            codec="libx264",
            pixelformat="yuv420p",
            macro_block_size=16,
            ffmpeg_log_level="error",
            output_params=["-movflags", "+faststart", "-crf", "26", "-preset", "veryfast"],
        )
        for f in frames:
            writer.append_data(f)  # type: ignore[attr-defined]
        writer.close()

    try:
        return atomic_write(out_base.with_suffix(".mp4"), _mp4, suffix=".mp4")
    except Exception:  # no ffmpeg binary or codec: an animated GIF plays everywhere too
        from PIL import Image

        def _gif(tmp: str) -> None:
            images = [Image.fromarray(f) for f in frames]
            images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)

        return atomic_write(out_base.with_suffix(".gif"), _gif, suffix=".gif")


_PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]
_PALETTE += [(227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]


def plot_segment(data: Any, index: int, out_base: Path, width: int = 360, height: int = 240) -> Path:
    """A PNG of the segment's observations over time (each dimension scaled by its range over the whole dataset,
    so the two sides of a pair are comparable; at most 10 dimensions), and its reward when the dataset has one.

    The axes are labelled (x: the step in the segment, 0 to its length; y: each value scaled to its range over the
    dataset, 0 to 1) and a legend names the lines (``obs 0``, ``obs 1``, ... and the thick black ``reward``).

    :param data: the dataset
    :param index: the segment
    :param out_base: the file name without its suffix
    :param width: image width
    :param height: image height
    """
    from PIL import Image, ImageDraw, ImageFont

    from sb3_cpl.data.dataset import atomic_write

    obs = data.obs.reshape(data.obs.shape[0], data.obs.shape[1], -1)[..., :10].astype(np.float64)
    lo, hi = obs.min(axis=(0, 1)), obs.max(axis=(0, 1))
    scaled = (obs[index] - lo) / np.where(hi > lo, hi - lo, 1.0)
    steps = data.segment_length if data.mask is None else int(data.mask[index].sum())
    img = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    font = ImageFont.load_default()
    ink, grey = (60, 60, 60), (210, 210, 210)
    names = [(f"obs {d}", _PALETTE[d % len(_PALETTE)], 1) for d in range(scaled.shape[1])]
    if data.reward is not None:
        names.append(("reward", (0, 0, 0), 3))
    legend_w = 8 + max(int(draw.textlength(n, font=font)) for n, _, _ in names) + 22
    # the plot's box: room for the y ticks and label on the left, the x ticks and label below, the legend right
    box = (30, 10, width - legend_w - 6, height - 34)
    draw.rectangle(box, outline=grey)
    xs = np.linspace(box[0], box[2], max(steps, 2))

    def _line(values: np.ndarray, color: tuple[int, int, int], w: int) -> None:
        ys = box[3] - values[:steps] * (box[3] - box[1])
        draw.line(list(zip(xs.tolist(), ys.tolist())), fill=color, width=w)

    for d in range(scaled.shape[1]):
        _line(scaled[:, d], _PALETTE[d % len(_PALETTE)], 1)
    if data.reward is not None:
        r = data.reward.astype(np.float64)
        rs = (r[index] - r.min()) / (r.max() - r.min() if r.max() > r.min() else 1.0)
        _line(rs, (0, 0, 0), 3)

    # axes: ticks at 0 and 1 (y), 0 and the segment's length (x), and what each axis shows
    for value, y in (("1", box[1]), ("0", box[3])):
        draw.line([(box[0] - 4, y), (box[0], y)], fill=ink)
        draw.text((box[0] - 7, y), value, fill=ink, font=font, anchor="rm")
    for value, x in (("0", box[0]), (str(steps), box[2])):
        draw.line([(x, box[3]), (x, box[3] + 4)], fill=ink)
        draw.text((x, box[3] + 6), value, fill=ink, font=font, anchor="mt")
    draw.text(((box[0] + box[2]) / 2, height - 4), "step", fill=ink, font=font, anchor="mb")
    label = Image.new("RGB", (box[3] - box[1], 12), (255, 255, 255))  # the y label, drawn sideways
    ImageDraw.Draw(label).text((label.width / 2, 6), "scaled value", fill=ink, font=font, anchor="mm")
    img.paste(label.rotate(90, expand=True), (2, box[1]))

    # the legend: a swatch of each line and its name
    x0, y = box[2] + 10, box[1] + 2
    for name, color, w in names:
        draw.line([(x0, y + 6), (x0 + 14, y + 6)], fill=color, width=max(w, 2))
        draw.text((x0 + 18, y + 6), name, fill=ink, font=font, anchor="lm")
        y += 14

    def _png(tmp: str) -> None:
        img.save(tmp, format="PNG")

    return atomic_write(out_base.with_suffix(".png"), _png, suffix=".png")


def render_clip(
    data_path: str, index: int, out_base: str, size: int = 128, fps: int = 15, frame_step: int = 2
) -> tuple[str, str]:
    """Render one segment to ``out_base`` + a suffix (runs in the worker process; importable for tests).

    :return: (path, how): ``replay``, ``frames`` or ``plot: <why the video failed>``
    """
    data = _load(data_path)
    base = Path(out_base)
    how = "frames"
    try:
        frames = image_frames(data, index)
        if frames is None:
            frames, how = replay_frames(data, index, size, frame_step), "replay"
        return str(encode(frames, base, fps)), how
    except Exception as e:  # no sim_state, no renderer, no GL: fall back to the plot
        return str(plot_segment(data, index, base)), f"plot: {type(e).__name__}: {e}"


# ---------------------------------------------------------------------- server side
class ClipRenderer:
    """Renders and caches clips in a background worker process.

    :param cache_dir: where clips are kept (reused across runs: the names depend on the data file and settings)
    :param size: frame size of replayed clips (pixels)
    :param fps: frames per second of the videos
    :param frame_step: replayed clips show every this many steps
    :param workers: worker processes rendering side by side (None: one per core, at most 2: the labeler's browser
        and the server share the machine)
    """

    def __init__(
        self,
        cache_dir: str | os.PathLike,
        size: int = 128,
        fps: int = 15,
        frame_step: int = 2,
        workers: int | None = None,
    ) -> None:
        import multiprocessing as mp

        self.cache_dir = Path(cache_dir)
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        self.size, self.fps, self.frame_step = int(size), int(fps), int(frame_step)
        self.gl_backend = default_gl_backend()
        self.workers = default_workers() if workers is None else int(workers)
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers!r}")
        self._mp = mp.get_context("spawn")
        self._pool = self._new_pool()
        self.restarts = 0  # times a dead worker pool was replaced
        self._lock = threading.RLock()  # RLock: a future done already runs its callback in the submitting thread
        self._pending: dict[str, Future] = {}
        self.notes: dict[str, str] = {}  # key -> how it was rendered (replay / frames / plot: why)

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=self._mp,
            initializer=_init_worker,
            initargs=(self.gl_backend, os.getpid(), self.workers > 1),
        )

    def _submit(self, data_path: str, index: int) -> tuple[str, Future | None]:
        key = clip_key(data_path, index, self.size, self.fps, self.frame_step)
        with self._lock:
            if find_cached(self.cache_dir, key) is not None:
                return key, None
            fut = self._pending.get(key)
            if fut is not None and fut.done() and not fut.cancelled() and isinstance(fut.exception(), BrokenProcessPool):
                fut = None  # its worker died before the callback ran: render it again
            if fut is None:
                args = (str(data_path), int(index), str(self.cache_dir / key), self.size, self.fps, self.frame_step)
                try:
                    fut = self._pool.submit(render_clip, *args)
                except BrokenProcessPool:  # a worker died (killed, out of memory): start a new pool, once
                    self._pool.shutdown(wait=False, cancel_futures=True)
                    self._pool = self._new_pool()
                    self.restarts += 1
                    fut = self._pool.submit(render_clip, *args)
                self._pending[key] = fut

                def _done(f: Future, key: str = key) -> None:
                    with self._lock:
                        if self._pending.get(key) is f:
                            del self._pending[key]
                    if not f.cancelled() and f.exception() is None:
                        self.notes[key] = f.result()[1]

                fut.add_done_callback(_done)
            return key, fut

    def prefetch(self, data_path: str, index: int) -> None:
        """Start rendering a clip unless it is cached or on its way."""
        self._submit(data_path, index)

    def get(self, data_path: str, index: int, timeout: float = 120.0) -> Clip:
        """The clip of a segment, rendering it now (waiting for it) when it is not cached.

        A worker that died on the way (its pool broken) is replaced and the clip rendered again, once.

        :raises RuntimeError: when the worker failed
        """
        key, fut = self._submit(data_path, index)
        if fut is not None:
            try:
                fut.result(timeout=timeout)
            except BrokenProcessPool:
                key, fut = self._submit(data_path, index)
                if fut is not None:
                    fut.result(timeout=timeout)
        clip = find_cached(self.cache_dir, key)
        if clip is None:  # pragma: no cover - the worker always writes a file or raises
            raise RuntimeError(f"no clip was written for segment {index} of {data_path}")
        return clip

    def is_ready(self, data_path: str, index: int) -> bool:
        """Whether the clip is cached already."""
        return find_cached(self.cache_dir, clip_key(data_path, index, self.size, self.fps, self.frame_step)) is not None

    def close(self) -> None:
        """Stop the worker process (clips on their way are dropped)."""
        self._pool.shutdown(wait=False, cancel_futures=True)
