"""Safety supervisor between every controller and the PAMs.

A brace pulls on a person's leg, so whatever controller is active and whatever the dashboard or
the REST API asks, every force command passes :class:`SafetySupervisor` once per sample before
it reaches a PAM. The supervisor guarantees, for *any* input sequence (huge, negative, NaN or
inf commands, missing or frozen sensors, rejected settings):

* every output force is finite and within ``[0, f_max_n]`` (``[0, PAM_MAX_FORCE_N]`` while a
  lowered ``f_max_n`` is being ramped into, see :meth:`SafetySupervisor.update_limits`);
* the change between consecutive samples is at most ``rise_rate_n_per_s * dt_s`` upwards and
  ``fall_rate_n_per_s * dt_s`` downwards. This is a supervisor-level slew limit, on top of the
  actuator model's (thesis Sec. 3.4.1 and 4.5.2 model PAM slowness as a rising/falling slew
  limiter; Sec. 5.5 measures it in N_max/s = 80 N/s);
* a non-finite value from any source latches a fault and ramps both PAMs to zero; so does the
  sensor watchdog. A fault clears only on an explicit :meth:`SafetySupervisor.reset` while the
  inputs are valid again.

It also applies the clinician's per-patient soft limits (thesis Sec. 2.4.2: "a maximum AP
displacement of 13mm at 90 degrees ... instead of a hard limit, increase the restraining force
exponentially") and bounds the ILC's learned signal to what the actuators can deliver (thesis
Ch. 7: "The ILC ... suffers from windup if the error persists"), see
:func:`learned_signal_bounds`. Forces reach an actuator only as a sealed
:class:`SupervisedCommand`; :class:`ActuatorPath` and :func:`forces_from_supervised` reject
anything else with :class:`UnsupervisedCommandError` (a :class:`TypeError`).

The design and its bounds are written up in ``docs/safety.md``.
"""

from __future__ import annotations

import bisect
import collections
import dataclasses
import math
import numbers
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Final, Literal, get_args

from kneebrace.conventions import FLEXION_MAX_DEG, FLEXION_MIN_DEG, PAM_MAX_FORCE_N, Dof

__all__ = [
    "FAULT_KINDS",
    "LIMIT_END",
    "LIMIT_KINDS",
    "EventKind",
    "FaultKind",
    "InfoKind",
    "LimitKind",
    "Severity",
    "MAX_SLEW_RATE_N_PER_S",
    "MAX_WATCHDOG_SAMPLES",
    "MIN_SLEW_RATE_N_PER_S",
    "SOFT_LIMIT_AP_RANGE_MM",
    "SOFT_LIMIT_IE_RANGE_DEG",
    "ActuatorPath",
    "FaultState",
    "Measurement",
    "SafetyEvent",
    "SafetyLimits",
    "SafetySupervisor",
    "SoftLimits",
    "SupervisedCommand",
    "UnsupervisedCommandError",
    "forces_from_supervised",
    "learned_signal_bounds",
    "restraint_force_n",
]

#: Hardware ceiling of the supervisor's slew limit: 64 N_max/s = 5120 N/s, i.e. 0 -> 80 N in
#: 15.6 ms. The thesis (Sec. 5.5, Fig. 5.9) gives no hardware rate; settings can never exceed this.
MAX_SLEW_RATE_N_PER_S: Final = 64.0 * PAM_MAX_FORCE_N
#: Slowest allowed slew/fault ramp: 1 N_max/s = 80 N/s, the slowest rate of thesis Fig. 5.9. It
#: bounds the time a fault needs to reach zero force to 1 s.
MIN_SLEW_RATE_N_PER_S: Final = 1.0 * PAM_MAX_FORCE_N
#: Valid range of a soft limit: largest anterior AP displacement, mm, and largest internal IE
#: rotation, deg (a table row may also leave a column off).
SOFT_LIMIT_AP_RANGE_MM: Final = (-30.0, 50.0)
SOFT_LIMIT_IE_RANGE_DEG: Final = (-45.0, 60.0)
#: Longest allowed watchdog timeout, in samples.
MAX_WATCHDOG_SAMPLES: Final = 1000

