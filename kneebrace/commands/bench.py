"""``kneebrace bench``: plant solver and closed-loop speed, each against its baseline (same run)."""

from __future__ import annotations

import argparse
import json

from kneebrace.benchmark import run_benchmark, run_closed_loop_benchmark
from kneebrace.model import default_plant

__all__ = [
    "add_arguments",
    "run",
]


def _sizes(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError("expected run counts such as 1,16,256,4096") from None
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError("run counts must be >= 1")
    return sizes


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--naive-samples",
        type=int,
        default=240,
        help="samples the naive baseline is timed on (scaled to all; default 240)",
    )
    parser.add_argument("--repeats", type=int, default=5, help="best-of repeats (default 5)")
    parser.add_argument(
        "--batch-sizes",
        type=_sizes,
        default=(1, 16, 256, 4096),
        help="independent 12 s gait runs per kernel batch (default 1,16,256,4096)",
    )
    parser.add_argument(
        "--no-first-call",
        action="store_true",
        help="skip timing the kernel's first call in fresh processes (cold compile ~1 min)",
    )


def run(args: argparse.Namespace) -> int:
    plant, geometry = default_plant()
    result = run_benchmark(plant, geometry, naive_samples=args.naive_samples, repeats=args.repeats)
    loop = run_closed_loop_benchmark(
        repeats=min(args.repeats, 3),
        batch_sizes=args.batch_sizes,
        first_call=not args.no_first_call,
    )
    if args.json:
        print(json.dumps({**result.as_dict(), **loop.as_dict()}, indent=2))
        return 0
    print(
        f"12 s gait at 1 kHz, 3 knees: {result.gait_12s_1khz_s * 1e3:.1f} ms "
        f"(naive brentq: {result.naive_baseline_s:.1f} s, speedup {result.speedup:.0f}x, "
        f"peak memory {result.peak_memory_mib:.1f} MiB)"
    )
    print(
        f"closed loop, one 12 s gait run: kernel {loop.closed_loop_us_per_sample:.2f} us/sample, "
        f"reference loop {loop.closed_loop_python_us_per_sample:.1f} us/sample "
        f"({loop.closed_loop_python_us_per_sample / loop.closed_loop_us_per_sample:.0f}x)"
    )
    for size, rate in loop.batch_runs_per_s.items():
        print(f"  {size:>5} runs: {loop.batch_seconds[size]:.2f} s ({rate:.1f} runs/s)")
    if loop.first_call_s:
        print(
            f"  first call: {loop.first_call_s['cold']:.1f} s cold, "
            f"{loop.first_call_s['cached']:.2f} s cached; first simulation in a fresh process "
            f"{loop.first_simulation_s['cold']:.1f} s cold, "
            f"{loop.first_simulation_s['cached']:.2f} s cached"
        )
    return 0
