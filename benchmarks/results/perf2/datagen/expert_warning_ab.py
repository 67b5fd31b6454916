"""Same-process A/B of the scripted expert's call: a ``warnings.catch_warnings`` block per call (the code before
the change) against the one filter kept first in the list (``sb3_cpl.envs.metaworld.ignore_move_warning``).

Two measurements, the variants alternated round by round so that both see the same load: the expert call alone on
the observations of one expert episode of drawer-open-v3, and a regret-teacher ``collect`` (the ``hard`` preset,
3 episodes, seed 3), whose arrays digest must be the same for both. Run from the repository root:

    python benchmarks/results/perf2/datagen/expert_warning_ab.py --out benchmarks/results/perf2/datagen/expert_warning_ab.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import tempfile
import time
import timeit
import warnings
from typing import Any

import gymnasium as gym
import numpy as np

import sb3_cpl.envs.metaworld as mw
from sb3_cpl.data.generate.collect import collect
from sb3_cpl.io.provenance import arrays_digest

NEW_CALL = mw.ScriptedExpert.__call__


def old_call(self: mw.ScriptedExpert, obs: np.ndarray) -> np.ndarray:
    """The call as it was: a catch_warnings block around every call."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Constant\\(s\\) may be too high")
        action = self._policy.get_action(np.asarray(obs, dtype=np.float64))
    return np.minimum(np.maximum(np.asarray(action, dtype=np.float32), -1.0), 1.0)


VARIANTS = {"old": old_call, "new": NEW_CALL}


def expert_call_us(rounds: int) -> dict[str, list[float]]:
    env = gym.make("drawer-open-v3")
    expert = mw.ScriptedExpert("drawer-open-v3")
    obs, _ = env.reset(seed=0)
    episode = [obs]
    for _ in range(200):
        obs, *_ = env.step(expert(obs))
        episode.append(obs)
    for o in episode:  # the same actions
        np.testing.assert_array_equal(old_call(expert, o), NEW_CALL(expert, o))
    out: dict[str, list[float]] = {"old": [], "new": []}
    for r in range(rounds):
        for name in ("old", "new") if r % 2 == 0 else ("new", "old"):
            call = VARIANTS[name]
            seconds = timeit.timeit(lambda call=call: [call(expert, o) for o in episode], number=20)  # type: ignore[misc]
            out[name].append(seconds / (20 * len(episode)) * 1e6)
    return out


def regret_collect_s(rounds: int) -> tuple[dict[str, list[float]], dict[str, list[str]]]:
    seconds: dict[str, list[float]] = {"old": [], "new": []}
    digests: dict[str, set[str]] = {"old": set(), "new": set()}
    with tempfile.TemporaryDirectory() as d:
        for r in range(rounds):
            for name in ("old", "new") if r % 2 == 0 else ("new", "old"):
                mw.ScriptedExpert.__call__ = VARIANTS[name]  # type: ignore[method-assign]
                out = os.path.join(d, f"{name}{r}.npz")
                start = time.perf_counter()
                collect("drawer-open-v3", preset="hard", n_episodes=3, seed=3, workers=1, progress=False, out=out)
                seconds[name].append(time.perf_counter() - start)
                digests[name].add(arrays_digest(out))
        mw.ScriptedExpert.__call__ = NEW_CALL  # type: ignore[method-assign]
    return seconds, {k: sorted(v) for k, v in digests.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    warnings.filterwarnings("ignore", module="gymnasium")
    calls = expert_call_us(2 * args.rounds)
    collect_s, digests = regret_collect_s(args.rounds)

    def med(v: dict[str, list[float]]) -> dict[str, float]:
        return {k: float(np.median(x)) for k, x in v.items()}

    cpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    result: dict[str, Any] = {
        "cpu": next((ln.split(":", 1)[1].strip() for ln in cpu.splitlines() if ln.startswith("Model name")), "?"),
        "load_average_end": os.getloadavg(),
        "expert_call_us": calls,
        "expert_call_old_over_new": med(calls)["old"] / med(calls)["new"],
        "regret_collect_s": collect_s,
        "regret_collect_old_over_new": med(collect_s)["old"] / med(collect_s)["new"],
        "arrays_digests": digests,
    }
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1)
    print(json.dumps({k: v for k, v in result.items() if "over" in k or k == "arrays_digests"}))


if __name__ == "__main__":
    main()
