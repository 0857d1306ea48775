"""LeRobot ACT on the LeRobot export, trained on CPU with LeRobot's own code, evaluated in our gym env.

1. Demos: `--data FILE` (copied: the filter writes a mask), else `--demos` expert demos collected
   through the gateway with bench_policy's own step 1 (`bench_policy.collect`).
2. The paper's filter (success, then path length ≤ its p50), as bench_policy does.
3. `dataset.lerobot.export_lerobot` of the kept demos: `observation.state` (eef pos, eef quat,
   gripper qpos: BC-RNN's low-dim keys) and `observation.environment_state` (`object`), no images.
4. LeRobot ACT (state-only) built by LeRobot (`make_policy` from the export's metadata,
   `make_pre_post_processors` with the export's stats: mean/std normalisation in and out, the
   policy's optimizer preset through `make_optimizer_and_scheduler`, `make_dataset` with the
   policy's action chunk as `delta_timestamps`, `EpisodeAwareSampler`) and stepped by
   `lerobot_train.update_policy` (LeRobot's training step, on an Accelerator forced to CPU), for
   `--steps` steps or `--train-minutes` of training, whichever ends first. One torch thread.
5. `--rollouts` episodes of `cobalt/Lift-v0` (seeds 0..n-1, horizon `--horizon`): the env's obs
   become the policy's features through `dataset.lerobot.lerobot_observation` (the export's own
   layout), the preprocessor normalises them, `policy.select_action` gives an action (ACT runs its
   chunk for `n_action_steps` steps), the postprocessor un-normalises it, and it is clipped to the
   env's action box. With `--eval-every n`, `--train-rollouts` episodes every n steps as well
   (not counted in the training time).

Prints progress and a table next to the paper's (ACT 0.88 on Lift); writes loss/success PNG and JSON.
Needs lerobot: its own venv (the `lerobot` extra; see docs/policy.md), e.g.

    nice -n 10 .venv-lerobot/bin/python -m benchmarks.bench_lerobot --data lift-200.hdf5 --train-minutes 15
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from dataset import filtering
from dataset.lerobot import ENVIRONMENT_STATE, export_lerobot, lerobot_observation
from dataset.robomimic import read_demo_infos

ROOT = Path(__file__).resolve().parent.parent
PAPER = {("lift", "ACT"): 0.88}  # the paper's Lift table (BC-RNN 1.00, Diffusion Policy 1.00, ACT 0.88)
STATE_KEYS = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"]
ENV_KEYS = ["object"]
REPO_ID = "cobalt/lift"


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def act_config(args: argparse.Namespace) -> Any:
    from lerobot.policies.act.configuration_act import ACTConfig

    return ACTConfig(
        chunk_size=args.chunk,
        n_action_steps=args.action_steps,
        dim_model=args.dim,
        dim_feedforward=4 * args.dim,
        n_encoder_layers=args.layers,
        n_decoder_layers=1,
        n_vae_encoder_layers=args.layers,
        optimizer_lr=args.lr,
        device="cpu",
        push_to_hub=False,
        pretrained_backbone_weights=None,  # no image features, and this machine is offline
    )


class Trainer:
    """LeRobot's pieces, assembled as `lerobot_train.train` assembles them, stepped one at a time."""

    def __init__(self, export: Path, args: argparse.Namespace, out: Path) -> None:
        import torch
        from accelerate import Accelerator
        from lerobot.configs.default import DatasetConfig
        from lerobot.configs.train import TrainPipelineConfig
        from lerobot.datasets.factory import make_dataset
        from lerobot.datasets.sampler import EpisodeAwareSampler
        from lerobot.optim.factory import make_optimizer_and_scheduler
        from lerobot.policies.factory import make_policy, make_pre_post_processors
        from lerobot.utils.logging_utils import AverageMeter, MetricsTracker

        policy_cfg = act_config(args)
        self.cfg = TrainPipelineConfig(
            dataset=DatasetConfig(repo_id=REPO_ID, root=str(export), video_backend="pyav"),
            policy=policy_cfg,
            output_dir=out,
            steps=args.steps,
            batch_size=args.batch_size,
            num_workers=0,
            eval_freq=0,
            seed=0,
        )
        self.cfg.optimizer = policy_cfg.get_optimizer_preset()  # what TrainPipelineConfig.validate() sets
        self.cfg.scheduler = policy_cfg.get_scheduler_preset()
        self.dataset = make_dataset(self.cfg)
        self.policy = make_policy(cfg=policy_cfg, ds_meta=self.dataset.meta)
        self.pre, self.post = make_pre_post_processors(policy_cfg, dataset_stats=self.dataset.meta.stats)
        self.optimizer, self.scheduler = make_optimizer_and_scheduler(self.cfg, self.policy)
        self.accelerator = Accelerator(step_scheduler_with_optimizer=False, cpu=True)
        sampler = EpisodeAwareSampler(
            self.dataset.meta.episodes["dataset_from_index"],
            self.dataset.meta.episodes["dataset_to_index"],
            drop_n_last_frames=getattr(policy_cfg, "drop_n_last_frames", 0),
            shuffle=True,
        )
        loader = torch.utils.data.DataLoader(self.dataset, batch_size=args.batch_size, sampler=sampler)
        self.policy, self.optimizer, loader = self.accelerator.prepare(self.policy, self.optimizer, loader)
        self.loader, self._it = loader, iter(loader)
        meters = {
            k: AverageMeter(k, ":.3f") for k in ("loss", "grad_norm", "lr", "update_s", "dataloading_s")
        }
        self.tracker = MetricsTracker(
            args.batch_size,
            self.dataset.num_frames,
            self.dataset.num_episodes,
            meters,
            accelerator=self.accelerator,
        )
        self.params = sum(p.numel() for p in self.policy.parameters())

    def step(self) -> float:
        from lerobot.scripts.lerobot_train import update_policy

        try:
            batch = next(self._it)
        except StopIteration:
            self._it = iter(self.loader)
            batch = next(self._it)
        self.tracker, _ = update_policy(
            self.tracker,
            self.policy,
            self.pre(batch),
            self.optimizer,
            self.cfg.optimizer.grad_clip_norm,
            accelerator=self.accelerator,
            lr_scheduler=self.scheduler,
        )
        return float(self.tracker.loss.val)

    def save(self, path: Path) -> None:
        self.policy.save_pretrained(path)
        self.pre.save_pretrained(path)
        self.post.save_pretrained(path)


