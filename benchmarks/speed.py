"""Speed of the package's hot paths, each beside its reference measured in the same process ([perf]).

    python benchmarks/speed.py                    # all sections, writes benchmarks/results/speed.json
    python benchmarks/speed.py --sections train   # only the training-step table

Sections:
- ``train``: CPL gradient steps/s at the paper's configuration (MLP 512x512, 96 pairs x 64 steps) and at
  256x256 / 32 pairs. Reference: a plain eager fp32 step written out here (one forward and backward over
  the whole batch, torch's default for-loop Adam). Against it: the package's default (``precision="auto"``,
  ``chunk_size=32``, fused Adam) and each fast path alone or in pairs (fused Adam, chunking, bf16 autocast,
  ``torch.compile`` with ``--compile``), all measured round-robin. Batch sampling is timed on its own and
  reported as a fraction of the default step.
- ``piql``: P-IQL's reward-model and IQL steps/s and parameter count beside CPL's, same data and width.
- ``data``: the rollout rate of ``collect()`` (return teacher: behaviour only) vs the raw Meta-World step rate of
  as many processes stepping at the same time, round by round; the fixed cost of a call; the regret teacher's cost
  per segment (regret minus return run).
- ``eval``: one 25-episode evaluation as the table's runs make it (``SeededEvalCallback``), sequential vs in
  ``--eval-workers`` processes (wall and core seconds, the results checked identical); evaluation episodes/s,
  sequential vs ``n_envs`` environments with batched policy calls.

Every figure is the median of ``--repeats`` timed windows of ``--seconds`` each. On a machine shared with
other jobs the absolute numbers drop; the ratios (same process, interleaved) are what the targets use.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F

OUT = Path(__file__).parent / "results" / "speed.json"
OBS_DIM, ACT_DIM, L = 39, 4, 64
REFERENCE, DEFAULT = "plain fp32 (reference)", "default (auto precision, chunk 32, fused Adam)"
BEFORE = "default before [perf2] (per-step .item() logging, host-side NaN check, unfused Linear+ReLU)"
UNFUSED = "default, unfused Linear+ReLU"


def _learn_step(model: Any) -> Callable[[], None]:
    """One step as ``learn()`` makes it (the step counted in the device-side metrics)."""

    def step() -> None:
        model.device_metrics.start_step()
        model.train_step()

    return step


def rate(fn: Callable[[], Any], seconds: float, repeats: int, warmup: int = 3) -> float:
    """Calls of ``fn`` per second: the median over ``repeats`` windows of about ``seconds``."""
    for _ in range(warmup):
        fn()
    rates = []
    for _ in range(repeats):
        n, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            fn()
            n += 1
        rates.append(n / (time.perf_counter() - start))
    return statistics.median(rates)


def synthetic_dataset(n_segments: int, seed: int = 0) -> Any:
    from sb3_cpl import PreferenceDataset

    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n_segments, L, OBS_DIM)).astype(np.float32)
    action = rng.uniform(-1, 1, size=(n_segments, L, ACT_DIM)).astype(np.float32)
    return PreferenceDataset(obs, action, score=rng.normal(size=n_segments).astype(np.float32))


def make_cpl(width: int, pairs: int, data: Any, policy_kwargs_extra: dict[str, Any] | None = None, **kw: Any) -> Any:
    import gymnasium as gym

    from sb3_cpl import CPL

    env = gym.make("drawer-open-v3")
    policy_kwargs = dict(net_arch=[width, width], **(policy_kwargs_extra or {}))
    return CPL("MlpPolicy", env, data, batch_size=pairs, policy_kwargs=policy_kwargs, seed=0, device="cpu", **kw)


def plain_step(model: Any) -> Callable[[], None]:
    """The reference: the same network and math as CPL's step, eager fp32, the whole batch at once."""
    policy, sampler, opt = model.policy, model.sampler, model.policy.optimizer
    alpha, lam = model.alpha, model.contrastive_bias

    def step() -> None:
        batch = sampler.sample()
        s = batch.mask.shape[0]
        mu = policy(batch.obs.reshape(s * L, OBS_DIM), deterministic=True)
        log_prob = -((mu - batch.action.reshape(s * L, ACT_DIM)) ** 2).sum(-1).view(s, L)
        adv = alpha * (log_prob * batch.mask).sum(1)
        a1, a2 = adv[batch.pairs[:, 0]], adv[batch.pairs[:, 1]]
        y = batch.label
        loss = (y * F.softplus(-(a2 - lam * a1)) + (1 - y) * F.softplus(-(a1 - lam * a2))).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return step


