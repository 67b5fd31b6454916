"""The label store: leases, overlap, undo, progress, concurrency across processes, SQLite and a real PostgreSQL."""

from __future__ import annotations

import glob
import multiprocessing as mp
import os
import shutil
import socket
import subprocess
import tempfile
import time

import numpy as np
import pytest

from sb3_cpl.label.store import LabelConflict, LabelStore, store_url


@pytest.fixture(autouse=True)
def _data_files(tmp_path_factory, monkeypatch):
    """The data files the queries below refer to, in the working directory: a query needs its file's digest."""
    monkeypatch.chdir(tmp_path_factory.mktemp("data"))
    for name in ("d.npz", "segs.npz"):
        np.savez(name, x=np.arange(3))


def _pairs(m: int) -> np.ndarray:
    return np.stack([np.arange(m) * 2, np.arange(m) * 2 + 1], axis=1)


def _exercise(store: LabelStore) -> None:
    """The same behaviour on every backend."""
    ids = store.add_queries("segs.npz", _pairs(3), batch="r1")
    other = store.add_queries("segs.npz", [[7, 8]], batch="r2")
    assert len(ids) == 3 and len(set(ids)) == 3 and ids == sorted(ids) and other[0] > ids[-1]
    assert store.progress(batch="r1") == {"labelled": 0, "skipped": 0, "total": 3, "remaining": 3}

    qa = store.next_query("alice", batch="r1")
    qb = store.next_query("bob", batch="r1")
    assert qa is not None and qb is not None
    assert (qa["query_id"], qa["first"], qa["second"]) == (ids[0], 0, 1)
    assert qb["query_id"] == ids[1]  # alice's lease keeps bob off the first query
    assert store.next_query("alice", batch="r1")["query_id"] == ids[0]  # the held lease is served again
    with pytest.raises(LabelConflict, match="leased"):
        store.add_label(ids[0], "left", "bob")
    with pytest.raises(ValueError, match="choice"):
        store.add_label(ids[0], "up", "alice")
    with pytest.raises(KeyError):
        store.add_label(10_000, "left", "alice")

    store.add_label(ids[0], "right", "alice", response_ms=812.5)
    with pytest.raises(LabelConflict):
        store.add_label(ids[0], "left", "carol")  # overlap 1: never labelled twice
    store.add_label(ids[1], "skip", "bob")
    assert store.progress(batch="r1", labeler="alice", detail=True) == {
        "labelled": 1,
        "skipped": 1,
        "total": 3,
        "remaining": 1,
        "labels": 2,
        "mine": 1,
    }
    nxt = store.next_query("alice", batch="r1")
    assert nxt is not None and nxt["query_id"] == ids[2]
    store.add_label(ids[2], "equal", "alice")
    assert store.next_query("alice", batch="r1") is None

    undone = store.undo_last("alice")
    assert undone is not None and (undone["query_id"], undone["choice"]) == (ids[2], "equal")
    assert store.next_query("bob", batch="r1") is None  # leased back to alice
    assert store.next_query("alice", batch="r1")["query_id"] == ids[2]
    store.add_label(ids[2], "left", "alice", response_ms=100.0)

    rows = store.labels(batch="r1")
    assert [(r["query_id"], r["choice"], r["labeler"]) for r in rows] == [
        (ids[0], "right", "alice"),
        (ids[1], "skip", "bob"),
        (ids[2], "left", "alice"),
    ]
    assert rows[0]["data_path"] == os.path.abspath("segs.npz") and (rows[0]["first"], rows[0]["second"]) == (0, 1)
    assert rows[0]["response_ms"] == 812.5 and abs(rows[0]["created"] - time.time()) < 60
    assert store.labelers() == ["alice", "bob"]
    assert store.progress(batch="r2")["remaining"] == 1


def test_sqlite_store(tmp_path):
    path = tmp_path / "labels.db"
    store = LabelStore(path)
    assert store.url == "sqlite:///" + str(path.resolve()) and store.overlap == 1
    _exercise(store)
    store.close()
    with LabelStore(f"sqlite:///{path}") as again:  # the same file through a URL; everything is on disk
        assert len(again.labels()) == 3
        with again.engine.connect() as conn:
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"


