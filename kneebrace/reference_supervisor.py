"""The plain-Python safety supervisor: the reference the compiled kernel's supervisor is checked
against.

The brace's supervisor runs in the compiled kernel (:mod:`kneebrace.kernel.supervisor`, driven
through :class:`kneebrace.kernel.KernelSupervisor` by every loop: batch runs, the dashboard and
REST jobs). :class:`SafetySupervisor` here is the same specification written out in plain Python,
one readable statement a check, for two users only: the tests, which run the supervisor's example
and hypothesis suites against both and compare them sample by sample, and
:mod:`kneebrace.reference_loop` (the reference closed loop that ``kneebrace bench`` times beside
the kernel). Nothing in the product imports it (``tests/kneebrace/test_reference_path.py``).

What it guarantees, for *any* input sequence, is stated once, in :mod:`kneebrace.safety` and
``docs/safety.md``; the vocabulary it speaks (limits, measurements, events, faults, the sealed
:class:`~kneebrace.safety.SupervisedCommand`) is that module's. :class:`ActuatorPath` is the
reference's one way from a controller command to an actuator sink.
"""

from __future__ import annotations

import collections
import dataclasses
import numbers
import threading
from collections.abc import Callable, Mapping

from kneebrace.conventions import Dof
from kneebrace.safety import (
    _LIMIT_ENDS,
    _SEAL,
    _SOFT_LIMIT,
    LIMIT_END,
    EventKind,
    FaultKind,
    FaultState,
    LimitKind,
    Measurement,
    SafetyEvent,
    SafetyLimits,
    Severity,
    SupervisedCommand,
    UnsupervisedCommandError,
    _check_range,
    _finite_real,
    _is_real,
    _json_number,
    _limits_from,
    _non_finite_fields,
    forces_from_supervised,
    restraint_force_n,
)

__all__ = ["ActuatorPath", "SafetySupervisor"]


