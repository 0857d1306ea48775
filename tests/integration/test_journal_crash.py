"""A SIGKILLed writer loses no step that `append_step` had returned; journals become demos."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from cobalt.cli import main
from dataset.journal import Journal, JournalCommitError, finalize_journals, finish_episode, read_journal
from dataset.robomimic import DemoFileWriter, make_env_args, read_demo_infos, read_demos
from tests.sim_recording import abandon, drive, make_recorder
from worker.engine import VectorEnv
from worker.tasks import get_task

ROOT = Path(__file__).resolve().parents[2]
ENV = make_env_args("cobalt-test")

CHILD = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from dataset.journal import Journal, Syncer
    syncer = Syncer() if sys.argv[2] == "syncer" else None  # the worker's recorder uses one
    j = Journal(sys.argv[1], session="sess", episode_id="ep1", task="lift", operator="alice",
                model_file="<mujoco/>", start_time=1000.0, fsync_interval_s=1.0, syncer=syncer)
    i = 0
    while True:
        j.append_step(action=[i, -i], state=[i, i + 0.5, i * 2.0],
                      obs={"eef_pos": [i * 0.01, 0.0, 0.0], "eef_quat": [1.0, 0.0, 0.0, 0.0],
                           "cam_image": np.full((4, 4, 3), i % 256, np.uint8)},
                      reward=0.0, success=i >= 30, client_sent=1000.0 + i * 0.05,
                      gateway_received=1000.01 + i * 0.05, worker_applied=1000.02 + i * 0.05)
        sys.stdout.write(f"{i}\\n"); sys.stdout.flush()
        i += 1
        time.sleep(0.001)
    """
)


@pytest.mark.parametrize("sync", ["inline", "syncer"])
def test_sigkill_loses_no_returned_step(tmp_path: Path, sync: str) -> None:
    jdir = tmp_path / "journals"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(jdir), sync], stdout=subprocess.PIPE, env=env, text=True
    )
    assert proc.stdout is not None
    seen = -1
    deadline = time.monotonic() + 20
    while seen < 60 and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        seen = int(line)
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    assert seen >= 60, "child did not produce steps"
    [jpath] = list(jdir.glob("*.journal"))

    writer = DemoFileWriter(tmp_path / "demos.hdf5", ENV)
    assert finalize_journals(jdir, writer) == ["demo_0"]
    assert not list(jdir.glob("*.journal"))
    [(_, ep)] = list(read_demos(writer.path))
    n = ep.num_samples
    assert n >= seen + 1  # every step acknowledged before the kill is there (maybe one more)
    np.testing.assert_array_equal(ep.actions[:, 0], np.arange(n))
    np.testing.assert_array_equal(ep.states[:, 2], np.arange(n) * 2.0)
    np.testing.assert_array_equal(ep.obs["cam_image"][:, 0, 0, 0], np.arange(n) % 256)
    np.testing.assert_allclose(ep.worker_applied, 1000.02 + np.arange(n) * 0.05)
    assert ep.interrupted and ep.end_reason == "crash" and ep.success
    assert (ep.operator, ep.task, ep.session, ep.episode_id) == ("alice", "lift", "sess", "ep1")
    assert ep.metrics["completion_time_s"] == pytest.approx(30 * 0.05 + 0.02)
    assert jpath.name == "sess-ep1.journal"


def test_truncated_last_record_is_tolerated(tmp_path: Path) -> None:
    j = Journal(tmp_path, session="s", episode_id="e", fsync_interval_s=None)
    for i in range(5):
        j.append_step(action=[i], state=[i])
    j.close()
    data = j.path.read_bytes()
    j.path.write_bytes(data[:-3])  # torn write of step 4
    ep, ended = read_journal(j.path)
    assert not ended and ep.num_samples == 4 and ep.interrupted
    j.path.write_bytes(data + b"\x10\x00\x00\x00garbage")  # half a header frame after a good tail
    assert read_journal(j.path)[0].num_samples == 5


def test_normal_end_goes_journal_to_demo(tmp_path: Path) -> None:
    writer = DemoFileWriter(tmp_path / "demos.hdf5", ENV)
    j = Journal(
        tmp_path / "j", session="s", episode_id="e2", operator="bob", start_time=0.0, fsync_interval_s=0
    )
    for i in range(12):
        j.append_step(
            action=[0.1 * i], state=[i], obs={"eef_pos": [i, 0, 0]}, worker_applied=0.05 * i, success=i == 11
        )
    name = finish_episode(j, writer, success=True, end_time=0.6, end_reason="success")
    assert name == "demo_0" and not j.path.exists()
    [info] = read_demo_infos(writer.path)
    assert not info.attrs["interrupted"]
    assert info.attrs["end_reason"] == "success" and info.attrs["operator"] == "bob"
    assert info.get("path_length_m") == pytest.approx(11.0)


