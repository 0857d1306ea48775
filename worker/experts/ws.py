"""Run an expert through the real client protocol: a WebSocket client of the gateway, like an operator.

The expert reacts to each `state` message (ee pose, gripper, `obs.object`, `stage`, `success`) with
one pose-mode command (clutch engaged: the first command anchors at the robot's pose, so the
commanded pose is the TCP target) and a `gripper` message whenever it changes its mind; when it is
done, it holds a few ticks, then sends `end` and waits for the worker's `episode_end`.

A reader task buffers what arrives; each turn the expert reacts to the newest state received and
skips older ones (a client that falls behind on a loaded machine would otherwise act on the past,
and fall further behind). Each state's `seq` (the last command the worker applied) tells how many
of the client's commands were still in flight: the wire's latency in ticks, recorded per episode.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from websockets.asyncio.client import ClientConnection, connect

from worker.experts.base import Command, Expert, Observation


@dataclass
class EpisodeResult:
    success: bool  # the worker's verdict (`episode_end.success`)
    steps: int
    stages: list[int] = field(default_factory=list)  # `stage` of every state received
    demo: str = ""
    reason: str = ""
    metrics: dict[str, Any] = field(default_factory=dict)  # `episode_end.metrics` (a scored task's score)
    lags: list[int] = field(default_factory=list)  # per state acted on: own commands not yet applied
    skipped: int = 0  # states passed over because a newer one had arrived


class GatewayClient:
    """One session: hello, join, then episodes driven by experts."""

    def __init__(self, ws: ClientConnection) -> None:
        self.ws = ws
        self.seq = 0
        self.task_info: dict[str, Any] = {}
        self.slot = -1
        self._inbox: deque[dict[str, Any] | BaseException] = deque()
        self._arrived = asyncio.Event()
        self._reader = asyncio.create_task(self._read())

    async def _read(self) -> None:
        try:
            async for raw in self.ws:
                self._inbox.append(json.loads(raw))
                self._arrived.set()
        except Exception as exc:  # handed to the next recv
            self._inbox.append(exc)
        else:
            self._inbox.append(ConnectionError("the gateway closed the connection"))
        self._arrived.set()

    @classmethod
    async def open(
        cls,
        url: str,
        task: str,
        region: str = "local",
        token: str | None = None,
        timeout: float = 60.0,
        device: str = "script",
    ) -> GatewayClient:
        ws = await connect(url, compression=None, max_size=2**22, open_timeout=timeout)
        client = cls(ws)
        await client.send({"type": "hello", "token": token} if token else {"type": "hello"})
        await client.expect("welcome", timeout)
        await client.send({"type": "join", "task": task, "region": region, "device": device})
        assigned = await client.expect("assigned", timeout)
        client.task_info = assigned.get("task_info") or {}
        client.slot = int(assigned.get("slot", -1))
        return client

    async def send(self, msg: dict[str, Any]) -> None:
        await self.ws.send(json.dumps(msg))

    async def recv(self, timeout: float) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while not self._inbox:
            self._arrived.clear()
            await asyncio.wait_for(self._arrived.wait(), max(0.0, deadline - time.monotonic()))
        msg = self._inbox.popleft()
        if isinstance(msg, BaseException):
            self._inbox.appendleft(msg)  # the connection stays broken
            raise msg
        if msg.get("type") == "error" and msg.get("fatal"):
            raise RuntimeError(f"gateway error: {msg}")
        return msg

    async def expect(self, kind: str, timeout: float = 10.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while True:
            msg = await self.recv(max(0.01, deadline - time.monotonic()))
            if msg["type"] == kind:
                return msg
            if msg["type"] == "error":
                raise RuntimeError(f"expected {kind}, got {msg}")

    async def episode(
        self,
        expert: Expert,
        max_steps: int = 600,
        hold: int = 5,
        timeout: float = 10.0,
        on_state: Callable[[dict[str, Any]], None] | None = None,
    ) -> EpisodeResult:
        """Drive one episode from the current (fresh) reset; ends it with `end`."""
        objects = list(self.task_info.get("objects", []))
        arms = list(self.task_info.get("arms") or ["main"])
        result = EpisodeResult(False, 0)
        closed = [False] * len(arms)
        left: int | None = None
        episode: int | None = None
        while result.steps < max_steps:
            msg = await self.recv(timeout)
            if msg["type"] != "state":
                continue
            if episode is None:
                episode = msg["episode"]
            elif msg["episode"] != episode:
                continue  # a late state of another episode
            while self._inbox and isinstance(newer := self._inbox[0], dict) and newer.get("type") == "state":
                self._inbox.popleft()  # a newer state is here already: act on that one
                if newer["episode"] == episode:
                    msg = newer
                    result.skipped += 1
            result.lags.append(max(0, self.seq - int(msg.get("seq", -1))))
            if on_state is not None:
                on_state(msg)
            result.stages.append(int(msg.get("stage", 0)))
            cmd = expert.act(Observation.from_state(msg, objects))
            result.steps += 1
            # A multi-arm expert commands every arm: one `cmd` (and `gripper`) per arm, naming it.
            for i, (arm_cmd, tag) in enumerate(_per_arm(cmd, arms)):
                if arm_cmd.gripper_closed != closed[i]:
                    closed[i] = arm_cmd.gripper_closed
                    await self.send({"type": "gripper", "closed": closed[i], **tag})
                await self._pose([float(x) for x in arm_cmd.pos], [float(x) for x in arm_cmd.quat], True, tag)
            if cmd.done and left is None:
                left = hold
            if left is not None:
                left -= 1
                if left <= 0:
                    break
        for i, arm in enumerate(arms):  # release the clutch, so the next episode anchors afresh
            tag = {"arm": arm} if len(arms) > 1 else {}
            await self._pose([0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], False, tag)
            if closed[i]:
                await self.send({"type": "gripper", "closed": False, **tag})
        await self.send({"type": "end"})
        end = await self.expect("episode_end", timeout)
        result.success, result.demo, result.reason = (
            bool(end.get("success")),
            end.get("demo", ""),
            end.get("reason", ""),
        )
        result.metrics = dict(end.get("metrics") or {})
        return result

    async def _pose(self, p: list[float], q: list[float], engaged: bool, tag: dict[str, str]) -> None:
        """Send the next pose command (`tag`: the fields naming its arm, none for a single arm)."""
        self.seq += 1
        await self.send(
            {
                "type": "cmd",
                "seq": self.seq,
                "t": time.time() * 1000.0,
                "mode": "pose",
                "pose": {"p": p, "q": q},
                "engaged": engaged,
                **tag,
            }
        )

    async def close(self) -> None:
        try:
            await self.send({"type": "leave"})
            await self.expect("left", 5.0)
        except Exception:  # leaving is best effort: the gateway also cleans up on disconnect
            pass
        await self.ws.close()
        self._reader.cancel()


async def run_over_gateway(
    url: str, task: str, make_expert: Callable[[int], Expert], episodes: int, **kw: Any
) -> list[EpisodeResult]:
    """`episodes` episodes of one session, expert `make_expert(i)` for episode i."""
    client = await GatewayClient.open(url, task)
    try:
        return [await client.episode(make_expert(i), **kw) for i in range(episodes)]
    finally:
        await client.close()


def _per_arm(cmd: Command, arms: list[str]) -> list[tuple[Command, dict[str, str]]]:
    """(command, message fields naming its arm) per arm: a single-arm command names no arm."""
    if len(arms) == 1 or not cmd.arms:
        return [(cmd, {})]
    return [(c, {"arm": arm}) for c, arm in zip(cmd.arms, arms, strict=True)]
