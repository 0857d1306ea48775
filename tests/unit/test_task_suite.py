"""Every built-in task, in process: its expert succeeds on 20 seeded resets, every sub-goal fires in
order, its demos replay exactly, and it is no success at reset nor after a wrong action sequence.

The same engine, controller and action encoding as the worker (`worker.experts.driver`); one run
per task through the real gateway and worker is in tests/integration/test_experts_gateway.py.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from worker.experts.assembly import CapFirstAssemblyExpert
from worker.experts.base import Expert
from worker.experts.coffee import NoLidCoffeeExpert
from worker.experts.drawers import DropBesideCleanupExpert, LeaveOpenMugCleanupExpert
from worker.experts.driver import InProcessDriver, Rollout, expert_rollouts
from worker.experts.kitchen import NoBreadKitchenExpert
from worker.experts.pour import NoTiltPourExpert
from worker.experts.stack import WrongOrderStackExpert
from worker.experts.two_arm import DropInTheMiddleTransportExpert, RightOnlyLiftExpert
from worker.replay import Replayer
from worker.tasks import TaskSpec, get_task

SEEDS = range(20)
SUITE = [
    "stack",
    "cleanup",
    "mug_cleanup",
    "coffee",
    "pour",
    "assembly",
    "kitchen",
    "two_arm_lift",
    "two_arm_transport",
]  # lift: tests/unit/test_experts.py
# A plausible but wrong sequence per task: it must not count as success.
WRONG: dict[str, Callable[[int], Expert]] = {
    "stack": lambda s: WrongOrderStackExpert(seed=s),
    "cleanup": lambda s: DropBesideCleanupExpert(seed=s),
    "mug_cleanup": lambda s: LeaveOpenMugCleanupExpert(seed=s),
    "coffee": lambda s: NoLidCoffeeExpert(seed=s),
    "pour": lambda s: NoTiltPourExpert(seed=s),
    "assembly": lambda s: CapFirstAssemblyExpert(seed=s),
    "kitchen": lambda s: NoBreadKitchenExpert(seed=s),
    "two_arm_lift": lambda s: RightOnlyLiftExpert(seed=s),
    "two_arm_transport": lambda s: DropInTheMiddleTransportExpert(seed=s),
}

# slow: 20 expert episodes per task (kitchen ~600 ticks each): 20-90 s per task on a shared 2-core
# machine, so the module-scoped rollouts get a generous timeout.
pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


@pytest.fixture(scope="module", params=SUITE)
def task(request: pytest.FixtureRequest) -> TaskSpec:
    return get_task(request.param)


@pytest.fixture(scope="module")
def driver(task: TaskSpec) -> Iterator[InProcessDriver]:
    with InProcessDriver(task) as d:
        yield d


@pytest.fixture(scope="module")
def pool() -> Iterator[ProcessPoolExecutor]:
    """Two processes (spawned: no fork of a process with threads) share each task's seeds: the
    rollouts are most of this module's time, and one process uses one core of two."""
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as executor:
        yield executor


@pytest.fixture(scope="module")
def rollouts(task: TaskSpec, pool: ProcessPoolExecutor) -> list[Rollout]:
    shares = [list(SEEDS)[k::2] for k in range(2)]
    done = pool.map(expert_rollouts, [task.name] * 2, shares, [1200] * 2)
    return sorted((r for share in done for r in share), key=lambda r: r.seed)


def test_the_expert_succeeds_on_at_least_90_percent_of_20_seeded_resets(rollouts: list[Rollout]) -> None:
    assert sum(r.success for r in rollouts) >= 18, [(r.seed, r.success, r.steps) for r in rollouts]


def test_every_sub_goal_fires_in_order(task: TaskSpec, rollouts: list[Rollout]) -> None:
    for r in rollouts:
        assert r.stages[0] <= 1 and r.stages == sorted(r.stages)  # latched: never goes back
        if r.success:
            first = r.first_step_of_stage()
            assert len(first) == len(task.subgoals) and first == sorted(first)


def test_the_success_is_false_at_reset(task: TaskSpec, driver: InProcessDriver) -> None:
    for seed in SEEDS:
        driver.reset(seed)
        assert not driver.env.success(0) and driver.env.stage(0) == 0


def test_a_wrong_action_sequence_is_no_success(task: TaskSpec, driver: InProcessDriver) -> None:
    for seed in range(3):
        r = driver.run(WRONG[task.name](seed), seed=seed, max_steps=900)
        assert not any(r.successes), (seed, r.steps)
        assert max(r.stages) < len(task.subgoals)


def test_a_recorded_demo_replays_exactly(task: TaskSpec, rollouts: list[Rollout]) -> None:
    r = next(r for r in rollouts if r.success)
    replayer = Replayer(task.name)
    try:
        assert replayer.divergence(np.array(r.states), np.array(r.actions)) == 0.0
        # and the replay reaches the same stages (they are a function of the states)
        replayer._set_state(None, None, r.states[0])
        stages = []
        for k in range(r.steps):
            replayer._step(None, None, r.actions[k])
            stages.append(replayer.env.stage(0))
        assert stages == r.stages
    finally:
        replayer.close()


def test_seeded_resets_differ_and_repeat(task: TaskSpec, driver: InProcessDriver) -> None:
    driver.reset(1)
    a = driver.env.object_poses([0])[0].copy()
    driver.reset(2)
    b = driver.env.object_poses([0])[0].copy()
    driver.reset(1)
    np.testing.assert_array_equal(a, driver.env.object_poses([0])[0])
    assert not np.array_equal(a, b)
