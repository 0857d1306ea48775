"""What a grasping slot's physics costs per tick under other constraint-solver settings of the task.

The loadtest's synthetic operators now grasp (`--reach object`), and a slot that holds the object
costs ~45 % more physics per tick than one moving in the air (docs/benchmarks.md, tenth pass): the
contacts and the constraint solver. This asks whether the solver settings could give that back.

Method: the task's scripted expert runs `--seeds` episodes in the worker's own engine (approach,
grasp, lift: the states a real slot goes through); each tick's starting state and control are kept.
Then every setting steps the same recorded ticks from the same states (the tick's substeps, raw
`mj_step`), so all settings do the same work on identical inputs; settings are interleaved, each
timed `--rounds` times (process CPU, best round). Printed per setting: ms of CPU per tick, Newton
(or CG) iterations per substep, contacts per substep. The task's own settings (elliptic cone,
impratio 10, Newton, tolerance 1e-8, warm start off: exact replay from states) are the first row.
Nothing here is adopted by the benchmark itself; a change of settings changes the simulation.
Only settings of the solver belong here: a change of the contact geometry (a margin, a pad's size)
moves where the fingers come to rest, which states recorded under the old geometry cannot show
(replayed with the finger pads' 1 mm margin removed, the recorded grips lose a third of their
contacts, 21 % less CPU; closed loop, in the loadtest, the fingers close the extra millimetre and
the count and the cost are what they were).

    python -m benchmarks.bench_solver_options --task lift --seeds 3 --rounds 3
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import mujoco
import numpy as np

from worker.engine import VectorEnv
from worker.experts.driver import InProcessDriver
from worker.tasks import TaskSpec, get_task

Tick = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # qpos, qvel, act, warm start, ctrl


def _warmstart_on(m: mujoco.MjModel) -> None:
    m.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_WARMSTART)


def _set(**opt: object) -> Callable[[mujoco.MjModel], None]:
    def tweak(m: mujoco.MjModel) -> None:
        for key, value in opt.items():
            setattr(m.opt, key, value)

    return tweak


SETTINGS: dict[str, Callable[[mujoco.MjModel], None]] = {
    "the task's own": lambda m: None,
    "warm start on": _warmstart_on,
    "tolerance 1e-6": _set(tolerance=1e-6),
    "tolerance 1e-5": _set(tolerance=1e-5),
    "pyramidal cone": _set(cone=mujoco.mjtCone.mjCONE_PYRAMIDAL),
    "impratio 1": _set(impratio=1.0),
    "CG solver": _set(solver=mujoco.mjtSolver.mjSOL_CG),
}


def record_ticks(task: TaskSpec, seeds: int) -> tuple[list[Tick], int]:
    """Every tick of the expert's episodes: slot 0's state before it and the control it stepped with."""
    ticks: list[Tick] = []
    original = VectorEnv.step

    def step(self: VectorEnv, *args: object, **kw: object) -> object:
        d = self.data[0]
        before = (d.qpos.copy(), d.qvel.copy(), d.act.copy(), d.qacc_warmstart.copy())
        out = original(self, *args, **kw)  # type: ignore[arg-type]
        ticks.append((*before, d.ctrl.copy()))
        return out

    VectorEnv.step = step  # type: ignore[method-assign]
    successes = 0
    try:
        assert task.expert is not None, f"task {task.name!r} has no expert"
        with InProcessDriver(task) as driver:
            for seed in range(seeds):
                successes += driver.run(task.expert(seed=seed), seed=seed).success
    finally:
        VectorEnv.step = original  # type: ignore[method-assign]
    return ticks, successes


def step_all(
    m: mujoco.MjModel, d: mujoco.MjData, ticks: list[Tick], substeps: int, count: bool
) -> tuple[float, list[int], list[int]]:
    """Step every recorded tick from its own state: CPU seconds, and (if `count`) per substep the
    solver's iterations and the contacts."""
    iters: list[int] = []
    contacts: list[int] = []
    t0 = time.process_time()
    for qpos, qvel, act, warm, ctrl in ticks:
        d.qpos[:], d.qvel[:], d.act[:], d.qacc_warmstart[:], d.ctrl[:] = qpos, qvel, act, warm, ctrl
        for _ in range(substeps):
            mujoco.mj_step(m, d)
            if count:
                iters.append(int(d.solver_niter[0]))
                contacts.append(int(d.ncon))
    return time.process_time() - t0, iters, contacts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="lift")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    task = get_task(args.task)
    ticks, successes = record_ticks(task, args.seeds)
    print(f"bench_solver_options: {task.name}, {args.seeds} expert episodes ({successes} succeeded), "
          f"{len(ticks)} ticks of {task.substeps} substeps at {task.dt / task.substeps * 1000:g} ms")
    models = {}
    for name, tweak in SETTINGS.items():
        m = task.build_model()
        tweak(m)
        models[name] = (m, mujoco.MjData(m))
    cpu: dict[str, list[float]] = {name: [] for name in SETTINGS}
    counts: dict[str, tuple[list[int], list[int]]] = {}
    for m, d in models.values():  # a warm-up round, not timed: the first setting timed would pay for it
        step_all(m, d, ticks, task.substeps, count=False)
    for r in range(args.rounds):
        for name, (m, d) in models.items():  # interleaved: every setting once per round
            seconds, iters, contacts = step_all(m, d, ticks, task.substeps, count=r == 0)
            cpu[name].append(seconds)
            if r == 0:
                counts[name] = (iters, contacts)
    base = min(cpu["the task's own"])
    print("\n| setting | ms CPU per tick (best of rounds) | vs the task's own "
          "| solver iterations per substep | contacts per substep |")
    print("|---|---|---|---|---|")
    for name in SETTINGS:
        best = min(cpu[name])
        iters, contacts = counts[name]
        print(f"| {name} | {best / len(ticks) * 1e3:.3f} | {100 * (best / base - 1):+.0f} % | "
              f"{statistics.fmean(iters):.2f} | {statistics.fmean(contacts):.2f} |")


if __name__ == "__main__":
    main()
