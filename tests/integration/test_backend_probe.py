"""The backend probe and selection on this (CPU) machine: real EGL, real PyAV, real Warp import.

CI has no NVIDIA device, so this checks the fallbacks a user of a CPU node sees: EGL on Mesa's
llvmpipe with the task's CPU spec, libx264 because NVENC does not open (and says why), the MuJoCo
engine; an override to NVENC is a clear error; the chosen backends are the metric's labels.
"""

from __future__ import annotations

import dataclasses

import pytest
from prometheus_client import REGISTRY

from protocol.settings import Settings
from worker import probe
from worker.backends import BackendError, is_nvidia
from worker.encode import SessionEncoder
from worker.service import WorkerService
from worker.tasks import get_task

FOUND = probe.probe()
pytestmark = pytest.mark.skipif(
    is_nvidia(FOUND.gl_vendor, FOUND.gl_renderer) or not FOUND.nvenc_error,
    reason="this machine has an NVIDIA GPU: the CPU fallbacks do not apply",
)


def test_a_cpu_node_falls_back_to_llvmpipe_and_x264_with_reasons() -> None:
    assert FOUND.gl_backend == "egl" and "llvmpipe" in FOUND.gl_renderer
    sel = probe.choose(4, video=True, env={})
    assert (sel.render.name, sel.gpu_render, sel.encoder.name, sel.engine.name) == (
        "egl",
        False,
        "x264",
        "mujoco",
    )
    assert "no NVIDIA GL" in sel.render.reason and "NVENC unavailable" in sel.encoder.reason


def test_nvenc_requested_on_a_cpu_node_is_a_clear_error() -> None:
    with pytest.raises(BackendError, match="COBALT_ENCODER=nvenc but NVENC is unavailable"):
        probe.choose(4, video=True, env={"COBALT_ENCODER": "nvenc"})
    with pytest.raises(Exception, match="h264_nvenc"):  # PyAV's own error, which the probe reports
        SessionEncoder(64, 64, codec="h264_nvenc")


def test_osmesa_requested_while_mujoco_loaded_egl_is_a_clear_error() -> None:
    with pytest.raises(BackendError, match="COBALT_RENDER=osmesa but MuJoCo loaded egl"):
        probe.choose(4, video=True, env={"COBALT_RENDER": "osmesa"})


def test_warp_requested_without_cuda_runs_on_warps_cpu_device_or_says_why() -> None:
    if FOUND.warp_version is None:
        with pytest.raises(BackendError, match="COBALT_ENGINE=warp but MuJoCo Warp cannot run"):
            probe.choose(4, video=False, model=get_task("lift").build_model(), env={"COBALT_ENGINE": "warp"})
        return
    sel = probe.choose(4, video=False, model=get_task("lift").build_model(), env={"COBALT_ENGINE": "warp"})
    assert (sel.engine.name, sel.warp_device) == ("warp", "cpu")


def test_the_worker_exports_its_backends_and_uses_them(monkeypatch: pytest.MonkeyPatch) -> None:
    for var in ("COBALT_RENDER", "COBALT_ENCODER", "COBALT_ENGINE"):
        monkeypatch.delenv(var, raising=False)
    settings = dataclasses.replace(Settings.from_env(), redis_url="redis://127.0.0.1:1/0", record=False)
    service = WorkerService.build(settings, "lift", "probe-test", slots=2, threads=1, video="128")
    try:
        labels = {
            "task": "lift",
            "region": "probe-test",
            "render": "egl",
            "render_device": "cpu",
            "encoder": "x264",
            "engine": "mujoco",
        }
        assert REGISTRY.get_sample_value("cobalt_worker_backend_info", labels) == 1.0
        assert service.env.engine == "mujoco"
        assert service.video is not None and service.video.codec == "libx264"
        assert service.video.spec == dataclasses.replace(get_task("lift").render, width=128, height=128)
    finally:
        service.env.close()
