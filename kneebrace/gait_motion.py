"""Joint-angle files: OpenSim motion files (``.mot`` / ``.sto``) and C3D motion capture.

Both give knee flexion (an angle whose sign depends on the model: :func:`detect_flexion_sign`
finds it when not given) and no knee loads a laxity model can use, so the loads come from the
normative profile at the same gait phase (``fill_missing="normative"``, thesis Sec. 4.3). Every
file is checked and resampled as every gait file is (:mod:`kneebrace.gait_reading`);
:func:`kneebrace.gait_import.read_gait_file` picks the reader from the file's ending.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import IO, Literal

import numpy as np
import numpy.typing as npt
import pandas as pd

from kneebrace.errors import DataProblem, KneebraceDataError
from kneebrace.gait import (
    FloatArray,
    GaitProfile,
)
from kneebrace.gait_c3d import ANGLE_LABELS, read_c3d_knee
from kneebrace.gait_reading import (
    MIN_ROWS,
    FillMissing,
    FlexionSign,
    Interpolation,
    Source,
    build_profile,
    check_signals,
    check_time,
    numeric_column,
    read_text,
)

__all__ = ["detect_flexion_sign", "parse_mot_header", "read_c3d", "read_opensim_mot"]


def parse_mot_header(lines: list[str], file: str | None) -> tuple[dict[str, str], int]:
    """Key=value header up to ``endheader``; returns the header and the index of the next line."""
    header: dict[str, str] = {}
    for i, line in enumerate(lines):
        stripped = line.strip()
        if stripped.lower() == "endheader":
            return header, i + 1
        if "=" in stripped:
            key, _, value = stripped.partition("=")
            header[key.strip().lower()] = value.strip().lower()
    raise KneebraceDataError(
        DataProblem("no 'endheader' line: not an OpenSim motion file", file=file)
    )


def read_opensim_mot(
    source: Source,
    *,
    file_name: str | None = None,
    side: Literal["r", "l"] | None = None,
    flexion_sign: FlexionSign = "auto",
    rate_hz: float = 1000.0,
    body_weight_kg: float | None = None,
    stride_time_s: float | None = None,
    fill_missing: FillMissing = "error",
    interpolation: Interpolation = "linear",
) -> GaitProfile:
    """Read knee flexion from an OpenSim ``.mot`` / ``.sto`` file and resample it to ``rate_hz``.

    The header runs up to ``endheader`` and must say ``inDegrees=yes`` or ``no`` (radians are
    converted). The next line names the columns (``time`` and ``knee_angle_r`` /
    ``knee_angle_l``). OpenSim models differ in the sign of knee flexion (negative in flexion
    in gait2392/gait2354, positive in Rajagopal 2015 and gait2392's successors): ``flexion_sign``
    says which the file uses, or ``"auto"`` detects it (:func:`detect_flexion_sign`).
    A motion file has no loads: pass ``fill_missing="normative"`` and ``body_weight_kg`` to take
    AP force and IE torque from the normative profile at the same gait phase.

    Parameters
    ----------
    source, file_name, rate_hz, body_weight_kg, stride_time_s, fill_missing, interpolation:
        As in :func:`read_gait_csv`.
    side:
        ``"r"`` or ``"l"``; None picks the only knee column present.
    flexion_sign:
        ``"negative"``: the file's knee angle is negative in flexion (flipped here);
        ``"positive"``: positive in flexion; ``"auto"`` (default): detected from the data.

    Raises
    ------
    KneebraceDataError
        Listing every problem with file, row (1-based data row after the column line) and column.
    """
    text, default_name = read_text(source)
    file = file_name if file_name is not None else default_name
    lines = text.splitlines()
    header, start = parse_mot_header(lines, file)
    problems: list[DataProblem] = []
    in_degrees = header.get("indegrees")
    if in_degrees not in ("yes", "no"):
        problems.append(
            DataProblem(
                f"header needs inDegrees=yes or inDegrees=no, found {in_degrees!r}", file=file
            )
        )
    body = [line for line in lines[start:] if line.strip()]
    if not body:
        raise KneebraceDataError(
            problems + [DataProblem("no column names after 'endheader'", file=file)]
        )
    columns = body[0].split()
    table_rows = [line.split() for line in body[1:]]
    if side is not None and side not in ("r", "l"):
        raise ValueError(f"side must be 'r', 'l' or None, got {side!r}")
    knee_columns = [c for c in ("knee_angle_r", "knee_angle_l") if c in columns]
    if side is not None:
        knee = f"knee_angle_{side}"
        if knee not in columns:
            problems.append(DataProblem(f"no column for the {side!r} knee", file=file, column=knee))
    elif len(knee_columns) == 1:
        knee = knee_columns[0]
    elif not knee_columns:
        knee = "knee_angle_r"
        problems.append(
            DataProblem(
                "unknown knee side: no 'knee_angle_r' or 'knee_angle_l' column",
                file=file,
                column=knee,
            )
        )
    else:
        knee = "knee_angle_r"
        problems.append(
            DataProblem(
                "both knees present: pass side='r' or side='l'", file=file, column="knee_angle_l"
            )
        )
    if "time" not in columns:
        problems.append(DataProblem("required column 'time' is missing", file=file, column="time"))
    if fill_missing == "error":
        problems.append(
            DataProblem(
                "a motion file has no AP force or IE torque: pass fill_missing='normative' and "
                "body_weight_kg to use the normative loads",
                file=file,
                column="ap_force_n, ie_torque_nmm",
            )
        )
    if len(table_rows) < MIN_ROWS:
        problems.append(
            DataProblem(f"needs at least {MIN_ROWS} data rows, has {len(table_rows)}", file=file)
        )
    for i, cells in enumerate(table_rows):
        if len(cells) != len(columns):
            problems.append(
                DataProblem(
                    f"has {len(cells)} cells, the header names {len(columns)} columns",
                    file=file,
                    row=i + 1,
                )
            )
    if problems:
        raise KneebraceDataError(problems)

    table = pd.DataFrame(table_rows, columns=columns)
    time_s = numeric_column(table, "time", file, problems)
    knee_angle = numeric_column(table, knee, file, problems)
    check_time(time_s, file, problems, column="time")
    angle = knee_angle if in_degrees == "yes" else np.degrees(knee_angle)
    flexion = _signed_flexion(angle, flexion_sign, column=knee, file=file, problems=problems)
    if problems:
        raise KneebraceDataError(problems)
    return build_profile(
        time_s,
        {"flexion_deg": flexion},
        file=file,
        rate_hz=rate_hz,
        body_weight_kg=body_weight_kg,
        stride_time_s=stride_time_s,
        fill_missing=fill_missing,
        interpolation=interpolation,
    )


def _signed_flexion(
    angle: FloatArray,
    flexion_sign: FlexionSign,
    *,
    column: str,
    file: str | None,
    problems: list[DataProblem],
) -> FloatArray:
    """Knee angle (deg) as flexion: flipped if negative in flexion (given or detected), range
    checked; a range problem says how to choose the other sign."""
    if flexion_sign not in ("auto", "positive", "negative"):
        raise ValueError(f"flexion_sign must be auto, positive or negative, got {flexion_sign!r}")
    sign = detect_flexion_sign(angle) if flexion_sign == "auto" else flexion_sign
    flexion = -angle if sign == "negative" else angle
    before = len(problems)
    check_signals({"flexion_deg": flexion}, {"flexion_deg": column}, file, problems)
    if len(problems) > before:
        other = "positive" if sign == "negative" else "negative"
        problems.append(
            DataProblem(
                f"knee flexion was read as {sign} in flexion"
                f"{' (detected)' if flexion_sign == 'auto' else ''}; if this model has flexion "
                f"{other}, choose flexion sign '{other}'",
                file=file,
                column=column,
            )
        )
    return flexion


def read_c3d(
    source: str | os.PathLike[str] | bytes | IO[bytes],
    *,
    file_name: str | None = None,
    side: Literal["r", "l"] | None = None,
    flexion_sign: FlexionSign = "auto",
    rate_hz: float = 1000.0,
    body_weight_kg: float | None = None,
    stride_time_s: float | None = None,
    fill_missing: FillMissing = "error",
    interpolation: Interpolation = "linear",
) -> GaitProfile:
    """Read knee flexion from a C3D file (Plug-in Gait ``LKneeAngles`` / ``RKneeAngles``, first
    component; :func:`kneebrace.gait_c3d.read_c3d_knee`) and resample it to ``rate_hz``.

    The knee moments are not used as loads (:mod:`kneebrace.gait_c3d` says why): pass
    ``fill_missing="normative"`` and ``body_weight_kg`` to take AP force and IE torque from the
    normative profile at the same gait phase, as for OpenSim motion files.

    Parameters
    ----------
    source:
        Path, bytes, or binary file object.
    side:
        ``"r"`` or ``"l"``; None picks the only knee present.
    file_name, flexion_sign, rate_hz, body_weight_kg, stride_time_s, fill_missing, interpolation:
        As in :func:`read_opensim_mot`.

    Raises
    ------
    KneebraceDataError
        Naming file, frame (row, 1-based) and channel of every problem.
    """
    knee = read_c3d_knee(source, file_name=file_name, side=side, with_moments=False)
    if file_name is None and isinstance(source, str | os.PathLike):
        file_name = Path(source).name
    problems: list[DataProblem] = []
    if fill_missing == "error":
        problems.append(
            DataProblem(
                "AP force and IE torque are not read from a C3D file: pass "
                "fill_missing='normative' and body_weight_kg to use the normative loads",
                file=file_name,
                column="ap_force_n, ie_torque_nmm",
            )
        )
    if knee.time_s.size < MIN_ROWS:
        problems.append(
            DataProblem(f"needs at least {MIN_ROWS} frames, has {knee.time_s.size}", file=file_name)
        )
    column = ANGLE_LABELS[knee.side]
    flexion = _signed_flexion(
        knee.flexion_deg, flexion_sign, column=column, file=file_name, problems=problems
    )
    if problems:
        raise KneebraceDataError(problems)
    return build_profile(
        knee.time_s,
        {"flexion_deg": flexion},
        file=file_name,
        rate_hz=rate_hz,
        body_weight_kg=body_weight_kg,
        stride_time_s=stride_time_s,
        fill_missing=fill_missing,
        interpolation=interpolation,
    )


def detect_flexion_sign(knee_angle_deg: npt.ArrayLike) -> Literal["positive", "negative"]:
    """Whether a knee angle signal is positive or negative in flexion.

    Walking flexes the knee to about 60 deg in swing and extends it to about 0 (slightly past
    at most): the larger excursion from zero is flexion.

    >>> detect_flexion_sign([-4.0, -17.0, -5.0, -60.0, -3.0])
    'negative'
    >>> detect_flexion_sign([3.0, 17.0, 2.0, 58.0, -1.0])
    'positive'
    """
    angle = np.asarray(knee_angle_deg, dtype=float)
    angle = angle[np.isfinite(angle)]
    if angle.size == 0:
        return "positive"
    return "negative" if -float(angle.min()) > float(angle.max()) else "positive"
