"""Export robomimic-layout demos to the LeRobotDataset v3.0 layout (lerobot >= 0.4.0).

    data/chunk-000/file-000.parquet            one row per frame, many episodes per file
    videos/<video_key>/chunk-000/file-000.mp4  camera obs (`*_image`, uint8 HWC), episodes concatenated
    meta/info.json                              codebase_version "v3.0", fps, features, totals, path templates
    meta/stats.json                             min/max/mean/std/count per feature
    meta/tasks.parquet                          task (pandas index) -> task_index
    meta/episodes/chunk-000/file-000.parquet    per-episode rows: length, data/video locations, stats/*

Columns: observation.state (float32, the demo's low-dimensional obs keys concatenated in sorted key
order unless `state_keys` says otherwise; the environment-state keys excluded),
observation.environment_state (float32, the obs keys in `environment_state_keys`, default `object`:
object poses), observation.images.<camera> (videos of the rendered `obs/<camera>_image`), action
(float32), next.reward, next.done, next.success, timestamp, frame_index, episode_index, index,
task_index. `timestamp` is frame_index / fps, because LeRobot checks that timestamps are 1/fps apart
(tolerance 1e-4 s); the recorded, irregular wall times stay in the HDF5 file. Files roll over (and
chunks after `chunks_size` files) at the size limits, like LeRobot. lerobot itself is not needed (it
pulls torch); files are written with pyarrow and PyAV (AV1 through libsvtav1 by default, LeRobot's
default codec).

Every vector feature has named dimensions (`names`: known robosuite keys get x/y/z, qx..qw, j1..j7;
callers pass the rest, e.g. the action layout and object names). Each episode row links back to its
source: `cobalt/source` (HDF5 file), `cobalt/demo`, `cobalt/episode_id`, operator, device, success and
every `cobalt/metric/<name>`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from dataset.episode import Episode
from dataset.robomimic import read_demo_infos, read_demos, read_mask

CODEBASE_VERSION = "v3.0"
DEFAULT_CHUNK_SIZE = 1000
DEFAULT_DATA_FILE_SIZE_IN_MB = 100
DEFAULT_VIDEO_FILE_SIZE_IN_MB = 500
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
IMAGE_SUFFIX = "_image"
ENVIRONMENT_STATE = "observation.environment_state"
# Component names of robosuite-named obs keys (quaternions xyzw, as recorded).
# Multi-arm files name every arm alike (robot0_*, robot1_*: robomimic's two-arm naming).
KNOWN_COMPONENTS: dict[str, list[str]] = {
    f"robot{r}_{key}": names
    for r in range(4)
    for key, names in {
        "eef_pos": ["x", "y", "z"],
        "eef_quat": ["qx", "qy", "qz", "qw"],
        "gripper_qpos": ["finger1", "finger2"],
        "gripper_qvel": ["finger1", "finger2"],
        "joint_pos": [f"j{i}" for i in range(1, 8)],
        "joint_vel": [f"j{i}" for i in range(1, 8)],
    }.items()
}
_IMAGE_STATS_MAX_FRAMES = 100  # frames sampled per episode for image statistics


def video_key(obs_key: str) -> str:
    """`agentview_image` -> `observation.images.agentview`."""
    return "observation.images." + obs_key.removesuffix(IMAGE_SUFFIX)


def _scalar(dtype: str) -> dict:
    return {"dtype": dtype, "shape": [1], "names": None}


class _Stats:
    """Running min/max/mean/std over the leading axis (population std, like LeRobot)."""

    def __init__(self) -> None:
        self.n = 0
        self.s = self.ss = self.mn = self.mx = None

    def add(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64)
        s, ss = x.sum(0), (x * x).sum(0)
        mn, mx = x.min(0), x.max(0)
        if self.n == 0:
            self.s, self.ss, self.mn, self.mx = s, ss, mn, mx
        else:
            self.s, self.ss = self.s + s, self.ss + ss
            self.mn, self.mx = np.minimum(self.mn, mn), np.maximum(self.mx, mx)
        self.n += len(x)

    def result(self, count: int | None = None) -> dict[str, list]:
        mean = self.s / self.n
        std = np.sqrt(np.maximum(self.ss / self.n - mean * mean, 0.0))
        return {"min": self.mn.tolist(), "max": self.mx.tolist(), "mean": mean.tolist(),
                "std": std.tolist(), "count": [int(self.n if count is None else count)]}


def _image_rows(frames: np.ndarray) -> np.ndarray:
    """(T,H,W,C) uint8 -> (N,C,1,1)-reducible rows: per-pixel channel values in [0,1], sampled."""
    step = max(1, len(frames) // _IMAGE_STATS_MAX_FRAMES)
    f = frames[::step].astype(np.float64) / 255.0
    return f.reshape(-1, f.shape[-1])


def _image_stats(st: _Stats, frames_count: int) -> dict[str, list]:
    r = st.result(count=frames_count)
    return {k: (np.asarray(v)[:, None, None].tolist() if k != "count" else v) for k, v in r.items()}


@dataclass
class _Roller:
    """chunk/file indices that advance when a file passes its size limit."""

    limit_bytes: float
    chunks_size: int
    chunk: int = 0
    file: int = 0
    bytes: int = 0

    def advance(self) -> None:
        self.bytes = 0
        self.file += 1
        if self.file >= self.chunks_size:
            self.file, self.chunk = 0, self.chunk + 1


@dataclass
class _VideoOut:
    key: str
    roller: _Roller
    codec: str
    fps: int
    container: Any = None
    stream: Any = None
    frames_in_file: int = 0
    info: dict = field(default_factory=dict)

    def open(self, root: Path, h: int, w: int) -> None:
        import av

        p = root / VIDEO_PATH.format(video_key=self.key, chunk_index=self.roller.chunk,
                                     file_index=self.roller.file)
        p.parent.mkdir(parents=True, exist_ok=True)
        self.container = av.open(str(p), "w")
        opts = {"g": "2", "crf": "30"}
        if self.codec == "libsvtav1":
            opts["preset"] = "12"
        self.stream = self.container.add_stream(self.codec, rate=self.fps, options=opts)
        self.stream.width, self.stream.height, self.stream.pix_fmt = w, h, "yuv420p"
        self.stream.time_base = Fraction(1, self.fps)
        self.frames_in_file = 0
        codec = self.stream.codec_context.codec.canonical_name  # "av1", as ffprobe reports it
        self.info = {"video.height": h, "video.width": w, "video.codec": codec,
                     "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "video.fps": self.fps,
                     "video.channels": 3, "has_audio": False}

    def _mux(self, packets: Any) -> None:
        for pkt in packets:
            self.roller.bytes += pkt.size
            self.container.mux(pkt)

    def write_episode(self, root: Path, frames: np.ndarray) -> dict[str, Any]:
        import av

        if self.container is not None and self.roller.bytes >= self.roller.limit_bytes:
            self.close()
            self.roller.advance()
        if self.container is None:
            self.open(root, frames.shape[1], frames.shape[2])
        start = self.frames_in_file
        for img in frames:
            vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(img[..., :3]), format="rgb24")
            vf.pts = self.frames_in_file
            vf.time_base = Fraction(1, self.fps)
            self._mux(self.stream.encode(vf))
            self.frames_in_file += 1
        return {f"videos/{self.key}/chunk_index": self.roller.chunk,
                f"videos/{self.key}/file_index": self.roller.file,
                f"videos/{self.key}/from_timestamp": start / self.fps,
                f"videos/{self.key}/to_timestamp": self.frames_in_file / self.fps}

    def close(self) -> None:
        if self.container is not None:
            self._mux(self.stream.encode(None))
            self.container.close()
            self.container = None


def _tasks_table(tasks: list[str]) -> pa.Table:
    """tasks.parquet as pandas writes `DataFrame({"task_index": …}, index=Index(tasks, name="task"))`,
    so that `pd.read_parquet` (LeRobot's reader) gets the task strings back as the index."""
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks)})
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode",
                            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object",
             "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def _estimate_fps(path: str | os.PathLike, names: Sequence[str] | None) -> int:
    for _, ep in read_demos(path, names[:1] if names else None):
        t = ep.worker_applied
        if t is not None and len(t) > 2 and np.all(np.isfinite(t)):
            dt = float(np.median(np.diff(t)))
            if dt > 0:
                return max(1, round(1.0 / dt))
        break
    return 20


