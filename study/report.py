"""Writes an `Analysis` (study/analysis.py) as files: Markdown, CSV and PNG plots.

`write(analysis, out_dir)` makes report.md (the tables and the tests, worded), participants.csv (one
row per participant and device), summary.csv (condition x device x phase), tests.csv, and the
plots time.png, success.png (pre/post per condition and device), tlx.png and likert.png (box plots
per device and condition, when there are surveys). Returns the paths written.
"""

from __future__ import annotations

import csv
import math
from dataclasses import asdict
from pathlib import Path

from study.analysis import Analysis
from study.demos import LABELS, METRICS, DemoAnalysis
from study.stats import TestResult

TEST_WORDING = {
    "time_improvement": "the {t} group's pre-to-post time gain is greater than the {c} group's",
    "success_improvement": "the {t} group's pre-to-post success gain is greater than the {c} group's",
    "post_time": "the {t} group's post-test is faster than the {c} group's",
}


def _fmt(v: float, digits: int = 2) -> str:
    return "—" if not math.isfinite(v) else f"{v:.{digits}f}"


def _p(v: float) -> str:
    return "—" if not math.isfinite(v) else ("< 0.0001" if v < 1e-4 else f"{v:.4f}")


def markdown(a: Analysis) -> str:
    lines = [f"# Study `{a.study}`: {a.treatment} vs {a.control}", ""]
    n = {c: sum(1 for p in a.improvement if any(r.participant == p and r.condition == c for r in a.results))
         for c in (a.treatment, a.control)}  # fmt: skip
    lines += [f"Participants with a complete pre- and post-test: {n[a.treatment]} {a.treatment}, "
              f"{n[a.control]} {a.control}."]  # fmt: skip
    if a.missing:
        lines += ["", f"Without a complete pre/post test (left out): {', '.join(a.missing)}."]
    head = f"| hypothesis | mean ({a.treatment}) | mean ({a.control}) | t | df | p | test | significant |"
    lines += ["", "## Tests (one-sided)", "", head, "|---|---|---|---|---|---|---|---|"]
    for name, r in a.tests.items():
        lines.append(_test_row(name, r, a))
    lines += ["", "Gains are per participant, averaged over devices: time gain = pre − post mean time (s), "
              "success gain = post − pre success rate; the last row compares post-test mean times (s).",
              "", "## Pre- and post-test per condition and device", "",
              "| condition | device | phase | participants | success | time (s) | sd (s) | score |",
              "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for s in a.summary:
        lines.append(
            f"| {s.condition} | {s.device} | {s.phase} | {s.participants} | {_fmt(s.success)} | "
            f"{_fmt(s.time_s)} | {_fmt(s.time_sd)} | {_fmt(s.score, 1)} |"
        )
    for title, data in (
        ("NASA-TLX (0–100, lower is less workload)", a.tlx),
        ("Likert (mean answer)", a.likert),
    ):
        if not data:
            continue
        lines += [
            "",
            f"## {title}",
            "",
            "| condition | device | answers | mean | median |",
            "|---|---|---|---|---|",
        ]
        for (cond, dev), vals in sorted(data.items()):
            srt = sorted(vals)
            med = srt[len(srt) // 2] if len(srt) % 2 else (srt[len(srt) // 2 - 1] + srt[len(srt) // 2]) / 2
            lines.append(
                f"| {cond} | {dev} | {len(vals)} | {_fmt(sum(vals) / len(vals), 1)} | {_fmt(med, 1)} |"
            )
    lines += [
        "",
        "Plots: time.png, success.png"
        + (", tlx.png" if a.tlx else "")
        + (", likert.png" if a.likert else "")
        + ".",
    ]
    return "\n".join(lines) + "\n"


def _test_row(name: str, r: TestResult, a: Analysis) -> str:
    words = TEST_WORDING.get(name, name).format(t=a.treatment, c=a.control)
    # post_time tests control > treatment: its columns are still shown treatment first
    mean_t, mean_c = (r.mean_b, r.mean_a) if name == "post_time" else (r.mean_a, r.mean_b)
    return (
        f"| {words} | {_fmt(mean_t)} | {_fmt(mean_c)} | {_fmt(r.statistic)} | {_fmt(r.df, 1)} | "
        f"{_p(r.p)} | {r.method} | {'yes' if r.significant else 'no'} |"
    )


def _csv(path: Path, rows: list[dict[str, object]]) -> None:
    with path.open("w", newline="") as f:
        if not rows:
            return
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def plots(a: Analysis, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    devices = sorted({s.device for s in a.summary})
    conds = [a.treatment, a.control, *sorted({s.condition for s in a.summary} - {a.treatment, a.control})]
    for metric, label, fname in (
        ("time_s", "mean time (s)", "time.png"),
        ("success", "success rate", "success.png"),
    ):
        fig, axes = plt.subplots(
            1, max(1, len(devices)), figsize=(4.5 * max(1, len(devices)), 3.6), squeeze=False
        )
        for ax, dev in zip(axes[0], devices, strict=False):
            for cond in conds:
                rows = {s.phase: s for s in a.summary if s.device == dev and s.condition == cond}
                if "pre" in rows and "post" in rows:
                    ax.plot(["pre", "post"], [getattr(rows["pre"], metric), getattr(rows["post"], metric)],
                            marker="o", label=f"{cond} (n={rows['pre'].participants})")  # fmt: skip
            ax.set_title(dev)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        fig.suptitle(f"{a.study}: {label}, pre- vs post-test")
        fig.tight_layout()
        fig.savefig(out / fname, dpi=100)
        plt.close(fig)
        written.append(out / fname)
    for data, label, fname in (
        (a.tlx, "NASA-TLX", "tlx.png"),
        (a.likert, "Likert (mean answer)", "likert.png"),
    ):
        if not data:
            continue
        keys = sorted(data, key=lambda k: (k[1], conds.index(k[0]) if k[0] in conds else 99))
        written.append(
            _box_plot(out / fname, [data[k] for k in keys], [f"{d}\n{c}" for c, d in keys], label,
                      f"{a.study}: {label} per device and condition", (max(4.0, 1.4 * len(keys)), 3.6), 8)
        )  # fmt: skip
    return written


def _box_plot(
    path: Path,
    groups: list[list[float]],
    ticks: list[str],
    ylabel: str,
    title: str,
    size: tuple[float, float],
    tick_fontsize: float | None = None,
) -> Path:
    """One box per group, written to `path` (the caller chose the Agg backend)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=size)
    ax.boxplot(groups)
    ax.set_xticks(
        range(1, len(ticks) + 1), ticks, **({} if tick_fontsize is None else {"fontsize": tick_fontsize})
    )
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3, axis="y")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write(a: Analysis, out_dir: str | Path) -> list[Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.md").write_text(markdown(a))
    _csv(out / "participants.csv", [asdict(r) for r in a.results])
    _csv(out / "summary.csv", [asdict(s) for s in a.summary])
    _csv(
        out / "tests.csv",
        [{"test": k, **asdict(r), "significant": r.significant} for k, r in a.tests.items()],
    )
    written = [out / n for n in ("report.md", "participants.csv", "summary.csv", "tests.csv")]
    return written + plots(a, out)


# ---------------------------------------------------------------- the recorded demos (study/demos.py)
def demos_markdown(d: DemoAnalysis) -> str:
    lines = [f"# Study `{d.study}`: the recorded demos per device", ""]
    if not d.cells:
        return "\n".join([*lines, "No demo of the study's participants and tasks was found.", ""])
    lines += ["## Per task, device and group (means over participants)", ""]
    lines += ["| task | device | group | n | " + " | ".join(LABELS[m] for m in METRICS) + " |"]
    lines += ["|" + "---|" * (4 + len(METRICS))]
    for s in d.summary:
        cells_ = " | ".join(f"{_fmt(s.means[m])} ± {_fmt(s.sds[m])}" for m in METRICS)
        lines.append(f"| {s.task} | {s.device} | {s.condition} | {s.participants} | {cells_} |")
    lines += ["", "## Devices compared within participants (paired, two-sided)", ""]
    lines += ["| task | measure | devices | participants | mean a | mean b | t | df | p | method |"]
    lines += ["|---|---|---|---|---|---|---|---|---|---|"]
    for t in d.tests:
        r = t.result
        mark = " **" if r.significant else ""
        lines.append(
            f"| {t.task} | {LABELS.get(t.metric, t.metric)} | {t.device_a} vs {t.device_b} | {r.n_a} | "
            f"{_fmt(r.mean_a)} | {_fmt(r.mean_b)} | {_fmt(r.statistic, 3)} | {_fmt(r.df, 1)} | "
            f"{_p(r.p)}{mark} | {r.method} |"
        )
    lines += [
        "",
        "** p < 0.05. Each participant's value is their mean over their demos of the task with the device "
        "(completion time: the successful ones); resets count the demos ended by reset.",
        "",
    ]
    return "\n".join(lines)


def demo_plots(d: DemoAnalysis, out: Path) -> list[Path]:
    """demos.png: one box plot per measure, a box per device and group (a dot per participant)."""
    if not d.cells:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({c.task for c in d.cells})
    conds = sorted({c.condition for c in d.cells})
    keys = [(dev, cond) for dev in d.devices for cond in conds]
    fig, axes = plt.subplots(
        len(tasks), len(METRICS), figsize=(3.4 * len(METRICS), 3.4 * len(tasks)), squeeze=False
    )
    for row, task in zip(axes, tasks, strict=True):
        for ax, metric in zip(row, METRICS, strict=True):
            mine = [c for c in d.cells if c.task == task]
            data = [
                [
                    getattr(c, metric)
                    for c in mine
                    if (c.device, c.condition) == key and math.isfinite(getattr(c, metric))
                ]
                for key in keys
            ]
            ax.boxplot([v or [math.nan] for v in data])
            ax.set_xticks(range(1, len(keys) + 1), [f"{dev}\n{cond}" for dev, cond in keys], fontsize=7)
            ax.set_title(f"{task}: {LABELS[metric]}", fontsize=9)
            ax.grid(alpha=0.3, axis="y")
    fig.suptitle(f"{d.study}: demos per device and group (one value per participant)")
    fig.tight_layout()
    path = out / "demos.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    written = [path]
    for kind, fname in (("nasa_tlx", "tlx_devices.png"), ("likert", "likert_devices.png")):
        per = [
            [v for (p, dev, k), v in d.surveys.items() if dev == device and k == kind] for device in d.devices
        ]
        if not any(per):
            continue
        written.append(
            _box_plot(out / fname, [v or [math.nan] for v in per], list(d.devices), LABELS[kind],
                      f"{d.study}: {LABELS[kind]} per device", (max(3.5, 1.6 * len(d.devices)), 3.4))
        )  # fmt: skip
    return written


def write_demos(d: DemoAnalysis, out_dir: str | Path) -> list[Path]:
    """demos.md, demos.csv (participant x device x task), devices.csv (task x device x group),
    device_tests.csv and the plots demos.png, tlx_devices.png, likert_devices.png."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "demos.md").write_text(demos_markdown(d))
    _csv(out / "demos.csv", [asdict(c) for c in d.cells])
    _csv(
        out / "devices.csv",
        [{"task": s.task, "device": s.device, "condition": s.condition, "participants": s.participants,
          **{m: s.means[m] for m in METRICS}, **{f"{m}_sd": s.sds[m] for m in METRICS}} for s in d.summary],
    )  # fmt: skip
    _csv(
        out / "device_tests.csv",
        [{"task": t.task, "metric": t.metric, "device_a": t.device_a, "device_b": t.device_b,
          **asdict(t.result), "significant": t.result.significant} for t in d.tests],
    )  # fmt: skip
    written = [out / n for n in ("demos.md", "demos.csv", "devices.csv", "device_tests.csv")]
    return written + demo_plots(d, out)