def test_a_store_path_with_url_characters_opens_that_file(tmp_path):
    # concatenated into a URL, "we?ird.db" opened "we" (the rest read as a query string), "a%41.db" opened "aA.db"
    from sb3_cpl.label.store import sqlite_file

    for name in ("we?ird.db", "a%41#b.db", "c@d=e.db"):
        with LabelStore(tmp_path / name) as store:
            store.add_queries("d.npz", _pairs(1))
            assert sqlite_file(store.url) == (tmp_path / name).resolve()
        assert (tmp_path / name).is_file(), sorted(p.name for p in tmp_path.iterdir())
        with LabelStore(tmp_path / name) as again:
            assert len(again.queries()) == 1
    assert sorted(p.name for p in tmp_path.iterdir() if p.suffix == ".db") == ["a%41#b.db", "c@d=e.db", "we?ird.db"]
    assert sqlite_file("postgresql+psycopg://u@h/db") is None and sqlite_file("sqlite://") is None


def test_negative_counts_and_times_are_refused(tmp_path):
    with LabelStore(tmp_path / "l.db") as store:
        (qid,) = store.add_queries("d.npz", _pairs(1))
        with pytest.raises(ValueError, match="n must be a whole number >= 0, got -1"):
            store.peek_queries("a", -1)  # SQL's LIMIT -1 is no limit
        with pytest.raises(ValueError, match="response_ms must be a finite number of milliseconds >= 0"):
            store.add_label(qid, "left", "a", response_ms=-5.0)
        assert store.labels() == [] and len(store.peek_queries("a", 0)) == 0


def test_overlap_and_priority(tmp_path):
    store = LabelStore(tmp_path / "l.db", overlap=2)
    ids = store.add_queries("d.npz", _pairs(2), priority=[0.0, 1.0])
    assert store.next_query("a")["query_id"] == ids[1]  # higher priority first
    store.add_label(ids[1], "left", "a")
    assert store.next_query("b")["query_id"] == ids[1]  # a second label from someone else
    store.add_label(ids[1], "right", "b")
    with pytest.raises(LabelConflict, match="already has 2"):
        store.add_label(ids[1], "right", "c")
    store.add_label(ids[0], "left", "a")
    with pytest.raises(LabelConflict, match="already labelled"):
        store.add_label(ids[0], "left", "a")
    assert store.progress(detail=True) == {"labelled": 1, "skipped": 0, "total": 2, "remaining": 1, "labels": 3}
    store.set_priority([ids[0]], [5.0])
    assert store.peek_queries("c", 5) == [store.get_query(ids[0])]
    store.close()
    assert LabelStore(tmp_path / "l.db").overlap == 2  # kept in the store
    with pytest.raises(ValueError, match="pairs"):
        store.add_queries("d.npz", np.zeros((3, 3), dtype=int))


def _worker(url: str, name: str, out: mp.Queue[list[int]]) -> None:
    store = LabelStore(url)
    got = []
    while (q := store.next_query(name)) is not None:
        store.add_label(q["query_id"], "left" if name == "a" else "right", name)
        got.append(q["query_id"])
    store.close()
    out.put(got)


