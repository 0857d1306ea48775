"""Scripted experts, in process: the worker's engine, controller and action encoding, no servers."""

from __future__ import annotations

import numpy as np
import pytest

from worker.experts.base import DOWN, ExpertParams, Observation, Phase, ScriptedExpert
from worker.experts.driver import InProcessDriver
from worker.experts.lift import LiftExpert
from worker.replay import Replayer
from worker.tasks import get_task

SEEDS = range(20)


@pytest.fixture(scope="module")
def lift_driver():
    with InProcessDriver(get_task("lift")) as driver:
        yield driver


def test_lift_expert_succeeds_on_20_seeded_resets(lift_driver: InProcessDriver) -> None:
    results = [lift_driver.run(LiftExpert(seed=s), seed=s) for s in SEEDS]
    assert sum(r.success for r in results) >= 18, [r.success for r in results]
    # every sub-goal fired, in order: grasped before lifted
    for r in results:
        if r.success:
            first = r.first_step_of_stage()
            assert len(first) == 2 and first[0] <= first[1]


def test_the_same_seed_gives_the_same_demo(lift_driver: InProcessDriver) -> None:
    a = lift_driver.run(LiftExpert(seed=3), seed=3)
    b = lift_driver.run(LiftExpert(seed=3), seed=3)
    np.testing.assert_array_equal(np.array(a.actions), np.array(b.actions))
    c = lift_driver.run(LiftExpert(seed=4), seed=3)  # another expert seed: other noise
    assert not np.array_equal(np.array(a.actions[: c.steps]), np.array(c.actions[: a.steps]))


def test_an_expert_demo_replays_exactly(lift_driver: InProcessDriver) -> None:
    r = lift_driver.run(LiftExpert(seed=5), seed=5)
    replayer = Replayer("lift")
    try:
        assert replayer.divergence(np.array(r.states), np.array(r.actions)) == 0.0
    finally:
        replayer.close()


def test_lift_is_not_a_success_at_reset_nor_after_a_wrong_sequence(lift_driver: InProcessDriver) -> None:
    """Close the gripper in the air, then lift: nothing is held, nothing is lifted."""

    class Wrong(LiftExpert):
        def phases(self):
            ps = super().phases()
            return [ps[2], ps[3]]  # grasp where it is (above the cube), then lift

    for seed in range(3):
        lift_driver.reset(seed)
        assert not lift_driver.env.success(0) and lift_driver.env.stage(0) == 0
        r = lift_driver.run(Wrong(seed=seed), seed=seed, max_steps=150)
        assert not r.success and not any(r.successes) and max(r.stages) == 0


def test_observation_from_a_state_message_reads_obs_and_stage() -> None:
    msg = {
        "ee": {"p": [0.1, 0.2, 0.9], "q": [0, 1, 0, 0]},
        "gripper": 0.5,
        "stage": 1,
        "success": False,
        "step": 7,
        "obs": {"object": [0.0, 0.0, 0.825, 1.0, 0.0, 0.0, 0.0]},
    }
    obs = Observation.from_state(msg, ["cube"])
    assert obs.stage == 1 and obs.step == 7 and obs.pos("cube")[2] == pytest.approx(0.825)
    with pytest.raises(ValueError, match="expected 7 x 2"):
        Observation.from_state(msg, ["cube", "other"])


def test_hesitation_makes_the_expert_slower_but_not_wrong(lift_driver: InProcessDriver) -> None:
    calm = lift_driver.run(LiftExpert(ExpertParams(seed=1, hesitation=0.0)), seed=1)
    hesitant = lift_driver.run(LiftExpert(ExpertParams(seed=1, hesitation=0.2)), seed=1)
    assert calm.success and hesitant.success and hesitant.steps > calm.steps


def test_a_command_applies_delay_ticks_late_and_the_expert_still_succeeds(
    lift_driver: InProcessDriver,
) -> None:
    """The wire's latency in process: with `delay` the first ticks hold the start pose (no command
    has arrived), and the closed-loop expert still lifts the cube."""
    late = np.array(lift_driver.run(LiftExpert(seed=0), seed=0, max_steps=5, delay=3).actions)
    now = np.array(lift_driver.run(LiftExpert(seed=0), seed=0, max_steps=5, delay=0).actions)
    assert np.abs(late[:4, :6]).max() < 1e-9  # nothing arrived yet: the target held
    assert np.abs(now[1, :6]).max() > 0.1  # (the first command anchors at the robot's pose)
    assert np.abs(late[4, :6]).max() > 0.1  # ... and three ticks later with the delay
    for seed in range(5):
        r = lift_driver.run(LiftExpert(seed=seed), seed=seed, delay=3)
        assert r.success, (seed, r.steps)


class _GraspOnly(ScriptedExpert):
    """Close the gripper where the hand is, then lift: the phases of a grasp, no simulator."""

    def phases(self):  # type: ignore[no-untyped-def]
        here = lambda o: (o.ee_pos, o.ee_quat)  # noqa: E731
        return [
            Phase("reach", here, closed=False, tol=1.0),
            Phase("grasp", here, closed=True, tol=1.0, settle=2),
            Phase("lift", lambda o: (o.ee_pos + np.array([0.0, 0.0, 0.1]), o.ee_quat), closed=True, tol=0.01),
        ]


def _obs(gripper: float, z: float = 0.9) -> Observation:
    return Observation(np.array([0.0, 0.0, z]), DOWN.copy(), gripper, {})


def test_a_grasp_waits_until_the_fingers_observably_closed() -> None:
    """The close command may reach the worker ticks late: the expert lifts only after the observed
    opening moved and came to rest (plus `settle`), however many ticks that takes."""
    e = _GraspOnly(ExpertParams(hesitation=0.0, jitter=0.0))
    e.act(_obs(1.0))
    assert e.phase == "grasp"
    for _ in range(30):  # the command has not arrived: the fingers are still open
        assert e.act(_obs(1.0)).gripper_closed and e.phase == "grasp"
    for g in (0.8, 0.5, 0.3):  # closing
        e.act(_obs(g))
        assert e.phase == "grasp"
    phases = []
    for _ in range(4):  # at rest on the part
        e.act(_obs(0.3))
        phases.append(e.phase)
    assert phases == ["grasp", "grasp", "lift", "lift"]


def test_the_residual_is_corrected_only_while_the_arm_is_at_rest() -> None:
    """A late observation of a moving arm is no residual: correcting it would wind up and overshoot."""
    e = _GraspOnly(ExpertParams(hesitation=0.0, jitter=0.0))
    e._i = 2  # the lift phase: the goal is 10 cm above where the arm was seen first
    first = e.act(_obs(0.3, z=0.90)).pos
    goal = 1.0
    moving = [e.act(_obs(0.3, z=0.90 + 0.009 * k)).pos[2] for k in range(1, 10)]
    assert max(moving) == pytest.approx(goal)  # the command stops at the goal while the arm moves
    assert first[2] < goal
    still = [e.act(_obs(0.3, z=0.99)).pos[2] for _ in range(5)]  # the arm rests 1 cm short
    assert still[-1] > goal and still == sorted(still)  # now the expert nudges the command past it
