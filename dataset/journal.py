"""Crash-safe incremental recording: one append-only journal file per episode.

The worker opens a `Journal` when an episode starts, calls `append_step` once per applied step and
`finish` at the end; `finish_episode` then turns the journal into a demo and deletes it. After a crash,
`finalize_journals` turns every leftover journal into a demo with `interrupted=True`.

File format: a sequence of frames `<u32 little-endian payload length><u32 crc32(payload)><payload>`,
payload = msgpack (msgspec). Frame 0 is the header (episode metadata), then one frame per step, then
an optional end frame. A step is a fixed-layout row: a `layout` frame (written before the first step
and again whenever a step's keys, dtypes or shapes change) names each field as `[key, dtype.str,
shape]` (`a` action, `s` state, `raw`, `o/<obs key>`, `tg/<target key>`), and each `row` frame holds
the step's raw bytes: the fields in that order, then reward (f8), success (bool), the three times
(f8), packed (one record of a packed numpy structured dtype). A worker's tick packs the rows of all
its recorded slots at once (`StepRows`: one copy per field for every slot, then each journal writes
its row; `append_step` is the one-step form), and reading a demo back is one `np.frombuffer` per
layout. Journals of older workers (one `step` frame per step, arrays as `[dtype.str, shape, raw
bytes]`) are still read, so a crash journal left across an upgrade still becomes a demo. A reader
stops at the first short or corrupt frame, so a torn last write costs only that step.

Durability bound: each `append_step` hands its frame to the kernel with one `os.write` before it
returns, so a SIGKILL of the worker loses nothing that `append_step` returned (the page cache
survives the process). Against power loss or a kernel crash, the file is fsynced at most every
`fsync_interval_s` (default 1 s; 0 = every step; None = only at finish), which bounds the loss to
that interval. With a `Syncer` (the worker's recorder uses one), those fsyncs run on the syncer's
thread instead of inside `append_step`: the writer's only syscall is the `os.write` (an fsync on the
tick thread of a 64-slot worker took up to 0.5 s on a busy disk), and the bound stays one interval
(plus the time the fsyncs take). The writer holds an exclusive flock on the journal for its lifetime, so
`finalize_journals` in another process never steals a live journal.
"""

from __future__ import annotations

import fcntl
import functools
import json
import logging
import os
import re
import struct
import threading
import time
import uuid
import zlib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
from numpy.typing import ArrayLike

from dataset.episode import Episode, MetricsFn, compute_metrics, with_metrics
from dataset.model import StoredModel
from dataset.robomimic import DemoFileWriter

log = logging.getLogger("cobalt.dataset.journal")

SUFFIX = ".journal"
_HDR = struct.Struct("<II")
_MAX_FRAME = 1 << 30
_SAFE = re.compile(r"[^A-Za-z0-9_.-]")
_META_FIELDS = ("task", "operator", "device", "region", "session", "episode_id", "model_file",
                "model_hash", "start_time", "extra_attrs")
EVENTS_ATTR = "events"  # a demo's episode events (Journal.append_event), JSON list, in order
_EXTRA_METRICS = "_cobalt_extra_metrics"  # transient: journal end frame -> metrics at commit
MODELS_DIR = "models"  # <journal dir>/models/<sha256>.mjb (+ .json): the models journals refer to

_enc = msgspec.msgpack.Encoder()
_dec = msgspec.msgpack.Decoder()
# A row's fixed tail: reward, success, and client sent, gateway received, worker applied (s)
_TAIL_FIELDS = [("r", "<f8", ()), ("ok", "|b1", ()), ("t", "<f8", (3,))]


def _unpack_array(v: list) -> np.ndarray:
    dt, shape, buf = v
    return np.frombuffer(buf, dtype=np.dtype(dt)).reshape(shape)


def _stack_packed(vals: list[list]) -> np.ndarray:
    """np.stack of the unpacked arrays, in one buffer join when they share dtype and shape (every
    step of one key does: one copy instead of an array per step; a demo commit reads ~1400)."""
    dt, shape = vals[0][0], vals[0][1]
    if all(v[0] == dt and v[1] == shape for v in vals):
        buf = bytearray().join(v[2] for v in vals)  # writable, like np.stack's result
        return np.frombuffer(buf, dtype=np.dtype(dt)).reshape(len(vals), *shape)
    return np.stack([_unpack_array(v) for v in vals])


