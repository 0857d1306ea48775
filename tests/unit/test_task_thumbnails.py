"""The task picker's thumbnails: one per built-in task, served by the gateway, a real picture.

They are rendered from each task's scene and checked in (`python -m benchmarks.task_gallery --thumbs
gateway/web/thumbs`); a new built-in task without one fails here, so the picker never shows a gap for
a task the platform ships. A task from another package has none: the picker hides the image.
"""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

from gateway.routes import WEB_ROOT, static
from worker.tasks import all_tasks


def test_every_built_in_task_has_a_served_thumbnail() -> None:
    builtin = [t for t in all_tasks() if t.source.startswith("worker.")]
    assert len(builtin) >= 8
    missing = [t.name for t in builtin if not (WEB_ROOT / "thumbs" / f"{t.name}.png").is_file()]
    assert not missing, (
        f"no thumbnail for {missing}: run python -m benchmarks.task_gallery --thumbs gateway/web/thumbs"
    )
    for task in builtin:
        r = static(f"/thumbs/{task.name}.png")
        assert r.status_code == 200 and r.headers["Content-Type"] == "image/png", task.name
        img = np.asarray(Image.open(io.BytesIO(r.body)).convert("RGB"))
        assert img.shape == (160, 160, 3), task.name
        assert img.astype(float).var() > 100, f"{task.name}: a flat picture"
