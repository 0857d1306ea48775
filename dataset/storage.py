"""Durable storage of finished episodes at an fsspec URL, and pulling them into one robomimic file.

A worker's disk is ephemeral in a cluster; what must survive is each finished episode. `EpisodeStore`
writes every episode as **one self-contained object**: a robomimic-layout HDF5 file with a single
`data/demo_0` (steps, attributes, metrics, `env_args`) whose `model_hash` names the exact compiled
model, stored once per distinct model next to the episodes:

    <url>/episodes/<task>/<start UTC yyyymmddTHHMMSSZ>-<episode_id>.hdf5
    <url>/models/<sha256>.mjb  and  <sha256>.json       (dataset.model.StoredModel)

Any fsspec URL works: `file:///data/cobalt` or a bare path, `s3://bucket/prefix` (s3fs; credentials
and endpoint from the usual AWS environment or `storage_options`), `gs://` (gcsfs), `az://` (adlfs).

Writes are atomic: an object store publishes an object only when its upload completes (single PUT
or multipart completion), and a local path is written to a temporary name, fsynced and renamed.
Each put is confirmed (the stored size is read back) and retried with exponential backoff; if it
still fails, `put` raises, and the caller (the journal commit) keeps the journal, so a later sweep,
by this worker or any other sharing the journal directory, uploads it again. The object name
depends only on the episode, so a retry after an unconfirmed success overwrites the same object
with the same bytes, and `pull` deduplicates by `episode_id` anyway.

`pull(url, out)` merges every robomimic file under `url` (episode objects, or whole files such as a
local `cobalt up` data dir holds) into `out`, skipping episodes `out` already holds: pulling twice
adds nothing and existing demo names never change.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import re
import time
import uuid
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from tqdm import tqdm

from dataset.episode import Episode
from dataset.model import MODELS_GROUP, StoredModel
from dataset.robomimic import DemoFileWriter, _read_demo, _write_demo, sorted_demo_names
from protocol.backoff import Backoff

log = logging.getLogger("cobalt.dataset.storage")
EPISODES = "episodes"
MODELS = "models"
_ID_IN_NAME = re.compile(r"-([0-9A-Za-z_.]+)\.hdf5$")
_SAFE = re.compile(r"[^A-Za-z0-9_.-]")
PULL_BATCH = 32  # objects fetched concurrently per round trip by pull


class StorageError(OSError):
    """An episode could not be stored durably (after retries); its journal must stay."""


def storage_options_from_env(env: Mapping[str, str] | None = None) -> dict[str, Any]:
    """`COBALT_STORAGE_OPTIONS` (JSON object) as fsspec storage options, e.g. {"endpoint_url": ...}."""
    raw = (os.environ if env is None else env).get("COBALT_STORAGE_OPTIONS", "")
    if not raw:
        return {}
    opts = json.loads(raw)
    if not isinstance(opts, dict):
        raise ValueError("COBALT_STORAGE_OPTIONS must be a JSON object")
    return opts


def is_url(target: str | os.PathLike) -> bool:
    return "://" in os.fspath(target)


def open_fs(url: str, storage_options: Mapping[str, Any] | None = None) -> tuple[Any, str]:
    """(filesystem, root path without protocol) for an fsspec URL or a local path."""
    import fsspec

    opts = dict(storage_options if storage_options is not None else storage_options_from_env())
    fs, root = fsspec.core.url_to_fs(os.fspath(url), skip_instance_cache=True, **opts)
    return fs, root.rstrip("/")


def _is_local(fs: Any) -> bool:
    return "file" in (fs.protocol if isinstance(fs.protocol, tuple) else (fs.protocol,))


def episode_bytes(ep: Episode, env_args: Mapping[str, Any]) -> bytes:
    """One episode as a self-contained robomimic HDF5 file (in memory): `data/demo_0`, env_args; the
    model is referenced by `model_hash` (stored once per model, not per episode)."""
    buf = io.BytesIO()
    ref = Episode(**{**ep.__dict__, "model": None})  # the model travels as its own object
    with h5py.File(buf, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps(dict(env_args))
        data.attrs["total"] = ep.num_samples
        _write_demo(data, "demo_0", ref, None)
    return buf.getvalue()


def episode_key(ep: Episode) -> str:
    """`episodes/<task>/<start time>-<episode_id>.hdf5`: sorts by start time, unique per episode."""
    start = ep.start_time if np.isfinite(ep.start_time) else 0.0
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(start))
    return f"{EPISODES}/{_SAFE.sub('_', ep.task or 'task')}/{stamp}-{_SAFE.sub('_', ep.episode_id)}.hdf5"


class EpisodeStore:
    """Puts finished episodes at an fsspec URL; a drop-in for `DemoFileWriter` in the journal commit."""

    def __init__(
        self,
        url: str,
        env_args: Mapping[str, Any],
        *,
        storage_options: Mapping[str, Any] | None = None,
        attempts: int = 6,
        backoff: Backoff | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.url = url
        self.env_args = dict(env_args)
        self.fs, self.root = open_fs(url, storage_options)
        self.attempts = max(1, attempts)
        self._backoff = backoff or Backoff(base=0.25, cap=8.0)
        self._sleep = sleep
        self._models_confirmed: set[str] = set()

    def _path(self, key: str) -> str:
        return f"{self.root}/{key}"

    def _write_atomic(self, path: str, payload: bytes) -> None:
        if _is_local(self.fs):
            final = Path(path)
            final.parent.mkdir(parents=True, exist_ok=True)
            tmp = final.parent / f".{final.name}.{uuid.uuid4().hex}.tmp"
            try:
                with open(tmp, "wb") as fh:
                    fh.write(payload)
                    fh.flush()
                    os.fsync(fh.fileno())
                os.replace(tmp, final)
            finally:
                tmp.unlink(missing_ok=True)
            dfd = os.open(final.parent, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        else:
            self.fs.pipe_file(path, payload)  # the object appears only once the upload completes

    def _confirmed(self, path: str, size: int) -> bool:
        self.fs.invalidate_cache(path)
        try:
            return int(self.fs.info(path)["size"]) == size
        except FileNotFoundError:
            return False

    def _put(self, path: str, payload: bytes) -> None:
        """Write, confirm, retry with backoff; StorageError after `attempts` failures."""
        last: BaseException | None = None
        for attempt in range(self.attempts):
            try:
                self._write_atomic(path, payload)
                if self._confirmed(path, len(payload)):
                    self._backoff.reset()
                    return
                last = StorageError(f"{path}: stored size differs from {len(payload)} bytes")
            except Exception as exc:  # network, auth, server errors: all retried, then reported
                last = exc
            if attempt + 1 < self.attempts:
                delay = self._backoff.next()
                log.warning("storing %s failed (%s); retry %d in %.2f s", path, last, attempt + 1, delay)
                self._sleep(delay)
        raise StorageError(f"could not store {path} at {self.url} after {self.attempts} attempts: {last}")

    def put_model(self, model: StoredModel) -> str:
        key = model.sha256
        if key in self._models_confirmed:
            return key
        mjb_path = self._path(f"{MODELS}/{key}.mjb")
        try:
            present = self._confirmed(mjb_path, len(model.mjb))
        except Exception:  # unreachable store: _put below retries and reports
            present = False
        if not present:
            self._put(self._path(f"{MODELS}/{key}.json"), model.meta_json().encode())
            self._put(mjb_path, model.mjb)  # last: its presence means both are stored
        self._models_confirmed.add(key)
        return key

    def put(self, ep: Episode) -> str:
        """Store `ep` (and its model, once) durably; returns the object key. Raises StorageError."""
        if ep.model is not None:
            self.put_model(ep.model)
        key = episode_key(ep)
        self._put(self._path(key), episode_bytes(ep, self.env_args))
        return key

    def append_demo(
        self, episode: Episode, *, dedupe: bool = False, known: Mapping[str, str] | None = None
    ) -> str:
        """`DemoFileWriter`'s interface: storing is idempotent, so `dedupe` needs no work here."""
        return self.put(episode)

    def episode_names(self) -> None:
        """`DemoFileWriter`'s interface: nothing to read ahead (an episode's key names it)."""
        return None


