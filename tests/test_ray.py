"""Scale-out on Ray: collect() episodes and the dense table's unit runs on a local Ray instance give the same
results as the local process pool (skipped where Ray is not installed: the ``ray`` extra)."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from sb3_cpl.data.generate.collect import collect  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def local_ray():
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield "auto"
    if started:
        ray.shutdown()


def _collect(**kw):
    return collect(
        "PointGoal-v0",
        "dense",
        "return",
        seed=3,
        n_episodes=6,
        n_segments=24,
        segment_length=10,
        behaviour="random",
        progress=False,
        **kw,
    )


def test_collect_on_ray_gives_the_local_pools_data(local_ray):
    local = _collect(workers=2)
    remote = _collect(workers=2, ray_address=local_ray)
    assert len(remote) == len(local) == 24
    for key in ("obs", "action", "reward", "score", "pairs", "label"):
        a, b = getattr(local, key), getattr(remote, key)
        assert (a is None and b is None) or np.array_equal(a, b), key
    assert remote.metadata["segments"] == local.metadata["segments"]
    other = collect(
        "PointGoal-v0",
        "dense",
        "return",
        seed=4,
        n_episodes=6,
        n_segments=24,
        segment_length=10,
        behaviour="random",
        progress=False,
    )
    assert not np.array_equal(other.obs, local.obs)  # the comparison can fail: another seed, other data


def test_dense_table_runs_on_ray_write_what_the_local_pool_writes(local_ray, tmp_path, monkeypatch):
    spec = importlib.util.spec_from_file_location("dense_table_ray", ROOT / "benchmarks" / "dense_table.py")
    dense_table = importlib.util.module_from_spec(spec)
    sys.modules["dense_table_ray"] = dense_table
    spec.loader.exec_module(dense_table)

    def seeded_command(job, extra, out=None):  # a unit run in a few ms: a seeded result written to --out
        code = (
            "import json, sys, numpy as np; seed, out = int(sys.argv[1]), sys.argv[2]; "
            "json.dump({'seed': seed, 'value': float(np.random.default_rng(seed).normal())}, open(out, 'w'))"
        )
        return [sys.executable, "-c", code, str(job.seed), out or str(job.out)]

    monkeypatch.setattr(dense_table, "compare_command", seeded_command)
    groups = [dense_table.Group(("cpl",), ("drawer-open",), (0, 1, 2))]
    local_jobs = dense_table.plan_jobs(groups, tmp_path / "data", tmp_path / "local")
    ray_jobs = dense_table.plan_jobs(groups, tmp_path / "data", tmp_path / "ray")
    for job in local_jobs:
        job.out.parent.mkdir(parents=True, exist_ok=True)
        dense_table.run_one(job, [])
    dense_table.run_on_ray(ray_jobs, [], local_ray)
    for a, b in zip(local_jobs, ray_jobs):
        assert json.loads(b.out.read_text()) == json.loads(a.out.read_text())
        assert json.loads(b.out.read_text())["seed"] == a.seed
    assert len({json.loads(j.out.read_text())["value"] for j in ray_jobs}) == 3


def test_a_stopped_local_collect_resumes_on_ray(local_ray, tmp_path, monkeypatch):
    """The episodes a stopped local run kept are not run again on Ray; the dataset is the uninterrupted one."""
    from sb3_cpl.data.dataset import PreferenceDataset
    from sb3_cpl.data.generate.workers import EpisodeWorker

    whole = _collect(workers=1)
    real_run = EpisodeWorker.run

    def stop_at_3(self, index):
        if index == 3:
            raise KeyboardInterrupt
        return real_run(self, index)

    monkeypatch.setattr(EpisodeWorker, "run", stop_at_3)
    out = tmp_path / "point.npz"
    with pytest.raises(KeyboardInterrupt):
        _collect(workers=1, out=out)
    monkeypatch.setattr(EpisodeWorker, "run", real_run)
    resumed = _collect(workers=2, ray_address=local_ray, out=out)
    assert resumed.metadata["resumed_episodes"] == 3 and not (tmp_path / "point.npz.partial").exists()
    loaded = PreferenceDataset.load(out)
    for key, arr in whole.arrays().items():
        np.testing.assert_array_equal(loaded.arrays()[key], arr, err_msg=key)