def export_lerobot(
    sources: str | os.PathLike | Sequence[str | os.PathLike],
    out_dir: str | os.PathLike,
    *,
    fps: int | None = None,
    mask: str | None = None,
    state_keys: Sequence[str] | None = None,
    task_descriptions: Mapping[str, str] | None = None,
    robot_type: str | None = None,
    sim_state_key: str | None = None,
    environment_state_keys: Sequence[str] = ("object",),
    names: Mapping[str, Sequence[str]] | None = None,
    vcodec: str = "libsvtav1",
    chunks_size: int = DEFAULT_CHUNK_SIZE,
    data_files_size_in_mb: float = DEFAULT_DATA_FILE_SIZE_IN_MB,
    video_files_size_in_mb: float = DEFAULT_VIDEO_FILE_SIZE_IN_MB,
    progress: bool | None = None,
) -> dict:
    """Export the demos of one or more robomimic files (optionally only `mask/<mask>`) to a new
    LeRobotDataset v3.0 directory `out_dir`; returns the info.json dict.

    `task_descriptions` maps the demo's `task` attribute to LeRobot's natural-language task string
    (default: the demo's recorded `task_description`, else the task name). `environment_state_keys`
    (present ones) form `observation.environment_state`, which ACT and Diffusion Policy accept as
    input in place of images. `sim_state_key` also exports the raw simulator states under that key
    (off by default). `names` gives component names per obs key, or for "action".
    """
    if sim_state_key == ENVIRONMENT_STATE and environment_state_keys:
        raise ValueError(f"sim_state_key {ENVIRONMENT_STATE!r} clashes with environment_state_keys")
    dim_names = dict(names or {})
    paths = [sources] if isinstance(sources, str | os.PathLike) else list(sources)
    root = Path(out_dir)
    if (root / "meta" / "info.json").exists():
        raise FileExistsError(f"{root} already holds a dataset")
    plan: list[tuple[Path, list[str]]] = []
    for p in paths:
        names = read_mask(p, mask) if mask is not None else [d.name for d in read_demo_infos(p)]
        plan.append((Path(p), names))
    total_demos = sum(len(n) for _, n in plan)
    if fps is None:
        first = next(((p, n) for p, n in plan if n), None)
        fps = _estimate_fps(*first) if first else 20

    features: dict[str, dict] | None = None
    image_keys: list[str] = []
    lowdim_keys: list[str] = []
    tasks: dict[str, int] = {}
    stats: dict[str, _Stats] = {}
    data_roll = _Roller(data_files_size_in_mb * 2**20, chunks_size)
    videos: dict[str, _VideoOut] = {}
    writer: pq.ParquetWriter | None = None
    schema: pa.Schema | None = None
    episode_rows: list[dict[str, Any]] = []
    index = 0

    def _open_writer() -> pq.ParquetWriter:
        fp = root / DATA_PATH.format(chunk_index=data_roll.chunk, file_index=data_roll.file)
        fp.parent.mkdir(parents=True, exist_ok=True)
        return pq.ParquetWriter(fp, schema)

    bar = tqdm(total=total_demos, desc="export lerobot", disable=not progress if progress is not None
               else None)
    try:
        ep_idx = 0
        for path, names in plan:
            for _name, ep in read_demos(path, names):
                if features is None:
                    features, image_keys, lowdim_keys, env_keys = _features(
                        ep, state_keys, sim_state_key, environment_state_keys, dim_names
                    )
                    schema = _schema(features)
                    videos = {k: _VideoOut(video_key(k), _Roller(video_files_size_in_mb * 2**20, chunks_size),
                                           vcodec, fps) for k in image_keys}
                    stats = {k: _Stats() for k in features}
                cols, ep_stats = _episode_columns(ep, ep_idx, index, features, image_keys, lowdim_keys,
                                                  env_keys, sim_state_key, fps, tasks, task_descriptions)
                n = ep.num_samples
                table = pa.table(cols, schema=schema)
                if writer is not None and data_roll.bytes >= data_roll.limit_bytes:
                    writer.close()
                    writer = None
                    data_roll.advance()
                if writer is None:
                    writer = _open_writer()
                writer.write_table(table)
                data_roll.bytes += table.nbytes
                row: dict[str, Any] = {
                    "episode_index": ep_idx,
                    "tasks": [_task_text(ep, task_descriptions)],
                    "length": n,
                    "data/chunk_index": data_roll.chunk,
                    "data/file_index": data_roll.file,
                    "dataset_from_index": index,
                    "dataset_to_index": index + n,
                    **_provenance(path, _name, ep),
                }
                for k in image_keys:
                    row.update(videos[k].write_episode(root, ep.obs[k]))
                for feat, st in ep_stats.items():
                    res = _image_stats(st, n) if feat.startswith("observation.images.") else st.result()
                    for s_name, v in res.items():
                        row[f"stats/{feat}/{s_name}"] = v
                _merge(stats, ep_stats)
                row["meta/episodes/chunk_index"] = 0
                row["meta/episodes/file_index"] = 0
                episode_rows.append(row)
                index += n
                ep_idx += 1
                bar.update(1)
    finally:
        bar.close()
        if writer is not None:
            writer.close()
        for v in videos.values():
            v.close()

    if features is None:
        raise ValueError("no demos to export")
    for k in image_keys:
        features[video_key(k)]["info"] = videos[k].info
    meta = root / "meta"
    ep_path = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
    ep_path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(episode_rows), ep_path)
    pq.write_table(_tasks_table(sorted(tasks, key=tasks.get)), meta / "tasks.parquet")
    final_stats = {}
    for k, st in stats.items():
        if st.n:
            final_stats[k] = _image_stats(st, index) if k.startswith("observation.images.") else st.result()
    (meta / "stats.json").write_text(json.dumps(final_stats, indent=4))
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": len(episode_rows),
        "total_frames": index,
        "total_tasks": len(tasks),
        "chunks_size": chunks_size,
        "data_files_size_in_mb": data_files_size_in_mb,
        "video_files_size_in_mb": video_files_size_in_mb,
        "fps": fps,
        "splits": {"train": f"0:{len(episode_rows)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if image_keys else None,
        "features": features,
    }
    (meta / "info.json").write_text(json.dumps(info, indent=4))
    return info


