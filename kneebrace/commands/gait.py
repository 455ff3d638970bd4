"""``kneebrace gait``: write the default normative gait profile as CSV (thesis Sec. 4.3).

Columns ``time_s, gait_phase_pct, flexion_deg, ap_force_n, ie_torque_nmm``; to ``--out`` or, without
it, to standard output. A profile outside the model's operating range (heavy patients, thesis
Sec. 3.7) is still written, with a warning on standard error.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from kneebrace.conventions import DEFAULT_BODY_WEIGHT_KG
from kneebrace.errors import OperatingRangeError
from kneebrace.gait import normative_gait

__all__ = [
    "add_arguments",
    "run",
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--body-weight",
        type=float,
        default=DEFAULT_BODY_WEIGHT_KG,
        metavar="KG",
        help=f"body weight in kg; loads scale linearly with it (default {DEFAULT_BODY_WEIGHT_KG})",
    )
    parser.add_argument(
        "--duration", type=float, default=12.0, metavar="S", help="duration in s (default 12)"
    )
    parser.add_argument(
        "--rate", type=float, default=1000.0, metavar="HZ", help="sample rate in Hz (default 1000)"
    )
    parser.add_argument(
        "--stride-time",
        type=float,
        default=1.1,
        metavar="S",
        help="stride duration in s (default 1.1)",
    )
    parser.add_argument(
        "--out", type=Path, default=None, metavar="CSV", help="output file (default: stdout)"
    )


def run(args: argparse.Namespace) -> int:
    try:
        profile = normative_gait(
            body_weight_kg=args.body_weight,
            duration_s=args.duration,
            rate_hz=args.rate,
            stride_time_s=args.stride_time,
        )
    except ValueError as error:
        print(f"kneebrace gait: {error}", file=sys.stderr)
        return 2
    try:
        profile.check_operating_range()
    except OperatingRangeError as error:
        print(f"kneebrace gait: warning: {error}", file=sys.stderr)
    if args.out is None:
        profile.write_csv(sys.stdout)
    else:
        profile.write_csv(args.out)
        print(
            f"wrote {profile.n_samples} samples ({args.duration:g} s at {args.rate:g} Hz) "
            f"to {args.out}",
            file=sys.stderr,
        )
    return 0