#: Every fault kind the supervisor can latch (see ``docs/safety.md``).
#: A fault: latches until a successful reset (``docs/safety.md``).
FaultKind = Literal[
    "non_finite_command",
    "invalid_command",
    "non_finite_measurement",
    "non_finite_settings",
    "watchdog_missing",
    "watchdog_frozen",
]
#: A limit the supervisor applies while its condition holds (an event when it starts).
LimitKind = Literal[
    "f_max_ramp",
    "slew_limited",
    "sensor_stale",
    "command_clipped",
    "soft_limit_ap",
    "soft_limit_ie",
]
#: Information: resets, settings, and the end of each limit condition (``<limit>_end``).
InfoKind = Literal[
    "reset",
    "reset_refused",
    "settings_rejected",
    "limits_updated",
    "f_max_ramp_end",
    "slew_limited_end",
    "sensor_stale_end",
    "command_clipped_end",
    "soft_limit_ap_end",
    "soft_limit_ie_end",
]
#: Every kind of :class:`SafetyEvent`.
EventKind = FaultKind | LimitKind | InfoKind
#: How serious an event is: a latched ``fault``, a ``limit`` that changed a command, ``info``.
Severity = Literal["fault", "limit", "info"]

FAULT_KINDS: Final[tuple[FaultKind, ...]] = get_args(FaultKind)
LIMIT_KINDS: Final[tuple[LimitKind, ...]] = get_args(LimitKind)
#: The info event that ends each limit condition.
LIMIT_END: Final[dict[LimitKind, InfoKind]] = {
    "f_max_ramp": "f_max_ramp_end",
    "slew_limited": "slew_limited_end",
    "sensor_stale": "sensor_stale_end",
    "command_clipped": "command_clipped_end",
    "soft_limit_ap": "soft_limit_ap_end",
    "soft_limit_ie": "soft_limit_ie_end",
}
_SOFT_LIMIT: Final[dict[Dof, LimitKind]] = {"ap": "soft_limit_ap", "ie": "soft_limit_ie"}
_LIMIT_ENDS: Final = frozenset(LIMIT_END.values())


def _is_real(value: object) -> bool:
    kind = type(value)
    if kind is float or kind is int:  # the common case, without the slow ABC check
        return True
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _check_range(name: str, value: object, lo: float, hi: float, *, lo_open: bool = False) -> None:
    """Raise ValueError unless ``value`` is a finite real in ``[lo, hi]`` (``(lo, hi]``)."""
    if not _is_real(value):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    v = float(value)  # type: ignore[arg-type]
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v!r}")
    if v < lo or v > hi or (lo_open and v == lo):
        bracket = "(" if lo_open else "["
        raise ValueError(f"{name} must be in {bracket}{lo:g}, {hi:g}], got {v:g}")


