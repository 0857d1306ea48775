"""What the dataset path costs: episode commit to an S3-protocol store, pull, render.

    python -m benchmarks.bench_data [--episodes 10] [--steps 100]

Records `--episodes` lift episodes through the worker's engine and Recorder into moto's S3 server on
loopback (standing in for S3/MinIO), timing each episode's commit (journal read, metrics, HDF5
object, PUT, size check, journal delete; the model goes up once, with the first). Then pulls them into
one file, pulls again (idempotent: nothing new), and renders two cameras at 84x84 with 1 and 2
processes. Loopback has no network latency: a real bucket adds its round trips to each commit.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--steps", type=int, default=100)
    args = ap.parse_args(argv)

    import s3fs
    from moto.server import ThreadedMotoServer

    from dataset.storage import pull
    from protocol.local import free_port
    from tests.sim_recording import drive, make_recorder
    from worker.engine import VectorEnv
    from worker.rerender import render_file
    from worker.tasks import get_task

    port = free_port()
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    opts = {"endpoint_url": f"http://127.0.0.1:{port}", "key": "k", "secret": "s"}
    os.environ["COBALT_STORAGE_OPTIONS"] = json.dumps(opts)
    s3fs.S3FileSystem(skip_instance_cache=True, **opts).mkdir("bench")
    url = "s3://bench/run"
    work = Path(tempfile.mkdtemp(prefix="cobalt-bench-data-"))
    try:
        env = VectorEnv(get_task("lift"), 1, threads=1)
        rec = make_recorder(work / "worker", env, url)
        commits = []
        for i in range(args.episodes):
            drive(env, rec, 0, args.steps, seed=i, session=f"s{i}", episode=i)
            t = time.perf_counter()
            rec.finish(0, "end").result(300)
            commits.append(time.perf_counter() - t)
        rec.close()
        env.close()
        fs = s3fs.S3FileSystem(skip_instance_cache=True, **opts)
        sizes = [fs.info(p)["size"] for p in fs.find("bench/run/episodes")]
        model_size = sum(fs.info(p)["size"] for p in fs.find("bench/run/models"))
        print(
            f"episodes={args.episodes} steps={args.steps} cpus={os.cpu_count()} load={os.getloadavg()[0]:.2f}"
        )
        print(f"commit to S3 (first, with the {model_size / 1e6:.2f} MB model): {commits[0] * 1000:.0f} ms")
        rest = commits[1:] or commits
        print(
            f"commit to S3, later episodes: p50 {statistics.median(rest) * 1000:.0f} ms, "
            f"max {max(rest) * 1000:.0f} ms; object {statistics.median(sizes) / 1e3:.0f} kB"
        )
        out = work / "pulled.hdf5"
        t = time.perf_counter()
        got = pull(url, out, progress=False)
        first = time.perf_counter() - t
        t = time.perf_counter()
        again = pull(url, out, progress=False)
        second = time.perf_counter() - t
        print(
            f"pull: {got['added']} episodes in {first:.2f} s; again: {again['added']} added in {second:.2f} s"
        )
        frames = args.episodes * args.steps
        for procs in (1, 2):
            copy = work / f"render{procs}.hdf5"
            shutil.copyfile(out, copy)
            t = time.perf_counter()
            render_file(copy, ["front", "wrist"], (84, 84), processes=procs, progress=False)
            dt = time.perf_counter() - t
            print(
                f"render front+wrist 84x84, {procs} process(es): {frames} steps in {dt:.1f} s = "
                f"{2 * frames / dt:.0f} frames/s (incl. process start and HDF5 writes)"
            )
    finally:
        server.stop()
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
