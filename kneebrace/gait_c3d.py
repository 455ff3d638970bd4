"""Knee angles and moments from C3D motion-capture files (Vicon, Qualisys, ...).

Motion labs export C3D; marker models write their outputs as *point* channels. This reader takes
the Plug-in Gait names (``LKneeAngles`` / ``RKneeAngles``, ``LKneeMoment`` / ``RKneeMoment``):
three components per frame, X the sagittal one (knee flexion, positive in flexion; the
flexion/extension moment), Y the frontal one (ab/adduction), Z the transverse one (internal /
external rotation). Units come from the file's ``POINT:ANGLE_UNITS`` (``deg`` or ``rad``; absent
means degrees) and ``POINT:MOMENT_UNITS`` (``Nmm``, ``Nm``, or per kg body weight).

:func:`kneebrace.gait_import.read_gait_file` uses the flexion only, with the normative loads
at the same gait phase (as for OpenSim motion files): a knee *moment* gives no AP force, and
whether the rotation moment is an internal or external moment and in which segment frame it is
expressed are processing settings of the lab that a C3D file does not record, so it cannot be
mapped to the external IE torque of the laxity model (thesis Sec. 3.3.6, 4.3) honestly. The
moments are returned here, in N*mm, for a researcher who knows the lab's convention
(``docs/gait.md``).

The file is read with the pure-Python ``c3d`` package (``docs/gait.md`` says why that one).
"""

from __future__ import annotations

import io
import os
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Final, Literal

import c3d
import numpy as np
import numpy.typing as npt

from kneebrace.errors import DataProblem, KneebraceDataError

__all__ = [
    "ANGLE_LABELS",
    "MOMENT_LABELS",
    "C3DKneeData",
    "c3d_knee_sides",
    "read_c3d_knee",
]

FloatArray = npt.NDArray[np.float64]
Side = Literal["r", "l"]

#: Point labels of the knee angles (Plug-in Gait), by side.
ANGLE_LABELS: Final[dict[Side, str]] = {"l": "LKneeAngles", "r": "RKneeAngles"}
#: Point labels of the knee moments (Plug-in Gait), by side.
MOMENT_LABELS: Final[dict[Side, str]] = {"l": "LKneeMoment", "r": "RKneeMoment"}

#: ``POINT:MOMENT_UNITS`` -> (factor to N*mm, per kg body weight?).
_MOMENT_UNITS: Final[dict[str, tuple[float, bool]]] = {
    "nmm": (1.0, False),
    "n.mm": (1.0, False),
    "nm": (1000.0, False),
    "n.m": (1000.0, False),
    "nmm/kg": (1.0, True),
    "n.mm/kg": (1.0, True),
    "nm/kg": (1000.0, True),
    "n.m/kg": (1000.0, True),
}

Source = str | os.PathLike[str] | bytes | IO[bytes]


@dataclass(frozen=True)
class C3DKneeData:
    """One knee's channels of a C3D file, in the file's frame order.

    Attributes
    ----------
    side:
        ``"r"`` or ``"l"``.
    time_s:
        Time of each frame from the first, s (``POINT:RATE``).
    knee_angles_deg:
        (n, 3) knee angles in deg: X flexion (positive in flexion for Plug-in Gait), Y
        ab/adduction, Z rotation.
    knee_moment_nmm:
        (n, 3) knee moments in N*mm (X flexion/extension, Y ab/adduction, Z rotation, in the
        lab's convention), or None if the file has no moment channel for this knee or none was
        asked for.
    rate_hz:
        Point rate, Hz.
    labels:
        Every point label of the file (stripped).
    """

    side: Side
    time_s: FloatArray
    knee_angles_deg: FloatArray
    knee_moment_nmm: FloatArray | None
    rate_hz: float
    labels: tuple[str, ...]

    @property
    def flexion_deg(self) -> FloatArray:
        """The first (sagittal) angle component, deg."""
        return np.asarray(self.knee_angles_deg[:, 0], dtype=float)


def _open(source: Source) -> tuple[IO[bytes], str | None]:
    if isinstance(source, bytes):
        return io.BytesIO(source), None
    if isinstance(source, str | os.PathLike):
        path = Path(source)
        return io.BytesIO(path.read_bytes()), path.name
    name = getattr(source, "name", None)
    raw = source.read()
    if not isinstance(raw, bytes):
        raise TypeError("a C3D file is binary: open it in binary mode")
    return io.BytesIO(raw), Path(name).name if isinstance(name, str) else None


#: How the ``c3d`` package fails on bytes that are not a well-formed C3D file (found by
#: ``tests/kneebrace/test_gait_c3d.py`` on random and damaged files).
_PARSE_ERRORS: Final = (
    ValueError,
    AssertionError,
    KeyError,
    IndexError,
    EOFError,
    OverflowError,
    struct.error,
)

#: Parameters every file needs here (the package's accessors fail without them).
_REQUIRED: Final = ("POINT:LABELS", "POINT:RATE", "POINT:USED")


def _reader(handle: IO[bytes], file: str | None) -> c3d.Reader:
    # The package warns about optional parameters it does not find (e.g. POINT:DESCRIPTIONS);
    # those do not change what is read here.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        try:
            reader = c3d.Reader(handle)
        except _PARSE_ERRORS as exc:
            raise KneebraceDataError(
                DataProblem(f"not a readable C3D file ({exc})", file=file)
            ) from None
    missing = [key for key in _REQUIRED if reader.get(key) is None]
    if missing:
        raise KneebraceDataError(
            [DataProblem(f"not a C3D point file: no {key} parameter", file=file) for key in missing]
        )
    return reader


