"""The GPU measurements of [perf2], prepared to run in one call of at most 10 minutes on a CUDA machine.

    MUJOCO_GL=egl python benchmarks/gpu.py --out $OUT/gpu.json          # on the GPU machine (about 8 minutes)
    # the device tool's machine has no gymnasium / Meta-World / MuJoCo / SB3 and reaches no registry: first
    # `bash benchmarks/device/bundle.sh` here, then run with carry [".device_wheels"]:
    #   source benchmarks/device/setup.sh && python benchmarks/gpu.py --out $OUT/gpu.json
    python benchmarks/gpu.py --smoke --out /tmp/gpu_smoke.json            # anywhere, CPU, seconds (CI runs this)

Parts, each with its own time budget (seconds, ``--budget-scale`` multiplies them) and its own try/except, the
JSON rewritten after each part so that a cut-off run still reports the parts it finished:

- ``cpl_step``: CPL gradient steps/s at the paper's configuration (MLP 512x512, 96 pairs x 64 steps, bf16
  autocast, fused Adam, no host sync in the step): eager, ``torch.compile`` of the loss terms, and CUDA graphs
  (``torch.compile(mode="reduce-overhead")``), each timed in windows closed by ``torch.cuda.synchronize()``.
  Goal of the issue: >= 2,000 steps/s on one H100.
- ``piql_step``: P-IQL reward-model and IQL steps/s, same data.
- ``learning``: a short drawer-open check: CPL on the cached ``drawer-open-dense`` dataset (``SB3_CPL_CACHE``)
  or, without it, a small one generated here; success rate over 25 episodes after the training budget.
- ``render``: the image pipeline: ``drawer-open-image-v3`` (the paper's 64x64 camera) steps/s with MuJoCo's
  EGL (``MUJOCO_GL=egl``, set here unless already set), and a CnnPolicy CPL step rate on 64x64 images.

``--smoke`` runs every part at toy sizes on the CPU (or ``--device``) in seconds: the script's code paths, not
its numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

OBS_DIM, ACT_DIM = 39, 4
#: seconds per part on the GPU machine (sum ~ 480 s, under the 10-minute call with start-up and imports)
BUDGETS = {"cpl_step": 170.0, "piql_step": 50.0, "learning": 190.0, "render": 70.0}


class Sizes:
    """The sizes of a run: the paper's, or toy ones for ``--smoke``."""

    def __init__(self, smoke: bool) -> None:
        self.smoke = smoke
        self.width, self.pairs, self.length = (32, 4, 8) if smoke else (512, 96, 64)
        self.n_segments = 64 if smoke else 2500
        self.window, self.rounds = (0.05, 2) if smoke else (2.0, 5)
        self.learn_steps = 30 if smoke else 20_000
        self.eval_episodes = 2 if smoke else 25
        self.render_steps = 5 if smoke else 500
        self.image = 16 if smoke else 64


def _sync(device: Any) -> None:
    import torch as th

    if th.device(device).type == "cuda":
        th.cuda.synchronize()


def timed_rate(fn: Callable[[], Any], device: Any, window: float, rounds: int, deadline: float) -> dict[str, Any]:
    """Calls/s of ``fn``: the median of ``rounds`` windows of about ``window`` seconds, each closed by a device
    synchronisation (the step queues work without waiting for it), stopping early at ``deadline``."""
    for _ in range(3):
        fn()
    _sync(device)
    rates = []
    for _ in range(rounds):
        if time.perf_counter() > deadline and rates:
            break
        n, start = 0, time.perf_counter()
        while time.perf_counter() - start < window:
            fn()
            n += 1
        _sync(device)
        rates.append(n / (time.perf_counter() - start))
    return {"steps/s": statistics.median(rates), "rounds": rates}


def synthetic_dataset(n: int, length: int, seed: int = 0, image: int | None = None) -> Any:
    """Random segments with scores (the ``rank`` mode pairs them): enough for step timings."""
    from sb3_cpl import PreferenceDataset

    rng = np.random.default_rng(seed)
    if image:
        obs = rng.integers(0, 256, size=(n, length, 3, image, image), dtype=np.uint8)
    else:
        obs = rng.normal(size=(n, length, OBS_DIM)).astype(np.float32)
    action = rng.uniform(-1, 1, size=(n, length, ACT_DIM)).astype(np.float32)
    return PreferenceDataset(obs, action, score=rng.normal(size=n).astype(np.float32))


