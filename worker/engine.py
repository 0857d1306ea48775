"""The vectorized engine: one MjModel, N MjData (slots), stepped together once per control tick.

Each tick, every active slot turns its TCP target into joint position targets with one damped
least-squares IK iteration from the current joint angles (with a null-space pull towards the home
posture), sets the arm and finger position servos, and runs `substeps` physics steps. The IK is
batched: per slot only C calls gather the site Jacobian and pose into preallocated (N, ...) buffers
(the kinematics are current: every step ends with mj_kinematics/mj_comPos), then numpy solves all
slots at once, so the Python cost per slot is a few microseconds instead of two Python DLS loops.
Slots are then split into `threads` chunks on a thread pool: `mj_step` releases the GIL, so two
threads give ~1.5x on two cores. The IK reads only the physics state and works row by row, so the
next step is a function of (`get_state`, target) alone, whichever other slots share the batch:
recorded demonstrations replay exactly. `ik="per_slot"` keeps the reference per-slot solver
(`solve_ik`, `ik_iters` iterations) for tests and benchmarks.

Multi-arm tasks (`TaskSpec.arms`, A arms): every control input is per *arm row*, row = slot x A +
arm (targets (N x A, 3), ...), and the batch IK solves all rows at once, each arm on its own joints
towards its own TCP site; with one arm a row is a slot and nothing changes. Observations carry each
arm under robosuite's names (`robot0_*`, `robot1_*`).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Literal

import mujoco
import numpy as np

from dataset.model import StoredModel, store_model
from dataset.replay import get_sim_state, set_sim_state, state_spec
from protocol import quat as quatlib
from worker import scene
from worker.tasks import TaskSpec

STATE_SPEC = state_spec()  # the recorded state, defined once in dataset.replay
XYZW = np.array([1, 2, 3, 0])  # MuJoCo's wxyz -> robosuite's xyzw
IkMode = Literal["batch", "per_slot"]


def _as_index(idx: np.ndarray) -> slice | np.ndarray:
    """A slice where the indices are consecutive: slicing an MjData array is cheaper than fancy indexing."""
    idx = np.asarray(idx)
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + idx.size)
    return idx


Engine = Literal["mujoco", "warp"]


def make_engine(
    engine: str,
    task: TaskSpec,
    n_slots: int,
    threads: int = 2,
    device: str | None = None,
    model: mujoco.MjModel | None = None,
) -> VectorEnv:
    """The named engine (`worker.backends` picks it): this VectorEnv, or MuJoCo Warp's WarpEnv."""
    if engine == "mujoco":
        return VectorEnv(task, n_slots, threads=threads, model=model)
    if engine == "warp":
        if len(task.arms) > 1:
            raise ValueError(f"task {task.name!r} has {len(task.arms)} arms; the warp engine drives one")
        from worker.warp_engine import WarpEnv  # imports warp: only where it is asked for

        return WarpEnv(task, n_slots, device=device, model=model)
    raise ValueError(f"engine must be mujoco or warp, got {engine!r}")


