"""Video in the worker: lowpoly visuals, offscreen render, H.264 encode, the pipeline's frames stream."""

from __future__ import annotations

import av
import mujoco
import numpy as np
import pytest
import redis
from prometheus_client import REGISTRY

from protocol.keys import PoolKeys
from worker import meshes
from worker import metrics as worker_metrics
from worker.encode import SessionEncoder
from worker.engine import VectorEnv
from worker.render import SlotRenderer
from worker.tasks import RenderSpec, get_task
from worker.video import VideoPipeline, parse_video

LIFT = get_task("lift")


@pytest.fixture(scope="module")
def env() -> VectorEnv:
    with VectorEnv(LIFT, 2, threads=1) as e:
        yield e


@pytest.fixture(scope="module")
def renderer(env: VectorEnv) -> SlotRenderer:
    r = SlotRenderer(env.model, RenderSpec())
    yield r
    r.close()


def decode(units: list[bytes]) -> list[av.VideoFrame]:
    """Decode access units one packet each, as a pass-through receiver gets them."""
    dec = av.CodecContext.create("h264", "r")
    return [f for u in units for f in dec.decode(av.Packet(u))]


def moving_frames(env: VectorEnv, renderer: SlotRenderer, n: int) -> list[np.ndarray]:
    pos, quat = env.ee_pose(0)
    out = []
    for k in range(n):
        target = pos + np.array([0.0, 0.01 * k, 0.0])
        env.step(target[None].repeat(2, 0), quat[None].repeat(2, 0), np.zeros(2), np.array([True, False]))
        out.append(renderer.render(env.data[0]).copy())
    return out


def test_lowpoly_visual_meshes_are_shipped_and_used(env: VectorEnv) -> None:
    m = env.model
    viz = [i for i in range(m.nmesh) if m.mesh(i).name.endswith("_viz")]
    assert sum(int(m.mesh_facenum[i]) for i in viz) <= 30_000
    files = sorted(meshes.LOWPOLY_DIR.glob("*.stl"))
    assert len(files) >= 9 and sum(f.stat().st_size for f in files) < 2_000_000
    assert all(m.geom_contype[g] == 0 for g in range(m.ngeom) if m.geom_dataid[g] in viz)


def test_front_camera_render_is_not_blank(env: VectorEnv, renderer: SlotRenderer) -> None:
    img = renderer.render(env.data[0])
    assert img.shape == (128, 128, 3) and img.dtype == np.uint8
    assert img.astype(float).var() > 100  # table, robot, floor: not one flat colour
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50


def test_ten_frames_encode_to_decodable_h264(env: VectorEnv, renderer: SlotRenderer) -> None:
    enc = SessionEncoder(128, 128, bitrate=150_000)
    units = [enc.encode(img, k * 4500) for k, img in enumerate(moving_frames(env, renderer, 10))]
    assert all(u is not None for u in units)
    assert units[0].keyframe and not any(u.keyframe for u in units[1:])
    assert units[0].data.startswith(b"\x00\x00\x00\x01") and b"\x00\x00\x01\x67\x42" in units[0].data
    frames = decode([u.data for u in units])
    assert len(frames) == 10 and (frames[0].width, frames[0].height) == (128, 128)


def test_forced_keyframe_is_an_idr_with_parameter_sets(env: VectorEnv, renderer: SlotRenderer) -> None:
    enc = SessionEncoder(128, 128)
    imgs = moving_frames(env, renderer, 6)
    units = []
    for k, img in enumerate(imgs):
        if k == 4:
            enc.request_keyframe()
        units.append(enc.encode(img, k * 4500))
    assert [u.keyframe for u in units] == [True, False, False, False, True, False]
    assert b"\x00\x00\x01\x67" in units[4].data  # SPS repeated: a viewer can start here
    assert len(decode([u.data for u in units[4:]])) == 2


def test_parse_video() -> None:
    base = RenderSpec()
    assert parse_video("off", base) is None and parse_video(None, base) is None
    assert parse_video("on", base) == base
    assert (parse_video("256", base).width, parse_video("256", base).height) == (256, 256)
    assert (parse_video("320x240", base).width, parse_video("320x240", base).height) == (320, 240)
    with pytest.raises(ValueError):
        parse_video("127", base)