def _env(image: int | None = None) -> Any:
    from gymnasium import spaces

    from sb3_cpl.envs.point import PointGoalEnv

    env = PointGoalEnv()  # any env with the right spaces: the step timings never step it
    if image:
        env.observation_space = spaces.Box(0, 255, (3, image, image), np.uint8)
    else:
        env.observation_space = spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
    env.action_space = spaces.Box(-1, 1, (ACT_DIM,), np.float32)
    return env


def part_cpl_step(args: argparse.Namespace, sz: Sizes, deadline: float) -> dict[str, Any]:
    import torch as th

    from sb3_cpl import CPL

    data = synthetic_dataset(sz.n_segments, sz.length)
    out: dict[str, Any] = {"config": f"MLP {sz.width}x{sz.width}, {sz.pairs} pairs x {sz.length} steps"}

    def model() -> Any:
        m = CPL(
            "MlpPolicy",
            _env(),
            data,
            batch_size=sz.pairs,
            policy_kwargs=dict(net_arch=[sz.width, sz.width]),
            seed=0,
            device=args.device,
            precision=args.precision,
        )
        m.learn(1, log_interval=None)  # logger and callback set up
        return m

    variants: dict[str, Callable[[Any], None]] = {
        "eager": lambda m: None,
        "torch.compile (loss terms)": lambda m: setattr(m, "_cpl_terms", th.compile(m._cpl_terms)),
        "CUDA graphs (compile reduce-overhead)": lambda m: setattr(
            m, "_cpl_terms", th.compile(m._cpl_terms, mode="reduce-overhead")
        ),
    }
    n_variants = len(variants)
    for i, (name, prepare) in enumerate(variants.items()):
        if name != "eager" and sz.smoke and not args.compile:
            out[name] = {"skipped": "--smoke without --compile (compilation takes minutes on a CPU)"}
            continue
        if "CUDA graphs" in name and th.device(args.device).type != "cuda":
            out[name] = {"skipped": "needs CUDA"}
            continue
        left = deadline - time.perf_counter()
        part_deadline = time.perf_counter() + left / (n_variants - i)
        try:
            m = model()
            out["resolved precision"] = m.resolved_precision
            start = time.perf_counter()
            prepare(m)

            def step(m: Any = m) -> None:
                m.device_metrics.start_step()
                m.train_step()

            step()
            _sync(args.device)
            first = time.perf_counter() - start
            res = timed_rate(step, args.device, sz.window, sz.rounds, part_deadline)
            res["first step s (compilation)"] = first
            m._flush_metrics()
            out[name] = res
        except Exception as e:  # one variant failing (compile on a new card) does not stop the others
            out[name] = {"error": f"{type(e).__name__}: {str(e)[:300]}"}
        print(f"cpl_step {name}: {out[name]}", flush=True)
    eager = out.get("eager", {}).get("steps/s")
    if eager:
        out["500k steps at the best rate, minutes"] = (
            500_000 / max(v["steps/s"] for v in out.values() if isinstance(v, dict) and "steps/s" in v) / 60
        )
    return out


def part_piql_step(args: argparse.Namespace, sz: Sizes, deadline: float) -> dict[str, Any]:
    from sb3_cpl import PIQL

    data = synthetic_dataset(sz.n_segments, sz.length)
    common = dict(
        batch_size=sz.pairs,
        policy_kwargs=dict(net_arch=[sz.width, sz.width]),
        reward_schedule="sequential",
        iql_batch_size=256 if not sz.smoke else 16,
        seed=0,
        device=args.device,
        precision=args.precision,
    )
    reward = PIQL("MlpPolicy", _env(), data, reward_steps=10**9, **common)
    reward._check_phases = lambda total_timesteps: None  # type: ignore[method-assign]  # reward phase only, on purpose
    iql = PIQL("MlpPolicy", _env(), data, reward_steps=3, **common)
    reward.learn(1, log_interval=None)
    iql.learn(5, log_interval=None)  # past the reward phase
    out: dict[str, Any] = {}
    for name, m in (("reward-model phase", reward), ("IQL phase", iql)):

        def step(m: Any = m) -> None:
            m.device_metrics.start_step()
            m.train_step()

        mid = time.perf_counter() + (deadline - time.perf_counter()) / 2 if name.startswith("reward") else deadline
        out[name] = timed_rate(step, args.device, sz.window, sz.rounds, mid)
        print(f"piql_step {name}: {out[name]['steps/s']:.1f} steps/s", flush=True)
    return out


