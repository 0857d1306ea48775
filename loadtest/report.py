"""Report formatting: result documents → Markdown tables and JSON. Pure (no I/O but `write`).

Published figures are quoted only with a source; a column without one says "not published".
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from loadtest import profile
from loadtest.stats import Summary, fmt_ms

NOT_PUBLISHED = "not published"
# Every published figure this harness quotes, with where it comes from. Nothing else is quoted.
PUBLISHED: dict[str, dict[str, str]] = {
    "users_per_gpu": {
        "value": "sub-100 ms end-to-end at 20 Hz for up to 8 users/GPU",
        "source": "COBALT, arXiv 2605.19138 (notes/anchors.md §0)",
    },
    "clients_256": {
        "value": "256 simulated clients across 8 GPUs",
        "source": "COBALT, arXiv 2605.19138 (notes/anchors.md §0)",
    },
    "median_step_256": {
        "value": "186.7 ms median sim step (256 clients, 8 GPUs)",
        "source": "issue #6 text; not in notes/anchors.md, unverified against the paper",
    },
    "cost_reduction": {
        "value": "4× cost reduction vs non-vectorized",
        "source": "issue #6 text; not in notes/anchors.md, unverified against the paper",
    },
    "t4_per_user_table": {
        "value": NOT_PUBLISHED,
        "source": "the per-user T4 table (latency, sim step, VRAM, RAM per # users) is not "
        "in notes/anchors.md; no figure is quoted",
    },
}


def _num(x: Any, fmt: str = ".1f", none: str = "n/a") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return none
    return format(x, fmt)


def mib(n: float | None) -> str:
    return "n/a" if not n else f"{n / 2**20:.0f} MiB"


def _summary(d: dict[str, Any] | None) -> Summary | None:
    return Summary.from_dict(d) if d else None


def latency_row(name: str, d: dict[str, Any] | None) -> str:
    s = _summary(d)
    if s is None or s.n == 0:
        return f"| {name} | 0 | n/a | n/a | n/a | n/a |"
    return f"| {name} | {s.n} | {fmt_ms(s)} | {s.p50:.1f} | {s.p95:.1f} | {s.p99:.1f} |"


LATENCY_NAMES = {
    "c2g_ms": "client→gateway (t_recv − t_sent)",
    "e2e_ms": "command→state end to end",
    "frame_ms": "command→frame encoded (--video)",
    "assign_ms": "join→assigned (queue incl.)",
    "queue_wait_ms": "queue wait (queued joins)",
}


@dataclass(frozen=True)
class Criterion:
    """What "sustained at 20 Hz" means, for every report's verdict and the cost search."""

    tick_p50_ms: float = 50.0
    overrun_fraction: float = 0.05
    e2e_p95_ms: float = 100.0


def meets(doc: dict[str, Any], c: Criterion) -> tuple[bool, str]:
    """Whether a run sustained its sessions; otherwise which criterion failed, with the values."""
    cl, w = doc["clients"], doc.get("worker", {})
    want = min(cl["n"], doc["config"]["capacity"])
    if cl["served"] < want:
        return False, f"only {cl['served']}/{want} clients served"
    p50, ov = w.get("tick_p50_ms"), w.get("overrun_fraction")
    if p50 is None or p50 > c.tick_p50_ms:
        return False, f"median tick {_num(p50)} ms > {c.tick_p50_ms:g} ms"
    if ov is None or ov >= c.overrun_fraction:
        shown = None if ov is None else ov * 100
        return False, f"overruns {_num(shown)} % of ticks >= {c.overrun_fraction * 100:g} %"
    e2e = doc["latency_ms"]["e2e_ms"].get("p95")
    if e2e is None or e2e >= c.e2e_p95_ms:
        return False, f"e2e p95 {_num(e2e)} ms >= {c.e2e_p95_ms:g} ms"
    return True, "ok"


def verdict_line(doc: dict[str, Any], c: Criterion | None = None) -> str:
    """The last line of a run report: sustained, or not sustained and which criterion failed."""
    c = c or Criterion()
    ok, why = meets(doc, c)
    if not ok:
        return f"**verdict: not sustained** ({why})"
    cl, w = doc["clients"], doc.get("worker", {})
    return (
        f"**verdict: sustained** ({cl['served']}/{cl['n']} clients served, median tick "
        f"{_num(w.get('tick_p50_ms'))} ms <= {c.tick_p50_ms:g}, overruns "
        f"{_num((w.get('overrun_fraction') or 0) * 100)} % < {c.overrun_fraction * 100:g}, e2e p95 "
        f"{_num(doc['latency_ms']['e2e_ms'].get('p95'))} ms < {c.e2e_p95_ms:g})"
    )