def old_step(model: Any) -> Callable[[], None]:
    """The package's step as it was before [perf2]: per-step ``.item()`` of every loss term for the logger and a
    host-side finite check before ``optimizer.step()`` (a host sync per step)."""
    from stable_baselines3.common.utils import update_learning_rate

    from sb3_cpl.common.checks import check_finite_loss

    def step() -> None:
        update_learning_rate(model.policy.optimizer, model._learning_rate())
        model.policy.optimizer.zero_grad(set_to_none=True)
        terms = model.cpl_backward(model.sampler.sample())
        check_finite_loss("CPL", model.num_timesteps + 1, {"cpl_loss": terms["cpl_loss"]})
        for key, value in terms.items():
            model.logger.record_mean(f"train/{key}", value.item())
        model.policy.optimizer.step()

    return step


def linear_flops(model: Any, rows: int, split: bool = False) -> Any:
    """FLOPs of one training step's matmuls: ``2 * rows * in * out`` per Linear layer forward, the same for the
    weight gradient, and again for the input gradient except at the first layer (its input needs none).
    ``split``: a dict by kind (``forward``, ``input grad``, ``weight grad``) instead of the total."""
    layers = [m for m in model.policy.modules() if isinstance(m, th.nn.Linear)]
    parts = {"forward": 0.0, "input grad": 0.0, "weight grad": 0.0}
    for i, layer in enumerate(layers):
        mac = 2.0 * rows * layer.in_features * layer.out_features
        parts["forward"] += mac
        parts["weight grad"] += mac
        parts["input grad"] += mac if i > 0 else 0.0
    return parts if split else sum(parts.values())


def _fusion(fn: Callable[[], Any], enabled: bool) -> Callable[[], None]:
    """``fn`` with the fused Linear + ReLU of CPU bf16 steps on or off ([perf2]; off: the layers as before)."""
    import sb3_cpl.common.policies as layers

    def step() -> None:
        layers.FUSE_LINEAR_RELU = enabled
        try:
            fn()
        finally:
            layers.FUSE_LINEAR_RELU = True

    return step


def matmul_peak(rows: int, width: int, seconds: float, repeats: int, dtype: th.dtype = th.bfloat16) -> dict[str, float]:
    """FLOP/s of matmuls of a hidden layer's shapes in this process (bf16 unless ``dtype``): forward
    ``(rows, w) @ (w, w)``, input gradient ``(rows, w) @ (w, w)^T`` and weight gradient ``(w, rows) @ (rows, w)``; the
    best is the peak."""
    g = th.Generator().manual_seed(0)
    x = th.randn(rows, width, generator=g).to(dtype)
    w = th.randn(width, width, generator=g).to(dtype)
    shapes = {"forward": lambda: x @ w, "input grad": lambda: x @ w.t(), "weight grad": lambda: x.t() @ x}
    flops = 2.0 * rows * width * width
    return {k: rate(fn, seconds, repeats) * flops for k, fn in shapes.items()}


