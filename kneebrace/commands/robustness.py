"""``kneebrace robustness --out DIR``: every controller under stride variability, sensor noise,
model mismatch and slow PAMs, as % of the bound (``kneebrace.robustness``, docs/controller.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from kneebrace.commands import add_pool_flags
from kneebrace.gait import LOAD_TIMINGS
from kneebrace.robustness import PRIORITIES, STUDY_CONDITIONS, run_study, study_runs
from kneebrace.settings import CONTROLLER_KINDS

__all__ = [
    "add_arguments",
    "run",
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", type=Path, required=True, help="folder for report.md, results.json, figures"
    )
    parser.add_argument(
        "--controllers",
        nargs="+",
        choices=CONTROLLER_KINDS,
        default=list(CONTROLLER_KINDS),
        help="controllers to compare (default: all)",
    )
    parser.add_argument(
        "--conditions",
        nargs="+",
        choices=[c.name for c in STUDY_CONDITIONS],
        default=None,
        metavar="CONDITION",
        help="conditions to run (default: all: "
        + ", ".join(repr(c.name) for c in STUDY_CONDITIONS)
        + ")",
    )
    parser.add_argument(
        "--priorities", nargs="+", type=float, default=list(PRIORITIES), help="r values"
    )
    parser.add_argument(
        "--load-timings", nargs="+", choices=tuple(LOAD_TIMINGS), default=list(LOAD_TIMINGS)
    )
    parser.add_argument(
        "--seeds", type=int, default=5, help="seeds per random condition (default 5)"
    )
    add_pool_flags(parser)


def run(args: argparse.Namespace) -> int:
    runs = list(
        study_runs(
            controllers=args.controllers,
            seeds=args.seeds,
            conditions=args.conditions,
            priorities=args.priorities,
            load_timings=args.load_timings,
        )
    )
    payload = run_study(args.out, runs=runs, workers=args.workers, progress=args.progress)
    table = payload["table"]
    missed = [row for row in table if row["meets_target"] is False]
    print(
        f"wrote {args.out / 'report.md'}: {len(runs)} runs; "
        f"{sum(row['meets_target'] is True for row in table)} targets met, {len(missed)} missed"
    )
    return 0
