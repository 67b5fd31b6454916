"""Unit jobs on a Ray cluster (the optional ``ray`` extra: ``pip install 'sb3_cpl[ray]'``).

The episodes of :func:`~sb3_cpl.data.generate.collect.collect` (``ray_address=...``) and the unit runs of
``benchmarks/dense_table.py run --ray-address ...`` go to Ray instead of local processes. The results are the
same as the local pool's: every episode is seeded from ``(seed, index)`` alone and every unit run from its own
command line, whatever node runs it.

Every node needs the package (and Meta-World) installed, or the driver passes a ``runtime_env``; ``address`` is
what ``ray.init`` takes: ``auto`` (the cluster this machine belongs to, ``ray start --head`` / ``--address``),
``ray://HEAD:10001`` (Ray Client) or ``local`` (a new local instance). A Ray session that is already initialised
in this process is used as it is.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any


def ray_session(address: str | None) -> Any:
    """The ``ray`` module, connected to ``address`` (unless this process already is connected).

    :param address: ``ray.init``'s address (``auto``, ``ray://HEAD:10001``, ``local``, ``HOST:PORT``)
    :raises ImportError: without Ray, saying how to install it
    """
    try:
        import ray
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(
            f"ray_address={address!r} needs Ray: pip install 'sb3_cpl[ray]' (or pip install ray) on every node"
        ) from e
    if not ray.is_initialized():
        ray.init(address=address, log_to_driver=False, include_dashboard=False)
    return ray


def ray_map_unordered(
    fn: Callable[[Any], Any], items: Iterable[Any], address: str | None, num_cpus: float = 1
) -> Iterator[tuple[int, Any]]:
    """``(i, fn(items[i]))`` for every item, run as Ray tasks of ``num_cpus`` CPUs each, yielded as they finish.

    :param fn: a function importable on the nodes (a module-level function of an installed package), or any
        function Ray can serialise by value
    :param items: its arguments
    :param address: the Ray cluster (:func:`ray_session`)
    :param num_cpus: CPUs Ray reserves for each task
    """
    ray = ray_session(address)
    remote = ray.remote(num_cpus=num_cpus)(fn)
    index = {remote.remote(item): i for i, item in enumerate(items)}
    pending = list(index)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        yield index[done[0]], ray.get(done[0])


class _EpisodeActor:
    """One :class:`~sb3_cpl.data.generate.workers.EpisodeWorker` in a Ray actor (one env per actor, reused)."""

    def __init__(self, job: Any) -> None:
        from sb3_cpl.data.generate import workers

        workers._init_worker(job)

    def run(self, index: int) -> dict[str, Any]:
        from sb3_cpl.data.generate import workers

        return workers._run_in_worker(index)


def ray_episodes(
    job: Any, n_workers: int, indices: list[int], address: str | None, on_result: Callable[[dict[str, Any]], None]
) -> None:
    """Run the episodes ``indices`` of ``job`` on ``n_workers`` Ray actors (one CPU each).

    :param job: the :class:`~sb3_cpl.data.generate.workers.EpisodeJob`
    :param n_workers: actors (each keeps its environment for all its episodes)
    :param indices: the episodes to run
    :param address: the Ray cluster (:func:`ray_session`)
    :param on_result: called in the driver with each finished episode's result (in the order they finish)
    """
    ray = ray_session(address)
    from ray.util import ActorPool

    n_workers = max(1, min(n_workers, len(indices), int(ray.cluster_resources().get("CPU", 1))))  # an actor per CPU
    actor_cls = ray.remote(num_cpus=1)(_EpisodeActor)
    job_ref = ray.put(job)
    actors = [actor_cls.remote(job_ref) for _ in range(n_workers)]
    try:
        pool = ActorPool(actors)
        for res in pool.map_unordered(lambda actor, i: actor.run.remote(i), list(indices)):
            on_result(res)
    finally:
        for actor in actors:
            ray.kill(actor)


def run_command(cmd: list[str], out_name: str = "{out}") -> tuple[int, str | None, str]:
    """Run ``cmd`` in a fresh temporary folder on whichever node runs it; ``out_name`` in ``cmd`` is replaced by
    a file path in that folder. Return the exit status, that file's text (None if it was not written) and the
    command's output, so that the driver writes them where it wants (the nodes need no shared disk).

    :param cmd: the command line (``sys.executable`` of the driver is replaced by this node's Python)
    :param out_name: the placeholder of the output file in ``cmd``
    """
    with tempfile.TemporaryDirectory(prefix="sb3_cpl_unit_") as tmp:
        out = Path(tmp) / "out.json"
        args = [str(out) if a == out_name else a for a in cmd]
        if args and os.path.basename(args[0]).startswith("python"):
            args[0] = sys.executable
        proc = subprocess.run(args, capture_output=True, text=True, cwd=tmp)
        text = out.read_text() if out.exists() else None
        return proc.returncode, text, proc.stdout + proc.stderr
