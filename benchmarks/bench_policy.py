"""The policy loop end to end: collect expert demos through the gateway, filter, train BC-RNN, evaluate.

1. A real platform on this machine (redis-server, one worker with `--slots` slots, recording on, the
   open-mode gateway); `--slots` scripted experts (`task.expert(seed=i)`) drive sessions through the
   client protocol until `--demos` demos are recorded.
2. The paper's filter, with `dataset.filtering`: success, then path length ≤ its p50 among those.
3. robomimic's own `train.py` (through `python -m worker.robomimic_env train`), BC-RNN low-dim with
   the robomimic paper's hyper-parameters by default (RNN 2x400, seq 10, GMM, lr 1e-4, batch 100,
   obs eef pos/quat, gripper qpos, object). Epochs are bounded (`--epochs` x `--steps-per-epoch`;
   the paper trains 2000 x 100) and so is the time (`--train-minutes`). With `--save-every n`,
   every n-th epoch is checkpointed and rolled out in our env (`--train-rollouts` episodes).
4. robomimic's own `run_trained_agent.py` on the checkpoint whose train-time rollouts did best
   (ties: the later; without rollouts: the last): `--rollouts` episodes in our env.

Prints progress and a table next to the paper's, writes the training curve (loss and rollout
success per checkpoint) as PNG and a JSON summary. Needs the robomimic extra: run it with the
robomimic venv, e.g. the run in docs/benchmarks.md:

    .venv-rl/bin/python -m benchmarks.bench_policy --task lift --demos 200 --no-gmm --rnn-hidden 128 \
        --lr 1e-3 --epochs 300 --save-every 20 --train-rollouts 10 --train-minutes 20 --horizon 150
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

import redis

from dataset import filtering
from dataset.robomimic import read_demo_infos
from protocol.keys import PoolKeys
from protocol.local import free_port, redis_server_argv
from protocol.registry import Registry
from worker.experts.ws import GatewayClient
from worker.tasks import get_task

ROOT = Path(__file__).resolve().parent.parent
PAPER = {("lift", "BC-RNN"): 1.00}  # the paper's Lift results: BC-RNN 1.00 (Diffusion 1.00, ACT 0.88)
SHOWN = ("Train Epoch", "Epoch ", "Average Rollout")  # robomimic output lines echoed as progress
OBS_KEYS = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


# ---------------------------------------------------------------- 1. collect


def _wait(cond: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if cond():
                return
        except Exception:  # not up yet
            pass
        time.sleep(0.2)
    raise RuntimeError(f"timed out waiting for {what}")


def _healthy(url: str) -> bool:
    with urllib.request.urlopen(url, timeout=1) as resp:
        return resp.status == 200


async def _drive(url: str, task: str, demos: int, slots: int) -> list[Any]:
    spec = get_task(task)
    done: list[Any] = []
    seeds = iter(range(demos))

    async def session() -> None:
        client = await GatewayClient.open(url, task)
        try:
            for seed in seeds:
                r = await client.episode(spec.expert(seed=seed))
                done.append(r)
                if len(done) % 10 == 0 or len(done) == demos:
                    ok = sum(x.success for x in done)
                    log(f"collected {len(done)}/{demos} demos ({ok} successful)")
        finally:
            await client.close()

    await asyncio.gather(*(session() for _ in range(slots)))
    return done


def collect(task: str, demos: int, slots: int, data_dir: Path) -> Path:
    """Run the platform, let `slots` experts record `demos` episodes, stop it; returns the HDF5 path."""
    work = Path(tempfile.mkdtemp(prefix="cobalt-bench-policy-"))
    port, gw_port = free_port(), free_port()
    procs: list[subprocess.Popen[bytes]] = []
    env = {
        **os.environ,
        "COBALT_REDIS_URL": f"redis://127.0.0.1:{port}/0",
        "COBALT_DATA_DIR": str(data_dir),
        "COBALT_RUN": "bench",
        "COBALT_SECRET": "bench-secret-not-for-production",
        "PYTHONPATH": str(ROOT),
    }
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    try:
        procs.append(subprocess.Popen(redis_server_argv(port, str(work)), **quiet))
        _wait(lambda: redis.Redis(port=port).ping(), 20, "redis")
        worker = [sys.executable, "-m", "worker", "--task", task, "--slots", str(slots), "--threads", "1"]
        procs.append(subprocess.Popen(worker, env=env, cwd=ROOT, **quiet))
        registry, pool = Registry(redis.Redis(port=port)), PoolKeys(task, "local")
        _wait(lambda: any(w.alive for w in registry.status(pool).workers), 60, "the worker's slots")
        gateway = [sys.executable, "-m", "gateway", "--port", str(gw_port), "--open"]  # reads the catalog
        procs.append(subprocess.Popen(gateway, env=env, cwd=ROOT, **quiet))
        _wait(lambda: _healthy(f"http://127.0.0.1:{gw_port}/healthz"), 60, "gateway")
        asyncio.run(_drive(f"ws://127.0.0.1:{gw_port}/ws", task, demos, slots))
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
        shutil.rmtree(work, ignore_errors=True)
    return data_dir / f"{task}-bench.hdf5"


# ---------------------------------------------------------------- 3. train


def bc_rnn_config(
    data: Path,
    out: Path,
    epochs: int,
    steps: int,
    rollouts: int,
    horizon: int,
    hidden: int = 400,
    lr: float = 1e-4,
    save_every: int | None = None,
    gmm: bool = True,
    rnn: bool = True,
    batch_size: int = 100,
    normalize_obs: bool = False,
) -> dict:
    """robomimic's BC config with the paper's BC-RNN low-dim settings (generate_paper_configs.py);
    `hidden` (the paper: 400) sizes the LSTM, whose cost grows with its square; `lr` (the paper:
    1e-4) is worth raising when the step budget is a few thousand instead of 200k. With `save_every`,
    train.py checkpoints every that many epochs and rolls each checkpoint out (`rollouts` episodes),
    so `best_checkpoint` can pick the best epoch. `rnn=False` gives plain BC (an MLP 2x`hidden`)."""
    from robomimic.config import config_factory

    config = config_factory("bc")
    with config.values_unlocked():
        config.experiment.name = "bc_rnn_lowdim" if rnn else "bc_lowdim"
        config.experiment.validate = False
        config.experiment.epoch_every_n_steps = steps
        config.experiment.logging.log_tb = False
        config.experiment.render_video = False  # rollouts without 512² video frames
        config.experiment.save.enabled = True
        config.experiment.save.every_n_epochs = save_every or epochs
        config.experiment.save.on_best_rollout_success_rate = False
        config.experiment.rollout.enabled = True
        config.experiment.rollout.n = rollouts
        config.experiment.rollout.horizon = horizon
        # at every checkpoint (else once after the last epoch)
        config.experiment.rollout.rate = save_every or epochs
        config.experiment.rollout.warmstart = 0
        config.train.data = str(data)
        config.train.output_dir = str(out)
        config.train.hdf5_filter_key = "paper"
        # zero mean, unit std per obs dimension (stats stored in the checkpoint for rollouts): raw
        # positions in metres make the mm between fingers and cube a 1e-3 input difference
        config.train.hdf5_normalize_obs = normalize_obs
        config.train.num_epochs = epochs
        config.train.batch_size = batch_size  # the paper: 100
        config.train.seq_length = 10
        config.train.seed = 1
        config.algo.optim_params.policy.learning_rate.initial = lr
        config.algo.actor_layer_dims = [] if rnn else [hidden, hidden]
        config.algo.gmm.enabled = gmm  # the paper: on; off gives an L2 BC-RNN
        config.algo.rnn.enabled = rnn
        config.algo.rnn.horizon = 10
        config.algo.rnn.hidden_dim = hidden
        config.algo.rnn.num_layers = 2
        config.observation.modalities.obs.low_dim = OBS_KEYS
        config.observation.modalities.obs.rgb = []
    return json.loads(config.dump())


def robomimic(args: list[str], log_path: Path, threads: int = 1, budget_s: float | None = None) -> str:
    """One of robomimic's scripts with our envs registered; output teed to `log_path`.

    torch gets `threads` intra-op threads: on a small shared machine one thread per process is
    several times faster than torch's default of one per core (its threads spin against the load).
    With `budget_s`, the script is stopped (SIGTERM) when that much time has passed: for train.py,
    the last checkpoint it saved is the result.
    """
    cmd = [sys.executable, "-u", "-m", "worker.robomimic_env", *args]
    env = {
        **os.environ,
        "OMP_NUM_THREADS": str(threads),
        "MKL_NUM_THREADS": str(threads),
        "COBALT_TORCH_THREADS": str(threads),  # robomimic's train.py would set 2
    }
    lines = []
    with subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    ) as p:
        assert p.stdout is not None
        timer = threading.Timer(budget_s, p.terminate) if budget_s else None
        if timer is not None:
            timer.start()
        with log_path.open("w") as f:
            for line in p.stdout:
                f.write(line)
                lines.append(line)
                if (
                    line.startswith(("Train Epoch", "Epoch ", "Average Rollout", "saved"))
                    or "Success_Rate" in line
                ):
                    print("   " + line.rstrip(), flush=True)
    out = "".join(lines)
    stopped = timer is not None and not timer.is_alive()
    if timer is not None:
        timer.cancel()
    if stopped:
        print(f"   (stopped after the {budget_s:.0f} s budget)", flush=True)
    elif p.returncode != 0:
        raise RuntimeError(
            f"{' '.join(args[:1])} failed (exit {p.returncode}); see {log_path}\n{out[-3000:]}"
        )
    return out


def json_after(text: str, marker: str) -> list[dict]:
    """Every JSON object printed right after a line starting with `marker`."""
    out, dec = [], json.JSONDecoder()
    for m in re.finditer(re.escape(marker) + r"[^\n]*\n", text):
        rest = text[m.end() :]
        start = rest.find("{")
        if start >= 0:
            with contextlib.suppress(json.JSONDecodeError):
                out.append(dec.raw_decode(rest[start:])[0])
    return out


def checkpoint_epoch(path: Path) -> int:
    """The epoch of a robomimic checkpoint (`model_epoch_30.pth`, `model_epoch_30_lift_success_0.9.pth`)."""
    m = re.match(r"model_epoch_(\d+)", path.name)
    if m is None:
        raise ValueError(f"not a robomimic checkpoint name: {path.name}")
    return int(m.group(1))


def rollout_scores(train_log: str) -> dict[int, float]:
    """Epoch -> success rate of train.py's own rollouts at that epoch."""
    scores = {}
    for m in re.finditer(r"^Epoch (\d+) Rollouts took", train_log, flags=re.MULTILINE):
        found = json_after(train_log[m.start() :], "Epoch ")
        if found and "Success_Rate" in found[0]:
            scores[int(m.group(1))] = float(found[0]["Success_Rate"])
    return scores


