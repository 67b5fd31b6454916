"""Load time and memory of a large preference dataset, and memory over a long CPL training run.

The [robust] issue's load targets: a 20,000-segment dataset (64 steps, 39-dim observations, 4-dim actions: the
"20K sparse" Meta-World size) loads in seconds with a peak memory of at most about twice its arrays, and training
on it runs for an hour with flat memory.

1. A synthetic dataset of that size (random arrays; 10,000 labelled pairs and a score per segment) is written
   with :meth:`PreferenceDataset.save` (unless ``--data`` exists already).
2. A fresh Python process imports sb3_cpl, resets its peak-RSS counter (``/proc/self/clear_refs``), loads the
   file with :meth:`PreferenceDataset.load` (validation included) and reports the time and the peak RSS increase
   over the RSS before the load, relative to the bytes of the loaded arrays.
3. Another fresh process builds CPL on it (``comparison`` mode, batch 96, a 64x64 MLP, one torch thread, a stub
   env with the drawer-open spaces: no simulator in memory) and trains for ``--minutes``, sampling RSS every
   ``--sample-every`` steps. The slope of RSS over time (least squares, MB per 10 minutes) is reported over the
   whole run and after the first 10% of it (allocator warm-up).

Results go to ``benchmarks/results/load_memory.json``. Linux only (``/proc``).

Usage::

    nice -n 10 python benchmarks/load_memory.py --minutes 60
    nice -n 10 python benchmarks/load_memory.py --minutes 8 --data /tmp/big.npz
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results" / "load_memory.json"


def _status_kb(field: str) -> int:
    """A ``/proc/self/status`` field in kB (``VmRSS``: resident now, ``VmHWM``: peak resident)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"no {field} in /proc/self/status")


def rss_mb() -> float:
    return _status_kb("VmRSS") / 1024


