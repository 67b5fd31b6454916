"""The labeling server: a FastAPI app (served by uvicorn) with the page and a JSON API.

``GET /api/next`` leases the next pair to the labeler: ``200 {"query_id", "left": {...}, "right": {...},
"progress", "upcoming"}`` or ``204`` when nothing is left. ``POST /api/label {"query_id", "choice", "response_ms"?,
"next"?}`` records a label (committed before the answer returns; with ``"next": true`` the answer carries the next
pair as ``"next"``, null when nothing is left); ``POST /api/undo`` deletes the labeler's last label and serves its
pair again; ``GET /api/progress`` counts. Bad JSON, unknown ids and bad choices get 4xx with a ``detail``.
The page holds the pair after the one on screen ready (leased, its clips loaded) so that a key shows it at once:
``GET /api/next?exclude=ID,ID`` and a label's ``"exclude": [ID, ...]`` lease a pair other than those the page holds
already, and a label's ``"shown": ID`` restarts the lease of the pair the page shows from then on (it was leased
while the one before was on screen).
With ``feedback="rating"`` (``sb3-cpl label serve --feedback rating``) the page shows one clip and asks for a score
1-5: ``GET /api/rate/next`` leases the next segment to rate (``{"item_id", "clip", "progress"}`` or 204),
``POST /api/rate {"item_id", "score": 1-5 | null, "response_ms"?, "next"?}`` records it, ``POST /api/rate/undo``.
A query whose clips cannot be made (its data file is gone or shorter than its indices, or its segment fails to
render) is logged, set aside for the server's life (``progress["unservable"]``) and the next query is served.

The labeler's name comes from ``?labeler=NAME`` (then a cookie), the JSON body's ``labeler``, or the
``X-Labeler`` header; ``anonymous`` otherwise. With a token every request needs ``Authorization: Bearer T``,
the cookie set by one visit to ``/?token=T``, or ``?token=T`` itself; anything else gets 401. When the store has
accounts (:meth:`LabelStore.add_account`), every request needs a token too, and one carrying an account's token is
that labeler's (any name it gives is ignored); the server's own token, if any, still lets a request name itself.

Other web pages the labeler has open cannot act for them: a ``POST`` must send ``Content-Type: application/json``
(which a cross-site page cannot send without the browser asking first, 415 otherwise), and a ``POST`` or a
``GET /api/next`` (it leases a pair) that a browser marks as coming from another origin (``Sec-Fetch-Site``,
``Origin``) gets 403. On a loopback bind, a request whose ``Host`` is not this machine's (DNS rebinding) gets 421.

The admin page (``GET /admin``; JSON under ``/api/admin/``: ``summary``, ``POST release {"query_id"}``,
``export/dataset?data=ID&combine=mean`` (``&feedback=rating``: the ratings'), ``export/raw``; ``release {"item_id"}``
for a segment to rate) is on when the app has an ``admin_token``: every admin
request needs it (``Authorization: Bearer T``, the cookie set by one visit to ``/admin?admin_token=T``, or
``?admin_token=T``), 401 otherwise (a labeler's token is not one; 404 when the app has no admin token); its writes are
checked for their origin and JSON body like the labelers'. What it shows: :mod:`sb3_cpl.label.admin`.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import ipaddress
import json
import logging
import os
import signal
import socket
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import TimeoutError as FutureTimeout
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import quote, unquote, urlsplit

import numpy as np
from fastapi import FastAPI, Request
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.concurrency import run_in_threadpool

from sb3_cpl.label.render import ClipRenderer
from sb3_cpl.label.store import CHOICES, SCORES, LabelConflict, LabelStore, sqlite_file

STATIC_DIR = Path(__file__).parent / "static"
TOKEN_COOKIE = "sb3cpl_token"
LABELER_COOKIE = "sb3cpl_labeler"
TOKEN_ENV = "SB3_CPL_LABEL_TOKEN"  # where the command line reads the token from without --token / --token-file
ADMIN_TOKEN_ENV = "SB3_CPL_LABEL_ADMIN_TOKEN"  # the admin page's token, without --admin-token-file
ADMIN_COOKIE = "sb3cpl_admin"
QUERY_STRATEGIES = ("random", "disagreement")
FEEDBACK_KINDS = ("comparison", "rating")  # what the page asks: which of two clips is better, or a 1-5 score of one
MAX_BODY_BYTES = 64 * 1024  # a label's JSON is ~100 bytes
LEASING_PATHS = frozenset({"/api/next", "/api/rate/next"})  # GETs that change the store: checked for their origin like a POST
logger = logging.getLogger("sb3_cpl.label")


def _is_admin_path(path: str) -> bool:
    """Whether a request path is the admin page's (its token, not a labeler's, lets it through)."""
    return path == "/admin" or path.startswith(("/admin/", "/api/admin/"))


def is_loopback(host: str) -> bool:
    """Whether a bind address only accepts connections from this machine."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_bind(host: str, token: str | None, accounts: bool = False) -> None:
    """Refuse to bind a non-loopback address without a token.

    :param host: the bind address
    :param token: the server's token
    :param accounts: whether the store has labelers' accounts (each with a token)
    :raises ValueError: naming the host
    """
    if not is_loopback(host) and not token and not accounts:
        raise ValueError(
            f"binding {host} exposes the labels to the network: give a token (--token-file FILE or ${TOKEN_ENV}; "
            "or add accounts: sb3-cpl label users add NAME; or bind 127.0.0.1)"
        )


#: the largest instructions file accepted (a page of text is a few kB)
MAX_INSTRUCTIONS_BYTES = 256 * 1024


def render_instructions(path: str | os.PathLike) -> str:
    """The HTML of a Markdown file of task instructions (CommonMark with tables, by markdown-it-py; raw HTML in the
    file is escaped, so nothing in it runs on the labelers' page).

    :param path: the ``.md`` file
    :raises ValueError: naming the file when it is missing, too large or not UTF-8 text
    """
    from markdown_it import MarkdownIt

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"--instructions {p}: no such file")
    size = p.stat().st_size
    if size > MAX_INSTRUCTIONS_BYTES:
        raise ValueError(f"--instructions {p}: {size} bytes; at most {MAX_INSTRUCTIONS_BYTES} are accepted")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"--instructions {p}: not UTF-8 text ({e})") from None
    return MarkdownIt("commonmark", {"html": False}).enable("table").render(text)