# ---------------------------------------------------------------- reading and pulling


def _read_file(payload: bytes) -> tuple[dict, list[Episode], dict[str, StoredModel]]:
    """(env_args, episodes, models embedded in the file) of a robomimic HDF5 file's bytes."""
    from dataset.model import read_model

    with h5py.File(io.BytesIO(payload), "r") as f:
        env_args = json.loads(f["data"].attrs.get("env_args", "{}"))
        eps = [_read_demo(f["data"][nm]) for nm in sorted_demo_names(f["data"])]
        models = {k: read_model(f, k) for k in f.get(MODELS_GROUP, {})}
    return env_args, eps, models


def list_objects(url: str, storage_options: Mapping[str, Any] | None = None) -> tuple[Any, list[str]]:
    """(filesystem, sorted paths of every .hdf5 under url); a url naming one file lists that file."""
    fs, root = open_fs(url, storage_options)
    fs.invalidate_cache()
    if fs.isfile(root):
        return fs, [root]
    paths = [p for p in fs.find(root) if p.endswith(".hdf5") and not Path(p).name.startswith(".")]
    return fs, sorted(paths, key=lambda p: (Path(p).name, p))


def _store_root(fs: Any, path: str) -> str:
    """The store root of an episode object path (`<root>/episodes/<task>/<name>`), else its folder."""
    parts = path.split("/")
    if len(parts) >= 3 and parts[-3] == EPISODES:
        return "/".join(parts[:-3])
    return "/".join(parts[:-1])


