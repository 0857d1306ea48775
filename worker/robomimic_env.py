"""robomimic's EnvBase over our gymnasium env, so robomimic's own scripts run on our files.

robomimic (0.3.0, the newest on PyPI) builds an env from a file's `env_args` with
`robomimic.utils.env_utils.create_env_from_metadata`, dispatching on `env_meta["type"]` to one of
three hard-coded classes; it has no registry. Our files say `type` 2 (gym) with the task name as
`env_name`. `register()` wraps robomimic's `create_env` and `create_env_for_data_processing` so that
a gym-type env whose name is a Cobalt task (`lift`, or the gymnasium id `cobalt/Lift-v0`) becomes
`EnvCobalt`; everything else goes to robomimic's own classes unchanged. It also reads files written
before `type` was stored (`env_type` only). Then robomimic's unmodified scripts run on our files:

    python -m worker.robomimic_env train --config cfg.json
    python -m worker.robomimic_env playback_dataset --dataset lift.hdf5 --use-actions \
        --render_image_names front --video_path lift.mp4
    python -m worker.robomimic_env dataset_states_to_obs --dataset lift.hdf5 --output_name img.hdf5 \
        --camera_names front wrist --camera_height 84 --camera_width 84
    python -m worker.robomimic_env run_trained_agent --agent model.pth --n_rollouts 50

`COBALT_TORCH_THREADS=1` caps torch's threads (robomimic's train.py asks for 2 whatever the machine).

Needs the `robomimic` extra (`pip install cobalt-teleop[robomimic]`: robomimic, six, torch).
"""

from __future__ import annotations

import json
import os
import runpy
import sys
from copy import deepcopy
from typing import Any

import mujoco
import numpy as np
import robomimic.envs.env_base as EB
import robomimic.utils.env_utils as EnvUtils
import robomimic.utils.obs_utils as ObsUtils
import robomimic.utils.train_utils as TrainUtils

from worker.gym_env import NAMESPACE, CobaltEnv, env_id
from worker.tasks import TASKS

ENV_TYPE = EB.EnvType.GYM_TYPE  # what our files store in env_args["type"]
IMAGE_SUFFIX = "_image"  # robomimic's (robosuite's) name for a camera's observation: front_image


def task_of(env_name: str) -> str | None:
    """The Cobalt task an env name means (`lift` or `cobalt/Lift-v0`), else None."""
    if env_name in TASKS:
        return env_name
    if env_name.startswith(NAMESPACE + "/"):
        return next((t for t in TASKS if env_id(t) == env_name), None)
    return None