def section_train(args: argparse.Namespace) -> dict[str, Any]:
    data = synthetic_dataset(2500)
    out: dict[str, Any] = {}
    configs = [tuple(int(v) for v in c.split("x")) for c in args.configs.split(",")]
    for width, pairs in configs:
        name = f"mlp{width}x{width}_{pairs}pairs"
        loop_adam = dict(policy_kwargs_extra=dict(optimizer_kwargs={}))  # torch's default for-loop Adam
        variants: dict[str, dict[str, Any]] = {
            DEFAULT: {},
            "default, for-loop Adam": loop_adam,
            "fp32, whole batch, fused Adam": dict(precision="fp32", chunk_size=None),
            "fp32, chunk 32, fused Adam": dict(precision="fp32"),
            "fp32, chunk 16, fused Adam": dict(precision="fp32", chunk_size=16),
            "bf16, whole batch, fused Adam": dict(precision="bf16", chunk_size=None),
            "bf16, chunk 16, fused Adam": dict(precision="bf16", chunk_size=16),
            "bf16, chunk 64, fused Adam": dict(precision="bf16", chunk_size=64),
        }
        reference = make_cpl(width, pairs, data, precision="fp32", chunk_size=None, **loop_adam)  # type: ignore[arg-type]
        steps: dict[str, Callable[[], Any]] = {REFERENCE: plain_step(reference)}
        before = make_cpl(width, pairs, data)
        before.learn(1)
        steps[BEFORE] = _fusion(old_step(before), False)
        unfused = make_cpl(width, pairs, data)
        unfused.learn(1)
        steps[UNFUSED] = _fusion(_learn_step(unfused), False)
        resolved = None
        for k, kw in variants.items():
            m = make_cpl(width, pairs, data, **kw)
            resolved = resolved or m.resolved_precision
            m.learn(1)  # logger and callback setup
            steps[k] = _learn_step(m)
        if args.compile:
            try:
                m = make_cpl(width, pairs, data)
                m.policy = th.compile(m.policy)  # type: ignore[assignment]
                m.learn(3)
                steps["default + torch.compile"] = m.train_step
            except Exception as e:  # report, don't fail the benchmark
                out[f"{name} torch.compile error"] = f"{type(e).__name__}: {str(e)[:200]}"
        sampler = make_cpl(width, pairs, data).sampler
        steps["batch sampling alone"] = sampler.sample
        skip = [word for word in args.skip.split(",") if word]
        steps = {
            k: fn
            for k, fn in steps.items()
            if k in (REFERENCE, DEFAULT, "batch sampling alone") or not any(w in k for w in skip)
        }
        rates = interleaved_rates(steps, args.seconds, args.repeats)
        res: dict[str, Any] = {"resolved default precision": resolved, "steps/s (median over rounds)": {}}
        for k, r in rates.items():
            res["steps/s (median over rounds)"][k] = statistics.median(r)
        res["ratio to plain fp32 (median of per-round ratios)"] = {
            k: round(statistics.median(a / b for a, b in zip(r, rates[REFERENCE])), 2)
            for k, r in rates.items()
            if k != "batch sampling alone"
        }
        chunk_rows = 2 * min(pairs, 32) * L  # the default chunk: 32 pairs, two segments each
        peak = matmul_peak(chunk_rows, width, args.seconds / 3, args.repeats)
        step_flops = linear_flops(reference, 2 * pairs * L)
        best = max(peak.values())
        res["bf16 matmul FLOP/s of the step's shapes (same process)"] = peak
        res["step GFLOP (matmuls)"] = step_flops / 1e9
        split = linear_flops(reference, 2 * pairs * L, split=True)
        matmul_time = sum(split[k] / peak[k] for k in split)
        res["matmul-only bound (each matmul at its shape's rate, nothing else), fraction of peak"] = round(
            step_flops / matmul_time / best, 3
        )
        res["fraction of the bf16 matmul peak"] = {
            k: round(statistics.median(r) * step_flops / best, 3) for k, r in rates.items() if k != "batch sampling alone"
        }
        res["sampling share of the default step"] = round(
            statistics.median(d / s for d, s in zip(rates[DEFAULT], rates["batch sampling alone"])), 4
        )
        out[name] = res
        print(name, json.dumps(res, indent=1), flush=True)
    return out


def interleaved_rates(fns: dict[str, Callable[[], Any]], seconds: float, rounds: int) -> dict[str, list[float]]:
    """Calls/s of each function, measured round-robin (each round times every function once), so that a change
    of load on a shared machine hits all of them alike; per-round ratios are then comparable."""
    for fn in fns.values():
        for _ in range(3):
            fn()
    rates: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(rounds):
        for k, fn in fns.items():
            n, start = 0, time.perf_counter()
            while time.perf_counter() - start < seconds:
                fn()
                n += 1
            rates[k].append(n / (time.perf_counter() - start))
    return rates