def rollouts(trainer: Trainer, task: str, n: int, horizon: int, seed0: int = 0) -> dict[str, Any]:
    """n episodes of our env driven by the policy; success = the env's success at any step."""
    import torch

    from worker.gym_env import CobaltEnv

    policy = trainer.policy
    policy.eval()
    env = CobaltEnv(task)
    lo, hi = env.action_space.low, env.action_space.high
    successes, lengths = [], []
    try:
        for i in range(n):
            obs, _ = env.reset(seed=seed0 + i)
            policy.reset()  # drops the action queue of the previous episode
            ok, t = False, 0
            for t in range(1, horizon + 1):  # noqa: B007 (t is the episode length after the loop)
                feats = lerobot_observation({k: v[None] for k, v in obs.items()}, STATE_KEYS, ENV_KEYS)
                batch = {k: torch.from_numpy(v) for k, v in feats.items()}
                with torch.inference_mode():
                    action = trainer.post(policy.select_action(trainer.pre(batch)))
                a = np.clip(action.reshape(-1).cpu().numpy().astype(float), lo, hi)
                obs, _, _, _, info = env.step(a)
                if info["success"]:
                    ok = True
                    break
            successes.append(ok)
            lengths.append(t)
    finally:
        env.close()
        policy.train()
    k = sum(successes)
    return {
        "n": n,
        "success": k,
        "success_rate": k / n if n else 0.0,
        "mean_length_success": float(np.mean([x for x, s in zip(lengths, successes, strict=True) if s]))
        if k
        else None,
    }