def reset_peak() -> bool:
    """Reset VmHWM to the current RSS (Linux >= 4.0); False when the kernel does not allow it."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def build_dataset(path: Path, n: int, length: int, obs_dim: int, act_dim: int, seed: int = 0) -> dict[str, Any]:
    """Write a random dataset of ``n`` segments, ``n // 2`` labelled pairs and a score per segment."""
    from sb3_cpl import PreferenceDataset

    rng = np.random.default_rng(seed)
    obs = rng.standard_normal((n, length, obs_dim), dtype=np.float32)
    action = rng.uniform(-1.0, 1.0, (n, length, act_dim)).astype(np.float32)
    pairs = rng.permutation(n)[: 2 * (n // 2)].reshape(-1, 2).astype(np.int64)
    label = rng.integers(0, 2, pairs.shape[0]).astype(np.float32)
    score = rng.standard_normal(n).astype(np.float32)
    data = PreferenceDataset(obs, action, pairs=pairs, label=label, score=score, metadata={"generator": "load_memory"})
    start = time.perf_counter()
    data.save(path)
    return {"save_seconds": time.perf_counter() - start, "file_bytes": path.stat().st_size}


def phase_load(path: str) -> dict[str, Any]:
    """Load in this (fresh) process: time, RSS before/after, peak increase."""
    import torch as th

    th.set_num_threads(1)
    from sb3_cpl import PreferenceDataset

    before = rss_mb()
    peak_reset = reset_peak()
    start = time.perf_counter()
    data = PreferenceDataset.load(path)
    seconds = time.perf_counter() - start
    peak = _status_kb("VmHWM") / 1024
    array_bytes = sum(a.nbytes for a in data.arrays().values())
    increase = peak - before
    return {
        "seconds": seconds,
        "array_bytes": array_bytes,
        "rss_before_mb": before,
        "rss_after_mb": rss_mb(),
        "peak_rss_mb": peak,
        "peak_rss_increase_mb": increase,
        "peak_increase_over_arrays": increase * 2**20 / array_bytes,
        "peak_counter_reset": peak_reset,
        "segments": len(data),
        "pairs": data.num_pairs,
    }


def _slope_per_10min(t_min: np.ndarray, mb: np.ndarray) -> float | None:
    if t_min.size < 3 or np.ptp(t_min) == 0:
        return None
    return float(np.polyfit(t_min, mb, 1)[0] * 10.0)


def phase_train(path: str, minutes: float, sample_every: int, batch_size: int, net_arch: list[int]) -> dict[str, Any]:
    """Train CPL for ``minutes`` in this (fresh) process, sampling RSS every ``sample_every`` steps."""
    import gymnasium as gym
    import torch as th
    from gymnasium import spaces
    from stable_baselines3.common.callbacks import BaseCallback

    th.set_num_threads(1)
    from sb3_cpl import CPL, PreferenceDataset

    class StubEnv(gym.Env):
        """The drawer-open spaces without the simulator (training never steps the env)."""

        def __init__(self, obs_dim: int, act_dim: int) -> None:
            self.observation_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
            self.action_space = spaces.Box(-1.0, 1.0, (act_dim,), np.float32)

        def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
            super().reset(seed=seed)
            return np.zeros(self.observation_space.shape, np.float32), {}

        def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
            return np.zeros(self.observation_space.shape, np.float32), 0.0, False, True, {}

    class Sampler(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.series: list[list[float]] = []
            self.t0 = time.perf_counter()
            self.deadline = self.t0 + 60.0 * minutes

        def sample(self) -> None:
            self.series.append([(time.perf_counter() - self.t0) / 60.0, self.num_timesteps, rss_mb()])

        def _on_training_start(self) -> None:
            self.sample()

        def _on_step(self) -> bool:
            if self.num_timesteps % sample_every == 0:
                self.sample()
            return time.perf_counter() < self.deadline

    rss_start = rss_mb()
    data = PreferenceDataset.load(path)
    rss_loaded = rss_mb()
    obs_dim, act_dim = data.obs_shape[0], data.action_shape[0]
    model = CPL(
        "MlpPolicy",
        StubEnv(obs_dim, act_dim),
        data,
        batch_size=batch_size,
        learning_rate=1e-4,
        policy_kwargs=dict(net_arch=net_arch),
        device="cpu",
        seed=0,
    )
    rss_model = rss_mb()
    cb = Sampler()
    start = time.perf_counter()
    model.learn(10**12, callback=cb, log_interval=1000)
    elapsed = time.perf_counter() - start
    cb.sample()
    series = np.array(cb.series)
    t, mb = series[:, 0], series[:, 2]
    warm = t >= 0.1 * t[-1]
    return {
        "minutes": elapsed / 60.0,
        "steps": int(model.num_timesteps),
        "steps_per_second": model.num_timesteps / elapsed,
        "batch_size": batch_size,
        "net_arch": net_arch,
        "precision": getattr(model, "resolved_precision", "fp32"),
        "rss_process_start_mb": rss_start,
        "rss_after_load_mb": rss_loaded,
        "rss_after_model_mb": rss_model,
        "rss_first_mb": float(mb[0]),
        "rss_last_mb": float(mb[-1]),
        "rss_max_mb": float(mb.max()),
        "slope_mb_per_10min": _slope_per_10min(t, mb),
        "slope_after_warmup_mb_per_10min": _slope_per_10min(t[warm], mb[warm]),
        "series_minutes_step_rss_mb": [[round(a, 4), int(b), round(c, 2)] for a, b, c in cb.series],
    }


def _run_phase(args: list[str]) -> dict[str, Any]:
    """Run this script in a fresh interpreter for one phase and return its JSON (the last stdout line)."""
    proc = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"phase {args[:2]} failed:\n{proc.stderr[-4000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--segments", type=int, default=20_000)
    parser.add_argument("--length", type=int, default=64)
    parser.add_argument("--obs-dim", type=int, default=39)
    parser.add_argument("--act-dim", type=int, default=4)
    parser.add_argument("--minutes", type=float, default=60.0, help="training time")
    parser.add_argument("--sample-every", type=int, default=200, help="RSS sample every this many steps")
    parser.add_argument("--batch-size", type=int, default=96)
    parser.add_argument("--net-arch", default="64,64")
    parser.add_argument("--data", default=None, help="dataset file (built when missing; default: a temporary file)")
    parser.add_argument("--out", default=str(RESULTS))
    parser.add_argument("--phase", choices=("load", "train"), default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    net_arch = [int(x) for x in args.net_arch.split(",") if x]

    if args.phase == "load":
        print(json.dumps(phase_load(args.data)))
        return
    if args.phase == "train":
        print(json.dumps(phase_train(args.data, args.minutes, args.sample_every, args.batch_size, net_arch)))
        return

    tmp = None
    if args.data is None:
        tmp = tempfile.TemporaryDirectory(prefix="sb3_cpl_load_memory_")
        args.data = str(Path(tmp.name) / "big.npz")
    path = Path(args.data)
    built: dict[str, Any] = {}
    if not path.exists():
        print(f"building {args.segments} x {args.length} x {args.obs_dim} dataset at {path} ...", flush=True)
        built = build_dataset(path, args.segments, args.length, args.obs_dim, args.act_dim)
    print("loading in a fresh process ...", flush=True)
    load = _run_phase(["--phase", "load", "--data", str(path)])
    print(
        f"load: {load['seconds']:.2f} s, {load['array_bytes'] / 2**20:.0f} MB of arrays, peak RSS +"
        f"{load['peak_rss_increase_mb']:.0f} MB ({load['peak_increase_over_arrays']:.2f}x the arrays)",
        flush=True,
    )
    print(f"training CPL for {args.minutes} min in a fresh process ...", flush=True)
    train_args = ["--phase", "train", "--data", str(path), "--minutes", str(args.minutes)]
    train_args += ["--sample-every", str(args.sample_every), "--batch-size", str(args.batch_size), "--net-arch", args.net_arch]
    train = _run_phase(train_args)
    print(
        f"train: {train['steps']} steps in {train['minutes']:.1f} min ({train['steps_per_second']:.0f}/s), RSS "
        f"{train['rss_first_mb']:.0f} -> {train['rss_last_mb']:.0f} MB (max {train['rss_max_mb']:.0f}), slope "
        f"{train['slope_mb_per_10min']:.2f} MB/10 min ({train['slope_after_warmup_mb_per_10min']:.2f} after warm-up)",
        flush=True,
    )
    import torch as th

    result = {
        "config": {
            "segments": args.segments,
            "length": args.length,
            "obs_dim": args.obs_dim,
            "act_dim": args.act_dim,
            "minutes": args.minutes,
            "sample_every": args.sample_every,
        },
        "build": built,
        "file_bytes": path.stat().st_size,
        "load": load,
        "train": train,
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "python": platform.python_version(),
            "torch": th.__version__,
            "niceness": os.nice(0),
        },
        "command": " ".join([os.path.basename(sys.executable), *sys.argv]),
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {out}")
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
