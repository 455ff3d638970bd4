"""``kneebrace experiments --out DIR``: thesis Chapter 5 with our numbers beside the thesis's."""

from __future__ import annotations

import argparse
from pathlib import Path

from kneebrace.commands import add_pool_flags
from kneebrace.experiments import run_experiments

__all__ = [
    "add_arguments",
    "run",
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="folder for report.md and figures")
    parser.add_argument("--duration", type=float, default=12.0, help="seconds per run (default 12)")
    add_pool_flags(parser)


def run(args: argparse.Namespace) -> int:
    payload = run_experiments(
        args.out, duration_s=args.duration, workers=args.workers, progress=args.progress
    )
    claims = payload["claims"]
    assert isinstance(claims, dict)
    held = sum(bool(c["holds"]) for c in claims.values())
    print(f"wrote {args.out / 'report.md'}; {held}/{len(claims)} thesis findings hold on our model")
    return 0
