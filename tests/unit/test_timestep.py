"""A coarser physics timestep keeps one tick at 1/hz and still lifts the cube."""

import numpy as np
import pytest

from worker.engine import VectorEnv
from worker.tasks import get_task, timestep_of, with_timestep


def test_substeps_follow_the_timestep_and_bad_timesteps_are_refused() -> None:
    lift = get_task("lift")
    assert (lift.substeps, timestep_of(lift)) == (25, pytest.approx(0.002))
    fast = with_timestep(lift, 0.005)
    assert fast.substeps == 10 and fast.build_model().opt.timestep == 0.005
    with pytest.raises(ValueError, match="does not divide"):
        with_timestep(lift, 0.003)


def test_the_5_ms_physics_tracks_and_lifts() -> None:
    task = with_timestep(get_task("lift"), 0.005)
    env = VectorEnv(task, 1, threads=1)
    cube = env.model.body("cube").id
    start = env.data[0].xpos[cube].copy()
    pos, quat = env.ee_pose(0)
    up, down, lifted = (start + np.array([0, 0, dz]) for dz in (0.10, 0.015, 0.15))
    plan = [(up, 0.0, 30), (down, 0.0, 30), (down, 1.0, 15), (lifted, 1.0, 40)]
    for target, grip, ticks in plan:
        for k in range(ticks):
            p = pos + (target - pos) * min(1.0, (k + 1) / (ticks * 0.7))
            env.step(p[None], quat[None], np.array([grip]), np.array([True]))
        pos = target
    assert env.success(0)
    env.close()
