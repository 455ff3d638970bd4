"""The safety supervisor's specification and vocabulary: what passes between every controller
and the PAMs.

One module of about 530 lines on purpose: every limit, its valid range and the event it raises
are read together when auditing what the brace may do (``docs/safety.md`` follows it).

A brace pulls on a person's leg, so whatever controller is active and whatever the dashboard or
the REST API asks, every force command passes the safety supervisor once per sample before it
reaches a PAM. The supervisor runs in the compiled kernel (:mod:`kneebrace.kernel.supervisor`,
driven through :class:`kneebrace.kernel.KernelSupervisor`); its plain-Python reference, which the
tests check the kernel against, is :class:`kneebrace.reference_supervisor.SafetySupervisor`.
Both guarantee, for *any* input sequence (huge, negative, NaN or inf commands, missing or frozen
sensors, rejected settings):

* every output force is finite and within ``[0, f_max_n]`` (``[0, PAM_MAX_FORCE_N]`` while a
  lowered ``f_max_n`` is being ramped into, see ``update_limits``);
* the change between consecutive samples is at most ``rise_rate_n_per_s * dt_s`` upwards and
  ``fall_rate_n_per_s * dt_s`` downwards. This is a supervisor-level slew limit, on top of the
  actuator model's (thesis Sec. 3.4.1 and 4.5.2 model PAM slowness as a rising/falling slew
  limiter; Sec. 5.5 measures it in N_max/s = 80 N/s);
* a non-finite value from any source latches a fault and ramps both PAMs to zero; so does the
  sensor watchdog. A fault clears only on an explicit ``reset`` while the inputs are valid again.

It also applies the clinician's per-patient soft limits (thesis Sec. 2.4.2: "a maximum AP
displacement of 13mm at 90 degrees ... instead of a hard limit, increase the restraining force
exponentially") and bounds the ILC's learned signal to what the actuators can deliver (thesis
Ch. 7: "The ILC ... suffers from windup if the error persists"), see
:func:`learned_signal_bounds`. This module holds what both supervisors share, once: the settings
(:class:`SafetyLimits`, :class:`SoftLimits`) and their validation, the event and fault kinds,
:class:`Measurement`, :class:`SafetyEvent`, :class:`FaultState`, and the sealed
:class:`SupervisedCommand` through which alone forces reach an actuator
(:func:`forces_from_supervised` rejects anything else with :class:`UnsupervisedCommandError`, a
:class:`TypeError`).

The design and its bounds are written up in ``docs/safety.md``.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import numbers
from collections.abc import Mapping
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
    "FaultState",
    "Measurement",
    "SafetyEvent",
    "SafetyLimits",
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
    """PAM forces that passed the supervisor; only a supervisor (the kernel's
    :class:`~kneebrace.kernel.KernelSupervisor` or the reference's ``SafetySupervisor``) can
    create one."""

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
            raise UnsupervisedCommandError("only a safety supervisor issues a SupervisedCommand")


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