def _learning_data(sz: Sizes) -> tuple[Any, str]:
    from sb3_cpl.data.dataset import PreferenceDataset

    if not sz.smoke:
        cache = os.environ.get("SB3_CPL_CACHE")
        hits = sorted(Path(cache, "datasets").glob("drawer-open-dense-*.npz")) if cache else []
        if hits:
            return PreferenceDataset.load(hits[0]), str(hits[0])
    from sb3_cpl.data.generate.collect import collect

    n_ep = 4 if sz.smoke else 160
    workers = 1 if sz.smoke else min(8, os.cpu_count() or 1)
    data = collect(
        "drawer-open-v3", "dense", "return", seed=0, n_episodes=n_ep, n_segments=10 * n_ep, workers=workers, progress=False
    )
    return data, f"generated here: drawer-open-v3 dense, return teacher, {n_ep} episodes, {10 * n_ep} segments"


def part_learning(args: argparse.Namespace, sz: Sizes, deadline: float) -> dict[str, Any]:
    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_cpl import CPL
    from sb3_cpl.common.evaluation import evaluate_success

    start = time.perf_counter()
    data, source = _learning_data(sz)
    data_s = time.perf_counter() - start
    eval_reserve = 5.0 if sz.smoke else 40.0

    class Budget(BaseCallback):  # stop training when the part's time is nearly spent (the evaluation still runs)
        def _on_step(self) -> bool:
            return time.perf_counter() < deadline - eval_reserve

    model = CPL(
        "MlpPolicy",
        "drawer-open-v3",
        data,
        learning_rate=3e-4,
        batch_size=8 if sz.smoke else 96,
        policy_kwargs=dict(net_arch=[sz.width, sz.width] if sz.smoke else [256, 256]),
        seed=0,
        device=args.device,
        precision=args.precision,
    )
    t = time.perf_counter()
    model.learn(sz.learn_steps, callback=Budget(), log_interval=None)
    train_s = time.perf_counter() - t
    t = time.perf_counter()
    success = evaluate_success(model, "drawer-open-v3", n_episodes=sz.eval_episodes, seed=1000, n_envs=sz.eval_episodes)
    out = {
        "data": source,
        "data s": data_s,
        "gradient steps": model.num_timesteps,
        "train s": train_s,
        "steps/s": model.num_timesteps / train_s,
        "success rate": success,
        "eval episodes": sz.eval_episodes,
        "eval s": time.perf_counter() - t,
    }
    print(f"learning: {out}", flush=True)
    return out


def part_render(args: argparse.Namespace, sz: Sizes, deadline: float) -> dict[str, Any]:
    import gymnasium as gym

    import sb3_cpl  # noqa: F401  (registers the image ids)
    from sb3_cpl import CPL

    out: dict[str, Any] = {"MUJOCO_GL": os.environ.get("MUJOCO_GL")}
    env = gym.make("drawer-open-image-v3", width=sz.image, height=sz.image)
    env.reset(seed=0)
    n, start = 0, time.perf_counter()
    # at least one step: a part that starts late (an earlier part used the budget, a loaded machine) still measures
    while n < 1 or (n < sz.render_steps and time.perf_counter() < deadline - (2 if sz.smoke else 30)):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        n += 1
        if term or trunc:
            env.reset()
    out[f"image env steps/s ({sz.image}x{sz.image}, render included)"] = n / (time.perf_counter() - start)
    env.close()
    data = synthetic_dataset(64 if sz.smoke else 512, sz.length, image=sz.image)
    model = CPL(
        "CnnPolicy",
        _env(image=sz.image),
        data,
        batch_size=sz.pairs if sz.smoke else 32,
        seed=0,
        device=args.device,
        precision=args.precision,
    )
    model.learn(1, log_interval=None)

    def step() -> None:
        model.device_metrics.start_step()
        model.train_step()

    out[f"CnnPolicy CPL steps/s ({sz.pairs if sz.smoke else 32} pairs x {sz.length} frames)"] = timed_rate(
        step, args.device, sz.window, sz.rounds, deadline
    )["steps/s"]
    print(f"render: {out}", flush=True)
    return out