def section_piql(args: argparse.Namespace) -> dict[str, Any]:
    import gymnasium as gym

    from sb3_cpl import PIQL
    from sb3_cpl.common.evaluation import parameter_count
    from sb3_cpl.data.dataset import PreferenceDataset

    path = Path(args.data_dir) / "drawer-open-dense-regret-s0.npz"
    data = PreferenceDataset.load(path) if path.exists() else synthetic_dataset(2500)
    env = gym.make("drawer-open-v3")
    cpl = make_cpl(256, 32, data)
    cpl.learn(1)
    # sequential, IQL batch 256: the steps benchmark.md section 3 timed (reward-model steps and IQL steps apart)
    seq = dict(reward_schedule="sequential", iql_batch_size=256)
    piql = PIQL("MlpPolicy", env, data, batch_size=32, reward_steps=10, policy_kwargs=dict(net_arch=[256, 256]), seed=0, **seq)
    piql.learn(12)  # past the reward phase: IQL steps from here on

    piql_reward = PIQL(
        "MlpPolicy", env, data, batch_size=32, reward_steps=10**9, policy_kwargs=dict(net_arch=[256, 256]), **seq
    )
    piql_reward.learn(1)
    res = {
        "data": str(path) if path.exists() else "synthetic 2500 segments",
        "cpl steps/s (default)": rate(cpl.train_step, args.seconds, args.repeats),
        "piql iql steps/s": rate(piql.train_step, args.seconds, args.repeats),
        "piql reward-model steps/s": rate(piql_reward.train_step, args.seconds, args.repeats),
        "cpl parameters": parameter_count(cpl),
        "piql parameters": parameter_count(piql),
    }
    # profiles at the table's settings (compare.py's defaults): P-IQL's reward model and IQL together, IQL on the
    # transitions of a pair batch's segments; IPL on a batch of 32 pairs; every network 256x256
    from sb3_cpl import IPL

    net, critics = dict(net_arch=[256, 256]), dict(critic_net_arch=[256, 256])
    # the reward-model phase of a run (its first --reward-fraction): the reward model and IQL at every step
    joint = PIQL("MlpPolicy", env, data, batch_size=32, reward_steps=10**9, policy_kwargs=net, reward_kwargs=net, **critics)
    joint.learn(1)
    ipl = IPL("MlpPolicy", env, data, batch_size=32, policy_kwargs=net, seed=0, **critics)
    ipl.learn(1)
    rows = 2 * 32 * data.segment_length  # the reward model's and IPL's batch of segment states, 256 wide
    peak = max(matmul_peak(rows, 256, args.seconds / 3, args.repeats, dtype=th.float32).values())
    for name, model in (("cpl (default)", cpl), ("piql joint (reward model + iql)", joint), ("piql iql", piql), ("ipl", ipl)):
        timing = dict(seconds=args.seconds, repeats=args.repeats, peak=peak)
        res[f"{name}: profile"] = step_profile(_learn_step(model), steps=3, **timing)
    print("piql", json.dumps(res, indent=1), flush=True)
    return res


MATMULS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")


def step_profile(
    fn: Callable[[], Any], steps: int, seconds: float = 0.0, repeats: int = 3, peak: float | None = None
) -> dict[str, float]:
    """``torch.profiler`` over ``steps`` calls of ``fn``: matmuls per step (forward ``addmm``, backward ``mm``; a
    Linear layer's forward pass is one, its backward one or two), their share of the step's CPU time, the FLOPs
    they make (from their shapes), and the matmul FLOP/s while they run.

    The profiler adds some microseconds to every operator, so the profiled share undercounts the matmuls of a step
    of many small operators. With ``seconds`` the step is also timed without the profiler (the median of ``repeats``
    windows) and set against its matmul time (as profiled: long operators, little inflated) and, with ``peak`` (fp32
    matmul FLOP/s of the step's main shape in this process), against its FLOP limit: the time its matmul FLOPs take
    at the peak.
    """
    from torch.profiler import ProfilerActivity, profile

    fn()
    plain = 1.0 / rate(fn, seconds, repeats) if seconds > 0 else None
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True, with_flops=True) as prof:
        for _ in range(steps):
            fn()
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    mm = [e for e in events if e.key in MATMULS]
    mm_time = sum(e.self_cpu_time_total for e in mm)  # microseconds
    flops = sum(e.flops for e in mm)
    res = {
        "ms per step (profiled)": total / steps / 1e3,
        "matmuls per step": sum(e.count for e in mm) / steps,
        "matmul share of the step": mm_time / total,
        "matmul GFLOP per step": flops / steps / 1e9,
        "matmul GFLOP/s (while in matmuls)": flops / max(mm_time, 1e-9) / 1e3,
        "step GFLOP/s (matmul FLOPs over the whole step)": flops / max(total, 1e-9) / 1e3,
        "aten ops per step": sum(e.count for e in events if e.key.startswith("aten::")) / steps,
    }
    if plain is not None:
        res["ms per step (no profiler)"] = plain * 1e3
        res["step over its matmul time (no profiler)"] = plain / (mm_time / steps / 1e6)
        if peak:
            res["fp32 matmul peak GFLOP/s (same process)"] = peak / 1e9
            res["step over its FLOP limit at that peak"] = plain / (flops / steps / peak)
    return res


def _raw_env() -> tuple[Any, Callable[[], None]]:
    """``drawer-open-v3`` (the env as ``collect`` builds it, ``gym.make``'s own time limit) and its raw step: a random
    action, a reset at the end of an episode."""
    import warnings

    import gymnasium as gym

    import sb3_cpl.envs  # noqa: F401  (registers the Meta-World ids)

    warnings.filterwarnings("ignore", module="gymnasium")
    env = gym.make("drawer-open-v3", disable_env_checker=True)
    env.reset(seed=0)
    space = env.action_space

    def env_step() -> None:
        _, _, term, trunc, _ = env.step(space.sample())
        if term or trunc:
            env.reset()

    return env, env_step


