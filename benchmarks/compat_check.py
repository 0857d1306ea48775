"""Do robomimic and LeRobot read what Cobalt writes? A check with the real libraries, where installed.

    python -m benchmarks.compat_check [--compat-python .venv-compat/bin/python] [--demos 4] [--steps 40]

In the project venv it records `--demos` lift episodes through the worker's engine and Recorder
(tests/sim_recording.py), renders the front and wrist cameras at 84x84 (`cobalt data render`) and
exports LeRobot v3 (`cobalt data export`). Then, in the interpreter that has robomimic and lerobot
(they need torch, so they are never project dependencies: make one with
`python3 -m venv .venv-compat && .venv-compat/bin/pip install lerobot==0.4.4 robomimic==0.3.0 six`,
see shared notes on versions), it runs:

1. robomimic's `scripts/get_dataset_info.py` on the file;
2. robomimic's env type from `env_args` (`EnvUtils.get_env_type`, which needs the `type` key);
3. a `SequenceDataset` built the way robomimic's `train.py` builds it (config, ObsUtils, shape
   metadata, `TrainUtils.load_data_for_training`, seq_length 10, low-dim + rgb obs) and a DataLoader
   batch from it;
4. `LeRobotDataset` on the export (offline, pyav decoding), iterated through a DataLoader;
5. LeRobot's ACT and Diffusion policies built by `make_policy` from the export's metadata, and one
   training forward (loss) on a batch through LeRobot's own pre-processor.

A check whose library is missing prints SKIP; the exit status is 1 if any check that ran failed.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHECKS: dict[str, str] = {
    "robomimic get_dataset_info.py": """
        import runpy, sys
        sys.argv = ["get_dataset_info.py", "--dataset", FILE]
        runpy.run_module("robomimic.scripts.get_dataset_info", run_name="__main__")
    """,
    "robomimic env type from env_args": """
        import robomimic.utils.env_utils as EnvUtils, robomimic.utils.file_utils as FileUtils
        meta = FileUtils.get_env_metadata_from_dataset(dataset_path=FILE)
        print("env_meta", meta, "-> env type", EnvUtils.get_env_type(env_meta=meta))
    """,
    "robomimic SequenceDataset as train.py builds it": """
        import torch
        from robomimic.config import config_factory
        import robomimic.utils.obs_utils as ObsUtils, robomimic.utils.file_utils as FileUtils
        import robomimic.utils.train_utils as TrainUtils
        config = config_factory("bc")
        with config.unlocked():
            config.train.data = FILE
            config.train.seq_length = 10
            config.train.hdf5_filter_key = None
            config.observation.modalities.obs.low_dim = ["robot0_eef_pos", "robot0_eef_quat",
                                                         "robot0_gripper_qpos", "object"]
            config.observation.modalities.obs.rgb = ["front_image", "wrist_image"]
        ObsUtils.initialize_obs_utils_with_config(config)
        meta = FileUtils.get_shape_metadata_from_dataset(dataset_path=FILE, all_obs_keys=config.all_obs_keys)
        trainset, _ = TrainUtils.load_data_for_training(config, obs_keys=meta["all_obs_keys"])
        loader = torch.utils.data.DataLoader(trainset, batch_size=8, shuffle=True)
        batch = next(iter(loader))
        print("len", len(trainset), "shapes",
              {k: tuple(v.shape) for k, v in batch["obs"].items()}, "actions", tuple(batch["actions"].shape))
    """,
    "LeRobotDataset load + iterate": """
        import os, torch
        os.environ["HF_HUB_OFFLINE"] = "1"
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
        ds = LeRobotDataset("cobalt/lift", root=EXPORT, video_backend="pyav")
        n = 0
        for batch in torch.utils.data.DataLoader(ds, batch_size=16):
            n += len(batch["index"])
        print("episodes", ds.meta.total_episodes, "frames", len(ds), "iterated", n, "robot_type",
              ds.meta.robot_type, "task", repr(batch["task"][0]))
        print("keys", sorted(k for k in batch if k.startswith(("observation", "action"))))
        print("shapes", {k: tuple(batch[k].shape) for k in batch if k.startswith("observation")})
        assert n == len(ds)
    """,
    "LeRobot ACT make_policy + training forward": """
        from lerobot.policies.act.configuration_act import ACTConfig
        run(ACTConfig(chunk_size=10, n_action_steps=10, device="cpu", push_to_hub=False,
                      pretrained_backbone_weights=None),  # no download: this machine is offline
            {"action": [i / META.fps for i in range(10)]})
    """,
    "LeRobot Diffusion make_policy + training forward": """
        from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
        cfg = DiffusionConfig(n_obs_steps=2, horizon=16, n_action_steps=8, device="cpu", push_to_hub=False)
        obs = [-1 / META.fps, 0.0]
        run(cfg, {"observation.state": obs, "observation.environment_state": obs,
                  "observation.images.front": obs, "observation.images.wrist": obs,
                  "action": [i / META.fps for i in range(-1, 15)]})
    """,
}


POLICY_PRELUDE = """
import os, torch
os.environ["HF_HUB_OFFLINE"] = "1"
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.policies.factory import make_policy, make_pre_post_processors
META = LeRobotDatasetMetadata("cobalt/lift", root=EXPORT)

