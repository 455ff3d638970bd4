"""Simulate the brace on a patient walking: the shortest useful use of kneebrace.

A patient with the built-in cadaver knees (C926B_R, thesis Sec. 3.3) walks with the normative
gait (Sec. 4.3); the thesis controller (inverse plant + ILC + saturation handler) learns stride
after stride. Prints the recovery (Eq. 5.1: 100 % = the injured knee moves like the healthy one,
0 % = no effect, negative = worse than no brace) and saves the motion and force figures.

    python examples/01_simulate_gait.py [--fast] [--out DIR]
"""

from __future__ import annotations

from _common import parse_args

import kneebrace as kb
from kneebrace.plots import plot_forces, plot_motion, save_figure


def _pct(value: float | None) -> str:
    return "  n/a" if value is None else f"{value:5.1f} %"


def main(argv: list[str] | None = None) -> kb.RunSummary:
    args = parse_args(__doc__.splitlines()[0], argv)
    patient = kb.Patient(code="EXAMPLE-1", knee_side="right", body_weight_kg=75.0)
    settings = kb.BraceSettings(priority_r=1.0)  # AP first: limit the forward shift
    result = kb.simulate_patient(patient, settings, duration_s=4.0 if args.fast else 12.0)
    summary = result.summary
    window = summary.last_window
    print(f"patient {patient.code}: {summary.duration_s:.0f} s of walking, settings {settings}")
    print(
        f"recovery over {window.start_s:.1f}-{window.end_s:.1f} s: "
        f"AP {window.recovery_ap_pct:.1f} %, IE {window.recovery_ie_pct:.1f} %"
    )
    for cycle in summary.per_cycle:
        print(f"  stride {cycle.cycle:2d}: AP {_pct(cycle.recovery_ap_pct)}")
    save_figure(plot_motion(result.series, title="Motion"), args.out / "01_motion.png")
    save_figure(plot_forces(result.series, title="PAM forces"), args.out / "01_forces.png")
    print(f"figures in {args.out}")
    return summary


if __name__ == "__main__":
    main()