def test_pipeline_publishes_frames_and_new_session_gets_new_encoder(env: VectorEnv, redis_url: str) -> None:
    client = redis.Redis.from_url(redis_url)
    pool = PoolKeys("lift", "local")
    video = VideoPipeline(env.model, RenderSpec(), 2)
    try:
        for tick in range(1, 4):
            video.publish(client, pool, tick, env.data, [(0, "s1", 7)], 1000.0)
        video.request_keyframe(0)
        video.publish(client, pool, 4, env.data, [(0, "s1", 8)], 1000.0)
        video.publish(client, pool, 5, env.data, [(0, "s2", -1)], 1000.0)  # slot reused
    finally:
        video.close()
    entries = client.xrange(pool.frames("s1"))
    assert [e[1][b"key"] for e in entries] == [b"1", b"0", b"0", b"1"]
    first = entries[0][1]
    assert int(first[b"tick"]) == 1 and int(first[b"pts"]) == 4500 and int(first[b"seq"]) == 7
    assert float(first[b"t_enc"]) > 0 and float(first[b"t_applied"]) == 1000.0
    assert len(decode([e[1][b"d"] for e in entries])) == 4
    ((_, s2),) = client.xrange(pool.frames("s2"))
    assert s2[b"key"] == b"1"


def test_render_spec_options_reach_the_renderer(env: VectorEnv) -> None:
    spec = RenderSpec(width=64, height=48, camera="top", reflections=True)
    r = SlotRenderer(env.model, spec)
    try:
        assert r.render(env.data[0]).shape == (48, 64, 3)
        assert r._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION]
        assert not r._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW]
    finally:
        r.close()
    with pytest.raises(ValueError, match="camera"):
        SlotRenderer(env.model, RenderSpec(camera="nope"))


def test_pipeline_on_two_render_threads_matches_the_single_thread_one(env: VectorEnv, redis_url: str) -> None:
    client = redis.Redis.from_url(redis_url)
    pool = PoolKeys("lift", "local")
    streams = {}
    for threads in (1, 2):
        video = VideoPipeline(env.model, RenderSpec(), 2, threads=threads)
        try:
            video.open()
            for tick in range(1, 4):
                video.publish(
                    client, pool, tick, env.data, [(0, f"a{threads}", 1), (1, f"b{threads}", 1)], 0.0
                )
        finally:
            video.close()
        streams[threads] = [[e[1][b"d"] for e in client.xrange(pool.frames(f"{s}{threads}"))] for s in "ab"]
        assert video.stats.frames == 6 and video.stats.keyframes == 2
    # Same pictures, same bits: each thread's GL context renders exactly what the tick thread's does.
    assert streams[1] == streams[2]


def test_pipeline_metrics_count_every_frame_under_task_and_region(
    env: VectorEnv, redis_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Render/encode times, bytes and keyframes land under the pool's labels; the metric children
    are looked up when the pipeline is built, not once per frame."""
    labels = ("lift", "metrics-test")
    lookups: list[tuple[str, ...]] = []
    for metric in (
        worker_metrics.RENDER_SECONDS,
        worker_metrics.ENCODE_SECONDS,
        worker_metrics.VIDEO_BYTES,
        worker_metrics.VIDEO_KEYFRAMES,
    ):
        real = metric.labels

        def spy(*values: str, _real=real) -> object:
            lookups.append(values)
            return _real(*values)

        monkeypatch.setattr(metric, "labels", spy)
    client = redis.Redis.from_url(redis_url)
    pool = PoolKeys("lift", "metrics-test")
    video = VideoPipeline(env.model, RenderSpec(), 1, labels=labels)
    built = len(lookups)
    try:
        for tick in range(1, 6):
            video.publish(client, pool, tick, env.data, [(0, "m1", tick)], 1000.0)
    finally:
        video.close()
    assert built == 4 and len(lookups) == 4  # none per frame
    entries = client.xrange(pool.frames("m1"))
    sample = REGISTRY.get_sample_value
    tags = {"task": "lift", "region": "metrics-test"}
    assert sample("cobalt_worker_render_seconds_count", tags) == 5
    assert sample("cobalt_worker_encode_seconds_count", tags) == 5
    assert sample("cobalt_worker_video_bytes_total", tags) == sum(len(e[1][b"d"]) for e in entries)
    assert sample("cobalt_worker_video_keyframes_total", tags) == sum(e[1][b"key"] == b"1" for e in entries)