def _row_dtype(layout: list[list] | Layout) -> np.dtype:
    """The packed structured dtype of a `layout` frame's fields and the fixed tail."""
    return np.dtype([(key, dt, tuple(shape)) for key, dt, shape in [*layout, *_TAIL_FIELDS]])


Layout = tuple[tuple[str, str, tuple[int, ...]], ...]  # a layout frame's fields: (key, dtype.str, shape)


@functools.lru_cache(maxsize=256)
def _interned(layout: Layout) -> tuple[Layout, np.dtype]:
    """One object per distinct layout (so a journal sees "same as my last" by identity, not by
    comparing every field of every step) and its row dtype, made once."""
    return layout, _row_dtype(layout)


class StepRows:
    """Steps for several journals (a tick's recorded slots, one journal each) packed as journal rows
    at once: the slots of one task share a layout, so each field is copied once for all of them
    (a structured array's column assignment) instead of a bytes join per slot. `Journal.append_row`
    writes one of them.

    `columns`: journal key (`a`, `s`, `raw`, `o/<obs key>`, `tg/<target key>`, in that order) -> the
    (k, ...) array of that field, row j for the j-th step; reward, success (k,); times (k, 3) s:
    client sent, gateway received, worker applied."""

    __slots__ = ("_buf", "_size", "layout")

    def __init__(
        self,
        columns: Mapping[str, np.ndarray],
        reward: ArrayLike,
        success: ArrayLike,
        times: ArrayLike,
    ) -> None:
        arrays = [(key, np.asarray(value)) for key, value in columns.items()]
        # A scalar per step (the worker's subgoal stage) is a (1,) field: its demo dataset is (n, 1),
        # as robomimic's observation keys are (and as this journal always gave it).
        self.layout, dtype = _interned(tuple((key, a.dtype.str, a.shape[1:] or (1,)) for key, a in arrays))
        table = np.empty(np.shape(reward)[0], dtype=dtype)
        for key, a in arrays:
            table[key] = a.reshape(table[key].shape)
        table["r"], table["ok"], table["t"] = reward, success, times
        self._size = dtype.itemsize
        self._buf = memoryview(table.tobytes())

    def __len__(self) -> int:
        return len(self._buf) // self._size

    def row(self, j: int) -> memoryview:
        """The j-th step's row frame payload."""
        return self._buf[j * self._size : (j + 1) * self._size]


def _columns_of_rows(layout: list[list], rows: list[bytes]) -> dict[str, np.ndarray]:
    """Key -> (n, ...) array of rows written with one layout (one buffer, one frombuffer)."""
    table = np.frombuffer(bytearray().join(rows), dtype=_row_dtype(layout))
    return {name: np.ascontiguousarray(table[name]) for name in table.dtype.names or ()}


def _columns_of_steps(steps: list[dict]) -> dict[str, np.ndarray]:
    """The same for an older worker's `step` frames (arrays packed per key)."""
    cols = {"a": _stack_packed([s["a"] for s in steps]), "s": _stack_packed([s["s"] for s in steps])}
    if "raw" in steps[0]:
        cols["raw"] = _stack_packed([s["raw"] for s in steps])
    for prefix, field in (("o/", "o"), ("tg/", "tg")):
        for key in steps[0].get(field, {}):
            cols[prefix + key] = _stack_packed([s[field][key] for s in steps])
    cols["r"] = np.array([s["r"] for s in steps], dtype=np.float64)
    cols["ok"] = np.array([s["ok"] for s in steps], dtype=bool)
    cols["t"] = np.array([s["t"] for s in steps], dtype=np.float64).reshape(len(steps), 3)
    return cols


