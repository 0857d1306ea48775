"""`cobalt policy serve CHECKPOINT`: a trained robomimic policy drives a slot through the gateway.

The policy is an operator like any other: it joins a task over the client protocol, reads each
`state` message and answers with one pose-mode command, so the gateway's metrics, the worker's
recording (device `policy`) and quality metrics apply to its episodes as to a person's.

`PolicyExpert` is the pure core (no socket, no clock): it turns a `state` message's observation into
the policy's observation dict and the policy's action back into a command. The action is the
recorded action (`worker.actions`): a delta of the TCP target, so the core keeps the target and
sends it as the clutched device pose; its first command is the robot's own pose (the anchor), and
from then on the commanded pose is the TCP target, as in the gymnasium env. Over the wire a client
sees the gripper's opening, not each finger: `robot0_gripper_qpos` is taken as both fingers at half
the opening (the recorded fingers differ by ~1 mm when they hold a cube).
"""

from __future__ import annotations

import argparse
import asyncio
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from worker import actions, scene
from worker.experts.base import Command, Observation
from worker.tasks import TaskSpec, get_task

PolicyFn = Callable[[dict[str, np.ndarray]], np.ndarray]


def observation_dict(obs: Observation, task: TaskSpec) -> dict[str, np.ndarray]:
    """The dataset's observation keys, from what a client receives. The client side is wxyz (the
    protocol); the dataset's robosuite-named keys are xyzw (docs/data.md), so quaternions are reordered."""
    xyzw = [1, 2, 3, 0]
    objects = [np.concatenate([p, np.asarray(q)[xyzw]]) for p, q in (obs.objects[n] for n in task.objects)]
    finger = obs.gripper * scene.FINGER_OPEN
    return {
        "robot0_eef_pos": np.asarray(obs.ee_pos, dtype=float),
        "robot0_eef_quat": np.asarray(obs.ee_quat, dtype=float)[xyzw],
        "robot0_gripper_qpos": np.array([finger, finger]),
        "object": np.concatenate(objects) if objects else np.zeros(0),
    }


@dataclass
class PolicyExpert:
    """One episode of a policy as an `Expert` for `GatewayClient.episode`.

    Done after `horizon` commands, or once the task has succeeded for `hold_success` states.
    """

    policy: PolicyFn
    task: TaskSpec
    horizon: int = 400
    hold_success: int = 5
    target: tuple[np.ndarray, np.ndarray] | None = None
    steps: int = 0
    _succeeded: int = field(default=0, repr=False)

    def act(self, obs: Observation) -> Command:
        self._succeeded = self._succeeded + 1 if obs.success else 0
        done = self.steps + 1 >= self.horizon or self._succeeded >= self.hold_success
        if self.target is None:  # anchor the clutch at the robot's pose
            self.target = (np.asarray(obs.ee_pos, dtype=float), np.asarray(obs.ee_quat, dtype=float))
            self.steps += 1
            return Command(self.target[0], self.target[1], gripper_closed=False, done=done)
        action = np.clip(np.asarray(self.policy(observation_dict(obs, self.task)), dtype=float), -1.0, 1.0)
        max_step = self.task.max_lin_speed * self.task.dt
        max_turn = self.task.max_ang_speed * self.task.dt
        pos, quat, grip = actions.decode(self.target[0], self.target[1], action, max_step, max_turn)
        pos = np.clip(pos, self.task.workspace_min, self.task.workspace_max)
        self.target = (pos, quat)
        self.steps += 1
        return Command(pos, quat, gripper_closed=grip > 0.5, done=done)


def load_policy(checkpoint: str) -> tuple[Any, PolicyFn]:
    """robomimic's RolloutPolicy from a checkpoint (CPU), and a call that maps obs -> action."""
    import robomimic.utils.file_utils as FileUtils
    import robomimic.utils.torch_utils as TorchUtils

    policy, _ = FileUtils.policy_from_checkpoint(
        ckpt_path=checkpoint, device=TorchUtils.get_torch_device(False)
    )
    return policy, lambda ob: policy(ob=ob)


async def serve(
    checkpoint: str, task: str, url: str, episodes: int, horizon: int, token: str | None, region: str
) -> list[Any]:
    from worker.experts.ws import GatewayClient

    spec = get_task(task)
    policy, act = load_policy(checkpoint)
    client = await GatewayClient.open(url, task, region=region, token=token, device="policy")
    results = []
    try:
        for i in range(episodes):
            policy.start_episode()  # fresh RNN state
            r = await client.episode(PolicyExpert(act, spec, horizon), max_steps=horizon + 10)
            results.append(r)
            print(
                f"episode {i + 1}/{episodes}: success={r.success} steps={r.steps} demo={r.demo or '-'}",
                flush=True,
            )
    finally:
        await client.close()
    ok = sum(r.success for r in results)
    print(f"{ok}/{len(results)} episodes succeeded")
    return results


def add_parser(sub: argparse._SubParsersAction) -> None:
    pol = sub.add_parser("policy", help="let a trained policy drive a slot through the gateway")
    cmds = pol.add_subparsers(dest="action", required=True)
    sv = cmds.add_parser(
        "serve", help="join a task like an operator and run episodes with a robomimic policy"
    )
    sv.add_argument("checkpoint", help="robomimic checkpoint (.pth), e.g. from train.py")
    sv.add_argument("--task", default="lift")
    sv.add_argument("--region", default="local")
    sv.add_argument("--url", default="ws://127.0.0.1:8765/ws", help="the gateway's WebSocket URL")
    sv.add_argument("--token", help="access token (not needed in open mode)")
    sv.add_argument("--episodes", type=int, default=10)
    sv.add_argument("--horizon", type=int, default=400, help="commands per episode at most")


def run(args: argparse.Namespace) -> int:
    try:
        import robomimic  # noqa: F401
    except ImportError:
        print("cobalt policy: needs the robomimic extra: pip install 'cobalt-teleop[robomimic]'")
        return 2
    asyncio.run(
        serve(args.checkpoint, args.task, args.url, args.episodes, args.horizon, args.token, args.region)
    )
    return 0
