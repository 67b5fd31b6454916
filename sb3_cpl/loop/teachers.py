"""Who answers the loop's queries: a synthetic teacher (``return``, ``regret``) or people (``human``).

A teacher's :meth:`label` gets the pool of all segments so far and the round's pairs (indices into the
pool) and returns the pairs it answered with their labels (``P(second wins)``: 1 = second, 0 = first,
0.5 = equal). The synthetic teachers answer every pair from the segments' teacher scores (computed by
:func:`sb3_cpl.data.collect` when the round's segments were collected); the human teacher puts the
queries into a label store (:mod:`sb3_cpl.label.store`) and waits until people have answered them.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from sb3_cpl.data.dataset import PreferenceDataset, atomic_write
from sb3_cpl.data.generate.teachers import label_pairs
from sb3_cpl.loop.state import read_json

LOOP_TEACHERS = ("return", "regret", "human")


def check_loop_teacher(teacher: str) -> str:
    """Return ``teacher`` when known, else raise a ValueError naming the known teachers.

    :param teacher: ``return``, ``regret`` or ``human``
    """
    if teacher not in LOOP_TEACHERS:
        import difflib

        close = difflib.get_close_matches(teacher, LOOP_TEACHERS, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ValueError(f"unknown teacher {teacher!r}{hint} (choose one of {', '.join(LOOP_TEACHERS)})")
    return teacher


class SyntheticTeacher:
    """Labels from the segments' scores (``return`` or ``regret``, as scored by ``collect``), with optional noise.

    :param temperature: Bradley-Terry temperature (0: hard labels)
    :param mistake_rate: probability of flipping a label
    :param tie_tolerance: score differences up to this are labelled 0.5
    """

    def __init__(self, temperature: float = 0.0, mistake_rate: float = 0.0, tie_tolerance: float = 0.0) -> None:
        self.temperature = float(temperature)
        self.mistake_rate = float(mistake_rate)
        self.tie_tolerance = float(tie_tolerance)

    def label(
        self, pool: PreferenceDataset, pairs: np.ndarray, rng: np.random.Generator, round_index: int, round_dir: Path
    ) -> tuple[np.ndarray, np.ndarray]:
        """Label every pair from ``pool.score``.

        :param pool: all segments so far (with ``score``)
        :param pairs: (M, 2) indices into ``pool``
        :param rng: random generator of the label noise
        :param round_index: the round (unused)
        :param round_dir: the round's folder (unused)
        :return: (pairs, (M,) float32 labels)
        """
        if pool.score is None:
            raise ValueError(f"{pool.source or 'the segments'}: field 'score' is missing; the synthetic teacher needs it")
        label = label_pairs(pool.score, pairs, rng, self.temperature, self.mistake_rate, self.tie_tolerance)
        return pairs, label


class HumanTeacher:
    """Queries into a label store (interface of :mod:`sb3_cpl.label.store`), then wait until they are answered.

    Per round it writes the segments of the round's pairs to ``<round dir>/human_segments.npz`` (with their
    simulator states, when the data has them, for the labeling page's clips), adds the pairs to the store
    under batch ``<batch_prefix>round-<k>`` (once: the query ids go to ``<round dir>/human_queries.json``, so a
    resumed run waits for the same queries), optionally serves the labeling page and prints its address, polls
    ``progress`` until no query of the batch remains, and reads the answers: ``right`` -> 1.0, ``left`` -> 0.0,
    ``equal`` -> 0.5, ``skip`` dropped (several answers to one query are averaged).

    :param store: a :class:`sb3_cpl.label.store.LabelStore`, or its path / SQLAlchemy URL
    :param serve: start the labeling server in a thread (``sb3_cpl.label.server.serve_in_thread``)
    :param host: the server's host
    :param port: the server's port (0: any free one)
    :param token: the server's access token (None: none)
    :param poll_interval: seconds between progress checks
    :param timeout: give up waiting after this many seconds (None: wait forever); a rerun waits again
    :param print_fn: where progress messages go
    :param batch_prefix: prepended to the batch names (``<prefix>round-<k>``), for several runs sharing one store
    """

    def __init__(
        self,
        store: Any,
        serve: bool = False,
        host: str = "127.0.0.1",
        port: int = 0,
        token: str | None = None,
        poll_interval: float = 2.0,
        timeout: float | None = None,
        print_fn: Any = print,
        batch_prefix: str = "",
    ) -> None:
        if poll_interval <= 0:
            raise ValueError(f"poll_interval must be > 0, got {poll_interval}")
        if timeout is not None and timeout <= 0:
            raise ValueError(f"timeout must be > 0 or None, got {timeout}")
        if serve:  # refused now, not after a round was collected
            from sb3_cpl.label.server import check_bind

            check_bind(host, token)
        self._store_arg = store
        self._store: Any = None
        self.serve = serve
        self.host, self.port, self.token = host, int(port), token
        self.poll_interval = float(poll_interval)
        self.timeout = timeout
        self.print_fn = print_fn
        self.batch_prefix = batch_prefix
        self._server: Any = None

    @property
    def store(self) -> Any:
        """The label store (opened on first use)."""
        if self._store is None:
            if isinstance(self._store_arg, (str, Path)):
                from sb3_cpl.label.store import LabelStore

                self._store = LabelStore(str(self._store_arg))
            else:
                self._store = self._store_arg
        return self._store

    def close(self) -> None:
        """Stop the server (when started here) and close a store opened here."""
        if self._server is not None:
            self._server.stop()
            self._server = None
        if self._store is not None and self._store is not self._store_arg:
            self._store.close()
        self._store = None

    def _stored(self, info: dict[str, Any]) -> list[dict[str, Any]] | None:
        """The store's queries of a round's record, in its order: None when the store holds none of them.

        :raises ValueError: when the store holds queries of that batch and file that are not the record's pairs
        """
        mine = [q for q in self.store.queries(info["batch"]) if q["data_path"] == info["data_path"]]
        if not mine:
            return None
        local = [[q["first"], q["second"]] for q in mine]
        if local != info["local_pairs"]:
            raise ValueError(
                f"label store {self.store.url}, batch {info['batch']!r}: its {len(local)} queries on {info['data_path']} "
                f"are not this round's {len(info['local_pairs'])} pairs (another run on the same store and batch? "
                "give a --batch-prefix)"
            )
        return mine

    def _queries(self, pool: PreferenceDataset, pairs: np.ndarray, round_index: int, round_dir: Path) -> dict[str, Any]:
        record = round_dir / "human_queries.json"
        if record.exists():
            info = read_json(record)
            if info.get("query_ids") is not None:  # the queries were added: the store must still hold them
                known = {q["query_id"] for q in self.store.queries(info["batch"])}
                missing = [i for i in info["query_ids"] if i not in known]
                if missing:
                    raise ValueError(
                        f"{record}: the label store {self.store.url} has no queries {missing[:5]} of batch "
                        f"{info['batch']!r} ({len(missing)} of {len(info['query_ids'])} missing): is it the store "
                        "this run started with?"
                    )
                return info
        else:
            used, local = np.unique(pairs, return_inverse=True)
            segments = pool.subset(used)
            shown = segments.replace(  # the subset's metadata: its per-segment lists follow the shown segments
                pairs=None,
                label=None,
                metadata={**segments.metadata, "loop_round": round_index, "pool_index": used.tolist()},
            )
            data_path = shown.save(round_dir / "human_segments.npz").resolve()
            info = {
                "batch": f"{self.batch_prefix}round-{round_index}",
                "data_path": str(data_path),
                "query_ids": None,  # written first: a crash before the ids are recorded does not add them twice
                "pairs": pairs.tolist(),
                "local_pairs": local.reshape(-1, 2).astype(np.int64).tolist(),
            }
            atomic_write(record, lambda tmp: Path(tmp).write_text(json.dumps(info)))
        stored = self._stored(info)
        if stored is None:
            local_pairs = np.asarray(info["local_pairs"], dtype=np.int64).reshape(-1, 2)
            ids = self.store.add_queries(info["data_path"], local_pairs, batch=info["batch"])
        else:  # added before a crash, not recorded
            ids = [q["query_id"] for q in stored]
        info = {**info, "query_ids": [int(i) for i in ids]}
        atomic_write(record, lambda tmp: Path(tmp).write_text(json.dumps(info)))
        return info

    def _unservable(self) -> set[int]:
        """Queries the page started here has set aside (their clips cannot be made)."""
        return set(self._server.label_app.unservable) if self._server is not None else set()

    def label(
        self, pool: PreferenceDataset, pairs: np.ndarray, rng: np.random.Generator, round_index: int, round_dir: Path
    ) -> tuple[np.ndarray, np.ndarray]:
        """Ask the store, wait for the answers, return the answered pairs and their labels.

        :param pool: all segments so far
        :param pairs: (M, 2) indices into ``pool``
        :param rng: unused (people are their own noise)
        :param round_index: the round (the store's batch is ``round-<k>``)
        :param round_dir: the round's folder (the shown segments and the query ids go there)
        :raises TimeoutError: when ``timeout`` passes first (rerunning resumes the wait)
        """
        info = self._queries(pool, pairs, round_index, round_dir)
        batch = info["batch"]
        if self.serve and self._server is None:
            from sb3_cpl.label.server import serve_in_thread

            self._server = serve_in_thread(self.store, host=self.host, port=self.port, token=self.token)
            shown = self._server.url
            if self.token:  # not the token itself: the output may be logged or shared
                shown += " (with its token: open /?token=<token> once, or send 'Authorization: Bearer <token>')"
            self.print_fn(f"labeling page: {shown}")
        ids = set(info["query_ids"])
        start = time.monotonic()
        last = None
        while True:  # this round's queries only (the batch may hold others)
            overlap = self.store.overlap
            mine = [q for q in self.store.queries(batch) if q["query_id"] in ids]
            open_ids = sorted(q["query_id"] for q in mine if q["n_labels"] < overlap)
            set_aside = sorted(self._unservable() & set(open_ids))
            if set_aside:
                self.print_fn(f"{batch}: queries {set_aside} cannot be shown (their clips fail) and are left out")
                ids -= set(set_aside)
                continue
            progress = (len(mine) - len(open_ids), len(open_ids), len(mine))
            if progress != last:
                self.print_fn(f"{batch}: {progress[0]} answered, {progress[1]} of {progress[2]} remaining")
                last = progress
            if not open_ids:
                break
            if self.timeout is not None and time.monotonic() - start > self.timeout:
                shown = ", ".join(map(str, open_ids[:10])) + (", ..." if len(open_ids) > 10 else "")
                raise TimeoutError(
                    f"{batch}: {len(open_ids)} of {len(mine)} queries unanswered after {self.timeout} s (ids {shown}; "
                    "run the same command again to go on waiting for them)"
                )
            time.sleep(self.poll_interval)
        from sb3_cpl.label.store import choice_label  # the label extra (SQLAlchemy), as the store itself

        answers: dict[int, list[float]] = {}
        for row in self.store.labels(batch=batch):
            if int(row["query_id"]) not in ids:
                continue
            try:
                label = choice_label(row["choice"])
            except ValueError as e:
                raise ValueError(f"label store row {row.get('query_id')}: {e}") from None
            if label is not None:  # a skipped pair is not labelled
                answers.setdefault(int(row["query_id"]), []).append(label)
        all_pairs = np.asarray(info["pairs"], dtype=np.int64).reshape(-1, 2)
        keep = [i for i, qid in enumerate(info["query_ids"]) if qid in answers]
        labels = np.array([np.mean(answers[info["query_ids"][i]]) for i in keep], dtype=np.float32)
        return all_pairs[keep], labels