def _step_columns(frames: list[dict]) -> dict[str, np.ndarray] | None:
    """Every step of a journal's frames as key -> (n, ...) arrays, in order; None without steps.
    Runs of rows of one layout (or of old `step` frames) are read at once, then joined."""
    runs: list[dict[str, np.ndarray]] = []
    layout: list[list] | None = None
    rows: list[bytes] = []
    old: list[dict] = []

    def close_runs() -> None:
        if rows:
            assert layout is not None  # a row is only taken after its layout (see the loop)
            runs.append(_columns_of_rows(layout, rows))
            rows.clear()
        if old:
            runs.append(_columns_of_steps(old))
            old.clear()

    for f in frames:
        kind = f.get("kind")
        if kind == "layout":
            close_runs()
            layout = f["fields"]
        elif kind == "row" and layout is not None:
            if old:
                close_runs()
            rows.append(f["b"])
        elif kind == "step":
            if rows:
                close_runs()
            old.append(f)
    close_runs()
    if not runs:
        return None
    if len(runs) == 1:
        return runs[0]
    keys = list(runs[0])
    if any(list(r) != keys for r in runs):
        raise ValueError(f"journal steps with different keys: {sorted({tuple(r) for r in runs})}")
    return {k: np.concatenate([r[k] for r in runs]) for k in keys}


def save_model(directory: str | os.PathLike, model: StoredModel) -> str:
    """Write `model` once to `<dir>/models/<sha256>.mjb` (+ `.json` meta), atomically (write a
    temporary file, fsync, rename): a journal names its model by hash, and recovery in another
    process reads it from here. Returns the hash."""
    key = model.sha256
    folder = Path(directory) / MODELS_DIR
    folder.mkdir(parents=True, exist_ok=True)
    for suffix, payload in ((".json", model.meta_json().encode()), (".mjb", model.mjb)):
        final = folder / f"{key}{suffix}"
        if final.exists():
            continue
        tmp = folder / f".{key}{suffix}.{uuid.uuid4().hex}.tmp"
        with open(tmp, "wb") as fh:
            fh.write(payload)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, final)
    return key


_LOADED: dict[tuple[str, str], StoredModel] = {}  # (folder, hash) -> model; the files never change


def load_model(directory: str | os.PathLike, key: str) -> StoredModel | None:
    """The model `key` saved by `save_model` in `directory`, or None. Kept once read (a few per
    process): every journal of a worker names the same model, and a file named by its hash never
    changes, so committing an episode need not read and hash 3 MB again."""
    folder = Path(directory) / MODELS_DIR
    cached = _LOADED.get((str(folder), key))
    if cached is not None:
        return cached
    try:
        mjb = (folder / f"{key}.mjb").read_bytes()
        meta = (folder / f"{key}.json").read_text()
    except (FileNotFoundError, OSError):
        return None
    model = StoredModel.from_parts(mjb, meta)
    if len(_LOADED) >= 8:
        _LOADED.clear()
    _LOADED[str(folder), key] = model
    return model


def journal_path(directory: str | os.PathLike, session: str, episode_id: str) -> Path:
    """`<dir>/<session>-<episode_id>.journal` (unsafe characters replaced by '_')."""
    return Path(directory) / f"{_SAFE.sub('_', session)}-{_SAFE.sub('_', episode_id)}{SUFFIX}"


