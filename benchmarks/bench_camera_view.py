"""What a session's camera layout costs the worker: one camera vs front + wrist tiled (issue 14).

The web client's camera switch is a server-side layout: the worker renders the chosen cameras into one
picture and encodes one stream (`VideoPipeline._picture`). This measures, per frame of one moving slot,
the render and encode wall time (the pipeline's stage timers) and the encoded bytes, through the worker's
`VideoPipeline` publishing to a real Redis, for each layout and size. Tiling costs one more render and
twice the pixels to encode; a second track per camera would cost the same render and encode plus a
second peer-connection track, so the layout is the cheaper of the two on the wire (one stream, one
jitter buffer) and the same on the worker.

    python -m benchmarks.bench_camera_view            # ~20 s on 2 cores
"""

from __future__ import annotations

import argparse
import os
import subprocess
import tempfile
import time

import numpy as np
import redis

from protocol.keys import PoolKeys
from protocol.local import free_port, redis_server_argv
from worker.engine import VectorEnv
from worker.tasks import RenderSpec, get_task
from worker.video import VideoPipeline

LAYOUTS = {"front": ("front",), "wrist": ("wrist",), "front + wrist": ("front", "wrist")}


def measure(env: VectorEnv, client: redis.Redis, size: int, cameras: tuple[str, ...], frames: int) -> dict:
    spec = RenderSpec(width=size, height=size)
    video = VideoPipeline(env.model, spec, 1)
    pool = PoolKeys("lift", f"bench-{os.getpid()}")
    pos, quat = env.ee_pose(0)
    try:
        video.set_view(0, "s", cameras)
        for k in range(frames + 1):
            target = pos + np.array([0.0, 0.1 * np.sin(k / 10), 0.0])
            env.step(target[None], quat[None], np.zeros(1), np.array([True]))
            if k == 1:  # the first frame (an IDR, GL warm-up) is not counted
                base = (video.stats.render_s, video.stats.encode_s, video.stats.bytes)
            video.publish(client, pool, k + 1, env.data, [(0, "s", k)], 0.0)
    finally:
        video.close()
        client.delete(pool.frames("s"))
    n = frames - 1
    return {
        "render_ms": 1000 * (video.stats.render_s - base[0]) / n,
        "encode_ms": 1000 * (video.stats.encode_s - base[1]) / n,
        "kbps": 8 * (video.stats.bytes - base[2]) / n * 20 / 1000,  # at 20 fps
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--sizes", default="128,256")
    args = ap.parse_args(argv)
    port = free_port()
    server = subprocess.Popen(
        redis_server_argv(port, tempfile.mkdtemp(prefix="cobalt-bench-")), stdout=subprocess.DEVNULL
    )
    try:
        client = redis.Redis(port=port)
        for _ in range(100):
            try:
                client.ping()
                break
            except redis.ConnectionError:
                time.sleep(0.05)
        print(f"load average before: {os.getloadavg()[0]:.2f}")
        print("| size per camera | layout | picture | render ms/frame | encode ms/frame | kbit/s at 20 fps |")
        print("|---|---|---|---|---|---|")
        with VectorEnv(get_task("lift"), 1, threads=1) as env:
            env.reset(0, seed=0)
            for size in (int(s) for s in args.sizes.split(",")):
                for name, cameras in LAYOUTS.items():
                    r = measure(env, client, size, cameras, args.frames)
                    print(
                        f"| {size} | {name} | {size * len(cameras)}x{size} | {r['render_ms']:.2f} | "
                        f"{r['encode_ms']:.2f} | {r['kbps']:.0f} |",
                        flush=True,
                    )
        print(f"load average after: {os.getloadavg()[0]:.2f}")
    finally:
        server.terminate()
        server.wait(10)


if __name__ == "__main__":
    main()