class SafetySupervisor:
    """Per-sample force supervisor (see the module docstring for its guarantees).

    Parameters
    ----------
    limits:
        Initial settings.
    dt_s:
        Sample period, s, in (0, 0.1].
    log_size:
        Events kept in the log, in [1, 100000], oldest dropped first. Faults and info events and
        limit events are kept in two logs of this size, so frequent limit events can never push
        a fault out.

    Examples
    --------
    >>> sup = SafetySupervisor(SafetyLimits(), dt_s=0.001)
    >>> m = Measurement(sequence=0, time_s=0.0, flexion_deg=30.0, ap_displacement_mm=2.0,
    ...                 ie_rotation_deg=1.0)
    >>> out = sup.step(500.0, -3.0, m)   # huge and negative commands
    >>> round(out.medial_n, 6), out.lateral_n, out.fault   # rise limited to 1280 N/s * 1 ms
    (1.28, 0.0, None)
    """

    def __init__(self, limits: SafetyLimits, *, dt_s: float, log_size: int = 1000) -> None:
        if not isinstance(limits, SafetyLimits):
            raise TypeError(f"limits must be SafetyLimits, got {type(limits).__name__}")
        _check_range("dt_s", dt_s, 0.0, 0.1, lo_open=True)
        _check_range("log_size", log_size, 1, 100_000)
        self._limits = limits
        self._dt_s = float(dt_s)
        self._log: collections.deque[tuple[int, SafetyEvent]] = collections.deque(
            maxlen=int(log_size)
        )  # faults and info events
        self._limit_log: collections.deque[tuple[int, SafetyEvent]] = collections.deque(
            maxlen=int(log_size)
        )
        self._n_events = 0
        self._k = 0  # index of the next sample
        self._out = (0.0, 0.0)
        self._fault: FaultState | None = None
        self._stale = 0
        self._stale_kind: FaultKind = "watchdog_missing"
        self._last_seq: int | None = None
        self._last_values: tuple[object, ...] | None = None
        self._held: Measurement | None = None  # last fresh, finite reading
        self._inputs_valid = False
        self._active: set[LimitKind] = (
            set()
        )  # limit conditions currently on (events on transitions)
        self._faults_prev: set[FaultKind] = set()  # fault conditions seen in the previous sample
        self._faults_now: set[FaultKind] = set()
        self._pending: list[SafetyEvent] = []
        self._restraint_n = {"ap": 0.0, "ie": 0.0}  # lagged restraint states
        # The control loop calls step() while the dashboard / REST API call update_limits(),
        # reset(), status() and fault_log() from other threads: one lock serializes them.
        self._lock = threading.RLock()

    # -- public API -----------------------------------------------------------------------
    @property
    def limits(self) -> SafetyLimits:
        return self._limits

    @property
    def dt_s(self) -> float:
        return self._dt_s

    @property
    def fault(self) -> FaultState | None:
        return self._fault

    @property
    def sample_count(self) -> int:
        """Number of samples supervised so far (the next command's ``sample_index``)."""
        return self._k

    def step(
        self,
        command_medial_n: float,
        command_lateral_n: float,
        measurement: Measurement | None,
    ) -> SupervisedCommand:
        """Supervise one sample.

        Parameters
        ----------
        command_medial_n, command_lateral_n:
            Controller's PAM force commands, N (anything; non-finite latches a fault).
        measurement:
            This sample's sensor reading, or ``None`` if none arrived.

        Returns
        -------
        SupervisedCommand
            Forces to send to the PAMs, N, with the latched fault and this sample's events.
        """
        with self._lock:
            lim = self._limits
            cmd_ok = self._check_commands(command_medial_n, command_lateral_n)
            meas_ok = self._check_measurement(measurement)
            self._inputs_valid = cmd_ok and meas_ok and self._stale == 0

            fall = lim.fall_rate_n_per_s * self._dt_s
            prev_m, prev_l = self._out
            # A lowered f_max_n is reached at the fall rate, never by a jump (slew wins).
            upper_m = max(lim.f_max_n, prev_m - fall)
            upper_l = max(lim.f_max_n, prev_l - fall)
            self._set_active(
                "f_max_ramp",
                max(prev_m, prev_l) > lim.f_max_n,
                f"ramping down to the lowered f_max_n = {lim.f_max_n:g} N",
                {"medial_n": prev_m, "lateral_n": prev_l},
            )
            if self._fault is not None:
                ramp = lim.fault_ramp_rate_n_per_s * self._dt_s
                out_m = max(0.0, prev_m - ramp)
                out_l = max(0.0, prev_l - ramp)
            else:
                target_m, target_l = self._targets(command_medial_n, command_lateral_n)
                rise = lim.rise_rate_n_per_s * self._dt_s
                out_m = prev_m + min(rise, max(-fall, target_m - prev_m))
                out_l = prev_l + min(rise, max(-fall, target_l - prev_l))
                self._set_active(
                    "slew_limited",
                    out_m != target_m or out_l != target_l,
                    "command changes faster than the slew limit",
                    {"target_medial_n": target_m, "target_lateral_n": target_l},
                )
            out_m = min(max(out_m, 0.0), upper_m)
            out_l = min(max(out_l, 0.0), upper_l)
            self._out = (out_m, out_l)
            events = tuple(self._pending)
            self._pending.clear()
            self._faults_prev, self._faults_now = self._faults_now, set()
            k = self._k
            self._k += 1
            return SupervisedCommand(
                medial_n=out_m,
                lateral_n=out_l,
                fault=self._fault,
                events=events,
                sample_index=k,
                supervisor_id=id(self),
                seal=_SEAL,
            )

    def reset(self) -> bool:
        """Clinician reset. Clears the latched fault only if the last sample's inputs were valid
        (finite commands, a fresh finite reading, watchdog clear); returns whether it cleared.
        Forces then rise again from where the fault ramp left them, within the slew limit."""
        with self._lock:
            if self._fault is None:
                return True
            if not self._inputs_valid:
                self._event(
                    "reset_refused",
                    "info",
                    "inputs are not valid yet (need fresh finite sensor data and finite commands)",
                    {"stale_samples": self._stale},
                )
                return False
            self._event("reset", "info", f"fault {self._fault.kind!r} cleared by reset", {})
            self._fault = None
            return True

    def update_limits(self, new_limits: SafetyLimits | Mapping[str, object]) -> SafetyLimits:
        """Apply new settings: a full :class:`SafetyLimits`, or a mapping of fields to change.

        Invalid settings raise ValueError and leave the current limits in force (logged as
        ``settings_rejected``). Non-finite numbers additionally latch a ``non_finite_settings``
        fault (a NaN from any source ramps the PAMs down). Lowering ``f_max_n`` below the
        present output brings the output down to it at the fall rate, so the slew limit holds.
        Safe to call from another thread than :meth:`step` (as are :meth:`reset`,
        :meth:`status` and :meth:`fault_log`).
        """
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
                self._event("settings_rejected", "info", str(exc), {"non_finite_fields": str(bad)})
                if bad:
                    self._latch("non_finite_settings", f"non-finite settings {bad}: {exc}", {})
                raise ValueError(f"settings rejected: {exc}") from exc
            self._limits = limits
            self._event("limits_updated", "info", "settings applied", {"f_max_n": limits.f_max_n})
            return limits

    def fault_log(self) -> list[dict[str, object]]:
        """Logged events, oldest first, as JSON-safe dicts (for the dashboard and REST API)."""
        with self._lock:
            merged = sorted([*self._log, *self._limit_log], key=lambda item: item[0])
            return [event.as_dict() for _, event in merged]

    def status(self) -> dict[str, object]:
        """Current state as a JSON-safe dict."""
        with self._lock:
            held = self._held
            return {
                "sample_index": self._k,
                "time_s": self._k * self._dt_s,
                "dt_s": self._dt_s,
                "fault": None if self._fault is None else self._fault.as_dict(),
                "medial_n": self._out[0],
                "lateral_n": self._out[1],
                "effective_f_max_n": max(self._limits.f_max_n, *self._out),
                "stale_samples": self._stale,
                "watchdog_bound_s": self._limits.watchdog_bound_s(self._dt_s),
                "inputs_valid": self._inputs_valid,
                "active_limits": sorted(self._active),
                "last_measurement": None
                if held is None
                else {k: _json_number(v) for k, v in dataclasses.asdict(held).items()},
                "limits": self._limits.as_dict(),
            }

    # -- internals ------------------------------------------------------------------------
    def _now(self) -> float:
        return self._k * self._dt_s

    def _event(
        self, kind: EventKind, severity: Severity, detail: str, values: Mapping[str, object]
    ) -> SafetyEvent:
        event = SafetyEvent(self._now(), self._k, kind, severity, detail, dict(values))
        log = self._limit_log if severity == "limit" or kind in _LIMIT_ENDS else self._log
        log.append((self._n_events, event))
        self._n_events += 1
        self._pending.append(event)
        return event

    def _latch(self, kind: FaultKind, detail: str, values: Mapping[str, object]) -> None:
        # A persisting condition is logged once, when it starts, so it cannot flood the log.
        if kind not in self._faults_prev:
            self._event(kind, "fault", detail, values)
        self._faults_now.add(kind)
        if self._fault is None:
            self._fault = FaultState(kind, detail, self._now(), self._k)
        self._restraint_n = {"ap": 0.0, "ie": 0.0}

    def _set_active(
        self, kind: LimitKind, on: bool, detail: str, values: Mapping[str, object]
    ) -> None:
        if on and kind not in self._active:
            self._active.add(kind)
            self._event(kind, "limit", detail, values)
        elif not on and kind in self._active:
            self._active.discard(kind)
            self._event(LIMIT_END[kind], "info", f"{kind} no longer active", values)

    def _check_commands(self, medial: object, lateral: object) -> bool:
        values = {"command_medial_n": medial, "command_lateral_n": lateral}
        if not (_is_real(medial) and _is_real(lateral)):
            self._latch("invalid_command", "command is not a real scalar", values)
            return False
        if not (_finite_real(medial) and _finite_real(lateral)):
            self._latch("non_finite_command", "controller command is NaN or inf", values)
            return False
        return True

    def _check_measurement(self, m: Measurement | None) -> bool:
        lim = self._limits
        fresh = False
        kind: FaultKind
        if m is None:
            kind, why = "watchdog_missing", "no measurement arrived"
        elif not isinstance(m, Measurement):
            kind, why = "watchdog_missing", f"not a Measurement: {type(m).__name__}"
        else:
            values = m.values()
            bad = [v for v in (*values, m.sequence) if v is not None and not _finite_real(v)]
            if bad:
                self._latch(
                    "non_finite_measurement",
                    "sensor reading is NaN, inf or not a number",
                    dataclasses.asdict(m),
                )
                return False
            same_seq = m.sequence is not None and self._last_seq is not None
            same_seq = same_seq and m.sequence <= self._last_seq  # type: ignore[operator]
            if m.sequence is not None and not isinstance(m.sequence, numbers.Integral):
                self._latch("non_finite_measurement", "sequence is not an integer", {})
                return False
            channels = values[1:]  # a frozen ADC may still get a running time stamp
            same_values = lim.watchdog_identical_values and channels == self._last_values
            if m.sequence is not None:
                seq = int(m.sequence)
                self._last_seq = seq if self._last_seq is None else max(self._last_seq, seq)
            self._last_values = channels
            if any(v is None for v in channels):
                kind, why = "watchdog_missing", "a sensor channel is missing"
            elif same_seq or same_values:
                kind, why = "watchdog_frozen", "sensor reading repeats (sequence or values)"
            else:
                fresh = True
        if fresh:
            self._stale = 0
            self._held = m
            self._set_active("sensor_stale", False, "", {})
            return True
        if self._stale == 0 or kind == "watchdog_frozen":
            self._stale_kind = kind
        self._stale += 1
        self._set_active("sensor_stale", True, why, {"stale_samples": self._stale})
        if self._stale >= lim.watchdog_samples and self._fault is None:
            self._latch(
                self._stale_kind,
                f"{why} for {self._stale} samples (watchdog {lim.watchdog_samples})",
                {"stale_samples": self._stale},
            )
        return False

    def _targets(self, medial: float, lateral: float) -> tuple[float, float]:
        """Commands plus soft-limit restraint, clipped to [0, f_max] (Sec. 2.4.2, Eq. 4.4-4.5)."""
        cap = self._limits.f_max_n
        m, lat = float(medial), float(lateral)
        self._set_active(
            "command_clipped",
            not (0.0 <= m <= cap and 0.0 <= lat <= cap),
            f"command outside [0, {cap:g}] N",
            {"command_medial_n": m, "command_lateral_n": lat},
        )
        r_ap = self._restraint("ap", cap)
        r_ie = self._restraint("ie", 2.0 * cap)
        # AP: equal extra posterior pull on both PAMs (the AP component of Eq. 4.4-4.5);
        # IE: an external IE component -r_ie, i.e. medial - r_ie/2 and lateral + r_ie/2.
        m = max(m, 0.0) + r_ap - 0.5 * r_ie
        lat = max(lat, 0.0) + r_ap + 0.5 * r_ie
        return min(max(m, 0.0), cap), min(max(lat, 0.0), cap)

    def _restraint(self, dof: Dof, cap_n: float) -> float:
        """Lagged soft-limit restraint for ``dof`` ("ap" or "ie") from the last fresh reading."""
        soft, held = self._limits.soft_limits, self._held
        limit = None
        if soft is not None and held is not None:
            flexion = float(held.flexion_deg)  # type: ignore[arg-type]
            limit = soft.max_ap_mm_at(flexion) if dof == "ap" else soft.max_ie_deg_at(flexion)
        if soft is None or held is None or limit is None:
            self._restraint_n[dof] = 0.0
            self._set_active(_SOFT_LIMIT[dof], False, "", {})
            return 0.0
        if dof == "ap":
            excess = float(held.ap_displacement_mm) - limit  # type: ignore[arg-type]
            gain, length, unit = soft.ap_gain_n, soft.ap_length_mm, "mm"
        else:
            excess = float(held.ie_rotation_deg) - limit  # type: ignore[arg-type]
            gain, length, unit = soft.ie_gain_n, soft.ie_length_deg, "deg"
        raw = restraint_force_n(excess, gain_n=gain, length=length, cap_n=cap_n)
        tau = soft.restraint_time_constant_s
        r = (tau * self._restraint_n[dof] + self._dt_s * raw) / (tau + self._dt_s)
        if raw == 0.0 and r < 1e-6:  # snap a decayed lag to zero so the event can end
            r = 0.0
        self._restraint_n[dof] = r
        self._set_active(
            _SOFT_LIMIT[dof],
            r > 0.0,
            f"{dof.upper()} beyond the clinician limit {limit:.2f} {unit}",
            {"excess": excess, "restraint_n": r},
        )
        return r


