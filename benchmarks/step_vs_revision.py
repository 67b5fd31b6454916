"""The default CPL training step of this tree beside the same step of an earlier revision and the plain fp32 step
(``speed.py``'s reference), all in one process, round by round ([perf3]).

    python benchmarks/step_vs_revision.py --rev main --configs 256x32,512x96

The revision's ``sb3_cpl`` is exported with ``git archive`` into a temporary folder and imported as
``sb3_cpl_rev`` (its imports renamed), so that both versions train side by side on the same data. Each round
times every variant for ``--steps`` steps, by the wall clock and by this thread's CPU time (the second is less
moved by other jobs on a shared machine); the figures are medians over the rounds, the ratios medians of the
per-round ratios to the plain step.
"""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import speed
import torch as th

ROOT = Path(__file__).resolve().parents[1]
OUT = Path(__file__).parent / "results" / "perf3" / "step_vs_revision.json"
REV_PACKAGE = "sb3_cpl_rev"


def import_revision(rev: str, folder: Path) -> Any:
    """``sb3_cpl`` as it is at git revision ``rev``, imported as :data:`REV_PACKAGE` from ``folder``."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "sb3_cpl"], check=True, capture_output=True)
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive.stdout, check=True)
    package = folder / REV_PACKAGE
    (folder / "sb3_cpl").rename(package)
    for path in package.rglob("*.py"):
        path.write_text(re.sub(r"\bsb3_cpl\b", REV_PACKAGE, path.read_text()))
    sys.path.insert(0, str(folder))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium: the env ids registered again (the same envs)
        return importlib.import_module(REV_PACKAGE)


def rev_model(rev_pkg: Any, width: int, pairs: int, data: Any) -> Any:
    """The revision's default CPL at ``speed.py``'s settings (its own dataset class, the same arrays)."""
    import gymnasium as gym

    rev_data = rev_pkg.PreferenceDataset(data.obs, data.action, score=data.score)
    policy_kwargs = dict(net_arch=[width, width])
    env = gym.make("drawer-open-v3")
    return rev_pkg.CPL("MlpPolicy", env, rev_data, batch_size=pairs, policy_kwargs=policy_kwargs, seed=0, device="cpu")


def timed_rounds(fns: dict[str, Callable[[], Any]], steps: int, rounds: int) -> dict[str, dict[str, list[float]]]:
    """Steps/s of each function per round, by the wall clock and by this thread's CPU time."""
    for fn in fns.values():
        for _ in range(3):
            fn()
    out: dict[str, dict[str, list[float]]] = {"wall": {k: [] for k in fns}, "cpu": {k: [] for k in fns}}
    for _ in range(rounds):
        for k, fn in fns.items():
            wall, cpu = time.perf_counter(), time.thread_time()
            for _ in range(steps):
                fn()
            out["wall"][k].append(steps / (time.perf_counter() - wall))
            out["cpu"][k].append(steps / (time.thread_time() - cpu))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rev", default="main", help="the git revision to compare with")
    p.add_argument("--configs", default="256x32,512x96", help="WIDTHxPAIRS, comma-separated")
    p.add_argument("--steps", type=int, default=4, help="steps per variant and round")
    p.add_argument("--rounds", type=int, default=20)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=str(OUT))
    args = p.parse_args()
    th.set_num_threads(args.threads)
    from sb3_cpl.io.provenance import code_revision, cpu_name

    rev_commit = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", args.rev], check=True, capture_output=True, text=True
    ).stdout.strip()
    data = speed.synthetic_dataset(2500)
    results: dict[str, Any] = {
        "revision": {"rev": args.rev, "commit": rev_commit},
        "this tree": code_revision(),
        "cpu": cpu_name(),
        "machine": speed.machine(),
        "command": " ".join(["python", *sys.argv]),
    }
    with tempfile.TemporaryDirectory() as tmp:
        rev_pkg = import_revision(args.rev, Path(tmp))
        for config in args.configs.split(","):
            width, pairs = (int(v) for v in config.split("x"))
            loop_adam = dict(optimizer_kwargs={})  # torch's default for-loop Adam, as speed.py's reference
            reference = speed.make_cpl(width, pairs, data, precision="fp32", chunk_size=None, policy_kwargs_extra=loop_adam)
            steps: dict[str, Callable[[], Any]] = {speed.REFERENCE: speed.plain_step(reference)}
            old = rev_model(rev_pkg, width, pairs, data)
            old.learn(1)
            steps[f"default at {args.rev}"] = speed._learn_step(old)
            new = speed.make_cpl(width, pairs, data)
            new.learn(1)
            steps["default, this tree"] = speed._learn_step(new)
            if pairs > 32:  # the default cuts the batch into pieces of 32 pairs
                whole = speed.make_cpl(width, pairs, data, chunk_size=None)
                whole.learn(1)
                steps["this tree, whole batch (chunk_size=None)"] = speed._learn_step(whole)
            rates = timed_rounds(steps, args.steps, args.rounds)
            res: dict[str, Any] = {"resolved default precision": new.resolved_precision}
            for clock, by_variant in rates.items():
                ref = by_variant[speed.REFERENCE]
                res[f"steps/s ({clock})"] = {k: statistics.median(v) for k, v in by_variant.items()}
                res[f"ratio to plain fp32 ({clock}, median of per-round ratios)"] = {
                    k: round(statistics.median(a / b for a, b in zip(v, ref)), 3) for k, v in by_variant.items()
                }
            res["per round"] = rates
            results[f"mlp{width}x{width}_{pairs}pairs"] = res
            print(config, json.dumps({k: v for k, v in res.items() if k != "per round"}, indent=1), flush=True)
    results["python"] = platform.python_version()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
