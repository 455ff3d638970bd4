"""``kneebrace bench``: plant solver speed against a naive per-sample baseline (same run)."""

from __future__ import annotations

import argparse
import json

from kneebrace.benchmark import run_benchmark
from kneebrace.model import default_plant

__all__ = [
    "add_arguments",
    "run",
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--naive-samples",
        type=int,
        default=240,
        help="samples the naive baseline is timed on (scaled to all; default 240)",
    )
    parser.add_argument("--repeats", type=int, default=5, help="best-of repeats (default 5)")


def run(args: argparse.Namespace) -> int:
    plant, geometry = default_plant()
    result = run_benchmark(plant, geometry, naive_samples=args.naive_samples, repeats=args.repeats)
    if args.json:
        print(json.dumps(result.as_dict(), indent=2))
    else:
        print(
            f"12 s gait at 1 kHz, 3 knees: {result.gait_12s_1khz_s * 1e3:.1f} ms "
            f"(naive brentq: {result.naive_baseline_s:.1f} s, speedup {result.speedup:.0f}x, "
            f"peak memory {result.peak_memory_mib:.1f} MiB)"
        )
    return 0
