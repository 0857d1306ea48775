"""worker.backends: every branch of the render/encoder/engine decision, from probed values (no GPU)."""

from __future__ import annotations

import dataclasses

import pytest

from worker.backends import (
    WARP_AUTO_MIN_SLOTS,
    BackendError,
    Probe,
    full_quality,
    gl_env,
    render_spec,
    select,
    wants_warp_probe,
)
from worker.tasks import RenderSpec

CODECS = frozenset({"libx264", "h264_nvenc"})
# What this CI machine looks like: Mesa's llvmpipe through EGL, PyAV lists NVENC but it cannot open.
CPU = Probe(
    gl_backend="egl",
    gl_vendor="Mesa",
    gl_renderer="llvmpipe (LLVM 19.1.7, 256 bits)",
    codecs=CODECS,
    nvenc_error="ExternalError: Generic error in an external library",
    warp_version="1.20.1",
    warp_cuda=False,
)
GPU = dataclasses.replace(
    CPU,
    gl_vendor="NVIDIA Corporation",
    gl_renderer="NVIDIA H100 80GB HBM3/PCIe/SSE2",
    nvenc_error="",
    warp_cuda=True,
)
NO_WARP = dataclasses.replace(
    CPU, warp_version=None, warp_error="ModuleNotFoundError: No module named 'warp'"
)


# ------------------------------------------------------------------ render
def test_auto_on_llvmpipe_is_egl_with_the_cpu_spec_and_says_why() -> None:
    sel = select({}, CPU)
    assert (sel.render.name, sel.gpu_render, sel.egl_device) == ("egl", False, None)
    assert "no NVIDIA" in sel.render.reason and "llvmpipe" in sel.render.reason
    spec = RenderSpec()
    assert render_spec(sel, spec) == spec


def test_auto_on_nvidia_is_egl_on_device_0_with_the_full_spec() -> None:
    sel = select({}, GPU)
    assert (sel.render.name, sel.gpu_render, sel.egl_device) == ("egl", True, 0)
    assert "NVIDIA" in sel.render.reason
    full = render_spec(sel, RenderSpec(width=256, height=256))
    assert (full.msaa, full.shadows, full.reflections, full.width, full.height) == (4, True, True, 256, 256)


@pytest.mark.parametrize(
    ("env", "device"),
    [
        ({"MUJOCO_EGL_DEVICE_ID": "3"}, 3),
        ({"COBALT_GPU_INDEX": "2"}, 2),
        ({"MUJOCO_EGL_DEVICE_ID": "1", "COBALT_GPU_INDEX": "2"}, 1),  # MuJoCo's own variable wins
    ],
)
def test_the_gpu_index_picks_the_egl_device(env: dict[str, str], device: int) -> None:
    assert select(env, GPU).egl_device == device


@pytest.mark.parametrize("raw", ["x", "-1", "1.5"])
def test_a_malformed_device_index_is_an_error(raw: str) -> None:
    with pytest.raises(BackendError, match="device index"):
        select({"COBALT_GPU_INDEX": raw}, GPU)


def test_osmesa_requested_and_loaded_is_the_cpu_spec() -> None:
    probe = dataclasses.replace(CPU, gl_backend="osmesa", gl_vendor="Mesa", gl_renderer="llvmpipe")
    sel = select({"COBALT_RENDER": "osmesa"}, probe)
    assert (sel.render.name, sel.gpu_render, sel.egl_device) == ("osmesa", False, None)
    assert sel.render.reason.startswith("requested")


def test_a_render_override_that_mujoco_did_not_load_is_an_error() -> None:
    with pytest.raises(BackendError, match="COBALT_RENDER=osmesa but MuJoCo loaded egl"):
        select({"COBALT_RENDER": "osmesa"}, CPU)


