"""Which renderer, encoder and physics engine a worker uses: one pure decision over probed facts.

A worker picks its backends once, at start. The facts (what GL context MuJoCo got and whose driver
it is, which H.264 encoders PyAV has and whether NVENC really opens, whether Warp imports and sees a
CUDA device) are probed by `worker.probe` and handed in as a `Probe` value, with the environment as
a mapping; `select` returns the choice of each backend with the reason, or raises `BackendError`
when an explicit override names something this node cannot do (a worker that was told to use NVENC
must not quietly burn CPU on x264). Nothing here touches GL, PyAV or Warp, so every branch has a
unit test without a GPU.

Overrides (unset or `auto`: decided from the probe):
    COBALT_RENDER  egl | osmesa    the GL platform (MUJOCO_GL follows it, see `gl_env`)
    COBALT_ENCODER nvenc | x264    PyAV's h264_nvenc or libx264
    COBALT_ENGINE  mujoco | warp   the CPU VectorEnv or MuJoCo Warp's batched engine
    MUJOCO_EGL_DEVICE_ID / COBALT_GPU_INDEX   which EGL device (GPU) renders on a multi-GPU node
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:  # no mujoco import here: worker/__init__ calls gl_platform before mujoco loads
    from worker.tasks import RenderSpec

Render = Literal["egl", "osmesa"]
Encoder = Literal["nvenc", "x264"]
Engine = Literal["mujoco", "warp"]
RENDERS: tuple[Render, ...] = ("egl", "osmesa")
ENCODERS: tuple[Encoder, ...] = ("nvenc", "x264")
ENGINES: tuple[Engine, ...] = ("mujoco", "warp")
CODEC = {"nvenc": "h264_nvenc", "x264": "libx264"}  # PyAV codec names
# `auto` picks Warp only where batching pays: a CUDA device and at least this many slots per worker.
WARP_AUTO_MIN_SLOTS = 64


class BackendError(ValueError):
    """An override names an unknown backend, or one this node cannot run (the message says why)."""


@dataclass(frozen=True)
class Probe:
    """What `worker.probe` found, as plain values. None/empty: not there (the *_error says why)."""

    gl_backend: str | None = None  # the platform MuJoCo loaded: "egl" | "osmesa" | None (failed)
    gl_vendor: str = ""  # glGetString(GL_VENDOR), e.g. "NVIDIA Corporation", "Mesa"
    gl_renderer: str = ""  # glGetString(GL_RENDERER), e.g. "llvmpipe (LLVM 19.1.7, 256 bits)"
    gl_error: str = ""
    codecs: frozenset[str] = frozenset()  # PyAV's available encoder names
    nvenc_error: str = ""  # "" when an h264_nvenc context opened, else why not
    warp_version: str | None = None  # mujoco_warp + warp importable: warp's version
    warp_cuda: bool = False  # Warp sees a CUDA device
    warp_error: str = ""
    warp_task_error: str = ""  # "" when the task's model is supported by MuJoCo Warp, else why not


@dataclass(frozen=True)
class Choice:
    name: str
    reason: str


@dataclass(frozen=True)
class Selection:
    """The backends of one worker process and why each was chosen (logged at start, exported)."""

    render: Choice  # name: egl | osmesa
    gpu_render: bool  # an NVIDIA device renders: the task's full-quality spec
    egl_device: int | None  # the EGL device index (MUJOCO_EGL_DEVICE_ID) on a GPU, else None
    encoder: Choice  # name: nvenc | x264
    engine: Choice  # name: mujoco | warp
    warp_device: str  # "cuda:N" or "cpu" when engine is warp, else ""

    @property
    def codec(self) -> str:
        return CODEC[self.encoder.name]

    def labels(self) -> dict[str, str]:
        """The `cobalt_worker_backend_info` labels."""
        return {
            "render": self.render.name,
            "render_device": "gpu" if self.gpu_render else "cpu",
            "encoder": self.encoder.name,
            "engine": self.engine.name,
        }

    def describe(self) -> str:
        return (
            f"render={self.render.name} ({self.render.reason}); encoder={self.encoder.name} "
            f"({self.encoder.reason}); engine={self.engine.name} ({self.engine.reason})"
        )


def _override(env: Mapping[str, str], var: str, allowed: tuple[str, ...]) -> str | None:
    value = env.get(var, "").strip().lower()
    if value in ("", "auto"):
        return None
    if value not in allowed:
        raise BackendError(f"{var}={value!r}: expected one of {', '.join(allowed)} or auto")
    return value


def gl_env(env: Mapping[str, str]) -> dict[str, str]:
    """What to set before mujoco is imported (it picks its GL platform and EGL device once, then).

    MUJOCO_GL: an explicit one, else COBALT_RENDER, else egl. MUJOCO_EGL_DEVICE_ID: an explicit
    one, else the pool's COBALT_GPU_INDEX. A malformed value is left for `select` to reject.
    """
    out = {"MUJOCO_GL": env.get("MUJOCO_GL", "").strip().lower()}
    if not out["MUJOCO_GL"]:
        wanted = env.get("COBALT_RENDER", "").strip().lower()
        out["MUJOCO_GL"] = wanted if wanted in RENDERS else "egl"
    device = env.get("MUJOCO_EGL_DEVICE_ID", "").strip() or env.get("COBALT_GPU_INDEX", "").strip()
    if device:
        out["MUJOCO_EGL_DEVICE_ID"] = device
    return out


def _device_index(env: Mapping[str, str]) -> int:
    for var in ("MUJOCO_EGL_DEVICE_ID", "COBALT_GPU_INDEX"):
        raw = env.get(var, "").strip()
        if raw:
            try:
                index = int(raw)
            except ValueError:
                raise BackendError(f"{var}={raw!r}: expected a device index (0, 1, ...)") from None
            if index < 0:
                raise BackendError(f"{var}={raw!r}: a device index is >= 0")
            return index
    return 0


def is_nvidia(vendor: str, renderer: str) -> bool:
    return "nvidia" in f"{vendor} {renderer}".lower()


def _render(env: Mapping[str, str], probe: Probe) -> tuple[Choice, bool, int | None]:
    wanted = _override(env, "COBALT_RENDER", RENDERS)
    loaded = probe.gl_backend
    if wanted is not None and loaded is not None and wanted != loaded:
        raise BackendError(
            f"COBALT_RENDER={wanted} but MuJoCo loaded {loaded} (MUJOCO_GL={loaded}): unset one of them"
        )
    if loaded is None:
        hint = "; try COBALT_RENDER=osmesa" if (wanted or "egl") == "egl" else ""
        raise BackendError(f"no headless GL ({wanted or 'egl'}): {probe.gl_error or 'unknown error'}{hint}")
    gpu = is_nvidia(probe.gl_vendor, probe.gl_renderer)
    how = "requested" if wanted else "auto"
    driver = f"{probe.gl_vendor} / {probe.gl_renderer}".strip(" /")
    if gpu:
        device = _device_index(env) if loaded == "egl" else None
        where = f" device {device}" if device is not None else ""
        return Choice(loaded, f"{how}: {driver}{where}, full-quality spec"), True, device
    return Choice(loaded, f"{how}: no NVIDIA GL ({driver}), the task's CPU spec"), False, None


def _encoder(env: Mapping[str, str], probe: Probe) -> Choice:
    wanted = _override(env, "COBALT_ENCODER", ENCODERS)
    nvenc_ok = CODEC["nvenc"] in probe.codecs and not probe.nvenc_error
    nvenc_why = (
        probe.nvenc_error or "h264_nvenc did not open"
        if CODEC["nvenc"] in probe.codecs
        else "PyAV has no h264_nvenc"
    )
    x264_ok = CODEC["x264"] in probe.codecs
    if wanted == "nvenc":
        if not nvenc_ok:
            raise BackendError(f"COBALT_ENCODER=nvenc but NVENC is unavailable: {nvenc_why}")
        return Choice("nvenc", "requested")
    if wanted == "x264":
        if not x264_ok:
            raise BackendError("COBALT_ENCODER=x264 but PyAV has no libx264")
        return Choice("x264", "requested")
    if nvenc_ok:
        return Choice("nvenc", "auto: h264_nvenc opens")
    if not x264_ok:
        raise BackendError(f"no H.264 encoder: PyAV has no libx264 and NVENC is unavailable ({nvenc_why})")
    return Choice("x264", f"auto: NVENC unavailable ({nvenc_why})")


def _engine(env: Mapping[str, str], probe: Probe, slots: int) -> tuple[Choice, str]:
    wanted = _override(env, "COBALT_ENGINE", ENGINES)
    index = _device_index(env)
    warp_why = probe.warp_error or probe.warp_task_error
    if probe.warp_version is None and not warp_why:
        warp_why = "mujoco_warp is not installed (pip install 'cobalt-teleop[warp]')"
    if wanted == "warp":
        if warp_why:
            raise BackendError(f"COBALT_ENGINE=warp but MuJoCo Warp cannot run this task: {warp_why}")
        device = f"cuda:{index}" if probe.warp_cuda else "cpu"
        note = "" if probe.warp_cuda else " (no CUDA device: Warp's CPU device, slow)"
        return Choice("warp", f"requested, warp {probe.warp_version} on {device}{note}"), device
    if wanted == "mujoco":
        return Choice("mujoco", "requested"), ""
    if slots < WARP_AUTO_MIN_SLOTS:
        return Choice("mujoco", f"auto: {slots} slots < {WARP_AUTO_MIN_SLOTS}, batching does not pay"), ""
    if warp_why:
        return Choice("mujoco", f"auto: Warp unavailable ({warp_why})"), ""
    if not probe.warp_cuda:
        return Choice("mujoco", "auto: Warp has no CUDA device"), ""
    return Choice("warp", f"auto: CUDA device {index} and {slots} slots"), f"cuda:{index}"


def wants_warp_probe(env: Mapping[str, str], slots: int) -> bool:
    """Whether Warp could be chosen at all: importing it costs seconds, so the shell asks first."""
    wanted = env.get("COBALT_ENGINE", "").strip().lower()
    return wanted == "warp" or (wanted in ("", "auto") and slots >= WARP_AUTO_MIN_SLOTS)


def select(env: Mapping[str, str], probe: Probe, slots: int = 1, video: bool = True) -> Selection:
    """The backends for a worker of `slots` slots; with video off, render/encoder are not required.

    Raises BackendError for a malformed override or an override this node cannot honour.
    """
    if video:
        render, gpu, device = _render(env, probe)
        encoder = _encoder(env, probe)
    else:
        _override(env, "COBALT_RENDER", RENDERS)  # still reject a malformed value
        _override(env, "COBALT_ENCODER", ENCODERS)
        render, gpu, device = Choice(probe.gl_backend or "egl", "video off"), False, None
        encoder = Choice("x264", "video off")
    engine, warp_device = _engine(env, probe, slots)
    return Selection(render, gpu, device, encoder, engine, warp_device)


def full_quality(spec: RenderSpec) -> RenderSpec:
    """The look a GPU affords: 4x MSAA, shadows and reflections (size and frame rate unchanged)."""
    return dataclasses.replace(spec, msaa=max(spec.msaa, 4), shadows=True, reflections=True)


def render_spec(selection: Selection, spec: RenderSpec) -> RenderSpec:
    """The task's spec on a CPU renderer (llvmpipe/OSMesa), its full-quality variant on a GPU."""
    return full_quality(spec) if selection.gpu_render else spec
