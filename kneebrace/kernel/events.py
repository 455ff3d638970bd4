"""Safety events of the compiled supervisor: codes, log records, and their rendering.

The compiled supervisor (:mod:`kneebrace.kernel.supervisor`) logs every event as one float64
record in one of two bounded rings per run, as the reference
:class:`~kneebrace.reference_supervisor.SafetySupervisor` keeps
two logs (faults and info events; limit events), so frequent limit events never push a fault out.
This module names the codes and turns records back into the reference's
:class:`~kneebrace.safety.SafetyEvent` (same kind, severity, detail text and values), so
``fault_log()`` reads the same whichever implementation ran.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Final

import numpy as np
import numpy.typing as npt

from kneebrace.kernel._jit import code
from kneebrace.safety import (
    FAULT_KINDS,
    LIMIT_END,
    EventKind,
    LimitKind,
    SafetyEvent,
    Severity,
)

__all__ = [
    "ACTIVE_NAMES",
    "BAD_SEQUENCE",
    "BAD_VALUES",
    "COMMAND_CLIPPED",
    "FAULT_LOG",
    "FIRST_ACTIVE",
    "F_MAX_RAMP",
    "INVALID_COMMAND",
    "KIND_NAMES",
    "LIMITS_UPDATED",
    "LIMIT_LOG",
    "NON_FINITE_COMMAND",
    "NON_FINITE_MEASUREMENT",
    "NON_FINITE_SETTINGS",
    "NO_FAULT",
    "NO_REASON",
    "N_ACTIVE",
    "N_FAULTS",
    "N_VALUES",
    "RECORD_SIZE",
    "REC_KIND",
    "REC_N_VALUES",
    "REC_ORDINAL",
    "REC_REASON",
    "REC_SAMPLE",
    "REC_TIME",
    "REC_VALUES",
    "RESET",
    "RESET_REFUSED",
    "SENSOR_STALE",
    "SETTINGS_REJECTED",
    "SLEW_LIMITED",
    "SOFT_LIMIT_AP",
    "SOFT_LIMIT_IE",
    "WATCHDOG_FROZEN",
    "WATCHDOG_MISSING",
    "WHY_CHANNEL_MISSING",
    "WHY_NOT_A_MEASUREMENT",
    "WHY_NO_MEASUREMENT",
    "WHY_REPEATS",
    "WHY_TEXT",
    "event_detail",
    "event_values",
    "log_records",
    "render",
    "render_log",
    "severity",
    "why_text",
]

# -- kinds -------------------------------------------------------------------------------------
#: Fault kinds 0-5, in the order of :data:`kneebrace.safety.FAULT_KINDS`.
NON_FINITE_COMMAND = code(0)
INVALID_COMMAND = code(1)
NON_FINITE_MEASUREMENT = code(2)
NON_FINITE_SETTINGS = code(3)
WATCHDOG_MISSING = code(4)
WATCHDOG_FROZEN = code(5)
N_FAULTS = code(6)
#: Limit conditions 6-11 (severity "limit" when they start); ``kind + N_ACTIVE`` is their end.
COMMAND_CLIPPED = code(6)
SLEW_LIMITED = code(7)
F_MAX_RAMP = code(8)
SENSOR_STALE = code(9)
SOFT_LIMIT_AP = code(10)
SOFT_LIMIT_IE = code(11)
FIRST_ACTIVE = code(6)
N_ACTIVE = code(6)
#: Info events the Python side raises (settings, resets).
SETTINGS_REJECTED = code(18)
LIMITS_UPDATED = code(19)
RESET_REFUSED = code(20)
RESET = code(21)
NO_FAULT = code(-1)

ACTIVE_NAMES: Final[tuple[LimitKind, ...]] = (
    "command_clipped",
    "slew_limited",
    "f_max_ramp",
    "sensor_stale",
    "soft_limit_ap",
    "soft_limit_ie",
)
KIND_NAMES: Final[tuple[EventKind, ...]] = (
    *FAULT_KINDS,
    *ACTIVE_NAMES,
    *(LIMIT_END[name] for name in ACTIVE_NAMES),
    "settings_rejected",
    "limits_updated",
    "reset_refused",
    "reset",
)
assert KIND_NAMES[RESET] == "reset" and KIND_NAMES[NON_FINITE_SETTINGS] == "non_finite_settings"

# -- reasons (which detail text) ---------------------------------------------------------------
NO_REASON = code(0)
WHY_NO_MEASUREMENT = code(1)
WHY_NOT_A_MEASUREMENT = code(2)
WHY_CHANNEL_MISSING = code(3)
WHY_REPEATS = code(4)
BAD_VALUES = code(5)
BAD_SEQUENCE = code(6)
WHY_TEXT: Final = {
    WHY_NO_MEASUREMENT: "no measurement arrived",
    WHY_NOT_A_MEASUREMENT: "not a Measurement",
    WHY_CHANNEL_MISSING: "a sensor channel is missing",
    WHY_REPEATS: "sensor reading repeats (sequence or values)",
}

# -- records -----------------------------------------------------------------------------------
#: Fields of one log record: ordinal, sample index, time (s), kind, reason, value count, values.
REC_ORDINAL = code(0)
REC_SAMPLE = code(1)
REC_TIME = code(2)
REC_KIND = code(3)
REC_REASON = code(4)
REC_N_VALUES = code(5)
REC_VALUES = code(6)
N_VALUES = code(6)
RECORD_SIZE = REC_VALUES + N_VALUES
#: Ring 0 holds faults and info events, ring 1 limit events and their ends.
FAULT_LOG = code(0)
LIMIT_LOG = code(1)
#: How many values an event carries (the values count is an argument of the event log).
NO_VALUES, ONE_VALUE, TWO_VALUES, FIVE_VALUES = (code(n) for n in (0, 1, 2, 5))

_VALUE_NAMES: Final[dict[int, tuple[str, ...]]] = {
    NON_FINITE_COMMAND: ("command_medial_n", "command_lateral_n"),
    INVALID_COMMAND: ("command_medial_n", "command_lateral_n"),
    NON_FINITE_MEASUREMENT: (
        "sequence",
        "time_s",
        "flexion_deg",
        "ap_displacement_mm",
        "ie_rotation_deg",
    ),
    WATCHDOG_MISSING: ("stale_samples",),
    WATCHDOG_FROZEN: ("stale_samples",),
    COMMAND_CLIPPED: ("command_medial_n", "command_lateral_n"),
    SLEW_LIMITED: ("target_medial_n", "target_lateral_n"),
    F_MAX_RAMP: ("medial_n", "lateral_n"),
    SENSOR_STALE: ("stale_samples",),
    SOFT_LIMIT_AP: ("excess", "restraint_n"),
    SOFT_LIMIT_IE: ("excess", "restraint_n"),
    LIMITS_UPDATED: ("f_max_n",),
    RESET_REFUSED: ("stale_samples",),
}
_INTEGER_VALUES: Final = frozenset({"stale_samples", "sequence"})


def severity(kind: int) -> Severity:
    """``fault``, ``limit`` or ``info``, as the reference assigns them."""
    if kind < N_FAULTS:
        return "fault"
    if kind < FIRST_ACTIVE + N_ACTIVE:
        return "limit"
    return "info"


def why_text(reason: int, type_name: str | None = None) -> str:
    """The watchdog's reason text (a non-:class:`Measurement` names its type)."""
    if reason == WHY_NOT_A_MEASUREMENT:
        return f"not a Measurement: {type_name}"
    return WHY_TEXT[reason]


