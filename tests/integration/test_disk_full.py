"""A full journal disk ends an episode's recording, not the worker: on a real, small filesystem (a
tmpfs mounted for the test; needs root, skipped otherwise) the recorder keeps being driven while
the disk refuses its writes, tells the operator which episodes were not recorded, keeps what it had
written, and records again once there is room."""

from __future__ import annotations

import asyncio
import errno
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from tests.conftest import RedisServer
from tests.integration.conftest import Client, make_platform
from tests.unit.test_recorder_keep import MOVE, drive
from worker.metrics import RECORDING_FAILURES
from worker.recorder import Recorder

MODEL = "<mujoco/>"


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 16 MiB tmpfs: a real filesystem that runs out of space (ENOSPC), like a journal volume."""
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", str(mount)], capture_output=True
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def fill(disk: Path) -> Path:
    """Take every free byte of `disk` with one file; returns it (delete it to make room again)."""
    filler = disk / "filler"
    with open(filler, "wb") as f:
        try:
            while True:
                f.write(b"\0" * 65536)
                f.flush()
        except OSError as exc:
            assert exc.errno == errno.ENOSPC
    return filler


def failures() -> float:
    return RECORDING_FAILURES.labels("lift", "local")._value.get()


def test_a_full_disk_stops_recording_not_driving_and_keeps_what_was_written(small_disk: Path) -> None:
    summaries: list[dict[str, Any]] = []
    rec = Recorder(
        small_disk, "lift", "local", "t", MODEL, {}, 2, on_episode=lambda s, e, d: summaries.append(d)
    )
    before = failures()
    # Episode 0 is being recorded when the disk fills: its steps so far stay, the rest go unrecorded.
    rec.start(0, "full", "ada", "gamepad", 0)
    drive(rec, 0, [MOVE] * 20)
    filler = fill(small_disk)
    drive(rec, 0, [MOVE] * 200)  # journal frames of ~400 bytes: the first of them hits the full disk
    # Episode 1 starts while the disk is full: no journal at all, and no exception either.
    rec.start(1, "later", "bob", "phone", 0)
    drive(rec, 1, [MOVE] * 5)
    for slot in (0, 1):
        future = rec.finish(slot, "end", "1")
        assert future is not None and future.result(timeout=30) is None
    assert [s["kept"] for s in summaries] == [False, False]
    assert all(s["error"] == "recording_failed: No space left on device" for s in summaries), summaries
    assert failures() - before == 2
    # Room again: the next episode records as usual, and the sweep turns episode 0's journal (the
    # steps written before the disk filled) into an interrupted demo.
    filler.unlink()
    rec.start(0, "full", "ada", "gamepad", 1)
    drive(rec, 0, [MOVE] * 10)
    future = rec.finish(0, "end", "1")
    assert future is not None and future.result(timeout=30) == "demo_0"
    assert summaries[-1]["kept"] and "error" not in summaries[-1]
    rec.sweep()
    rec.close()
    with h5py.File(rec.path, "r") as f:
        demos = {
            name: (int(g.attrs["num_samples"]), bool(g.attrs["interrupted"])) for name, g in f["data"].items()
        }
        partial = [g for g in f["data"].values() if g.attrs["interrupted"]]
        assert len(partial) == 1 and partial[0].attrs["session"] == "full"
        kept = partial[0]["actions"][()]  # every step before the fill, and those the last page still took
        assert 20 <= len(kept) < 220 and np.all(kept == MOVE)
    assert sorted(demos.values()) == [(10, False), (len(kept), True)], demos
    assert not list((small_disk / "journal").glob("*.journal"))


def test_an_episode_discarded_after_the_disk_filled_leaves_nothing_for_the_sweep(small_disk: Path) -> None:
    summaries: list[dict[str, Any]] = []
    rec = Recorder(
        small_disk, "lift", "local", "t", MODEL, {}, 1, on_episode=lambda s, e, d: summaries.append(d)
    )
    rec.start(0, "s", "ada", "gamepad", 0)
    drive(rec, 0, [MOVE] * 20)
    filler = fill(small_disk)
    drive(rec, 0, [MOVE] * 200)
    future = rec.finish(0, "discard")
    assert future is not None
    future.result(timeout=30)
    filler.unlink()
    rec.sweep()
    rec.close()
    assert [(s["kept"], s["reason"]) for s in summaries] == [(False, "discard")]
    assert not list((small_disk / "journal").glob("*.journal"))  # the operator's discard holds
    if rec.path.exists():
        with h5py.File(rec.path, "r") as f:
            assert not list(f.get("data", {}))


async def drive_episode(c: Client, steps: int) -> None:
    for k in range(steps):
        await c.pose([0.002 * k, 0.0, 0.0])
        await asyncio.sleep(0.05)
    await c.state_after(c.seq)  # the worker applied the last command: it is alive and ticking


async def test_the_worker_drives_on_through_a_full_disk(redis_server: RedisServer, small_disk: Path) -> None:
    """Through the real gateway and worker: the operator's session outlives the full disk, is told
    its episode was not recorded, and records again once there is room."""
    plat = make_platform(redis_server, COBALT_DATA_DIR=str(small_disk), COBALT_RUN="full")
    try:
        worker = plat.start_basic(2)
        c = await Client.joined(plat.ws_url, device="phone")
        await drive_episode(c, 10)
        filler = fill(small_disk)
        await drive_episode(c, 20)
        await c.send({"type": "end", "success": True})
        end = await c.expect("episode_end", timeout=15)
        assert (end["kept"], end["demo"]) == (False, None)
        assert end["error"] == "recording_failed: No space left on device"
        await drive_episode(c, 10)  # the next episode starts on the full disk: still driven
        filler.unlink()
        await c.send({"type": "end"})
        assert (await c.expect("episode_end", timeout=15))["error"] is not None  # started while full
        await drive_episode(c, 10)
        await c.send({"type": "end"})
        end = await c.expect("episode_end", timeout=15)
        assert end["kept"] and end["demo"] and end["error"] is None
        assert worker.poll() is None
        await c.send({"type": "leave"})
        await c.close()
    finally:
        plat.stop()
