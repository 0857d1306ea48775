"""Robot station against franky-sim: command -> robot-applied latency and tracking error.

    python -m benchmarks.bench_robot [--seconds 20] [--plot docs/bench/bench_robot.png]

Starts a private Redis, franky-sim (the libfranka protocol on loopback, 1 kHz), the robot worker
and the gateway as separate processes, then drives the station as a phone would: a clutched pose
command at 20 Hz tracing a circle (radius 3 cm, one turn per `--period` s) in the robot's y-z plane.

Measured, from the state messages the client receives:
  command -> applied   worker time the command's target went to the driver − client send time
                       (first state carrying each seq; one host, one clock)
  command -> state     client receive time of that state − client send time (the round trip)
  tracking error       |commanded TCP position − measured TCP position| at each state; also at the
                       best time shift, which separates the arm's lag from its path error
  estop                client send -> the worker's stop (first state saying estop), then how far
                       the TCP still travelled (braking)
Also reported: holds per reason (a stale-command hold is a 100 ms gap between commands) and
franky-sim's real-time factor (robot clock over wall clock): its 1 kHz loop is Python, and on a
loaded machine it runs slower than real time, so the simulated arm lags in wall time.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import websockets

from protocol.local import free_port, redis_server_argv
from worker.robot.simulator import start_simulator

ROOT = Path(__file__).resolve().parent.parent
RADIUS = 0.03


def _wait(cond: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if cond():
                return
        except OSError:
            pass
        time.sleep(0.2)
    raise SystemExit(f"timed out waiting for {what}")


def _healthy(port: int) -> bool:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=1) as resp:
        return "franka" in json.loads(resp.read())["tasks"]


async def drive(port: int, seconds: float, period: float) -> tuple[list[dict], dict[int, float], np.ndarray]:
    """Join, wait for the arm at rest, trace the circle; returns states, send times, and the start."""
    ws = await websockets.connect(f"ws://127.0.0.1:{port}/ws", compression=None)
    states: list[dict] = []
    sent: dict[int, float] = {}

    async def receive() -> None:
        async for raw in ws:
            msg = json.loads(raw)
            if msg["type"] == "state":
                msg["t_client_recv"] = time.time() * 1000.0
                states.append(msg)

    await ws.send(json.dumps({"type": "hello"}))
    await ws.send(json.dumps({"type": "join", "task": "franka", "device": "script"}))
    reader = asyncio.create_task(receive())
    while not states:
        await asyncio.sleep(0.1)
    await asyncio.sleep(1.0)
    start = np.array(states[-1]["ee"]["p"])
    seq, t0 = 0, time.monotonic()
    next_send = t0
    while (elapsed := time.monotonic() - t0) < seconds:
        phase = 2 * np.pi * elapsed / period
        offset = [0.0, RADIUS * np.sin(phase), RADIUS * (1 - np.cos(phase))]  # starts at the centre's edge
        seq += 1
        now = time.time() * 1000.0
        sent[seq] = now
        command = {
            "type": "cmd",
            "seq": seq,
            "t": now,
            "mode": "pose",
            "engaged": True,
            "pose": {"p": offset, "q": [1.0, 0.0, 0.0, 0.0]},
        }
        await ws.send(json.dumps(command))
        next_send += 0.05
        await asyncio.sleep(max(0.0, next_send - time.monotonic()))
    sent[-1] = time.time() * 1000.0  # the estop, while the arm still moves on the circle
    await ws.send(json.dumps({"type": "estop"}))
    await asyncio.sleep(1.5)
    reader.cancel()
    await ws.close()
    return states, sent, start


def analyse(states: list[dict], sent: dict[int, float], start: np.ndarray, period: float) -> dict[str, Any]:
    first: dict[int, dict] = {}
    for s in states:
        if s["seq"] > 0 and s["seq"] not in first:
            first[s["seq"]] = s
    applied = np.array([s["t_applied"] - sent[q] for q, s in first.items() if q in sent])
    rtt = np.array([s["t_client_recv"] - sent[q] for q, s in first.items() if q in sent])
    t0 = sent[1]
    last = max(q for q in sent if q > 0)
    # Tracking is measured while the circle is commanded (not the hold after it, not the estop).
    live = [s for s in states if s["seq"] > 0 and not s.get("estop") and s["t_applied"] <= sent[last] + 50]
    times = np.array([(s["t_applied"] - t0) / 1000.0 for s in live])
    measured = np.array([s["ee"]["p"] for s in live])

    def commanded(t: np.ndarray) -> np.ndarray:
        phase = 2 * np.pi * np.clip(t, 0, None) / period
        return start + np.stack([0 * t, RADIUS * np.sin(phase), RADIUS * (1 - np.cos(phase))], axis=1)

    err = np.linalg.norm(measured - commanded(times), axis=1)
    target = np.array([s["robot"]["target"]["p"] for s in live])
    follow = np.linalg.norm(measured - target, axis=1)  # the arm behind the worker's bounded target
    robot_t = np.array([s["robot"]["time"] for s in live])
    realtime = float((robot_t[-1] - robot_t[0]) / (times[-1] - times[0]))
    lags = np.arange(0.0, 1.0, 0.01)
    rms = [
        float(np.sqrt(np.mean(np.linalg.norm(measured - commanded(times - lag), axis=1) ** 2)))
        for lag in lags
    ]
    best = int(np.argmin(rms))
    stop = next((s for s in states if s.get("estop")), None)
    estop_ms = (stop["t_applied"] - sent[-1]) if stop is not None and -1 in sent else float("nan")
    travel_mm = (
        float(np.linalg.norm(np.array(states[-1]["ee"]["p"]) - np.array(stop["ee"]["p"])) * 1000)
        if stop
        else float("nan")
    )
    holds: dict[str, int] = {}
    for s in live:
        holds[str(s["hold"])] = holds.get(str(s["hold"]), 0) + 1
    return {
        "commands": len(sent),
        "states": len(live),
        "applied_ms": applied,
        "rtt_ms": rtt,
        "err_mm": err * 1000.0,
        "follow_mm": follow * 1000.0,
        "realtime": realtime,
        "lag_s": float(lags[best]),
        "err_lagged_rms_mm": rms[best] * 1000.0,
        "holds": holds,
        "estop_ms": estop_ms,
        "estop_travel_mm": travel_mm,
        "times": times,
        "measured": measured,
        "commanded": commanded(times),
    }


def _pct(a: np.ndarray) -> str:
    p50, p95, p99 = np.percentile(a, [50, 95, 99])
    return f"{p50:7.1f} {p95:7.1f} {p99:7.1f} {a.max():7.1f}"


def plot(result: dict[str, Any], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    c, m = result["commanded"], result["measured"]
    a.plot(c[:, 1] * 100, c[:, 2] * 100, label="commanded", lw=1)
    a.plot(m[:, 1] * 100, m[:, 2] * 100, label="measured (franky-sim)", lw=1)
    a.set_xlabel("y (cm)")
    a.set_ylabel("z (cm)")
    a.set_aspect("equal")
    a.legend()
    a.set_title("TCP path, robot frame")
    b.hist(result["applied_ms"], bins=40, alpha=0.7, label="command → applied")
    b.hist(result["rtt_ms"], bins=40, alpha=0.7, label="command → state")
    b.set_xlabel("ms")
    b.set_ylabel("commands")
    b.legend()
    b.set_title("latency (shared 2-core machine)")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--period", type=float, default=8.0, help="seconds per turn of the circle")
    parser.add_argument("--dynamics", type=float, default=0.3, help="franky's relative dynamics factor")
    parser.add_argument("--plot", help="write a PNG of the path and the latency histogram")
    parser.add_argument("--json", help="write the raw states and send times here")
    args = parser.parse_args(argv)
    tmp = tempfile.mkdtemp(prefix="cobalt-bench-robot-")
    rport, gport = free_port(), free_port()
    env = {
        **os.environ,
        "COBALT_REDIS_URL": f"redis://127.0.0.1:{rport}/0",
        "COBALT_DATA_DIR": tmp,
        "PYTHONPATH": str(ROOT),
        "COBALT_RECORD": "1",
    }
    procs: list[subprocess.Popen[bytes]] = []
    try:
        procs.append(subprocess.Popen(redis_server_argv(rport, tmp), stdout=subprocess.DEVNULL))
        sim, host = start_simulator()
        procs.append(sim)
        procs.append(
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "worker.robot",
                    "--station",
                    "franka",
                    "--robot-host",
                    host,
                    "--dynamics",
                    str(args.dynamics),
                ],
                env=env,
                cwd=ROOT,
            )
        )
        procs.append(
            subprocess.Popen(
                [sys.executable, "-m", "gateway", "--port", str(gport), "--open"], env=env, cwd=ROOT
            )
        )
        _wait(lambda: _healthy(gport), 120, "the gateway and the robot worker")
        states, sent, start = asyncio.run(drive(gport, args.seconds, args.period))
    finally:
        for proc in reversed(procs):  # gateway first, Redis last
            proc.terminate()
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
    if args.json:
        Path(args.json).write_text(json.dumps({"states": states, "sent": sent, "start": start.tolist()}))
    r = analyse(states, sent, start, args.period)
    load = os.getloadavg()[0]
    print(
        f"franky-sim loopback, 20 Hz pose commands, circle r={RADIUS * 100:.0f} cm "
        f"period={args.period:.0f} s, {args.seconds:.0f} s, dynamics={args.dynamics}, "
        f"cpus={os.cpu_count()} load={load:.2f}"
    )
    print(f"commands={r['commands']} states={r['states']} holds={r['holds']}")
    print(f"franky-sim real-time factor {r['realtime']:.2f} (robot clock / wall clock over the run)")
    print("                       p50     p95     p99     max")
    print(f"command->applied ms {_pct(r['applied_ms'])}")
    print(f"command->state   ms {_pct(r['rtt_ms'])}")
    print(f"tracking err    mm  {_pct(r['err_mm'])}   (measured vs commanded, same wall time)")
    print(f"following err   mm  {_pct(r['follow_mm'])}   (measured vs the worker's bounded target)")
    print(
        f"tracking err    mm  rms {r['err_lagged_rms_mm']:.1f} at the best shift of "
        f"{r['lag_s'] * 1000:.0f} ms (the arm's lag behind the command)"
    )
    print(
        f"estop sent -> arm stopped by the worker: {r['estop_ms']:.1f} ms; "
        f"TCP travel after that: {r['estop_travel_mm']:.1f} mm"
    )
    if args.plot:
        plot(r, args.plot)
        print(f"plot: {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
