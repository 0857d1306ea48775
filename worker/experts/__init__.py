"""Scripted experts: small pure controllers that solve a task through the client protocol.

An expert (`base.Expert`) sees what a client sees — the end-effector pose, the gripper opening and
the task's object poses (the `obs` field of each `state` message) — and returns the next command:
a TCP pose target, the gripper, and whether it is done. It holds no clock, socket or simulator, only
a seeded random generator for its noise and hesitation, so the same seed and observations give the
same commands. Drivers carry the commands out: `driver.run_in_process` (the engine and controller
the worker uses, no servers) and `ws.run_over_gateway` (the real client protocol).
"""

from worker.experts.base import Command, Expert, ExpertParams, Observation, ScriptedExpert

__all__ = ["Command", "Expert", "ExpertParams", "Observation", "ScriptedExpert"]
