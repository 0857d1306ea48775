"""Issue 18's goal rows, a baseline beside this tree, on one machine: the whole table in one command.

    python -m benchmarks.goal_rows --base d9cd7db --out goal-results --plot docs/bench_goal_rows.png

`--base` is a git ref, exported with `git archive` to a temp dir; its gateway and workers run from
there (`loadtest --source`), while the clients, the harness and the report are this tree's, so both
sides are measured alike. Rows that repeat run interleaved (base, this, base, this), so both see the
same load. The rows:

1. 64 sessions on one worker, recording, Lift's 2 ms x 25 physics: tick overruns (goal <= 5 %).
2. Platform CPU beyond physics per session, all services (goal <= 30 % of physics). The physics
   share is the worker's own metric (`cobalt_worker_step_cpu_seconds_total`); a baseline without it
   gets this tree's physics CPU per slot-tick times its own ticks (the same motion and physics).
3. Gateway CPU per client at 20 Hz (`benchmarks.bench_gateway`, 24 / 64 / 256 clients; goal <= 2.5).
4. 256 clients, recording, 10 ms x 5 physics: median tick <= 50 ms, overruns <= 5 %, e2e p95 <= 150 ms.
5. Video sessions at 128² one worker sustains with the clients and gateway on the same cores (>= 12).
6. Sessions sustained vectorized vs one worker process per session (`loadtest cost`; goal >= 6x).

Takes ~30 min on 2 cores; progress goes to stdout, results to `--out` (JSON, Markdown, the runs).
`--rows 64,256` runs only those parts (64: rows 1-2, gateway: 3, 256: 4, video: 5, cost: 6), for a
change that can only move them (the recording path: rows 1, 2 and 4, ~6 min).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks.bench_gateway import extract
from loadtest.runner import RunOptions, run_load

PARTS = ("64", "gateway", "256", "video", "cost")  # rows 1-2, 3, 4, 5, 6
ROW64 = {"clients": 64, "workers": 1, "slots": 64, "record": True, "duration": 30.0}
ROW256 = {"clients": 256, "workers": 2, "slots": 128, "record": True, "duration": 40.0}


def export(ref: str, into: Path) -> str:
    """The whole tree of a git ref in a folder (its services run from there)."""
    return str(extract(ref, into, paths=(), probe="worker.service"))


def say(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def run_row(label: str, source: str, physics_timestep: float = 0.0, **kw: Any) -> dict[str, Any]:
    env_before = os.environ.get("COBALT_PHYSICS_TIMESTEP")
    if physics_timestep:
        os.environ["COBALT_PHYSICS_TIMESTEP"] = str(physics_timestep)
    try:
        doc = run_load(RunOptions(progress=False, source=source, **kw))
    finally:
        if env_before is None:
            os.environ.pop("COBALT_PHYSICS_TIMESTEP", None)
        else:
            os.environ["COBALT_PHYSICS_TIMESTEP"] = env_before
    w, cps = doc["worker"], doc.get("cpu_per_session") or {}
    return {
        "label": label,
        "ticks": w.get("ticks"),
        "overruns": w.get("overrun_fraction"),
        "tick_p50_ms": w.get("tick_p50_ms"),
        "e2e_p50_ms": doc["latency_ms"]["e2e_ms"].get("p50"),
        "e2e_p95_ms": doc["latency_ms"]["e2e_ms"].get("p95"),
        "served": doc["clients"]["served"],
        "cpu": cps,
    }


def fill_physics(rows: list[dict[str, Any]]) -> None:
    """A baseline run without the physics metric: this tree's physics CPU per tick, times its ticks."""
    ref = [r for r in rows if r["cpu"].get("physics_mcores") and r["ticks"]]
    if not ref:
        return
    per_tick = sum(r["cpu"]["physics_mcores"] / r["ticks"] for r in ref) / len(ref)
    for r in rows:
        c = r["cpu"]
        if not c.get("physics_mcores") and r["ticks"] and c.get("platform_mcores"):
            c["physics_mcores"] = per_tick * r["ticks"]
            c["physics_estimated"] = True
            c["overhead"] = (c["platform_mcores"] - c["physics_mcores"]) / c["physics_mcores"]


def loadtest_cost(label: str, source: str, out: Path, *extra: str) -> dict[str, Any]:
    exe = Path(sys.executable).with_name("loadtest")
    folder = out / f"cost-{label}{'-video' if '--video' in extra else ''}"
    argv = [str(exe), "cost", "--gpu-price", "0.92", "--demos-per-user-hour", "120", "--duration", "10",
            "--quiet", "--out", str(folder), *extra]
    if source:
        argv += ["--source", source]
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
    doc: dict[str, Any] = json.loads((folder / "cost.json").read_text())
    return doc