@dataclass
class _DataInfo:
    path: str
    data_id: str
    n_segments: int
    segment_length: int
    env_id: str
    starts: list[int] | None
    has_sim_state: bool
    lengths: list[int] = field(default_factory=list)


def _pairs_from(path: str | os.PathLike) -> np.ndarray:
    """(M, 2) pairs from an ``.npy`` array, an ``.npz`` holding ``pairs``, or a dataset's pairs."""
    p = Path(path)
    if p.suffix == ".npy":
        pairs = np.load(p, allow_pickle=False)
    else:
        with np.load(p, allow_pickle=False) as z:
            if "pairs" not in z.files:
                raise ValueError(f"{p}: no 'pairs' array (found: {', '.join(z.files)})")
            pairs = z["pairs"]
    pairs = np.asarray(pairs)
    if pairs.ndim != 2 or pairs.shape[1] != 2 or not np.issubdtype(pairs.dtype, np.integer):
        raise ValueError(f"{p}: pairs must be an (M, 2) integer array, found shape {pairs.shape} dtype {pairs.dtype}")
    return pairs.astype(np.int64)


def loopback_hosts(host: str) -> frozenset[str] | None:
    """The ``Host`` names a server bound to ``host`` answers to (None: any, for a non-loopback bind).

    :param host: the bind address
    """
    if not is_loopback(host):
        return None
    return frozenset({"localhost", "127.0.0.1", "::1", host.strip("[]").lower()})


def random_pairs(n_segments: int, n_pairs: int, seed: int = 0, exclude: Iterable[tuple[int, int]] = ()) -> np.ndarray:
    """``n_pairs`` distinct pairs of different segments, in random order (all pairs when there are fewer).

    :param n_segments: N
    :param n_pairs: how many pairs
    :param seed: seed of the draw
    :param exclude: pairs not to draw (in either order), e.g. those an earlier batch asked already
    :raises ValueError: when every pair is excluded
    """
    if int(n_pairs) < 1:
        raise ValueError(f"the number of pairs must be >= 1, got {n_pairs}")
    if n_segments < 2:
        raise ValueError(f"at least 2 segments are needed to make pairs, got {n_segments}")
    rng = np.random.default_rng(seed)
    taken = {(min(int(a), int(b)), max(int(a), int(b))) for a, b in exclude}
    taken = {(a, b) for a, b in taken if 0 <= a < b < n_segments}
    total = n_segments * (n_segments - 1) // 2 - len(taken)
    if total < 1:
        raise ValueError(f"every one of the {len(taken)} pairs of {n_segments} segments is asked already")
    n_pairs = min(int(n_pairs), total)
    if total <= 4 * n_pairs:
        i, j = np.triu_indices(n_segments, k=1)
        if taken:
            keep = np.array([(int(a), int(b)) not in taken for a, b in zip(i, j)], dtype=bool)
            i, j = i[keep], j[keep]
        pick = rng.permutation(total)[:n_pairs]
        pairs = np.stack([i[pick], j[pick]], axis=1)
    else:
        seen: set[tuple[int, int]] = set()
        while len(seen) < n_pairs:
            a, b = rng.integers(0, n_segments, size=2)
            if a != b and (int(min(a, b)), int(max(a, b))) not in taken:
                seen.add((int(min(a, b)), int(max(a, b))))
        pairs = np.array(sorted(seen), dtype=np.int64)[rng.permutation(n_pairs)]
    flip = rng.random(len(pairs)) < 0.5  # which segment is shown on the left is random too
    pairs[flip] = pairs[flip][:, ::-1]
    return pairs.astype(np.int64)


def _label_fields(body: dict[str, Any]) -> tuple[int, Any, Any] | str:
    """A label's ``query_id``, ``choice`` and ``response_ms`` from a request body, or what is wrong with them."""
    qid, choice, rms = body.get("query_id"), body.get("choice"), body.get("response_ms")
    if isinstance(qid, bool) or not isinstance(qid, int):
        return f"'query_id' must be an integer, found {qid!r}"
    if choice not in CHOICES:
        return f"'choice' must be one of {', '.join(CHOICES)}, found {choice!r}"
    if rms is not None:
        try:
            finite = not isinstance(rms, bool) and isinstance(rms, (int, float)) and np.isfinite(float(rms))
        except OverflowError:  # an integer beyond a float's range
            finite = False
        if not finite:  # a negative time: the store refuses it (422 below)
            return f"'response_ms' must be a number of milliseconds, found {rms!r}"[:300]
    return qid, choice, rms


#: the most ids a request may name in ``exclude`` (the page sends one or two: the pairs it holds already)
MAX_EXCLUDE = 32


def _ids(value: Any, name: str) -> tuple[int, ...] | str:
    """A list of item ids from a request (``exclude``: a JSON list, or ``ID,ID`` in a URL), or what is wrong with it."""
    if value is None or value == "":
        return ()
    if isinstance(value, str):
        parts = value.split(",")
        if not all(p.strip().isdigit() for p in parts):
            return f"'{name}' must be ids separated by commas, found {value!r}"[:300]
        value = [int(p) for p in parts]
    if not isinstance(value, list) or not all(isinstance(i, int) and not isinstance(i, bool) for i in value):
        return f"'{name}' must be a list of integer ids, found {value!r}"[:300]
    if len(value) > MAX_EXCLUDE:
        return f"'{name}' names {len(value)} ids, at most {MAX_EXCLUDE} are accepted"
    return tuple(int(i) for i in value)


def _rating_fields(body: dict[str, Any]) -> tuple[int, Any, Any] | str:
    """A rating's ``item_id``, ``score`` and ``response_ms`` from a request body, or what is wrong with them."""
    item, score, rms = body.get("item_id"), body.get("score"), body.get("response_ms")
    if isinstance(item, bool) or not isinstance(item, int):
        return f"'item_id' must be an integer, found {item!r}"[:300]
    if score is not None and (isinstance(score, bool) or score not in SCORES):
        return f"'score' must be 1, 2, 3, 4 or 5 (null: a skip), found {score!r}"[:300]
    if rms is not None and (isinstance(rms, bool) or not isinstance(rms, (int, float))):
        return f"'response_ms' must be a number of milliseconds, found {rms!r}"[:300]
    return item, score, rms