def _number(name: str, value: float) -> object:
    if name in _INTEGER_VALUES and math.isfinite(value):
        return int(value)
    if name == "sequence":
        return None  # NaN encodes an absent sequence number
    return float(value)


def event_values(kind: int, n_values: int, values: Sequence[float]) -> dict[str, object]:
    """The values dict of a record (the first ``n_values`` named values of its kind)."""
    base = kind - N_ACTIVE if FIRST_ACTIVE + N_ACTIVE <= kind < SETTINGS_REJECTED else kind
    names = _VALUE_NAMES.get(base, ())[:n_values]
    return {name: _number(name, v) for name, v in zip(names, values, strict=False)}


def event_detail(
    kind: int, reason: int, values: Sequence[float], *, type_name: str | None = None
) -> str:
    """The reference's detail text for a record (numbers taken from its values)."""
    if kind == NON_FINITE_COMMAND:
        return "controller command is NaN or inf"
    if kind == INVALID_COMMAND:
        return "command is not a real scalar"
    if kind == NON_FINITE_MEASUREMENT:
        if reason == BAD_SEQUENCE:
            return "sequence is not an integer"
        return "sensor reading is NaN, inf or not a number"
    if kind in (WATCHDOG_MISSING, WATCHDOG_FROZEN):
        why = why_text(reason, type_name)
        return f"{why} for {int(values[0])} samples (watchdog {int(values[1])})"
    if kind == COMMAND_CLIPPED:
        return f"command outside [0, {values[2]:g}] N"
    if kind == SLEW_LIMITED:
        return "command changes faster than the slew limit"
    if kind == F_MAX_RAMP:
        return f"ramping down to the lowered f_max_n = {values[2]:g} N"
    if kind == SENSOR_STALE:
        return why_text(reason, type_name)
    if kind in (SOFT_LIMIT_AP, SOFT_LIMIT_IE):
        dof, unit = ("AP", "mm") if kind == SOFT_LIMIT_AP else ("IE", "deg")
        return f"{dof} beyond the clinician limit {values[2]:.2f} {unit}"
    if FIRST_ACTIVE + N_ACTIVE <= kind < SETTINGS_REJECTED:
        return f"{ACTIVE_NAMES[kind - FIRST_ACTIVE - N_ACTIVE]} no longer active"
    if kind == LIMITS_UPDATED:
        return "settings applied"
    if kind == RESET_REFUSED:
        return "inputs are not valid yet (need fresh finite sensor data and finite commands)"
    if kind == RESET:
        return f"fault {FAULT_KINDS[int(values[0])]!r} cleared by reset"
    raise ValueError(f"event kind {kind} has its detail text on the Python side")


