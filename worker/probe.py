"""The thin shell of `worker.backends`: find out what this node can do, as a `Probe` value.

Each probe catches its own failure and records why (a node without NVENC or Warp is normal); the
decision is `backends.select`'s. Probing GL creates (and drops) one 1x1 context in the calling
thread; probing NVENC opens (and drops) one 64x64 encoder; probing Warp imports it.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Mapping
from typing import TYPE_CHECKING

from worker import backends
from worker.backends import Probe, Selection

if TYPE_CHECKING:
    import mujoco

log = logging.getLogger("cobalt.worker.backends")


def probe_gl() -> tuple[str | None, str, str, str]:
    """(backend, vendor, renderer, error) of a 1x1 context of MuJoCo's GL platform."""
    import mujoco

    backend = getattr(getattr(mujoco, "GLContext", None), "__module__", "") or ""
    name = backend.rsplit(".", 1)[-1] if backend.startswith(("mujoco.egl", "mujoco.osmesa")) else None
    if name is None:
        return None, "", "", f"mujoco's GL platform is {backend!r}, not EGL/OSMesa (set MUJOCO_GL)"
    try:
        ctx = mujoco.GLContext(1, 1)
        ctx.make_current()
        try:
            from OpenGL import GL

            vendor = (GL.glGetString(GL.GL_VENDOR) or b"").decode(errors="replace")
            renderer = (GL.glGetString(GL.GL_RENDERER) or b"").decode(errors="replace")
        finally:
            ctx.free()
    except Exception as exc:  # no display, no driver, no libEGL: the reason is the answer
        return None, "", "", f"{type(exc).__name__}: {exc}"
    return name, vendor, renderer, ""


def probe_codecs() -> tuple[frozenset[str], str]:
    """PyAV's H.264 encoders, and why h264_nvenc does not open ("" when it does)."""
    import av

    names = frozenset(n for n in ("libx264", "h264_nvenc") if n in av.codecs_available)
    if "h264_nvenc" not in names:
        return names, "PyAV has no h264_nvenc"
    try:
        from worker.encode import SessionEncoder

        SessionEncoder(64, 64, codec="h264_nvenc").close()
    except Exception as exc:  # no GPU / driver / libnvidia-encode: PyAV still lists the codec
        return names, f"{type(exc).__name__}: {getattr(exc, 'strerror', None) or exc}"
    return names, ""


def probe_warp() -> tuple[str | None, bool, str]:
    """(warp version, CUDA device present, error) for MuJoCo Warp."""
    try:
        import warp

        warp.config.quiet = True  # no banner in the worker's log (mujoco_warp initialises Warp)
        import mujoco_warp  # noqa: F401
    except Exception as exc:
        return None, False, f"{type(exc).__name__}: {exc}"
    try:
        cuda = bool(warp.get_cuda_device_count())
    except Exception:
        cuda = False
    return str(warp.config.version), cuda, ""


def probe(video: bool = True, warp: bool = True) -> Probe:
    """The facts `backends.select` needs; GL and codecs only with video, Warp only if asked."""
    gl, vendor, renderer, gl_error = probe_gl() if video else (None, "", "", "video off")
    codecs, nvenc_error = probe_codecs() if video else (frozenset(), "video off")
    warp_version, cuda, warp_error = probe_warp() if warp else (None, False, "not probed")
    return Probe(gl, vendor, renderer, gl_error, codecs, nvenc_error, warp_version, cuda, warp_error)


def choose(
    slots: int,
    video: bool,
    model: mujoco.MjModel | None = None,
    env: Mapping[str, str] | None = None,
) -> Selection:
    """Probe, decide and log the decision (MUJOCO_EGL_DEVICE_ID was set by `worker/__init__`).

    Whether MuJoCo Warp supports the task's `model` is checked only where Warp would be chosen.
    """
    env = os.environ if env is None else env
    found = probe(video, backends.wants_warp_probe(env, slots))
    selection = backends.select(env, found, slots, video)
    if selection.engine.name == "warp" and model is not None:
        from worker.warp_engine import unsupported_reason

        reason = unsupported_reason(model)
        if reason:
            selection = backends.select(env, dataclasses.replace(found, warp_task_error=reason), slots, video)
    log.info("backends: %s", selection.describe())
    return selection
