"""``kneebrace tune``: suggested settings for one patient (:func:`kneebrace.tuning.tune_settings`).

The patient is a clinic's profile export (``--profile``) or the built-in patient; the search
stays within ``--bound NAME=LOW:HIGH`` (the clinician's bounds, any of
:data:`kneebrace.tuning.TUNED`) and weighs AP against IE recovery by ``--ap-weight``. Prints the
suggestion beside the current settings, or JSON with ``--json``; with ``--cohort-results`` (a
``kneebrace cohort`` study's ``results.csv``) also where the patient's laxity and both
recoveries sit in that cohort (:func:`kneebrace.cohort.position.cohort_position`).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import pandas as pd

from kneebrace.cohort.position import CohortPosition, cohort_position, plant_laxity
from kneebrace.patient import Patient
from kneebrace.profile import read_profile_export
from kneebrace.settings import BraceSettings
from kneebrace.tuning import TUNED, Evaluation, TuningBounds, tune_settings, tuning_case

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
        "--min-recovery", type=float, default=None, help="floor on each DoF's recovery, %"
    )
    parser.add_argument("--seed", type=int, default=0, help="optimiser seed (default 0)")
    parser.add_argument(
        "--time-budget", type=float, default=60.0, metavar="S", help="search time (default 60 s)"
    )
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.add_argument(
        "--cohort-results",
        type=Path,
        default=None,
        metavar="CSV",
        help="a cohort study's results.csv: place the patient in it",
    )
    parser.add_argument(
        "--cohort-arm", default=None, help="the study arm to compare with (default: the only one)"
    )


def run(args: argparse.Namespace) -> int:
    if args.profile is not None:
        patient, current = read_profile_export(args.profile)
    else:
        patient, current = Patient(), BraceSettings()
    case = tuning_case(patient)
    result = tune_settings(
        patient,
        case=case,
        current=current,
        bounds=TuningBounds(dict(args.bound)),
        ap_weight=args.ap_weight,
        min_recovery_pct=args.min_recovery,
        seed=args.seed,
        time_budget_s=args.time_budget,
    )
    positions: dict[str, CohortPosition] = {}
    if args.cohort_results is not None:
        table = pd.read_csv(args.cohort_results, keep_default_na=False, na_values=[""])
        arms = list(dict.fromkeys(table["arm"].astype(str)))
        arm = args.cohort_arm or (arms[0] if len(arms) == 1 else None)
        if arm is None:
            raise ValueError(f"give --cohort-arm, one of: {', '.join(arms)}")
        ssd, ie_increase = plant_laxity(case.model.plant)
        for label, evaluation in (("current", result.current), ("suggested", result.suggested)):
            positions[label] = _position(table, arm, ssd, ie_increase, evaluation)
    if args.json:
        out = result.to_dict()
        out["cohort_position"] = {k: vars(v) for k, v in positions.items()}
        print(json.dumps(out, indent=2))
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
        if label in positions:
            at = positions[label].percentiles
            print(
                f"{'':>9}  percentile in the cohort ({positions[label].arm}): side-to-side "
                f"difference {at['ap_side_to_side_mm']:.0f}, rotation increase "
                f"{at['ie_increase_deg']:.0f}, AP recovery {at['recovery_ap_pct']:.0f}, "
                f"IE recovery {at['recovery_ie_pct']:.0f}"
            )
    return 0


def _position(
    table: pd.DataFrame, arm: str, ssd: float, ie_increase: float, evaluation: Evaluation
) -> CohortPosition:
    return cohort_position(
        table,
        arm=arm,
        ap_side_to_side_mm=ssd,
        ie_increase_deg=ie_increase,
        recovery_ap_pct=evaluation.recovery_ap_pct,
        recovery_ie_pct=evaluation.recovery_ie_pct,
    )
