"""Front and wrist views of every task midway through its expert's episode (docs/tasks/*.png).

Rendered with MuJoCo's offscreen renderer from the states an in-process expert run reaches (the
same model and cameras the worker streams), at 256x256, plus one grid for the README.

    python -m benchmarks.task_gallery --out docs/tasks
    python -m benchmarks.task_gallery --thumbs gateway/web/thumbs   # the web client's task picker

The picker's thumbnails are the front camera at the task's seed-0 reset (what an operator sees first),
160x160, for every installed task; the gateway serves them as static files (`/thumbs/<task>.png`).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
from PIL import Image, ImageDraw

from worker.experts.driver import InProcessDriver
from worker.tasks import all_tasks


def views(task, size: int, at: float) -> list[np.ndarray]:
    """Front and wrist images at fraction `at` of the expert's seed-0 episode."""
    with InProcessDriver(task) as d:
        r = d.run(task.expert(seed=0), seed=0, max_steps=1200)
        d.env.set_state(0, r.states[int(at * (len(r.states) - 1))])
        renderer = mujoco.Renderer(d.env.model, size, size)
        try:
            out = []
            for cam in ("front", "wrist"):
                renderer.update_scene(d.env.data[0], cam)
                out.append(renderer.render().copy())
            return out
        finally:
            renderer.close()


def thumbnail(task, size: int) -> np.ndarray:
    """The front camera at the task's seed-0 reset (no expert needed)."""
    from worker.engine import VectorEnv

    with VectorEnv(task, 1, threads=1) as env:
        env.reset(0, seed=0)
        renderer = mujoco.Renderer(env.model, size, size)
        try:
            renderer.update_scene(env.data[0], task.render.camera)
            return renderer.render().copy()
        finally:
            renderer.close()


def thumbnails(out: Path, size: int) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for task in all_tasks():
        path = out / f"{task.name}.png"
        Image.fromarray(thumbnail(task, size)).save(path, optimize=True)
        print(path, flush=True)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="docs/tasks")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--at", type=float, default=0.6, help="fraction of the episode shown")
    ap.add_argument("--thumbs", help="write the task picker's thumbnails (front at reset) here instead")
    ap.add_argument("--thumb-size", type=int, default=160)
    args = ap.parse_args(argv)
    if args.thumbs:
        return thumbnails(Path(args.thumbs), args.thumb_size)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tiles = []
    for task in all_tasks():
        if task.expert is None:
            continue
        pair = Image.fromarray(np.concatenate(views(task, args.size, args.at), axis=1))
        ImageDraw.Draw(pair).text((6, 4), f"{task.name}: front | wrist", fill=(255, 255, 255))
        pair.save(out / f"{task.name}.png")
        tiles.append(pair)
        print(out / f"{task.name}.png", flush=True)
    cols = 2
    w, h = tiles[0].size
    grid = Image.new("RGB", (cols * w, ((len(tiles) + cols - 1) // cols) * h), (20, 20, 20))
    for i, tile in enumerate(tiles):
        grid.paste(tile, ((i % cols) * w, (i // cols) * h))
    grid.save(out / "grid.png")
    print(out / "grid.png")


if __name__ == "__main__":
    main()
