"""``kneebrace simulate``: one patient's closed loop through gait (thesis Ch. 5).

The run is :func:`kneebrace.simulation.simulate_patient`, the same one a REST simulation makes:
with no options it is the built-in demo patient at the default settings, 12 s of gait flexion,
exactly what ``POST /api/patients/{code}/simulations`` runs for a patient left at its defaults.
``--profile`` runs a profile export (``GET /api/patients/{code}/export``); setting options given
beside it override the profile's. The setting options are generated from
:class:`kneebrace.settings.BraceSettings` (one range each, stated there).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from kneebrace.commands import add_setting_flags
from kneebrace.conditions import RunConditions
from kneebrace.conventions import FLEXION_MAX_DEG, FLEXION_MIN_DEG, PAM_MAX_FORCE_N
from kneebrace.errors import KneebraceDataError, OperatingRangeError
from kneebrace.gait import LOAD_TIMINGS
from kneebrace.metrics import SCORING_KINDS
from kneebrace.model import LAXITY_FILES
from kneebrace.patient import InputFile, Patient
from kneebrace.plots import plot_forces, plot_motion, save_figure
from kneebrace.profile import read_profile_export
from kneebrace.settings import BODY_WEIGHT, CONTROLLER_KINDS, BraceSettings
from kneebrace.simulation import DEFAULT_DURATION_S, SimulationResult, simulate_patient

__all__ = [
    "add_arguments",
    "run",
    "write_outputs",
]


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
    run = parser.add_argument_group("run")
    run.add_argument(
        "--flexion",
        type=_flexion,
        default="gait",
        help="'gait' (default) for the gait's own flexion, or a fixed angle in deg (0-90), as "
        "the thesis's discrete experiments (Sec. 5.2-5.5)",
    )
    run.add_argument(
        "--duration", type=float, default=DEFAULT_DURATION_S, help="simulated time, s (default 12)"
    )
    run.add_argument(
        "--scoring",
        choices=SCORING_KINDS,
        default="last_2_strides",
        help="recovery over the last 2 complete strides (default) or the thesis's last 2 s "
        "('thesis_2s', for reproduction)",
    )
    run.add_argument("--json", action="store_true", help="print the summary as JSON")
    run.add_argument("--out", type=Path, default=None, help="write CSV, JSON and PNG plots here")

    patient = parser.add_argument_group("patient")
    patient.add_argument(
        "--profile",
        type=Path,
        default=None,
        help="a profile export (GET /api/patients/{code}/export): its knees, gait, body weight, "
        "knee side and settings",
    )
    patient.add_argument(
        BODY_WEIGHT.cli_flag,
        type=float,
        default=None,
        help=f"{BODY_WEIGHT.doc} kg, {BODY_WEIGHT.low:g}-{BODY_WEIGHT.high:g} (default 87.5)",
    )
    patient.add_argument("--knee-side", choices=("left", "right"), default=None)
    patient.add_argument(
        "--laxity",
        type=Path,
        default=None,
        help="folder with any of " + ", ".join(LAXITY_FILES.values()) + " (others: built-in)",
    )
    patient.add_argument(
        "--gait",
        type=Path,
        default=None,
        help="gait CSV, OpenSim .mot/.sto or C3D (default: normative)",
    )
    patient.add_argument(
        "--side",
        choices=("left", "right", "l", "r"),
        default=None,
        help="knee column of a motion file with both knees, left/l or right/r (OpenSim's "
        "knee_angle_l / knee_angle_r; default: the knee side)",
    )
    patient.add_argument(
        "--flexion-sign",
        choices=("auto", "positive", "negative"),
        default=None,
        help="knee-angle sign of a motion file: negative in flexion (OpenSim gait2392), "
        "positive, or auto-detected (default)",
    )

    conditions = parser.add_argument_group(
        "run conditions (default: nominal; kneebrace.conditions, docs/controller.md)"
    )
    for name, flag, default, doc in RunConditions.options():
        if isinstance(default, bool):
            conditions.add_argument(flag, dest=name, action="store_true", help=doc)
        elif name == "load_timing":
            conditions.add_argument(
                flag, dest=name, choices=tuple(LOAD_TIMINGS), default=default, help=doc
            )
        else:
            conditions.add_argument(
                flag,
                dest=name,
                type=type(default),
                default=default,
                help=f"{doc} (default {default:g})",
            )

    settings = parser.add_argument_group("settings (default: the profile's, or the defaults)")
    settings.add_argument("--controller", choices=CONTROLLER_KINDS, default=None)
    add_setting_flags(settings)
    settings.add_argument(
        "--slew-rate-nmax",
        type=float,
        default=None,
        help=f"the slew rate in N_max/s (thesis Sec. 5.5; times {PAM_MAX_FORCE_N:g} N = N/s)",
    )
    for name, help_text in (
        ("inverse_plant", "inverse plant under the ILC (thesis Sec. 4.4.1)"),
        ("anti_windup", "bound the learned ILC signal to the PAM range"),
    ):
        settings.add_argument(
            f"--{name.replace('_', '-')}",
            dest=name,
            action=argparse.BooleanOptionalAction,
            default=None,
            help=help_text,
        )


def _patient(args: argparse.Namespace) -> tuple[Patient, BraceSettings]:
    if args.profile is not None:
        patient, settings = read_profile_export(args.profile)
    else:
        patient, settings = Patient(), BraceSettings()
    changes: dict[str, Any] = {}
    if args.body_weight is not None:
        changes["body_weight_kg"] = args.body_weight
    if args.knee_side is not None:
        changes["knee_side"] = args.knee_side
    if args.laxity is not None:
        for (knee, dof), name in LAXITY_FILES.items():
            path = args.laxity / name
            if path.is_file():
                changes[f"{knee}_{dof}"] = InputFile(name, path.read_bytes())
    if args.gait is not None:
        changes["gait"] = InputFile(args.gait.name, args.gait.read_bytes())
        changes["gait_format"] = None
    if args.side is not None:
        changes["gait_side"] = {"l": "left", "r": "right"}.get(args.side, args.side)
    if args.flexion_sign is not None:
        changes["gait_flexion_sign"] = args.flexion_sign
    return patient.replace(**changes), settings.replace(**_setting_changes(args))


def _setting_changes(args: argparse.Namespace) -> dict[str, Any]:
    names = [f.name for f in dataclasses.fields(BraceSettings) if f.name != "soft_limits"]
    changes = {n: getattr(args, n) for n in names if getattr(args, n, None) is not None}
    if args.slew_rate_nmax is not None:
        if "slew_rate_n_per_s" in changes:
            raise ValueError("give --slew-rate (N/s) or --slew-rate-nmax (N_max/s), not both")
        changes["slew_rate_n_per_s"] = args.slew_rate_nmax * PAM_MAX_FORCE_N
    return changes


def write_outputs(result: SimulationResult, out: Path, *, title: str) -> list[Path]:
    """Time series CSV, summary JSON and the two thesis-style figures."""
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "timeseries.csv"
    result.series.to_csv(csv_path, index=False, float_format="%.6g")
    summary_path = out / "summary.json"
    summary_path.write_text(json.dumps(result.summary.to_dict(), indent=2) + "\n")
    return [
        csv_path,
        summary_path,
        save_figure(plot_motion(result.series, title=title), out / "motion.png"),
        save_figure(plot_forces(result.series, title=title), out / "forces.png"),
    ]


def run(args: argparse.Namespace) -> int:
    try:
        patient, settings = _patient(args)
        conditions = RunConditions(
            **{name: getattr(args, name) for name, *_ in RunConditions.options()}
        )
        result = simulate_patient(
            patient,
            settings,
            duration_s=args.duration,
            flexion=args.flexion,
            conditions=conditions,
            scoring=args.scoring,
        )
    except (KneebraceDataError, OperatingRangeError, ValueError, OSError) as error:
        print(f"kneebrace simulate: {error}", file=sys.stderr)
        return 2
    summary = result.summary
    if args.out is not None:
        flexion = "gait" if args.flexion == "gait" else f"{args.flexion:g} deg"
        write_outputs(
            result,
            args.out,
            title=f"{patient.code}: flexion {flexion}, r = {settings.priority_r:g}",
        )
    if args.json:
        print(json.dumps(summary.to_dict(), indent=2))
    else:
        print(_text(summary))
    return 0


def _pct(value: float | None) -> str:
    return "undefined" if value is None else f"{value:.1f} %"


def _text(summary: Any) -> str:
    window = summary.last_window
    if window.kind == "last_2_strides":
        strides = ", ".join(str(k) for k in window.strides)
        span = f"strides {strides} ({window.start_s:.2f}-{window.end_s:.2f} s)"
    else:
        span = f"the last 2 s ({window.start_s:.2f}-{window.end_s:.2f} s)"
    lines = [
        f"recovery over {span}: AP {_pct(window.recovery_ap_pct)}, "
        f"IE {_pct(window.recovery_ie_pct)}"
    ]
    if summary.oracle is not None:
        best = summary.oracle.last_window
        kind = summary.oracle.kind.replace("_", "-")
        lines.append(
            f"bound ({kind}): AP {_pct(best.recovery_ap_pct)}, IE {_pct(best.recovery_ie_pct)}"
        )
        shares = [
            f"{dof.upper()} {_pct(v)} of the bound"
            for dof, v in summary.pct_of_oracle.items()
            if v is not None
        ]
        if summary.j_reduction_pct_of_oracle is not None:
            shares.append(
                f"J = r AP + (1 - r) IE {_pct(summary.j_reduction_pct_of_oracle)} of the bound"
            )
        if shares:
            lines.append("run: " + ", ".join(shares))
    if summary.extrapolation_notice:
        lines.append(f"knee model: {summary.extrapolation_notice}")
    return "\n".join(lines)