def run(cfg, delta_timestamps):
    policy = make_policy(cfg, ds_meta=META)
    ds = LeRobotDataset("cobalt/lift", root=EXPORT, video_backend="pyav", delta_timestamps=delta_timestamps)
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4, shuffle=True)))
    pre, _ = make_pre_post_processors(cfg, dataset_stats=META.stats)
    loss, _ = policy.forward(pre(batch))
    print(type(policy).__name__, "inputs", sorted(cfg.input_features), "loss", round(float(loss), 4))
"""


def make_dataset(work: Path, demos: int, steps: int) -> tuple[Path, Path]:
    from tests.sim_recording import record_episodes
    from worker.rerender import render_file

    record_episodes(work, n=demos, steps=steps)
    path = work / "lift-test.hdf5"
    render_file(path, ["front", "wrist"], (84, 84), processes=1, progress=False)
    export = work / "lerobot"
    out = subprocess.run(
        [sys.executable, "-m", "cobalt.cli", "data", "export", str(path), "--out", str(export)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    if out.returncode:
        raise SystemExit(out.stdout + out.stderr)
    return path, export


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--compat-python", default=str(ROOT / ".venv-compat" / "bin" / "python"))
    ap.add_argument("--demos", type=int, default=4)
    ap.add_argument("--steps", type=int, default=40)
    args = ap.parse_args(argv)
    py = args.compat_python
    work = Path(tempfile.mkdtemp(prefix="cobalt-compat-"))
    t0 = time.time()
    path, export = make_dataset(work, args.demos, args.steps)
    print(f"dataset: {args.demos} demos x {args.steps} steps, front+wrist 84x84, in {time.time() - t0:.1f} s")
    if not Path(py).exists():
        print(f"SKIP all: {py} not found (see the docstring for how to make it)")
        return 0
    probe = (
        "import importlib.metadata as m\n"
        "for p in ('robomimic', 'lerobot', 'torch'):\n"
        "    try: print(p, m.version(p))\n"
        "    except m.PackageNotFoundError: print(p, 'missing')"
    )
    out = subprocess.run([py, "-c", probe], capture_output=True, text=True).stdout
    versions = dict(line.split() for line in out.splitlines() if line.strip())
    print("versions:", ", ".join(f"{k} {v}" for k, v in versions.items()))
    failed = 0
    for name, body in CHECKS.items():
        lib = "lerobot" if "LeRobot" in name else "robomimic"
        if versions.get(lib, "missing") == "missing":
            print(f"SKIP {name}: {lib} not installed")
            continue
        code = f"FILE = {str(path)!r}\nEXPORT = {str(export)!r}\n"
        if "policy" in name:
            code += POLICY_PRELUDE
        code += textwrap.dedent(body)
        t = time.time()
        res = subprocess.run(
            [py, "-c", code],
            capture_output=True,
            text=True,
            timeout=900,
            cwd=work,
            env={**os.environ, "MUJOCO_GL": "egl"},
        )
        status = "PASS" if res.returncode == 0 else "FAIL"
        failed += res.returncode != 0
        print(f"\n{status} {name} ({time.time() - t:.1f} s)")
        text = (res.stdout + (res.stderr if res.returncode else "")).strip().splitlines()
        for line in text[-25:]:
            print("    " + line[:220])
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
