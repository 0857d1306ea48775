"""`loadtest run --profile`: sample the gateway and the workers with py-spy over the measurement window.

py-spy (the `bench` extra) attaches to a running process from outside, so the services run unchanged.
It samples with native frames (`--native`): the gateway runs on uvloop, whose C loop (socket writes,
epoll) is invisible to a Python-only sample and would show up as one opaque `Runner.run` frame.
Native sampling pauses the process for each sample, so a profiled run costs a little more CPU; the
run's CPU figures then come with that note. Samples are wall-clock: on a busy machine, time spent
waiting for a core counts too.

`top_frames` is the pure part: it reads py-spy's collapsed ("raw") stacks and ranks frames by self
and inclusive share of busy samples: the event loop's wait in epoll and threads parked in native code
under a waiting Python frame (a lock, a selector, an idle pool thread) are left out.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

IDLE_FRAMES = ("epoll_wait", "epoll_pwait")  # the event loop waiting: not work
# A thread parked in native code (futex, poll) under one of these Python frames is waiting, not working:
# a pool thread with no job, a Condition, a selector, a socket read waiting for Redis' reply.
WAITING_PY = (
    "threading.py",
    "selectors.py",
    "concurrent/futures/thread.py:81",
    "queue.py",
    "read_from_socket",
)
# Entry frames are in every stack (interpreter start, asyncio.run, `main`) and say nothing.
ENTRY_FRAMES = ("<frozen runpy>", "asyncio/runners.py", "<module>", "__main__.py")


def py_spy() -> str | None:
    """The py-spy executable: next to this interpreter (a venv) or on PATH."""
    here = Path(sys.executable).with_name("py-spy")
    return str(here) if here.exists() else shutil.which("py-spy")


@dataclass
class Sampler:
    name: str
    proc: subprocess.Popen[bytes]
    out: Path


def start(targets: dict[str, int], seconds: float, out_dir: Path, rate: int = 100) -> list[Sampler]:
    """One `py-spy record` per target pid, for `seconds`; raw collapsed stacks to out_dir."""
    exe = py_spy()
    if exe is None:
        raise SystemExit("--profile needs py-spy: pip install -e '.[bench]'")
    out_dir.mkdir(parents=True, exist_ok=True)
    samplers = []
    for name, pid in targets.items():
        out = out_dir / f"profile-{name}.txt"
        argv = [exe, "record", "--pid", str(pid), "--duration", str(max(1, int(seconds))),
                "--rate", str(rate), "--native", "--format", "raw", "--output", str(out)]  # fmt: skip
        proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        samplers.append(Sampler(name, proc, out))
    return samplers


def finish(samplers: list[Sampler], n: int = 15, timeout: float = 60.0) -> dict[str, Any]:
    """Wait for the samplers and rank each one's frames (an error note where py-spy failed)."""
    out: dict[str, Any] = {}
    for s in samplers:
        try:
            _, err = s.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            s.proc.kill()
            err = b"timed out"
        if not s.out.exists():
            out[s.name] = {"error": err.decode(errors="replace").strip()[-300:] or "no output"}
            continue
        out[s.name] = {"file": str(s.out), **top_frames(s.out.read_text(), n)}
    return out


def top_frames(collapsed: str, n: int = 15) -> dict[str, Any]:
    """Rank the frames of py-spy's collapsed stacks ("f1;f2;f3 COUNT" per line).

    Returns samples (all), busy (not idle in epoll), and the top `n` frames by self share and by
    inclusive share of busy samples; inclusive lists only Python frames below the entry frames."""
    self_n: Counter[str] = Counter()
    incl: Counter[str] = Counter()
    total = busy = 0
    for line in collapsed.splitlines():
        stack, _, count = line.rstrip().rpartition(" ")
        if not stack or not count.isdigit():
            continue
        k = int(count)
        total += k
        frames = stack.split(";")
        if _idle(frames):
            continue
        busy += k
        self_n[frames[-1]] += k
        for f in set(frames):
            incl[f] += k
    python = Counter({f: k for f, k in incl.items() if ".py:" in f and not any(e in f for e in ENTRY_FRAMES)})

    def ranked(c: Counter[str]) -> list[list[Any]]:
        return [[f, round(k / busy, 4)] for f, k in c.most_common(n)] if busy else []

    return {"samples": total, "busy": busy, "self": ranked(self_n), "inclusive": ranked(python)}


def _idle(frames: list[str]) -> bool:
    leaf = frames[-1]
    if leaf.startswith(IDLE_FRAMES):
        return True
    if ".py:" in leaf:
        return False
    python = next((f for f in reversed(frames) if ".py:" in f), "")
    return any(w in python for w in WAITING_PY)


def markdown(profile: dict[str, Any], n: int = 10) -> list[str]:
    """The profile section of a run report: top self frames and top Python frames per service."""
    lines = ["## profile (py-spy, native, busy samples)", ""]
    for name, p in profile.items():
        if "error" in p:
            lines += [f"- {name}: py-spy failed: {p['error']}", ""]
            continue
        busy = p["samples"] and p["busy"] / p["samples"]
        head = f"**{name}**: {p['busy']} busy of {p['samples']} samples ({busy:.0%}); raw: {p['file']}"
        lines += [head, ""]
        lines += ["| self | frame | | inclusive | Python frame |", "|---|---|---|---|---|"]
        rows = max(len(p["self"][:n]), len(p["inclusive"][:n]))
        for i in range(rows):
            s = p["self"][i] if i < len(p["self"]) else ["", None]
            c = p["inclusive"][i] if i < len(p["inclusive"]) else ["", None]
            lines.append(f"| {_pct(s[1])} | `{s[0]}` | | {_pct(c[1])} | `{c[0]}` |")
        lines.append("")
    return lines


def _pct(x: float | None) -> str:
    return "" if x is None else f"{x:.1%}"
