"""Video for every active slot: render, encode once per session, XADD to the session's frames stream.

The service calls `VideoPipeline.publish` once per tick, after physics and the state publish, with
the active slots. Each slot's frame goes to `PoolKeys.frames(session)` (capped at FRAMES_MAXLEN)
as one entry:

    d          the access unit: Annex-B H.264 (constrained baseline), SPS/PPS before every IDR
    key        b"1" for an IDR (a viewer can start here), else b"0"
    tick       the worker tick that produced the picture
    seq        the last command seq applied to the slot when the picture was taken (-1: none yet)
    t_applied  worker time (ms, Unix epoch) that tick's commands were applied
    t_enc      worker time (ms, Unix epoch) right after encoding
    pts        90 kHz presentation time, tick * 90000 / rate (4500 per tick at 20 Hz)

An encoder lives as long as its slot's session: a new session on the slot gets a fresh encoder,
whose first frame is an IDR. `request_keyframe` (the control op `keyframe`, sent when a viewer
attaches or asks with PLI/FIR) makes the next frame of that slot an IDR; otherwise there is one
every 2 s. Frames are sent in small batches (every `flush_s` of work), so the first slot's frame
does not wait for the last slot's render.

With `threads` > 1 the slots are split over a small thread pool, each thread with its own GL
context (renderer) and its slots' encoders: `mjr_render` and x264 release the GIL, so on a CPU node
two threads render ~1.8x as many slots per tick as one (measured on 2 cores: 12 slots at 128x128
took 40 ms sequentially, 22 ms on two threads). With `threads` = 1 everything runs in the calling
(tick) thread.

A session's view (`set_view`, from the control op `view`): the task's render camera by default, or any
of the model's cameras, one (switched) or several side by side in one picture (tiled: N x width). A
new view gets a fresh encoder of its size, so its first frame is an IDR and the browser's decoder
takes the new resolution from its SPS; the media service passes it through unchanged.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import mujoco
import numpy as np
import redis

from protocol.keys import FRAMES_MAXLEN, PoolKeys
from protocol.streams import FrameEntry
from worker import metrics
from worker.encode import PTS_HZ, SessionEncoder
from worker.render import SlotRenderer
from worker.tasks import RenderSpec

GOP_SECONDS = 2.0
log = logging.getLogger("cobalt.worker.video")


def parse_video(value: str | None, default: RenderSpec) -> RenderSpec | None:
    """`--video` / COBALT_VIDEO: off|0|"" -> None; on -> the task's spec; 128 -> 128x128; WxH."""
    value = (value or "").strip().lower()
    if value in ("", "off", "0", "no", "false"):
        return None
    if value in ("on", "1", "yes", "true"):
        return default
    w, sep, h = value.partition("x")
    try:
        width, height = int(w), int(h if sep else w)
    except ValueError:
        raise ValueError(f"video must be off, on, N or WxH, got {value!r}") from None
    if not (16 <= width <= 4096 and 16 <= height <= 4096) or width % 2 or height % 2:
        raise ValueError(f"video size must be even and 16..4096, got {width}x{height}")
    return replace(default, width=width, height=height)


@dataclass
class VideoStats:
    """Cumulative wall seconds per stage and output totals (the benchmark reads the deltas)."""

    render_s: float = 0.0
    encode_s: float = 0.0
    publish_s: float = 0.0
    frames: int = 0
    keyframes: int = 0
    bytes: int = 0

    def add(self, other: VideoStats) -> None:
        for name in ("render_s", "encode_s", "publish_s", "frames", "keyframes", "bytes"):
            setattr(self, name, getattr(self, name) + getattr(other, name))