class Syncer:
    """fsyncs the journals written since its last round, every `interval_s`, on its own thread.

    A journal given a syncer marks itself dirty on each write instead of calling fsync; `close()`
    (or `_detach`) under the journal's lock makes sure no fsync ever reaches a closed (or reused)
    descriptor. A journal marked `now` (a new one: its header) is synced at once, alone: the other
    dirty journals wait for the next round, which comes every `interval_s` whatever the urgent ones
    do (a 64-slot worker starts an episode every few hundred ms under load, and syncing all 64
    journals for each cost the fsync thread ~45 mcores, 13 rounds a second instead of one).
    `stop()` runs a last round and ends the thread."""

    def __init__(self, interval_s: float = 1.0) -> None:
        self.interval_s = interval_s
        self._lock = threading.Lock()
        self._dirty: dict[int, Journal] = {}
        self._urgent: dict[int, Journal] = {}  # marked `now`: synced before the next round
        self._wake = threading.Event()
        self._stopped = False
        self._thread = threading.Thread(target=self._loop, name="journal-fsync", daemon=True)
        self._thread.start()

    def mark(self, journal: Journal, now: bool = False) -> None:
        """The journal has unsynced writes; `now`: sync it at once rather than in the next round."""
        with self._lock:
            self._dirty[id(journal)] = journal
            if now:
                self._urgent[id(journal)] = journal
        if now:
            self._wake.set()

    def flush(self, urgent_only: bool = False) -> None:
        """fsync every dirty journal once (the syncer's round; callable from any thread), or with
        `urgent_only` just those marked `now` (a later write marks a journal dirty again)."""
        with self._lock:
            if urgent_only:
                due, self._urgent = self._urgent, {}
                for key in due:
                    self._dirty.pop(key, None)
            else:
                due, self._dirty, self._urgent = self._dirty, {}, {}
        for journal in due.values():
            try:
                journal._sync()
            except OSError as exc:  # a failing disk: say so, keep syncing the others (and later rounds)
                log.error("fsync of journal %s failed: %s", journal.path.name, exc)

    def _loop(self) -> None:
        next_round = time.monotonic() + self.interval_s
        while not self._stopped:
            self._wake.wait(max(0.0, next_round - time.monotonic()))
            self._wake.clear()
            if self._stopped or time.monotonic() >= next_round:
                self.flush()
                next_round = time.monotonic() + self.interval_s
            else:
                self.flush(urgent_only=True)

    def stop(self) -> None:
        self._stopped = True
        self._wake.set()
        self._thread.join()
        self.flush()


