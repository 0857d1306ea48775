"""Camera observations rendered after the fact from recorded states (`cobalt data render`).

Images are never needed live: every demo stores its full physics state per step and the exact model,
so any camera the model defines (the task's `front`, `top`, the `wrist` camera on the hand, ...) can
be rendered later at any size, the way robomimic's `dataset_states_to_obs.py` does. Frame t is the
scene at `states[t]` (restored with `mj_setState` + `mj_forward`), so `obs/<camera>_image[t]` lines up
exactly with `obs/*[t]` and `actions[t]`; `next_obs/<camera>_image` is shifted by one like every other
next_obs key. Optional `--depth` adds `obs/<camera>_depth` (float32 metres, (T, H, W, 1)).

Demos are spread over worker processes (spawned: each makes its own EGL context); each process reads
a demo's states and model from the file under the shared lock, renders, and hands the frames back; the
parent writes them under the exclusive lock. Rendering uses the model stored in the file, so it needs
neither the task code of the day nor the recording machine's mesh files.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from tqdm import tqdm

from dataset.model import load_model, read_model
from dataset.replay import set_sim_state
from dataset.robomimic import open_dataset, sorted_demo_names


class RenderError(ValueError):
    """The request cannot be rendered (unknown camera, no stored model, bad size)."""


@dataclass(frozen=True)
class RenderJob:
    path: str
    demo: str
    cameras: tuple[str, ...]
    width: int
    height: int
    depth: bool


def parse_size(text: str) -> tuple[int, int]:
    """ "84x84" -> (width, height)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise RenderError(f"size must look like 84x84 (width x height), not {text!r}") from None
    if not (1 <= w <= 4096 and 1 <= h <= 4096):
        raise RenderError(f"size {text!r} out of range 1..4096")
    return w, h


def camera_names(model: Any) -> list[str]:
    return [model.camera(i).name for i in range(model.ncam)]


class StateRenderer:
    """Renders states of one model through named cameras (one GL context, reused).

    The look is the live video's cheap one (RenderSpec defaults): no shadows, no reflections. On a CPU
    renderer shadows alone cost ~100 ms a frame (two 4096² shadow maps); `shadows=True` turns them on."""

    def __init__(self, model: Any, width: int, height: int, shadows: bool = False) -> None:
        import mujoco

        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        self.model = model
        self.data = mujoco.MjData(model)
        self.renderer = mujoco.Renderer(model, height, width)
        flags = self.renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = shadows

    def frames(self, states: np.ndarray, camera: str, depth: bool = False) -> np.ndarray:
        """(T, H, W, 3) uint8, or (T, H, W, 1) float32 metres with `depth`."""
        if camera not in camera_names(self.model):
            raise RenderError(f"camera {camera!r} not in the model; it has {camera_names(self.model)}")
        if depth:
            self.renderer.enable_depth_rendering()
        try:
            out = []
            for s in states:
                set_sim_state(self.model, self.data, s)
                self.renderer.update_scene(self.data, camera=camera)
                img = self.renderer.render()
                out.append(img[..., None].astype(np.float32) if depth else img.copy())
        finally:
            if depth:
                self.renderer.disable_depth_rendering()
        if not out:
            h, w = self.renderer.height, self.renderer.width
            return np.zeros((0, h, w, 1 if depth else 3), np.float32 if depth else np.uint8)
        return np.stack(out)

    def close(self) -> None:
        self.renderer.close()


_CACHE: dict[tuple[str, int, int], StateRenderer] = {}


def _renderer_for(path: str, model_hash: str, width: int, height: int) -> StateRenderer:
    key = (model_hash, width, height)
    if key not in _CACHE:
        with open_dataset(path) as f:
            stored = read_model(f, model_hash)
        _CACHE[key] = StateRenderer(load_model(stored.mjb), width, height)
    return _CACHE[key]


