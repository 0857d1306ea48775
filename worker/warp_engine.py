"""The batched engine: MuJoCo Warp steps every slot as one world of one batched simulation.

`WarpEnv` is a `VectorEnv` (same interface: the service, video and replay code cannot tell them
apart) whose physics runs in MuJoCo Warp: one `mujoco_warp.Data` with `nworld = n_slots`, on a CUDA
device on a GPU node or Warp's CPU device in CI. The host MjData of each slot stays the record: IK,
observations, success, rendering and `get_state`/`set_state` read and write it as before. Each
tick pushes every slot's state (qpos, qvel, act, time, warmstart) and control to the device, runs
`substeps` batched steps (captured once as a CUDA graph on a GPU), and pulls the active slots'
states back; inactive slots are overwritten by the next push, so they never advance.

Warp computes in float32, so it does not replay a MuJoCo (float64) recording bit for bit: a demo
records which engine made it (`env_args.env_kwargs.engine`) and replays with the same one.
Kernels compile on first use (~4 minutes on the CPU device of a loaded 2-core machine, once per
Warp version); Warp keeps them under WARP_CACHE_PATH (default ~/.cache/warp) between runs.
"""

from __future__ import annotations

import os
from typing import Any

import mujoco
import numpy as np

from worker import scene
from worker.engine import VectorEnv
from worker.tasks import TaskSpec


class WarpUnavailable(RuntimeError):
    """MuJoCo Warp cannot run here, or cannot run this task's model (the message says why)."""


def _import_warp() -> tuple[Any, Any]:
    try:
        import warp

        warp.config.quiet = True
        import mujoco_warp
    except Exception as exc:
        raise WarpUnavailable(
            f"MuJoCo Warp is not importable ({type(exc).__name__}: {exc}); pip install 'cobalt-teleop[warp]'"
        ) from exc
    warp.init()  # compiled kernels are cached under WARP_CACHE_PATH (Warp's own variable), if set
    return warp, mujoco_warp


def default_device() -> str:
    """cuda:N (N from COBALT_GPU_INDEX, else 0) where Warp sees a CUDA device, else cpu."""
    warp, _ = _import_warp()
    if warp.get_cuda_device_count():
        return f"cuda:{int(os.environ.get('COBALT_GPU_INDEX', '0') or 0)}"
    return "cpu"


MULTI_ARM = "a multi-arm task: WarpEnv drives one arm (the MuJoCo engine drives every arm)"


def unsupported_reason(model: mujoco.MjModel) -> str:
    """ "" when MuJoCo Warp accepts the model (`put_model` succeeds), else its error, for `Probe`."""
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "robot1_ee") >= 0:
        return MULTI_ARM
    try:
        warp, mjw = _import_warp()
        with warp.ScopedDevice("cpu"):
            mjw.put_model(model)
    except WarpUnavailable as exc:
        return str(exc)
    except Exception as exc:  # NotImplementedError / ValueError for a feature Warp lacks
        return f"{type(exc).__name__}: {exc}"
    return ""


class WarpEnv(VectorEnv):
    """N slots of one task as the N worlds of one MuJoCo Warp simulation."""

    engine = "warp"

    def __init__(
        self,
        task: TaskSpec,
        n_slots: int,
        threads: int = 1,
        device: str | None = None,
        contacts_per_slot: int = 64,
        **kwargs: Any,
    ) -> None:
        if len(task.arms) > 1:  # refused before any model is built: the step below drives one arm
            raise WarpUnavailable(f"MuJoCo Warp does not support task {task.name!r}: {MULTI_ARM}")
        super().__init__(task, n_slots, threads=threads, **kwargs)
        self._wp, self._mjw = _import_warp()
        self.device = device or default_device()
        with self._wp.ScopedDevice(self.device):
            try:
                self._wm = self._mjw.put_model(self.model)
            except Exception as exc:
                self.close()
                raise WarpUnavailable(f"MuJoCo Warp does not support task {task.name!r}: {exc}") from exc
            self._wd = self._mjw.put_data(
                self.model,
                self.data[0],
                nworld=n_slots,
                nconmax=contacts_per_slot,
                njmax=contacts_per_slot * 6,
            )
        self._graph: Any = None
        self._fields = ("qpos", "qvel", "act", "qacc_warmstart", "ctrl")

    def _push(self) -> None:
        """Every slot's host state and control onto the device (host MjData is authoritative)."""
        wd, datas = self._wd, self.data
        for name in self._fields:
            rows = np.stack([getattr(d, name) for d in datas])
            if rows.size:  # a model without activations has (N, 0) act arrays
                getattr(wd, name).assign(rows)
        wd.time.assign(np.array([d.time for d in datas]))

    def _pull(self, slots: np.ndarray) -> None:
        wd = self._wd
        host = {name: getattr(wd, name).numpy() for name in ("qpos", "qvel", "act", "qacc_warmstart")}
        times = wd.time.numpy()
        m = self.model
        for slot in slots:
            d = self.data[slot]
            for name, rows in host.items():
                if rows.size:
                    getattr(d, name)[:] = rows[slot]
            d.time = float(times[slot])
            # Host poses for observations, rendering and the next IK, as the CPU engine leaves them.
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)

    def _steps(self) -> None:
        wp, mjw, wm, wd, n = self._wp, self._mjw, self._wm, self._wd, self.task.substeps
        if not wp.get_device(self.device).is_cuda:
            for _ in range(n):
                mjw.step(wm, wd)
            return
        if self._graph is None:  # `assign` keeps the buffers, so one captured graph serves every tick
            with wp.ScopedCapture(device=self.device) as capture:
                for _ in range(n):
                    mjw.step(wm, wd)
            self._graph = capture.graph
        wp.capture_launch(self._graph)

    def step(
        self,
        targets_pos: np.ndarray,
        targets_quat: np.ndarray,
        gripper: np.ndarray,
        active: np.ndarray,
    ) -> None:
        slots = np.flatnonzero(np.asarray(active, dtype=bool))
        if slots.size == 0:
            return
        targets_pos = np.asarray(targets_pos, dtype=float)
        targets_quat = np.asarray(targets_quat, dtype=float)
        gripper = np.asarray(gripper, dtype=float)
        arm = self.solve_ik_batch(slots, targets_pos[slots], targets_quat[slots])
        fingers = scene.FINGER_OPEN * (1.0 - np.clip(gripper[slots], 0.0, 1.0))
        for j, slot in enumerate(slots):
            d = self.data[slot]
            d.ctrl[self.arm_act] = arm[j]
            d.ctrl[self.finger_act] = fingers[j]
        with self._wp.ScopedDevice(self.device):
            self._push()
            self._steps()
            self._pull(slots)
        self._update_stages(slots)  # sub-goals latch on the host poses, as in the CPU engine