class Journal:
    """Append-only writer of one episode's steps. Not thread-safe (one writer per slot), except that a
    `Syncer` may fsync it from its thread."""

    def __init__(
        self,
        directory: str | os.PathLike,
        episode: Episode | None = None,
        *,
        fsync_interval_s: float | None = 1.0,
        clock: Any = time.monotonic,
        syncer: Syncer | None = None,
        **meta: Any,
    ) -> None:
        """Create the journal and write its header. Metadata comes from `episode` (arrays ignored,
        e.g. an empty template) and/or keyword fields of `Episode` (task, operator, …, model_file)."""
        header: dict[str, Any] = {}
        if episode is not None:
            header.update({k: getattr(episode, k) for k in _META_FIELDS})
        unknown = set(meta) - set(_META_FIELDS)
        if unknown:
            raise TypeError(f"unknown journal metadata {sorted(unknown)}; allowed: {_META_FIELDS}")
        header.update(meta)
        header.setdefault("episode_id", uuid.uuid4().hex)
        header.setdefault("session", "")
        self.header = header
        self.path = journal_path(directory, header["session"], header["episode_id"])
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        fcntl.flock(self._fd, fcntl.LOCK_EX)
        self._fsync_interval = fsync_interval_s
        self._clock = clock
        self._last_sync = clock()
        self._syncer = syncer if fsync_interval_s is not None else None
        self._fd_lock = threading.Lock()  # close/_detach vs the syncer's fsync
        self.steps = 0
        self._layout: Layout | None = None  # the fields of the last layout frame
        try:
            self._write({"kind": "header", **header}, force_sync=self._syncer is None)
        except OSError:  # e.g. a full disk: no journal (nothing is in it yet), no descriptor kept
            self.path.unlink(missing_ok=True)
            self.close()
            raise
        if self._syncer is not None:
            self._syncer.mark(self, now=True)

    def _sync(self) -> None:
        """fsync now unless closed (the syncer's call; the lock keeps the descriptor ours meanwhile)."""
        with self._fd_lock:
            if self._fd >= 0:
                os.fsync(self._fd)

    def _write(self, rec: Mapping[str, Any], force_sync: bool = False) -> None:
        payload = _enc.encode(rec)
        buf = _HDR.pack(len(payload), zlib.crc32(payload)) + payload
        view = memoryview(buf)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        if self._syncer is not None and not force_sync:
            self._syncer.mark(self)
            return
        now = self._clock()
        if force_sync or (
            self._fsync_interval is not None and now - self._last_sync >= self._fsync_interval
        ):
            os.fsync(self._fd)
            self._last_sync = now

    def append_step(
        self,
        *,
        action: ArrayLike,
        state: ArrayLike,
        obs: Mapping[str, ArrayLike] | None = None,
        reward: float = 0.0,
        success: bool = False,
        client_sent: float = float("nan"),
        gateway_received: float = float("nan"),
        worker_applied: float = float("nan"),
        raw_action: ArrayLike | None = None,
        target: Mapping[str, ArrayLike] | None = None,
    ) -> None:
        """Record one applied step; on disk (page cache) when this returns. `target`: the commanded
        target `action` set (Episode.targets, one row). The one-step form of `append_row`."""
        f8 = np.float64
        columns = {"a": np.asarray(action, dtype=f8)[None], "s": np.asarray(state, dtype=f8)[None]}
        if raw_action is not None:
            columns["raw"] = np.asarray(raw_action)[None]
        for key, value in (obs or {}).items():
            columns["o/" + key] = np.asarray(value)[None]
        for key, value in (target or {}).items():
            columns["tg/" + key] = np.asarray(value, dtype=f8)[None]
        times = [(client_sent, gateway_received, worker_applied)]
        self.append_row(StepRows(columns, [reward], [success], times), 0)

    def append_row(self, rows: StepRows, j: int) -> None:
        """Record the j-th step of `rows` (one applied step); on disk (page cache) when this returns."""
        if rows.layout is not self._layout:  # the first step, or laid out unlike the last: say how
            self._write({"kind": "layout", "fields": rows.layout})
            self._layout = rows.layout
        self._write({"kind": "row", "b": rows.row(j)})
        self.steps += 1

    def append_event(self, **fields: str | int | float) -> None:
        """Record an episode event between steps (e.g. a paired device starting or stopping to drive
        an arm: op, arm, user, device); `step` is the number of steps recorded before it. The demo
        carries every event in order as JSON in its `events` attribute."""
        self._write({"kind": "event", "step": self.steps, **fields})

    def finish(
        self,
        *,
        success: bool,
        end_time: float,
        end_reason: str = "",
        metrics: Mapping[str, float] | None = None,
        close: bool = True,
        extra_metrics: Mapping[str, float] | None = None,
    ) -> Path:
        """Write the end frame and fsync; close (releasing the lock) unless `close=False`.
        `extra_metrics` (e.g. the operator's own success verdict) are added to the computed metrics
        whenever the journal becomes a demo, also after a failed upload or a crash."""
        self._write(
            {"kind": "end", "success": bool(success), "end_time": float(end_time),
             "end_reason": end_reason, "metrics": dict(metrics or {}),
             "extra_metrics": {k: float(v) for k, v in (extra_metrics or {}).items()}},
            force_sync=True,
        )
        if close:
            self.close()
        return self.path

    def _detach(self) -> int:
        """Hand the (still locked) descriptor to the caller, who must close it."""
        with self._fd_lock:
            fd, self._fd = self._fd, -1
        return fd

    def close(self) -> None:
        with self._fd_lock:
            if self._fd >= 0:
                os.close(self._fd)  # also releases the flock
                self._fd = -1

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _iter_frames(buf: bytes) -> list[dict]:
    out, pos = [], 0
    while pos + _HDR.size <= len(buf):
        n, crc = _HDR.unpack_from(buf, pos)
        start = pos + _HDR.size
        if n > _MAX_FRAME or start + n > len(buf):
            break  # truncated tail
        payload = buf[start:start + n]
        if zlib.crc32(payload) != crc:
            break
        try:
            out.append(_dec.decode(payload))
        except msgspec.DecodeError:
            break
        pos = start + n
    return out


