"""H.264 encoding, once per session: the media service passes the packets to every viewer as they are.

libx264 through PyAV, tuned for interactive video on a CPU: preset ultrafast and tune zerolatency
(no B-frames, no lookahead: one access unit out per frame in, ~0.2 ms at 128x128), yuv420p and the
baseline profile (x264's baseline is constrained baseline, `42e0..`, which every browser's WebRTC
stack decodes), a keyframe every `gop` frames (2 s) and on request. The output is Annex-B with the
SPS/PPS repeated before every IDR, so a viewer can start decoding at any keyframe without
out-of-band parameter sets.

On a GPU node the same contract comes from NVENC (`codec="h264_nvenc"`, chosen by
`worker.backends`): preset p1 with tune ull (ultra-low latency: no B-frames, no lookahead, one
access unit per frame), profile baseline, CBR at the same bitrate, forced IDRs, and, since the
context has no global header, SPS/PPS repeated before every IDR in Annex-B.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import av
import numpy as np
from av.video.frame import PictureType

PTS_HZ = 90_000  # RTP's video clock: pts in the frames stream are in these units


@dataclass(frozen=True, slots=True)
class EncodedFrame:
    """One access unit: Annex-B NAL units (start codes included) of one picture."""

    data: bytes
    keyframe: bool
    pts: int  # 90 kHz


CODECS = ("libx264", "h264_nvenc")


def codec_options(codec: str, gop: int, kbps: int) -> dict[str, str]:
    """The encoder's private options for the stream contract above (low latency, baseline, IDRs)."""
    if codec == "h264_nvenc":
        return {
            "preset": "p1",
            "tune": "ull",
            "profile": "baseline",
            "rc": "cbr",
            "zerolatency": "1",
            "delay": "0",
            "forced-idr": "1",
            "bf": "0",
        }
    return {
        "preset": "ultrafast",
        "tune": "zerolatency",
        "profile": "baseline",
        "forced-idr": "1",  # a requested I frame is an IDR, where a decoder can start
        "x264-params": (
            f"keyint={gop}:min-keyint={gop}:scenecut=0:repeat-headers=1:annexb=1:"
            f"vbv-maxrate={kbps}:vbv-bufsize={kbps}"  # 1 s of buffer: caps the bursts
        ),
    }


class SessionEncoder:
    """One H.264 encoder (libx264 or h264_nvenc) for one session's picture stream; not thread-safe."""

    def __init__(
        self,
        width: int,
        height: int,
        bitrate: int = 150_000,
        fps: float = 20.0,
        gop: int = 40,
        threads: int = 1,
        codec: str = "libx264",
    ) -> None:
        if codec not in CODECS:
            raise ValueError(f"codec must be one of {CODECS}, got {codec!r}")
        if width % 2 or height % 2:
            raise ValueError(f"yuv420p needs even frame sizes, got {width}x{height}")
        self.width, self.height = width, height
        self.codec = codec
        ctx = av.CodecContext.create(codec, "w")
        ctx.width, ctx.height = width, height
        ctx.pix_fmt = "yuv420p"
        ctx.time_base = Fraction(1, PTS_HZ)
        ctx.framerate = Fraction(fps).limit_denominator(1001)
        ctx.bit_rate = bitrate
        ctx.gop_size = gop
        ctx.max_b_frames = 0
        ctx.thread_count = threads  # auto threads buy nothing at these sizes (and there are N encoders)
        kbps = max(1, bitrate // 1000)
        ctx.options = codec_options(codec, gop, kbps)
        ctx.open()
        self._ctx = ctx
        self._force_key = True  # the first frame is an IDR anyway; keep the flag honest
        self.frames = 0

    def request_keyframe(self) -> None:
        """Make the next encoded frame an IDR (a viewer joined, or a decoder lost its reference)."""
        self._force_key = True

    def encode(self, rgb: np.ndarray, pts: int) -> EncodedFrame | None:
        """Encode one (H, W, 3) uint8 RGB picture; pts strictly increasing (90 kHz).

        Returns None only if the encoder buffered the picture (never with zerolatency).
        """
        frame = av.VideoFrame.from_ndarray(rgb, format="rgb24").reformat(format="yuv420p")
        frame.pts = pts
        frame.time_base = self._ctx.time_base
        if self._force_key:
            frame.pict_type = PictureType.I
            self._force_key = False
        packets = self._ctx.encode(frame)
        self.frames += 1
        if not packets:
            return None
        data = b"".join(bytes(p) for p in packets)
        return EncodedFrame(data, any(p.is_keyframe for p in packets), pts)

    def close(self) -> None:
        """Drop the encoder without flushing: a live stream has nobody waiting for the tail."""
        self._ctx = None  # type: ignore[assignment]