def _raw_rate(seconds: float) -> float:
    """Env steps/s of ``drawer-open-v3`` with random actions in this process (:func:`_raw_env`)."""
    env, env_step = _raw_env()
    out = rate(env_step, seconds, repeats=1, warmup=10)  # one window: the rounds of section_data repeat it
    env.close()
    return out


def _raw_rate_parallel(seconds: float, workers: int) -> float:
    """The raw rate summed over ``workers`` processes stepping at the same time (the ceiling for ``workers``)."""
    if workers <= 1:
        return _raw_rate(seconds)
    import multiprocessing as mp

    with mp.get_context("fork").Pool(workers) as pool:
        return float(sum(pool.map(_raw_rate, [seconds] * workers)))


def rollout_breakdown(n_episodes: int = 20) -> dict[str, float]:
    """Where one worker's time goes (drawer-open-v3, the default behaviour, return teacher): the shares of
    ``env.step``, the behaviour call, saving simulator states, ``env.reset`` and the rest (segment cutting, lists),
    timed inside :class:`~sb3_cpl.data.generate.workers.EpisodeWorker` in this process after 3 warm-up episodes.

    After each timed episode the raw env (:func:`_raw_env`: random actions, ``gym.make``'s own time limit) makes
    as many steps in the same process, so ``raw us per step (interleaved)`` and the worker's ``us per step`` see the
    same load; their ratio is ``efficiency vs raw (same process)``: one worker's episodes against the raw rate,
    without the fixed cost of a ``collect`` call (env probe, worker start-up), which :func:`section_data` times."""

    from sb3_cpl.data.generate.behaviour import make_behaviour
    from sb3_cpl.data.generate.collect import _make_kwargs, _resolve_config
    from sb3_cpl.data.generate.workers import EpisodeJob, EpisodeWorker

    cfg, _ = _resolve_config("drawer-open-v3", "dense", "return", 0, None, None, {})
    beh = make_behaviour(cfg.behaviour, cfg.env_id, cfg.behaviour_params)
    worker = EpisodeWorker(EpisodeJob(cfg, _make_kwargs(cfg), beh, None, np.full(cfg.n_episodes, 5)))
    spent = {"env.step": 0.0, "behaviour": 0.0, "get_sim_state": 0.0, "env.reset": 0.0}

    def timed(fn: Callable[..., Any], key: str) -> Callable[..., Any]:
        def inner(*a: Any, **k: Any) -> Any:
            start = time.perf_counter()
            out = fn(*a, **k)
            spent[key] += time.perf_counter() - start
            return out

        return inner

    worker.env.step = timed(worker.env.step, "env.step")  # type: ignore[method-assign]
    worker.env.reset = timed(worker.env.reset, "env.reset")  # type: ignore[method-assign]
    base: Any = worker.env.unwrapped
    base.get_sim_state = timed(base.get_sim_state, "get_sim_state")

    class TimedBehaviour:
        """The behaviour, its calls timed (everything else passed through)."""

        def __call__(self, obs: np.ndarray) -> np.ndarray:
            return timed(beh, "behaviour")(obs)

        def __getattr__(self, name: str) -> Any:
            return getattr(beh, name)

    worker.behaviour = TimedBehaviour()  # type: ignore[assignment]
    raw_env, raw_step = _raw_env()

    def raw_steps(n: int) -> float:
        start = time.perf_counter()
        for _ in range(n):
            raw_step()
        return time.perf_counter() - start

    for i in range(3):
        worker.run(i)
        raw_steps(250)
    spent.update(dict.fromkeys(spent, 0.0))
    total, raw_total, steps = 0.0, 0.0, 0
    for i in range(3, 3 + n_episodes):
        start = time.perf_counter()
        length = worker.run(i)["length"]
        total += time.perf_counter() - start
        raw_total += raw_steps(length)
        steps += length
    raw_env.close()
    out = {f"share: {k}": v / total for k, v in spent.items()}
    out["share: other"] = 1.0 - sum(spent.values()) / total
    out["us per step"] = total / steps * 1e6
    out["raw us per step (interleaved)"] = raw_total / steps * 1e6
    out["efficiency vs raw (same process)"] = raw_total / total
    return out


