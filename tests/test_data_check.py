"""benchmarks/data_check.py: a regenerated dataset's summary against the recorded one, and its digest."""

import hashlib
import importlib.util
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("data_check", ROOT / "benchmarks" / "data_check.py")
data_check = importlib.util.module_from_spec(spec)
spec.loader.exec_module(data_check)


def _write(path, env_id, summary, x=(1.0, 2.0)):
    meta = np.array(json.dumps({"env_id": env_id, "summary": summary, "versions": {"x": "1"}}))
    np.savez(path, x=np.asarray(x, dtype=np.float32), metadata=meta)


def test_same_different_and_unrecorded_datasets_are_told_apart(tmp_path):
    summary = dict.fromkeys(data_check.KEYS, 0.5) | {"mean_return": 95.86481943643788}
    _write(tmp_path / "a-hard-regret-s0.npz", "a-v3", summary)
    _write(tmp_path / "b-hard-regret-s0.npz", "b-v3", summary | {"score_std": 9.957899860458157})  # last digit
    _write(tmp_path / "c-hard-regret-s0.npz", "c-v3", summary)
    _write(tmp_path / "d-hard-regret-s0.npz", "d-v3", summary | {"behaviour_success_rate": 0.46})
    _write(tmp_path / "a-dense-regret-s0.npz", "a-v3", summary)  # another preset: not read
    recorded = {
        "a-v3": {"summary": summary},
        "b-v3": {"summary": summary | {"score_std": 9.957899860458156}},
        "d-v3": {"summary": summary},
    }
    rows = data_check.compare(tmp_path, "hard", recorded)
    assert sorted(rows) == [f"{c}-hard-regret-s0.npz" for c in "abcd"]
    assert rows["d-hard-regret-s0.npz"]["same_summary"] is False  # 0.46 vs 0.5: other data
    assert rows["a-hard-regret-s0.npz"]["same_summary"] is True
    # one ulp of a mean: float rounding (another summation order), the same data
    assert rows["b-hard-regret-s0.npz"]["same_summary"] is True and rows["b-hard-regret-s0.npz"]["exact"] is False
    assert rows["b-hard-regret-s0.npz"]["differences (recorded, now)"] == {"score_std": [9.957899860458156, 9.957899860458157]}
    assert rows["a-hard-regret-s0.npz"]["exact"] is True
    assert rows["c-hard-regret-s0.npz"]["same_summary"] is None
    digest = hashlib.sha256((tmp_path / "a-hard-regret-s0.npz").read_bytes()).hexdigest()[:16]
    assert rows["a-hard-regret-s0.npz"]["sha256_16"] == digest
    # no arrays digest recorded: undecided; recorded: the arrays decide, whatever the metadata
    assert rows["a-hard-regret-s0.npz"]["same_arrays"] is None
    x = np.asarray((1.0, 2.0), dtype=np.float32)
    same = hashlib.sha256(b"x|<f4|(2,)|" + x.tobytes()).hexdigest()[:16]
    assert rows["a-hard-regret-s0.npz"]["arrays_sha256_16"] == same
    _write(tmp_path / "c-hard-regret-s0.npz", "c-v3", summary, x=(1.0, 2.5))
    recorded |= {"a-v3": recorded["a-v3"] | {"dataset_arrays_sha256": same}, "c-v3": {"dataset_arrays_sha256": same}}
    rows = data_check.compare(tmp_path, "hard", recorded)
    assert rows["a-hard-regret-s0.npz"]["same_arrays"] is True and rows["c-hard-regret-s0.npz"]["same_arrays"] is False
    rec = tmp_path / "rec.json"
    rec.write_text(json.dumps(recorded))
    out = tmp_path / "out.json"
    assert data_check.main(["--data-dir", str(tmp_path), "--recorded", str(rec), "--out", str(out)]) == 1  # d differs
    assert json.loads(out.read_text())["files"]["a-hard-regret-s0.npz"]["same_summary"] is True
