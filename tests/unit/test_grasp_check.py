"""`grasped` skips the pairs whose bounding spheres are apart; its answer is the all-pairs answer.

Checked along scripted-expert episodes of every task that uses `grasped` (so the states include
approaches, grasps, lifts and releases), and on a cube placed between the fingers by hand.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from worker.experts.driver import InProcessDriver
from worker.tasks import get_task
from worker.tasks.common import finger_geoms, geom_gap, grasped

OBJECTS = {  # task -> the geoms its predicates pass to grasped
    "lift": ("cube_geom",),
    "cleanup": ("banana_geom",),
}


def all_pairs(model: mujoco.MjModel, data: mujoco.MjData, names: tuple[str, ...], gap: float = 0.003) -> bool:
    """The definition: every finger has some geom within `gap` of some object geom."""
    gids = [model.geom(g).id for g in names]
    return all(
        min(geom_gap(model, data, f, g) for f in fing for g in gids) < gap for fing in finger_geoms(model)
    )


@pytest.mark.parametrize("task_name", sorted(OBJECTS))
def test_grasped_equals_the_all_pairs_check_along_expert_episodes(task_name: str) -> None:
    task = get_task(task_name)
    names = OBJECTS[task_name]
    seen = set()
    with InProcessDriver(task) as driver:
        env = driver.env

        def check(_tick: int, _obs: object) -> None:
            m, d = env.model, env.data[0]
            expected = all_pairs(m, d, names)
            assert grasped(m, d, names) == expected
            seen.add(expected)

        driver.run(task.expert(seed=0), seed=0, max_steps=400, on_step=check)
    assert seen == {True, False}  # the episode had both: the check was exercised on grasps


def test_grasped_on_hand_placed_fingers() -> None:
    task = get_task("lift")
    m = task.build_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_forward(m, d)
    assert not grasped(m, d, "cube_geom") and not all_pairs(m, d, ("cube_geom",))
    rng = np.random.default_rng(0)
    for _ in range(50):  # random arm and finger poses near the cube: both answers agree
        d.qpos[:9] = m.key_qpos[m.key("home").id][:9] + rng.normal(0, 0.3, 9)
        mujoco.mj_forward(m, d)
        assert grasped(m, d, "cube_geom") == all_pairs(m, d, ("cube_geom",))
