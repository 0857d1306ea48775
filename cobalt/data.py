"""`cobalt data ...`: pull, statistics, filters, replay checks, rendering and exports of demonstrations.

Every command that reads demos takes an HDF5 file or a storage URL (`s3://bucket/prefix`, `file://…`):
a URL is first pulled, incrementally, into a local cache file (`dataset.storage.cached_pull`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from tqdm import tqdm

from dataset import filtering, robomimic, stats
from dataset.journal import finalize_journals


def add_parser(sub: argparse._SubParsersAction) -> None:
    data = sub.add_parser("data", help="inspect, filter, replay and export demonstrations")
    cmds = data.add_subparsers(dest="action", required=True)

    st = cmds.add_parser("stats", help="demos and hours per task, device, operator; metric plots")
    st.add_argument("files", nargs="+", help="HDF5 files or storage URLs")
    st.add_argument(
        "--by",
        action="append",
        choices=["task", "device", "operator", "region", "end_reason"],
        help="group by (repeatable; default: task, device, operator, end_reason)",
    )
    st.add_argument("--plot", type=Path, help="write metric distributions to this PNG")
    st.add_argument("--json", action="store_true", help="print JSON instead of tables")

    flt = cmds.add_parser(
        "filter",
        help="write mask/<key> with the demos that pass every rule",
        description="Write mask/<key>: the demos that pass every --rule (repeated rules are ANDed, "
        "each applied to what the previous ones passed), or delete a mask with --delete KEY.",
    )
    flt.add_argument("file", help="HDF5 file or storage URL (the mask goes into the local cache)")
    which = flt.add_mutually_exclusive_group(required=True)
    which.add_argument("--key", help="mask name to write, e.g. better")
    which.add_argument("--delete", metavar="KEY", help="remove mask/KEY (demos are never touched)")
    flt.add_argument(
        "--rule",
        action="append",
        help='repeatable, ANDed: e.g. success, not_interrupted, "path_length_m<=p50", "operator==ada", '
        '"end_reason!=reset"',
    )
    flt.add_argument("--base-mask", help="filter only the demos of this mask")

    rp = cmds.add_parser("replay", help="re-simulate every demo; report the largest state divergence")
    rp.add_argument("file", help="HDF5 file or storage URL")
    rp.add_argument("--tolerance", type=float, default=1e-6)
    rp.add_argument(
        "--model",
        choices=["file", "code"],
        default="file",
        help="file: the exact model stored with each demo (default); code: build it from today's task code",
    )

    ex = cmds.add_parser("export", help="export to another framework's dataset format")
    ex.add_argument("files", nargs="+", help="HDF5 files or storage URLs")
    ex.add_argument("--format", choices=["lerobot"], default="lerobot")
    ex.add_argument("--out", type=Path, required=True)
    ex.add_argument("--mask", help="export only the demos of this mask")
    ex.add_argument("--fps", type=int, default=20)
    ex.add_argument("--robot-type", default="panda", help="LeRobot info.json robot_type")
    ex.add_argument(
        "--environment-state",
        default="object",
        help="comma-separated obs keys for observation.environment_state (default: object poses; '' none)",
    )

    rd = cmds.add_parser("render", help="render camera images from the recorded states into obs/<cam>_image")
    rd.add_argument("file", type=Path)
    rd.add_argument("--cameras", help="comma-separated camera names (default: every camera of the model)")
    rd.add_argument("--size", default="84x84", help="WIDTHxHEIGHT (default 84x84)")
    rd.add_argument("--depth", action="store_true", help="also obs/<cam>_depth (float32 metres)")
    rd.add_argument("--processes", type=int, default=0, help="worker processes (default: CPU count)")

    pl = cmds.add_parser("pull", help="merge every episode at a storage URL into one robomimic file")
    pl.add_argument("url", help="s3://bucket/prefix, gs://…, file:///dir, or a local dir/file")
    pl.add_argument("--out", type=Path, required=True)

    fin = cmds.add_parser("finalize", help="turn leftover journals (after a crash) into demos")
    fin.add_argument("journal_dir", type=Path)
    fin.add_argument("file", type=Path)
    fin.add_argument("--task", required=True)


def run(args: argparse.Namespace) -> int:
    return {
        "stats": _stats,
        "filter": _filter,
        "replay": _replay,
        "export": _export,
        "finalize": _finalize,
        "pull": _pull,
        "render": _render,
    }[args.action](args)


def _render(args: argparse.Namespace) -> int:
    from worker.rerender import RenderError, parse_size, render_file

    try:
        cams = [c for c in args.cameras.split(",") if c] if args.cameras else None
        got = render_file(
            args.file,
            cams,
            parse_size(args.size),
            depth=args.depth,
            processes=args.processes or None,
            progress=None,
        )
    except RenderError as exc:
        print(f"cannot render: {exc}", file=sys.stderr)
        return 2
    print(
        f"{args.file}: {got['frames']} frames over {got['demos']} demos, cameras {', '.join(got['cameras'])}"
    )
    return 0


def _local(target: str | Path) -> Path:
    """A local HDF5 path for a file argument; a storage URL is pulled into the cache first."""
    from dataset.storage import cached_pull, is_url

    return cached_pull(str(target), progress=None) if is_url(target) else Path(target)


def _pull(args: argparse.Namespace) -> int:
    from dataset.storage import pull

    got = pull(args.url, args.out, progress=None)
    print(
        f"{args.out}: {got['added']} episode(s) added, {got['skipped']} already there "
        f"({got['objects']} object(s) at {args.url})"
    )
    return 0


def _stats(args: argparse.Namespace) -> int:
    demos = [d for f in args.files for d in robomimic.read_demo_infos(_local(f), progress=None)]
    by_default = ["task", "device", "operator", "end_reason"]
    groups = {by: stats.summary_rows(demos, by=by) for by in (args.by or by_default)}
    if args.json:
        print(json.dumps(_json_safe(groups), indent=1, allow_nan=False))
    else:
        for by, rows in groups.items():
            print(f"\n## per {by}\n{stats.format_table(rows)}")
    if args.plot:
        stats.render_metric_histograms(
            stats.metric_distributions(demos), args.plot, title=f"{len(demos)} demos"
        )
        print(f"\nmetric distributions: {args.plot}")
    return 0


def _json_safe(value: object) -> object:
    """Strict JSON: NaN and infinities (undefined metrics) become null, numpy scalars plain numbers."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if hasattr(value, "item"):  # numpy scalar
        value = value.item()  # type: ignore[union-attr]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _filter(args: argparse.Namespace) -> int:
    path = _local(args.file)
    if args.delete:
        if not robomimic.delete_mask(path, args.delete):
            masks = ", ".join(robomimic.list_masks(path)) or "none"
            print(
                f"cobalt data filter: {path} has no mask {args.delete!r} (masks: {masks})",
                file=sys.stderr,
            )
            return 2
        print(f"mask/{args.delete} deleted")
        return 0
    if not args.rule:
        print("cobalt data filter: --key needs at least one --rule", file=sys.stderr)
        return 2
    try:
        names = filtering.apply_filter(path, args.key, args.rule, base_mask=args.base_mask, progress=None)
    except filtering.RuleError as exc:
        print(f"cobalt data filter: {exc}", file=sys.stderr)
        return 2
    total = len(robomimic.read_demo_infos(path))
    print(f"{path} mask/{args.key}: {len(names)} of {total} demos ({', '.join(args.rule)})")
    return 0


