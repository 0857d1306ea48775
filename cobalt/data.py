"""`cobalt data ...`: statistics, filters, replay checks and exports of recorded demonstrations."""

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
    st.add_argument("files", nargs="+", type=Path)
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
    flt.add_argument("file", type=Path)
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
    rp.add_argument("file", type=Path)
    rp.add_argument("--tolerance", type=float, default=1e-6)

    ex = cmds.add_parser("export", help="export to another framework's dataset format")
    ex.add_argument("files", nargs="+", type=Path)
    ex.add_argument("--format", choices=["lerobot"], default="lerobot")
    ex.add_argument("--out", type=Path, required=True)
    ex.add_argument("--mask", help="export only the demos of this mask")
    ex.add_argument("--fps", type=int, default=20)

    fin = cmds.add_parser("finalize", help="turn leftover journals (after a crash) into demos")
    fin.add_argument("journal_dir", type=Path)
    fin.add_argument("file", type=Path)
    fin.add_argument("--task", required=True)


def run(args: argparse.Namespace) -> int:
    return {"stats": _stats, "filter": _filter, "replay": _replay, "export": _export, "finalize": _finalize}[
        args.action
    ](args)


def _stats(args: argparse.Namespace) -> int:
    demos = [d for f in args.files for d in robomimic.read_demo_infos(f, progress=None)]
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
    if args.delete:
        if not robomimic.delete_mask(args.file, args.delete):
            masks = ", ".join(robomimic.list_masks(args.file)) or "none"
            print(
                f"cobalt data filter: {args.file} has no mask {args.delete!r} (masks: {masks})",
                file=sys.stderr,
            )
            return 2
        print(f"mask/{args.delete} deleted")
        return 0
    if not args.rule:
        print("cobalt data filter: --key needs at least one --rule", file=sys.stderr)
        return 2
    try:
        names = filtering.apply_filter(
            args.file, args.key, args.rule, base_mask=args.base_mask, progress=None
        )
    except filtering.RuleError as exc:
        print(f"cobalt data filter: {exc}", file=sys.stderr)
        return 2
    total = len(robomimic.read_demo_infos(args.file))
    print(f"mask/{args.key}: {len(names)} of {total} demos ({', '.join(args.rule)})")
    return 0


def _replay(args: argparse.Namespace) -> int:
    from worker.replay import Replayer

    timestep = robomimic.env_args(args.file).get("env_kwargs", {}).get("timestep")  # recorded physics
    replayers: dict[str, Replayer] = {}
    worst = 0.0
    rows = []
    demos = list(robomimic.read_demos(args.file))
    for name, ep in tqdm(demos, desc="replay", unit="demo", disable=None, file=sys.stderr):
        replayer = replayers.get(ep.task) or replayers.setdefault(ep.task, Replayer(ep.task, timestep))
        div = replayer.divergence(ep.states, ep.actions)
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


def _export(args: argparse.Namespace) -> int:
    from dataset.lerobot import export_lerobot

    info = export_lerobot([str(f) for f in args.files], args.out, fps=args.fps, mask=args.mask, progress=None)
    print(
        f"LeRobot v3 dataset at {args.out}: {info['total_episodes']} episodes, {info['total_frames']} frames"
    )
    return 0


def _finalize(args: argparse.Namespace) -> int:
    from worker.recorder import metrics_fn

    writer = robomimic.DemoFileWriter(args.file, robomimic.make_env_args(args.task))
    names = finalize_journals(args.journal_dir, writer, metrics_fn)
    print(f"{len(names)} journal(s) finalized into {args.file}")
    return 0
