"""Labels stay bound to the segments they were given on: queries need their file's digest, export checks it, and
a database that is not a label store is refused before anything is written to it."""

from __future__ import annotations

import sqlite3
import time
from pathlib import Path

import pytest
import sqlalchemy as sa

from sb3_cpl.data.toy import make_point_dataset
from sb3_cpl.label.export import export_labels
from sb3_cpl.label.store import LabelStore, queries_table


def _segments(path: Path, seed: int) -> Path:
    make_point_dataset(n_episodes=6, episode_length=10, segment_length=5, n_pairs=4, seed=seed).save(path)
    return path


def test_a_query_for_a_file_that_does_not_exist_is_refused(tmp_path):
    with LabelStore(tmp_path / "labels.db") as store:
        with pytest.raises(FileNotFoundError, match=r"later\.npz: no such data file: write the segments file before"):
            store.add_queries(tmp_path / "later.npz", [[0, 1]])
        assert store.queries() == [] and store.data_paths() == []
        _segments(tmp_path / "later.npz", seed=0)
        assert len(store.add_queries(tmp_path / "later.npz", [[0, 1]])) == 1


def test_export_refuses_labels_whose_file_has_no_digest_or_another_one(tmp_path):
    path = _segments(tmp_path / "segments.npz", seed=0)
    store = LabelStore(tmp_path / "labels.db")
    (qid,) = store.add_queries(path, [[0, 1]])
    store.add_label(qid, "left", "ada")
    assert len(export_labels(store, path, tmp_path / "ok.npz")) > 0
    _segments(path, seed=1)  # regenerated at the same path: the labels were given on other segments
    with pytest.raises(ValueError, match=r"segments\.npz changed since its queries were added"):
        export_labels(store, path, tmp_path / "bad.npz")
    assert not (tmp_path / "bad.npz").exists()

    # a store written before queries needed a digest: a query on a path with no recorded digest
    legacy = _segments(tmp_path / "legacy.npz", seed=2)
    with store.engine.begin() as conn:
        conn.execute(
            queries_table.insert().values(data_path=str(legacy.resolve()), first=0, second=1, batch="", created=time.time())
        )
    (lq,) = [q["query_id"] for q in store.queries() if q["data_path"] == str(legacy.resolve())]
    store.add_label(lq, "right", "ada")
    with pytest.raises(ValueError, match=r"legacy\.npz: the store records no arrays digest for it"):
        export_labels(store, legacy, tmp_path / "legacy-prefs.npz")
    assert not (tmp_path / "legacy-prefs.npz").exists()
    store.close()


def _foreign_db(path: Path) -> bytes:
    conn = sqlite3.connect(path)
    conn.execute("CREATE TABLE users (id INTEGER PRIMARY KEY, name TEXT)")
    conn.execute("CREATE TABLE settings (key TEXT, value TEXT)")  # a table name we use too, without our marker
    conn.execute("INSERT INTO users (name) VALUES ('ada')")
    conn.commit()
    conn.close()
    return path.read_bytes()


def test_another_applications_sqlite_file_is_refused_and_left_untouched(tmp_path, capsys):
    from sb3_cpl.cli import main

    db = tmp_path / "app.db"
    before = _foreign_db(db)
    data = _segments(tmp_path / "segments.npz", seed=0)
    code = main(["label", "export", "--store", str(db), "--data", str(data), "--out", str(tmp_path / "p.npz")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "app.db: an SQLite database of another application (tables users; no label-store schema marker)" in err
    with pytest.raises(ValueError, match=r"app\.db: an SQLite database of another application"):
        LabelStore(db)
    assert db.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["app.db", "segments.npz"]  # no -wal / -shm, no output
    conn = sqlite3.connect(db)
    assert conn.execute("PRAGMA journal_mode").fetchone() == ("delete",)
    assert {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")} == {"users", "settings"}
    conn.close()


def test_a_label_store_is_marked_and_an_unmarked_one_of_our_tables_still_opens(tmp_path):
    with LabelStore(tmp_path / "labels.db") as store:
        assert store.get_setting("schema") == "sb3_cpl.label"
    with LabelStore(tmp_path / "labels.db") as store, store.engine.begin() as conn:  # opened again: still ours
        conn.execute(sa.text("DELETE FROM settings"))  # a store from before the marker
    with LabelStore(tmp_path / "labels.db") as store:
        assert store.get_setting("schema") == "sb3_cpl.label"
    (tmp_path / "empty.db").write_bytes(b"")
    LabelStore(tmp_path / "empty.db").close()  # an empty file becomes a store
    (tmp_path / "text.db").write_text("not a database")
    with pytest.raises(ValueError, match=r"text\.db: not an SQLite database, so not a label store"):
        LabelStore(tmp_path / "text.db")
    assert (tmp_path / "text.db").read_text() == "not a database"


def test_a_database_whose_tables_only_share_our_names_is_refused(tmp_path):
    db = tmp_path / "clash.db"
    conn = sqlite3.connect(db)
    conn.execute("CREATE TABLE queries (sql_text TEXT, ran_at REAL)")  # another app's "queries"
    conn.commit()
    conn.close()
    before = db.read_bytes()
    with pytest.raises(ValueError, match=r"clash\.db: an SQLite database of another application \(tables queries;"):
        LabelStore(db)
    assert db.read_bytes() == before
