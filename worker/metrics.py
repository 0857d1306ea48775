"""Prometheus metrics of the worker: base units, labels task and region only."""

from pathlib import Path

from prometheus_client import Counter, Gauge, Histogram, Info

from dataset.journal import count_waiting

TICK_SECONDS = Histogram(
    "cobalt_worker_tick_seconds",
    "Wall time of one control tick (read, control, physics, publish)",
    ["task", "region"],
    buckets=(0.001, 0.0025, 0.005, 0.01, 0.015, 0.02, 0.03, 0.04, 0.05, 0.075, 0.1, 0.2, 0.5),
)
OVERRUNS = Counter(
    "cobalt_worker_tick_overruns_total", "Ticks that missed their deadline", ["task", "region"]
)
STEP_CPU_SECONDS = Counter(
    "cobalt_worker_step_cpu_seconds",
    "CPU time of the worker process while it steps the engine (physics, IK; all its threads): the "
    "physics share of the worker's CPU (loadtest's overhead ratio)",
    ["task", "region"],
)
SLOTS_USED = Gauge("cobalt_worker_slots_used", "Slots holding a session", ["task", "region"])
_FRAME_BUCKETS = (0.0005, 0.001, 0.002, 0.004, 0.006, 0.008, 0.012, 0.016, 0.025, 0.05, 0.1)
RENDER_SECONDS = Histogram(
    "cobalt_worker_render_seconds",
    "Wall time to render one slot's frame",
    ["task", "region"],
    buckets=_FRAME_BUCKETS,
)
ENCODE_SECONDS = Histogram(
    "cobalt_worker_encode_seconds",
    "Wall time to encode one frame (RGB->YUV + H.264)",
    ["task", "region"],
    buckets=_FRAME_BUCKETS,
)
VIDEO_BYTES = Counter("cobalt_worker_video_bytes_total", "Encoded video bytes published", ["task", "region"])
VIDEO_KEYFRAMES = Counter("cobalt_worker_video_keyframes_total", "Keyframes published", ["task", "region"])
JOURNALS_WAITING = Gauge(
    "cobalt_worker_journals_waiting",
    "Episode journals in the worker's journal directory that no live writer holds: demos not yet written out",
    ["task", "region"],
)
RECORDING_FAILURES = Counter(
    "cobalt_worker_recording_failures_total",
    "Episodes the journal disk refused (full or failing): driven on, not recorded from that step on",
    ["task", "region"],
)
# Exposed as cobalt_worker_backend_info{task,region,render,render_device,encoder,engine} 1.
BACKEND = Info(
    "cobalt_worker_backend",
    "The worker's backends (worker.backends): render egl|osmesa on gpu|cpu, encoder nvenc|x264, engine",
    ["task", "region"],
)


def prepare(labels: tuple[str, str], journal_dir: Path | None) -> None:
    """Create this worker's series at start (at 0), so rate() and alerts see them before the first event,
    and count waiting journals on each scrape (a directory listing, only when Prometheus asks)."""
    for metric in (TICK_SECONDS, OVERRUNS, STEP_CPU_SECONDS, SLOTS_USED, VIDEO_BYTES, VIDEO_KEYFRAMES,
                   RECORDING_FAILURES):  # fmt: skip
        metric.labels(*labels)
    child = JOURNALS_WAITING.labels(*labels)
    if journal_dir is not None:
        child.set_function(lambda: float(count_waiting(journal_dir)))
