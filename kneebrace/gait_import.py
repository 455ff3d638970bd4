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
from pathlib import Path
from typing import Final, Literal

import numpy as np
import pandas as pd

from kneebrace.conventions import KneeSide
from kneebrace.errors import DataProblem, KneebraceDataError
from kneebrace.gait import (
    CONTROL_RATE_HZ,
    STRIDE_RANGE_S,
    FloatArray,
    GaitCycle,
    GaitProfile,
    pct_bw_m_to_nmm,
    pct_bw_to_n,
)
from kneebrace.gait_c3d import c3d_knee_sides
from kneebrace.gait_motion import parse_mot_header, read_c3d, read_opensim_mot
from kneebrace.gait_reading import (
    LOAD_COLUMNS,
    MIN_ROWS,
    FillMissing,
    FlexionSign,
    Interpolation,
    Source,
    build_profile,
    check_signals,
    check_time,
    missing_problem,
    numeric_column,
    read_text,
)

__all__ = [
    "BINARY_GAIT_FORMATS",
    "GAIT_FORMATS",
    "GaitFormat",
    "gait_cycle_from_profile",
    "gait_format",
    "read_gait_csv",
    "read_gait_file",
]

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
    text, default_name = read_text(source)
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
        problems.append(missing_problem("flexion_deg", ["flexion_deg"], file))
    for name, pct_column in LOAD_COLUMNS.items():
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
            problems.append(missing_problem(name, [name, pct_column], file))
    if problems:
        raise KneebraceDataError(problems)

    time_s = numeric_column(table, "time_s", file, problems)
    raw = {name: numeric_column(table, column, file, problems) for name, column in chosen.items()}
    check_time(time_s, file, problems)
    signals: dict[str, FloatArray] = {}
    for name, values in raw.items():
        if chosen[name] == "ap_force_pct_bw":
            values = pct_bw_to_n(values, float(body_weight_kg or 0.0))
        elif chosen[name] == "ie_torque_pct_bw_m":
            values = pct_bw_m_to_nmm(values, float(body_weight_kg or 0.0))
        signals[name] = values
    check_signals(signals, chosen, file, problems)
    if problems:
        raise KneebraceDataError(problems)
    return build_profile(
        time_s,
        signals,
        file=file,
        rate_hz=rate_hz,
        body_weight_kg=body_weight_kg,
        stride_time_s=stride_time_s,
        fill_missing=fill_missing,
        interpolation=interpolation,
    )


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
        text, _ = read_text(source)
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
        _, start = parse_mot_header(lines, None)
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
