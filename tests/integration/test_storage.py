"""Durable episode storage against a real S3-protocol server on loopback.

moto's server mode (tests/s3_server.py) stands in for AWS S3, MinIO or GCS's S3 interface, with
s3fs/fsspec as the client exactly as a worker in a cluster uses them.
What must hold: every finished episode reaches the store before its journal goes; killing the worker
(even with SIGKILL in the middle of an upload) or restarting the server loses nothing; pull is
idempotent and the pulled file replays exactly from its stored model.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np
import pytest
import redis

from dataset.journal import read_journal
from dataset.robomimic import read_demos
from dataset.storage import list_objects, pull
from protocol import profile
from protocol.keys import user_profile
from tests.s3_server import S3Server
from tests.sim_recording import abandon, drive, make_recorder, record_episodes
from worker.demo_writer import SweptAttempt
from worker.engine import VectorEnv
from worker.scores import swept_recorder
from worker.tasks import get_task

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def s3() -> Iterator[S3Server]:
    server = S3Server()
    yield server
    server.stop()


@pytest.fixture
def bucket(s3: S3Server, monkeypatch: pytest.MonkeyPatch) -> str:
    return s3.bucket(monkeypatch)


def episode_objects(url: str) -> list[str]:
    return [p for p in list_objects(url)[1] if "/episodes/" in p]


def test_episodes_outlive_the_worker_and_pull_is_idempotent(bucket: str, tmp_path: Path) -> None:
    worker_disk = tmp_path / "worker"
    record_episodes(worker_disk, n=3, steps=20, storage_url=bucket)
    assert not list((worker_disk / "journal").glob("*.journal"))  # deleted only once stored
    assert len(episode_objects(bucket)) == 3
    import shutil

    shutil.rmtree(worker_disk)  # the pod and its disk are gone

    out = tmp_path / "pulled.hdf5"
    first = pull(bucket, out, progress=False)
    assert (first["added"], first["skipped"]) == (3, 0)
    with h5py.File(out, "r") as f:
        names = {d: f["data"][d].attrs["episode_id"] for d in f["data"]}
        assert len(f["models"]) == 1  # the model, stored once in the bucket, travelled along
    again = subprocess.run(
        [sys.executable, "-m", "cobalt.cli", "data", "pull", bucket, "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=180,
    )
    assert again.returncode == 0, again.stderr
    assert "0 episode(s) added, 3 already there (3 object(s)" in again.stdout, again.stdout
    with h5py.File(out, "r") as f:
        assert {d: f["data"][d].attrs["episode_id"] for d in f["data"]} == names  # names are stable
        assert int(f["data"].attrs["total"]) == 60

    replay = subprocess.run(
        [sys.executable, "-m", "cobalt.cli", "data", "replay", bucket, "--tolerance", "0"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=180,
        env={**os.environ, "COBALT_CACHE": str(tmp_path / "cache")},
    )
    assert replay.returncode == 0, replay.stdout + replay.stderr  # the CLI takes the URL itself
    assert "largest divergence 0 over 3 demos" in replay.stdout


def test_server_restart_mid_run_loses_nothing(s3: S3Server, bucket: str, tmp_path: Path) -> None:
    env = VectorEnv(get_task("lift"), 1, threads=1)
    rec = make_recorder(tmp_path, env, bucket, store_attempts=2)  # give up fast while it is down
    told: list[tuple[str, dict]] = []
    rec.on_episode = lambda session, _episode, summary: told.append((session, summary))
    try:
        drive(env, rec, 0, 15, seed=1, session="a")
        assert rec.finish(0, "end").result(60) is not None  # stored
        s3.stop()
        for i, session in enumerate(("b", "c")):
            drive(env, rec, 0, 15 + i, seed=2 + i, session=session, episode=1 + i)
            assert rec.finish(0, "end", "1").result(60) is None  # not confirmed: the journal stays
        assert len(list((tmp_path / "journal").glob("*.journal"))) == 2
        # the operators heard at once: recorded, not stored yet, their verdict kept
        assert [(s, t["kept"], t["operator_success"]) for s, t in told] == [
            ("a", True, None), ("b", False, True), ("c", False, True)
        ]
        assert all(t["error"].startswith("recording_pending: ") for _, t in told[1:])
        s3.start()
        rec.sweep()  # the worker's periodic sweep (every ~5 s) retries them
    finally:
        rec.close()
        env.close()
    assert not list((tmp_path / "journal").glob("*.journal"))
    out = tmp_path / "all.hdf5"
    assert pull(bucket, out, progress=False)["added"] == 3
    demos = [ep for _, ep in read_demos(out)]
    assert sorted(ep.num_samples for ep in demos) == [15, 15, 16]
    # the operator's verdict, given at the end, survived the failed uploads with the journal
    assert sorted(ep.metrics.get("operator_success", -1) for ep in demos) == [-1, 1.0, 1.0]
    assert all("_cobalt_extra_metrics" not in ep.extra_attrs for ep in demos)


def test_a_scored_attempt_stored_late_is_scored_and_reaches_the_profile(
    s3: S3Server, bucket: str, tmp_path: Path, redis_url: str
) -> None:
    """A curriculum attempt whose demo the store could not take at its end (the operator heard
    `recording_pending`) counts once a sweep stores it: the demo carries its score, the operator's
    profile the attempt. A journal cut off by a dead worker is stored too, but is no attempt."""
    client = redis.Redis.from_url(redis_url)
    task = get_task("calib_position")
    env = VectorEnv(task, 1, threads=1)
    heard: list[SweptAttempt] = []
    to_profile = swept_recorder(client, task.name)

    def on_swept(attempt: SweptAttempt) -> None:
        heard.append(attempt)
        to_profile(attempt)

    rec = make_recorder(tmp_path, env, bucket, store_attempts=2, on_swept_attempt=on_swept)
    told: list[dict] = []
    rec.on_episode = lambda _session, _episode, summary: told.append(summary)
    try:
        s3.stop()
        drive(env, rec, 0, 20, seed=1, session="a")
        assert rec.finish(0, "end").result(60) is None  # not stored: the journal stays
        assert told[0]["kept"] is False and told[0]["error"].startswith("recording_pending: ")
        dead = make_recorder(tmp_path, env, bucket, store_attempts=2, on_swept_attempt=on_swept)
        drive(env, dead, 0, 12, seed=2, session="b", episode=1)
        abandon(dead, 0)  # the worker is killed mid-episode
        dead.drain_s = 0.0  # gone: it does not wait for the store
        dead.close()
        assert not heard and not client.exists(user_profile("ada"))  # nothing counted while pending
        s3.start()
        rec.sweep()
    finally:
        rec.close()  # waits for the sweep
        env.close()
    assert [(a.user, a.device, a.reason) for a in heard] == [("ada", "test", "end")]
    # the operator heard at the episode's end the score the sweep stored (their page shows it)
    assert told[0]["metrics"]["score"] == heard[0].metrics["score"]
    entry = profile.decode_profile(client.hgetall(user_profile("ada")))[(task.name, "test")]
    assert entry.attempts == 1 and entry.last == heard[0].metrics["score"]
    out = tmp_path / "all.hdf5"
    assert pull(bucket, out, progress=False)["added"] == 2
    demos = {ep.session: ep for _, ep in read_demos(out)}
    # both demos are scored, as a commit at the episode's end would have scored them
    assert demos["a"].metrics["score"] == heard[0].metrics["score"] and "score" in demos["b"].metrics
    assert demos["b"].interrupted and not demos["a"].interrupted


class StallingProxy:
    """A TCP forwarder to the S3 server that forwards only the first half of the first request chunk
    whose bytes contain `marker` and then holds the connection: the client is mid-upload forever."""

    def __init__(self, upstream: int, marker: bytes) -> None:
        self.upstream, self.marker = upstream, marker
        self.stalled = threading.Event()
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self._conns: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self.sock.accept()
            except OSError:
                return
            up = socket.create_connection(("127.0.0.1", self.upstream))
            self._conns += [client, up]
            threading.Thread(target=self._pump, args=(up, client, False), daemon=True).start()
            threading.Thread(target=self._pump, args=(client, up, True), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket, watch: bool) -> None:
        try:
            while data := src.recv(65536):
                if watch and (self.stalled.is_set() or self.marker in data):
                    if not self.stalled.is_set():
                        dst.sendall(data[: len(data) // 2])
                        self.stalled.set()
                    continue  # swallow the rest: the upload never completes
                dst.sendall(data)
        except OSError:
            pass

    def close(self) -> None:
        self.sock.close()
        for c in self._conns:
            c.close()


CHILD = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    from tests.sim_recording import record_episodes
    record_episodes(Path(sys.argv[1]), n=1, steps=20, storage_url=sys.argv[2])
    """
)


