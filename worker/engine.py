"""The vectorized engine: one MjModel, N MjData (slots), stepped together once per control tick.

Each tick, every active slot turns its TCP target into joint position targets with damped
least-squares IK (a few iterations from the current joint angles, with a null-space pull towards
the home posture), sets the arm and finger position servos, and runs `substeps` physics steps.
Slots are split into `threads` chunks on a thread pool: `mj_step` releases the GIL, so two threads
give ~1.5x on two cores. The IK reads only the physics state, so the next step is a function of
(`get_state`, target): recorded demonstrations replay exactly.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np

from worker import scene
from worker.tasks import TaskSpec

STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS  # time, qpos, qvel, act, ... (robomimic `states`)


class VectorEnv:
    """N independent copies of one task sharing one compiled model."""

    def __init__(
        self,
        task: TaskSpec,
        n_slots: int,
        threads: int = 2,
        ik_iters: int = 2,
        ik_damping: float = 0.05,
        nullspace_gain: float = 0.05,
    ) -> None:
        self.task = task
        self.spec = task.build_spec()
        self.model = self.spec.compile()
        self._xml = self.spec.to_xml()
        self.n_slots = n_slots
        self.data = [mujoco.MjData(self.model) for _ in range(n_slots)]
        self.threads = max(1, threads)
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self.ik_iters = ik_iters
        self._damp_eye = ik_damping**2 * np.eye(6)
        self.nullspace_gain = nullspace_gain

        m = self.model
        self.ee_site = m.site("ee").id
        arm = [m.joint(j).id for j in scene.ARM_JOINTS]
        fingers = [m.joint(j).id for j in scene.FINGER_JOINTS]
        self.arm_qadr = m.jnt_qposadr[arm].copy()
        self.arm_dadr = m.jnt_dofadr[arm].copy()
        self.finger_qadr = m.jnt_qposadr[fingers].copy()
        self.finger_dadr = m.jnt_dofadr[fingers].copy()
        self.arm_range = m.jnt_range[arm].copy()
        self.arm_act = np.array([m.actuator(a).id for a in scene.ARM_ACTUATORS])
        self.finger_act = np.array([m.actuator(a).id for a in scene.FINGER_ACTUATORS])
        self.home_key = m.key("home").id
        self.home_arm = m.key_qpos[self.home_key][self.arm_qadr].copy()
        self.object_bodies = [m.body(b).id for b in task.objects]
        self.state_size = mujoco.mj_stateSize(m, STATE_SPEC)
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
        active (N,) bool. Inactive slots are neither controlled nor stepped.
        """
        targets_pos = np.asarray(targets_pos, dtype=float)
        targets_quat = np.asarray(targets_quat, dtype=float)
        gripper = np.asarray(gripper, dtype=float)
        slots = np.flatnonzero(np.asarray(active, dtype=bool))
        if slots.size == 0:
            return

        def run(chunk: np.ndarray) -> None:
            for i in chunk:
                self._control_and_step(int(i), targets_pos[i], targets_quat[i], float(gripper[i]))

        if self._pool is None or slots.size == 1:
            run(slots)
        else:
            chunks = [c for c in np.array_split(slots, self.threads) if c.size]
            for future in [self._pool.submit(run, c) for c in chunks]:
                future.result()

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

    def ee_pose(self, slot: int) -> tuple[np.ndarray, np.ndarray]:
        """TCP (site `ee`) position (3,) and orientation (4,) wxyz in the world frame."""
        d = self.data[slot]
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, d.site_xmat[self.ee_site])
        return d.site_xpos[self.ee_site].copy(), q

    def gripper_opening(self, slot: int) -> float:
        """Finger opening as a fraction: 0 = fully closed, 1 = fully open (8 cm between fingers)."""
        width = float(self.data[slot].qpos[self.finger_qadr].sum())
        return width / (2 * scene.FINGER_OPEN)

    def success(self, slot: int) -> bool:
        return self.task.success(self.model, self.data[slot])

    def observation(self, slot: int) -> dict[str, np.ndarray]:
        """Low-dimensional observations under robomimic's names (quaternions are wxyz)."""
        d = self.data[slot]
        pos, quat = self.ee_pose(slot)
        objects = [np.concatenate([d.xpos[b], d.xquat[b]]) for b in self.object_bodies]
        return {
            "robot0_eef_pos": pos,
            "robot0_eef_quat": quat,
            "robot0_gripper_qpos": d.qpos[self.finger_qadr].copy(),
            "robot0_gripper_qvel": d.qvel[self.finger_dadr].copy(),
            "robot0_joint_pos": d.qpos[self.arm_qadr].copy(),
            "robot0_joint_vel": d.qvel[self.arm_dadr].copy(),
            "object": np.concatenate(objects) if objects else np.zeros(0),
        }

    def get_state(self, slot: int) -> np.ndarray:
        """Flat physics state [time, qpos, qvel, act, ...] (mjSTATE_FULLPHYSICS)."""
        state = np.empty(self.state_size)
        mujoco.mj_getState(self.model, self.data[slot], state, STATE_SPEC)
        return state

    def set_state(self, slot: int, state: np.ndarray) -> None:
        d = self.data[slot]
        mujoco.mj_setState(self.model, d, np.asarray(state, dtype=float), STATE_SPEC)
        mujoco.mj_forward(self.model, d)

    def model_xml(self) -> str:
        """MJCF of the compiled model, for the recording's `model_file` (meshes by absolute path)."""
        return self._xml
