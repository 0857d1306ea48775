"""Offscreen rendering of the slots: one `mujoco.Renderer` (one GL context) per worker process.

A GL context is current in one thread only, so the renderer is created in, and used from, the tick
thread: every active slot is drawn in turn (`update_scene(data[slot])` + `render()` into one
preallocated buffer). On a CPU node this is Mesa's llvmpipe through EGL (`MUJOCO_GL=egl`, which
`worker/__init__.py` defaults to), on a GPU node the driver's EGL: the same code path. Which one,
and the spec it draws (the task's CPU spec, or `backends.full_quality` on an NVIDIA device), is
`worker.backends`'s choice; the device of a multi-GPU node is MUJOCO_EGL_DEVICE_ID.
"""

from __future__ import annotations

import threading

import mujoco
import numpy as np

from worker.tasks import RenderSpec

_HEADLESS = ("mujoco.egl", "mujoco.osmesa")


class SlotRenderer:
    """Renders any slot's MjData of one model through a fixed camera, at the task's quality.

    `render(data, camera)` draws through another of the model's cameras (the session's view: the
    operator switched or tiled them), at the same size and quality."""

    def __init__(self, model: mujoco.MjModel, spec: RenderSpec) -> None:
        backend = getattr(mujoco, "GLContext", None)
        if not getattr(backend, "__module__", "").startswith(_HEADLESS):
            raise RuntimeError(
                f"mujoco's GL backend is {getattr(backend, '__module__', None)!r}, not EGL/OSMesa: a worker "
                "renders headless; set MUJOCO_GL=egl (or osmesa) before mujoco is first imported "
                "(importing `worker` first does); CPU nodes need apt-get install libegl1 libegl-mesa0 libgl1"
            )
        cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, spec.camera)
        if cam < 0:
            names = [model.camera(i).name for i in range(model.ncam)]
            raise ValueError(f"camera {spec.camera!r} not in the model; it has {names}")
        # Both are read once, when the GL context and its framebuffers are created.
        model.vis.quality.offsamples = spec.msaa
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, spec.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, spec.height)
        self.spec = spec
        self._thread = threading.get_ident()
        self._renderer = mujoco.Renderer(model, spec.height, spec.width)
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = spec.reflections
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = spec.shadows
        self._model = model
        self._camera = self._fixed(cam)
        self._cameras = {spec.camera: self._camera}
        self._buffer = np.empty((spec.height, spec.width, 3), dtype=np.uint8)

    @staticmethod
    def _fixed(cam_id: int) -> mujoco.MjvCamera:
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        camera.fixedcamid = cam_id
        return camera

    def camera(self, name: str) -> mujoco.MjvCamera:
        """The model's camera `name` (ValueError if it has none of that name)."""
        camera = self._cameras.get(name)
        if camera is None:
            cam = mujoco.mj_name2id(self._model, mujoco.mjtObj.mjOBJ_CAMERA, name)
            if cam < 0:
                names = [self._model.camera(i).name for i in range(self._model.ncam)]
                raise ValueError(f"camera {name!r} not in the model; it has {names}")
            camera = self._cameras[name] = self._fixed(cam)
        return camera

    def render(self, data: mujoco.MjData, camera: str | None = None) -> np.ndarray:
        """RGB (H, W, 3) uint8 of `data`; the buffer is reused by the next call, so consume it now."""
        if threading.get_ident() != self._thread:
            raise RuntimeError("SlotRenderer used from a thread other than the one that created it")
        self._renderer.update_scene(data, self._camera if camera is None else self.camera(camera))
        return self._renderer.render(out=self._buffer)

    def close(self) -> None:
        self._renderer.close()