def best_checkpoint(ckpts: list[Path], scores: dict[int, float]) -> Path:
    """The checkpoint whose train-time rollouts succeeded most often; ties go to the later epoch
    (trained longer); without any score, the last one."""
    if not ckpts:
        raise ValueError("no checkpoints")
    return max(ckpts, key=lambda c: (scores.get(checkpoint_epoch(c), -1.0), checkpoint_epoch(c)))


def plot_curve(
    losses: list[float], path: Path, title: str, scores: dict[int, float] | None = None, chosen: int = 0
) -> None:
    """Training loss per epoch and, on a second axis, train.py's rollout success at each checkpoint."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    ax.plot(range(1, len(losses) + 1), losses, color="tab:blue", label="training loss")
    ax.set_xlabel("epoch")
    ax.set_ylabel("training loss", color="tab:blue")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if scores:
        ax2 = ax.twinx()
        epochs = sorted(scores)
        ax2.plot(epochs, [scores[e] for e in epochs], "o-", color="tab:green", label="rollout success")
        if chosen in scores:
            ax2.plot([chosen], [scores[chosen]], "*", ms=14, color="tab:red", label="evaluated checkpoint")
        ax2.set_ylim(-0.05, 1.05)
        ax2.set_ylabel("train.py rollout success", color="tab:green")
        ax2.legend(loc="center right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="lift")
    ap.add_argument("--demos", type=int, default=40, help="expert demos to record through the gateway")
    ap.add_argument("--slots", type=int, default=4, help="concurrent expert sessions (worker slots)")
    ap.add_argument("--epochs", type=int, default=60)
    ap.add_argument("--steps-per-epoch", type=int, default=50)
    ap.add_argument("--rollouts", type=int, default=50, help="evaluation rollouts (run_trained_agent)")
    ap.add_argument("--train-rollouts", type=int, default=5, help="train.py's own rollouts at the end")
    ap.add_argument("--horizon", type=int, default=300)
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench"), help="where the PNG and JSON go")
    ap.add_argument("--work", help="keep the data and run here (default: a temporary directory)")
    ap.add_argument("--data", help="skip collecting: use this recorded file (a previous run's)")
    ap.add_argument("--torch-threads", type=int, default=1)
    ap.add_argument("--batch-size", type=int, default=100, help="(the paper: 100)")
    ap.add_argument("--normalize-obs", action="store_true", help="normalize observations (the paper: off)")
    ap.add_argument("--rnn-hidden", type=int, default=400, help="LSTM width (the paper: 400)")
    ap.add_argument("--no-gmm", action="store_true", help="L2 action head instead of the paper's GMM")
    ap.add_argument("--bc", action="store_true", help="plain BC (MLP 2x--rnn-hidden) instead of BC-RNN")
    ap.add_argument("--lr", type=float, default=1e-4, help="learning rate (the paper: 1e-4)")
    ap.add_argument("--save-every", type=int, help="also checkpoint every n epochs")
    ap.add_argument(
        "--train-minutes", type=float, help="stop train.py after this long and use its last checkpoint"
    )
    args = ap.parse_args(argv)

    work = Path(args.work or tempfile.mkdtemp(prefix="cobalt-policy-"))
    work.mkdir(parents=True, exist_ok=True)
    walls: dict[str, float] = {}
    t0 = time.monotonic()

    if args.data:
        data = Path(args.data)
        log(f"1/4 using the demos recorded in {data}")
    else:
        log(
            f"1/4 collecting {args.demos} {args.task} expert demos through the gateway"
            f" ({args.slots} sessions)"
        )
        data = collect(args.task, args.demos, args.slots, work / "data")
    walls["collect"] = time.monotonic() - t0

    t = time.monotonic()
    kept = filtering.apply_filter(str(data), "paper", ["success", "path_length_m<=p50"], progress=None)
    infos = read_demo_infos(data)
    ok = sum(bool(i.attrs.get("success")) for i in infos)
    log(f"2/4 filter: {len(infos)} demos, {ok} successful, {len(kept)} kept (success and path ≤ p50)")
    walls["filter"] = time.monotonic() - t

    t = time.monotonic()
    # a fresh directory per run: train.py asks on stdin before it overwrites an experiment's
    runs = work / time.strftime("runs-%Y%m%d-%H%M%S")
    cfg = bc_rnn_config(
        data,
        runs,
        args.epochs,
        args.steps_per_epoch,
        args.train_rollouts,
        args.horizon,
        hidden=args.rnn_hidden,
        lr=args.lr,
        save_every=args.save_every,
        gmm=not args.no_gmm,
        rnn=not args.bc,
        batch_size=args.batch_size,
        normalize_obs=args.normalize_obs,
    )
    # what robomimic will be told (the table reports these, not the flags)
    hidden = cfg["algo"]["rnn"]["hidden_dim"] if not args.bc else cfg["algo"]["actor_layer_dims"][0]
    algo = "BC" if args.bc else "BC-RNN"
    net = f"MLP 2x{hidden}" if args.bc else f"LSTM 2x{hidden}"
    lr = cfg["algo"]["optim_params"]["policy"]["learning_rate"]["initial"]
    head = "GMM" if cfg["algo"]["gmm"]["enabled"] else "L2"
    if cfg["train"]["hdf5_normalize_obs"]:
        net += ", obs normalized"
    (work / "bc_rnn.json").write_text(json.dumps(cfg, indent=2))
    log(
        f"3/4 robomimic train.py: {algo} low-dim ({net}, {head}), "
        f"{args.epochs} epochs x {args.steps_per_epoch} steps"
    )
    budget = args.train_minutes * 60 if args.train_minutes else None
    out = robomimic(
        ["train", "--config", str(work / "bc_rnn.json")], work / "train.log", args.torch_threads, budget
    )
    losses = [e["Loss"] for e in json_after(out, "Train Epoch")]
    train_rollouts = json_after(out, "Env: ")
    walls["train"] = time.monotonic() - t
    ckpts = sorted(runs.rglob("model_epoch_*.pth"), key=checkpoint_epoch)
    if not ckpts:
        raise RuntimeError(f"no checkpoint written; see {work / 'train.log'}")
    scores = rollout_scores(out)
    ckpt = best_checkpoint(ckpts, scores)
    if scores:
        log(
            "   train.py's rollouts: "
            + ", ".join(f"epoch {e} {r:.2f}" for e, r in sorted(scores.items()))
            + f"; evaluating epoch {checkpoint_epoch(ckpt)}"
        )

    t = time.monotonic()
    log(f"4/4 robomimic run_trained_agent.py: {args.rollouts} rollouts, horizon {args.horizon}")
    res = robomimic(
        [
            "run_trained_agent",
            "--agent",
            str(ckpt),
            "--n_rollouts",
            str(args.rollouts),
            "--horizon",
            str(args.horizon),
            "--seed",
            "0",
        ],
        work / "eval.log",
        args.torch_threads,
    )
    stats = json_after(res, "Average Rollout Stats")[-1]
    walls["evaluate"] = time.monotonic() - t
    walls["total"] = time.monotonic() - t0

    out_dir = Path(args.out)
    name = f"policy_{args.task}_{algo.lower().replace('-', '_')}{'' if head == 'GMM' else '_l2'}"
    name += "_norm" if cfg["train"]["hdf5_normalize_obs"] else ""
    png = out_dir / f"{name}.png"
    title = f"{args.task}: {algo} ({net}, {head}) on {len(kept)} filtered expert demos"
    plot_curve(losses, png, title, scores, checkpoint_epoch(ckpt))
    paper = PAPER.get((args.task, algo))
    summary = {
        "task": args.task,
        "demos": len(infos),
        "successful": ok,
        "kept": len(kept),
        "epochs": args.epochs,
        "steps_per_epoch": args.steps_per_epoch,
        "batch_size": cfg["train"]["batch_size"],
        "policy": algo,
        "network": net,
        "epochs_trained": len(losses),
        "lr": lr,
        "head": head,
        "normalize_obs": cfg["train"]["hdf5_normalize_obs"],
        "final_loss": losses[-1] if losses else None,
        "train_rollouts": train_rollouts[-1] if train_rollouts else None,
        "eval": stats,
        "paper_success": paper,
        "wall_s": {k: round(v, 1) for k, v in walls.items()},
        "checkpoint": str(ckpt),
        "checkpoint_epoch": checkpoint_epoch(ckpt),
        "train_rollout_success": {str(e): r for e, r in sorted(scores.items())},
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    (out_dir / f"{name}.json").write_text(json.dumps(summary, indent=2))

    sr = float(stats["Success_Rate"])
    print()
    print("| task | policy | demos (successful / kept) | training | rollouts | success (Cobalt) | paper |")
    print("|---|---|---|---|---|---|---|")
    print(
        f"| {args.task} | {algo} low-dim, {net}, {head} | {len(infos)} ({ok} / {len(kept)}) | "
        f"{len(losses)} x {args.steps_per_epoch} steps, batch {cfg['train']['batch_size']}, lr {lr:g}; epoch "
        f"{checkpoint_epoch(ckpt)} evaluated | "
        f"{int(stats['Num_Success'])}/{args.rollouts} | "
        f"**{sr:.2f}** | {paper if paper is not None else '-'} |"
    )
    print()
    print("wall time (s): " + ", ".join(f"{k} {v:.0f}" for k, v in walls.items()))
    print(f"training curve: {png}")
    print(f"work dir: {work}")


if __name__ == "__main__":
    main()