def test_no_gl_at_all_is_an_error_that_suggests_osmesa() -> None:
    probe = dataclasses.replace(CPU, gl_backend=None, gl_error="Cannot initialize a EGL device display")
    with pytest.raises(BackendError, match="EGL device display; try COBALT_RENDER=osmesa"):
        select({}, probe)
    with pytest.raises(BackendError, match=r"no headless GL \(osmesa\)"):
        select({"COBALT_RENDER": "osmesa"}, probe)


@pytest.mark.parametrize(
    ("var", "value"), [("COBALT_RENDER", "vulkan"), ("COBALT_ENCODER", "vp8"), ("COBALT_ENGINE", "physx")]
)
def test_an_unknown_override_is_an_error_naming_the_choices(var: str, value: str) -> None:
    with pytest.raises(BackendError, match=f"{var}='{value}': expected one of"):
        select({var: value}, GPU)
    with pytest.raises(BackendError, match=var):
        select({var: value}, GPU, video=False)


def test_auto_and_case_are_accepted() -> None:
    sel = select({"COBALT_RENDER": "AUTO", "COBALT_ENCODER": " X264 ", "COBALT_ENGINE": "Mujoco"}, GPU)
    assert (sel.render.name, sel.encoder.name, sel.engine.name) == ("egl", "x264", "mujoco")


# ------------------------------------------------------------------ encoder
def test_auto_encoder_falls_back_to_x264_with_nvencs_error() -> None:
    sel = select({}, CPU)
    assert (sel.encoder.name, sel.codec) == ("x264", "libx264")
    assert "NVENC unavailable" in sel.encoder.reason and "external library" in sel.encoder.reason


def test_auto_encoder_is_nvenc_where_it_opens() -> None:
    sel = select({}, GPU)
    assert (sel.encoder.name, sel.codec) == ("nvenc", "h264_nvenc")


def test_nvenc_requested_where_it_does_not_open_is_an_error() -> None:
    with pytest.raises(BackendError, match=r"COBALT_ENCODER=nvenc but NVENC is unavailable: .*external"):
        select({"COBALT_ENCODER": "nvenc"}, CPU)
    no_codec = dataclasses.replace(CPU, codecs=frozenset({"libx264"}), nvenc_error="PyAV has no h264_nvenc")
    with pytest.raises(BackendError, match="PyAV has no h264_nvenc"):
        select({"COBALT_ENCODER": "nvenc"}, no_codec)


def test_x264_requested_on_a_gpu_is_x264() -> None:
    assert select({"COBALT_ENCODER": "x264"}, GPU).encoder.name == "x264"


def test_no_encoder_at_all_is_an_error() -> None:
    bare = dataclasses.replace(CPU, codecs=frozenset(), nvenc_error="PyAV has no h264_nvenc")
    with pytest.raises(BackendError, match=r"no H\.264 encoder"):
        select({}, bare)
    with pytest.raises(BackendError, match="COBALT_ENCODER=x264 but PyAV has no libx264"):
        select({"COBALT_ENCODER": "x264"}, bare)


def test_video_off_needs_neither_gl_nor_an_encoder() -> None:
    bare = Probe(gl_backend=None, gl_error="no EGL", codecs=frozenset())
    sel = select({}, bare, video=False)
    assert sel.render.reason == "video off" and sel.encoder.reason == "video off"
    assert sel.gpu_render is False and sel.engine.name == "mujoco"


# ------------------------------------------------------------------ engine
def test_auto_engine_is_mujoco_without_cuda_or_without_enough_slots() -> None:
    assert select({}, CPU, slots=256).engine.reason == "auto: Warp has no CUDA device"
    few = select({}, GPU, slots=WARP_AUTO_MIN_SLOTS - 1).engine
    assert few.name == "mujoco" and "batching does not pay" in few.reason


def test_auto_engine_is_warp_on_cuda_with_many_slots() -> None:
    sel = select({"COBALT_GPU_INDEX": "1"}, GPU, slots=WARP_AUTO_MIN_SLOTS)
    assert (sel.engine.name, sel.warp_device) == ("warp", "cuda:1")


