"""The label store: queries (pairs of segments to compare) and the labels people give them.

SQLite by default (one file, WAL journal, every write in a ``BEGIN IMMEDIATE`` transaction that is committed
before the call returns), or any SQLAlchemy URL for a team (``postgresql://user@host/db``; rows are claimed
with ``SELECT ... FOR UPDATE SKIP LOCKED``). Several processes may share one store.

::

    store = LabelStore("labels.db")
    ids = store.add_queries("segments.npz", pairs, batch="round-1")
    q = store.next_query("alice")                 # leased to alice for ``lease_s`` seconds
    store.add_label(q["query_id"], "right", "alice", response_ms=850.0)
    store.progress(batch="round-1")               # {"labelled": 1, "skipped": 0, "total": ..., "remaining": ...}
    store.labels(batch="round-1")                 # [{"query_id", "data_path", "first", "second", "choice", ...}]

A query is leased to one labeler at a time and gets ``overlap`` labels (default 1) from different labelers;
a skip fills a slot too (the query is not shown again) but is not exported.

Ratings, the second kind of feedback (:class:`RatingsMixin`): ``store.add_rating_items("segments.npz", [3, 0, 5])``,
``store.next_rating_item("alice")``, ``store.add_rating(item_id, 4, "alice")`` (a score 1-5, None for a skip),
``store.ratings()``; in their own tables, created in an existing store when it is opened.

Accounts: ``store.add_account("ada")`` returns a new secret token for ada; the server then files every request
carrying it under ``ada`` (:meth:`LabelStore.account_for`), whatever name the request gives.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import os
import random
import secrets
import sqlite3
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.dialects.postgresql import insert as postgresql_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert

CHOICES = ("left", "right", "equal", "skip")
#: the label of each answer: P(the right, i.e. second, segment is preferred); ``skip`` has none
CHOICE_LABEL = {"left": 0.0, "right": 1.0, "equal": 0.5}


def choice_label(choice: str) -> float | None:
    """The label a person's answer gives a pair: ``right`` (the second segment preferred) 1.0, ``left`` 0.0,
    ``equal`` 0.5, ``skip`` None (the pair is not labelled). The one place an answer becomes a label (the export and
    the loop's human teacher use it).

    :param choice: one of :data:`CHOICES`
    :raises ValueError: for anything else, naming the choices
    """
    if choice == "skip":
        return None
    if choice not in CHOICE_LABEL:
        raise ValueError(f"unknown choice {choice!r} (expected one of {', '.join(CHOICES)})")
    return CHOICE_LABEL[choice]


_meta = sa.MetaData()


def _items_table(name: str, segments: Sequence[str], count: str) -> sa.Table:
    """A table of things to show (queries, rating items): ``segments`` of a data file, leased and counted."""
    return sa.Table(
        name,
        _meta,
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("data_path", sa.String(1024), nullable=False),
        *(sa.Column(c, sa.Integer, nullable=False) for c in segments),
        sa.Column("batch", sa.String(256), nullable=False, default=""),
        sa.Column("priority", sa.Float, nullable=False, default=0.0),
        sa.Column(count, sa.Integer, nullable=False, default=0),
        sa.Column("lease_holder", sa.String(256), nullable=True),
        sa.Column("lease_expires", sa.Float, nullable=True),
        sa.Column("created", sa.Float, nullable=False),
        sa.Index(f"ix_{name}_batch", "batch"),
        sqlite_autoincrement=True,
    )


def _answers_table(name: str, fk: str, items: str, answer: sa.Column, unique: str) -> sa.Table:
    """A table of answers (labels, ratings): one a labeler and item (``fk`` into ``items``), ``answer`` its value."""
    return sa.Table(
        name,
        _meta,
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column(fk, sa.Integer, sa.ForeignKey(f"{items}.id"), nullable=False),
        answer,
        sa.Column("labeler", sa.String(256), nullable=False),
        sa.Column("created", sa.Float, nullable=False),
        sa.Column("response_ms", sa.Float, nullable=True),
        sa.UniqueConstraint(fk, "labeler", name=unique),
        sa.Index(f"ix_{name}_labeler", "labeler"),
        sqlite_autoincrement=True,  # ids never reused: the last answer is the one with the largest id
    )


queries_table = _items_table("queries", ("first", "second"), "n_labels")
labels_table = _answers_table(
    "labels", "query_id", "queries", sa.Column("choice", sa.String(8), nullable=False), "uq_labels_query_labeler"
)
data_files_table = sa.Table(  # what each data file held when its first queries were added
    "data_files",
    _meta,
    sa.Column("data_path", sa.String(1024), primary_key=True),
    sa.Column("digest", sa.String(64), nullable=False),
    sa.Column("created", sa.Float, nullable=False),
)

settings_table = sa.Table(
    "settings",
    _meta,
    sa.Column("key", sa.String(64), primary_key=True),
    sa.Column("value", sa.String(1024), nullable=False),
)

accounts_table = sa.Table(  # one per labeler: their token (only its SHA-256 is kept) files their labels under the name
    "accounts",
    _meta,
    sa.Column("name", sa.String(256), primary_key=True),
    sa.Column("token_sha256", sa.String(64), nullable=False, unique=True),
    sa.Column("created", sa.Float, nullable=False),
)

#: the scores of a rating (the second kind of feedback): 1 (bad) to 5 (good)
SCORES = (1, 2, 3, 4, 5)
# Ratings: one segment shown, a score 1-5 given (beside the comparisons; tables added to an existing store when it is
# opened: nothing of the comparisons' tables changes). An item is one segment to rate, leased like a query.
rating_items_table = _items_table("rating_items", ("segment",), "n_ratings")
ratings_table = _answers_table(
    "ratings", "item_id", "rating_items", sa.Column("score", sa.Integer, nullable=True), "uq_ratings_item_labeler"
)  # score None: skipped


_MAX_INT = 2**63 - 1  # the largest id / index an SQL INTEGER holds
_SCHEMA_LOCK = 0x5B3C_9E1A  # the PostgreSQL advisory lock taken while the tables are created


def _lock_key(*parts: str) -> int:
    """A PostgreSQL advisory lock id (a signed 64-bit number) for a name."""
    digest = hashlib.sha1("\0".join(parts).encode()).digest()
    return int.from_bytes(digest[:8], "big", signed=True)


def _overlap_sql() -> Any:
    """The store's ``overlap`` setting as an SQL expression, read in the statement's own transaction."""
    value = sa.select(sa.cast(settings_table.c.value, sa.Integer)).where(settings_table.c.key == "overlap")
    return sa.func.coalesce(value.scalar_subquery(), 1)


def _file_digest(path: str) -> str | None:
    """The arrays digest of a data file (None when there is no such file, e.g. a store used without files)."""
    if not os.path.isfile(path):
        return None
    from sb3_cpl.io.provenance import arrays_digest

    return arrays_digest(path)


def _changed(path: str, known: str, now: str) -> str:
    return (
        f"{path} changed since its queries were added (arrays digest {known} then, {now} now): its segments are not "
        "the ones labelled; serve or export the file that was labelled, or start a new store for the new file"
    )


def _check_finite(priority: np.ndarray) -> None:
    bad = np.flatnonzero(~np.isfinite(priority))
    if bad.size:
        raise ValueError(f"priority must be finite numbers, found {priority[bad[0]]} at position {int(bad[0])}")


class LabelConflict(RuntimeError):
    """A label that the store refuses: the query is complete, leased to someone else, or already labelled by
    this labeler."""


def store_url(store: str | os.PathLike) -> str:
    """The SQLAlchemy URL of a store given as a path (SQLite) or a URL.

    :param store: ``labels.db``, ``sqlite:///labels.db``, ``postgresql://user@host:5432/db``, ...
    """
    text = os.fspath(store)
    if "://" in text:
        if text.startswith("postgresql://"):  # SQLAlchemy's default PostgreSQL driver is psycopg2; we ship psycopg 3
            text = "postgresql+psycopg://" + text[len("postgresql://") :]
        return text
    # built, not concatenated: a file name with '?', '#' or '%' would otherwise be read as a URL's query or escape
    path = str(Path(text).expanduser().resolve())
    return sa.engine.URL.create("sqlite", database=path).render_as_string(hide_password=False)


def sqlite_file(url: str) -> Path | None:
    """The database file of an SQLite store URL (None for another database or an in-memory one).

    :param url: a store URL, as :func:`store_url` returns it
    """
    parsed = sa.engine.make_url(url)
    if parsed.get_backend_name() != "sqlite" or parsed.database in (None, "", ":memory:"):
        return None
    return Path(parsed.database)


#: the settings row that marks a database as a label store
SCHEMA_KEY, SCHEMA_VALUE = "schema", "sb3_cpl.label"


def check_own_sqlite(file: Path) -> None:
    """Refuse an existing SQLite file that is not a label store, before anything writes to it (no table created,
    journal mode unchanged): read-only, it must hold no tables, only the store's, or the store's schema marker.

    :param file: the database file (nothing to check when it does not exist or is empty)
    :raises ValueError: naming the file and the tables that are not the store's
    """
    import sqlite3

    if not file.is_file() or file.stat().st_size == 0:
        return
    with open(file, "rb") as f:
        if f.read(16) != b"SQLite format 3\0":
            raise ValueError(f"{file}: not an SQLite database, so not a label store: refused (nothing written)")
    conn = sqlite3.connect(f"{file.resolve().as_uri()}?mode=ro", uri=True)
    try:
        tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        marked = False
        if "settings" in tables:
            with contextlib.suppress(sqlite3.Error):
                marked = conn.execute("SELECT value FROM settings WHERE key = ?", (SCHEMA_KEY,)).fetchone() == (SCHEMA_VALUE,)
    except sqlite3.Error as e:
        raise ValueError(f"{file}: not a readable SQLite database ({e}): refused (nothing written)") from e
    finally:
        conn.close()
    foreign = sorted(t for t in tables if t not in _meta.tables and not t.startswith("sqlite_"))
    if not marked:  # a table of ours by name must have our columns too
        conn = sqlite3.connect(f"{file.resolve().as_uri()}?mode=ro", uri=True)
        try:
            for name in sorted(tables & set(_meta.tables)):
                columns = {r[1] for r in conn.execute(f'PRAGMA table_info("{name}")')}
                if not {c.name for c in _meta.tables[name].columns} <= columns:
                    foreign.append(name)
        finally:
            conn.close()
    if foreign and not marked:
        raise ValueError(
            f"{file}: an SQLite database of another application (tables {', '.join(foreign)}; no label-store "
            "schema marker): refused, left untouched; give a new file or an existing label store"
        )


def _data_key(data_path: str | os.PathLike) -> str:
    return str(Path(os.fspath(data_path)).expanduser().resolve())


def _use_wal(cur: Any, wait_s: float = 60.0) -> None:
    """Put a SQLite file in WAL mode (a setting the file keeps). Switching the mode takes the file's exclusive lock
    without SQLite's busy handler, so two processes opening a fresh store at once can see "database is locked"
    here: wait and try again, as the busy timeout does for every other statement."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            if str(cur.execute("PRAGMA journal_mode").fetchone()[0]).lower() != "wal":
                cur.execute("PRAGMA journal_mode=WAL")
            return
        except sqlite3.OperationalError as e:
            if "locked" not in str(e) and "busy" not in str(e) or time.monotonic() > deadline:
                raise
            time.sleep(0.005 + 0.02 * random.random())


@dataclasses.dataclass(frozen=True, eq=False)
class _Kind:
    """One kind of feedback: the table of things shown (leased, counted) and the table of the answers they get."""

    items: sa.Table  # queries / rating_items
    answers: sa.Table  # labels / ratings
    fk: str  # the answers' column naming their item
    count: str  # the items' column counting their answers
    shown: tuple[str, ...]  # the item columns an answer is read with (beside the batch)
    noun: str  # an item in a message: "query", "rating item"
    answer: str  # an answer in a message: "label", "rating"
    done_by: str  # "labeler {labeler!r} already <done_by> {item_id}"
    skip: Any  # whether an answer is a skip, as an SQL condition
    fields: Callable[[Any], dict[str, Any]]  # the kind's own fields of an answer, from its row (see _answer_dict)


_COMPARISONS = _Kind(
    items=queries_table,
    answers=labels_table,
    fk="query_id",
    count="n_labels",
    shown=("data_path", "first", "second"),
    noun="query",
    answer="label",
    done_by="labelled query",
    skip=labels_table.c.choice == "skip",
    fields=lambda row: {"first": int(row.first), "second": int(row.second), "choice": row.choice},
)
_RATINGS = _Kind(
    items=rating_items_table,
    answers=ratings_table,
    fk="item_id",
    count="n_ratings",
    shown=("data_path", "segment"),
    noun="rating item",
    answer="rating",
    done_by="rated item",
    skip=ratings_table.c.score.is_(None),
    fields=lambda row: {"segment": int(row.segment), "score": None if row.score is None else int(row.score)},
)


def _answer_dict(kind: _Kind, row: Any) -> dict[str, Any]:
    """An answer (a label or a rating) as :meth:`LabelStore.labels` / :meth:`LabelStore.ratings` return it: its id,
    its item's, the data file, the kind's own fields, then those every answer has."""
    return {
        f"{kind.answer}_id": int(row.id),
        kind.fk: int(getattr(row, kind.fk)),
        "data_path": row.data_path,
        **kind.fields(row),
        "labeler": row.labeler,
        "created": float(row.created),
        "response_ms": None if row.response_ms is None else float(row.response_ms),
        "batch": row.batch,
    }


class _LeasedFeedback:
    """The SQL a kind of feedback shares (:data:`_COMPARISONS`, :data:`_RATINGS`): items leased to one labeler at a
    time until they have ``overlap`` answers from different labelers."""

    engine: Any
    dialect: str
    lease_s: float

    def _add_items(
        self, kind: _Kind, key: str, rows: list[dict[str, Any]], now: float, batch: str | None, if_new: bool, what: str
    ) -> list[int]:
        """Insert ``rows`` into the items of ``kind`` for the data file ``key`` (its digest recorded in the same
        transaction); their ids, in order.

        :param kind: which items
        :param key: the data file (:func:`_data_key`)
        :param rows: the items' columns
        :param now: the time they are added at (unix s)
        :param batch: with ``if_new``: the batch checked (None: any)
        :param if_new: add nothing when the file has items of ``kind`` already, checked in the transaction that
            inserts (SQLite: ``BEGIN IMMEDIATE`` holds the write lock already; PostgreSQL: a lock per data file)
        :param what: the items in a message (``queries``, ``items``)
        :raises FileNotFoundError: when the data file does not exist (an item is bound to its segments by its digest)
        """
        digest = _file_digest(key)
        if digest is None:
            raise FileNotFoundError(f"{key}: no such data file: write the segments file before adding its {what}")
        items = kind.items
        ids: list[int] = []
        with self.engine.begin() as conn:
            self._record_digest(conn, key, digest, now)
            if if_new:
                if self.dialect == "postgresql":
                    conn.execute(sa.text("SELECT pg_advisory_xact_lock(:k)"), {"k": _lock_key(items.name, key)})
                cond = [items.c.data_path == key] + ([] if batch is None else [items.c.batch == batch])
                if conn.execute(sa.select(items.c.id).where(*cond).limit(1)).first() is not None:
                    return []
            for chunk in range(0, len(rows), 1000):
                result = conn.execute(
                    items.insert().returning(items.c.id, sort_by_parameter_order=True), rows[chunk : chunk + 1000]
                )
                ids.extend(int(r[0]) for r in result)
        return ids

    def _record_digest(self, conn: Any, key: str, digest: str, now: float) -> None:
        """Keep a data file's arrays digest from its first queries or items (the first writer's stays: an insert two
        first writers cannot race); refuse a file whose digest changed since."""
        insert = sqlite_insert if self.dialect == "sqlite" else postgresql_insert
        row = dict(data_path=key, digest=digest, created=now)
        conn.execute(insert(data_files_table).values(**row).on_conflict_do_nothing(index_elements=["data_path"]))
        known = conn.execute(sa.select(data_files_table.c.digest).where(data_files_table.c.data_path == key)).scalar_one()
        if known != digest:
            raise ValueError(_changed(key, known, digest))

    def _open(self, kind: _Kind, labeler: str, batch: str | None, now: float, exclude: Iterable[int] = ()) -> Any:
        items, ans = kind.items, kind.answers
        mine = sa.select(ans.c[kind.fk]).where(ans.c.labeler == labeler)
        cond = [
            items.c[kind.count] < _overlap_sql(),
            items.c.id.not_in(mine),
            sa.or_(items.c.lease_holder.is_(None), items.c.lease_expires < now, items.c.lease_holder == labeler),
        ]
        if batch is not None:
            cond.append(items.c.batch == batch)
        skip = sorted({int(i) for i in exclude})
        if skip:
            cond.append(items.c.id.not_in(skip))
        return sa.select(items).where(*cond)

    def _lease_next(self, kind: _Kind, labeler: str, batch: str | None, exclude: Iterable[int]) -> Any:
        """Lease the item a labeler holds, else the next open one; its row (None: nothing is left)."""
        items = kind.items
        now = time.time()
        with self.engine.begin() as conn:
            stmt = self._open(kind, labeler, batch, now, exclude)
            held = stmt.where(items.c.lease_holder == labeler, items.c.lease_expires >= now)
            row = conn.execute(held.order_by(items.c.lease_expires.desc()).limit(1)).first()
            if row is None:
                pick = stmt.order_by(items.c.priority.desc(), items.c.id).limit(1)
                if self.dialect == "postgresql":
                    pick = pick.with_for_update(skip_locked=True, of=items)
                row = conn.execute(pick).first()
            if row is None:
                return None
            lease = {"lease_holder": labeler, "lease_expires": now + self.lease_s}
            conn.execute(items.update().where(items.c.id == row.id).values(**lease))
        return row

    def _peek(self, kind: _Kind, labeler: str, n: int, batch: str | None, exclude: Iterable[int]) -> list[Any]:
        if isinstance(n, bool) or int(n) != n or n < 0:
            raise ValueError(f"n must be a whole number >= 0, got {n!r}")
        items = kind.items
        stmt = self._open(kind, labeler, batch, time.time(), exclude).order_by(items.c.priority.desc(), items.c.id)
        with self.engine.connect() as conn:
            return list(conn.execute(stmt.limit(int(n))))

    def _all_items(self, kind: _Kind, batch: str | None) -> list[Any]:
        items = kind.items
        stmt = sa.select(items).order_by(items.c.id)
        if batch is not None:
            stmt = stmt.where(items.c.batch == batch)
        with self.engine.connect() as conn:
            return list(conn.execute(stmt))

    def _release(self, kind: _Kind, labeler: str, item_id: int | None) -> None:
        items = kind.items
        cond = [items.c.lease_holder == labeler] + ([] if item_id is None else [items.c.id == int(item_id)])
        with self.engine.begin() as conn:
            conn.execute(items.update().where(*cond).values(lease_holder=None, lease_expires=None))

    def _live_leases(self, kind: _Kind, batch: str | None) -> list[Any]:
        items = kind.items
        cond = [items.c.lease_holder.is_not(None), items.c.lease_expires >= time.time()]
        if batch is not None:
            cond.append(items.c.batch == batch)
        stmt = sa.select(items).where(*cond).order_by(items.c.lease_expires, items.c.id)
        with self.engine.connect() as conn:
            return list(conn.execute(stmt))

    def _release_lease(self, kind: _Kind, item_id: int) -> str | None:
        if not 0 <= int(item_id) <= _MAX_INT:
            raise KeyError(f"no {kind.noun} with id {item_id}")
        items = kind.items
        with self.engine.begin() as conn:
            lock = sa.select(items.c.lease_holder, items.c.lease_expires).where(items.c.id == int(item_id))
            if self.dialect == "postgresql":
                lock = lock.with_for_update()
            row = conn.execute(lock).first()
            if row is None:
                raise KeyError(f"no {kind.noun} with id {item_id}")
            live = row.lease_holder is not None and (row.lease_expires or 0.0) >= time.time()
            conn.execute(items.update().where(items.c.id == int(item_id)).values(lease_holder=None, lease_expires=None))
        return str(row.lease_holder) if live else None

    def _counts(self, kind: _Kind, key: str, batch: str | None) -> list[dict[str, Any]]:
        """Answers per labeler and batch: ``[{"labeler", "batch", key, "skips", "first", "last"}]`` (``key``: the
        answers other than skips)."""
        items, ans = kind.items, kind.answers
        skip = sa.case((kind.skip, 1), else_=0)
        stmt = (
            sa.select(
                ans.c.labeler,
                items.c.batch,
                sa.func.count().label("n"),
                sa.func.sum(skip).label("skips"),
                sa.func.min(ans.c.created).label("first"),
                sa.func.max(ans.c.created).label("last"),
            )
            .select_from(ans.join(items, items.c.id == ans.c[kind.fk]))
            .group_by(ans.c.labeler, items.c.batch)
            .order_by(ans.c.labeler, items.c.batch)
        )
        if batch is not None:
            stmt = stmt.where(items.c.batch == batch)
        with self.engine.connect() as conn:
            return [
                {
                    "labeler": str(r.labeler),
                    "batch": r.batch,
                    key: int(r.n) - int(r.skips or 0),
                    "skips": int(r.skips or 0),
                    "first": float(r.first),
                    "last": float(r.last),
                }
                for r in conn.execute(stmt)
            ]

    def _record(
        self,
        kind: _Kind,
        item_id: int,
        labeler: str,
        answer: dict[str, Any],
        response_ms: float | None,
        created: float | None,
        renew: int | None = None,
    ) -> int:
        """Insert an answer (``answer``: its own columns) to an item and count it; the answer's id. ``renew``: an
        item whose lease this labeler holds, restarted in the same transaction (the page shows it from now on)."""
        if response_ms is not None and not (np.isfinite(response_ms) and response_ms >= 0):
            raise ValueError(f"response_ms must be a finite number of milliseconds >= 0, got {response_ms!r}")
        if not 0 <= int(item_id) <= _MAX_INT:
            raise KeyError(f"no {kind.noun} with id {item_id}")
        items, ans, n = kind.items, kind.answers, kind.count
        now = time.time() if created is None else float(created)
        with self.engine.begin() as conn:
            lock = sa.select(items).where(items.c.id == int(item_id))
            if self.dialect == "postgresql":
                lock = lock.with_for_update(of=items)
            row = conn.execute(lock).first()
            if row is None:
                raise KeyError(f"no {kind.noun} with id {item_id}")
            overlap = int(conn.execute(sa.select(_overlap_sql())).scalar_one())
            have = getattr(row, n)
            if have >= overlap:
                raise LabelConflict(f"{kind.noun} {item_id} already has {have} {kind.answer}(s) (overlap {overlap})")
            if row.lease_holder not in (None, labeler) and (row.lease_expires or 0.0) >= time.time():
                raise LabelConflict(f"{kind.noun} {item_id} is leased to another labeler ({row.lease_holder!r})")
            dup = conn.execute(sa.select(ans.c.id).where(ans.c[kind.fk] == row.id, ans.c.labeler == labeler)).first()
            if dup is not None:
                raise LabelConflict(f"labeler {labeler!r} already {kind.done_by} {item_id}")
            values = {kind.fk: row.id, **answer, "labeler": labeler, "created": now, "response_ms": response_ms}
            answer_id = int(conn.execute(ans.insert().values(**values).returning(ans.c.id)).scalar_one())
            done = {n: items.c[n] + 1, "lease_holder": None, "lease_expires": None}
            conn.execute(items.update().where(items.c.id == row.id).values(**done))
            if renew is not None and int(renew) != row.id and 0 <= int(renew) <= _MAX_INT:
                mine = items.update().where(items.c.id == int(renew), items.c.lease_holder == labeler)
                conn.execute(mine.values(lease_expires=time.time() + self.lease_s))
        return answer_id

    def _answers_stmt(self, kind: _Kind) -> Any:
        """The answers, each with its item's shown columns and batch."""
        items, ans = kind.items, kind.answers
        shown = [items.c[c] for c in (*kind.shown, "batch")]
        return sa.select(ans, *shown).join(items, items.c.id == ans.c[kind.fk])

    def _undo_last(self, kind: _Kind, labeler: str, batch: str | None) -> dict[str, Any] | None:
        """Delete the labeler's most recent answer and lease its item back to them; the answer (None: they had none)."""
        items, ans, fk, n = kind.items, kind.answers, kind.fk, kind.count
        with self.engine.begin() as conn:
            stmt = self._answers_stmt(kind).where(ans.c.labeler == labeler).order_by(ans.c.id.desc()).limit(1)
            if batch is not None:
                stmt = stmt.where(items.c.batch == batch)
            row = conn.execute(stmt).first()
            if row is None:
                return None
            item_id = getattr(row, fk)
            if self.dialect == "postgresql":  # two undos at once (two tabs): the second waits, then finds no answer
                conn.execute(sa.select(items.c.id).where(items.c.id == item_id).with_for_update())
            now = time.time()
            if conn.execute(ans.delete().where(ans.c.id == row.id)).rowcount != 1:
                return None  # removed by a concurrent undo since it was read: count it once
            conn.execute(items.update().where(items.c.id == item_id).values({n: items.c[n] - 1}))
            free = sa.or_(items.c.lease_holder.is_(None), items.c.lease_holder == labeler, items.c.lease_expires < now)
            lease = {"lease_holder": labeler, "lease_expires": now + self.lease_s}
            conn.execute(items.update().where(items.c.id == item_id, free).values(**lease))
        return _answer_dict(kind, row)

    def _answers(self, kind: _Kind, batch: str | None, data_path: str | os.PathLike | None) -> list[dict[str, Any]]:
        items = kind.items
        stmt = self._answers_stmt(kind)
        if batch is not None:
            stmt = stmt.where(items.c.batch == batch)
        if data_path is not None:
            stmt = stmt.where(items.c.data_path == _data_key(data_path))
        with self.engine.connect() as conn:
            return [_answer_dict(kind, row) for row in conn.execute(stmt.order_by(kind.answers.c.id))]

    def _progress(self, kind: _Kind, batch: str | None, labeler: str | None, detail: bool) -> dict[str, int]:
        items, ans, n = kind.items, kind.answers, kind.count
        real = (
            sa.select(sa.func.count())
            .select_from(ans)
            .where(ans.c[kind.fk] == items.c.id, sa.not_(kind.skip))
            .scalar_subquery()
        )
        done = items.c[n] >= _overlap_sql()
        stmt = sa.select(
            sa.func.count(),
            sa.func.coalesce(sa.func.sum(sa.case((sa.and_(done, real > 0), 1), else_=0)), 0),
            sa.func.coalesce(sa.func.sum(sa.case((sa.and_(done, real == 0), 1), else_=0)), 0),
            sa.func.coalesce(sa.func.sum(items.c[n]), 0),
        ).select_from(items)
        if batch is not None:
            stmt = stmt.where(items.c.batch == batch)
        with self.engine.connect() as conn:
            total, labelled, skipped, n_answers = (int(x) for x in conn.execute(stmt).one())
            out = {"labelled": labelled, "skipped": skipped, "total": total, "remaining": total - labelled - skipped}
            if detail:
                out["labels"] = n_answers
            if labeler is not None:
                mine = sa.select(sa.func.count()).select_from(ans.join(items, items.c.id == ans.c[kind.fk]))
                mine = mine.where(ans.c.labeler == labeler)
                if batch is not None:
                    mine = mine.where(items.c.batch == batch)
                out["mine"] = int(conn.execute(mine).scalar_one())
        return out


class RatingsMixin(_LeasedFeedback):
    """Ratings, the second kind of feedback: one segment shown, a score of 1 (bad) to 5 (good) given (or a skip).

    Mixed into :class:`LabelStore`; items (segments to rate) are leased and get ``overlap`` ratings from different
    labelers exactly as queries get labels, in their own tables (``rating_items``, ``ratings``).
    """

    def add_rating_items(
        self,
        data_path: str | os.PathLike,
        segments: Sequence[int] | np.ndarray,
        batch: str | None = None,
        if_new: bool = False,
    ) -> list[int]:
        """Add segments of a data file to rate.

        :param data_path: the segments ``.npz`` (stored as an absolute path; its arrays digest is kept, as for queries)
        :param segments: segment indices, served in this order
        :param batch: a name grouping the items (None: the empty name)
        :param if_new: add nothing when the file has rating items already (in ``batch``; in any when None)
        :return: the item ids, in the order of ``segments``
        """
        arr = np.asarray(segments)
        if arr.size == 0:
            return []
        if arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer) or (arr < 0).any() or (arr > _MAX_INT).any():
            raise ValueError(f"segments must be a 1-D array of indices >= 0, found shape {arr.shape} dtype {arr.dtype}")
        key, name, now = _data_key(data_path), batch or "", time.time()
        rows = [{"data_path": key, "segment": int(i), "batch": name, "created": now} for i in arr.tolist()]
        return self._add_items(_RATINGS, key, rows, now, batch, if_new, "items")

    @staticmethod
    def _item_dict(row: Any) -> dict[str, Any]:
        return {
            "item_id": int(row.id),
            "data_path": row.data_path,
            "segment": int(row.segment),
            "batch": row.batch,
            "n_ratings": int(row.n_ratings),
        }

    def rating_items(self, batch: str | None = None) -> list[dict[str, Any]]:
        """All rating items (of one batch), in id order."""
        return [self._item_dict(r) for r in self._all_items(_RATINGS, batch)]

    def next_rating_item(self, labeler: str, batch: str | None = None, exclude: Iterable[int] = ()) -> dict[str, Any] | None:
        """Lease the next segment to rate to a labeler (the one it holds, if any), as :meth:`LabelStore.next_query`.

        :return: ``{"item_id", "data_path", "segment", "batch", "n_ratings"}`` or None when nothing is left
        """
        row = self._lease_next(_RATINGS, labeler, batch, exclude)
        return None if row is None else self._item_dict(row)

    def peek_rating_items(
        self, labeler: str, n: int, batch: str | None = None, exclude: Iterable[int] = ()
    ) -> list[dict[str, Any]]:
        """The next ``n`` items a labeler would get (nothing is leased)."""
        return [self._item_dict(r) for r in self._peek(_RATINGS, labeler, n, batch, exclude)]

    def release_rating_item(self, labeler: str, item_id: int | None = None) -> None:
        """Drop the leases on rating items a labeler holds (only the one on ``item_id`` when given)."""
        self._release(_RATINGS, labeler, item_id)

    def rating_leases(self, batch: str | None = None) -> list[dict[str, Any]]:
        """The live leases on segments to rate (as :meth:`LabelStore.leases` for pairs).

        :param batch: only items of this batch (None: any)
        :return: ``[{"item_id", "batch", "data_path", "segment", "labeler", "expires"}]``, the soonest to expire first
        """
        return [
            {
                "item_id": int(r.id),
                "batch": r.batch,
                "data_path": r.data_path,
                "segment": int(r.segment),
                "labeler": str(r.lease_holder),
                "expires": float(r.lease_expires),
            }
            for r in self._live_leases(_RATINGS, batch)
        ]

    def release_rating_lease(self, item_id: int) -> str | None:
        """Drop the lease on one segment to rate, whoever holds it (as :meth:`LabelStore.release_lease`).

        :return: who held a live lease on it (None: nobody did)
        :raises KeyError: when there is no such item
        """
        return self._release_lease(_RATINGS, item_id)

    def rater_counts(self, batch: str | None = None) -> list[dict[str, Any]]:
        """Ratings per labeler and batch, counted in the database (as :meth:`LabelStore.labeler_counts`).

        :return: ``[{"labeler", "batch", "ratings", "skips", "first", "last"}]`` sorted by labeler then batch
            (``ratings``: scores given, skips not counted)
        """
        return self._counts(_RATINGS, "ratings", batch)

    def add_rating(
        self,
        item_id: int,
        score: int | None,
        labeler: str,
        response_ms: float | None = None,
        created: float | None = None,
        renew: int | None = None,
    ) -> int:
        """Record a rating; it is committed when this returns.

        :param item_id: the item (a segment to rate)
        :param score: 1 (bad) to 5 (good), or None for a skip (fills the slot, not exported)
        :param labeler: who rates
        :param response_ms: milliseconds from showing the clip to the answer
        :param created: unix time (default: now)
        :param renew: an item whose lease this labeler holds: it is restarted (``lease_s`` from now) with the rating
        :return: the rating's id
        :raises ValueError: a score outside 1-5 or a bad response time
        :raises KeyError: an unknown item
        :raises LabelConflict: the item has all its ratings, someone else holds its lease, or this labeler rated it
        """
        if score is not None and (isinstance(score, bool) or not isinstance(score, (int, np.integer)) or score not in SCORES):
            raise ValueError(f"score must be a whole number 1-5 (or None for a skip), got {score!r}")
        answer = {"score": None if score is None else int(score)}
        return self._record(_RATINGS, item_id, labeler, answer, response_ms, created, renew)

    def undo_last_rating(self, labeler: str, batch: str | None = None) -> dict[str, Any] | None:
        """Delete the labeler's most recent rating and lease its item back to them (as :meth:`LabelStore.undo_last`).

        :return: the deleted rating (as in :meth:`ratings`) or None when the labeler has none
        """
        return self._undo_last(_RATINGS, labeler, batch)

    def ratings(self, batch: str | None = None, data_path: str | os.PathLike | None = None) -> list[dict[str, Any]]:
        """All ratings, oldest first.

        :param batch: only ratings of this batch (None: any)
        :param data_path: only ratings of segments of this data file (None: any)
        :return: dicts with ``rating_id, item_id, data_path, segment, score`` (1-5, None for a skip), ``labeler,
            created`` (unix s), ``response_ms, batch``
        """
        return self._answers(_RATINGS, batch, data_path)

    def rating_progress(self, batch: str | None = None, labeler: str | None = None) -> dict[str, int]:
        """Counts of rating items, as :meth:`LabelStore.progress` counts queries (``labelled``: done items with a
        score, ``skipped``: done items with skips only; ``labels``: all ratings; ``mine``: this labeler's).

        :param batch: only this batch (None: all)
        :param labeler: also count ``mine``
        """
        return self._progress(_RATINGS, batch, labeler, detail=True)


