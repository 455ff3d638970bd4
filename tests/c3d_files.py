"""C3D files written by the tests with the same ``c3d`` package the reader uses (no third-party
data is committed): Plug-in Gait-like knee angle and moment point channels."""

from __future__ import annotations

import io
import warnings
from collections.abc import Mapping

import c3d
import numpy as np

from kneebrace.gait import normative_gait


def write_c3d(
    channels: Mapping[str, np.ndarray],
    *,
    rate_hz: float,
    angle_units: str | None = "deg",
    moment_units: str | None = "Nmm",
    invalid: Mapping[str, list[int]] | None = None,
) -> bytes:
    """A C3D file with one point channel per ``channels`` entry ((n, 3) values, float32), the
    frames of ``invalid[label]`` marked invalid (residual -1), and the unit parameters."""
    labels = list(channels)
    n = len(next(iter(channels.values())))
    writer = c3d.Writer(point_rate=rate_hz, point_scale=-1.0)
    writer.set_point_labels(labels)
    group = writer.point_group
    for name, value in (("ANGLE_UNITS", angle_units), ("MOMENT_UNITS", moment_units)):
        if value is not None:
            group.add_str(name, "", value, len(value))
    frames = []
    for i in range(n):
        points = np.zeros((len(labels), 5), dtype=np.float32)
        for j, label in enumerate(labels):
            points[j, :3] = channels[label][i]
            if invalid and i in invalid.get(label, []):
                points[j, 3] = -1.0
        frames.append((points, np.zeros((0, 0), dtype=np.float32)))
    writer.add_frames(frames)
    out = io.BytesIO()
    with warnings.catch_warnings():  # "no analog data": none is written
        warnings.simplefilter("ignore", UserWarning)
        writer.write(out)
    return out.getvalue()


def knee_angles(flexion_deg: np.ndarray) -> np.ndarray:
    """(n, 3) Plug-in Gait knee angles: flexion, a small varus/valgus and rotation."""
    n = len(flexion_deg)
    return np.column_stack([flexion_deg, np.full(n, 2.0), np.linspace(-5.0, 5.0, n)])


def one_stride_c3d(*, both: bool = True, sign: float = 1.0, rate_hz: float = 100.0) -> bytes:
    """One normative stride in 1 s (Plug-in Gait names; positive in flexion for ``sign`` 1),
    the left knee half a stride later, with knee moments in N*mm."""
    samples = int(rate_hz) + 1
    flexion = normative_gait(duration_s=1.0, rate_hz=rate_hz, stride_time_s=1.0).flexion_deg
    assert len(flexion) == samples
    moment = np.column_stack(
        [np.linspace(-3e4, 4e4, samples), np.zeros(samples), np.linspace(-2e3, 5e3, samples)]
    )
    channels = {"RKneeAngles": knee_angles(sign * flexion), "RKneeMoment": moment}
    if both:
        half = samples // 2
        left = np.concatenate([flexion[half:-1], flexion[: half + 1]])
        channels["LKneeAngles"] = knee_angles(sign * left)
        channels["LKneeMoment"] = 2.0 * moment
    channels["LASI"] = np.tile([100.0, 200.0, 900.0], (samples, 1))
    return write_c3d(channels, rate_hz=rate_hz)