def run_markdown(doc: dict[str, Any]) -> str:
    """The tables of one run, for people."""
    c = doc["config"]
    cl, m, w = doc["clients"], doc["messages"], doc.get("worker", {})
    ep = doc.get("episodes", {})
    lines = [
        f"# loadtest run: {c['clients']} clients, {c['duration']:.0f} s",
        "",
        f"- platform: {'local' if c['local_platform'] else c['url']}"
        f"{' (services from ' + c['source'] + ')' if c.get('source') else ''}; "
        f"{c['workers']} worker(s) × {c['slots']} "
        f"slots, {c['threads']} thread(s) each; video "
        f"{'on (' + c['video_size'] + ')' if c['video'] else 'off'}; "
        f"recording {'on' if c['record'] else 'off'}",
        f"- physics: {_physics(doc.get('physics', {}))}",
        f"- clients: mode {c['mode']} {cl.get('modes')}, rate "
        f"{c['rate']:.0f} Hz (jittered), churn {c['churn']}, "
        f"{c['procs']} client process(es), ramp {c['ramp']:.1f} "
        f"s; measurement window {doc['window_s']:.1f} s",
        f"- assigned {cl['assigned']}/{cl['n']}, served (got state) {cl['served']}/{cl['n']}",
        f"- episodes: reaching for {'the object' if c.get('reach') == 'object' else 'a random point'}, "
        f"{ep.get('succeeded', 0)} succeeded (a state said so); {ep.get('ended', 0)} ended with the worker's "
        f"summary, {ep.get('success', 0)} of them successful",
        "",
        "| latency (ms) | n | mean ± std | p50 | p95 | p99 |",
        "|---|---|---|---|---|---|",
        *(latency_row(LATENCY_NAMES[k], doc["latency_ms"].get(k)) for k in LATENCY_NAMES),
        "",
        "| worker tick | value |",
        "|---|---|",
        f"| median (p50) | {_num(w.get('tick_p50_ms'))} ms |",
        f"| p99 | {_num(w.get('tick_p99_ms'))} ms |",
        f"| mean | {_num(w.get('tick_mean_ms'))} ms |",
        f"| ticks / overruns | {_num(w.get('ticks'), '.0f')} / {_num(w.get('overruns'), '.0f')} "
        f"({_num((w.get('overrun_fraction') or 0) * 100 if w.get('ticks') else None)} %) |",
        "",
        "| messages | value |",
        "|---|---|",
        f"| sent by clients | {m['sent_total']} {_counts(m['sent'])} |",
        f"| received by gateway (its counter) | {_num(m.get('gateway_received'), '.0f')} |",
        f"| received by clients | {m['received_total']} {_counts(m['received'])} |",
        f"| dropped (state step gaps) | {m['dropped']} |",
        f"| errors | {sum(doc['errors'].values())} {_counts(doc['errors'])} |",
        "",
    ]
    mem = doc.get("memory", {})
    if mem.get("peak_rss_bytes"):
        lines += ["| service | peak RSS | peak VRAM | CPU (cores, window) |", "|---|---|---|---|"]
        cores = doc.get("cost", {}).get("window", {}).get("cores", {})
        vram = mem.get("peak_vram_bytes") or {}
        for name, rss in mem["peak_rss_bytes"].items():
            v = mib(vram.get(name)) if vram else "n/a on CPU"
            lines.append(f"| {name} | {mib(rss)} | {v} | {_num(cores.get(name), '.2f')} |")
        lines.append("")
    per = doc.get("cpu_per_session")
    if per:
        lines += cpu_per_session_lines(per)
    gen = doc.get("generator", [])
    if gen:
        lines.append(
            "load generator: "
            + ", ".join(
                f"proc {g['proc']} {_num((g.get('cpu_fraction') or 0) * 100, '.0f')} % avg / "
                f"{_num((g.get('cpu_peak_fraction') or 0) * 100, '.0f')} % peak of a core"
                for g in gen
            )
        )
        lines.append("")
    if doc.get("chaos"):
        ch = doc["chaos"]
        lines += [
            (
                "chaos: restarted Redis with "
                if ch.get("kind") == "redis"
                else f"chaos: killed {ch.get('worker')} (pid {ch.get('pid')}) holding "
            )
            + f"{ch.get('worker_sessions')} "
            f"session(s); `released` seen by clients: {ch.get('released_messages')}; sessions lost: "
            f"{ch.get('sessions_lost', 0)}; recovery {_num(ch.get('recovery_s'), '.1f')} s",
            "",
        ]
    if doc.get("profile"):
        lines += profile.markdown(doc["profile"])
    lines += [f"WARNING: {x}" for x in doc.get("warnings", [])]
    lines += ["", verdict_line(doc)]
    return "\n".join(lines).rstrip() + "\n"