def _existing_ids(out: Path) -> set[str]:
    if not out.exists():
        return set()
    from dataset.robomimic import read_demo_infos

    return {str(d.attrs.get("episode_id", "")) for d in read_demo_infos(out)}


def pull(
    url: str,
    out: str | os.PathLike,
    *,
    storage_options: Mapping[str, Any] | None = None,
    progress: bool | None = None,
) -> dict[str, int]:
    """Merge every episode under `url` into the robomimic file `out`, with its models; idempotent.
    Returns {"objects", "added", "skipped"}."""
    out = Path(out)
    fs, paths = list_objects(url, storage_options)
    have = _existing_ids(out)
    stats = {"objects": len(paths), "added": 0, "skipped": 0}
    models: dict[str, StoredModel | None] = {}

    def model_for(path: str, key: str, embedded: dict[str, StoredModel]) -> StoredModel | None:
        if key in embedded:
            return embedded[key]
        if key not in models:
            base = f"{_store_root(fs, path)}/{MODELS}/{key}"
            try:
                models[key] = StoredModel.from_parts(
                    fs.cat_file(f"{base}.mjb"), fs.cat_file(f"{base}.json").decode()
                )
            except FileNotFoundError:
                log.warning("model %s of %s is not in the store; the demo keeps only its hash", key, path)
                models[key] = None
        return models[key]

    def episodes() -> Iterator[Episode]:
        todo = []
        for path in paths:
            m = _ID_IN_NAME.search(path)
            if m and m.group(1) in have:
                stats["skipped"] += 1  # known by name: not even downloaded
            else:
                todo.append(path)
        bar = tqdm(
            total=len(todo), desc="pull", unit="obj", disable=None if progress is None else not progress
        )
        try:
            for i in range(0, len(todo), PULL_BATCH):
                batch = todo[i : i + PULL_BATCH]
                blobs = (
                    fs.cat(batch, on_error="raise") if len(batch) > 1 else {batch[0]: fs.cat_file(batch[0])}
                )
                for path in batch:  # concurrent GETs (s3fs, gcsfs), applied in name order
                    env_args, eps, embedded = _read_file(blobs[path])
                    state["env_args"] = state["env_args"] or env_args
                    for ep in eps:
                        if ep.episode_id in have:
                            stats["skipped"] += 1
                            continue
                        if ep.model_hash:
                            ep.model = model_for(path, ep.model_hash, embedded)
                        have.add(ep.episode_id)
                        stats["added"] += 1
                        yield ep
                    bar.update(1)
        finally:
            bar.close()

    state: dict[str, Any] = {"env_args": None}
    gen = episodes()
    first = next(gen, None)
    if first is None:
        return stats
    writer = DemoFileWriter(out, state["env_args"] or {})

    def chain() -> Iterator[Episode]:
        yield first
        yield from gen

    writer.append_new(chain())
    return stats


def cached_pull(url: str, cache_dir: str | os.PathLike | None = None, progress: bool | None = None) -> Path:
    """A local robomimic file holding everything at `url`, refreshed incrementally on each call
    (`$COBALT_CACHE` or ~/.cache/cobalt/pulls/<sha1(url)>.hdf5): lets every `cobalt data` command
    take a storage URL."""
    root = Path(cache_dir or os.environ.get("COBALT_CACHE") or Path.home() / ".cache" / "cobalt") / "pulls"
    root.mkdir(parents=True, exist_ok=True)
    out = root / f"{hashlib.sha1(url.encode()).hexdigest()[:16]}.hdf5"
    pull(url, out, progress=progress)
    return out
