"""EpisodeStore and pull on a local directory (file://): atomic objects, idempotent merge, typed errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dataset.episode import Episode
from dataset.model import StoredModel
from dataset.robomimic import DemoFileWriter, make_env_args, read_demo_infos, read_demos
from dataset.storage import EpisodeStore, StorageError, pull

ENV = make_env_args("lift", env_kwargs={"substeps": 25})
MODEL = StoredModel(b"not really an mjb, but bytes all the same", "<mujoco/>", {}, {"mujoco": "x"})


def episode(i: int, n: int = 5) -> Episode:
    rng = np.random.default_rng(i)
    return Episode(
        actions=rng.normal(size=(n, 7)),
        states=rng.normal(size=(n, 9)),
        obs={"robot0_eef_pos": rng.normal(size=(n, 3))},
        task="lift",
        operator=f"op{i}",
        episode_id=f"ep{i}",
        start_time=1_700_000_000.0 + i,
        end_time=1_700_000_010.0 + i,
        model=MODEL,
        targets={"pos": rng.normal(size=(n, 3))},
        metrics={"path_length_m": float(i)},
    )


def test_objects_are_complete_files_and_pull_merges_once(tmp_path: Path) -> None:
    store_dir = tmp_path / "store"
    store = EpisodeStore(f"file://{store_dir}", ENV)
    keys = [store.put(episode(i)) for i in range(3)]
    assert keys[0].startswith("episodes/lift/20231114T221320Z-")
    assert not list(store_dir.rglob("*.tmp"))  # written under a temporary name, then renamed
    assert len(list((store_dir / "models").glob("*.mjb"))) == 1  # the model once, not per episode
    store.put(episode(1))  # a retried put rewrites the same object
    assert len(list((store_dir / "episodes").rglob("*.hdf5"))) == 3

    out = tmp_path / "merged.hdf5"
    assert pull(str(store_dir), out, progress=False) == {"objects": 3, "added": 3, "skipped": 0}
    assert pull(f"file://{store_dir}", out, progress=False)["added"] == 0
    got = list(read_demos(out, with_model=True))
    assert [ep.operator for _, ep in got] == ["op0", "op1", "op2"]  # start-time order
    assert all(ep.model is not None and ep.model.mjb == MODEL.mjb for _, ep in got)
    assert np.array_equal(got[1][1].targets["pos"], episode(1).targets["pos"])
    assert got[2][1].metrics["path_length_m"] == 2.0

    # A whole robomimic file (a cobalt up data dir) pulls the same way; known episodes are skipped.
    local = tmp_path / "updir" / "lift-run.hdf5"
    local.parent.mkdir()
    w = DemoFileWriter(local, ENV)
    for i in (2, 3):
        w.append_demo(episode(i))
    assert pull(str(local.parent), out, progress=False)["added"] == 1
    assert [d.name for d in read_demo_infos(out)] == ["demo_0", "demo_1", "demo_2", "demo_3"]


def test_a_store_that_keeps_failing_raises_after_its_attempts(tmp_path: Path) -> None:
    blocker = tmp_path / "file-not-dir"
    blocker.write_text("x")  # the store root is a file: every write fails
    sleeps: list[float] = []
    store = EpisodeStore(str(blocker / "sub"), ENV, attempts=3, sleep=sleeps.append)
    with pytest.raises(StorageError, match="after 3 attempts"):
        store.put(episode(0))
    assert len(sleeps) == 2  # backoff between attempts


def test_sweep_tries_every_journal_and_keeps_those_it_could_not_store(tmp_path: Path) -> None:
    from dataset.journal import Journal, JournalCommitError, finalize_journals

    jdir = tmp_path / "journal"
    for i in range(2):
        j = Journal(jdir, session=f"s{i}", episode_id=f"ep{i}", task="lift", start_time=1.7e9 + i)
        for k in range(3):
            j.append_step(action=np.zeros(7), state=np.full(4, k), obs={"p": np.zeros(3)})
        j.finish(success=False, end_time=1.7e9 + 5)
    root = tmp_path / "store"
    root.write_text("not a directory yet")  # the store is unusable
    down = EpisodeStore(str(root), ENV, attempts=1)
    with pytest.raises(JournalCommitError, match="2 journal"):
        finalize_journals(jdir, down, metrics_fn=None)
    assert len(list(jdir.glob("*.journal"))) == 2
    root.unlink()  # the store is back
    names = finalize_journals(jdir, EpisodeStore(str(root), ENV), metrics_fn=None)
    assert len(names) == 2 and not list(jdir.glob("*.journal"))