def cpu_per_session_lines(per: dict[str, Any]) -> list[str]:
    """Millicores per session by service, physics' share, and the overhead ratio in one line."""
    keys = ("gateway", "workers", "physics", "demo_writing", "redis", "platform", "clients")
    head = "| mcores / session | " + " | ".join(keys) + " |"
    row = (
        "| "
        + str(per["sessions"])
        + " sessions | "
        + " | ".join(_num(per.get(f"{k}_mcores"), ".2f") for k in keys)
        + " |"
    )
    ov = per.get("overhead")
    overhead = "n/a (no step CPU counter)" if ov is None else f"{ov * 100:.0f} % of physics"
    return [
        head,
        "|---|" + "---|" * len(keys),
        row,
        "",
        f"**overhead: {overhead}** (platform = gateway + workers + Redis; physics = the workers' CPU "
        "while stepping the engine, demo_writing their demo-writing processes' (both within workers); "
        "clients are the load generator, not counted)",
        "",
    ]


def _physics(p: dict[str, Any]) -> str:
    if "timestep_s" not in p:
        return p.get("note", "n/a")
    tick = p["timestep_s"] * p["substeps"] * 1000
    return (
        f"timestep {p['timestep_s'] * 1000:g} ms × {p['substeps']} substeps = {tick:g} ms simulated per tick "
        f"at {p['rate_hz']:g} Hz (real time)"
    )


def _counts(d: dict[str, int]) -> str:
    return "(" + ", ".join(f"{k} {v}" for k, v in sorted(d.items())) + ")" if d else ""


