"""The task registry: built-in tasks through the `cobalt.tasks` entry points, the same API as before."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from worker import tasks
from worker.engine import VectorEnv
from worker.tasks import RenderSpec, TaskSpec, get_task, register, timestep_of, with_timestep


def test_lift_is_found_and_keeps_its_public_api() -> None:
    lift = get_task("lift")
    assert isinstance(lift, TaskSpec) and isinstance(lift.render, RenderSpec)
    assert lift.source == "worker.tasks.lift:TASK"
    assert timestep_of(with_timestep(lift, 0.005)) == pytest.approx(0.005)
    assert [t.name for t in tasks.all_tasks()].count("lift") == 1


def test_lift_is_declared_as_an_entry_point() -> None:
    from importlib.metadata import entry_points

    names = {ep.name: ep.value for ep in entry_points(group=tasks.ENTRY_POINT_GROUP)}
    if "lift" not in names:
        pytest.skip("the installed metadata predates the entry points: pip install -e . again")
    assert names["lift"] == "worker.tasks.lift:TASK"


def test_every_task_has_a_front_and_a_wrist_camera_in_its_model() -> None:
    for task in tasks.all_tasks():
        model = task.build_model()
        names = {model.camera(i).name for i in range(model.ncam)}
        assert {"front", "wrist"} <= set(task.cameras) <= names, task.name


def test_an_unknown_task_names_the_known_ones() -> None:
    with pytest.raises(KeyError, match=r"known tasks: .*lift"):
        get_task("no-such-task")


def test_a_task_registered_twice_is_refused() -> None:
    with pytest.raises(ValueError, match="already registered"):
        register(get_task("lift"))


def test_a_render_camera_outside_the_cameras_is_refused() -> None:
    bad = dataclasses.replace(
        get_task("lift"), name="bad-camera", render=RenderSpec(camera="top"), cameras=("front",)
    )
    with pytest.raises(ValueError, match="render camera 'top'"):
        register(bad)
    assert "bad-camera" not in tasks.TASKS


def test_a_broken_entry_point_does_not_hide_the_others(monkeypatch: pytest.MonkeyPatch) -> None:
    class Broken:
        name, value = "broken", "nowhere:TASK"

        def load(self) -> object:
            raise ImportError("No module named 'nowhere'")

    monkeypatch.setattr(tasks, "entry_points", lambda group: [Broken()])
    monkeypatch.setattr(tasks, "_broken", {})
    tasks.discover(force=True)
    assert get_task("lift").name == "lift"
    with pytest.raises(KeyError, match="installed but failed to load: nowhere:TASK"):
        get_task("broken")


def test_task_info_tells_clients_cameras_objects_and_subgoals() -> None:
    info = get_task("lift").info()
    assert info["cameras"] == ["front", "wrist"] and info["objects"] == ["cube"]
    assert info["subgoals"] == ["cube grasped", "cube lifted 4 cm"]
    assert info["physics_timestep"] == pytest.approx(0.002)
    assert "bench_timestep" in info["physics_timestep_reason"]  # Lift's choice cites its measurement


def test_every_task_says_why_its_timestep_is_its_default() -> None:
    for task in tasks.all_tasks():
        assert task.timestep_reason.strip(), task.name
        assert task.info()["physics_timestep_reason"] == task.timestep_reason


def test_stages_latch_in_order() -> None:
    flags = {"a": False, "b": False}
    task = dataclasses.replace(
        get_task("lift"),
        subgoals=(
            tasks.SubGoal("a", lambda m, d: flags["a"]),
            tasks.SubGoal("b", lambda m, d: flags["b"]),
        ),
    )
    m = task.build_model()
    d = mujoco.MjData(m)
    flags["b"] = True  # b before a does not count
    assert task.stage(m, d, 0) == 0
    flags["a"] = True
    assert task.stage(m, d, 0) == 2
    flags["a"] = flags["b"] = False  # undone later: stays reached
    assert task.stage(m, d, 2) == 2


def test_the_engine_reports_object_poses_and_the_stage() -> None:
    with VectorEnv(get_task("lift"), 2, threads=1) as env:
        env.reset(0, seed=1)
        poses = env.object_poses([0, 1])
        assert poses.shape == (2, 7)
        # object_poses is the protocol's wxyz; the recorded `object` obs is robosuite's xyzw
        np.testing.assert_allclose(poses[0][[0, 1, 2, 4, 5, 6, 3]], env.observation(0)["object"])
        assert env.observation(0)["subgoal_stage"] == 0 and env.stage(0) == 0
