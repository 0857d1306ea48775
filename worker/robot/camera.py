"""The station's camera: a frame source (V4L2 through PyAV, or synthetic) and the session's stream.

A physical scene cannot be re-rendered from states, so the robot worker sends what a camera sees.
`CameraStream.publish` takes the source's newest picture once per control cycle, encodes it with the
same per-session `SessionEncoder` the simulation uses and XADDs it to the session's frames stream in
the same entry format (worker/video.py), so the media service passes it to WebRTC unchanged.

The source's `last_ms` (when the newest picture was captured) feeds the core's stale-video lockout:
a camera that stops delivering disables control until it delivers again.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Protocol

import numpy as np
import redis

from protocol.keys import FRAMES_MAXLEN, PoolKeys
from worker.encode import PTS_HZ, SessionEncoder

log = logging.getLogger("cobalt.robot.camera")


class FrameSource(Protocol):
    width: int
    height: int

    @property
    def last_ms(self) -> float | None:
        """Capture time (ms, Unix epoch) of the newest picture; None before the first."""

    def latest(self) -> np.ndarray | None:
        """The newest (H, W, 3) uint8 RGB picture, or None before the first."""

    def close(self) -> None: ...


class SyntheticCamera:
    """A moving test pattern, one picture per `latest()` call; `frozen` stops it (a stalled camera)."""

    def __init__(self, width: int = 128, height: int = 128, clock: Callable[[], float] = time.time) -> None:
        self.width, self.height = width, height
        self.frozen = False
        self._clock = clock
        self._n = 0
        self._last: np.ndarray | None = None
        self._last_ms: float | None = None
        yy, xx = np.mgrid[0:height, 0:width]
        self._base = ((xx * 255) // max(1, width - 1)).astype(np.uint8), ((yy * 255) // max(1, height - 1))

    @property
    def last_ms(self) -> float | None:
        return self._last_ms

    def latest(self) -> np.ndarray | None:
        if not self.frozen:
            xs, ys = self._base
            frame = np.empty((self.height, self.width, 3), dtype=np.uint8)
            frame[..., 0] = xs
            frame[..., 1] = ys.astype(np.uint8)
            frame[..., 2] = (self._n * 8) % 256  # changes every picture: the stream is visibly live
            self._n += 1
            self._last, self._last_ms = frame, self._clock() * 1000.0
        return self._last

    def close(self) -> None:
        pass


class V4L2Camera:
    """A USB/V4L2 camera read by PyAV on a background thread; keeps only the newest picture."""

    def __init__(
        self, device: str = "/dev/video0", width: int = 256, height: int = 256, fps: int = 30
    ) -> None:
        import av  # a core dependency already (the encoder); imported here to keep start-up light

        self.width, self.height = width, height
        self._container = av.open(device, format="v4l2", options={"framerate": str(fps)})
        self._lock = threading.Lock()
        self._last: np.ndarray | None = None
        self._last_ms: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            for frame in self._container.decode(video=0):
                if self._stop.is_set():
                    break
                rgb = frame.reformat(width=self.width, height=self.height, format="rgb24").to_ndarray()
                with self._lock:
                    self._last, self._last_ms = rgb, time.time() * 1000.0
        except Exception as exc:  # the camera went away: the stale-video lockout takes over
            log.error("camera stopped: %s", exc)

    @property
    def last_ms(self) -> float | None:
        with self._lock:
            return self._last_ms

    def latest(self) -> np.ndarray | None:
        with self._lock:
            return self._last

    def close(self) -> None:
        self._stop.set()
        self._container.close()


def open_camera(spec: str, width: int = 256, height: int = 256) -> FrameSource | None:
    """`off`, `synthetic`, or a V4L2 device path such as /dev/video0."""
    if spec in ("", "off"):
        return None
    if spec == "synthetic":
        return SyntheticCamera(width, height)
    return V4L2Camera(spec, width, height)


class CameraStream:
    """Encodes the camera's pictures once per session and publishes them to its frames stream."""

    def __init__(self, source: FrameSource, hz: float, bitrate: int = 400_000) -> None:
        self.source = source
        self.hz = hz
        self.bitrate = bitrate
        self.pts_per_tick = round(PTS_HZ / hz)
        self._encoder: SessionEncoder | None = None
        self._session = ""
        self.frames = 0

    def request_keyframe(self) -> None:
        if self._encoder is not None:
            self._encoder.request_keyframe()

    def publish(
        self, client: redis.Redis, pool: PoolKeys, session: str, tick: int, seq: int, applied_ms: float
    ) -> bool:
        """Encode and XADD the newest picture for this session; False if there was none."""
        rgb = self.source.latest()
        if rgb is None:
            return False
        if self._encoder is None or self._session != session:
            self._encoder = SessionEncoder(self.source.width, self.source.height, self.bitrate, self.hz)
            self._session = session
        frame = self._encoder.encode(rgb, tick * self.pts_per_tick)
        if frame is None:
            return False
        fields = {
            "d": frame.data,
            "key": b"1" if frame.keyframe else b"0",
            "tick": tick,
            "seq": seq,
            "t_applied": applied_ms,
            "t_enc": time.time() * 1000.0,
            "pts": frame.pts,
        }
        client.xadd(pool.frames(session), fields, maxlen=FRAMES_MAXLEN, approximate=True)
        self.frames += 1
        return True

    def drop(self) -> None:
        """The session left: its encoder goes with it (the next session starts on an IDR)."""
        if self._encoder is not None:
            self._encoder.close()
        self._encoder, self._session = None, ""

    def close(self) -> None:
        self.drop()
        self.source.close()
