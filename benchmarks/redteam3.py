"""Red team of the [robust3] issue: hostile model files, labels on the wrong segments, sizes from headers, values
that cannot be right. A sibling of ``redteam.py`` (whose cases it does not repeat).

Each case must end in a clear error (or, where it says so, a warning) whose message names the file, field or
option (the case's pattern). Counted as

- *clear*: an exception of an expected kind (or the expected warning) whose message matches the pattern;
- *silent*: accepted without an error, or code from a file ran;
- *unhelpful*: another exception (KeyError, a raw zipfile / h5py / sqlite error, ...) or a message that does not
  name the problem;
- *lost*: a file the case must leave alone (a good model, another application's database, the labelled segments)
  was changed, whatever else happened.

Run from the repository root (tiny data and networks; a few minutes on one core)::

    PYTHONPATH=$PWD python benchmarks/redteam3.py [-v]
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import hashlib
import io
import json
import os
import pickle
import re
import sqlite3
import sys
import tempfile
import time
import traceback
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

CLEAR_KINDS: tuple[type[BaseException], ...] = (
    ValueError,
    TypeError,
    FileNotFoundError,
    IsADirectoryError,
    NotADirectoryError,
)
TMP = Path(tempfile.mkdtemp(prefix="sb3cpl-redteam3-"))
MARKER = TMP / "code-ran"


class Case:
    def __init__(
        self, group: str, name: str, fn: Callable[[], Any], pattern: str, guard: tuple[Path, ...] = (), warns: bool = False
    ) -> None:
        self.group, self.name, self.fn, self.pattern, self.guard, self.warns = group, name, fn, pattern, guard, warns


CASES: list[Case] = []


def case(group: str, name: str, pattern: str, guard: tuple[Path, ...] = (), warns: bool = False) -> Callable:
    def register(fn: Callable[[], Any]) -> Callable[[], Any]:
        CASES.append(Case(group, name, fn, pattern, guard, warns))
        return fn

    return register


_DATA: Any = None


def data() -> Any:
    global _DATA
    if _DATA is None:
        from sb3_cpl.data.toy import make_point_dataset

        _DATA = make_point_dataset(n_episodes=6, n_pairs=24, seed=0)
    return _DATA


ALGOS = ("CPL", "SFT", "PIQL", "PPL", "IPL", "PT")
_MODELS: dict[str, Path] = {}


def algo(name: str) -> Any:
    import sb3_cpl

    return getattr(sb3_cpl, name)


def model_file(name: str) -> Path:
    """A tiny saved model of ``name`` (made once)."""
    if name not in _MODELS:
        path = TMP / f"good-{name}.zip"
        algo(name)("MlpPolicy", "PointGoal-v0", data(), batch_size=4, seed=0).save(path)
        _MODELS[name] = path
    return _MODELS[name]


def rewrite(name: str, dst: str, edit_data: Callable[[dict], None] | None = None, **members: bytes) -> Path:
    """A copy of algorithm ``name``'s model file with ``data`` edited and members replaced."""
    out = TMP / dst
    with zipfile.ZipFile(model_file(name)) as zin, zipfile.ZipFile(out, "w") as zout:
        for item in zin.infolist():
            raw = zin.read(item.filename)
            if item.filename == "data" and edit_data is not None:
                d = json.loads(raw)
                edit_data(d)
                raw = json.dumps(d).encode()
            zout.writestr(item.filename, members.get(item.filename, raw))
    return out


class _Payload:
    def __reduce__(self) -> Any:
        return (os.mkdir, (str(MARKER),))


def _pickled(obj: Any) -> dict[str, str]:
    return {":type:": "<class 'object'>", ":serialized:": base64.b64encode(pickle.dumps(obj)).decode()}


def _weights(name: str, value: float) -> bytes:
    with zipfile.ZipFile(model_file(name)) as z:
        state = th.load(io.BytesIO(z.read("policy.pth")), weights_only=True)
    key = next(iter(state))
    state[key].view(-1)[0] = value
    buf = io.BytesIO()
    th.save(state, buf)
    return buf.getvalue()


