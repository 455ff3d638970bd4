"""``kneebrace calibrate``: re-run the joint brace calibration against App. J (about 1-3 min).

Prints the result next to the shipped calibration; ``--write`` writes it as
``kneebrace/data/calibration/C926B_R.json`` (the file :func:`kneebrace.model.default_plant`
reads), with the data hashes and this command. See ``docs/calibration.md``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from kneebrace.calibration_data import read_calibration
from kneebrace.calibration_joint import calibrate, write_calibration
from kneebrace.geometry import BraceGeometry

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--max-nfev", type=int, default=100, help="residual evaluations per start (default 100)"
    )
    parser.add_argument(
        "--write",
        action="store_true",
        help="write the result as the shipped calibration file of this checkout",
    )
    parser.add_argument(
        "--out", type=Path, default=None, help="write the calibration file here instead"
    )


def run(args: argparse.Namespace) -> int:
    previous = read_calibration(check_inputs=False)
    result = calibrate(max_nfev=args.max_nfev)
    summary = {
        "cost": result.cost,
        "shipped_cost": previous.cost,
        "nfev": result.nfev,
        "rmse": result.rmse,
        "geometry_mm": dict(
            zip(BraceGeometry.parameter_names(), result.geometry.parameters().tolist(), strict=True)
        ),
    }
    print(json.dumps(summary, indent=2))
    if args.write or args.out is not None:
        command = "kneebrace calibrate" + (" --write" if args.out is None else f" --out {args.out}")
        if args.max_nfev != 100:
            command += f" --max-nfev {args.max_nfev}"
        print(f"wrote {write_calibration(result, path=args.out, command=command)}")
    return 0
