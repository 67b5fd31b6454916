"""bf16 against fp32 for one MLP training step on this CPU, in one process: does bf16 pay here?

    python benchmarks/bf16_native.py --out benchmarks/results/perf2/bf16_native.json

The step is the table's CPL policy at the CPU preset (MLP 256x256, 39 -> 4, 4,096 state-action rows: 32 pairs of
64-step segments), forward under autocast when bf16, backward, one torch thread; fp32 and bf16 windows alternate
(``--repeats`` rounds of ``--seconds`` each) so that a change of load hits both. Also records what the package
decides here: ``precision="auto"``'s choice and whether the fused oneDNN bf16 Linear+ReLU can run.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch as th
from speed import rate  # benchmarks/speed.py: calls per second over timed windows

from sb3_cpl.common.offline import native_bf16, resolve_precision
from sb3_cpl.common.policies import _fused_linear_relu_available, mlp_forward
from sb3_cpl.data.dataset import atomic_write
from sb3_cpl.io.provenance import cpu_name


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--rows", type=int, default=4096)
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    th.set_num_threads(1)
    th.manual_seed(0)
    w = args.width
    hidden = th.nn.Sequential(th.nn.Linear(39, w), th.nn.ReLU(), th.nn.Linear(w, w), th.nn.ReLU())
    head = th.nn.Linear(w, 4)
    x = th.randn(args.rows, 39)

    def step(bf16: bool) -> None:
        with th.autocast("cpu", dtype=th.bfloat16, enabled=bf16):
            y = head(mlp_forward(hidden, x))
        y.float().square().mean().backward()

    rates: dict[str, list[float]] = {"fp32": [], "bf16": []}
    for _ in range(args.repeats):
        for name in ("fp32", "bf16"):
            one_window = rate(lambda bf16=name == "bf16": step(bf16), args.seconds, repeats=1, warmup=1)
            rates[name].append(round(one_window, 2))
    cpu = th.device("cpu")
    result = {
        "cpu": cpu_name(),
        "native_bf16": native_bf16(cpu),
        "auto_resolves_to": resolve_precision("auto", cpu),
        "fused_linear_relu": _fused_linear_relu_available(),
        "width": w,
        "rows": args.rows,
        "steps_per_s": rates,
        "bf16_over_fp32_median": round(
            sorted(rates["bf16"])[len(rates["bf16"]) // 2] / sorted(rates["fp32"])[len(rates["fp32"]) // 2], 3
        ),
        "torch": th.__version__,
    }
    print(json.dumps(result, indent=1))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write(args.out, lambda tmp: Path(tmp).write_text(json.dumps(result, indent=1) + "\n"))


if __name__ == "__main__":
    main()
