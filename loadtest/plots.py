"""PNG plots of results (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def latency_percentiles(doc: dict[str, Any], path: Path) -> Path:
    """Bar chart of p50/p95/p99 per latency kind (not a histogram: the raw samples are not kept)."""
    fig, ax = plt.subplots(figsize=(7, 3.5))
    kinds = [k for k, v in doc["latency_ms"].items() if v.get("n")]
    for i, q in enumerate(("p50", "p95", "p99")):
        ax.bar(
            [j + i * 0.27 for j in range(len(kinds))],
            [doc["latency_ms"][k][q] or 0 for k in kinds],
            0.27,
            label=q,
        )
    ax.set_xticks([j + 0.27 for j in range(len(kinds))], [k.removesuffix("_ms") for k in kinds])
    ax.set_ylabel("ms")
    ax.set_title(f"loadtest run: {doc['config']['clients']} clients, latency percentiles")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def scaling(rows: list[dict[str, Any]], path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 4))
    users = [r["users"] for r in rows]
    ax.errorbar(
        users,
        [r["latency_mean_ms"] or 0 for r in rows],
        yerr=[r["latency_std_ms"] or 0 for r in rows],
        marker="o",
        label="avg latency c→g (ms)",
    )
    ax.plot(users, [r["e2e_p95_ms"] or 0 for r in rows], marker="^", label="e2e p95 (ms)")
    ax.plot(users, [r["tick_p50_ms"] or 0 for r in rows], marker="s", label="median sim step (ms)")
    ax.axhline(50, color="grey", ls="--", lw=0.8, label="20 Hz budget (50 ms)")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("concurrent users on one worker")
    ax.set_ylabel("ms")
    ax2 = ax.twinx()
    ax2.plot(
        users,
        [r["peak_ram_bytes"] / 2**20 for r in rows],
        color="k",
        alpha=0.4,
        marker=".",
        label="peak RAM (MiB)",
    )
    ax2.set_ylabel("worker peak RAM (MiB)")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def cost(doc: dict[str, Any], path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for arch, color in (("vectorized", "tab:blue"), ("per-session", "tab:orange")):
        a = doc.get(arch)
        if a is None:
            continue
        steps = a["steps"]
        ax.plot(
            [s["sessions"] for s in steps],
            [s["tick_p50_ms"] or 0 for s in steps],
            "o-",
            color=color,
            label=f"{arch}: median tick",
        )
        ax.plot(
            [s["sessions"] for s in steps],
            [s["e2e_p95_ms"] or 0 for s in steps],
            "^--",
            color=color,
            label=f"{arch}: e2e p95",
        )
    ax.axhline(50, color="grey", ls=":", lw=0.8)
    ax.axhline(100, color="grey", ls="--", lw=0.8)
    ax.set_xlabel("concurrent sessions on this machine")
    ax.set_ylabel("ms")
    ax.set_title(f"sustained sessions: ratio {doc.get('ratio') or 0:.1f}×")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