@dataclass(frozen=True)
class _Answers:
    """How the server takes one kind of answer (labels of pairs, ratings of clips)."""

    fields: Callable[[dict[str, Any]], tuple[int, Any, Any] | str]  # the body's (item, value, response_ms) or an error
    record: Callable[..., int]  # the store's: (item, value, labeler, response_ms, renew=) -> the answer's id
    next_payload: Callable[..., dict[str, Any] | None]  # (labeler, exclude=) -> the labeler's next thing to answer
    keys: tuple[str, str, str]  # the reply's names of the answer's id, its item's id and its value
    noun: str  # an item in a message
    served: str  # what is served next, in a message
    notify: bool  # tell the refitter of a new answer


class LabelApp:
    """The server's state: the store, the data files, the clip renderer, and the FastAPI ``app``.

    :param store: a :class:`LabelStore` or its path / URL
    :param data: data files to serve; with no queries in the store for a file, random pairs of its segments (or
        ``pairs_from``) are added
    :param token: required from every request when given
    :param batch: serve (and add queries to) this batch only (None: any batch; new queries get the empty name)
    :param n_pairs: random pairs added per data file (default: as many as segments, at most 1000)
    :param pairs_from: an ``.npy``/``.npz`` of (M, 2) pairs (or a dataset with pairs) to add instead of random ones
    :param seed: seed of the random pairs
    :param query: ``random`` (the stored order, random pairs) or ``disagreement`` (an ensemble's disagreement first)
    :param refit_every: with ``disagreement``, refit the ensemble after this many new labels
    :param ahead: pairs rendered ahead of the labeler
    :param clip_size: pixel size of replayed clips
    :param fps: frames per second of the clips
    :param frame_step: replayed clips show every this many steps
    :param cache_dir: where clips are cached (default: ``<store>.clips`` beside an SQLite store, else a temp dir)
    :param renderer: a running :class:`ClipRenderer` to share (it is not closed with the app; ``clip_size``, ``fps``
        and ``cache_dir`` are then its own)
    :param allowed_hosts: the ``Host`` names requests may carry (None: any; :func:`serve` passes
        :func:`loopback_hosts` of its bind address)
    :param instructions: a Markdown file of task instructions shown above the clips (CommonMark; raw HTML in it is
        shown as text, never run), or None
    :param admin_token: turns on the admin page (``/admin``) and is required from every admin request (None: off)
    :param feedback: ``comparison`` (two clips, which is better) or ``rating`` (one clip, a score 1-5: the page's
        keys 1-5, ``GET /api/rate/next``, ``POST /api/rate {"item_id", "score": 1-5 | null (a skip)}``,
        ``POST /api/rate/undo``; data files with no rating items get one per segment, shuffled, at most ``n_pairs``)
    """

    def __init__(
        self,
        store: LabelStore | str | os.PathLike,
        data: Sequence[str | os.PathLike] = (),
        token: str | None = None,
        batch: str | None = None,
        n_pairs: int | None = None,
        pairs_from: str | os.PathLike | None = None,
        seed: int = 0,
        query: str = "random",
        refit_every: int = 20,
        ahead: int = 3,
        clip_size: int = 128,
        fps: int = 15,
        frame_step: int = 2,
        cache_dir: str | os.PathLike | None = None,
        renderer: ClipRenderer | None = None,
        allowed_hosts: Iterable[str] | None = None,
        instructions: str | os.PathLike | None = None,
        admin_token: str | None = None,
        feedback: str = "comparison",
    ) -> None:
        if feedback not in FEEDBACK_KINDS:
            raise ValueError(f"feedback must be one of {', '.join(FEEDBACK_KINDS)}, got {feedback!r}")
        if feedback == "rating" and (query != "random" or pairs_from is not None):
            raise ValueError("--feedback rating rates single segments: --query disagreement and --pairs-from are for pairs")
        self.feedback = feedback
        if admin_token is not None and not admin_token.strip():
            raise ValueError("the admin token is empty")
        self.admin_token = admin_token or None
        self.instructions_html = "" if instructions is None else render_instructions(instructions)
        if query not in QUERY_STRATEGIES:
            raise ValueError(f"query must be one of {', '.join(QUERY_STRATEGIES)}, got {query!r}")
        if isinstance(ahead, bool) or int(ahead) != ahead or ahead < 0:
            raise ValueError(f"ahead must be a whole number >= 0, got {ahead!r}")
        self.allowed_hosts = None if allowed_hosts is None else frozenset(h.lower() for h in allowed_hosts)
        self.own_store = not isinstance(store, LabelStore)
        self.store = store if isinstance(store, LabelStore) else LabelStore(store)
        self.token = token or None
        self.batch = batch
        self.ahead = int(ahead)
        self._data: dict[str, _DataInfo] = {}
        self._by_id: dict[str, _DataInfo] = {}
        self._lock = threading.Lock()
        self.unservable: dict[int, str] = {}  # query id -> why its clips cannot be made (set aside, logged)
        self._accounts_checked = (-1e9, False)  # (when, whether the store had accounts then)
        self.unservable_items: dict[int, str] = {}  # rating item id -> why its clip cannot be made
        for path in data:
            info = self._info(str(Path(path).resolve()))  # checks that the file is not regenerated under its queries
            if feedback == "rating":
                if not any(i["data_path"] == info.path for i in self.store.rating_items(batch)):
                    n = n_pairs if n_pairs is not None else min(1000, info.n_segments)
                    order = np.random.default_rng(seed).permutation(info.n_segments)[:n]
                    self.store.add_rating_items(info.path, order, batch=batch, if_new=True)
                continue
            if not any(q["data_path"] == info.path for q in self.store.queries(batch)):
                if pairs_from is not None:
                    pairs = _pairs_from(pairs_from)
                else:
                    n = n_pairs if n_pairs is not None else min(1000, info.n_segments)
                    # a new batch on a file asks pairs that no earlier batch asked
                    asked = [(q["first"], q["second"]) for q in self.store.queries() if q["data_path"] == info.path]
                    pairs = random_pairs(info.n_segments, n, seed, exclude=asked)
                if pairs.size and (pairs.min() < 0 or pairs.max() >= info.n_segments):
                    raise ValueError(f"pairs index segments outside [0, {info.n_segments - 1}] of {info.path}")
                # checked again where they are inserted: another server may have added them since
                self.store.add_queries(info.path, pairs, batch=batch, if_new=True)
        self.own_renderer = renderer is None
        if renderer is None:
            if cache_dir is None:
                db_file = sqlite_file(self.store.url)
                if db_file is not None:
                    cache_dir = f"{db_file}.clips"
                else:
                    cache_dir = Path(tempfile.gettempdir()) / "sb3_cpl_label_clips"
            renderer = ClipRenderer(cache_dir, size=clip_size, fps=fps, frame_step=frame_step)
        self.renderer = renderer
        self.refitter = None
        if query == "disagreement":
            from sb3_cpl.label.active import DisagreementRefitter

            self.refitter = DisagreementRefitter(self.store, batch=batch, refit_every=refit_every, seed=seed)
            self.refitter.start()
        with contextlib.suppress(Exception):  # warm the render worker with the first pairs
            self._prefetch("anonymous")
        self.app = self._build_app()

    # ------------------------------------------------------------------ data files
    def _info(self, path: str) -> _DataInfo:
        with self._lock:
            if path in self._data:
                return self._data[path]
        from sb3_cpl.data.dataset import PreferenceDataset

        # every file the store's queries name, not only those given as data: one regenerated under its queries
        # would show other segments than the ones asked (its queries are then set aside, see next_payload)
        self.store.check_data(path)
        data = PreferenceDataset.load(path)
        starts = data.metadata.get("segments", {}).get("start") if isinstance(data.metadata.get("segments"), dict) else None
        lengths = [data.segment_length] * len(data) if data.mask is None else [int(x) for x in data.mask.sum(axis=1).tolist()]
        info = _DataInfo(
            path=path,
            data_id=hashlib.sha1(path.encode()).hexdigest()[:12],
            n_segments=len(data),
            segment_length=data.segment_length,
            env_id=str(data.metadata.get("env_id", "unknown env")),
            starts=[int(s) for s in starts] if isinstance(starts, list) and len(starts) == len(data) else None,
            has_sim_state=data.sim_state is not None,
            lengths=lengths,
        )
        with self._lock:
            self._data[path] = info
            self._by_id[info.data_id] = info
        return info

    def _side(self, info: _DataInfo, index: int) -> dict[str, Any]:
        length = info.lengths[index]
        start = info.starts[index] if info.starts is not None else None
        steps = f"steps {start}\u2013{start + length}" if start is not None else f"{length} steps"
        kind = self.renderer.get(info.path, index).kind  # rendered ahead: normally cached already
        return {
            "segment": index,
            "data": Path(info.path).name,
            "env_id": info.env_id,
            "start": start,
            "length": length,
            "steps": steps,
            "clip": f"/clips/{info.data_id}/{index}",
            "kind": kind,
            "fps": self.renderer.fps,  # the page's frame step
        }

    def _prefetch(self, labeler: str, peeked: list[dict[str, Any]] | None = None) -> None:
        """Render the labeler's next pairs (``peeked``: those :meth:`LabelStore.peek_queries` returned already)."""
        if self.feedback == "rating":
            exclude = tuple(self.unservable_items)
            for item in self.store.peek_rating_items(labeler, self.ahead, batch=self.batch, exclude=exclude):
                with contextlib.suppress(Exception):
                    self.renderer.prefetch(item["data_path"], item["segment"])
            return
        if peeked is None:
            peeked = self.store.peek_queries(labeler, self.ahead, batch=self.batch, exclude=tuple(self.unservable))
        for q in peeked:
            with contextlib.suppress(Exception):
                for index in (q["first"], q["second"]):
                    self.renderer.prefetch(q["data_path"], index)

    def _sides(self, q: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
        """Both sides of a query, their clips rendered (or cached).

        :raises KeyError: an index outside the data file; what loading the file or rendering a clip raises
        """
        info = self._info(q["data_path"])
        for index in (q["first"], q["second"]):
            if not 0 <= index < info.n_segments:
                raise KeyError(f"query {q['query_id']}: segment {index} outside [0, {info.n_segments - 1}] of {info.path}")
            self.renderer.prefetch(info.path, index)
        return self._side(info, q["first"]), self._side(info, q["second"])

    def payload(self, q: dict[str, Any], labeler: str) -> dict[str, Any]:
        """The JSON of a leased query: both sides (clip URLs, env id, step range) and the progress."""
        left, right = self._sides(q)
        return self._payload(q, labeler, left, right)

    def _payload(
        self,
        q: dict[str, Any],
        labeler: str,
        left: dict[str, Any],
        right: dict[str, Any],
        peeked: list[dict[str, Any]] | None = None,
    ) -> dict[str, Any]:
        upcoming = []  # clips of the pairs after this one: the page fetches them into the browser's cache
        if peeked is None:
            peeked = self.store.peek_queries(labeler, self.ahead + 1, batch=self.batch, exclude=tuple(self.unservable))
        for nq in peeked:
            if nq["query_id"] != q["query_id"] and nq["data_path"] in self._data:
                data_id = self._data[nq["data_path"]].data_id
                upcoming += [f"/clips/{data_id}/{nq['first']}", f"/clips/{data_id}/{nq['second']}"]
        return {
            "query_id": q["query_id"],
            "labeler": labeler,  # as the server resolved it (the URL's name, else the cookie's): the page shows it
            "left": left,
            "right": right,
            "progress": self.progress(labeler),
            "upcoming": upcoming[: 2 * self.ahead],
        }

    def next_payload(self, labeler: str, exclude: Iterable[int] = ()) -> dict[str, Any] | None:
        """Lease the labeler's next query and return its JSON (None when nothing is left); render further ahead.

        A query whose clips cannot be made is released, set aside in :attr:`unservable` (logged with the reason) and
        the next one is served; a render that timed out or a render worker that died is an error of this call only.

        :param exclude: queries not to serve (the page holds them already: the one on screen, the one after it)
        """
        store = self.store
        why = "query %d set aside, its clips cannot be made: %s"
        held = tuple(exclude)
        served = self._lease_servable(
            labeler, store.next_query, store.release, "query_id", self.unservable, self._sides, why, held
        )
        if served is None:
            return None
        q, (left, right) = served
        # one look ahead for both the page's list of clips to fetch and the clips to render next
        peeked = store.peek_queries(labeler, self.ahead + 1, batch=self.batch, exclude=(*self.unservable, *held))
        body = self._payload(q, labeler, left, right, peeked)
        self._prefetch(labeler, [nq for nq in peeked if nq["query_id"] != q["query_id"]][: self.ahead])
        return body

    def _lease_servable(
        self,
        labeler: str,
        lease: Callable[..., dict[str, Any] | None],
        release: Callable[[str, int], None],
        key: str,
        aside: dict[int, str],
        render: Callable[[dict[str, Any]], Any],
        set_aside: str,
        exclude: tuple[int, ...] = (),
    ) -> tuple[dict[str, Any], Any] | None:
        """Lease the labeler's next item (``lease``: the store's, ``key`` its id) whose clips ``render`` makes; None
        when nothing is left. An item whose clips cannot be made is released, set aside in ``aside`` (logged with the
        reason: ``set_aside`` % (its id, the reason)) and the next one leased; a render that timed out or a dead render
        worker is an error of this call only.

        :return: the item and what ``render`` made of it
        """
        while True:
            item = lease(labeler, batch=self.batch, exclude=(*aside, *exclude))
            if item is None:
                return None
            try:
                return item, render(item)
            except (FutureTimeout, BrokenProcessPool):
                release(labeler, item[key])
                raise
            except Exception as e:
                reason = f"{type(e).__name__}: {e}"
                aside[item[key]] = reason
                release(labeler, item[key])
                logger.warning(set_aside, item[key], reason)

    def next_rating_payload(self, labeler: str, exclude: Iterable[int] = ()) -> dict[str, Any] | None:
        """Lease the labeler's next segment to rate and return its JSON (None when nothing is left), as
        :meth:`next_payload` does for pairs: ``{"item_id", "labeler", "clip", "progress", "upcoming"}``."""
        store, aside = self.store, self.unservable_items
        why = "rating item %d set aside, its clip cannot be made: %s"
        lease, release = store.next_rating_item, store.release_rating_item
        served = self._lease_servable(labeler, lease, release, "item_id", aside, self._clip, why, tuple(exclude))
        if served is None:
            return None
        item, clip = served
        upcoming = []
        for nxt in self.store.peek_rating_items(labeler, self.ahead + 1, batch=self.batch, exclude=tuple(aside)):
            if nxt["item_id"] != item["item_id"] and nxt["data_path"] in self._data:
                upcoming.append(f"/clips/{self._data[nxt['data_path']].data_id}/{nxt['segment']}")
        body = {
            "item_id": item["item_id"],
            "labeler": labeler,
            "clip": clip,
            "progress": self.progress(labeler),
            "upcoming": upcoming[: self.ahead],
        }
        self._prefetch(labeler)
        return body

    def _clip(self, item: dict[str, Any]) -> dict[str, Any]:
        """The clip of a rating item, rendered (or cached).

        :raises KeyError: a segment outside the data file; what loading the file or rendering the clip raises
        """
        info = self._info(item["data_path"])
        if not 0 <= item["segment"] < info.n_segments:
            raise KeyError(f"segment {item['segment']} outside [0, {info.n_segments - 1}] of {info.path}")
        self.renderer.prefetch(info.path, item["segment"])
        return self._side(info, item["segment"])

    def _has_accounts(self) -> bool:
        """Whether the store has accounts, asked at most once a second (a tokenless page asks on every request)."""
        now = time.monotonic()
        if now - self._accounts_checked[0] > 1.0:
            self._accounts_checked = (now, self.store.has_accounts())
        return self._accounts_checked[1]

    def progress(self, labeler: str | None = None) -> dict[str, Any]:
        """The counts the page shows: of pairs, or of segments to rate with ``feedback="rating"``."""
        if self.feedback == "rating":
            out: dict[str, Any] = dict(self.store.rating_progress(batch=self.batch, labeler=labeler))
            aside = len(self.unservable_items)
        else:
            out = dict(self.store.progress(batch=self.batch, labeler=labeler, detail=True))
            aside = len(self.unservable)
        out["target"] = out["total"] - aside  # pairs (items) set aside cannot be labelled here
        out["overlap"] = self.store.overlap
        out["unservable"] = aside
        if self.feedback == "rating":
            out["feedback"] = "rating"
        return out

    # ------------------------------------------------------------------ the app
    def _build_app(self) -> Any:
        app = FastAPI(title="sb3_cpl labeling", docs_url=None, redoc_url=None, openapi_url=None)
        token = self.token

        def _error(status: int, detail: str) -> JSONResponse:
            return JSONResponse({"detail": detail}, status_code=status)

        allowed_hosts = self.allowed_hosts
        admin_token = self.admin_token

        def _cross_site(request: Request) -> JSONResponse | None:
            """403 for a write (or a lease) another page sent, 415 for a write whose body is not JSON."""
            posting = request.method not in ("GET", "HEAD", "OPTIONS")
            if posting or request.url.path in LEASING_PATHS:
                site = request.headers.get("sec-fetch-site")
                origin = request.headers.get("origin")
                # the host only: behind a TLS proxy the browser's origin is https, the request uvicorn sees http
                foreign = origin is not None and urlsplit(origin).netloc.lower() != request.headers.get("host", "").lower()
                if (site is not None and site not in ("same-origin", "none")) or foreign:
                    what = "change the labels" if posting else "lease pairs"
                    return _error(403, f"a request from another page ({origin or site}) cannot {what}")
            if posting:
                media = request.headers.get("content-type", "").split(";")[0].strip().lower()
                if media != "application/json":
                    return _error(415, f"send the body as JSON (Content-Type: application/json), not {media or 'none'!r}")
            return None

        async def _admin_gate(request: Request, call_next: Any) -> Any:
            """The admin paths: the admin token only (a labeler's token or account is not one)."""
            if admin_token is None:
                off = f"the admin page is off: start the server with --admin-token-file FILE or ${ADMIN_TOKEN_ENV}"
                return _error(404, off)
            header, from_query = request.headers.get("authorization", ""), False
            if header.lower().startswith("bearer "):
                given: str | None = header[7:].strip()
            elif "admin_token" in request.query_params:
                given, from_query = request.query_params["admin_token"], True
            else:
                given = request.cookies.get(ADMIN_COOKIE)
            if given is None or not hmac.compare_digest(given.encode(), admin_token.encode()):
                how = "send 'Authorization: Bearer <admin token>' or open /admin?admin_token=..."
                return _error(401, f"missing or wrong admin token: {how}")
            refused = _cross_site(request)
            if refused is not None:
                return refused
            response = await call_next(request)
            if from_query:
                response.set_cookie(ADMIN_COOKIE, given, httponly=True, samesite="strict")
            return response

        @app.middleware("http")
        async def _auth(request: Request, call_next: Any) -> Any:
            if allowed_hosts is not None:
                host = request.headers.get("host", "")
                host_name = host.rsplit("]", 1)[0].lstrip("[") if host.startswith("[") else host.rsplit(":", 1)[0]
                if host_name.lower() not in allowed_hosts:
                    return _error(421, f"this server answers to {', '.join(sorted(allowed_hosts))}, not Host {host!r}")
            if _is_admin_path(request.url.path):
                return await _admin_gate(request, call_next)
            set_cookie, given = False, None
            header = request.headers.get("authorization", "")
            if header.lower().startswith("bearer "):
                given = header[7:].strip()
            elif "token" in request.query_params:
                given, set_cookie = request.query_params["token"], True
            else:
                given = request.cookies.get(TOKEN_COOKIE)
            # a labeler's own token names them; the server's token (scripts, or a team sharing one) lets the
            # request name itself
            account = await run_in_threadpool(self.store.account_for, given) if given else None
            request.state.account = account
            shared = token is not None and given is not None and hmac.compare_digest(given.encode(), token.encode())
            if account is None and not shared and (token is not None or await run_in_threadpool(self._has_accounts)):
                return _error(401, "missing or wrong token: send 'Authorization: Bearer <token>' or open /?token=<token>")
            refused = _cross_site(request)
            if refused is not None:
                return refused
            response = await call_next(request)
            if set_cookie and given is not None and (account is not None or shared):
                response.set_cookie(TOKEN_COOKIE, given, httponly=True, samesite="strict")
            name = request.query_params.get("labeler") if account is None else None
            if name:  # percent-encoded: a cookie (an HTTP header) holds Latin-1 only, a name may be any text
                response.set_cookie(LABELER_COOKIE, quote(name[:256], safe=""), samesite="strict", max_age=365 * 24 * 3600)
            return response

        def _labeler(request: Request, body: dict[str, Any] | None = None) -> str:
            account = getattr(request.state, "account", None)
            if account is not None:  # an account's token: never a name the request gives
                return str(account)
            cookie = request.cookies.get(LABELER_COOKIE)
            name = (
                request.query_params.get("labeler")
                or (body or {}).get("labeler")
                or request.headers.get("x-labeler")
                or (unquote(cookie) if cookie else None)
                or "anonymous"
            )
            return str(name)[:256]

        async def _json_body(request: Request) -> dict[str, Any] | JSONResponse:
            declared = request.headers.get("content-length", "")
            if declared.isdigit() and int(declared) > MAX_BODY_BYTES:  # before reading it into memory
                return _error(413, f"the request body has {int(declared)} bytes, at most {MAX_BODY_BYTES} are accepted")
            chunks, size = [], 0
            async for chunk in request.stream():  # counted as it arrives: a chunked body declares no length
                size += len(chunk)
                if size > MAX_BODY_BYTES:
                    return _error(
                        413, f"the request body has more than {MAX_BODY_BYTES} bytes; at most {MAX_BODY_BYTES} are accepted"
                    )
                chunks.append(chunk)
            raw = b"".join(chunks)
            if not raw:
                return {}
            try:
                body = json.loads(raw)
            except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
                return _error(400, f"the request body is not valid JSON: {type(e).__name__}: {e}")
            if not isinstance(body, dict):
                return _error(400, f"expected a JSON object, found {type(body).__name__}")
            if "labeler" in body and not isinstance(body["labeler"], str):
                return _error(422, f"'labeler' must be a string, found {body['labeler']!r}"[:300])
            return body

        @app.get("/api/instructions")
        def instructions() -> Any:
            return {"html": self.instructions_html}

        @app.get("/")
        def index() -> Any:
            page = "rate.html" if self.feedback == "rating" else "index.html"
            return FileResponse(STATIC_DIR / page, media_type="text/html", headers={"Cache-Control": "no-store"})

        app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

        def _serve_next(request: Request, next_payload: Any, what: str) -> Any:
            """The labeler's next thing to answer (``next_payload``: its JSON or None), 204 when nothing is left;
            ``?exclude=ID,ID``: not one of these (the page holds them already)."""
            exclude = _ids(request.query_params.get("exclude"), "exclude")
            if isinstance(exclude, str):
                return _error(422, exclude)
            try:
                body = next_payload(_labeler(request), exclude=exclude)
            except Exception as e:
                return _error(500, f"cannot serve the next {what}: {e}")
            return Response(status_code=204) if body is None else body

        async def _post_answer(request: Request, kind: _Answers) -> Any:
            """Record an answer (a label, a rating) and, when the body asks (``next``), serve the next thing to answer."""
            body = await _json_body(request)
            if isinstance(body, JSONResponse):
                return body
            fields = kind.fields(body)
            if isinstance(fields, str):
                return _error(422, fields)
            item, value, rms = fields
            exclude = _ids(body.get("exclude"), "exclude")
            if isinstance(exclude, str):
                return _error(422, exclude)
            shown = body.get("shown")
            if shown is not None and (isinstance(shown, bool) or not isinstance(shown, int)):
                return _error(422, f"'shown' must be an integer id, found {shown!r}"[:300])
            labeler = _labeler(request, body)
            ms = None if rms is None else float(rms)
            try:
                answer_id = await run_in_threadpool(kind.record, item, value, labeler, ms, renew=shown)
            except KeyError as e:
                return _error(404, str(e.args[0]) if e.args else f"no {kind.noun} with id {item}")
            except LabelConflict as e:
                return _error(409, str(e))
            except (ValueError, OverflowError) as e:
                return _error(422, str(e))
            if kind.notify and self.refitter is not None:
                self.refitter.notify()
            out: dict[str, Any] = {kind.keys[0]: answer_id, kind.keys[1]: item, kind.keys[2]: value, "labeler": labeler}
            if body.get("next"):  # the page asks for its next one in the same round trip
                try:
                    out["next"] = await run_in_threadpool(kind.next_payload, labeler, exclude=exclude)
                except Exception as e:
                    out["next_error"] = f"cannot serve the next {kind.served}: {e}"
            out["progress"] = out["next"]["progress"] if out.get("next") else await run_in_threadpool(self.progress, labeler)
            return out

        async def _undo(request: Request, undo_last: Any, answer: str) -> Any:
            """Delete the labeler's last answer (``undo_last``: the store's undo of that kind)."""
            body = await _json_body(request)
            if isinstance(body, JSONResponse):
                return body
            labeler = _labeler(request, body)
            undone = await run_in_threadpool(undo_last, labeler, self.batch)
            if undone is None:
                return _error(404, f"labeler {labeler!r} has no {answer} to undo")
            return {"undone": undone, "progress": await run_in_threadpool(self.progress, labeler)}

        def _add_label(qid: int, choice: Any, labeler: str, rms: float | None, renew: int | None = None) -> int:
            return self.store.add_label(qid, str(choice), labeler, rms, renew=renew)

        labels = _Answers(
            fields=_label_fields,
            record=_add_label,
            next_payload=self.next_payload,
            keys=("label_id", "query_id", "choice"),
            noun="query",
            served="query",
            notify=True,
        )

        @app.get("/api/next")
        def next_pair(request: Request) -> Any:
            return _serve_next(request, self.next_payload, "query")

        @app.post("/api/label")
        async def post_label(request: Request) -> Any:
            return await _post_answer(request, labels)

        @app.post("/api/undo")
        async def undo(request: Request) -> Any:
            return await _undo(request, self.store.undo_last, "label")

        @app.get("/api/progress")
        def progress(request: Request) -> Any:
            name = _labeler(request)
            return {**self.progress(name), "labeler": name}

        self._admin_routes(app, _error, _json_body)
        self._rating_routes(app, _error, _serve_next, _post_answer, _undo)

        @app.get("/clips/{data_id}/{index}")
        def clip(data_id: str, index: int) -> Any:
            info = self._by_id.get(data_id)
            if info is None:
                return _error(404, f"unknown data file id {data_id!r}")
            if not 0 <= index < info.n_segments:
                return _error(404, f"segment {index} outside [0, {info.n_segments - 1}] of {Path(info.path).name}")
            try:
                c = self.renderer.get(info.path, index)
            except Exception as e:
                return _error(500, f"rendering segment {index} of {Path(info.path).name} failed: {e}")
            return FileResponse(c.path, media_type=c.media_type, headers={"Cache-Control": "private, max-age=86400"})

        return app

    def _rating_routes(self, app: Any, _error: Any, _serve_next: Any, _post_answer: Any, _undo: Any) -> None:
        """The JSON of the rating page (one clip, a score 1-5)."""
        ratings = _Answers(
            fields=_rating_fields,
            record=self.store.add_rating,
            next_payload=self.next_rating_payload,
            keys=("rating_id", "item_id", "score"),
            noun="rating item",
            served="clip",
            notify=False,
        )

        @app.get("/api/rate/next")
        def next_item(request: Request) -> Any:
            if self.feedback != "rating":
                return _error(404, "this server asks for comparisons: start it with --feedback rating to rate clips")
            return _serve_next(request, self.next_rating_payload, "clip")

        @app.post("/api/rate")
        async def post_rating(request: Request) -> Any:
            return await _post_answer(request, ratings)

        @app.post("/api/rate/undo")
        async def undo_rating(request: Request) -> Any:
            return await _undo(request, self.store.undo_last_rating, "rating")

    def _admin_routes(self, app: Any, _error: Any, _json_body: Any) -> None:
        """The admin page and its JSON (the middleware lets only admin-token requests reach them)."""
        from sb3_cpl.label.admin import admin_summary

        def data_ids(ratings: bool = False) -> dict[str, str]:
            return {hashlib.sha1(p.encode()).hexdigest()[:12]: p for p in self.store.data_paths(ratings=ratings)}

        @app.get("/admin")
        def admin_page() -> Any:
            return FileResponse(STATIC_DIR / "admin.html", media_type="text/html", headers={"Cache-Control": "no-store"})

        app.mount("/admin/static", StaticFiles(directory=STATIC_DIR), name="admin-static")

        @app.get("/api/admin/summary")
        def summary(batch: str | None = None) -> Any:
            out = admin_summary(self.store, batch=self.batch if batch is None else batch)
            out["data"] = [{"id": i, "path": p, "name": Path(p).name} for i, p in data_ids().items()]
            out["ratings"]["data"] = [{"id": i, "path": p, "name": Path(p).name} for i, p in data_ids(True).items()]
            out["unservable"] = len(self.unservable)
            return out

        @app.post("/api/admin/release")
        async def release(request: Request) -> Any:
            body = await _json_body(request)
            if isinstance(body, JSONResponse):
                return body
            key = "item_id" if "item_id" in body else "query_id"  # a segment to rate, or a pair
            qid = body.get(key)
            if isinstance(qid, bool) or not isinstance(qid, int):
                return _error(422, f"'{key}' must be an integer, found {qid!r}"[:300])
            release = self.store.release_rating_lease if key == "item_id" else self.store.release_lease
            try:
                holder = await run_in_threadpool(release, qid)
            except KeyError as e:
                return _error(404, str(e.args[0]) if e.args else f"no {key} {qid}")
            return {key: qid, "released": holder}

        def attachment(content: bytes, name: str, media_type: str) -> Response:
            headers = {"Content-Disposition": f'attachment; filename="{name}"', "Cache-Control": "no-store"}
            return Response(content, media_type=media_type, headers=headers)

        @app.get("/api/admin/export/dataset")
        def export_dataset(
            data: str, combine: str = "mean", batch: str | None = None, feedback: str = "comparison", min_gap: float = 0.0
        ) -> Any:
            from sb3_cpl.label.export import COMBINE, NoLabelsError, labels_to_dataset, ratings_to_dataset

            if feedback not in FEEDBACK_KINDS:
                return _error(422, f"feedback must be one of {', '.join(FEEDBACK_KINDS)}, got {feedback!r}"[:300])
            ids = data_ids(ratings=feedback == "rating")
            if data not in ids:
                return _error(404, f"no data file with id {data!r} in the store (ids: {', '.join(ids) or 'none'})"[:500])
            if combine not in COMBINE:
                return _error(422, f"combine must be one of {', '.join(COMBINE)}, got {combine!r}"[:300])
            try:
                which = self.batch if batch is None else batch
                if feedback == "rating":
                    dataset = ratings_to_dataset(self.store, ids[data], batch=which, min_gap=min_gap)
                else:
                    dataset = labels_to_dataset(self.store, ids[data], batch=which, combine=combine)
            except NoLabelsError as e:
                return _error(404, str(e))
            except ValueError as e:  # the data file changed or is gone
                return _error(409, str(e))
            with tempfile.TemporaryDirectory() as tmp:
                out = Path(tmp) / "labels.npz"
                dataset.save(out)
                content = out.read_bytes()
            suffix = "ratings" if feedback == "rating" else "labels"
            return attachment(content, f"{Path(ids[data]).stem}_{suffix}.npz", "application/octet-stream")

        @app.get("/api/admin/export/raw")
        def export_raw(batch: str | None = None, feedback: str = "comparison") -> Any:
            from sb3_cpl.label.export import write_raw_labels, write_raw_ratings

            if feedback not in FEEDBACK_KINDS:
                return _error(422, f"feedback must be one of {', '.join(FEEDBACK_KINDS)}, got {feedback!r}"[:300])
            name = "ratings.csv" if feedback == "rating" else "labels.csv"
            write = write_raw_ratings if feedback == "rating" else write_raw_labels
            with tempfile.TemporaryDirectory() as tmp:
                out = Path(tmp) / name
                write(self.store, out, batch=self.batch if batch is None else batch)
                content = out.read_bytes()
            return attachment(content, name, "text/csv; charset=utf-8")

    def close(self) -> None:
        """Stop the background workers (and close the store when this object opened it)."""
        if self.refitter is not None:
            self.refitter.stop()
        if self.own_renderer:
            self.renderer.close()
        if self.own_store:
            self.store.close()


class ServerHandle:
    """A server running in a background thread (see :func:`serve_in_thread`).

    :param server: the uvicorn server
    :param thread: its thread
    :param url: ``http://host:port``
    :param label_app: the app's state
    """

    def __init__(self, server: Any, thread: threading.Thread, url: str, label_app: LabelApp) -> None:
        self.server, self.thread, self.url, self.label_app = server, thread, url, label_app

    def stop(self, timeout: float = 10.0) -> None:
        """Stop serving and join the thread."""
        self.server.should_exit = True
        self.thread.join(timeout=timeout)
        self.label_app.close()

    def __enter__(self) -> ServerHandle:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()


def _bind(host: str, port: int) -> socket.socket:
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ValueError(f"port must be a whole number in [0, 65535], got {port!r}")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # IPPROTO_TCP, not 0: asyncio sets TCP_NODELAY only on such sockets (else ~40 ms per keep-alive request)
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


def _bound_app(
    store: LabelStore | str | os.PathLike, host: str, port: int, token: str | None, kwargs: dict[str, Any]
) -> tuple[socket.socket, LabelApp]:
    """The bound socket, then the app: a port in use fails before any query is added or worker started."""
    opened = None
    if not is_loopback(host) and not token:  # labelers' accounts are tokens too
        if not isinstance(store, LabelStore):
            store = opened = LabelStore(store)
        try:
            check_bind(host, token, accounts=store.has_accounts())
        except BaseException:
            if opened is not None:
                opened.close()
            raise
    try:
        sock = _bind(host, port)
    except BaseException:
        if opened is not None:
            opened.close()
        raise
    kwargs.setdefault("allowed_hosts", loopback_hosts(host))
    try:
        label_app = LabelApp(store, token=token, **kwargs)
    except BaseException:
        sock.close()
        if opened is not None:
            opened.close()
        raise
    label_app.own_store = label_app.own_store or opened is not None
    return sock, label_app


def serve_in_thread(
    store: LabelStore | str | os.PathLike,
    host: str = "127.0.0.1",
    port: int = 0,
    token: str | None = None,
    **kwargs: Any,
) -> ServerHandle:
    """Serve the labeling page in a background thread (uvicorn); ``port=0`` picks a free port.

    :param store: a :class:`LabelStore` or its path / URL
    :param host: bind address (a non-loopback one needs ``token``)
    :param port: TCP port (0: any free one)
    :param token: required from every request when given
    :param kwargs: more :class:`LabelApp` arguments (``data``, ``batch``, ``query``, ...)
    :return: a handle with ``url`` and ``stop()``
    """
    import uvicorn

    sock, label_app = _bound_app(store, host, port, token, kwargs)
    actual = sock.getsockname()[1]
    config = uvicorn.Config(label_app.app, log_level="warning", access_log=False, lifespan="off")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, name="sb3-cpl-label", daemon=True)
    thread.start()
    deadline = time.time() + 30
    while not server.started:
        if not thread.is_alive() or time.time() > deadline:
            label_app.close()
            raise RuntimeError(f"the labeling server did not start on {host}:{actual}")
        time.sleep(0.01)
    shown = f"[{host}]" if ":" in host else host
    return ServerHandle(server, thread, f"http://{shown}:{actual}", label_app)