def test_live_journal_is_not_finalized(tmp_path: Path) -> None:
    writer = DemoFileWriter(tmp_path / "demos.hdf5", ENV)
    j = Journal(tmp_path, session="s", episode_id="live")
    j.append_step(action=[1], state=[1])
    assert finalize_journals(tmp_path, writer) == []  # still locked by its writer
    j.close()
    assert finalize_journals(tmp_path, writer) == ["demo_0"]


def test_crash_between_demo_write_and_unlink_is_not_duplicated(tmp_path: Path) -> None:
    writer = DemoFileWriter(tmp_path / "demos.hdf5", ENV)
    j = Journal(tmp_path, session="s", episode_id="dup")
    j.append_step(action=[1], state=[1])
    path = j.finish(success=True, end_time=1.0)
    ep, ended = read_journal(path)
    assert ended and not ep.interrupted
    writer.append_demo(ep)  # ...and the process dies before deleting the journal
    assert finalize_journals(tmp_path, writer) == ["demo_0"]
    assert len(read_demo_infos(writer.path)) == 1 and not path.exists()


def _leftover(directory: Path, episode_id: str) -> Path:
    j = Journal(directory, session="s", episode_id=episode_id)
    j.append_step(action=[1], state=[1])
    return j.finish(success=True, end_time=1.0)  # the writer died before committing it


def test_a_sweep_in_batches_commits_each_journal_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Journals whose demo already landed (a crash before the unlink) are not written again, whether
    they are in the first batch of a sweep or a later one; the others all become demos."""
    monkeypatch.setattr("dataset.journal.SWEEP_BATCH", 2)
    writer = DemoFileWriter(tmp_path / "demos.hdf5", ENV)
    jdir = tmp_path / "j"
    paths = [_leftover(jdir, f"ep{i}") for i in range(5)]
    for i in (1, 4):  # in batch 1 and batch 3 (sorted by name)
        writer.append_demo(read_journal(paths[i])[0])
    assert sorted(finalize_journals(jdir, writer)) == ["demo_0", "demo_1", "demo_2", "demo_3", "demo_4"]
    ids = [d.attrs["episode_id"] for d in read_demo_infos(writer.path)]
    assert sorted(ids) == [f"ep{i}" for i in range(5)] and not list(jdir.glob("*.journal"))


def test_a_deleted_demo_is_written_again_from_its_journal(tmp_path: Path) -> None:
    """The ids a sweep reads first are checked against the file: a demo deleted from the file while
    its journal was still around comes back from the journal, not lost."""
    writer = DemoFileWriter(tmp_path / "demos.hdf5", ENV)
    path = _leftover(tmp_path / "j", "gone")
    name = writer.append_demo(read_journal(path)[0])
    known = writer.episode_names()
    with h5py.File(writer.path, "a") as f:
        del f["data"][name]
    assert writer.append_demo(read_journal(path)[0], dedupe=True, known=known) == "demo_1"


def test_an_unreadable_demo_file_keeps_every_journal(tmp_path: Path) -> None:
    writer = DemoFileWriter(tmp_path / "demos.hdf5", ENV)
    writer.path.write_bytes(b"not an HDF5 file")
    jdir = tmp_path / "j"
    paths = [_leftover(jdir, f"ep{i}") for i in range(3)]
    with pytest.raises(JournalCommitError, match="3 journal"):
        finalize_journals(jdir, writer)
    assert all(p.exists() for p in paths)
    writer.path.unlink()  # the file is fixed: the next sweep takes them (their locks were let go)
    assert len(finalize_journals(jdir, writer)) == 3


def test_cli_finalize_scores_a_curriculum_tasks_journal(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`cobalt data finalize` measures a recovered journal as the worker would have: a curriculum
    task's demo carries its score."""
    env = VectorEnv(get_task("calib_position"), 1, threads=1)
    rec = make_recorder(tmp_path, env)
    try:
        drive(env, rec, 0, 12, seed=3, session="crashed")
        abandon(rec, 0)  # the worker died: the journal stays, without its end frame
    finally:
        rec.close()
        env.close()
    out = tmp_path / "recovered.hdf5"
    assert main(["data", "finalize", str(tmp_path / "journal"), str(out), "--task", "calib_position"]) == 0
    assert "1 journal(s) finalized" in capsys.readouterr().out
    [(_, ep)] = list(read_demos(out))
    assert ep.interrupted and ep.num_samples == 12
    assert {"score", "targets_reached", "completion"} <= set(ep.metrics)
