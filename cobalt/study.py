"""`cobalt study`: a user study's assignment, its report, and a simulated run (docs/study.md).

`assign STUDY.toml` prints who is in which condition with which device order (CSV); `report
STUDY.toml --out DIR` reads every participant's curriculum attempts and questionnaires from Redis
(`protocol.keys.user_attempts`, `user_surveys`) and writes the report (study/report.py);
`simulate STUDY.toml --out DIR --effect 0.3` writes the report of synthetic participants
(study/synthetic.py), or with `--redis` stores them there, as a real run would.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any


def add_parser(sub: Any) -> None:
    p = sub.add_parser("study", help="user study: assignment, report, simulation (docs/study.md)")
    ss = p.add_subparsers(dest="action", required=True)
    a = ss.add_parser("assign", help="print each participant's condition and device order (CSV)")
    a.add_argument("file", help="the study definition (TOML)")
    r = ss.add_parser("report", help="tables, one-sided tests and plots from the recorded study")
    r.add_argument("file", help="the study definition (TOML)")
    r.add_argument("--out", default="study-report", help="output folder")
    r.add_argument("--redis", help="Redis URL (default: $COBALT_REDIS_URL, else the running `cobalt up`'s)")
    r.add_argument("--no-scipy", action="store_true", help="use the permutation test even with scipy")
    r.add_argument(
        "--demos", nargs="+", default=[], metavar="FILE_OR_URL",
        help="the recorded demos (HDF5 files or storage URLs, as `cobalt data`): per device and group, "
        "devices compared within participants (demos.md ...)",
    )  # fmt: skip
    s = ss.add_parser("simulate", help="synthetic participants with a known effect (a report to read)")
    s.add_argument("file", help="the study definition (TOML)")
    s.add_argument("--out", default="study-simulated", help="output folder for the report")
    s.add_argument("--effect", type=float, default=0.3, help="treatment's extra speed-up in the post-test")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument(
        "--device-effect", type=float, default=0.3,
        help="synthetic demos: every device after the first is this much slower, longer and shakier",
    )  # fmt: skip
    s.add_argument("--redis", help="store the records in this Redis instead of writing a report")


def _load(path: str) -> Any:
    from protocol.study import StudyError, load_study

    try:
        return load_study(path)
    except StudyError as exc:
        print(f"cobalt study: {exc}", file=sys.stderr)
        return None


def read_records(redis_client: Any, study: Any) -> tuple[dict[str, list[Any]], dict[str, list[Any]]]:
    """Every participant's attempts and surveys, as stored."""
    from protocol import profile, survey
    from protocol.keys import user_attempts, user_surveys

    attempts, surveys = {}, {}
    for p in study.participants:
        attempts[p] = profile.decode_attempts(redis_client.lrange(user_attempts(p), 0, -1))
        surveys[p] = survey.decode_all(redis_client.lrange(user_surveys(p), 0, -1))
    return attempts, surveys


def store_records(redis_client: Any, attempts: dict[str, list[Any]], surveys: dict[str, list[Any]]) -> None:
    from protocol import profile, survey
    from protocol.keys import user_attempts, user_surveys

    for p, items in attempts.items():
        if items:
            redis_client.rpush(user_attempts(p), *[profile.encode_attempt(a) for a in items])
    for p, items in surveys.items():
        if items:
            redis_client.rpush(user_surveys(p), *[survey.encode(s) for s in items])


def run(args: argparse.Namespace) -> int:
    from protocol.study import assign

    study = _load(args.file)
    if study is None:
        return 2
    assignments = assign(study)
    if args.action == "assign":
        print("participant,condition,devices")
        for p in study.participants:
            a = assignments[p]
            print(f"{p},{a.condition},{' '.join(a.devices)}")
        return 0
    if args.action == "simulate":
        from study.synthetic import Population, population

        attempts, surveys = population(study, assignments, Population(effect=args.effect), args.seed)
        if args.redis:
            from protocol.bus import connect

            store_records(connect(args.redis), attempts, surveys)
            print(f"stored {sum(map(len, attempts.values()))} attempts of {len(attempts)} participants")
            return 0
        from study.synthetic import demos

        recorded = demos(study, assignments, args.seed, device_effect=args.device_effect)
        return _report(study, assignments, attempts, surveys, args.out, use_scipy=True, demos=recorded)
    from cobalt.state import NoPlatform, redis_url
    from protocol.bus import connect

    try:
        url = redis_url(args.redis)
    except NoPlatform as exc:
        print(f"cobalt study report: {exc}; pass --redis URL", file=sys.stderr)
        return 2
    attempts, surveys = read_records(connect(url), study)
    recorded = read_demos(args.demos) if args.demos else None
    return _report(
        study, assignments, attempts, surveys, args.out, use_scipy=not args.no_scipy, demos=recorded
    )


def read_demos(targets: list[str]) -> list[Any]:
    """Every demo of the files (or storage URLs, pulled into the local cache first) as `DemoRecord`s:
    the operator is the participant, the operator's verdict (when given) the success."""
    from cobalt.data import _local
    from dataset.robomimic import read_demo_infos
    from study.demos import DemoRecord

    out = []
    for target in targets:
        for info in read_demo_infos(_local(target), progress=None):
            a, m = info.attrs, info.metrics
            verdict = m.get("operator_success")
            success = bool(verdict) if verdict is not None else bool(a.get("success", False))
            out.append(
                DemoRecord(str(a.get("operator", "")), str(a.get("device", "")), str(a.get("task", "")),
                           success, str(a.get("end_reason", "")), m)
            )  # fmt: skip
    return out


def _report(
    study: Any, assignments: Any, attempts: Any, surveys: Any, out: str, use_scipy: bool, demos: Any = None
) -> int:
    from study.analysis import analyse
    from study.report import write, write_demos

    analysis = analyse(study, assignments, attempts, surveys, seed=study.seed, use_scipy=use_scipy)
    for path in write(analysis, out):
        print(path)
    if demos is not None:
        from study.demos import analyse_demos

        by_device = analyse_demos(study, assignments, demos, surveys, seed=study.seed, use_scipy=use_scipy)
        for path in write_demos(by_device, out):
            print(path)
        for t in by_device.tests:
            if t.result.significant:
                print(f"{t.task} {t.metric}: {t.device_a} {t.result.mean_a:.3g} vs {t.device_b} "
                      f"{t.result.mean_b:.3g}, p={t.result.p:.4g} ({t.result.method})")  # fmt: skip
    for name, r in analysis.tests.items():
        verdict = " significant" if r.significant else ""
        print(f"{name}: t={r.statistic:.3f} p={r.p:.4g} ({r.method}){verdict}")
    return 0
