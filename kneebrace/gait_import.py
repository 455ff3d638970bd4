"""Import measured gait: CSV tables, OpenSim ``.mot`` / ``.sto`` motion files and C3D files.

The readers check the whole file, collect every problem (file, row, column, reason) and raise one
:class:`~kneebrace.errors.KneebraceDataError`, then resample to a uniform grid at the simulation
rate and return a :class:`~kneebrace.gait.GaitProfile`.

Missing signals are an error by default. With ``fill_missing="normative"`` each missing signal is
taken from :func:`~kneebrace.gait.normative_at_phase` at the imported profile's gait phase
(phase-aligned; loads scaled with ``body_weight_kg``), so that an OpenSim flexion trace can drive
the model with the synthesized loads of thesis Sec. 4.3.

The gait phase comes from the stride time (given, or estimated from flexion with
:func:`~kneebrace.gait_strides.estimate_stride_time_s`) and the heel strikes found by
:func:`~kneebrace.gait_strides.detect_heel_strikes`, linear in time between heel strikes. If the
stride cannot be found (e.g. a single cycle, and no ``stride_time_s``), ``stride_time_s`` is None
and the phase is NaN. If no heel strike is found, the file is taken to start at heel strike.
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Final, Literal

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy.interpolate import PchipInterpolator

from kneebrace.conventions import (
    AP_LOAD_HARD_LIMIT_N,
    DEFAULT_BODY_WEIGHT_KG,
    FLEXION_MAX_DEG,
    FLEXION_MIN_DEG,
    IE_TORQUE_HARD_LIMIT_NMM,
    KneeSide,
)
from kneebrace.errors import DataProblem, KneebraceDataError
from kneebrace.gait import (
    CONTROL_RATE_HZ,
    STRIDE_RANGE_S,
    FloatArray,
    GaitCycle,
    GaitProfile,
    normative_at_phase,
    pct_bw_m_to_nmm,
    pct_bw_to_n,
)
from kneebrace.gait_c3d import ANGLE_LABELS, c3d_knee_sides, read_c3d_knee
from kneebrace.gait_strides import detect_heel_strikes, estimate_stride_time_s

__all__ = [
    "BINARY_GAIT_FORMATS",
    "GAIT_FORMATS",
    "MIN_ROWS",
    "FillMissing",
    "FlexionSign",
    "GaitFormat",
    "Interpolation",
    "Source",
    "detect_flexion_sign",
    "gait_cycle_from_profile",
    "gait_format",
    "read_c3d",
    "read_gait_csv",
    "read_gait_file",
    "read_opensim_mot",
]

Source = str | os.PathLike[str] | bytes | IO[str] | IO[bytes]
FillMissing = Literal["error", "normative"]
Interpolation = Literal["linear", "cubic"]
#: How a motion file's knee angle relates to flexion (see :func:`read_opensim_mot`).
FlexionSign = Literal["auto", "positive", "negative"]
#: Gait file formats: CSV tables, OpenSim motion files (.mot, .sto), C3D motion capture (.c3d).
GaitFormat = Literal["csv", "mot", "c3d"]
#: Every gait format, and the file endings that say it (:func:`gait_format`).
GAIT_FORMATS: Final[dict[GaitFormat, tuple[str, ...]]] = {
    "csv": (".csv",),
    "mot": (".mot", ".sto"),
    "c3d": (".c3d",),
}
#: Gait formats that are binary (not UTF-8 text).
BINARY_GAIT_FORMATS: Final[frozenset[GaitFormat]] = frozenset({"c3d"})

#: Fewest data rows a gait file must have.
MIN_ROWS: Final = 4

#: Signals of a gait profile: column in N / N*mm, alternative %BW column.
_LOAD_COLUMNS: Final = {
    "ap_force_n": "ap_force_pct_bw",
    "ie_torque_nmm": "ie_torque_pct_bw_m",
}
_SIGNALS: Final = ("flexion_deg", "ap_force_n", "ie_torque_nmm")


def _read_text(source: Source) -> tuple[str, str | None]:
    """File text and the file name to show in errors (base name only, never a server path)."""
    if isinstance(source, str | os.PathLike):
        path = Path(source)
        return path.read_text(encoding="utf-8-sig"), path.name
    if isinstance(source, bytes):
        return source.decode("utf-8-sig"), None
    raw = source.read()
    text = raw.decode("utf-8-sig") if isinstance(raw, bytes) else raw
    name = getattr(source, "name", None)
    return text, Path(name).name if isinstance(name, str) else None


def _numeric_column(
    table: pd.DataFrame, column: str, file: str | None, problems: list[DataProblem]
) -> FloatArray:
    """Column as floats; every non-numeric or non-finite cell becomes a problem (NaN here)."""
    text = table[column].astype(str).str.strip()
    values = pd.to_numeric(text, errors="coerce").to_numpy(dtype=float)
    for i in np.flatnonzero(~np.isfinite(values)):
        cell = text.iloc[i]
        blank = cell == "" or cell.lower() == "nan"
        numeric = pd.notna(pd.to_numeric(cell, errors="coerce")) or blank
        reason = (
            "value is missing"
            if blank
            else ("value is not finite" if numeric else f"value {cell!r} is not a number")
        )
        problems.append(DataProblem(reason, file=file, row=int(i) + 1, column=column))
    return values


def _check_time(
    time_s: FloatArray, file: str | None, problems: list[DataProblem], *, column: str = "time_s"
) -> None:
    steps = np.diff(time_s)
    for i in np.flatnonzero(np.isfinite(steps) & (steps <= 0)):
        problems.append(
            DataProblem(
                f"time {time_s[i + 1]:g} s does not increase (previous row {time_s[i]:g} s)",
                file=file,
                row=int(i) + 2,
                column=column,
            )
        )


def _check_range(
    values: FloatArray,
    low: float,
    high: float,
    unit: str,
    column: str,
    file: str | None,
    problems: list[DataProblem],
    *,
    what: str,
    limit: str = "the operating range",
) -> None:
    for i in np.flatnonzero(np.isfinite(values) & ((values < low) | (values > high))):
        problems.append(
            DataProblem(
                f"{what} {values[i]:g} {unit} is outside {limit} [{low:g}, {high:g}] {unit}",
                file=file,
                row=int(i) + 1,
                column=column,
            )
        )


def _check_signals(
    signals: dict[str, FloatArray],
    columns: dict[str, str],
    file: str | None,
    problems: list[DataProblem],
) -> None:
    """Range checks on signals in model units; ``columns`` maps signal -> column in the file."""
    limits = {
        "flexion_deg": (FLEXION_MIN_DEG, FLEXION_MAX_DEG, "deg", "flexion"),
        "ap_force_n": (-AP_LOAD_HARD_LIMIT_N, AP_LOAD_HARD_LIMIT_N, "N", "AP force"),
        "ie_torque_nmm": (
            -IE_TORQUE_HARD_LIMIT_NMM,
            IE_TORQUE_HARD_LIMIT_NMM,
            "N*mm",
            "IE torque",
        ),
    }
    for name, values in signals.items():
        low, high, unit, what = limits[name]
        limit = "the operating range" if name == "flexion_deg" else _HARD_LIMIT
        _check_range(values, low, high, unit, columns[name], file, problems, what=what, limit=limit)


#: How a load beyond the hard limit is named (``docs/model.md``, departure 3).
_HARD_LIMIT = "the knee model's hard limit (twice the thesis's operating range)"


def _resample(
    time_s: FloatArray, values: FloatArray, grid_s: FloatArray, interpolation: Interpolation
) -> FloatArray:
    if interpolation == "linear":
        return np.interp(grid_s, time_s, values)
    # shape-preserving cubic (PCHIP): no overshoot, so resampled values stay inside the data range
    return np.asarray(PchipInterpolator(time_s, values)(grid_s), dtype=float)


def _gait_phase_pct(
    flexion_deg: FloatArray | None, grid_s: FloatArray, rate_hz: float, stride: float
) -> FloatArray:
    """Phase (%) from heel strikes: linear in time between them (a gap of about m strides counts
    as m cycles, for a missed swing peak), extrapolated with ``stride`` before the first and after
    the last one. The first sample is taken as heel strike if none is detected."""
    strikes_s = np.zeros(0)
    if flexion_deg is not None:
        strikes_s = grid_s[detect_heel_strikes(flexion_deg, rate_hz, stride_time_s=stride)]
    if strikes_s.size == 0:
        strikes_s = grid_s[:1]
    counts = np.concatenate(
        [[0.0], np.cumsum(np.maximum(1.0, np.rint(np.diff(strikes_s) / stride)))]
    )
    cycles = np.interp(grid_s, strikes_s, counts)
    before = grid_s < strikes_s[0]
    after = grid_s > strikes_s[-1]
    cycles[before] = (grid_s[before] - strikes_s[0]) / stride
    cycles[after] = counts[-1] + (grid_s[after] - strikes_s[-1]) / stride
    fraction = cycles - np.floor(cycles + 1e-9)
    return np.clip(fraction, 0.0, None) * 100.0


def _build_profile(
    time_s: FloatArray,
    signals: dict[str, FloatArray],
    *,
    file: str | None,
    rate_hz: float,
    body_weight_kg: float | None,
    stride_time_s: float | None,
    fill_missing: FillMissing,
    interpolation: Interpolation,
) -> GaitProfile:
    """Resample checked signals, find the stride and phase, fill missing signals if asked."""
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    if interpolation not in ("linear", "cubic"):
        raise ValueError(f"interpolation must be 'linear' or 'cubic', got {interpolation!r}")
    if fill_missing not in ("error", "normative"):
        raise ValueError(f"fill_missing must be 'error' or 'normative', got {fill_missing!r}")
    n = int(np.floor((time_s[-1] - time_s[0]) * rate_hz + 1e-9)) + 1
    if n < 2:
        raise KneebraceDataError(
            DataProblem(
                f"recording of {time_s[-1] - time_s[0]:g} s gives fewer than 2 samples at "
                f"{rate_hz:g} Hz",
                file=file,
                column="time_s",
            )
        )
    grid_s = time_s[0] + np.arange(n) / rate_hz
    resampled = {
        name: _resample(time_s, values, grid_s, interpolation) for name, values in signals.items()
    }
    flexion = resampled.get("flexion_deg")
    stride = stride_time_s
    if stride is not None and not (np.isfinite(stride) and stride > 0):
        raise ValueError(f"stride_time_s must be positive or None, got {stride}")
    if stride is None and flexion is not None:
        try:
            stride = estimate_stride_time_s(flexion, rate_hz)
        except KneebraceDataError:
            stride = None
    duration_s = float(time_s[-1] - time_s[0])
    if stride is None and STRIDE_RANGE_S[0] <= duration_s <= STRIDE_RANGE_S[1]:
        # Shorter than two strides (no autocorrelation peak): the file is one stride, from its
        # first to its last row (a periodic file, docs/gait.md).
        stride = duration_s
    phase = (
        np.full(n, np.nan) if stride is None else _gait_phase_pct(flexion, grid_s, rate_hz, stride)
    )
    missing = [name for name in _SIGNALS if name not in resampled]
    if missing and fill_missing == "error":
        raise KneebraceDataError(
            [
                DataProblem(
                    f"signal {name!r} is missing (or pass fill_missing='normative')",
                    file=file,
                    column=name,
                )
                for name in missing
            ]
        )
    if missing:
        if stride is None:
            raise KneebraceDataError(
                DataProblem(
                    "cannot fill the missing signals from the normative profile: the stride is "
                    "unknown (pass stride_time_s)",
                    file=file,
                    column=", ".join(missing),
                )
            )
        if body_weight_kg is None and missing != ["flexion_deg"]:
            raise KneebraceDataError(
                DataProblem(
                    "filling loads from the normative profile needs body_weight_kg",
                    file=file,
                    column=", ".join(missing),
                )
            )
        # without a body weight only flexion is filled, and flexion does not depend on it
        weight_kg = DEFAULT_BODY_WEIGHT_KG if body_weight_kg is None else body_weight_kg
        normative = dict(
            zip(_SIGNALS, normative_at_phase(phase, body_weight_kg=weight_kg), strict=True)
        )
        for name in missing:
            resampled[name] = normative[name]
    return GaitProfile(
        time_s=grid_s,
        gait_phase_pct=phase,
        flexion_deg=resampled["flexion_deg"],
        ap_force_n=resampled["ap_force_n"],
        ie_torque_nmm=resampled["ie_torque_nmm"],
        rate_hz=float(rate_hz),
        stride_time_s=None if stride is None else float(stride),
        body_weight_kg=None if body_weight_kg is None else float(body_weight_kg),
        source=file or "imported",
    )


def _missing_problem(name: str, alternatives: Sequence[str], file: str | None) -> DataProblem:
    options = " or ".join(repr(c) for c in alternatives)
    return DataProblem(
        f"required column {options} is missing (or pass fill_missing='normative')",
        file=file,
        column=alternatives[0],
    )


def read_gait_csv(
    source: Source,
    *,
    file_name: str | None = None,
    rate_hz: float = 1000.0,
    body_weight_kg: float | None = None,
    stride_time_s: float | None = None,
    fill_missing: FillMissing = "error",
    interpolation: Interpolation = "linear",
) -> GaitProfile:
    """Read a measured gait CSV and resample it to ``rate_hz``.

    Columns: ``time_s`` (required, strictly increasing) and ``flexion_deg``, ``ap_force_n`` (or
    ``ap_force_pct_bw`` with ``body_weight_kg``), ``ie_torque_nmm`` (or ``ie_torque_pct_bw_m``,
    OrthoLoad's %BW*m, with ``body_weight_kg``). Other columns are ignored.

    Parameters
    ----------
    source:
        Path, or text / binary file object (e.g. an upload).
    file_name:
        Name shown in error messages; defaults to the base name of ``source``.
    rate_hz:
        Simulation sample rate in Hz of the returned profile.
    body_weight_kg:
        Body weight in kg, needed for %BW columns and for filling loads.
    stride_time_s:
        Stride duration in s; estimated from flexion when None.
    fill_missing:
        ``"error"`` (default): a missing signal is an error. ``"normative"``: fill it from the
        normative profile at the same gait phase.
    interpolation:
        ``"linear"`` or ``"cubic"`` (shape-preserving PCHIP, never overshoots the data).

    Raises
    ------
    KneebraceDataError
        Listing every problem with file, row (1-based data row) and column.
    """
    text, default_name = _read_text(source)
    file = file_name if file_name is not None else default_name
    try:
        table = pd.read_csv(
            io.StringIO(text), dtype=str, keep_default_na=False, skipinitialspace=True
        )
    except (pd.errors.ParserError, pd.errors.EmptyDataError) as error:
        raise KneebraceDataError(
            DataProblem(f"not a readable CSV table: {error}", file=file)
        ) from error
    table.columns = [str(c).strip() for c in table.columns]
    problems: list[DataProblem] = []
    for column in {c for c in table.columns if list(table.columns).count(c) > 1}:
        problems.append(DataProblem("column appears more than once", file=file, column=column))
    if "time_s" not in table.columns:
        problems.append(
            DataProblem("required column 'time_s' is missing", file=file, column="time_s")
        )
    if len(table) < MIN_ROWS:
        problems.append(
            DataProblem(f"needs at least {MIN_ROWS} data rows, has {len(table)}", file=file)
        )
    # which file column supplies each signal, and its factor to model units
    chosen: dict[str, str] = {}
    if "flexion_deg" in table.columns:
        chosen["flexion_deg"] = "flexion_deg"
    elif fill_missing == "error":
        problems.append(_missing_problem("flexion_deg", ["flexion_deg"], file))
    for name, pct_column in _LOAD_COLUMNS.items():
        present = [c for c in (name, pct_column) if c in table.columns]
        if len(present) == 2:
            problems.append(
                DataProblem(
                    f"give either {name!r} or {pct_column!r}, not both",
                    file=file,
                    column=pct_column,
                )
            )
        elif present == [pct_column] and body_weight_kg is None:
            problems.append(
                DataProblem("a %BW column needs body_weight_kg", file=file, column=pct_column)
            )
        elif present:
            chosen[name] = present[0]
        elif fill_missing == "error":
            problems.append(_missing_problem(name, [name, pct_column], file))
    if problems:
        raise KneebraceDataError(problems)

    time_s = _numeric_column(table, "time_s", file, problems)
    raw = {name: _numeric_column(table, column, file, problems) for name, column in chosen.items()}
    _check_time(time_s, file, problems)
    signals: dict[str, FloatArray] = {}
    for name, values in raw.items():
        if chosen[name] == "ap_force_pct_bw":
            values = pct_bw_to_n(values, float(body_weight_kg or 0.0))
        elif chosen[name] == "ie_torque_pct_bw_m":
            values = pct_bw_m_to_nmm(values, float(body_weight_kg or 0.0))
        signals[name] = values
    _check_signals(signals, chosen, file, problems)
    if problems:
        raise KneebraceDataError(problems)
    return _build_profile(
        time_s,
        signals,
        file=file,
        rate_hz=rate_hz,
        body_weight_kg=body_weight_kg,
        stride_time_s=stride_time_s,
        fill_missing=fill_missing,
        interpolation=interpolation,
    )


def _parse_mot_header(lines: list[str], file: str | None) -> tuple[dict[str, str], int]:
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
    text, default_name = _read_text(source)
    file = file_name if file_name is not None else default_name
    lines = text.splitlines()
    header, start = _parse_mot_header(lines, file)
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
    time_s = _numeric_column(table, "time", file, problems)
    knee_angle = _numeric_column(table, knee, file, problems)
    _check_time(time_s, file, problems, column="time")
    angle = knee_angle if in_degrees == "yes" else np.degrees(knee_angle)
    flexion = _signed_flexion(angle, flexion_sign, column=knee, file=file, problems=problems)
    if problems:
        raise KneebraceDataError(problems)
    return _build_profile(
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
    _check_signals({"flexion_deg": flexion}, {"flexion_deg": column}, file, problems)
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
    return _build_profile(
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


def gait_format(file_name: str) -> GaitFormat:
    """The format a gait file's name says: ``.csv`` -> csv, ``.mot`` / ``.sto`` -> mot,
    ``.c3d`` -> c3d (:data:`GAIT_FORMATS`).

    Raises
    ------
    KneebraceDataError
        For any other ending (naming the file).
    """
    suffix = Path(file_name).suffix.lower()
    for fmt, suffixes in GAIT_FORMATS.items():
        if suffix in suffixes:
            return fmt
    raise KneebraceDataError(
        DataProblem(
            "unknown gait file type: expected .csv, an OpenSim .mot / .sto, or a .c3d",
            file=file_name,
        )
    )


def read_gait_file(
    source: Source,
    *,
    file_name: str | None = None,
    format: GaitFormat | None = None,
    body_weight_kg: float,
    knee_side: KneeSide | None = None,
    flexion_sign: FlexionSign = "auto",
    rate_hz: float = CONTROL_RATE_HZ,
) -> GaitCycle:
    """The one reader of gait files for every interface (CLI, REST, dashboard).

    A CSV (:func:`read_gait_csv`), an OpenSim motion file (:func:`read_opensim_mot`) or a C3D
    file (:func:`read_c3d`; the motion files' loads come from the normative profile at the same
    gait phase, scaled to ``body_weight_kg``, thesis Sec. 4.3) becomes the
    :class:`~kneebrace.gait.GaitCycle` a closed loop repeats:

    * a file shorter than two strides is one stride, from its first to its last row (the last
      row is the start of the next stride);
    * a longer file keeps its complete strides, from the first detected heel strike to the last
      (:func:`~kneebrace.gait_strides.detect_heel_strikes`); the partial strides before and after
      are left out and the strides play in their recorded order;
    * every stride must last 0.5-3 s.

    Parameters
    ----------
    source:
        Path, or text / binary file object (e.g. an upload).
    file_name:
        Name shown in messages (default: the base name of ``source``); its ending gives the
        format when ``format`` is None.
    format:
        ``"csv"``, ``"mot"`` (.mot and .sto) or ``"c3d"``.
    body_weight_kg:
        Patient body weight, kg (for %BW load columns and the normative loads of motion files).
    knee_side:
        The patient's knee: which knee of a motion or C3D file with both knees is used (a
        file with one knee uses that one).
    flexion_sign:
        Sign convention of a motion file's knee angle (see :func:`read_opensim_mot`).
    rate_hz:
        Control rate of the returned cycle, Hz.

    Raises
    ------
    KneebraceDataError
        Naming file, row and column of every problem.
    """
    if file_name is None:
        file_name = Path(str(getattr(source, "name", source))).name
    fmt = format if format is not None else gait_format(file_name)
    if fmt == "csv":
        profile = read_gait_csv(
            source, file_name=file_name, rate_hz=rate_hz, body_weight_kg=body_weight_kg
        )
        details = "CSV"
    elif fmt == "mot":
        text, _ = _read_text(source)
        side = _motion_side(text, knee_side)
        profile = read_opensim_mot(
            io.StringIO(text),
            file_name=file_name,
            side=side,
            flexion_sign=flexion_sign,
            rate_hz=rate_hz,
            body_weight_kg=body_weight_kg,
            fill_missing="normative",
        )
        details = f"OpenSim motion, {'right' if side == 'r' else 'left'} knee, normative loads"
    elif fmt == "c3d":
        raw = _read_bytes(source)
        sides = c3d_knee_sides(raw, file_name=file_name)
        side = sides[0] if len(sides) == 1 else _side_letter(knee_side)
        profile = read_c3d(
            raw,
            file_name=file_name,
            side=side,
            flexion_sign=flexion_sign,
            rate_hz=rate_hz,
            body_weight_kg=body_weight_kg,
            fill_missing="normative",
        )
        details = f"C3D, {'right' if side == 'r' else 'left'} knee angles, normative loads"
    else:
        raise ValueError(f"format must be one of {', '.join(GAIT_FORMATS)}, got {fmt!r}")
    return gait_cycle_from_profile(profile, name=file_name, details=details)


def _motion_side(text: str, knee_side: KneeSide | None) -> Literal["r", "l"] | None:
    """The knee column to read: the only one present, else the patient's side."""
    lines = text.splitlines()
    try:
        _, start = _parse_mot_header(lines, None)
    except KneebraceDataError:
        return None  # read_opensim_mot reports it with the file name
    body = [line for line in lines[start:] if line.strip()]
    columns = body[0].split() if body else []
    present = [s for s in ("r", "l") if f"knee_angle_{s}" in columns]
    if len(present) == 1:
        return present[0]  # type: ignore[return-value]
    return _side_letter(knee_side)