class LabelStore(RatingsMixin):
    """Queries and labels in a SQL database (see the module docstring); ratings too (:class:`RatingsMixin`).

    :param store: a path (an SQLite file, created when missing) or a SQLAlchemy URL
    :param overlap: labels wanted per query from different labelers (saved in the store; None: keep the stored
        value, 1 for a new store)
    :param lease_s: seconds a served query stays reserved for its labeler
    """

    def __init__(self, store: str | os.PathLike, overlap: int | None = None, lease_s: float = 300.0) -> None:
        self.url = store_url(store)
        self.lease_s = float(lease_s)
        self.dialect = sa.engine.make_url(self.url).get_backend_name()
        file = sqlite_file(self.url)
        if file is not None:
            check_own_sqlite(file)
        if self.dialect == "sqlite":
            self.engine = sa.create_engine(self.url, connect_args={"timeout": 60.0, "check_same_thread": False})

            @event.listens_for(self.engine, "connect")
            def _on_connect(dbapi_conn: Any, _record: Any) -> None:
                dbapi_conn.isolation_level = None  # let SQLAlchemy's "begin" event issue BEGIN IMMEDIATE itself
                cur = dbapi_conn.cursor()
                _use_wal(cur)
                cur.execute("PRAGMA synchronous=FULL")  # a committed label survives a crash of the process or the OS
                cur.execute("PRAGMA foreign_keys=ON")
                cur.execute("PRAGMA busy_timeout=60000")
                cur.close()

            @event.listens_for(self.engine, "begin")
            def _on_begin(conn: Any) -> None:
                conn.exec_driver_sql("BEGIN IMMEDIATE")  # take the write lock up front: no upgrade deadlocks

        else:
            self.engine = sa.create_engine(self.url, pool_pre_ping=True)
        with self.engine.begin() as conn:
            if self.dialect == "postgresql":  # two processes creating the tables at once would collide
                conn.execute(sa.text("SELECT pg_advisory_xact_lock(:k)"), {"k": _SCHEMA_LOCK})
            _meta.create_all(conn)
            marker = sa.select(settings_table.c.value).where(settings_table.c.key == SCHEMA_KEY)
            if conn.execute(marker).first() is None:
                conn.execute(settings_table.insert().values(key=SCHEMA_KEY, value=SCHEMA_VALUE))
        if overlap is not None:
            if int(overlap) < 1:
                raise ValueError(f"overlap must be >= 1, got {overlap}")
            self.set_setting("overlap", str(int(overlap)))

    @property
    def overlap(self) -> int:
        """Labels wanted per query, as the store holds it now (every process sharing the store sees a change)."""
        return int(self.get_setting("overlap") or "1")

    def __repr__(self) -> str:
        return f"LabelStore({self.url!r}, overlap={self.overlap})"

    def __enter__(self) -> LabelStore:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """Release the database connections."""
        self.engine.dispose()

    # ------------------------------------------------------------------ settings
    def get_setting(self, key: str, default: str | None = None) -> str | None:
        with self.engine.begin() as conn:
            row = conn.execute(sa.select(settings_table.c.value).where(settings_table.c.key == key)).first()
        return default if row is None else str(row[0])

    def set_setting(self, key: str, value: str) -> None:
        if self.dialect in ("sqlite", "postgresql"):  # one upsert: no race between two first writers
            insert = sqlite_insert if self.dialect == "sqlite" else postgresql_insert
            stmt = insert(settings_table).values(key=key, value=value)
            stmt = stmt.on_conflict_do_update(index_elements=[settings_table.c.key], set_={"value": value})
            with self.engine.begin() as conn:
                conn.execute(stmt)
            return
        with self.engine.begin() as conn:  # pragma: no cover - other databases
            done = conn.execute(settings_table.update().where(settings_table.c.key == key).values(value=value))
            if done.rowcount == 0:
                conn.execute(settings_table.insert().values(key=key, value=value))

    # ------------------------------------------------------------------ queries
    def add_queries(
        self,
        data_path: str | os.PathLike,
        pairs: np.ndarray | Sequence[Sequence[int]],
        batch: str | None = None,
        priority: Iterable[float] | None = None,
        if_new: bool = False,
    ) -> list[int]:
        """Add pairs of segments of a data file to compare.

        :param data_path: the segments ``.npz`` (stored as an absolute path)
        :param pairs: (M, 2) segment indices; the first is shown on the left, the second on the right
        :param batch: a name grouping the queries (e.g. a round of the loop); None: the empty name
        :param priority: optional (M,) numbers, higher served first (default 0; ties in insertion order)
        :param if_new: add nothing when the data file has queries already (in ``batch``; in any batch when ``batch``
            is None), checked in the transaction that inserts: of two servers started at once on a fresh store, one
            adds the file's queries
        :return: the M query ids, in the order of ``pairs`` (none when ``if_new`` found queries)
        """
        arr = np.asarray(pairs)
        if arr.size == 0:
            return []
        if arr.ndim != 2 or arr.shape[1] != 2 or not np.issubdtype(arr.dtype, np.integer):
            raise ValueError(f"pairs must be an (M, 2) integer array, found shape {arr.shape} dtype {arr.dtype}")
        if (arr < 0).any() or (arr > _MAX_INT).any():
            raise ValueError(f"pairs must hold segment indices in [0, {_MAX_INT}], found {int(arr.min())}..{int(arr.max())}")
        same = np.flatnonzero(arr[:, 0] == arr[:, 1])
        if same.size:
            raise ValueError(f"pair {int(same[0])} compares segment {int(arr[same[0], 0])} with itself")
        prio = np.zeros(len(arr)) if priority is None else np.asarray(list(priority), dtype=np.float64)
        if prio.shape != (len(arr),):
            raise ValueError(f"priority must have shape ({len(arr)},), found {prio.shape}")
        _check_finite(prio)
        now = time.time()
        key, name = _data_key(data_path), batch or ""
        rows = [
            {"data_path": key, "first": int(a), "second": int(b), "batch": name, "priority": float(p), "created": now}
            for (a, b), p in zip(arr.tolist(), prio.tolist())
        ]
        return self._add_items(_COMPARISONS, key, rows, now, batch, if_new, "queries")

    def set_priority(self, query_ids: Sequence[int], priority: Sequence[float]) -> None:
        """Set the serving priority of queries (higher first), e.g. an ensemble's disagreement.

        :param query_ids: the queries
        :param priority: one number per query
        """
        if len(query_ids) != len(priority):
            raise ValueError(f"{len(query_ids)} query ids but {len(priority)} priorities")
        if not len(query_ids):
            return
        _check_finite(np.asarray(priority, dtype=np.float64))
        q = queries_table
        stmt = q.update().where(q.c.id == sa.bindparam("qid")).values(priority=sa.bindparam("prio"))
        with self.engine.begin() as conn:
            conn.execute(stmt, [{"qid": int(i), "prio": float(p)} for i, p in zip(query_ids, priority)])

    def _query_dict(self, row: Any) -> dict[str, Any]:
        return {
            "query_id": int(row.id),
            "data_path": row.data_path,
            "first": int(row.first),
            "second": int(row.second),
            "batch": row.batch,
            "priority": float(row.priority),
            "n_labels": int(row.n_labels),
        }

    def next_query(self, labeler: str, batch: str | None = None, exclude: Iterable[int] = ()) -> dict[str, Any] | None:
        """Lease the next query to a labeler (the one it already holds, if any) and return it.

        A query is open to a labeler while it has fewer than ``overlap`` labels, this labeler has not labelled it,
        and nobody else holds a live lease on it. Order: highest priority, then oldest.

        :param labeler: who asks
        :param batch: only queries of this batch (None: any)
        :param exclude: query ids never to serve (e.g. ones whose clips cannot be made)
        :return: ``{"query_id", "data_path", "first", "second", "batch", "priority", "n_labels"}`` or None when
            nothing is left for this labeler
        """
        row = self._lease_next(_COMPARISONS, labeler, batch, exclude)
        return None if row is None else self._query_dict(row)

    def peek_queries(
        self, labeler: str, n: int, batch: str | None = None, exclude: Iterable[int] = ()
    ) -> list[dict[str, Any]]:
        """The next ``n`` queries a labeler would get (nothing is leased), e.g. to render their clips ahead.

        :param labeler: who asks
        :param n: how many
        :param batch: only queries of this batch (None: any)
        :param exclude: query ids to leave out
        :raises ValueError: for ``n < 0`` (SQL reads ``LIMIT -1`` as no limit)
        """
        return [self._query_dict(r) for r in self._peek(_COMPARISONS, labeler, n, batch, exclude)]

    def get_query(self, query_id: int) -> dict[str, Any]:
        """One query by id.

        :raises KeyError: when there is no such query
        """
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(queries_table).where(queries_table.c.id == int(query_id))).first()
        if row is None:
            raise KeyError(f"no query with id {query_id}")
        return self._query_dict(row)

    def queries(self, batch: str | None = None) -> list[dict[str, Any]]:
        """All queries (of one batch), in id order."""
        return [self._query_dict(r) for r in self._all_items(_COMPARISONS, batch)]

    def release(self, labeler: str, query_id: int | None = None) -> None:
        """Drop the leases a labeler holds (e.g. when they leave).

        :param labeler: whose leases
        :param query_id: only the lease on this query (None: all of them)
        """
        self._release(_COMPARISONS, labeler, query_id)

    def leases(self, batch: str | None = None) -> list[dict[str, Any]]:
        """The live leases: queries served to a labeler and not labelled yet (the admin page lists them).

        :param batch: only queries of this batch (None: any)
        :return: ``[{"query_id", "batch", "data_path", "first", "second", "labeler", "expires"}]`` (``expires``: unix s),
            the soonest to expire first
        """
        return [
            {
                "query_id": int(r.id),
                "batch": r.batch,
                "data_path": r.data_path,
                "first": int(r.first),
                "second": int(r.second),
                "labeler": str(r.lease_holder),
                "expires": float(r.lease_expires),
            }
            for r in self._live_leases(_COMPARISONS, batch)
        ]

    def release_lease(self, query_id: int) -> str | None:
        """Drop the lease on one query, whoever holds it: the query is open to every labeler again.

        :param query_id: the query
        :return: who held a live lease on it (None: nobody did; nothing changed)
        :raises KeyError: when there is no such query
        """
        return self._release_lease(_COMPARISONS, query_id)

    def labeler_counts(self, batch: str | None = None) -> list[dict[str, Any]]:
        """Labels per labeler and batch, counted in the database (the admin page's progress per labeler).

        :param batch: only this batch (None: all)
        :return: ``[{"labeler", "batch", "labels", "skips", "first", "last"}]`` sorted by labeler then batch;
            ``labels`` counts answers other than skips, ``first``/``last`` the unix times of their first and last label
        """
        return self._counts(_COMPARISONS, "labels", batch)

    # ------------------------------------------------------------------ labels
    def add_label(
        self,
        query_id: int,
        choice: str,
        labeler: str,
        response_ms: float | None = None,
        created: float | None = None,
        renew: int | None = None,
    ) -> int:
        """Record a label; it is committed when this returns.

        :param query_id: the query
        :param choice: ``left``, ``right`` (the second segment is preferred), ``equal`` or ``skip``
        :param labeler: who labels
        :param response_ms: milliseconds from showing the pair to the answer
        :param created: unix time (default: now)
        :param renew: a query whose lease this labeler holds (the page's next pair, shown from now on): its lease is
            restarted (``lease_s`` from now) in the label's transaction; a lease held by someone else is left alone
        :return: the label's id
        :raises ValueError: for an unknown choice
        :raises KeyError: for an unknown query
        :raises LabelConflict: the query has all its labels, someone else holds its lease, or this labeler labelled it
        """
        if choice not in CHOICES:
            raise ValueError(f"choice must be one of {', '.join(CHOICES)}, got {choice!r}")
        return self._record(_COMPARISONS, query_id, labeler, {"choice": choice}, response_ms, created, renew)

    def undo_last(self, labeler: str, batch: str | None = None) -> dict[str, Any] | None:
        """Delete the labeler's most recent label and lease its query back to them (it is served next).

        When another labeler holds a live lease on that query (with ``overlap`` > 1), that lease is left alone: the
        query is served to this labeler again once it is free.

        :param labeler: whose label
        :param batch: only a label of this batch (None: any)
        :return: the deleted label (as in :meth:`labels`) or None when the labeler has none
        """
        return self._undo_last(_COMPARISONS, labeler, batch)

    def labels(self, batch: str | None = None, data_path: str | os.PathLike | None = None) -> list[dict[str, Any]]:
        """All labels, oldest first.

        :param batch: only labels of this batch (None: any)
        :param data_path: only labels of queries on this data file (None: any)
        :return: dicts with ``label_id, query_id, data_path, first, second, choice`` (``left|right|equal|skip``),
            ``labeler, created`` (unix s), ``response_ms, batch``
        """
        return self._answers(_COMPARISONS, batch, data_path)

    def progress(self, batch: str | None = None, labeler: str | None = None, detail: bool = False) -> dict[str, int]:
        """Counts of queries (of one batch).

        A query is *done* when it has ``overlap`` labels: ``labelled`` counts done queries with at least one label
        other than a skip, ``skipped`` done queries with skips only, ``remaining = total - done``.

        :param batch: only this batch (None: all)
        :param labeler: also count ``mine``, this labeler's labels (skips included)
        :param detail: also count ``labels``, all labels (skips included)
        :return: ``{"labelled", "skipped", "total", "remaining"}`` (+ ``"labels"``, ``"mine"``)
        """
        return self._progress(_COMPARISONS, batch, labeler, detail)

    def labelers(self) -> list[str]:
        """Everyone who labelled something, sorted."""
        with self.engine.connect() as conn:
            rows = conn.execute(sa.select(labels_table.c.labeler).distinct().order_by(labels_table.c.labeler))
            return [str(r[0]) for r in rows]

    def check_data(self, data_path: str | os.PathLike, digest: str | None = None) -> None:
        """Check that a data file still holds the arrays it held when its first queries were added.

        :param data_path: the data file
        :param digest: the arrays digest of the file as the caller read it (None: read the file now)
        :raises ValueError: naming the file and both digests when it changed (e.g. regenerated at the same path)
        """
        key = _data_key(data_path)
        with self.engine.connect() as conn:
            known = conn.execute(
                sa.select(data_files_table.c.digest).where(data_files_table.c.data_path == key)
            ).scalar_one_or_none()
            queried = conn.execute(sa.select(queries_table.c.id).where(queries_table.c.data_path == key).limit(1)).first()
            if queried is None:
                rated = rating_items_table.c.data_path == key
                queried = conn.execute(sa.select(rating_items_table.c.id).where(rated).limit(1)).first()
        if known is None and queried is not None:
            raise ValueError(
                f"{key}: the store records no arrays digest for it (its queries were added before the file existed), "
                "so the segments cannot be shown to be the ones labelled: refused"
            )
        if known is not None:
            now = _file_digest(key) if digest is None else digest
            if now is not None and now != known:
                raise ValueError(_changed(key, known, now))

    def data_paths(self, ratings: bool = False) -> list[str]:
        """The data files the queries refer to, sorted.

        :param ratings: the data files of the rating items instead
        """
        column = rating_items_table.c.data_path if ratings else queries_table.c.data_path
        with self.engine.connect() as conn:
            return [str(r[0]) for r in conn.execute(sa.select(column).distinct().order_by(column))]

    # ------------------------------------------------------------------ accounts
    def add_account(self, name: str) -> str:
        """Make an account for a labeler and return its token (shown once: the store keeps its SHA-256 only).

        :param name: the labeler's name, as their labels will be filed (1-256 characters, no control characters)
        :raises ValueError: a bad name, or an account of that name exists already
        """
        if not isinstance(name, str) or not name.strip() or len(name) > 256 or any(ord(c) < 32 for c in name):
            raise ValueError(f"an account name must be 1-256 printable characters, got {name!r}"[:300])
        token = secrets.token_urlsafe(24)
        row = {"name": name, "token_sha256": _token_sha256(token), "created": time.time()}
        try:
            with self.engine.begin() as conn:
                conn.execute(accounts_table.insert().values(**row))
        except sa.exc.IntegrityError:
            raise ValueError(f"an account {name!r} exists already (remove it first to give {name} a new link)") from None
        return token

    def remove_account(self, name: str) -> bool:
        """Delete an account: its token no longer opens the page (the labels stay).

        :param name: the account
        :return: whether there was such an account
        """
        with self.engine.begin() as conn:
            return bool(conn.execute(accounts_table.delete().where(accounts_table.c.name == name)).rowcount)

    def accounts(self) -> list[dict[str, Any]]:
        """The accounts, by name: ``[{"name", "created"}]``."""
        with self.engine.connect() as conn:
            rows = conn.execute(sa.select(accounts_table.c.name, accounts_table.c.created).order_by(accounts_table.c.name))
            return [{"name": str(r.name), "created": float(r.created)} for r in rows]

    def has_accounts(self) -> bool:
        """Whether any account exists (the server then asks every request for a token)."""
        with self.engine.connect() as conn:
            return conn.execute(sa.select(accounts_table.c.name).limit(1)).first() is not None

    def account_for(self, token: str) -> str | None:
        """The name of the account a token belongs to (None: no account has it).

        :param token: as the request carries it
        """
        with self.engine.connect() as conn:
            name = conn.execute(
                sa.select(accounts_table.c.name).where(accounts_table.c.token_sha256 == _token_sha256(token))
            ).scalar_one_or_none()
        return None if name is None else str(name)


def _token_sha256(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8", "surrogatepass")).hexdigest()
