"""``kneebrace tune``: suggested settings for one patient (:func:`kneebrace.tuning.tune_settings`).

The patient is a clinic's profile export (``--profile``) or the built-in patient; the search
stays within ``--bound NAME=LOW:HIGH`` (the clinician's bounds, any of
:data:`kneebrace.tuning.TUNED`) and weighs AP against IE recovery by ``--ap-weight``. Prints the
suggestion beside the current settings, or JSON with ``--json``.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from kneebrace.patient import Patient
from kneebrace.profile import read_profile_export
from kneebrace.settings import BraceSettings
from kneebrace.tuning import TUNED, TuningBounds, tune_settings

__all__ = ["add_arguments", "parse_bound", "run"]


def parse_bound(text: str) -> tuple[str, tuple[float, float]]:
    """``"priority_r=0.5:1"`` -> ``("priority_r", (0.5, 1.0))``."""
    name, sep, rest = text.partition("=")
    low, colon, high = rest.partition(":")
    if not (sep and colon) or name not in TUNED:
        raise argparse.ArgumentTypeError(f"expected NAME=LOW:HIGH with NAME in {', '.join(TUNED)}")
    try:
        return name, (float(low), float(high))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not numbers: {rest!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--profile", type=Path, default=None, help="a profile export (default: built-in patient)"
    )
    parser.add_argument(
        "--ap-weight",
        type=float,
        default=0.5,
        help="weight of AP recovery against IE in the score, 0-1 (default 0.5)",
    )
    parser.add_argument(
        "--bound",
        type=parse_bound,
        action="append",
        default=[],
        metavar="NAME=LOW:HIGH",
        help=f"clinician bound of one tuned setting ({', '.join(TUNED)}); repeatable",
    )
    parser.add_argument(
        "--min-recovery", type=float, default=None, help="floor on each DoF's recovery, %%"
    )
    parser.add_argument("--seed", type=int, default=0, help="optimiser seed (default 0)")
    parser.add_argument(
        "--time-budget", type=float, default=60.0, metavar="S", help="search time (default 60 s)"
    )
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args: argparse.Namespace) -> int:
    if args.profile is not None:
        patient, current = read_profile_export(args.profile)
    else:
        patient, current = Patient(), BraceSettings()
    result = tune_settings(
        patient,
        current=current,
        bounds=TuningBounds(dict(args.bound)),
        ap_weight=args.ap_weight,
        min_recovery_pct=args.min_recovery,
        seed=args.seed,
        time_budget_s=args.time_budget,
    )
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
        return 0
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"{result.evaluations} candidates in {result.seconds:.1f} s (load average {load})")
    for label, evaluation, score in (
        ("current", result.current, result.current_score),
        ("suggested", result.suggested, result.score),
    ):
        values = ", ".join(f"{n} {getattr(evaluation.settings, n):g}" for n in TUNED)
        print(
            f"{label:>9}: {values}: AP {evaluation.recovery_ap_pct:.1f} %, "
            f"IE {evaluation.recovery_ie_pct:.1f} %, score {score:.1f}"
        )
    return 0