def _merge(total: dict[str, _Stats], ep: dict[str, _Stats]) -> None:
    for k, st in ep.items():
        t = total[k]
        if t.n == 0:
            t.n, t.s, t.ss, t.mn, t.mx = st.n, st.s.copy(), st.ss.copy(), st.mn.copy(), st.mx.copy()
        else:
            t.n += st.n
            t.s, t.ss = t.s + st.s, t.ss + st.ss
            t.mn, t.mx = np.minimum(t.mn, st.mn), np.maximum(t.mx, st.mx)


def _task_text(ep: Episode, desc: Mapping[str, str] | None) -> str:
    recorded = str(ep.extra_attrs.get("task_description", "") or "")
    return (desc or {}).get(ep.task, recorded or ep.task) or "default"


def _provenance(path: Path, demo: str, ep: Episode) -> dict[str, Any]:
    """Episode-row columns linking a LeRobot episode back to its HDF5 demo and its metrics."""
    row: dict[str, Any] = {
        "cobalt/source": str(path),
        "cobalt/demo": demo,
        "cobalt/episode_id": ep.episode_id,
        "cobalt/operator": ep.operator,
        "cobalt/device": ep.device,
        "cobalt/success": bool(ep.success),
    }
    for k, v in sorted(ep.metrics.items()):
        row[f"cobalt/metric/{k}"] = float(v)
    return row