def section_data(args: argparse.Namespace) -> dict[str, Any]:
    """``collect()`` (return teacher, the default behaviour) against the raw env rate with the same number of
    processes, round by round (a raw window, the collect run, another raw window: the run is compared with the mean
    of the two windows, so both see about the same load); the ratio of each round, median over rounds. The fixed cost
    of a call (env probe, worker start-up) is measured on its own (two episodes of 2 steps per worker) and is inside
    the collect rates, whose runs are ``--episodes-per-worker`` episodes (the dense preset's whole dataset is 500)."""
    from sb3_cpl.data.generate.collect import collect

    def run(workers: int, n_ep: int, length: int = 250, teacher: str = "return") -> float:
        start = time.perf_counter()
        collect(
            "drawer-open-v3", "dense", teacher, seed=0, n_episodes=n_ep, n_segments=n_ep, workers=workers,
            episode_length=length, segment_length=min(length, 64), progress=False,
        )  # fmt: skip
        return time.perf_counter() - start

    res: dict[str, Any] = {"workers": args.workers, "episodes per worker": args.episodes_per_worker}
    per_round: dict[str, list[float]] = {}
    for _ in range(args.repeats):
        for w in sorted({1, args.workers}):
            # the raw rate just before and just after the collect run: their mean brackets the run's load
            before = _raw_rate_parallel(args.seconds, w)
            n_ep = args.episodes_per_worker * w
            steps_s = n_ep * 250 / run(w, n_ep)
            raw = 0.5 * (before + _raw_rate_parallel(args.seconds, w))
            per_round.setdefault(f"raw x {w} processes: env steps/s", []).append(raw)
            per_round.setdefault(f"return teacher, {w} workers: env steps/s", []).append(steps_s)
            per_round.setdefault(f"collect efficiency, {w} workers (vs raw x {w})", []).append(steps_s / raw)
    res.update({k: statistics.median(v) for k, v in per_round.items()})
    res["per round"] = per_round
    res["fixed cost per call (s), 1 worker"] = statistics.median(run(1, 2, length=2) for _ in range(3))
    res[f"fixed cost per call (s), {args.workers} workers"] = statistics.median(
        run(args.workers, 2 * args.workers, length=2) for _ in range(3)
    )
    n_ep = (args.regret_episodes_per_worker or args.episodes_per_worker) * args.workers
    t_return, t_regret = run(args.workers, n_ep), run(args.workers, n_ep, teacher="regret")
    res["regret labelling s per segment (wall, all workers)"] = (t_regret - t_return) / n_ep
    res["regret labelling core-s per segment"] = (t_regret - t_return) * args.workers / n_ep
    res["one worker's time (same process)"] = rollout_breakdown()
    if args.workers > 1:  # the same, in as many processes at once as the pool has workers (their load on the cores)
        import multiprocessing as mp

        with mp.get_context("fork").Pool(args.workers) as pool:
            each = pool.map(rollout_breakdown, [20] * args.workers)
        res[f"{args.workers} workers at once (same process each)"] = {
            "efficiency vs raw (same process), each": [b["efficiency vs raw (same process)"] for b in each],
            "us per step, each": [b["us per step"] for b in each],
        }
    print("data", json.dumps(res, indent=1), flush=True)
    return res


def _cpu_seconds() -> float:
    """CPU seconds of this process and of its finished children (user + system)."""
    import resource

    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def seeded_evaluation(model: Any, env_id: str, episodes: int, workers: int, log_dir: str) -> dict[str, Any]:
    """One evaluation as ``compare.py`` runs it (:class:`SeededEvalCallback`, episode ``i`` reset with
    ``10_000 + i``) in ``workers`` processes: wall and CPU seconds (children included), returns and successes."""
    from stable_baselines3.common.monitor import Monitor

    from sb3_cpl.common.evaluation import SeededEvalCallback

    env = Monitor(gym_make(env_id))
    cb = SeededEvalCallback(
        env, seed=10_000, n_workers=workers, n_eval_episodes=episodes, eval_freq=1, log_path=log_dir, verbose=0
    )
    cb.init_callback(model)
    cpu, start = _cpu_seconds(), time.perf_counter()
    cb.on_step()
    wall, cpu = time.perf_counter() - start, _cpu_seconds() - cpu
    env.close()
    return {"wall": wall, "cpu": cpu, "returns": cb.evaluations_results[-1], "successes": cb.evaluations_successes[-1]}


def gym_make(env_id: str) -> Any:
    import gymnasium as gym

    import sb3_cpl.envs  # noqa: F401  (registers the Meta-World ids)

    return gym.make(env_id)


def batched_actions_identical(model: Any, rows: int = 25, seed: int = 0) -> bool:
    """Whether one ``predict`` of ``rows`` observations gives, bit for bit, the actions of ``rows`` 1-row calls."""
    obs = np.random.default_rng(seed).normal(size=(rows, OBS_DIM)).astype(np.float32)
    batch = model.predict(obs, deterministic=True)[0]
    return bool(np.array_equal(batch, np.stack([model.predict(o, deterministic=True)[0] for o in obs])))


