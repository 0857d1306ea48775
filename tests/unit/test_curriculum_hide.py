"""Disappearing rotation targets (eval_rotation): the current circle's marker hides a while after it
became current, its invisible scoring twin stays, and a recording replays exactly (the clock is in
the recorded state)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from worker.experts.driver import InProcessDriver
from worker.replay import Replayer
from worker.tasks import get_task
from worker.tasks.curriculum import PARKED, clock_update, marker_shown, shown_name, target_name
from worker.tasks.eval_rotation import HIDE_AFTER_S


def test_the_clock_starts_with_each_new_stage_and_keeps_the_states_own_record() -> None:
    assert clock_update(0, 0.0, 0, 0.05) == (1, 0.05)  # the first tick after a reset: stage 0 begins
    assert clock_update(1, 0.05, 0, 2.0) == (1, 0.05)  # the same stage: the clock runs on
    assert clock_update(1, 0.05, 1, 2.5) == (2, 2.5)  # target 1 latched: stage 1 begins now
    assert clock_update(2, 2.5, 3, 3.0) == (4, 3.0)  # two latched on one tick: the later one counts
    assert clock_update(4, 3.0, 0, 9.0) == (4, 3.0)  # a restored state without its stage: kept


@pytest.mark.parametrize(
    ("i", "stage", "elapsed", "shown"),
    [
        (0, 0, 0.0, True), (0, 0, 2.99, True), (0, 0, 3.0, False),  # current: until its time is up
        (1, 0, 99.0, True), (4, 0, 99.0, True),  # still to come: always shown
        (0, 1, 0.0, False), (2, 5, 0.0, False),  # reached (or hidden before): stays hidden
    ],
)  # fmt: skip
def test_which_markers_are_shown(i: int, stage: int, elapsed: float, shown: bool) -> None:
    assert marker_shown(i, stage, elapsed, 3.0) is shown


class Dawdler:
    """The expert, after staring at the first target for `wait` ticks (holding its first command):
    long enough for that circle to vanish before it is aimed at."""

    def __init__(self, inner: object, wait: int) -> None:
        self.inner, self.wait, self.first = inner, wait, None

    def act(self, obs: object) -> object:
        if self.first is None:
            self.first = self.inner.act(obs)  # type: ignore[attr-defined]
        self.wait -= 1
        return self.first if self.wait > 0 else self.inner.act(obs)  # type: ignore[attr-defined]


def _rollout(wait: int = 100):
    task = get_task("eval_rotation")
    seen: list[tuple[int, np.ndarray, np.ndarray]] = []
    with InProcessDriver(task) as d:
        model = d.env.model

        def look(_i: int, _o: object) -> None:
            data = d.env.data[0]
            twins = np.array([data.xpos[model.body(target_name(k)).id] for k in range(5)])
            shown = np.array([data.xpos[model.body(shown_name(k)).id] for k in range(5)])
            seen.append((d.env.stage(0), twins, shown))

        out = d.run(Dawdler(task.expert(seed=2), wait), 2, max_steps=1200, on_step=look)
    return task, out, seen


def test_the_current_marker_hides_after_its_time_and_the_twin_still_scores() -> None:
    task, out, seen = _rollout()  # 5 s before the first move: the first circle vanishes
    assert task.info()["curriculum"]["hide_after_s"] == HIDE_AFTER_S
    twins0 = seen[0][1]
    began: dict[int, int] = {}
    hidden_while_current = 0
    for i, (stage, twins, shown) in enumerate(seen):
        np.testing.assert_array_equal(twins, twins0)  # the scoring twins never move
        began.setdefault(stage, i)
        elapsed = (i - began[stage]) * task.dt
        for k in range(5):
            parked = shown[k][2] < PARKED[2] + 0.01
            if k > stage or (k == stage and elapsed < HIDE_AFTER_S - 1e-9):
                np.testing.assert_allclose(shown[k], twins[k], atol=1e-12)  # shown: on its twin
            elif k < stage or elapsed >= HIDE_AFTER_S + task.dt:
                assert parked, (i, k, stage, elapsed)
        if stage < 5 and elapsed >= HIDE_AFTER_S + task.dt:
            hidden_while_current += 1
    assert hidden_while_current > 20  # the slow participant really aimed at a vanished circle
    assert out.success and out.stages[-1] == 5  # every target still counts: by its twin
    # no camera shows a twin: its geoms are transparent and in a group no scene renders
    model = task.build_model()
    twin_geoms = [g for g in range(model.ngeom) if model.body(model.geom_bodyid[g]).name == target_name(0)]
    assert twin_geoms and all(model.geom_group[g] == 3 and model.geom_rgba[g][3] == 0 for g in twin_geoms)


def test_a_recording_with_hidden_targets_replays_exactly_and_restores_its_stage() -> None:
    _task, out, seen = _rollout()
    replayer = Replayer("eval_rotation")
    try:
        assert replayer.divergence(np.array(out.states), np.array(out.actions)) == 0.0
        # a state restored on its own (no stage given) tells its stage by the clock it carries
        late = max(i for i, (stage, _t, _s) in enumerate(seen) if stage == seen[-1][0])
        replayer.env.set_state(0, np.array(out.states[late]))
        assert replayer.env.stage(0) == out.stages[late]
        data = replayer.env.data[0]
        model = replayer.env.model
        shown_z = [data.xpos[model.body(shown_name(k)).id][2] for k in range(5)]
        np.testing.assert_allclose(shown_z, [s[2] for s in seen[late][2]])
    finally:
        replayer.close()


def test_the_other_curriculum_tasks_keep_their_visible_targets() -> None:
    for name in ("eval_position", "calib_rotation", "eval_pose", "eval_trace"):
        model = get_task(name).build_model()
        with pytest.raises(KeyError):
            model.body(shown_name(0))
        assert get_task(name).on_stage is None
    assert mujoco.mjtGeom.mjGEOM_CYLINDER  # (the module is used above through the models)
