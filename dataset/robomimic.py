"""robomimic-layout HDF5 demonstration files: writer, reader and mask helpers.

Layout (robomimic docs/datasets/overview.md, plus Cobalt's extras, which robomimic ignores):

    data                      attrs: total (Σ num_samples), env_args (JSON {env_name, type, env_kwargs}),
                              next_demo (the N the next appended demo gets)
    data/demo_N               N = 0, 1, 2 … in finish order
        attrs: num_samples, model_file (MJCF XML), model_hash, operator, device, task, region,
               session, episode_id, start_time, end_time, success, interrupted, end_reason,
               metric_<name>
        actions (T,A) float64 · states (T,D) float64 · rewards (T,) · dones (T,) (last step 1)
        obs/<key> (T,…) · next_obs/<key> (obs shifted by one, last row repeated)
        timestamps/{client_sent, gateway_received, worker_applied} (T,) float64 seconds
        targets/{pos, quat, gripper} · raw_actions (T,K) · successes (T,) bool   (optional)
    mask/<filter_key>         array of demo names, dtype 'S' (as robomimic writes them)
    models/<sha256>           uint8: the exact compiled model (MJB), attrs meta (JSON: mjcf, assets,
                              versions); demos name theirs by `model_hash` (dataset.model)

docs/data.md describes every key and convention.

Several worker processes append to one file: every open of the file goes through an advisory
`fcntl.flock` on `<file>.lock` (exclusive to write, shared to read), held across open-append-close,
so demo numbering and `total` stay right and HDF5 never sees two writers.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import json
import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from tqdm import tqdm

from dataset.episode import Episode
from dataset.model import ModelMissingError, StoredModel, read_model, write_model

METRIC_PREFIX = "metric_"
_META_ATTRS = ("operator", "device", "task", "region", "session", "episode_id", "end_reason", "model_hash")
_TS_KEYS = ("client_sent", "gateway_received", "worker_applied")


def make_env_args(env_name: str, env_type: int = 2, env_kwargs: Mapping | None = None) -> dict:
    """The `data.attrs['env_args']` dict under the keys robomimic's code reads (`env_utils.get_env_type`
    reads `type`; its `EnvGym.serialize()` writes the same three keys; only its overview doc says
    `env_type`). EnvType is an int (1 robosuite, 2 gym, 3 ig); the default 2 (gym) is what Isaac Lab
    writes too. robomimic builds an env from it only for rollouts, which need an env of that name
    registered on the training side."""
    return {"env_name": env_name, "type": int(env_type), "env_kwargs": dict(env_kwargs or {})}


@contextlib.contextmanager
def file_lock(path: str | os.PathLike, exclusive: bool = True) -> Iterator[None]:
    """Advisory lock on `<path>.lock`, released by the kernel if the holder dies."""
    lock_path = f"{os.fspath(path)}.lock"
    fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def _demo_index(name: str) -> int:
    return int(name.split("_", 1)[1])


def sorted_demo_names(data: h5py.Group) -> list[str]:
    """demo_0, demo_1, … in numeric (finish) order, not lexicographic."""
    return sorted((k for k in data if k.startswith("demo_")), key=_demo_index)


def next_demo_index(data: h5py.Group) -> int:
    """The N of the next `demo_N`: `data.attrs['next_demo']`, one name lookup, where it is there and
    free; otherwise one past the highest demo (a scan of every name: a file written before the
    attribute, or by another tool that did not keep it). Listing the names on every append made a
    demo's commit grow with the file (docs/benchmarks.md)."""
    kept = data.attrs.get("next_demo")
    if kept is not None and f"demo_{int(kept)}" not in data:
        return int(kept)
    names = sorted_demo_names(data)
    return _demo_index(names[-1]) + 1 if names else 0


def _demo_of(data: h5py.Group, episode_id: str, known: Mapping[str, str] | None) -> str | None:
    """The demo holding `episode_id`: the one `known` names (read beforehand) or, without it, the
    file's own ids; checked against the file (a demo deleted since is not there)."""
    name = (known if known is not None else _episode_names(data)).get(episode_id)
    if name is None or name not in data:
        return None
    return name if _attr_value(data[name].attrs.get("episode_id", "")) == episode_id else None


def _episode_names(data: h5py.Group) -> dict[str, str]:
    return {str(_attr_value(data[nm].attrs.get("episode_id", ""))): nm for nm in sorted_demo_names(data)}


