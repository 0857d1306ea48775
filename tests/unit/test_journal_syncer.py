"""A journal with a `Syncer` is fsynced on the syncer's thread, never inside the writer's call.

The worker's tick thread writes every slot's journal; an fsync there stalled a 64-slot tick by up
to 0.5 s on a busy disk. These tests wrap the real `os.fsync` (it still runs) to see which thread
calls it on which journal's descriptor.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest

from dataset.journal import Journal, Syncer, read_journal


@pytest.fixture
def fsyncs(monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, int]]:
    """(thread name, file size at the fsync) of every fsync; the real fsync still runs."""
    calls: list[tuple[str, int]] = []
    real = os.fsync

    def recording(fd: int) -> None:
        calls.append((threading.current_thread().name, os.fstat(fd).st_size))
        real(fd)

    monkeypatch.setattr(os, "fsync", recording)
    return calls


def _wait_for(pred, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def test_the_writer_never_fsyncs_and_the_syncer_syncs_the_last_write(
    tmp_path: Path, fsyncs: list[tuple[str, int]]
) -> None:
    syncer = Syncer(interval_s=0.05)
    j = Journal(tmp_path, session="s", episode_id="e", fsync_interval_s=0.05, syncer=syncer)
    for i in range(20):
        j.append_step(action=[i], state=[i])
        time.sleep(0.005)
    size = j.path.stat().st_size
    writer = threading.current_thread().name
    assert all(thread != writer for thread, _ in fsyncs), fsyncs
    # Within an interval or so the syncer has made everything written so far durable.
    assert _wait_for(lambda: any(n >= size for thread, n in fsyncs if thread == "journal-fsync"))
    j.close()
    syncer.stop()
    ep, ended = read_journal(j.path)
    assert ep.num_samples == 20 and not ended


def test_finish_still_fsyncs_the_end_frame_itself(tmp_path: Path, fsyncs: list[tuple[str, int]]) -> None:
    """The end frame is written off the tick (the recorder's thread) and synced before it returns."""
    syncer = Syncer(interval_s=60.0)
    j = Journal(tmp_path, session="s", episode_id="e", syncer=syncer)
    j.append_step(action=[1], state=[1])
    path = j.finish(success=True, end_time=1.0, close=False)
    assert fsyncs and fsyncs[-1][1] == path.stat().st_size
    j.close()
    syncer.stop()


def test_closing_journals_while_the_syncer_runs_is_safe(tmp_path: Path) -> None:
    """Closed descriptors are skipped (never fsynced after close, where the number may be reused)."""
    syncer = Syncer(interval_s=0.0)
    for round_ in range(20):
        journals = [
            Journal(tmp_path, session=f"s{round_}-{i}", episode_id="e", syncer=syncer) for i in range(8)
        ]
        for j in journals:
            j.append_step(action=[0], state=[0])
            j.close()
    assert syncer._thread.is_alive()  # no EBADF killed the loop
    syncer.stop()
    assert not syncer._thread.is_alive()


@pytest.fixture
def synced_files(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """The inode of the file each fsync synced, in order; the real fsync still runs."""
    inodes: list[int] = []
    real = os.fsync

    def recording(fd: int) -> None:
        inodes.append(os.fstat(fd).st_ino)
        real(fd)

    monkeypatch.setattr(os, "fsync", recording)
    return inodes


def test_a_new_journal_is_synced_alone_and_the_others_wait_for_their_round(
    tmp_path: Path, synced_files: list[int]
) -> None:
    """A new journal's header is synced at once without syncing every other dirty journal: on a
    busy worker episodes start several times a second, each of which synced all 64 journals."""
    syncer = Syncer(interval_s=0.6)
    busy = [Journal(tmp_path, session=f"busy{i}", episode_id="e", syncer=syncer) for i in range(4)]
    assert _wait_for(lambda: len(set(synced_files)) == 4)  # their headers
    synced_files.clear()
    started = time.monotonic()
    for j in busy:
        j.append_step(action=[1], state=[1])  # dirty, not urgent
    new = Journal(tmp_path, session="new", episode_id="e", syncer=syncer)
    assert _wait_for(lambda: new.path.stat().st_ino in synced_files)
    busy_inodes = {j.path.stat().st_ino for j in busy}
    if time.monotonic() - started < 0.5:  # before the round: only the new one was synced
        assert not busy_inodes & set(synced_files), synced_files
    # New journals keep coming faster than the round: the dirty ones are still synced in it.
    for i in range(12):
        Journal(tmp_path, session=f"more{i}", episode_id="e", syncer=syncer).close()
        time.sleep(0.1)
    assert busy_inodes <= set(synced_files), "the round was starved by urgent syncs"
    for j in [*busy, new]:
        j.close()
    syncer.stop()
