"""The profile summary (py-spy's collapsed stacks) and the per-session CPU split with its overhead ratio."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from loadtest import profile, report
from loadtest.runner import cpu_per_session

COLLAPSED = """\
main (gw/__main__.py:4);Runner.run (asyncio/runners.py:1);epoll_pwait (libc.so.6) 60
main (gw/__main__.py:4);Runner.run (asyncio/runners.py:1);flush (gateway/bus.py:70);write (libc.so.6) 30
main (gw/__main__.py:4);Runner.run (asyncio/runners.py:1);relay (gateway/bus.py:160);write (libc.so.6) 6
main (gw/__main__.py:4);Runner.run (asyncio/runners.py:1);relay (gateway/bus.py:160) 4
garbage line
"""


def test_top_frames_ranks_busy_samples_and_leaves_out_the_idle_loop() -> None:
    top = profile.top_frames(COLLAPSED)
    assert top["samples"] == 100 and top["busy"] == 40
    assert top["self"][0] == ["write (libc.so.6)", 0.9]
    assert top["self"][1] == ["relay (gateway/bus.py:160)", 0.1]
    # the entry frames (main, asyncio.run) are in every stack: left out of the inclusive list
    assert [f for f, _ in top["inclusive"]] == ["flush (gateway/bus.py:70)", "relay (gateway/bus.py:160)"]
    assert top["inclusive"][0][1] == 0.75


def test_top_frames_of_an_idle_process_is_empty_not_a_division_by_zero() -> None:
    top = profile.top_frames("main (gateway/__main__.py:45);epoll_wait (libc.so.6) 12\n")
    assert top == {"samples": 12, "busy": 0, "self": [], "inclusive": []}


def test_threads_parked_in_native_code_under_a_waiting_python_frame_are_idle() -> None:
    collapsed = (
        "_worker (concurrent/futures/thread.py:81);0x7f00 (libc.so.6) 50\n"
        "wait (threading.py:327);0x7f00 (libc.so.6) 20\n"
        "step (worker/engine.py:186);mj_collision (libmujoco.so) 25\n"
        "spin (busy.py:3) 5\n"
    )
    top = profile.top_frames(collapsed)
    assert top["busy"] == 30
    assert [f for f, _ in top["self"]] == ["mj_collision (libmujoco.so)", "spin (busy.py:3)"]


def test_profile_markdown_names_the_service_and_its_hottest_frame() -> None:
    md = "\n".join(profile.markdown({"gateway": {"file": "p.txt", **profile.top_frames(COLLAPSED)}}))
    assert "**gateway**: 40 busy of 100 samples (40%)" in md
    assert "| 90.0% | `write (libc.so.6)` |" in md
    assert "py-spy failed: boom" in "\n".join(profile.markdown({"worker-0": {"error": "boom"}}))


def test_cpu_per_session_splits_millicores_and_gives_the_overhead_of_physics() -> None:
    cores = {"redis": 0.04, "gateway": 0.16, "worker-0": 0.5, "worker-0:demo_writer": 0.08, "worker-1": 0.3}
    per = cpu_per_session(cores, clients_cores=0.2, physics_cores=0.6, sessions=40)
    assert per["gateway_mcores"] == pytest.approx(4.0)
    assert per["workers_mcores"] == pytest.approx(20.0)  # the demo writer's part is not counted twice
    assert per["demo_writing_mcores"] == pytest.approx(2.0)
    assert per["redis_mcores"] == pytest.approx(1.0)
    assert per["physics_mcores"] == pytest.approx(15.0)
    assert per["clients_mcores"] == pytest.approx(5.0)  # listed, not in the platform sum
    assert per["platform_mcores"] == pytest.approx(25.0)
    assert per["overhead"] == pytest.approx((1.0 - 0.6) / 0.6)
    lines = "\n".join(report.cpu_per_session_lines(per))
    assert "**overhead: 67 % of physics**" in lines
    assert "| 40 sessions | 4.00 | 20.00 | 15.00 | 2.00 | 1.00 | 25.00 | 5.00 |" in lines


def test_cpu_per_session_without_a_physics_counter_says_so() -> None:
    per = cpu_per_session({"gateway": 0.1}, 0.0, None, 0)
    assert per["overhead"] is None and per["physics_mcores"] is None
    assert "n/a (no step CPU counter)" in "\n".join(report.cpu_per_session_lines(per))


@pytest.mark.skipif(profile.py_spy() is None, reason="py-spy (bench extra) not installed")
def test_py_spy_samples_a_busy_process_and_finds_its_hot_function(tmp_path: Path) -> None:
    """The real sampler against a real process: the spinning function tops the inclusive list."""
    code = "def spin():\n    while True:\n        sum(range(1000))\nspin()\n"
    script = tmp_path / "busy.py"
    script.write_text(code)
    proc = subprocess.Popen([sys.executable, str(script)])
    try:
        time.sleep(0.3)
        samplers = profile.start({"busy": proc.pid}, 2, tmp_path, rate=50)
        got = profile.finish(samplers)["busy"]
    finally:
        proc.kill()
        proc.wait()
    if "error" in got and os.geteuid() != 0:
        pytest.skip(f"py-spy may not attach here: {got['error']}")
    assert "error" not in got, got
    assert got["busy"] > 20
    assert got["inclusive"][0][0].startswith("spin (")