class ActuatorPath:
    """The one way forces reach the PAMs: controller command -> supervisor -> actuator sink.

    The simulation and the dashboard loop hold an ``ActuatorPath``; the plant stepper and the
    hardware sink accept only :class:`SupervisedCommand` objects that this path's supervisor
    issued for the current sample, so a controller cannot bypass the supervisor, replay an old
    command or use another supervisor's.

    Parameters
    ----------
    supervisor:
        The supervisor every command passes.
    sink:
        Optional ``sink(medial_n, lateral_n)`` called with the supervised forces, N (e.g. the
        pressure regulator or a recorder).
    """

    def __init__(
        self,
        supervisor: SafetySupervisor,
        *,
        sink: Callable[[float, float], None] | None = None,
    ) -> None:
        if not isinstance(supervisor, SafetySupervisor):
            raise TypeError("ActuatorPath needs a SafetySupervisor")
        self.supervisor = supervisor
        self._sink = sink
        self.commands_sent = 0
        self._last_index = -1

    def send(
        self,
        command_medial_n: float,
        command_lateral_n: float,
        measurement: Measurement | None,
    ) -> SupervisedCommand:
        """Supervise one controller command and forward the result to the sink."""
        command = self.supervisor.step(command_medial_n, command_lateral_n, measurement)
        forces = self.accept(command)
        if self._sink is not None:
            self._sink(*forces)
        return command

    def accept(self, command: object) -> tuple[float, float]:
        """Check that ``command`` is this supervisor's newest command; return its forces, N.

        Raises :class:`UnsupervisedCommandError` for raw numbers, arrays, another supervisor's
        command or a replayed (older) command.
        """
        forces = forces_from_supervised(command)
        assert isinstance(command, SupervisedCommand)
        if command.supervisor_id != id(self.supervisor):
            raise UnsupervisedCommandError("command was issued by a different supervisor")
        if (
            command.sample_index != self.supervisor.sample_count - 1
            or command.sample_index <= self._last_index
        ):
            raise UnsupervisedCommandError(
                f"stale command (sample {command.sample_index}); only the newest is accepted"
            )
        self._last_index = command.sample_index
        self.commands_sent += 1
        return forces