def _replay(args: argparse.Namespace) -> int:
    from worker.replay import Replayer

    path = _local(args.file)
    recorded = robomimic.env_args(path).get("env_kwargs", {})
    timestep = recorded.get("timestep")  # recorded physics
    engine = recorded.get("engine", "mujoco")  # the engine that recorded the demos replays them
    replayers: dict[tuple[str, str], Replayer] = {}
    worst = 0.0
    rows = []
    demos = list(robomimic.read_demos(path, with_model=args.model == "file"))
    for name, ep in tqdm(demos, desc="replay", unit="demo", disable=None, file=sys.stderr):
        if args.model == "file" and ep.model is None:
            print(
                f"{name}: no stored model in {path} (recorded before models were stored); use --model code",
                file=sys.stderr,
            )
            return 2
        key = (ep.task, ep.model_hash if args.model == "file" else "")
        if key not in replayers:
            model = ep.model if args.model == "file" else None
            replayers[key] = Replayer(ep.task, timestep, model=model, engine=engine)
        div = replayers[key].divergence(ep.states, ep.actions)
        worst = max(worst, div)
        rows.append(
            {
                "demo": name,
                "steps": ep.num_samples,
                "divergence": div,
                "ok": "yes" if div <= args.tolerance else "NO",
            }
        )
    print(stats.format_table(rows) if rows else "no demos")
    print(f"\nlargest divergence {worst:.3g} over {len(rows)} demos (tolerance {args.tolerance:g})")
    return 0 if worst <= args.tolerance else 1


def _export_names(files: list[Path]) -> tuple[dict[str, list[str]], dict[str, str]]:
    """Dimension names (action layout, object pose components) and task descriptions from the task
    code of the tasks in `files`; tasks this code does not know keep generic names."""
    from worker.actions import ACTION_NAMES, action_names
    from worker.tasks import get_task

    names: dict[str, list[str]] = {"action": list(ACTION_NAMES)}
    descriptions: dict[str, str] = {}
    for task in sorted({d.attrs.get("task", "") for f in files for d in robomimic.read_demo_infos(f)}):
        try:
            spec = get_task(str(task))
        except KeyError:
            continue
        descriptions[spec.name] = spec.description
        names["action"] = list(action_names(len(spec.arms)))  # robot0's 7, then robot1's, ...
        names["object"] = [f"{o}_{c}" for o in spec.objects for c in ("x", "y", "z", "qx", "qy", "qz", "qw")]
    return names, descriptions


def _export(args: argparse.Namespace) -> int:
    from dataset.lerobot import export_lerobot

    files = [_local(f) for f in args.files]
    names, descriptions = _export_names(files)
    info = export_lerobot(
        [str(f) for f in files],
        args.out,
        fps=args.fps,
        mask=args.mask,
        progress=None,
        robot_type=args.robot_type,
        task_descriptions=descriptions,
        environment_state_keys=[k for k in args.environment_state.split(",") if k],
        names=names,
    )
    print(
        f"LeRobot v3 dataset at {args.out}: {info['total_episodes']} episodes, {info['total_frames']} frames"
    )
    return 0


def _finalize(args: argparse.Namespace) -> int:
    from worker.demo_writer import task_metrics
    from worker.recorder import metrics_fn

    writer = robomimic.DemoFileWriter(args.file, robomimic.make_env_args(args.task))
    try:
        measure = task_metrics(metrics_fn, args.task)  # a curriculum task's demos carry their score
    except KeyError as exc:
        print(f"note: {exc.args[0]}; the demos get the quality metrics, no task score", file=sys.stderr)
        measure = metrics_fn
    names = finalize_journals(args.journal_dir, writer, measure)
    print(f"{len(names)} journal(s) finalized into {args.file}")
    return 0