def serve(
    store: LabelStore | str | os.PathLike, host: str = "127.0.0.1", port: int = 8000, token: str | None = None, **kwargs: Any
) -> None:
    """Serve the labeling page in this thread until interrupted (``sb3-cpl label serve``).

    :param store: a :class:`LabelStore` or its path / URL
    :param host: bind address (a non-loopback one needs ``token``)
    :param port: TCP port
    :param token: required from every request when given
    :param kwargs: more :class:`LabelApp` arguments
    """
    import uvicorn

    sock, label_app = _bound_app(store, host, port, token, kwargs)
    actual = sock.getsockname()[1]
    shown = f"[{host}]" if ":" in host else host
    suffix = f"?token={token}" if token else ""
    if label_app.store.has_accounts():
        suffix += "  (labelers open the links of their accounts: sb3-cpl label users add NAME)"
    if label_app.admin_token:
        suffix += f"\n  admin page: http://{shown}:{actual}/admin?admin_token=<the admin token>"
    print(f"sb3-cpl label: http://{shown}:{actual}/{suffix}  (store {label_app.store.url}; Ctrl-C stops)", flush=True)
    previous = None
    if threading.current_thread() is threading.main_thread():
        # uvicorn raises the SIGTERM it caught again once it has stopped serving; by default that ends the process
        # before the render worker is stopped below, so here it unwinds to ``finally`` instead
        previous = signal.signal(signal.SIGTERM, _exit_on_signal)
    try:
        uvicorn.Server(uvicorn.Config(label_app.app, log_level="warning", lifespan="off")).run(sockets=[sock])
    finally:
        label_app.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _exit_on_signal(signum: int, _frame: Any) -> None:
    """A signal handler that exits through the stack (``finally`` blocks run) with the shell's status 128 + N."""
    raise SystemExit(128 + signum)
