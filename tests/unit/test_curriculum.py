"""Curriculum tasks: sim-only markers, the expert reaching every target, and the attempt's score."""

from __future__ import annotations

import itertools

import mujoco
import numpy as np
import pytest

from worker.experts.curriculum import pointing_quat
from worker.experts.driver import InProcessDriver
from worker.tasks import get_task
from worker.tasks.curriculum import (
    CALIBRATION_DWELL_S,
    CIRCLE_RADIUS,
    POS_TOL,
    SPAWN_HI,
    SPAWN_LO,
    Scoring,
    beam_miss,
    score_episode,
    target_name,
)

CURRICULUM = [
    "calib_position",
    "calib_rotation",
    "calib_pose",
    "eval_position",
    "eval_rotation",
    "eval_pose",
    "eval_trace",
]


def rollout(name: str, seed: int, **expert: float) -> tuple[object, dict[str, np.ndarray], np.ndarray]:
    """Run the task's expert in process, keeping the observations the recorder would store."""
    task = get_task(name)
    obs: list[dict[str, np.ndarray]] = []
    with InProcessDriver(task) as d:
        out = d.run(
            task.expert(seed=seed, **expert),
            seed,
            max_steps=1200,
            on_step=lambda i, o: obs.append({k: np.copy(v) for k, v in d.env.observations([0])[0].items()}),
        )
    arr = {k: np.array([o[k] for o in obs]) for k in obs[0]}
    return out, arr, np.arange(len(obs)) * task.dt


def test_the_curriculum_tasks_are_registered_and_say_what_they_are() -> None:
    for name in CURRICULUM:
        info = get_task(name).info()
        assert info["scored"] is True
        assert info["curriculum"]["stage"] == ("evaluation" if name.startswith("eval") else "calibration")
        assert (info["curriculum"]["time_limit_s"] is not None) == name.startswith("eval")
        assert info["objects"] == [target_name(i) for i in range(len(info["subgoals"]))]
    assert get_task("lift").info()["scored"] is False


@pytest.mark.parametrize("name", ["eval_position", "eval_rotation", "eval_pose", "eval_trace"])
def test_markers_collide_with_nothing_and_stay_where_the_reset_put_them(name: str) -> None:
    task = get_task(name)
    model = task.build_model()
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    task.reset(model, data, np.random.default_rng(3))
    mujoco.mj_forward(model, data)
    bodies = [model.body(n).id for n in task.objects]
    start = data.xpos[bodies].copy()
    sim_only = [
        g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies or model.geom(g).name == "beam"
    ]
    assert sim_only and all(model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0 for g in sim_only)
    assert np.all(start >= np.array(SPAWN_LO) - [0, 0, 0.1]) and np.all(start <= SPAWN_HI)
    for _ in range(500):  # 1 s of physics with the arm hanging there
        mujoco.mj_step(model, data)
    assert np.abs(data.xpos[bodies] - start).max() < 1e-4
    assert data.ncon == 0 or all(
        data.contact[i].geom1 not in sim_only and data.contact[i].geom2 not in sim_only
        for i in range(data.ncon)
    )


@pytest.mark.parametrize("name", CURRICULUM)
def test_the_expert_reaches_every_target_in_order_and_scores_well(name: str) -> None:
    task = get_task(name)
    out, obs, t = rollout(name, 0)
    assert out.success, out.first_step_of_stage()
    assert out.stages[-1] == len(task.subgoals) and out.stages == sorted(out.stages)
    m = task.score(obs, t)
    assert m["targets_reached"] == len(task.subgoals) and m["completion"] == 1.0
    assert 60.0 < m["score"] <= 100.0
    tol = CIRCLE_RADIUS if "rotation" in name or "trace" in name else POS_TOL
    assert 0.0 <= m["accuracy_mm"] < 1000 * tol


def test_a_slower_noisier_participant_scores_lower_on_the_evaluation() -> None:
    task = get_task("eval_position")
    _, fast_obs, fast_t = rollout("eval_position", 1)
    _, slow_obs, slow_t = rollout("eval_position", 1, skill=0.25)
    fast, slow = task.score(fast_obs, fast_t), task.score(slow_obs, slow_t)
    assert slow["time_s"] > fast["time_s"]
    assert slow["score"] < fast["score"]


# ---------------------------------------------------------------- scoring on hand-made attempts
def attempt(
    reach_ticks: list[int], n: int = 2, length: int = 100, dt: float = 0.1
) -> tuple[dict, np.ndarray]:
    """A TCP that jumps onto target k at reach_ticks[k] (the targets sit 0.2 m apart on x)."""
    targets = np.array([[0.2 * (k + 1), 0.0, 1.0] for k in range(n)])
    ee = np.tile([0.0, 0.0, 1.0], (length, 1))
    stage = np.zeros(length, dtype=int)
    for k, at in enumerate(reach_ticks):
        ee[at:] = targets[k] + np.array([0.005, 0, 0])  # 5 mm off
        stage[at + 1 :] = k + 1  # latched on the state after
    obj = np.tile(
        np.concatenate([np.c_[targets, np.tile([1.0, 0, 0, 0], (n, 1))]], axis=0).reshape(-1), (length, 1)
    )
    quat = np.tile([0.0, 1.0, 0.0, 0.0], (length, 1))
    obs = {"robot0_eef_pos": ee, "robot0_eef_quat": quat, "object": obj, "subgoal_stage": stage}
    return obs, np.arange(length) * dt + 1234.5  # absolute times: the score uses elapsed time