def _string(reader: c3d.Reader, key: str) -> str | None:
    param = reader.get(key)
    if param is None:
        return None
    return str(param.string_value).strip()


def _labels(reader: c3d.Reader) -> tuple[str, ...]:
    return tuple(str(label).strip() for label in reader.point_labels)


def c3d_knee_sides(source: Source, *, file_name: str | None = None) -> tuple[Side, ...]:
    """Sides whose knee angles the file holds (``("l", "r")``, ``("r",)``, ...)."""
    handle, default_name = _open(source)
    labels = _labels(_reader(handle, file_name if file_name is not None else default_name))
    sides: tuple[Side, ...] = ("l", "r")
    return tuple(side for side in sides if ANGLE_LABELS[side] in labels)


def read_c3d_knee(
    source: Source,
    *,
    file_name: str | None = None,
    side: Side | None = None,
    body_weight_kg: float | None = None,
    with_moments: bool = True,
) -> C3DKneeData:
    """Read one knee's angles (and moments) from a C3D file.

    Parameters
    ----------
    source:
        Path, bytes, or a binary file object (e.g. an upload).
    file_name:
        Name shown in messages (default: the base name of ``source``).
    side:
        ``"r"`` or ``"l"``; None picks the only knee with angles.
    body_weight_kg:
        Needed only for moments given per kg (``Nmm/kg``), kg.
    with_moments:
        Read the moment channel too (units checked); False skips it.

    Raises
    ------
    KneebraceDataError
        Naming file, frame (as row, 1-based) and channel of every problem.
    """
    handle, default_name = _open(source)
    file = file_name if file_name is not None else default_name
    reader = _reader(handle, file)
    labels = _labels(reader)
    present = [s for s in ("l", "r") if ANGLE_LABELS[s] in labels]
    problems: list[DataProblem] = []
    if side is not None and side not in ("r", "l"):
        raise ValueError(f"side must be 'r', 'l' or None, got {side!r}")
    if side is None:
        if len(present) == 1:
            side = present[0]  # type: ignore[assignment]
        elif not present:
            shown = ", ".join(labels[:12]) + (", ..." if len(labels) > 12 else "")
            raise KneebraceDataError(
                DataProblem(
                    f"no knee angle channel (LKneeAngles or RKneeAngles); points: {shown}",
                    file=file,
                    column="RKneeAngles",
                )
            )
        else:
            raise KneebraceDataError(
                DataProblem("both knees present: choose the side", file=file, column="LKneeAngles")
            )
    assert side is not None
    angle_label = ANGLE_LABELS[side]
    if angle_label not in labels:
        raise KneebraceDataError(
            DataProblem(f"no channel for the {side!r} knee", file=file, column=angle_label)
        )
    rate = float(reader.point_rate)
    if not (np.isfinite(rate) and rate > 0):
        problems.append(DataProblem(f"point rate {rate!r} Hz is not positive", file=file))
    angle_units = (_string(reader, "POINT:ANGLE_UNITS") or "deg").lower()
    if angle_units not in ("deg", "rad"):
        problems.append(
            DataProblem(
                f"angle units {angle_units!r}: expected deg or rad",
                file=file,
                column="POINT:ANGLE_UNITS",
            )
        )
    moment_label = MOMENT_LABELS[side]
    moment_scale = None
    if with_moments and moment_label in labels:
        units = (_string(reader, "POINT:MOMENT_UNITS") or "").lower().replace(" ", "")
        if units not in _MOMENT_UNITS:
            problems.append(
                DataProblem(
                    f"moment units {units!r}: expected Nmm, Nm, Nmm/kg or Nm/kg",
                    file=file,
                    column="POINT:MOMENT_UNITS",
                )
            )
        else:
            factor, per_kg = _MOMENT_UNITS[units]
            if per_kg and body_weight_kg is None:
                problems.append(
                    DataProblem(
                        f"moments in {units} need the body weight", file=file, column=moment_label
                    )
                )
            moment_scale = factor * (body_weight_kg if per_kg and body_weight_kg else 1.0)
    if problems:
        raise KneebraceDataError(problems)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        warnings.simplefilter("ignore", RuntimeWarning)  # damaged values: NaN, refused below
        try:
            frames = [points for _, points, _ in reader.read_frames(copy=True)]
        except _PARSE_ERRORS as exc:
            raise KneebraceDataError(
                DataProblem(f"the C3D frames cannot be read ({exc})", file=file)
            ) from None
    if not frames:
        raise KneebraceDataError(DataProblem("the file has no frames", file=file))
    points = np.asarray(frames, dtype=float)  # (n, labels, 5): x, y, z, residual, cameras
    i = labels.index(angle_label)
    angles = points[:, i, :3]
    valid = (points[:, i, 3] >= 0) & np.all(np.isfinite(angles), axis=1)
    for frame in np.flatnonzero(~valid)[:20]:
        problems.append(
            DataProblem(
                "knee angle missing (gap)", file=file, row=int(frame) + 1, column=angle_label
            )
        )
    moments = None
    if moment_scale is not None:
        j = labels.index(moment_label)
        moments = points[:, j, :3] * moment_scale
    if problems:
        raise KneebraceDataError(problems)
    if angle_units == "rad":
        angles = np.degrees(angles)
    return C3DKneeData(
        side=side,
        time_s=np.arange(len(frames)) / rate,
        knee_angles_deg=np.asarray(angles, dtype=float),
        knee_moment_nmm=None if moments is None else np.asarray(moments, dtype=float),
        rate_hz=rate,
        labels=labels,
    )