def read_journal(path: str | os.PathLike) -> tuple[Episode, bool]:
    """(episode, ended) from a journal; `ended` is False when no end frame was found (crash).
    A truncated or corrupt tail is dropped."""
    frames = _iter_frames(Path(path).read_bytes())
    if not frames or frames[0].get("kind") != "header":
        raise ValueError(f"{path}: no journal header")
    header = {k: v for k, v in frames[0].items() if k in _META_FIELDS}
    end = next((f for f in frames[1:] if f.get("kind") == "end"), None)
    events = [{k: v for k, v in f.items() if k != "kind"} for f in frames[1:] if f.get("kind") == "event"]
    cols = _step_columns(frames[1:]) or {
        "a": np.zeros((0, 1)), "s": np.zeros((0, 1)), "r": np.zeros(0), "ok": np.zeros(0, dtype=bool),
        "t": np.zeros((0, 3)),
    }
    n = len(cols["r"])
    ts = cols["t"]
    ep = Episode(
        actions=cols["a"],
        states=cols["s"],
        obs={k[2:]: v for k, v in cols.items() if k.startswith("o/")},
        rewards=cols["r"],
        successes=cols["ok"],
        client_sent=np.ascontiguousarray(ts[:, 0]),
        gateway_received=np.ascontiguousarray(ts[:, 1]),
        worker_applied=np.ascontiguousarray(ts[:, 2]),
        raw_actions=cols.get("raw"),
        targets={k[3:]: v for k, v in cols.items() if k.startswith("tg/")},
        model=load_model(Path(path).parent, header["model_hash"]) if header.get("model_hash") else None,
        **header,
    )
    if events:  # in the demo's attributes (robomimic: one HDF5 attribute, JSON)
        ep.extra_attrs = {**ep.extra_attrs, EVENTS_ATTR: json.dumps(events)}
    if end is not None:
        ep.success = bool(end["success"])
        ep.end_time = float(end["end_time"])
        ep.end_reason = str(end.get("end_reason", ""))
        ep.metrics = {k: float(v) for k, v in end.get("metrics", {}).items()}
        extra = {k: float(v) for k, v in end.get("extra_metrics", {}).items()}
        if extra:  # kept aside until metrics are computed (an empty ep.metrics means "compute them")
            ep.extra_attrs = {**ep.extra_attrs, _EXTRA_METRICS: json.dumps(extra)}
    else:
        ep.interrupted = True
        ep.end_reason = "crash"
        ep.success = bool(ep.successes.any()) if n else False
        if n and np.isfinite(ep.worker_applied[-1]):
            ep.end_time = float(ep.worker_applied[-1])
    return ep, end is not None


class JournalCommitError(OSError):
    """Some journals could not become demos (their sink failed); they stay for the next sweep."""


class DemoNotStored(Exception):
    """The sink did not take a measured demo; its journal stays for the next sweep. `metrics` are
    what the demo was measured with (a curriculum attempt's score included), so its operator can
    hear them now, before a sweep stores it."""

    def __init__(self, cause: Exception, metrics: Mapping[str, float]) -> None:
        super().__init__(f"{type(cause).__name__}: {cause}")
        self.metrics = dict(metrics)


def _try_lock(path: Path) -> int | None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None  # a live writer holds it
    try:
        same = os.stat(path).st_ino == os.fstat(fd).st_ino
    except FileNotFoundError:
        same = False  # committed and unlinked by its holder while we waited
    if not same:
        os.close(fd)
        return None
    return fd


Committed = Callable[[str, Episode], None]  # told of each demo a journal became: (name, episode)


def commit_journal(
    path: Path,
    fd: int,
    writer: DemoFileWriter,
    metrics_fn: MetricsFn | None,
    *,
    dedupe: bool = False,
    known: Mapping[str, str] | None = None,
    on_commit: Committed | None = None,
) -> tuple[str | None, dict[str, float]]:
    """Turn the journal at `path` into a demo, delete it, then close `fd` (the descriptor holding its
    lock, even on failure); returns the demo name (None for an episode without steps) and its
    metrics. `finish_episode` calls it in the writer's process, the worker's demo-writing process
    (worker/demo_writer.py) with a descriptor handed over from the worker. `on_commit` hears of the
    demo (its name, and its episode with the metrics) once the journal is gone. A sink that fails
    raises DemoNotStored with the metrics; the journal stays."""
    try:
        ep, _ = read_journal(path)
        metrics: dict[str, float] = {}
        if ep.num_samples == 0:
            name = None  # nothing was recorded: nothing to keep
        else:
            extra = json.loads(str(ep.extra_attrs.pop(_EXTRA_METRICS, "{}")))
            ep = with_metrics(ep, metrics_fn)
            ep.metrics.update(extra)
            metrics = dict(ep.metrics)
            try:
                name = writer.append_demo(ep, dedupe=dedupe, known=known)
            except Exception as exc:
                raise DemoNotStored(exc, metrics) from exc
        path.unlink()
        if name is not None and on_commit is not None:
            on_commit(name, ep)
        return name, metrics
    finally:
        os.close(fd)