def test_score_counts_only_targets_reached_within_the_time_limit() -> None:
    obs, t = attempt([10, 60])  # at 1.1 s and 6.1 s
    m = score_episode("position", 2, Scoring(time_limit_s=5.0), obs, t)
    assert m["targets_reached"] == 1 and m["completion"] == 0.5
    assert m["accuracy_mm"] == pytest.approx(5.0)
    in_time = score_episode("position", 2, Scoring(time_limit_s=10.0), obs, t)
    assert in_time["targets_reached"] == 2 and in_time["time_s"] == pytest.approx(6.1)
    assert in_time["score"] > m["score"]


def test_faster_is_better_and_nothing_reached_scores_zero() -> None:
    fast = score_episode("position", 2, Scoring(10.0), *attempt([5, 20]))
    slow = score_episode("position", 2, Scoring(10.0), *attempt([30, 80]))
    assert fast["score"] > slow["score"] > 0
    none = score_episode("position", 2, Scoring(10.0), *attempt([]))
    assert none["score"] == 0.0 and none["targets_reached"] == 0


def test_beam_geometry() -> None:
    down = np.array([0.0, 1.0, 0.0, 0.0])  # TCP axis points to world -z
    assert beam_miss(np.array([0, 0, 1.0]), down, np.array([0.01, 0, 0.5])) == pytest.approx(0.01)
    assert beam_miss(np.array([0, 0, 1.0]), down, np.array([0, 0, 1.5])) == np.inf  # behind the TCP
    q = pointing_quat(np.zeros(3), np.array([0.3, -0.2, -0.4]))
    assert beam_miss(np.zeros(3), q, np.array([0.3, -0.2, -0.4])) < 1e-9


def test_trace_scores_the_beams_deviation_from_the_path() -> None:
    task = get_task("eval_trace")
    _, obs, t = rollout("eval_trace", 0)
    m = task.score(obs, t)
    assert 0.0 <= m["path_deviation_mm"] < 1000 * CIRCLE_RADIUS
    # The hand wobbling 3 cm to either side, step by step: no steady bias of the expert can cancel it.
    side = np.where(np.arange(len(obs["robot0_eef_pos"])) % 2 == 0, 1.0, -1.0)[:, None]
    wobbly = {**obs, "robot0_eef_pos": obs["robot0_eef_pos"] + side * np.array([0.03, 0.0, 0.0])}
    assert task.score(wobbly, t)["path_deviation_mm"] > m["path_deviation_mm"] + 10.0


def test_a_calibration_target_counts_only_once_held_for_the_dwell_time() -> None:
    """The check must hold for `dwell_ticks` consecutive ticks; a tick outside starts the count again."""
    import dataclasses

    from worker.tasks import SubGoal, stages_reached

    task = get_task("calib_position")
    assert task.dwell_ticks == round(CALIBRATION_DWELL_S * task.hz) == 10
    assert task.info()["curriculum"]["dwell_s"] == CALIBRATION_DWELL_S
    assert get_task("eval_position").dwell_ticks == 0  # evaluations are timed, not held

    # the "state" is the tick number; each sub-goal's check reads its scripted answer for that tick
    a_in = [1, 1, 0, 1, 1, 1, 1, 1, 1, 1]  # a: in, in, out (the count restarts), in x3: latched at tick 5
    b_in = [0, 0, 0, 0, 0, 0, 1, 0, 1, 1]  # b: counts from tick 6, out at 7, in 8, 9: not yet
    toy = dataclasses.replace(
        task,
        subgoals=(SubGoal("a", lambda m, t: bool(a_in[t])), SubGoal("b", lambda m, t: bool(b_in[t]))),
        dwell_ticks=3,
    )
    assert stages_reached(toy, None, range(10)) == [0, 0, 0, 0, 0, 1, 1, 1, 1, 1]
    b_in[7] = 1  # held through: latched at its third tick in a row
    assert stages_reached(toy, None, range(10)) == [0, 0, 0, 0, 0, 1, 1, 1, 2, 2]
    # no dwell: every satisfied sub-goal latches at once, in order (as before)
    assert stages_reached(dataclasses.replace(toy, dwell_ticks=0), None, range(3)) == [1, 1, 1]
    assert stages_reached(dataclasses.replace(toy, dwell_ticks=0), None, range(7, 9)) == [2, 2]


def test_the_expert_holds_each_calibration_target_until_it_counts() -> None:
    out, _, _ = rollout("calib_position", 0)
    first = [out.stages.index(k) for k in range(1, 6)]
    assert out.success and all(b - a >= 10 for a, b in itertools.pairwise([0, *first]))
