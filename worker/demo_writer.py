"""Demo writing in a child process, so the worker's GIL stays with its tick.

Ending an episode reads its journal back, computes the metrics and writes the robomimic demo (h5py
group, dataset and attribute creation: Python all the way). On the recorder's thread that Python
held the GIL for half of a loaded worker's run (`loadtest run --clients 64 --record`, py-spy --gil:
docs/benchmarks.md), and the tick thread and the stepping threads queued behind it for every GIL
re-take. Here a child process owns the sink (the local robomimic file or the episode store) and the
worker keeps only the cheap part: the end frame and its fsync.

The hand-over keeps the journal's lock without a gap: the worker sends the still-locked descriptor
itself (SCM_RIGHTS over the pipe's Unix socket; a flock belongs to the open file, not to a process),
then closes its own copy, so another worker's sweep never takes a journal between its end frame and
its commit. If the child dies, its descriptors close with it, the locks go, and the next sweep (this
worker's or another's) turns those journals into demos; the next call starts a new child.

The child ignores SIGINT (a Ctrl-C reaches the whole process group; the worker decides when it
stops: `close`, after the last commit). It dies with the worker (Linux's parent-death signal): a
SIGKILLed worker must not leave a child stuck in an upload holding a journal's lock, and a commit cut
short this way is the one a worker's own SIGKILL cut short before this process existed (its journal
stays; the next sweep commits it). A SIGTERM also stops it at once.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing import reduction
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from dataset.journal import DemoNotStored, JournalCommitError, commit_journal, finalize_journals
from dataset.robomimic import DemoFileWriter
from dataset.storage import EpisodeStore

log = logging.getLogger("cobalt.worker.demo_writer")

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
NICENESS = 10
START_TIMEOUT_S = 60.0
MetricsFn = Callable[[Any], dict[str, float]]
ScoreFn = Callable[[Any, Any], dict[str, float]]  # worker.tasks.ScoreFn: (obs by key, step times s)


def step_times(ep: Any) -> np.ndarray:
    """Seconds of each recorded step (the worker's apply times; the tick index x 50 ms without them)."""
    if ep.worker_applied is not None and np.all(np.isfinite(ep.worker_applied)):
        return np.asarray(ep.worker_applied, dtype=float)
    return np.arange(ep.num_samples, dtype=float) * 0.05


def scored_metrics(metrics_fn: MetricsFn, score: ScoreFn) -> MetricsFn:
    """metrics_fn plus a curriculum task's score of the attempt (its metrics join the demo's)."""

    def measure(ep: Any) -> dict[str, float]:
        return {**metrics_fn(ep), **score(ep.obs, step_times(ep))}

    return measure


def task_metrics(metrics_fn: MetricsFn, task: str) -> MetricsFn:
    """What a demo of `task` is measured with: metrics_fn, and the task's score where it is a scored
    (curriculum) task (its function taken from the task registry by name: a closure does not travel
    to a child process)."""
    from worker.tasks import get_task

    score = get_task(task).score
    return metrics_fn if score is None else scored_metrics(metrics_fn, score)


class SweptAttempt(NamedTuple):
    """A scored (curriculum) attempt whose demo a sweep stored: its episode ended in a live worker
    (the journal has its end frame) whose sink could not take the demo then, so the operator heard
    `recording_pending` and the profile has not counted it yet. Journals cut off by a dead worker
    are no attempt of the operator's and are not reported."""

    user: str
    device: str
    reason: str
    metrics: dict[str, float]


class Swept(NamedTuple):
    """What one sweep stored; `failure` says why some journals stayed for the next one ("" if none)."""

    names: list[str]
    attempts: list[SweptAttempt]
    failure: str


class DemoWriterError(RuntimeError):
    """The child could not write a demo, or is gone; the journal stays for the next sweep."""


class DemoPending(DemoWriterError):
    """The child measured the demo but its sink did not take it: `metrics` (a curriculum attempt's
    score included) are what the stored demo will carry once a sweep stores it."""

    def __init__(self, why: str, metrics: dict[str, float]) -> None:
        super().__init__(why)
        self.metrics = metrics


@dataclass(frozen=True)
class Sink:
    """Where demos go, as plain values a child process can rebuild the writer from."""

    target: str  # a robomimic file's path, or a storage URL (dataset.storage)
    env_args: dict[str, Any]
    storage: bool
    store_attempts: int = 6

    def open(self) -> DemoFileWriter | EpisodeStore:
        if self.storage:
            return EpisodeStore(self.target, self.env_args, attempts=self.store_attempts)
        return DemoFileWriter(self.target, self.env_args)


def _die_with_parent(parent_pid: int) -> None:
    """SIGKILL this process when the thread that started it ends (prctl PR_SET_PDEATHSIG; Linux)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        log.warning("no parent-death signal here: a killed worker may leave this process behind")
    if os.getppid() != parent_pid:  # the parent died before the prctl
        os._exit(1)


def main(argv: list[str]) -> None:
    """`python -m worker.demo_writer FD PARENT_PID`: FD is this end of the worker's socketpair."""
    conn = Connection(int(argv[0]))
    sink, metrics_fn, task, scored = conn.recv()
    _serve(conn, sink, metrics_fn, task, scored, int(argv[1]))


def _serve(
    conn: Connection, sink: Sink, metrics_fn: MetricsFn, task: str, scored: bool, parent_pid: int
) -> None:
    """The child: answer commit and sweep requests until told to stop or the worker is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent(parent_pid)
    # Behind the tick for CPU too: a demo may be stored a little later, a tick may not overrun.
    os.nice(NICENESS)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        writer = sink.open()
        measure = task_metrics(metrics_fn, task) if scored else metrics_fn
        if scored and measure is metrics_fn:
            raise LookupError(f"task {task!r} has no score function here")
    except Exception as exc:  # the worker says why at its start, not at its first demo
        conn.send(("error", f"cannot open the demo sink {sink.target}: {type(exc).__name__}: {exc}"))
        return
    conn.send(("ok",))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return  # the worker is gone
        kind = msg[0]
        try:
            if kind == "commit":
                fd = reduction.recv_handle(conn)
                try:
                    name, metrics = commit_journal(Path(msg[1]), fd, writer, measure)
                except DemoNotStored as exc:
                    log.exception("could not store a demo; its journal stays")
                    conn.send(("pending", str(exc), exc.metrics))
                else:
                    conn.send(("ok", name, metrics))
            elif kind == "sweep":
                names, attempts, failure = _sweep(msg[1], writer, measure, scored)
                # plain tuples: this module is the child's __main__, its classes do not unpickle
                conn.send(("ok", names, [tuple(a) for a in attempts], failure))
            else:  # "close"
                conn.send(("ok",))
                return
        except Exception as exc:
            log.exception("%s failed", kind)
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


def _sweep(
    journal_dir: str, writer: DemoFileWriter | EpisodeStore, measure: MetricsFn, scored: bool
) -> Swept:
    """Store the leftover journals, measured as a commit measures them (a curriculum attempt's
    score included), and say which were scored attempts, also when some journals fail."""
    swept = Swept([], [], "")

    def heard(name: str, ep: Any) -> None:
        swept.names.append(name)
        if scored and not ep.interrupted:
            swept.attempts.append(SweptAttempt(ep.operator, ep.device, ep.end_reason, dict(ep.metrics)))

    try:
        finalize_journals(journal_dir, writer, measure, on_commit=heard)
    except JournalCommitError as exc:
        return swept._replace(failure=str(exc))
    return swept


class DemoWriterProcess:
    """The worker's side: hands finished journals to the child and waits for its answer.

    The child is `python -m worker.demo_writer` on one end of a socketpair (not a multiprocessing
    spawn, which would re-import the worker's `__main__` and every module it pulled in: the child
    imports only the dataset code). Starting waits until the child has opened the sink and raises
    DemoWriterError saying why it could not (a worker with a bad storage URL fails at its start, not
    silently at its first demo). Calls come from one thread at a time (the recorder's); the lock only
    guards against a stray one.
    """

    def __init__(self, sink: Sink, metrics_fn: MetricsFn, task: str, scored: bool) -> None:
        self._args = (sink, metrics_fn, task, scored)
        self._lock = threading.Lock()
        self._proc: subprocess.Popen[bytes] | None = None
        self._conn: Connection | None = None
        self._start()

    def _start(self) -> None:
        mine, theirs = socket.socketpair()
        with mine, theirs:
            proc = subprocess.Popen(
                [sys.executable, "-m", "worker.demo_writer", str(theirs.fileno()), str(os.getpid())],
                pass_fds=(theirs.fileno(),),
            )
            conn = Connection(mine.detach())
        self._proc, self._conn = proc, conn
        conn.send(self._args)
        if not conn.poll(START_TIMEOUT_S):
            self._drop()
            raise DemoWriterError(f"the demo-writing process did not start within {START_TIMEOUT_S:.0f} s")
        try:
            self._answer(conn)  # its sink opened, or DemoWriterError saying why not
        except DemoWriterError:
            self._drop()  # the child has exited
            raise

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def _ready(self) -> Connection:
        if self._conn is None or self._proc is None or self._proc.poll() is not None:
            if self._proc is not None:
                log.error("the demo-writing process exited (%s); starting another", self._proc.returncode)
                self._drop()
            self._start()
        assert self._conn is not None
        return self._conn

    def _drop(self) -> None:
        if self._conn is not None:
            self._conn.close()
        if self._proc is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                self._proc.wait(1)
        self._conn = self._proc = None

    def _answer(self, conn: Connection) -> tuple[Any, ...]:
        try:
            reply: tuple[Any, ...] = conn.recv()
        except (EOFError, OSError) as exc:
            self._drop()
            raise DemoWriterError("the demo-writing process died") from exc
        if reply[0] == "pending":
            raise DemoPending(reply[1], reply[2])
        if reply[0] != "ok":
            raise DemoWriterError(reply[1])
        return reply

    def commit(self, path: Path, fd: int) -> tuple[str | None, dict[str, float]]:
        """Commit the journal at `path` whose lock `fd` holds; `fd` is closed here either way."""
        with self._lock:
            try:
                conn = self._ready()
                assert self._proc is not None
                conn.send(("commit", str(path)))
                reduction.send_handle(conn, fd, self._proc.pid)
            except OSError as exc:
                self._drop()
                raise DemoWriterError(f"could not hand the journal over: {exc}") from exc
            finally:
                os.close(fd)  # the child has its own copy (and so the lock), or the sweep gets it
            _, name, metrics = self._answer(conn)
            return name, metrics

    def sweep(self, journal_dir: Path) -> Swept:
        """Finalize leftover journals in the child (see dataset.journal.finalize_journals)."""
        with self._lock:
            conn = self._ready()
            try:
                conn.send(("sweep", str(journal_dir)))
            except OSError as exc:
                self._drop()
                raise DemoWriterError(f"could not ask for a sweep: {exc}") from exc
            _, names, attempts, failure = self._answer(conn)
            return Swept(list(names), [SweptAttempt(*a) for a in attempts], failure)

    def close(self, timeout: float = 30.0) -> None:
        with self._lock:
            proc, conn = self._proc, self._conn
            if proc is None or conn is None:
                return
            try:
                conn.send(("close",))
                conn.poll(timeout) and conn.recv()
            except (EOFError, OSError):
                pass
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.terminate()
            self._drop()


if __name__ == "__main__":
    main(sys.argv[1:])
