"""The worker's demo-writing child process (worker/demo_writer.py): real journals, a real child, real
signals. What an operator would notice is a lost or doubled demo; none is, whatever the child does."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from dataset.robomimic import read_demos
from tests.sim_recording import drive, make_recorder
from worker.demo_writer import DemoWriterError
from worker.engine import VectorEnv
from worker.recorder import Recorder
from worker.tasks import get_task


@pytest.fixture
def env() -> VectorEnv:
    env = VectorEnv(get_task("lift"), 1, threads=1)
    yield env
    env.close()


def _child_pid(rec: Recorder) -> int:
    assert rec._child is not None and rec._child.pid is not None
    return rec._child.pid


def _wait_dead(pid: int) -> None:
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
            with open(f"/proc/{pid}/stat") as f:
                if f.read().split(") ", 1)[1].startswith("Z"):
                    return  # a zombie: dead, not reaped yet
        except (ProcessLookupError, FileNotFoundError):
            return
        time.sleep(0.05)
    raise AssertionError(f"process {pid} still alive")


def _demos(path: Path) -> list[str]:
    return [ep.episode_id for _, ep in read_demos(path)] if path.exists() else []


def test_the_demo_is_written_by_a_child_process_not_the_worker(tmp_path: Path, env: VectorEnv) -> None:
    rec = make_recorder(tmp_path, env)
    try:
        assert _child_pid(rec) != os.getpid()
        drive(env, rec, 0, 12, seed=1)
        future = rec.finish(0, "end")
        assert future is not None and future.result(60) is not None
    finally:
        rec.close()
    assert len(_demos(tmp_path / "lift-test.hdf5")) == 1
    assert not rec.pending_journals()


def test_a_killed_demo_writer_is_replaced_and_no_episode_is_lost(tmp_path: Path, env: VectorEnv) -> None:
    rec = make_recorder(tmp_path, env)
    try:
        drive(env, rec, 0, 12, seed=1, session="a")
        first = rec.finish(0, "end")
        assert first is not None and first.result(60) is not None
        old = _child_pid(rec)
        os.kill(old, signal.SIGKILL)
        _wait_dead(old)
        drive(env, rec, 0, 12, seed=2, session="b", episode=1)
        second = rec.finish(0, "end")
        assert second is not None and second.result(60) is not None
        assert _child_pid(rec) != old
    finally:
        rec.close()
    assert len(_demos(tmp_path / "lift-test.hdf5")) == 2


def test_a_journal_handed_to_a_writer_dying_mid_commit_is_recovered(tmp_path: Path, env: VectorEnv) -> None:
    rec = make_recorder(tmp_path, env, run="a")
    other = make_recorder(tmp_path, env, run="b")  # a second worker sharing the data dir
    try:
        drive(env, rec, 0, 12, seed=3, session="c")
        child = _child_pid(rec)
        os.kill(child, signal.SIGSTOP)  # the child will hold the handed-over journal, stuck
        future = rec.finish(0, "end")
        assert future is not None
        time.sleep(1.0)  # the journal (end frame written) is now the stopped child's
        (journal,) = rec.pending_journals()
        other.sweep()  # the other worker's periodic sweep must not take a journal that is handed over
        other._pool.submit(lambda: None).result(60)
        assert journal.exists() and not _demos(tmp_path / "lift-b.hdf5")
        told: list[dict] = []
        rec.on_episode = lambda _session, _episode, summary: told.append(summary)
        os.kill(child, signal.SIGKILL)  # dies before it wrote the demo: its copy of the lock goes
        assert future.result(60) is None  # not confirmed; the journal stays
        assert [(t["kept"], t["error"].split(":")[0]) for t in told] == [(False, "recording_pending")]
        assert journal.exists()
        rec.sweep()  # the next sweep (a new child) commits it: a normal demo, its end frame is there
        rec._pool.submit(lambda: None).result(60)
    finally:
        rec.close()
        other.close()
    (got,) = [ep for _, ep in read_demos(tmp_path / "lift-a.hdf5")]
    assert not got.interrupted and got.end_reason == "end"
    assert not _demos(tmp_path / "lift-b.hdf5")


def test_a_sink_that_cannot_open_fails_the_recorder_at_its_start(tmp_path: Path, env: VectorEnv) -> None:
    with pytest.raises(DemoWriterError, match="cannot open the demo sink nosuchstore://bucket"):
        make_recorder(tmp_path, env, "nosuchstore://bucket/run")
