"""Compare controllers and settings on one patient, against the oracle bound.

Every controller a clinician can choose (``kneebrace.settings.CONTROLLER_KINDS``) at AP
priority (r = 1), balanced (r = 0.5) and IE priority (r = 0), plus the thesis controller
without its inverse plant (ILC only, thesis Sec. 5.2). Recovery is Eq. 5.1 over the summary's
last window (the last 2 complete strides); "% of the oracle" divides by the bound's recovery
(the best forces within 0-f_max N and the slew rate, ``kneebrace.bounds``) where the summary
reports one: the prioritised DOF at r = 1 or 0, the weighted objective J at 0 < r < 1.

    python examples/05_compare_controllers.py [--fast] [--out DIR]
"""

from __future__ import annotations

import csv

from _common import parse_args

import kneebrace as kb
from kneebrace.settings import CONTROLLER_KINDS


def _fmt(value: float | None) -> str:
    return "     n/a" if value is None else f"{value:7.1f}%"


def main(argv: list[str] | None = None) -> list[dict[str, object]]:
    args = parse_args(__doc__.splitlines()[0], argv)
    patient = kb.Patient(code="EXAMPLE-5", body_weight_kg=75.0)
    duration_s = 4.0 if args.fast else 12.0
    priorities = (1.0, 0.0) if args.fast else (1.0, 0.5, 0.0)
    variants = [(kind, kb.BraceSettings(controller=kind)) for kind in CONTROLLER_KINDS]
    variants.append(
        ("thesis, ILC only", kb.BraceSettings(controller="thesis", inverse_plant=False))
    )
    rows: list[dict[str, object]] = []
    print(
        f"{'controller':18s} {'r':>4s} {'AP':>8s} {'IE':>8s} {'AP/oracle':>10s} {'IE/oracle':>10s}"
        f" {'J/oracle':>10s}"
    )
    for label, base in variants:
        for r in priorities:
            summary = kb.simulate_patient(
                patient, base.replace(priority_r=r), duration_s=duration_s
            ).summary
            row = {
                "controller": label,
                "priority_r": r,
                "recovery_ap_pct": summary.recovery_ap_pct,
                "recovery_ie_pct": summary.recovery_ie_pct,
                "ap_pct_of_oracle": summary.pct_of_oracle.get("ap"),
                "ie_pct_of_oracle": summary.pct_of_oracle.get("ie"),
                "j_pct_of_oracle": summary.j_reduction_pct_of_oracle,
            }
            rows.append(row)
            print(
                f"{label:18s} {r:4.1f} {_fmt(summary.recovery_ap_pct)} "
                f"{_fmt(summary.recovery_ie_pct)} {_fmt(row['ap_pct_of_oracle'])}   "  # type: ignore[arg-type]
                f"{_fmt(row['ie_pct_of_oracle'])}   "  # type: ignore[arg-type]
                f"{_fmt(row['j_pct_of_oracle'])}"  # type: ignore[arg-type]
            )
    with (args.out / "05_controllers.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"table in {args.out / '05_controllers.csv'}")
    return rows


if __name__ == "__main__":
    main()