class EnvCobalt(EB.EnvBase):
    """A Cobalt task for robomimic: obs under the dataset's keys, actions as recorded, states as rows.

    With `use_image_obs`, each camera in `camera_names` adds `<camera>_image` (H, W, 3 uint8, or
    robomimic's processed CHW float when `postprocess_visual_obs`). Episodes never end by
    themselves (`is_done` is False): robomimic's rollouts stop at their horizon or on success.
    """

    def __init__(
        self,
        env_name: str,
        render: bool = False,
        render_offscreen: bool = False,
        use_image_obs: bool = False,
        postprocess_visual_obs: bool = True,
        camera_names: list[str] | None = None,
        camera_height: int = 84,
        camera_width: int = 84,
        seed: int | None = None,
        **kwargs: Any,
    ) -> None:
        task = task_of(env_name)
        if task is None:
            raise ValueError(f"{env_name!r} is not a Cobalt task; known: {sorted(TASKS)}")
        if render:
            raise ValueError(
                "Cobalt envs render offscreen only (render_offscreen / rgb_array); no on-screen window"
            )
        self._env_name = env_name
        self._init_kwargs = deepcopy(kwargs)
        self.use_image_obs = use_image_obs
        self.postprocess_visual_obs = postprocess_visual_obs
        self.camera_names = list(camera_names or (["front"] if use_image_obs else []))
        self.camera_height, self.camera_width = int(camera_height), int(camera_width)
        self.env = CobaltEnv(task=task, terminate_on_success=False, **kwargs)
        self._seed = seed
        self._seeded = False
        self._reward = 0.0

    # ------------------------------------------------------------ episode
    def reset(self) -> dict[str, np.ndarray]:
        if self._seeded:  # seeded once; later resets continue the env's stream
            self.env.reset()
        else:  # robomimic seeds numpy's global generator (run_trained_agent --seed): follow it
            seed = self._seed if self._seed is not None else int(np.random.randint(2**31 - 1))
            self.env.reset(seed=seed)
            self._seeded = True
        self._reward = 0.0
        return self.get_observation()

    def reset_to(self, state: dict[str, Any]) -> dict[str, np.ndarray]:
        """Restore `state["states"]` (a dataset `states` row); `model`, if given, must be ours."""
        xml = state.get("model")
        if xml is not None and xml != self.env.engine.model_xml():
            raise ValueError("reset_to: the state's model is not this task's model")
        self.env.reset_to(np.asarray(state["states"], dtype=np.float64))
        self._reward = float(self.env.is_success())
        return self.get_observation()

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, dict[str, Any]]:
        _, reward, _, _, info = self.env.step(np.asarray(action, dtype=np.float64))
        self._reward = float(reward)
        return self.get_observation(), self._reward, self.is_done(), info

    def get_observation(self, obs: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
        out = dict(self.env.engine.observation(0) if obs is None else obs)
        if self.use_image_obs:
            for cam in self.camera_names:
                key = cam + IMAGE_SUFFIX
                img = self.env.render_camera(cam, self.camera_height, self.camera_width)
                out[key] = ObsUtils.process_obs(obs=img, obs_key=key) if self.postprocess_visual_obs else img
        return out

    def render(
        self,
        mode: str = "human",
        height: int | None = None,
        width: int | None = None,
        camera_name: str | None = None,
        **kwargs: Any,
    ) -> np.ndarray:
        if mode != "rgb_array":
            raise NotImplementedError(f"mode={mode!r}: Cobalt envs render offscreen only (rgb_array)")
        return self.env.render_camera(camera_name, height, width)

    def get_state(self) -> dict[str, np.ndarray]:
        return {"states": self.env.get_state()}

    def get_reward(self) -> float:
        return self._reward

    def get_goal(self) -> dict[str, np.ndarray]:
        raise NotImplementedError("Cobalt tasks have no goal observation")

    def set_goal(self, **kwargs: Any) -> None:
        raise NotImplementedError("Cobalt tasks have no goal observation")

    def is_done(self) -> bool:
        return False

    def is_success(self) -> dict[str, bool]:
        return {"task": self.env.is_success()}

    # ------------------------------------------------------------ description
    @property
    def action_dimension(self) -> int:
        return int(self.env.action_space.shape[0])

    @property
    def name(self) -> str:
        return self._env_name

    @property
    def type(self) -> int:
        return ENV_TYPE

    def serialize(self) -> dict[str, Any]:
        kwargs = deepcopy(self._init_kwargs)
        if self.use_image_obs:
            kwargs.update(
                camera_names=self.camera_names,
                camera_height=self.camera_height,
                camera_width=self.camera_width,
            )
        return {"env_name": self.name, "type": self.type, "env_kwargs": kwargs}

    @classmethod
    def create_for_data_processing(
        cls,
        env_name: str,
        camera_names: list[str] | None,
        camera_height: int,
        camera_width: int,
        reward_shaping: bool,
        **kwargs: Any,
    ) -> EnvCobalt:
        """For dataset_states_to_obs: raw uint8 images of `camera_names`, sparse rewards only."""
        cams = list(camera_names or [])
        env = cls(
            env_name,
            use_image_obs=bool(cams),
            postprocess_visual_obs=False,
            camera_names=cams,
            camera_height=camera_height,
            camera_width=camera_width,
            **kwargs,
        )
        low_dim = list(env.env.engine.observation(0))
        ObsUtils.initialize_obs_utils_with_obs_specs(
            {"obs": {"low_dim": low_dim, "rgb": [c + IMAGE_SUFFIX for c in cams]}}
        )
        return env

    @property
    def rollout_exceptions(self) -> tuple[type[BaseException], ...]:
        return (mujoco.FatalError,)

    def close(self) -> None:
        self.env.close()

    def __repr__(self) -> str:
        return self.name + "\n" + json.dumps(self.serialize()["env_kwargs"], sort_keys=True, indent=4)


_REDUNDANT = ("env_name", "camera_names", "camera_height", "camera_width", "reward_shaping")


def normalize_obs(obs_dict: dict[str, Any], obs_normalization_stats: dict[str, dict]) -> dict[str, Any]:
    """robomimic's `ObsUtils.normalize_obs`, broadcasting over any leading dimensions.

    robomimic 0.3.0's own asserts that an observation is either one frame or has the stats' leading
    dimension of 1, so `train.hdf5_normalize_obs` stops BC-RNN (sequences of 10 frames) with
    "shape mismatch in @normalize obs" before the first epoch; and it asserts that every key has
    stats, while rollouts pass every key the env observes. Same arithmetic, (obs - mean) / std per
    key with stats, in place; other keys pass unchanged; a key whose trailing shape differs from its
    stats is an error.
    """
    for key, value in obs_dict.items():
        if key not in obs_normalization_stats:  # an env key the policy does not read (joint_pos ...)
            continue
        mean = np.asarray(obs_normalization_stats[key]["mean"])
        std = np.asarray(obs_normalization_stats[key]["std"])
        shape = mean.shape[1:]  # stats are (1, *obs shape)
        if tuple(value.shape[len(value.shape) - len(shape) :]) != shape or len(value.shape) < len(shape):
            raise ValueError(f"{key}: obs shape {tuple(value.shape)} does not end in the stats' {shape}")
        mean, std = mean.reshape(shape), std.reshape(shape)
        if not isinstance(value, np.ndarray):  # a torch tensor
            import torch

            mean = torch.as_tensor(mean, dtype=value.dtype, device=value.device)
            std = torch.as_tensor(std, dtype=value.dtype, device=value.device)
        obs_dict[key] = (value - mean) / std
    return obs_dict


def register() -> None:
    """Make robomimic's env creation build `EnvCobalt` for our files (idempotent), and let it
    normalize sequences of observations (`normalize_obs`)."""
    if getattr(EnvUtils, "_cobalt_registered", False):
        return
    ObsUtils.normalize_obs = normalize_obs
    base_run_epoch = TrainUtils.run_epoch

    def run_epoch(*args: Any, obs_normalization_stats: Any = None, **kwargs: Any) -> Any:
        # robomimic 0.3.0 normalizes twice: SequenceDataset.get_item already did (hdf5_normalize_obs),
        # then postprocess_batch_for_training again with these stats; rollouts normalize once
        return base_run_epoch(*args, **kwargs)

    TrainUtils.run_epoch = run_epoch
    base_type, base_create, base_processing = (
        EnvUtils.get_env_type,
        EnvUtils.create_env,
        EnvUtils.create_env_for_data_processing,
    )

    def get_env_type(env_meta: dict | None = None, env_type: int | None = None, env: Any = None) -> int:
        if env_meta is not None and "type" not in env_meta and "env_type" in env_meta:
            env_meta = {**env_meta, "type": env_meta["env_type"]}  # files written before `type`
        return base_type(env_meta=env_meta, env_type=env_type, env=env)

    def create_env(env_type: int, env_name: str, *args: Any, **kwargs: Any) -> EB.EnvBase:
        if env_type == ENV_TYPE and task_of(env_name) is not None:
            env = EnvCobalt(env_name, *args, **kwargs)
            print(f"Created environment with name {env_name}")
            print(f"Action size is {env.action_dimension}")
            return env
        return base_create(env_type, env_name, *args, **kwargs)

    def create_env_for_data_processing(
        env_meta: dict, camera_names: list[str], camera_height: int, camera_width: int, reward_shaping: bool
    ) -> EB.EnvBase:
        name = env_meta["env_name"]
        if get_env_type(env_meta=env_meta) == ENV_TYPE and task_of(name) is not None:
            kwargs = {k: v for k, v in env_meta.get("env_kwargs", {}).items() if k not in _REDUNDANT}
            return EnvCobalt.create_for_data_processing(
                name, camera_names, camera_height, camera_width, reward_shaping, **kwargs
            )
        return base_processing(env_meta, camera_names, camera_height, camera_width, reward_shaping)

    EnvUtils.get_env_type = get_env_type
    EnvUtils.create_env = create_env
    EnvUtils.create_env_for_data_processing = create_env_for_data_processing
    EnvUtils._cobalt_registered = True


THREADS_ENV = "COBALT_TORCH_THREADS"


def cap_torch_threads(limit: int) -> None:
    """torch uses at most `limit` intra-op threads, whatever robomimic asks for.

    robomimic 0.3.0's train.py calls `torch.set_num_threads(2)` unconditionally. On a shared
    machine that two-thread OpenMP team spins at its barriers against the other processes: epochs
    that take 0.4 s on an idle core took up to 75 s here at load 6. So the call is capped.
    """
    import torch

    if limit < 1:
        raise ValueError(f"{THREADS_ENV} must be >= 1, got {limit}")
    base = torch.set_num_threads
    if getattr(base, "_cobalt_cap", None) is not None:  # already capped: re-cap the original
        base = base._cobalt_base  # type: ignore[attr-defined]

    def set_num_threads(n: int) -> None:
        base(max(1, min(int(n), limit)))

    set_num_threads._cobalt_cap = limit  # type: ignore[attr-defined]
    set_num_threads._cobalt_base = base  # type: ignore[attr-defined]
    torch.set_num_threads = set_num_threads
    base(limit)


def main(argv: list[str] | None = None) -> None:
    """`python -m worker.robomimic_env SCRIPT ARGS...`: robomimic's scripts/SCRIPT.py with our envs.

    With `COBALT_TORCH_THREADS=n` in the environment torch never uses more than n threads
    (`cap_torch_threads`)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return
    script, rest = argv[0].removesuffix(".py"), argv[1:]
    if os.environ.get(THREADS_ENV):
        cap_torch_threads(int(os.environ[THREADS_ENV]))
    register()
    module = f"robomimic.scripts.{script}"
    sys.argv = [module, *rest]
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