def _two_processes_label_everything(url: str, m: int = 60) -> None:
    store = LabelStore(url)
    ids = store.add_queries("d.npz", _pairs(m))
    ctx = mp.get_context("spawn")
    out: mp.Queue = ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(url, name, out)) for name in ("a", "b")]
    for p in procs:
        p.start()
    got = [out.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(timeout=60)
    assert sorted(got[0] + got[1]) == ids  # every query once, none twice
    labels = store.labels()
    assert sorted(r["query_id"] for r in labels) == ids
    assert store.progress()["remaining"] == 0
    store.close()


def test_sqlite_two_processes(tmp_path):
    _two_processes_label_everything(store_url(tmp_path / "l.db"))


# ---------------------------------------------------------------------- a real PostgreSQL server
def _pg_bin() -> str | None:
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/pg_ctl"))
    return os.path.dirname(found[-1]) if found else None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def postgres_url():
    """Start a throwaway PostgreSQL server on a loopback port (as the ``postgres`` user when run as root)."""
    bindir = _pg_bin()
    if bindir is None:
        pytest.skip("PostgreSQL binaries not found under /usr/lib/postgresql/*/bin (apt-get install postgresql)")
    root = tempfile.mkdtemp(prefix="sb3cpl_pg_")
    prefix: list[str] = []
    if os.geteuid() == 0:
        if shutil.which("runuser") is None:
            pytest.skip("running as root without runuser: cannot start PostgreSQL as a non-root user")
        import pwd

        try:
            pw = pwd.getpwnam("postgres")
        except KeyError:
            pytest.skip("running as root and there is no 'postgres' user to run PostgreSQL as")
        os.chown(root, pw.pw_uid, pw.pw_gid)
        prefix = ["runuser", "-u", "postgres", "--"]
    data, port = os.path.join(root, "data"), _free_port()
    run = {"check": True, "capture_output": True, "timeout": 120}
    subprocess.run([*prefix, f"{bindir}/initdb", "-D", data, "-U", "labeler", "--auth=trust", "-E", "UTF8"], **run)
    opts = f"-p {port} -c listen_addresses=127.0.0.1 -k {root} -c fsync=on"
    subprocess.run([*prefix, f"{bindir}/pg_ctl", "-D", data, "-o", opts, "-l", f"{root}/log", "-w", "start"], **run)
    try:
        yield f"postgresql://labeler@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run([*prefix, f"{bindir}/pg_ctl", "-D", data, "-m", "immediate", "stop"], capture_output=True)
        shutil.rmtree(root, ignore_errors=True)


def _reset(url: str) -> None:
    import sqlalchemy as sa

    engine = sa.create_engine(store_url(url))
    with engine.begin() as conn:
        conn.exec_driver_sql("DROP TABLE IF EXISTS labels, queries, settings")
    engine.dispose()


def test_postgresql_store(postgres_url):
    _reset(postgres_url)
    store = LabelStore(postgres_url)
    assert store.dialect == "postgresql" and store.url.startswith("postgresql+psycopg://")
    _exercise(store)
    store.close()


def test_postgresql_two_processes(postgres_url):
    _reset(postgres_url)
    _two_processes_label_everything(postgres_url)


def test_bad_queries_and_priorities_are_refused(tmp_path):
    store = LabelStore(tmp_path / "l.db")
    with pytest.raises(ValueError, match="pair 1 compares segment 4 with itself"):
        store.add_queries("d.npz", [[0, 1], [4, 4]])
    with pytest.raises(ValueError, match=r"finite numbers, found nan at position 1"):
        store.add_queries("d.npz", [[0, 1], [2, 3]], priority=[0.0, float("nan")])
    with pytest.raises(ValueError, match=r"segment indices in \[0, 9223372036854775807\]"):
        store.add_queries("d.npz", np.array([[0, 2**63]], dtype=np.uint64))
    assert store.queries() == []  # nothing of a refused call is stored
    ids = store.add_queries("d.npz", [[0, 1]])
    with pytest.raises(ValueError, match="found inf at position 0"):
        store.set_priority(ids, [float("inf")])
    assert store.get_query(ids[0])["priority"] == 0.0
    with pytest.raises(KeyError, match="no query with id 1180591620717411303424"):
        store.add_label(2**70, "left", "a")  # beyond an SQL integer: unknown, not an overflow
    store.close()


def test_overlap_change_reaches_every_open_store(tmp_path):
    first = LabelStore(tmp_path / "l.db")
    ids = first.add_queries("d.npz", _pairs(1))
    first.add_label(ids[0], "left", "a")
    assert first.next_query("b") is None  # overlap 1: done
    second = LabelStore(tmp_path / "l.db", overlap=2)  # e.g. a second server started with --overlap 2
    assert first.overlap == 2 and first.next_query("b")["query_id"] == ids[0]  # the first store sees it at once
    first.add_label(ids[0], "right", "b")
    assert second.progress() == first.progress() == {"labelled": 1, "skipped": 0, "total": 1, "remaining": 0}
    first.close()
    second.close()


def test_undo_leaves_another_labelers_lease_alone(tmp_path):
    store = LabelStore(tmp_path / "l.db", overlap=2)
    (qid,) = store.add_queries("d.npz", _pairs(1))
    store.add_label(qid, "left", "a")
    assert store.next_query("b")["query_id"] == qid  # b now holds the lease
    assert store.undo_last("a")["query_id"] == qid
    store.add_label(qid, "right", "b")  # b's answer still counts
    assert store.next_query("a")["query_id"] == qid  # and a is served the pair again to redo the label
    store.add_label(qid, "equal", "a")
    assert [(r["labeler"], r["choice"]) for r in store.labels()] == [("b", "right"), ("a", "equal")]
    store.release("a")  # nothing held: a no-op
    assert store.next_query("c") is None
    store.close()


def test_release_one_query(tmp_path):
    store = LabelStore(tmp_path / "l.db")
    ids = store.add_queries("d.npz", _pairs(2))
    assert store.next_query("a")["query_id"] == ids[0]
    store.release("a", ids[1])  # not the held one: the lease stays
    assert store.next_query("b")["query_id"] == ids[1]
    store.release("a", ids[0])
    assert store.next_query("c")["query_id"] == ids[0]
    store.close()


def _open_at_once(url: str, barrier: object, out: mp.Queue) -> None:
    barrier.wait(60)  # type: ignore[attr-defined]
    try:
        with LabelStore(url, overlap=2) as store:
            out.put(("ok", store.overlap))
    except Exception as e:  # reported to the test
        out.put(("error", repr(e)))


def test_postgresql_first_open_from_several_processes(postgres_url):
    """A team's servers started together on an empty database: one creates the tables, none fails."""
    _reset(postgres_url)
    ctx = mp.get_context("spawn")
    barrier, out = ctx.Barrier(4), ctx.Queue()
    procs = [ctx.Process(target=_open_at_once, args=(postgres_url, barrier, out)) for _ in range(4)]
    for p in procs:
        p.start()
    got = [out.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(timeout=60)
    assert got == [("ok", 2)] * 4


class _NoRenderer:
    """Stands in for the clip renderer: the servers below are only started, no clip is asked for."""

    def prefetch(self, data_path: str, index: int) -> None:
        pass

    def close(self) -> None:
        pass


def _start_two_servers_at_once(url: str, data: str, monkeypatch) -> None:
    """Two label servers given the same data file start at once on a fresh store; each one draws its random pairs
    after it looked for the file's queries and before it adds its own (so each saw none)."""
    import contextlib
    import threading

    from sb3_cpl.label import server

    barrier, real = threading.Barrier(2), server.random_pairs

    def met(*args, **kwargs):
        with contextlib.suppress(threading.BrokenBarrierError):
            barrier.wait(timeout=30)
        return real(*args, **kwargs)

    monkeypatch.setattr(server, "random_pairs", met)
    errors: list[BaseException] = []

    def start() -> None:
        try:
            server.LabelApp(url, data=[data], batch="b", n_pairs=5, renderer=_NoRenderer()).close()  # type: ignore[arg-type]
        except BaseException as e:  # reported to the test
            errors.append(e)

    threads = [threading.Thread(target=start) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert not errors, errors
    store = LabelStore(url)
    pairs = [(q["first"], q["second"]) for q in store.queries("b")]
    store.close()
    assert len(pairs) == 5 and len(set(pairs)) == 5, f"the file's queries were added more than once: {pairs}"


@pytest.fixture(scope="module")
def point_data(tmp_path_factory) -> str:
    from sb3_cpl.data.toy import make_point_dataset

    path = tmp_path_factory.mktemp("point") / "point.npz"
    make_point_dataset(n_episodes=6, episode_length=10, segment_length=5, n_pairs=4, seed=0).save(path)
    return str(path)


def test_two_servers_started_at_once_add_the_queries_once_sqlite(tmp_path, point_data, monkeypatch):
    _start_two_servers_at_once(store_url(tmp_path / "l.db"), point_data, monkeypatch)


def test_two_servers_started_at_once_add_the_queries_once_postgresql(postgres_url, point_data, monkeypatch):
    _reset(postgres_url)
    _start_two_servers_at_once(postgres_url, point_data, monkeypatch)


def test_accounts(tmp_path):
    store = LabelStore(tmp_path / "l.db")
    assert not store.has_accounts() and store.accounts() == []
    ada, bob = store.add_account("ada"), store.add_account("Bob Ng")
    assert len({ada, bob}) == 2 and len(ada) >= 32
    assert (store.account_for(ada), store.account_for(bob), store.account_for(ada + "x")) == ("ada", "Bob Ng", None)
    assert [a["name"] for a in store.accounts()] == ["Bob Ng", "ada"] and store.has_accounts()
    with pytest.raises(ValueError, match="an account 'ada' exists already"):
        store.add_account("ada")
    for bad in ("", "   ", "a\nb", "x" * 257):
        with pytest.raises(ValueError, match="an account name must be 1-256 printable characters"):
            store.add_account(bad)
    import sqlite3

    with sqlite3.connect(tmp_path / "l.db") as db:  # the token itself is not kept
        assert not [r for r in db.execute("SELECT * FROM accounts") if ada in map(str, r)]
    assert store.remove_account("ada") and not store.remove_account("ada")
    assert store.account_for(ada) is None and store.account_for(bob) == "Bob Ng"
    store.close()


def test_stores_opened_at_once_on_a_fresh_file_all_open(tmp_path):
    """Switching a fresh SQLite file to WAL takes its lock without the busy handler; the store waits for it (this
    failed as "database is locked" in about one run in three before)."""
    import threading

    for trial in range(30):
        path, errors = tmp_path / f"l{trial}.db", []
        barrier = threading.Barrier(3)

        def open_it(path: os.PathLike, barrier: threading.Barrier, errors: list) -> None:
            try:
                barrier.wait(timeout=30)
                with LabelStore(path) as store:
                    store.queries("b")
            except Exception as e:  # reported to the test
                errors.append(e)

        threads = [threading.Thread(target=open_it, args=(path, barrier, errors)) for _ in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=120)
        assert not errors, (trial, errors)
