"""`grasped` skips the pairs whose bounding spheres are apart; its answer is the all-pairs answer.

Checked along scripted-expert episodes of every task that uses `grasped` (so the states include
approaches, grasps, lifts and releases), and on a cube placed between the fingers by hand.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from worker import scene
from worker.experts.driver import InProcessDriver
from worker.tasks import get_task
from worker.tasks.common import grasped, grasped_all_pairs
from worker.tasks.pour import MUG_GEOMS
from worker.tasks.two_arm_lift import HANDLES

OBJECTS = {  # task -> the geoms its predicates pass to grasped, per arm (its name prefix)
    "lift": {"": ("cube_geom",)},
    "cleanup": {"": ("banana_geom",)},
    "pour": {"": MUG_GEOMS},  # an object of ten geoms
    "two_arm_lift": {scene.arm_prefix(arm): HANDLES[arm] for arm in (0, 1)},  # each arm its handle
}


@pytest.mark.parametrize("task_name", sorted(OBJECTS))
def test_grasped_equals_the_all_pairs_check_along_expert_episodes(task_name: str) -> None:
    task = get_task(task_name)
    seen: dict[str, set[bool]] = {prefix: set() for prefix in OBJECTS[task_name]}
    with InProcessDriver(task) as driver:
        env = driver.env

        def check(_tick: int, _obs: object) -> None:
            m, d = env.model, env.data[0]
            for prefix, names in OBJECTS[task_name].items():
                expected = grasped_all_pairs(m, d, names, prefix=prefix)
                assert grasped(m, d, names, prefix=prefix) == expected
                seen[prefix].add(expected)

        driver.run(task.expert(seed=0), seed=0, max_steps=400, on_step=check)
    # every arm's episode had both: the check was exercised on grasps
    assert all(answers == {True, False} for answers in seen.values()), seen


def test_grasped_on_hand_placed_fingers() -> None:
    task = get_task("lift")
    m = task.build_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_forward(m, d)
    assert not grasped(m, d, "cube_geom") and not grasped_all_pairs(m, d, ("cube_geom",))
    rng = np.random.default_rng(0)
    for _ in range(50):  # random arm and finger poses near the cube: both answers agree
        d.qpos[:9] = m.key_qpos[m.key("home").id][:9] + rng.normal(0, 0.3, 9)
        mujoco.mj_forward(m, d)
        assert grasped(m, d, "cube_geom") == grasped_all_pairs(m, d, ("cube_geom",))
