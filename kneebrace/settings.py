"""Everything a clinician can tune, stated once: :class:`BraceSettings`.

One frozen dataclass holds the settings of the brace's control loop: which controller (the
phase-learning controller by default, or the thesis's), the AP-IE priority r, the learning speed
and gains, the inverse plant, the ILC anti-windup, the PAM slew rate and
force limit, and the soft limits. Each numeric field carries its :class:`NumberSpec` (unit,
range, slider step, one docstring) as dataclass metadata; the storage schema and the REST models
(``app.schemas``), the dashboard sliders and the ``kneebrace simulate`` flags are generated from
these specs, so a range exists in this module only. The patient's body weight is a property of
the patient (:mod:`kneebrace.patient`), but its range is stated here too (:data:`BODY_WEIGHT`).

>>> s = BraceSettings(priority_r=0.5)
>>> s.slew_rate_n_per_s, s.f_max_n
(1280.0, 80.0)
>>> BraceSettings.from_dict(s.to_dict()) == s
True
>>> BraceSettings(gamma_ap_n_per_mm=99.0)
Traceback (most recent call last):
...
ValueError: gamma_ap_n_per_mm = 99 is outside [0, 20] N/mm
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final, Literal, get_args

from kneebrace.conventions import PAM_MAX_FORCE_N
from kneebrace.safety import (
    MAX_SLEW_RATE_N_PER_S,
    MIN_SLEW_RATE_N_PER_S,
    SOFT_LIMIT_AP_RANGE_MM,
    SOFT_LIMIT_IE_RANGE_DEG,
    SoftLimits,
)

__all__ = [
    "BODY_WEIGHT",
    "BraceSettings",
    "ControllerKind",
    "field_docs",
    "CONTROLLER_KINDS",
    "CONTROLLER_LABELS",
    "NumberSpec",
    "SOFT_LIMIT_RANGES",
    "SoftLimitRow",
    "SwitchSpec",
    "number_specs",
    "reads_setting",
    "soft_limits_from_rows",
    "soft_limits_to_rows",
    "switch_specs",
]

#: Controllers a clinician can choose (``kneebrace.loop`` builds each): ``"phase_learning"`` (the
#: default; ``docs/controller.md``, "The phase-learning controller") and ``"thesis"`` (inverse
#: plant, Arimoto ILC and the Appendix E saturation handler, thesis Ch. 4).
ControllerKind = Literal["phase_learning", "thesis"]
CONTROLLER_KINDS: Final[tuple[str, ...]] = get_args(ControllerKind)
#: Each controller in a clinician's words (the dashboard's "Control method" choice).
CONTROLLER_LABELS: Final[dict[str, str]] = {
    "phase_learning": "Learns the pull for each moment of the step (default)",
    "thesis": "Original study's controller (2021 thesis)",
}


@dataclass(frozen=True)
class NumberSpec:
    """Unit, range and description of one numeric setting.

    Attributes
    ----------
    label:
        Short name for people (slider label, CLI help).
    unit:
        Unit as written after a number (``"N/s"``; ``""`` for a pure number).
    low, high:
        Inclusive valid range, in ``unit``.
    step:
        Resolution a slider offers, in ``unit``.
    doc:
        One sentence: what the setting does (with the thesis section), for researchers (REST
        schema, CLI help, docs).
    cli_flag:
        The ``kneebrace simulate`` option that sets it.
    hint:
        One line in a clinician's words, no equations or thesis sections (the dashboard's
        hover hint); empty = ``doc``.
    advanced:
        True for an engineering setting (the dashboard's "Advanced (engineering)" folder,
        closed by default).
    controller:
        The controller kind that alone reads the setting (None: all do).
    """

    label: str
    unit: str
    low: float
    high: float
    step: float
    doc: str
    cli_flag: str
    hint: str = field(default="", kw_only=True)
    advanced: bool = field(default=False, kw_only=True)
    controller: str | None = field(default=None, kw_only=True)

    def check(self, name: str, value: object) -> float:
        """``value`` as a float if it is a finite real number within the range, else ValueError."""
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{name} must be a number, got {value!r}")
        number = float(value)
        if not (math.isfinite(number) and self.low <= number <= self.high):
            unit = f" {self.unit}" if self.unit else ""
            raise ValueError(f"{name} = {number:g} is outside [{self.low:g}, {self.high:g}]{unit}")
        return number

    @property
    def clinical_hint(self) -> str:
        """The hint a clinician sees (``hint``, else ``doc``)."""
        return self.hint or self.doc

    def clamp(self, value: float) -> float:
        """``value`` moved into the range (the dashboard's handling of slider input)."""
        return min(max(float(value), self.low), self.high)


@dataclass(frozen=True)
class SwitchSpec:
    """Dashboard label and hint of an on/off setting (engineering switches; the field's
    ``doc`` metadata is the researcher's description).

    Attributes
    ----------
    label:
        Short name in a clinician's words (the checkbox label).
    hint:
        One line in a clinician's words (the hover hint), no equations.
    advanced:
        True for the dashboard's "Advanced (engineering)" folder.
    """

    label: str
    hint: str
    advanced: bool = True


def _number(default: float, spec: NumberSpec) -> Any:
    return field(default=default, metadata={"spec": spec, "doc": spec.doc})


#: The patient's body weight, kg (a field of :class:`kneebrace.patient.Patient`).
BODY_WEIGHT: Final = NumberSpec(
    label="Body weight",
    unit="kg",
    low=20.0,
    high=300.0,
    step=0.5,
    doc="Patient body weight; gait loads given in %BW (and the normative gait) scale with it "
    "(thesis Sec. 4.3).",
    cli_flag="--body-weight",
    hint="The patient's weight: the walking loads on the knee grow with it.",
)


@dataclass(frozen=True)
class SoftLimitRow:
    """One row of the clinician's soft-limit table (thesis Sec. 2.4.2, ``kneebrace.safety``)."""

    flexion_deg: float
    """Flexion of this row, deg, in [0, 90]."""
    max_anterior_ap_mm: float | None = None
    """Largest anterior AP displacement, mm (range ``SOFT_LIMIT_AP_RANGE_MM``); None = no limit."""
    max_internal_ie_deg: float | None = None
    """Largest internal IE rotation, deg (range ``SOFT_LIMIT_IE_RANGE_DEG``); None = no limit."""


def soft_limits_from_rows(rows: Sequence[Mapping[str, Any] | SoftLimitRow]) -> SoftLimits | None:
    """The supervisor's :class:`SoftLimits` from profile rows (None for an empty table).

    Raises ValueError naming the row for anything the supervisor refuses (ranges, order, a
    column given in some rows only).
    """
    points: list[tuple[float, float | None, float | None]] = []
    for i, row in enumerate(rows):
        values = dataclasses.asdict(row) if isinstance(row, SoftLimitRow) else dict(row)
        unknown = set(values) - {f.name for f in dataclasses.fields(SoftLimitRow)}
        if unknown:
            raise ValueError(f"soft_limits row {i + 1}: unknown field(s) {sorted(unknown)}")
        try:
            points.append(
                (
                    float(values["flexion_deg"]),
                    _optional_float(values.get("max_anterior_ap_mm")),
                    _optional_float(values.get("max_internal_ie_deg")),
                )
            )
        except (KeyError, TypeError, ValueError) as error:
            raise ValueError(f"soft_limits row {i + 1}: {error}") from None
    if not points:
        return None
    angles = [p[0] for p in points]
    if any(b <= a for a, b in zip(angles, angles[1:], strict=False)):
        raise ValueError("soft_limits rows need strictly increasing flexion_deg")
    return SoftLimits.from_points(points)


def _optional_float(value: object) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"expected a number or null, got {value!r}")
    return float(value)