class VectorEnv:
    """N independent copies of one task sharing one compiled model."""

    engine = "mujoco"  # recorded with each demo (env_kwargs.engine): replay uses the same engine

    def __init__(
        self,
        task: TaskSpec,
        n_slots: int,
        threads: int = 2,
        ik_iters: int = 2,
        ik_damping: float = 0.05,
        nullspace_gain: float = 0.05,
        ik: IkMode = "batch",
        model: mujoco.MjModel | None = None,
    ) -> None:
        """`model`: run this compiled model (e.g. the exact one a recording stored) instead of
        building the task's; the task still supplies reset, success and limits."""
        self.task = task
        if model is None:
            spec = task.build_spec()
            self.model = spec.compile()
            self._xml = spec.to_xml()
        else:
            self.model, self._xml = model, ""
        self.n_slots = n_slots
        self.data = [mujoco.MjData(self.model) for _ in range(n_slots)]
        self.threads = max(1, threads)
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self.ik_iters = ik_iters  # per-slot reference solver only; the batch solver does one
        self.ik = ik
        self._damp_eye = ik_damping**2 * np.eye(6)
        self.nullspace_gain = nullspace_gain

        m = self.model
        self.n_arms = A = len(task.arms)
        self.home_key = m.key("home").id
        # Per arm (index a in task.arms): TCP site, joint and actuator addresses, home posture.
        self.arm_sites: list[int] = []
        self.arm_qadrs: list[np.ndarray] = []
        self.arm_dadrs: list[np.ndarray] = []
        self.finger_qadrs: list[np.ndarray] = []
        self.finger_dadrs: list[np.ndarray] = []
        self.arm_ranges: list[np.ndarray] = []
        self.arm_acts: list[np.ndarray] = []
        self.finger_acts: list[np.ndarray] = []
        self.home_arms: list[np.ndarray] = []
        for a in range(A):
            names = scene.arm_names(a)
            arm = [m.joint(j).id for j in names.joints]
            fingers = [m.joint(j).id for j in names.fingers]
            self.arm_sites.append(m.site(names.site).id)
            self.arm_qadrs.append(m.jnt_qposadr[arm].copy())
            self.arm_dadrs.append(m.jnt_dofadr[arm].copy())
            self.finger_qadrs.append(m.jnt_qposadr[fingers].copy())
            self.finger_dadrs.append(m.jnt_dofadr[fingers].copy())
            self.arm_ranges.append(m.jnt_range[arm].copy())
            self.arm_acts.append(np.array([m.actuator(x).id for x in names.actuators]))
            self.finger_acts.append(np.array([m.actuator(x).id for x in names.finger_actuators]))
            self.home_arms.append(m.key_qpos[self.home_key][self.arm_qadrs[-1]].copy())
        # The first arm under the single-arm names (every single-arm path reads these).
        self.ee_site = self.arm_sites[0]
        self.arm_qadr, self.arm_dadr = self.arm_qadrs[0], self.arm_dadrs[0]
        self.finger_qadr, self.finger_dadr = self.finger_qadrs[0], self.finger_dadrs[0]
        self.arm_range, self.arm_act = self.arm_ranges[0], self.arm_acts[0]
        self.finger_act = self.finger_acts[0]
        self.home_arm = self.home_arms[0]
        # Row forms for A > 1 (row = slot x A + arm): home posture and joint ranges tiled per row.
        self._home_rows = np.tile(np.array(self.home_arms), (n_slots, 1))
        self._range_rows = np.tile(np.array(self.arm_ranges), (n_slots, 1, 1))
        self.object_bodies = [m.body(b).id for b in task.objects]
        self.state_size = mujoco.mj_stateSize(m, STATE_SPEC)
        # Sub-goals reached per slot (latched in order, `TaskSpec.stage`); recorded as an observation.
        self.stages = np.zeros(n_slots, dtype=np.int64)
        self.held = np.zeros(n_slots, dtype=np.int64)  # ticks the current sub-goal has held (dwell)
        # Batch IK: index forms for MjData rows, preallocated gather buffers (N rows each).
        self._arm_q = _as_index(self.arm_qadr)
        self._arm_d = _as_index(self.arm_dadr)
        self._fing_q = _as_index(self.finger_qadr)
        self._ctrl_idx = _as_index(
            np.concatenate([np.concatenate([self.arm_acts[a], self.finger_acts[a]]) for a in range(A)])
        )
        rows = n_slots * A
        self._jac = np.zeros((rows, 6, m.nv))
        self._cur = np.zeros((rows, 4))
        self._jacp_rows = [self._jac[j, :3] for j in range(rows)]
        self._jacr_rows = [self._jac[j, 3:] for j in range(rows)]
        self._cur_rows = [self._cur[j] for j in range(rows)]
        # Views into each MjData (its buffers never move): TCP position, qpos, ctrl.
        self._views = [(d.site_xpos[self.ee_site], d.qpos, d.ctrl) for d in self.data]
        self._arm_views = [[d.site_xpos[site] for site in self.arm_sites] for d in self.data]
        # Readings taken in the stepping threads right after each slot's step (`stepped`): success
        # and the first arm's TCP, valid per slot until it is reset or its state is set.
        self._ok = np.zeros(n_slots, dtype=bool)
        self._ee_pos, self._ee_quat = np.zeros((n_slots, 3)), np.zeros((n_slots, 4))
        self._grip = np.zeros(n_slots)
        self._fresh = np.zeros(n_slots, dtype=bool)
        for slot in range(n_slots):
            self.reset(slot, seed=0)

    # ------------------------------------------------------------ lifecycle

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __enter__(self) -> VectorEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def reset(self, slot: int, seed: int | None = None) -> None:
        """Home keyframe, then the task's randomisation (seeded: same seed, same start)."""
        d = self.data[slot]
        mujoco.mj_resetDataKeyframe(self.model, d, self.home_key)
        self.task.reset(self.model, d, np.random.default_rng(seed))
        mujoco.mj_forward(self.model, d)
        self.stages[slot], self.held[slot] = self.task.advance(self.model, d, 0, 0)
        self._fresh[slot] = False

    # ------------------------------------------------------------ stepping

    def step(
        self,
        targets_pos: np.ndarray,
        targets_quat: np.ndarray,
        gripper: np.ndarray,
        active: np.ndarray,
    ) -> None:
        """Advance every active slot by one control tick towards its TCP target.

        targets_pos (N,3) world m; targets_quat (N,4) wxyz; gripper (N,) 0 open..1 closed;
        active (N,) bool. Inactive slots are neither controlled nor stepped. With A > 1 arms the
        targets are arm rows: (N x A, 3), (N x A, 4), (N x A,), row = slot x A + arm.
        """
        targets_pos = np.asarray(targets_pos, dtype=float)
        targets_quat = np.asarray(targets_quat, dtype=float)
        gripper = np.asarray(gripper, dtype=float)
        slots = np.flatnonzero(np.asarray(active, dtype=bool))
        if slots.size == 0:
            return
        self._fresh[slots] = False  # `stepped` readings: set again below by the path that takes them
        if self.n_arms > 1:
            ctrl = self._arms_ctrl(slots, targets_pos, targets_quat, gripper)
        elif self.ik == "per_slot":
            self._step_per_slot(slots, targets_pos, targets_quat, gripper)
            return
        else:
            arm = self.solve_ik_batch(slots, targets_pos[slots], targets_quat[slots])
            fingers = scene.FINGER_OPEN * (1.0 - np.clip(gripper[slots], 0.0, 1.0))
            ctrl = np.concatenate([arm, np.repeat(fingers[:, None], len(self.finger_act), axis=1)], axis=1)
        m, datas, views, idx, nstep = self.model, self.data, self._views, self._ctrl_idx, self.task.substeps
        advance, stages, held = (self.task.advance if self.task.subgoals else None), self.stages, self.held
        succeeded, ok, fresh = self.task.succeeded, self._ok, self._fresh
        site, ee_pos, ee_quat = self.arm_sites[0], self._ee_pos, self._ee_quat
        grip, fing_q, full = self._grip, self._fing_q, 2 * scene.FINGER_OPEN

        def run(rows: range) -> None:
            for j in rows:
                slot = slots[j]
                d = datas[slot]
                views[slot][2][idx] = ctrl[j]
                mujoco.mj_step(m, d, nstep=nstep)
                # Refresh poses for observations, rendering and the next IK (mj_step leaves them
                # one substep behind).
                mujoco.mj_kinematics(m, d)
                mujoco.mj_comPos(m, d)
                # The slot's sub-goals here, in its stepping thread: this Python (contact-distance
                # checks) then overlaps the other threads' mj_step instead of running after all of
                # them on the tick thread. It reads only this slot's data and writes only its row.
                if advance is not None:  # with the dwell count (TaskSpec.dwell_ticks) carried per slot
                    stages[slot], held[slot] = advance(m, d, int(stages[slot]), int(held[slot]))
                # What the tick reports of the slot (`stepped`), read here for the same reason.
                ok[slot] = succeeded(m, d, int(stages[slot]))
                ee_pos[slot] = d.site_xpos[site]
                mujoco.mju_mat2Quat(ee_quat[slot], d.site_xmat[site])
                grip[slot] = sum(d.qpos[fing_q].tolist()) / full  # numpy's sum: dearer than adding 2
                fresh[slot] = True

        self._map(run, slots.size)

    def rows_of(self, slots: np.ndarray | list[int]) -> np.ndarray:
        """The arm rows (slot x A + arm) of slots, slot by slot: (k x A,)."""
        slots = np.asarray(slots, dtype=int)
        return (slots[:, None] * self.n_arms + np.arange(self.n_arms)[None]).reshape(-1)

    def _arms_ctrl(
        self, slots: np.ndarray, pos: np.ndarray, quat: np.ndarray, gripper: np.ndarray
    ) -> np.ndarray:
        """Controls (k, A x 9) of a multi-arm task's slots: per arm 7 joint targets, then 2 fingers."""
        rows = self.rows_of(slots)
        arm = self.solve_ik_rows(slots, pos[rows], quat[rows])  # (k x A, 7)
        fingers = scene.FINGER_OPEN * (1.0 - np.clip(gripper[rows], 0.0, 1.0))
        per_arm = np.concatenate([arm, np.repeat(fingers[:, None], 2, axis=1)], axis=1)
        return per_arm.reshape(len(slots), -1)

    def solve_ik_rows(self, slots: np.ndarray, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """`solve_ik_batch` for every arm of a multi-arm task: joint targets (k x A, 7) of slots (k,)
        towards the TCP targets of their arm rows pos (k x A, 3), quat (k x A, 4) wxyz, each arm on its
        own joints (the other arm's joints are not moved by the solve)."""
        m, datas, A = self.model, self.data, self.n_arms
        k = len(slots)
        R = k * A
        jacp, jacr, cur = self._jacp_rows, self._jacr_rows, self._cur_rows
        for i, slot in enumerate(slots):
            d = datas[slot]
            for a, site in enumerate(self.arm_sites):
                j = i * A + a
                mujoco.mj_jacSite(m, d, jacp[j], jacr[j], site)
                mujoco.mju_mat2Quat(cur[j], d.site_xmat[site])
        views = self._arm_views
        xpos = np.array([views[s][a] for s in slots for a in range(A)])
        qall = np.array([datas[s].qpos for s in slots])
        q = np.stack([qall[:, self.arm_qadrs[a]] for a in range(A)], axis=1).reshape(R, -1)
        J = np.empty((R, 6, len(self.arm_dadr)))
        for a in range(A):
            J[a::A] = self._jac[a:R:A][:, :, self.arm_dadrs[a]]
        target = quatlib.normalize_batch(quat)
        werr = quatlib.to_rotvec_batch(quatlib.mul_batch(target, quatlib.conj_batch(self._cur[:R])))
        err = np.empty((R, 6))
        err[:, :3] = np.asarray(pos, dtype=float) - xpos
        err[:, 3:] = werr
        Jt = np.swapaxes(J, 1, 2)
        null = self.nullspace_gain * (self._home_rows[:R] - q)
        rhs = err - (J @ null[:, :, None])[:, :, 0]
        y = np.linalg.solve(J @ Jt + self._damp_eye, rhs[:, :, None])
        rng = self._range_rows[:R]
        return np.clip(q + null + (Jt @ y)[:, :, 0], rng[:, :, 0], rng[:, :, 1])

    def _update_stages(self, slots: np.ndarray) -> None:
        if self.task.subgoals:
            advance, m, datas = self.task.advance, self.model, self.data
            for s in slots:
                self.stages[s], self.held[s] = advance(m, datas[s], int(self.stages[s]), int(self.held[s]))

    def _map(self, run: Callable[[range], None], k: int) -> None:
        """Call run(range) on `threads` contiguous chunks of 0..k-1 and wait for all of them."""
        if self._pool is None or k == 1:
            run(range(k))
            return
        bounds = np.linspace(0, k, min(self.threads, k) + 1).round().astype(int)
        futures = [self._pool.submit(run, range(a, b)) for a, b in itertools.pairwise(bounds)]
        for future in futures:
            future.result()

    def _step_per_slot(
        self, slots: np.ndarray, targets_pos: np.ndarray, targets_quat: np.ndarray, gripper: np.ndarray
    ) -> None:
        """The reference path: `solve_ik` per slot inside the worker threads (holds the GIL)."""

        def run(chunk: np.ndarray) -> None:
            for i in chunk:
                self._control_and_step(int(i), targets_pos[i], targets_quat[i], float(gripper[i]))

        if self._pool is None or slots.size == 1:
            run(slots)
        else:
            chunks = [c for c in np.array_split(slots, self.threads) if c.size]
            for future in [self._pool.submit(run, c) for c in chunks]:
                future.result()
        self._update_stages(slots)

    def solve_ik_batch(self, slots: np.ndarray, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """Joint targets (k, 7) for slots (k,) towards TCP targets pos (k, 3), quat (k, 4) wxyz.

        One DLS iteration per slot, all slots in one set of numpy calls. It equals `solve_ik` with
        `ik_iters=1` (the unit tests check it). Reads the kinematics as they are: every step
        ends with mj_kinematics/mj_comPos, and reset/set_state end with mj_forward.
        """
        m, site, datas = self.model, self.ee_site, self.data
        k = len(slots)
        jacp, jacr, cur = self._jacp_rows, self._jacr_rows, self._cur_rows
        for j, slot in enumerate(slots):
            d = datas[slot]
            mujoco.mj_jacSite(m, d, jacp[j], jacr[j], site)
            mujoco.mju_mat2Quat(cur[j], d.site_xmat[site])
        views = self._views
        xpos = np.array([views[s][0] for s in slots])
        q = np.array([views[s][1] for s in slots])[:, self._arm_q]
        target = quatlib.normalize_batch(quat)
        werr = quatlib.to_rotvec_batch(quatlib.mul_batch(target, quatlib.conj_batch(self._cur[:k])))
        err = np.empty((k, 6))
        err[:, :3] = np.asarray(pos, dtype=float) - xpos
        err[:, 3:] = werr  # world-frame rotation error (rad)
        J = self._jac[:k, :, self._arm_d]  # (k, 6, 7)
        Jt = np.swapaxes(J, 1, 2)
        # dq = J⁺ err + (I − J⁺J) k (q_home − q), J⁺ = Jᵀ (J Jᵀ + λ² I)⁻¹, row by row
        null = self.nullspace_gain * (self.home_arm - q)
        rhs = err - (J @ null[:, :, None])[:, :, 0]
        y = np.linalg.solve(J @ Jt + self._damp_eye, rhs[:, :, None])
        return np.clip(q + null + (Jt @ y)[:, :, 0], self.arm_range[:, 0], self.arm_range[:, 1])

    def _control_and_step(self, slot: int, pos: np.ndarray, quat: np.ndarray, gripper: float) -> None:
        m, d = self.model, self.data[slot]
        d.ctrl[self.arm_act] = self.solve_ik(slot, pos, quat)
        d.ctrl[self.finger_act] = scene.FINGER_OPEN * (1.0 - np.clip(gripper, 0.0, 1.0))
        mujoco.mj_step(m, d, nstep=self.task.substeps)
        # Refresh poses for observations and rendering (mj_step leaves them one substep behind).
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)

    def solve_ik(self, slot: int, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """Joint targets that put the TCP at (pos, quat): DLS iterations from the current angles.

        Works on the slot's own MjData (no scratch data per slot) and restores qpos and the
        kinematics afterwards, so reading poses after a call sees the real robot.
        """
        m, d = self.model, self.data[slot]
        q_now = d.qpos[self.arm_qadr].copy()
        q = q_now.copy()
        jacp = np.zeros((3, m.nv))
        jacr = np.zeros((3, m.nv))
        cur = np.zeros(4)
        neg = np.zeros(4)
        dquat = np.zeros(4)
        werr = np.zeros(3)
        target_quat = quat / np.linalg.norm(quat)
        for _ in range(self.ik_iters):
            d.qpos[self.arm_qadr] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_jacSite(m, d, jacp, jacr, self.ee_site)
            mujoco.mju_mat2Quat(cur, d.site_xmat[self.ee_site])
            mujoco.mju_negQuat(neg, cur)
            mujoco.mju_mulQuat(dquat, target_quat, neg)
            mujoco.mju_quat2Vel(werr, dquat, 1.0)  # world-frame rotation error (rad)
            err = np.concatenate([pos - d.site_xpos[self.ee_site], werr])
            jac = np.vstack([jacp[:, self.arm_dadr], jacr[:, self.arm_dadr]])
            # dq = J⁺ err + (I − J⁺J) k (q_home − q), J⁺ = Jᵀ (J Jᵀ + λ² I)⁻¹
            null = self.nullspace_gain * (self.home_arm - q)
            y = np.linalg.solve(jac @ jac.T + self._damp_eye, err - jac @ null)
            q = np.clip(q + null + jac.T @ y, self.arm_range[:, 0], self.arm_range[:, 1])
        d.qpos[self.arm_qadr] = q_now
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        return q

    # ------------------------------------------------------------ reading

    def ee_pose(self, slot: int, arm: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """TCP (site `ee` of arm `arm`) position (3,) and orientation (4,) wxyz in the world frame."""
        d = self.data[slot]
        site = self.arm_sites[arm]
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, d.site_xmat[site])
        return d.site_xpos[site].copy(), q

    def ee_poses_rows(self, slots: np.ndarray | list[int]) -> tuple[np.ndarray, np.ndarray]:
        """TCP positions (k x A, 3) and quaternions (k x A, 4) of every arm of slots (arm rows)."""
        A = self.n_arms
        pos, quat = np.empty((len(slots) * A, 3)), np.empty((len(slots) * A, 4))
        for i, slot in enumerate(slots):
            d = self.data[slot]
            for a, site in enumerate(self.arm_sites):
                pos[i * A + a] = d.site_xpos[site]
                mujoco.mju_mat2Quat(quat[i * A + a], d.site_xmat[site])
        return pos, quat

    def gripper_openings_rows(self, slots: np.ndarray | list[int]) -> np.ndarray:
        """`gripper_openings` of every arm of slots, (k x A,) arm rows."""
        qpos = np.array([self.data[s].qpos for s in slots])
        out = np.stack([qpos[:, f].sum(axis=1) for f in self.finger_qadrs], axis=1)
        return out.reshape(-1) / (2 * scene.FINGER_OPEN)

    def ee_poses(self, slots: np.ndarray | list[int]) -> tuple[np.ndarray, np.ndarray]:
        """TCP positions (k, 3) and quaternions (k, 4) wxyz of slots; row j equals `ee_pose(slots[j])`.

        Bit-identical to `ee_pose` (same `mju_mat2Quat`), so it may seed anything that replays.
        """
        k = len(slots)
        pos, quat = np.empty((k, 3)), np.empty((k, 4))
        site = self.ee_site
        for j, slot in enumerate(slots):
            d = self.data[slot]
            pos[j] = d.site_xpos[site]
            mujoco.mju_mat2Quat(quat[j], d.site_xmat[site])
        return pos, quat

    def gripper_openings(self, slots: np.ndarray | list[int]) -> np.ndarray:
        """`gripper_opening` of each slot, (k,)."""
        views = self._views
        qpos = np.array([views[s][1] for s in slots]).reshape(len(slots), -1)
        return qpos[:, self._fing_q].sum(axis=1) / (2 * scene.FINGER_OPEN)

    def stepped(self, slots: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(success (k,), TCP pos (k, 3), quat (k, 4) wxyz, gripper opening (k,) of the first arm) of
        slots after their last step: equal to `successes`, `ee_poses` and `gripper_openings` (the
        same arithmetic), but read in the stepping
        threads, so the tick thread only gathers them; a slot reset, set or stepped by another path
        since (the per-slot IK path, the warp engine) is read now."""
        slots = np.asarray(slots, dtype=int)
        ok, pos, quat, grip = self._ok[slots], self._ee_pos[slots], self._ee_quat[slots], self._grip[slots]
        stale = ~self._fresh[slots]
        if stale.any():
            redo = slots[stale]
            ok[stale] = self.successes(redo)
            pos[stale], quat[stale] = self.ee_poses(redo)
            grip[stale] = self.gripper_openings(redo)
        return ok, pos, quat, grip

    def successes(self, slots: np.ndarray | list[int]) -> np.ndarray:
        """`success` of each slot, (k,) bool."""
        m, succeeded, stages = self.model, self.task.succeeded, self.stages
        return np.array([succeeded(m, self.data[s], int(stages[s])) for s in slots], dtype=bool)

    def states(self, slots: np.ndarray | list[int]) -> np.ndarray:
        """`get_state` of each slot as rows of one (k, state_size) array."""
        out = np.empty((len(slots), self.state_size))
        for j, slot in enumerate(slots):
            mujoco.mj_getState(self.model, self.data[slot], out[j], STATE_SPEC)
        return out

    def gripper_opening(self, slot: int) -> float:
        """Finger opening as a fraction: 0 = fully closed, 1 = fully open (8 cm between fingers)."""
        width = float(self.data[slot].qpos[self.finger_qadr].sum())
        return width / (2 * scene.FINGER_OPEN)

    def success(self, slot: int) -> bool:
        return self.task.succeeded(self.model, self.data[slot], int(self.stages[slot]))

    def observation(self, slot: int) -> dict[str, np.ndarray]:
        """Low-dimensional observations under robosuite's names and conventions: quaternions in
        `robot0_eef_quat` and `object` (pos + quat per object) are xyzw, as robosuite writes them."""
        if self.n_arms > 1:
            return self._arms_observations([slot])[0]
        d = self.data[slot]
        pos, quat = self.ee_pose(slot)
        objects = [np.concatenate([d.xpos[b], d.xquat[b][XYZW]]) for b in self.object_bodies]
        return {
            "robot0_eef_pos": pos,
            "robot0_eef_quat": quat[XYZW],
            "robot0_gripper_qpos": d.qpos[self.finger_qadr].copy(),
            "robot0_gripper_qvel": d.qvel[self.finger_dadr].copy(),
            "robot0_joint_pos": d.qpos[self.arm_qadr].copy(),
            "robot0_joint_vel": d.qvel[self.arm_dadr].copy(),
            "object": np.concatenate(objects) if objects else np.zeros(0),
            "subgoal_stage": np.array(self.stages[slot]),
        }

    def observations(self, slots: np.ndarray | list[int]) -> list[dict[str, np.ndarray]]:
        """`observation` of each slot (equal values), gathered as (k, ·) arrays: rows are views."""
        if self.n_arms > 1:
            return self._arms_observations(slots)
        columns = self.observation_columns(slots)
        return [{key: col[j] for key, col in columns.items()} for j in range(len(slots))]

    def observation_columns(self, slots: np.ndarray | list[int]) -> dict[str, np.ndarray]:
        """Every slot's `observation` at once: key -> (k, ·) array, row j for slots[j] (a recording
        tick journals them as columns)."""
        if self.n_arms > 1:
            rows = self._arms_observations(slots)
            return {key: np.stack([r[key] for r in rows]) for key in rows[0]} if rows else {}
        datas = [self.data[s] for s in slots]
        _, pos, quat, _ = self.stepped(np.asarray(slots, dtype=int))  # = ee_poses, mostly read already
        qpos = np.array([d.qpos for d in datas])
        qvel = np.array([d.qvel for d in datas])
        bodies = self.object_bodies
        if bodies:
            xpos = np.array([d.xpos for d in datas])[:, bodies]
            xquat = np.array([d.xquat for d in datas])[:, bodies][..., XYZW]
            objects = np.concatenate([xpos, xquat], axis=2).reshape(len(datas), -1)
        else:
            objects = np.zeros((len(datas), 0))
        fq, fd, aq, ad = self.finger_qadr, self.finger_dadr, self._arm_q, self._arm_d
        return {
            "robot0_eef_pos": pos,
            "robot0_eef_quat": quat[:, XYZW],
            "robot0_gripper_qpos": qpos[:, fq],
            "robot0_gripper_qvel": qvel[:, fd],
            "robot0_joint_pos": qpos[:, aq],
            "robot0_joint_vel": qvel[:, ad],
            "object": objects,
            "subgoal_stage": self.stages[np.asarray(slots, dtype=int)].copy(),
        }

    def _arms_observations(self, slots: np.ndarray | list[int]) -> list[dict[str, np.ndarray]]:
        """Observations of a multi-arm task: `robot{i}_*` of every arm i, then `object`, `subgoal_stage`."""
        A = self.n_arms
        pos, quat = self.ee_poses_rows(slots)
        out = []
        for i, slot in enumerate(slots):
            d = self.data[slot]
            obs: dict[str, np.ndarray] = {}
            for a in range(A):
                r = f"robot{a}_"
                obs[r + "eef_pos"] = pos[i * A + a]
                obs[r + "eef_quat"] = quat[i * A + a][XYZW]
                obs[r + "gripper_qpos"] = d.qpos[self.finger_qadrs[a]].copy()
                obs[r + "gripper_qvel"] = d.qvel[self.finger_dadrs[a]].copy()
                obs[r + "joint_pos"] = d.qpos[self.arm_qadrs[a]].copy()
                obs[r + "joint_vel"] = d.qvel[self.arm_dadrs[a]].copy()
            objects = [np.concatenate([d.xpos[b], d.xquat[b][XYZW]]) for b in self.object_bodies]
            obs["object"] = np.concatenate(objects) if objects else np.zeros(0)
            obs["subgoal_stage"] = np.array(self.stages[slot])
            out.append(obs)
        return out

    def object_poses(self, slots: np.ndarray | list[int]) -> np.ndarray:
        """The `object` observation of each slot, (k, 7 x objects): pos (3) + quat wxyz (4) per body."""
        bodies = self.object_bodies
        if not bodies:
            return np.zeros((len(slots), 0))
        datas = self.data  # whole (nbody, ·) views stacked, then the bodies: one fancy index, not k
        xpos = np.array([datas[s].xpos for s in slots])[:, bodies]
        xquat = np.array([datas[s].xquat for s in slots])[:, bodies]
        return np.concatenate([xpos, xquat], axis=2).reshape(len(slots), -1)

    def get_state(self, slot: int) -> np.ndarray:
        """Flat physics state [time, qpos, qvel, act, ...] (mjSTATE_FULLPHYSICS)."""
        return get_sim_state(self.model, self.data[slot])

    def set_state(self, slot: int, state: np.ndarray, stage: int | None = None) -> None:
        """Put a recorded state back; `stage` the sub-goals reached by then (None: those it satisfies)."""
        d = self.data[slot]
        set_sim_state(self.model, d, state)
        self.stages[slot] = self.task.stage(self.model, d, 0) if stage is None else stage
        self.held[slot] = 0
        self._fresh[slot] = False

    def stage(self, slot: int) -> int:
        """Sub-goals the slot has reached this episode (latched, in order)."""
        return int(self.stages[slot])

    def stored_model(self) -> StoredModel:
        """The exact compiled model (MJB bytes) plus its MJCF, asset hashes and package versions."""
        return store_model(self.model, self._xml)

    def model_xml(self) -> str:
        """MJCF of the compiled model, for the recording's `model_file` (meshes by absolute path;
        informational: the exact model is `stored_model()`); empty for a model given as compiled."""
        return self._xml