class VideoPipeline:
    """The per-worker video state: one renderer per render thread, one encoder per attached session."""

    def __init__(
        self,
        model: mujoco.MjModel,
        spec: RenderSpec,
        n_slots: int,
        hz: float = 20.0,
        labels: tuple[str, str] = ("", ""),
        threads: int = 1,
        flush_s: float = 0.01,
        codec: str = "libx264",
    ) -> None:
        self.model = model
        self.codec = codec  # libx264 or h264_nvenc (worker.backends decides)
        self.spec = spec
        self.hz = hz
        self.fps = hz / max(1, spec.fps_divisor)
        self.pts_per_tick = round(PTS_HZ / hz)
        self.gop = max(1, round(GOP_SECONDS * self.fps))
        self.flush_s = flush_s
        self.stats = VideoStats()
        self.threads = max(1, threads)
        self._labels = labels
        # Metric children looked up once here, not per frame (a label lookup takes a lock and a dict).
        self._render_seconds = metrics.RENDER_SECONDS.labels(*labels)
        self._encode_seconds = metrics.ENCODE_SECONDS.labels(*labels)
        self._video_bytes = metrics.VIDEO_BYTES.labels(*labels)
        self._keyframes = metrics.VIDEO_KEYFRAMES.labels(*labels)
        self._local = threading.local()  # .renderer: this thread's SlotRenderer (its GL context)
        self._pool = ThreadPoolExecutor(self.threads, "cobalt-video") if self.threads > 1 else None
        self._opened = False
        self._encoders: list[SessionEncoder | None] = [None] * n_slots
        self._sessions = [""] * n_slots
        self._want_key = [False] * n_slots
        self._camera_names = {model.camera(i).name for i in range(model.ncam)}
        self._views: list[tuple[str, tuple[str, ...]]] = [("", ())] * n_slots  # (session, cameras) asked
        self._enc_views: list[tuple[str, ...]] = [()] * n_slots  # what each slot's encoder encodes

    # ------------------------------------------------------------ GL contexts
    def _renderer(self) -> SlotRenderer:
        renderer = getattr(self._local, "renderer", None)
        if renderer is None:
            renderer = self._local.renderer = SlotRenderer(self.model, self.spec)
        return renderer

    def _on_every_thread(self, fn: str) -> None:
        """Run `fn` once in each pool thread: a barrier keeps every job on a thread of its own."""
        assert self._pool is not None
        barrier = threading.Barrier(self.threads)

        def job() -> None:
            barrier.wait(timeout=60)
            getattr(self, fn)()

        for future in [self._pool.submit(job) for _ in range(self.threads)]:
            future.result()

    def _close_local(self) -> None:
        renderer = getattr(self._local, "renderer", None)
        if renderer is not None:
            renderer.close()
            self._local.renderer = None

    def open(self) -> None:
        """Create the GL context(s) now (in the tick thread, or each pool thread): fail early if no GL."""
        if self._opened:
            return
        if self._pool is None:
            self._renderer()
        else:
            self._on_every_thread("_renderer")
        self._opened = True

    def close(self) -> None:
        self._drop_detached(set())
        if self._pool is None:
            self._close_local()
        else:
            if self._opened:
                self._on_every_thread("_close_local")
            self._pool.shutdown(wait=True)
            self._pool = None
        self._opened = False

    # ------------------------------------------------------------ sessions
    def request_keyframe(self, slot: int) -> None:
        if 0 <= slot < len(self._want_key):
            self._want_key[slot] = True

    def set_view(self, slot: int, session: str, cameras: Sequence[str]) -> bool:
        """Show `cameras` (side by side, in order) in this session's video from the next frame."""
        unknown = [c for c in cameras if c not in self._camera_names]
        if not 0 <= slot < len(self._views) or not cameras or unknown:
            log.warning("view %s for slot %d ignored: unknown camera(s) %s", list(cameras), slot, unknown)
            return False
        self._views[slot] = (session, tuple(cameras))
        return True

    def view(self, slot: int, session: str) -> tuple[str, ...]:
        """The cameras this session's video shows: what it asked for, else the task's render camera."""
        asked_by, cameras = self._views[slot]
        return cameras if asked_by == session and cameras else (self.spec.camera,)

    def _encoder(self, slot: int, session: str) -> SessionEncoder:
        enc = self._encoders[slot]
        view = self.view(slot, session)
        if enc is None or self._sessions[slot] != session or self._enc_views[slot] != view:
            if enc is not None:
                enc.close()
            tiled = replace(self.spec, width=self.spec.width * len(view))
            enc = SessionEncoder(
                tiled.width, tiled.height, tiled.bitrate, self.fps, self.gop, codec=self.codec
            )
            self._encoders[slot], self._sessions[slot], self._enc_views[slot] = enc, session, view
        if self._want_key[slot]:
            enc.request_keyframe()
            self._want_key[slot] = False
        return enc

    def _drop_detached(self, active: set[int]) -> None:
        for slot, enc in enumerate(self._encoders):
            if enc is not None and slot not in active:
                enc.close()
                self._encoders[slot], self._sessions[slot] = None, ""
            if slot not in active:
                self._views[slot], self._enc_views[slot] = ("", ()), ()

    # ------------------------------------------------------------ one tick
    def publish(
        self,
        client: redis.Redis,
        pool: PoolKeys,
        tick: int,
        datas: Sequence[mujoco.MjData],
        slots: Sequence[tuple[int, str, int]],
        applied_ms: float,
    ) -> int:
        """Render, encode and XADD one frame per (slot, session, seq); returns the frames sent."""
        self._drop_detached({slot for slot, _, _ in slots})
        if not slots or tick % max(1, self.spec.fps_divisor):
            return 0
        self.open()
        jobs = [
            (slot, session, seq, self._encoder(slot, session), self._enc_views[slot])
            for slot, session, seq in slots
        ]
        pts = tick * self.pts_per_tick
        if self._pool is None:
            results = [self._run(client, pool, tick, pts, datas, jobs, applied_ms)]
        else:
            size = -(-len(jobs) // self.threads)
            chunks = [jobs[i : i + size] for i in range(0, len(jobs), size)]
            futures = [
                self._pool.submit(self._run, client, pool, tick, pts, datas, c, applied_ms) for c in chunks
            ]
            results = [f.result() for f in futures]
        for part in results:
            self.stats.add(part)
        return sum(part.frames for part in results)

    def _run(
        self,
        client: redis.Redis,
        pool: PoolKeys,
        tick: int,
        pts: int,
        datas: Sequence[mujoco.MjData],
        jobs: Sequence[tuple[int, str, int, SessionEncoder, tuple[str, ...]]],
        applied_ms: float,
    ) -> VideoStats:
        """Render + encode + XADD a chunk of slots in this thread (its own renderer and pipeline)."""
        renderer = self._renderer()
        st = VideoStats()
        pipe = client.pipeline(transaction=False)
        batch_start = time.perf_counter()
        for slot, session, seq, enc, view in jobs:
            t0 = time.perf_counter()
            rgb = self._picture(renderer, datas[slot], view)
            t1 = time.perf_counter()
            frame = enc.encode(rgb, pts)
            t2 = time.perf_counter()
            st.render_s += t1 - t0
            st.encode_s += t2 - t1
            self._render_seconds.observe(t1 - t0)
            self._encode_seconds.observe(t2 - t1)
            if frame is None:
                continue
            entry = FrameEntry(
                frame.data, frame.keyframe, tick, seq, applied_ms, time.time() * 1000.0, frame.pts
            )
            pipe.xadd(pool.frames(session), entry.fields(), maxlen=FRAMES_MAXLEN, approximate=True)
            st.frames += 1
            st.keyframes += frame.keyframe
            st.bytes += len(frame.data)
            self._video_bytes.inc(len(frame.data))
            if frame.keyframe:
                self._keyframes.inc()
            if t2 - batch_start >= self.flush_s:
                st.publish_s += self._flush(pipe)
                batch_start = time.perf_counter()
        st.publish_s += self._flush(pipe)
        return st

    def _picture(self, renderer: SlotRenderer, data: mujoco.MjData, view: tuple[str, ...]) -> np.ndarray:
        """One camera's picture, or the view's cameras side by side (one copy each into a new frame)."""
        if len(view) == 1:
            return renderer.render(data, view[0])
        w = self.spec.width
        out = np.empty((self.spec.height, w * len(view), 3), dtype=np.uint8)
        for i, camera in enumerate(view):
            out[:, i * w : (i + 1) * w] = renderer.render(data, camera)
        return out

    @staticmethod
    def _flush(pipe: redis.client.Pipeline) -> float:
        if not len(pipe):
            return 0.0
        t0 = time.perf_counter()
        pipe.execute()
        return time.perf_counter() - t0