def gateway_rows(base: str, out: Path) -> list[dict[str, Any]]:
    path = out / "gateway.json"
    subprocess.run(
        [sys.executable, "-m", "benchmarks.bench_gateway", "--base", base, "--clients", "24,64,256",
         "--duration", "15", "--json", str(path)],
        check=True, stdout=subprocess.DEVNULL,
    )
    rows: list[dict[str, Any]] = json.loads(path.read_text())
    return rows


def pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.0f} %"


def num(x: float | None, spec: str = ".1f") -> str:
    return "n/a" if x is None else format(x, spec)


def _overhead(r: dict[str, Any]) -> str:
    return pct(r["cpu"].get("overhead")) + ("*" if r["cpu"].get("physics_estimated") else "")


def _row256(r: dict[str, Any]) -> str:
    return f"{num(r['tick_p50_ms'])} ms / {pct(r['overruns'])} / {num(r['e2e_p95_ms'], '.0f')} ms"


def _ratio(d: dict[str, Any]) -> str:
    return f"{num(d.get('ratio'))}x ({d['vectorized']['sustained']} vs {d['per-session']['sustained']})"


def table(res: dict[str, Any], base: str) -> str:
    def line(name: str, goal: str, rows: list[dict[str, Any]], f: Any) -> str:
        cells = [" / ".join(f(r) for r in rows if r["label"] == lab) for lab in ("base", "new")]
        return f"| {name} | {goal} | {cells[0]} | {cells[1]} |"

    lines = [f"| goal row | goal | base `{base}` | this tree |", "|---|---|---|---|"]
    if "row64" in res:
        r64 = res["row64"]
        lines.append(line("64 sessions, one worker, recording, 2 ms x 25: overruns (tick p50)", "<= 5 %", r64,
                          lambda r: f"{pct(r['overruns'])} ({num(r['tick_p50_ms'])} ms)"))
        lines.append(line("platform CPU beyond physics, all services, same runs", "<= 30 %", r64, _overhead))
    for n in (24, 64, 256) if "gateway" in res else ():
        gw = [r for r in res["gateway"] if r["clients"] == n]
        lines.append(line(f"gateway mcores per client at 20 Hz, {n} clients", "<= 2.5", gw,
                          lambda r: num(r["gateway_mcores_per_client_at_rate"], ".2f")))
    if "row256" in res:
        lines.append(line("256 clients, recording, 10 ms x 5: tick p50 / overruns / e2e p95",
                          "50 ms / 5 % / 150 ms", res["row256"], _row256))
    failed = res.get("failed", {})
    if "video" in res:
        base_v, new_v = (
            res["video"][side]["vectorized"]["sustained"] if side in res["video"] else "failed"
            for side in ("base", "new")
        )
        lines.append(f"| video sessions at 128², clients and gateway on the same cores | >= 12 | "
                     f"{base_v} | {new_v} |")
    if "cost" in res:
        base_c, new_c = (_ratio(res["cost"][side]) if side in res["cost"] else "failed"
                         for side in ("base", "new"))
        lines.append(f"| cost vs one process per session | >= 6x | {base_c} | {new_c} |")
    lines += [f"| ({part}: failed) | | {why[:200]} | |" for part, why in failed.items()]
    lines += ["", "(* physics estimated: this tree's physics CPU per tick; the base has no physics metric)"]
    return "\n".join(lines)


def _side(res: dict[str, Any], part: str, label: str, what: str) -> float:
    """A cost search's number for one side (NaN where that side failed)."""
    doc = res[part].get(label)
    if doc is None:
        return float("nan")
    value = doc["vectorized"]["sustained"] if what == "sustained" else doc.get("ratio")
    return float(value) if value is not None else float("nan")