def lerobot_observation(
    obs: Mapping[str, np.ndarray], state_keys: Sequence[str], environment_state_keys: Sequence[str] = ()
) -> dict[str, np.ndarray]:
    """Our obs keys, rows (T, ...) each, as LeRobot's low-dim features: `observation.state` (the
    `state_keys` concatenated in that order) and `observation.environment_state` (the
    `environment_state_keys`), float32 (T, D). The export writes its columns with it, and a policy
    trained on an export gets its input from a live env's observation the same way (pass each key
    with a leading axis of 1: a batch of one), so the two cannot drift apart."""
    out: dict[str, np.ndarray] = {}
    for feature, keys in (("observation.state", state_keys), (ENVIRONMENT_STATE, environment_state_keys)):
        if not keys:
            continue
        missing = [k for k in keys if k not in obs]
        if missing:
            raise KeyError(f"{feature}: obs key(s) {missing} missing; obs has {sorted(obs)}")
        rows = {len(obs[k]) for k in keys}
        if len(rows) != 1:
            raise ValueError(f"{feature}: obs keys {list(keys)} have different row counts {sorted(rows)}")
        (n,) = rows
        out[feature] = np.concatenate(
            [np.asarray(obs[k], dtype=np.float32).reshape(n, -1) for k in keys], axis=1
        )
    return out


def _component_names(key: str, width: int, names: Mapping[str, Sequence[str]]) -> list[str]:
    given = names.get(key) or KNOWN_COMPONENTS.get(key)
    if given is not None and len(given) == width:
        return [f"{key}.{c}" for c in given]
    return [f"{key}_{i}" for i in range(width)]


