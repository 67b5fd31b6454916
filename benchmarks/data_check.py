"""A regenerated dataset against the summary recorded when its preset was measured: is it the same data?

    python benchmarks/data_check.py --data-dir /work/bench_data --preset hard --out results/hard_data/regen.json

For every ``<task>-<preset>-regret-s0.npz`` in ``--data-dir``, compares the summary in its metadata (behaviour
success, return and regret-score mean and std, return/regret label agreement, label balance) with the one recorded
in ``results/data_presets[_<preset>].json`` (equal, or within float rounding: :data:`ROUNDING`), and records the
file's SHA-256 and its arrays' (first 16 hex digits; the arrays digest leaves out the metadata, whose creation time
makes every regenerated file's bytes new). Where the recorded entry has an arrays digest, the two are compared too:
equal arrays are the same data exactly. Datasets are seeded, so on the same library versions the summaries are
equal; a difference means other data (and results of the two files should not be pooled).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from sb3_cpl.data.dataset import atomic_write
from sb3_cpl.io.provenance import arrays_digest, cpu_name, file_digest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from dense_table import data_check_path  # noqa: E402  (where data_presets.py records each preset)

KEYS = (
    "behaviour_success_rate",
    "mean_return",
    "std_return",
    "score_mean",
    "score_std",
    "return_regret_agreement",
    "label_balance",
)


#: a summary value that differs by at most this relative amount differs by float rounding only (numpy dispatches
#: its sums and math by the CPU's SIMD width: a sum's order or a value's last bit can differ between CPUs)
ROUNDING = 1e-12


def _rounding(a: Any, b: Any) -> bool:
    try:
        return abs(float(a) - float(b)) <= ROUNDING * max(abs(float(a)), abs(float(b)))
    except (TypeError, ValueError):
        return False


def compare(data_dir: Path, preset: str, recorded: dict[str, Any]) -> dict[str, Any]:
    """``{file name: {digest, same, differences}}`` for the preset's files in ``data_dir``."""
    out: dict[str, Any] = {}
    for f in sorted(data_dir.glob(f"*-{preset}-regret-s0.npz")):
        with np.load(f, allow_pickle=False) as z:
            meta = json.loads(str(z["metadata"]))
        now, entry = meta.get("summary", {}), recorded.get(meta["env_id"], {})
        then = entry.get("summary")
        diffs = None if then is None else {k: [then.get(k), now.get(k)] for k in KEYS if then.get(k) != now.get(k)}
        arrays, recorded_arrays = arrays_digest(f), entry.get("dataset_arrays_sha256")
        out[f.name] = {
            "sha256_16": file_digest(f),
            "arrays_sha256_16": arrays,
            "same_arrays": None if recorded_arrays is None else arrays == recorded_arrays,
            "same_summary": None if then is None else all(_rounding(a, b) for a, b in diffs.values()),
            "exact": None if then is None else not diffs,
            "differences (recorded, now)": diffs,
            "versions": meta.get("versions"),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data-dir", required=True)
    p.add_argument("--preset", default="hard")
    p.add_argument("--recorded", default=None, help="default: results/data_presets[_<preset>].json")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    rec = Path(args.recorded) if args.recorded else data_check_path(args.preset, HERE / "results")
    rows = compare(Path(args.data_dir), args.preset, json.loads(rec.read_text()))
    for name, r in rows.items():
        state = {True: "same summary", False: "DIFFERENT", None: "nothing recorded"}[r["same_summary"]]
        state += " (float rounding only)" if r["same_summary"] and not r["exact"] else ""
        state += {True: ", same arrays", False: ", DIFFERENT arrays", None: ""}[r["same_arrays"]]
        print(f"{name}: {r['sha256_16']} (arrays {r['arrays_sha256_16']}) {state} {r['differences (recorded, now)'] or ''}")
    if args.out:
        result = {
            "cpu": cpu_name(),
            "recorded": str(rec.relative_to(HERE.parent)) if rec.is_relative_to(HERE.parent) else str(rec),
            "files": rows,
        }
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write(args.out, lambda tmp: Path(tmp).write_text(json.dumps(result, indent=1) + "\n"))
    return 0 if all(r["same_summary"] is not False for r in rows.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