def test_auto_engine_without_warp_says_why() -> None:
    sel = select({}, NO_WARP, slots=512)
    assert sel.engine.name == "mujoco" and "No module named 'warp'" in sel.engine.reason
    assert select({}, dataclasses.replace(NO_WARP, warp_error=""), slots=512).engine.reason.endswith(
        "(pip install 'cobalt-teleop[warp]'))"
    )


def test_warp_requested_runs_on_warps_cpu_device_without_cuda() -> None:
    sel = select({"COBALT_ENGINE": "warp"}, CPU)
    assert (sel.engine.name, sel.warp_device) == ("warp", "cpu")
    assert "CPU device" in sel.engine.reason


def test_warp_requested_but_unavailable_or_unsupported_is_an_error() -> None:
    with pytest.raises(BackendError, match=r"COBALT_ENGINE=warp but .*No module named 'warp'"):
        select({"COBALT_ENGINE": "warp"}, NO_WARP)
    unsupported = dataclasses.replace(GPU, warp_task_error="NotImplementedError: mesh collisions")
    with pytest.raises(BackendError, match="mesh collisions"):
        select({"COBALT_ENGINE": "warp"}, unsupported)
    assert select({}, unsupported, slots=512).engine.name == "mujoco"


def test_mujoco_requested_on_a_gpu_with_many_slots_is_mujoco() -> None:
    sel = select({"COBALT_ENGINE": "mujoco"}, GPU, slots=512)
    assert (sel.engine.name, sel.warp_device) == ("mujoco", "")


# ------------------------------------------------------------------ outputs
@pytest.mark.parametrize(
    ("env", "slots", "expected"),
    [
        ({}, WARP_AUTO_MIN_SLOTS - 1, False),  # auto cannot pick Warp: do not pay for importing it
        ({}, WARP_AUTO_MIN_SLOTS, True),
        ({"COBALT_ENGINE": "auto"}, WARP_AUTO_MIN_SLOTS, True),
        ({"COBALT_ENGINE": "mujoco"}, 4096, False),
        ({"COBALT_ENGINE": "warp"}, 1, True),
    ],
)
def test_warp_is_probed_only_where_it_could_be_chosen(
    env: dict[str, str], slots: int, expected: bool
) -> None:
    assert wants_warp_probe(env, slots) is expected


def test_labels_and_description_carry_every_choice() -> None:
    sel = select({}, GPU, slots=128)
    assert sel.labels() == {"render": "egl", "render_device": "gpu", "encoder": "nvenc", "engine": "warp"}
    text = sel.describe()
    assert "render=egl" in text and "encoder=nvenc" in text and "engine=warp" in text


def test_full_quality_keeps_size_and_rate_and_never_lowers_msaa() -> None:
    spec = RenderSpec(width=640, height=480, msaa=8, fps_divisor=2)
    full = full_quality(spec)
    assert (full.width, full.height, full.fps_divisor, full.msaa, full.shadows) == (640, 480, 2, 8, True)


@pytest.mark.parametrize(
    ("env", "expected"),
    [
        ({}, {"MUJOCO_GL": "egl"}),
        ({"COBALT_RENDER": "osmesa"}, {"MUJOCO_GL": "osmesa"}),
        ({"COBALT_RENDER": "bogus"}, {"MUJOCO_GL": "egl"}),  # select() rejects it, with the reason
        ({"MUJOCO_GL": "OSMesa", "COBALT_RENDER": "egl"}, {"MUJOCO_GL": "osmesa"}),
        ({"COBALT_GPU_INDEX": "2"}, {"MUJOCO_GL": "egl", "MUJOCO_EGL_DEVICE_ID": "2"}),
        (
            {"COBALT_GPU_INDEX": "2", "MUJOCO_EGL_DEVICE_ID": "0"},
            {"MUJOCO_GL": "egl", "MUJOCO_EGL_DEVICE_ID": "0"},
        ),
    ],
)
def test_gl_env_sets_mujocos_variables_before_import(env: dict[str, str], expected: dict[str, str]) -> None:
    assert gl_env(env) == expected