def _features(
    ep: Episode,
    state_keys: Sequence[str] | None,
    sim_state_key: str | None,
    env_state_keys: Sequence[str],
    names: Mapping[str, Sequence[str]],
) -> tuple[dict[str, dict], list[str], list[str], list[str]]:
    image_keys = sorted(k for k, v in ep.obs.items()
                        if k.endswith(IMAGE_SUFFIX) and v.dtype == np.uint8 and v.ndim == 4)
    env_keys = [k for k in env_state_keys if k in ep.obs and ep.obs[k].size]
    lowdim = (list(state_keys) if state_keys is not None
              else sorted(k for k in ep.obs if k not in image_keys and k not in env_keys
                          and ep.obs[k].dtype != np.uint8 and not k.endswith("_depth")))

    def width(k: str) -> int:
        return int(np.prod(ep.obs[k].shape[1:]))

    state_names = [n for k in lowdim for n in _component_names(k, width(k), names)]
    feats: dict[str, dict] = {}
    if lowdim:
        feats["observation.state"] = {"dtype": "float32", "shape": [len(state_names)], "names": state_names}
    if env_keys:
        env_names = [n for k in env_keys for n in _component_names(k, width(k), names)]
        feats[ENVIRONMENT_STATE] = {"dtype": "float32", "shape": [len(env_names)], "names": env_names}
    if sim_state_key:
        feats[sim_state_key] = {"dtype": "float32", "shape": [ep.states.shape[1]], "names": None}
    for k in image_keys:
        _, h, w, c = ep.obs[k].shape
        if c != 3 or h % 2 or w % 2:
            raise ValueError(f"{k}: need uint8 (T,H,W,3), even H and W (yuv420p), got {ep.obs[k].shape}")
        feats[video_key(k)] = {"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"]}
    a_given = names.get("action")
    a_names = (list(a_given) if a_given is not None and len(a_given) == ep.actions.shape[1]
               else [f"action_{i}" for i in range(ep.actions.shape[1])])
    feats["action"] = {"dtype": "float32", "shape": [ep.actions.shape[1]], "names": a_names}
    feats["next.reward"] = _scalar("float32")
    feats["next.done"] = _scalar("bool")
    feats["next.success"] = _scalar("bool")
    for k, dt in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                  ("index", "int64"), ("task_index", "int64")):
        feats[k] = _scalar(dt)
    return feats, image_keys, lowdim, env_keys


def _schema(features: dict[str, dict]) -> pa.Schema:
    fields = []
    for k, ft in features.items():
        if ft["dtype"] == "video":
            continue
        t = {"float32": pa.float32(), "int64": pa.int64(), "bool": pa.bool_()}[ft["dtype"]]
        if ft["shape"] == [1] and ft["names"] is None:
            fields.append(pa.field(k, t))
        else:
            fields.append(pa.field(k, pa.list_(t, ft["shape"][0])))
    return pa.schema(fields)


def _episode_columns(
    ep: Episode, ep_idx: int, start: int, features: dict[str, dict], image_keys: list[str],
    lowdim: list[str], env_keys: list[str], sim_state_key: str | None, fps: int, tasks: dict[str, int],
    desc: Mapping[str, str] | None,
) -> tuple[dict[str, pa.Array], dict[str, _Stats]]:
    n = ep.num_samples
    text = _task_text(ep, desc)
    tasks.setdefault(text, len(tasks))
    frame = np.arange(n, dtype=np.int64)
    success = (np.asarray(ep.successes, dtype=bool) if ep.successes is not None
               else np.zeros(n, dtype=bool))
    if ep.successes is None and n:
        success[-1] = ep.success
    done = np.zeros(n, dtype=bool)
    if n:
        done[-1] = True
    arrays: dict[str, np.ndarray] = {}
    arrays.update(lerobot_observation(ep.obs, lowdim, env_keys))
    if lowdim and arrays["observation.state"].shape[1] != features["observation.state"]["shape"][0]:
        raise ValueError(f"demo {ep.episode_id}: observation.state width differs from the first demo")
    if sim_state_key:
        arrays[sim_state_key] = ep.states.astype(np.float32)
    arrays["action"] = ep.actions.astype(np.float32)
    rewards = np.zeros(n) if ep.rewards is None else ep.rewards
    arrays["next.reward"] = np.asarray(rewards, dtype=np.float32)
    arrays["next.done"] = done
    arrays["next.success"] = success
    arrays["timestamp"] = (frame / fps).astype(np.float32)
    arrays["frame_index"] = frame
    arrays["episode_index"] = np.full(n, ep_idx, dtype=np.int64)
    arrays["index"] = start + frame
    arrays["task_index"] = np.full(n, tasks[text], dtype=np.int64)
    cols: dict[str, pa.Array] = {}
    ep_stats: dict[str, _Stats] = {}
    for k, a in arrays.items():
        if a.ndim == 2:
            flat = pa.array(a.reshape(-1))
            cols[k] = pa.FixedSizeListArray.from_arrays(flat, a.shape[1])
        else:
            cols[k] = pa.array(a)
        st = _Stats()
        st.add(a.reshape(n, -1).astype(np.float64))
        ep_stats[k] = st
    for k in image_keys:
        st = _Stats()
        st.add(_image_rows(ep.obs[k]))
        ep_stats[video_key(k)] = st
    return cols, ep_stats
