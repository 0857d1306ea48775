"""Record real episodes without the network: the worker's engine, action arithmetic and Recorder,
driven the way `worker.service` drives them each tick (state and obs before the step, the applied
target recorded with the action). Used by the dataset tests that need demos that truly replay."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from worker import actions
from worker.actions import raw_command
from worker.demo_writer import SweptAttempt
from worker.engine import XYZW, VectorEnv
from worker.recorder import Recorder
from worker.tasks import get_task, timestep_of


def make_recorder(
    data_dir: Path,
    env: VectorEnv,
    storage_url: str = "",
    run: str = "test",
    store_attempts: int = 6,
    on_swept_attempt: Callable[[SweptAttempt], None] | None = None,
) -> Recorder:
    """The worker's recorder for `env`'s task (a scored task's attempts scored, as the worker does)."""
    task = env.task
    return Recorder(
        data_dir,
        task.name,
        "local",
        run,
        env.model_xml(),
        {"substeps": task.substeps, "timestep": timestep_of(task)},
        env.n_slots,
        model=env.stored_model(),
        storage_url=storage_url,
        description=task.description,
        store_attempts=store_attempts,
        score_fn=task.score,
        on_swept_attempt=on_swept_attempt,
    )


def drive(
    env: VectorEnv,
    rec: Recorder,
    slot: int,
    steps: int,
    offset=(0.06, 0.02, -0.08),
    seed: int = 0,
    session: str = "s1",
    episode: int = 0,
) -> None:
    """One episode on `slot`: move the target along `offset`, close the gripper half way."""
    task = env.task
    max_step, max_turn = task.max_lin_speed * task.dt, task.max_ang_speed * task.dt
    env.reset(slot, seed=seed)
    pos0, quat0 = env.ee_pose(slot)
    prev_p, prev_q = pos0[None].copy(), quat0[None].copy()
    rec.start(slot, session, "ada", "test", episode)
    active = np.zeros(env.n_slots, dtype=bool)
    active[slot] = True
    all_p = np.tile(pos0, (env.n_slots, 1))
    all_q = np.tile(quat0, (env.n_slots, 1))
    for k in range(steps):
        tp = pos0 + np.asarray(offset) * min(1.0, (k + 1) / steps)
        grip = 1.0 if k >= steps // 2 else 0.0
        acts = actions.encode_batch(
            prev_p, prev_q, tp[None], quat0[None], np.array([grip]), max_step, max_turn
        )
        p, q, g = actions.decode_batch(prev_p, prev_q, acts, max_step, max_turn)
        prev_p, prev_q = p, q
        state, obs = env.states([slot])[0], env.observations([slot])[0]
        all_p[slot], all_q[slot] = p[0], q[0]
        grips = np.zeros(env.n_slots)
        grips[slot] = g[0]
        env.step(all_p, all_q, grips, active)
        now = time.time()
        rec.record(
            slot,
            action=acts[0],
            raw=raw_command(None),
            state=state,
            obs=obs,
            success=bool(env.successes([slot])[0]),
            times=(now - 0.03, now - 0.02, now),
            target={"pos": p[0], "quat": q[0][XYZW], "gripper": g[0]},
        )


def abandon(rec: Recorder, slot: int) -> None:
    """What a killed worker leaves of the slot's open episode: its journal, without an end frame and
    no longer locked (the recorder forgets it, so closing it does not finish the episode)."""
    opened, rec.open[slot] = rec.open[slot], None
    assert opened is not None and opened.journal is not None
    opened.journal.close()


def record_episodes(data_dir: Path, n: int = 2, steps: int = 25, storage_url: str = "") -> Recorder:
    """`n` finished episodes of lift in `data_dir` (or at `storage_url`); returns the closed Recorder."""
    env = VectorEnv(get_task("lift"), 1, threads=1)
    rec = make_recorder(data_dir, env, storage_url)
    try:
        for i in range(n):
            drive(env, rec, 0, steps, seed=i, episode=i, offset=(0.05 - 0.03 * i, 0.02, -0.08))
            fut = rec.finish(0, "end")
            assert fut is not None
            fut.result(timeout=120)
    finally:
        rec.close()
        env.close()
    return rec
