"""Stand-in for the worker's video: H.264 frames that follow the session's state, XADDed to its stream.

Used until (or unless) the worker publishes frames itself (COBALT_VIDEO). It honours the frames
contract exactly (fields d, key, tick, seq, t_applied, t_enc, pts = tick*4500; Annex-B baseline,
SPS/PPS on every IDR) and the `keyframe` control op, so the media service and the browser are
tested as they will run. Each state message becomes one frame drawn from it (a top view: the end
effector is a dot that moves with it), so command -> frame latency is measured honestly.
"""

from __future__ import annotations

import threading
import time
from fractions import Fraction

import av
import msgspec
import numpy as np
import redis

from protocol.keys import FRAMES_MAXLEN, PoolKeys

SIZE = 128
GOP = 40


class SyntheticVideo:
    def __init__(self, redis_url: str, pool: PoolKeys, session: str, worker: str) -> None:
        self.r = redis.Redis.from_url(redis_url)
        self.pool, self.session, self.worker = pool, session, worker
        self.frames = self.keyframes = self.keyframe_requests = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="synthetic-video", daemon=True)
        ctx = av.CodecContext.create("libx264", "w")
        ctx.width = ctx.height = SIZE
        ctx.pix_fmt = "yuv420p"
        ctx.time_base = Fraction(1, 90_000)
        ctx.framerate = Fraction(20)
        ctx.gop_size = GOP
        ctx.max_b_frames = 0
        ctx.options = {
            "preset": "ultrafast",
            "tune": "zerolatency",
            "profile": "baseline",
            "forced-idr": "1",
            "x264-params": f"keyint={GOP}:min-keyint={GOP}:scenecut=0:repeat-headers=1:annexb=1",
        }
        ctx.open()
        self.ctx = ctx

    def start(self) -> SyntheticVideo:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)

    def _picture(self, state: dict) -> np.ndarray:
        img = np.full((SIZE, SIZE, 3), 40, np.uint8)
        img[::16, :, :] = 70
        img[:, ::16, :] = 70
        x, y, z = state["ee"]["p"]
        # top view, 1 px = 4 mm, centred on (0.0, 0.0); z sets the dot's size
        col = int(SIZE / 2 - y * 250)
        row = int(SIZE / 2 - (x - 0.0) * 250)
        rad = int(max(3, min(12, 4 + z * 10)))
        rr, cc = np.ogrid[:SIZE, :SIZE]
        mask = (rr - row) ** 2 + (cc - col) ** 2 <= rad * rad
        closed = state.get("gripper", 1.0) < 0.5
        img[mask] = (230, 120, 40) if closed else (60, 200, 240)
        return img

    def _run(self) -> None:
        state_key, control_key = self.pool.state(self.session), self.pool.control(self.worker)
        last_state, last_control = b"$", b"$"
        force = True
        while not self._stop.is_set():
            reply = self.r.xread({state_key: last_state, control_key: last_control}, block=200, count=8)
            for key, entries in reply or []:
                if key.decode() == control_key:
                    last_control = entries[-1][0]
                    for _, f in entries:
                        if f.get(b"op") == b"keyframe" and f.get(b"session", b"").decode() == self.session:
                            self.keyframe_requests += 1
                            force = True
                    continue
                last_state = entries[-1][0]
                for _, f in entries:
                    state = msgspec.json.decode(f[b"m"])
                    if state.get("type") != "state":
                        continue
                    self._publish(state, force)
                    force = False

    def _publish(self, state: dict, force: bool) -> None:
        t0 = time.time() * 1000
        frame = av.VideoFrame.from_ndarray(self._picture(state), format="rgb24").reformat(format="yuv420p")
        tick = int(state["tick"])
        frame.pts = tick * 4500
        frame.time_base = Fraction(1, 90_000)
        if force:
            frame.pict_type = av.video.frame.PictureType.I
        packets = self.ctx.encode(frame)
        data = b"".join(bytes(p) for p in packets)
        if not data:
            return
        key = any(p.is_keyframe for p in packets)
        self.frames += 1
        self.keyframes += key
        self.r.xadd(
            self.pool.frames(self.session),
            {
                "d": data,
                "key": b"1" if key else b"0",
                "tick": tick,
                "seq": state["seq"],
                "t_applied": state["t_applied"],
                "t_enc": time.time() * 1000 - t0,
                "pts": tick * 4500,
            },
            maxlen=FRAMES_MAXLEN,
            approximate=True,
        )
