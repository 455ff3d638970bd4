"""Import a patient's gait from a motion lab: OpenSim ``.mot`` and C3D (Plug-in Gait).

Motion files give the knee flexion of each frame; the loads come from the normative profile at
the same gait phase, scaled to the body weight (thesis Sec. 4.3; docs/gait.md). This example
writes both kinds of file itself (one stride of 1 s, both knees; no third-party data is
needed): an OpenSim file whose model has flexion negative, as OpenSim's gait models do, and a
C3D file with ``RKneeAngles``/``LKneeAngles`` positive in flexion, as Plug-in Gait writes them.
The flexion sign is detected; the side is chosen. Then the patient walks with the right knee.

    python examples/04_import_gait.py [--fast] [--out DIR]
"""

from __future__ import annotations

import io
import warnings

import c3d
import numpy as np
from _common import parse_args

import kneebrace as kb
from kneebrace.patient import InputFile


def opensim_mot(flexion_deg: np.ndarray, rate_hz: float) -> bytes:
    """One stride as an OpenSim motion file (flexion negative), left knee half a stride later."""
    n = len(flexion_deg)
    half = n // 2
    left = np.concatenate([flexion_deg[half:-1], flexion_deg[: half + 1]])
    lines = ["normal_gait", "version=1", f"nRows={n}", "nColumns=3", "inDegrees=yes", "endheader"]
    lines.append("time\tknee_angle_r\tknee_angle_l")
    for i in range(n):
        lines.append(f"{i / rate_hz:.4f}\t{-flexion_deg[i]:.4f}\t{-left[i]:.4f}")
    return ("\n".join(lines) + "\n").encode()


def plug_in_gait_c3d(flexion_deg: np.ndarray, rate_hz: float) -> bytes:
    """One stride as a C3D file with Plug-in Gait knee angles (flexion positive), both knees."""
    n = len(flexion_deg)
    half = n // 2
    left = np.concatenate([flexion_deg[half:-1], flexion_deg[: half + 1]])
    writer = c3d.Writer(point_rate=rate_hz, point_scale=-1.0)
    writer.set_point_labels(["RKneeAngles", "LKneeAngles"])
    writer.point_group.add_str("ANGLE_UNITS", "", "deg", 3)
    frames = []
    for i in range(n):
        points = np.zeros((2, 5), dtype=np.float32)
        points[0, 0], points[1, 0] = flexion_deg[i], left[i]
        frames.append((points, np.zeros((0, 0), dtype=np.float32)))
    writer.add_frames(frames)
    out = io.BytesIO()
    with warnings.catch_warnings():  # the c3d package warns that no analog data is written
        warnings.simplefilter("ignore", UserWarning)
        writer.write(out)
    return out.getvalue()


def main(argv: list[str] | None = None) -> dict[str, kb.RunSummary]:
    args = parse_args(__doc__.splitlines()[0], argv)
    rate_hz = 100.0
    stride = kb.normative_gait(duration_s=1.0, rate_hz=rate_hz, stride_time_s=1.0).flexion_deg
    files = {
        "walk.mot": opensim_mot(stride, rate_hz),
        "walk.c3d": plug_in_gait_c3d(stride, rate_hz),
    }
    summaries: dict[str, kb.RunSummary] = {}
    for name, content in files.items():
        (args.out / name).write_bytes(content)
        cycle = kb.read_gait_file(content, file_name=name, body_weight_kg=80.0, knee_side="right")
        print(
            f"{name}: {cycle.stride_samples} samples per stride at {cycle.rate_hz:g} Hz, "
            f"flexion {cycle.flexion_deg.min():.1f} to {cycle.flexion_deg.max():.1f} deg"
        )
        patient = kb.Patient(
            code="EXAMPLE-4",
            knee_side="right",
            body_weight_kg=80.0,
            gait=InputFile(file_name=name, content=content),
            gait_side="right",
        )
        result = kb.simulate_patient(
            patient, kb.BraceSettings(), duration_s=4.0 if args.fast else 12.0
        )
        summary = result.summary
        summaries[name] = summary
        print(
            f"  walking on {summary.sources['gait']['name']} (sha256 "
            f"{summary.sources['gait']['sha256'][:12]}...): AP recovery "
            f"{summary.recovery_ap_pct:.1f} %"
        )
    return summaries


if __name__ == "__main__":
    main()
