""":class:`KernelSupervisor`: the compiled supervisor behind ``SafetySupervisor``'s interface.

Everything numeric runs in :mod:`kneebrace.kernel.supervisor`; this adapter judges the Python
objects that arrive (a command that is not a real number, a ``Measurement`` holding a string or
an int too large for a float, an object that is no ``Measurement``), encodes them for the kernel,
and turns the kernel's log records back into the reference's events, with the offending objects
in their values. Settings are validated by :class:`~kneebrace.safety.SafetyLimits` itself. One
lock serialises the control loop's :meth:`step` and the clinician's :meth:`update_limits`,
:meth:`reset`, :meth:`status` and :meth:`fault_log`, as in the reference.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import threading
from collections.abc import Mapping

import numpy as np

from kneebrace.kernel import events as ev
from kneebrace.kernel import supervisor as compiled
from kneebrace.kernel._jit import DirectCall
from kneebrace.kernel.pack import SupervisorSettingsArrays, new_settings, soft_limit_points
from kneebrace.kernel.pack import write_supervisor_settings as _write_settings
from kneebrace.kernel.state import SupervisorStateArrays, new_supervisor_state
from kneebrace.kernel.supervisor import (
    ABSENT,
    NON_FINITE,
    NON_INTEGER_SEQUENCE,
    NOT_A_MEASUREMENT,
    PRESENT,
)

# The reference's own judges of Python objects and its settings parser: one definition each.
from kneebrace.safety import (
    _SEAL,
    FAULT_KINDS,
    FaultState,
    Measurement,
    SafetyEvent,
    SafetyLimits,
    SupervisedCommand,
    _check_range,
    _finite_real,
    _is_real,
    _json_number,
    _limits_from,
    _non_finite_fields,
)

__all__ = [
    "KernelSupervisor",
    "latch",
    "log_event",
    "reset_fault",
    "supervise",
]

_RAW_VALUE_KINDS = (ev.NON_FINITE_COMMAND, ev.INVALID_COMMAND)
supervise = DirectCall(compiled.supervise)
reset_fault = DirectCall(compiled.reset_fault)
log_event = DirectCall(compiled.log_event)
latch = DirectCall(compiled.latch)


def _as_float(value: object) -> float:
    try:
        return float(value)  # type: ignore[arg-type]
    except OverflowError:  # an int too large for a float: as non-finite as inf
        return math.inf


class KernelSupervisor:
    """Per-sample force supervisor on the compiled kernel; the interface and guarantees of
    :class:`kneebrace.reference_supervisor.SafetySupervisor` (see ``docs/safety.md``).

    Parameters
    ----------
    limits:
        Initial settings.
    dt_s:
        Sample period, s, in (0, 0.1].
    log_size:
        Events kept per log (faults and info; limits), in [1, 100000].
    """

    def __init__(self, limits: SafetyLimits, *, dt_s: float, log_size: int = 1000) -> None:
        if not isinstance(limits, SafetyLimits):
            raise TypeError(f"limits must be SafetyLimits, got {type(limits).__name__}")
        _check_range("dt_s", dt_s, 0.0, 0.1, lo_open=True)
        _check_range("log_size", log_size, 1, 100_000)
        self._dt_s = float(dt_s)
        arrays = new_settings(1, dt_s=self._dt_s, soft_points=soft_limit_points(limits))
        self._settings: SupervisorSettingsArrays = _write_settings(arrays.supervisor, 0, limits)
        self._state: SupervisorStateArrays = new_supervisor_state(1, log_size=int(log_size))
        self._limits = limits
        self._drained = 0  # events already rendered into _pending (or skipped)
        self._pending: list[SafetyEvent] = []
        self._overrides: dict[int, SafetyEvent] = {}  # events rendered with Python objects
        # fault_log's rendered records, keyed by the record's bytes (a record never changes;
        # rebuilt at each call, so it holds at most the log's records).
        self._rendered: dict[bytes, dict[str, object]] = {}
        self._settings_fault_detail = ""  # detail of a non_finite_settings fault
        self._fault_type_name: str | None = None  # the object a watchdog fault names
        self._held: Measurement | None = None
        self._lock = threading.RLock()

    # -- public API (as SafetySupervisor) -------------------------------------------------
    @property
    def limits(self) -> SafetyLimits:
        return self._limits

    @property
    def dt_s(self) -> float:
        return self._dt_s

    @property
    def sample_count(self) -> int:
        """Number of samples supervised so far (the next command's ``sample_index``)."""
        return int(self._state.sample_index[0])

    @property
    def fault(self) -> FaultState | None:
        s = self._state
        kind = int(s.fault_kind[0])
        if kind == ev.NO_FAULT:
            return None
        if kind == ev.NON_FINITE_SETTINGS:
            detail = self._settings_fault_detail
        else:
            detail = ev.event_detail(
                kind, int(s.fault_reason[0]), s.fault_values[0], type_name=self._fault_type_name
            )
        return FaultState(
            FAULT_KINDS[kind], detail, float(s.fault_time_s[0]), int(s.fault_sample_index[0])
        )

    def step(
        self,
        command_medial_n: float,
        command_lateral_n: float,
        measurement: Measurement | None,
    ) -> SupervisedCommand:
        """Supervise one sample (the reference's ``SafetySupervisor.step``)."""
        with self._lock:
            real = _is_real(command_medial_n) and _is_real(command_lateral_n)
            medial = _as_float(command_medial_n) if real else math.nan
            lateral = _as_float(command_lateral_n) if real else math.nan
            how, sequence, time_s, flexion, ap, ie, missing, type_name = _encode(measurement)
            first = int(self._state.n_events[0])
            had_fault = int(self._state.fault_kind[0]) != ev.NO_FAULT
            out_m, out_l = supervise(
                self._settings, self._state, 0, self._dt_s, medial, lateral, real, how,
                sequence, time_s, flexion, ap, ie, missing,
            )  # fmt: skip
            if how == PRESENT and int(self._state.stale_samples[0]) == 0:
                self._held = measurement
            if not had_fault and int(self._state.fault_kind[0]) != ev.NO_FAULT:
                self._fault_type_name = type_name  # a watchdog fault names the object
            raw = {"command_medial_n": command_medial_n, "command_lateral_n": command_lateral_n}
            self._drain(first, raw=raw, measurement=measurement, type_name=type_name)
            pending, self._pending = tuple(self._pending), []
            return SupervisedCommand(
                medial_n=float(out_m),
                lateral_n=float(out_l),
                fault=self.fault,
                events=pending,
                sample_index=self.sample_count - 1,
                supervisor_id=id(self),
                seal=_SEAL,
            )

    def reset(self) -> bool:
        """Clinician reset: clears the latched fault only if the last sample's inputs were
        valid; returns whether it cleared (``SafetySupervisor.reset``)."""
        with self._lock:
            first = int(self._state.n_events[0])
            cleared = bool(reset_fault(self._state, 0, self._dt_s))
            self._drain(first)
            return cleared

    def update_limits(self, new_limits: SafetyLimits | Mapping[str, object]) -> SafetyLimits:
        """Apply new settings (a :class:`SafetyLimits` or a mapping of fields to change);
        invalid ones raise ValueError and change nothing, non-finite ones also latch a fault
        (``SafetySupervisor.update_limits``)."""
        with self._lock:
            try:
                if isinstance(new_limits, SafetyLimits):
                    limits = dataclasses.replace(new_limits)  # re-validates
                elif isinstance(new_limits, Mapping):
                    limits = _limits_from(self._limits, new_limits)
                else:
                    raise ValueError(f"expected SafetyLimits or a mapping, got {new_limits!r}")
            except (ValueError, TypeError) as exc:
                bad = _non_finite_fields(new_limits)
                self._python_event(ev.SETTINGS_REJECTED, str(exc), {"non_finite_fields": str(bad)})
                if bad:
                    self._python_latch(f"non-finite settings {bad}: {exc}")
                raise ValueError(f"settings rejected: {exc}") from exc
            self._settings = _write_settings(self._settings, 0, limits)
            self._limits = limits
            first = int(self._state.n_events[0])
            log_event(
                self._state, 0, self._dt_s, ev.LIMITS_UPDATED, ev.NO_REASON, 1,
                limits.f_max_n, 0.0, 0.0, 0.0, 0.0, 0.0,
            )  # fmt: skip
            self._drain(first)
            return limits

    def fault_log(self) -> list[dict[str, object]]:
        """Logged events, oldest first, as JSON-safe dicts (for the dashboard and REST API)."""
        with self._lock:
            s = self._state
            self._prune_overrides()
            # What ev.render_log gives, rendering only the records not seen before: a dashboard
            # reads the log every second, and rendering all of a full log (1000 + 1000 events)
            # each time cost 180 ms, growing with the time a tab had run.
            rendered: dict[bytes, dict[str, object]] = {}
            out: list[dict[str, object]] = []
            for record in ev.log_records(s.log[0], s.log_written[0]):
                override = self._overrides.get(int(record[ev.REC_ORDINAL]))
                if override is not None:
                    out.append(override.as_dict())
                    continue
                key = record.tobytes()
                event = self._rendered.get(key)
                if event is None:
                    event = ev.render(record).as_dict()
                rendered[key] = event
                out.append({**event, "values": dict(event["values"])})  # type: ignore[call-overload]
            self._rendered = rendered
            return out

    def status(self) -> dict[str, object]:
        """Current state as a JSON-safe dict (``SafetySupervisor.status``)."""
        with self._lock:
            s = self._state
            k = int(s.sample_index[0])
            out = (float(s.output_n[0, 0]), float(s.output_n[0, 1]))
            fault = self.fault
            held: object = self._held
            if held is None and s.has_held[0]:  # stepped by the closed loop: the held reading
                sequence, time_s, flexion, ap, ie = s.held[0].tolist()
                number = None if math.isnan(sequence) else int(sequence)
                held = Measurement(number, time_s, flexion, ap, ie)
            active = [ev.ACTIVE_NAMES[i] for i in np.flatnonzero(s.active[0])]
            return {
                "sample_index": k,
                "time_s": k * self._dt_s,
                "dt_s": self._dt_s,
                "fault": None if fault is None else fault.as_dict(),
                "medial_n": out[0],
                "lateral_n": out[1],
                "effective_f_max_n": max(self._limits.f_max_n, *out),
                "stale_samples": int(s.stale_samples[0]),
                "watchdog_bound_s": self._limits.watchdog_bound_s(self._dt_s),
                "inputs_valid": bool(s.inputs_valid[0]),
                "active_limits": sorted(active),
                "last_measurement": None
                if held is None
                else {k: _json_number(v) for k, v in dataclasses.asdict(held).items()},  # type: ignore[call-overload]
                "limits": self._limits.as_dict(),
            }

    # -- for ClosedLoop ---------------------------------------------------------------------
    @property
    def settings_arrays(self) -> SupervisorSettingsArrays:
        """The compiled supervisor's settings (row 0)."""
        return self._settings

    @property
    def state_arrays(self) -> SupervisorStateArrays:
        """The compiled supervisor's state (row 0)."""
        return self._state

    def stepped_by_kernel(self) -> None:
        """The closed loop stepped the kernel directly: its events are in the log only."""
        with self._lock:
            self._drained = int(self._state.n_events[0])
            self._pending.clear()
            self._held = None  # the loop's readings are in state.held, not Measurement objects

    # -- internals ------------------------------------------------------------------------
    def _drain(
        self,
        first: int,
        *,
        raw: Mapping[str, object] | None = None,
        measurement: object = None,
        type_name: str | None = None,
    ) -> None:
        """Render the events logged since ordinal ``first`` into ``_pending``."""
        s = self._state
        if int(s.n_events[0]) == self._drained:
            return
        records = ev.log_records(
            s.log[0], s.log_written[0], since=self._drained, n_events=int(s.n_events[0])
        )
        for record in records:
            ordinal = int(record[ev.REC_ORDINAL])
            kind = int(record[ev.REC_KIND])
            reason = int(record[ev.REC_REASON])
            if ordinal in self._overrides:
                event = self._overrides[ordinal]
            else:
                event = ev.render(record, type_name=type_name)
                python_values: Mapping[str, object] | None = None
                if ordinal >= first and kind in _RAW_VALUE_KINDS and raw is not None:
                    python_values = raw
                elif ordinal >= first and kind == ev.NON_FINITE_MEASUREMENT:
                    if reason == ev.BAD_VALUES and isinstance(measurement, Measurement):
                        python_values = dataclasses.asdict(measurement)
                if python_values is not None or reason == ev.WHY_NOT_A_MEASUREMENT:
                    if python_values is not None:
                        event = dataclasses.replace(event, values=dict(python_values))
                    self._overrides[ordinal] = event
            self._pending.append(event)
        self._drained = int(s.n_events[0])

    def _python_event(self, kind: int, detail: str, values: Mapping[str, object]) -> None:
        first = int(self._state.n_events[0])
        ordinal = int(
            log_event(
                self._state, 0, self._dt_s, kind, ev.NO_REASON, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            )
        )
        k = int(self._state.sample_index[0])
        self._overrides[ordinal] = SafetyEvent(
            k * self._dt_s, k, ev.KIND_NAMES[kind], ev.severity(kind), detail, dict(values)
        )
        self._drain(first)

    def _python_latch(self, detail: str) -> None:
        first = int(self._state.n_events[0])
        had_fault = int(self._state.fault_kind[0]) != ev.NO_FAULT
        latch(
            self._state, 0, self._dt_s, ev.NON_FINITE_SETTINGS, ev.NO_REASON, 0,
            0.0, 0.0, 0.0, 0.0, 0.0,
        )  # fmt: skip
        if not had_fault:
            self._settings_fault_detail = detail
        for ordinal in range(first, int(self._state.n_events[0])):
            k = int(self._state.sample_index[0])
            self._overrides[ordinal] = SafetyEvent(
                k * self._dt_s, k, "non_finite_settings", "fault", detail, {}
            )
        self._drain(first)

    def _prune_overrides(self) -> None:
        if len(self._overrides) <= 2 * self._state.log.shape[2]:
            return
        s = self._state
        kept = {int(o) for o in ev.log_records(s.log[0], s.log_written[0])[:, ev.REC_ORDINAL]}
        self._overrides = {k: v for k, v in self._overrides.items() if k in kept}


def _encode(
    m: object,
) -> tuple[int, float, float, float, float, float, bool, str | None]:
    """A reading as the kernel's input: ``(how, sequence, time_s, flexion, ap, ie,
    channel_missing, type_name)``, judged as ``SafetySupervisor._check_measurement`` does."""
    nan = math.nan
    if m is None:
        return ABSENT, nan, nan, nan, nan, nan, False, None
    if not isinstance(m, Measurement):
        return NOT_A_MEASUREMENT, nan, nan, nan, nan, nan, False, type(m).__name__
    values = m.values()
    if any(v is not None and not _finite_real(v) for v in (*values, m.sequence)):
        numbers_ = [_as_float(v) if _is_real(v) else nan for v in (m.sequence, *values)]
        return NON_FINITE, *numbers_, False, None  # type: ignore[return-value]
    if m.sequence is not None and not isinstance(m.sequence, numbers.Integral):
        return NON_INTEGER_SEQUENCE, nan, nan, nan, nan, nan, False, None
    sequence = nan if m.sequence is None else float(m.sequence)
    time_s = nan if m.time_s is None else float(m.time_s)
    channels = [nan if v is None else float(v) for v in values[1:]]
    missing = any(v is None for v in values[1:])
    return PRESENT, sequence, time_s, *channels, missing, None  # type: ignore[return-value]