def plot(res: dict[str, Any], path: Path, base: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    def mean(rows: list[dict[str, Any]], label: str, f: Any) -> float:
        vals = [f(r) for r in rows if r["label"] == label and f(r) is not None]
        return float(np.mean(vals)) if vals else float("nan")

    panels = [  # (the part it needs, title, value of a side, goal)
        ("row64", "64 sessions: overruns %",
         lambda lab: 100 * mean(res["row64"], lab, lambda r: r["overruns"]), 5),
        ("row64", "overhead beyond physics %",
         lambda lab: 100 * mean(res["row64"], lab, lambda r: r["cpu"].get("overhead")), 30),
        ("gateway", "gateway mcores/client, 64", lambda lab: mean(
            [r for r in res["gateway"] if r["clients"] == 64], lab,
            lambda r: r["gateway_mcores_per_client_at_rate"]), 2.5),
        ("row256", "256 clients: tick p50 ms",
         lambda lab: mean(res["row256"], lab, lambda r: r["tick_p50_ms"]), 50),
        ("video", "video sessions at 128²", lambda lab: _side(res, "video", lab, "sustained"), 12),
        ("cost", "cost ratio vs per-session", lambda lab: _side(res, "cost", lab, "ratio"), 6),
    ]
    panels = [p[1:] for p in panels if p[0] in res]
    fig, axes = plt.subplots(1, len(panels), figsize=(3 * len(panels), 3.2), squeeze=False)
    axes = axes[0]
    for ax, (title, f, goal) in zip(axes, panels, strict=True):
        vals = [f("base"), f("new")]
        ax.bar([f"base\n{base}", "this tree"], vals, color=["tab:gray", "tab:blue"])
        ax.axhline(goal, color="tab:red", ls="--", lw=1, label="goal")
        ax.set_title(title, fontsize=9)
        ax.tick_params(labelsize=8)
    axes[0].legend(fontsize=8)
    fig.suptitle("issue 18 goal rows (benchmarks/goal_rows.py, 2 cores, no GPU)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="git ref of the baseline")
    ap.add_argument("--out", default="goal-results")
    ap.add_argument("--plot", help="write a PNG of the rows here")
    ap.add_argument("--rounds", type=int, default=2, help="interleaved repeats of the 64-session row")
    ap.add_argument("--rows", default=",".join(PARTS), help=f"which parts, of {','.join(PARTS)}")
    args = ap.parse_args(argv)
    parts = set(args.rows.split(","))
    if not parts <= set(PARTS):
        ap.error(f"--rows: unknown {sorted(parts - set(PARTS))}; choose from {','.join(PARTS)}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res: dict[str, Any] = {"base": args.base, "started": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    with tempfile.TemporaryDirectory(prefix="cobalt-base-") as tmp:
        src = export(args.base, Path(tmp))
        sides = [("base", src), ("new", "")]

        def attempt(part: str, run: Any, *args: str) -> None:
            """Run one part; a failure is kept in the results (and the table) instead of ending the
            whole half hour, and what ran so far is saved after every part."""
            try:
                run(*args)
            except Exception as exc:
                res.setdefault("failed", {})[part] = f"{type(exc).__name__}: {exc}"
                say(f"{part} failed: {type(exc).__name__}: {exc}")
            (out / "goal_rows.json").write_text(json.dumps(res, indent=1))

        def rows64() -> None:
            res["row64"] = []
            for i in range(args.rounds):
                for label, source in sides if i % 2 == 0 else sides[::-1]:
                    say(f"row 1-2: 64 recording sessions, {label}, round {i + 1}/{args.rounds}")
                    res["row64"].append(run_row(label, source, **ROW64))
            fill_physics(res["row64"])

        def rows256() -> None:
            res["row256"] = []
            for label, source in sides:
                say(f"row 4: 256 recording sessions at 10 ms x 5, {label}")
                res["row256"].append(run_row(label, source, physics_timestep=0.01, **ROW256))

        def gateway() -> None:
            say("row 3: gateway CPU per client (bench_gateway, ~4 min)")
            res["gateway"] = gateway_rows(args.base, out)

        def video(label: str, source: str) -> None:
            say(f"row 5: video sessions at 128², {label} (a step search, ~3 min)")
            res.setdefault("video", {})[label] = loadtest_cost(
                label, source, out, "--video", "--baseline", "none", "--max-sessions", "32"
            )

        def cost(label: str, source: str) -> None:
            say(f"row 6: vectorized vs per-session, {label} (two step searches, ~5 min)")
            res.setdefault("cost", {})[label] = loadtest_cost(
                label, source, out, "--baseline", "per-session", "--max-sessions", "128"
            )

        if "64" in parts:
            attempt("64", rows64)
        if "256" in parts:
            attempt("256", rows256)
        if "gateway" in parts:
            attempt("gateway", gateway)
        for label, source in sides if "video" in parts else ():
            attempt(f"video {label}", video, label, source)
        for label, source in sides if "cost" in parts else ():
            attempt(f"cost {label}", cost, label, source)
    res["finished"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    (out / "goal_rows.json").write_text(json.dumps(res, indent=1))
    md = table(res, args.base)
    (out / "goal_rows.md").write_text(md + "\n")
    print(f"`python -m benchmarks.goal_rows --base {args.base}` ({res['started']} to {res['finished']})\n")
    print(md)
    if args.plot:
        plot(res, Path(args.plot), args.base)
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