def _side_letter(knee_side: KneeSide | None) -> Literal["r", "l"] | None:
    if knee_side is None:
        return None
    return "r" if knee_side == "right" else "l"


def _read_bytes(source: Source | bytes) -> bytes:
    """The bytes of a binary gait file (path, bytes or binary file object)."""
    if isinstance(source, bytes):
        return source
    if isinstance(source, str | os.PathLike):
        return Path(source).read_bytes()
    raw = source.read()
    if not isinstance(raw, bytes):
        raise TypeError("a C3D file is binary: pass bytes or a file opened in binary mode")
    return raw


def gait_cycle_from_profile(profile: GaitProfile, *, name: str, details: str = "") -> GaitCycle:
    """The repeating :class:`~kneebrace.gait.GaitCycle` of an imported profile (see
    :func:`read_gait_file` for what is kept)."""
    rate = profile.rate_hz
    duration_s = float(profile.time_s[-1] - profile.time_s[0])
    stride_s = profile.stride_time_s
    low, high = STRIDE_RANGE_S
    if stride_s is None:
        raise KneebraceDataError(
            DataProblem(
                f"no gait cycle found in {duration_s:.3g} s: a gait file holds one stride of "
                f"{low:g}-{high:g} s, or several",
                file=name,
            )
        )
    if duration_s < 1.5 * stride_s:
        starts = np.array([0, int(round(duration_s * rate))])
    else:
        starts = profile.stride_indices()
    if starts.size < 2:
        raise KneebraceDataError(
            DataProblem("fewer than two heel strikes found: no complete stride", file=name)
        )
    lengths_s = np.diff(starts) / rate
    problems = [
        DataProblem(
            f"stride {i + 1} (from t = {profile.time_s[starts[i]]:.3g} s) lasts "
            f"{length:.3g} s, outside {low:g}-{high:g} s",
            file=name,
            column="time_s",
        )
        for i, length in enumerate(lengths_s)
        if not low - 0.5 / rate <= length <= high + 0.5 / rate
    ]
    if problems:
        raise KneebraceDataError(problems)
    unit = slice(int(starts[0]), int(starts[-1]))
    return GaitCycle(
        name=name,
        rate_hz=rate,
        flexion_deg=profile.flexion_deg[unit],
        ap_force_n=profile.ap_force_n[unit],
        ie_torque_nmm=profile.ie_torque_nmm[unit],
        stride_starts=tuple(int(i) for i in starts[:-1] - starts[0]),
        body_weight_kg=profile.body_weight_kg,
        details=details,
    )
