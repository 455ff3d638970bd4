"""What every gait reader shares: the checks of a file's columns, its resampling and the profile.

A reader (:func:`kneebrace.gait_import.read_gait_csv`,
:func:`kneebrace.gait_motion.read_opensim_mot`, :func:`kneebrace.gait_motion.read_c3d`) parses
its format into time and signal columns, then calls these: every problem is collected as a
:class:`~kneebrace.errors.DataProblem` naming file, row and column (:func:`check_time`,
:func:`check_signals`: flexion 0-90 deg, loads within the knee model's hard limit), and
:func:`build_profile` resamples to the simulation rate, fills missing loads from the normative
profile where asked, and finds the gait phase from the stride time and the heel strikes
(:mod:`kneebrace.gait_strides`). One implementation, so that every format is checked and
resampled alike.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Final, Literal

import numpy as np
import pandas as pd
from scipy.interpolate import PchipInterpolator

from kneebrace.conventions import (
    AP_LOAD_HARD_LIMIT_N,
    DEFAULT_BODY_WEIGHT_KG,
    FLEXION_MAX_DEG,
    FLEXION_MIN_DEG,
    IE_TORQUE_HARD_LIMIT_NMM,
)
from kneebrace.errors import DataProblem, KneebraceDataError
from kneebrace.gait import (
    STRIDE_RANGE_S,
    FloatArray,
    GaitProfile,
    normative_at_phase,
)
from kneebrace.gait_strides import detect_heel_strikes, estimate_stride_time_s

__all__ = [
    "HARD_LIMIT_TEXT",
    "LOAD_COLUMNS",
    "MIN_ROWS",
    "SIGNALS",
    "FillMissing",
    "FlexionSign",
    "Interpolation",
    "Source",
    "build_profile",
    "check_range",
    "check_signals",
    "check_time",
    "gait_phase_pct",
    "missing_problem",
    "numeric_column",
    "read_text",
    "resample",
]

Source = str | os.PathLike[str] | bytes | IO[str] | IO[bytes]
FillMissing = Literal["error", "normative"]
Interpolation = Literal["linear", "cubic"]
#: How a motion file's knee angle relates to flexion (see :func:`read_opensim_mot`).
FlexionSign = Literal["auto", "positive", "negative"]
#: Fewest data rows a gait file must have.
MIN_ROWS: Final = 4

#: Signals of a gait profile: column in N / N*mm, alternative %BW column.
LOAD_COLUMNS: Final = {
    "ap_force_n": "ap_force_pct_bw",
    "ie_torque_nmm": "ie_torque_pct_bw_m",
}
SIGNALS: Final = ("flexion_deg", "ap_force_n", "ie_torque_nmm")


def read_text(source: Source) -> tuple[str, str | None]:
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


def numeric_column(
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


def check_time(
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


def check_range(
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


def check_signals(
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
        limit = "the operating range" if name == "flexion_deg" else HARD_LIMIT_TEXT
        check_range(values, low, high, unit, columns[name], file, problems, what=what, limit=limit)


#: How a load beyond the hard limit is named (``docs/model.md``, departure 3).
HARD_LIMIT_TEXT = "the knee model's hard limit (twice the thesis's operating range)"


def resample(
    time_s: FloatArray, values: FloatArray, grid_s: FloatArray, interpolation: Interpolation
) -> FloatArray:
    if interpolation == "linear":
        return np.interp(grid_s, time_s, values)
    # shape-preserving cubic (PCHIP): no overshoot, so resampled values stay inside the data range
    return np.asarray(PchipInterpolator(time_s, values)(grid_s), dtype=float)


def gait_phase_pct(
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


def build_profile(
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
        name: resample(time_s, values, grid_s, interpolation) for name, values in signals.items()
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
        np.full(n, np.nan) if stride is None else gait_phase_pct(flexion, grid_s, rate_hz, stride)
    )
    missing = [name for name in SIGNALS if name not in resampled]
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
            zip(SIGNALS, normative_at_phase(phase, body_weight_kg=weight_kg), strict=True)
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


def missing_problem(name: str, alternatives: Sequence[str], file: str | None) -> DataProblem:
    options = " or ".join(repr(c) for c in alternatives)
    return DataProblem(
        f"required column {options} is missing (or pass fill_missing='normative')",
        file=file,
        column=alternatives[0],
    )