def render_demo(job: RenderJob) -> tuple[str, dict[str, np.ndarray]]:
    """Worker-process entry: the demo's frames per obs key."""
    with open_dataset(job.path) as f:
        g = f["data"][job.demo]
        states = g["states"][()]
        model_hash = g.attrs.get("model_hash", "")
        model_hash = model_hash.decode() if isinstance(model_hash, bytes) else str(model_hash)
    if not model_hash:
        raise RenderError(f"{job.demo} has no stored model (recorded before models were stored)")
    r = _renderer_for(job.path, model_hash, job.width, job.height)
    out = {}
    for cam in job.cameras:
        out[f"{cam}_image"] = r.frames(states, cam)
        if job.depth:
            out[f"{cam}_depth"] = r.frames(states, cam, depth=True)
    return job.demo, out


def _write(path: str, demo: str, frames: dict[str, np.ndarray]) -> None:
    with open_dataset(path, "a") as f:
        g = f["data"][demo]
        for group in ("obs", "next_obs"):
            grp = g.require_group(group)
            for key, arr in frames.items():
                if key in grp:
                    del grp[key]
                data = arr if group == "obs" or not len(arr) else np.concatenate([arr[1:], arr[-1:]])
                chunks = (1, *arr.shape[1:]) if len(arr) else None
                grp.create_dataset(key, data=data, chunks=chunks, compression="gzip", compression_opts=4)


def _jobs(
    path: str, demos: Sequence[str], cameras: tuple[str, ...], w: int, h: int, depth: bool
) -> Iterator[RenderJob]:
    for d in demos:
        yield RenderJob(path, d, cameras, w, h, depth)


def _check_cameras(path: str, demos: Sequence[str], cameras: Sequence[str]) -> None:
    with open_dataset(path) as f:
        hashes = {str(f["data"][d].attrs.get("model_hash", "")) for d in demos}
        for h in hashes:
            if not h:
                raise RenderError("some demos have no stored model (recorded before models were stored)")
            names = camera_names(load_model(read_model(f, h).mjb))
            missing = [c for c in cameras if c not in names]
            if missing:
                raise RenderError(f"camera(s) {missing} not in the model; it has {names}")


def render_file(
    path: str | os.PathLike,
    cameras: Sequence[str] | None = None,
    size: tuple[int, int] = (84, 84),
    *,
    depth: bool = False,
    processes: int | None = None,
    demos: Sequence[str] | None = None,
    progress: bool | None = None,
) -> dict[str, Any]:
    """Render `cameras` (default: every camera of the model) for every demo (or `demos`) of `path`
    into obs/<camera>_image; returns {"demos", "frames", "cameras"}."""
    path = os.fspath(path)
    with open_dataset(path) as f:
        names = list(demos) if demos is not None else sorted_demo_names(f["data"])
        first_hash = str(f["data"][names[0]].attrs.get("model_hash", "")) if names else ""
        if cameras is None and first_hash:
            cameras = camera_names(load_model(read_model(f, first_hash).mjb))
    cams = tuple(cameras or ())
    if not names or not cams:
        return {"demos": 0, "frames": 0, "cameras": list(cams)}
    _check_cameras(path, names, cams)
    w, h = size
    procs = max(1, min(processes or os.cpu_count() or 1, len(names)))
    frames = 0
    bar = tqdm(
        total=len(names), desc="render", unit="demo", disable=None if progress is None else not progress
    )
    if procs == 1:
        pool = None
        results: Iterator[tuple[str, dict[str, np.ndarray]]] = map(
            render_demo, _jobs(path, names, cams, w, h, depth)
        )
    else:
        pool = mp.get_context("spawn").Pool(procs)
        results = pool.imap(render_demo, _jobs(path, names, cams, w, h, depth))
    try:
        for demo, out in results:
            _write(path, demo, out)
            frames += len(next(iter(out.values())))
            bar.update(1)
    finally:
        bar.close()
        if pool is not None:
            pool.close()
            pool.join()
    return {"demos": len(names), "frames": frames, "cameras": list(cams)}