@dataclass(frozen=True)
class SoftLimits:
    """Clinician soft limits for one patient (thesis Sec. 2.4.2).

    Past a limit the supervisor adds a restraining force (see :func:`restraint_force_n`) that is
    zero, with zero slope, at the limit and grows exponentially beyond it. The limits are
    linearly interpolated in flexion between table points and held constant outside them.
    """

    flexion_deg: tuple[float, ...]
    """Table flexion angles, deg, strictly increasing, each in [0, 90]; at least one point."""
    max_anterior_ap_mm: tuple[float, ...] | None = None
    """Maximum anterior AP displacement per table point, mm, each in [-30, 50]; ``None`` = off."""
    max_internal_ie_deg: tuple[float, ...] | None = None
    """Maximum internal IE rotation per table point, deg, each in [-45, 60]; ``None`` = off."""
    ap_gain_n: float = 5.0
    """AP restraint gain G, N per PAM, in (0, 80]: extra pull is G*(exp(d/L) - 1 - d/L)."""
    ap_length_mm: float = 1.0
    """AP restraint length scale L, mm, in [0.05, 20]. With the defaults the restraint reaches
    the full 80 N per PAM about 3 mm past the limit."""
    ie_gain_n: float = 5.0
    """IE restraint gain G, N of medial-lateral force difference, in (0, 80]."""
    ie_length_deg: float = 1.0
    """IE restraint length scale L, deg, in [0.05, 20]."""
    restraint_time_constant_s: float = 0.02
    """First-order lag on the restraint, s, in [0, 1] (0 = none). Damps the chatter a stiff
    restraint would cause against a static knee model with one sample of delay; stable when
    ``dt / (tau + dt) * (1 + loop_gain) < 2``, see ``docs/safety.md``."""

    def __post_init__(self) -> None:
        flexion = tuple(self.flexion_deg)
        if not flexion:
            raise ValueError("flexion_deg needs at least one table point")
        for i, f in enumerate(flexion):
            _check_range(f"flexion_deg[{i}]", f, FLEXION_MIN_DEG, FLEXION_MAX_DEG)
        if any(b <= a for a, b in zip(flexion, flexion[1:], strict=False)):
            raise ValueError(f"flexion_deg must be strictly increasing, got {flexion}")
        object.__setattr__(self, "flexion_deg", tuple(float(f) for f in flexion))
        for name, (lo, hi) in (
            ("max_anterior_ap_mm", SOFT_LIMIT_AP_RANGE_MM),
            ("max_internal_ie_deg", SOFT_LIMIT_IE_RANGE_DEG),
        ):
            column = getattr(self, name)
            if column is None:
                continue
            column = tuple(column)
            if len(column) != len(flexion):
                raise ValueError(f"{name} has {len(column)} points, flexion_deg {len(flexion)}")
            for i, v in enumerate(column):
                _check_range(f"{name}[{i}]", v, lo, hi)
            object.__setattr__(self, name, tuple(float(v) for v in column))
        _check_range("ap_gain_n", self.ap_gain_n, 0.0, PAM_MAX_FORCE_N, lo_open=True)
        _check_range("ap_length_mm", self.ap_length_mm, 0.05, 20.0)
        _check_range("ie_gain_n", self.ie_gain_n, 0.0, PAM_MAX_FORCE_N, lo_open=True)
        _check_range("ie_length_deg", self.ie_length_deg, 0.05, 20.0)
        _check_range("restraint_time_constant_s", self.restraint_time_constant_s, 0.0, 1.0)

    @classmethod
    def from_points(
        cls,
        points: list[tuple[float, float | None, float | None]],
        **restraint: float,
    ) -> SoftLimits:
        """Build from ``(flexion_deg, max_ap_mm, max_ie_deg)`` rows; a column of ``None`` is off.

        >>> SoftLimits.from_points([(0, 6.0, None), (90, 13.0, None)]).max_ap_mm_at(45.0)
        9.5
        """
        rows = sorted(points, key=lambda p: p[0])
        ap = [p[1] for p in rows]
        ie = [p[2] for p in rows]
        for name, col in (("max_ap_mm", ap), ("max_ie_deg", ie)):
            if any(v is None for v in col) and not all(v is None for v in col):
                raise ValueError(f"{name}: give a value at every point or None at every point")
        return cls(
            flexion_deg=tuple(float(p[0]) for p in rows),
            max_anterior_ap_mm=None if ap[0] is None else tuple(float(v) for v in ap),  # type: ignore[arg-type]
            max_internal_ie_deg=None if ie[0] is None else tuple(float(v) for v in ie),  # type: ignore[arg-type]
            **restraint,
        )

    def _interp(self, column: tuple[float, ...], flexion_deg: float) -> float:
        xs = self.flexion_deg
        if flexion_deg <= xs[0]:
            return column[0]
        if flexion_deg >= xs[-1]:
            return column[-1]
        i = bisect.bisect_right(xs, flexion_deg)
        t = (flexion_deg - xs[i - 1]) / (xs[i] - xs[i - 1])
        return column[i - 1] + t * (column[i] - column[i - 1])

    def max_ap_mm_at(self, flexion_deg: float) -> float | None:
        """Anterior AP limit at ``flexion_deg`` (deg), mm, or ``None`` when AP is off."""
        if self.max_anterior_ap_mm is None:
            return None
        return self._interp(self.max_anterior_ap_mm, flexion_deg)

    def max_ie_deg_at(self, flexion_deg: float) -> float | None:
        """Internal IE limit at ``flexion_deg`` (deg), deg, or ``None`` when IE is off."""
        if self.max_internal_ie_deg is None:
            return None
        return self._interp(self.max_internal_ie_deg, flexion_deg)


