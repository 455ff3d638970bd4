"""Fit a knee model to laxity measurements, and run a patient on their own knees.

Laxity data (thesis Sec. 3.3): at each flexion angle, the AP displacement (mm, anterior +) under
AP forces (N) and the IE rotation (deg, internal +) under IE torques (N*mm). The healthy knee
(ACL intact) is fitted first; the injured knee (ACL deficient) is fitted with the healthy one as
its reference, so only its anterior and internal branches differ (Sec. 3.3.5.1, 3.3.6.1).

This example fits the built-in cadaver knee C926B_R, prints the fit error per angle against the
measurements, then gives a patient "uploaded" laxity files (here the same data, as a clinic
would upload its own CSVs) and simulates them. The built-in knee is fitted with the calibrated
data offsets and extra-laxity shapes (docs/calibration.md); an uploaded file is fitted as
measured, so the two runs differ slightly.

    python examples/02_fit_laxity.py [--fast] [--out DIR]
"""

from __future__ import annotations

import numpy as np
from _common import parse_args
from matplotlib.figure import Figure

import kneebrace as kb
from kneebrace.datasets import default_laxity_file, load_default_laxity
from kneebrace.model import fit_knee_pair
from kneebrace.patient import InputFile
from kneebrace.plots import save_figure


def main(argv: list[str] | None = None) -> dict[str, float]:
    args = parse_args(__doc__.splitlines()[0], argv)
    intact, deficient = load_default_laxity("intact"), load_default_laxity("deficient")
    knees = fit_knee_pair(intact, deficient)

    worst: dict[str, float] = {}
    fig = Figure(figsize=(10, 4))
    axes = fig.subplots(1, 2)
    for knee, data in (("intact", intact), ("deficient", deficient)):
        model = knees[knee]
        for dof, ax, unit in (("ap", axes[0], "mm"), ("ie", axes[1], "deg")):
            errors = []
            for angle in data.flexion_angles_deg(dof):
                load, measured, _ = data.block(dof, angle)
                fitted = (
                    model.ap_displacement_mm(load, angle)
                    if dof == "ap"
                    else model.ie_rotation_deg(load, angle)
                )
                rms = float(np.sqrt(np.mean((fitted - measured) ** 2)))
                errors.append(rms)
                print(
                    f"{knee:9s} {dof.upper()} at {angle:4.0f} deg: RMS fit error {rms:.3f} {unit}"
                )
                if angle == 30.0:
                    ax.plot(load, measured, "o", label=f"{knee} measured (30 deg)")
                    grid = np.linspace(load.min(), load.max(), 200)
                    curve = (
                        model.ap_displacement_mm(grid, angle)
                        if dof == "ap"
                        else model.ie_rotation_deg(grid, angle)
                    )
                    ax.plot(grid, curve, "-", label=f"{knee} fitted")
            worst[f"{knee}_{dof}"] = max(errors)
            ax.set_xlabel("AP force [N]" if dof == "ap" else "IE torque [N*mm]")
            ax.set_ylabel(f"{'AP displacement' if dof == 'ap' else 'IE rotation'} [{unit}]")
            ax.legend(fontsize=7)
    fig.suptitle("Laxity of cadaver C926B_R at 30 deg flexion: data and fit")
    save_figure(fig, args.out / "02_laxity_fit.png")

    # A patient whose laxity files were uploaded: the same CSV bytes a clinic would send.
    files = {}
    for knee in ("intact", "deficient"):
        for dof in ("ap", "ie"):
            name, content = default_laxity_file(knee, dof)
            files[f"{knee}_{dof}"] = InputFile(file_name=f"patient-{name}", content=content)
    patient = kb.Patient(code="EXAMPLE-2", body_weight_kg=70.0, **files)
    result = kb.simulate_patient(patient, kb.BraceSettings(), duration_s=4.0 if args.fast else 12.0)
    summary = result.summary
    builtin = kb.simulate_patient(
        kb.Patient(code="BUILT-IN", body_weight_kg=70.0),
        kb.BraceSettings(),
        duration_s=summary.duration_s,
    ).summary
    print("runs on:", {k: v["name"] for k, v in summary.sources.items()})
    for label, s in (("uploaded files", summary), ("built-in, calibrated", builtin)):
        print(f"{label:21s}: AP recovery {s.recovery_ap_pct:5.1f} %, IE {s.recovery_ie_pct:5.1f} %")
    return worst


if __name__ == "__main__":
    main()
