"""Which arms of a session one connection drives, and each arm's latest command: pure bookkeeping.

A session of a multi-arm task may be driven by several devices (docs/protocol.md, "Pairing"): the
first device (the one that joined) drives every arm no paired device drives; a paired device drives
exactly the arm its pairing code named. `ArmRouter` answers, for one connection, which arm a `cmd`
or `gripper` goes to (`unknown_arm`, `not_your_arm` otherwise) and keeps that arm's latest command,
so a gripper change on one arm never moves or releases another. Single-arm tasks have one arm,
`main`, whose command key is today's (`PoolKeys.cmd(session)`), so their behaviour is unchanged.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from protocol.messages import ErrorCode, ProtocolError, SessionCommand

DEFAULT_ARMS = ("main",)


def arms_of(task_info: Mapping[str, object]) -> tuple[str, ...]:
    """The arm names of a task (`task_info.arms`, robot order); tasks that predate arms have one."""
    arms = task_info.get("arms")
    if isinstance(arms, list | tuple) and arms and all(isinstance(a, str) for a in arms):
        return tuple(arms)
    return DEFAULT_ARMS


def arm_key(arms: tuple[str, ...], arm: str) -> str:
    """The command key's arm part (`PoolKeys.cmd(session, arm)`): "" for the task's first arm, so a
    single-arm task's key stays what it was before arms."""
    return "" if arm == arms[0] else arm


def paired_arms(members: Mapping[str, str]) -> frozenset[str]:
    """The arms paired devices drive, from a session's members hash (`arm:<arm>` fields)."""
    return frozenset(k[4:] for k in members if k.startswith("arm:") and k[4:])


class ArmRouter:
    """One connection's view: the task's arms, which of them it drives, each arm's latest command."""

    def __init__(self, arms: Iterable[str] = DEFAULT_ARMS, bound: str | None = None) -> None:
        """`bound`: the arm of a paired device (it drives only that one); None: the first device."""
        self.arms = tuple(arms)
        self.bound = bound
        self.paired: frozenset[str] = frozenset()  # arms other (paired) devices drive
        self.last: dict[str, SessionCommand] = {}
        self.gripper: dict[str, bool] = {}

    @property
    def mine(self) -> list[str]:
        """The arms this connection drives now, in robot order."""
        if self.bound is not None:
            return [self.bound]
        return [a for a in self.arms if a not in self.paired]

    @property
    def default(self) -> str:
        """Where a `cmd`/`gripper` without `arm` goes: the bound arm, else the task's first arm."""
        return self.bound if self.bound is not None else self.arms[0]

    def key_of(self, arm: str) -> str:
        """The command key's arm part (`arm_key`)."""
        return arm_key(self.arms, arm)

    def keys_of(self, arms: Iterable[str]) -> tuple[str, ...]:
        """The command keys' arm parts of these arms (what `ClearCommands` takes)."""
        return tuple(self.key_of(a) for a in arms)

    def route(self, arm: str | None) -> str:
        """The arm a message names (or the default), if this connection drives it; else a typed error."""
        if arm is None and self.bound is None and not self.paired:  # a lone device's every command
            return self.arms[0]
        target = self.default if arm is None else arm
        if target not in self.arms:
            known = ", ".join(self.arms)
            raise ProtocolError(ErrorCode.UNKNOWN_ARM, f"no arm {target!r} in this task; arms: {known}")
        if target not in self.mine:
            raise ProtocolError(
                ErrorCode.NOT_YOUR_ARM, f"arm {target!r} is driven by another device of this session"
            )
        return target

    def set_paired(self, arms: frozenset[str]) -> bool:
        """The arms paired devices drive now; True when that changed what this connection drives."""
        arms = frozenset(a for a in arms if a in self.arms)
        before = self.mine
        self.paired = arms
        return before != self.mine
