"""``kneebrace experiments --out DIR``: thesis Chapter 5 with our numbers beside the thesis's."""

from __future__ import annotations

import argparse
from pathlib import Path

from kneebrace.experiments import run_experiments

__all__ = [
    "add_arguments",
    "run",
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="folder for report.md and figures")
    parser.add_argument("--duration", type=float, default=12.0, help="seconds per run (default 12)")
    parser.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    parser.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bar on stderr (default: only if stderr is a terminal)",
    )


def run(args: argparse.Namespace) -> int:
    payload = run_experiments(
        args.out, duration_s=args.duration, workers=args.workers, progress=args.progress
    )
    claims = payload["claims"]
    assert isinstance(claims, dict)
    held = sum(bool(c["holds"]) for c in claims.values())
    print(f"wrote {args.out / 'report.md'}; {held}/{len(claims)} thesis findings hold on our model")
    return 0