def _attr_value(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode("utf-8")
    if isinstance(v, np.generic):
        return v.item()
    return v


# A demo is ~22 small datasets and ~30 attributes: h5py's high-level calls spent as long in Python
# (dtype guessing, property lists built per call, an exists-check per attribute) as HDF5 spent
# writing them. The same objects through h5py's low-level API, with the property list and types made
# once, take half the time (docs/benchmarks.md); what lands in the file is the same (types, shapes,
# values, no timestamps), except that small arrays use HDF5's compact layout (data inside the
# dataset's header, read the same way by every reader).
_COMPACT_MAX_BYTES = 32 * 1024  # HDF5 allows 64 KiB in a header; room for the rest of it
_SCALAR = h5py.h5s.create(h5py.h5s.SCALAR)
_STR = h5py.h5t.py_create(h5py.string_dtype(), logical=True)  # what h5py stores a str attribute as


def _dcpl(compact: bool) -> h5py.h5p.PropDCID:
    dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    dcpl.set_obj_track_times(False)  # as h5py's create_dataset: a file's bytes depend on its content only
    if compact:
        dcpl.set_layout(h5py.h5d.COMPACT)
    return dcpl


_DCPL = {compact: _dcpl(compact) for compact in (False, True)}


@functools.lru_cache(maxsize=64)
def _type_of(dtype: np.dtype) -> h5py.h5t.TypeID:
    """The HDF5 type h5py stores a numeric dtype as, made once per dtype (a demo asks ~50 times, and
    making one costs more than writing a small attribute)."""
    return h5py.h5t.py_create(dtype, logical=True)


def _dataset(parent: h5py.Group, key: str, arr: np.ndarray) -> None:
    """`parent.create_dataset(key, data=arr)` for a numeric array, in h5py's low-level calls."""
    arr = np.asarray(arr, order="C")  # as h5py does (a 0-d array stays a scalar dataset)
    if arr.dtype.kind not in "biuf":
        parent.create_dataset(key, data=arr)
        return
    dcpl = _DCPL[arr.nbytes <= _COMPACT_MAX_BYTES]
    space = h5py.h5s.create_simple(arr.shape)
    dset = h5py.h5d.create(parent.id, key.encode(), _type_of(arr.dtype), space, dcpl=dcpl)
    dset.write(h5py.h5s.ALL, h5py.h5s.ALL, arr)


def _set_attrs(group: h5py.Group, attrs: Mapping[str, Any]) -> None:
    """`group.attrs[k] = v` on a new group: str, bool, int and float in low-level calls (stored as h5py
    stores them: UTF-8 variable-length string, its bool enum, int64, float64), anything else through
    h5py."""
    for key, value in attrs.items():
        if isinstance(value, str):
            h5py.h5a.create(group.id, key.encode(), _STR, _SCALAR).write(np.array(value, dtype=_STR.dtype))
        elif isinstance(value, int | float):  # a bool too: h5py's enum of it, as attrs[k] = v stores it
            arr = np.array(value)
            h5py.h5a.create(group.id, key.encode(), _type_of(arr.dtype), _SCALAR).write(arr)
        else:
            group.attrs[key] = value


def _write_demo(data: h5py.Group, name: str, ep: Episode, compression: str | None) -> None:
    if ep.model is not None:
        write_model(data.file, ep.model)
    g = data.create_group(name)
    n = ep.num_samples
    _set_attrs(g, {
        "num_samples": n, "model_file": ep.model_file, **{a: getattr(ep, a) for a in _META_ATTRS},
        "start_time": float(ep.start_time), "end_time": float(ep.end_time), "success": bool(ep.success),
        "interrupted": bool(ep.interrupted), **{METRIC_PREFIX + k: float(v) for k, v in ep.metrics.items()},
        **ep.extra_attrs,
    })  # fmt: skip

    def ds(parent: h5py.Group, key: str, arr: np.ndarray) -> None:
        if compression is not None and arr.ndim >= 3:
            parent.create_dataset(key, data=arr, compression=compression)
        else:
            _dataset(parent, key, arr)

    ds(g, "actions", ep.actions)
    ds(g, "states", ep.states)
    rewards = np.zeros(n) if ep.rewards is None else np.asarray(ep.rewards, dtype=np.float64)
    ds(g, "rewards", rewards)
    dones = np.zeros(n, dtype=np.int64)
    if n:
        dones[-1] = 1
    ds(g, "dones", dones)
    obs, nxt = g.create_group("obs"), g.create_group("next_obs")
    for k, v in ep.obs.items():
        ds(obs, k, v)
        ds(nxt, k, np.concatenate([v[1:], v[-1:]]) if n else v)
    ts = g.create_group("timestamps")
    for k in _TS_KEYS:
        v = getattr(ep, k)
        ds(ts, k, np.full(n, np.nan) if v is None else np.asarray(v, dtype=np.float64))
    if ep.targets:
        tg = g.create_group("targets")
        for k, v in ep.targets.items():
            ds(tg, k, v)
    if ep.raw_actions is not None:
        ds(g, "raw_actions", np.asarray(ep.raw_actions))
    if ep.successes is not None:
        ds(g, "successes", np.asarray(ep.successes, dtype=bool))


class DemoFileWriter:
    """Appends episodes to one robomimic HDF5 file, safely across processes.

    Each `append_demo` takes the lock, opens the file, writes one demo, updates `total`, closes and
    releases: nothing stays open between demos, so a crash can only hurt the demo being written.
    """

    def __init__(self, path: str | os.PathLike, env_args: Mapping[str, Any], compression: str | None = None):
        self.path = Path(path)
        self.env_args = dict(env_args)
        self.compression = compression  # applied to (T,H,W,C)-like datasets only (images)

    def _open(self) -> h5py.File:
        f = h5py.File(self.path, "a")
        if "data" not in f:
            data = f.create_group("data")
            data.attrs["total"] = 0
            data.attrs["env_args"] = json.dumps(self.env_args)
        return f

    def _append(self, data: h5py.Group, episode: Episode) -> str:
        """Write `episode` as the next demo, keep `total` and `next_demo`; returns its name."""
        index = next_demo_index(data)
        name = f"demo_{index}"
        _write_demo(data, name, episode, self.compression)
        data.attrs["total"] = int(data.attrs.get("total", 0)) + episode.num_samples
        data.attrs["next_demo"] = index + 1
        return name

    def append_demo(
        self, episode: Episode, *, dedupe: bool = False, known: Mapping[str, str] | None = None
    ) -> str:
        """Write `episode` as the next `demo_N` and return its name. With `dedupe`, an existing demo
        with the same `episode_id` is kept and its name returned (journal recovery after a crash
        between writing the demo and deleting the journal): looked up in `known` (`episode_names()`,
        read by a sweep once for all its journals) where given, else by reading every demo's id."""
        with file_lock(self.path, exclusive=True), self._open() as f:
            data = f["data"]
            existing = _demo_of(data, episode.episode_id, known) if dedupe else None
            if existing is not None:
                return existing
            name = self._append(data, episode)
            f.flush()
            return name

    def episode_names(self) -> dict[str, str]:
        """Demo names by episode id (opens every demo: a sweep reads them once, not per journal)."""
        if not self.path.exists():
            return {}
        with open_dataset(self.path) as f:
            return _episode_names(f["data"]) if "data" in f else {}

    def append_new(self, episodes: Iterable[Episode]) -> list[str]:
        """Append, in order, the episodes whose `episode_id` the file does not hold yet, in one open
        of the file (the ids are read once); returns the new demo names. Idempotent: a second call
        with the same episodes appends nothing, and existing demos keep their names."""
        out: list[str] = []
        with file_lock(self.path, exclusive=True), self._open() as f:
            data = f["data"]
            seen = set(_episode_names(data))
            for ep in episodes:
                if ep.episode_id in seen:
                    continue
                out.append(self._append(data, ep))
                seen.add(ep.episode_id)
                f.flush()
        return out


@dataclass
class DemoInfo:
    """A demo's attributes without its arrays: what filters and statistics work on."""

    name: str
    num_samples: int
    attrs: dict[str, Any] = field(default_factory=dict)

    @property
    def metrics(self) -> dict[str, float]:
        p = len(METRIC_PREFIX)
        return {k[p:]: float(v) for k, v in self.attrs.items() if k.startswith(METRIC_PREFIX)}

    def get(self, key: str, default: Any = None) -> Any:
        """An attribute, or a metric by its bare name (`path_length_m` == `metric_path_length_m`)."""
        if key in self.attrs:
            return self.attrs[key]
        return self.attrs.get(METRIC_PREFIX + key, default)

    @property
    def duration_s(self) -> float:
        s, e = self.attrs.get("start_time", np.nan), self.attrs.get("end_time", np.nan)
        if np.isfinite(s) and np.isfinite(e):
            return float(e - s)
        return float(self.attrs.get(METRIC_PREFIX + "duration_s", np.nan))


@contextlib.contextmanager
def open_dataset(path: str | os.PathLike, mode: str = "r") -> Iterator[h5py.File]:
    """Open the file under the shared (read) or exclusive (any other mode) lock."""
    with file_lock(path, exclusive=mode != "r"), h5py.File(path, mode) as f:
        yield f


def env_args(path: str | os.PathLike) -> dict:
    with open_dataset(path) as f:
        return json.loads(f["data"].attrs["env_args"])


def read_demo_infos(path: str | os.PathLike, progress: bool | None = False) -> list[DemoInfo]:
    """Attributes of every demo in finish order (reads no arrays)."""
    out = []
    with open_dataset(path) as f:
        data = f["data"]
        for nm in tqdm(sorted_demo_names(data), desc="read demos", disable=not progress):
            attrs = {k: _attr_value(v) for k, v in data[nm].attrs.items() if k != "model_file"}
            out.append(DemoInfo(nm, int(attrs["num_samples"]), attrs))
    return out


def _read_demo(g: h5py.Group, models: dict[str, StoredModel] | None = None) -> Episode:
    """The demo as an Episode; with `models` (a cache by hash), its stored model is attached too."""
    a = {k: _attr_value(v) for k, v in g.attrs.items()}
    model = None
    key = str(a.get("model_hash", ""))
    if models is not None and key:
        if key not in models:
            with contextlib.suppress(ModelMissingError):
                models[key] = read_model(g.file, key)
        model = models.get(key)
    p = len(METRIC_PREFIX)
    known = {"num_samples", "model_file", "start_time", "end_time", "success", "interrupted", *_META_ATTRS}
    ts = g.get("timestamps", {})
    return Episode(
        actions=g["actions"][()],
        states=g["states"][()],
        obs={k: g["obs"][k][()] for k in g.get("obs", {})},
        rewards=g["rewards"][()],
        successes=g["successes"][()] if "successes" in g else None,
        raw_actions=g["raw_actions"][()] if "raw_actions" in g else None,
        targets={k: g["targets"][k][()] for k in g.get("targets", {})},
        model=model,
        **{k: ts[k][()] for k in _TS_KEYS if k in ts},
        **{k: str(a.get(k, "")) for k in _META_ATTRS},
        model_file=str(a.get("model_file", "")),
        start_time=float(a.get("start_time", np.nan)),
        end_time=float(a.get("end_time", np.nan)),
        success=bool(a.get("success", False)),
        interrupted=bool(a.get("interrupted", False)),
        metrics={k[p:]: float(v) for k, v in a.items() if k.startswith(METRIC_PREFIX)},
        extra_attrs={k: v for k, v in a.items() if k not in known and not k.startswith(METRIC_PREFIX)},
    )


def read_demos(
    path: str | os.PathLike, names: Sequence[str] | None = None, *, with_model: bool = False
) -> Iterator[tuple[str, Episode]]:
    """Yield (demo name, Episode) in finish order (or for `names`); `with_model` attaches each demo's
    stored model (`Episode.model`, None if the file lacks it). The lock is held while iterating, so
    consume promptly; writers wait meanwhile."""
    models: dict[str, StoredModel] | None = {} if with_model else None
    with open_dataset(path) as f:
        data = f["data"]
        for nm in names if names is not None else sorted_demo_names(data):
            yield nm, _read_demo(data[nm], models)


def read_mask(path: str | os.PathLike, key: str) -> list[str]:
    with open_dataset(path) as f:
        return [n.decode("utf-8") for n in f["mask"][key][()]]


def list_masks(path: str | os.PathLike) -> list[str]:
    with open_dataset(path) as f:
        return sorted(f["mask"]) if "mask" in f else []


def delete_mask(path: str | os.PathLike, key: str) -> bool:
    """Remove `mask/<key>` (demos untouched); False if there was no such mask."""
    with open_dataset(path, "a") as f:
        if "mask" not in f or key not in f["mask"]:
            return False
        del f["mask"][key]
        return True


def write_mask(path: str | os.PathLike, key: str, names: Sequence[str]) -> None:
    """Write (or replace) `mask/<key>` as np.array(names, dtype='S'), touching no demo data."""
    with open_dataset(path, "a") as f:
        mask = f.require_group("mask")
        if key in mask:
            del mask[key]
        mask.create_dataset(key, data=np.array(list(names), dtype="S"))