def plot(
    losses: list[float], evals: dict[int, float], final: tuple[int, float], path: Path, title: str
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    steps = np.arange(1, len(losses) + 1)
    ax.plot(steps, losses, color="tab:blue", alpha=0.3, lw=0.8)
    w = max(1, len(losses) // 50)
    if len(losses) >= w:
        smooth = np.convolve(losses, np.ones(w) / w, mode="valid")
        ax.plot(steps[w - 1 :], smooth, color="tab:blue", label=f"training loss ({w}-step mean)")
    ax.set_yscale("log")
    ax.set_xlabel("training step")
    ax.set_ylabel("ACT loss (L1 + KL)", color="tab:blue")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    if evals:
        xs = sorted(evals)
        ax2.plot(xs, [evals[x] for x in xs], "o-", color="tab:green", label="rollout success (few)")
    ax2.plot([final[0]], [final[1]], "*", ms=14, color="tab:red", label="evaluation rollouts")
    ax2.set_ylim(-0.05, 1.05)
    ax2.set_ylabel("success rate", color="tab:green")
    ax2.legend(loc="center right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="lift")
    ap.add_argument("--data", help="a recorded robomimic file (copied); default: collect --demos")
    ap.add_argument("--demos", type=int, default=200, help="expert demos to collect without --data")
    ap.add_argument("--slots", type=int, default=4)
    ap.add_argument("--steps", type=int, default=100_000, help="training steps (bounded by --train-minutes)")
    ap.add_argument("--train-minutes", type=float, default=15.0)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--lr", type=float, default=1e-4, help="(LeRobot's ACT default: 1e-5)")
    ap.add_argument("--chunk", type=int, default=20, help="ACT chunk_size (LeRobot default 100)")
    ap.add_argument("--action-steps", type=int, default=10, help="n_action_steps run per chunk")
    ap.add_argument("--dim", type=int, default=256, help="dim_model (LeRobot default 512; ff = 4 x dim)")
    ap.add_argument("--layers", type=int, default=2, help="encoder and VAE-encoder layers (default 4)")
    ap.add_argument("--rollouts", type=int, default=50)
    ap.add_argument("--horizon", type=int, default=150)
    ap.add_argument("--eval-every", type=int, default=0, help="also --train-rollouts episodes every n steps")
    ap.add_argument("--train-rollouts", type=int, default=5)
    ap.add_argument("--torch-threads", type=int, default=1)
    ap.add_argument(
        "--work", help="keep the data, export and checkpoint here (default: a temporary directory)"
    )
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench"), help="where the PNG and JSON go")
    args = ap.parse_args(argv)

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import torch

    torch.set_num_threads(args.torch_threads)
    torch.manual_seed(0)
    work = Path(args.work or tempfile.mkdtemp(prefix="cobalt-lerobot-"))
    work.mkdir(parents=True, exist_ok=True)
    walls: dict[str, float] = {}
    t0 = time.monotonic()

    data = work / f"{args.task}-demos.hdf5"
    if args.data:
        shutil.copyfile(args.data, data)
        log(f"1/5 using the demos recorded in {args.data} (copied to {data})")
    else:
        from benchmarks.bench_policy import collect

        log(
            f"1/5 collecting {args.demos} {args.task} expert demos through the gateway"
            f" ({args.slots} sessions)"
        )
        shutil.move(collect(args.task, args.demos, args.slots, work / "data"), data)
    walls["collect"] = time.monotonic() - t0

    kept = filtering.apply_filter(str(data), "paper", ["success", "path_length_m<=p50"], progress=None)
    infos = read_demo_infos(data)
    ok = sum(bool(i.attrs.get("success")) for i in infos)
    log(f"2/5 filter: {len(infos)} demos, {ok} successful, {len(kept)} kept (success and path ≤ p50)")

    t = time.monotonic()
    export = work / "lerobot"
    shutil.rmtree(export, ignore_errors=True)
    info = export_lerobot(
        data, export, mask="paper", state_keys=STATE_KEYS, environment_state_keys=ENV_KEYS, progress=False
    )
    walls["export"] = time.monotonic() - t
    feats = info["features"]
    log(
        f"3/5 LeRobot v3.0 export: {info['total_episodes']} episodes, {info['total_frames']} frames, "
        f"observation.state {feats['observation.state']['shape']}, "
        f"{ENVIRONMENT_STATE} {feats[ENVIRONMENT_STATE]['shape']}, {info['fps']} fps"
        f" ({walls['export']:.1f} s)"
    )

    trainer = Trainer(export, args, work / "train")
    c = trainer.policy.config
    net = (
        f"ACT dim {c.dim_model}, {c.n_encoder_layers} enc / {c.n_decoder_layers} dec layers, "
        f"chunk {c.chunk_size}, {c.n_action_steps} steps/chunk, VAE {c.use_vae}"
    )
    log(
        f"4/5 LeRobot ACT ({net}; {trainer.params / 1e6:.1f} M params), inputs {sorted(c.input_features)}; "
        f"batch {args.batch_size}, lr {args.lr:g}, up to {args.steps} steps or {args.train_minutes:g} min"
    )
    losses: list[float] = []
    evals: dict[int, float] = {}
    budget = args.train_minutes * 60
    train_s = 0.0
    last_log = time.monotonic()
    while len(losses) < args.steps and train_s < budget:
        s = time.monotonic()
        losses.append(trainer.step())
        train_s += time.monotonic() - s
        step = len(losses)
        if time.monotonic() - last_log > 30:
            last_log = time.monotonic()
            log(
                f"   step {step}, loss {np.mean(losses[-50:]):.4f} (50-step mean), "
                f"{train_s:.0f}/{budget:.0f} s of training, {step / train_s:.1f} steps/s"
            )
        if args.eval_every and step % args.eval_every == 0:
            r = rollouts(trainer, args.task, args.train_rollouts, args.horizon, seed0=10_000)
            evals[step] = r["success_rate"]
            log(f"   step {step}: {r['success']}/{r['n']} rollouts succeed")
    walls["train"] = train_s
    trainer.save(work / "train" / "final")
    log(
        f"   trained {len(losses)} steps in {train_s:.0f} s, final loss {np.mean(losses[-50:]):.4f}; "
        f"saved to {work / 'train' / 'final'}"
    )

    t = time.monotonic()
    log(
        f"5/5 {args.rollouts} rollouts in cobalt/{args.task} (seeds 0..{args.rollouts - 1}),"
        f" horizon {args.horizon}"
    )
    res = rollouts(trainer, args.task, args.rollouts, args.horizon)
    walls["evaluate"] = time.monotonic() - t
    walls["total"] = time.monotonic() - t0

    out = Path(args.out)
    name = f"lerobot_act_{args.task}"
    title = f"{args.task}: LeRobot ACT (state only) on {len(kept)} filtered expert demos, CPU, 1 thread"
    plot(losses, evals, (len(losses), res["success_rate"]), out / f"{name}.png", title)
    paper = PAPER.get((args.task, "ACT"))
    summary = {
        "task": args.task,
        "demos": len(infos),
        "successful": ok,
        "kept": len(kept),
        "frames": info["total_frames"],
        "policy": "LeRobot ACT",
        "network": net,
        "params": trainer.params,
        "inputs": sorted(c.input_features),
        "batch_size": args.batch_size,
        "lr": args.lr,
        "steps": len(losses),
        "final_loss": float(np.mean(losses[-50:])),
        "train_rollout_success": {str(k): v for k, v in sorted(evals.items())},
        "eval": res,
        "horizon": args.horizon,
        "paper_success": paper,
        "wall_s": {k: round(v, 1) for k, v in walls.items()},
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    (out / f"{name}.json").write_text(json.dumps(summary, indent=2))
    print()
    print("| task | policy | demos (successful / kept) | training | rollouts | success (Cobalt) | paper |")
    print("|---|---|---|---|---|---|---|")
    print(
        f"| {args.task} | LeRobot ACT, state + environment_state ({net}) | "
        f"{len(infos)} ({ok} / {len(kept)}) | "
        f"{len(losses)} steps, batch {args.batch_size}, lr {args.lr:g}, {train_s / 60:.1f} min CPU | "
        f"{res['success']}/{res['n']} | **{res['success_rate']:.2f}** | "
        f"{paper if paper is not None else '-'} |"
    )
    print()
    print("wall time (s): " + ", ".join(f"{k} {v:.0f}" for k, v in walls.items()))


if __name__ == "__main__":
    main()