def section_eval(args: argparse.Namespace) -> dict[str, Any]:
    """A 25-episode evaluation of ``drawer-open-v3`` as the table's runs make it, in this process vs in
    ``--eval-workers`` processes, round by round (the same returns and successes, checked); and the batched
    evaluation of ``evaluate_success`` (one ``predict`` for ``n_envs`` observations: not bit-identical)."""
    import tempfile

    from stable_baselines3.common.logger import Logger

    from sb3_cpl.common.evaluation import evaluate_success

    model = make_cpl(256, 32, synthetic_dataset(64))
    model.set_logger(Logger(None, []))  # EvalCallback records its means in the model's logger
    res: dict[str, Any] = {"env": "drawer-open-v3", "episodes": 25, "workers": args.eval_workers}
    rounds: dict[str, list[float]] = {}
    identical = True
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeats):
            seq = seeded_evaluation(model, "drawer-open-v3", 25, 1, f"{tmp}/seq")
            par = seeded_evaluation(model, "drawer-open-v3", 25, args.eval_workers, f"{tmp}/par")
            identical &= seq["returns"] == par["returns"] and seq["successes"] == par["successes"]
            for name, r in (("sequential", seq), (f"{args.eval_workers} workers", par)):
                rounds.setdefault(f"{name}: wall s", []).append(r["wall"])
                rounds.setdefault(f"{name}: core s (children included)", []).append(r["cpu"])
            rounds.setdefault("wall speed-up", []).append(seq["wall"] / par["wall"])
    res |= {k: statistics.median(v) for k, v in rounds.items()}
    res["per round"] = rounds
    res["parallel results identical to sequential (returns and successes, every round)"] = identical
    res["one batched predict of 25 observations identical to 25 one-row predicts"] = batched_actions_identical(model)
    for n_envs in (1, 5, 25):
        start = time.perf_counter()
        evaluate_success(model, "drawer-open-v3", n_episodes=25, seed=0, n_envs=n_envs)
        res[f"episodes/s, n_envs={n_envs}"] = 25 / (time.perf_counter() - start)
    print("eval", json.dumps(res, indent=1), flush=True)
    return res


def machine() -> dict[str, Any]:
    flags = ""
    if Path("/proc/cpuinfo").exists():
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = line
                break
    import stable_baselines3

    from sb3_cpl.io.provenance import code_revision, cpu_name

    return {
        "cpu": platform.processor() or platform.machine(),
        "cpu_name": cpu_name(),
        "revision": code_revision(),
        "cores": os.cpu_count(),
        "torch_threads": th.get_num_threads(),
        "cpu_capability": th.backends.cpu.get_cpu_capability(),
        "flags": sorted(f for f in flags.split() if f.startswith(("avx512_bf16", "amx", "avx512f", "avx2", "fma"))),
        "python": platform.python_version(),
        "torch": th.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "load_average": os.getloadavg(),
    }


