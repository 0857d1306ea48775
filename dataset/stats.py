"""Dataset statistics: demos and hours per task / device / operator, and metric distributions.

`summary_rows` and `metric_distributions` are pure functions of `DemoInfo` rows (the shape of a
published dataset-statistics table); `render_metric_histograms` and `format_table` are the only
output code. matplotlib is imported lazily with the Agg backend so that headless workers and CI
never need a display.
"""

from __future__ import annotations

import math
import os
from collections import defaultdict
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from tqdm import tqdm

from dataset.keep import NEVER_KEPT
from dataset.metrics import reset_rate
from dataset.robomimic import DemoInfo

DEFAULT_PLOT_METRICS = (
    "completion_time_s",
    "path_length_m",
    "rotation_length_rad",
    "jitter_trans_mps2",
    "jitter_rot_radps2",
    "latency_p95_s",
)


def counted(demos: Iterable[DemoInfo]) -> list[DemoInfo]:
    """The demos statistics count: a discarded episode is never one (older files may hold some)."""
    return [d for d in demos if d.attrs.get("end_reason", "") not in NEVER_KEPT]


SUCCESS_ONLY = frozenset({"completion_time_s"})  # defined by the first success: failures have none


def summary_rows(demos: Iterable[DemoInfo], by: str = "task", progress: bool | None = False) -> list[dict]:
    """One row per value of attribute `by` ("task", "device", "operator", "region", "end_reason"),
    sorted by value, plus a final "ALL" row: demos, successes (the simulator's success check),
    operator_verdicts / operator_successes (episodes the operator ended with a verdict / with
    "success"), success_rate, interrupted, frames, hours (Σ end − start), mean_completion_s
    (successful demos), reset_rate (end_reason == "reset"). Discarded demos are left out."""
    groups: dict[str, list[DemoInfo]] = defaultdict(list)
    everything = []
    for d in tqdm(counted(demos), desc=f"stats by {by}", disable=not progress):
        groups[str(d.attrs.get(by, ""))].append(d)
        everything.append(d)
    rows = [_row(by, k, groups[k]) for k in sorted(groups)]
    rows.append(_row(by, "ALL", everything))
    return rows


def _row(by: str, key: str, ds: Sequence[DemoInfo]) -> dict[str, Any]:
    n = len(ds)
    succ = sum(bool(d.attrs.get("success", False)) for d in ds)
    dur = [d.duration_s for d in ds]
    comp = [d.metrics.get("completion_time_s", math.nan) for d in ds if d.attrs.get("success", False)]
    comp = [c for c in comp if math.isfinite(c)]
    verdicts = [v for d in ds if math.isfinite(v := d.metrics.get("operator_success", math.nan))]
    return {
        by: key,
        "demos": n,
        "successes": succ,
        "operator_verdicts": len(verdicts),
        "operator_successes": sum(v == 1.0 for v in verdicts),
        "success_rate": succ / n if n else math.nan,
        "interrupted": sum(bool(d.attrs.get("interrupted", False)) for d in ds),
        "frames": sum(d.num_samples for d in ds),
        "hours": float(np.nansum(dur)) / 3600.0 if n else 0.0,
        "mean_completion_s": float(np.mean(comp)) if comp else math.nan,
        "reset_rate": reset_rate(sum(d.attrs.get("end_reason", "") == "reset" for d in ds), n),
    }


def metric_distributions(
    demos: Iterable[DemoInfo], metrics: Sequence[str] = DEFAULT_PLOT_METRICS
) -> dict[str, np.ndarray]:
    """metric -> finite values over the demos (NaN = unmeasured is left out). Completion time is
    taken over successful demos only, as in `summary_rows` (a failed demo's "completion time" is its
    duration), so the plot's mean is the table's `mean_completion_s`."""
    demos = counted(demos)
    out = {}
    for m in metrics:
        chosen = [d for d in demos if d.attrs.get("success", False)] if m in SUCCESS_ONLY else demos
        v = np.array([d.metrics.get(m, math.nan) for d in chosen], dtype=float)
        out[m] = v[np.isfinite(v)]
    return out


def format_table(rows: Sequence[dict]) -> str:
    """Fixed-width text table of `rows` (the CLI's `cobalt data stats`)."""
    if not rows:
        return ""
    cols = list(rows[0])

    def cell(v: Any) -> str:
        if isinstance(v, float):
            return "nan" if math.isnan(v) else f"{v:.3f}"
        return str(v)

    body = [[cell(r.get(c, "")) for c in cols] for r in rows]
    widths = [max(len(c), *(len(b[i]) for b in body)) for i, c in enumerate(cols)]
    line = lambda vals: "  ".join(v.rjust(w) for v, w in zip(vals, widths, strict=True))  # noqa: E731
    return "\n".join([line(cols), line(["-" * w for w in widths]), *map(line, body)])


def render_metric_histograms(
    distributions: dict[str, np.ndarray], out_png: str | os.PathLike, bins: int = 30, title: str = ""
) -> None:
    """Write one histogram panel per metric to a PNG (the dashed line and the title give the mean)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(distributions)
    ncol = min(3, max(1, len(keys)))
    nrow = max(1, math.ceil(len(keys) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4 * ncol, 3 * nrow), squeeze=False)
    for ax, k in zip(axes.flat, keys, strict=False):
        v = distributions[k]
        mean = ""
        if len(v):
            ax.hist(v, bins=bins)
            ax.axvline(float(np.mean(v)), color="k", linestyle="--", linewidth=1)
            mean = f", mean {float(np.mean(v)):.3g}"
        ax.set_title(f"{k} (n={len(v)}{mean})", fontsize=9)
    for ax in list(axes.flat)[len(keys) :]:
        ax.axis("off")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