def render(record: npt.ArrayLike, *, type_name: str | None = None) -> SafetyEvent:
    """One log record as the reference's :class:`SafetyEvent`."""
    rec = np.asarray(record, dtype=float).tolist()
    kind = int(rec[REC_KIND])
    values = rec[REC_VALUES:]
    return SafetyEvent(
        time_s=rec[REC_TIME],
        sample_index=int(rec[REC_SAMPLE]),
        kind=KIND_NAMES[kind],
        severity=severity(kind),
        detail=event_detail(kind, int(rec[REC_REASON]), values, type_name=type_name),
        values=event_values(kind, int(rec[REC_N_VALUES]), values),
    )


def log_records(
    log: npt.NDArray[np.float64],
    written: npt.NDArray[np.int64],
    *,
    since: int = 0,
    n_events: int | None = None,
) -> npt.NDArray[np.float64]:
    """The records of one run's two rings (``log[2, cap, RECORD_SIZE]``) with ordinal
    ``>= since``, oldest first. Given ``n_events`` (the run's event count), only the ring slots
    written since then are read."""
    capacity = log.shape[1]
    kept = []
    for ring in (FAULT_LOG, LIMIT_LOG):
        total = int(written[ring])
        count = min(total, capacity)
        if n_events is not None:
            count = min(count, n_events - since)
        slots = np.arange(total - count, total) % capacity
        kept.append(log[ring, slots])
    records = np.concatenate(kept, axis=0)
    if since:
        records = records[records[:, REC_ORDINAL] >= since]
    return records[np.argsort(records[:, REC_ORDINAL], kind="stable")]


def render_log(
    log: npt.NDArray[np.float64],
    written: npt.NDArray[np.int64],
    overrides: Mapping[int, SafetyEvent] | None = None,
) -> list[dict[str, object]]:
    """``SafetySupervisor.fault_log()`` of one run: JSON-safe dicts, oldest first.

    ``overrides`` maps ordinals to events the Python side rendered itself (raw input objects,
    texts of refused settings).
    """
    out = []
    for record in log_records(log, written):
        ordinal = int(record[REC_ORDINAL])
        if overrides is not None and ordinal in overrides:
            out.append(overrides[ordinal].as_dict())
        else:
            out.append(render(record).as_dict())
    return out