def markdown(results: dict[str, Any]) -> str:
    """The speed tables of benchmark.md from the JSON results."""
    lines: list[str] = []
    train = results.get("train", {})
    configs = [k for k in train if k.startswith("mlp")]
    if configs:
        names = list(train[configs[0]]["steps/s (median over rounds)"])
        lines += ["| variant | " + " | ".join(f"{c}: steps/s | ratio" for c in configs) + " |"]
        lines += ["|---|" + "---|---|" * len(configs)]
        for n in names:
            cells = []
            for c in configs:
                rate_ = train[c]["steps/s (median over rounds)"].get(n)
                ratio = train[c]["ratio to plain fp32 (median of per-round ratios)"].get(n)
                cells += [f"{rate_:.1f}" if rate_ is not None else "–", f"{ratio:.2f}x" if ratio is not None else ""]
            lines += [f"| {n} | " + " | ".join(cells) + " |"]
        fractions = ", ".join(
            f"{c} {100 * train[c]['fraction of the bf16 matmul peak'][DEFAULT]:.0f}%"
            for c in configs
            if "fraction of the bf16 matmul peak" in train[c]
        )
        if fractions:
            lines += ["", f"Default step as a fraction of this machine's bf16 matmul peak (same process): {fractions}."]
        shares = ", ".join(f"{c} {100 * train[c]['sampling share of the default step']:.1f}%" for c in configs)
        lines += ["", f"Batch sampling as a share of the default step: {shares}."]
    if "piql" in results:
        r = results["piql"]
        lines += [
            "",
            f"CPL vs P-IQL (256x256, batch 32, {r['data']}): CPL {r['cpl steps/s (default)']:.1f} steps/s with "
            f"{r['cpl parameters']:,} parameters; P-IQL reward-model phase {r['piql reward-model steps/s']:.1f} steps/s, "
            f"IQL phase {r['piql iql steps/s']:.1f} steps/s, {r['piql parameters']:,} parameters.",
        ]
    if "data" in results:
        r = results["data"]
        w = r["workers"]
        lines += [
            "",
            f"Data generation (drawer-open-v3, {r['episodes per worker']} episodes of 250 steps per worker, return "
            f"teacher): collect() at {100 * r['collect efficiency, 1 workers (vs raw x 1)']:.0f}% of the raw env rate "
            f"on 1 worker ({r['return teacher, 1 workers: env steps/s']:.0f} vs "
            f"{r['raw x 1 processes: env steps/s']:.0f} steps/s) and "
            f"{100 * r[f'collect efficiency, {w} workers (vs raw x {w})']:.0f}% of raw x {w} on {w} workers "
            f"({r[f'return teacher, {w} workers: env steps/s']:.0f} vs {r[f'raw x {w} processes: env steps/s']:.0f}); "
            f"fixed cost per call {r['fixed cost per call (s), 1 worker']:.2f} s (1 worker), "
            f"{r[f'fixed cost per call (s), {w} workers']:.2f} s ({w} workers); the regret teacher adds "
            f"{r['regret labelling core-s per segment']:.3f} core-seconds per segment.",
        ]
    if "eval" in results:
        r = results["eval"]
        lines += [
            "",
            "Evaluation (drawer-open-v3, 25 episodes): "
            + ", ".join(f"{k} {v:.1f}" for k, v in r.items() if k.startswith("episodes"))
            + ".",
        ]
        w = r.get("workers")
        if w is not None and f"{w} workers: wall s" in r:
            lines += [
                "",
                f"One seeded 25-episode evaluation (SeededEvalCallback): sequential {r['sequential: wall s']:.1f} s wall, "
                f"{r['sequential: core s (children included)']:.1f} core-s; {w} workers {r[f'{w} workers: wall s']:.1f} s "
                f"wall, {r[f'{w} workers: core s (children included)']:.1f} core-s (wall speed-up "
                f"{r['wall speed-up']:.2f}x, results identical: "
                f"{r['parallel results identical to sequential (returns and successes, every round)']}).",
            ]
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sections", default="train,piql,data,eval")
    p.add_argument("--seconds", type=float, default=3.0, help="length of one timed window")
    p.add_argument("--repeats", type=int, default=5, help="timed windows (rounds) per figure")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--configs", default="512x96,256x32", help="train section: WIDTHxPAIRS, comma-separated")
    p.add_argument("--workers", type=int, default=2, help="collection workers (data section)")
    p.add_argument("--episodes-per-worker", type=int, default=40, help="data section: episodes per worker")
    p.add_argument(
        "--regret-episodes-per-worker",
        type=int,
        default=None,
        help="data section: episodes per worker of the regret-labelling timing (default: --episodes-per-worker)",
    )
    p.add_argument("--eval-workers", type=int, default=2, help="eval section: processes of the parallel evaluation")
    p.add_argument(
        "--skip",
        default="",
        help="train section: leave out the variants whose name holds one of these comma-separated words (e.g. bf16, "
        "emulated and slow on a CPU without native bf16); the reference and the default always run",
    )
    p.add_argument("--compile", action="store_true", help="also time torch.compile (slow first call)")
    p.add_argument("--data-dir", default=os.environ.get("SB3_CPL_BENCH_DATA", "/tmp/sb3_cpl_bench"))
    p.add_argument("--out", default=str(OUT))
    p.add_argument("--report", action="store_true", help="print the markdown tables of --out and exit")
    args = p.parse_args()
    if args.report:
        print(markdown(json.loads(Path(args.out).read_text())))
        return
    th.set_num_threads(args.threads)
    import sb3_cpl  # noqa: F401
    from sb3_cpl.data.dataset import atomic_write

    results: dict[str, Any] = json.loads(Path(args.out).read_text()) if Path(args.out).exists() else {}
    sections = {"train": section_train, "piql": section_piql, "data": section_data, "eval": section_eval}
    for name in args.sections.split(","):
        results[name] = sections[name](args) | {"machine": machine(), "command": " ".join(["python", *sys.argv])}
        atomic_write(args.out, lambda tmp: Path(tmp).write_text(json.dumps(results, indent=1)))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
