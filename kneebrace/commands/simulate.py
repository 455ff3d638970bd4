"""``kneebrace simulate``: the braced knee through gait with the thesis controller (Ch. 5)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from kneebrace.actuators import PamLimits
from kneebrace.control.controller import ControllerSettings
from kneebrace.conventions import DEFAULT_BODY_WEIGHT_KG, FLEXION_MAX_DEG, FLEXION_MIN_DEG
from kneebrace.errors import KneebraceDataError, OperatingRangeError
from kneebrace.gait import GaitProfile, normative_gait
from kneebrace.gait_import import read_gait_csv, read_opensim_mot
from kneebrace.model import build_plant, default_geometry, default_plant, read_laxity_folder
from kneebrace.plots import plot_forces, plot_motion
from kneebrace.simulation import SimulationResult, simulate


def _flexion(text: str) -> float | str:
    if text == "gait":
        return "gait"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError("expected an angle in deg (0-90) or 'gait'") from None
    if not FLEXION_MIN_DEG <= value <= FLEXION_MAX_DEG:
        raise argparse.ArgumentTypeError(
            f"flexion {value:g} deg is outside {FLEXION_MIN_DEG:g}-{FLEXION_MAX_DEG:g} deg"
        )
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--flexion",
        type=_flexion,
        default=30.0,
        help="fixed flexion angle in deg (0-90), or 'gait' for the gait's own flexion (default 30)",
    )
    parser.add_argument("--priority", type=float, default=1.0, help="AP-IE priority r (1 = AP)")
    parser.add_argument("--gamma-ap", type=float, default=4.0, help="AP learning gain, N/mm")
    parser.add_argument("--gamma-ie", type=float, default=1.0, help="IE learning gain, N/deg")
    parser.add_argument(
        "--no-inverse-plant", action="store_true", help="ILC only (thesis Sec. 5.2)"
    )
    parser.add_argument(
        "--anti-windup", action="store_true", help="bound the ILC memory to the PAM range"
    )
    parser.add_argument(
        "--slew-rate",
        type=float,
        default=None,
        help="PAM slew rate in N_max/s (rising and falling); omitted = ideal actuator",
    )
    parser.add_argument("--duration", type=float, default=12.0, help="seconds (default 12)")
    parser.add_argument("--rate", type=float, default=1000.0, help="control rate, Hz")
    parser.add_argument(
        "--body-weight", type=float, default=DEFAULT_BODY_WEIGHT_KG, help="kg (default 87.5)"
    )
    parser.add_argument(
        "--laxity",
        type=Path,
        default=None,
        help="folder with acl_intact_{ap,ie}.csv and acl_deficient_{ap,ie}.csv (default: thesis)",
    )
    parser.add_argument(
        "--gait", type=Path, default=None, help="gait CSV or OpenSim .mot/.sto (default: normative)"
    )
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--out", type=Path, default=None, help="write CSV and PNG plots here")


def _gait(args: argparse.Namespace) -> GaitProfile:
    if args.gait is None:
        return normative_gait(
            body_weight_kg=args.body_weight, duration_s=args.duration, rate_hz=args.rate
        )
    name = args.gait.name
    options = {"file_name": name, "rate_hz": args.rate, "body_weight_kg": args.body_weight}
    if args.gait.suffix.lower() in (".mot", ".sto"):
        return read_opensim_mot(args.gait, fill_missing="normative", **options)
    return read_gait_csv(args.gait, **options)


def write_outputs(result: SimulationResult, out: Path, *, title: str) -> list[Path]:
    """Time series CSV, summary JSON and the two thesis-style figures."""
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "timeseries.csv"
    result.series.to_csv(csv_path, index=False, float_format="%.6g")
    summary_path = out / "summary.json"
    summary_path.write_text(json.dumps(result.summary, indent=2) + "\n")
    return [
        csv_path,
        summary_path,
        plot_motion(result.series, out / "motion.png", title=title),
        plot_forces(result.series, out / "forces.png", title=title),
    ]


def run(args: argparse.Namespace) -> int:
    try:
        settings = ControllerSettings(
            priority_r=args.priority,
            gamma_ap_n_per_mm=args.gamma_ap,
            gamma_ie_n_per_deg=args.gamma_ie,
            inverse_plant=not args.no_inverse_plant,
            anti_windup=args.anti_windup,
        )
        pam = PamLimits(rise_rate_nmax_per_s=args.slew_rate, fall_rate_nmax_per_s=args.slew_rate)
        gait = _gait(args)
        if args.laxity is None:
            plant, geometry = default_plant()
        else:
            models = read_laxity_folder(args.laxity)
            geometry = default_geometry()
            plant = build_plant(
                intact=models["intact"], deficient=models["deficient"], geometry=geometry
            )
        result = simulate(
            plant=plant,
            geometry=geometry,
            gait=gait,
            flexion=args.flexion,
            settings=settings,
            pam_limits=pam,
        )
    except (KneebraceDataError, OperatingRangeError, ValueError) as error:
        print(f"kneebrace simulate: {error}", file=sys.stderr)
        return 2
    if args.out is not None:
        flexion = "gait" if args.flexion == "gait" else f"{args.flexion:g} deg"
        write_outputs(result, args.out, title=f"flexion {flexion}, r = {args.priority:g}")
    if args.json:
        print(json.dumps(result.summary, indent=2))
    else:
        s = result.summary
        oracle = s["oracle"]
        assert isinstance(oracle, dict)
        print(
            f"recovery over the last 2 s: AP {s['recovery_ap_pct']:.1f} %, "
            f"IE {s['recovery_ie_pct']:.1f} % "
            f"(oracle AP {oracle['recovery_ap_pct']:.1f} %, IE {oracle['recovery_ie_pct']:.1f} %)"
        )
    return 0