def finish_episode(
    journal: Journal,
    writer: DemoFileWriter,
    *,
    success: bool,
    end_time: float,
    end_reason: str = "",
    metrics: Mapping[str, float] | None = None,
    metrics_fn: MetricsFn | None = compute_metrics,
    extra_metrics: Mapping[str, float] | None = None,
) -> str | None:
    """Normal episode end: end frame → demo (metrics computed if not given) → journal deleted.
    Returns the demo name, or None for an episode without steps."""
    # Keep the writer's lock from the end frame through the commit: a concurrent finalize_journals
    # must not take the journal in between.
    path = journal.finish(success=success, end_time=end_time, end_reason=end_reason, metrics=metrics,
                          close=False, extra_metrics=extra_metrics)
    return commit_journal(path, journal._detach(), writer, metrics_fn)[0]


SWEEP_BATCH = 256  # journals a sweep holds locked at once (each is an open descriptor)


def finalize_journals(
    directory: str | os.PathLike,
    writer: DemoFileWriter,
    metrics_fn: MetricsFn | None = compute_metrics,
    on_commit: Committed | None = None,
) -> list[str]:
    """Turn every leftover journal in `directory` into a demo and delete it; returns the demo names.
    `on_commit` hears of each demo as it is stored (those stored before a failure raises included).

    Journals without an end frame become demos with `interrupted=True`; journals with one (the
    process died after `finish`) become normal demos. Journals still locked by a live writer are
    skipped. Deduplication by `episode_id` makes a rerun after a crash mid-finalize safe: the ids
    already in the sink are read once for a batch of up to `SWEEP_BATCH` journals, after the batch
    is locked (no commit of them can land after the read), not once per journal (a second per
    journal in a file of 8,000 demos, with the file's lock held). A journal whose sink fails stays,
    the others are still tried, and JournalCommitError reports the failures."""
    names: list[str] = []
    failed: list[tuple[Path, Exception]] = []
    paths = sorted(Path(directory).glob(f"*{SUFFIX}"))
    for start in range(0, len(paths), SWEEP_BATCH):
        locked = [(p, fd) for p in paths[start : start + SWEEP_BATCH] if (fd := _try_lock(p)) is not None]
        try:
            known = writer.episode_names() if locked else None
        except Exception as exc:  # e.g. an unreadable file: keep the batch's journals
            for path, fd in locked:
                os.close(fd)
                failed.append((path, exc))
            continue
        for path, fd in locked:
            try:
                name, _ = commit_journal(
                    path, fd, writer, metrics_fn, dedupe=True, known=known, on_commit=on_commit
                )
            except Exception as exc:  # e.g. the store is down: keep this journal, try the others
                failed.append((path, exc))
                continue
            if name is not None:
                names.append(name)
    if failed:
        path, exc = failed[0]
        raise JournalCommitError(
            f"{len(failed)} journal(s) kept for a later retry ({len(names)} committed); "
            f"first: {path.name}: {exc}"
        ) from exc
    return names


def count_waiting(directory: str | Path) -> int:
    """Journals no live writer holds: episodes that ended or whose worker died, not yet written out as
    demos (finalize_journals writes them). For the worker's backlog metric; holds each lock only for
    the instant of the test, so a concurrent finalize_journals at worst retries that file next sweep."""
    waiting = 0
    for path in Path(directory).glob(f"*{SUFFIX}"):
        fd = _try_lock(path)
        if fd is not None:
            os.close(fd)
            waiting += 1
    return waiting