def restraint_force_n(excess: float, *, gain_n: float, length: float, cap_n: float) -> float:
    """Soft-limit restraint ``min(cap, G*(exp(d/L) - 1 - d/L))`` for ``d > 0``, else 0.

    Zero with zero slope at the limit (C1, so switching on causes no jump in force or in its
    rate), exponential growth beyond it (thesis Sec. 2.4.2), capped at what the actuators can
    deliver. Unit of ``excess`` and ``length``: mm for AP, deg for IE; forces in N.

    >>> restraint_force_n(0.0, gain_n=5.0, length=1.0, cap_n=80.0)
    0.0
    >>> round(restraint_force_n(2.0, gain_n=5.0, length=1.0, cap_n=80.0), 3)
    21.945
    """
    if not excess > 0.0:
        return 0.0
    z = excess / length
    if z > 50.0:  # exp would only overflow towards the cap anyway
        return cap_n
    return min(cap_n, gain_n * (math.expm1(z) - z))


@dataclass(frozen=True)
class SafetyLimits:
    """Supervisor settings. Validated on construction; invalid settings raise ValueError."""

    f_max_n: float = PAM_MAX_FORCE_N
    """Maximum force per PAM, N, in (0, 80] (80 N = PAM hardware maximum, thesis Sec. 3.4.1)."""
    rise_rate_n_per_s: float = 16.0 * PAM_MAX_FORCE_N
    """Maximum rising slew rate per PAM, N/s, in [80, 5120]; default 16 N_max/s (Sec. 5.5)."""
    fall_rate_n_per_s: float = 16.0 * PAM_MAX_FORCE_N
    """Maximum falling slew rate per PAM, N/s, in [80, 5120]; default 16 N_max/s."""
    fault_ramp_rate_n_per_s: float = 16.0 * PAM_MAX_FORCE_N
    """Ramp-down rate to zero after a fault, N/s, in [80, fall_rate_n_per_s]."""
    watchdog_samples: int = 50
    """Samples without fresh sensor data before the watchdog trips, in [1, 1000] (default:
    50 ms at 1 kHz)."""
    watchdog_identical_values: bool = True
    """Treat bit-identical consecutive readings as frozen. Turn off only for noise-free
    simulations with constant inputs; a stuck sequence number is always frozen."""
    soft_limits: SoftLimits | None = None
    """Clinician soft limits, or ``None`` for none."""

    def __post_init__(self) -> None:
        _check_range("f_max_n", self.f_max_n, 0.0, PAM_MAX_FORCE_N, lo_open=True)
        for name in ("rise_rate_n_per_s", "fall_rate_n_per_s"):
            _check_range(name, getattr(self, name), MIN_SLEW_RATE_N_PER_S, MAX_SLEW_RATE_N_PER_S)
        _check_range(
            "fault_ramp_rate_n_per_s",
            self.fault_ramp_rate_n_per_s,
            MIN_SLEW_RATE_N_PER_S,
            float(self.fall_rate_n_per_s),
        )
        if not isinstance(self.watchdog_samples, numbers.Integral) or isinstance(
            self.watchdog_samples, bool
        ):
            raise ValueError(f"watchdog_samples must be an integer, got {self.watchdog_samples!r}")
        _check_range("watchdog_samples", self.watchdog_samples, 1, MAX_WATCHDOG_SAMPLES)
        if not isinstance(self.watchdog_identical_values, bool):
            raise ValueError("watchdog_identical_values must be a bool")
        if self.soft_limits is not None and not isinstance(self.soft_limits, SoftLimits):
            raise ValueError(f"soft_limits must be SoftLimits or None, got {self.soft_limits!r}")
        for name in (
            "f_max_n",
            "rise_rate_n_per_s",
            "fall_rate_n_per_s",
            "fault_ramp_rate_n_per_s",
        ):
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "watchdog_samples", int(self.watchdog_samples))

    def watchdog_bound_s(self, dt_s: float) -> float:
        """Worst-case time, s, from the last fresh sample to zero force on both PAMs:
        ``watchdog_samples * dt_s + f_max_n / fault_ramp_rate_n_per_s``."""
        return self.watchdog_samples * dt_s + self.f_max_n / self.fault_ramp_rate_n_per_s

    def as_dict(self) -> dict[str, object]:
        """Plain dict (soft limits as a nested dict of tuples); inverse of :meth:`from_dict`."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, object]) -> SafetyLimits:
        """Validated limits from a plain mapping such as :meth:`as_dict` output or JSON.

        ``soft_limits`` may be a mapping of :class:`SoftLimits` fields (lists accepted for the
        table columns) or ``None``. Unknown fields and invalid values raise ValueError.

        >>> lim = SafetyLimits(f_max_n=50.0, soft_limits=SoftLimits.from_points([(90, 13, None)]))
        >>> SafetyLimits.from_dict(lim.as_dict()) == lim
        True
        """
        return _limits_from(cls(), values)


def _limits_from(base: SafetyLimits, values: Mapping[str, object]) -> SafetyLimits:
    """``base`` with the fields in ``values`` replaced (validated); ValueError if invalid."""
    names = {f.name for f in dataclasses.fields(SafetyLimits)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"unknown settings {unknown}")
    changes = dict(values)
    soft = changes.get("soft_limits")
    if isinstance(soft, Mapping):
        soft_names = {f.name for f in dataclasses.fields(SoftLimits)}
        if set(soft) - soft_names:
            raise ValueError(f"unknown soft-limit settings {sorted(set(soft) - soft_names)}")
        table = {k: (tuple(v) if isinstance(v, list | tuple) else v) for k, v in soft.items()}
        changes["soft_limits"] = SoftLimits(**table)  # type: ignore[arg-type]
    return dataclasses.replace(base, **changes)  # type: ignore[arg-type]


def learned_signal_bounds(limits: SafetyLimits) -> dict[str, tuple[float, float]]:
    """Bounds for the ILC's learned AP and IE force components, N.

    With Eq. 4.4-4.5 (medial = AP + IE/2, lateral = AP - IE/2) and both PAMs in
    ``[0, f_max]``, the deliverable AP component is ``[0, f_max]`` and the IE component
    ``[-f_max, f_max]``. Clamping the ILC memory (Eq. 4.3) to these stops the windup of thesis
    Ch. 7: a persistent error can never push the learned signal beyond what the PAMs deliver.

    >>> learned_signal_bounds(SafetyLimits(f_max_n=60.0))
    {'ap': (0.0, 60.0), 'ie': (-60.0, 60.0)}
    """
    f = limits.f_max_n
    return {"ap": (0.0, f), "ie": (-f, f)}


@dataclass(frozen=True)
class Measurement:
    """One sensor sample as it arrives; values may be NaN, inf or ``None`` (channel missing).

    Not validated on construction: judging it is the supervisor's job.
    """

    sequence: int | None
    """Sensor sequence number; must advance for the sample to count as fresh (None = absent)."""
    time_s: float | None
    """Sensor time stamp, s (logged, not used for freshness)."""
    flexion_deg: float | None
    """Knee flexion, deg."""
    ap_displacement_mm: float | None
    """AP tibial displacement, mm, positive anterior."""
    ie_rotation_deg: float | None
    """IE tibial rotation, deg, positive internal."""

    def values(self) -> tuple[float | None, float | None, float | None, float | None]:
        """``(time_s, flexion_deg, ap_displacement_mm, ie_rotation_deg)``."""
        return (self.time_s, self.flexion_deg, self.ap_displacement_mm, self.ie_rotation_deg)


def _json_number(value: object) -> object:
    """A JSON-safe rendering: ints stay ints, finite reals become floats, the rest strings."""
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, numbers.Integral):
        return int(value)
    if _is_real(value):
        f = float(value)  # type: ignore[arg-type]
        return f if math.isfinite(f) else repr(f)  # 'nan', 'inf', '-inf'
    return repr(value)


@dataclass(frozen=True)
class SafetyEvent:
    """One fault or limit event in the log."""

    time_s: float
    """Supervisor clock, s (sample index * dt_s)."""
    sample_index: int
    """Supervisor sample counter (0 = first step)."""
    kind: EventKind
    """E.g. ``watchdog_missing``, ``command_clipped``, ``soft_limit_ap``, ``settings_rejected``."""
    severity: Severity
    """``fault`` (latches), ``limit`` (the supervisor changed a command) or ``info``."""
    detail: str
    """Human-readable explanation."""
    values: Mapping[str, object] = field(default_factory=dict)
    """Numbers behind the event (commands, readings, limits)."""

    def as_dict(self) -> dict[str, object]:
        """JSON-safe dict; non-finite numbers become strings such as ``'nan'``."""
        return {
            "time_s": self.time_s,
            "sample_index": self.sample_index,
            "kind": self.kind,
            "severity": self.severity,
            "detail": self.detail,
            "values": {k: _json_number(v) for k, v in self.values.items()},
        }


@dataclass(frozen=True)
class FaultState:
    """The latched fault: the first fault since the last successful reset."""

    kind: FaultKind
    """One of :data:`FAULT_KINDS` (see ``docs/safety.md``)."""
    detail: str
    """Human-readable explanation."""
    time_s: float
    """Supervisor clock when it latched, s."""
    sample_index: int
    """Supervisor sample counter when it latched."""

    def as_dict(self) -> dict[str, object]:
        return dataclasses.asdict(self)


_SEAL: Final = object()


@dataclass(frozen=True)
class SupervisedCommand:
    """PAM forces that passed the supervisor; only :class:`SafetySupervisor` can create one."""

    medial_n: float
    """Medial PAM force, N, in [0, f_max]."""
    lateral_n: float
    """Lateral PAM force, N, in [0, f_max]."""
    fault: FaultState | None
    """Latched fault, or ``None``."""
    events: tuple[SafetyEvent, ...]
    """Events raised during this sample."""
    sample_index: int
    """Supervisor sample counter of this command."""
    supervisor_id: int = field(repr=False)
    seal: object = field(repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.seal is not _SEAL:
            raise UnsupervisedCommandError("SupervisedCommand is issued only by SafetySupervisor")


class UnsupervisedCommandError(TypeError):
    """A force reached an actuator path without passing the safety supervisor."""


def forces_from_supervised(command: object) -> tuple[float, float]:
    """``(medial_n, lateral_n)`` of a :class:`SupervisedCommand`; anything else (a float, an
    array, a tuple) raises :class:`UnsupervisedCommandError`. Plant steppers call this."""
    if type(command) is not SupervisedCommand or command.seal is not _SEAL:
        raise UnsupervisedCommandError(
            f"actuators accept only a SupervisedCommand, got {type(command).__name__}"
        )
    return command.medial_n, command.lateral_n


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


def _finite_real(value: object) -> bool:
    """A real, non-bool number whose float is finite (huge ints overflow: not finite)."""
    if type(value) is float:  # the common case, checked first (once per value per sample)
        return math.isfinite(value)
    if not _is_real(value):
        return False
    try:
        return math.isfinite(float(value))  # type: ignore[arg-type]
    except (OverflowError, ValueError):
        return False


def _non_finite_fields(settings: object) -> list[str]:
    """Names of settings holding a non-finite number (nested one level into SoftLimits)."""
    if isinstance(settings, Mapping):
        items = list(settings.items())
    elif dataclasses.is_dataclass(settings):
        items = [(f.name, getattr(settings, f.name)) for f in dataclasses.fields(settings)]
    else:
        return []
    bad = []
    for name, value in items:
        flat = value if isinstance(value, tuple | list) else (value,)
        if any(_is_real(v) and not math.isfinite(v) for v in flat):
            bad.append(str(name))
        elif dataclasses.is_dataclass(value) or isinstance(value, Mapping):
            bad.extend(f"{name}.{sub}" for sub in _non_finite_fields(value))
    return bad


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