def soft_limits_to_rows(limits: SoftLimits | None) -> list[dict[str, float | None]]:
    """Profile rows of a soft-limit table (inverse of :func:`soft_limits_from_rows`)."""
    if limits is None:
        return []
    ap, ie = limits.max_anterior_ap_mm, limits.max_internal_ie_deg
    return [
        {
            "flexion_deg": flexion,
            "max_anterior_ap_mm": None if ap is None else ap[i],
            "max_internal_ie_deg": None if ie is None else ie[i],
        }
        for i, flexion in enumerate(limits.flexion_deg)
    ]


@dataclass(frozen=True)
class BraceSettings:
    """What a clinician tunes for one patient; validated on construction.

    Every interface (``kneebrace simulate``, the REST API, the dashboard) builds its loop from
    this one type (:func:`kneebrace.loop.build_closed_loop`). Numeric fields carry a
    :class:`NumberSpec` (see :func:`number_specs`); ``soft_limits`` is the supervisor's table.
    """

    controller: ControllerKind = field(
        default="phase_learning",
        metadata={
            "doc": "Controller: 'phase_learning' (default) = the two PAM forces learned per gait "
            "phase (estimated from flexion) by an r-weighted, box-constrained Gauss-Newton step "
            "on the knee model (not in the thesis; docs/controller.md); 'thesis' = inverse plant "
            "+ Arimoto ILC + saturation handler (thesis Ch. 4)."
        },
    )
    priority_r: float = _number(
        1.0,
        NumberSpec(
            label="Priority: rotation ↔ forward shift",
            unit="",
            low=0.0,
            high=1.0,
            step=0.05,
            doc="Share of the saturation handler's priority given to AP motion: 1 = AP first, "
            "0 = IE first (thesis Sec. 4.5.1, Appendix E).",
            cli_flag="--priority",
            hint="1 = the brace first stops the shin bone sliding forward, 0 = it first stops it "
            "rotating; in between it shares its force. Lower values can make the forward shift "
            "worse than without a brace.",
        ),
    )
    learning_speed: float = _number(
        0.5,
        NumberSpec(
            label="Learning speed",
            unit="",
            low=0.0,
            high=1.0,
            step=0.05,
            doc="Phase-learning controller: gain of its per-phase Gauss-Newton learning (about "
            "1 - exp(-3 x speed) of a correction is learned per stride, decaying after 3 strides "
            "to 15 % of it; 0 = it does not learn). The thesis controller ignores it.",
            cli_flag="--learning-speed",
            controller="phase_learning",
            hint="How quickly the brace adapts its pull to the patient's steps: faster finds "
            "the right pull in fewer steps, slower is calmer when the sensors are noisy "
            "(0 = it does not learn).",
        ),
    )
    gamma_ap_n_per_mm: float = _number(
        4.0,
        NumberSpec(
            label="Learning speed, forward shift",
            unit="N/mm",
            low=0.0,
            high=20.0,
            step=0.1,
            doc="Thesis controller: Arimoto learning gain of the AP ILC (thesis Eq. 4.3; "
            "default 4, Sec. 5.2).",
            cli_flag="--gamma-ap",
            controller="thesis",
            hint="How much the brace corrects its forward-shift pull after each step (0 = it "
            "does not learn).",
            advanced=True,
        ),
    )
    gamma_ie_n_per_deg: float = _number(
        1.0,
        NumberSpec(
            label="Learning speed, rotation",
            unit="N/deg",
            low=0.0,
            high=20.0,
            step=0.1,
            doc="Thesis controller: Arimoto learning gain of the IE ILC (thesis Eq. 4.3; "
            "default 1, oscillatory above about 2, Sec. 5.2).",
            cli_flag="--gamma-ie",
            controller="thesis",
            hint="How much the brace corrects its twisting pull after each step; above about 2 "
            "the rotation can start to swing.",
            advanced=True,
        ),
    )
    inverse_plant: bool = field(
        default=True,
        metadata={
            "doc": "Inverse-plant loop under the ILC (thesis Sec. 4.4.1) on, or off ('ILC only', "
            "Sec. 5.2).",
            "switch": SwitchSpec(
                label="Predict the pull from the knee model",
                hint="On: the brace starts each step with the pull its knee model predicts and "
                "learns the rest; off: it learns everything from scratch.",
            ),
        },
    )
    anti_windup: bool = field(
        default=True,
        metadata={
            "doc": "Bound the learned ILC signal to what the PAMs can deliver (AP [0, f_max], IE "
            "[-f_max, f_max]); off is the thesis's unbounded ILC, which winds up under a "
            "persistent error (Ch. 7).",
            "switch": SwitchSpec(
                label="Keep learning within the muscles' force",
                hint="On: the brace never learns a pull the artificial muscles cannot give; off "
                "(as in the original study) the learned pull can grow without bound.",
            ),
        },
    )
    slew_rate_n_per_s: float = _number(
        16.0 * PAM_MAX_FORCE_N,
        NumberSpec(
            label="Muscle force change limit",
            unit="N/s",
            low=MIN_SLEW_RATE_N_PER_S,
            high=MAX_SLEW_RATE_N_PER_S,
            step=10.0,
            doc="Fastest rise and fall of each PAM force (thesis Sec. 3.4.1, 5.5: 1-64 N_max/s "
            "with N_max = 80 N); the PAM model and the safety supervisor both apply it.",
            cli_flag="--slew-rate",
            hint="How fast each artificial muscle may increase or release its pull.",
            advanced=True,
        ),
    )
    f_max_n: float = _number(
        PAM_MAX_FORCE_N,
        NumberSpec(
            label="Muscle force limit",
            unit="N",
            low=1.0,
            high=PAM_MAX_FORCE_N,
            step=1.0,
            doc="Largest force the controller may ask of each PAM and the supervisor lets "
            "through (the PAM's rating is 80 N, thesis Sec. 2.6.1).",
            cli_flag="--f-max",
            hint="The most each artificial muscle may pull (its rating is 80 N).",
            advanced=True,
        ),
    )
    soft_limits: SoftLimits | None = field(
        default=None,
        metadata={
            "doc": "Clinician soft limits (thesis Sec. 2.4.2): largest anterior shift and internal "
            "rotation per flexion angle, applied by the safety supervisor."
        },
    )

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLER_KINDS:
            raise ValueError(
                f"controller must be one of {', '.join(CONTROLLER_KINDS)}, got {self.controller!r}"
            )
        for name, spec in number_specs().items():
            object.__setattr__(self, name, spec.check(name, getattr(self, name)))
        for name in ("inverse_plant", "anti_windup"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if self.soft_limits is not None and not isinstance(self.soft_limits, SoftLimits):
            raise ValueError("soft_limits must be kneebrace.safety.SoftLimits or None")

    def replace(self, **changes: Any) -> BraceSettings:
        """A copy with ``changes`` applied (validated)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; ``soft_limits`` as profile rows (:func:`soft_limits_to_rows`)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["soft_limits"] = soft_limits_to_rows(self.soft_limits)
        return out

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], *, partial: bool = True) -> BraceSettings:
        """Settings from a mapping such as :meth:`to_dict` output or a profile's block.

        Unknown keys raise ValueError. With ``partial`` (default) missing keys take their
        defaults; with ``partial=False`` every field must be given.
        """
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(values) - set(names))
        if unknown:
            raise ValueError(f"unknown setting(s): {', '.join(unknown)}")
        if not partial:
            missing = [n for n in names if n not in values]
            if missing:
                raise ValueError(f"missing setting(s): {', '.join(missing)}")
        kwargs = dict(values)
        if "soft_limits" in kwargs and not isinstance(kwargs["soft_limits"], SoftLimits | None):
            kwargs["soft_limits"] = soft_limits_from_rows(kwargs["soft_limits"])
        return cls(**kwargs)


def number_specs() -> dict[str, NumberSpec]:
    """Field name -> :class:`NumberSpec` of every numeric :class:`BraceSettings` field, in order.

    >>> list(number_specs())  # doctest: +NORMALIZE_WHITESPACE
    ['priority_r', 'learning_speed', 'gamma_ap_n_per_mm', 'gamma_ie_n_per_deg',
     'slew_rate_n_per_s', 'f_max_n']
    """
    return {
        f.name: f.metadata["spec"]
        for f in dataclasses.fields(BraceSettings)
        if "spec" in f.metadata
    }


def reads_setting(controller: str, name: str) -> bool:
    """True if the controller kind ``controller`` reads the numeric setting ``name``.

    >>> reads_setting("thesis", "gamma_ap_n_per_mm"), reads_setting("thesis", "learning_speed")
    (True, False)
    """
    only = number_specs()[name].controller
    return only is None or only == controller


def switch_specs() -> dict[str, SwitchSpec]:
    """Field name -> :class:`SwitchSpec` of every on/off :class:`BraceSettings` field, in order.

    >>> list(switch_specs())
    ['inverse_plant', 'anti_windup']
    """
    return {
        f.name: f.metadata["switch"]
        for f in dataclasses.fields(BraceSettings)
        if "switch" in f.metadata
    }


def field_docs() -> dict[str, str]:
    """Field name -> one-sentence description of every :class:`BraceSettings` field."""
    return {f.name: f.metadata["doc"] for f in dataclasses.fields(BraceSettings)}


#: Ranges of the soft-limit columns, re-exported for schema builders (stated in kneebrace.safety).
SOFT_LIMIT_RANGES: Final = {
    "max_anterior_ap_mm": SOFT_LIMIT_AP_RANGE_MM,
    "max_internal_ie_deg": SOFT_LIMIT_IE_RANGE_DEG,
}
