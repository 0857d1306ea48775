"""What receiving a client message costs the gateway's process: websockets' stock path against
`gateway.inline.InlineConnection`, same messages, same pacing, same machine, interleaved.

The stock path (`async for raw in ws`) queues each frame in websockets' Assembler, wakes the handler
task and decodes the text to `str`; the inline path hands the frame's bytes to a callback in the
protocol callback that parsed it. Both servers do the same (nothing) with each message, so the
difference is the receive path alone. Clients, in a process of their own, send a command-sized text
message every 50 ms from each of `--clients` connections (spread over the 50 ms, like real
operators at 20 Hz, so most messages arrive alone and each pays its own wake-up); the figure is the
server process's CPU (time.process_time: every thread of that process) per message received.

    python -m benchmarks.bench_ws_receive --clients 64 --seconds 8 --rounds 3
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import time

import uvloop
from websockets.asyncio.client import connect
from websockets.asyncio.server import ServerConnection, serve

from gateway.inline import InlineConnection

COMMAND = '{"type":"cmd","seq":1,"t":1734000000000,"mode":"pose","p":[0.1,0.2,0.3],"q":[0,0,0,1],"grip":0.5}'


async def _server(mode: str, clients: int, seconds: float) -> float:
    expected = clients * int(seconds * 20)
    received = 0
    done = asyncio.get_running_loop().create_future()

    def count(_: object) -> None:
        nonlocal received
        received += 1
        if received == expected and not done.done():
            done.set_result(None)

    async def stock(ws: ServerConnection) -> None:
        async for raw in ws:
            count(raw)

    async def inline(ws: ServerConnection) -> None:
        assert isinstance(ws, InlineConnection)
        ws.deliver_to(count, lambda: None)
        await ws.wait_closed()

    kw = {"create_connection": InlineConnection} if mode == "inline" else {}
    handler = inline if mode == "inline" else stock
    async with serve(handler, "127.0.0.1", 0, compression=None, **kw) as server:  # type: ignore[arg-type]
        port = server.sockets[0].getsockname()[1]
        argv = [sys.executable, "-m", "benchmarks.bench_ws_receive", "--client", str(port),
                "--clients", str(clients), "--seconds", str(seconds)]
        proc = await asyncio.create_subprocess_exec(*argv)
        while received == 0:  # the window starts at the first message: handshakes stay out of it
            await asyncio.sleep(0.001)
        t0, n0 = time.process_time(), received
        await asyncio.wait_for(done, seconds * 4 + 30)
        cpu = time.process_time() - t0
        await proc.wait()
    return cpu / (expected - n0) * 1e6


async def _client(port: int, clients: int, seconds: float) -> None:
    async def one(k: int) -> None:
        async with connect(f"ws://127.0.0.1:{port}", compression=None) as ws:
            await asyncio.sleep(k * 0.05 / clients)
            start = time.monotonic()
            for i in range(int(seconds * 20)):
                await ws.send(COMMAND)
                await asyncio.sleep(max(0.0, start + (i + 1) * 0.05 - time.monotonic()))
            await asyncio.sleep(0.5)

    await asyncio.gather(*(one(k) for k in range(clients)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=64)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--client", type=int, help=argparse.SUPPRESS)  # the client process: server port
    args = ap.parse_args()
    if args.client:
        uvloop.run(_client(args.client, args.clients, args.seconds))
        return
    print(f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}: {args.clients} clients at 20 Hz, "
          f"{args.seconds:g} s per point, {args.rounds} rounds (order flips every round)", flush=True)
    res: dict[str, list[float]] = {"stock": [], "inline": []}
    for r in range(args.rounds):
        for mode in ("stock", "inline") if r % 2 == 0 else ("inline", "stock"):
            us = uvloop.run(_server(mode, args.clients, args.seconds))
            res[mode].append(us)
            print(f"round {r + 1}: {mode:6s} {us:6.1f} us of server CPU per message", flush=True)
    s, i = statistics.median(res["stock"]), statistics.median(res["inline"])
    print(f"median: stock {s:.1f} us, inline {i:.1f} us per message ({(s - i) / s:.0%} less)")


if __name__ == "__main__":
    main()