# ---------------------------------------------------------------------- hostile model files, per algorithm
for _algo in ALGOS:

    def _load(path_fn: Callable[[], Path], a: str = _algo, **kw: Any) -> Callable[[], Any]:
        return lambda: algo(a).load(path_fn(), **kw)

    good = TMP / f"good-{_algo}.zip"
    case("loading", f"{_algo}: unknown data entry holding a pickle (runs code)", r"'extra' hold a pickle.*trust_pickle")(
        _load(lambda a=_algo: rewrite(a, f"{a}-extra.zip", lambda d: d.update(extra=_pickled(_Payload()))))
    )
    case("loading", f"{_algo}: harmless pickle in data", r"'note' hold a pickle.*trust_pickle=True")(
        _load(lambda a=_algo: rewrite(a, f"{a}-note.zip", lambda d: d.update(note=_pickled({"a": 1}))))
    )

    def _evil_class(d: dict) -> None:
        d["policy_kwargs"] = {":type:": "<class 'dict'>", ":serialized:": "", "activation_fn": "<class 'builtins.eval'>"}

    case("loading", f"{_algo}: policy_kwargs class outside torch/SB3", r"builtins\.eval, outside torch.*trust_pickle")(
        _load(lambda a=_algo: rewrite(a, f"{a}-cls.zip", _evil_class))
    )

    def _policy_pickle(d: dict) -> None:
        d["policy_class"] = _pickled(_Payload())

    case("loading", f"{_algo}: policy class only pickled", r"policy_class.*(pass policy=|trust_pickle)")(
        _load(lambda a=_algo: rewrite(a, f"{a}-pol.zip", _policy_pickle))
    )

    def _rounded(d: dict) -> None:
        d["action_space"]["low"] = "[-0.12345678 -1.        ]"

    case("loading", f"{_algo}: action bounds only exact in the pickle", r"field 'action_space'.*pass env=.*trust_pickle")(
        _load(lambda a=_algo: rewrite(a, f"{a}-round.zip", _rounded))
    )
    for _kw in ({}, {"trust_pickle": True}):
        tag = " (trusted)" if _kw else ""
        case("loading", f"{_algo}: NaN weights{tag}", r"member 'policy\.pth', tensor .* non-finite")(
            _load(lambda a=_algo: rewrite(a, f"{a}-nan.zip", **{"policy.pth": _weights(a, float("nan"))}), **_kw)
        )
        case("loading", f"{_algo}: inf weights{tag}", r"member 'policy\.pth', tensor .* non-finite")(
            _load(lambda a=_algo: rewrite(a, f"{a}-inf.zip", **{"policy.pth": _weights(a, float("inf"))}), **_kw)
        )

        def _dup(a: str = _algo) -> Path:
            out = TMP / f"{a}-dup.zip"
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                with zipfile.ZipFile(model_file(a)) as zin, zipfile.ZipFile(out, "w") as zout:
                    for item in zin.infolist():
                        zout.writestr(item.filename, zin.read(item.filename))
                    zout.writestr("policy.pth", _weights(a, 0.0))
            return out

        case("loading", f"{_algo}: two policy.pth members{tag}", r"member 'policy\.pth' appears twice")(_load(_dup, **_kw))

    def _bomb(a: str = _algo) -> Path:
        out = TMP / f"{a}-bomb.zip"
        with zipfile.ZipFile(model_file(a)) as zin, zipfile.ZipFile(out, "w") as zout:
            for item in zin.infolist():
                raw = zin.read(item.filename)
                if item.filename == "data":
                    raw = raw + b" " * (65 * 2**20)
                zout.writestr(item.filename, raw, compress_type=zipfile.ZIP_DEFLATED)
        return out

    case("loading", f"{_algo}: data inflating 65 MB of whitespace", r"member 'data' inflates to .*before inflating")(
        _load(_bomb)
    )

    def _crc(a: str = _algo) -> Path:
        raw = bytearray(model_file(a).read_bytes())
        i = raw.index(b'"algorithm_name"')
        raw[i + 2] ^= 0x01
        out = TMP / f"{a}-crc.zip"
        out.write_bytes(bytes(raw))
        return out

    case("loading", f"{_algo}: bad CRC in data", r"damaged.*CRC|CRC.*data")(_load(_crc))

    def _trunc(a: str = _algo) -> Path:
        raw = model_file(a).read_bytes()
        out = TMP / f"{a}-trunc.zip"
        out.write_bytes(raw[: len(raw) // 2])
        return out

    case("loading", f"{_algo}: truncated file", r"trunc.*zip|not a zip")(_load(_trunc))
    case("loading", f"{_algo}: data not JSON", r"member 'data' is not valid JSON")(
        _load(lambda a=_algo: rewrite(a, f"{a}-nojson.zip", **{"data": b"{not json"}))
    )
    case("loading", f"{_algo}: data nested 100k deep", r"nested too deeply")(
        _load(lambda a=_algo: rewrite(a, f"{a}-deep.zip", **{"data": b"[" * 100_000 + b"]" * 100_000}))
    )
    case("loading", f"{_algo}: a 5000-digit integer", r"member 'data'.*(digits|cannot be read)")(
        _load(lambda a=_algo: rewrite(a, f"{a}-digits.zip", **{"data": b'{"num_timesteps": ' + b"9" * 5000 + b"}"}))
    )
    case("loading", f"{_algo}: a text file named .zip", r"not an SB3 model.*not a zip")(
        _load(lambda a=_algo: (TMP / f"{a}-text.zip").write_text("hello") and TMP / f"{a}-text.zip")
    )
    case("loading", f"{_algo}: a directory", r"is a directory")(_load(lambda a=_algo: TMP))
    case("loading", f"{_algo}: no such file", r"no such model file")(_load(lambda a=_algo: TMP / "nope" / "m.zip"))
    other = "SFT" if _algo != "SFT" else "CPL"
    case("loading", f"{_algo}: a file saved by {other}", rf"saved by {other}, not by {_algo}")(
        _load(lambda o=other: model_file(o))
    )

    def _huge_arch(d: dict) -> None:
        if isinstance(d.get("policy_kwargs"), dict):
            d["policy_kwargs"]["net_arch"] = [10**6, 10**6]
        else:
            d["policy_kwargs"] = {"net_arch": [10**6, 10**6]}

    case("loading", f"{_algo}: net_arch of 10**6 units", r"declares a layer of size 1000000")(
        _load(lambda a=_algo: rewrite(a, f"{a}-arch.zip", _huge_arch))
    )
    case("loading", f"{_algo}: batch_size -3 in the file", r"batch_size")(
        _load(lambda a=_algo: rewrite(a, f"{a}-bs.zip", lambda d: d.update(batch_size=-3)))
    )

# ---------------------------------------------------------------------- labels bound to their segments


def _segments(path: Path, seed: int) -> Path:
    from sb3_cpl.data.toy import make_point_dataset

    make_point_dataset(n_episodes=6, episode_length=10, segment_length=5, n_pairs=4, seed=seed).save(path)
    return path


@case("labels", "a query for a file that does not exist yet", r"later\.npz: no such data file")
def _later() -> Any:
    from sb3_cpl.label.store import LabelStore

    with LabelStore(TMP / "later.db") as store:
        return store.add_queries(TMP / "later.npz", [[0, 1]])


def _labelled(name: str) -> tuple[Any, Path]:
    from sb3_cpl.label.store import LabelStore

    seg = _segments(TMP / f"{name}.npz", seed=0)
    store = LabelStore(TMP / f"{name}.db")
    (qid,) = store.add_queries(seg, [[0, 1]])
    store.add_label(qid, "left", "ada")
    return store, seg


@case("labels", "export after the segments were regenerated", r"regen\.npz changed since its queries were added")
def _regen() -> Any:
    from sb3_cpl.label.export import export_labels

    store, seg = _labelled("regen")
    _segments(seg, seed=1)
    return export_labels(store, seg, TMP / "regen-out.npz")


@case("labels", "export of queries with no recorded digest", r"legacy\.npz: the store records no arrays digest")
def _legacy() -> Any:
    from sb3_cpl.label.export import export_labels
    from sb3_cpl.label.store import LabelStore, queries_table

    seg = _segments(TMP / "legacy.npz", seed=0)
    store = LabelStore(TMP / "legacy.db")
    with store.engine.begin() as conn:
        conn.execute(queries_table.insert().values(data_path=str(seg.resolve()), first=0, second=1, created=time.time()))
    store.add_label(store.queries()[0]["query_id"], "left", "ada")
    return export_labels(store, seg, TMP / "legacy-out.npz")


def _foreign(name: str, *sql: str) -> Path:
    path = TMP / name
    conn = sqlite3.connect(path)
    for stmt in sql:
        conn.execute(stmt)
    conn.commit()
    conn.close()
    return path


FOREIGN = {
    "app.db": ("CREATE TABLE users (id INTEGER PRIMARY KEY, name TEXT)", "INSERT INTO users (name) VALUES ('ada')"),
    "clash.db": ("CREATE TABLE queries (sql_text TEXT, ran_at REAL)",),
    "half.db": ("CREATE TABLE settings (key TEXT, value TEXT)", "CREATE TABLE orders (id INTEGER)"),
}
for _db, _sql in FOREIGN.items():
    _path = _foreign(_db, *_sql)

    def _cli_export(path: Path = _path) -> Any:
        from sb3_cpl.cli import main

        seg = _segments(TMP / "export-seg.npz", seed=0)
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            code = main(["label", "export", "--store", str(path), "--data", str(seg), "--out", str(TMP / "x.npz")])
        if code != 0:
            raise ValueError(err.getvalue())
        return code

    case("labels", f"label export --store on another application's {_db}", r"another application", guard=(_path,))(_cli_export)

    def _open(path: Path = _path) -> Any:
        from sb3_cpl.label.store import LabelStore

        return LabelStore(path)

    case("labels", f"LabelStore on another application's {_db}", r"another application", guard=(_path,))(_open)

_text_store = TMP / "notes.db"
_text_store.write_text("my notes")
case("labels", "a text file as the store", r"notes\.db: not an SQLite database", guard=(_text_store,))(
    lambda: __import__("sb3_cpl.label.store", fromlist=["LabelStore"]).LabelStore(_text_store)
)


@case("labels", "export --out onto the labelled segments", r"segments file the queries refer to")
def _out_is_data() -> Any:
    from sb3_cpl.label.export import export_labels

    store, seg = _labelled("outdata")
    return export_labels(store, seg, seg, force=True)


# ---------------------------------------------------------------------- sizes from headers


def _minari(name: str, edit: Callable[[Any], None]) -> Path:
    import h5py

    root = TMP / "minari" / name / "data"
    root.mkdir(parents=True)
    rng = np.random.default_rng(0)
    with h5py.File(root / "main_data.hdf5", "w") as f:
        for i in range(2):
            g = f.create_group(f"episode_{i}")
            g.create_dataset("observations", data=rng.normal(size=(11, 4)).astype(np.float32))
            g.create_dataset("actions", data=rng.normal(size=(10, 2)).astype(np.float32))
            g.create_dataset("rewards", data=np.zeros(10, np.float32))
            g.create_dataset("terminations", data=np.zeros(10, bool))
            g.create_dataset("truncations", data=np.zeros(10, bool))
        edit(f["episode_1"])
    (root / "metadata.json").write_text(json.dumps({"dataset_id": name, "data_format": "hdf5"}))
    return root.parent


for _key, _shape in [("actions", (240_000_000, 4)), ("observations", (10**9, 4)), ("rewards", (10**10,))]:
    for _compression in (None, "gzip"):

        def _huge(key: str = _key, shape: tuple = _shape, comp: Any = _compression) -> Any:
            from sb3_cpl.data.formats import load_minari

            def edit(ep: Any) -> None:
                del ep[key]
                chunks = (4096,) + shape[1:] if comp else None
                ep.create_dataset(key, shape=shape, dtype="f4", chunks=chunks, compression=comp)

            return load_minari(_minari(f"huge-{key}-{comp}", edit))

        case("sizes", f"Minari {_key} declaring {_shape} ({_compression or 'uncompressed'})", r"cannot hold")(_huge)


@case("sizes", "D4RL file declaring (1e8, 17) float64 observations", r"flat\.hdf5.*'observations'.*cannot hold")
def _d4rl() -> Any:
    import h5py

    from sb3_cpl.data.formats import load_trajectories

    with h5py.File(TMP / "flat.hdf5", "w") as f:
        f.create_dataset("observations", shape=(10**8, 17), dtype="f8")
        f.create_dataset("actions", data=np.zeros((3, 1)))
    return load_trajectories(TMP / "flat.hdf5")


@case("sizes", "a truncated HDF5 file", r"trunc\.hdf5")
def _trunc_h5() -> Any:
    import h5py

    from sb3_cpl.data.formats import load_trajectories

    with h5py.File(TMP / "trunc.hdf5", "w") as f:
        f.create_dataset("observations", data=np.ones((20000, 8), np.float32))
        f.create_dataset("actions", data=np.ones((20000, 2), np.float32))
    raw = (TMP / "trunc.hdf5").read_bytes()
    (TMP / "trunc.hdf5").write_bytes(raw[: len(raw) // 2])
    return load_trajectories(TMP / "trunc.hdf5")


@case("sizes", "a zip member declaring more than deflate can give", r"more than compression can give|damaged or forged")
def _forged() -> Any:
    from sb3_cpl import CPL

    raw = bytearray(model_file("CPL").read_bytes())
    with zipfile.ZipFile(model_file("CPL")) as z:
        info = z.getinfo("system_info.txt")
    out = TMP / "forged.zip"
    # the central directory's uncompressed size of system_info.txt (offset 24 of its entry), set to 3 GB
    pos = raw.rindex(b"system_info.txt") - 46  # the last mention: the central directory's (the .pth hold zips too)
    assert raw[pos : pos + 4] == b"PK\x01\x02"
    raw[pos + 24 : pos + 28] = (3 * 2**30).to_bytes(4, "little")
    out.write_bytes(bytes(raw))
    assert info.file_size < 2**20
    return CPL.load(out)


# ---------------------------------------------------------------------- values that cannot be right
for _a in ("CPL", "SFT", "PIQL", "PPL", "IPL"):
    for _steps in (-5, 2.5, True, "10", float("nan")):

        def _learn(a: str = _a, steps: Any = _steps) -> Any:
            return algo(a)("MlpPolicy", "PointGoal-v0", data(), batch_size=4, seed=0).learn(steps)

        case("values", f"{_a}.learn({_steps!r})", r"total_timesteps must be an integer >= 0")(_learn)

for _a in ("IPL", "PIQL"):
    for _kw, _pattern in [
        ({"max_weight": float("inf")}, "max_weight"),
        ({"max_weight": 0.0}, "max_weight"),
        ({"max_weight": float("nan")}, "max_weight"),
        ({"beta": 1e-12}, r"beta \(advantage temperature\)"),
        ({"beta": 0.0}, r"beta \(advantage temperature\)"),
        ({"beta": -1.0}, r"beta \(advantage temperature\)"),
        ({"beta": float("inf")}, r"beta \(advantage temperature\)"),
        ({"beta": float("nan")}, r"beta \(advantage temperature\)"),
        ({"n_critics": 2.5}, "n_critics"),
        ({"n_critics": 0}, "n_critics"),
        ({"n_critics": True}, "n_critics"),
        ({"n_critics": "2"}, "n_critics"),
    ]:

        def _make(a: str = _a, kw: dict = _kw) -> Any:
            return algo(a)("MlpPolicy", "PointGoal-v0", data(), batch_size=4, seed=0, **kw)

        case("values", f"{_a}({_kw})", _pattern)(_make)

for _kw in ({"chi2_coef": float("inf")}, {"chi2_coef": float("nan")}, {"chi2_coef": -1.0}):
    case("values", f"IPL({_kw})", r"chi2_coef")(
        lambda kw=_kw: algo("IPL")("MlpPolicy", "PointGoal-v0", data(), batch_size=4, **kw)
    )

for _value in (1e30, -1e30, 5e4):

    def _blp(value: float = _value) -> Any:
        blp = data().behaviour_log_prob.copy()
        blp[1, 1] = value
        return algo("PPL")("MlpPolicy", "PointGoal-v0", data().replace(behaviour_log_prob=blp), batch_size=4)

    case("values", f"PPL behaviour_log_prob {_value:g}", r"field 'behaviour_log_prob'.*segment 1, step 1")(_blp)


@case("values", "all-tie labels", r"all \d+ labels are ties", warns=True)
def _ties() -> Any:
    d = data()
    return algo("CPL")("MlpPolicy", "PointGoal-v0", d.replace(label=np.full_like(d.label, 0.5)), batch_size=4)


@case("values", "IterativeCPL(action_noise=nan)", r"action_noise must be a finite number")
def _loop_noise() -> Any:
    from sb3_cpl.loop.loop import IterativeCPL

    return IterativeCPL("PointGoal-v0", TMP / "loop-nan", teacher="return", action_noise=float("nan"))


_ITERATE = ["iterate", "--env", "PointGoal-v0", "--out", str(TMP / "it")]
_SERVE = ["label", "serve", "--store", str(TMP / "serve.db"), "--data", str(TMP / "d.npz")]
_COLLECT = ["collect", "--env", "PointGoal-v0", "--teacher", "return", "--out", str(TMP / "c.npz")]
CLI = [
    *[(_ITERATE, "--action-noise", v) for v in ("nan", "inf", "-1")],
    *[(_ITERATE, "--rounds", v) for v in ("0", "-1", "2.5")],
    *[(_ITERATE, opt, "0") for opt in ("--queries", "--steps", "--episodes", "--segment-length", "--eval-episodes")],
    *[(_ITERATE, opt, "nan") for opt in ("--temperature", "--tie-tolerance", "--mistake-rate", "--beta-kl", "--timeout")],
    (_ITERATE, "--mistake-rate", "2"),
    (_ITERATE, "--seed", "-1"),
    (_ITERATE + ["--teacher", "human", "--store", str(TMP / "it.db")], "--port", "70000"),
    (_ITERATE, "--workers", "0"),
    (_ITERATE, "--poll-interval", "0"),
    *[(_SERVE, "--clip-size", v) for v in ("-5", "0", "99999")],
    *[(_SERVE, "--fps", v) for v in ("0", "-1", "nan")],
    *[(_SERVE, opt, "0") for opt in ("--frame-step", "--overlap", "--pairs", "--refit-every")],
    (_SERVE, "--ahead", "-1"),
    (_SERVE, "--port", "-1"),
    *[(_COLLECT, opt, "0") for opt in ("--workers", "--segments", "--episodes", "--horizon")],
    (_COLLECT, "--gamma", "2"),
    (_COLLECT, "--seed", "-3"),
    (_COLLECT, "--action-noise", "nan"),
    (_COLLECT, "--temperature", "-1"),
]
for _base, _opt, _value in CLI:

    def _cli(base: list[str] = _base, opt: str = _opt, value: str = _value) -> Any:
        from sb3_cpl.cli import main

        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            try:
                code = main([*base, opt, value])  # an option its command checks itself
            except SystemExit as e:  # an option its argparse type refuses
                code = e.code
        if code == 2:
            raise ValueError(err.getvalue())
        return code

    case("cli", f"{' '.join(_base[:2])} {_opt} {_value}", rf"{re.escape(_opt)}\b.*(expected|must|invalid \w+ value)")(_cli)


# ---------------------------------------------------------------------- files written, run folders, the hub push
(TMP / "a-dir.zip").mkdir()
(TMP / "a-file").write_text("keep")
_A_FILE = TMP / "a-file"
case("files", "model saved onto a directory", r"a-dir\.zip: is a directory", guard=(_A_FILE,))(
    lambda: algo("CPL")("MlpPolicy", "PointGoal-v0", data(), batch_size=4).save(TMP / "a-dir.zip")
)
case("files", "model saved below a file", r"a-file is a file, not a folder", guard=(_A_FILE,))(
    lambda: algo("CPL")("MlpPolicy", "PointGoal-v0", data(), batch_size=4).save(TMP / "a-file" / "m.zip")
)
case("files", "dataset saved below a file", r"a-file is a file, not a folder", guard=(_A_FILE,))(
    lambda: data().save(TMP / "a-file" / "x" / "d.npz")
)


@case("values", "relabel(n_pairs=10**12)", r"n_pairs=1,000,000,000,000 needs")
def _relabel_huge() -> Any:
    from sb3_cpl.data.relabel import fit_segment_classifier, relabel

    return relabel(fit_segment_classifier(data(), seed=0, interactions=False), data(), 10**12)


for _i, _text in enumerate(["", "{not json", "[1, 2]", "[" * 100_000, '{"seed": ' + "9" * 5000 + "}"]):
    _run_dir = TMP / f"iter-{_i}"
    _run_dir.mkdir()
    (_run_dir / "config.json").write_text(_text)

    def _iterate(run: Path = _run_dir) -> Any:
        from sb3_cpl.cli import main

        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            code = main(["iterate", "--env", "PointGoal-v0", "--teacher", "return", "--out", str(run), "--no-progress"])
        if code == 2:
            raise ValueError(err.getvalue())
        return code

    case(
        "iterate",
        f"config.json holding {_text[:12]!r}",
        r"config\.json: .*restore or remove it",
        guard=(_run_dir / "config.json",),
    )(_iterate)


@case("iterate", "Ctrl-C during a round", r"^sb3-cpl iterate: interrupted; [^\n]*\n$")
def _ctrl_c() -> Any:
    from sb3_cpl.cli import main
    from sb3_cpl.loop.loop import IterativeCPL

    def interrupted(self: Any, rounds: int) -> Any:
        raise KeyboardInterrupt

    real = IterativeCPL.run
    IterativeCPL.run = interrupted  # type: ignore[method-assign]
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            code = main(["iterate", "--env", "PointGoal-v0", "--teacher", "return", "--out", str(TMP / "iter-c")])
    finally:
        IterativeCPL.run = real  # type: ignore[method-assign]
    if code == 130:
        raise ValueError(err.getvalue())
    return code


def _zoo_run(name: str) -> Path:
    import shutil

    run = TMP / name / "logs" / "cpl" / "PointGoal-v0_1"
    (run / "PointGoal-v0").mkdir(parents=True)
    shutil.copyfile(model_file("CPL"), run / "PointGoal-v0.zip")
    np.savez(run / "evaluations.npz", timesteps=[5], results=[[1.0]], ep_lengths=[[1]])
    return run


def _push(run: Path, *extra: str) -> Any:
    from sb3_cpl.cli import main

    err = io.StringIO()
    logs = str(run.parents[1])
    with contextlib.redirect_stderr(err):
        code = main(["push", "--algo", "cpl", "--env", "PointGoal-v0", "-f", logs, "--no-upload", *extra])
    if code == 2:
        raise ValueError(err.getvalue())
    return code


for _j, (_opt, _value) in enumerate(
    [
        ("--organization", "me/you"),
        ("--organization", ""),
        ("--organization", "me; rm -rf ~"),
        ("--organization", "me\nlibrary_name: x"),
        ("--organization", "-me"),
        ("--organization", "me`id`"),
        ("--repo-name", "a--b"),
        ("--repo-name", "x" * 97),
        ("--repo-name", "name."),
        ("--repo-name", "it's"),
        ("--repo-name", "../up"),
        ("--repo-name", "a b"),
    ]
):
    _hub_run = _zoo_run(f"hub-{_j}")
    _extra = [f"{_opt}={_value}", *(["-orga", "me"] if _opt == "--repo-name" else [])]
    case(
        "hub", f"push {_opt} {_value[:20]!r}", rf"{re.escape(_opt)} must be a Hub name", guard=(_hub_run / "PointGoal-v0.zip",)
    )(lambda run=_hub_run, extra=_extra: _push(run, "--local-dir", str(run.parents[3] / "out"), *extra))

_hub_foreign = _zoo_run("hub-foreign")
(TMP / "hub-foreign" / "out").mkdir()
(TMP / "hub-foreign" / "out" / "secrets.txt").write_text("token")
case(
    "hub",
    "push --local-dir holding other files",
    r"holds files the push does not write \(secrets\.txt\)",
    guard=(TMP / "hub-foreign" / "out" / "secrets.txt",),
)(lambda: _push(_hub_foreign, "-orga", "me", "--local-dir", str(TMP / "hub-foreign" / "out")))
_hub_same = _zoo_run("hub-same")
case("hub", "push --local-dir = the run folder", r"lies inside the run folder", guard=(_hub_same / "PointGoal-v0.zip",))(
    lambda: _push(_hub_same, "-orga", "me", "--local-dir", str(_hub_same))
)
_hub_text = _zoo_run("hub-text")
(_hub_text / "PointGoal-v0.zip").write_text("not a model")
case("hub", "push a text file as the model", r"PointGoal-v0\.zip: not an SB3 model")(
    lambda: _push(_hub_text, "-orga", "me", "--local-dir", str(TMP / "hub-text" / "out"))
)


# ---------------------------------------------------------------------- the run
def _digest(path: Path) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


def _siblings(path: Path) -> set[str]:
    return {p.name for p in path.parent.iterdir() if p.name.startswith(path.name)}


def run(verbose: bool) -> dict[str, int]:
    counts = {"tried": 0, "clear": 0, "silent": 0, "unhelpful": 0, "lost": 0}
    th.set_num_threads(1)
    for c in CASES:
        counts["tried"] += 1
        guarded = {p: (_digest(p), _siblings(p)) for p in c.guard}
        with contextlib.suppress(FileNotFoundError):
            MARKER.rmdir()
        outcome, message = "silent", "accepted"
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                c.fn()
            if c.warns:
                texts = [str(w.message) for w in caught]
                if any(re.search(c.pattern, t, re.IGNORECASE | re.DOTALL) for t in texts):
                    outcome, message = "clear", texts[-1]
        except CLEAR_KINDS as e:
            if re.search(c.pattern, str(e), re.IGNORECASE | re.DOTALL):
                outcome, message = "clear", f"{type(e).__name__}: {e}"
            else:
                outcome, message = "unhelpful", f"{type(e).__name__}: {e}"
        except BaseException as e:  # noqa: BLE001  (what the red team counts)
            if isinstance(e, KeyboardInterrupt):
                raise
            outcome, message = "unhelpful", f"{type(e).__name__}: {e}"
            if verbose:
                traceback.print_exc()
        if MARKER.exists():
            outcome, message = "silent", "code from the file ran"
        for p, (digest, siblings) in guarded.items():
            if _digest(p) != digest or _siblings(p) != siblings:
                counts["lost"] += 1
                print(f"  LOST   [{c.group}] {c.name}: {p} changed")
        counts[outcome] += 1
        if outcome != "clear":
            print(f"  {outcome.upper():9} [{c.group}] {c.name}: {message[:300]}")
        elif verbose:
            print(f"  clear     [{c.group}] {c.name}: {message[:160]}")
    return counts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-v", "--verbose", action="store_true", help="print every case's message")
    args = parser.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    counts = run(args.verbose)
    print(
        f"tried {counts['tried']}, clear {counts['clear']}, silent {counts['silent']}, "
        f"unhelpful {counts['unhelpful']}, lost {counts['lost']}"
    )
    return 0 if counts["silent"] == counts["unhelpful"] == counts["lost"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
