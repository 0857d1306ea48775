"""What rendering can share across slots on this GL (llvmpipe on a CPU node): one tile vs one per slot.

Per tick, K moving slots of a task are drawn three ways, one after the other (same load):
"per slot" is the worker's `SlotRenderer` (per slot: update the scene, render, resolve MSAA, read
back); "tiled" draws every slot into its own viewport of one offscreen buffer and reads it back once
(one MSAA resolve and one readback for all of them); "per slot, half size" is `SlotRenderer` at half
the width and height (the browser would upscale). Printed: median ms per tick for all K slots and
per slot, and the largest pixel difference of the tiled image to the per-slot one (0: identical).

    python -m benchmarks.bench_render_tile --slots 8 16 --ticks 30
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np

from worker.engine import VectorEnv
from worker.render import SlotRenderer
from worker.tasks import get_task


class TiledRenderer:
    """K slots into one offscreen buffer, a viewport each, one readback."""

    def __init__(self, model: mujoco.MjModel, spec, k: int) -> None:
        self.w, self.h = spec.width, spec.height
        self.cols = int(np.ceil(np.sqrt(k)))
        self.rows = int(np.ceil(k / self.cols))
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.cols * self.w)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.rows * self.h)
        model.vis.quality.offsamples = spec.msaa
        self.model = model
        self.gl = mujoco.GLContext(self.cols * self.w, self.rows * self.h)
        self.gl.make_current()
        self.ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.ctx)
        self.scene = mujoco.MjvScene(model, maxgeom=10000)
        self.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = spec.reflections
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = spec.shadows
        self.opt = mujoco.MjvOption()
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.cam.fixedcamid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, spec.camera)
        self.full = mujoco.MjrRect(0, 0, self.cols * self.w, self.rows * self.h)
        self.buffer = np.empty((self.rows * self.h, self.cols * self.w, 3), dtype=np.uint8)

    def render(self, datas: list[mujoco.MjData]) -> np.ndarray:
        self.gl.make_current()
        for i, d in enumerate(datas):
            r, c = divmod(i, self.cols)
            rect = mujoco.MjrRect(c * self.w, (self.rows - 1 - r) * self.h, self.w, self.h)
            mujoco.mjv_updateScene(
                self.model, d, self.opt, None, self.cam, mujoco.mjtCatBit.mjCAT_ALL, self.scene
            )
            mujoco.mjr_render(rect, self.scene, self.ctx)
        mujoco.mjr_readPixels(self.buffer, None, self.full, self.ctx)
        return self.buffer  # bottom-up rows (OpenGL order)

    def tile(self, i: int) -> np.ndarray:
        r, c = divmod(i, self.cols)
        img = np.flipud(self.buffer)
        return img[r * self.h : (r + 1) * self.h, c * self.w : (c + 1) * self.w]

    def close(self) -> None:
        self.ctx.free()
        self.gl.free()


def measure(task_name: str, k: int, ticks: int) -> dict[str, float]:
    task = get_task(task_name)
    spec = task.render
    half = dataclasses.replace(spec, width=spec.width // 2, height=spec.height // 2)
    with VectorEnv(task, k, threads=1) as env:
        tiled = TiledRenderer(env.model, spec, k)
        per = SlotRenderer(env.model, spec)
        small = SlotRenderer(env.model, half)
        pos, quat = env.ee_poses(list(range(k)))
        grip, active = np.zeros(k), np.ones(k, dtype=bool)
        times: dict[str, list[float]] = {"per": [], "tiled": [], "half": []}
        diff = 0
        for t in range(ticks):
            sway = 0.03 * np.sin(2 * np.pi * (t / 20 + np.arange(k) / k))
            env.step(pos + np.stack([sway, 0 * sway, 0 * sway], axis=1), quat, grip, active)
            t0 = time.perf_counter()
            images = [per.render(d).copy() for d in env.data]
            t1 = time.perf_counter()
            tiled.render(env.data)
            t2 = time.perf_counter()
            for d in env.data:
                small.render(d)
            t3 = time.perf_counter()
            times["per"].append(t1 - t0)
            times["tiled"].append(t2 - t1)
            times["half"].append(t3 - t2)
            if t == ticks - 1:
                diff = max(int(np.abs(images[i].astype(int) - tiled.tile(i)).max()) for i in range(k))
        tiled.close()
        per.close()
        small.close()
    out = {key: statistics.median(v) * 1e3 for key, v in times.items()}
    out["diff"] = diff
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="lift")
    parser.add_argument("--slots", type=int, nargs="*", default=[8, 16])
    parser.add_argument("--ticks", type=int, default=30)
    args = parser.parse_args(argv)
    spec = get_task(args.task).render
    print(
        f"bench_render_tile: {args.task} camera={spec.camera} {spec.width}x{spec.height} msaa={spec.msaa} "
        f"shadows={spec.shadows} GL={mujoco.GLContext.__module__} load={os.getloadavg()[0]:.2f}"
    )
    head = f"{'K':>3} | {'per slot ms':>11} {'/slot':>6} | {'tiled ms':>8} {'/slot':>6} {'max px diff':>11} |"
    head += f" {'half size ms':>12} {'/slot':>6}"
    print(head)
    print("-" * len(head))
    for k in args.slots:
        r = measure(args.task, k, args.ticks)
        print(
            f"{k:>3} | {r['per']:>11.2f} {r['per'] / k:>6.2f} | {r['tiled']:>8.2f} {r['tiled'] / k:>6.2f} "
            f"{r['diff']:>11} | {r['half']:>12.2f} {r['half'] / k:>6.2f}",
            flush=True,
        )
    print("(median ms per tick for all K slots; /slot = that / K)")


if __name__ == "__main__":
    main()