# ------------------------------------------------------------ scaling
def scaling_rows(points: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per user count from run documents (one worker each)."""
    rows = []
    for doc in points:
        lat = _summary(doc["latency_ms"]["c2g_ms"])
        e2e = _summary(doc["latency_ms"]["e2e_ms"])
        rss = doc["memory"]["peak_rss_bytes"]
        workers = {k: v for k, v in rss.items() if k.startswith("worker")}
        vram = doc["memory"].get("peak_vram_bytes") or {}
        rows.append(
            {
                "users": doc["config"]["clients"],
                "latency_mean_ms": lat.mean if lat else None,
                "latency_std_ms": lat.std if lat else None,
                "e2e_p95_ms": e2e.p95 if e2e and e2e.n else None,
                "tick_p50_ms": doc["worker"].get("tick_p50_ms"),
                "overrun_fraction": doc["worker"].get("overrun_fraction"),
                "peak_vram_bytes": sum(v for k, v in vram.items() if k.startswith("worker"))
                if vram
                else None,
                "peak_ram_bytes": sum(workers.values()),
                "sustained": meets(doc, Criterion())[0],
                "why": meets(doc, Criterion())[1],
            }
        )
    return rows


def scaling_markdown(rows: list[dict[str, Any]], video: bool) -> str:
    lines = [
        f"# loadtest scaling: one worker, growing users (video {'on' if video else 'off'})",
        "",
        "Published form: # users | avg latency ± std | median "
        'sim step | peak VRAM | peak RAM. "avg latency" is '
        "client→gateway (t_recv − t_sent); median sim step is the worker tick median (physics + I/O of all "
        "slots); peak RAM is the worker's VmHWM.",
        f"Published per-user figures: {PUBLISHED['t4_per_user_table']['source']}.",
        "",
        "| # users | avg latency ± std (ms) | e2e p95 (ms) | median sim step (ms) | overruns | peak VRAM | "
        "peak RAM | published (T4) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lat = (
            f"{r['latency_mean_ms']:.1f} ± {r['latency_std_ms']:.1f}"
            if r["latency_mean_ms"] is not None and math.isfinite(r["latency_mean_ms"])
            else "n/a"
        )
        ov = (
            _num((r["overrun_fraction"] or 0) * 100, ".1f") + " %"
            if r["overrun_fraction"] is not None
            else "n/a"
        )
        vram = mib(r["peak_vram_bytes"]) if r["peak_vram_bytes"] else "n/a on CPU"
        lines.append(
            f"| {r['users']} | {lat} | {_num(r['e2e_p95_ms'])} | {_num(r['tick_p50_ms'])} | {ov} | "
            f"{vram} | {mib(r['peak_ram_bytes'])} | {NOT_PUBLISHED} |"
        )
    lines += [
        "",
        f"Published reference points: {PUBLISHED['users_per_gpu']['value']} "
        f"({PUBLISHED['users_per_gpu']['source']}); {PUBLISHED['median_step_256']['value']} "
        f"({PUBLISHED['median_step_256']['source']}).",
        "",
        scaling_verdict(rows),
    ]
    return "\n".join(lines) + "\n"


def scaling_verdict(rows: list[dict[str, Any]]) -> str:
    """Sustained up to which user count, and the first count that was not, with its failed criterion."""
    passed = [r["users"] for r in rows if r.get("sustained")]
    failed = [r for r in rows if not r.get("sustained")]
    if not failed:
        return f"**verdict: sustained** at every point (up to {max(passed, default=0)} users)"
    first = failed[0]
    upto = f"sustained up to {max(passed)} users; " if passed else ""
    return f"**verdict: {upto}not sustained** at {first['users']} users ({first.get('why', '?')})"


# ------------------------------------------------------------ cost
def cost_markdown(doc: dict[str, Any]) -> str:
    c = doc["criterion"]
    lines = [
        "# loadtest cost: vectorized platform vs one worker process per session",
        "",
        f"Sustained at 20 Hz means: every client assigned and served, median tick ≤ {c['tick_p50_ms']:g} ms, "
        f"overruns < {c['overrun_fraction'] * 100:g} % of ticks, e2e p95 < {c['e2e_p95_ms']:g} ms; found by "
        "stepping the session count up on this machine (same run, same machine, one after the other).",
        f"Price {doc['price_per_hour']:g} $/machine-hour (given), {doc['demos_per_user_hour']:g} demos per "
        "user-hour (given). cost per 1,000 demos = price / (sessions × demos/user-hour) × 1000.",
        "",
        "| architecture | sustained sessions | cost per hour | cost per 1,000 demos | steps tried |",
        "|---|---|---|---|---|",
    ]
    for arch in ("vectorized", "per-session"):
        a = doc.get(arch)
        if a is None:
            continue
        tried = ", ".join(f"{s['sessions']}{'✓' if s['ok'] else '✗'}" for s in a["steps"])
        lines.append(
            f"| {arch} | {a['sustained']} | {doc['price_per_hour']:.2f} $ | "
            f"{_num(a['cost_per_1000'], '.2f')} $ | {tried} |"
        )
    ratio = doc.get("ratio")
    lines += [
        "",
        f"Cost reduction (per-session cost / vectorized cost = ratio of sustained sessions): "
        f"**{_num(ratio, '.1f')}×**. Published: {PUBLISHED['cost_reduction']['value']} "
        f"({PUBLISHED['cost_reduction']['source']}); aim ≥ 6×.",
    ]
    if doc.get("capped"):
        lines.append(f"Note: {doc['capped']}")
    lines += ["", cost_verdict(doc)]
    return "\n".join(lines) + "\n"


def cost_verdict(doc: dict[str, Any]) -> str:
    """Per architecture: the sessions it sustained, and the first step that was not, with why."""
    parts = []
    for arch in ("vectorized", "per-session"):
        a = doc.get(arch)
        if a is None:
            continue
        failed = [s for s in a.get("steps", []) if not s.get("ok")]
        why = f"; not sustained at {failed[0]['sessions']}: {failed[0].get('why', '?')}" if failed else ""
        parts.append(f"{arch} sustained {a['sustained']} sessions{why}")
    return "**verdict:** " + ("; ".join(parts) if parts else "nothing measured")


def cost_per_1000(price_per_hour: float, sessions: int, demos_per_user_hour: float) -> float | None:
    """$ per 1,000 demonstrations from one machine sustaining `sessions` operators."""
    if sessions <= 0 or demos_per_user_hour <= 0:
        return None
    return price_per_hour / (sessions * demos_per_user_hour) * 1000.0


# ------------------------------------------------------------ files
def jsonable(x: Any) -> Any:
    """JSON without NaN/Infinity (strict parsers reject them): non-finite floats become null or '+Inf'."""
    if isinstance(x, float):
        if math.isnan(x):
            return None
        if math.isinf(x):
            return "+Inf" if x > 0 else "-Inf"
        return x
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    return x


def write(out: Path, stem: str, doc: dict[str, Any], markdown: str) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    j, md = out / f"{stem}.json", out / f"{stem}.md"
    j.write_text(json.dumps(jsonable(doc), indent=1, allow_nan=False) + "\n")
    md.write_text(markdown)
    return [j, md]