PARTS: dict[str, Callable[[argparse.Namespace, Sizes, float], dict[str, Any]]] = {
    "cpl_step": part_cpl_step,
    "piql_step": part_piql_step,
    "learning": part_learning,
    "render": part_render,
}


def machine(device: str) -> dict[str, Any]:
    import torch as th

    info: dict[str, Any] = {"python": platform.python_version(), "torch": th.__version__, "device": device}
    info["cpu"] = platform.processor() or platform.machine()
    if Path("/proc/cpuinfo").exists():
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
    if th.device(device).type == "cuda":
        info["gpu"] = th.cuda.get_device_name()
        info["cuda"] = th.version.cuda
    info["load_average"] = os.getloadavg()
    return info


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run the chosen parts, each in its budget; write ``args.out`` after each."""
    import torch as th

    if args.device == "auto":
        args.device = "cuda" if th.cuda.is_available() else "cpu"
    sz = Sizes(args.smoke)
    results: dict[str, Any] = {"machine": machine(args.device), "smoke": args.smoke, "command": " ".join(sys.argv)}
    for name in args.parts.split(","):
        budget = (5.0 if args.smoke else BUDGETS[name]) * args.budget_scale
        start = time.perf_counter()
        try:
            results[name] = PARTS[name](args, sz, start + budget)
        except Exception as e:  # report and go on with the next part
            results[name] = {"error": f"{type(e).__name__}: {str(e)[:500]}", "traceback": traceback.format_exc()[-2000:]}
            print(f"{name}: {results[name]['error']}", flush=True)
        results[name]["wall s"] = time.perf_counter() - start
        results[name]["budget s"] = budget
        if args.out:
            _write(args.out, results)
    return results


def _write(path: str, results: dict[str, Any]) -> None:
    from sb3_cpl.data.dataset import atomic_write

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(results, indent=1, default=str)))


def summary(results: dict[str, Any]) -> str:
    lines = [f"machine: {results['machine']}"]
    for name in PARTS:
        r = results.get(name)
        if r is None:
            continue
        if "error" in r:
            lines.append(f"{name}: ERROR {r['error']}")
            continue
        cells = []
        for k, v in r.items():
            if isinstance(v, dict):
                v = v.get("steps/s", v.get("error", v.get("skipped")))
            if isinstance(v, float):
                v = f"{v:.4g}"
            if k not in ("budget s",):
                cells.append(f"{k}: {v}")
        lines.append(f"{name}: " + "; ".join(cells))
    return "\n".join(lines)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--smoke", action="store_true", help="toy sizes, seconds: the code paths, not the numbers")
    p.add_argument("--device", default="auto", help="cuda, cpu or auto (cuda when available)")
    p.add_argument("--precision", default="auto", help="auto (bf16 where native), fp32 or bf16")
    p.add_argument("--parts", default=",".join(PARTS))
    p.add_argument("--compile", action="store_true", help="with --smoke: also the torch.compile variants")
    p.add_argument("--budget-scale", type=float, default=1.0, help="multiply every part's time budget")
    default_out = os.path.join(os.environ["OUT"], "gpu.json") if os.environ.get("OUT") else None
    p.add_argument("--out", default=default_out, help="JSON results (default: $OUT/gpu.json when $OUT is set)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "osmesa" if args.smoke else "egl")
    results = run(args)
    print(summary(results), flush=True)
    return results


if __name__ == "__main__":
    main()