def test_sigkill_mid_upload_then_a_restarted_worker_stores_the_episode(
    s3: S3Server, bucket: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    proxy = StallingProxy(s3.port, marker=b"/episodes/")
    try:
        env = {
            **os.environ,
            "PYTHONPATH": str(ROOT),
            "COBALT_STORAGE_OPTIONS": json.dumps(s3.options(proxy.port)),
        }
        child = subprocess.Popen(
            [sys.executable, "-c", CHILD, str(tmp_path), bucket],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
        try:
            if not proxy.stalled.wait(120):
                out = child.communicate(timeout=5)[0] if child.poll() is not None else b""
                pytest.fail(f"the worker never started uploading its episode: {out.decode()[-2000:]}")
            child.send_signal(signal.SIGKILL)  # in the middle of the episode's PUT
            child.wait(10)
        finally:
            if child.poll() is None:
                child.kill()
    finally:
        proxy.close()
    journals = list((tmp_path / "journal").glob("*.journal"))
    assert len(journals) == 1, "an unconfirmed upload must leave the journal"
    recorded, ended = read_journal(journals[0])
    assert ended and recorded.num_samples == 20
    assert episode_objects(bucket) == []  # the half-sent object never appeared

    # The restarted worker (same data dir: the pod's volume) finalizes the journal on start-up.
    env2 = VectorEnv(get_task("lift"), 1, threads=1)
    rec = make_recorder(tmp_path, env2, bucket)
    rec.close()
    env2.close()
    assert not list((tmp_path / "journal").glob("*.journal"))
    assert len(episode_objects(bucket)) == 1
    out = tmp_path / "pulled.hdf5"
    pull(bucket, out, progress=False)
    ((_, got),) = list(read_demos(out))
    assert got.episode_id == recorded.episode_id
    assert np.array_equal(got.actions, recorded.actions) and np.array_equal(got.states, recorded.states)


def test_shutdown_keeps_retrying_until_the_server_is_back(s3: S3Server, bucket: str, tmp_path: Path) -> None:
    env = VectorEnv(get_task("lift"), 1, threads=1)
    rec = make_recorder(tmp_path, env, bucket, store_attempts=1)
    rec.drain_s = 60.0
    drive(env, rec, 0, 12, seed=3, session="d")
    s3.stop()
    try:
        closing = threading.Thread(target=rec.close)  # SIGTERM: the worker drains and exits
        closing.start()
        closing.join(3)
        assert closing.is_alive(), "close must not give up while an episode is unstored"
        assert len(rec.pending_journals()) == 1
    finally:
        s3.start()
    closing.join(60)
    env.close()
    assert not closing.is_alive() and rec.pending_journals() == []
    assert len(episode_objects(bucket)) == 1
