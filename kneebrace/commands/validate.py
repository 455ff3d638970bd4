"""``kneebrace validate``: laxity fit errors (thesis Tables 3.2, 3.3) and brace calibration."""

from __future__ import annotations

import argparse
import json

from kneebrace.calibration import TARGET_RMSE, brace_calibration_report
from kneebrace.laxity import default_knee_models
from kneebrace.laxity_report import format_laxity_table, laxity_validation
from kneebrace.model import default_plant

__all__ = [
    "add_arguments",
    "format_report",
    "run",
    "validation_report",
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def validation_report() -> dict[str, object]:
    """The whole ``kneebrace validate --json`` object (computed, nothing stored)."""
    plant, _ = default_plant()
    report = laxity_validation(default_knee_models())
    report["brace_calibration"] = brace_calibration_report(plant)
    return report


def format_report(report: dict[str, object]) -> str:
    lines = [format_laxity_table(report), "", "brace calibration vs thesis Appendix J"]
    calibration = report["brace_calibration"]
    assert isinstance(calibration, dict)
    for dof, per_angle in calibration.items():
        for angle, entry in per_angle.items():
            target = TARGET_RMSE[dof]
            lines.append(
                f"  {dof} {angle:>3} deg: rmse {entry['rmse']:.3f} {entry['unit']} "
                f"(target <= {target:g})"
            )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    report = validation_report()
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0
