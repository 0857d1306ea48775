"""The MuJoCo Warp engine (on Warp's CPU device) against the MuJoCo engine: same interface, same motion.

Warp computes in float32, the CPU engine in float64, and its contact solver is not MuJoCo's
bit for bit, so the trajectories are compared within stated tolerances over a 1 s rollout (20
ticks of 25 substeps: reach down, close the gripper): the TCP within TOL_TCP_M in every task; the
object observation (positions and quaternions of the task's objects) within TOL_OBJ, looser
where objects settle on contact from the first tick. Measured 2026-12-15 (max over the rollout):
TCP ≤ 4.4e-7 m in all 8 tasks then on main (eval_rotation and eval_trace, added since, pass
too); objects 3.5e-7 assembly, 7.4e-5 cleanup, 3.4e-4 coffee, 1.1e-3
kitchen, 7.4e-5 lift, 1.0e-4 mug_cleanup, 6.9e-4 stack, and 2.6e-2 pour, whose objects Warp does
not follow (asserted as a known divergence, so a fix shows up). Warp compiles its kernels on
first use (~4 min on this 2-core machine), cached under WARP_CACHE_PATH, hence `slow`.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pytest

# Before Warp initialises: keep the compiled kernels between runs (Warp reads this itself).
os.environ.setdefault("WARP_CACHE_PATH", str(Path(tempfile.gettempdir()) / "cobalt-warp-kernels"))
pytest.importorskip("mujoco_warp", reason="pip install 'cobalt-teleop[warp]'")

from worker.engine import VectorEnv, make_engine
from worker.tasks import TASKS, get_task
from worker.warp_engine import WarpEnv, WarpUnavailable, unsupported_reason

TOL_M = TOL_TCP_M = 1e-4  # 0.1 mm
TOL_OBJ = 3e-3  # 3 mm (or 3e-3 of a quaternion component): settling contacts differ in float32
OBJECTS_DIVERGE = {"pour": "its objects move ~2.6 cm apart from the first tick (contact settling)"}
TICKS = 20
pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


def _rollout(env: VectorEnv, active: np.ndarray) -> list[np.ndarray]:
    """Reach 8 cm down, close the gripper at tick 12; returns [TCP pos, object obs] per tick."""
    slots = list(range(env.n_slots))
    for s in slots:
        env.reset(s, seed=s)
    pos0, quat0 = env.ee_poses(slots)
    out = []
    for k in range(TICKS):
        pos = pos0 + np.array([0.0, 0.0, -0.004 * min(k + 1, 20)])
        grip = np.full(len(slots), 1.0 if k >= 12 else 0.0)
        env.step(pos, quat0, grip, active)
        tcp, _ = env.ee_poses(slots)
        obj = np.array([o["object"] for o in env.observations(slots)])
        out.append(np.concatenate([tcp, obj], axis=1))
    return out


@pytest.mark.parametrize("task", sorted(TASKS))
def test_warp_matches_mujoco_for_a_short_rollout(task: str) -> None:
    spec = get_task(task)
    reason = unsupported_reason(spec.build_model())
    if reason:  # the engine refuses it clearly; nothing to compare
        with pytest.raises(WarpUnavailable, match="does not support"):
            WarpEnv(spec, 2, device="cpu")
        pytest.skip(f"MuJoCo Warp does not support {task}: {reason}")
    active = np.array([True, True, False])  # slot 2 idles: it must not move
    with VectorEnv(spec, 3, threads=1) as ref, make_engine("warp", spec, 3, device="cpu") as warp:
        assert warp.engine == "warp" and ref.engine == "mujoco"
        a, b = _rollout(ref, active), _rollout(warp, active)
        assert np.abs(a[-1] - a[0]).max() > 0.05  # the arm really moved (8 cm)
        tcp = max(float(np.abs(x[:, :3] - y[:, :3]).max()) for x, y in zip(a, b, strict=True))
        obj = max(float(np.abs(x[:, 3:] - y[:, 3:]).max(initial=0.0)) for x, y in zip(a, b, strict=True))
        assert tcp < TOL_TCP_M, f"Warp's TCP diverged from MuJoCo's by {tcp:.3g} m"
        if task in OBJECTS_DIVERGE:
            assert obj > TOL_OBJ, f"{task}: objects now follow within {obj:.3g}: drop it from OBJECTS_DIVERGE"
        else:
            assert obj < TOL_OBJ, f"Warp's objects diverged from MuJoCo's by {obj:.3g}"
        # The idle slot did not move: exactly where the CPU engine (which never steps it) left it.
        np.testing.assert_array_equal(warp.get_state(2), ref.get_state(2))


def test_set_state_carries_over_to_the_device() -> None:
    """A state restored on the host is what Warp steps from (replay starts from recorded states)."""
    spec = get_task("lift")
    with WarpEnv(spec, 1, device="cpu") as warp, VectorEnv(spec, 1, threads=1) as ref:
        warp.reset(0, seed=3)
        pos, quat = warp.ee_pose(0)
        for _ in range(3):
            warp.step((pos + np.array([0.05, 0.0, 0.0]))[None], quat[None], np.zeros(1), np.ones(1, bool))
        moved = warp.get_state(0)
        ref.set_state(0, moved)
        warp.reset(0, seed=0)
        warp.set_state(0, moved)
        for env in (ref, warp):
            env.step(pos[None], quat[None], np.zeros(1), np.ones(1, bool))
        assert np.abs(warp.ee_pose(0)[0] - ref.ee_pose(0)[0]).max() < TOL_M


def test_an_unknown_engine_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="engine must be mujoco or warp"):
        make_engine("physx", get_task("lift"), 1)


def test_a_warp_demo_replays_with_the_warp_engine() -> None:
    """States recorded by the Warp engine replay exactly with it; the MuJoCo engine drifts (float32)."""
    from worker.replay import Replayer

    recorder = Replayer("lift", engine="warp")
    actions = np.zeros((6, 7))
    actions[:, 2] = -1.0  # full speed down
    actions[3:, 6] = 1.0  # then close the gripper
    states = []
    for a in actions:
        states.append(recorder.env.get_state(0))
        recorder._step(None, None, a)
    states = np.array(states)
    recorder.close()
    same, other = Replayer("lift", engine="warp"), Replayer("lift", engine="mujoco")
    try:
        assert same.env.engine == "warp" and other.env.engine == "mujoco"
        exact, drift = same.divergence(states, actions), other.divergence(states, actions)
        assert exact <= 1e-9 < drift, (exact, drift)
    finally:
        same.close()
        other.close()


def test_sub_goals_latch_on_the_warp_engine_too() -> None:
    """A stage is the sub-goal the HUD shows and the dataset records (`subgoal_stage`): the Warp engine
    latches it after each step as the CPU engine does (this sub-goal holds once the slot has stepped)."""
    from dataclasses import replace

    from worker.tasks import SubGoal

    spec = replace(get_task("lift"), subgoals=(SubGoal("stepped", lambda m, d: d.time > 0),))
    active = np.array([True, False])
    with make_engine("warp", spec, 2, device="cpu") as warp:
        pos, quat = warp.ee_poses([0, 1])
        assert (warp.stage(0), warp.stage(1)) == (0, 0)
        warp.step(pos, quat, np.zeros(2), active)
        assert (warp.stage(0), warp.stage(1)) == (1, 0)  # the idle slot did not step
