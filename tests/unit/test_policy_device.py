"""The policy device's core: a state's observation -> the policy's obs dict, its action -> a command."""

from __future__ import annotations

import numpy as np

from cobalt.policy import PolicyExpert, observation_dict
from worker import scene
from worker.engine import VectorEnv
from worker.experts.base import Observation, split_objects
from worker.tasks import get_task

LIFT = get_task("lift")


def obs_at(pos: list[float], success: bool = False, gripper: float = 1.0) -> Observation:
    cube = np.array([0.01, -0.02, 0.825, 1.0, 0.0, 0.0, 0.0])
    return Observation(
        np.array(pos), np.array([0.0, 1.0, 0.0, 0.0]), gripper, split_objects(cube, ["cube"]), success=success
    )


def test_observation_dict_has_the_datasets_keys_and_shapes() -> None:
    engine = VectorEnv(LIFT, 1, threads=1)
    engine.reset(0, seed=2)
    rec = engine.observation(0)
    pos, quat = engine.ee_pose(0)
    objects = split_objects(engine.object_poses([0])[0], LIFT.objects)
    ob = observation_dict(Observation(pos, quat, engine.gripper_opening(0), objects), LIFT)
    for k, v in ob.items():
        assert v.shape == rec[k].shape, k
        np.testing.assert_allclose(v, rec[k], atol=1e-9, err_msg=k)  # open fingers: exact
    engine.close()


def test_first_command_anchors_then_actions_move_the_target() -> None:
    seen: list[dict] = []
    actions = iter([np.array([1.0, 0, 0, 0, 0, 0, 1.0]), np.array([0, 0, -3.0, 0, 0, 0, -1.0])])

    def policy(ob: dict) -> np.ndarray:
        seen.append(ob)
        return next(actions)

    expert = PolicyExpert(policy, LIFT, horizon=10)
    start = [-0.05, 0.0, 1.0]
    first = expert.act(obs_at(start))
    assert not seen and np.allclose(first.pos, start) and not first.gripper_closed  # anchor, no policy call
    second = expert.act(obs_at(start))
    max_step = LIFT.max_lin_speed * LIFT.dt
    np.testing.assert_allclose(second.pos, [start[0] + max_step, 0.0, 1.0], atol=1e-12)
    assert second.gripper_closed and set(seen[0]) == {
        "robot0_eef_pos",
        "robot0_eef_quat",
        "robot0_gripper_qpos",
        "object",
    }
    third = expert.act(obs_at(start))  # -3 is clipped to the speed limit, the gripper opens
    np.testing.assert_allclose(third.pos[2], 1.0 - max_step, atol=1e-12)
    assert not third.gripper_closed
    np.testing.assert_allclose(seen[1]["robot0_gripper_qpos"], [scene.FINGER_OPEN] * 2)


def test_the_target_stays_in_the_workspace_and_episodes_end() -> None:
    expert = PolicyExpert(lambda ob: np.array([0, 0, -1.0, 0, 0, 0, -1]), LIFT, horizon=100, hold_success=3)
    expert.act(obs_at([0.0, 0.0, LIFT.workspace_min[2] + 0.01]))
    cmd = expert.act(obs_at([0.0, 0.0, LIFT.workspace_min[2] + 0.01]))
    assert cmd.pos[2] == LIFT.workspace_min[2] and not cmd.done
    dones = [expert.act(obs_at([0, 0, 0.9], success=True)).done for _ in range(3)]
    assert dones == [False, False, True]  # success held for 3 states
    short = PolicyExpert(lambda ob: np.zeros(7), LIFT, horizon=2)
    assert [short.act(obs_at([0, 0, 1.0])).done for _ in range(2)] == [False, True]
